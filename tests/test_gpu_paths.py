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


def test_a_gpu_checkpoint_saves_and_restores_the_cuda_rng(monkeypatch, tmp_path):
    """Dropout on a GPU draws from the device's default generator: a resume must continue it."""
    from types import SimpleNamespace

    from unizero_mt.checkpoint import Checkpoint
    from unizero_mt.train_state import TrainState
    from test_model import make_model

    restored = []
    monkeypatch.setattr(torch.cuda, "get_rng_state", lambda device=None: torch.tensor([3, 1, 4], dtype=torch.uint8))
    monkeypatch.setattr(torch.cuda, "set_rng_state", lambda state, device=None: restored.append((state, device)))
    gpu = torch.device("cuda", 0)
    search_rng = SimpleNamespace(device=gpu, get_state=lambda: torch.zeros(1), set_state=lambda s: None)
    model = make_model()
    state = TrainState(model, SimpleNamespace(load_state_dict=lambda s: None), [], [], np.random.default_rng(0),
                       search_rng)
    saved = state.rank_state_dict()
    assert saved["cuda_rng"].tolist() == [3, 1, 4]
    ckpt = Checkpoint(tmp_path, {"model": model.state_dict(), "learner": {}, "env_steps": 0, "wall_time_s": 0.0},
                      saved)
    state.load(None, ckpt)
    assert len(restored) == 1 and restored[0][0].tolist() == [3, 1, 4] and restored[0][1] == gpu
    cpu_state = TrainState(model, None, [], [], np.random.default_rng(0), torch.Generator())
    assert "cuda_rng" not in cpu_state.rank_state_dict()  # a CPU's one stream is torch_rng


def test_each_local_rank_takes_a_visible_gpu_modulo_their_count(monkeypatch):
    """Where Slurm shows each task only its own GPU, LOCAL_RANK 1 must still pick cuda:0."""
    picked = []
    monkeypatch.setattr(torch.cuda, "set_device", picked.append)
    for visible, local_rank, index in ((1, 1, 0), (4, 1, 1), (2, 3, 1)):
        monkeypatch.setattr(torch.cuda, "device_count", lambda: visible)
        ctx = distributed.Dist(rank=local_rank, world=4, local_rank=local_rank)
        assert distributed.rank_device(torch.device("cuda"), ctx) == torch.device("cuda", index)
    assert picked == [0, 1, 1]


def test_cpu_threads_come_from_the_allocation_split_over_local_ranks(monkeypatch):
    from unizero_mt import run_setup

    monkeypatch.setattr(run_setup.os, "sched_getaffinity", lambda pid: set(range(32)))  # a cpuset of 32
    monkeypatch.setattr(run_setup.os, "cpu_count", lambda: 256)  # the node's cores, not ours
    monkeypatch.setattr(run_setup.Path, "read_text", lambda self: "max 100000")  # no cgroup quota
    monkeypatch.delenv("SLURM_CPUS_PER_TASK", raising=False)
    monkeypatch.delenv("LOCAL_WORLD_SIZE", raising=False)
    assert run_setup.allocated_cpus() == 32 and run_setup.default_cpu_threads() == 16
    monkeypatch.setenv("LOCAL_WORLD_SIZE", "4")  # torchrun: four processes share the 32
    assert run_setup.default_cpu_threads() == 4
    monkeypatch.setenv("SLURM_CPUS_PER_TASK", "8")
    assert run_setup.allocated_cpus() == 8 and run_setup.default_cpu_threads() == 1
    monkeypatch.setattr(run_setup.Path, "read_text", lambda self: "300000 100000")  # 3 CPUs of quota
    assert run_setup.allocated_cpus() == 3


class _WeightCasts(torch.utils._python_dispatch.TorchDispatchMode):
    """Counts bf16 casts of the given parameters (autocast's weight copies)."""

    def __init__(self, params):
        super().__init__()
        self.ptrs = {p.data_ptr() for p in params}
        self.casts = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if (func.__name__.startswith("_to_copy") and kwargs.get("dtype") == torch.bfloat16
                and args[0].data_ptr() in self.ptrs):
            self.casts += 1
        return func(*args, **kwargs)


def test_reanalyze_casts_each_target_weight_to_bf16_once_per_autocast_region():
    """The target model's weights are cast once per reanalyze, not once per simulation."""
    from test_learner import make as make_learner
    from test_reanalyze import filled
    from unizero_mt.learn.reanalyze import reanalyze_buffer

    def casts(simulations: int) -> int:
        cfg, _, learner = make_learner()
        cfg.search.num_simulations, cfg.train.reanalyze_batch_size = simulations, 1
        target = learner.target
        with _WeightCasts(target.transformer.parameters()) as counter, torch.autocast("cpu", dtype=torch.bfloat16):
            reanalyze_buffer(target, filled(), learner.legal, cfg, np.random.default_rng(0), torch.Generator())
        return counter.casts

    few, many = casts(2), casts(8)
    assert few == many > 0


def _replays():
    from test_reanalyze import filled

    return filled()


