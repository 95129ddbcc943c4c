"""Building the pieces a run needs from its config: device, action sets, the world model, and the
memory and disk it will take, checked before any of it is allocated."""
from __future__ import annotations

import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from unizero_mt.config import Config, ConfigError, MinAtarObs, ModelKind, TargetUpdate
from unizero_mt.data.replay import TaskReplay, replay_nbytes
from unizero_mt.learn.learner import Learner
from unizero_mt.learn.muzero_learner import MuZeroLearner
from unizero_mt.model.muzero.model import MuZeroModel
from unizero_mt.model.packed_linear import packed_copy_bytes
from unizero_mt.model.padded_inputs import TaskDims, prefix_masks
from unizero_mt.model.representation import ObsSpec
from unizero_mt.model.task_model import TaskModel
from unizero_mt.model.unizero.world_model import WorldModel
from unizero_mt.run_files import RunFolderError, read_config
from unizero_mt.run_folder import RunFolder
from unizero_mt.tasks.factory import action_count
from unizero_mt.tasks.registry import DMC_TASKS, GAMES, is_continuous

GiB = 2**30


def resolve_device(name: str, key: str = "train.device") -> torch.device:
    """``auto`` picks CUDA when there is one; asking for a CUDA device that is not there names ``key``."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(key, f"{name} asked for, but torch sees no CUDA device (torch {torch.__version__}, "
                              f"CUDA build {torch.version.cuda or 'none'}); use cpu or auto")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ConfigError(key, f"{name} asked for, but there are {torch.cuda.device_count()} CUDA device(s)")
    return device


def task_dims(cfg: Config) -> TaskDims | None:
    """Observation and action sizes of a continuous-action suite (DMControl); None for a discrete one."""
    games = list(cfg.tasks.games)
    if not is_continuous(games):
        return None
    return TaskDims.of([DMC_TASKS[g].obs_dim for g in games], [DMC_TASKS[g].action_dim for g in games])


def obs_spec(cfg: Config) -> ObsSpec:
    """What the suite's observations are: DMControl vectors, VisualMatch views, MinAtar planes
    (``env.minatar_obs=planes``), or frames."""
    dims = task_dims(cfg)
    if dims is not None:
        return ObsSpec.vectors(dims)
    games = list(cfg.tasks.games)
    if GAMES[games[0]].kind == "visual_match":
        return ObsSpec.views()
    if GAMES[games[0]].kind == "minatar" and MinAtarObs(cfg.env.minatar_obs) is MinAtarObs.planes:
        from unizero_mt.tasks.minatar import state_channels

        return ObsSpec.planes([state_channels(game) for game in games])
    return ObsSpec.frames()


def legal_actions(cfg: Config, device: torch.device) -> torch.Tensor:
    """[T, A] bool: each game's full or minimal action set, padded to the largest; for a continuous suite,
    each task's action dims within the padded action vector (``TaskDims.action_mask``)."""
    dims = task_dims(cfg)
    if dims is not None:
        return dims.action_mask.to(device)
    counts = [action_count(game, cfg.env, cfg.tasks.full_action_space) for game in cfg.tasks.games]
    return prefix_masks(counts).to(device)


def build_model(cfg: Config, legal: torch.Tensor) -> TaskModel:
    """The world model of ``model.kind`` for the suite: discrete actions on frames or planes, or (DMControl)
    continuous actions on vectors."""
    model: TaskModel
    if ModelKind(cfg.model.kind) is ModelKind.muzero:
        model = MuZeroModel(cfg.model, num_tasks=legal.shape[0], num_actions=legal.shape[1], dims=task_dims(cfg),
                            obs=obs_spec(cfg))
    else:
        model = WorldModel(cfg.model, num_tasks=legal.shape[0], num_actions=legal.shape[1],
                           horizon=cfg.train.horizon, dims=task_dims(cfg), obs=obs_spec(cfg))
    return model.to(legal.device)


