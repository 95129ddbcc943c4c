"""MuZero w/ SSL: the unroll, the SSL loss, the learner's targets and gradient scaling, the hard target schedule,
the learning-rate steps, the augmentation, and the search session against a direct evaluation of the same tree."""
import copy

import numpy as np
import pytest
import torch

from unizero_mt.config import Augmentation, Config, LrSchedule, ModelConfig, Optimizer, Precision, SearchConfig
from unizero_mt.config import TargetUpdate
from unizero_mt.config import TasksConfig
from unizero_mt.data.replay import Windows
from unizero_mt.learn.augment import random_shift
from unizero_mt.learn.muzero_learner import MuZeroLearner, ssl_loss
from unizero_mt.learn.optimizer import LrSchedule as Schedule
from unizero_mt.model.context import Context
from unizero_mt.model.gaussian_policy import Gaussian
from unizero_mt.model.muzero.model import MuZeroModel, scale_gradient
from unizero_mt.model.padded_inputs import TaskDims
from unizero_mt.model.sessions import open_search
from unizero_mt.search.interface import NodeEval, SampledNodeEval
from unizero_mt.search.mcts import run_search
from unizero_mt.search.sampled import run_sampled_search

TINY = ModelConfig(latent_dim=32, nlayer=1, nhead=2, encoder_channels=8, head_hidden=32, ssl_proj_dim=16,
                   ssl_pred_dim=8)
A = 4


def make(horizon=3, td_steps=1, target=TargetUpdate.hard, interval=100, augmentation=Augmentation.none):
    cfg = Config(tasks=TasksConfig(name="t", games=["Pong", "Boxing"]), model=TINY)
    tc = cfg.train
    tc.precision = Precision.fp32  # not auto, which depends on the host's CPU
    tc.augmentation = augmentation
    tc.horizon, tc.td_steps, tc.target, tc.hard_update_interval = horizon, td_steps, target, interval
    tc.optimizer, tc.lr, tc.latent_coef, tc.value_coef, tc.entropy_coef = Optimizer.sgd, 0.2, 2.0, 0.25, 0.0
    cfg.search.discount, cfg.search.infer_context = 0.5, 0
    torch.manual_seed(0)
    model = MuZeroModel(TINY, num_tasks=2, num_actions=A)
    return cfg, model, MuZeroLearner(model, cfg, torch.ones(2, A, dtype=torch.bool))


def windows(cfg, seed=0, batch=4):
    """Windows whose rewards and policy targets differ at every step."""
    rng = np.random.default_rng(seed)
    w = cfg.train.horizon + cfg.train.td_steps
    policy = rng.dirichlet(np.ones(A), (batch, w)).astype(np.float32)
    return Windows(frames=rng.integers(0, 255, (batch, w, 3, 64, 64), dtype=np.uint8),
                   actions=rng.integers(0, A, (batch, w)), action_vectors=np.zeros((batch, w, 0), np.float32),
                   root_actions=np.zeros((batch, w, 0, 0), np.float32),
                   rewards=(np.arange(w, dtype=np.float32)[None] + 3 * np.arange(batch)[:, None]).astype(np.float32),
                   terminal=np.zeros((batch, w), bool), has_action=np.ones((batch, w), bool),
                   same_episode=np.ones((batch, w), bool), policy=policy, task_ids=np.arange(batch) % 2,
                   slot=np.zeros(batch, np.int64), start=np.zeros(batch, np.int64))


def params(module):
    return torch.cat([p.detach().flatten() for p in module.parameters()])


def test_ssl_loss_is_the_negative_cosine_of_hand_computed_vectors():
    pred = torch.tensor([[1.0, 0.0], [1.0, 0.0], [1.0, 1.0], [3.0, 4.0]])
    target = torch.tensor([[2.0, 0.0], [0.0, 5.0], [1.0, 0.0], [4.0, 3.0]])
    torch.testing.assert_close(ssl_loss(pred, target), torch.tensor([-1.0, 0.0, -(0.5 ** 0.5), -24 / 25]))


