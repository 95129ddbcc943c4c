"""Real dm_control suite tasks behind the batched env interface (skipped without the `dmc` extra)."""
import dataclasses
import os
import re
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("dm_control")

from dm_control import suite  # noqa: E402

from unizero_mt.config import Config, ConfigError, EnvConfig, validate  # noqa: E402
from unizero_mt.tasks.dmc import DmcEnvs  # noqa: E402
from unizero_mt.tasks.factory import make_envs  # noqa: E402
from unizero_mt.tasks.registry import DMC_MAX_RETURN, DMC_TASKS, GAMES, SUITES, human_normalized_score  # noqa: E402

# The task column of the paper's DMControl table (UniZero vs DreamerV3), as printed there.
PAPER_TASKS = """acrobot-swingup cartpole-balance cartpole-balance_sparse cartpole-swingup cartpole-swingup_sparse
cheetah-run ball_in_cup-catch finger-spin finger-turn_easy finger-turn_hard hopper-hop hopper-stand
pendulum-swingup reacher-easy reacher-hard walker-run walker-stand walker-walk""".split()


def test_dmc18_is_the_papers_table_and_every_task_has_a_config():
    assert len(SUITES["dmc18"]) == 18
    assert [f"{DMC_TASKS[n].domain}-{DMC_TASKS[n].task}" for n in SUITES["dmc18"]] == PAPER_TASKS
    conf = Path(__file__).resolve().parent.parent / "conf" / "tasks"
    suite_games = re.findall(r"^  - (\w+)$", (conf / "dmc18.yaml").read_text(), re.M)
    assert suite_games == SUITES["dmc18"]
    for name in SUITES["dmc18"]:
        info = GAMES[name]
        assert info.kind == "dmc" and info.human_score is None
        assert 0.0 <= info.random_score < DMC_MAX_RETURN
        assert f"games: [{name}]" in (conf / f"{name}.yaml").read_text()
        assert np.isnan(human_normalized_score(name, 500.0))


def test_registry_dims_match_dm_control_specs():
    for name, spec in DMC_TASKS.items():
        env = suite.load(spec.domain, spec.task, task_kwargs={"random": 0})
        obs = env.observation_spec()
        assert sum(int(np.prod(v.shape)) for v in obs.values()) == spec.obs_dim, name
        act = env.action_spec()
        assert act.shape == (spec.action_dim,), name
        assert np.all(act.minimum == -1.0) and np.all(act.maximum == 1.0), name


def test_batch_matches_single_dm_control_envs_with_action_repeat():
    """Env i is dm_control seeded seed + i, the obs is its sorted keys raveled, the reward sums 2 frames."""
    name, seed = "finger_turn_easy", 7  # 5 observation arrays (one scalar), 2 action dims
    spec = DMC_TASKS[name]
    envs = DmcEnvs(name, 3, EnvConfig(), seed=seed)
    obs = envs.reset()
    assert obs.shape == (3, spec.obs_dim) and obs.dtype == np.float32
    refs = [suite.load(spec.domain, spec.task, task_kwargs={"random": seed + i}) for i in range(3)]

    def flat(o):
        return np.concatenate([np.asarray(o[k], np.float32).ravel() for k in sorted(o)])

    np.testing.assert_array_equal(obs, np.stack([flat(r.reset().observation) for r in refs]))
    rng = np.random.default_rng(0)
    for _ in range(20):
        actions = rng.uniform(-1, 1, (3, spec.action_dim))
        step = envs.step(actions)
        for i, ref in enumerate(refs):
            first, second = ref.step(actions[i]), ref.step(actions[i])
            assert step.reward[i] == pytest.approx(first.reward + second.reward, rel=1e-6)
            np.testing.assert_array_equal(step.obs[i], flat(second.observation))
    assert not np.allclose(step.obs[0], step.obs[1]), "different seeds give different episodes"
    envs.close()


def test_fixed_episode_without_termination_then_auto_reset():
    envs = DmcEnvs("pendulum_swingup", 2, EnvConfig(), seed=0)
    envs.reset()
    rng = np.random.default_rng(1)
    total = np.zeros(2)
    for t in range(1, 501):
        step = envs.step(rng.uniform(-1, 1, (2, 1)))
        total += step.reward
        assert not step.terminal.any(), "DMC episodes never terminate"
        assert step.episode_end.all() == (t == 500) and step.truncated.all() == (t == 500)
        assert step.training_end.all() == (t == 500)
        np.testing.assert_array_equal(step.train_reward, step.reward)  # no clipping
    np.testing.assert_array_equal(step.episode_length, [500, 500])
    np.testing.assert_allclose(step.episode_return, total, rtol=1e-5)
    assert not np.allclose(step.final_obs, step.obs), "obs is the next episode's first observation"
    nxt = envs.step(np.zeros((2, 1)))
    assert np.isnan(nxt.episode_return).all() and not nxt.episode_end.any()
    envs.close()


