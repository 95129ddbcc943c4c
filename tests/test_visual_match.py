"""VisualMatch: phase lengths, where the colour shows, which block pays, seeding, and the memory gap
between a policy that remembers the colour and one that does not (fixed seeds: these never flake)."""
import numpy as np
import pytest
import torch

from unizero_mt.tasks.visual_match import (
    APPLE, BLOCKS, BLUE, FLOOR, GREEN, NUM_ACTIONS, OBS_SHAPE, PALETTE, RED, REWARD_ROOM,
    TARGET_COLOURS, VisualMatchEnvs, episode_steps, render)

NORTH, SOUTH, WEST, EAST = range(4)


def colours_in(obs: np.ndarray) -> np.ndarray:
    """[N, 3] bool: which of blue, red, green appear in each view [N, 3, 5, 5]."""
    pixels = obs.transpose(0, 2, 3, 1)  # [N, 5, 5, 3]
    return np.stack([(pixels == PALETTE[c]).all(-1).any((1, 2)) for c in TARGET_COLOURS], axis=1)


def towards(pos: np.ndarray, block: np.ndarray) -> np.ndarray:
    """Moves [N] from reward-room positions [N, 2] to blocks (colour indices [N]): up the corridor, across, up."""
    col = np.array([BLOCKS[c][1] for c in TARGET_COLOURS])[block]
    return np.where(pos[:, 0] > 2, NORTH, np.where(pos[:, 1] < col, EAST, np.where(pos[:, 1] > col, WEST, NORTH)))


def play(envs: VisualMatchEnvs, choose_block, seed: int) -> np.ndarray:
    """Each env's first episode with random moves before the reward phase and ``towards(choose_block(...))``
    in it; returns the rewards [N]."""
    rng = np.random.default_rng(seed)
    obs = envs.reset()
    seen = colours_in(obs).argmax(1)  # the colour a remembering policy keeps
    block = None
    done = np.zeros(envs.num_envs, bool)
    rewards = np.zeros(envs.num_envs)
    for _ in range(envs.max_steps):
        in_reward = envs.phase() == 2
        if in_reward.any() and block is None:
            block = choose_block(seen, rng)
        actions = rng.integers(0, NUM_ACTIONS, envs.num_envs)
        if block is not None:
            actions = np.where(in_reward, towards(envs.pos, block), actions)
        out = envs.step(actions)
        rewards[~done & out.episode_end] = out.reward[~done & out.episode_end]
        done |= out.episode_end
    assert done.all()
    return rewards


def test_phase_lengths_and_timeout():
    memory = 3
    envs = VisualMatchEnvs(5, memory, seed=0)
    obs = envs.reset()
    assert obs.shape == (5, *OBS_SHAPE) and obs.dtype == np.uint8
    phases = []
    for t in range(episode_steps(memory)):
        phases.append(envs.phase().copy())
        out = envs.step(np.full(5, SOUTH))  # south never reaches a block: the reward phase times out
        last = t == episode_steps(memory) - 1
        assert (out.episode_end == last).all() and (out.terminal == last).all() and not out.truncated.any()
        assert (out.reward == 0).all()
    assert (out.episode_length == 1 + memory + 15).all() and (out.episode_return == 0).all()
    assert [int(p[0]) for p in phases] == [0] + [1] * memory + [2] * 15
    assert (envs.phase() == 0).all() and (envs.steps == 0).all()  # auto-reset


def test_colour_visible_only_in_exploration():
    envs = VisualMatchEnvs(300, 4, seed=1)
    obs = envs.reset()
    rng = np.random.default_rng(1)
    for _ in range(episode_steps(4)):
        phase, target = envs.phase(), envs.target.copy()
        seen = colours_in(obs)
        explore = phase == 0
        assert (seen[explore] == np.eye(3, dtype=bool)[target[explore]]).all()  # exactly the target colour
        assert not seen[phase == 1].any()  # no block colour among apples
        reward = phase == 2  # the same three blocks whatever the target: the view depends on the position only
        assert (obs[reward] == render(np.broadcast_to(REWARD_ROOM, (reward.sum(), *REWARD_ROOM.shape)),
                                      envs.pos[reward])).all()
        obs = envs.step(rng.integers(0, NUM_ACTIONS, 300)).obs
    assert set(np.unique(envs.target)) == {0, 1, 2}


