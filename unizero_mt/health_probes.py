"""The probe-based health signals: each runs the model on a small fixed-size probe batch of replay windows.

    acting_error     the acting search's root and recurrent step against the learner's forward of the same
                     weights on the same inputs (max abs difference, relative to the reference's scale);
                     stale packed weights or an actor holding another copy of the model show up here
    latent_cosine    mean pairwise cosine of the probe's root latents (per task): near 1 when latents collapse
    latent_rank      their effective rank, exp(entropy of the normalized singular values)
    dormant          fraction of the trunk's hidden units whose mean |activation| is at most tau = 0.025 of
                     their layer's mean (Sokar et al. 2023, tau-dormant), every ``train.health.interval`` updates
    grad_cosine      cosine between per-task gradients on the shared parameters (encoder + trunk), pairwise
                     (``grad_cosine_<i>_<j>``) and as a mean, with each task's ``grad_share`` of their norms;
                     every ``train.health.interval`` updates, one forward and T backward passes
    visit_entropy    entropy of the root visit distributions of a greedy search (no noise) of the probe's roots,
    prior_agreement  and the fraction of those roots whose most-visited action is the prior's argmax (discrete
                     actions); every ``train.health.interval`` updates, one search of the probe
"""
from __future__ import annotations

import itertools
from contextlib import contextmanager
from typing import Iterator

import numpy as np
import torch
from torch import Tensor, nn

from unizero_mt.learn.learner import DeviceWindows, Learner
from unizero_mt.model.context import Context
from unizero_mt.model.gaussian_policy import Gaussian
from unizero_mt.model.muzero.model import MuZeroModel, ResidualMLP
from unizero_mt.model.sessions import open_search
from unizero_mt.model.unizero.transformer import MLP
from unizero_mt.config import SearchConfig
from unizero_mt.search.interface import NodeEval, SampledNodeEval
from unizero_mt.search.run import search_roots

DORMANT_TAU = 0.025


def _fields(node: NodeEval | SampledNodeEval) -> list[Tensor]:
    policy = node.prior_logits if isinstance(node, NodeEval) else node.policy.mean
    return [node.reward.float(), node.value.float(), policy.float()]


@torch.no_grad()
def _acting_step(model: nn.Module, obs: Tensor, actions: Tensor, task_ids: Tensor,
                 context_steps: int) -> list[NodeEval | SampledNodeEval]:
    """The actor's root step (an empty context of ``context_steps``) and one recurrent step under ``actions``, as
    a search runs them."""
    model.eval()
    rows = obs.shape[0]
    context = Context.empty(rows, context_steps, model.latent_dim, obs.device,
                            actions.shape[-1] if model.continuous else None)
    session, root, _ = open_search(model, obs, task_ids, context, 1, model.task_groups(task_ids))
    zero = torch.zeros(rows, dtype=torch.long, device=obs.device)
    return [root, session.expand(zero, actions, zero + 1)]


def _learning_step(model: nn.Module, obs: Tensor, actions: Tensor,
                   task_ids: Tensor) -> list[NodeEval | SampledNodeEval]:
    """The same two evaluations by the learner's functions (training-path kernels: gradients on, eval mode)."""
    model.eval()
    groups = model.task_groups(task_ids)
    with torch.enable_grad():
        z = model.encode(obs, task_ids, model.input_groups(task_ids, groups))
        if isinstance(model, MuZeroModel):
            policy, value = model.predict(z, task_ids, groups)
            root = model.node_eval(torch.zeros(z.shape[0]), policy, value)
            latent, reward = model.recurrent(z, actions, task_ids, groups)
            policy, value = model.predict(latent, task_ids, groups)
            return [root, model.expansion_eval(reward, policy, value)]
        first = model.forward_latents(z[:, None], actions[:, None], task_ids, groups)
        root = model.node_eval(torch.zeros(z.shape[0]), _step(first, 0), first.value_logits[:, 0])
        both = model.forward_latents(torch.stack([z, first.next_latents[:, 0]], 1), torch.stack([actions, actions], 1),
                                     task_ids, groups)
        child = model.expansion_eval(first.reward_logits[:, 0], _step(both, 1), both.value_logits[:, 1])
        return [root, child]


