"""The update of MuZero w/ SSL: an unroll from the first observation of each window, EfficientZero's SSL loss.

For a window of rows 0..H+n-1 (H = ``train.horizon``, n = ``train.td_steps``):

    s_0 = h(o_0);  for k = 0..H-1:  pi_k, v_k = f(s_k);  s_{k+1}, r_k = g(s_k, a_k)

and the loss of each task is, averaged over its valid steps (the step masks of UniZero's loss)

    latent_coef * SSL_k + reward_coef * CE(r_k) + policy_coef * CE(pi_k, MCTS policy of row k)
        + value_coef * CE(v_k, n-step return from row k) - entropy_coef * H(pi_k)

with SSL_k = -cos(P(Q(s_{k+1})), sg(Q(h(o_{k+1})))) (``ssl_loss``): Q the projection, P its prediction head,
the stop-gradient branch the online model's own encoding of the real next observation (SimSiam, as
EfficientZero and LightZero). The gradient into each recurrent latent is halved as it enters the next
step (MuZero's scaling of the dynamics gradient). The n-step value targets bootstrap from the target
model's f(h(o_{k+n})), kept by a hard copy every ``train.hard_update_interval`` updates (``train.target=hard``).
Per step the terms are masked means, as UniZero's; LightZero sums the unroll's steps and scales the
gradient by 1/K, the same up to a factor (K+1)/K.
"""
from __future__ import annotations

import torch
from torch.nn import functional as F

from unizero_mt.learn.augment import augment
from unizero_mt.learn.learner import DeviceWindows, Learner
from unizero_mt.learn.losses import LossInputs, SampledLossInputs, shuffled, unizero_loss, value_errors
from unizero_mt.learn.targets import n_step_value_targets, step_masks
from unizero_mt.model.heads import TaskGroups
from unizero_mt.model.muzero.model import MuZeroModel
from unizero_mt.profiling import stage

DYNAMICS_GRAD_SCALE = 0.5


def ssl_loss(predicted: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """EfficientZero's consistency loss per row: -cos(predicted, target) over the last dim [..., P] -> [...]."""
    return -F.cosine_similarity(predicted.float(), target.float(), dim=-1, eps=1e-5)


class MuZeroLearner(Learner):
    model: MuZeroModel
    target: MuZeroModel

    @torch.no_grad()
    def _values(self, w: DeviceWindows, groups: TaskGroups) -> tuple[torch.Tensor, torch.Tensor]:
        """n-step value targets [B, H] and their mask, bootstrapped from the target model's f(h(o_{k+n}))."""
        h, n = self.train_cfg.horizon, self.train_cfg.td_steps
        self.target.eval()
        with self._autocast():
            latents = self.target.encode(w.frames[:, n:n + h], w.task_ids, groups)  # [B, H, D] rows n..n+H-1
            _, value_logits = self.target.predict(latents, w.task_ids, groups)
        bootstrap = self.target.support.to_scalar(value_logits.float())
        return n_step_value_targets(w.rewards, w.terminal, w.has_action, w.same_episode, bootstrap, n,
                                    self.cfg.search.discount, h)

    def _terms(self, w: DeviceWindows, groups: TaskGroups) -> dict[str, torch.Tensor]:
        h, t, m = self.train_cfg.horizon, self.timer, self.model
        with stage(t, "targets"):
            values, value_mask = self._values(w, groups)
            m.train()  # both SSL branches normalize over their batch (BatchNorm1d in train mode)
            with torch.no_grad(), self._autocast():
                real_next = m.encode(augment(w.frames[:, 1:h + 1], self.train_cfg.augmentation), w.task_ids, groups)
                target_proj = m.ssl(real_next, with_grad=False)  # [B, H, P]
        with self._autocast():
            with stage(t, "encoder"):
                root = m.encode(augment(w.frames[:, :1], self.train_cfg.augmentation), w.task_ids, groups)[:, 0]
            with stage(t, "dynamics"):
                out = m.unroll(root, w.model_actions(m.continuous)[:, :h], w.task_ids, groups, DYNAMICS_GRAD_SCALE)
            with stage(t, "heads"):
                predicted_proj = m.ssl(out.next_latents, with_grad=True)  # [B, H, P]
        with stage(t, "loss"):
            masks = step_masks(w.has_action, w.same_episode, h)
            support = m.support
            common = dict(
                next_latents=out.next_latents, target_latents=real_next,
                reward_logits=out.reward_logits, reward_target=support.two_hot(w.rewards[:, :h]),
                policy_logits=None if m.continuous else out.policy, policy_target=w.policy[:, :h],
                value_logits=out.value_logits, value_target=support.two_hot(values),
                step_mask=masks.step, latent_mask=masks.latent, value_mask=value_mask,
                legal=self.legal[w.task_ids], task_ids=w.task_ids)
            inputs = (SampledLossInputs(**common, policy=out.policy, root_actions=w.root_actions[:, :h])
                      if m.continuous else LossInputs(**common))
            with torch.no_grad():
                control = ssl_loss(predicted_proj, shuffled(target_proj))
            terms = unizero_loss(inputs, self.coef, self.latent_spec, self.num_tasks,
                                 latent_steps=ssl_loss(predicted_proj, target_proj), latent_steps_shuffled=control)[1]
            predicted = support.to_scalar(out.value_logits.detach().float())
            return {**terms, **value_errors(predicted, values, value_mask, w.task_ids, self.num_tasks)}
