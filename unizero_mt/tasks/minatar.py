"""MinAtar games behind the same batched interface as the Atari envs.

MinAtar states are (10, 10, C) boolean maps. With ``env.minatar_obs=planes`` (the default) the envs
give them as they are, uint8 [C, 10, 10] (the actor pads C to the suite's widest game, and
``model/plane_encoder.py`` reads them); with ``frames`` each is drawn as a (3, 64, 64) uint8 RGB frame
(one colour per channel, 6x upscaled, 2-pixel border) for the Atari encoder and code path. There
are no lives and no frame skip. As with Atari, each episode starts
with up to ``noop_max`` no-ops: some MinAtar games (Space Invaders) are deterministic, and without
them a greedy policy would play the same episode in every evaluation env.
"""
from __future__ import annotations

import numpy as np

from unizero_mt.config import EnvConfig, MinAtarObs
from unizero_mt.tasks.base import EnvStep, HostSteppedEnvs
from unizero_mt.tasks.registry import GAMES

NUM_ACTIONS = 6
# MinAtar's own default (its published curves and random_play.py), a value of env.sticky_action_prob
MINATAR_STICKY_ACTION_PROB = 0.1
_SCALE, _BORDER = 6, 2
_PALETTE = np.array([[255, 80, 80], [80, 255, 80], [80, 80, 255], [255, 255, 80], [255, 80, 255],
                     [80, 255, 255], [255, 160, 40], [160, 40, 255], [40, 160, 120], [200, 200, 200]], np.float32)


def planes(states: np.ndarray) -> np.ndarray:
    """[N, 10, 10, C] bool -> [N, C, 10, 10] uint8 (0 or 1)."""
    return np.ascontiguousarray(states.transpose(0, 3, 1, 2), dtype=np.uint8)


def state_channels(game: str) -> int:
    """C, the number of planes of a MinAtar game (4 to 10)."""
    from minatar import Environment

    return int(Environment(GAMES[game].ale_id, sticky_action_prob=0.0).state_shape()[2])


def render(states: np.ndarray) -> np.ndarray:
    """[N, 10, 10, C] bool -> [N, 3, 64, 64] uint8."""
    channels = states.shape[-1]
    rgb = np.minimum(states.astype(np.float32) @ _PALETTE[:channels], 255).astype(np.uint8)  # [N, 10, 10, 3]
    big = rgb.repeat(_SCALE, axis=1).repeat(_SCALE, axis=2)  # [N, 60, 60, 3]
    frames = np.zeros((states.shape[0], 64, 64, 3), np.uint8)
    frames[:, _BORDER:_BORDER + 60, _BORDER:_BORDER + 60] = big
    return np.ascontiguousarray(frames.transpose(0, 3, 1, 2))


