"""Multitask UniZero training: `python -m unizero_mt.train tasks=atari8 model.nlayer=12`.

The whole loop (algorithm 1 of the paper, multitask as in appendix C) is ``train`` below:
collect one env step on every env of every task with one batched search, owe ``replay_ratio``
updates per env step of each task, train on balanced minibatches (``task_batch_size`` windows
per task, the loss averaged over tasks), clear the inference contexts after the weights change,
and evaluate/checkpoint on schedule. Rerunning in the same run folder resumes.
"""
from __future__ import annotations

import time
from dataclasses import asdict
from datetime import datetime, timezone
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from unizero_mt import checkpoint
from unizero_mt.collect import Actor, collect_step
from unizero_mt.config import Config
from unizero_mt.data.replay import TaskReplay, sample_balanced
from unizero_mt.evaluate import evaluate
from unizero_mt.hydra_app import CONFIG_DIR, to_typed
from unizero_mt.learn.learner import Learner, updates_due
from unizero_mt.learn.losses import LOSS_TERMS
from unizero_mt.metrics import EVAL_COLUMNS, TRAIN_COLUMNS, CsvLog, Wandb, write_json_atomic
from unizero_mt.run_setup import build_model, code_version, legal_actions, resolve_device
from unizero_mt.tasks.registry import human_normalized_score


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


class RunRecord:
    """run.json: what analysis and the sweep status table read about a run."""

    def __init__(self, run_dir: Path, cfg: Config, params: int):
        self.path = run_dir / "run.json"
        previous = self._read()
        self.info = {
            "name": run_dir.name, "code_version": code_version(), "params": params, "nlayer": cfg.model.nlayer,
            "seed": cfg.train.seed, "suite": cfg.tasks.name, "games": list(cfg.tasks.games), "status": "running",
            "env_steps": {g: 0 for g in cfg.tasks.games}, "updates": 0, "wall_time_s": 0.0,
            "last_normalized_mean": None, "started": previous.get("started", _now()), "updated": _now(),
        }

    def _read(self) -> dict:
        import json

        return json.loads(self.path.read_text()) if self.path.exists() else {}

    def update(self, **fields) -> None:
        self.info.update(fields, updated=_now())
        write_json_atomic(self.path, self.info)


def _train_rows(update: int, env_steps: int, games: list[str], results: list[dict], skipped: int) -> list[dict]:
    """Mean of each loss term over an update phase: one row per task and one 'all' row."""
    ok = [r for r in results if not r["skipped"]]
    if not ok:
        return []
    terms = {name: np.mean([r["terms"][name] for r in ok], axis=0) for name in (*LOSS_TERMS, "total")}
    rows = []
    for k, game in enumerate(games + ["all"]):
        pick = (lambda v: float(v.mean())) if game == "all" else (lambda v, k=k: float(v[k]))
        rows.append({"update": update, "env_steps": env_steps, "task": game,
                     "loss_total": pick(terms["total"]), "loss_latent": pick(terms["latent"]),
                     "loss_reward": pick(terms["reward"]), "loss_policy": pick(terms["policy"]),
                     "loss_value": pick(terms["value"]), "policy_entropy": pick(terms["entropy"]),
                     "grad_norm": float(np.mean([r["grad_norm"] for r in ok])) if game == "all" else "",
                     "skipped_updates": skipped if game == "all" else ""})
    return rows


