"""Buffer reanalyze: window choice, contexts, write-back into the replay ring, schedule, determinism."""
import numpy as np
import torch

from unizero_mt.data.replay import TaskReplay
from unizero_mt.learn.reanalyze import contexts, reanalyze_buffer

from test_learner import make
from test_replay import fill


def test_write_policy_wraps_the_ring_and_skips_overwritten_and_final_frame_rows():
    replay = TaskReplay(20, 1, 18, 0)  # 20 rows, ring wraps
    fill(replay, 24, end_at={22})  # rows 0..22 steps, row 23 final frame, row 24 a new episode
    assert replay.written[0] == 25  # rows 5..24 stored, at ring rows 5..19, 0..4
    before = replay.policy.copy()
    new = np.full((2, 8, 18), 0.5, np.float32)
    written = replay.write_policy(np.array([0, 0]), np.array([1, 17]), new)  # rows 1..8 and 17..24
    changed = {int(r) for r in np.flatnonzero((replay.policy[0] != before[0]).any(-1))}
    absolute = {5, 6, 7, 8, 17, 18, 19, 20, 21, 22, 24}  # not 1..4 (overwritten), not 23 (final frame)
    assert changed == {r % 20 for r in absolute} and written == len(absolute)
    assert np.all(replay.policy[0, sorted(changed)] == 0.5)


def test_reanalyze_windows_are_distinct_aligned_and_in_the_oldest_part():
    replay = TaskReplay(400, 2, 18, 0)  # 200 rows per slot
    fill(replay, 260)  # slot rows 60..259 stored
    rng = np.random.default_rng(0)
    slots, starts = replay.reanalyze_starts(5, 10, 4, 0.75, rng)
    assert np.all(starts % 10 == 0) and np.all(starts >= 60 + 4) and np.all(starts + 10 <= 60 + 150)
    slots, starts = replay.reanalyze_starts(28, 10, 4, 0.75, rng)  # 14 windows per slot: 70, 80, .., 200
    assert set(zip(slots.tolist(), starts.tolist())) == {(s, x) for s in (0, 1) for x in range(70, 201, 10)}
    assert replay.reanalyze_starts(29, 10, 4, 0.75, rng) is None
    young = TaskReplay(400, 2, 18, 0)
    fill(young, 20)  # nothing overwritten: the stream's start needs no lead
    slots, starts = young.reanalyze_starts(2, 10, 4, 0.75, rng)
    assert sorted(slots.tolist()) == [0, 1] and starts.tolist() == [0, 0]


def test_context_of_each_root_is_the_preceding_rows_of_its_own_episode():
    lead, d = 2, 3
    episode = torch.tensor([[-1, 0, 0, 0, 1, 1]])  # row 0 not stored, an episode starts at row 4
    latents = torch.arange(6.0)[None, :, None].expand(1, 6, d)  # latent of row j is j everywhere
    actions = torch.arange(10, 16)[None]
    ctx = contexts(latents, actions, episode, lead)  # roots: rows 2..5
    assert ctx.length.tolist() == [1, 2, 0, 1]
    for root, row in enumerate(range(2, 6)):
        n = int(ctx.length[root])
        expected = list(range(row - n, row))
        assert ctx.latents[root, :n, 0].tolist() == expected
        assert ctx.actions[root, :n].tolist() == [10 + j for j in expected]


def filled(seed=0):
    """Two tasks' replays, 2 slots each, with an episode end; policy targets uniform."""
    replays = [TaskReplay(200, 2, 18, k) for k in range(2)]
    rng = np.random.default_rng(seed)
    for r in replays:
        for t in range(60):
            r.add_step(rng.integers(0, 255, (2, 3, 64, 64), dtype=np.uint8), rng.integers(0, 18, 2),
                       np.ones(2, np.float32), np.ones(2, np.float32), np.full(2, t == 30),
                       np.full((2, 18), 1 / 18, np.float32), np.zeros(2, np.float32), np.full(2, t == 30),
                       rng.integers(0, 255, (2, 3, 64, 64), dtype=np.uint8))
    return replays


def test_reanalyze_writes_fresh_visit_distributions_into_the_chosen_rows_only():
    cfg, model, learner = make()
    cfg.train.reanalyze_batch_size = 3
    replays = filled()
    before = [r.policy.copy() for r in replays]
    written = reanalyze_buffer(model, replays, learner.legal, cfg, np.random.default_rng(0),
                               torch.Generator().manual_seed(0))
    total = 0
    for r, old in zip(replays, before):
        changed = (r.policy != old).any(-1)  # [slots, rows]
        total += int(changed.sum())
        assert changed[:, 45:].sum() == 0  # only the oldest 75% of the 61 rows
        assert not changed[~r.has_action].any()  # final-frame rows keep theirs
        visits = r.policy[changed] * cfg.search.num_simulations
        np.testing.assert_allclose(visits, visits.round(), atol=1e-4)
        np.testing.assert_allclose(r.policy[changed].sum(-1), 1.0, rtol=1e-5)
        starts = {(s, row - row % 10) for s, row in zip(*np.nonzero(changed))}
        assert len(starts) == 3  # three whole windows of this task
    assert total == written


def test_reanalyze_is_deterministic_given_the_seeds():
    results = []
    for _ in range(2):
        cfg, model, learner = make()
        cfg.train.reanalyze_batch_size = 2
        replays = filled()
        reanalyze_buffer(model, replays, learner.legal, cfg, np.random.default_rng(3), torch.Generator().manual_seed(3))
        results.append(np.stack([r.policy for r in replays]))
    np.testing.assert_array_equal(results[0], results[1])


def test_learner_reanalyzes_after_every_nth_collect_phase_with_the_target_model(monkeypatch):
    cfg, model, learner = make()
    cfg.train.reanalyze_freq = 1 / 3  # the paper's 1/50 at a test's scale: after phases 3, 6, ...
    calls = []
    monkeypatch.setattr("unizero_mt.learn.learner.reanalyze_buffer", lambda m, *a: calls.append(m) or 7)
    done = [learner.maybe_reanalyze([], np.random.default_rng(0), torch.Generator()) for _ in range(7)]
    assert done == [0, 0, 7, 0, 0, 7, 0] and len(calls) == 2 and all(m is learner.target for m in calls)
    resumed = make()[2]
    resumed.train_cfg.reanalyze_freq = 1 / 3
    monkeypatch.setattr("unizero_mt.learn.learner.reanalyze_buffer", lambda m, *a: 7)
    resumed.load_state_dict(learner.state_dict())  # 7 phases done: the next reanalysis follows phase 9
    assert [resumed.maybe_reanalyze([], np.random.default_rng(0), torch.Generator()) for _ in range(3)] == [0, 7, 0]
    cfg.train.reanalyze_freq = 0
    assert all(learner.maybe_reanalyze([], np.random.default_rng(0), torch.Generator()) == 0 for _ in range(60))