@pytest.mark.parametrize("memory", [0, 2])
def test_exactly_the_matching_block_pays(memory):
    """Every (target, block) pair: the episode ends on reaching the block, paying 1 only for the target's colour;
    the middle block is 4 reward-phase moves away, the side ones 7."""
    n = 90
    envs = VisualMatchEnvs(n, memory, seed=2)
    block = np.arange(n) % 3
    envs.reset()
    target = envs.target.copy()
    reward, length, last_view = np.full(n, np.nan), np.zeros(n, np.int64), np.zeros((n, *OBS_SHAPE), np.uint8)
    for _ in range(episode_steps(memory)):
        actions = np.where(envs.phase() == 2, towards(envs.pos, block), NORTH)
        out = envs.step(actions)
        first = out.episode_end & np.isnan(reward)
        assert (out.terminal == out.episode_end).all()
        reward[first], length[first], last_view[first] = out.reward[first], out.episode_length[first], out.final_obs[
            first]
    assert set(zip(target.tolist(), block.tolist())) == {(t, b) for t in range(3) for b in range(3)}
    assert (reward == (block == target)).all()
    assert (length == 1 + memory + np.where(block == 1, 4, 7)).all()
    below = last_view.transpose(0, 2, 3, 1)[:, 3, 2]  # the cell under the agent: floor, the agent left it
    assert (below == PALETTE[FLOOR]).all()
    assert REWARD_ROOM[1][[2, 5, 8]].tolist() == [BLUE, RED, GREEN]  # the fixed symbol-colour map


def test_apples_pay_nothing_and_walls_block():
    envs = VisualMatchEnvs(200, 40, seed=4)
    envs.reset()
    out = envs.step(np.full(200, NORTH))  # exploration: boxed in, the move fails; then the apple room
    assert (envs.pos == [5, 5]).all() and (envs.grid == APPLE).sum(axis=(1, 2)).tolist() == [10] * 200
    rng = np.random.default_rng(4)
    ate = 0
    for _ in range(40):
        before = (envs.grid == APPLE).sum()
        out = envs.step(rng.integers(0, NUM_ACTIONS, 200))
        ate += max(before - (envs.grid == APPLE).sum(), 0)
        assert (out.reward == 0).all()
        assert ((envs.pos >= 1) & (envs.pos <= [5, 9])).all()  # inside the walls
    assert ate > 100  # random walks do eat apples
    walls = VisualMatchEnvs(4, 3, seed=5)
    walls.reset()
    walls.step(np.zeros(4, np.int64))
    walls.step(np.array([NORTH, SOUTH, WEST, EAST]))  # from (5, 5); row 6 is wall
    assert walls.pos.tolist() == [[4, 5], [5, 5], [5, 4], [5, 6]]


def test_seeded_reproducibility():
    def run(seed: int) -> tuple[np.ndarray, np.ndarray]:
        envs = VisualMatchEnvs(8, 5, seed=seed)
        rng = np.random.default_rng(0)
        frames, rewards = [envs.reset()], []
        for _ in range(60):
            out = envs.step(rng.integers(0, NUM_ACTIONS, 8))
            frames.append(out.obs)
            rewards.append(out.reward)
        return np.stack(frames), np.stack(rewards)

    a, b, c = run(7), run(7), run(8)
    assert (a[0] == b[0]).all() and (a[1] == b[1]).all()
    assert not (a[0] == c[0]).all()


def test_oracle_always_succeeds_memoryless_a_third():
    n = 3000
    remembered = play(VisualMatchEnvs(n, 10, seed=11), lambda seen, rng: seen, seed=11)
    assert remembered.mean() == 1.0
    guessed = play(VisualMatchEnvs(n, 10, seed=12), lambda seen, rng: rng.integers(0, 3, seen.size), seed=12)
    # 1/3 with a standard error of 0.0086 over 3000 episodes: these bounds are > 4 standard errors away.
    assert 0.296 < guessed.mean() < 0.370


