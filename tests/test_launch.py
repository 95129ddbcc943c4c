"""Launch tooling at smoke size: a local sweep, the Slurm submission without a cluster, requeue and resume."""
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from submitit.core.utils import DelayedSubmission

from launch import status, sweep
from launch.job import TrainJob

TINY = ["+experiment=smoke", "train.env_steps=40", "train.warmup_env_steps=16", "train.collect_steps_per_iter=4",
        "train.checkpoint_interval=16", "eval.interval=40", "eval.episodes=1", "eval.max_episode_steps=10",
        "train.task_batch_size=2", "logging.progress_interval_s=0"]
# long enough to be interrupted; no periodic checkpoint, so a resume point can only come from the signal
LONG = [*TINY, "train.env_steps=300", "train.checkpoint_interval=1000", "eval.interval=1000"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}


def run_module(module: str, *args: str, env: dict | None = None, timeout: int = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True,
                          timeout=timeout, env=env or ENV)


def read(path: Path) -> dict:
    return json.loads(path.read_text())


def wait_for_steps(run_dir: Path, steps: int, proc: subprocess.Popen, timeout: float = 120) -> int:
    """Block until the run has collected ``steps`` env steps per task; returns the training process's pid."""
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        try:
            reached = min(read(run_dir / "run.json")["env_steps"].values())
            launch = read(run_dir / "launch.json")
        except (FileNotFoundError, json.JSONDecodeError, KeyError, ValueError):
            reached, launch = 0, {}
        if reached >= steps and launch.get("state") == "running":
            return int(launch["pid"])
        time.sleep(0.1)
    raise AssertionError(f"{run_dir} did not reach {steps} env steps (process exit code {proc.poll()})")


