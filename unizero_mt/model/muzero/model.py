"""MuZero w/ SSL (the paper's baseline, section "MuZero variants" and appendix table of its hyperparameters).

Three functions on one latent space, the same SimNorm latents as UniZero's:

    representation  s_0 = h(o_t)                     UniZero's encoder (``TaskModel``: frames, planes or vectors)
    dynamics        s_{k+1}, r_k = g(s_k, a_k)       recurrent in latent space, no context, no KV cache
    prediction      pi_k, v_k = f(s_k)

g: the action's embedding is added to the latent, ``nlayer`` pre-LN residual MLP blocks (hidden 4D,
GELU) and a LayerNorm form the shared dynamics trunk, and the per-task ``DynamicsHead`` gives the
next latent (SimNorm) and the reward logits. f: one shared residual block and a LayerNorm, then the
per-task decision head. The per-task heads are UniZero's classes at the same places: the dynamics
head where UniZero reads its action tokens, the decision head where it reads its state tokens; the
trunks take the transformer's place. Their Linears are the transformer's ``PackedLinear`` (MKL-packed
weights in CPU inference), so the two models' search steps are timed on the same kernels. At nlayer=2 the shared trunks have 24 D^2 weights, as many as a
2-layer transformer (12 D^2 per layer).

The SSL projection (EfficientZero's SimSiam-style consistency loss) is training only: a 3-layer MLP
projection and a 2-layer prediction head on top of it, for the predicted latent; the stop-gradient
branch is the projection alone. Both are normalized with BatchNorm1d over the batch's rows (as
EfficientZero and LightZero), in train mode for both branches. The norm must act across rows: the
SimNorm latents are all positive and nearly parallel at initialization (pairwise cosine ~0.95), and a
per-row norm (LayerNorm) keeps that shared direction, so one constant projection satisfies the loss
(-cos = -1 against any target, a shuffled one included). BatchNorm removes the batch's mean direction.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from unizero_mt.config import ModelConfig
from unizero_mt.model.heads import DynamicsHead, TaskGroups
from unizero_mt.model.packed_linear import PackedLinear
from unizero_mt.model.padded_inputs import TaskDims
from unizero_mt.model.representation import ObsSpec
from unizero_mt.model.task_model import Policy, TaskModel, latent_norm


class ResidualMLP(nn.Module):
    """x + W2 GELU(W1 LN(x)), hidden 4D."""

    def __init__(self, dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.fc1 = PackedLinear(dim, 4 * dim)
        self.fc2 = PackedLinear(4 * dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        return x + self.fc2(F.gelu(self.fc1(self.norm(x))))


def trunk(dim: int, blocks: int) -> nn.Sequential:
    return nn.Sequential(*[ResidualMLP(dim) for _ in range(blocks)], nn.LayerNorm(dim))


class SSLProjection(nn.Module):
    """EfficientZero's projection (D -> P -> P -> P) and prediction head (P -> Q -> P), BatchNorm1d over rows."""

    def __init__(self, dim: int, proj: int, pred: int):
        super().__init__()
        self.projection = nn.Sequential(nn.Linear(dim, proj), nn.BatchNorm1d(proj), nn.ReLU(),
                                        nn.Linear(proj, proj), nn.BatchNorm1d(proj), nn.ReLU(),
                                        nn.Linear(proj, proj), nn.BatchNorm1d(proj))
        self.prediction = nn.Sequential(nn.Linear(proj, pred), nn.BatchNorm1d(pred), nn.ReLU(), nn.Linear(pred, proj))

    def forward(self, latent: Tensor, with_grad: bool) -> Tensor:
        """[.., D] -> [.., P]: projection + prediction head (the online branch), or the projection alone, detached.
        Every leading dim is one batch of rows for the norms."""
        rows = latent.reshape(-1, latent.shape[-1])
        out = self.prediction(self.projection(rows)) if with_grad else self.projection(rows).detach()
        return out.reshape(*latent.shape[:-1], out.shape[-1])


@dataclass
class Unroll:
    """Predictions of an unroll of K steps from s_0 = h(o_0): index k holds what is predicted at s_k."""

    policy: Policy  # logits [B, K, A], or a Gaussian [B, K, A], f(s_k)
    value_logits: Tensor  # [B, K, bins], f(s_k)
    reward_logits: Tensor  # [B, K, bins], r_k from g(s_k, a_k)
    next_latents: Tensor  # [B, K, D], s_{k+1}


