"""Submitting sweep jobs: a Slurm job array through submitit, or local processes under a concurrency cap."""
from __future__ import annotations

import contextlib
import io
import re
import shlex
import shutil
import subprocess
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import submitit
from submitit.core.utils import FailedJobError
from submitit.slurm.slurm import _make_sbatch_string

from launch.job import LAUNCH_FILE, TrainJob
from launch.manifest import JobEntry, LaunchError, Manifest
from unizero_mt.run_files import now, read_json

SUBMITIT_DIR = "submitit"
DRY_RUN_SCRIPT = "sweep.sbatch"
TERMINAL_STATES = ("done", "failed", "stopped", "cancelled")


@dataclass
class SlurmOptions:
    """Resources asked of Slurm for every job of the array (one training process per job)."""

    partition: str | None = None
    account: str | None = None
    qos: str | None = None
    constraint: str | None = None
    gpus_per_job: int = 0
    cpus_per_job: int = 8
    mem_gb: int = 64
    time_min: int = 1440
    signal_delay_s: int = 300
    job_name: str = "unizero-mt"
    setup: list[str] = field(default_factory=list)
    sbatch_args: dict[str, str] = field(default_factory=dict)

    def parameters(self, max_parallel: int) -> dict:
        """SlurmExecutor parameters (sbatch names); ``array_parallelism`` becomes the ``%N`` of ``--array``.

        ``--requeue`` lets submitit's ``scontrol requeue`` work on clusters whose default is no-requeue.
        """
        params: dict = {
            "job_name": self.job_name, "time": self.time_min, "nodes": 1, "ntasks_per_node": 1,
            "cpus_per_task": self.cpus_per_job, "mem": f"{self.mem_gb}GB", "signal_delay_s": self.signal_delay_s,
            "array_parallelism": max_parallel, "additional_parameters": {"requeue": True, **self.sbatch_args},
        }
        if self.gpus_per_job:
            params["gpus_per_node"] = self.gpus_per_job
        for key in ("partition", "account", "qos", "constraint"):
            if getattr(self, key):
                params[key] = getattr(self, key)
        if self.setup:
            params["setup"] = list(self.setup)
        return params


def _jobs_folder(sweep_dir: Path) -> Path:
    return Path(sweep_dir).absolute() / SUBMITIT_DIR / "%j"


def _train_job(entry: JobEntry, max_requeues: int, torch_threads: int | None) -> TrainJob:
    return TrainJob(overrides=list(entry.overrides), run_dir=entry.run_dir, max_requeues=max_requeues,
                    torch_threads=torch_threads)


def sbatch_script(sweep_dir: Path, n_jobs: int, options: SlurmOptions, max_parallel: int) -> str:
    """The sbatch script a submission of ``n_jobs`` would send, built by submitit's own generator."""
    folder = _jobs_folder(sweep_dir)
    command = " ".join([shlex.quote(sys.executable), "-u -m submitit.core._submit", shlex.quote(str(folder))])
    return _make_sbatch_string(command=command, folder=folder, map_count=n_jobs if n_jobs > 1 else None,
                               **options.parameters(max_parallel))


def require_slurm() -> None:
    """Fail before anything is written when there is no Slurm to submit to."""
    if shutil.which("sbatch") is None or shutil.which("srun") is None:
        raise LaunchError("--backend slurm: sbatch/srun not found on PATH (run this on a Slurm login node), "
                          "or add --dry-run to only write the sbatch script")


@dataclass
class NodeSize:
    """What one node of a partition offers, as sinfo lists it."""

    cpus: int
    mem_gb: float
    gpus: int