def build_learner(model: TaskModel, cfg: Config, legal: torch.Tensor, own_tasks: list[int] | None = None,
                  grad_sync: Callable[[], None] | None = None) -> Learner:
    """The learner of the model's kind (``Learner``'s arguments)."""
    kind = MuZeroLearner if isinstance(model, MuZeroModel) else Learner
    return kind(model, cfg, legal, own_tasks=own_tasks, grad_sync=grad_sync)  # type: ignore[arg-type]


def new_replay(cfg: Config, model: TaskModel, legal: torch.Tensor, task_id: int) -> TaskReplay:
    """The replay of one task: frames or padded planes (uint8) and the action set's policy, or for a continuous suite
    padded observation vectors, the continuous action column with the task's mask and K = search.num_sampled_actions
    root samples."""
    if not model.continuous:
        return TaskReplay(cfg.train.buffer_capacity, cfg.env.num_envs, legal.shape[1], task_id,
                          obs_shape=model.obs_shape, obs_dtype=model.obs.dtype)
    return TaskReplay(cfg.train.buffer_capacity, cfg.env.num_envs, cfg.search.num_sampled_actions, task_id,
                      obs_shape=model.obs_shape, obs_dtype=np.float32, action_mask=legal[task_id].cpu().numpy())


def available_ram() -> int | None:
    """Bytes this process may still allocate: MemAvailable, lowered by a cgroup limit (a Slurm job's)."""
    try:
        meminfo = dict(line.split(":", 1) for line in Path("/proc/meminfo").read_text().splitlines())
        free = int(meminfo["MemAvailable"].split()[0]) * 1024
    except (OSError, KeyError, ValueError):
        return None
    for limit, usage in (("memory.max", "memory.current"), ("memory/memory.limit_in_bytes",
                                                             "memory/memory.usage_in_bytes")):
        try:
            cap = int(Path("/sys/fs/cgroup", limit).read_text()) - int(Path("/sys/fs/cgroup", usage).read_text())
        except (OSError, ValueError):  # no such cgroup file, or "max"
            continue
        free = min(free, cap)
    return free


