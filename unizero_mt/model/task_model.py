"""What both world models share: the representation h, the action input, the decision heads, the support.

``TaskModel`` is the base of ``WorldModel`` (UniZero) and ``MuZeroModel`` (MuZero w/ SSL). It builds,
from the suite, the parts that do not depend on how latents move through time:

* the representation network h (``model/representation.py``'s ``build_representation``): the conv
  encoder of frames [3, 64, 64], the plane encoder of MinAtar's [C, 10, 10] planes, the per-task
  ``VectorEncoder`` of padded observation vectors for DMControl; all end in the same latent
  normalization (SimNorm);
* the action input: an embedding table of discrete actions, or the per-task ``ActionEmbedding``
  of padded continuous actions;
* the per-task decision head (policy and value), and the value/reward support.

What reads the latents in between is the subclass's: a transformer over (latent, action) tokens,
or a recurrent dynamics network g(s, a).
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

from unizero_mt.config import HeadSharing, ModelConfig
from unizero_mt.model.gaussian_policy import Gaussian, GaussianDecisionHead
from unizero_mt.model.heads import DecisionHead, TaskGroups
from unizero_mt.model.latent_norm import LatentNormLayer
from unizero_mt.model.padded_inputs import ActionEmbedding, TaskDims
from unizero_mt.model.representation import ObsKind, ObsSpec, build_representation
from unizero_mt.model.support import Support
from unizero_mt.search.interface import NodeEval, SampledNodeEval

Policy = Tensor | Gaussian  # logits [.., A] (discrete) or a tanh-Gaussian over the padded action [.., A]


def latent_norm(cfg: ModelConfig) -> LatentNormLayer:
    """The normalization every latent of a model ends in (encoder and dynamics alike)."""
    return LatentNormLayer(cfg.latent_norm, cfg.simnorm_dim, cfg.simnorm_temperature)


class TaskModel(nn.Module):
    def __init__(self, cfg: ModelConfig, num_tasks: int, num_actions: int, dims: TaskDims | None = None,
                 obs: ObsSpec | None = None):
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
        self.latent_dim = cfg.latent_dim
        self.continuous = dims is not None
        self.obs = obs or (ObsSpec.frames() if dims is None else ObsSpec.vectors(dims))
        if (self.obs.kind is ObsKind.vectors) != self.continuous:
            raise ValueError(f"{self.obs.kind.value} observations with {'continuous' if dims else 'discrete'} actions")
        self.obs_shape: tuple[int, ...] = self.obs.shape
        self.num_head_sets = num_tasks if HeadSharing(cfg.heads) is HeadSharing.per_task else 1
        self.support = Support(cfg.support_bins, cfg.support_eps)
        d = cfg.latent_dim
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
        """Action inputs [B, *S, D]: discrete actions long [B, *S], or padded continuous actions [B, *S, A]
        with ``task_ids`` [B]."""
        if self.continuous:
            if task_ids is None:
                raise ValueError("a continuous-action model embeds actions per task: pass task_ids")
            return self.action_embedding(actions.float(), task_ids, self.input_groups(task_ids, groups))
        return self.action_embedding(actions)

    def node_eval(self, reward: Tensor, policy: Policy, value_logits: Tensor) -> NodeEval | SampledNodeEval:
        """What the search reads of freshly evaluated nodes: reward [R], the policy and the value's expectation."""
        value = self.support.to_scalar(value_logits)
        if isinstance(policy, Gaussian):
            return SampledNodeEval(reward=reward, policy=policy, value=value)
        return NodeEval(reward=reward, prior_logits=policy, value=value)

    def expansion_eval(self, reward_logits: Tensor, policy: Policy, value_logits: Tensor) -> NodeEval | SampledNodeEval:
        """``node_eval`` from reward logits [R, bins]: both expectations in one pass over the support."""
        reward, value = self.support.to_scalar(torch.stack([reward_logits.float(), value_logits.float()]))
        if isinstance(policy, Gaussian):
            return SampledNodeEval(reward=reward, policy=policy, value=value)
        return NodeEval(reward=reward, prior_logits=policy, value=value)

    def decide(self, h: Tensor, task_ids: Tensor, groups: TaskGroups) -> tuple[Policy, Tensor]:
        """Decision head at h [B, *S, D]: policy (logits [B, *S, A] or a Gaussian) and value logits [B, *S, bins]."""
        if self.continuous:
            return self.decision_head(h, task_ids, groups)
        return self.decision_head(h, groups)