def partition_nodes(partition: str | None) -> list[NodeSize] | None:
    """The nodes of ``partition`` (of the default partition when None): [] for a partition sinfo does not
    list, None when sinfo cannot run. GPUs come from the Gres column (``gpu:4``, ``gpu:a100:4(S:0-1)``)."""
    try:
        out = subprocess.run(["sinfo", "-h", "-N", "-o", "%P|%c|%m|%G"], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if out.returncode != 0:
        return None
    nodes = []
    for line in out.stdout.splitlines():
        name, cpus, mem_mb, gres = (line.split("|") + ["", "", "", ""])[:4]
        if (name.rstrip("*") == partition if partition else name.endswith("*")) and cpus.isdigit():
            gpus = [int(m.group(1)) for m in re.finditer(r"(?:^|,)gpu(?::[^:,(]+)?:(\d+)", gres)]
            nodes.append(NodeSize(int(cpus), int(mem_mb) / 1024 if mem_mb.isdigit() else float("inf"), sum(gpus)))
    return nodes


# sbatch's error -> the launcher option behind it
_SBATCH_OPTIONS = [("partition", "--partition"), ("gres", "--gpus-per-job"), ("memory", "--mem-gb"),
                   ("feature", "--constraint"), ("account", "--account"), ("qos", "--qos"),
                   ("time limit", "--time-min"),
                   ("node configuration", "--cpus-per-job, --mem-gb or --gpus-per-job")]


def submission_error(stderr: str, options: SlurmOptions) -> LaunchError:
    """One line out of sbatch's refusal, naming the option that most likely caused it."""
    lines = [line.removeprefix("sbatch: error: ").strip() for line in stderr.splitlines()
             if "error" in line.lower() and "Traceback" not in line]
    message = "; ".join(dict.fromkeys(lines)) or (stderr.strip().splitlines() or ["no message"])[-1]
    values = {"--partition": options.partition, "--gpus-per-job": options.gpus_per_job, "--mem-gb": options.mem_gb,
              "--constraint": options.constraint, "--account": options.account, "--qos": options.qos,
              "--time-min": options.time_min}
    hint = next((option for word, option in _SBATCH_OPTIONS if word in message.lower()), None)
    where = "" if hint is None else (f" (check {hint} {values[hint]})" if hint in values else f" (check {hint})")
    return LaunchError(f"sbatch refused the job array: {message}{where}")


# squeue states of a job that is queued, running or about to run again
_ALIVE = {"PENDING", "RUNNING", "CONFIGURING", "COMPLETING", "REQUEUED", "REQUEUE_HOLD", "REQUEUE_FED", "RESIZING",
          "SUSPENDED", "SIGNALING", "STAGE_OUT", "STOPPED"}


def slurm_job_alive(job_id: str | None) -> bool | None:
    """Whether Slurm still queues or runs the job; None when squeue cannot tell (no Slurm, controller down).

    A job Slurm no longer knows (it ended long enough ago) is not alive."""
    if not job_id:
        return False
    try:
        out = subprocess.run(["squeue", "-h", "-j", str(job_id), "-o", "%T"], capture_output=True, text=True,
                             timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if out.returncode != 0:
        return False if "Invalid job id" in out.stderr else None
    return bool(_ALIVE & set(out.stdout.split()))


def submit_slurm(sweep_dir: Path, entries: list[JobEntry], manifest: Manifest, options: SlurmOptions,
                 max_parallel: int, max_requeues: int) -> None:
    """Submit all entries as one job array and record their ids; returns once Slurm has accepted them."""
    executor = submitit.SlurmExecutor(folder=_jobs_folder(sweep_dir), max_num_timeout=max_requeues)
    executor.update_parameters(**options.parameters(max_parallel))
    try:
        with contextlib.redirect_stderr(io.StringIO()):  # submitit echoes sbatch's stderr; the error below says it
            jobs = executor.submit_array([_train_job(e, max_requeues, options.cpus_per_job) for e in entries])
    except FailedJobError as err:
        raise submission_error(str(err), options) from None
    submitted = now()
    for entry, job in zip(entries, jobs):
        entry.mark("submitted", backend="slurm", job_id=str(job.job_id), submitted=submitted,
                   log=str(job.paths.stdout))
        print(f"[sweep] {entry.name}: slurm job {job.job_id}, log {job.paths.stdout}", flush=True)
    manifest.save()


def _final_state(entry: JobEntry) -> str:
    """What the job itself recorded; a process that died without recording anything failed."""
    state = read_json(Path(entry.run_dir) / LAUNCH_FILE).get("state")
    return state if state in TERMINAL_STATES else "failed"


def run_local(sweep_dir: Path, entries: list[JobEntry], manifest: Manifest, options: SlurmOptions,
              max_parallel: int, max_requeues: int, poll_s: float = 0.5) -> bool:
    """Run the entries as local submitit jobs, at most ``max_parallel`` at once; blocks until all end.

    Of ``options`` only the timing and thread count apply: ``signal_delay_s`` before ``time_min`` a job is
    signalled, checkpoints and restarts from the checkpoint; it uses ``cpus_per_job`` torch threads.
    Returns True when every job is done.
    """
    executor = submitit.LocalExecutor(folder=_jobs_folder(sweep_dir), max_num_timeout=max_requeues)
    executor.update_parameters(timeout_min=options.time_min, signal_delay_s=options.signal_delay_s)
    pending, running = deque(entries), {}
    try:
        while pending or running:
            while pending and len(running) < max_parallel:
                entry = pending.popleft()
                job = executor.submit(_train_job(entry, max_requeues, options.cpus_per_job))
                entry.mark("running", backend="local", job_id=str(job.job_id), submitted=now(),
                           log=str(job.paths.stdout))
                manifest.save()
                running[entry.name] = (entry, job)
                print(f"[sweep] started {entry.name} (pid {job.job_id}), log {job.paths.stdout}", flush=True)
            for name, (entry, job) in list(running.items()):
                if job.done():
                    entry.mark(_final_state(entry))
                    manifest.save()
                    del running[name]
                    hint = "" if entry.state == "done" else f"; see {job.paths.stderr}"
                    print(f"[sweep] {entry.name}: {entry.state}{hint}", flush=True)
            time.sleep(poll_s)
    except KeyboardInterrupt:
        for entry, job in running.values():
            job.cancel()
            entry.mark("cancelled")
        for entry in pending:
            entry.mark("cancelled")
        manifest.save()
        print("[sweep] cancelled; rerun the same command to resume from the last checkpoints", flush=True)
        raise SystemExit(130) from None
    return all(e.state == "done" for e in entries)