def test_scale_gradient_halves_the_gradient_and_keeps_the_value():
    x = torch.tensor([1.0, -2.0], requires_grad=True)
    y = scale_gradient(x, 0.5)
    (3 * y).sum().backward()
    assert torch.equal(y, x.detach()) and torch.equal(x.grad, torch.tensor([1.5, 1.5]))


def test_unroll_feeds_each_step_its_own_action_and_halves_the_gradient_per_step():
    _, model, _ = make()
    groups = model.task_groups(torch.tensor([0, 1]))
    root = torch.randn(2, 32, requires_grad=True)
    actions = torch.tensor([[1, 3, 0], [2, 0, 1]])
    out = model.unroll(root, actions, torch.tensor([0, 1]), groups)
    s, ids = root, torch.tensor([0, 1])
    for k in range(3):  # a direct recursion: g then f, step by step
        policy, value = model.predict(s, ids, groups)
        torch.testing.assert_close(out.policy[:, k], policy)
        torch.testing.assert_close(out.value_logits[:, k], value)
        s, reward = model.recurrent(s, actions[:, k], ids, groups)
        torch.testing.assert_close(out.next_latents[:, k], s)
        torch.testing.assert_close(out.reward_logits[:, k], reward)
    # The loss on s_3 reaches the root through two recurrent latents: its gradient is 0.5^2 of the unscaled one.
    grads = []
    for scale in (1.0, 0.5):
        root.grad = None
        model.unroll(root, actions, ids, groups, scale).next_latents[:, 2].pow(2).sum().backward()
        grads.append(root.grad.clone())
    torch.testing.assert_close(grads[1], 0.25 * grads[0])


def test_loss_targets_are_aligned_with_their_steps():
    """The gradient of the loss at step k's logits is (softmax - target of row k) x coefficient / valid steps."""
    cfg, model, learner = make(horizon=3, td_steps=1)
    w = windows(cfg)
    seen = {}
    unroll = model.unroll

    def spy(*args, **kwargs):
        out = unroll(*args, **kwargs)
        for name in ("policy", "reward_logits", "value_logits"):
            getattr(out, name).retain_grad()
        seen["out"] = out
        return out

    model.unroll = spy
    result = learner.update(w)
    assert not result.skipped
    out, support, h = seen["out"], model.support, 3
    per_task_steps = 2 * h  # 2 windows of each task, every step valid; the loss is the mean over 2 tasks
    rows = torch.arange(4)
    for k in range(h):
        reward_target = support.two_hot(torch.from_numpy(w.rewards[:, k]))
        expect = (torch.softmax(out.reward_logits[:, k].detach(), -1) - reward_target) / per_task_steps / 2
        torch.testing.assert_close(out.reward_logits.grad[:, k], expect)
        policy_target = torch.from_numpy(w.policy[:, k])
        expect = (torch.softmax(out.policy[:, k].detach(), -1) - policy_target) / per_task_steps / 2
        torch.testing.assert_close(out.policy.grad[:, k], expect)
        # td_steps 1: v_k = r_k + 0.5 * V_target(o_{k+1}), and the target's value head starts at 0.
        value_target = support.two_hot(torch.from_numpy(w.rewards[:, k]))
        expect = 0.25 * (torch.softmax(out.value_logits[:, k].detach(), -1) - value_target) / per_task_steps / 2
        torch.testing.assert_close(out.value_logits.grad[:, k], expect)
    assert rows.numel() == 4 and (np.abs(result.terms["latent"]) <= 1).all()  # -cos
    assert (np.abs(result.terms["latent_shuffled"]) <= 1).all()


def test_hard_target_copies_every_interval_updates():
    cfg, model, learner = make(interval=3)
    start = params(learner.target).clone()
    for i in range(1, 7):
        learner.update(windows(cfg, i))
        if i % 3:
            assert not torch.equal(params(learner.target), params(model))
            if i < 3:
                torch.testing.assert_close(params(learner.target), start, rtol=0, atol=0)
        else:
            torch.testing.assert_close(params(learner.target), params(model), rtol=0, atol=0)
            copied = params(model).clone()
    torch.testing.assert_close(params(learner.target), copied, rtol=0, atol=0)


