"""Real Atari environments through the project's factory, and the reference-score table."""
import numpy as np
import pytest

from unizero_mt.config import EnvBackend, EnvConfig
from unizero_mt.tasks.atari import FULL_ACTION_SPACE, AtariEnvs
from unizero_mt.tasks.registry import GAMES, SUITES, human_normalized_score


def test_suites():
    assert len(SUITES["atari26"]) == 26
    assert SUITES["atari8"] == ["Alien", "Boxing", "ChopperCommand", "Hero", "MsPacman", "Pong",
                                "RoadRunner", "Seaquest"]
    assert set(SUITES["atari8"]) <= set(GAMES)


@pytest.mark.parametrize("game", SUITES["atari26"])
def test_every_game_constructs_resets_and_steps(game):
    envs = AtariEnvs(game, 2, EnvConfig(), full_action_space=True, training=True, seed=0)
    obs = envs.reset()
    assert obs.shape == (2, 3, 64, 64) and obs.dtype == np.uint8
    assert envs.num_actions == FULL_ACTION_SPACE
    rng = np.random.default_rng(0)
    for _ in range(5):
        step = envs.step(rng.integers(0, envs.num_actions, 2))
    assert step.obs.shape == (2, 3, 64, 64) and step.obs.dtype == np.uint8
    assert step.reward.shape == (2,) and step.terminal.dtype == bool
    envs.close()


def test_minimal_action_set_for_single_task():
    envs = AtariEnvs("Pong", 1, EnvConfig(), full_action_space=False, training=True, seed=0)
    assert envs.num_actions == 6
    envs.close()


@pytest.mark.parametrize("backend", list(EnvBackend))
def test_reward_clipping_and_unclipped_return(backend):
    envs = AtariEnvs("Breakout", 2, EnvConfig(backend=backend), full_action_space=False, training=True, seed=3)
    envs.reset()
    rng = np.random.default_rng(0)
    raw_sum = np.zeros(2)
    returns, terminals, ends = [], 0, 0
    for _ in range(3000):
        step = envs.step(rng.integers(0, envs.num_actions, 2))
        raw_sum += step.reward
        assert np.all(np.abs(step.train_reward) <= 1)
        np.testing.assert_array_equal(step.train_reward, np.clip(step.reward, -1, 1))
        terminals += int(step.terminal.sum())
        ends += int(step.episode_end.sum())
        for i in np.flatnonzero(step.episode_end):
            returns.append((step.episode_return[i], raw_sum[i]))
            raw_sum[i] = 0
        if len(returns) >= 2:
            break
    assert len(returns) >= 2, "random Breakout should end episodes within 3000 steps"
    for reported, summed in returns:
        assert reported == pytest.approx(summed)
    assert terminals > ends, "life loss must be a training terminal in Breakout (5 lives)"


def random_steps(envs: AtariEnvs, steps: int, seed: int):
    """Reset, then yield ``steps`` EnvSteps under uniformly random actions."""
    envs.reset()
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        yield envs.step(rng.integers(0, envs.num_actions, envs.num_envs))


def test_life_loss_is_not_terminal_for_evaluation():
    envs = AtariEnvs("Breakout", 2, EnvConfig(), full_action_space=False, training=False, seed=3)
    for step in random_steps(envs, 2000, seed=0):
        np.testing.assert_array_equal(step.terminal & ~step.episode_end, False)
        np.testing.assert_array_equal(step.training_end, step.episode_end)


def test_ended_episode_reports_its_final_frame_apart_from_the_reset_frame():
    envs = AtariEnvs("Breakout", 1, EnvConfig(), full_action_space=False, training=True, seed=1)
    for step in random_steps(envs, 3000, seed=1):
        if step.episode_end[0]:
            assert not np.array_equal(step.final_obs[0], step.obs[0])
            assert step.episode_length[0] > 0
            return
    pytest.fail("no episode ended")


def test_no_sticky_actions():
    from unizero_mt.tasks.atari import make_single_env

    env = make_single_env("Pong", EnvConfig(), full_action_space=True)
    assert env.unwrapped.ale.getFloat("repeat_action_probability") == 0.0
    env.close()


