"""The UniZero objective (eq. 3), computed per task and averaged over tasks.

The next-latent term (``train.latent_loss``), per step, on predicted z_hat and target z of D dims:
- ``group_kl`` (default, as LightZero's UniZero with SimNorm latents): KL(z || z_hat) inside each
  group of V = ``model.simnorm_dim`` dims (each group is a distribution), averaged over the D/V
  groups; with ``model.latent_norm=softmax`` the whole latent is one group. On independent random
  SimNorm latents (N(0, 1) logits, V=8) it is about 29x ``mse`` (about 32x for nearby latents
  with near-uniform groups, 16-23x for nearby latents with sharper groups).
- ``mse``: squared error averaged over the D dims (about 0.027 on independent random SimNorm latents).
- ``l2_sum``: the paper's term as eq. 3 writes it, ||z_hat - z||^2 summed over the D dims (D x ``mse``;
  on the same latents about 3.4 at D = 128 (4.5x ``group_kl``) and 21 at the paper's D = 768 (27x)).
- ``cosine``: 1 - cos(z_hat, z) over the whole latent (about 17x ``mse`` on the same latents).
``train.latent_coef`` (10, the paper's and LightZero's weight) multiplies whichever is chosen.

The policy term of continuous-action tasks (DMControl) is the sampled policy loss, see ``sampled_policy_loss``.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from unizero_mt.config import Config, LatentLoss, LatentNorm, TrainConfig
from unizero_mt.model.gaussian_policy import Gaussian

LOSS_TERMS = ("latent", "reward", "policy", "value", "entropy")  # the terms of eq. 3; ``total`` and
# ``latent_shuffled`` (a health signal outside the total) come with them


@dataclass
class LossCoefficients:
    """The weights of eq. 3; their paper values are ``TrainConfig``'s defaults."""

    latent: float
    reward: float
    policy: float
    value: float
    entropy: float

    @staticmethod
    def from_config(tc: TrainConfig) -> "LossCoefficients":
        return LossCoefficients(tc.latent_coef, tc.reward_coef, tc.policy_coef, tc.value_coef, tc.entropy_coef)


@dataclass
class LatentLossSpec:
    """How the next-latent term compares z_hat and z: the kind and, for group_kl, the group size."""

    kind: LatentLoss
    group_size: int  # dims per distribution: model.simnorm_dim for SimNorm, latent_dim for softmax

    @staticmethod
    def from_config(cfg: Config) -> "LatentLossSpec":
        m = cfg.model
        return LatentLossSpec(LatentLoss(cfg.train.latent_loss),
                              m.latent_dim if m.latent_norm == LatentNorm.softmax else m.simnorm_dim)


LOG_FLOOR = 1e-6  # probabilities are clamped here before the log of group_kl


def latent_loss(pred: torch.Tensor, target: torch.Tensor, spec: LatentLossSpec) -> torch.Tensor:
    """Per-step next-latent loss [...] of predicted and target latents [..., D] (see the module docstring)."""
    pred, target = pred.float(), target.float()
    if spec.kind is LatentLoss.mse:
        return (pred - target).pow(2).mean(-1)
    if spec.kind is LatentLoss.l2_sum:
        return (pred - target).pow(2).sum(-1)
    if spec.kind is LatentLoss.cosine:
        return 1 - F.cosine_similarity(pred, target, dim=-1)
    p = target.unflatten(-1, (-1, spec.group_size))  # [..., D/V, V]
    q = pred.unflatten(-1, (-1, spec.group_size))
    kl = (p * (p.clamp(min=LOG_FLOOR).log() - q.clamp(min=LOG_FLOOR).log())).sum(-1)  # [..., D/V]
    return kl.mean(-1)


@dataclass
class LossInputs:
    """Everything the loss needs, for B windows of H steps (rows of one task contiguous or not)."""

    next_latents: torch.Tensor  # [B, H, D] predicted z_{k+1}
    target_latents: torch.Tensor  # [B, H, D] target-encoder z_{k+1}
    reward_logits: torch.Tensor  # [B, H, K]
    reward_target: torch.Tensor  # [B, H, K] two-hot
    policy_logits: torch.Tensor | None  # [B, H, A]; None for continuous actions (``policy``)
    policy_target: torch.Tensor  # [B, H, A] MCTS visit distribution ([B, H, K] over root_actions if continuous)
    value_logits: torch.Tensor  # [B, H, K]
    value_target: torch.Tensor  # [B, H, K] two-hot of the n-step target
    step_mask: torch.Tensor  # [B, H] bool
    latent_mask: torch.Tensor  # [B, H] bool
    value_mask: torch.Tensor  # [B, H] bool
    legal: torch.Tensor  # [B, A] bool, the task's action set (continuous: its dims of the padded action)
    task_ids: torch.Tensor  # [B] long


@dataclass
class SampledLossInputs(LossInputs):
    """The inputs of continuous-action tasks: ``policy_logits`` is None, ``policy_target`` is [B, H, K]."""

    policy: Gaussian  # [B, H, A] the model's policy at each step
    root_actions: torch.Tensor  # [B, H, K, A] the K actions sampled at each step's root


