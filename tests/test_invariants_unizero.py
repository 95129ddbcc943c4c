"""UniZero's update through the production path: each loss term against its own step's target (read back from
the gradients at the logits), each term moved by its own target alone, value bootstraps from the target
network, latents that keep their spread, and bf16 against fp32."""
from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from invariant_setup import (
    Built,
    build,
    capture_update,
    coefficients,
    discounted_rewards,
    distinct_windows,
    perturb_,
    probe,
    recovered_targets,
    tiny_config,
    trained,
    with_,
)
from unizero_mt.learn.losses import LOSS_TERMS, LatentLossSpec, latent_loss, sampled_policy_loss


@pytest.fixture(scope="module")
def uz() -> Built:
    return build(tiny_config())


@pytest.fixture(scope="module")
def uz_trained() -> Built:
    """After a few updates: heads off their zero start, so every term depends on its logits."""
    return trained(tiny_config("train.lr=3e-3"))


def per_task_mean(values: torch.Tensor, task_ids: np.ndarray) -> np.ndarray:
    """[B, H] -> [T]: the mean over each task's windows and steps (every step valid)."""
    v = values.detach().float().numpy()
    return np.array([v[task_ids == k].mean() for k in range(task_ids.max() + 1)])


def test_every_term_is_computed_against_its_own_steps_target(uz: Built):
    cfg, h = uz.cfg, uz.cfg.train.horizon
    w = distinct_windows(uz)
    learner = copy.deepcopy(uz.learner)
    target = copy.deepcopy(learner.target)  # before the update's EMA step
    result, cap = capture_update(learner, w)
    seen = recovered_targets(learner, w, cap, coefficients(cfg))
    support = uz.model.support
    for k in range(h):
        torch.testing.assert_close(seen["reward"][:, k], support.two_hot(torch.from_numpy(w.rewards[:, k])),
                                   atol=1e-5, rtol=0, msg=f"reward target of step {k}")
        torch.testing.assert_close(seen["policy"][:, k], torch.from_numpy(w.policy[:, k]), atol=1e-5, rtol=0,
                                   msg=f"policy target of step {k}")
    # the target model's value head starts at zero: v_k = r_k + gamma r_{k+1} (td_steps 2), distinct per step
    values = torch.from_numpy(discounted_rewards(w, h, cfg.train.td_steps, cfg.search.discount)).float()
    assert len({round(float(v), 4) for v in values.flatten()}) == values.numel()
    torch.testing.assert_close(seen["value"], support.two_hot(values), atol=1e-5, rtol=0)
    # latent term: z_hat_{k+1} against the target encoder's latent of row k + 1, each row encoded on its own
    ids = torch.from_numpy(w.task_ids)
    with torch.no_grad():
        z = torch.cat([target.encode(torch.from_numpy(w.frames[:, k + 1:k + 2]), ids) for k in range(h)], 1)
    steps = latent_loss(cap.out.next_latents.detach(), z, LatentLossSpec.from_config(cfg))
    np.testing.assert_allclose(result.terms["latent"], per_task_mean(steps, w.task_ids), rtol=1e-4, atol=1e-6,
                               err_msg="the latent term is not z_hat_{k+1} against the target latent of row k + 1")


def changed_terms(base: dict[str, np.ndarray], other: dict[str, np.ndarray]) -> set[str]:
    return {t for t in LOSS_TERMS if not np.allclose(base[t], other[t], rtol=1e-6, atol=1e-7)}


def test_each_term_moves_with_its_own_target_and_only_then(uz_trained: Built):
    uz = uz_trained
    h, n = uz.cfg.train.horizon, uz.cfg.train.td_steps
    w = distinct_windows(uz)
    base = probe(uz.learner, w).terms

    def terms(**fields) -> dict[str, np.ndarray]:
        return probe(uz.learner, with_(w, **fields)).terms

    policy = w.policy.copy()
    policy[:, h - 1] = np.roll(policy[:, h - 1], 1, axis=0)  # another window's target at the last step
    assert changed_terms(base, terms(policy=policy)) == {"policy"}
    unused = w.policy.copy()
    unused[:, h:] = np.roll(unused[:, h:], 1, axis=0)  # rows past the horizon are no step's policy target
    assert changed_terms(base, terms(policy=unused)) == set()
    rewards = w.rewards.copy()
    rewards[:, h - 1] += 2.0  # r_{H-1}: the reward target of step H-1 and in the n-step values
    assert changed_terms(base, terms(rewards=rewards)) == {"reward", "value"}
    rewards = w.rewards.copy()
    rewards[:, h + n - 1] += 2.0  # the window's last reward enters no target
    assert changed_terms(base, terms(rewards=rewards)) == set()
    moved = copy.deepcopy(uz.learner)
    perturb_(moved.target)  # the target network alone: next-latent targets and bootstrap values
    assert changed_terms(base, probe(moved, w).terms) == {"latent", "value"}


