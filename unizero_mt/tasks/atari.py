"""Vectorized Atari environments for one game, following the Atari-100k protocol.

Each ``AtariEnvs`` steps ``num_envs`` copies of one game as a batch and hides backend
differences behind one ``EnvStep``: (3, 64, 64) uint8 RGB frames, frame skip 4, no sticky
actions (``env.sticky_action_prob``), up to 30 no-op starts, a 108k-frame cap, the unclipped reward and its
clipped training version, auto-reset in the same step (the frame that ended an episode is returned
separately as ``final_obs``), and, in training envs, a life loss as ``env.life_loss`` says: by
default it ends the training episode (``training_end``) but not the game, whose return and
length are reported when the game ends.

``step`` is ``send`` then ``recv``: sending every task's actions before receiving any lets the
tasks' envs step at the same time (ale_py steps in its own threads, outside the GIL).

Two backends: ale_py's native multithreaded ``AtariVectorEnv`` (default: fastest measured
here) and gymnasium's ``SyncVectorEnv`` over ``AtariPreprocessing``.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np

from unizero_mt.config import EnvBackend, EnvConfig, LifeLoss
from unizero_mt.tasks.base import FRAME_SHAPE, EnvStep
from unizero_mt.tasks.registry import GAMES

FULL_ACTION_SPACE = 18


def _to_chw(frames: np.ndarray) -> np.ndarray:
    """[N, (1,) H, W, 3] -> [N, 3, H, W], contiguous uint8."""
    if frames.ndim == 5:
        frames = frames[:, 0]
    return np.ascontiguousarray(frames.transpose(0, 3, 1, 2))


class AtariEnvs:
    """``num_envs`` copies of one Atari game, stepped as one batch."""

    def __init__(self, game: str, num_envs: int, cfg: EnvConfig, *, full_action_space: bool,
                 training: bool, seed: int):
        if game not in GAMES:
            raise ValueError(f"unknown game {game!r}")
        self.game = game
        self.num_envs = num_envs
        self.life_loss = LifeLoss(cfg.life_loss) if training else LifeLoss.ignore
        self.clip_rewards = cfg.clip_rewards
        self._seed = seed
        self._backend = EnvBackend(cfg.backend)
        if self._backend is EnvBackend.ale_vector:
            from ale_py.vector_env import AtariVectorEnv

            self._env = AtariVectorEnv(
                GAMES[game].ale_id, num_envs, num_threads=cfg.num_threads,
                img_height=FRAME_SHAPE[1], img_width=FRAME_SHAPE[2], grayscale=False, stack_num=1,
                frameskip=cfg.frame_skip, maxpool=True, noop_max=cfg.noop_max,
                max_num_frames_per_episode=cfg.max_episode_frames,
                repeat_action_probability=cfg.sticky_action_prob,
                full_action_space=full_action_space, episodic_life=False, life_loss_info=False,
                reward_clipping=False, use_fire_reset=False, autoreset_mode="SameStep",
            )
        else:
            self._env = gym.vector.SyncVectorEnv(
                [lambda: make_single_env(game, cfg, full_action_space) for _ in range(num_envs)],
                autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
            )
        self.num_actions = int(self._env.single_action_space.n)
        self._returns = np.zeros(num_envs)
        self._lengths = np.zeros(num_envs, dtype=np.int64)
        self._lives = np.zeros(num_envs, dtype=np.int64)
        self._started = False
        self._pending: np.ndarray | None = None  # actions sent, not yet received

    def reset(self) -> np.ndarray:
        """Reset all envs; only the first call seeds (reseeding reloads the ROM, ~150 ms)."""
        obs, info = self._env.reset(seed=None if self._started else self._seed)
        self._started = True
        self._returns[:] = 0
        self._lengths[:] = 0
        self._lives[:] = np.asarray(info["lives"])
        return _to_chw(obs)

    def send(self, actions: np.ndarray) -> None:
        """Start stepping with ``actions`` [N]; the ale_vector backend returns at once."""
        if self._pending is not None:
            raise RuntimeError(f"{self.game}: send() called twice without recv()")
        self._pending = np.asarray(actions, dtype=np.int64)
        if self._backend is EnvBackend.ale_vector:
            self._env.send(self._pending)

    def recv(self) -> EnvStep:
        """Wait for the step started by ``send``."""
        if self._pending is None:
            raise RuntimeError(f"{self.game}: recv() called without send()")
        if self._backend is EnvBackend.ale_vector:
            obs, reward, terminated, truncated, info = self._env.recv()
        else:
            obs, reward, terminated, truncated, info = self._env.step(self._pending)
        self._pending = None
        reward = np.asarray(reward, dtype=np.float32)
        terminated = np.asarray(terminated, dtype=bool)
        truncated = np.asarray(truncated, dtype=bool)
        episode_end = terminated | truncated
        lives = np.asarray(info["lives"])
        life_lost = (lives < self._lives) & ~episode_end
        self._returns += reward
        self._lengths += 1
        episode_return = np.where(episode_end, self._returns, np.nan)
        episode_length = np.where(episode_end, self._lengths, 0)
        self._returns[episode_end] = 0
        self._lengths[episode_end] = 0
        self._lives = lives
        obs = _to_chw(obs)
        final_obs = obs
        if episode_end.any():
            final_obs = obs.copy()
            final = _to_chw(np.asarray(info["final_obs"])[episode_end] if self._backend is EnvBackend.ale_vector
                            else np.stack(info["final_obs"][episode_end]))
            final_obs[episode_end] = final
        terminal = terminated | (life_lost & (self.life_loss is not LifeLoss.ignore))
        training_end = episode_end | (life_lost & (self.life_loss is LifeLoss.episode))
        train_reward = np.clip(reward, -1.0, 1.0) if self.clip_rewards else reward
        return EnvStep(obs, reward, train_reward, terminal, episode_end, training_end, truncated, final_obs,
                       episode_return, episode_length)

    def step(self, actions: np.ndarray) -> EnvStep:
        self.send(actions)
        return self.recv()

    def close(self) -> None:
        self._env.close()


def make_single_env(game: str, cfg: EnvConfig, full_action_space: bool) -> gym.Env:
    """One Atari game through gymnasium's AtariPreprocessing (the gym_sync backend's env, and the action count)."""
    import ale_py

    gym.register_envs(ale_py)
    env = gym.make(f"ALE/{game}-v5", frameskip=1, repeat_action_probability=cfg.sticky_action_prob,
                   full_action_space=full_action_space, max_num_frames_per_episode=cfg.max_episode_frames)
    return gym.wrappers.AtariPreprocessing(env, noop_max=cfg.noop_max, frame_skip=cfg.frame_skip,
                                           screen_size=FRAME_SHAPE[1], grayscale_obs=False,
                                           terminal_on_life_loss=False)