@pytest.fixture
def fake_slurm(tmp_path) -> dict:
    """sbatch/srun/scontrol/sinfo/squeue stand-ins on PATH: sbatch keeps the script it gets, scontrol logs its
    calls, sinfo shows one partition of 8-CPU, 64 GB, 4-GPU nodes and squeue says every job is pending."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    scripts = {"sbatch": f'cp "$1" {tmp_path}/submitted.sbatch\necho "Submitted batch job 4242"',
               "srun": "exit 0", "scontrol": f'echo "$@" >> {tmp_path}/scontrol.log',
               "sinfo": 'echo "gpu*|8|65536|gpu:a100:4(S:0-1)"', "squeue": "echo PENDING"}
    for name, body in scripts.items():
        (bin_dir / name).write_text(f"#!/bin/bash\n{body}\n")
        (bin_dir / name).chmod(0o755)
    return {**ENV, "PATH": f"{bin_dir}{os.pathsep}{ENV['PATH']}"}


def slurm_task_env(env: dict, array_job: str, index: int) -> dict:
    """The environment Slurm gives task 0 of array element ``index``."""
    return {**env, "SUBMITIT_EXECUTOR": "slurm", "SLURM_JOB_ID": str(9000 + index), "SLURM_ARRAY_JOB_ID": array_job,
            "SLURM_ARRAY_TASK_ID": str(index), "SLURM_NTASKS": "1", "SLURM_JOB_NUM_NODES": "1",
            "SLURM_NODEID": "0", "SLURM_PROCID": "0", "SLURM_LOCALID": "0"}


def test_local_grid_sweep_runs_every_job_and_status_and_analysis_see_them(tmp_path):
    sweep_dir = tmp_path / "sweep"
    args = ["--suite", "atari2", "--nlayers", "1", "--grid", "model.nhead=1,2", "--backend", "local",
            "--sweep-dir", str(sweep_dir), "--", *TINY]
    done = run_module("launch.sweep", *args)
    assert done.returncode == 0, done.stderr[-3000:]
    assert f"at most {max(1, len(os.sched_getaffinity(0)) // 2)} at once" in done.stdout  # 1 on 2 cores
    runs = sorted(p.name for p in (sweep_dir / "runs").iterdir())
    assert runs == ["nl1_nhead-1_s0", "nl1_nhead-2_s0"]
    for name in runs:
        info = read(sweep_dir / "runs" / name / "run.json")
        assert info["status"] == "done" and info["env_steps"] == {"Pong": 40, "Boxing": 40}
    assert "nhead: 2\n" in (sweep_dir / "runs" / "nl1_nhead-2_s0" / "config.yaml").read_text()
    manifest = read(sweep_dir / "manifest.json")
    assert [j["state"] for j in manifest["jobs"]] == ["done", "done"]
    assert all(j["backend"] == "local" and j["job_id"] and j["submitted"] for j in manifest["jobs"])
    assert manifest["jobs"][0]["overrides"] == ["tasks=atari2", *TINY, "model.nhead=1", "model.nlayer=1",
                                                "train.seed=0"]

    table = run_module("launch.status", str(sweep_dir))
    assert table.returncode == 0, table.stderr
    rows = {line.split()[0]: line.split() for line in table.stdout.splitlines()[1:3]}
    assert set(rows) == set(runs)
    assert all(row[3] == "done" and row[4] == "done" and "40/40" in row for row in rows.values())
    assert "2 run(s): 2 done" in table.stdout

    again = run_module("launch.sweep", *args)
    assert again.returncode == 0 and again.stdout.count("already done, skipped") == 2

    from analysis.study import load_study

    loaded = load_study(sweep_dir)
    assert sorted(loaded.runs.group) == ["multitask nlayer=1 nhead=1", "multitask nlayer=1 nhead=2"]
    assert set(loaded.eval.task) == {"Pong", "Boxing"}


def test_slurm_submission_is_a_job_array_with_the_requested_resources(tmp_path, fake_slurm, capsys):
    sweep_dir = tmp_path / "sweep"
    args = ["--suite", "atari8", "--nlayers", "4", "8", "12", "--seeds", "0", "1", "--backend", "slurm",
            "--sweep-dir", str(sweep_dir), "--partition", "gpu", "--account", "proj", "--qos", "high",
            "--constraint", "a100", "--gpus-per-job", "1", "--cpus-per-job", "6", "--mem-gb", "48",
            "--time-min", "90", "--signal-delay-s", "120", "--max-parallel", "3", "--max-requeues", "5",
            "--setup", "module load cuda", "--sbatch", "exclude=node7", "--", "train.env_steps=1000"]
    assert sweep.main(["--dry-run", *args]) == 0
    script = (sweep_dir / "sweep.sbatch").read_text()
    for line in ["#SBATCH --partition=gpu", "#SBATCH --account=proj", "#SBATCH --qos=high",
                 "#SBATCH --constraint=a100", "#SBATCH --array=0-5%3", "#SBATCH --time=90",
                 "#SBATCH --gpus-per-node=1", "#SBATCH --cpus-per-task=6", "#SBATCH --mem=48GB",
                 "#SBATCH --ntasks-per-node=1", "#SBATCH --signal=USR2@120", "#SBATCH --requeue",
                 "#SBATCH --exclude=node7", "module load cuda"]:
        assert line in script.splitlines(), line
    assert "-m submitit.core._submit" in script and script.splitlines()[-1].startswith("srun ")
    manifest = read(sweep_dir / "manifest.json")
    assert [j["state"] for j in manifest["jobs"]] == ["dry-run"] * 6 and manifest["args"]["partition"] == "gpu"
    capsys.readouterr()
    status.main([str(sweep_dir)])
    assert "6 run(s): 6 not started" in capsys.readouterr().out

    submitted = run_module("launch.sweep", *args, env=fake_slurm)
    assert submitted.returncode == 0, submitted.stderr[-3000:]
    assert (tmp_path / "submitted.sbatch").read_text() == script  # the dry run shows exactly what is sent
    jobs = read(sweep_dir / "manifest.json")["jobs"]
    assert [j["job_id"] for j in jobs] == [f"4242_{k}" for k in range(6)]
    assert {j["state"] for j in jobs} == {"submitted"} and {j["backend"] for j in jobs} == {"slurm"}
    pickled = DelayedSubmission.load(sweep_dir / "submitit" / "4242_5" / "4242_5_submitted.pkl").function
    assert isinstance(pickled, TrainJob) and pickled.max_requeues == 5 and pickled.torch_threads == 6
    assert pickled.overrides == ["tasks=atari8", "train.env_steps=1000", "model.nlayer=12", "train.seed=1"]
    assert pickled.run_dir == str((sweep_dir / "runs" / "nl12_s1").absolute())

    again = run_module("launch.sweep", *args, env=fake_slurm)
    assert again.returncode == 0 and again.stdout.count("not started yet, skipped") == 6  # no duplicates queued
    no_slurm = run_module("launch.sweep", *args, env={**ENV, "PATH": str(Path(sys.executable).parent)})
    assert no_slurm.returncode == 2 and "sbatch/srun not found" in no_slurm.stderr


def test_preempted_slurm_job_checkpoints_requeues_and_resumes(tmp_path, fake_slurm):
    sweep_dir = tmp_path / "sweep"
    submitted = run_module("launch.sweep", "--suite", "atari2", "--nlayers", "1", "--seeds", "0", "1",
                           "--backend", "slurm", "--sweep-dir", str(sweep_dir), "--cpus-per-job", "1",
                           "--max-requeues", "1", "--", *LONG, env=fake_slurm)
    assert submitted.returncode == 0, submitted.stderr[-3000:]
    run_dir = sweep_dir / "runs" / "nl1_s0"
    task = [sys.executable, "-u", "-m", "submitit.core._submit", str(sweep_dir / "submitit" / "%j")]
    env = slurm_task_env(fake_slurm, "4242", 0)

    first = subprocess.Popen(task, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    pid = wait_for_steps(run_dir, 16, first)
    os.kill(pid, signal.SIGUSR2)  # what Slurm sends signal_delay_s before preempting or timing out
    first.wait(timeout=60)
    assert (tmp_path / "scontrol.log").read_text().split() == ["requeue", "4242_0"]
    launch = read(run_dir / "launch.json")
    assert launch["state"] == "requeued" and launch["requeues"] == 1 and launch["saved"] is True
    saved = int((run_dir / "checkpoints" / "latest").read_text().split("_")[1])
    assert 16 <= saved < 300 and saved >= launch["env_steps"]  # run.json may lag the step being collected

    second = subprocess.run(task, env=env, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stderr[-3000:]
    assert f"[resume] step_{saved:09d}" in second.stdout
    info = read(run_dir / "run.json")
    assert info["status"] == "done" and info["env_steps"] == {"Pong": 300, "Boxing": 300}
    assert "cpu_threads: 1\n" in (run_dir / "config.yaml").read_text()  # --cpus-per-job reached train()
    launch = read(run_dir / "launch.json")
    assert launch["state"] == "done" and launch["requeues"] == 1
    assert [e["state"] for e in launch["events"]] == ["running", "requeued", "running", "done"]


def test_local_job_signalled_mid_run_restarts_from_its_checkpoint(tmp_path):
    sweep_dir = tmp_path / "sweep"
    proc = subprocess.Popen([sys.executable, "-m", "launch.sweep", "--suite", "atari2", "--nlayers", "1",
                             "--backend", "local", "--sweep-dir", str(sweep_dir), "--", *LONG],
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    run_dir = sweep_dir / "runs" / "nl1_s0"
    pid = wait_for_steps(run_dir, 16, proc)
    os.kill(pid, signal.SIGUSR2)  # what submitit's local controller sends before the time limit
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-3000:]
    launch = read(run_dir / "launch.json")
    assert [e["state"] for e in launch["events"]] == ["running", "requeued", "running", "done"]
    log = Path(read(sweep_dir / "manifest.json")["jobs"][0]["log"]).read_text()
    resumed = [int(m) for m in re.findall(r"\[resume\] step_(\d+)", log)]
    assert len(resumed) == 1 and 16 <= resumed[0] < 300 and resumed[0] >= launch["events"][1]["env_steps"]
    assert read(run_dir / "run.json")["env_steps"] == {"Pong": 300, "Boxing": 300}


def test_requeue_budget_is_enforced(tmp_path):
    run_dir = tmp_path / "run"
    job = TrainJob(overrides=[], run_dir=str(run_dir), max_requeues=2, requeues=1)
    again = job.checkpoint()
    assert isinstance(again, DelayedSubmission) and again.function.requeues == 2
    assert read(run_dir / "launch.json")["state"] == "requeued"
    assert again.function.checkpoint() is None  # budget spent: submitit then ends the job
    launch = read(run_dir / "launch.json")
    assert launch["state"] == "stopped" and "--max-requeues" in launch["reason"]


def test_job_stopped_past_its_budget_is_not_recorded_as_failed(tmp_path, monkeypatch):
    """submitit ends a signalled job past its requeue budget by raising inside train()."""
    import unizero_mt.train
    from submitit.core.utils import UncompletedJobError

    run_dir = tmp_path / "run"
    job = TrainJob(overrides=["+experiment=smoke"], run_dir=str(run_dir), max_requeues=0)

    saves = []

    class Trainer:
        def save_checkpoint(self):
            saves.append(run_dir)

    def train_until_signalled(cfg, run_dir, attach):
        attach(Trainer())
        (run_dir / "run.json").write_text(json.dumps({"status": "failed"}))  # what train() writes on any error
        assert job.checkpoint() is None  # the preemption handler saves through the attached trainer
        raise UncompletedJobError("Job not requeued because: timed-out too many times.")

    monkeypatch.setattr(unizero_mt.train, "train", train_until_signalled)
    run_dir.mkdir()
    with pytest.raises(UncompletedJobError):
        job()
    assert saves == [run_dir] and job.trainer is None
    launch = read(run_dir / "launch.json")
    assert launch["state"] == "stopped" and launch["saved"] is True
    assert read(run_dir / "run.json")["status"] == "stopped"


def test_more_than_one_gpu_per_job_is_refused_naming_the_option(tmp_path, capsys):
    """A sweep job's one training process uses one GPU; a second would be allocated and idle."""
    with pytest.raises(SystemExit) as exit_:
        sweep.main(["--backend", "slurm", "--sweep-dir", str(tmp_path / "s"), "--dry-run", "--gpus-per-job", "2"])
    assert exit_.value.code == 2 and "--gpus-per-job: 2 GPUs" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize("extra, message", [
    (["--", "model.nlayer=3"], "use --nlayers"),
    (["--", "tasks=atari2"], "use --suite"),
    (["--", "train.resume=false"], "must resume"),
    (["--", "hydra.run.dir=/x"], "hydra.* is not used"),
    (["--", "model.nlayr=3"], "config error"),
    (["--suite", "atari99"], "Could not find 'tasks/atari99'"),
])
def test_bad_sweeps_fail_before_submitting_and_name_the_option(tmp_path, capsys, extra, message):
    argv = ["--backend", "local", "--sweep-dir", str(tmp_path / "s"), "--dry-run"]
    assert sweep.main([*argv, *extra]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "s" / "manifest.json").exists()


