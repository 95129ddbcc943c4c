"""Learning-health signals: numbers, computed in every run, that catch a silently broken learner.

Each signal is one value per task (or ``all``) per update phase, written to ``metrics/health.csv`` (long
format: update, env_steps, task, signal, value) and to wandb. A signal past its threshold prints one
warning line when it crosses and another when it recovers, so a run that trains on a constant projection
or with stale acting weights says so within minutes. ``python -m analysis.health RUN...`` draws them.

Signals from every update (no extra compute):

    latent_gap    (latent loss against a shuffled target - against the true one) / (|both| summed): near 0
                  when one constant prediction satisfies the latent/SSL loss whatever the target
    value_error   the value head's mean |v - G| against its n-step targets G
    value_gap     the same relative gap for that error against another row's targets: near 0 when the value
                  head learned nothing of its own windows' returns

and, after every update phase, on a probe of ``train.health.probe_windows`` replay windows per task drawn by
a generator of their own (``health_probes``): ``acting_error`` (a mismatch stops the run unless
``train.health.strict=false``), ``latent_cosine`` and ``latent_rank``; every ``train.health.interval`` updates
also ``dormant``, the multitask gradient conflict (``grad_cosine``, ``grad_share``) and the search's
``visit_entropy`` and ``prior_agreement`` on the probe's roots. The probes draw from
their own generators and restore torch's, so health signals never change what a run learns.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Protocol

import numpy as np
import torch
from torch import nn

from unizero_mt.config import Config
from unizero_mt.data.replay import TaskReplay, sample_balanced
from unizero_mt.health_probes import (acting_error, dormant_fraction, gradient_conflict, representation,
                                      search_signals)
from unizero_mt.learn.learner import Learner, to_device
from unizero_mt.run_files import HEALTH_COLUMNS, CsvLog


class Update(Protocol):
    skipped: bool
    terms: dict[str, np.ndarray]  # term name -> [T_own]


@dataclass(frozen=True)
class Threshold:
    """A signal is unhealthy past ``bound`` (below it when ``below``), once ``after_updates`` updates are done."""

    bound: float
    below: bool
    after_updates: int
    why: str

    def crossed(self, value: float, update: int) -> bool:
        if update < self.after_updates or not math.isfinite(value):
            return False
        return value < self.bound if self.below else value > self.bound


class HealthCheckFailed(RuntimeError):
    """A strict health check failed: the run stops as failed, naming the check."""


THRESHOLDS: dict[str, Threshold] = {
    # Sparse rewards keep healthy values near 0 for a while (0.02 at update 1,150 in a MuZero SpaceInvaders run,
    # 0.1-0.3 later); a value head trained on other windows' targets goes negative (-0.3).
    "value_gap": Threshold(0.0, True, 1000, "the value head is as far from its own n-step targets as from "
                                             "another window's: it learned nothing of its returns"),
    # Half the dormant units of the trunk: a run that lost most of its plasticity.
    "dormant": Threshold(0.5, False, 0, "over half the trunk's hidden units are tau-dormant (lost plasticity)"),
    # Collapsed latents: every observation encodes to nearly one vector.
    "latent_cosine": Threshold(0.999, False, 200, "the probe's latents are nearly parallel (a collapsed encoder)"),
    # A LayerNorm SSL projection gave 0.000-0.003 (-0.99508 against both targets); healthy runs open from 0.05-0.1
    # in the first phase of a multitask MuZero run to 0.3-1 by update 1,500.
    "latent_gap": Threshold(0.02, True, 500, "the latent loss is as low against a shuffled target as against "
                                              "the true one: the prediction ignores its target (collapsed)"),
}


def relative_gap(true: np.ndarray, control: np.ndarray) -> np.ndarray:
    """(control - true) / (|control| + |true|): in [-1, 1], positive when the loss prefers the true target."""
    return (control - true) / np.maximum(np.abs(control) + np.abs(true), 1e-12)


def update_signals(games: list[str], results: Iterable[Update]) -> dict[tuple[str, str], float]:
    """(task, signal) -> value of one update phase's finite updates: the latent loss, its shuffled-target
    control and their ``latent_gap``; the value head's mean error against its n-step targets (``value_error``)
    and ``value_gap``, the relative gap between that error and the error against another row's targets."""
    ok = [r for r in results if not r.skipped]
    if not ok:
        return {}
    true = np.mean([r.terms["latent"] for r in ok], axis=0)  # [T_own]
    control = np.mean([r.terms["latent_shuffled"] for r in ok], axis=0)
    gap = relative_gap(true, control)
    out: dict[tuple[str, str], float] = {}
    for k, game in enumerate(games):
        out[(game, "latent")] = float(true[k])
        out[(game, "latent_shuffled")] = float(control[k])
        out[(game, "latent_gap")] = float(gap[k])
    out[("all", "latent_gap")] = float(relative_gap(true.mean(), control.mean()))
    error = np.mean([r.terms["value_error"] for r in ok], axis=0)
    error_control = np.mean([r.terms["value_error_shuffled"] for r in ok], axis=0)
    for k, game in enumerate(games):
        out[(game, "value_error")] = float(error[k])
        out[(game, "value_gap")] = float(relative_gap(error[k], error_control[k]))
    return out


