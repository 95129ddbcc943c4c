"""The learner on continuous-action tasks: the sampled policy loss by hand, one update, buffer reanalyze."""
import math

import numpy as np
import pytest
import torch

from unizero_mt.config import Config, ModelConfig, Precision, TasksConfig
from unizero_mt.data.replay import TaskReplay, sample_balanced
from unizero_mt.learn.learner import Learner
from unizero_mt.learn.losses import sampled_policy_loss
from unizero_mt.learn.reanalyze import reanalyze_buffer
from unizero_mt.model.gaussian_policy import Gaussian
from unizero_mt.run_setup import build_model, legal_actions

TINY = ModelConfig(latent_dim=32, nlayer=1, nhead=2, encoder_channels=8, head_hidden=32)
GAMES = ["cartpole_swingup", "reacher_easy"]  # obs 5 and 6, actions 1 and 2
K = 4


def tanh_gaussian_log_prob(a: float, mean: float, std: float) -> float:
    x = math.atanh(a)
    normal = -0.5 * ((x - mean) / std) ** 2 - math.log(std) - 0.5 * math.log(2 * math.pi)
    return normal - math.log(1 - a * a)


def test_sampled_policy_loss_by_hand():
    """Two samples of a 2-dim action whose second dim is padded: only the first dim counts."""
    policy = Gaussian(torch.tensor([[0.3, 0.0]]), torch.tensor([[0.5, 1.0]]), torch.tensor([[True, False]]))
    samples = torch.tensor([[[0.2, 0.0], [-0.6, 0.0]]])  # [1, K=2, A=2]
    target = torch.tensor([[0.75, 0.25]])
    expected = -(0.75 * tanh_gaussian_log_prob(0.2, 0.3, 0.5) + 0.25 * tanh_gaussian_log_prob(-0.6, 0.3, 0.5))
    assert sampled_policy_loss(policy, samples, target).item() == pytest.approx(expected, rel=1e-5)
    junk = samples.clone()
    junk[..., 1] = 0.9  # a value on the padded dim changes nothing
    assert sampled_policy_loss(policy, junk, target).item() == pytest.approx(expected, rel=1e-5)


def test_the_loss_moves_the_policy_toward_the_most_visited_sample():
    mean = torch.zeros(1, 1, requires_grad=True)
    samples = torch.tensor([[[0.5], [-0.5]]])
    target = torch.tensor([[0.9, 0.1]])
    opt = torch.optim.SGD([mean], lr=0.1)
    for _ in range(20):
        opt.zero_grad()
        sampled_policy_loss(Gaussian(mean, torch.full((1, 1), 0.5), torch.ones(1, 1, dtype=torch.bool)),
                            samples, target).sum().backward()
        opt.step()
    assert 0.2 < math.tanh(mean.item()) < 0.5  # towards the 0.9-weighted sample at 0.5


def make():
    cfg = Config(tasks=TasksConfig(name="dmc2", games=GAMES), model=TINY)
    cfg.train.precision = Precision.fp32  # not auto, which depends on the host's CPU
    cfg.search.num_simulations = 3
    cfg.search.num_sampled_actions = K
    cfg.search.infer_context = 2
    cfg.train.reanalyze_batch_size = 2
    torch.manual_seed(0)
    legal = legal_actions(cfg, torch.device("cpu"))
    model = build_model(cfg, legal)
    return cfg, model, legal, Learner(model, cfg, legal)


def replays(legal: torch.Tensor, seed: int = 0, steps: int = 40) -> list[TaskReplay]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(2):
        r = TaskReplay(200, 2, K, k, obs_shape=(6,), obs_dtype=np.float32, action_mask=legal[k].numpy())
        for _ in range(steps):
            r.add_step(rng.normal(size=(2, 6)).astype(np.float32), np.zeros(2, np.int64), np.full(2, 0.5, np.float32),
                       np.zeros(2, np.float32), np.zeros(2, bool), rng.dirichlet(np.ones(K), 2).astype(np.float32),
                       np.zeros(2, np.float32), np.zeros(2, bool), np.zeros((2, 6), np.float32),
                       action_vectors=rng.uniform(-1, 1, (2, 2)).astype(np.float32),
                       root_actions=rng.uniform(-1, 1, (2, K, 2)).astype(np.float32))
        out.append(r)
    return out


def test_a_continuous_update_trains_the_gaussian_head_and_leaves_padded_dims_alone():
    cfg, model, legal, learner = make()
    rs = replays(legal)
    batch = sample_balanced(rs, 3, cfg.train.horizon + cfg.train.td_steps, np.random.default_rng(0))
    before = model.decision_head.policy.fc2.weight.detach().clone()
    out = learner.update(batch)
    assert not out.skipped and np.isfinite(out.loss) and out.terms["policy"].shape == (2,)
    assert np.isfinite(out.terms["policy"]).all() and np.isfinite(out.terms["entropy"]).all()
    assert not torch.equal(model.decision_head.policy.fc2.weight, before)
    # cartpole's embedding of the padded action dim 1 and encoder weights of padded obs dim 5 got no gradient
    assert torch.equal(model.action_embedding.proj.weight.grad[0, 1], torch.zeros(TINY.latent_dim))
    assert torch.equal(model.encoder.fc1.weight.grad[0, 5], torch.zeros(TINY.head_hidden))


def test_reanalyze_writes_sampled_targets_and_their_actions():
    cfg, model, legal, learner = make()
    rs = replays(legal, steps=60)
    policy_before = [r.policy.copy() for r in rs]
    written = reanalyze_buffer(model, rs, legal, cfg, np.random.default_rng(0), torch.Generator().manual_seed(0))
    assert written == 2 * 2 * cfg.train.horizon
    for r, before in zip(rs, policy_before):
        changed = (r.policy != before).any(-1)  # [slots, rows]
        assert changed.sum() == 2 * cfg.train.horizon
        np.testing.assert_allclose(r.policy[changed].sum(-1), 1.0, rtol=1e-5)
        assert (np.abs(r.root_actions[changed]) <= 1).all()
        assert (r.root_actions[..., ~r.action_mask] == 0).all()
