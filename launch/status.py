"""Print a sweep's runs: `python -m launch.status DIR [--per-game]`.

Everything comes from the run folders (run.json, launch.json, config.yaml, the lock); the manifest,
when the folder has one, adds the launcher's state and job id, and lists jobs that have not started
yet. A run whose run.json says running but whose lock nobody holds shows as ``interrupted``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from launch.job import LAUNCH_FILE
from launch.manifest import MANIFEST_FILE
from unizero_mt.run_files import RunFolderError, dotted, find_run_dirs, read_config, read_json
from unizero_mt.run_folder import RunFolder


def _target_steps(run_dir: Path) -> int | None:
    """train.env_steps from the run's resolved config.yaml, to show progress."""
    try:
        value = dotted(read_config(run_dir), "train.env_steps")
    except RunFolderError:
        return None
    return value if isinstance(value, int) else None


def _steps(env_steps: dict[str, int], target: int | None, per_game: bool) -> str:
    """'40/400' when all tasks agree, 'min 10 max 40/400' otherwise, or every game with ``per_game``."""
    if not env_steps:
        return "-"
    if per_game:
        return " ".join(f"{g}={n}" for g, n in env_steps.items()) + (f" (of {target})" if target else "")
    suffix = f"/{target}" if target else ""
    low, high = min(env_steps.values()), max(env_steps.values())
    return (f"{low}" if low == high else f"min {low} max {high}") + suffix


def _duration(seconds: Any) -> str:
    if not isinstance(seconds, (int, float)):
        return "-"
    s = int(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _launch_state(launch: dict[str, Any]) -> str:
    if not launch:
        return "-"
    requeues = launch.get("requeues") or 0
    return f"{launch.get('state', '?')} (requeued {requeues}x)" if requeues else str(launch.get("state", "?"))


def collect_rows(root: Path, per_game: bool = False) -> list[dict[str, str]]:
    """One row per run folder, plus manifest jobs without a run folder yet."""
    manifest = read_json(root / MANIFEST_FILE)
    jobs = {Path(j["run_dir"]).resolve(): j for j in manifest.get("jobs", [])}
    rows = []
    for run_dir in find_run_dirs(root):
        folder = RunFolder(run_dir)
        info = folder.info()
        job = jobs.pop(run_dir.resolve(), {})
        norm = info.get("last_normalized_mean")
        rows.append({
            "run": str(info.get("name") or run_dir.name), "nlayer": str(info.get("nlayer", "-")),
            "seed": str(info.get("seed", "-")), "state": folder.status(),
            "job_state": _launch_state(read_json(run_dir / LAUNCH_FILE)),
            "manifest": str(job.get("state", "-")), "job_id": str(job.get("job_id") or "-"),
            "env_steps": _steps(info.get("env_steps") or {}, _target_steps(run_dir), per_game),
            "norm_mean": f"{norm:.3f}" if isinstance(norm, (int, float)) else "-",
            "updates": str(info.get("updates", "-")), "wall": _duration(info.get("wall_time_s")),
            "updated": str(info.get("updated", "-")),
        })
    for job in jobs.values():
        rows.append({"run": job["name"], "nlayer": str(job["nlayer"]), "seed": str(job["seed"]),
                     "state": "not started", "job_state": "-", "manifest": str(job.get("state", "-")),
                     "job_id": str(job.get("job_id") or "-"), "env_steps": "-", "norm_mean": "-",
                     "updates": "-", "wall": "-", "updated": "-"})
    return sorted(rows, key=lambda r: (r["nlayer"].zfill(4), r["seed"].zfill(4), r["run"]))


def format_table(rows: list[dict[str, str]]) -> str:
    if not rows:
        return "(no runs)"
    columns = list(rows[0])
    widths = {c: max(len(c), *(len(r[c]) for r in rows)) for c in columns}
    lines = ["  ".join(c.ljust(widths[c]) for c in columns)]
    lines += ["  ".join(r[c].ljust(widths[c]) for c in columns) for r in rows]
    return "\n".join(line.rstrip() for line in lines)


def summary(rows: list[dict[str, str]]) -> str:
    counts: dict[str, int] = {}
    for row in rows:
        counts[row["state"]] = counts.get(row["state"], 0) + 1
    return f"{len(rows)} run(s): " + ", ".join(f"{n} {state}" for state, n in sorted(counts.items()))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m launch.status", description=__doc__.split("\n\n")[0])
    p.add_argument("sweep_dir", type=Path, help="a sweep folder (or any folder above run folders)")
    p.add_argument("--per-game", action="store_true", help="env steps of every game instead of min/max")
    args = p.parse_args(argv)
    if not args.sweep_dir.is_dir():
        p.error(f"sweep_dir: {args.sweep_dir} is not a directory")
    rows = collect_rows(args.sweep_dir, args.per_game)
    print(format_table(rows))
    print(summary(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
