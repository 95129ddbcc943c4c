"""Typed configuration: one dataclass per part of the system, defaults are the paper's values.

The Hydra tree under ``conf/`` mirrors these classes (``tasks/``, ``model/``, ``experiment/``);
``validate`` checks what the types cannot and raises ``ConfigError`` naming the offending key.
References: UniZero appendix B.4 (table "UniZero Key Hyperparameters") and, for multitask,
section 4.3 / appendix C (encoder channels 256, nlayer 12, nhead 12, task_batch_size 32).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from omegaconf import MISSING

from unizero_mt.tasks.registry import GAMES
from unizero_mt.tasks.visual_match import episode_steps


class LatentNorm(str, Enum):
    simnorm = "simnorm"  # a softmax in each group of model.simnorm_dim dims (the paper's SimNorm)
    softmax = "softmax"  # one softmax over the whole latent
    sigmoid = "sigmoid"  # elementwise sigmoid
    none = "none"  # no normalization


class ModelKind(str, Enum):
    unizero = "unizero"  # transformer over the context with a KV cache (the paper's model)
    muzero = "muzero"  # MuZero w/ SSL: recurrent latent dynamics from one observation (the paper's baseline)


class Optimizer(str, Enum):
    adamw = "adamw"  # UniZero's (learn/optimizer.py)
    sgd = "sgd"  # MuZero w/ SSL's (momentum train.sgd_momentum)


class LrSchedule(str, Enum):
    constant = "constant"
    steps = "steps"  # train.lr, then x0.1 at each of train.lr_boundaries (fractions of the run's updates)


class LrBoundaryUnit(str, Enum):
    run_fraction = "run_fraction"  # train.lr_boundaries are fractions of the run's updates: every budget sees each rate
    updates = "updates"  # they are update counts, as LightZero's schedule (a short run may never reach one)


class TaskLossReduction(str, Enum):
    mean = "mean"  # the task losses averaged (the paper's multitask UniZero)
    sum = "sum"  # summed (LightZero's multitask MuZero): under SGD each task's head steps as in a single-task run


class Augmentation(str, Enum):
    none = "none"
    shift = "shift"  # random shift of frames by up to 4 pixels (EfficientZero's; frames only)


class HeadSharing(str, Enum):
    per_task = "per_task"  # one set of dynamics and decision heads per task (the paper's multitask model)
    shared = "shared"  # one set for all tasks


class LatentLoss(str, Enum):
    group_kl = "group_kl"  # KL(target || predicted) per SimNorm group, mean over groups (LightZero with SimNorm)
    mse = "mse"  # squared error, mean over the latent dims
    l2_sum = "l2_sum"  # squared L2 distance, summed over the latent dims: the paper's eq. 3 as written
    cosine = "cosine"  # 1 - cosine similarity of the whole latents


class TargetUpdate(str, Enum):
    soft = "soft"  # after each update the target moves train.target_momentum of the way to the online weights
    hard = "hard"  # a copy of the online weights every train.hard_update_interval updates
    none = "none"  # the online model gives the targets


class Precision(str, Enum):
    auto = "auto"  # bf16 where faster: CUDA with bf16; AMX/AVX512_BF16 CPUs where a GEMM measures it so
    fp32 = "fp32"  # fp32 throughout (TF32 matmuls on Ampere and newer GPUs unless train.tf32=false)
    bf16 = "bf16"  # bf16 autocast


class WandbMode(str, Enum):
    disabled = "disabled"  # no Weights & Biases logging
    offline = "offline"  # W&B files in the run folder, for `wandb sync` later
    online = "online"  # streamed to the W&B server


class LifeLoss(str, Enum):
    """What losing a life (not the game) means in training; evaluation and reported returns ignore it."""

    episode = "episode"  # ends the training episode: terminal, the search context resets, a new replay episode
    terminal = "terminal"  # a terminal only (no bootstrap across it); context and replay episode go on
    ignore = "ignore"  # nothing


class MinAtarObs(str, Enum):
    """What a MinAtar game shows the model."""

    planes = "planes"  # its own [C, 10, 10] boolean state, channels padded over the suite (model/plane_encoder.py)
    frames = "frames"  # drawn as a (3, 64, 64) RGB frame for the Atari encoder (exercises that path cheaply)


class EnvBackend(str, Enum):
    ale_vector = "ale_vector"  # ale_py's native multithreaded AtariVectorEnv
    gym_sync = "gym_sync"  # gymnasium SyncVectorEnv over AtariPreprocessing


@dataclass
class TasksConfig:
    """Which games are trained together; ``full_action_space`` gives all games the 18 actions."""

    name: str = MISSING  # the suite's name; runs go to runs/<name>/ by default
    games: list[str] = MISSING  # the games one model trains on, by their names in tasks/registry.py
    full_action_space: bool = True  # false: each game's minimal action set (the single-task files)


@dataclass
class EnvConfig:
    """Atari-100k protocol (appendix A/B.4)."""

    backend: EnvBackend = EnvBackend.ale_vector
    num_envs: int = 8  # per task
    frame_skip: int = 4
    noop_max: int = 30  # up to this many no-op actions at an episode's start (Atari, MinAtar)
    # Sticky actions (the previous action repeats with this probability) in training and evaluation: 0 is the
    # Atari-100k protocol and the study's; MinAtar's own default and published curves use 0.1, ALE v5's 0.25.
    sticky_action_prob: float = 0.0
    max_episode_frames: int = 108_000  # an episode's cap, in frames
    life_loss: LifeLoss = LifeLoss.episode  # training envs only (LightZero's episodic life); returns span all lives
    clip_rewards: bool = True  # training reward only; reported returns are unclipped
    num_threads: int = 1  # ALE threads per task's vector env
    # DMControl (appendix A, as TD-MPC2): no termination, no clipping, no no-ops; the keys above are Atari's.
    dmc_action_repeat: int = 2
    dmc_episode_frames: int = 1_000  # 500 agent steps
    minatar_obs: MinAtarObs = MinAtarObs.planes
    # VisualMatch (tasks/visual_match.py): distraction steps; an episode is memory_length + 16 steps, which the
    # training window and the search context must hold (conf/experiment/visual_match.yaml derives them).
    memory_length: int = 60


@dataclass
class ModelConfig:
    """World model (section 3.2, appendix B.2); multitask size of section 4.3."""

    kind: ModelKind = ModelKind.unizero  # muzero: conf/model_kind/muzero.yaml's hyperparameters come with it
    latent_dim: int = 768  # D: the latent state's width, and the transformer's
    nlayer: int = 12  # transformer layers (MuZero: residual blocks of its dynamics trunk)
    nhead: int = 12  # attention heads
    dropout: float = 0.1  # in the transformer's attention and residual branches
    encoder_channels: int = 256  # the frame encoder's conv width
    encoder_res_blocks: int = 1  # extra residual blocks at the frame encoder's 8x8 stage
    plane_channels: int = 16  # MinAtar planes: the 3x3 conv's width (MinAtar's own baselines use 16)
    plane_res_blocks: int = 0  # MinAtar planes: residual blocks after that conv (model/plane_encoder.py)
    latent_norm: LatentNorm = LatentNorm.simnorm
    simnorm_dim: int = 8
    simnorm_temperature: float = 1.0
    head_hidden: int = 768  # hidden width of the heads' MLPs (DMControl: also of the observation MLP)
    heads: HeadSharing = HeadSharing.per_task
    support_bins: int = 101  # value/reward categorical support (-50..50 after h(x))
    support_eps: float = 0.001  # eps of the squashing h(x) = sign(x)(sqrt(|x| + 1) - 1) + eps x
    ssl_proj_dim: int = 1024  # MuZero's SSL projection width (LightZero's Atari MuZero), training only
    ssl_pred_dim: int = 512  # hidden width of its prediction head
    # Continuous actions' Gaussian log-std floor (model/gaussian_policy.py): LightZero's -20 lets a node's K samples
    # collapse to one action; -5 keeps them apart (std >= 0.0067)
    policy_log_std_min: float = -5.0


@dataclass
class SearchConfig:
    """MCTS (appendix B.1.1, table B.4)."""

    num_simulations: int = 50
    num_sampled_actions: int = 20  # K, actions sampled per node for continuous actions (DMC)
    c1: float = 1.25
    c2: float = 19652.0
    dirichlet_alpha: float = 0.3
    noise_weight: float = 0.25
    temperature: float = 0.25
    discount: float = 0.997  # gamma: of the search's backups and the learner's n-step value targets (one key)
    infer_context: int = 4  # H_infer: steps of KV context per env slot
    # The recurrent step with fixed shapes over buffers reused search after search (search/capture.py); the same
    # search to float rounding. cuda_graph also replays it from a captured CUDA graph (static shapes off CUDA).
    # Off until ``bench gpu`` measures the graph faster on a real GPU.
    static_shapes: bool = False
    cuda_graph: bool = False  # replay the static step from a captured CUDA graph


@dataclass
class HealthConfig:
    """The learning-health signals of every run (unizero_mt/health.py): metrics/health.csv and console warnings."""

    enabled: bool = True  # false: only the signals read off the updates (latent_gap), no probe batch
    strict: bool = True  # an acting search that differs from the learner's forward stops the run as failed
    probe_windows: int = 8  # replay windows per task in each update phase's probe batch
    interval: int = 500  # updates between the costlier signals (dormant units, per-task gradient conflict)


@dataclass
class TrainConfig:
    """Learner and loop (eq. 3, algorithm 1, table B.4)."""

    env_steps: int = 400_000  # per task
    recipe: str = "paper"  # the model kind's named hyperparameters (conf/model_kind/<kind>.yaml: muzero's
    # paper and small_budget); UniZero's defaults are its paper recipe
    horizon: int = 10  # H, training context length
    task_batch_size: int = 32
    td_steps: int = 5  # n of the n-step value targets, discounted by search.discount
    optimizer: Optimizer = Optimizer.adamw
    lr: float = 1e-4
    lr_schedule: LrSchedule = LrSchedule.constant
    lr_boundaries: list[float] = field(default_factory=lambda: [0.5, 0.75])  # x0.1 at each; see lr_boundary_unit
    lr_boundary_unit: LrBoundaryUnit = LrBoundaryUnit.run_fraction
    task_loss_reduction: TaskLossReduction = TaskLossReduction.mean
    sgd_momentum: float = 0.9  # with train.optimizer=sgd
    weight_decay: float = 1e-4  # on weight matrices and conv kernels only (learn/optimizer.py)
    adam_beta1: float = 0.9  # AdamW betas as LightZero's UniZero (nanoGPT): (0.9, 0.95)
    adam_beta2: float = 0.95
    grad_clip: float = 5.0
    replay_ratio: float = 0.25  # updates per env step of each task (400k steps per task -> 100k updates)
    # Buffer reanalyze (learn/reanalyze.py). The paper's "buffer reanalyze frequency" (1/50 Atari, 0 DMC) counts
    # reanalyses per collect phase, as LightZero's buffer_reanalyze_freq: one phase is collect_steps_per_iter
    # batched env steps and the updates they owe, so 1/50 is one reanalysis after every 50th phase. A phase here
    # (400 steps x 8 envs = 3,200 env steps per task, 800 updates) is 20x LightZero Atari's (160 env steps).
    reanalyze_freq: float = 1 / 50  # reanalyses per collect phase: 0 (off) or 1/n for a whole n
    reanalyze_batch_size: int = 160  # windows of H steps re-searched per task each time
    reanalyze_partition: float = 0.75  # drawn from this oldest fraction of each env slot's stored rows
    target: TargetUpdate = TargetUpdate.soft
    target_momentum: float = 0.05
    hard_update_interval: int = 100
    # The target model's pass for the n-step bootstrap values: off, it starts td_steps rows into the window (as
    # LightZero's UniZero), so a bootstrap value never sees the window's first rows; on, it starts at the window's
    # first row (+ td_steps steps of compute) and each value sees up to H steps, e.g. VisualMatch's colour.
    bootstrap_from_window_start: bool = False
    latent_loss: LatentLoss = LatentLoss.group_kl
    latent_coef: float = 10.0
    reward_coef: float = 1.0
    policy_coef: float = 1.0
    value_coef: float = 0.5
    entropy_coef: float = 1e-4
    augmentation: Augmentation = Augmentation.none  # of the training frames (MuZero's preset: shift)
    buffer_capacity: int = 100_000  # transitions per task (paper: 1M, which does not fit 8 tasks in RAM)
    warmup_env_steps: int = 2_000  # per task, collected before the first update
    collect_steps_per_iter: int = 400  # batched steps (every env of every task once) between update phases
    checkpoint_interval: int = 20_000  # env steps per task
    keep_checkpoints: int = 2  # newest saves kept; the older one is the fallback if the newest is damaged
    device: str = "auto"  # auto: CUDA when there is one, else CPU; or cpu, cuda, cuda:N
    precision: Precision = Precision.auto
    cpu_threads: int = 0  # torch CPU threads; 0: half this process's share of the allocated cores (run_setup)
    tf32: bool = True  # fp32 matmuls and convolutions in TF32 on Ampere and newer GPUs; false: IEEE fp32
    prefetch: bool = True  # on a GPU, gather and pin the next minibatch in a thread while the update runs
    dist_timeout_s: float = 10800.0  # torchrun collectives; must outlast eval.max_wall_s and a checkpoint's writes
    seed: int = 0  # every random stream of the run starts from it (seeds.py)
    resume: bool = True  # continue from the run folder's checkpoint; false there is an error unless overwrite
    overwrite: bool = False  # with resume=false: move the folder's run into overwritten/<time>/, start afresh
    max_skipped_updates: int = 100  # consecutive non-finite updates after which the run stops as diverged
    # At its end a run is also diverged if its last update was skipped, or more than this fraction of its updates.
    max_skipped_fraction: float = 0.5
    allow_oversubscribe: bool = False  # start even when replay + model need more RAM than is available
    health: HealthConfig = field(default_factory=HealthConfig)


@dataclass
class EvalConfig:
    interval: int = 20_000  # env steps per task
    episodes: int = 8  # per task
    max_episode_steps: int = 27_000  # agent steps (108k frames / frame skip 4)
    max_wall_s: float = 3600.0  # an evaluation stops here, open episodes reporting their return so far; 0: no limit


@dataclass
class LoggingConfig:
    wandb: WandbMode = WandbMode.disabled
    wandb_project: str = "unizero-mt"  # the W&B project
    progress_interval_s: float = 10.0  # between progress lines; a longer update phase, evaluation or checkpoint write
    # prints one too


@dataclass
class Config:
    tasks: TasksConfig = field(default_factory=TasksConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    search: SearchConfig = field(default_factory=SearchConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)


# Keys a resumed run may change (a key, or every key under a group); any other change is refused,
# since the checkpoint's model, tasks, replay and learning schedule were built from the saved values.
RESUMABLE_KEYS = ("train.env_steps", "train.checkpoint_interval", "train.keep_checkpoints", "train.device",
                  "train.precision", "train.cpu_threads", "train.resume", "train.overwrite",
                  "train.max_skipped_updates", "train.max_skipped_fraction", "train.allow_oversubscribe",
                  "train.tf32", "train.prefetch", "train.dist_timeout_s", "train.health", "env.num_threads", "eval",
                  "logging")


# Keys that were removed, with what to set instead: overriding one is an error that says so.
REMOVED_KEYS = {
    "train.discount": "was removed: one discount serves the search and the value targets, set search.discount",
    "train.reanalyze_interval": "was removed (it counted updates): set train.reanalyze_freq, reanalyses per "
                                "collect phase (1/50: one every 50th phase)",
}


class ConfigError(ValueError):
    """A user error in the configuration; the message names the key."""

    def __init__(self, key: str, message: str):
        super().__init__(f"{key}: {message}")
        self.key = key


_POSITIVE_INTS = {
    "env.num_envs", "env.frame_skip", "env.max_episode_frames", "env.num_threads", "env.dmc_action_repeat",
    "env.dmc_episode_frames",
    "model.latent_dim", "model.nlayer", "model.nhead", "model.encoder_channels", "model.plane_channels",
    "model.simnorm_dim", "model.head_hidden", "model.support_bins", "model.ssl_proj_dim", "model.ssl_pred_dim",
    "search.num_simulations", "search.num_sampled_actions",
    "train.env_steps", "train.horizon", "train.task_batch_size", "train.td_steps", "train.buffer_capacity",
    "train.collect_steps_per_iter", "train.checkpoint_interval", "train.reanalyze_batch_size",
    "train.keep_checkpoints", "train.max_skipped_updates",
    "train.hard_update_interval", "train.health.probe_windows", "train.health.interval",
    "eval.interval", "eval.episodes", "eval.max_episode_steps",
}
_POSITIVE_FLOATS = {"train.lr", "train.grad_clip", "train.replay_ratio", "search.temperature", "search.c2",
                    "model.simnorm_temperature", "model.support_eps", "train.dist_timeout_s"}
_UNIT_INTERVAL = {"env.sticky_action_prob", "search.discount", "train.target_momentum", "search.noise_weight",
                  "train.max_skipped_fraction", "train.sgd_momentum", "train.reanalyze_partition", "model.dropout"}


def _get(cfg: Any, dotted: str) -> Any:
    node = cfg
    for part in dotted.split("."):
        node = getattr(node, part)
    return node


def validate(cfg: Any) -> None:
    """Check cross-field constraints and value ranges; raise ``ConfigError`` on the first problem."""
    for key in sorted(_POSITIVE_INTS):
        if _get(cfg, key) <= 0:
            raise ConfigError(key, f"must be a positive integer, got {_get(cfg, key)}")
    for key in sorted(_POSITIVE_FLOATS):
        if not _get(cfg, key) > 0:
            raise ConfigError(key, f"must be positive, got {_get(cfg, key)}")
    for key in sorted(_UNIT_INTERVAL):
        if not 0 <= _get(cfg, key) <= 1:
            raise ConfigError(key, f"must be in [0, 1], got {_get(cfg, key)}")
    for key in ("train.cpu_threads", "train.warmup_env_steps", "search.infer_context", "search.c1",
                "search.dirichlet_alpha", "train.weight_decay", "env.noop_max", "model.encoder_res_blocks",
                "model.plane_res_blocks",
                "train.latent_coef", "train.reward_coef", "train.policy_coef", "train.value_coef",
                "train.entropy_coef", "logging.progress_interval_s", "eval.max_wall_s"):
        if _get(cfg, key) < 0:
            raise ConfigError(key, f"must be non-negative, got {_get(cfg, key)}")
    for key in ("train.adam_beta1", "train.adam_beta2"):
        if not 0 <= _get(cfg, key) < 1:
            raise ConfigError(key, f"must be in [0, 1), got {_get(cfg, key)}")
    freq = cfg.train.reanalyze_freq
    if freq != 0 and not (0 < freq <= 1 and abs(round(1 / freq) * freq - 1) < 1e-9):
        raise ConfigError("train.reanalyze_freq", f"reanalyses per collect phase must be 0 (off) or 1/n for a whole "
                          f"n (one reanalysis every n phases), got {freq}")
    if cfg.env.dmc_episode_frames % cfg.env.dmc_action_repeat:
        raise ConfigError("env.dmc_episode_frames", f"{cfg.env.dmc_episode_frames} is not a whole number of agent "
                          f"steps of env.dmc_action_repeat={cfg.env.dmc_action_repeat} frames")
    if cfg.eval.max_wall_s and cfg.train.dist_timeout_s <= cfg.eval.max_wall_s:
        raise ConfigError("train.dist_timeout_s", f"{cfg.train.dist_timeout_s} s does not outlast an evaluation "
                          f"(eval.max_wall_s={cfg.eval.max_wall_s}): the other ranks wait that long at its gather")
    m = cfg.model
    if m.latent_dim % m.nhead:
        raise ConfigError("model.nhead", f"{m.nhead} does not divide model.latent_dim={m.latent_dim}")
    if m.latent_dim % m.simnorm_dim:
        raise ConfigError("model.simnorm_dim", f"{m.simnorm_dim} does not divide model.latent_dim={m.latent_dim}")
    if cfg.train.latent_loss == LatentLoss.group_kl and m.latent_norm not in (LatentNorm.simnorm, LatentNorm.softmax):
        raise ConfigError("train.latent_loss", f"group_kl compares distributions: it needs model.latent_norm "
                          f"simnorm or softmax, got {LatentNorm(m.latent_norm).value} (use mse or cosine)")
    if not m.policy_log_std_min < 2.0:
        raise ConfigError("model.policy_log_std_min",
                          f"must be below the log-std ceiling 2, got {m.policy_log_std_min}")
    if m.support_bins % 2 == 0:
        raise ConfigError("model.support_bins", f"must be odd (symmetric around 0), got {m.support_bins}")
    if (m.latent_dim // m.nhead) % 2:
        raise ConfigError("model.nhead", f"rotary positions need an even head size; model.latent_dim / model.nhead "
                          f"= {m.latent_dim // m.nhead}")
    bounds = list(cfg.train.lr_boundaries)
    if LrBoundaryUnit(cfg.train.lr_boundary_unit) is LrBoundaryUnit.updates:
        if any(b <= 0 or b != int(b) for b in bounds) or bounds != sorted(set(bounds)):
            raise ConfigError("train.lr_boundaries", f"with train.lr_boundary_unit=updates they must be increasing "
                              f"positive update counts, got {bounds}")
    elif any(not 0 < b < 1 for b in bounds) or bounds != sorted(set(bounds)):
        raise ConfigError("train.lr_boundaries", f"must be increasing fractions in (0, 1) (or update counts with "
                          f"train.lr_boundary_unit=updates), got {bounds}")
    if m.kind == ModelKind.muzero and cfg.search.infer_context != 0:
        raise ConfigError("search.infer_context", f"MuZero searches from the current observation alone (H_infer = 0),"
                          f" got {cfg.search.infer_context}")
    if cfg.search.infer_context > cfg.train.horizon - 1:
        raise ConfigError("search.infer_context",
                          f"{cfg.search.infer_context} context steps and the root exceed the attention window of "
                          f"train.horizon = {cfg.train.horizon} steps: at most {cfg.train.horizon - 1}")
    if len(cfg.tasks.games) == 0:
        raise ConfigError("tasks.games", "is empty")
    _check_games(list(cfg.tasks.games))
    _check_memory_context(cfg)
    rows_per_slot = cfg.train.buffer_capacity // cfg.env.num_envs
    if rows_per_slot < cfg.train.horizon + cfg.train.td_steps:
        raise ConfigError("train.buffer_capacity", f"{cfg.train.buffer_capacity} rows over env.num_envs="
                          f"{cfg.env.num_envs} slots leave {rows_per_slot} per slot, fewer than one window of "
                          f"train.horizon + train.td_steps = {cfg.train.horizon + cfg.train.td_steps} rows")
    if cfg.train.overwrite and cfg.train.resume:
        raise ConfigError("train.overwrite", "only applies with train.resume=false (a resumed run is never replaced)")
    device = str(cfg.train.device)
    if not (device in ("auto", "cpu", "cuda") or device.startswith("cuda:")):
        raise ConfigError("train.device", f"unknown device {device!r} (auto, cpu, cuda, cuda:N)")


def _check_games(games: list[str]) -> None:
    """Known games, each once; VisualMatch and DMControl tasks do not mix with other games."""
    for game in games:
        if game not in GAMES:
            raise ConfigError("tasks.games", f"unknown game {game!r}; known: {', '.join(GAMES)}")
    if len(set(games)) != len(games):
        raise ConfigError("tasks.games", f"lists a game twice: {games}")
    memory = [game for game in games if GAMES[game].kind == "visual_match"]
    if memory and len(memory) != len(games):
        raise ConfigError("tasks.games", "mixes VisualMatch ((3, 5, 5) views) with games of other observations")
    continuous = [game for game in games if GAMES[game].kind == "dmc"]
    if continuous and len(continuous) != len(games):
        raise ConfigError("tasks.games", f"mixes continuous-action DMControl tasks ({', '.join(continuous)}) "
                          "with discrete-action games")


def _check_memory_context(cfg: Any) -> None:
    """A VisualMatch suite needs UniZero's whole episode in the training window and in the search context.
    MuZero keeps its own unroll and a context of the root alone: it is the baseline that cannot remember."""
    if not any(GAMES[g].kind == "visual_match" for g in cfg.tasks.games):
        return
    memory = cfg.env.memory_length
    if memory < 0:
        raise ConfigError("env.memory_length", f"must be non-negative, got {memory}")
    if cfg.model.kind == ModelKind.muzero:
        return
    episode = episode_steps(memory)
    if cfg.train.horizon < episode:
        raise ConfigError("train.horizon", f"{cfg.train.horizon} steps cannot hold a VisualMatch episode of "
                          f"env.memory_length + 16 = {episode} steps (the colour is seen at its first step); "
                          "use +experiment=visual_match, which derives it")
    if cfg.search.infer_context < episode - 1:
        raise ConfigError("search.infer_context", f"{cfg.search.infer_context} context steps cannot reach back "
                          f"over a VisualMatch episode of {episode} steps: at least {episode - 1}; use "
                          "+experiment=visual_match, which derives it")
