"""The job every backend runs: compose the config, train in the run folder, requeue on preemption.

``TrainJob`` is a ``submitit.helpers.Checkpointable``: when Slurm (or the local executor) signals a
timeout or preemption, submitit calls ``checkpoint()``, which saves the training state immediately and
returns a resubmission of the job. The resubmitted job trains in the same run folder, so it resumes
from that checkpoint. The run folder's ``launch.json`` records the job's state and requeues, which lets
``launch.status`` report them from the run folders alone. The job holds the run folder's lock from
before its first record to its last, so a second job on the same folder changes nothing there.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import submitit

from unizero_mt.atomic_io import write_json_atomic
from unizero_mt.run_files import now, read_json
from unizero_mt.run_folder import RunFolder

LAUNCH_FILE = "launch.json"  # in each run folder: the job's state and its event history
LIVE_STATES = ("running", "requeued")


def env_steps_reached(run_dir: Path) -> int:
    """The smallest per-task env-step count in run.json (0 before training starts)."""
    steps = RunFolder(run_dir).info().get("env_steps") or {}
    return min(steps.values(), default=0)


def record_event(run_dir: Path, state: str, **fields: Any) -> None:
    """Set the job's state in launch.json and append it to the event history."""
    path = run_dir / LAUNCH_FILE
    data = read_json(path)
    event = {"time": now(), "state": state, "env_steps": env_steps_reached(run_dir), **fields}
    data.update({k: v for k, v in event.items() if k != "time"}, updated=event["time"])
    data.setdefault("events", []).append(event)
    write_json_atomic(path, data)


def slurm_restarts() -> int:
    """How often Slurm has requeued this job, however that happened (submitit's requeue after a signal, an
    external ``scontrol requeue``, a node failure): SLURM_RESTART_COUNT, 0 outside Slurm or on a first run."""
    value = os.environ.get("SLURM_RESTART_COUNT", "")
    return int(value) if value.isdigit() else 0


def _job_id() -> str | None:
    """The scheduler's id of the current job; None when called outside submitit."""
    try:
        return str(submitit.JobEnvironment().job_id)
    except RuntimeError:
        return None


@dataclass
class TrainJob(submitit.helpers.Checkpointable):
    """One sweep job: train ``overrides`` in ``run_dir``, requeueing at most ``max_requeues`` times.

    ``requeues`` travels inside the pickled resubmission, so a requeued job knows its remaining budget
    without trusting files a crash may have left behind; a new ``launch.sweep`` submission starts afresh.
    A job requeued behind submitit's back (``scontrol requeue``) runs its old pickle again, so on Slurm the
    count is also Slurm's own restart count, whichever is larger.
    """

    overrides: list[str]
    run_dir: str
    max_requeues: int = 3
    torch_threads: int | None = None
    requeues: int = 0
    trainer: Any = field(default=None, init=False, repr=False, compare=False)  # the running Trainer

    def __call__(self) -> dict:
        """Train to completion; torch is imported here so the thread count is set before it starts."""
        run_dir = Path(self.run_dir)
        overrides = list(self.overrides)
        self.requeues = max(self.requeues, slurm_restarts())
        if self.torch_threads:
            os.environ["OMP_NUM_THREADS"] = str(self.torch_threads)
            overrides.append(f"train.cpu_threads={self.torch_threads}")  # train() sets torch's count from it
        from unizero_mt.hydra_app import compose
        from unizero_mt.train import train

        folder = RunFolder(run_dir)
        folder.create()
        with folder.lock():
            record_event(run_dir, "running", job_id=_job_id(), pid=os.getpid(), requeues=self.requeues,
                         max_requeues=self.max_requeues)
            try:
                summary = train(compose(overrides), run_dir, attach=lambda trainer: setattr(self, "trainer", trainer))
            except KeyboardInterrupt:
                record_event(run_dir, "cancelled")
                raise
            except BaseException as err:
                state = read_json(run_dir / LAUNCH_FILE).get("state")
                if state in ("requeued", "stopped"):  # submitit ends a signalled job by raising: not a failure
                    folder.set_status(state)
                else:
                    record_event(run_dir, "failed", error=f"{type(err).__name__}: {err}"[:500])
                raise
            finally:
                self.trainer = None
            record_event(run_dir, "done")
        return summary

    def checkpoint(self, *args: Any, **kwargs: Any) -> submitit.helpers.DelayedSubmission | None:
        """Save the training state now, then resubmit (or, past the requeue budget, stop)."""
        run_dir = Path(self.run_dir)
        saved = self.trainer is not None
        if saved:
            self.trainer.save_checkpoint()
        if self.requeues >= self.max_requeues:
            record_event(run_dir, "stopped", saved=saved,
                         reason=f"preempted or timed out after {self.requeues} requeue(s) (--max-requeues)")
            return None
        record_event(run_dir, "requeued", saved=saved, requeues=self.requeues + 1)
        return submitit.helpers.DelayedSubmission(replace(self, requeues=self.requeues + 1), *args, **kwargs)