def test_bad_input():
    with pytest.raises(ValueError, match="memory_length"):
        VisualMatchEnvs(2, -1, seed=0)
    envs = VisualMatchEnvs(2, 1, seed=0)
    envs.reset()
    with pytest.raises(ValueError, match="actions"):
        envs.step(np.array([0, 4]))


def test_config_derives_the_window_and_refuses_a_short_one():
    from unizero_mt.config import ConfigError, validate
    from unizero_mt.hydra_app import compose

    cfg = compose(["+experiment=visual_match", "env.memory_length=20"])
    assert (cfg.train.horizon, cfg.search.infer_context) == (36, 35) and cfg.train.reanalyze_freq == 0
    assert (cfg.model.latent_dim, cfg.model.nhead) == (64, 4)
    cfg.train.horizon = 35
    with pytest.raises(ConfigError, match="train.horizon"):
        validate(cfg)
    cfg.train.horizon, cfg.search.infer_context = 36, 30
    with pytest.raises(ConfigError, match="search.infer_context"):
        validate(cfg)
    cfg.search.infer_context, cfg.train.buffer_capacity = 35, 200
    with pytest.raises(ConfigError, match="train.buffer_capacity"):
        validate(cfg)


def test_encoder_and_model_take_views():
    from unizero_mt.hydra_app import compose
    from unizero_mt.run_setup import build_model, legal_actions, new_replay

    cfg = compose(["+experiment=visual_match", "env.memory_length=1"])
    legal = legal_actions(cfg, torch.device("cpu"))
    model = build_model(cfg, legal)
    assert legal.shape == (1, NUM_ACTIONS) and model.obs_shape == OBS_SHAPE
    envs = VisualMatchEnvs(3, 1, seed=0)
    z = model.encode(torch.from_numpy(envs.reset()))
    assert z.shape == (3, 64) and torch.allclose(z.view(3, 8, 8).sum(-1), torch.ones(3, 8))  # SimNorm groups
    assert new_replay(cfg, model, legal, 0).frames.shape[2:] == OBS_SHAPE


def test_search_over_a_long_context_equals_the_full_forward():
    """At H = 41 with a full 40-step context (memory_length 25), a path 12 levels deep sees exactly what a
    full forward over context, root and path sees: the root cache and the gathered path fit the window."""
    from unizero_mt.config import ModelConfig
    from unizero_mt.model import ContextWindow, WorldModel, start_search
    from unizero_mt.model.representation import ObsSpec

    torch.manual_seed(0)
    cfg = ModelConfig(latent_dim=32, nlayer=2, nhead=4, encoder_channels=16, head_hidden=32, dropout=0.0)
    h, roots, depth = 41, 2, 12
    model = WorldModel(cfg, 1, NUM_ACTIONS, horizon=h, obs=ObsSpec.views()).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    envs = VisualMatchEnvs(roots, 25, seed=0)
    views = torch.from_numpy(envs.reset())
    window = ContextWindow(roots, h - 1, cfg.latent_dim, "cpu")
    slots, tasks = torch.arange(roots), torch.zeros(roots, dtype=torch.long)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for _ in range(h - 1):
            out = envs.step(np.zeros(roots, np.int64))
            window.push(slots, model.encode(torch.from_numpy(out.obs)), torch.randint(0, NUM_ACTIONS, (roots,), generator=g))
        ctx = window.gather(slots)
        session, root, _ = start_search(model, views, tasks, ctx, depth)
        actions = torch.randint(0, NUM_ACTIONS, (depth, roots), generator=g)
        evals = [session.expand(torch.full((roots,), k), actions[k], torch.full((roots,), k + 1)) for k in range(depth)]
        lat = torch.cat([ctx.latents, session.latents[:, :depth + 1]], 1)  # [R, 40 + 13, D]
        act = torch.cat([ctx.actions, actions.T, torch.zeros(roots, 1, dtype=torch.long)], 1)
        ref = model.forward_latents(lat, act, tasks)
    for k, e in enumerate(evals, start=1):
        t = h - 1 + k  # the child's step
        torch.testing.assert_close(session.latents[:, k], ref.next_latents[:, t - 1], atol=1e-5, rtol=0)
        torch.testing.assert_close(e.prior_logits, ref.policy_logits[:, t], atol=1e-5, rtol=0)
        torch.testing.assert_close(e.value, model.support.to_scalar(ref.value_logits[:, t]), atol=1e-4, rtol=1e-5)
    torch.testing.assert_close(root.prior_logits, ref.policy_logits[:, h - 1], atol=1e-5, rtol=0)


