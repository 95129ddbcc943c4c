"""Sampled MCTS over continuous actions against hand-computed trees, with a scripted model."""
from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from unizero_mt.config import Config, ConfigError, SearchConfig, validate
from unizero_mt.model.gaussian_policy import Gaussian
from unizero_mt.model.padded_inputs import prefix_masks
from unizero_mt.search.sampled import SampledNodeEval, run_sampled_search

GAMMA = 0.997
C1, C2 = 1.25, 19652.0


class ScriptedSession:
    """Test double of a model session: reward and value of node k are scripted per root (or the
    reward is ``reward_fn(parent, action)``), node k proposes Gaussian(0.1 k, ``node_std``) on its root's dims.

    Checks on every call: node ids 1, 2, ... in order, actions finite, in (-1, 1), 0 on padded dims.
    """

    def __init__(self, rewards, values, mask, num_simulations, node_std=1e-6, reward_fn=None):
        self.rewards = torch.tensor(rewards, dtype=torch.float64)  # [R, sims + 1], column k: edge into node k
        self.values = torch.tensor(values, dtype=torch.float64)  # [R, sims + 1]
        self.mask = mask  # [R, A]
        self.num_nodes = num_simulations + 1
        self.node_std = node_std
        self.reward_fn = reward_fn
        self.calls: list[tuple[list[int], torch.Tensor]] = []

    def policy(self, node: int, std: float) -> Gaussian:
        mean = torch.full(self.mask.shape, 0.1 * node, dtype=torch.float64) * self.mask
        return Gaussian(mean, torch.where(self.mask, std, 1.0).to(torch.float64), self.mask)

    def root(self, std=0.5) -> SampledNodeEval:
        return SampledNodeEval(torch.zeros(self.mask.shape[0], dtype=torch.float64),
                               Gaussian(torch.full(self.mask.shape, -0.5, dtype=torch.float64) * self.mask,
                                        torch.where(self.mask, std, 1.0).to(torch.float64), self.mask),
                               self.values[:, 0])

    def expand(self, parent, action, node):
        assert parent.dtype == node.dtype == torch.long and action.dtype == torch.float64
        k = len(self.calls) + 1
        assert node.tolist() == [k] * node.shape[0]
        assert torch.isfinite(action).all() and (action.abs() < 1).all()
        assert (action[~self.mask] == 0).all(), "a padded action dim was used"
        self.calls.append((parent.tolist(), action.clone()))
        reward = self.reward_fn(parent, action) if self.reward_fn else self.rewards[:, k]
        return SampledNodeEval(reward, self.policy(k, self.node_std), self.values[:, k])


def cfg_for(sims, k=3, discount=GAMMA) -> SearchConfig:
    return SearchConfig(num_simulations=sims, num_sampled_actions=k, discount=discount, c1=C1, c2=C2)


MASK = prefix_masks([1, 3])  # root 0: a task with 1 action dim of 3 padded; root 1: all 3


def test_one_simulation_expands_the_first_sample():
    session = ScriptedSession([[0, 0.5], [0, -0.2]], [[0.1, 0.3], [0, -1.0]], MASK, 1)
    out = run_sampled_search(session, session.root(), cfg_for(1), add_noise=False, greedy=True,
                             generator=torch.Generator().manual_seed(0))
    parents, action = session.calls[0]
    assert parents == [0, 0]
    torch.testing.assert_close(action, out.root_actions[:, 0])  # slot 0: all priors equal, no visits yet
    assert out.visit_counts.tolist() == [[1, 0, 0], [1, 0, 0]]
    torch.testing.assert_close(out.policy, torch.tensor([[1.0, 0, 0], [1.0, 0, 0]], dtype=torch.float64))
    torch.testing.assert_close(out.root_value, torch.tensor([0.5 + GAMMA * 0.3, -0.2 - GAMMA], dtype=torch.float64))
    torch.testing.assert_close(out.action, out.root_actions[:, 0])
    assert out.root_actions.shape == (2, 3, 3) and (out.root_actions[0, :, 1:] == 0).all()
    torch.testing.assert_close(out.prior, torch.full((2, 3), 1 / 3, dtype=torch.float64))


