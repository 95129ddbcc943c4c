"""The learner's update: target-model modes, skipped non-finite updates, the optimizer, state round trip."""
import copy

import numpy as np
import pytest
import torch

from unizero_mt.config import Config, ModelConfig, Precision, TargetUpdate, TasksConfig
from unizero_mt.data.replay import TaskReplay, sample_balanced
from unizero_mt.learn.learner import Learner, updates_due
from unizero_mt.learn.optimizer import decay_split
from unizero_mt.model.unizero.world_model import WorldModel

TINY = ModelConfig(latent_dim=32, nlayer=1, nhead=2, encoder_channels=8, head_hidden=32)


def make(target: TargetUpdate = TargetUpdate.soft, precision: Precision = Precision.fp32):
    """Precision pinned: ``auto`` would pick fp32 or bf16 by the host's CPU."""
    cfg = Config(tasks=TasksConfig(name="t", games=["Pong", "Boxing"]), model=TINY)
    cfg.train.precision = precision
    cfg.train.target = target
    cfg.train.hard_update_interval = 2
    cfg.search.num_simulations = 3
    torch.manual_seed(0)
    model = WorldModel(TINY, num_tasks=2, num_actions=18, horizon=cfg.train.horizon)
    legal = torch.ones(2, 18, dtype=torch.bool)
    return cfg, model, Learner(model, cfg, legal)


def windows(cfg, seed=0, reward=None, per_task=3):
    rng = np.random.default_rng(seed)
    replays = [TaskReplay(200, 2, 18, k) for k in range(2)]
    for r in replays:
        for _ in range(40):
            r.add_step(rng.integers(0, 255, (2, 3, 64, 64), dtype=np.uint8), rng.integers(0, 18, 2),
                       np.full(2, 1.0 if reward is None else reward, np.float32), np.zeros(2, np.float32),
                       np.zeros(2, bool), np.full((2, 18), 1 / 18, np.float32), np.zeros(2, np.float32),
                       np.zeros(2, bool), np.zeros((2, 3, 64, 64), np.uint8))
    return sample_balanced(replays, per_task, cfg.train.horizon + cfg.train.td_steps, rng)


def params(module):
    return torch.cat([p.detach().flatten() for p in module.parameters()])


@pytest.mark.parametrize("precision", [Precision.fp32, Precision.bf16])
def test_soft_target_is_an_ema_with_momentum_005(precision):
    cfg, model, learner = make(TargetUpdate.soft, precision)
    assert learner.bf16 is (precision is Precision.bf16)
    before = params(learner.target).clone()
    out = learner.update(windows(cfg))
    assert not out.skipped and learner.updates == 1
    expected = 0.95 * before + 0.05 * params(model)
    torch.testing.assert_close(params(learner.target), expected, rtol=1e-5, atol=1e-6)


def test_hard_target_copies_every_interval_and_none_is_the_online_model():
    cfg, model, learner = make(TargetUpdate.hard)
    start = params(learner.target).clone()
    learner.update(windows(cfg))
    torch.testing.assert_close(params(learner.target), start)
    learner.update(windows(cfg, 1))
    torch.testing.assert_close(params(learner.target), params(model))
    _, model, learner = make(TargetUpdate.none)
    assert learner.target is model


def test_non_finite_loss_skips_the_update_and_the_next_one_proceeds():
    cfg, model, learner = make()
    before = copy.deepcopy(model.state_dict())
    out = learner.update(windows(cfg, reward=float("nan")))
    assert out.skipped and learner.skipped == 1 and learner.updates == 0 and learner.skipped_in_a_row == 1
    assert np.isnan(out.grad_norm)
    for name, tensor in model.state_dict().items():
        torch.testing.assert_close(tensor, before[name])
    # the skipped update was attempted: with 10 owed at 40 env steps, 9 remain, not 10
    assert updates_due(40, 0, 0.25, learner.updates + learner.skipped) == 9
    out = learner.update(windows(cfg))
    assert not out.skipped and learner.updates == 1 and learner.skipped_in_a_row == 0
    assert np.isfinite(out.loss) and np.isfinite(out.grad_norm) and out.terms["total"].shape == (2,)
    restored = make()[2]
    restored.load_state_dict(learner.state_dict())
    assert (restored.updates, restored.skipped, restored.skipped_in_a_row) == (1, 1, 0)