def _soft_ce(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return -(target * F.log_softmax(logits.float(), dim=-1)).sum(-1)


def _per_task_mean(values: torch.Tensor, mask: torch.Tensor, task_ids: torch.Tensor, num_tasks: int) -> torch.Tensor:
    """Masked mean of [B, H] values within each task -> [T], one scatter for all tasks."""
    m = mask.float()
    sums = torch.zeros(num_tasks, device=values.device).index_add_(0, task_ids, (values * m).sum(1))
    counts = torch.zeros(num_tasks, device=values.device).index_add_(0, task_ids, m.sum(1))
    return sums / counts.clamp(min=1.0)


def sampled_policy_loss(policy: Gaussian, root_actions: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Sampled MuZero's policy loss per step [...]: -sum_i pi_hat(a_i) log pi_theta(a_i) over the K root samples.

    policy [..., A], root_actions [..., K, A], target [..., K] (the root's normalized visit counts). The paper's
    appendix writes it as KL(pi_hat_beta || pi_theta) up to a constant. The sampled-policy-iteration correction
    is in the search: the samples come from beta = pi, so PUCT scores them with the prior (beta_hat / beta) * pi
    = beta_hat, 1/K per distinct sample (``search.sampled.merge_duplicates``); their visit distribution is then
    an improvement of pi on the samples' support, and this cross-entropy projects pi_theta onto it, as in
    Sampled MuZero.
    """
    return policy.cross_entropy(root_actions, target)


def shuffled(target: torch.Tensor) -> torch.Tensor:
    """Each row's target replaced by the previous row's ([B, ...], rolled by one row): the control of
    ``latent_shuffled``. A latent loss that is as low against it as against the true target has collapsed."""
    return target.roll(1, dims=0)


def value_errors(values: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor, task_ids: torch.Tensor,
                 num_tasks: int) -> dict[str, torch.Tensor]:
    """Health terms outside the total: the value head's mean |v - G| against its n-step targets G ([B, H] each),
    and against another row's targets (``shuffled``), per task [T]. A value head that learned nothing of its
    own row's returns is as far from both."""
    values, targets = values.detach().float(), targets.float()
    return {"value_error": _per_task_mean((values - targets).abs(), mask, task_ids, num_tasks),
            "value_error_shuffled": _per_task_mean((values - shuffled(targets)).abs(), mask & shuffled(mask),
                                                   task_ids, num_tasks)}


def unizero_loss(x: LossInputs, coef: LossCoefficients, latent_spec: LatentLossSpec, num_tasks: int,
                 latent_steps: torch.Tensor | None = None, latent_steps_shuffled: torch.Tensor | None = None
                 ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Total loss (mean over tasks of each task's eq. 3) and the per-task terms, each [T].

    The latent term is ``latent_loss``; the policy entropy is taken over the task's legal actions
    and enters with a negative sign (it is maximized). Continuous actions (``SampledLossInputs``): the policy
    term is ``sampled_policy_loss`` and the entropy the Gaussian's over the task's action dims.
    ``latent_steps`` [B, H]: a latent term per step computed by the caller (MuZero's SSL loss), in place of
    ``latent_loss`` of ``next_latents`` and ``target_latents``; ``latent_steps_shuffled`` [B, H] is the same
    against ``shuffled`` targets.

    ``latent_shuffled``, a health signal outside the total, is the latent term against another row's target
    (``shuffled``), over the steps where both rows have one: its gap above ``latent`` says the prediction
    depends on its own target.
    """
    if latent_steps is None:
        latent = latent_loss(x.next_latents, x.target_latents, latent_spec)
        with torch.no_grad():
            latent_steps_shuffled = latent_loss(x.next_latents, shuffled(x.target_latents), latent_spec)
    else:
        latent = latent_steps
        if latent_steps_shuffled is None:
            raise ValueError("latent_steps needs latent_steps_shuffled, the same term against shuffled targets")
    reward = _soft_ce(x.reward_logits, x.reward_target)
    if isinstance(x, SampledLossInputs):
        policy = sampled_policy_loss(x.policy, x.root_actions.float(), x.policy_target.float())
        entropy = x.policy.entropy()
    else:
        if x.policy_logits is None:
            raise ValueError("LossInputs needs policy_logits (discrete) or policy (continuous)")
        policy_logits = x.policy_logits.float().masked_fill(~x.legal[:, None, :], float("-inf"))
        log_p = F.log_softmax(policy_logits, dim=-1)
        policy = -(x.policy_target * log_p.nan_to_num(neginf=0.0)).sum(-1)
        entropy = -(log_p.exp() * log_p.nan_to_num(neginf=0.0)).sum(-1)
    value = _soft_ce(x.value_logits, x.value_target)
    terms = {
        "latent": _per_task_mean(latent, x.latent_mask, x.task_ids, num_tasks),
        "reward": _per_task_mean(reward, x.step_mask, x.task_ids, num_tasks),
        "policy": _per_task_mean(policy, x.step_mask, x.task_ids, num_tasks),
        "value": _per_task_mean(value, x.value_mask, x.task_ids, num_tasks),
        "entropy": _per_task_mean(entropy, x.step_mask, x.task_ids, num_tasks),
        "latent_shuffled": _per_task_mean(latent_steps_shuffled.detach(), x.latent_mask & shuffled(x.latent_mask),
                                          x.task_ids, num_tasks),
    }
    per_task = (coef.latent * terms["latent"] + coef.reward * terms["reward"] + coef.policy * terms["policy"]
                + coef.value * terms["value"] - coef.entropy * terms["entropy"])
    terms["total"] = per_task
    return per_task.mean(), terms
