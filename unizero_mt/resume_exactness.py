"""Why a resume would not continue the very run an uninterrupted one would be, told before it starts.

A checkpoint keeps everything the next step depends on (``train_state``), so a resume with the saved
config is exact. What can still make it differ comes from the resume itself:

- ``train.env_steps`` changed under ``train.lr_schedule=steps`` with boundaries given as fractions of the
  run: the boundaries move, and the updates already done used the old ones;
- the saved run stopped inside a collect phase of the longer run, or evaluated at its end off the
  ``eval.interval`` grid (that evaluation moved the evaluation envs, and a sampled search's random stream);
- a key that changes how numbers are computed (device, precision, TF32, CPU threads) or evaluated changed.

Each reason is one line that ends in "not bit for bit the uninterrupted run".
"""
from __future__ import annotations

import dataclasses
from typing import Any

from omegaconf import OmegaConf

from unizero_mt.config import Config, LrSchedule
from unizero_mt.learn.optimizer import LrSchedule as LrAt
from unizero_mt.run_files import flatten_config

NUMERIC_KEYS = ("train.device", "train.precision", "train.tf32", "train.cpu_threads")
SUFFIX = "not bit for bit the uninterrupted run"


def _lr_reason(saved: dict[str, Any], cfg: Config, updates: int) -> str | None:
    tc = cfg.train
    old_steps = saved.get("train.env_steps", tc.env_steps)
    if LrSchedule(tc.lr_schedule) is LrSchedule.constant or old_steps == tc.env_steps:
        return None
    before, now = LrAt.from_config(dataclasses.replace(tc, env_steps=old_steps)), LrAt.from_config(tc)
    if before.boundaries == now.boundaries or all(before(k) == now(k) for k in range(updates)):
        return None
    return (f"train.env_steps {old_steps} -> {tc.env_steps} moves the learning-rate boundaries (train.lr_boundaries, "
            f"fractions of the run) from updates {before.boundaries} to {now.boundaries}, and the {updates} updates "
            f"so far used the old ones: {SUFFIX}")


def resume_differences(saved_config: dict[str, Any], cfg: Config, env_steps: int, updates: int,
                       evaluated: list[int]) -> list[str]:
    """The reasons (one line each) a resume at ``env_steps`` per task after ``updates`` updates, with eval.csv's
    evaluations at ``evaluated``, would differ from the uninterrupted run under ``cfg``; [] when it is exact."""
    saved = flatten_config(saved_config)
    new = flatten_config(OmegaConf.to_container(OmegaConf.structured(cfg), enum_to_str=True))  # type: ignore[arg-type]
    reasons = []
    lr = _lr_reason(saved, cfg, updates)
    if lr:
        reasons.append(lr)
    phase = cfg.train.collect_steps_per_iter * cfg.env.num_envs
    if env_steps < cfg.train.env_steps and env_steps % phase:
        reasons.append(f"the saved run stopped at {env_steps} env steps per task, inside a collect phase of "
                       f"{phase} (train.collect_steps_per_iter x env.num_envs): {SUFFIX}")
    off_grid = sorted({n for n in evaluated if n <= env_steps and n % cfg.eval.interval})
    if env_steps < cfg.train.env_steps and off_grid:
        reasons.append(f"the saved run evaluated at {off_grid} env steps, off the eval.interval={cfg.eval.interval} "
                       f"grid (at its end), which moved the evaluation envs: {SUFFIX}")
    changed = [k for k in sorted(saved.keys() & new.keys()) if saved[k] != new[k] and
               (k in NUMERIC_KEYS or k.startswith("eval."))]
    if changed:
        reasons.append(f"{', '.join(f'{k} {saved[k]!r} -> {new[k]!r}' for k in changed)} changed how the rest is "
                       f"computed or evaluated: {SUFFIX}")
    return reasons
