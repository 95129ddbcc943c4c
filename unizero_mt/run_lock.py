"""The run folder's lock: one training process per folder, and who holds it for status tables."""
from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import time
from pathlib import Path
from typing import Any

from unizero_mt.run_files import LOCK_FILE, RunFolderError, now


class RunInUse(RunFolderError):
    """Another process holds the run folder's lock."""


class RunLock:
    """An exclusive ``flock`` on ``run.lock``; the file names the holder while it is held.

    The kernel drops the lock when its process dies, however it dies: a later start that finds the
    holder's details left in the file takes over with a warning. Re-acquiring in the process that
    holds it nests (a launcher job holds it around ``train``). The file is never replaced or
    deleted, so two processes always lock the same inode.
    """

    _held: dict[Path, "RunLock"] = {}  # this process's locks, for nesting

    def __init__(self, run_dir: Path):
        self.path = Path(run_dir).resolve() / LOCK_FILE
        self.fd: int | None = None
        self.depth = 0
        self.takeover: dict[str, Any] | None = None  # the holder a stale lock named, if any

    @staticmethod
    def holder_info() -> dict[str, Any]:
        job = os.environ.get("SLURM_ARRAY_JOB_ID")
        job = f"{job}_{os.environ['SLURM_ARRAY_TASK_ID']}" if job else os.environ.get("SLURM_JOB_ID")
        return {"pid": os.getpid(), "host": socket.gethostname(), "started": now(), "slurm_job": job}

    def _read_holder(self) -> dict[str, Any]:
        return _holder_in(self.fd) if self.fd is not None else {}

    def _try_flock(self) -> bool:
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            return False
        except OSError as e:
            if e.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
                return not _alive(self._read_holder())  # no flock on this filesystem: trust the pid
            raise

    def acquire(self, wait_s: float = 2.0, requeue_wait_s: float = 180.0) -> "RunLock":
        """Lock or raise RunInUse naming the holder. A holder from the same Slurm job is this job's
        previous run (before a requeue), whose lock may outlive it briefly: wait longer for it."""
        held = RunLock._held.get(self.path)
        if held is not None:
            held.depth += 1
            return held
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        start = time.monotonic()
        while not self._try_flock():
            holder = self._read_holder()
            same_job = holder.get("slurm_job") and holder.get("slurm_job") == self.holder_info()["slurm_job"]
            if time.monotonic() - start > (requeue_wait_s if same_job else wait_s):
                os.close(self.fd)
                self.fd = None
                raise RunInUse(f"{self.path.parent}: in use by {describe_holder(holder)}; wait for it to end or "
                               f"stop it (lock file {self.path})")
            time.sleep(0.2)
        previous = self._read_holder()
        self.takeover = previous or None
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, json.dumps(self.holder_info()).encode(), 0)
        os.fsync(self.fd)
        self.depth = 1
        RunLock._held[self.path] = self
        return self

    def release(self) -> None:
        self.depth -= 1
        if self.depth > 0 or self.fd is None:
            return
        RunLock._held.pop(self.path, None)
        os.ftruncate(self.fd, 0)  # an empty file: released cleanly, nothing to take over
        fcntl.flock(self.fd, fcntl.LOCK_UN)
        os.close(self.fd)
        self.fd = None

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, *exc: Any) -> None:
        self.release()


def _holder_in(fd: int) -> dict[str, Any]:
    """The holder details written in an open lock file ({} when empty or half-written)."""
    try:
        data = json.loads(os.pread(fd, 4096, 0) or b"{}")
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def _alive(holder: dict[str, Any]) -> bool:
    """Whether a lock holder's process still runs (only knowable on its own host)."""
    pid = holder.get("pid")
    if not isinstance(pid, int) or holder.get("host") != socket.gethostname():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, someone else's
        pass
    return True


def describe_holder(holder: dict[str, Any]) -> str:
    if not holder:
        return "another process"
    job = f", Slurm job {holder['slurm_job']}" if holder.get("slurm_job") else ""
    return f"pid {holder.get('pid')} on host {holder.get('host')} (since {holder.get('started')}{job})"


def lock_holder(run_dir: Path) -> dict[str, Any] | None:
    """Who holds the run folder's lock now (None when nobody does); for status tables."""
    path = Path(run_dir).resolve() / LOCK_FILE
    if path in RunLock._held:
        return RunLock._held[path]._read_holder()
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    except BlockingIOError:
        return _holder_in(fd)
    except OSError:
        return None
    finally:
        os.close(fd)

