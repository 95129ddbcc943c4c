"""Acting and the run around the learner, through ``train.Trainer``: after an update phase the acting search is
the learner's weights' search and the contexts are empty; reanalyze writes what a direct search of its rows
gives; a checkpoint restores the weights and continues the run update for update."""
from __future__ import annotations

import copy
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from invariant_setup import MUZERO, perturb_, tiny_config
from unizero_mt.checkpoint import read_checkpoint, weights_digest
from unizero_mt.config import RESUMABLE_KEYS, Config
from unizero_mt.data.replay import sample_balanced
from unizero_mt.distributed import Dist
from unizero_mt.model.context import Context
from unizero_mt.model.sessions import open_search
from unizero_mt.run_folder import RunFolder
from unizero_mt.run_setup import build_learner, build_model, new_replay
from unizero_mt.search.run import search_roots
from unizero_mt.train import Trainer
from unizero_mt.train_state import TrainState

CPU = torch.device("cpu")
RUN = ["train.warmup_env_steps=8", "train.replay_ratio=0.25", "train.collect_steps_per_iter=4",
       "train.reanalyze_freq=0", "train.buffer_capacity=200", "eval.interval=1000", "train.checkpoint_interval=1000",
       "train.env_steps=1000",
       # no health probe: its forward passes rebuild the search's cached packed weights, which would hide a
       # stale cache from the acting check below (health.py checks acting with the probe on, its own way)
       "train.health.enabled=false"]
COLLECT_STEPS = 12  # 24 env steps per task: 6 updates owed


def start_trainer(cfg: Config, run_dir: Path) -> Trainer:
    """A Trainer as ``train.train`` starts one, on one process, without the folder lock."""
    folder = RunFolder(run_dir)
    folder.create()
    config = OmegaConf.to_container(OmegaConf.structured(cfg), enum_to_str=True)
    start = folder.plan_start(config, cfg.train.resume, cfg.train.overwrite, RESUMABLE_KEYS)  # type: ignore[arg-type]
    return Trainer(cfg, folder, Dist(), CPU, start)


def search(actor, model=None):
    """The actor's search from its current observations and contexts, with a fixed generator; ``model``: another
    model's search in the same place."""
    own = actor.model
    if model is not None:
        actor.model = model
    try:
        out, _ = actor.search(torch.Generator().manual_seed(11))
    finally:
        actor.model = own
    return out


@pytest.fixture(scope="module", params=["unizero", "muzero"])
def phase(request, tmp_path_factory) -> Iterator[dict]:
    """A Trainer after its warm-up collection and one update phase, with the searches around it."""
    kind = request.param
    cfg = tiny_config(*(MUZERO if kind == "muzero" else ["train.lr=1e-3"]), *RUN)  # MuZero: its recipe's SGD
    trainer = start_trainer(cfg, tmp_path_factory.mktemp(f"run_{kind}"))
    with trainer.recording():
        trainer.setup()
        trainer.collect(COLLECT_STEPS)
        actor = trainer.actor
        filled = int(actor.context.length.sum())
        kept = copy.deepcopy(actor.context)
        actor.context.clear()
        before = search(actor)  # the weights before the phase, from empty contexts
        actor.context = kept
        trainer.train_owed()
        yield {"kind": kind, "cfg": cfg, "trainer": trainer, "before": before, "filled": filled}
        actor.close()