def acting_tolerance(device: torch.device) -> float:
    """How far the acting search may differ from the learner's forward (relative to the outputs' scale): float
    rounding of fp32 kernels on a CPU (packed against plain GEMMs: ~1e-9 measured on an AVX2 EPYC, while four
    updates at lr 3e-4 already move the outputs by ~1e-3), TF32 accumulations over the layers on a GPU."""
    return 1e-5 if device.type == "cpu" else 3e-2


class HealthChecks:
    """The signals of one update phase: from its updates, and from a probe batch of the replay."""

    def __init__(self, cfg: Config, seed: int, games: list[str], tasks: list[int]):
        """``games``: this process's tasks, ``tasks`` their ids in the suite."""
        self.cfg, self.seed, self.games, self.tasks = cfg, seed, games, tasks
        self.health = cfg.train.health

    def after_phase(self, learner: Learner, actor_model: nn.Module, replays: list[TaskReplay],
                    results: list[Update], updates_before: int) -> dict[tuple[str, str], float]:
        """Every signal of the phase whose updates took the count from ``updates_before`` to ``learner.updates``
        (this process's; ``merge_ranks`` joins those of processes that split the tasks, ``enforce`` acts on them)."""
        signals = update_signals(self.games, results)
        if not self.health.enabled or not results:
            return signals
        tc, device = self.cfg.train, learner.device
        window = tc.horizon + tc.td_steps
        rng = np.random.default_rng([self.seed, learner.updates, 7])  # the probe's own stream
        devices = [device] if device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices):
            w = to_device(sample_balanced(replays, self.health.probe_windows, window, rng), device)
            context_steps = self.cfg.search.infer_context
            signals[("all", "acting_error")] = acting_error(actor_model, learner.model, w, context_steps)
            signals.update(representation(learner.model, w, self.games, self.tasks))
            interval = self.health.interval
            if learner.updates // interval > updates_before // interval:
                signals[("all", "dormant")] = dormant_fraction(learner, w)
                signals.update(gradient_conflict(learner, w, self.games, self.tasks))
                signals.update(search_signals(actor_model, w, learner.legal, self.cfg.search,
                                              self.cfg.search.infer_context, self.games, self.tasks))
        return signals


def enforce(signals: dict[tuple[str, str], float], strict: bool, update: int, device: torch.device) -> None:
    """The acting check on a phase's (merged) signals: ``HealthCheckFailed`` when ``strict``, else a warning.
    Every process calls it on the same merged signals, so all stop together."""
    error = signals.get(("all", "acting_error"), 0.0)
    tolerance = acting_tolerance(device)
    if not error > tolerance:
        return
    if not strict:
        _warn(f"health: acting_error {error:.3g} after update {update}, above its tolerance {tolerance:g}: the "
              "actor acts with other weights than it learns")
        return
    raise HealthCheckFailed(
        f"health check acting_error: the acting search differs from the learner's forward of the same weights by "
        f"{error:.3g} (tolerance {tolerance:g}) after update {update}: the actor acts with other weights than it "
        "learns. train.health.strict=false only warns")


def merge_ranks(parts: list[dict[tuple[str, str], float]]) -> dict[tuple[str, str], float]:
    """The signals of processes that split the tasks, as one: a task's signals come from the one rank that trains
    it; a key every rank reports (``all``) is the ranks' mean, ``acting_error`` their worst."""
    seen: dict[tuple[str, str], list[float]] = {}
    for part in parts:
        for key, value in part.items():
            seen.setdefault(key, []).append(value)
    return {key: max(v) if key[1] == "acting_error" else float(np.mean(v)) for key, v in seen.items()}


def _warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr, flush=True)


class HealthMonitor:
    """Writes the signals to health.csv and warns when one crosses its threshold (and when it recovers)."""

    def __init__(self, path: Path, warn: Callable[[str], None] = _warn):
        self.log = CsvLog(path, HEALTH_COLUMNS)
        self.warn = warn
        self.unhealthy: set[tuple[str, str]] = set()

    def truncate_after(self, env_steps: int) -> None:
        self.log.truncate_after(env_steps)

    def record(self, update: int, env_steps: int, signals: dict[tuple[str, str], float]) -> None:
        self.log.append([{"update": update, "env_steps": env_steps, "task": task, "signal": name, "value": value}
                         for (task, name), value in signals.items()])
        for (task, name), value in signals.items():
            threshold = THRESHOLDS.get(name)
            if threshold is None:
                continue
            key = (task, name)
            if threshold.crossed(value, update) and key not in self.unhealthy:
                self.unhealthy.add(key)
                side = "below" if threshold.below else "above"
                self.warn(f"health: {name} of {task} is {value:.4g} at update {update}, {side} {threshold.bound}: "
                          f"{threshold.why}")
            elif key in self.unhealthy and not threshold.crossed(value, update):
                self.unhealthy.discard(key)
                self.warn(f"health: {name} of {task} is back at {value:.4g} at update {update}")