def test_three_simulations_by_hand():
    """Root r0: rewards 0.5, -0.3, 0.2 on nodes 1..3; root r1: -0.4, 0.6, 0.1; every value 0, K = 3.

    sim 1: every score ties -> slot 0 (node 1). Q(0) = r1, span MIN_SPAN.
    sim 2: sum N = 1, coef = 1.25 + log((1 + C2 + 1) / C2); visited slot 0 scores norm(Q) + coef / (3 * 2),
      an unvisited slot norm(root mean) + coef / 3, larger in both roots -> slot 1 (node 2).
    sim 3: sum N = 2, coef = sqrt(2) * (1.25 + log((2 + C2 + 1) / C2)) = 1.76798.
      r0: Q = (0.5, -0.3), mean 0.2 / 3, span 0.8: slot 0 1 + 0.2947, slot 1 0.2947, slot 2 0.4583 + 0.5893
      -> slot 0, into node 1, whose K slots tie -> its slot 0 (node 3).
      r1: Q = (-0.4, 0.6), mean 0.2 / 3, span 1.0: slot 1 wins (1.2947 vs 1.0560) -> node 2's slot 0.
    """
    coef = math.sqrt(2) * (C1 + math.log((2 + C2 + 1) / C2))
    assert 1 + coef / 6 > (0.2 / 3 + 0.3) / 0.8 + coef / 3 > coef / 6  # r0's sim-3 scores, as above
    session = ScriptedSession([[0, 0.5, -0.3, 0.2], [0, -0.4, 0.6, 0.1]], [[0.0] * 4] * 2, MASK, 3)
    out = run_sampled_search(session, session.root(), cfg_for(3), add_noise=False, greedy=True,
                             generator=torch.Generator().manual_seed(1))
    assert [parents for parents, _ in session.calls] == [[0, 0], [0, 0], [1, 2]]
    torch.testing.assert_close(session.calls[0][1], out.root_actions[:, 0])
    torch.testing.assert_close(session.calls[1][1], out.root_actions[:, 1])
    # sim 3 plays a sample of node 1 (r0) / node 2 (r1), which propose tanh(0.1 * node) with std 1e-6
    expected = torch.tensor([[math.tanh(0.1), 0, 0], [math.tanh(0.2)] * 3], dtype=torch.float64)
    torch.testing.assert_close(session.calls[2][1], expected, rtol=0, atol=1e-5)
    assert out.visit_counts.tolist() == [[2, 1, 0], [1, 2, 0]]
    torch.testing.assert_close(out.policy, torch.tensor([[2 / 3, 1 / 3, 0], [1 / 3, 2 / 3, 0]], dtype=torch.float64))
    q0 = [0.5 + GAMMA * 0.2 / 2, -0.3, 0.0]
    q1 = [-0.4, 0.6 + GAMMA * 0.1 / 2, 0.0]
    torch.testing.assert_close(out.q_values, torch.tensor([q0, q1], dtype=torch.float64))
    torch.testing.assert_close(out.root_value, torch.tensor([(2 * q0[0] + q0[1]) / 3, (q1[0] + 2 * q1[1]) / 3],
                                                            dtype=torch.float64))
    assert out.leaf_depth.tolist() == [[1, 1, 2], [1, 1, 2]]
    assert out.slot.tolist() == [0, 1]
    torch.testing.assert_close(out.action, out.root_actions[[0, 1], [0, 1]])


