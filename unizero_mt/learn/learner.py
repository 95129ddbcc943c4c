"""One world-model update: targets from the target model, the averaged multitask loss, AdamW, EMA; and the
periodic buffer reanalyze."""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from unizero_mt.config import Config, TargetUpdate, TaskLossReduction
from unizero_mt.data.replay import TaskReplay, Windows
from unizero_mt.learn.losses import (LatentLossSpec, LossCoefficients, LossInputs, SampledLossInputs, unizero_loss,
                                     value_errors)
from unizero_mt.learn.optimizer import LrSchedule, make_optimizer, set_lr
from unizero_mt.learn.reanalyze import reanalyze_buffer
from unizero_mt.learn.targets import n_step_value_targets, step_masks
from unizero_mt.model.heads import TaskGroups
from unizero_mt.model.unizero.world_model import ContinuousWorldModelOutput, WorldModel
from unizero_mt.precision import autocast, uses_bf16
from unizero_mt.profiling import StageTimer, stage


@dataclass
class DeviceWindows:
    """``Windows`` moved to the model's device (frames stay uint8 until the encoder)."""

    frames: torch.Tensor  # [B, W, 3, 64, 64] uint8, or [B, W, O] float (continuous tasks)
    actions: torch.Tensor  # [B, W] long
    action_vectors: torch.Tensor  # [B, W, A] float (A = 0 for discrete tasks)
    root_actions: torch.Tensor  # [B, W, K, A] float
    rewards: torch.Tensor  # [B, W] float
    terminal: torch.Tensor  # [B, W] bool
    has_action: torch.Tensor  # [B, W] bool
    same_episode: torch.Tensor  # [B, W] bool
    policy: torch.Tensor  # [B, W, A] float ([B, W, K] over root_actions if continuous)
    task_ids: torch.Tensor  # [B] long

    def model_actions(self, continuous: bool) -> torch.Tensor:
        """The actions the model embeds: [B, W] long, or [B, W, A] float for a continuous model."""
        return self.action_vectors if continuous else self.actions


@dataclass
class UpdateResult:
    """One update's outcome, read on the host once per update."""

    skipped: bool  # the loss or gradient was non-finite: no optimizer step
    loss: float  # mean loss over this process's tasks
    grad_norm: float  # before clipping; nan when skipped
    terms: dict[str, np.ndarray]  # loss term name -> [T_own] per-task values


def to_device(w: Windows, device: torch.device) -> DeviceWindows:
    pin = device.type == "cuda"

    def move(array: np.ndarray) -> torch.Tensor:
        t = torch.from_numpy(np.ascontiguousarray(array))
        return (t.pin_memory() if pin else t).to(device, non_blocking=pin)

    return DeviceWindows(move(w.frames), move(w.actions), move(w.action_vectors), move(w.root_actions),
                         move(w.rewards), move(w.terminal), move(w.has_action), move(w.same_episode), move(w.policy),
                         move(w.task_ids))


