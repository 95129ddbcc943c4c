"""The world model on continuous-action vector tasks (DMControl): adapters, masks, Gaussian head, search inference."""
from __future__ import annotations

import pytest
import torch

from unizero_mt.config import Config, HeadSharing, ModelConfig, TasksConfig
from unizero_mt.model import Context, ContextWindow, WorldModel, start_search
from unizero_mt.model.gaussian_policy import Gaussian
from unizero_mt.model.padded_inputs import TaskDims
from unizero_mt.run_setup import build_model, legal_actions
from unizero_mt.search.interface import SampledNodeEval

D, H, C = 32, 8, 3
OBS, ACT = [5, 6, 8], [1, 2, 2]  # cartpole_swingup, reacher_easy, ball_in_cup_catch
O, A, T = max(OBS), max(ACT), len(OBS)
ATOL = 2e-5


def small_cfg(**overrides) -> ModelConfig:
    base = dict(latent_dim=D, nlayer=2, nhead=4, dropout=0.1, encoder_channels=8, head_hidden=24, simnorm_dim=8)
    return ModelConfig(**{**base, **overrides})


def make_model(seed: int = 0, **overrides) -> WorldModel:
    torch.manual_seed(seed)
    model = WorldModel(small_cfg(**overrides), num_tasks=T, num_actions=A, horizon=H, dims=TaskDims.of(OBS, ACT))
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():  # off the zero init of the last layers, so outputs vary
            p.add_(torch.randn(p.shape, generator=g) * 0.1)
    return model.eval()


