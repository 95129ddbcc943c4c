"""Greedy evaluation episodes, and latent rollouts of a trained run for the t-SNE figure."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from unizero_mt.collect import Actor


def evaluate(actor: Actor, max_steps: int, generator: torch.Generator,
             progress: Callable[[int, int], None] | None = None, max_wall_s: float = 0.0) -> dict[str, np.ndarray]:
    """One greedy episode per eval env; unclipped returns per game (episodes cut at ``max_steps``, or when
    ``max_wall_s`` > 0 seconds have passed, report their return so far). ``progress(steps, episodes_ended)`` is
    called after every step."""
    deadline = time.monotonic() + max_wall_s if max_wall_s > 0 else float("inf")
    actor.reset()
    e = actor.num_envs
    returns = np.full(actor.num_slots, np.nan)
    running = np.zeros(actor.num_slots)
    for t in range(max_steps):
        out, latents = actor.search(generator)
        steps = actor.step(out, latents)
        reward = np.concatenate([s.reward for s in steps])
        ended = np.concatenate([s.episode_end for s in steps])
        open_ = np.isnan(returns)
        running[open_] += reward[open_]
        returns[open_ & ended] = running[open_ & ended]
        if progress is not None:
            progress(t + 1, int((~np.isnan(returns)).sum()))
        if not np.isnan(returns).any() or time.monotonic() >= deadline:
            break
    returns = np.where(np.isnan(returns), running, returns)
    return {game: returns[k * e:(k + 1) * e] for k, game in enumerate(actor.games)}


@torch.no_grad()
def rollout_latents(run_dir: str, transitions_per_game: int = 40, seed: int = 0, device: str = "cpu",
                    stride: int = 4) -> dict[str, np.ndarray]:
    """Encode ``transitions_per_game`` frames per game, taken every ``stride`` steps of the trained
    policy's greedy rollout on real envs, with the run's latest checkpoint."""
    from unizero_mt.run_setup import load_run

    run = load_run(Path(run_dir), torch.device(device))
    actor = Actor(run.model, run.cfg, run.legal, num_envs=1, training=False, seed=seed)
    generator = torch.Generator(device=device).manual_seed(seed)
    frames: list[list[np.ndarray]] = [[] for _ in actor.games]
    for t in range(transitions_per_game * stride):
        if t % stride == 0:
            for k in range(len(actor.games)):
                frames[k].append(actor.obs[k])
        out, latents = actor.search(generator)
        actor.step(out, latents)
    actor.close()
    result = {}
    for k, (game, game_frames) in enumerate(zip(actor.games, frames)):
        batch = torch.from_numpy(np.stack(game_frames)).to(device)
        task_ids = torch.full((batch.shape[0],), k, dtype=torch.long, device=device)  # continuous models need them
        result[game] = run.model.encode(batch, task_ids).float().cpu().numpy()
    return result
