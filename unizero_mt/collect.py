"""Acting: every task's envs searched as one batch, for collection (into replay) and evaluation.

Env slots are task-major: slot ``k * num_envs + i`` is env i of task k. One env step runs one
root step and one batched MCTS for all slots; only the chosen actions and, when collecting, the
policy targets and root values cross from the device to the host.

Continuous-action suites (DMControl, ``model.continuous``) search with the sampled search (K actions
sampled per node, ``unizero_mt.search.sampled``); their observations are zero-padded to the suite's
largest size and each task's envs get the first ``action_dim`` entries of the padded action. Either world
model (``model.kind``) opens the search the same way (``model.sessions.open_search``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from unizero_mt.config import Config
from unizero_mt.data.replay import TaskReplay
from unizero_mt.model.context import ContextWindow
from unizero_mt.model.representation import ObsKind
from unizero_mt.model.sessions import SessionPool, open_search, static_search
from unizero_mt.precision import autocast, uses_bf16
from unizero_mt.profiling import StageTimer, TimedSession, stage
from unizero_mt.search.run import AnySearchOutput, search_roots
from unizero_mt.search.sampled import SampledSearchOutput
from unizero_mt.seeds import task_env_seed
from unizero_mt.tasks.base import EnvStep
from unizero_mt.tasks.env_log import EnvLog
from unizero_mt.tasks.factory import make_envs


class Actor:
    """The envs of all tasks, their inference contexts, and the batched search that drives them."""

    def __init__(self, model: torch.nn.Module, cfg: Config, legal: torch.Tensor, num_envs: int, *,
                 training: bool, seed: int, tasks: list[int] | None = None):
        self.model = model
        self.cfg = cfg
        self.device = legal.device
        self.tasks = list(range(len(cfg.tasks.games))) if tasks is None else list(tasks)  # global task ids
        self.games = [cfg.tasks.games[k] for k in self.tasks]
        self.num_envs = num_envs
        self.training = training
        self.logs = [EnvLog(task_env_seed(seed, k)) for k in self.tasks]  # what a checkpoint rebuilds the envs from
        self.envs = [self._make_envs(game, log.seed) for game, log in zip(self.games, self.logs)]
        self.num_slots = len(self.tasks) * num_envs
        self.slots = torch.arange(self.num_slots, device=self.device)
        self.task_ids = torch.tensor(self.tasks, device=self.device).repeat_interleave(num_envs)  # [S]
        self.legal = legal[self.task_ids]  # [S, A]
        self.groups = model.task_groups(self.task_ids)  # head packing of the slots, fixed for the run
        self.continuous = bool(model.continuous)
        self.action_dims = [int(n) for n in legal[self.tasks].sum(1).tolist()] if self.continuous else []  # per task
        self.context = ContextWindow(self.num_slots, cfg.search.infer_context, model.latent_dim, self.device,
                                     legal.shape[1] if self.continuous else None)
        self.obs = self._reset_envs()  # [S, 3, 64, 64], [S, C, 10, 10] or [S, O]
        self._pinned: torch.Tensor | None = None  # the host side of the observations' copy to a GPU
        self.bf16 = uses_bf16(self.device, cfg.train.precision)
        self.timer: StageTimer | None = None  # benchmarks install one to split a step's time
        self.pool = SessionPool(cfg.search) if static_search(cfg.search) else None  # the static/graph way

    def _make_envs(self, game: str, seed: int):
        return make_envs(game, self.num_envs, self.cfg.env, full_action_space=self.cfg.tasks.full_action_space,
                         training=self.training, seed=seed)

    def _reset_envs(self) -> np.ndarray:
        parts = []
        for log, env in zip(self.logs, self.envs):
            log.reset()
            parts.append(env.reset())
            log.observe(parts[-1])
        return self._observations(parts)

    def state_dict(self) -> dict:
        """What the next step depends on besides the weights and the RNG streams: the envs (as their logs), the
        observations to act on, and the inference context."""
        c = self.context
        return {"games": self.games, "num_envs": self.num_envs, "logs": [log.state_dict() for log in self.logs],
                "obs": self.obs.copy(),
                "context": {"latents": c.latents.cpu(), "actions": c.actions.cpu(), "length": c.length.cpu()}}

    def load_state_dict(self, state: dict) -> list[str]:
        """Continue from ``state`` (``state_dict``): rebuild each task's envs from their seed and replay their log.
        Returns the tasks whose replayed envs did not give the observations the saved ones gave (an env that is not
        deterministic given its seed and actions): those go on from other states than the saved run's."""
        if list(state["games"]) != self.games or int(state["num_envs"]) != self.num_envs:
            raise ValueError(f"actor state of {state['games']} x {state['num_envs']} envs, this actor has "
                             f"{self.games} x {self.num_envs}")
        self.obs = np.asarray(state["obs"]).copy()
        mismatched = []
        for k, (game, saved) in enumerate(zip(self.games, state["logs"])):
            log = EnvLog.from_state(saved)
            self.envs[k].close()
            self.envs[k], self.logs[k] = self._make_envs(game, log.seed), log
            if not log.replay(self.envs[k]):
                mismatched.append(game)
        for name, saved_tensor in state["context"].items():
            getattr(self.context, name).copy_(saved_tensor.to(self.device))
        return mismatched

    def padded(self, obs: np.ndarray) -> np.ndarray:
        """One task's observations [N, ...] as the model takes them: vectors zero-padded to [N, O], planes to
        [N, C, 10, 10] (channels), frames as is."""
        kind = self.model.obs.kind
        if kind is ObsKind.frames:
            return obs
        pad = [(0, 0), (0, self.model.obs_shape[0] - obs.shape[1])] + [(0, 0)] * (obs.ndim - 2)
        return np.pad(obs, pad).astype(self.model.obs.dtype, copy=False)

    def _observations(self, parts: list[np.ndarray]) -> np.ndarray:
        """Every task's observations [N_k, ...] as one batch [S, ...]."""
        return np.concatenate([self.padded(p) for p in parts])

    def _upload(self, obs: np.ndarray) -> torch.Tensor:
        """Observations on the model's device. On CUDA through one pinned buffer, so the copy is asynchronous
        (from pageable numpy a ``non_blocking`` copy is not); the buffer is rewritten only after the previous
        step's results were read back, which orders the rewrite after the previous copy."""
        host = torch.from_numpy(obs)
        if self.device.type != "cuda":
            return host.to(self.device)
        if self._pinned is None or self._pinned.shape != host.shape or self._pinned.dtype != host.dtype:
            self._pinned = torch.empty(host.shape, dtype=host.dtype, pin_memory=True)
        self._pinned.copy_(host)
        return self._pinned.to(self.device, non_blocking=True)

    def reset(self) -> None:
        """Start fresh episodes everywhere (envs are seeded once, at construction)."""
        self.obs = self._reset_envs()
        self.context.clear()

    @torch.no_grad()
    def search(self, generator: torch.Generator) -> tuple[AnySearchOutput, torch.Tensor]:
        """Root step + MCTS for every slot; returns the search output and the root latents [S, D]."""
        self.model.eval()
        t = self.timer
        with stage(t, "host_to_device"):
            frames = self._upload(self.obs)
        with autocast(self.device, self.bf16):
            with stage(t, "root_step"):
                opener = open_search if self.pool is None else self.pool.open
                session, root, latents = opener(self.model, frames, self.task_ids, self.context.gather(self.slots),
                                                self.cfg.search.num_simulations, self.groups)
            with stage(t, "search"):
                timed = session if t is None else TimedSession(session, t)
                out = search_roots(timed, root, self.legal, self.cfg.search, add_noise=self.training,
                                   greedy=not self.training, generator=generator,
                                   on_host=None if self.pool is None else False)
        return out, latents

    def step(self, out: AnySearchOutput, latents: torch.Tensor, actions: np.ndarray | None = None) -> list[EnvStep]:
        """Step every env with the searched actions (``actions``: their host copy, if already made; [S] for
        discrete actions, [S, A] padded for continuous ones)."""
        t = self.timer
        if actions is None:
            with stage(t, "device_to_host"):
                actions = out.action.cpu().numpy()
        with stage(t, "env_step"):
            for k, env in enumerate(self.envs):  # every task's envs step at once, in ale_py's threads
                rows = actions[k * self.num_envs:(k + 1) * self.num_envs]
                sent = rows[:, :self.action_dims[k]] if self.continuous else rows
                self.logs[k].send(sent)
                env.send(sent)
        with stage(t, "context"):
            self.context.push(self.slots, latents, out.action)
        with stage(t, "env_step"):
            steps = [env.recv() for env in self.envs]
            for log, s in zip(self.logs, steps):
                log.observe(s.obs)
            self.obs = self._observations([s.obs for s in steps])
        with stage(t, "context"):
            ended = np.concatenate([s.training_end for s in steps])
            if ended.any():
                self.context.reset(torch.from_numpy(ended).to(self.device))
        return steps

    def close(self) -> None:
        for env in self.envs:
            env.close()


