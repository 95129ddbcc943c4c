"""MuZero w/ SSL's update through the production path: each term against its own step's target, the SSL
term against the encoding of its own next observation, each term moved by its own target alone, value
bootstraps from the target network, and SSL projections that keep a spread over the batch."""
from __future__ import annotations

import copy
from typing import Any

import numpy as np
import pytest
import torch

from invariant_setup import (
    MUZERO,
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
from unizero_mt.learn.losses import LOSS_TERMS
from unizero_mt.learn.muzero_learner import ssl_loss


@pytest.fixture(scope="module")
def mz() -> Built:
    return build(tiny_config(*MUZERO))


@pytest.fixture(scope="module")
def mz_trained() -> Built:
    return trained(tiny_config(*MUZERO, "train.hard_update_interval=2"))  # the target: a trained copy


def per_task_mean(values: torch.Tensor, task_ids: np.ndarray) -> np.ndarray:
    v = values.detach().float().numpy()
    return np.array([v[task_ids == k].mean() for k in range(task_ids.max() + 1)])


def ssl_calls(learner, w) -> tuple[Any, list[tuple[torch.Tensor, bool, torch.Tensor]]]:
    """One update, with each call of the SSL projection: (its input latents, with_grad, its output)."""
    calls: list[tuple[torch.Tensor, bool, torch.Tensor]] = []

    def hook(module, args, kwargs, out):
        latent = args[0] if args else kwargs["latent"]
        with_grad = args[1] if len(args) > 1 else kwargs["with_grad"]
        calls.append((latent.detach().clone(), bool(with_grad), out.detach().clone()))

    handle = learner.model.ssl.register_forward_hook(hook, with_kwargs=True)
    try:
        torch.manual_seed(1)
        result = learner.update(w)
    finally:
        handle.remove()
    return result, calls


def test_every_term_is_computed_against_its_own_steps_target(mz: Built):
    cfg, h = mz.cfg, mz.cfg.train.horizon
    w = distinct_windows(mz)
    learner = copy.deepcopy(mz.learner)
    _, cap = capture_update(learner, w)
    seen = recovered_targets(learner, w, cap, coefficients(cfg))
    support = mz.model.support
    for k in range(h):
        torch.testing.assert_close(seen["reward"][:, k], support.two_hot(torch.from_numpy(w.rewards[:, k])),
                                   atol=1e-5, rtol=0, msg=f"reward target of step {k}")
        torch.testing.assert_close(seen["policy"][:, k], torch.from_numpy(w.policy[:, k]), atol=1e-5, rtol=0,
                                   msg=f"policy target of step {k}")
    values = torch.from_numpy(discounted_rewards(w, h, cfg.train.td_steps, cfg.search.discount)).float()
    torch.testing.assert_close(seen["value"], support.two_hot(values), atol=1e-5, rtol=0)


def test_ssl_term_compares_each_step_with_the_encoding_of_its_own_next_observation(mz: Built):
    h = mz.cfg.train.horizon
    w = distinct_windows(mz)
    learner = copy.deepcopy(mz.learner)
    before = copy.deepcopy(learner.model)
    result, calls = ssl_calls(learner, w)
    targets = [c for c in calls if not c[1]]
    predicted = [c for c in calls if c[1]]
    assert len(targets) == 1 and len(predicted) == 1, [c[1] for c in calls]
    ids = torch.from_numpy(w.task_ids)
    with torch.no_grad():  # the real observation o_{k+1} of each step k, encoded on its own
        real_next = torch.cat([before.encode(torch.from_numpy(w.frames[:, k + 1:k + 2]), ids) for k in range(h)], 1)
    torch.testing.assert_close(targets[0][0], real_next, atol=1e-5, rtol=1e-4)
    steps = ssl_loss(predicted[0][2], targets[0][2])  # [B, H]
    np.testing.assert_allclose(result.terms["latent"], per_task_mean(steps, w.task_ids), rtol=1e-5, atol=1e-6,
                               err_msg="the SSL term is not -cos(prediction, projection of o_{k+1})")
    assert (steps > -0.999).all(), "the SSL term of unrelated projections sits at -1"


def changed_terms(base: dict[str, np.ndarray], other: dict[str, np.ndarray]) -> set[str]:
    return {t for t in LOSS_TERMS if not np.allclose(base[t], other[t], rtol=1e-6, atol=1e-7)}


def test_each_term_moves_with_its_own_target_and_only_then(mz_trained: Built):
    b = mz_trained
    h, n = b.cfg.train.horizon, b.cfg.train.td_steps
    w = distinct_windows(b)
    base = probe(b.learner, w).terms

    def terms(**fields) -> dict[str, np.ndarray]:
        return probe(b.learner, with_(w, **fields)).terms

    rng = np.random.default_rng(5)
    frames = w.frames.copy()
    frames[:, 1] = rng.integers(0, 2, frames[:, 1].shape)  # o_1: step 0's SSL target only (the unroll sees o_0)
    assert changed_terms(base, terms(frames=frames)) == {"latent"}
    frames = w.frames.copy()
    frames[:, h + n - 1] = rng.integers(0, 2, frames[:, h + n - 1].shape)  # the last bootstrap row only
    assert changed_terms(base, terms(frames=frames)) == {"value"}
    policy = w.policy.copy()
    policy[:, h - 1] = np.roll(policy[:, h - 1], 1, axis=0)
    assert changed_terms(base, terms(policy=policy)) == {"policy"}
    unused = w.policy.copy()
    unused[:, h:] = np.roll(unused[:, h:], 1, axis=0)
    assert changed_terms(base, terms(policy=unused)) == set()
    rewards = w.rewards.copy()
    rewards[:, h - 1] += 2.0
    assert changed_terms(base, terms(rewards=rewards)) == {"reward", "value"}
    moved = copy.deepcopy(b.learner)
    perturb_(moved.target)  # the hard-copied target: bootstrap values only
    assert changed_terms(base, probe(moved, w).terms) == {"value"}


def test_value_bootstrap_comes_from_the_target_network(mz_trained: Built):
    b = mz_trained
    w = distinct_windows(b)
    coef = coefficients(b.cfg)

    def value_targets(learner) -> torch.Tensor:
        clone = copy.deepcopy(learner)
        _, cap = capture_update(clone, w)
        return recovered_targets(clone, w, cap, coef)["value"]

    base = value_targets(b.learner)
    target_moved = copy.deepcopy(b.learner)
    perturb_(target_moved.target, only=lambda name: not name.startswith("encoder"))  # its f alone
    assert (value_targets(target_moved) - base).abs().amax(-1).min() > 1e-3
    online_moved = copy.deepcopy(b.learner)
    perturb_(online_moved.model)
    torch.testing.assert_close(value_targets(online_moved), base, atol=1e-5, rtol=0)


SSL_MAX_MEAN_COSINE = 0.5  # of each SSL target projection to the batch's mean one


def test_ssl_projections_keep_a_spread_over_the_batch_after_updates():
    b = build(tiny_config(*MUZERO))
    latent = []
    for i in range(6):
        result, calls = ssl_calls(b.learner, distinct_windows(b, seed=i, per_task=4))
        assert not result.skipped
        latent.append(float(result.terms["latent"].mean()))
    projections = next(out for _, with_grad, out in calls if not with_grad).flatten(0, 1)  # [B * H, P]
    mean = projections.mean(0, keepdim=True)
    cosine = torch.nn.functional.cosine_similarity(projections, mean, dim=-1).mean()
    assert cosine < SSL_MAX_MEAN_COSINE, f"SSL projections share one direction (cosine {cosine:.3f} to their mean)"
    assert latent[-1] > -0.99, f"SSL term pinned at -1: {latent}"
