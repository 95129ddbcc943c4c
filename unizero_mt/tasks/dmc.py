"""dm_control suite tasks behind the same batched interface as the Atari envs.

The paper's DMControl protocol (appendix A, after TD-MPC2): proprioceptive observations, action
repeat ``env.dmc_action_repeat`` = 2 (the agent step's reward is the sum over its frames) and a
fixed episode of ``env.dmc_episode_frames`` = 1,000 frames (500 agent steps) with no termination:
an episode always ends by truncation, so every step bootstraps. Rewards are never clipped and
training and evaluation envs are the same (no lives, no no-op starts).

An observation is the task's observation dict flattened into one float32 vector, arrays in sorted
key order, each raveled (scalars count one): ``obs`` is [N, obs_dim] where Atari has frames.
Actions are [N, action_dim] floats, clipped to the spec's [-1, 1] bounds.

dm_control has no vector env; the N envs step in a Python loop inside ``recv`` (``python -m
unizero_mt.bench dmc`` measures it). Each env is seeded once, ``seed + i``; its later
episodes continue its random stream. Nothing downloads: the task models ship inside dm_control.

The tasks render nothing, so MuJoCo needs no GL backend: ``use_no_gl`` sets ``MUJOCO_GL=disable``
before dm_control is imported. ``egl`` is replaced too: with it, importing triton afterwards (what
``torch.compile``, inductor and ``torch.utils.flop_counter`` do under a CUDA build of torch)
crashes the process with SIGSEGV. Any other value a user sets (``osmesa``, ``glfw``) is kept.
"""
from __future__ import annotations

import os
import sys

import numpy as np

from unizero_mt.config import EnvConfig
from unizero_mt.tasks.base import EnvStep, HostSteppedEnvs
from unizero_mt.tasks.registry import DMC_TASKS


def use_no_gl() -> None:
    """Set ``MUJOCO_GL=disable`` unless the user chose a backend other than ``egl`` (see the module doc).

    Call before dm_control or mujoco is imported: both read the variable at import.
    """
    chosen = os.environ.get("MUJOCO_GL")
    if chosen is not None and chosen.strip().lower() != "egl":
        return
    if chosen is not None:
        loaded = "mujoco" in sys.modules
        print(f"warning: MUJOCO_GL={chosen} replaced by disable: DMControl tasks render nothing, and EGL next to "
              "triton (torch.compile, a CUDA build of torch) crashes the process"
              + ("; mujoco is already imported with EGL, so this process may still crash" if loaded else ""),
              file=sys.stderr, flush=True)
    os.environ["MUJOCO_GL"] = "disable"


def flatten_observation(observation: dict[str, np.ndarray], keys: list[str], out: np.ndarray) -> None:
    """Write the arrays of ``observation`` named by ``keys``, raveled and in that order, into ``out`` [obs_dim]."""
    at = 0
    for key in keys:
        value = np.asarray(observation[key]).ravel()
        out[at:at + value.size] = value
        at += value.size


class DmcEnvs(HostSteppedEnvs):
    """``num_envs`` copies of one dm_control suite task, stepped as one batch."""

    def __init__(self, game: str, num_envs: int, cfg: EnvConfig, *, seed: int):
        if game not in DMC_TASKS:
            raise ValueError(f"unknown DMControl task {game!r}; known: {', '.join(DMC_TASKS)}")
        use_no_gl()
        from dm_control import suite

        spec = DMC_TASKS[game]
        self.game = game
        self.num_envs = num_envs
        self.obs_dim = spec.obs_dim
        self.action_dim = spec.action_dim
        self.action_repeat = cfg.dmc_action_repeat
        self.max_steps = cfg.dmc_episode_frames // cfg.dmc_action_repeat
        # No time limit inside dm_control: the episode length is counted here, in frames.
        self._envs = [suite.load(spec.domain, spec.task, task_kwargs={"random": seed + i, "time_limit": float("inf")})
                      for i in range(num_envs)]
        obs_spec = self._envs[0].observation_spec()
        self._keys = sorted(obs_spec)
        found = sum(int(np.prod(obs_spec[k].shape)) for k in self._keys)
        act_spec = self._envs[0].action_spec()
        if found != spec.obs_dim or act_spec.shape != (spec.action_dim,):
            raise ValueError(f"{game}: dm_control gives obs dim {found} and action shape {act_spec.shape}, the "
                             f"registry says {spec.obs_dim} and ({spec.action_dim},)")
        self._low = np.asarray(act_spec.minimum, np.float64)
        self._high = np.asarray(act_spec.maximum, np.float64)
        self._obs = np.zeros((num_envs, spec.obs_dim), np.float32)  # [N, obs_dim]
        self._returns = np.zeros(num_envs)
        self._lengths = np.zeros(num_envs, dtype=np.int64)

    def _reset_env(self, i: int) -> None:
        flatten_observation(self._envs[i].reset().observation, self._keys, self._obs[i])
        self._returns[i] = 0.0
        self._lengths[i] = 0

    def reset(self) -> np.ndarray:
        """Start a new episode in every env; returns obs [N, obs_dim] float32."""
        for i in range(self.num_envs):
            self._reset_env(i)
        return self._obs.copy()

    def _check_actions(self, actions: np.ndarray) -> np.ndarray:
        """``actions`` [N, action_dim], clipped to the action spec."""
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != (self.num_envs, self.action_dim):
            raise ValueError(f"{self.game}: actions must be [{self.num_envs}, {self.action_dim}], "
                             f"got {list(actions.shape)}")
        return np.clip(actions, self._low, self._high)

    def recv(self) -> EnvStep:
        actions = self._take()
        n = self.num_envs
        reward = np.zeros(n, np.float32)
        for i, (env, action) in enumerate(zip(self._envs, actions)):
            for _ in range(self.action_repeat):
                step = env.step(action)
                reward[i] += step.reward
            if step.last():
                raise RuntimeError(f"{self.game}: dm_control ended an episode by itself (a terminating task)")
            flatten_observation(step.observation, self._keys, self._obs[i])
        self._returns += reward
        self._lengths += 1
        truncated = self._lengths >= self.max_steps
        ended = np.flatnonzero(truncated)
        final_obs = self._obs.copy()
        episode_return = np.where(truncated, self._returns, np.nan)
        episode_length = np.where(truncated, self._lengths, 0)
        for i in ended:
            self._reset_env(i)
        obs = self._obs.copy() if ended.size else final_obs
        never = np.zeros(n, bool)
        return EnvStep(obs, reward, reward, never, truncated, truncated, truncated, final_obs,
                       episode_return, episode_length)  # no termination, no clipping, no lives

    def close(self) -> None:
        for env in self._envs:
            env.close()
