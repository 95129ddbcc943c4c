"""The static-shape search (``search.static_shapes``, the CUDA-graph way's code path) against the eager one.

Both world models, discrete and sampled search, two tasks in one batch, three searches in a row through one
``SessionPool`` (so a reused session's buffers must not leak into the next search), with root noise and
sampled action choice. The static way gathers the whole path width under masks and takes the accelerator
way through the tree; the eager way gathers only the filled ring slots and reads the depth: the same search
to float rounding, so the same visit counts.
"""
from __future__ import annotations

import pytest
import torch

from unizero_mt.config import ModelConfig, SearchConfig
from unizero_mt.model.context import Context
from unizero_mt.model.muzero.model import MuZeroModel
from unizero_mt.model.padded_inputs import TaskDims
from unizero_mt.model.sessions import SessionPool, open_search
from unizero_mt.model.unizero.world_model import WorldModel
from unizero_mt.search.capture import CapturedSession
from unizero_mt.search.run import search_roots

TINY = ModelConfig(latent_dim=32, nlayer=2, nhead=2, encoder_channels=8, head_hidden=32, ssl_proj_dim=16,
                   ssl_pred_dim=8)
HORIZON = 3  # window of 3 steps: a search 4 or more deep wraps the session's ring of path nodes
ROOTS, TASKS, ACTIONS = 6, 2, 4
DIMS = TaskDims.of([5, 3], [2, 1])


def _trained_like(model: torch.nn.Module) -> torch.nn.Module:
    """Nonzero output layers and a confident policy, so priors and values differ between nodes and trees go deep."""
    torch.manual_seed(3)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.3 * torch.randn_like(p))
    return model.eval()


def _model(kind: str, continuous: bool) -> torch.nn.Module:
    torch.manual_seed(0)
    dims = DIMS if continuous else None
    actions = DIMS.action_size if continuous else ACTIONS
    if kind == "unizero":
        return _trained_like(WorldModel(TINY, TASKS, actions, horizon=HORIZON, dims=dims))
    return _trained_like(MuZeroModel(TINY, num_tasks=TASKS, num_actions=actions, dims=dims))


def _roots(model: torch.nn.Module, seed: int, context_steps: int) -> tuple[torch.Tensor, Context]:
    """Observations and a context of ``context_steps`` steps of which each root has a random number."""
    g = torch.Generator().manual_seed(seed)
    if model.continuous:
        obs = torch.randn(ROOTS, *model.obs_shape, generator=g)
        actions = torch.rand(ROOTS, context_steps, DIMS.action_size, generator=g) * 2 - 1
    else:
        obs = torch.randint(0, 256, (ROOTS, *model.obs_shape), generator=g, dtype=torch.uint8)
        actions = torch.randint(0, ACTIONS, (ROOTS, context_steps), generator=g)
    latents = torch.softmax(torch.randn(ROOTS, context_steps, TINY.latent_dim, generator=g), -1)
    return obs, Context(latents, actions, torch.randint(0, context_steps + 1, (ROOTS,), generator=g))


@pytest.mark.parametrize("kind", ["unizero", "muzero"])
@pytest.mark.parametrize("continuous", [False, True], ids=["discrete", "sampled"])
def test_the_static_search_gives_the_eager_search_result(kind: str, continuous: bool) -> None:
    model = _model(kind, continuous)
    context_steps = 2 if kind == "unizero" else 0
    cfg = SearchConfig(num_simulations=12, num_sampled_actions=2, discount=0.9, infer_context=context_steps,
                       static_shapes=True)
    task_ids = torch.arange(ROOTS) % TASKS
    groups = model.task_groups(task_ids)
    legal = torch.ones(ROOTS, ACTIONS, dtype=torch.bool)
    legal[task_ids == 1, ACTIONS - 1] = False  # task 1 has one action fewer
    pool = SessionPool(cfg)
    sessions = []
    with torch.no_grad():
        for search in range(3):
            obs, context = _roots(model, search, context_steps)
            outs = []
            for static in (False, True):
                opener = pool.open if static else open_search
                session, root, _ = opener(model, obs, task_ids, context, cfg.num_simulations, groups)
                if static:
                    sessions.append(session)
                outs.append(search_roots(session, root, legal, cfg, add_noise=True, greedy=False,
                                         generator=torch.Generator().manual_seed(search),
                                         on_host=False if static else None))
            eager, fixed = outs
            assert torch.equal(eager.visit_counts, fixed.visit_counts)
            assert torch.equal(eager.action, fixed.action)
            assert torch.equal(eager.leaf_depth, fixed.leaf_depth)
            torch.testing.assert_close(fixed.root_value, eager.root_value, rtol=1e-4, atol=1e-4)  # float rounding
            torch.testing.assert_close(fixed.q_values, eager.q_values, rtol=1e-4, atol=1e-4)
            assert int(eager.leaf_depth.max()) > HORIZON  # deep enough to wrap the ring of path nodes
    assert sessions[0] is sessions[1] is sessions[2]  # one static session, reused in place
    assert sessions[0].static and not isinstance(sessions[0], CapturedSession)  # no graph on a CPU


