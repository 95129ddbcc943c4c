"""Training targets from a window of replay rows: loss masks and n-step TD value targets."""
from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class StepMasks:
    step: torch.Tensor  # [B, H] bool, step k is a real action of the window's first episode
    latent: torch.Tensor  # [B, H] bool, the next frame o_{k+1} exists in that episode


def step_masks(has_action: torch.Tensor, same_episode: torch.Tensor, horizon: int) -> StepMasks:
    """Masks for the H training steps of windows with rows [B, W]."""
    valid = has_action & same_episode
    step = valid[:, :horizon]
    return StepMasks(step=step, latent=step & same_episode[:, 1:horizon + 1])


def n_step_value_targets(rewards: torch.Tensor, terminal: torch.Tensor, has_action: torch.Tensor,
                         same_episode: torch.Tensor, bootstrap: torch.Tensor, td_steps: int, gamma: float,
                         horizon: int) -> tuple[torch.Tensor, torch.Tensor]:
    """v_k = sum_{j<n} gamma^j r_{k+j} + gamma^n V(o_{k+n}), for k = 0..H-1.

    rows [B, W] with W >= H + n; ``bootstrap`` [B, H] holds the target model's value at rows
    n..n+H-1 (row n+i at index i). Accumulation stops at a terminal (no bootstrap); a truncated
    episode (final-frame row without terminal) bootstraps from its last frame when that row's
    value is available (row >= n), else the target is masked. Returns (targets [B, H], mask [B, H]).
    """
    b, w = rewards.shape
    n = td_steps
    assert w >= horizon + n and bootstrap.shape == (b, horizon), (
        f"rows {tuple(rewards.shape)} need >= {horizon + n} columns; bootstrap {tuple(bootstrap.shape)}")
    ks = torch.arange(horizon, device=rewards.device)
    valid = has_action & same_episode
    alive = valid[:, :horizon].clone()
    mask = alive.clone()
    target = torch.zeros(b, horizon, device=rewards.device, dtype=torch.float32)
    padded_boot = torch.cat([torch.zeros(b, n, device=rewards.device, dtype=bootstrap.dtype), bootstrap], 1)
    for j in range(n + 1):
        row = ks + j
        reached_final = alive & ~has_action[:, row] & same_episode[:, row]  # truncation: bootstrap here
        broken = alive & ~same_episode[:, row]  # stream break without a final frame: unknown
        if j < n:
            live = alive & valid[:, row]
            target = target + torch.where(live, gamma ** j * rewards[:, row], 0.0)
        else:
            live = torch.zeros_like(alive)
            reached_final = alive & same_episode[:, row]  # after n steps bootstrap at row k+n either way
        boot_ok = reached_final & (row >= n)
        target = target + torch.where(boot_ok, gamma ** j * padded_boot[:, row], 0.0)
        mask = mask & ~(reached_final & (row < n)) & ~broken
        alive = live & ~terminal[:, row]
    return target, mask
