"""VisualMatch: the paper's long-memory grid world, written here, batched over envs with numpy.

An episode has three phases, each in its own 7x11 room, seen through an egocentric 5x5 window
centred on the agent (cells outside the room are floor), as a (3, 5, 5) uint8 RGB observation:

1. exploration, 1 step: the agent stands boxed in by the 8 cells around it; one of them (at a
   random place) has the episode's target colour, drawn uniformly from blue, red and green, the
   other 7 are wall. The agent cannot move.
2. distraction, ``memory_length`` steps: an open room with apples on 10 of its 22 checkerboard
   cells (a random set); an apple the agent steps on is eaten, gives no reward and grows back
   ``APPLE_RESPAWN`` steps later. No block colour is ever drawn here.
3. reward, 15 steps: a room with three blocks in a fixed order (the fixed symbol-colour map),
   blue, red, green from left to right, 4, 7 and 7 moves from the start. Stepping onto any block
   ends the episode, with reward 1 if its colour is the target, else 0; so does the 15th step.

So an episode lasts at most ``memory_length + 16`` steps, its return is its success (0 or 1), and
the colour seen at step 0 is the only thing that tells which block pays: a policy that forgets it
succeeds 1 time in 3. Actions: 0 north, 1 south, 2 west, 3 east; a move into a wall (or, in phase 1,
into the coloured cell) leaves the agent where it was. The end of an episode is a true terminal
(``terminal``), never a truncation.

After the paper's appendix (its VisualMatch description) and the DeepMind TVT pycolab "passive visual
match" that Transformers-RL use; where this version departs from them: see ``docs/visual_match.md``.
"""
from __future__ import annotations

import numpy as np

from unizero_mt.tasks.base import EnvStep, HostSteppedEnvs

NUM_ACTIONS = 4
OBS_SHAPE = (3, 5, 5)
REWARD_STEPS = 15
EXPLORE_STEPS = 1
NUM_APPLES = 10
APPLE_RESPAWN = 20  # steps after an apple is eaten before it grows back (TVT's default)
VIEW = 5

# Cell codes; the agent is drawn over the centre of its view.
FLOOR, WALL, APPLE, BLUE, RED, GREEN, AGENT = range(7)
TARGET_COLOURS = (BLUE, RED, GREEN)  # the target colour index c in 0..2 is cell code BLUE + c
PALETTE = np.array([
    [204, 204, 204],  # floor: light grey
    [0, 0, 0],  # wall: black
    [140, 178, 0],  # apple: olive, far from pure green
    [0, 0, 255],  # blue
    [255, 0, 0],  # red
    [0, 255, 0],  # green
    [160, 32, 240],  # agent: purple
], np.uint8)

MOVES = np.array([[-1, 0], [1, 0], [0, -1], [0, 1]])  # north, south, west, east: (row, col) deltas


def _room(rows: list[str]) -> np.ndarray:
    codes = {" ": FLOOR, "#": WALL, "a": APPLE, "b": BLUE, "r": RED, "g": GREEN, "+": FLOOR}
    return np.array([[codes[ch] for ch in row] for row in rows], np.uint8)


_EXPLORE_ROWS = [
    "           ",
    "    ###    ",
    "    #+#    ",
    "    ###    ",
    "           ",
    "           ",
    "           ",
]
_DISTRACT_ROWS = [
    "###########",
    "#a a a a a#",
    "# a a a a #",
    "#a a a a a#",
    "# a a a a #",
    "#a a + a a#",
    "###########",
]
_REWARD_ROWS = [
    "###########",
    "# b  r  g #",
    "#         #",
    "#         #",
    "####   ####",
    "   # + #   ",
    "   #####   ",
]
EXPLORE_ROOM, DISTRACT_ROOM, REWARD_ROOM = (_room(r) for r in (_EXPLORE_ROWS, _DISTRACT_ROWS, _REWARD_ROWS))
ROOM_SHAPE = EXPLORE_ROOM.shape
EXPLORE_START, DISTRACT_START, REWARD_START = (2, 5), (5, 5), (5, 5)
_RING = np.array([(r, c) for r in (1, 2, 3) for c in (4, 5, 6) if (r, c) != EXPLORE_START])  # [8, 2]
_APPLE_CELLS = np.argwhere(DISTRACT_ROOM == APPLE)  # [22, 2]
BLOCKS = {colour: tuple(int(v) for v in np.argwhere(REWARD_ROOM == colour)[0]) for colour in TARGET_COLOURS}