def test_lr_steps_follow_the_fractions_of_the_run_and_sgd_uses_them():
    tc = Config().train
    tc.lr, tc.lr_schedule, tc.env_steps, tc.replay_ratio, tc.lr_boundaries = 0.2, LrSchedule.steps, 400, 0.25, [0.5, 0.75]
    schedule = Schedule.from_config(tc)
    assert schedule.boundaries == [50, 75]
    assert [schedule(k) for k in (0, 49, 50, 74, 75, 99)] == pytest.approx([0.2, 0.2, 0.02, 0.02, 0.002, 0.002])
    cfg, _, learner = make()
    learner.lr_at = Schedule(0.2, [1])
    learner.update(windows(cfg))
    assert isinstance(learner.optimizer, torch.optim.SGD) and learner.optimizer.param_groups[0]["lr"] == 0.2
    learner.update(windows(cfg, 1))
    assert learner.optimizer.param_groups[0]["lr"] == pytest.approx(0.02)


def test_learner_state_round_trips_and_training_continues_identically():
    cfg, model, learner = make(interval=2, augmentation=Augmentation.shift)
    learner.update(windows(cfg))
    _, model2, learner2 = make(interval=2, augmentation=Augmentation.shift)
    model2.load_state_dict(model.state_dict())
    learner2.load_state_dict(copy.deepcopy(learner.state_dict()))
    for lrn in (learner, learner2):
        torch.manual_seed(1)  # the same augmentation offsets (checkpoints keep torch's generator)
        lrn.update(windows(cfg, 1))
        lrn.update(windows(cfg, 2))
    torch.testing.assert_close(params(model2), params(model), rtol=0, atol=0)
    torch.testing.assert_close(params(learner2.target), params(learner.target), rtol=0, atol=0)


def test_random_shift_moves_a_whole_window_by_one_offset():
    frames = torch.zeros(3, 2, 3, 64, 64, dtype=torch.uint8)
    frames[:, :, :, 30, 20] = 200
    torch.manual_seed(0)
    out = random_shift(frames)
    assert out.shape == frames.shape and out.dtype == torch.uint8
    for b in range(3):
        spots = [torch.nonzero(out[b, s, 0]).tolist() for s in range(2)]
        assert len(spots[0]) == 1 and spots[0] == spots[1]  # one pixel, the same place at every step
        (r, c), = spots[0]
        assert abs(r - 30) <= 4 and abs(c - 20) <= 4


def direct_eval(model, obs, task_ids, path_actions):
    """h then g along ``path_actions`` then f, from scratch for one node of each root."""
    groups = model.task_groups(task_ids)
    s = model.encode(obs, task_ids)
    reward = torch.zeros(obs.shape[0])
    for a in path_actions:
        s, reward_logits = model.recurrent(s, a, task_ids, groups)
        reward = model.support.to_scalar(reward_logits)
    policy, value_logits = model.predict(s, task_ids, groups)
    return reward, policy, model.support.to_scalar(value_logits)


class DirectSession:
    """A reference session: every node is evaluated from the root observation along its path, no stored latents."""

    def __init__(self, model, obs, task_ids, num_nodes):
        self.model, self.obs, self.task_ids, self.num_nodes = model, obs, task_ids, num_nodes
        self.paths = [[[]] + [None] * (num_nodes - 1) for _ in range(obs.shape[0])]

    @torch.no_grad()
    def expand(self, parent, action, node):
        out = []
        for r in range(self.obs.shape[0]):
            path = self.paths[r][int(parent[r])] + [action[r]]
            self.paths[r][int(node[r])] = path
            reward, policy, value = direct_eval(self.model, self.obs[r:r + 1], self.task_ids[r:r + 1],
                                                [a[None] for a in path])
            out.append((reward, policy, value))
        reward, value = torch.cat([o[0] for o in out]), torch.cat([o[2] for o in out])
        policies = [o[1] for o in out]
        if isinstance(policies[0], torch.Tensor):
            return NodeEval(reward=reward, prior_logits=torch.cat(policies), value=value)
        policy = Gaussian(*(torch.cat([getattr(p, f) for p in policies]) for f in ("mean", "std", "mask")))
        return SampledNodeEval(reward=reward, policy=policy, value=value)