def test_seeding_is_reproducible():
    def rollout():
        envs = AtariEnvs("MsPacman", 2, EnvConfig(), full_action_space=True, training=True, seed=7)
        frames = [envs.reset()]
        for t in range(30):
            frames.append(envs.step(np.full(2, t % 18)).obs)
        envs.close()
        return np.stack(frames)

    np.testing.assert_array_equal(rollout(), rollout())


@pytest.mark.parametrize("backend", list(EnvBackend))
def test_tasks_stepped_concurrently_match_stepping_one_after_another(backend):
    """send() to every task then recv() from each gives the same steps as step() task by task."""
    def rollout(concurrent: bool):
        cfg = EnvConfig(backend=backend)
        envs = [AtariEnvs(game, 2, cfg, full_action_space=True, training=True, seed=k)
                for k, game in enumerate(["Boxing", "Pong"])]
        frames = [np.concatenate([e.reset() for e in envs])]
        rng = np.random.default_rng(0)
        for _ in range(25):
            actions = rng.integers(0, FULL_ACTION_SPACE, (2, 2))
            if concurrent:
                for e, a in zip(envs, actions):
                    e.send(a)
                steps = [e.recv() for e in envs]
            else:
                steps = [e.step(a) for e, a in zip(envs, actions)]
            frames.append(np.concatenate([s.obs for s in steps]))
        for e in envs:
            e.close()
        return np.stack(frames)

    np.testing.assert_array_equal(rollout(concurrent=True), rollout(concurrent=False))


def test_send_and_recv_must_alternate():
    envs = AtariEnvs("Pong", 2, EnvConfig(), full_action_space=True, training=True, seed=0)
    envs.reset()
    with pytest.raises(RuntimeError, match="recv\\(\\) called without send"):
        envs.recv()
    envs.send(np.zeros(2, np.int64))
    with pytest.raises(RuntimeError, match="send\\(\\) called twice"):
        envs.send(np.zeros(2, np.int64))
    assert envs.recv().obs.shape == (2, 3, 64, 64)
    envs.close()


@pytest.mark.parametrize("game, score, expected", [
    ("Pong", -20.7, 0.0), ("Pong", 14.6, 1.0), ("Alien", 600.0, (600 - 227.8) / (7127.7 - 227.8)),
    ("Boxing", 7.0, (7 - 0.1) / (12.1 - 0.1)), ("Freeway", 29.6, 1.0),
])
def test_human_normalized_score(game, score, expected):
    assert human_normalized_score(game, score) == pytest.approx(expected)


def test_minatar_games_draw_64x64_frames_with_noop_starts():
    from unizero_mt.tasks.minatar import MinAtarEnvs

    for game in SUITES["minatar"]:
        envs = MinAtarEnvs(game, 8, EnvConfig(minatar_obs="frames"), full_action_space=True, training=True, seed=0)
        obs = envs.reset()
        assert obs.shape == (8, 3, 64, 64) and obs.dtype == np.uint8 and envs.num_actions == 6
        step = envs.step(np.zeros(8, dtype=np.int64))
        assert step.obs.shape == (8, 3, 64, 64) and step.reward.shape == (8,)
    envs = MinAtarEnvs("MinAtarSpaceInvaders", 8, EnvConfig(minatar_obs="frames"), full_action_space=True,
                       training=False, seed=0)
    frames = envs.reset()
    assert len({f.tobytes() for f in frames}) > 1, "no-op starts must vary a deterministic game's episodes"
    minimal = MinAtarEnvs("MinAtarBreakout", 1, EnvConfig(), full_action_space=False, training=True, seed=0)
    assert minimal.num_actions == 3


def test_minatar_planes_are_the_games_own_state():
    from unizero_mt.tasks.minatar import MinAtarEnvs, state_channels

    assert [state_channels(g) for g in ("MinAtarBreakout", "MinAtarAsterix", "MinAtarFreeway", "MinAtarSeaquest",
                                        "MinAtarSpaceInvaders")] == [4, 4, 7, 10, 6]
    envs = MinAtarEnvs("MinAtarBreakout", 3, EnvConfig(), full_action_space=True, training=True, seed=0)
    obs = envs.reset()
    assert obs.shape == (3, 4, 10, 10) and obs.dtype == np.uint8 and set(np.unique(obs)) <= {0, 1}
    np.testing.assert_array_equal(obs[0], envs._envs[0].state().transpose(2, 0, 1))


