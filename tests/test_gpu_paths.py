"""The CUDA, mixed-precision and torchrun paths, checked on a CPU: CPU autocast stands in for GPU bf16,
mocks of ``torch.cuda`` and ``torch.distributed`` for the queries and calls a GPU run makes."""
from __future__ import annotations

from datetime import timedelta

import numpy as np
import pytest
import torch

from unizero_mt import distributed
from unizero_mt.config import Config, ConfigError, TasksConfig, validate
from unizero_mt.model import ContextWindow, start_search
from unizero_mt.model.support import Support

from test_continuous_model import ACT, OBS, A, C, D, vectors
from test_continuous_model import make_model as make_continuous


def test_support_expectation_is_fp32_under_bf16_autocast():
    """A bf16 ``probs @ values`` decodes these to 49.94, 37.21, 3.70, -12.97, 122.81 (up to 0.59 off)."""
    support = Support(101)
    x = torch.tensor([50.0, 37.3, 3.7, -12.9, 123.4])
    logits = support.two_hot(x).clamp_min(1e-12).log()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        decoded = support.to_scalar(logits)
    assert decoded.dtype == torch.float32
    torch.testing.assert_close(decoded, x, atol=1e-3, rtol=1e-4)


def test_continuous_expansion_runs_an_fp32_residual_stream_as_the_root_step_does():
    """Under bf16 autocast the backbone's input is float32 at the root step and in every expansion (training
    interleaves float32 latents and action tokens too); only the matmuls inside run in bf16."""
    model = make_continuous()
    dtypes: list[torch.dtype] = []
    hook = model.transformer.register_forward_pre_hook(lambda _, args: dtypes.append(args[0].dtype))
    tasks = torch.tensor([1, 2])
    window = ContextWindow(2, C, D, "cpu", action_size=A)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        session, _, _ = start_search(model, vectors(tasks, sizes=OBS, seed=5), tasks, window.gather(torch.arange(2)),
                                     2)
        session.expand(torch.zeros(2, dtype=torch.long), vectors(tasks, sizes=ACT, seed=6),
                       torch.ones(2, dtype=torch.long))
    hook.remove()
    assert dtypes == [torch.float32] * 3, dtypes  # the root step, then the action and the state token


def test_collectives_get_the_configured_timeout_and_a_gloo_host_group_beside_nccl(monkeypatch):
    calls: dict[str, tuple] = {}
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("LOCAL_RANK", "1")
    monkeypatch.setattr(distributed.dist, "is_initialized", lambda: False)
    monkeypatch.setattr(distributed.dist, "init_process_group",
                        lambda backend, timeout: calls.setdefault("init", (backend, timeout)))
    monkeypatch.setattr(distributed.dist, "get_backend", lambda: "nccl")
    monkeypatch.setattr(distributed.dist, "new_group",
                        lambda backend, timeout: calls.setdefault("group", (backend, timeout)) and "host")
    monkeypatch.setattr(distributed.dist, "get_rank", lambda: 1)
    monkeypatch.setattr(distributed.dist, "get_world_size", lambda: 2)
    ctx = distributed.init_from_env(torch.device("cuda"), timeout_s=5400)
    assert calls == {"init": ("nccl", timedelta(seconds=5400)), "group": ("gloo", timedelta(seconds=5400))}
    assert (ctx.rank, ctx.world, ctx.local_rank, ctx.host_group) == (1, 2, 1, "host")


def test_the_collective_timeout_must_outlast_an_evaluation():
    cfg = Config(tasks=TasksConfig(name="t", games=["Pong"]))
    cfg.eval.max_wall_s, cfg.train.dist_timeout_s = 3600, 1800
    with pytest.raises(ConfigError, match="train.dist_timeout_s"):
        validate(cfg)
    cfg.eval.max_wall_s = 0  # no limit: the user's call
    validate(cfg)


class _SlowActor:
    """An actor whose episodes never end; each search takes one (mocked) second."""

    num_envs, num_slots, games = 2, 2, ["Pong"]

    def reset(self) -> None:
        pass

    def search(self, generator):
        _clock[0] += 1.0
        return None, None

    def step(self, out, latents):
        return [type("Step", (), {"reward": np.ones(2), "episode_end": np.zeros(2, bool)})()]


_clock = [0.0]


def test_an_evaluation_stops_at_its_wall_time_with_the_returns_so_far(monkeypatch):
    from unizero_mt import evaluate as ev

    monkeypatch.setattr(ev.time, "monotonic", lambda: _clock[0])
    _clock[0] = 0.0
    returns = ev.evaluate(_SlowActor(), 1000, torch.Generator(), max_wall_s=5)
    np.testing.assert_array_equal(returns["Pong"], [5, 5])
    _clock[0] = 0.0
    assert ev.evaluate(_SlowActor(), 1000, torch.Generator())["Pong"].tolist() == [1000, 1000]  # no limit