def test_a_static_session_is_not_reused_for_other_roots() -> None:
    model = _model("unizero", False)
    cfg = SearchConfig(num_simulations=4, infer_context=2, cuda_graph=True)  # on a CPU: static, no graph
    pool = SessionPool(cfg)
    obs, context = _roots(model, 0, 2)
    ids = torch.arange(ROOTS) % TASKS
    first, _, _ = pool.open(model, obs, ids, context, 4, model.task_groups(ids))
    other_ids = ids.flip(0)
    second, _, _ = pool.open(model, obs, other_ids, context, 4, model.task_groups(other_ids))
    assert first is not second and first.static and second.static
    again, _, _ = pool.open(model, obs, other_ids, context, 8, second.groups)
    assert again is not second  # another tree size


def test_a_captured_session_needs_cuda() -> None:
    model = _model("muzero", False)
    obs, context = _roots(model, 0, 0)
    ids = torch.arange(ROOTS) % TASKS
    session, _, _ = open_search(model, obs, ids, context, 2, static=True)
    zeros = torch.zeros(ROOTS, dtype=torch.long)
    with pytest.raises(ValueError, match="CUDA"):
        CapturedSession(session).expand(zeros, zeros, zeros + 1)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA graphs need a CUDA device")
@pytest.mark.parametrize("kind", ["unizero", "muzero"])
def test_the_graphed_search_gives_the_eager_search_result_on_cuda(kind: str) -> None:
    model = _model(kind, False).cuda()
    context_steps = 2 if kind == "unizero" else 0
    cfg = SearchConfig(num_simulations=12, discount=0.9, infer_context=context_steps, cuda_graph=True)
    task_ids = (torch.arange(ROOTS) % TASKS).cuda()
    groups = model.task_groups(task_ids)
    legal = torch.ones(ROOTS, ACTIONS, dtype=torch.bool, device="cuda")
    pool = SessionPool(cfg)
    with torch.no_grad():
        for search in range(2):
            obs, context = _roots(model, search, context_steps)
            obs, context = obs.cuda(), Context(*(t.cuda() for t in (context.latents, context.actions, context.length)))
            outs = []
            for graphed in (False, True):
                opener = pool.open if graphed else open_search
                session, root, _ = opener(model, obs, task_ids, context, cfg.num_simulations, groups)
                assert isinstance(session, CapturedSession) == graphed
                outs.append(search_roots(session, root, legal, cfg, add_noise=True, greedy=False,
                                         generator=torch.Generator().manual_seed(search)))
            assert torch.equal(outs[0].visit_counts, outs[1].visit_counts)
            torch.testing.assert_close(outs[1].root_value, outs[0].root_value, rtol=1e-4, atol=1e-5)
    assert session.replays == 2 * cfg.num_simulations  # both searches replayed the one graph


def test_an_actor_collects_the_same_steps_the_static_way() -> None:
    from unizero_mt.collect import Actor
    from unizero_mt.hydra_app import compose
    from unizero_mt.run_setup import build_model, legal_actions

    tiny = ["tasks=minatar2", "model.latent_dim=32", "model.nhead=2", "model.encoder_channels=8",
            "model.head_hidden=32", "env.num_envs=2", "search.num_simulations=4", "train.device=cpu"]
    actions = []
    for static in (False, True):
        cfg = compose([*tiny, f"search.static_shapes={static}"])
        legal = legal_actions(cfg, torch.device("cpu"))
        torch.manual_seed(0)
        actor = Actor(_trained_like(build_model(cfg, legal)), cfg, legal, cfg.env.num_envs, training=True, seed=0)
        assert (actor.pool is not None) == static
        generator = torch.Generator().manual_seed(0)
        taken = []
        for _ in range(2):
            out, latents = actor.search(generator)
            taken.append(out.visit_counts)
            actor.step(out, latents)
        actor.close()
        actions.append(torch.stack(taken))
    assert torch.equal(actions[0], actions[1])