def test_changed_overrides_on_an_existing_sweep_are_refused(tmp_path, capsys):
    argv = ["--backend", "local", "--nlayers", "1", "--sweep-dir", str(tmp_path / "s"), "--dry-run"]
    assert sweep.main([*argv, "--", "train.env_steps=100"]) == 0
    assert sweep.main([*argv, "--", "train.env_steps=200"]) == 2
    assert "already holds job nl1_s0" in capsys.readouterr().err


def test_hydra_multirun_with_the_submitit_local_launcher(tmp_path):
    from hydra import compose, initialize_config_dir

    from unizero_mt.hydra_app import CONFIG_DIR

    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        slurm = compose("config", overrides=["hydra/launcher=slurm"], return_hydra_config=True).hydra.launcher
        local = compose("config", overrides=["hydra/launcher=local"], return_hydra_config=True).hydra.launcher
    assert slurm._target_.endswith("SlurmLauncher") and slurm.timeout_min == 1440 and slurm.max_num_timeout == 3
    assert local._target_.endswith("LocalLauncher") and local.timeout_min == 10080

    out = tmp_path / "multirun"
    ran = run_module("unizero_mt.train", "-m", "hydra/launcher=local", "hydra.sweeper.max_batch_size=1",
                     "tasks=atari2", *TINY, "model.nlayer=1,2", f"hydra.sweep.dir={out}")
    assert ran.returncode == 0, ran.stderr[-3000:]
    rows = status.collect_rows(out)
    assert [(r["run"], r["state"]) for r in rows] == [("0_nl1_s0", "done"), ("1_nl2_s0", "done")]