def _searched(seed, noise=False, on_host=None, sims=30, k=5):
    """Three roots; only the root's actions are rewarded, -|a - target|^2 on the task's dims."""
    target = torch.tensor([0.3, -0.6, 0.1], dtype=torch.float64)
    mask = prefix_masks([1, 3, 2])

    def reward(parent, a):
        return torch.where(parent == 0, -((a - target) ** 2 * mask).sum(1), 0.0)

    session = ScriptedSession([[0.0] * (sims + 1)] * 3, [[0.0] * (sims + 1)] * 3, mask, sims, node_std=0.8,
                              reward_fn=reward)
    out = run_sampled_search(session, session.root(std=0.8), cfg_for(sims, k), add_noise=noise, greedy=False,
                             generator=torch.Generator().manual_seed(seed), on_host=on_host)
    return out, reward


def test_sampling_is_reproducible_from_the_seed_and_both_search_ways_agree():
    a, _ = _searched(7)
    b, _ = _searched(7)
    for field in dataclasses.fields(a):
        torch.testing.assert_close(getattr(a, field.name), getattr(b, field.name), rtol=0, atol=0)
    c, _ = _searched(8)
    assert not torch.equal(a.root_actions, c.root_actions)
    device_way, _ = _searched(7, on_host=False)
    host_way, _ = _searched(7, on_host=True)
    for field in dataclasses.fields(a):
        torch.testing.assert_close(getattr(device_way, field.name), getattr(host_way, field.name))


def test_search_prefers_the_better_samples():
    """A root sample's Q is its reward here (nothing below pays): the visits go to the best of the K."""
    out, reward = _searched(3, sims=50)
    assert (out.visit_counts.sum(1) == 50).all()
    best = out.visit_counts.argmax(1)
    root = torch.zeros(3, dtype=torch.long)
    root_rewards = torch.stack([reward(root, out.root_actions[:, i]) for i in range(5)], 1)  # [R, K]
    visited = out.visit_counts > 0
    torch.testing.assert_close(out.q_values[visited], root_rewards[visited])
    assert torch.equal(best, root_rewards.argmax(1)), "the most visited sample is the best one"


def test_root_noise_mixes_dirichlet_into_the_uniform_prior():
    quiet, _ = _searched(5)
    torch.testing.assert_close(quiet.prior, torch.full((3, 5), 0.2, dtype=torch.float64))
    noisy, _ = _searched(5, noise=True)
    torch.testing.assert_close(noisy.prior.sum(1), torch.ones(3, dtype=torch.float64))
    assert (noisy.prior >= 0.75 * 0.2 - 1e-12).all() and not torch.allclose(noisy.prior, quiet.prior)
    again, _ = _searched(5, noise=True)
    torch.testing.assert_close(again.prior, noisy.prior, rtol=0, atol=0)


def test_session_size_and_sample_count_are_checked():
    session = ScriptedSession([[0, 0.5]] * 2, [[0, 0]] * 2, MASK, 1)
    with pytest.raises(ValueError, match="2 nodes per root; 3 simulations need 4"):
        run_sampled_search(session, session.root(), cfg_for(3), add_noise=False, greedy=True)
    cfg = Config()
    cfg.tasks = dataclasses.replace(cfg.tasks, name="x", games=["cartpole_swingup"])
    cfg.search.num_sampled_actions = 0
    with pytest.raises(ConfigError, match="search.num_sampled_actions"):
        validate(cfg)


def test_equal_samples_merge_into_one_action_with_the_empirical_prior():
    """Sampled MuZero's beta_hat: an action drawn twice of K = 4 has prior 2/4; its second copy is merged away."""
    from unizero_mt.search.sampled import merge_duplicates

    a, b, c = [0.5, -0.25], [0.5, 0.25], [1.0, 1.0]
    actions = torch.tensor([[a, b, a, c], [c, c, c, c], [a, b, c, [0.0, 0.0]]])  # [R=3, K=4, A=2]
    prior, merged = merge_duplicates(actions, torch.float64)
    torch.testing.assert_close(prior, torch.tensor([[0.5, 0.25, 0.0, 0.25], [1.0, 0, 0, 0], [0.25] * 4],
                                                   dtype=torch.float64))
    assert merged.tolist() == [[False, False, True, False], [False, True, True, True], [False] * 4]