def episode_steps(memory_length: int) -> int:
    """The longest episode: exploration + distraction + reward steps."""
    return EXPLORE_STEPS + memory_length + REWARD_STEPS


def render(grid: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Egocentric views [N, 3, 5, 5] uint8 of rooms [N, 7, 11] (codes) around positions [N, 2]."""
    n = grid.shape[0]
    half = VIEW // 2
    padded = np.pad(grid, ((0, 0), (half, half), (half, half)), constant_values=FLOOR)  # [N, 11, 15]
    offsets = np.arange(VIEW)
    rows = pos[:, 0, None, None] + offsets[None, :, None]  # [N, 5, 1] in padded coordinates
    cols = pos[:, 1, None, None] + offsets[None, None, :]  # [N, 1, 5]
    view = padded[np.arange(n)[:, None, None], rows, cols]  # [N, 5, 5]
    view[:, half, half] = AGENT
    return np.ascontiguousarray(PALETTE[view].transpose(0, 3, 1, 2))


class VisualMatchEnvs(HostSteppedEnvs):
    """``num_envs`` VisualMatch episodes stepped together; the state is a few numpy arrays."""

    def __init__(self, num_envs: int, memory_length: int, *, seed: int, game: str = "VisualMatch"):
        if memory_length < 0:
            raise ValueError(f"env.memory_length must be >= 0, got {memory_length}")
        self.game = game
        self.num_envs = num_envs
        self.memory_length = memory_length
        self.num_actions = NUM_ACTIONS
        self.max_steps = episode_steps(memory_length)
        self._rng = np.random.default_rng(seed)
        n = num_envs
        self.grid = np.zeros((n, *ROOM_SHAPE), np.uint8)  # [N, 7, 11] the current room's cells
        self.pos = np.zeros((n, 2), np.int64)  # [N, 2] agent (row, col)
        self.target = np.zeros(n, np.int64)  # [N] target colour index 0..2 (blue, red, green)
        self.steps = np.zeros(n, np.int64)  # [N] steps taken in this episode
        self.eaten_at = np.full((n, *ROOM_SHAPE), -1, np.int64)  # [N, 7, 11] step an apple was eaten, -1: none

    def phase(self) -> np.ndarray:
        """[N] the phase of the observation each env shows now: 0 exploration, 1 distraction, 2 reward."""
        return (self.steps >= EXPLORE_STEPS).astype(np.int64) + (self.steps >= EXPLORE_STEPS + self.memory_length)

    def _start(self, rows: np.ndarray) -> None:
        """New episodes in envs ``rows``: a target colour, the exploration room with it on a random ring cell."""
        k = rows.size
        self.target[rows] = self._rng.integers(0, 3, k)
        self.steps[rows] = 0
        self.grid[rows] = EXPLORE_ROOM
        cells = _RING[self._rng.integers(0, len(_RING), k)]  # [k, 2]
        self.grid[rows, cells[:, 0], cells[:, 1]] = BLUE + self.target[rows]
        self.pos[rows] = EXPLORE_START

    def _enter_distraction(self, rows: np.ndarray) -> None:
        k = rows.size
        self.grid[rows] = np.where(DISTRACT_ROOM == APPLE, FLOOR, DISTRACT_ROOM)
        picks = np.argsort(self._rng.random((k, len(_APPLE_CELLS))), axis=1)[:, :NUM_APPLES]  # [k, 10] distinct
        cells = _APPLE_CELLS[picks]  # [k, 10, 2]
        self.grid[rows[:, None], cells[..., 0], cells[..., 1]] = APPLE
        self.eaten_at[rows] = -1
        self.pos[rows] = DISTRACT_START

    def _enter_reward(self, rows: np.ndarray) -> None:
        self.grid[rows] = REWARD_ROOM
        self.pos[rows] = REWARD_START

    def _observe(self) -> np.ndarray:
        return render(self.grid, self.pos)

    def reset(self) -> np.ndarray:
        self._start(np.arange(self.num_envs))
        return self._observe()

    def _check_actions(self, actions: np.ndarray) -> np.ndarray:
        actions = np.asarray(actions, np.int64)
        if actions.shape != (self.num_envs,) or actions.min() < 0 or actions.max() >= NUM_ACTIONS:
            raise ValueError(f"{self.game}: expected {self.num_envs} actions in 0..{NUM_ACTIONS - 1}, got {actions}")
        return actions

    def recv(self) -> EnvStep:
        actions = self._take()
        n = self.num_envs
        every = np.arange(n)
        phase = self.phase()
        step = self.pos + MOVES[actions]  # [N, 2]; every room has a wall or ring around its reachable cells
        cell = self.grid[every, step[:, 0], step[:, 1]]
        blocked = (cell == WALL) | ((phase == 0) & (cell != FLOOR))
        self.pos = np.where(blocked[:, None], self.pos, step)
        cell = np.where(blocked, FLOOR, cell)
        self.steps += 1

        distract = phase == 1
        eat = distract & (cell == APPLE)
        self.grid[eat, self.pos[eat, 0], self.pos[eat, 1]] = FLOOR
        self.eaten_at[eat, self.pos[eat, 0], self.pos[eat, 1]] = self.steps[eat]
        regrow = distract[:, None, None] & (self.eaten_at >= 0) & (
            self.steps[:, None, None] >= self.eaten_at + APPLE_RESPAWN)
        regrow[every, self.pos[:, 0], self.pos[:, 1]] = False  # not under the agent
        self.grid[regrow] = APPLE
        self.eaten_at[regrow] = -1

        reached = (phase == 2) & np.isin(cell, TARGET_COLOURS)
        reward = (reached & (cell == BLUE + self.target)).astype(np.float32)
        terminated = reached | (self.steps >= self.max_steps)
        new_phase = self.phase()
        self._enter_distraction(np.flatnonzero((phase == 0) & (new_phase == 1)))
        self._enter_reward(np.flatnonzero((phase < 2) & (new_phase == 2)))
        final_obs = self._observe()

        ended = np.flatnonzero(terminated)
        episode_length = np.where(terminated, self.steps, 0)
        obs = final_obs
        if ended.size:
            self._start(ended)
            obs = final_obs.copy()
            obs[ended] = self._observe()[ended]
        no = np.zeros(n, bool)
        return EnvStep(obs, reward, reward.copy(), terminated, terminated, terminated, no, final_obs,
                       np.where(terminated, reward.astype(np.float64), np.nan), episode_length)

    def close(self) -> None:
        pass


def random_policy_success(memory_length: int, episodes: int, seed: int = 0) -> float:
    """The success rate of uniformly random actions (the registry's random score)."""
    envs = VisualMatchEnvs(episodes, memory_length, seed=seed)
    envs.reset()
    rng = np.random.default_rng(seed + 1)
    done = np.zeros(episodes, bool)
    success = np.zeros(episodes)
    for _ in range(envs.max_steps):
        out = envs.step(rng.integers(0, NUM_ACTIONS, episodes))
        success[~done & out.episode_end] = out.reward[~done & out.episode_end]
        done |= out.episode_end
    return float(success.mean())