def test_value_bootstrap_comes_from_the_target_network(uz_trained: Built):
    uz = uz_trained
    w = distinct_windows(uz)
    coef = coefficients(uz.cfg)

    def value_targets(learner) -> torch.Tensor:
        clone = copy.deepcopy(learner)
        _, cap = capture_update(clone, w)
        return recovered_targets(clone, w, cap, coef)["value"]

    base = value_targets(uz.learner)
    target_moved = copy.deepcopy(uz.learner)
    perturb_(target_moved.target, only=lambda name: not name.startswith("encoder"))  # its transformer and heads
    moved = value_targets(target_moved)
    assert (moved - base).abs().amax(-1).min() > 1e-3, "every step's value target must follow the target network"
    online_moved = copy.deepcopy(uz.learner)
    perturb_(online_moved.model)
    torch.testing.assert_close(value_targets(online_moved), base, atol=1e-5, rtol=0)


def test_latents_keep_a_spread_over_a_batch_after_updates():
    b = build(tiny_config("train.lr=1e-3"))
    for i in range(8):
        assert not b.learner.update(distinct_windows(b, seed=i)).skipped
    w = distinct_windows(b, seed=99, per_task=4)
    with torch.no_grad():  # [B, D], distinct observations
        z = b.model.encode(torch.from_numpy(w.frames[:, :1]), torch.from_numpy(w.task_ids))[:, 0]
    spread = (z - z.mean(0)).norm(dim=-1) / z.norm(dim=-1)
    assert spread.min() > 0.02, f"latents of distinct observations collapsed: relative spread {spread.tolist()}"


def test_continuous_policy_term_weighs_each_steps_own_root_samples():
    b = build(tiny_config("tasks=cartpole_swingup", "model=single"))
    h = b.cfg.train.horizon
    w = distinct_windows(b)
    result, cap = capture_update(b.learner, w)
    steps = sampled_policy_loss(cap.out.policy, torch.from_numpy(w.root_actions[:, :h]),
                                torch.from_numpy(w.policy[:, :h]))
    np.testing.assert_allclose(result.terms["policy"], per_task_mean(steps, w.task_ids), rtol=1e-5, atol=1e-6,
                               err_msg="the policy term does not weigh each step's own root samples")
    shifted = sampled_policy_loss(cap.out.policy, torch.from_numpy(w.root_actions[:, 1:h + 1]),
                                  torch.from_numpy(w.policy[:, :h]))
    assert not np.allclose(per_task_mean(shifted, w.task_ids), result.terms["policy"], rtol=1e-3)


# |bf16 - fp32| <= BF16_TERM_RTOL |fp32| + BF16_TERM_ATOL per term and task: bf16 keeps 8 mantissa bits
# (~0.4% per product, a few products deep); the absolute part covers terms near 0 (MuZero's -cos of
# unrelated projections)
BF16_TERM_RTOL = 0.03
BF16_TERM_ATOL = 5e-3
BF16_GRAD_RTOL = 0.05


@pytest.mark.parametrize("kind", ["unizero", "muzero"])
def test_bf16_update_on_cpu_is_close_to_fp32_term_by_term(kind: str):
    extra = ["model.kind=muzero"] if kind == "muzero" else []
    results = {}
    for precision in ("fp32", "bf16"):
        b = build(tiny_config(*extra, precision=precision))
        assert b.learner.bf16 is (precision == "bf16")
        torch.manual_seed(1)
        results[precision] = b.learner.update(distinct_windows(b))
    fp32, bf16 = results["fp32"], results["bf16"]
    for term in LOSS_TERMS + ("total",):
        np.testing.assert_allclose(bf16.terms[term], fp32.terms[term], rtol=BF16_TERM_RTOL, atol=BF16_TERM_ATOL,
                                   err_msg=term)
    assert bf16.grad_norm == pytest.approx(fp32.grad_norm, rel=BF16_GRAD_RTOL)