def allocated_cpus() -> int:
    """CPUs this process may use: its affinity mask (a Slurm or cgroup cpuset), capped by Slurm's
    SLURM_CPUS_PER_TASK and a cgroup CPU quota (``cpu.max``), not the machine's core count."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    slurm = os.environ.get("SLURM_CPUS_PER_TASK", "")
    if slurm.isdigit() and int(slurm) > 0:
        cpus = min(cpus, int(slurm))
    try:
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()
        cpus = min(cpus, -(-int(quota) // int(period)))
    except (OSError, ValueError):  # no cgroup v2 file, or "max"
        pass
    return max(1, cpus)


def default_cpu_threads() -> int:
    """``train.cpu_threads=0``: half of this process's share of the allocation, shared by the training
    processes on this machine (torchrun's LOCAL_WORLD_SIZE); the other half steps the envs, and on
    2 cores 2 torch threads stall."""
    return max(1, allocated_cpus() // int(os.environ.get("LOCAL_WORLD_SIZE", "1")) // 2)


@dataclass
class MemoryPlan:
    """What a run will hold once its replay is full, worked out before it is allocated."""

    tasks: int  # on this process
    processes: int  # training processes on this machine
    replay_bytes: int  # this process's replays, full
    model_bytes: int  # weights, target model, gradients, AdamW moments, packed search weights in host RAM (0 on a GPU)
    checkpoint_bytes: int  # one checkpoint with a full replay
    available_bytes: int | None

    @property
    def needed_bytes(self) -> int:
        return (self.replay_bytes + self.model_bytes) * self.processes

    def describe(self, capacity: int) -> str:
        avail = "unknown" if self.available_bytes is None else f"{self.available_bytes / GiB:.2f} GiB"
        per = f" x {self.processes} processes" if self.processes > 1 else ""
        return (f"replay {capacity} transitions/task x {self.tasks} task(s) = {self.replay_bytes / GiB:.2f} GiB when "
                f"full + model and optimizer {self.model_bytes / GiB:.2f} GiB{per} = {self.needed_bytes / GiB:.2f} GiB "
                f"of RAM ({avail} available); a checkpoint is up to {self.checkpoint_bytes / GiB:.2f} GiB")

    def check(self, cfg: Config) -> None:
        """Refuse a run that cannot fit in RAM, naming the key to lower, unless oversubscription is allowed."""
        if self.available_bytes is None or self.needed_bytes <= self.available_bytes or cfg.train.allow_oversubscribe:
            return
        raise ConfigError("train.buffer_capacity", f"the run needs {self.describe(cfg.train.buffer_capacity)}: lower "
                          "train.buffer_capacity or set train.allow_oversubscribe=true")

    def disk_warning(self, folder: RunFolder, keep: int) -> str | None:
        """A warning when the disk cannot take the kept checkpoints plus the one being written."""
        need = self.checkpoint_bytes * self.processes * (keep + 1)
        free = shutil.disk_usage(folder.root).free
        if need <= free:
            return None
        return (f"{folder.root}: {keep} kept checkpoint(s) + 1 being written may reach {need / GiB:.2f} GiB, but "
                f"{free / GiB:.2f} GiB is free (train.keep_checkpoints)")


def memory_plan(cfg: Config, model: TaskModel, num_actions: int, tasks: int, device: torch.device) -> MemoryPlan:
    if model.continuous:
        per_task = replay_nbytes(cfg.train.buffer_capacity, cfg.env.num_envs, cfg.search.num_sampled_actions,
                                 model.obs_shape, np.float32, num_actions)
    else:
        per_task = replay_nbytes(cfg.train.buffer_capacity, cfg.env.num_envs, num_actions, model.obs_shape,
                                 model.obs.dtype)
    replay = tasks * per_task
    weights = sum(p.numel() * p.element_size() for p in model.parameters())
    target = 0 if cfg.train.target == TargetUpdate.none else 1
    states = weights * (2 + target + 2)  # weights, gradients, target, two AdamW moments
    states += packed_copy_bytes(model)  # the search's packed transformer weights (model/packed_linear.py)
    return MemoryPlan(tasks=tasks, processes=int(os.environ.get("LOCAL_WORLD_SIZE", "1")), replay_bytes=replay,
                      model_bytes=states if device.type == "cpu" else 0,
                      checkpoint_bytes=replay + weights * (1 + target + 2), available_bytes=available_ram())


def code_version() -> str:
    repo = Path(__file__).resolve().parent.parent
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True,
                             timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=repo,
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{sha}{'-dirty' if dirty else ''}" if sha else "unknown"


@dataclass
class LoadedRun:
    cfg: Config
    model: TaskModel
    legal: torch.Tensor  # [T, A]
    env_steps: int


def load_run(run_dir: Path, device: torch.device) -> LoadedRun:
    """The config and latest weights of a run folder; RunFolderError (naming the file) when it has none."""
    from unizero_mt.checkpoint import read_state
    from unizero_mt.config import validate

    folder = RunFolder(run_dir)
    if not folder.config_file.is_file():
        raise RunFolderError(f"{run_dir}: not a run folder (no {folder.config_file.name})")
    try:
        stored = read_config(run_dir)
        # A run folder from before env.minatar_obs drew MinAtar as frames.
        stored.setdefault("env", {}).setdefault("minatar_obs", MinAtarObs.frames.value)
        cfg: Config = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(Config),  # type: ignore[assignment]
                                                          stored))
        validate(cfg)
    except (OmegaConfBaseException, ConfigError) as err:
        raise RunFolderError(f"{folder.config_file}: {' '.join(str(err).split())}") from None
    step, _ = folder.resume_point()
    if step is None:
        raise RunFolderError(f"{folder.checkpoints}: no checkpoint yet")
    state = read_state(folder, step, device)
    legal = legal_actions(cfg, device)
    model = build_model(cfg, legal)
    model.load_state_dict(state["model"])
    model.eval()
    return LoadedRun(cfg, model, legal, int(state["env_steps"]))
