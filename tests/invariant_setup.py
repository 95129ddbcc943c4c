"""Shared pieces of the learning-invariant tests: tiny configs through the production path (``compose``,
``build_model``, ``build_learner``), windows whose targets differ at every step, and the loss targets read
back from the gradients at the model's output logits."""
from __future__ import annotations

import copy
from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np
import torch

from unizero_mt.config import Config
from unizero_mt.data.replay import Windows
from unizero_mt.hydra_app import compose
from unizero_mt.learn.learner import Learner, UpdateResult
from unizero_mt.run_setup import build_learner, build_model, legal_actions
from unizero_mt.model.task_model import TaskModel

# minatar2 on MinAtar planes (10x10): the cheapest observations, one production code path for every suite.
TINY = ["tasks=minatar2", "+experiment=smoke", "model.latent_dim=32", "model.nhead=2", "model.encoder_channels=8",
        "model.head_hidden=32", "model.ssl_proj_dim=16", "model.ssl_pred_dim=8", "train.horizon=4",
        "train.td_steps=2", "train.task_batch_size=2", "train.device=cpu", "train.entropy_coef=0",
        "train.augmentation=none", "search.num_simulations=4", "logging.progress_interval_s=0"]
MUZERO = ["model.kind=muzero"]  # searches from the current observation alone (infer_context 0)


def tiny_config(*overrides: str, precision: str = "fp32") -> Config:
    """The tiny preset with ``overrides``; the precision is pinned (never ``auto``, which depends on the host)."""
    context = [] if any(o.startswith("search.infer_context=") for o in overrides) else [
        f"search.infer_context={0 if 'model.kind=muzero' in overrides else 2}"]
    return compose([*TINY, f"train.precision={precision}", *context, *overrides])


@dataclass
class Built:
    cfg: Config
    legal: torch.Tensor  # [T, A] bool
    model: TaskModel
    learner: Learner


def build(cfg: Config, seed: int = 0) -> Built:
    """Model and learner as a run builds them (``run_setup``)."""
    torch.manual_seed(seed)
    legal = legal_actions(cfg, torch.device("cpu"))
    model = build_model(cfg, legal)
    return Built(cfg, legal, model, build_learner(model, cfg, legal))


def window_rows(cfg: Config) -> int:
    return cfg.train.horizon + cfg.train.td_steps


def distinct_windows(b: Built, seed: int = 0, per_task: int = 2) -> Windows:
    """Windows of every task whose rewards, policy targets (and continuous root samples) differ at every
    step and in every window; one episode throughout (every step valid)."""
    rng = np.random.default_rng(seed)
    model, legal = b.model, b.legal.numpy()
    tasks = legal.shape[0]
    n, w = tasks * per_task, window_rows(b.cfg)
    task_ids = np.repeat(np.arange(tasks), per_task)
    if model.continuous:
        frames = rng.normal(size=(n, w, *model.obs_shape)).astype(np.float32)
        a = legal.shape[1]
        k = b.cfg.search.num_sampled_actions
        mask = legal[task_ids][:, None, None, :]
        root_actions = np.where(mask, rng.uniform(-1, 1, (n, w, k, a)), 0).astype(np.float32)
        action_vectors = root_actions[:, :, 0]
        actions = np.zeros((n, w), np.int64)
        policy = rng.dirichlet(np.ones(k), (n, w)).astype(np.float32)
    else:
        frames = rng.integers(0, 2, (n, w, *model.obs_shape)).astype(model.obs.dtype)
        counts = legal.sum(1)[task_ids]
        actions = (rng.integers(0, 1 << 30, (n, w)) % counts[:, None]).astype(np.int64)
        action_vectors = np.zeros((n, w, 0), np.float32)
        root_actions = np.zeros((n, w, 0, 0), np.float32)
        policy = np.zeros((n, w, legal.shape[1]), np.float32)
        for i in range(n):
            c = int(counts[i])
            policy[i, :, :c] = rng.dirichlet(np.ones(c), w)
    rewards = (0.5 * (np.arange(w)[None] + 1) + 0.37 * np.arange(n)[:, None]).astype(np.float32)
    return Windows(frames=frames, actions=actions, action_vectors=action_vectors, root_actions=root_actions,
                   rewards=rewards, terminal=np.zeros((n, w), bool), has_action=np.ones((n, w), bool),
                   same_episode=np.ones((n, w), bool), policy=policy, task_ids=task_ids,
                   slot=np.zeros(n, np.int64), start=np.zeros(n, np.int64))


def with_(w: Windows, **fields: Any) -> Windows:
    return replace(w, **fields)