def train(cfg: Config, run_dir: Path) -> dict:
    """Run (or resume) training in ``run_dir``; returns the final eval summary."""
    device = resolve_device(cfg.train.device)
    tc = cfg.train
    games = list(cfg.tasks.games)
    torch.manual_seed(tc.seed)
    rng = np.random.default_rng(tc.seed)
    search_rng = torch.Generator(device=device).manual_seed(tc.seed)

    legal = legal_actions(cfg, device)
    model = build_model(cfg, legal)
    learner = Learner(model, cfg, legal)
    params = sum(p.numel() for p in model.parameters())
    replays = [TaskReplay(tc.buffer_capacity, cfg.env.num_envs, legal.shape[1], k) for k in range(len(games))]
    ram_gb = sum(r.nbytes for r in replays) / 2**30
    print(f"[setup] {cfg.tasks.name}: {len(games)} tasks on {device}, nlayer={cfg.model.nlayer}, "
          f"{params / 1e6:.2f}M parameters; replay {tc.buffer_capacity} transitions/task = {ram_gb:.2f} GiB RAM",
          flush=True)

    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(OmegaConf.structured(cfg)))
    eval_log = CsvLog(run_dir / "metrics" / "eval.csv", EVAL_COLUMNS)
    train_log = CsvLog(run_dir / "metrics" / "train.csv", TRAIN_COLUMNS)
    record = RunRecord(run_dir, cfg, params)

    env_steps, wall_before = 0, 0.0
    resume_from = checkpoint.latest(run_dir) if tc.resume else None
    if resume_from is not None:
        state = checkpoint.load_state(resume_from, device)
        model.load_state_dict(state["model"])
        learner.load_state_dict(state["learner"])
        checkpoint.load_replays(resume_from, replays)
        env_steps, wall_before = int(state["env_steps"]), float(state["wall_time_s"])
        rng.bit_generator.state = state["numpy_rng"]
        search_rng.set_state(state["search_rng"].cpu() if device.type == "cpu" else state["search_rng"])
        torch.set_rng_state(state["torch_rng"].cpu())
        for replay in replays:
            replay.start_episodes()
        eval_log.truncate_after(env_steps)
        train_log.truncate_after(env_steps)
        print(f"[resume] {resume_from.name}: {env_steps} env steps/task, {learner.updates} updates", flush=True)
    record.update(env_steps={g: env_steps for g in games}, updates=learner.updates)
    wandb = Wandb(cfg.logging.wandb.value, cfg.logging.wandb_project, run_dir, asdict(cfg), run_dir.name)

    actor = Actor(model, cfg, legal, cfg.env.num_envs, training=True, seed=tc.seed + env_steps)
    eval_actor = None
    start, last_print = time.time(), 0.0
    steps_at_start = env_steps
    next_eval = (env_steps // cfg.eval.interval + 1) * cfg.eval.interval
    next_ckpt = (env_steps // tc.checkpoint_interval + 1) * tc.checkpoint_interval
    last_norm_mean = record.info["last_normalized_mean"]
    recent_returns: list[list[float]] = [[] for _ in games]
    summary: dict = {}

    def save_checkpoint() -> None:
        state = {"model": model.state_dict(), "learner": learner.state_dict(), "env_steps": env_steps,
                 "wall_time_s": wall_before + time.time() - start, "numpy_rng": rng.bit_generator.state,
                 "search_rng": search_rng.get_state(), "torch_rng": torch.get_rng_state()}
        checkpoint.save(run_dir, env_steps, state, replays)

    def run_eval() -> dict:
        nonlocal eval_actor, last_norm_mean
        if eval_actor is None:
            eval_actor = Actor(model, cfg, legal, cfg.eval.episodes, training=False, seed=tc.seed + 10**6)
        returns = evaluate(eval_actor, cfg.eval.max_episode_steps, search_rng)
        wall = wall_before + time.time() - start
        rows = [{"env_steps": env_steps, "task": g, "return_mean": float(r.mean()), "return_std": float(r.std()),
                 "episodes": len(r), "normalized_score": float(human_normalized_score(g, r.mean())),
                 "updates": learner.updates, "wall_time_s": round(wall, 1)} for g, r in returns.items()]
        eval_log.append(rows)
        norm = np.array([row["normalized_score"] for row in rows])
        last_norm_mean = float(norm.mean())
        print(f"[eval] env_steps={env_steps}/task updates={learner.updates} normalized mean={norm.mean():.3f} "
              f"median={np.median(norm):.3f} | " + " ".join(f"{r['task']}={r['return_mean']:.1f}" for r in rows),
              flush=True)
        wandb.log({"eval/normalized_mean": norm.mean(), "eval/normalized_median": float(np.median(norm)),
                   **{f"eval/return/{r['task']}": r["return_mean"] for r in rows}}, step=env_steps)
        return {"normalized_mean": float(norm.mean()), "normalized_median": float(np.median(norm)),
                "returns": {r["task"]: r["return_mean"] for r in rows}}

    while env_steps < tc.env_steps:
        e = cfg.env.num_envs
        for _ in range(min(tc.collect_steps_per_iter, -(-(tc.env_steps - env_steps) // e))):
            stats = collect_step(actor, replays, search_rng)
            env_steps += e
            for k, returns in enumerate(stats.episode_returns):
                recent_returns[k] = (recent_returns[k] + returns)[-10:]
        owed = updates_due(env_steps, tc.warmup_env_steps, tc.replay_ratio, learner.updates)
        window = tc.horizon + tc.td_steps
        if owed and all(r.num_windows(window).sum() > 0 for r in replays):
            results = [learner.update(sample_balanced(replays, tc.task_batch_size, window, rng), rng, search_rng)
                       for _ in range(owed)]
            actor.context.clear()  # the weights changed: cached latents are stale
            rows = _train_rows(learner.updates, env_steps, games, results, learner.skipped)
            train_log.append(rows)
            if rows:
                wandb.log({f"train/{k}": rows[-1][k] for k in ("loss_total", "loss_latent", "loss_value")},
                          step=env_steps)
        now = time.time()
        if now - last_print >= cfg.logging.progress_interval_s or env_steps >= tc.env_steps:
            rate = (env_steps - steps_at_start) * len(games) / max(now - start, 1e-9)
            recent = " ".join(f"{g}={np.mean(r):.1f}" if r else f"{g}=-" for g, r in zip(games, recent_returns))
            print(f"[train] env_steps {env_steps}/{tc.env_steps} per task | "
                  f"{rate:.1f} env-steps/s | updates {learner.updates} (skipped {learner.skipped}) | "
                  f"last normalized mean {last_norm_mean if last_norm_mean is None else round(last_norm_mean, 3)} | "
                  f"train returns {recent}", flush=True)
            last_print = now
        if env_steps >= next_eval or env_steps >= tc.env_steps:
            summary = run_eval()
            next_eval += cfg.eval.interval
        if env_steps >= next_ckpt or env_steps >= tc.env_steps:
            save_checkpoint()
            next_ckpt += tc.checkpoint_interval
        record.update(env_steps={g: env_steps for g in games}, updates=learner.updates,
                      wall_time_s=round(wall_before + time.time() - start, 1), last_normalized_mean=last_norm_mean)

    if not summary:
        summary = run_eval()
    record.update(status="done", wall_time_s=round(wall_before + time.time() - start, 1))
    wandb.finish()
    actor.close()
    if eval_actor is not None:
        eval_actor.close()
    return summary


@hydra.main(config_path=CONFIG_DIR, config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    typed = to_typed(cfg)
    train(typed, Path(HydraConfig.get().runtime.output_dir))


if __name__ == "__main__":
    main()
