"""What every benchmark's batched envs share: the step they return, the frame shape, and a base class.

``EnvStep`` is the contract between the envs and the actor, whatever the benchmark. Envs that step in a
Python loop (MinAtar, DMControl, VisualMatch) cannot step in the background: ``HostSteppedEnvs`` keeps
the send/recv contract for them (``send`` checks and stores the actions, ``recv`` steps), so the actor
can send every task's actions before receiving any, as it does for ale_py's threaded Atari envs.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FRAME_SHAPE = (3, 64, 64)  # an RGB frame as the envs give it and the frame encoder reads it: Atari, MinAtar frames


@dataclass
class EnvStep:
    """One batched step of any benchmark's envs: frames [N, *FRAME_SHAPE] for Atari; other observations for the
    others (MinAtar planes, VisualMatch views, DMControl float32 vectors [N, obs_dim])."""

    obs: np.ndarray  # [N, 3, 64, 64] uint8, the frame to act on next (already reset where an episode ended)
    reward: np.ndarray  # [N] float32, unclipped game reward
    train_reward: np.ndarray  # [N] float32, clipped to [-1, 1] when configured
    terminal: np.ndarray  # [N] bool, no bootstrap past this step (game over, or life loss in training)
    episode_end: np.ndarray  # [N] bool, the game episode ended (game over or truncation); obs is a reset frame
    training_end: np.ndarray  # [N] bool, the training episode ended: episode_end, or a life loss (env.life_loss)
    truncated: np.ndarray  # [N] bool, episode cut by the frame cap
    final_obs: np.ndarray  # [N, 3, 64, 64] uint8, the last frame of an ended training episode (obs elsewhere;
    #                        after a life loss the game goes on from it, so it is obs there too)
    episode_return: np.ndarray  # [N] float64, unclipped return of the ended episode (nan elsewhere)
    episode_length: np.ndarray  # [N] int64, agent steps of the ended episode (0 elsewhere)


class HostSteppedEnvs:
    """Base class: subclasses set ``game``, may override ``_check_actions`` and implement ``recv`` via ``_take``."""

    game: str
    _pending: np.ndarray | None = None  # actions sent, not yet received

    def _check_actions(self, actions: np.ndarray) -> np.ndarray:
        return np.asarray(actions)

    def send(self, actions: np.ndarray) -> None:
        """Store the actions; the work happens in ``recv``."""
        if self._pending is not None:
            raise RuntimeError(f"{self.game}: send() called twice without recv()")
        self._pending = self._check_actions(actions)

    def _take(self) -> np.ndarray:
        """The sent actions, once."""
        if self._pending is None:
            raise RuntimeError(f"{self.game}: recv() called without send()")
        actions, self._pending = self._pending, None
        return actions

    def recv(self) -> EnvStep:
        raise NotImplementedError

    def step(self, actions: np.ndarray) -> EnvStep:
        self.send(actions)
        return self.recv()
