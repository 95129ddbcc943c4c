"""Per-task replay: one time-ordered ring per env slot, sampled as fixed-length windows.

Each env slot appends one row per env step (frame o_t, action a_t, clipped reward r_t, MCTS
policy pi_t, root value). When a training episode ends (game over, truncation, or a life loss with
``env.life_loss=episode``), one extra *final-frame row* holds the episode's last frame (no action):
it is the real next frame for the last step's latent target and the bootstrap frame of a truncated
episode. The next row starts the new episode.

Continuous-action tasks (DMControl) store the observation vector, zero-padded to the suite's largest
size, in place of the frame, and beside the discrete action column a continuous one: the padded action
vector a_t [A] (0 outside the task's ``action_mask`` [A]); their policy target is the visit distribution
pi_t over the K actions sampled at the root, stored with those actions [K, A]. A discrete task's
continuous columns have A = 0 and take no memory.

A window is ``horizon + td_steps`` consecutive rows of one slot, all still in the ring and
already written, starting at a row with an action. Rows past the window's episode end are
masked by the learner (``same_episode`` / ``has_action``), so no target ever crosses an episode.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from unizero_mt.tasks.base import FRAME_SHAPE

_PER_SLOT = ("written", "episode_counter")  # [num_slots] counters, saved whole
_WHOLE = (*_PER_SLOT, "action_mask")  # arrays saved whole (not per row)
_CONTINUOUS = ("action_vectors", "root_actions", "action_mask")  # empty for discrete tasks


@dataclass
class Windows:
    """A batch of windows of W rows (W = horizon + td_steps)."""

    frames: np.ndarray  # [B, W, 3, 64, 64] uint8, or [B, W, O] float32 observation vectors (continuous tasks)
    actions: np.ndarray  # [B, W] int64 (0 on final-frame rows)
    action_vectors: np.ndarray  # [B, W, A] float32 continuous actions (A = 0 for discrete tasks)
    root_actions: np.ndarray  # [B, W, K, A] float32, the root's sampled actions that ``policy`` weighs
    rewards: np.ndarray  # [B, W] float32, clipped training reward
    terminal: np.ndarray  # [B, W] bool, no bootstrap past this row's step
    has_action: np.ndarray  # [B, W] bool, False on final-frame rows
    same_episode: np.ndarray  # [B, W] bool, row belongs to the window's first episode
    policy: np.ndarray  # [B, W, A] float32, MCTS visit distribution ([B, W, K] over root_actions if continuous)
    task_ids: np.ndarray  # [B] int64
    slot: np.ndarray  # [B] int64, env slot within the task
    start: np.ndarray  # [B] int64, absolute row index of the window start

    def __post_init__(self) -> None:
        b, w = self.actions.shape
        assert self.frames.shape[:2] == (b, w) and self.policy.shape[:2] == (b, w), "Windows shapes disagree"

    @staticmethod
    def concat(parts: list["Windows"]) -> "Windows":
        return _concat(Windows, parts)


def _concat(cls, parts: list):
    """One batch of dataclass ``cls`` from ``parts``, every array field concatenated along the batch."""
    return cls(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)})


@dataclass
class Rows:
    """L consecutive rows of B slots starting at absolute row ``first`` (for a fresh search over them)."""

    frames: np.ndarray  # [B, L, 3, 64, 64] uint8, or [B, L, O] float32
    actions: np.ndarray  # [B, L] int64
    action_vectors: np.ndarray  # [B, L, A] float32 (A = 0 for discrete tasks)
    episode: np.ndarray  # [B, L] int64 episode id, -1 where the row is not stored (overwritten or never written)
    slot: np.ndarray  # [B] int64
    first: np.ndarray  # [B] int64

    @staticmethod
    def concat(parts: list["Rows"]) -> "Rows":
        return _concat(Rows, parts)


class TaskReplay:
    """Replay for one task: ``num_slots`` rings of ``capacity // num_slots`` rows each.

    ``num_actions``: the policy target's width (the action set, or K sampled actions for a continuous task).
    Continuous tasks also give ``obs_shape`` (O,), ``obs_dtype`` float32 and ``action_mask`` [A] bool, the
    task's dims of the padded action vector.
    """

    def __init__(self, capacity: int, num_slots: int, num_actions: int, task_id: int,
                 obs_shape: tuple[int, ...] = FRAME_SHAPE, obs_dtype: type = np.uint8,
                 action_mask: np.ndarray | None = None):
        self.rows_per_slot = max(capacity // num_slots, 1)
        self.num_slots = num_slots
        self.num_actions = num_actions
        self.task_id = task_id
        self.obs_shape = tuple(obs_shape)
        self.action_mask = np.zeros(0, bool) if action_mask is None else np.asarray(action_mask, bool).copy()
        a = self.action_mask.size
        self.continuous = a > 0
        shape = (num_slots, self.rows_per_slot)
        self.frames = np.zeros(shape + self.obs_shape, dtype=obs_dtype)
        self.actions = np.zeros(shape, dtype=np.int64)
        self.action_vectors = np.zeros(shape + (a,), dtype=np.float32)
        self.root_actions = np.zeros(shape + ((num_actions if a else 0), a), dtype=np.float32)
        self.rewards = np.zeros(shape, dtype=np.float32)
        self.raw_rewards = np.zeros(shape, dtype=np.float32)
        self.terminal = np.zeros(shape, dtype=bool)
        self.has_action = np.zeros(shape, dtype=bool)
        self.episode = np.zeros(shape, dtype=np.int64)
        self.policy = np.zeros(shape + (num_actions,), dtype=np.float32)
        self.root_value = np.zeros(shape, dtype=np.float32)
        self.written = np.zeros(num_slots, dtype=np.int64)  # rows ever written per slot
        self.episode_counter = np.zeros(num_slots, dtype=np.int64)

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in self._arrays().values())

    def _arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in (
            "frames", "actions", "action_vectors", "root_actions", "rewards", "raw_rewards", "terminal", "has_action",
            "episode", "policy", "root_value", "written", "episode_counter", "action_mask")}

    def _write(self, slots: np.ndarray, frames: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
               raw_rewards: np.ndarray, terminal: np.ndarray, has_action: bool, policy: np.ndarray,
               root_value: np.ndarray, action_vectors: np.ndarray | float = 0.0,
               root_actions: np.ndarray | float = 0.0) -> None:
        rows = self.written[slots] % self.rows_per_slot
        self.frames[slots, rows] = frames
        self.actions[slots, rows] = actions
        self.action_vectors[slots, rows] = np.where(self.action_mask, action_vectors, 0.0)
        self.root_actions[slots, rows] = np.where(self.action_mask, root_actions, 0.0)
        self.rewards[slots, rows] = rewards
        self.raw_rewards[slots, rows] = raw_rewards
        self.terminal[slots, rows] = terminal
        self.has_action[slots, rows] = has_action
        self.episode[slots, rows] = self.episode_counter[slots]
        self.policy[slots, rows] = policy
        self.root_value[slots, rows] = root_value
        self.written[slots] += 1

    def add_step(self, frames: np.ndarray, actions: np.ndarray, rewards: np.ndarray, raw_rewards: np.ndarray,
                 terminal: np.ndarray, policy: np.ndarray, root_value: np.ndarray,
                 episode_end: np.ndarray, final_frames: np.ndarray, action_vectors: np.ndarray | None = None,
                 root_actions: np.ndarray | None = None) -> None:
        """Append one env step for every slot; slots whose episode ended also get a final-frame row.

        Continuous tasks pass ``action_vectors`` [N, A] (with ``actions`` 0) and ``root_actions`` [N, K, A],
        the samples ``policy`` [N, K] weighs; entries outside ``action_mask`` are stored as 0.
        """
        n = self.num_slots
        assert frames.shape == (n,) + self.obs_shape and policy.shape == (n, self.num_actions), (
            f"add_step: frames {frames.shape}, policy {policy.shape} for {n} slots")
        if self.continuous and (action_vectors is None or root_actions is None):
            raise ValueError(f"task {self.task_id}: a continuous task's step needs action_vectors and root_actions")
        all_slots = np.arange(n)
        self._write(all_slots, frames, actions, rewards, raw_rewards, terminal, True, policy, root_value,
                    0.0 if action_vectors is None else action_vectors, 0.0 if root_actions is None else root_actions)
        ended = np.flatnonzero(episode_end)
        if ended.size:
            zeros = np.zeros(ended.size)
            self._write(ended, final_frames[ended], zeros.astype(np.int64), zeros, zeros,
                        np.zeros(ended.size, dtype=bool), False,
                        np.zeros((ended.size, self.num_actions), dtype=np.float32), zeros)
            self.episode_counter[ended] += 1

    def start_episodes(self) -> None:
        """Mark a break in every slot's stream (env reset without a final frame, e.g. after resume)."""
        self.episode_counter += 1

    def num_windows(self, window: int) -> np.ndarray:
        """Valid window starts per slot (ignoring the has-action condition)."""
        oldest = np.maximum(self.written - self.rows_per_slot, 0)
        return np.maximum(self.written - window + 1 - oldest, 0)

    def sample(self, batch: int, window: int, rng: np.random.Generator) -> Windows:
        """``batch`` windows drawn uniformly over valid starts of all slots."""
        counts = self.num_windows(window)
        if counts.sum() == 0:
            raise RuntimeError(f"task {self.task_id}: no complete window of {window} rows yet")
        oldest = np.maximum(self.written - self.rows_per_slot, 0)
        slots, starts = np.empty(0, np.int64), np.empty(0, np.int64)
        while slots.size < batch:
            n = 2 * batch
            cand_slot = rng.choice(self.num_slots, size=n, p=counts / counts.sum())
            cand_start = oldest[cand_slot] + (rng.random(n) * counts[cand_slot]).astype(np.int64)
            ok = self.has_action[cand_slot, cand_start % self.rows_per_slot]
            slots = np.concatenate([slots, cand_slot[ok]])
            starts = np.concatenate([starts, cand_start[ok]])
        slots, starts = slots[:batch], starts[:batch]
        rows = (starts[:, None] + np.arange(window)[None, :]) % self.rows_per_slot  # [B, W]
        s = slots[:, None]
        episode = self.episode[s, rows]
        return Windows(
            frames=self.frames[s, rows], actions=self.actions[s, rows], action_vectors=self.action_vectors[s, rows],
            root_actions=self.root_actions[s, rows], rewards=self.rewards[s, rows],
            terminal=self.terminal[s, rows], has_action=self.has_action[s, rows],
            same_episode=episode == episode[:, :1], policy=self.policy[s, rows],
            task_ids=np.full(batch, self.task_id, dtype=np.int64), slot=slots, start=starts)

    def _stored(self, slots: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Absolute rows [B, L] of slots [B] that are still in the ring."""
        written = self.written[slots][:, None]
        return (rows >= written - self.rows_per_slot) & (rows >= 0) & (rows < written)

    def reanalyze_starts(self, batch: int, horizon: int, lead: int, partition: float,
                         rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray] | None:
        """``batch`` distinct windows of ``horizon`` rows, none overlapping, for buffer reanalyze.

        Windows start at multiples of ``horizon`` (absolute rows), lie in the oldest ``partition``
        of each slot's stored rows and leave ``lead`` stored rows before them for context where
        the slot has them. None when fewer than ``batch`` such windows exist yet. Returns (slots, starts).
        """
        oldest = np.maximum(self.written - self.rows_per_slot, 0)
        end = oldest + np.floor(partition * (self.written - oldest)).astype(np.int64)  # exclusive
        low = np.where(oldest > 0, oldest + lead, 0)
        first = -(-low // horizon)  # first window index per slot
        counts = np.maximum((end - horizon) // horizon - first + 1, 0)
        if counts.sum() < batch:
            return None
        pick = rng.choice(int(counts.sum()), size=batch, replace=False)
        offsets = np.cumsum(counts) - counts
        slots = np.searchsorted(offsets, pick, side="right") - 1
        return slots, (first[slots] + pick - offsets[slots]) * horizon

    def rows(self, slots: np.ndarray, first: np.ndarray, length: int) -> Rows:
        """Rows ``first .. first + length - 1`` of each slot; rows not stored get episode -1."""
        absolute = first[:, None] + np.arange(length)[None, :]  # [B, L]
        rows, s = absolute % self.rows_per_slot, slots[:, None]
        episode = np.where(self._stored(slots, absolute), self.episode[s, rows], -1)
        return Rows(self.frames[s, rows], self.actions[s, rows], self.action_vectors[s, rows], episode, slots, first)

    def write_policy(self, slots: np.ndarray, starts: np.ndarray, policy: np.ndarray,
                     root_actions: np.ndarray | None = None) -> int:
        """Overwrite the policy targets of rows ``starts .. starts + L - 1`` of slots [B] with ``policy``
        [B, L, A] (continuous tasks: [B, L, K] and the samples it weighs, ``root_actions`` [B, L, K, A]).
        Rows no longer stored (overwritten since) and final-frame rows keep theirs.
        Returns the number of rows written."""
        if self.continuous and root_actions is None:
            raise ValueError(f"task {self.task_id}: a continuous task's policy targets need their root_actions")
        absolute = starts[:, None] + np.arange(policy.shape[1])[None, :]
        rows, s = absolute % self.rows_per_slot, np.broadcast_to(slots[:, None], absolute.shape)
        keep = self._stored(slots, absolute) & self.has_action[s, rows]
        self.policy[s[keep], rows[keep]] = policy[keep]
        if root_actions is not None:
            self.root_actions[s[keep], rows[keep]] = np.where(self.action_mask, root_actions[keep], 0.0)
        return int(keep.sum())

    def state_dict(self) -> dict[str, np.ndarray]:
        """The filled rows only: every ring fills from row 0, and no slot has written past the fullest."""
        filled = int(min(self.written.max(), self.rows_per_slot))
        return {"rows_per_slot": np.array(self.rows_per_slot),
                **{name: a if name in _WHOLE else a[:, :filled] for name, a in self._arrays().items()}}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Restore a ``state_dict`` (or a whole-ring one); rows past the saved ones are never read."""
        rows = int(state["rows_per_slot"]) if "rows_per_slot" in state else state["frames"].shape[1]
        if rows != self.rows_per_slot or len(state["written"]) != self.num_slots:
            raise ValueError(f"replay: checkpoint has {len(state['written'])} slots x {rows} rows, this run "
                             f"{self.num_slots} x {self.rows_per_slot}; was train.buffer_capacity or env.num_envs "
                             "changed?")
        if "action_mask" in state and not np.array_equal(state["action_mask"], self.action_mask):
            raise ValueError(f"replay action_mask: checkpoint has {state['action_mask'].tolist()}, this run "
                             f"{self.action_mask.tolist()}; was the task's action space changed?")
        for name, array in self._arrays().items():
            if name not in state and name in _CONTINUOUS and not self.continuous:
                continue  # a checkpoint from before the continuous columns: a discrete task's are empty
            saved = state[name]
            if name == "action_mask":
                continue
            if name in _PER_SLOT:
                array[...] = saved
            elif saved.shape[0] != self.num_slots or saved.shape[1] > rows or saved.shape[2:] != array.shape[2:]:
                raise ValueError(f"replay {name}: checkpoint shape {saved.shape} does not fit {array.shape}")
            else:
                array[:, :saved.shape[1]] = saved


def replay_nbytes(capacity: int, num_slots: int, num_actions: int, obs_shape: tuple[int, ...] = FRAME_SHAPE,
                  obs_dtype: type = np.uint8, action_size: int = 0) -> int:
    """The bytes a ``TaskReplay`` of this size holds once full, without allocating it."""
    probe = TaskReplay(num_slots, num_slots, num_actions, 0, obs_shape, obs_dtype,
                       np.ones(action_size, bool) if action_size else None)  # one row per slot
    per_slot = sum(getattr(probe, name).nbytes for name in _WHOLE)
    return (probe.nbytes - per_slot) * max(capacity // num_slots, 1) + per_slot


def sample_balanced(replays: list[TaskReplay], task_batch_size: int, window: int,
                    rng: np.random.Generator) -> Windows:
    """``task_batch_size`` windows from every task, task-major (rows of task k are contiguous)."""
    return Windows.concat([replay.sample(task_batch_size, window, rng) for replay in replays])
