"""The calls made on one task's batched envs since they were built: what lets a resume rebuild them exactly.

ale_py's vector env (the default Atari backend) has no way to save or restore its emulators, and the other
benchmarks would each need their own copier (dm_control's physics and its task's random stream, MinAtar's
game objects and the no-op stream). Every env here is deterministic given its seed and the calls made on
it, though: so a checkpoint keeps the seed and the calls (each reset, and the actions of each step), and a
resume builds a fresh env with that seed and makes the same calls again. That gives back the emulator
states, every RNG stream inside the envs (no-op starts, ALE's, dm_control's task), the episode counters
(returns, lengths, lives) and the current observations, whatever the benchmark.

Replaying costs the env steps without any search (a small part of collection's time); the log is two
bytes per env per step for discrete actions, the action vector for continuous ones. A CRC of every
observation the envs gave is kept beside it: a replay that does not give the same CRC names an env that
is not deterministic, whose resumed run cannot be the saved one.
"""
from __future__ import annotations

from typing import Any, Protocol

import zlib

import numpy as np

from unizero_mt.tasks.base import EnvStep

_FIRST_CAPACITY = 1024  # steps; the buffer doubles when full


class BatchedEnvs(Protocol):
    """What the envs of every benchmark offer (``tasks.factory.make_envs``)."""

    def reset(self) -> np.ndarray: ...

    def send(self, actions: np.ndarray) -> None: ...

    def recv(self) -> EnvStep: ...

    def close(self) -> None: ...


class EnvLog:
    """The seed one task's envs were built with, and every reset and batch of actions sent to them since."""

    def __init__(self, seed: int):
        self.seed = seed
        self.steps = 0  # batches of actions sent
        self.resets: list[int] = []  # the number of steps sent before each reset
        self._actions: np.ndarray | None = None  # [capacity, N] int16 or [capacity, N, A] float, first `steps` used
        self.digest = 0  # CRC-32 of every observation the envs gave, in order (``observe``)

    def reset(self) -> None:
        self.resets.append(self.steps)

    def observe(self, obs: np.ndarray) -> None:
        """Fold the observations [N, ...] that a reset or a step gave into ``digest``."""
        self.digest = zlib.crc32(np.ascontiguousarray(obs).tobytes(), self.digest)

    def send(self, actions: np.ndarray) -> None:
        """Record one step's actions [N] (discrete) or [N, A] (continuous), as sent."""
        actions = np.asarray(actions)
        if np.issubdtype(actions.dtype, np.integer):
            actions = actions.astype(np.int16)  # action ids are below 18
        if self._actions is None:
            self._actions = np.empty((_FIRST_CAPACITY, *actions.shape), actions.dtype)
        elif self.steps == len(self._actions):
            self._actions = np.concatenate([self._actions, np.empty_like(self._actions)])
        self._actions[self.steps] = actions
        self.steps += 1

    def actions(self) -> np.ndarray:
        """[steps, ...] the actions sent so far (empty before the first step)."""
        return np.zeros((0,), np.int16) if self._actions is None else self._actions[:self.steps].copy()

    def state_dict(self) -> dict[str, Any]:
        return {"seed": self.seed, "actions": self.actions(), "resets": np.asarray(self.resets, np.int64),
                "digest": self.digest}

    @staticmethod
    def from_state(state: dict[str, Any]) -> EnvLog:
        log = EnvLog(int(state["seed"]))
        actions = np.asarray(state["actions"])
        log.resets = [int(r) for r in state["resets"]]
        log.digest = int(state["digest"])
        if len(actions):
            log._actions, log.steps = actions.copy(), len(actions)
        return log

    def replay(self, env: BatchedEnvs) -> bool:
        """Make the logged calls on ``env``, freshly built with ``seed``; whether it gave the same observations."""
        actions = self.actions()
        resets = iter(self.resets + [-1])
        at_reset = next(resets)
        digest = 0
        for step in range(self.steps + 1):
            while at_reset == step:
                digest = zlib.crc32(np.ascontiguousarray(env.reset()).tobytes(), digest)
                at_reset = next(resets)
            if step < self.steps:
                sent = actions[step]
                env.send(sent.astype(np.int64) if np.issubdtype(sent.dtype, np.integer) else sent)
                digest = zlib.crc32(np.ascontiguousarray(env.recv().obs).tobytes(), digest)
        return digest == self.digest
