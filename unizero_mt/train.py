"""Multitask UniZero training: `python -m unizero_mt.train tasks=atari8 model.nlayer=12`.

``Trainer.run`` is algorithm 1 of the paper, multitask as in appendix C:

    until every task has collected train.env_steps:
        collect  one batched MCTS over every env of every task, one env step each, into the task's replay
        train    the updates owed (replay_ratio per env step of each task), each on a balanced batch of
                 task_batch_size windows per task with the loss averaged over tasks; then clear the
                 inference contexts, whose cached latents the new weights made stale
        evaluate and checkpoint on schedule

``train`` first takes the run folder's lock and checks the start (resume point, config changes,
memory), so a refused start writes nothing; from then on run.json records how the run ends.
Rerunning in the same run folder resumes.
"""
from __future__ import annotations

import shlex
import sys
import time
from contextlib import contextmanager, nullcontext
from dataclasses import asdict
from pathlib import Path
from typing import Callable, Iterator

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from unizero_mt.atomic_io import write_text_atomic
from unizero_mt.checkpoint import Checkpoint, read_checkpoint
from unizero_mt.collect import Actor, collect_step
from unizero_mt.config import RESUMABLE_KEYS, Config, ConfigError, ModelKind
from unizero_mt.console_log import LOG_FILE, ConsoleCopy
from unizero_mt.data.prefetch import Prefetcher
from unizero_mt.data.replay import sample_balanced
from unizero_mt.distributed import (
    Dist,
    GradientSum,
    agree_run_stamp,
    all_true,
    barrier,
    gather_objects,
    init_from_env,
    rank_device,
    split_tasks,
)
from unizero_mt.evaluate import evaluate
from unizero_mt.extras import as_missing_extra, require_for_games
from unizero_mt.health import HealthCheckFailed, HealthChecks, HealthMonitor, enforce, merge_ranks
from unizero_mt.hydra_app import CONFIG_DIR, preflight, to_typed
from unizero_mt.learn.learner import updates_due
from unizero_mt.metrics import Progress, Wandb, eval_rows, eval_summary, fmt, train_rows
from unizero_mt.precision import configure_cuda, precision_choice
from unizero_mt.resume_exactness import resume_differences
from unizero_mt.run_files import (
    EVAL_COLUMNS,
    TRAIN_COLUMNS,
    CsvLog,
    RunFolderError,
    RunWriteError,
    read_config,
    read_rows,
    write_failed,
)
from unizero_mt.run_folder import RunFolder, RunRecord, Start
from unizero_mt.run_lock import RunLock, describe_holder
from unizero_mt.run_setup import (
    build_learner,
    build_model,
    code_version,
    default_cpu_threads,
    legal_actions,
    memory_plan,
    new_replay,
    resolve_device,
)
from unizero_mt.seeds import collect_seed, eval_seed, rank_seed
from unizero_mt.train_state import TrainState


class TrainingDiverged(RuntimeError):
    """Updates were skipped as non-finite: train.max_skipped_updates in a row, or at the end (``divergence_at_end``)."""


def divergence_at_end(updates: int, skipped: int, skipped_in_a_row: int, max_fraction: float) -> str | None:
    """Why a run that collected all its env steps diverged, or None: its last update was skipped (the run
    ends inside a streak of skipped updates), or more than ``max_fraction`` of its updates were skipped.
    A run shorter than train.max_skipped_updates updates never meets the in-a-row rule, so this one."""
    attempted = updates + skipped
    if skipped_in_a_row > 0:
        return f"the run ended inside a streak of {skipped_in_a_row} skipped (non-finite) updates"
    if attempted and skipped > max_fraction * attempted:
        return (f"{skipped} of its {attempted} updates were skipped as non-finite, more than "
                f"train.max_skipped_fraction={max_fraction}")
    return None


def _warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr, flush=True)


def _config_dict(cfg: Config) -> dict:
    return OmegaConf.to_container(OmegaConf.structured(cfg), enum_to_str=True)  # type: ignore[return-value]