def vectors(task_ids: torch.Tensor, *shape: int, sizes: list[int], seed: int = 0, fill: float = 0.0) -> torch.Tensor:
    """Padded vectors [B, *shape, max(sizes)] of each row's task size, ``fill`` on the padded entries."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(task_ids.shape[0], *shape, max(sizes), generator=g) * 2 - 1
    valid = torch.arange(max(sizes)) < torch.tensor(sizes)[task_ids][:, None]  # [B, width]
    return torch.where(valid.view(task_ids.shape[0], *([1] * len(shape)), -1), x, torch.tensor(fill))


@pytest.fixture(scope="module")
def model() -> WorldModel:
    return make_model()


def test_forward_gives_a_gaussian_policy_per_task_action_size(model):
    tasks = torch.tensor([0, 1, 2, 1])
    with torch.no_grad():
        out = model(vectors(tasks, 3, sizes=OBS), vectors(tasks, 3, sizes=ACT, seed=1), tasks)
    assert out.policy_logits is None and isinstance(out.policy, Gaussian)
    assert out.policy.mean.shape == (4, 3, A) and out.value_logits.shape == (4, 3, 101)
    assert out.latents.shape == out.next_latents.shape == (4, 3, D)
    torch.testing.assert_close(out.latents.view(4, 3, -1, 8).sum(-1), torch.ones(4, 3, D // 8))  # SimNorm
    mask = out.policy.mask
    assert mask[0, :, 1:].logical_not().all() and mask[1].all()  # cartpole has 1 action dim, reacher 2
    assert (out.policy.mean[~mask] == 0).all() and (out.policy.std[~mask] == 1).all()
    assert out.policy.mean[mask].std() > 1e-3


def test_padded_entries_never_reach_the_outputs(model):
    tasks = torch.tensor([0, 1, 2])
    obs, act = vectors(tasks, 4, sizes=OBS), vectors(tasks, 4, sizes=ACT, seed=1)
    with torch.no_grad():
        ref = model(obs, act, tasks)
        junk = model(vectors(tasks, 4, sizes=OBS, fill=float("nan")), vectors(tasks, 4, sizes=ACT, seed=1, fill=7.0),
                     tasks)
    for name in ("latents", "value_logits", "reward_logits", "next_latents"):
        torch.testing.assert_close(getattr(junk, name), getattr(ref, name), atol=0, rtol=0)
    torch.testing.assert_close(junk.policy.mean, ref.policy.mean, atol=0, rtol=0)


def test_per_task_adapters_see_their_own_rows_only(model):
    tasks = torch.tensor([0, 1])
    obs, act = vectors(tasks, 2, sizes=OBS), vectors(tasks, 2, sizes=ACT, seed=1)
    with torch.no_grad():
        alone = model(obs[:1], act[:1], tasks[:1])
        mixed = model(obs, act, tasks)
    torch.testing.assert_close(alone.policy.mean[0], mixed.policy.mean[0], atol=ATOL, rtol=0)
    shared = make_model(heads=HeadSharing.shared)
    with torch.no_grad():
        out = shared(obs, act, tasks)
    assert shared.num_head_sets == 1 and shared.encoder.fc1.weight.shape[0] == T
    assert out.policy.mean.shape == (2, 2, A)


def test_root_and_expansion_equal_the_full_forward(model):
    """A root over a 2-step context, then a path of 3 expansions, against one full forward over it."""
    tasks = torch.tensor([1, 2])
    ctx_obs, ctx_act = vectors(tasks, 2, sizes=OBS, seed=3), vectors(tasks, 2, sizes=ACT, seed=4)
    window = ContextWindow(2, C, D, "cpu", action_size=A)
    slots = torch.arange(2)
    with torch.no_grad():
        ctx_lat = model.encode(ctx_obs, tasks)  # [2, 2, D]
        for step in range(2):
            window.push(slots, ctx_lat[:, step], ctx_act[:, step])
        root_obs = vectors(tasks, sizes=OBS, seed=5)
        session, root, z = start_search(model, root_obs, tasks, window.gather(slots), 3)
        assert isinstance(root, SampledNodeEval) and root.reward.abs().max() == 0
        path_act = vectors(tasks, 3, sizes=ACT, seed=6)
        evals = [session.expand(torch.full((2,), n, dtype=torch.long), path_act[:, n],
                                torch.full((2,), n + 1, dtype=torch.long)) for n in range(3)]
        latents = torch.cat([ctx_lat, z[:, None], torch.stack([session.latents[:, n + 1] for n in range(2)], 1)], 1)
        full = model.forward_latents(latents, torch.cat([ctx_act, path_act[:, :2], torch.zeros(2, 1, A)], 1), tasks)
    torch.testing.assert_close(z, model.encode(root_obs, tasks), atol=ATOL, rtol=0)
    torch.testing.assert_close(root.policy.mean, full.policy.mean[:, 2], atol=ATOL, rtol=0)
    torch.testing.assert_close(root.policy.std, full.policy.std[:, 2], atol=ATOL, rtol=1e-5)
    for n, ev in enumerate(evals[:2]):
        torch.testing.assert_close(ev.policy.mean, full.policy.mean[:, 3 + n], atol=ATOL, rtol=0)
        torch.testing.assert_close(ev.value, model.support.to_scalar(full.value_logits[:, 3 + n]), atol=1e-4,
                                   rtol=1e-5)
        torch.testing.assert_close(ev.reward, model.support.to_scalar(full.reward_logits[:, 2 + n]), atol=1e-4,
                                   rtol=1e-5)


def test_context_holds_action_vectors():
    ctx = Context.empty(2, C, D, "cpu", action_size=A)
    assert ctx.actions.shape == (2, C, A) and ctx.actions.dtype == torch.float32
    w = ContextWindow(1, 2, 4, "cpu", action_size=2)
    for step in range(3):
        w.push(torch.tensor([0]), torch.zeros(1, 4), torch.full((1, 2), float(step)))
    assert w.gather(torch.tensor([0])).actions[0, :, 0].tolist() == [1.0, 2.0]


def test_builder_picks_the_continuous_model_for_dmc_suites():
    cfg = Config(tasks=TasksConfig(name="dmc3", games=["cartpole_swingup", "reacher_easy", "ball_in_cup_catch"]),
                 model=small_cfg())
    legal = legal_actions(cfg, torch.device("cpu"))
    assert legal.tolist() == [[True, False], [True, True], [True, True]]
    model = build_model(cfg, legal)
    assert model.continuous and model.obs_shape == (O,) and model.num_actions == A
    n = model.num_parameters()
    assert n["total"] == sum(p.numel() for p in model.parameters()) and n["encoder"] == 0
    assert n["adapters"] == sum(p.numel() for m in (model.encoder, model.action_embedding) for p in m.parameters())
    atari = Config(tasks=TasksConfig(name="pong", games=["Pong"]), model=small_cfg())
    assert not build_model(atari, torch.ones(1, 18, dtype=torch.bool)).continuous