class MinAtarEnvs(HostSteppedEnvs):
    """``num_envs`` copies of one MinAtar game stepped together (a cheap Python loop: ~100k steps/s)."""

    def __init__(self, game: str, num_envs: int, cfg: EnvConfig, *, full_action_space: bool, training: bool,
                 seed: int):
        from minatar import Environment

        self.game = game
        self.num_envs = num_envs
        self._envs = [Environment(GAMES[game].ale_id, sticky_action_prob=cfg.sticky_action_prob)
                      for _ in range(num_envs)]
        for i, env in enumerate(self._envs):
            env.seed(seed + i)
        self._noop_rng = np.random.default_rng(seed)
        self.noop_max = cfg.noop_max
        self._actions = (np.arange(NUM_ACTIONS) if full_action_space
                         else np.asarray(self._envs[0].minimal_action_set()))
        self.num_actions = len(self._actions)
        self.max_steps = cfg.max_episode_frames // cfg.frame_skip
        self.clip_rewards = cfg.clip_rewards
        self._draw = planes if MinAtarObs(cfg.minatar_obs) is MinAtarObs.planes else render
        self._returns = np.zeros(num_envs)
        self._lengths = np.zeros(num_envs, dtype=np.int64)

    def _frames(self, rows: np.ndarray | None = None) -> np.ndarray:
        """Observations (planes or frames) of all envs, or of env ``rows`` only."""
        envs = self._envs if rows is None else [self._envs[i] for i in rows]
        return self._draw(np.stack([env.state() for env in envs]))

    def _start(self, env) -> None:
        """Reset, then 0..noop_max no-ops (restarting if an episode ends during them)."""
        env.reset()
        for _ in range(int(self._noop_rng.integers(0, self.noop_max + 1))):
            if env.act(0)[1]:
                env.reset()

    def restart(self, i: int) -> None:
        """Start env ``i``'s next episode now (an episode cut short by its caller)."""
        self._start(self._envs[i])
        self._returns[i] = 0
        self._lengths[i] = 0

    def reset(self) -> np.ndarray:
        for env in self._envs:
            self._start(env)
        self._returns[:] = 0
        self._lengths[:] = 0
        return self._frames()

    def recv(self) -> EnvStep:
        actions = self._take()
        n = self.num_envs
        reward = np.zeros(n, np.float32)
        terminated = np.zeros(n, bool)
        for i, (env, a) in enumerate(zip(self._envs, actions)):
            reward[i], terminated[i] = env.act(int(self._actions[a]))
        self._returns += reward
        self._lengths += 1
        truncated = ~terminated & (self._lengths >= self.max_steps)
        episode_end = terminated | truncated
        final_obs = self._frames()
        episode_return = np.where(episode_end, self._returns, np.nan)
        episode_length = np.where(episode_end, self._lengths, 0)
        ended = np.flatnonzero(episode_end)
        for i in ended:
            self._start(self._envs[i])
        self._returns[ended] = 0
        self._lengths[ended] = 0
        obs = final_obs
        if ended.size:
            obs = final_obs.copy()
            obs[ended] = self._frames(ended)
        train_reward = np.clip(reward, -1, 1) if self.clip_rewards else reward
        return EnvStep(obs, reward, train_reward, terminated, episode_end, episode_end, truncated, final_obs,
                       episode_return, episode_length)  # no lives: a training episode is a game

    def close(self) -> None:
        pass


def random_policy_returns(game: str, episodes: int, cfg: EnvConfig, max_steps: int, full_action_space: bool,
                          seed: int = 0, num_envs: int = 64) -> np.ndarray:
    """Returns of the first ``episodes`` episodes of uniformly random actions, played by the envs the agents
    are evaluated in: ``MinAtarEnvs`` with ``cfg``'s no-op starts and sticky actions, the action set the agents
    act in (``full_action_space``), each episode cut at ``max_steps`` agent steps (eval.max_episode_steps) with
    its return so far. The registry's random scores come from it, on the study's protocol.

    MinAtar's own ``examples/random_play.py`` protocol (all 6 actions, sticky actions 0.1, no no-op starts) is
    ``cfg`` with ``sticky_action_prob=MINATAR_STICKY_ACTION_PROB, noop_max=0`` and ``full_action_space=True``.
    """
    num_envs = min(num_envs, episodes)
    # Each env plays a fixed quota of episodes: taking the first episodes to end would favour short ones.
    quota = np.full(num_envs, episodes // num_envs)
    quota[:episodes % num_envs] += 1
    envs = MinAtarEnvs(game, num_envs, cfg, full_action_space=full_action_space, training=False, seed=seed)
    envs.reset()
    rng = np.random.default_rng(seed)
    returns: list[list[float]] = [[] for _ in range(num_envs)]
    steps = np.zeros(num_envs, dtype=np.int64)
    running = np.zeros(num_envs)
    while any(len(r) < q for r, q in zip(returns, quota)):
        envs.send(rng.integers(envs.num_actions, size=num_envs))
        out = envs.recv()
        steps += 1
        running += out.reward
        cut = ~out.episode_end & (steps >= max_steps)
        for i in np.flatnonzero(out.episode_end | cut):
            if len(returns[i]) < quota[i]:
                returns[i].append(float(out.episode_return[i]) if out.episode_end[i] else float(running[i]))
            if cut[i]:
                envs.restart(i)
        ended = out.episode_end | cut
        steps[ended] = 0
        running[ended] = 0
    return np.concatenate([np.asarray(r) for r in returns])
