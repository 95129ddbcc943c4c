"""The study's plan: MuZero's size matched to UniZero's from the built models, and a projected wall time.

MuZero is matched on **parameters of the networks the search runs** (representation, dynamics and
prediction trunks, per-task heads, action embedding): the model that acts, the quantity the study's scaling
axis counts. MuZero's SSL projection trains the latent but never runs in a search, as UniZero's target
network does not, so it is left out of the match and printed beside it. FLOPs were not matched: per
simulation UniZero runs two tokens (action, then state) through its layers with attention over the context,
MuZero one latent through its MLP trunks, so equal FLOPs would give MuZero about twice UniZero's layers.

The projection is made from busy time (``time.process_time`` of one torch thread, which leaves out the
waits for a core of a loaded machine) measured per run kind by ``python -m unizero_mt.bench train`` and
``collect`` at tiny counts (``measure_costs``, written to a small JSON that ``plan`` reads), multiplied by the
counts the run's config implies, and scheduled longest-first on ``max_parallel`` cores.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from launch.manifest import JobEntry, LaunchError
from unizero_mt.config import Config

BENCH_ENV = {"OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}


def searched_parameters(cfg: Config) -> tuple[int, int]:
    """(parameters of the networks the search runs, parameters used in training only: MuZero's SSL projection)
    of the model ``cfg`` builds on its suite."""
    import torch

    from unizero_mt.run_setup import build_model, legal_actions

    counts = build_model(cfg, legal_actions(cfg, torch.device("cpu"))).num_parameters()
    ssl = counts.get("ssl", 0)
    return counts["total"] - ssl, ssl


@dataclass(frozen=True)
class SizeMatch:
    """MuZero's nlayer whose searched parameters are closest to the UniZero model's."""

    nlayer: int
    unizero_params: int
    muzero_params: int
    muzero_ssl_params: int
    tried: dict[int, int]  # MuZero nlayer -> its searched parameters

    def line(self, unizero_nlayer: int) -> str:
        return (f"MuZero nlayer {self.nlayer}: {self.muzero_params:,} parameters in the searched networks "
                f"(+{self.muzero_ssl_params:,} SSL projection, training only) vs UniZero nlayer {unizero_nlayer}: "
                f"{self.unizero_params:,} ({100 * (self.muzero_params / self.unizero_params - 1):+.2f}%); "
                f"tried {', '.join(f'nl{n} {p:,}' for n, p in self.tried.items())}")


def match_muzero_nlayer(unizero: list[str], muzero: list[str], max_nlayer: int = 32) -> SizeMatch:
    """The ``model.nlayer`` for the MuZero config of overrides ``muzero`` whose searched parameters are nearest
    those of the UniZero config ``unizero`` (the smaller nlayer on a tie); MuZero's count grows with nlayer,
    so the search stops at the first nlayer past the target."""
    from unizero_mt.hydra_app import compose

    target, _ = searched_parameters(compose(unizero))
    tried: dict[int, int] = {}
    ssl: dict[int, int] = {}
    for n in range(1, max_nlayer + 1):
        tried[n], ssl[n] = searched_parameters(compose([*muzero, f"model.nlayer={n}"]))
        if tried[n] >= target:
            break
    best = min(tried, key=lambda n: (abs(tried[n] - target), n))
    return SizeMatch(best, target, tried[best], ssl[best], tried)


def cost_key(entry: JobEntry) -> str:
    """What a run's busy cost depends on: its world model, setting, game (single-task) and nlayer."""
    kind = entry.grid.get("model.kind", "unizero")
    return f"{kind}_{entry.mode}_{entry.game or 'suite'}_nl{entry.nlayer}"


def _bench(name: str, count: int, overrides: list[str]) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.json"
        cmd = [sys.executable, "-m", "unizero_mt.bench", name, f"--{'updates' if name == 'train' else 'steps'}",
               str(count), "--warmup", "1", "--threads", "1", "--device", "cpu", "--json", str(out), "--", *overrides]
        done = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **BENCH_ENV})
        if done.returncode:
            raise LaunchError(f"bench {name} {' '.join(overrides)} failed: {done.stderr.strip()[-2000:]}")
        return json.loads(out.read_text())["numbers"]