@pytest.mark.parametrize("background", [False, True])
def test_prefetched_batches_and_rng_stream_equal_drawing_each_batch_before_its_update(background):
    """The thread draws the same batches in the same order; ``rng_state`` is the state before the batch of
    the update in flight (what a mid-phase save keeps) and, after the phase, the sequential state."""
    from unizero_mt.data.prefetch import Prefetcher
    from unizero_mt.data.replay import sample_balanced

    replays = _replays()
    sequential_rng = np.random.default_rng(5)
    before, expected = [], []
    for _ in range(4):
        before.append(sequential_rng.bit_generator.state)
        expected.append(sample_balanced(replays, 3, 15, sequential_rng))
    rng = np.random.default_rng(5)
    batches = Prefetcher(lambda: sample_balanced(replays, 3, 15, rng), 4, rng, pin=False, background=background)
    for i, batch in enumerate(batches):
        assert batches.rng_state == before[i]  # a save during update i redraws batch i on resume
        for name in ("frames", "actions", "policy", "task_ids", "start"):
            np.testing.assert_array_equal(getattr(batch, name), getattr(expected[i], name))
    batches.close()
    assert rng.bit_generator.state == sequential_rng.bit_generator.state == batches.rng_state


def test_a_prefetcher_stopped_early_ends_its_thread_and_a_draw_error_reaches_the_update():
    from unizero_mt.data.prefetch import Prefetcher

    rng = np.random.default_rng(0)
    batches = Prefetcher(lambda: rng.random(), 100, rng, pin=False, background=True)
    next(iter(batches))
    batches.close()
    assert not batches._thread.is_alive()

    def fail():
        raise OSError("replay file gone")

    with pytest.raises(OSError, match="replay file gone"):
        list(Prefetcher(fail, 3, rng, pin=False, background=True))


def test_a_save_during_an_update_phase_keeps_the_state_before_the_batch_in_use():
    from unizero_mt.data.prefetch import Prefetcher
    from unizero_mt.data.replay import sample_balanced
    from test_model import make_model
    from unizero_mt.train_state import TrainState

    replays, rng = _replays(), np.random.default_rng(1)
    state = TrainState(make_model(), None, [], [], rng, torch.Generator())
    start = rng.bit_generator.state
    state.batches = Prefetcher(lambda: sample_balanced(replays, 2, 15, rng), 3, rng, pin=False, background=True)
    next(iter(state.batches))  # update 0 in flight, batch 1 drawn or being drawn
    assert state.rank_state_dict()["numpy_rng"] == start
    state.batches.close()


def test_cuda_settings_follow_train_tf32_and_turn_on_cudnn_benchmark():
    from unizero_mt.precision import configure_cuda

    saved = (torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32, torch.backends.cudnn.benchmark)
    try:
        assert configure_cuda(torch.device("cpu"), True) is None
        for tf32 in (True, False):
            line = configure_cuda(torch.device("cuda"), tf32)
            assert torch.backends.cuda.matmul.allow_tf32 is tf32 and torch.backends.cudnn.allow_tf32 is tf32
            assert torch.backends.cudnn.benchmark and f"TF32 matmuls {'on' if tf32 else 'off'}" in line
    finally:
        (torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32, torch.backends.cudnn.benchmark) = saved


def test_pyproject_and_readme_state_the_torch_floor_the_autocast_queries_need():
    """``torch.is_autocast_enabled(device_type)`` and ``torch.get_autocast_dtype`` are new in torch 2.4."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    floor = re.search(r'"torch>=([\d.]+)"', (root / "pyproject.toml").read_text()).group(1)
    assert floor == "2.4" and f"torch ≥ {floor} is needed" in (root / "README.md").read_text()


def test_training_with_the_prefetch_thread_equals_training_without(tmp_path, monkeypatch):
    """The thread a GPU run uses, forced on a CPU: the same losses and RNG streams as drawing inline."""
    import functools

    import pandas as pd

    from unizero_mt import train as train_module
    from unizero_mt.data.prefetch import Prefetcher
    from unizero_mt.hydra_app import compose

    cfg = compose(["tasks=atari2", "+experiment=smoke", "train.env_steps=40", "train.warmup_env_steps=32",
                   "train.replay_ratio=0.25", "train.collect_steps_per_iter=4", "train.checkpoint_interval=40",
                   "eval.interval=40",
                   "eval.episodes=1", "eval.max_episode_steps=2", "train.task_batch_size=2", "train.device=cpu",
                   "logging.progress_interval_s=0"])
    runs = {}
    for background in (False, True):
        monkeypatch.setattr(train_module, "Prefetcher", functools.partial(_forced, Prefetcher, background))
        run = tmp_path / f"background_{background}"
        train_module.train(cfg, run)
        ckpt = run / "checkpoints" / (run / "checkpoints" / "latest").read_text()
        runs[background] = (pd.read_csv(run / "metrics" / "train.csv"), torch.load(ckpt / "rank_0.pt",
                                                                                   weights_only=False))
    (inline, inline_rng), (threaded, threaded_rng) = runs[False], runs[True]
    assert len(inline) > 0 and inline.loss_total.equals(threaded.loss_total)
    assert inline_rng["numpy_rng"] == threaded_rng["numpy_rng"]
    assert inline_rng["weights_sha1"] == threaded_rng["weights_sha1"]


def _forced(cls, thread, *args, **kwargs):
    return cls(*args, **{**kwargs, "background": thread})