class SaturatedSession(ScriptedSession):
    """Every node's policy has mean 50 on its dims: tanh rounds every sample to exactly 1, K equal actions."""

    def policy(self, node: int, std: float) -> Gaussian:
        return Gaussian(50.0 * self.mask.to(torch.float64), torch.ones(self.mask.shape, dtype=torch.float64),
                        self.mask)

    def root(self, std=0.5) -> SampledNodeEval:
        return SampledNodeEval(torch.zeros(self.mask.shape[0], dtype=torch.float64), self.policy(0, std),
                               self.values[:, 0])

    def expand(self, parent, action, node):
        self.calls.append((parent.tolist(), action.clone()))
        k = len(self.calls)
        return SampledNodeEval(self.rewards[:, k], self.policy(k, self.node_std), self.values[:, k])


@pytest.mark.parametrize("noise", [False, True])
def test_a_collapsed_node_is_one_child_not_k(noise):
    """All K samples equal: one child with prior 1 takes every visit, and each simulation goes one level deeper."""
    sims, k = 6, 5
    session = SaturatedSession([[0.1] * (sims + 1)] * 2, [[0.0] * (sims + 1)] * 2, MASK, sims)
    out = run_sampled_search(session, session.root(), cfg_for(sims, k), add_noise=noise, greedy=False,
                             generator=torch.Generator().manual_seed(0))
    assert (out.root_actions[MASK[:, None].expand(2, k, 3)] == 1.0).all()  # the collapse this guards against
    assert out.visit_counts.tolist() == [[sims, 0, 0, 0, 0]] * 2
    torch.testing.assert_close(out.prior, torch.tensor([[1.0, 0, 0, 0, 0]] * 2, dtype=torch.float64))
    assert out.policy.tolist() == [[1.0, 0, 0, 0, 0]] * 2 and out.slot.tolist() == [0, 0]
    assert out.leaf_depth.tolist() == [list(range(1, sims + 1))] * 2  # a chain: no slot spent on a copy
    assert [parent for parent, _ in session.calls] == [[n, n] for n in range(sims)]


def test_the_log_std_floor_keeps_the_k_samples_of_a_narrow_policy_apart():
    """A head asking for log-std -20 (LightZero's floor, std 2e-9) gets the floor -5: the K samples stay distinct."""
    from unizero_mt.model.gaussian_policy import GaussianDecisionHead
    from unizero_mt.model.heads import TaskGroups
    from unizero_mt.search.sampled import merge_duplicates

    mask = prefix_masks([1, 2])
    task_ids = torch.tensor([0, 1])
    head = GaussianDecisionHead(2, 8, 16, mask, 11, log_std_min=-5.0)
    with torch.no_grad():
        head.policy.fc2.bias[:, 2:] = -20.0  # log-std -20 on every dim; the mean stays 0.9
        head.policy.fc2.bias[:, :2] = 0.9
    policy, _ = head(torch.zeros(2, 8), task_ids, TaskGroups(task_ids, 2))
    torch.testing.assert_close(policy.std[mask], torch.full((3,), math.exp(-5.0)))
    samples = policy.sample(20, torch.Generator().manual_seed(0))  # [R, 20, A] float32
    assert not merge_duplicates(samples, torch.float64)[1].any()
    narrow = Gaussian(policy.mean, torch.where(mask, math.exp(-20.0), 1.0), mask)  # the old floor
    assert merge_duplicates(narrow.sample(20, torch.Generator().manual_seed(0)), torch.float64)[1][:, 1:].all()
    with pytest.raises(ValueError, match="log_std_min"):
        GaussianDecisionHead(2, 8, 16, mask, 11, log_std_min=3.0)