def test_adamw_decays_weight_matrices_and_conv_kernels_only():
    cfg, model, learner = make()
    names = {id(p): n for n, p in model.named_parameters()}
    groups = learner.optimizer.param_groups
    decayed = {names[id(p)] for p in groups[0]["params"]}
    plain = {names[id(p)] for p in groups[1]["params"]}
    assert (groups[0]["weight_decay"], groups[1]["weight_decay"]) == (1e-4, 0.0)
    assert all(g["betas"] == (0.9, 0.95) for g in groups)
    heads = {f"{head}.{mlp}.{fc}" for head, mlps in (("decision_head", ("policy", "value")),
                                                      ("dynamics_head", ("latent", "reward")))
             for mlp in mlps for fc in ("fc1", "fc2")}
    blocks = {f"transformer.blocks.0.{m}" for m in ("attn.qkv", "attn.proj", "mlp.fc", "mlp.proj")}
    convs = {n for n in names.values() if n.startswith("encoder.") and model.get_parameter(n).ndim == 4}
    assert len(convs) == 12
    assert decayed == {f"{m}.weight" for m in heads | blocks | {"encoder.proj"}} | convs
    embeddings = {f"{n}.weight" for n, m in model.named_modules() if isinstance(m, torch.nn.Embedding)}
    assert "action_embedding.weight" in embeddings and all(model.get_parameter(n).ndim == 2 for n in embeddings)
    assert embeddings | {"transformer.ln_f.weight", "encoder.stem.1.weight"} <= plain
    assert {f"{m}.bias" for m in heads} <= plain
    assert decayed | plain == set(names.values()) and not decayed & plain
    assert decay_split(model) == ([n for n in names.values() if n in decayed], [n for n in names.values() if n in plain])


@pytest.mark.parametrize("precision", [Precision.fp32, Precision.bf16])
def test_learner_state_round_trips_and_training_continues_identically(precision):
    cfg, model, learner = make(precision=precision)
    learner.update(windows(cfg))
    _, model2, learner2 = make(precision=precision)
    model2.load_state_dict(model.state_dict())
    learner2.load_state_dict(copy.deepcopy(learner.state_dict()))
    assert learner2.optimizer.param_groups[0]["weight_decay"] == 1e-4 and learner2.updates == 1
    for lrn in (learner, learner2):
        torch.manual_seed(1)  # the same dropout masks
        lrn.update(windows(cfg, 1))
    torch.testing.assert_close(params(model2), params(model), rtol=0, atol=0)


@pytest.mark.parametrize("steps, warmup, ratio, done, owed", [
    (100, 200, 0.25, 0, 0), (200, 200, 0.25, 0, 50), (400, 200, 0.25, 50, 50), (401, 0, 0.25, 100, 0)])
def test_updates_due_follows_the_replay_ratio(steps, warmup, ratio, done, owed):
    assert updates_due(steps, warmup, ratio, done) == owed


def test_value_targets_are_discounted_by_search_discount(monkeypatch):
    """One discount for the search's backups and the learner's n-step targets (search.discount)."""
    from unizero_mt.learn import learner as learner_module

    cfg, model, learner = make()
    cfg.search.discount = 0.5
    seen = []
    real = learner_module.n_step_value_targets
    monkeypatch.setattr(learner_module, "n_step_value_targets", lambda *a: seen.append(a[6]) or real(*a))
    learner.update(windows(cfg))
    assert seen == [0.5]