def measure_costs(entries: list[JobEntry], out: Path, updates: int = 3, steps: int = 4) -> dict:
    """Busy seconds per update and per batched collection step of each run kind of ``entries`` (one bench of
    each per kind, on that kind's first run's config), with the machine's facts and load; written to ``out``."""
    import torch

    from unizero_mt.bench.common import device_facts

    costs: dict[str, dict] = {}
    for entry in entries:
        key = cost_key(entry)
        if key in costs:
            continue
        start = time.time()
        train = _bench("train", updates, entry.overrides)
        collect = _bench("collect", steps, entry.overrides)
        roots = collect["seconds_per_batched_step"] * collect["env_steps_per_s"]
        costs[key] = {"update_busy_s": train["busy_seconds_per_update"], "update_wall_s": train["seconds_per_update"],
                      "collect_step_busy_s": collect["busy_ms_per_root"] * roots / 1e3,
                      "collect_step_wall_s": collect["seconds_per_batched_step"], "roots": round(roots),
                      "overrides": entry.overrides}
        print(f"[study] {key}: update {costs[key]['update_busy_s']:.3f} s busy ({train['seconds_per_update']:.3f} s "
              f"wall), collection step of {round(roots)} roots {costs[key]['collect_step_busy_s']:.3f} s busy "
              f"({collect['seconds_per_batched_step']:.3f} s wall); measured in {time.time() - start:.0f} s",
              flush=True)
    data = {"measured": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "load_average": os.getloadavg(),
            "machine": device_facts(torch.device("cpu")), "counts": {"updates": updates, "steps": steps},
            "costs": costs}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, indent=1) + "\n")
    return data


def read_bench(path: Path) -> dict:
    """The costs ``measure_costs`` wrote; a file without them fails naming it."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise LaunchError(f"--bench {path}: {err}") from None
    if not isinstance(data, dict) or not {"costs", "machine", "measured", "load_average"} <= set(data):
        raise LaunchError(f"--bench {path}: not a `python -m launch.study bench` file (needs costs, machine, ...)")
    return data


@dataclass(frozen=True)
class RunWork:
    """The counts a run's config implies: what its busy time is made of."""

    collect_steps: int  # batched collection steps (num_envs env steps of every task each)
    updates: int
    evaluations: int
    eval_roots: int  # eval.episodes of every task, searched as one batch
    reanalyzed_roots: int  # roots searched by buffer reanalyze over the run, all tasks

    def busy_s(self, cost: dict, eval_steps: int) -> float:
        """Busy seconds: collection, updates, ``eval_steps`` batched search steps per evaluation and buffer
        reanalyze, the last two at the collection step's busy cost per root."""
        per_root = cost["collect_step_busy_s"] / cost["roots"]
        return (self.collect_steps * cost["collect_step_busy_s"] + self.updates * cost["update_busy_s"]
                + (self.evaluations * eval_steps * self.eval_roots + self.reanalyzed_roots) * per_root)


def run_work(cfg: Config) -> RunWork:
    tc, tasks = cfg.train, len(cfg.tasks.games)
    collect_steps = math.ceil(tc.env_steps / cfg.env.num_envs)
    phases = math.ceil(collect_steps / tc.collect_steps_per_iter)
    reanalyses = phases // round(1 / tc.reanalyze_freq) if tc.reanalyze_freq else 0
    return RunWork(collect_steps, math.floor(tc.replay_ratio * tc.env_steps),
                   math.ceil(tc.env_steps / cfg.eval.interval), cfg.eval.episodes * tasks, reanalyses * tc.reanalyze_batch_size * tc.horizon * tasks)


def _unseeded(overrides: list[str]) -> list[str]:
    return [o for o in overrides if not o.startswith("train.seed=")]


def makespan(hours: list[float], slots: int) -> float:
    """Wall hours of jobs started in the given order, each on the first free one of ``slots`` (the local
    backend's queue)."""
    free = [0.0] * slots
    for h in hours:
        free[free.index(min(free))] += h
    return max(free)


def project(entries: list[JobEntry], configs: dict[str, Config], bench: dict, slots: int,
            eval_steps: int) -> tuple[dict[str, float], float]:
    """Busy hours per run (``eval_steps`` per evaluation) and the study's wall hours on ``slots`` idle cores."""
    missing = sorted({cost_key(e) for e in entries} - set(bench["costs"]))
    if missing:
        raise LaunchError(f"--bench: no costs for {', '.join(missing)}; rerun `python -m launch.study bench`")
    stale = [e.name for e in entries
             if _unseeded(bench["costs"][cost_key(e)]["overrides"]) != _unseeded(e.overrides)]
    if stale:
        raise LaunchError(f"--bench: the costs for {stale[0]} were measured on other overrides; rerun "
                          "`python -m launch.study bench` with this plan's options")
    hours = {e.name: run_work(configs[e.name]).busy_s(bench["costs"][cost_key(e)], eval_steps) / 3600
             for e in entries}
    return hours, makespan(list(hours.values()), slots)