def probe(learner: Learner, w: Windows, seed: int = 1) -> UpdateResult:
    """One update on a copy of the learner (its model, target and optimizer): the terms of ``w`` without
    changing ``learner``."""
    clone = copy.deepcopy(learner)
    torch.manual_seed(seed)  # the same dropout masks in every probe
    return clone.update(w)


def loss_scale(learner: Learner) -> float:
    """d loss / d (a task's total term): 1 / T for the mean over tasks, 1 for their sum."""
    return float(getattr(learner, "task_loss_scale", 1.0 / learner.num_tasks))


@dataclass
class Captured:
    """The online model's outputs in an update, with the gradients of the loss at its logits."""

    out: Any
    grads: dict[str, torch.Tensor]


LOGITS = {"reward": "reward_logits", "policy": "policy_logits", "value": "value_logits"}
MUZERO_LOGITS = {"reward": "reward_logits", "policy": "policy", "value": "value_logits"}


def capture_update(learner: Learner, w: Windows, seed: int = 1) -> tuple[UpdateResult, Captured]:
    """One update of ``learner`` that keeps the online model's outputs (UniZero's forward, MuZero's unroll)
    and the loss's gradient at the reward, policy and value logits."""
    model = learner.model
    seen: dict[str, Any] = {}
    muzero = hasattr(model, "unroll")
    names = MUZERO_LOGITS if muzero else LOGITS

    def keep(out: Any) -> Any:
        for attr in names.values():
            t = getattr(out, attr)
            if isinstance(t, torch.Tensor) and t.requires_grad:
                t.retain_grad()
        seen["out"] = out
        return out

    if muzero:
        real: Callable = model.unroll
        model.unroll = lambda *a, **k: keep(real(*a, **k))  # type: ignore[method-assign]
        try:
            torch.manual_seed(seed)
            result = learner.update(w)
        finally:
            del model.unroll
    else:
        handle = model.register_forward_hook(lambda m, args, out: keep(out))
        try:
            torch.manual_seed(seed)
            result = learner.update(w)
        finally:
            handle.remove()
    out = seen["out"]
    grads = {term: getattr(out, attr).grad for term, attr in names.items()
             if isinstance(getattr(out, attr), torch.Tensor) and getattr(out, attr).grad is not None}
    return result, Captured(out, grads)


def recovered_targets(learner: Learner, w: Windows, cap: Captured, coef: dict[str, float]) -> dict[str, torch.Tensor]:
    """The target distribution each cross-entropy term used, per window and step [B, H, K], read back from its
    gradient: d loss / d logits = scale * coef / (the task's valid steps) * (softmax(logits) - target).
    Every step of ``w`` is valid."""
    h = learner.train_cfg.horizon
    per_task_steps = torch.from_numpy(np.bincount(w.task_ids)[w.task_ids] * h).float()[:, None, None]  # [B, 1, 1]
    out: dict[str, torch.Tensor] = {}
    for term, grad in cap.grads.items():
        logits = getattr(cap.out, (MUZERO_LOGITS if hasattr(learner.model, "unroll") else LOGITS)[term]).detach()
        logits = logits.float()
        if term == "policy":
            logits = logits.masked_fill(~learner.legal[torch.from_numpy(w.task_ids)][:, None, :], float("-inf"))
        p = torch.softmax(logits, -1)
        factor = loss_scale(learner) * coef[term] / per_task_steps
        out[term] = p - grad.float() / factor
    return out


def coefficients(cfg: Config) -> dict[str, float]:
    tc = cfg.train
    return {"reward": tc.reward_coef, "policy": tc.policy_coef, "value": tc.value_coef, "latent": tc.latent_coef}


def discounted_rewards(w: Windows, horizon: int, td_steps: int, gamma: float) -> np.ndarray:
    """sum_{j<n} gamma^j r_{k+j} for k < H [B, H]: the n-step value target when the bootstrap value is 0."""
    return np.stack([sum(gamma ** j * w.rewards[:, k + j] for j in range(td_steps)) for k in range(horizon)], 1)


def perturb_(module: torch.nn.Module, scale: float = 0.3, seed: int = 7,
             only: Callable[[str], bool] = lambda name: True) -> None:
    """Add N(0, scale^2) noise to ``module``'s parameters (those ``only`` picks by name), in place."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in module.named_parameters():
            if only(name):
                p.add_(scale * torch.randn(p.shape, generator=g))


def trained(cfg: Config, updates: int = 4) -> Built:
    """A model and learner after ``updates`` updates on distinct windows."""
    b = build(cfg)
    for i in range(updates):
        torch.manual_seed(100 + i)
        assert not b.learner.update(distinct_windows(b, seed=100 + i)).skipped
    return b