class Trainer:
    """One training process: its ``TrainState``, the actors that collect and evaluate, the run
    folder's logs, and the schedule. Rank 0 writes the run folder."""

    def __init__(self, cfg: Config, folder: RunFolder, ctx: Dist, device: torch.device, start: Start):
        """Build the model and read the checkpoint, refusing (RunFolderError/ConfigError) before any write."""
        self.cfg, self.folder, self.ctx, self.device, self.start = cfg, folder, ctx, device, start
        self.log: Callable[[str], None] = (lambda m: print(m, flush=True)) if ctx.is_main else (lambda m: None)
        tc = cfg.train
        self.all_games = list(cfg.tasks.games)
        self.own = split_tasks(len(self.all_games), ctx)
        self.seed = rank_seed(tc.seed, ctx.rank)
        torch.manual_seed(tc.seed)  # identical initial weights on every rank
        self.legal = legal_actions(cfg, device)
        self.model = build_model(cfg, self.legal)
        self.params = self.model.num_parameters()["total"]
        memory = memory_plan(cfg, self.model, self.legal.shape[1], len(self.own), device)
        self.log(f"[setup] {cfg.tasks.name}: {len(self.all_games)} tasks on {device} x{ctx.world}, nlayer="
                 f"{cfg.model.nlayer}, {self.params / 1e6:.2f}M parameters ({self.model.parameter_summary()}); "
                 f"{memory.describe(tc.buffer_capacity)}")
        self.log(f"[setup] precision {precision_choice(device, tc.precision)[1]}")
        cuda_settings = configure_cuda(device, tc.tf32)
        if cuda_settings:
            self.log(f"[setup] {cuda_settings}")
        memory.check(cfg)
        self.ckpt: Checkpoint | None = None
        if start.resume_from is not None:
            self.ckpt = read_checkpoint(folder, start.resume_from, ctx, device, self.own)
        if ctx.is_main:
            for note in start.warnings + [memory.disk_warning(folder, tc.keep_checkpoints),
                                          self.ckpt and self.ckpt.warning]:
                if note:
                    _warn(note)
            for change in start.changes:
                self.log(f"[resume] config change: {change}")
            if self.ckpt is not None:
                evaluated = [int(float(r["env_steps"])) for r in read_rows(folder.eval_file)]
                for reason in resume_differences(read_config(folder.root), cfg, int(self.ckpt.state["env_steps"]),
                                                 int(self.ckpt.state["learner"]["updates"]), evaluated):
                    _warn(f"[resume] {reason}")
        self.record: RunRecord | None = None

    @contextmanager
    def recording(self) -> Iterator[None]:
        """Mark the run started in run.json, and record how it ends: done (by ``run``), diverged,
        cancelled (Ctrl-C), stopped (told to exit, as a preempted job is), or failed."""
        if self.ctx.is_main:
            self._begin()
        try:
            yield
        except BaseException as err:
            status = ("diverged" if isinstance(err, TrainingDiverged) else
                      "cancelled" if isinstance(err, KeyboardInterrupt) else
                      "stopped" if isinstance(err, SystemExit) else "failed")
            if self.record is not None:
                try:
                    self.record.update(status=status, error=f"{type(err).__name__}: {' '.join(str(err).split())}"[:500])
                except RunFolderError as unrecorded:  # the disk that failed the run may not take run.json either
                    _warn(f"{unrecorded}: run.json does not say {status!r}")
            raise

    def _begin(self) -> None:
        """The first write of a start: move an overwritten run aside, then the config, logs and run.json."""
        folder, cfg = self.folder, self.cfg
        if self.start.move_aside:
            self.log(f"[setup] train.overwrite: the earlier run is now in {folder.move_aside()}")
        folder.drop_partial_saves()
        write_text_atomic(folder.config_file, OmegaConf.to_yaml(OmegaConf.structured(cfg)))
        resumed_at = int(self.ckpt.state["env_steps"]) if self.ckpt else 0
        self.eval_log = CsvLog(folder.eval_file, EVAL_COLUMNS)
        self.train_log = CsvLog(folder.train_file, TRAIN_COLUMNS)
        self.health = HealthMonitor(folder.health_file)
        for log in (self.eval_log, self.train_log, self.health):
            log.truncate_after(resumed_at)  # rows after the resume point are logged again
        self.record = RunRecord(folder, {
            "code_version": code_version(), "params": self.params, "nlayer": cfg.model.nlayer,
            "model_kind": ModelKind(cfg.model.kind).value,
            "seed": cfg.train.seed, "suite": cfg.tasks.name, "games": self.all_games})
        self.record.update(env_steps={g: resumed_at for g in self.all_games})

    def setup(self) -> None:
        """Learner, replays, RNG streams and actors; continue from the checkpoint when resuming."""
        cfg, tc, ctx = self.cfg, self.cfg.train, self.ctx
        sync = GradientSum(self.model, ctx) if ctx.enabled else None
        learner = build_learner(self.model, cfg, self.legal, own_tasks=self.own, grad_sync=sync)
        replays = [new_replay(cfg, self.model, self.legal, k) for k in self.own]
        self.state = TrainState(self.model, learner, replays, [self.all_games[k] for k in self.own],
                                np.random.default_rng(self.seed),
                                torch.Generator(device=self.device).manual_seed(self.seed), ctx)
        if self.ckpt is not None:
            self.state.load(self.folder, self.ckpt)
            self.log(f"[resume] {self.ckpt.step.name}: {self.state.env_steps} env steps/task, {learner.updates} "
                     "updates")
            self.ckpt = None  # its tensors are in the model now
        s = self.state
        self.wandb = Wandb(cfg.logging.wandb.value, cfg.logging.wandb_project, self.folder.root, asdict(cfg),
                           self.folder.root.name) if ctx.is_main else None
        self.actor = Actor(self.model, cfg, self.legal, cfg.env.num_envs, training=True,
                           seed=collect_seed(self.seed, s.env_steps), tasks=self.own)
        self.health_checks = HealthChecks(cfg, self.seed, s.games, self.own)
        self.eval_actor: Actor | None = None
        self.restore_actors()
        # from the last evaluation eval.csv holds: one a signal cut short is redone at the resume point
        evaluated = [int(float(r["env_steps"])) for r in read_rows(self.folder.eval_file)]
        last_eval = max((n for n in evaluated if n <= s.env_steps), default=0)
        self.next_eval = (last_eval // cfg.eval.interval + 1) * cfg.eval.interval
        self.next_ckpt = (s.env_steps // tc.checkpoint_interval + 1) * tc.checkpoint_interval
        self.steps_at_start, self.last_print = s.env_steps, -float("inf")
        self.last_norm_mean = self.record.info["last_normalized_mean"] if self.record else None
        self.recent_returns: list[list[float]] = [[] for _ in self.own]
        self.summary: dict = {}

    def restore_actors(self) -> None:
        """Give the actors the state the checkpoint kept (building the eval actor now if the saved run had one), so
        their envs, observations and contexts continue where the saved run's were; say in one line where they
        cannot, since from there the run is not the one an uninterrupted run would be."""
        s = self.state
        s.actors["collect"] = self.actor
        saved, s.actor_states = s.actor_states, {}
        if s.env_steps and "collect" not in saved:
            _warn(f"[resume] the checkpoint holds no env state (saved by another number of processes or by older "
                  f"code): the training envs start new episodes (seed {collect_seed(self.seed, s.env_steps)}), so "
                  "the run is not bit for bit the one an uninterrupted run would give")
        if "eval" in saved:
            if int(saved["eval"]["num_envs"]) == self.cfg.eval.episodes:
                self.eval_actor = s.actors["eval"] = self.new_eval_actor()
            else:
                saved.pop("eval")  # eval.episodes changed: the evaluation envs start afresh
        for role, state in saved.items():
            for game in s.actors[role].load_state_dict(state):
                _warn(f"[resume] {game}: its {role} envs, rebuilt from their seed and replayed, did not give the saved "
                      "run's observations (the env is not deterministic given its seed and actions): they go on from "
                      "other states, so the run is not bit for bit the uninterrupted run")

    def new_eval_actor(self) -> Actor:
        return Actor(self.model, self.cfg, self.legal, self.cfg.eval.episodes, training=False,
                     seed=eval_seed(self.seed), tasks=self.own)

    def run(self) -> dict:
        """Algorithm 1 until every task has train.env_steps; returns the final evaluation's summary."""
        s, tc = self.state, self.cfg.train
        s.started = self.started = time.time()
        if self.next_eval <= s.env_steps < tc.env_steps:  # resumed past an evaluation that did not finish
            self.summary = self.evaluate()
            self.next_eval = (s.env_steps // self.cfg.eval.interval + 1) * self.cfg.eval.interval
        while s.env_steps < tc.env_steps:
            self.collect(min(tc.collect_steps_per_iter, -(-(tc.env_steps - s.env_steps) // self.cfg.env.num_envs)))
            self.train_owed()
            s.learner.maybe_reanalyze(s.replays, s.rng, s.search_rng)
            self.report()
            if s.env_steps >= self.next_eval or s.env_steps >= tc.env_steps:
                self.summary = self.evaluate()
                self.next_eval += self.cfg.eval.interval
            if s.env_steps >= self.next_ckpt or s.env_steps >= tc.env_steps:
                self.save_checkpoint()
                self.next_ckpt += tc.checkpoint_interval
        if not self.summary:  # resumed at the end: its final evaluation is in eval.csv, unless it was cut off
            logged = read_rows(self.folder.eval_file, s.env_steps)
            self.summary = eval_summary(logged) if logged else self.evaluate()
        why = divergence_at_end(s.learner.updates, s.learner.skipped, s.learner.skipped_in_a_row,
                                tc.max_skipped_fraction)
        if why:
            applied = f"{s.learner.updates} update{'s' if s.learner.updates != 1 else ''} applied"
            raise TrainingDiverged(f"{why}; {applied} in {s.env_steps} env steps/task. "
                                   "Lower train.lr or check the inputs")
        self.finish()
        return self.summary

    def collect(self, steps: int) -> None:
        """``steps`` env steps of every env of every task, searched as one batch each."""
        for _ in range(steps):
            stats = collect_step(self.actor, self.state.replays, self.state.search_rng)
            self.state.env_steps += self.cfg.env.num_envs
            for k, returns in enumerate(stats.episode_returns):
                self.recent_returns[k] = (self.recent_returns[k] + returns)[-10:]

    def train_owed(self) -> None:
        """The updates owed by the steps collected so far; a skipped (non-finite) update is not owed again,
        and train.max_skipped_updates of them in a row end the run as diverged."""
        s, tc, learner = self.state, self.cfg.train, self.state.learner
        window = tc.horizon + tc.td_steps
        owed = updates_due(s.env_steps, tc.warmup_env_steps, tc.replay_ratio, learner.updates + learner.skipped)
        if not owed or not all_true(all(r.num_windows(window).sum() > 0 for r in s.replays), self.ctx):
            return
        progress = Progress("update", owed, "updates", self.cfg.logging.progress_interval_s, self.log)
        results, updates_before = [], learner.updates
        gpu = self.device.type == "cuda"
        s.batches = Prefetcher(lambda: sample_balanced(s.replays, tc.task_batch_size, window, s.rng), owed, s.rng,
                               pin=gpu, background=gpu and tc.prefetch)
        try:
            for i, batch in enumerate(s.batches):
                results.append(learner.update(batch))
                progress.step(i + 1, f", skipped {learner.skipped_in_a_row} in a row")
                if learner.skipped_in_a_row >= tc.max_skipped_updates:
                    break
        finally:
            s.batches.close()
            s.batches = None
        progress.finish(f"{len(results)} updates (skipped {sum(r.skipped for r in results)})")
        self.actor.context.clear()  # the weights changed: cached latents are stale
        rows = [row for part in gather_objects(train_rows(learner.updates, s.env_steps, s.games, results), self.ctx)
                for row in part]
        found = self.health_checks.after_phase(learner, self.actor.model, s.replays, results, updates_before)
        signals = merge_ranks(gather_objects(found, self.ctx))
        if self.ctx.is_main:
            self.train_log.append(rows)
            self.health.record(learner.updates, s.env_steps, signals)
            self.wandb.log({f"health/{task}/{name}": v for (task, name), v in signals.items()}, step=s.env_steps)
            self.wandb.log({f"train/{k}": rows[-1][k] for k in ("loss_total", "loss_latent", "loss_value")
                            if rows[-1][k] != ""}, step=s.env_steps)
        enforce(signals, tc.health.strict, learner.updates, self.device)  # after the failing value is logged
        if learner.skipped_in_a_row >= tc.max_skipped_updates:
            raise TrainingDiverged(
                f"train.max_skipped_updates: {learner.skipped_in_a_row} updates in a row had a non-finite loss or "
                f"gradient (last loss {results[-1].loss}); stopped at {s.env_steps} env steps/task after "
                f"{learner.updates} updates. Lower train.lr or check the inputs")

    def report(self) -> None:
        """The progress line and run.json, every logging.progress_interval_s and at the end."""
        s, now = self.state, time.time()
        if now - self.last_print < self.cfg.logging.progress_interval_s and s.env_steps < self.cfg.train.env_steps:
            return
        rate = (s.env_steps - self.steps_at_start) * len(self.all_games) / max(now - self.started, 1e-9)
        recent = " ".join(f"{g}={np.mean(r):.1f}" if r else f"{g}=-" for g, r in zip(s.games, self.recent_returns))
        self.log(f"[train] env_steps {s.env_steps}/{self.cfg.train.env_steps} per task | {rate:.1f} env-steps/s | "
                 f"updates {s.learner.updates} (skipped {s.learner.skipped}) | last normalized mean "
                 f"{fmt(self.last_norm_mean)} | train returns {recent}")
        self.last_print = now
        if self.record is not None:
            self.record.update(env_steps={g: s.env_steps for g in self.all_games}, updates=s.learner.updates,
                               wall_time_s=round(s.wall_time_s(), 1), last_normalized_mean=self.last_norm_mean)

    def evaluate(self) -> dict:
        """Greedy MCTS episodes of every task; one eval.csv row per task."""
        s, ev = self.state, self.cfg.eval
        if self.eval_actor is None:
            self.eval_actor = self.state.actors["eval"] = self.new_eval_actor()
        progress = Progress("eval", ev.max_episode_steps, "steps", self.cfg.logging.progress_interval_s, self.log)
        ended_at = [0, 0]  # steps, episodes ended

        def on_step(t: int, ended: int) -> None:
            ended_at[:] = t, ended
            progress.step(t, f", {ended}/{self.eval_actor.num_slots} episodes ended")

        started = time.monotonic()
        returns = evaluate(self.eval_actor, ev.max_episode_steps, s.search_rng, progress=on_step,
                           max_wall_s=ev.max_wall_s)
        progress.finish(f"{self.eval_actor.num_slots} episodes")
        if ev.max_wall_s and time.monotonic() - started >= ev.max_wall_s and ended_at[1] < self.eval_actor.num_slots:
            _warn(f"eval.max_wall_s: evaluation stopped after {ended_at[0]} steps, {ev.max_wall_s:.0f} s; "
                  f"{self.eval_actor.num_slots - ended_at[1]} open episode(s) report their return so far")
        rows = [row for part in gather_objects(eval_rows(s.env_steps, returns, s.learner.updates, s.wall_time_s()),
                                               self.ctx) for row in part]
        result = eval_summary(rows)
        self.last_norm_mean = result["normalized_mean"]
        if self.ctx.is_main:
            self.eval_log.append(rows)
            self.wandb.log({"eval/normalized_mean": result["normalized_mean"],
                            "eval/normalized_median": result["normalized_median"],
                            **{f"eval/return/{r['task']}": r["return_mean"] for r in rows}}, step=s.env_steps)
        self.log(f"[eval] env_steps={s.env_steps}/task updates={s.learner.updates} {result['normalization']} mean="
                 f"{fmt(result['normalized_mean'])} median={fmt(result['normalized_median'])} | "
                 + " ".join(f"{r['task']}={r['return_mean']:.1f}" for r in rows))
        return result

    def save_checkpoint(self) -> Path:
        """Checkpoint the training state now (also what a preemption signal handler calls)."""
        return self.state.save(self.folder, self.cfg.train.keep_checkpoints, self.cfg.logging.progress_interval_s,
                               self.log)

    def finish(self) -> None:
        s = self.state
        if self.record is not None:
            self.record.update(status="done", env_steps={g: s.env_steps for g in self.all_games},
                               updates=s.learner.updates, wall_time_s=round(s.wall_time_s(), 1),
                               last_normalized_mean=self.last_norm_mean)
        if self.wandb is not None:
            self.wandb.finish()
        self.actor.close()
        if self.eval_actor is not None:
            self.eval_actor.close()
        barrier(self.ctx)


def _lock(folder: RunFolder, ctx: Dist, device: torch.device) -> RunLock | None:
    """Rank 0 locks the run folder; every rank refuses together when it cannot."""
    lock, error = None, None
    if ctx.is_main:
        try:
            folder.create()
            lock = folder.lock().acquire()
        except RunFolderError as err:
            error = err
    if not all_true(error is None, ctx):
        raise error or RunFolderError(f"{folder.root}: rank 0 could not lock the run folder")
    if lock is not None and lock.takeover:
        _warn(f"{folder.root}: taking over the lock left by {describe_holder(lock.takeover)}, which has ended")
    return lock


def _end_line(trainer: Trainer, resume_with: str) -> None:
    """How the run ended, where it is and the command that continues it (stdout when done, else stderr)."""
    info, folder = trainer.record.info if trainer.record else {}, trainer.folder
    status = str(info.get("status", "failed"))
    if status == "done":
        print(f"[run] done: {folder.root.resolve()}; to train it further: {resume_with} with a larger "
              "train.env_steps", flush=True)
        return
    latest = folder.latest_file.read_text().strip() if folder.latest_file.is_file() else "none"
    why = " (Ctrl-C writes none)" if status == "cancelled" else ""
    print(f"[run] {status}: {folder.root.resolve()}; last checkpoint {latest}{why}; resume it with: {resume_with}",
          file=sys.stderr, flush=True)


def train(cfg: Config, run_dir: Path, attach: Callable[[Trainer], None] | None = None,
          command: str | None = None) -> dict:
    """Run (or resume) training in ``run_dir``; returns the final eval summary.

    ``attach`` gets the ``Trainer`` once it holds the training state (a launcher's preemption handler
    calls its ``save_checkpoint``). Under torchrun each rank trains on its own block of tasks (see
    ``unizero_mt.distributed``); rank 0 writes the run folder, and copies the console into its train.log.
    ``command``: the command line that resumes the run, named at its start and end.
    """
    tc = cfg.train
    require_for_games(list(cfg.tasks.games))  # a missing extra is one line before anything starts
    torch.set_num_threads(tc.cpu_threads or default_cpu_threads())
    device = resolve_device(tc.device)
    ctx = init_from_env(device, tc.dist_timeout_s)
    device = rank_device(device, ctx)
    folder = RunFolder(run_dir)
    lock = _lock(folder, ctx, device)
    resume_with = command or f"the same command with hydra.run.dir={folder.root.resolve()}"
    trainer: Trainer | None = None
    try:
        with ConsoleCopy() if ctx.is_main else nullcontext() as console:
            try:
                start = folder.plan_start(_config_dict(cfg), tc.resume, tc.overwrite, RESUMABLE_KEYS)
                if ctx.is_main:
                    begins = f"resumes from {start.resume_from.name}" if start.resume_from else "starts"
                    print(f"[run] {folder.root.resolve()}: {begins}; resume it with: {resume_with}", flush=True)
                trainer = Trainer(cfg, folder, ctx, device, start)
                with trainer.recording():
                    if console is not None:
                        console.to_file(folder.root / LOG_FILE)
                    trainer.setup()
                    if attach is not None:
                        attach(trainer)
                    return trainer.run()
            except KeyboardInterrupt:
                if (trainer is None or trainer.record is None) and ctx.is_main:
                    print(f"[run] cancelled before it started: {folder.root.resolve()} is as it was", file=sys.stderr,
                          flush=True)
                raise
            finally:
                if trainer is not None and trainer.record is not None and ctx.is_main:
                    _end_line(trainer, resume_with)
    finally:
        if lock is not None:
            lock.release()


@hydra.main(config_path=CONFIG_DIR, config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    overrides = list(HydraConfig.get().overrides.task)
    typed = to_typed(cfg, overrides)
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    command = shlex.join(["python", "-m", "unizero_mt.train", *overrides, f"hydra.run.dir={run_dir.resolve()}"])
    try:
        train(typed, run_dir, command=command)
    except KeyboardInterrupt:
        sys.exit(130)  # the run's last line said where it is and how to resume it
    except ModuleNotFoundError as err:
        missing = as_missing_extra(err)
        if missing is None:
            raise
        print(f"error: {missing}", file=sys.stderr)
        sys.exit(2)
    except OSError as err:  # a write outside the checkpoint and the metrics (those name their file)
        print(f"error: {write_failed(Path(err.filename), err) if err.filename else err}", file=sys.stderr)
        sys.exit(1)
    except ConfigError as err:
        print(f"config error: {err}", file=sys.stderr)
        sys.exit(2)
    except RunWriteError as err:  # the run had started: run.json says failed
        print(f"error: {err}", file=sys.stderr)
        sys.exit(1)
    except RunFolderError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    except TrainingDiverged as err:
        print(f"diverged: {err}", file=sys.stderr)
        sys.exit(3)
    except HealthCheckFailed as err:
        print(f"failed: {err}", file=sys.stderr)
        sys.exit(4)


if __name__ == "__main__":
    agree_run_stamp()  # torchrun: every rank names its run folder from rank 0's start time
    preflight(sys.argv[1:])
    main()