@dataclass
class CollectStats:
    episode_returns: list[list[float]]  # per task, unclipped returns of the games that ended (all lives)


def collect_step(actor: Actor, replays: list[TaskReplay], generator: torch.Generator) -> CollectStats:
    """One env step of every slot of every task, written to each task's replay."""
    frames = actor.obs
    out, latents = actor.search(generator)
    num_slots, width = out.policy.shape  # width: the action set, or K root samples
    with stage(actor.timer, "device_to_host"):  # one transfer: policy, root value, action (and root samples) per slot
        if isinstance(out, SampledSearchOutput):
            parts = [out.policy, out.root_value[:, None], out.action, out.root_actions.flatten(1)]
        else:
            parts = [out.policy, out.root_value[:, None], out.action[:, None]]
        host = torch.cat([p.float() for p in parts], 1).cpu().numpy()
    policy, root_value = host[:, :width], host[:, width]
    if isinstance(out, SampledSearchOutput):
        a = out.action.shape[1]
        vectors = host[:, width + 1:width + 1 + a]  # [S, A]
        root_actions = host[:, width + 1 + a:].reshape(num_slots, width, a)  # [S, K, A]
        actions, step_actions = np.zeros(num_slots, np.int64), vectors
    else:
        vectors = root_actions = None
        actions = step_actions = host[:, -1].astype(np.int64)
    steps = actor.step(out, latents, step_actions)
    e = actor.num_envs
    returns = []
    for k, (replay, s) in enumerate(zip(replays, steps)):
        rows = slice(k * e, (k + 1) * e)
        replay.add_step(frames=frames[rows], actions=actions[rows], rewards=s.train_reward, raw_rewards=s.reward,
                        terminal=s.terminal, policy=policy[rows], root_value=root_value[rows],
                        episode_end=s.training_end, final_frames=actor.padded(s.final_obs),
                        action_vectors=None if vectors is None else vectors[rows],
                        root_actions=None if root_actions is None else root_actions[rows])
        returns.append(s.episode_return[s.episode_end].tolist())
    return CollectStats(returns)