class Learner:
    """Owns the optimizer and the target model; ``update`` does one gradient step on a balanced batch."""

    def __init__(self, model: WorldModel, cfg: Config, legal: torch.Tensor, own_tasks: list[int] | None = None,
                 grad_sync: Callable[[], None] | None = None):
        """``own_tasks``: the tasks whose windows this process trains on (all by default); the loss is
        their sum over the number of all tasks, so that summing it over processes that split the
        tasks gives the mean over all tasks (their plain sum with ``train.task_loss_reduction=sum``).
        ``grad_sync`` runs after backward (the gradients' sum
        over processes)."""
        self.model = model
        self.own_tasks = torch.tensor(list(range(legal.shape[0])) if own_tasks is None else own_tasks,
                                      device=legal.device)
        self.grad_sync = grad_sync
        self.cfg = cfg
        self.train_cfg = cfg.train
        self.legal = legal  # [T, A] bool
        self.num_tasks = legal.shape[0]
        self.device = legal.device
        self.target_mode = TargetUpdate(cfg.train.target)
        self.target = model if self.target_mode is TargetUpdate.none else copy.deepcopy(model)
        # The target keeps requires_grad though it only runs under no_grad: autocast caches the bf16 copy of a
        # weight that requires grad, so a whole reanalyze (one autocast region) casts each weight once, not per call.
        self.optimizer = make_optimizer(model, cfg.train)
        self.lr_at = LrSchedule.from_config(cfg.train)
        self.coef = LossCoefficients.from_config(cfg.train)
        self.latent_spec = LatentLossSpec.from_config(cfg)
        # mean over all tasks (summed over processes that split them), or their sum
        mean = TaskLossReduction(cfg.train.task_loss_reduction) is TaskLossReduction.mean
        self.task_loss_scale = 1.0 / self.num_tasks if mean else 1.0
        self.updates = 0  # optimizer steps taken
        self.skipped = 0  # non-finite updates, all told
        self.skipped_in_a_row = 0  # since the last finite one: the divergence test
        self.phases = 0  # collect phases so far (calls of maybe_reanalyze): the reanalyze schedule
        self.bf16 = uses_bf16(self.device, cfg.train.precision)
        self.timer: StageTimer | None = None  # benchmarks install one (``install_timer``) to split an update's time

    def install_timer(self, timer: StageTimer | None) -> None:
        """Time the update's stages, the online model's encoder, transformer and heads among them (the target
        pass is one stage, ``targets``)."""
        self.timer = self.model.timer = timer

    def _autocast(self):
        return autocast(self.device, self.bf16)

    @torch.no_grad()
    def _targets(self, w: DeviceWindows, groups: TaskGroups) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Target latents [B, H, D], n-step values [B, H] and their mask, from the target model."""
        h, n = self.train_cfg.horizon, self.train_cfg.td_steps
        self.target.eval()
        with self._autocast():
            actions = w.model_actions(self.target.continuous)
            if self.train_cfg.bootstrap_from_window_start:  # rows 0..H+n-1: each value sees its last H steps
                encoded = self.target.encode(w.frames[:, :h + n], w.task_ids, groups)
                target_latents = encoded[:, 1:h + 1]  # rows 1..H
                value_logits = self.target.forward_values(encoded, actions[:, :h + n], w.task_ids, groups)[:, n:]
            else:  # rows n..n+H-1 only
                encoded = self.target.encode(w.frames[:, 1:h + n], w.task_ids, groups)  # rows 1..H+n-1, each once
                target_latents = encoded[:, :h]  # rows 1..H
                value_logits = self.target.forward_values(encoded[:, n - 1:n - 1 + h], actions[:, n:n + h],
                                                          w.task_ids, groups)
        bootstrap = self.target.support.to_scalar(value_logits.float())  # [B, H]
        values, value_mask = n_step_value_targets(w.rewards, w.terminal, w.has_action, w.same_episode, bootstrap,
                                                  n, self.cfg.search.discount, h)
        return target_latents.float(), values, value_mask

    def _terms(self, w: DeviceWindows, groups: TaskGroups) -> dict[str, torch.Tensor]:
        """The targets and the forward pass of eq. 3: the per-task loss terms, each [T], ``total`` among them."""
        h, t = self.train_cfg.horizon, self.timer
        with stage(t, "targets"):
            target_latents, values, value_mask = self._targets(w, groups)
        self.model.train()
        continuous = self.model.continuous
        with self._autocast():  # stages encoder, transformer, heads (``WorldModel.timer``)
            out = self.model(w.frames[:, :h], w.model_actions(continuous)[:, :h], w.task_ids, groups)
        with stage(t, "loss"):
            masks = step_masks(w.has_action, w.same_episode, h)
            support = self.model.support
            common = dict(
                next_latents=out.next_latents, target_latents=target_latents,
                reward_logits=out.reward_logits, reward_target=support.two_hot(w.rewards[:, :h]),
                policy_logits=out.policy_logits, policy_target=w.policy[:, :h],
                value_logits=out.value_logits, value_target=support.two_hot(values),
                step_mask=masks.step, latent_mask=masks.latent, value_mask=value_mask,
                legal=self.legal[w.task_ids], task_ids=w.task_ids)
            inputs = (SampledLossInputs(**common, policy=out.policy, root_actions=w.root_actions[:, :h])
                      if isinstance(out, ContinuousWorldModelOutput) else LossInputs(**common))
            terms = unizero_loss(inputs, self.coef, self.latent_spec, self.num_tasks)[1]
            predicted = support.to_scalar(out.value_logits.detach().float())
            return {**terms, **value_errors(predicted, values, value_mask, w.task_ids, self.num_tasks)}

    def update(self, windows: Windows) -> UpdateResult:
        """One step on a balanced batch. A non-finite loss or gradient skips the optimizer step."""
        t = self.timer
        with stage(t, "to_device"):
            w = to_device(windows, self.device)
            # Head packing sized from the host's task ids: no device read.
            groups = self.model.task_groups(w.task_ids, int(np.bincount(windows.task_ids).max()))
        terms = self._terms(w, groups)
        with stage(t, "loss"):
            loss = terms["total"][self.own_tasks].sum() * self.task_loss_scale
        with stage(t, "backward"):
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
        with stage(t, "optimizer"):
            if self.grad_sync is not None:
                self.grad_sync()
            # A non-finite loss on any rank makes the (averaged) gradient non-finite: every rank skips together.
            grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.train_cfg.grad_clip)
            # One device->host read per update: loss, gradient norm and every per-task term.
            per_task = [v.detach()[self.own_tasks].float() for v in terms.values()]
            host = torch.cat([torch.stack([loss.detach().float(), grad_norm.float()]), *per_task]).cpu().numpy()
            loss_value, grad_value = float(host[0]), float(host[1])
            logged = dict(zip(terms, np.split(host[2:], len(terms))))
            if not (math.isfinite(grad_value) and math.isfinite(loss_value)):
                self.optimizer.zero_grad(set_to_none=True)
                self.skipped += 1
                self.skipped_in_a_row += 1
                return UpdateResult(True, loss_value, math.nan, logged)
            set_lr(self.optimizer, self.lr_at(self.updates))
            self.optimizer.step()
        self.updates += 1
        self.skipped_in_a_row = 0
        with stage(t, "ema"):
            self._update_target()
        return UpdateResult(False, loss_value, grad_value, logged)

    def maybe_reanalyze(self, replays: list[TaskReplay], rng: np.random.Generator,
                        generator: torch.Generator) -> int:
        """Call once per collect phase, after its updates: buffer reanalyze with the target model after
        every 1 / ``train.reanalyze_freq``-th phase; returns the policy rows written back (0 when none was due)."""
        self.phases += 1
        freq = self.train_cfg.reanalyze_freq
        if freq == 0 or self.phases % round(1 / freq):
            return 0
        with stage(self.timer, "reanalyze"), self._autocast():
            return reanalyze_buffer(self.target, replays, self.legal, self.cfg, rng, generator)

    @torch.no_grad()
    def _update_target(self) -> None:
        if self.target_mode is TargetUpdate.soft:
            online = [p.detach() for p in self.model.parameters()]
            torch._foreach_lerp_(list(self.target.parameters()), online, self.train_cfg.target_momentum)
            for tb, ob in zip(self.target.buffers(), self.model.buffers()):
                tb.copy_(ob)
        elif self.target_mode is TargetUpdate.hard and self.updates % self.train_cfg.hard_update_interval == 0:
            self.target.load_state_dict(self.model.state_dict())

    def state_dict(self) -> dict:
        return {"target": self.target.state_dict(), "optimizer": self.optimizer.state_dict(),
                "updates": self.updates, "skipped": self.skipped, "skipped_in_a_row": self.skipped_in_a_row,
                "phases": self.phases}

    def load_state_dict(self, state: dict) -> None:
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates = state["updates"]
        self.skipped = state["skipped"]
        self.skipped_in_a_row = state.get("skipped_in_a_row", 0)
        self.phases = state.get("phases", 0)  # a checkpoint follows a phase's reanalyze; older ones did not count


def updates_due(env_steps_per_task: int, warmup: int, replay_ratio: float, done: int) -> int:
    """Updates owed so far: replay_ratio per env step of each task, counted after the warm-up.

    ``done`` counts attempted updates, skipped ones included: a skipped update is not owed again.
    """
    if env_steps_per_task < warmup:
        return 0
    return max(math.floor(replay_ratio * env_steps_per_task) - done, 0)
