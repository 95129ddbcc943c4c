"""What both world models share: the representation h, the action input, the decision heads, the support.

``TaskModel`` is the base of ``WorldModel`` (UniZero) and ``MuZeroModel`` (MuZero w/ SSL). It builds,
from the suite, the parts that do not depend on how latents move through time:

* the representation network h (``representation``): the conv encoder of frames [3, 64, 64] for
  discrete suites, the per-task ``VectorEncoder`` of padded observation vectors for DMControl;
  both end in the same latent normalization (SimNorm);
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
from unizero_mt.model.encoder import FRAME_SHAPE, Encoder
from unizero_mt.model.gaussian_policy import Gaussian, GaussianDecisionHead
from unizero_mt.model.heads import DecisionHead, TaskGroups
from unizero_mt.model.latent_norm import LatentNormLayer
from unizero_mt.model.padded_inputs import ActionEmbedding, TaskDims, VectorEncoder
from unizero_mt.model.support import Support

Policy = Tensor | Gaussian  # logits [.., A] (discrete) or a tanh-Gaussian over the padded action [.., A]


def latent_norm(cfg: ModelConfig) -> LatentNormLayer:
    """The normalization every latent of a model ends in (encoder and dynamics alike)."""
    return LatentNormLayer(cfg.latent_norm, cfg.simnorm_dim, cfg.simnorm_temperature)


def representation(cfg: ModelConfig, dims: TaskDims | None) -> nn.Module:
    """The representation network h of a suite: frames -> latent (``dims`` None), or padded vectors -> latent."""
    if dims is None:
        return Encoder(cfg)
    return VectorEncoder(dims, cfg.head_hidden, cfg.latent_dim, latent_norm(cfg))


class TaskModel(nn.Module):
    def __init__(self, cfg: ModelConfig, num_tasks: int, num_actions: int, dims: TaskDims | None = None):
        """``dims``: the observation and action sizes of continuous-action vector tasks (then ``num_actions``
        must be ``dims.action_size``); None for discrete actions on frames."""
        super().__init__()
        if dims is not None and (dims.num_tasks != num_tasks or dims.action_size != num_actions):
            raise ValueError(f"TaskDims of {dims.num_tasks} tasks x {dims.action_size} action dims for a model of "
                             f"{num_tasks} tasks x {num_actions} actions")
        self.cfg = cfg
        self.num_tasks = num_tasks
        self.num_actions = num_actions  # discrete: actions; continuous: the padded action size A
        self.latent_dim = cfg.latent_dim
        self.continuous = dims is not None
        self.obs_shape: tuple[int, ...] = FRAME_SHAPE if dims is None else (dims.obs_size,)
        self.num_head_sets = num_tasks if HeadSharing(cfg.heads) is HeadSharing.per_task else 1
        self.support = Support(cfg.support_bins, cfg.support_eps)
        d = cfg.latent_dim
        self.encoder = representation(cfg, dims)
        self.action_embedding: nn.Module
        self.decision_head: nn.Module
        if dims is None:
            self.action_embedding = nn.Embedding(num_actions, d)
            nn.init.normal_(self.action_embedding.weight, mean=0.0, std=0.02)
            self.decision_head = DecisionHead(self.num_head_sets, d, cfg.head_hidden, num_actions, cfg.support_bins)
        else:
            self.action_embedding = ActionEmbedding(dims, d)
            self.decision_head = GaussianDecisionHead(self.num_head_sets, d, cfg.head_hidden, dims.action_mask,
                                                      cfg.support_bins)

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

        Discrete suites: uint8 frames [N, *S, 3, 64, 64] -> [N, *S, D]. Continuous suites: padded float vectors
        [B, *S, O] with ``task_ids`` [B] (and optionally their ``task_groups``) -> [B, *S, D].
        """
        if self.continuous:
            if task_ids is None:
                raise ValueError("a continuous-action model encodes observation vectors per task: pass task_ids")
            return self.encoder(obs.float(), task_ids, self.input_groups(task_ids, groups)).float()
        lead = obs.shape[:-3]
        return self.encoder(obs.reshape(-1, *obs.shape[-3:])).float().view(*lead, -1)

    def embed_actions(self, actions: Tensor, task_ids: Tensor | None = None,
                      groups: TaskGroups | None = None) -> Tensor:
        """Action inputs [B, *S, D]: discrete actions long [B, *S], or padded continuous actions [B, *S, A]
        with ``task_ids`` [B]."""
        if self.continuous:
            if task_ids is None:
                raise ValueError("a continuous-action model embeds actions per task: pass task_ids")
            return self.action_embedding(actions.float(), task_ids, self.input_groups(task_ids, groups))
        return self.action_embedding(actions)

    def decide(self, h: Tensor, task_ids: Tensor, groups: TaskGroups) -> tuple[Policy, Tensor]:
        """Decision head at h [B, *S, D]: policy (logits [B, *S, A] or a Gaussian) and value logits [B, *S, bins]."""
        if self.continuous:
            return self.decision_head(h, task_ids, groups)
        return self.decision_head(h, groups)
