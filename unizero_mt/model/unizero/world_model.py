"""The multitask UniZero world model (paper section 3.2, appendix B.2).

Shared encoder and transformer backbone; per-task decision and dynamics heads. The encoder, the action
input and the decision head come from ``TaskModel``, which MuZero's model shares. A time step is
two tokens, the latent state z_t and the action a_t, at rotary positions 2t and 2t + 1:

    z_0, a_0, z_1, a_1, ..., z_{L-1}, a_{L-1}    (causal; a token sees its own and the H - 1 previous steps)

The decision head reads the state tokens (policy p_t, value v_t given z<=t, a<t), the dynamics
head reads the action tokens (next latent z_{t+1} and reward r_t given z<=t, a<=t).

Two kinds of task suites share this class (a suite is one kind, ``config.validate``):

* discrete actions on frames (Atari) or MinAtar's [C, 10, 10] planes: the suite's encoder
  (``model/representation.py``), an action embedding table and policy logits over the padded action set;
* continuous actions on observation vectors (DMControl), when built with ``TaskDims``: a per-task
  MLP from the zero-padded observation [O] into the same SimNorm latent (``VectorEncoder``), a
  per-task linear embedding of the padded action [A] with its mask (``ActionEmbedding``), and the
  tanh-Gaussian policy head (``GaussianDecisionHead``) in place of the logits. The transformer, the
  dynamics head and the value head are the same.

The input adapters are always per task; with ``model.heads=shared`` their packing differs from the
heads' (one set), and is then built per call from the task ids.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from unizero_mt.config import ModelConfig
from unizero_mt.model.gaussian_policy import Gaussian
from unizero_mt.model.heads import DynamicsHead, TaskGroups
from unizero_mt.model.padded_inputs import TaskDims
from unizero_mt.model.representation import ObsSpec
from unizero_mt.model.task_model import Policy, TaskModel, latent_norm
from unizero_mt.model.unizero.transformer import Transformer
from unizero_mt.profiling import StageTimer, stage

__all__ = ["ContinuousWorldModelOutput", "Policy", "WorldModel", "WorldModelOutput"]


@dataclass
class WorldModelOutput:
    latents: Tensor  # [B, L, D] latents z_t the sequence was built from
    policy_logits: Tensor | None  # [B, L, A] decision head at state tokens; None for continuous actions
    value_logits: Tensor  # [B, L, bins]
    reward_logits: Tensor  # [B, L, bins] dynamics head at action tokens: r_t
    next_latents: Tensor  # [B, L, D] predicted z_{t+1}, latent-normalized


@dataclass
class ContinuousWorldModelOutput(WorldModelOutput):
    """The output of a continuous-action model: ``policy_logits`` is None, the policy is a Gaussian."""

    policy: Gaussian  # [B, L, A] the tanh-Gaussian policy at state tokens


class WorldModel(TaskModel):
    def __init__(self, cfg: ModelConfig, num_tasks: int, num_actions: int, horizon: int,
                 dims: TaskDims | None = None, obs: ObsSpec | None = None):
        """``dims``: the observation and action sizes of continuous-action vector tasks (then ``num_actions``
        must be ``dims.action_size``); None for discrete actions. ``obs``: the suite's observations (default:
        frames, or the vectors of ``dims``)."""
        super().__init__(cfg, num_tasks, num_actions, dims, obs)
        self.horizon = horizon
        d = cfg.latent_dim
        # Attention window: the H steps of a training sequence, so no token ever sees more.
        self.transformer = Transformer(d, cfg.nlayer, cfg.nhead, cfg.dropout, window_steps=horizon)
        self.dynamics_head = DynamicsHead(self.num_head_sets, d, cfg.head_hidden, cfg.support_bins, latent_norm(cfg))
        self.timer: StageTimer | None = None  # benchmarks install one: encoder, transformer, heads of a forward

    def _interleave(self, latents: Tensor, actions: Tensor, task_ids: Tensor | None = None,
                    groups: TaskGroups | None = None) -> Tensor:
        """latents [B, L, D], actions [B, L] (or [B, L, A]) -> tokens z_0, a_0, ... [B, 2L, D], without positions."""
        b, length, d = latents.shape
        tokens = self.embed_actions(actions, task_ids, groups).to(latents.dtype)
        return torch.stack([latents, tokens], dim=2).reshape(b, 2 * length, d)

    def forward(self, frames: Tensor, actions: Tensor, task_ids: Tensor,
                groups: TaskGroups | None = None) -> WorldModelOutput:
        """Training pass: observations (uint8 frames [B, L, 3, 64, 64] or planes [B, L, C, 10, 10], or padded
        vectors [B, L, O] for a continuous suite), actions (long [B, L], or padded float [B, L, A]), task_ids long [B].

        ``groups``: ``task_groups(task_ids)`` if the caller already has it.
        """
        groups = self.task_groups(task_ids) if groups is None else groups
        with stage(self.timer, "encoder"):
            latents = self.encode(frames, task_ids, groups)  # [B, L, D]
        return self.forward_latents(latents, actions, task_ids, groups)

    def forward_latents(self, latents: Tensor, actions: Tensor, task_ids: Tensor,
                        groups: TaskGroups | None = None) -> WorldModelOutput:
        """The same pass from given latents [B, L, D] (e.g. predicted ones along a search path).

        Any length works: past the horizon every token attends over its own and the H - 1 previous
        steps only, which is what a search path of that length computes (its tested reference).
        """
        groups = self.task_groups(task_ids) if groups is None else groups
        with stage(self.timer, "transformer"):
            x = self._interleave(latents, actions, task_ids, groups)  # [B, 2L, D]
            h = self.transformer(x, torch.arange(x.shape[1], device=x.device))  # [B, 2L, D]
        with stage(self.timer, "heads"):
            policy, value_logits = self.decide(h[:, 0::2], task_ids, groups)
            next_latents, reward_logits = self.dynamics_head(h[:, 1::2], groups)
        if isinstance(policy, Gaussian):
            return ContinuousWorldModelOutput(latents, None, value_logits, reward_logits, next_latents, policy)
        return WorldModelOutput(latents, policy, value_logits, reward_logits, next_latents)

    def forward_values(self, latents: Tensor, actions: Tensor, task_ids: Tensor,
                       groups: TaskGroups | None = None) -> Tensor:
        """Value logits [B, L, bins] of ``forward_latents`` alone (the learner's bootstrap values): the
        dynamics head, whose outputs a bootstrap never reads, is not run."""
        groups = self.task_groups(task_ids) if groups is None else groups
        x = self._interleave(latents, actions, task_ids, groups)  # [B, 2L, D]
        h = self.transformer(x, torch.arange(x.shape[1], device=x.device))  # [B, 2L, D]
        return self.decide(h[:, 0::2], task_ids, groups)[1]

    def num_parameters(self) -> dict[str, int]:
        """Parameter counts: shared trunk (encoder + backbone with embeddings), per-task input adapters (the
        observation MLP and action embedding of a continuous model; 0 otherwise) and heads."""
        def count(*modules: nn.Module) -> int:
            return sum(p.numel() for m in modules for p in m.parameters())

        adapters = count(self.encoder, self.action_embedding) if self.continuous else 0
        encoder = 0 if self.continuous else count(self.encoder)
        backbone = count(self.transformer) + (0 if self.continuous else count(self.action_embedding))
        heads = count(self.decision_head, self.dynamics_head)
        return {"encoder": encoder, "backbone": backbone, "shared": encoder + backbone, "adapters": adapters,
                "heads": heads, "heads_per_task": heads // self.num_head_sets,
                "total": encoder + backbone + adapters + heads}

    def parameter_summary(self) -> str:
        """One line for logs, e.g. at train start."""
        n = self.num_parameters()
        adapters = (f", per-task input adapters {n['adapters'] / 1e6:.2f}M = {self.num_tasks} x "
                    f"{n['adapters'] / self.num_tasks / 1e6:.2f}M" if self.continuous else "")
        return (f"parameters {n['total'] / 1e6:.2f}M: shared {n['shared'] / 1e6:.2f}M (encoder "
                f"{n['encoder'] / 1e6:.2f}M, backbone {n['backbone'] / 1e6:.2f}M){adapters}, heads "
                f"{n['heads'] / 1e6:.2f}M = {self.num_head_sets} x {n['heads_per_task'] / 1e6:.2f}M")
