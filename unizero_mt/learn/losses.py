"""The UniZero objective (eq. 3), computed per task and averaged over tasks."""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from unizero_mt.config import TrainConfig

LOSS_TERMS = ("latent", "reward", "policy", "value", "entropy")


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
class LossInputs:
    """Everything the loss needs, for B windows of H steps (rows of one task contiguous or not)."""

    next_latents: torch.Tensor  # [B, H, D] predicted z_{k+1}
    target_latents: torch.Tensor  # [B, H, D] target-encoder z_{k+1}
    reward_logits: torch.Tensor  # [B, H, K]
    reward_target: torch.Tensor  # [B, H, K] two-hot
    policy_logits: torch.Tensor  # [B, H, A]
    policy_target: torch.Tensor  # [B, H, A] MCTS visit distribution
    value_logits: torch.Tensor  # [B, H, K]
    value_target: torch.Tensor  # [B, H, K] two-hot of the n-step target
    step_mask: torch.Tensor  # [B, H] bool
    latent_mask: torch.Tensor  # [B, H] bool
    value_mask: torch.Tensor  # [B, H] bool
    legal: torch.Tensor  # [B, A] bool, the task's action set
    task_ids: torch.Tensor  # [B] long


def _soft_ce(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return -(target * F.log_softmax(logits.float(), dim=-1)).sum(-1)


def _per_task_mean(values: torch.Tensor, mask: torch.Tensor, task_ids: torch.Tensor, num_tasks: int) -> torch.Tensor:
    """Masked mean of [B, H] values within each task -> [T], one scatter for all tasks."""
    m = mask.float()
    sums = torch.zeros(num_tasks, device=values.device).index_add_(0, task_ids, (values * m).sum(1))
    counts = torch.zeros(num_tasks, device=values.device).index_add_(0, task_ids, m.sum(1))
    return sums / counts.clamp(min=1.0)


def unizero_loss(x: LossInputs, coef: LossCoefficients, num_tasks: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Total loss (mean over tasks of each task's eq. 3) and the per-task terms, each [T].

    The latent term is the mean squared error over the latent dimensions; the policy entropy is
    taken over the task's legal actions and enters with a negative sign (it is maximized).
    """
    latent = (x.next_latents.float() - x.target_latents.float()).pow(2).mean(-1)
    reward = _soft_ce(x.reward_logits, x.reward_target)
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
    }
    per_task = (coef.latent * terms["latent"] + coef.reward * terms["reward"] + coef.policy * terms["policy"]
                + coef.value * terms["value"] - coef.entropy * terms["entropy"])
    terms["total"] = per_task
    return per_task.mean(), terms
