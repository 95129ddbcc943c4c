"""On an accelerator nothing may wait on the device per simulation: count the host reads.

A host read of a device value (``.item()``, ``bool(t)``, ``int(t)``, boolean-mask indexing) is a
device sync on CUDA. On a CPU the same calls dispatch the same aten ops, so counting those ops in
the accelerator code path (``host_driven`` off) checks the sync budget without a GPU.
"""
from __future__ import annotations

import traceback

import numpy as np
import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

import unizero_mt.search.mcts as mcts
from unizero_mt.config import SearchConfig
from unizero_mt.data.replay import TaskReplay
from unizero_mt.model.context import Context
from unizero_mt.model.search_inference import start_search
from unizero_mt.model.world_model import WorldModel
from unizero_mt.search import interface

from test_learner import make as make_learner  # the tests' own builders
from test_learner import windows as learner_windows
from test_model import make_model

# Ops whose result the host must see before it can go on (data-dependent values or shapes). On CUDA
# ``bincount`` reads its input's min and max to size its output: counted by name, as on a CPU it reads nothing.
HOST_READS = {"_local_scalar_dense", "nonzero", "masked_select", "unique", "_unique2", "equal", "is_nonzero",
              "bincount"}


class HostReads(TorchDispatchMode):
    """Counts host reads. AdamW's step counters are ignored: they live on the CPU on every device."""

    def __init__(self):
        super().__init__()
        self.count = 0
        self.ops: list[str] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        name = func._schema.name.split("::")[-1]
        if name in HOST_READS and not any("torch/optim" in f.filename for f in traceback.extract_stack()):
            self.count += 1
            self.ops.append(name)
        return func(*args, **(kwargs or {}))


@pytest.fixture
def accelerator_path(monkeypatch):
    monkeypatch.setattr(interface, "host_driven", lambda device: False)


def search_reads(model: WorldModel, simulations: int) -> HostReads:
    roots = 5
    g = torch.Generator().manual_seed(0)
    frames = torch.randint(0, 256, (roots, 3, 64, 64), dtype=torch.uint8, generator=g)
    context = Context(torch.rand(roots, 3, 32, generator=g), torch.randint(0, 6, (roots, 3), generator=g),
                      torch.tensor([0, 1, 2, 3, 3]))
    legal = torch.ones(roots, 6, dtype=torch.bool)
    legal[1, 4:] = False
    task_ids = torch.tensor([0, 1, 0, 1, 1])
    groups = model.task_groups(task_ids)  # built once per run by the actor, as its slots' tasks never change
    with HostReads() as reads, torch.no_grad():
        session, root, _ = start_search(model, frames, task_ids, context, simulations, groups)
        mcts.run_search(session, root, legal, SearchConfig(num_simulations=simulations), add_noise=True,
                        greedy=False, generator=torch.Generator().manual_seed(0))
    return reads


def test_search_host_reads_do_not_grow_with_simulations(accelerator_path):
    """Root step + search with the real model: one read (the legal-action check), none per simulation."""
    model = make_model()
    few, many = search_reads(model, 3), search_reads(model, 20)
    assert many.count == few.count == 1, (few.ops, many.ops)


def test_cpu_path_reads_the_tree_depth_once_per_simulation():
    """The counter sees the reads the CPU path makes on purpose, so a zero above is not blindness:
    per simulation the search reads the tree depth and the session its parents' depth."""
    model = make_model()
    assert search_reads(model, 20).count - search_reads(model, 3).count == 2 * 17


def test_update_host_reads_do_not_grow_with_the_batch():
    """No scalar reads in an update: loss, gradient norm and per-task terms leave in one ``.cpu()``
    copy (the update's only sync on a GPU; on a CPU it dispatches nothing, so it is not counted)."""
    def reads(windows_per_task: int) -> HostReads:
        cfg, _, learner = make_learner()
        batch = learner_windows(cfg, per_task=windows_per_task)
        with HostReads() as counter:
            out = learner.update(batch)
        assert not out.skipped
        return counter

    small, large = reads(1), reads(4)
    assert small.count == large.count == 0, (small.ops, large.ops)


def collect_step_host_reads(actor, replays, steps: int) -> tuple[list[int], list[str]]:
    """Host reads of each of ``steps`` collection steps after an uncounted first one (its contexts are
    empty), and the ops of the last."""
    from unizero_mt.collect import collect_step

    generator = torch.Generator().manual_seed(0)
    collect_step(actor, replays, generator)
    counts = []
    for _ in range(steps):
        with HostReads() as reads:
            collect_step(actor, replays, generator)
        counts.append(reads.count)
    return counts, reads.ops


def test_collect_step_reads_the_device_once_per_env_step(accelerator_path):
    """A whole collection step on real envs: only the legal-action check; search results leave in one copy."""
    from unizero_mt.collect import Actor
    from unizero_mt.hydra_app import compose
    from unizero_mt.run_setup import build_model, legal_actions

    cfg = compose(["tasks=atari2", "+experiment=smoke", "env.num_envs=2", "search.num_simulations=5",
                   "train.device=cpu"])
    legal = legal_actions(cfg, torch.device("cpu"))
    torch.manual_seed(0)
    actor = Actor(build_model(cfg, legal).eval(), cfg, legal, 2, training=True, seed=0)
    replays = [TaskReplay(100, 2, legal.shape[1], k) for k in range(2)]
    counts, ops = collect_step_host_reads(actor, replays, steps=3)
    actor.close()
    assert counts == [1, 1, 1], ops


def test_reanalyze_host_reads_are_one_per_batched_search(accelerator_path, monkeypatch):
    """Buffer reanalyze sizes the heads' packing from the host's task ids: the only read per batched search is
    the legal-action check (a bincount, or the packing's largest count read back, would add more)."""
    from test_reanalyze import filled
    from unizero_mt.learn import reanalyze

    cfg, model, learner = make_learner()
    cfg.train.reanalyze_batch_size = 3
    searches = []
    search = reanalyze._search
    monkeypatch.setattr(reanalyze, "_search", lambda *a, **k: searches.append(1) or search(*a, **k))
    with HostReads() as reads:
        written = reanalyze.reanalyze_buffer(model, filled(), learner.legal, cfg, np.random.default_rng(0),
                                             torch.Generator().manual_seed(0))
    assert written > 0 and len(searches) > 0
    assert reads.count == len(searches), reads.ops