def test_update_phase_changes_the_weights_the_actor_searches_with(phase):
    trainer, actor = phase["trainer"], phase["trainer"].actor
    assert trainer.state.learner.updates == 6
    if phase["kind"] == "unizero":
        assert phase["filled"] > 0, "the collection left no context to clear"
    assert int(actor.context.length.sum()) == 0, "the contexts cached before the update phase were kept"
    after = search(actor)
    fresh = build_model(phase["cfg"], trainer.legal)
    fresh.load_state_dict(trainer.state.learner.model.state_dict())
    direct = search(actor, fresh)
    torch.testing.assert_close(after.root_value, direct.root_value, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(after.policy, direct.policy, rtol=0, atol=1e-6)
    moved = (after.root_value - phase["before"].root_value).abs().max()
    assert moved > 1e-4, f"the search after the update phase acts as before it (root values moved {moved:.2e})"


def direct_reanalyze(model, replay, slot: int, start: int, cfg: Config, legal: torch.Tensor,
                     generator: torch.Generator) -> torch.Tensor:
    """The policy targets [H, A] of rows start..start+H-1 of ``slot``: one search of those rows' frames, each
    root after the up to search.infer_context rows just before it in its own episode, encoded by ``model``."""
    h, lead = cfg.train.horizon, cfg.search.infer_context
    rows = list(range(start, start + h))
    ids = torch.full((h,), replay.task_id)
    latents = torch.zeros(h, max(lead, 1), model.latent_dim)
    actions = torch.zeros(h, max(lead, 1), dtype=torch.long)
    length = torch.zeros(h, dtype=torch.long)
    with torch.no_grad():
        for i, r in enumerate(rows):
            back: list[int] = []
            while len(back) < lead and r - len(back) - 1 >= 0 and \
                    replay.episode[slot, r - len(back) - 1] == replay.episode[slot, r]:
                back.insert(0, r - len(back) - 1)
            if back:
                frames = torch.from_numpy(replay.frames[slot, back])[None]
                latents[i, :len(back)] = model.encode(frames, ids[:1])[0]
                actions[i, :len(back)] = torch.from_numpy(replay.actions[slot, back])
                length[i] = len(back)
        context = Context(latents[:, :lead], actions[:, :lead], length)
        roots = torch.from_numpy(replay.frames[slot, rows])
        session, root, _ = open_search(model, roots, ids, context, cfg.search.num_simulations, model.task_groups(ids))
        out = search_roots(session, root, legal[ids], cfg.search, add_noise=True, greedy=False, generator=generator)
    return out.policy


def test_reanalyze_writes_at_its_rows_what_a_direct_search_of_them_gives(phase):
    if phase["kind"] == "muzero":
        pytest.skip("MuZero's recipe reanalyzes nothing (train.reanalyze_freq 0)")
    trainer, cfg = phase["trainer"], copy.deepcopy(phase["cfg"])
    tc = cfg.train
    tc.reanalyze_freq, tc.reanalyze_batch_size = 1.0, 2
    cfg.search.num_simulations = 16
    learner = copy.deepcopy(trainer.state.learner)
    learner.cfg, learner.train_cfg = cfg, tc
    perturb_(learner.target, scale=0.5, only=lambda n: "head" in n)  # priors and values that differ by root
    replays = copy.deepcopy(trainer.state.replays)
    before = [r.policy.copy() for r in replays]
    written = learner.maybe_reanalyze(replays, np.random.default_rng(4), torch.Generator().manual_seed(8))
    assert written > 0
    generator = torch.Generator().manual_seed(8)
    draw = np.random.default_rng(4)
    for replay, old in zip(trainer.state.replays, before):  # the same draws, in reanalyze's order
        slots, starts = replay.reanalyze_starts(tc.reanalyze_batch_size, tc.horizon, cfg.search.infer_context,
                                                tc.reanalyze_partition, draw)
        target_replay = replays[replay.task_id]
        expected_rows = set()
        for slot, start in zip(slots.tolist(), starts.tolist()):
            policy = direct_reanalyze(learner.target, replay, slot, start, cfg, trainer.legal, generator)
            acted = replay.has_action[slot, start:start + tc.horizon]  # final-frame rows keep their targets
            np.testing.assert_allclose(target_replay.policy[slot, start:start + tc.horizon][acted],
                                       policy.numpy()[acted], atol=1e-6,
                                       err_msg=f"task {replay.task_id} slot {slot} rows from {start}")
            expected_rows |= {(slot, r) for r in range(start, start + tc.horizon)}
            written -= int(acted.sum())
        changed = {(int(s), int(r)) for s, r in zip(*np.nonzero((target_replay.policy != old).any(-1)))}
        assert changed <= expected_rows and len(changed) > 0
    assert written == 0, "rows written beyond the chosen windows"


def test_checkpoint_restores_the_weights_and_one_more_update_is_the_same(phase, tmp_path):
    trainer = phase["trainer"]
    cfg, s = phase["cfg"], trainer.state
    path = trainer.save_checkpoint()
    torch.manual_seed(1234)  # weights unlike the run's: the load has to bring them
    model = build_model(cfg, trainer.legal)
    own = list(range(len(cfg.tasks.games)))
    restored = TrainState(model, build_learner(model, cfg, trainer.legal), [new_replay(cfg, model, trainer.legal, k)
                                                                           for k in own],
                          list(cfg.tasks.games), np.random.default_rng(99), torch.Generator().manual_seed(99))
    assert weights_digest(model) != weights_digest(s.model)
    ckpt = read_checkpoint(trainer.folder, path, Dist(), CPU, own)
    restored.load(trainer.folder, ckpt)
    assert weights_digest(restored.model) == weights_digest(s.model) == ckpt.rank_state["weights_sha1"]
    assert weights_digest(restored.learner.target) == weights_digest(s.learner.target)
    window = cfg.train.horizon + cfg.train.td_steps
    for state in (s, restored):
        batch = sample_balanced(state.replays, cfg.train.task_batch_size, window, state.rng)
        torch.manual_seed(5)  # the same dropout masks
        assert not state.learner.update(batch).skipped
    assert weights_digest(restored.model) == weights_digest(s.model)
    assert weights_digest(restored.learner.target) == weights_digest(s.learner.target)


def test_a_resumed_trainer_starts_from_the_checkpoints_weights(phase):
    trainer, cfg = phase["trainer"], phase["cfg"]
    path = trainer.save_checkpoint()
    resumed = start_trainer(cfg, trainer.folder.root)
    assert resumed.start.resume_from == path
    resumed.setup()
    try:
        assert weights_digest(resumed.model) == weights_digest(trainer.state.model)
        assert weights_digest(resumed.state.learner.target) == weights_digest(trainer.state.learner.target)
        assert resumed.state.learner.updates == trainer.state.learner.updates
    finally:
        resumed.actor.close()
