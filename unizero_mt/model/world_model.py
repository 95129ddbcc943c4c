"""The multitask UniZero world model (paper section 3.2, appendix B.2).

Shared encoder and transformer backbone; per-task decision and dynamics heads. A time step is
two tokens, the latent state z_t and the action a_t, at rotary positions 2t and 2t + 1:

    z_0, a_0, z_1, a_1, ..., z_{L-1}, a_{L-1}    (causal; a token sees its own and the H - 1 previous steps)

The decision head reads the state tokens (policy p_t, value v_t given z<=t, a<t), the dynamics
head reads the action tokens (next latent z_{t+1} and reward r_t given z<=t, a<=t).

Two kinds of task suites share this class (a suite is one kind, ``registry.check_games``):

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

from unizero_mt.config import HeadSharing, ModelConfig
from unizero_mt.model.gaussian_policy import Gaussian, GaussianDecisionHead
from unizero_mt.model.heads import DecisionHead, DynamicsHead, TaskGroups
from unizero_mt.model.latent_norm import LatentNormLayer
from unizero_mt.model.padded_inputs import ActionEmbedding, TaskDims
from unizero_mt.model.representation import ObsKind, ObsSpec, build_representation
from unizero_mt.model.support import Support
from unizero_mt.model.transformer import Transformer
from unizero_mt.profiling import StageTimer, stage


Policy = Tensor | Gaussian  # logits [.., A] (discrete) or a tanh-Gaussian over the padded action [.., A]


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


class WorldModel(nn.Module):
    def __init__(self, cfg: ModelConfig, num_tasks: int, num_actions: int, horizon: int,
                 dims: TaskDims | None = None, obs: ObsSpec | None = None):
        """``dims``: the observation and action sizes of continuous-action vector tasks (then ``num_actions``
        must be ``dims.action_size``); None for discrete actions. ``obs``: the suite's observations (default:
        frames, or the vectors of ``dims``)."""
        super().__init__()
        if dims is not None and (dims.num_tasks != num_tasks or dims.action_size != num_actions):
            raise ValueError(f"TaskDims of {dims.num_tasks} tasks x {dims.action_size} action dims for a model of "
                             f"{num_tasks} tasks x {num_actions} actions")
        self.cfg = cfg
        self.num_tasks = num_tasks
        self.num_actions = num_actions  # discrete: actions; continuous: the padded action size A
        self.horizon = horizon
        self.latent_dim = cfg.latent_dim
        self.continuous = dims is not None
        self.obs = obs or (ObsSpec.frames() if dims is None else ObsSpec.vectors(dims))
        if (self.obs.kind is ObsKind.vectors) != self.continuous:
            raise ValueError(f"{self.obs.kind.value} observations with {'continuous' if dims else 'discrete'} actions")
        self.obs_shape: tuple[int, ...] = self.obs.shape
        self.num_head_sets = num_tasks if HeadSharing(cfg.heads) is HeadSharing.per_task else 1
        self.support = Support(cfg.support_bins, cfg.support_eps)
        d = cfg.latent_dim

        def latent_norm() -> LatentNormLayer:
            return LatentNormLayer(cfg.latent_norm, cfg.simnorm_dim, cfg.simnorm_temperature)

        self.encoder = build_representation(cfg, self.obs)
        self.action_embedding: nn.Module
        self.decision_head: nn.Module
        if dims is None:
            self.action_embedding = nn.Embedding(num_actions, d)
            nn.init.normal_(self.action_embedding.weight, mean=0.0, std=0.02)
            self.decision_head = DecisionHead(self.num_head_sets, d, cfg.head_hidden, num_actions, cfg.support_bins)
        else:
            self.action_embedding = ActionEmbedding(dims, d)
            self.decision_head = GaussianDecisionHead(self.num_head_sets, d, cfg.head_hidden, dims.action_mask,
                                                      cfg.support_bins, cfg.policy_log_std_min)
        # Attention window: the H steps of a training sequence, so no token ever sees more.
        self.transformer = Transformer(d, cfg.nlayer, cfg.nhead, cfg.dropout, window_steps=horizon)
        self.dynamics_head = DynamicsHead(self.num_head_sets, d, cfg.head_hidden, cfg.support_bins, latent_norm())
        self.timer: StageTimer | None = None  # benchmarks install one: encoder, transformer, heads of a forward

    def task_groups(self, task_ids: Tensor, capacity: int | None = None) -> TaskGroups:
        """The head packing for task ids [B]; with shared heads every task uses set 0.

        ``capacity``: the largest number of rows of one task, if known on the host (no device read).
        """
        head_ids = task_ids if self.num_head_sets > 1 else torch.zeros_like(task_ids)
        return TaskGroups(head_ids, self.num_head_sets, capacity)

    def input_groups(self, task_ids: Tensor, groups: TaskGroups | None) -> TaskGroups:
        """The per-task packing of rows [B] for the input adapters of a continuous model: ``groups`` itself when the
        heads are per task (and for a discrete model, which has no per-task inputs); else built here (a device read)."""
        if groups is not None and (groups.num_sets == self.num_tasks or not self.continuous):
            return groups
        return TaskGroups(task_ids, self.num_tasks) if self.continuous else self.task_groups(task_ids)

    def encode(self, obs: Tensor, task_ids: Tensor | None = None, groups: TaskGroups | None = None) -> Tensor:
        """Observations -> normalized latents (float32), any leading dims after the batch dim.

        uint8 frames [N, *S, 3, 64, 64], uint8 planes [B, *S, C, 10, 10] or padded float vectors [B, *S, O]
        -> [B, *S, D]. Planes and vectors are masked per task: they need ``task_ids`` [B] (and, for vectors,
        optionally their ``task_groups``).
        """
        if self.obs.per_task and task_ids is None:
            raise ValueError(f"{self.obs.kind.value} are encoded per task: pass task_ids")
        if self.obs.kind is ObsKind.vectors:
            groups = self.input_groups(task_ids, groups)
        return self.encoder(obs, task_ids, groups).float()

    def embed_actions(self, actions: Tensor, task_ids: Tensor | None = None,
                      groups: TaskGroups | None = None) -> Tensor:
        """Action tokens [B, *S, D]: discrete actions long [B, *S], or padded continuous actions [B, *S, A]
        with ``task_ids`` [B]."""
        if self.continuous:
            if task_ids is None:
                raise ValueError("a continuous-action model embeds actions per task: pass task_ids")
            return self.action_embedding(actions.float(), task_ids, self.input_groups(task_ids, groups))
        return self.action_embedding(actions)

    def decide(self, h: Tensor, task_ids: Tensor, groups: TaskGroups) -> tuple[Policy, Tensor]:
        """Decision head at state-token outputs h [B, *S, D]: policy (logits [B, *S, A] or a Gaussian) and
        value logits [B, *S, bins]."""
        if self.continuous:
            return self.decision_head(h, task_ids, groups)
        return self.decision_head(h, groups)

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