def test_episode_length_and_action_repeat_follow_the_config():
    envs = make_envs("cartpole_swingup", 1, EnvConfig(dmc_action_repeat=4, dmc_episode_frames=40),
                     full_action_space=True, training=True, seed=0)
    envs.reset()
    ends = [envs.step(np.zeros((1, 1))).episode_end[0] for _ in range(20)]
    assert [i for i, e in enumerate(ends) if e] == [9, 19]  # 10 agent steps of 4 frames
    envs.close()


def test_actions_are_clipped_and_bad_input_names_the_task():
    a, b = (DmcEnvs("cartpole_swingup", 1, EnvConfig(), seed=3) for _ in range(2))
    a.reset(), b.reset()
    np.testing.assert_array_equal(a.step(np.full((1, 1), 5.0)).obs, b.step(np.ones((1, 1))).obs)
    with pytest.raises(ValueError, match=r"cartpole_swingup: actions must be \[1, 1\]"):
        a.send(np.zeros((1, 2)))
    with pytest.raises(RuntimeError, match=r"cartpole_swingup: recv\(\) called without send"):
        a.recv()
    a.send(np.zeros((1, 1)))
    with pytest.raises(RuntimeError, match=r"send\(\) called twice"):
        a.send(np.zeros((1, 1)))
    with pytest.raises(ValueError, match="unknown DMControl task 'cartpole_run'"):
        DmcEnvs("cartpole_run", 1, EnvConfig(), seed=0)


def test_dmc_config_keys_are_validated():
    cfg = Config()
    cfg.tasks = dataclasses.replace(cfg.tasks, name="dmc18", games=list(SUITES["dmc18"]))
    validate(cfg)
    cfg.env.dmc_episode_frames = 999
    with pytest.raises(ConfigError, match="env.dmc_episode_frames"):
        validate(cfg)
    cfg.env.dmc_episode_frames, cfg.env.dmc_action_repeat = 1000, 0
    with pytest.raises(ConfigError, match="env.dmc_action_repeat"):
        validate(cfg)
    cfg.env.dmc_action_repeat = 2
    cfg.tasks.games = ["cartpole_swingup", "Pong"]
    with pytest.raises(ConfigError, match=r"tasks.games: mixes continuous-action DMControl tasks \(cartpole_swingup\)"):
        validate(cfg)


def test_dmc_suites_compose():
    from unizero_mt.hydra_app import compose

    assert compose(["tasks=dmc18"]).tasks.games == SUITES["dmc18"]
    single = compose(["tasks=cartpole_swingup", "model=single"])
    assert single.tasks.games == ["cartpole_swingup"] and single.model.nlayer == 2


# A DMC env from the project's factory, then what torch.compile and the benches load (triton, under a CUDA build).
AFTER_DMC_IMPORT_TRITON = """
import importlib.util
import numpy as np
from unizero_mt.config import EnvConfig
from unizero_mt.tasks.factory import make_envs
envs = make_envs("cartpole_swingup", 2, EnvConfig(), full_action_space=False, training=True, seed=0)
envs.reset()
envs.step(np.zeros((2, 1), np.float32))
import torch.utils.flop_counter
if importlib.util.find_spec("triton") is not None:
    import triton
import os
print("MUJOCO_GL", os.environ["MUJOCO_GL"])
"""


def test_dmc_then_triton_in_one_process_does_not_crash():
    """MUJOCO_GL=egl and then triton segfaults (CUDA builds of torch): the envs select no GL, replacing egl."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", AFTER_DMC_IMPORT_TRITON], capture_output=True, text=True,
                         timeout=180, env={**os.environ, "MUJOCO_GL": "egl"})
    assert out.returncode == 0, (out.returncode, out.stderr[-2000:])
    assert out.stdout.split()[-1] == "disable" and "MUJOCO_GL=egl replaced by disable" in out.stderr


@pytest.mark.parametrize("user_gl, chosen", [(None, "disable"), ("EGL", "disable"), ("osmesa", "osmesa"),
                                             ("glfw", "glfw"), ("disable", "disable")])
def test_no_gl_backend_unless_the_user_chose_one_other_than_egl(user_gl, chosen, monkeypatch):
    from unizero_mt.tasks.dmc import use_no_gl

    monkeypatch.delenv("MUJOCO_GL", raising=False)
    if user_gl is not None:
        monkeypatch.setenv("MUJOCO_GL", user_gl)
    use_no_gl()
    assert os.environ["MUJOCO_GL"] == chosen