def _step(out, k: int):
    """Step ``k`` of a forward's policy (logits, or a Gaussian's slice)."""
    if out.policy_logits is not None:
        return out.policy_logits[:, k]
    g = out.policy
    return Gaussian(g.mean[:, k], g.std[:, k], g.mask[:, k])


def acting_error(actor_model: nn.Module, learner_model: nn.Module, w: DeviceWindows, context_steps: int) -> float:
    """max |acting - learning| / (1 + max |learning|) over the root's and the child's reward, value and policy."""
    obs, task_ids = w.frames[:, 0], w.task_ids
    actions = w.model_actions(bool(learner_model.continuous))[:, 0]
    acting = _acting_step(actor_model, obs, actions, task_ids, context_steps)
    learning = _learning_step(learner_model, obs, actions, task_ids)
    worst = 0.0
    for a, b in zip(acting, learning):
        for x, y in zip(_fields(a), _fields(b)):
            y = y.detach()
            worst = max(worst, float((x - y).abs().max()) / (1.0 + float(y.abs().max())))
    return worst


@torch.no_grad()
def representation(model: nn.Module, w: DeviceWindows, games: list[str], tasks: list[int]
                   ) -> dict[tuple[str, str], float]:
    """latent_cosine and latent_rank of each task's probe root latents (``games`` with their ids ``tasks``), and
    over all of them."""
    model.eval()
    z = model.encode(w.frames[:, 0], w.task_ids, model.input_groups(w.task_ids, model.task_groups(w.task_ids)))
    out: dict[tuple[str, str], float] = {}
    ids = w.task_ids.cpu().numpy()
    for task, rows in [(g, np.flatnonzero(ids == k)) for g, k in zip(games, tasks)] + [("all", np.arange(len(ids)))]:
        if len(rows) < 2:
            continue
        zs = z[torch.from_numpy(rows)].float()
        if not torch.isfinite(zs).all():  # a diverging run: its signals say so as NaN
            out[(task, "latent_cosine")] = out[(task, "latent_rank")] = float("nan")
            continue
        unit = torch.nn.functional.normalize(zs, dim=-1)
        cos = unit @ unit.T
        n = len(rows)
        out[(task, "latent_cosine")] = float((cos.sum() - cos.diagonal().sum()) / (n * (n - 1)))
        s = torch.linalg.svdvals(zs)
        p = s / s.sum().clamp(min=1e-12)
        out[(task, "latent_rank")] = float(torch.exp(-(p * p.clamp(min=1e-12).log()).sum()))
    return out


def trunk_hidden_layers(model: nn.Module) -> list[nn.Module]:
    """The shared trunk's output projections, whose inputs are its hidden (post-GELU) units."""
    if isinstance(model, MuZeroModel):
        return [m.fc2 for m in itertools.chain(model.dynamics, model.prediction) if isinstance(m, ResidualMLP)]
    return [m.proj for m in model.transformer.modules() if isinstance(m, MLP)]


@contextmanager
def _recording_inputs(layers: list[nn.Module]) -> Iterator[list[Tensor]]:
    seen: list[Tensor] = []
    handles = [layer.register_forward_pre_hook(lambda _, args: seen.append(args[0].detach())) for layer in layers]
    try:
        yield seen
    finally:
        for handle in handles:
            handle.remove()


@torch.no_grad()
def dormant_fraction(learner: Learner, w: DeviceWindows) -> float:
    """The trunk's tau-dormant fraction on the probe's training forward (eval mode, no dropout)."""
    layers = trunk_hidden_layers(learner.model)
    learner.model.eval()
    with _recording_inputs(layers) as seen:
        _forward_terms(learner, w)
    dormant = total = 0
    for h in seen:
        score = h.float().abs().flatten(0, -2).mean(0)  # [hidden]
        score = score / score.mean().clamp(min=1e-12)
        dormant += int((score <= DORMANT_TAU).sum())
        total += score.numel()
    return dormant / max(total, 1)


