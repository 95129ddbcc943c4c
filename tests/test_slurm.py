"""The Slurm path against a real one-node cluster (launch/slurm_local.sh): a job array, preemption, the
time-limit signal, a job killed outright, an external requeue, and what launch.status says at each step.

Run with ``pytest -m slurm`` as root; skipped where the cluster cannot be started. Jobs are tiny (one CPU).
"""
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from launch import status

pytestmark = pytest.mark.slurm

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "launch" / "slurm_local.sh"
BASE = ["+experiment=smoke", "train.warmup_env_steps=16", "train.collect_steps_per_iter=4", "train.task_batch_size=2",
        "eval.episodes=1", "logging.progress_interval_s=0"]
QUICK = [*BASE, "train.env_steps=24", "eval.interval=24", "eval.max_episode_steps=10"]
RESOURCES = ["--partition", "debug", "--cpus-per-job", "1", "--mem-gb", "2"]


def sh(*cmd: str, env: dict, check: bool = True, timeout: int = 60) -> subprocess.CompletedProcess:
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    if check and done.returncode:
        raise AssertionError(f"{' '.join(cmd)}: exit {done.returncode}\n{done.stdout}\n{done.stderr}")
    return done


@pytest.fixture(scope="module")
def cluster(tmp_path_factory) -> dict:
    """Start the cluster once for this module; the environment every command here runs in."""
    if os.geteuid() != 0:
        pytest.skip("the local Slurm cluster needs root (SlurmUser=root; munged runs as the munge user)")
    tools = ("slurmctld", "slurmd", "sbatch", "munged")
    if not all(os.access(f"/usr/sbin/{t}", os.X_OK) or os.access(f"/usr/bin/{t}", os.X_OK) for t in tools) \
            and not os.access("/usr/bin/apt-get", os.X_OK):
        pytest.skip("Slurm is not installed and there is no apt-get to install it")
    folder = tmp_path_factory.mktemp("slurm")
    started = time.time()
    up = subprocess.run(["bash", str(SCRIPT), "start", str(folder)], capture_output=True, text=True, timeout=600)
    if up.returncode:
        pytest.skip(f"the local Slurm cluster did not start: {up.stderr.strip()[-500:]}")
    print(f"\n[slurm] cluster up in {time.time() - started:.1f} s")
    env = {**os.environ, "SLURM_CONF": str(folder / "slurm.conf"), "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled",
           "PYTHONPATH": str(ROOT)}
    yield env
    subprocess.run(["scancel", "--user=root"], env=env, capture_output=True)
    subprocess.run(["bash", str(SCRIPT), "stop", str(folder)], capture_output=True, timeout=60)


def sweep(env: dict, sweep_dir: Path, *options: str, overrides: list[str]) -> subprocess.CompletedProcess:
    return sh(sys.executable, "-m", "launch.sweep", "--suite", "atari2", "--nlayers", "1", "--backend", "slurm",
              "--sweep-dir", str(sweep_dir), *options, "--", *overrides, env=env, check=False)


def queue(env: dict, job_id: str) -> tuple[str, str]:
    """(state, reason) of a job as squeue shows it; ("", "") once Slurm no longer lists it."""
    out = sh("squeue", "-h", "-j", job_id, "-o", "%T|%r", env=env, check=False).stdout.split()
    return tuple(out[0].split("|")) if out else ("", "")