def scale_gradient(x: Tensor, scale: float) -> Tensor:
    """x in the forward pass; its gradient times ``scale`` in the backward pass."""
    return x * scale + x.detach() * (1 - scale)


class MuZeroModel(TaskModel):
    def __init__(self, cfg: ModelConfig, num_tasks: int, num_actions: int, dims: TaskDims | None = None,
                 obs: ObsSpec | None = None):
        """As ``WorldModel``'s, without a horizon: the unroll's length is its actions'."""
        super().__init__(cfg, num_tasks, num_actions, dims, obs)
        d = cfg.latent_dim
        self.dynamics = trunk(d, cfg.nlayer)
        self.dynamics_head = DynamicsHead(self.num_head_sets, d, cfg.head_hidden, cfg.support_bins, latent_norm(cfg))
        self.prediction = trunk(d, 1)
        self.ssl = SSLProjection(d, cfg.ssl_proj_dim, cfg.ssl_pred_dim)

    def recurrent(self, latent: Tensor, actions: Tensor, task_ids: Tensor, groups: TaskGroups,
                  in_groups: TaskGroups | None = None) -> tuple[Tensor, Tensor]:
        """g: latents [B, D] and actions ([B] long or [B, A]) -> next latents [B, D] and reward logits [B, bins]."""
        x = latent + self.embed_actions(actions, task_ids, groups if in_groups is None else in_groups).to(latent.dtype)
        return self.dynamics_head(self.dynamics(x), groups)

    def predict(self, latent: Tensor, task_ids: Tensor, groups: TaskGroups) -> tuple[Policy, Tensor]:
        """f: latents [B, *S, D] -> policy and value logits [B, *S, bins]."""
        return self.decide(self.prediction(latent), task_ids, groups)

    def unroll(self, root: Tensor, actions: Tensor, task_ids: Tensor, groups: TaskGroups,
               dynamics_grad_scale: float = 0.5) -> Unroll:
        """K steps from root latents [B, D] under actions [B, K] (or [B, K, A]); the gradient into each
        recurrent latent is scaled by ``dynamics_grad_scale`` (MuZero's 1/2) as it enters the next step."""
        in_groups = self.input_groups(task_ids, groups)
        latent, latents, nexts, rewards = root, [], [], []
        for k in range(actions.shape[1]):
            latents.append(latent)
            latent, reward = self.recurrent(latent, actions[:, k], task_ids, groups, in_groups)
            nexts.append(latent)
            rewards.append(reward)
            latent = scale_gradient(latent, dynamics_grad_scale)
        policy, value = self.predict(torch.stack(latents, 1), task_ids, groups)  # [B, K, ..]
        return Unroll(policy, value, torch.stack(rewards, 1), torch.stack(nexts, 1))

    def num_parameters(self) -> dict[str, int]:
        """As ``WorldModel.num_parameters``; the backbone is the dynamics and prediction trunks (with the discrete
        action embedding); the SSL projection, used in training only, is counted apart (``ssl``)."""
        def count(*modules: nn.Module) -> int:
            return sum(p.numel() for m in modules for p in m.parameters())

        adapters = count(self.encoder, self.action_embedding) if self.continuous else 0
        encoder = 0 if self.continuous else count(self.encoder)
        backbone = count(self.dynamics, self.prediction) + (0 if self.continuous else count(self.action_embedding))
        heads = count(self.decision_head, self.dynamics_head)
        ssl = count(self.ssl)
        return {"encoder": encoder, "backbone": backbone, "shared": encoder + backbone, "adapters": adapters,
                "heads": heads, "heads_per_task": heads // self.num_head_sets, "ssl": ssl,
                "total": encoder + backbone + adapters + heads + ssl}

    def parameter_summary(self) -> str:
        n = self.num_parameters()
        adapters = (f", per-task input adapters {n['adapters'] / 1e6:.2f}M" if self.continuous else "")
        return (f"MuZero parameters {n['total'] / 1e6:.2f}M: shared {n['shared'] / 1e6:.2f}M (encoder "
                f"{n['encoder'] / 1e6:.2f}M, dynamics+prediction trunks {n['backbone'] / 1e6:.2f}M){adapters}, heads "
                f"{n['heads'] / 1e6:.2f}M = {self.num_head_sets} x {n['heads_per_task'] / 1e6:.2f}M, SSL projection "
                f"{n['ssl'] / 1e6:.2f}M (training only)")