def _forward_terms(learner: Learner, w: DeviceWindows) -> dict[str, Tensor]:
    groups = learner.model.task_groups(w.task_ids)
    return learner._terms(w, groups)


def shared_parameters(model: nn.Module) -> list[nn.Parameter]:
    """Encoder and trunk: every parameter outside the per-task heads (and MuZero's training-only projection)."""
    heads = {id(p) for name in ("decision_head", "dynamics_head", "ssl") if hasattr(model, name)
             for p in getattr(model, name).parameters()}
    return [p for p in model.parameters() if id(p) not in heads and p.requires_grad]


def gradient_conflict(learner: Learner, w: DeviceWindows, games: list[str], tasks: list[int]
                      ) -> dict[tuple[str, str], float]:
    """Per-task gradients of each task's loss on the shared parameters: pairwise cosines, their mean, and each
    task's share of the summed gradient norms. The model's own gradients are left as they were."""
    if len(games) < 2:
        return {}
    terms = _forward_terms(learner, w)
    params = shared_parameters(learner.model)
    grads = []
    for i, k in enumerate(tasks):
        g = torch.autograd.grad(terms["total"][k], params, retain_graph=i + 1 < len(tasks), allow_unused=True)
        grads.append(torch.cat([(x if x is not None else torch.zeros_like(p)).flatten().float()
                                for x, p in zip(g, params)]))
    g = torch.stack(grads)  # [T, P]
    norms = g.norm(dim=1)
    unit = g / norms.clamp(min=1e-12)[:, None]
    cos = unit @ unit.T
    out: dict[tuple[str, str], float] = {}
    pairs = list(itertools.combinations(range(len(games)), 2))
    for i, j in pairs:
        out[("all", f"grad_cosine_{i}_{j}")] = float(cos[i, j])
    out[("all", "grad_cosine")] = float(np.mean([float(cos[i, j]) for i, j in pairs]))
    share = norms / norms.sum().clamp(min=1e-12)
    out.update({(game, "grad_share"): v for game, v in zip(games, share.tolist())})
    return out


@torch.no_grad()
def search_signals(actor_model: nn.Module, w: DeviceWindows, legal: Tensor, cfg: SearchConfig, context_steps: int,
                   games: list[str], tasks: list[int]) -> dict[tuple[str, str], float]:
    """visit_entropy and prior_agreement per task, from one greedy search of the probe's roots (empty contexts)."""
    actor_model.eval()
    obs, task_ids = w.frames[:, 0], w.task_ids
    rows = obs.shape[0]
    context = Context.empty(rows, context_steps, actor_model.latent_dim, obs.device,
                            legal.shape[1] if actor_model.continuous else None)
    session, root, _ = open_search(actor_model, obs, task_ids, context, cfg.num_simulations,
                                   actor_model.task_groups(task_ids))
    generator = torch.Generator(device=obs.device).manual_seed(0)
    out = search_roots(session, root, legal[task_ids], cfg, add_noise=False, greedy=True, generator=generator)
    p = out.policy.float()
    entropy = -(p * p.clamp(min=1e-12).log()).sum(-1)  # [R]
    agree = None
    if isinstance(root, NodeEval):
        prior = root.prior_logits.float().masked_fill(~legal[task_ids], float("-inf"))
        agree = (out.visit_counts.argmax(-1) == prior.argmax(-1)).float()
    signals: dict[tuple[str, str], float] = {}
    for game, k in zip(games, tasks):
        mine = task_ids == k
        signals[(game, "visit_entropy")] = float(entropy[mine].mean())
        if agree is not None:
            signals[(game, "prior_agreement")] = float(agree[mine].mean())
    return signals