def test_minatar_episode_end_resets_only_the_ended_envs():
    from unizero_mt.tasks.minatar import MinAtarEnvs

    envs = MinAtarEnvs("MinAtarBreakout", 4, EnvConfig(), full_action_space=True, training=True, seed=0)
    for step in random_steps(envs, 2000, seed=0):
        ended = step.episode_end
        if ended.any() and not ended.all():
            np.testing.assert_array_equal(step.obs[~ended], step.final_obs[~ended])
            assert all(not np.array_equal(step.obs[i], step.final_obs[i]) for i in np.flatnonzero(ended))
            assert np.isfinite(step.episode_return[ended]).all() and np.isnan(step.episode_return[~ended]).all()
            return
    pytest.fail("no episode ended in one env alone")


def test_minatar_random_scores_match_the_published_breakout_reference():
    """MinAtar's own random-play protocol (sticky actions 0.1, no no-op starts), through the agents' envs."""
    from unizero_mt.tasks.minatar import MINATAR_STICKY_ACTION_PROB, random_policy_returns
    from unizero_mt.tasks.registry import MINATAR_README_RANDOM_BREAKOUT

    mean, stderr = MINATAR_README_RANDOM_BREAKOUT
    cfg = EnvConfig(sticky_action_prob=MINATAR_STICKY_ACTION_PROB, noop_max=0)
    returns = random_policy_returns("MinAtarBreakout", 1000, cfg, 2000, full_action_space=True, seed=0)
    assert abs(returns.mean() - mean) < 3 * np.hypot(stderr, returns.std() / np.sqrt(len(returns)))


@pytest.mark.parametrize("game", [
    "MinAtarBreakout", "MinAtarSeaquest", "MinAtarAsterix",
    pytest.param("MinAtarSpaceInvaders", marks=pytest.mark.slow),  # ~30 s
    pytest.param("MinAtarFreeway", marks=pytest.mark.slow),  # 2500-step episodes: ~30 s
])
def test_minatar_random_scores_lie_in_a_fresh_measurement_s_ci_on_the_agents_protocol(game):
    """A new seed's 1000 episodes in the agents' evaluation envs (no sticky actions, 0..30 no-op starts, the full
    action set, the study's 2,000-step cap): the registry's score lies within their 95% CI."""
    from unizero_mt.tasks.minatar import random_policy_returns
    from unizero_mt.tasks.random_scores import STUDY_MAX_EPISODE_STEPS, mean_ci

    returns = random_policy_returns(game, 1000, EnvConfig(), STUDY_MAX_EPISODE_STEPS, full_action_space=True, seed=1)
    mean, half = mean_ci(returns)
    assert abs(GAMES[game].random_score - mean) <= half


def test_sticky_actions_repeat_the_previous_action():
    from unizero_mt.tasks.minatar import random_policy_returns

    sticky = random_policy_returns("MinAtarBreakout", 300, EnvConfig(sticky_action_prob=0.9), 2000, True, seed=0)
    plain = random_policy_returns("MinAtarBreakout", 300, EnvConfig(), 2000, True, seed=0)
    assert not np.array_equal(sticky, plain)


@pytest.mark.parametrize("game, score, expected", [
    ("MinAtarBreakout", 0.740, 0.0), ("MinAtarBreakout", 1.48, 1.0), ("MinAtarSeaquest", 0.0, -1.0),
    ("Pong", -41.4, -1.0),
])
def test_random_normalized_score(game, score, expected):
    from unizero_mt.tasks.registry import random_normalized_score

    assert random_normalized_score(game, score) == pytest.approx(expected)
    with pytest.raises(ValueError, match="Freeway: random score is 0"):
        random_normalized_score("Freeway", 1.0)