def test_partition_nodes_and_the_defaults_they_give(tmp_path, monkeypatch, capsys):
    from launch.backends import NodeSize, partition_nodes
    from launch.manifest import LaunchError

    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    lines = ["gpu*|16|128000|gpu:a100:4(S:0-1)", "gpu*|16|128000|gpu:2,shard:8", "cpu|2|4096|(null)"]
    (bin_dir / "sinfo").write_text("#!/bin/bash\nprintf '%s\\n' " + " ".join(f"'{x}'" for x in lines) + "\n")
    (bin_dir / "sinfo").chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    assert partition_nodes(None) == [NodeSize(16, 125.0, 4), NodeSize(16, 125.0, 2)]
    assert partition_nodes("cpu") == [NodeSize(2, 4.0, 0)] and partition_nodes("nope") == []

    def fit(*argv):
        args, _ = sweep.parse_args(["--backend", "slurm", "--sweep-dir", str(tmp_path), *argv])
        return sweep.fit_partition(args, args.cpus_per_job)

    assert fit() == (1, 8) and fit("--partition", "cpu", "--mem-gb", "4") == (0, 2)
    assert "partition cpu has no GPUs" in capsys.readouterr().out
    for argv, message in [(["--partition", "cpu", "--mem-gb", "8"], "--mem-gb 8: the largest node of partition cpu"),
                          (["--cpus-per-job", "32"], "--cpus-per-job 32: the largest node of the default partition"),
                          (["--partition", "nope"], "--partition nope: sinfo lists no such partition")]:
        with pytest.raises(LaunchError, match=re.escape(message)):
            fit(*argv)


def test_sbatch_refusals_become_one_line_naming_the_option():
    from launch.backends import SlurmOptions, submission_error

    options = SlurmOptions(partition="gpu", gpus_per_job=2)
    err = submission_error("sbatch: error: Invalid generic resource (gres) specification\n", options)
    assert str(err) == "sbatch refused the job array: Invalid generic resource (gres) specification " \
                       "(check --gpus-per-job 2)"
    err = submission_error("sbatch: error: invalid partition specified: gpu\nsbatch: error: Batch job submission "
                           "failed: Invalid partition name specified", options)
    assert "\n" not in str(err) and str(err).endswith("(check --partition gpu)")