def _trained_like(model):
    """Nonzero output layers, so priors, values and rewards differ between nodes."""
    torch.manual_seed(3)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.3 * torch.randn_like(p))
    return model.eval()


def test_the_latent_session_matches_a_direct_recursive_evaluation_of_the_same_tree():
    _, model, _ = make()
    model = _trained_like(model)
    obs = torch.randint(0, 255, (3, 3, 64, 64), dtype=torch.uint8)
    ids = torch.tensor([0, 1, 1])
    session, root, z = open_search(model, obs, ids, Context.empty(3, 0, 32, "cpu"), 4)
    with torch.no_grad():
        torch.testing.assert_close(root.prior_logits, direct_eval(model, obs, ids, [])[1])
        # node 1 below the root via (1, 2, 0); node 2 below node 1; node 3 below the root; node 4 below node 2
        tree = [(0, [1, 2, 0]), (1, [3, 3, 1]), (0, [0, 1, 2]), (2, [2, 0, 3])]
        paths = {0: []}
        for node, (parent, actions) in enumerate(tree, start=1):
            a = torch.tensor(actions)
            ev = session.expand(torch.full((3,), parent), a, torch.full((3,), node))
            paths[node] = paths[parent] + [a]
            reward, policy, value = direct_eval(model, obs, ids, paths[node])
            torch.testing.assert_close(ev.reward, reward)
            torch.testing.assert_close(ev.prior_logits, policy)
            torch.testing.assert_close(ev.value, value)
    # The whole search: the same visits as with the reference session.
    cfg = SearchConfig(num_simulations=8, discount=0.997)
    legal = torch.ones(3, A, dtype=torch.bool)
    session, root, _ = open_search(model, obs, ids, Context.empty(3, 0, 32, "cpu"), 8)
    fast = run_search(session, root, legal, cfg, add_noise=False, greedy=True)
    slow = run_search(DirectSession(model, obs, ids, 9), root, legal, cfg, add_noise=False, greedy=True)
    assert torch.equal(fast.visit_counts, slow.visit_counts) and torch.equal(fast.action, slow.action)
    torch.testing.assert_close(fast.root_value, slow.root_value, rtol=1e-5, atol=1e-5)  # batched vs one-row rounding
    assert int(fast.leaf_depth.max()) >= 2  # the tree went below the root's children


def test_the_sampled_search_on_a_continuous_muzero_matches_the_direct_evaluation():
    dims = TaskDims.of([5, 3], [2, 1])
    torch.manual_seed(0)
    model = _trained_like(MuZeroModel(TINY, num_tasks=2, num_actions=2, dims=dims))
    obs = torch.randn(2, 5)
    ids = torch.tensor([0, 1])
    cfg = SearchConfig(num_simulations=6, num_sampled_actions=3, discount=0.997)
    outs = []
    for direct in (False, True):
        session, root, _ = open_search(model, obs, ids, Context.empty(2, 0, 32, "cpu", 2), 6)
        assert isinstance(root, SampledNodeEval)
        if direct:
            session = DirectSession(model, obs, ids, 7)
        outs.append(run_sampled_search(session, root, cfg, add_noise=False, greedy=True,
                                       generator=torch.Generator().manual_seed(5)))
    assert torch.equal(outs[0].visit_counts, outs[1].visit_counts)
    torch.testing.assert_close(outs[0].action, outs[1].action)
    torch.testing.assert_close(outs[0].root_value, outs[1].root_value, rtol=1e-5, atol=1e-5)