@pytest.mark.parametrize("from_start", [False, True])
def test_bootstrap_values_see_the_window_start_only_when_asked(from_start):
    """train.bootstrap_from_window_start: the n-step bootstrap values depend on the window's first view (the
    colour) only when on; the latent targets are the same either way."""
    from unizero_mt.data.replay import TaskReplay
    from unizero_mt.hydra_app import compose
    from unizero_mt.learn.learner import Learner, to_device
    from unizero_mt.run_setup import build_model, legal_actions

    cfg = compose(["+experiment=visual_match", "env.memory_length=2", "model.dropout=0", "train.precision=fp32",
                   f"train.bootstrap_from_window_start={from_start}"])
    legal = legal_actions(cfg, torch.device("cpu"))
    torch.manual_seed(0)
    model = build_model(cfg, legal)
    with torch.no_grad():  # off the zero-initialized value head
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.1)
    learner = Learner(model, cfg, legal)
    rng = np.random.default_rng(0)
    window = cfg.train.horizon + cfg.train.td_steps
    replay = TaskReplay(4 * window, 1, NUM_ACTIONS, 0, OBS_SHAPE)
    for _ in range(window):
        replay.add_step(rng.integers(0, 255, (1, *OBS_SHAPE), dtype=np.uint8), rng.integers(0, 4, 1),
                        np.zeros(1, np.float32), np.zeros(1, np.float32), np.zeros(1, bool),
                        np.full((1, 4), 0.25, np.float32), np.zeros(1, np.float32), np.zeros(1, bool),
                        np.zeros((1, *OBS_SHAPE), np.uint8))
    w = replay.sample(1, window, rng)
    other = copy_windows(w)
    other.frames[:, 0] = 255 - other.frames[:, 0]
    groups = learner.model.task_groups(torch.zeros(1, dtype=torch.long))
    latents, values, _ = learner._targets(to_device(w, torch.device("cpu")), groups)
    latents2, values2, _ = learner._targets(to_device(other, torch.device("cpu")), groups)
    torch.testing.assert_close(latents, latents2)
    assert (not torch.allclose(values, values2)) == from_start


def copy_windows(w):
    from dataclasses import fields, replace

    return replace(w, **{f.name: getattr(w, f.name).copy() for f in fields(w)})


@pytest.mark.parametrize("kind", ["unizero", "muzero"])
def test_train_smoke_runs_end_to_end(tmp_path, kind):
    """`python -m unizero_mt.train +experiment=visual_match env.memory_length=1` at a tiny budget, for both world
    models: collect, update, evaluate, checkpoint; the evaluation's return is a success rate."""
    import csv
    import os
    import subprocess
    import sys

    run = tmp_path / "run"
    args = ["+experiment=visual_match", f"model.kind={kind}", "env.memory_length=1", "env.num_envs=2", "search.num_simulations=2",
            "train.env_steps=60", "train.warmup_env_steps=40", "train.task_batch_size=2", "train.buffer_capacity=400",
            "train.collect_steps_per_iter=10", "train.checkpoint_interval=60", "eval.interval=60", "eval.episodes=2",
            "logging.progress_interval_s=0", f"hydra.run.dir={run}"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    out = subprocess.run([sys.executable, "-m", "unizero_mt.train", *args], capture_output=True, text=True,
                         timeout=600, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    rows = list(csv.DictReader(open(run / "metrics" / "eval.csv")))
    assert rows and 0.0 <= float(rows[-1]["return_mean"]) <= 1.0 and int(rows[-1]["updates"]) > 0

    from analysis.visual_match_choices import CHOICE_SEED, block_choices

    counts = block_choices(run, episodes=6)  # [target, outcome]: each episode's first target, counted once
    fresh = VisualMatchEnvs(6, 1, seed=CHOICE_SEED)  # the same envs as the actor's: their first targets
    fresh.reset()
    assert counts.shape == (3, 4) and counts.sum() == 6
    assert counts.sum(1).tolist() == np.bincount(fresh.target, minlength=3).tolist()
