"""The accelerator paths against the plain ones across a weight change: the graphed search (``search.cuda_graph``;
off CUDA its static-shape way) equals the eager search after a fused AdamW step between replays, and a pinned,
prefetched update phase equals an unpinned one. CUDA cases skip without a GPU."""
from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from invariant_setup import distinct_windows, Built, tiny_config
from unizero_mt.checkpoint import weights_digest
from unizero_mt.collect import Actor
from unizero_mt.data.prefetch import Prefetcher
from unizero_mt.data.replay import Windows, sample_balanced
from unizero_mt.run_setup import build_learner, build_model, legal_actions, new_replay

CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
DEVICES = ["cpu", pytest.param("cuda", marks=CUDA)]


def built_on(device: str, *overrides: str) -> Built:
    cfg = tiny_config(f"train.device={device}", *overrides)
    torch.manual_seed(0)
    legal = legal_actions(cfg, torch.device(device))
    model = build_model(cfg, legal)
    return Built(cfg, legal, model, build_learner(model, cfg, legal))


def searched(actor: Actor, seed: int = 3):
    generator = torch.Generator(device=actor.device).manual_seed(seed)
    out, _ = actor.search(generator)
    return out


@pytest.mark.parametrize("device", DEVICES)
def test_graphed_search_equals_eager_after_a_fused_adamw_step_between_replays(device: str):
    b = built_on(device, "search.cuda_graph=true", "train.lr=1e-3")
    eager_cfg = copy.deepcopy(b.cfg)
    eager_cfg.search.cuda_graph = eager_cfg.search.static_shapes = False
    graphed = Actor(b.model, b.cfg, b.legal, 2, training=True, seed=0)
    eager = Actor(b.model, eager_cfg, b.legal, 2, training=True, seed=0)
    assert graphed.pool is not None and eager.pool is None
    try:
        np.testing.assert_array_equal(graphed.obs, eager.obs)
        first = searched(graphed), searched(eager)
        assert b.learner.optimizer.defaults.get("fused"), "AdamW is fused on CPU and CUDA"
        for i in range(3):  # weights change in place between the two replays
            assert not b.learner.update(distinct_windows(b, seed=i)).skipped
        second = searched(graphed), searched(eager)
        fresh = build_model(b.cfg, b.legal)  # no cached state: the weights alone
        fresh.load_state_dict(b.model.state_dict())
        eager.model = fresh
        third = second[0], searched(eager)
        for g, e in (first, second, third):
            torch.testing.assert_close(g.root_value, e.root_value, rtol=1e-4, atol=1e-5)
            torch.testing.assert_close(g.policy, e.policy, rtol=0, atol=1e-6)
        moved = (second[0].root_value - first[0].root_value).abs().max()
        assert moved > 1e-4, f"the graphed search did not see the new weights (root values moved {moved:.2e})"
    finally:
        graphed.close()
        eager.close()


def filled_replays(b: Built) -> list:
    replays = [new_replay(b.cfg, b.model, b.legal, k) for k in range(b.legal.shape[0])]
    w = distinct_windows(b, per_task=b.cfg.env.num_envs * 4)
    for k, r in enumerate(replays):
        rows = np.flatnonzero(w.task_ids == k)[:b.cfg.env.num_envs]
        for t in range(w.frames.shape[1]):
            e = len(rows)
            r.add_step(w.frames[rows, t], w.actions[rows, t], w.rewards[rows, t], w.rewards[rows, t],
                       np.zeros(e, bool), w.policy[rows, t], np.zeros(e, np.float32), np.zeros(e, bool),
                       np.zeros_like(w.frames[rows, t]))
    return replays


def phase(b: Built, replays: list, seed: int, pin: bool, background: bool) -> list[Windows]:
    rng = np.random.default_rng(seed)
    window = b.cfg.train.horizon + b.cfg.train.td_steps
    batches = Prefetcher(lambda: sample_balanced(replays, b.cfg.train.task_batch_size, window, rng), 3, rng,
                         pin=pin, background=background)
    drawn = []
    try:
        for batch in batches:
            drawn.append(batch)
            torch.manual_seed(len(drawn))
            assert not b.learner.update(batch).skipped
    finally:
        batches.close()
    return drawn


@CUDA
def test_pinned_prefetched_update_phase_equals_an_unpinned_one():
    results = []
    for pin, background in ((False, False), (True, True)):
        b = built_on("cuda")
        replays = filled_replays(b)
        drawn = phase(b, replays, 5, pin, background)
        results.append((drawn, weights_digest(b.model)))
    (plain, plain_digest), (pinned, pinned_digest) = results
    for p, q in zip(plain, pinned):
        for name in ("frames", "actions", "rewards", "policy", "task_ids"):
            np.testing.assert_array_equal(getattr(p, name), getattr(q, name), err_msg=name)
    assert pinned_digest == plain_digest