def wait_for(what: str, check, timeout: float = 180, poll: float = 0.5):
    deadline = time.time() + timeout
    while time.time() < deadline:
        value = check()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def read(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return {}


def row(sweep_dir: Path, name: str) -> dict:
    return next(r for r in status.collect_rows(sweep_dir) if r["run"] == name)


def release_requeued(env: dict, job_id: str) -> None:
    """A requeued job waits cred_expire (Reason=BeginTime) before it may start; start it now instead."""
    wait_for(f"job {job_id} pending again", lambda: queue(env, job_id) == ("PENDING", "BeginTime"), timeout=90)
    sh("scontrol", "update", f"JobId={job_id}", "StartTime=now", env=env)


def eval_points(run_dir: Path) -> list[int]:
    lines = (run_dir / "metrics" / "eval.csv").read_text().splitlines()
    column = lines[0].split(",").index("env_steps")
    return sorted({int(float(line.split(",")[column])) for line in lines[1:]})


def test_array_sweep_of_two_runs_one_at_a_time(cluster, tmp_path):
    sweep_dir = tmp_path / "sweep"
    refused = sweep(cluster, sweep_dir, *RESOURCES, "--gpus-per-job", "1", overrides=QUICK)
    assert refused.returncode == 2 and refused.stderr.strip().splitlines() == [
        "launch.sweep: error: --gpus-per-job 1: the largest node of partition debug has 0 GPUs"]
    refused = sweep(cluster, sweep_dir, "--partition", "nope", "--cpus-per-job", "1", overrides=QUICK)
    assert refused.returncode == 2 and len(refused.stderr.strip().splitlines()) == 1
    assert "--partition nope" in refused.stderr
    refused = sweep(cluster, sweep_dir, *RESOURCES, "--sbatch", "nice=-5000000000", overrides=QUICK)
    assert refused.returncode == 2 and refused.stderr.startswith("launch.sweep: error: sbatch refused the job array")
    assert len(refused.stderr.strip().splitlines()) == 1 and "Traceback" not in refused.stderr

    submitted = sweep(cluster, sweep_dir, *RESOURCES, "--seeds", "0", "1", "--max-parallel", "1", overrides=QUICK)
    assert submitted.returncode == 0, submitted.stderr[-3000:]
    assert "partition debug has no GPUs (sinfo Gres); --gpus-per-job 0" in submitted.stdout
    jobs = {j["name"]: j["job_id"] for j in read(sweep_dir / "manifest.json")["jobs"]}
    array = jobs["nl1_s0"].split("_")[0]
    assert jobs == {"nl1_s0": f"{array}_0", "nl1_s1": f"{array}_1"}
    assert {r["state"] for r in status.collect_rows(sweep_dir)} <= {"not started", "running"}

    seen = set()

    def finished() -> bool:
        tasks = sh("squeue", "-h", "-r", "-j", array, "-o", "%T", env=cluster, check=False).stdout.split()
        assert tasks.count("RUNNING") <= 1, tasks  # --max-parallel 1: the array's %1
        seen.update(tasks)
        return not tasks

    wait_for("the array to finish", finished, poll=0.2)
    assert "RUNNING" in seen
    for name in jobs:
        r = row(sweep_dir, name)
        assert (r["state"], r["job_state"], r["env_steps"]) == ("done", "done", "24/24"), r
        assert r["norm_mean"] != "-" and eval_points(sweep_dir / "runs" / name) == [24]
    again = sweep(cluster, sweep_dir, *RESOURCES, "--seeds", "0", "1", "--max-parallel", "1", overrides=QUICK)
    assert again.returncode == 0 and again.stdout.count("already done, skipped") == 2


def test_preemption_during_an_evaluation_resumes_and_redoes_it(cluster, tmp_path):
    """USR2 to the job's steps (what preemption sends) while the first evaluation runs."""
    sweep_dir = tmp_path / "sweep"
    overrides = [*BASE, "train.env_steps=80", "eval.interval=40", "eval.max_episode_steps=100",
                 "train.checkpoint_interval=1000"]
    submitted = sweep(cluster, sweep_dir, *RESOURCES, "--seeds", "0", overrides=overrides)
    assert submitted.returncode == 0, submitted.stderr[-3000:]
    job = read(sweep_dir / "manifest.json")["jobs"][0]
    run_dir, log = sweep_dir / "runs" / "nl1_s0", Path(job["log"])

    def evaluating() -> bool:
        lines = log.read_text().splitlines() if log.exists() else []
        return any(line.startswith("[eval] ") and " steps, " in line for line in lines[-3:])

    wait_for("the first evaluation to start", evaluating, poll=0.2)
    assert row(sweep_dir, "nl1_s0")["job_state"] == "running"
    sh("scancel", "--signal=USR2", job["job_id"], env=cluster)
    wait_for("the job to requeue", lambda: read(run_dir / "launch.json").get("state") == "requeued")
    saved = read(run_dir / "launch.json")
    assert saved["saved"] is True and 40 <= saved["env_steps"] < 80
    assert eval_points(run_dir) == []  # the signal cut the first evaluation short
    r = row(sweep_dir, "nl1_s0")
    assert (r["state"], r["job_state"]) == ("requeued", "requeued (requeued 1x)"), r
    release_requeued(cluster, job["job_id"])
    wait_for("the job to end", lambda: queue(cluster, job["job_id"]) == ("", ""), poll=1)
    r = row(sweep_dir, "nl1_s0")
    assert (r["state"], r["job_state"], r["env_steps"]) == ("done", "done (requeued 1x)", "80/80"), r
    assert "[resume] step_" in log.read_text()
    points = eval_points(run_dir)
    assert len(points) == 2 and 40 <= points[0] < 80 and points[1] == 80, points  # the cut-off one redone


def test_time_limit_signal_checkpoints_requeues_and_resumes(cluster, tmp_path):
    """A 2-minute job asking for USR2 60 s before its end. Slurm checks time limits every 30 s, so the signal
    comes 30-60 s in; the training process is stopped meanwhile (no CPU spent): Slurm sends SIGCONT with it."""
    sweep_dir = tmp_path / "sweep"
    overrides = [*BASE, "train.env_steps=48", "eval.interval=1000", "eval.max_episode_steps=10",
                 "train.checkpoint_interval=1000"]
    submitted = sweep(cluster, sweep_dir, *RESOURCES, "--seeds", "0", "--time-min", "2", "--signal-delay-s", "60",
                      overrides=overrides)
    assert submitted.returncode == 0, submitted.stderr[-3000:]
    job = read(sweep_dir / "manifest.json")["jobs"][0]
    run_dir = sweep_dir / "runs" / "nl1_s0"
    wait_for("training", lambda: min((read(run_dir / "run.json").get("env_steps") or {"": 0}).values()) >= 8)
    pid = read(run_dir / "launch.json")["pid"]
    os.kill(pid, signal.SIGSTOP)
    assert row(sweep_dir, "nl1_s0")["job_state"] == "running"
    wait_for("the time-limit signal", lambda: read(run_dir / "launch.json").get("state") == "requeued", timeout=90)
    saved = read(run_dir / "launch.json")
    assert saved["requeues"] == 1 and saved["saved"] is True and saved["env_steps"] >= 8
    assert row(sweep_dir, "nl1_s0")["job_state"] == "requeued (requeued 1x)"
    release_requeued(cluster, job["job_id"])
    sh("scontrol", "update", f"JobId={job['job_id']}", "TimeLimit=20", env=cluster)  # no second signal
    wait_for("the job to end", lambda: queue(cluster, job["job_id"]) == ("", ""), poll=1, timeout=240)
    r = row(sweep_dir, "nl1_s0")
    assert (r["state"], r["job_state"], r["env_steps"]) == ("done", "done (requeued 1x)", "48/48"), r
    resumed = [int(m) for m in re.findall(r"\[resume\] step_(\d+)", Path(job["log"]).read_text())]
    assert len(resumed) == 1 and saved["env_steps"] <= resumed[0] < 48, resumed


def test_killed_job_resumes_on_a_plain_rerun_and_an_external_requeue_is_counted(cluster, tmp_path):
    """USR2 to the batch shell kills it and the training process dies with it (the job FAILS, nothing saved);
    rerunning the sweep command resumes from the periodic checkpoint. Then ``scontrol requeue`` restarts the new
    job behind submitit's back."""
    sweep_dir = tmp_path / "sweep"
    overrides = [*BASE, "train.env_steps=240", "eval.interval=1000", "eval.max_episode_steps=10",
                 "train.checkpoint_interval=16"]
    args = [*RESOURCES, "--seeds", "0"]
    submitted = sweep(cluster, sweep_dir, *args, overrides=overrides)
    assert submitted.returncode == 0, submitted.stderr[-3000:]
    first = read(sweep_dir / "manifest.json")["jobs"][0]["job_id"]
    run_dir = sweep_dir / "runs" / "nl1_s0"
    latest = run_dir / "checkpoints" / "latest"
    wait_for("a periodic checkpoint", latest.exists, poll=0.05)
    # An idle machine trains this run in ~5 s: freeze it so it cannot finish before the kill, and kill it
    # outright, as Slurm's SIGKILL would after KillWait (SIGTERM alone lets the run go on for KillWait).
    pid = read(run_dir / "launch.json")["pid"]
    os.kill(pid, signal.SIGSTOP)
    assert read(run_dir / "run.json")["status"] == "running", "the run finished before it could be stopped"
    sh("scancel", "--signal=USR2", "--batch", first, env=cluster)
    os.kill(pid, signal.SIGKILL)
    wait_for("the job to end", lambda: queue(cluster, first) == ("", ""))
    assert "JobState=FAILED" in sh("scontrol", "show", "job", first, env=cluster).stdout
    wait_for("the run's lock to be released", lambda: row(sweep_dir, "nl1_s0")["state"] == "interrupted", timeout=60)
    assert row(sweep_dir, "nl1_s0")["job_state"] == "running"  # launch.json never heard of the end
    checkpoint = int(latest.read_text().split("_")[1])

    rerun = sweep(cluster, sweep_dir, *args, overrides=overrides)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    assert f"slurm job {first} is gone; resubmitting" in rerun.stdout
    second = read(sweep_dir / "manifest.json")["jobs"][0]["job_id"]
    assert second != first
    wait_for("the resubmitted job to train",
             lambda: read(run_dir / "launch.json").get("job_id") == second and latest.exists()
             and int(latest.read_text().split("_")[1]) > checkpoint, timeout=180)
    sh("scontrol", "requeue", second, env=cluster)
    release_requeued(cluster, second)
    wait_for("the requeued job to run", lambda: row(sweep_dir, "nl1_s0")["job_state"] == "running (requeued 1x)")
    wait_for("the job to end", lambda: queue(cluster, second) == ("", ""), poll=1, timeout=240)
    r = row(sweep_dir, "nl1_s0")
    assert (r["state"], r["job_state"], r["env_steps"]) == ("done", "done (requeued 1x)", "240/240"), r
    events = read(run_dir / "launch.json")["events"]
    assert [(e["state"], e.get("job_id"), e.get("requeues")) for e in events if e["state"] == "running"] == [
        ("running", first, 0), ("running", second, 0), ("running", second, 1)]
