"""Every file or folder that the docs name under docs/ is in git, and no ignore rule can keep it out.

A `.gitignore` rule such as `runs/` matches at any depth: it once kept the study's and the learning
checks' run folders (docs/study/runs, docs/learning/runs) out of git without a sign, and a fresh
clone could not rebuild their figures.
"""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC_PATH = re.compile(r"docs/[A-Za-z0-9_.{},/-]*[A-Za-z0-9_}/]")
pytestmark = pytest.mark.skipif(shutil.which("git") is None or not (ROOT / ".git").exists(),
                                reason="needs a git checkout")


def _expand(path: str) -> list[str]:
    """Brace alternatives as the shell expands them: a/{x,y}/b -> a/x/b, a/y/b."""
    match = re.search(r"\{([^{}]*)\}", path)
    if match is None:
        return [path.rstrip("/")]
    return [q for alt in match.group(1).split(",") for q in _expand(path[:match.start()] + alt + path[match.end():])]


def named_paths() -> list[str]:
    """Paths under docs/ named in README.md and docs/**/*.md, each with its brace alternatives."""
    texts = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    found = {q for doc in texts for m in DOC_PATH.findall(doc.read_text()) for p in m.split(",") for q in _expand(p)}
    return sorted(p for p in found if p.startswith("docs/"))


def ignored(paths: list[str]) -> set[str]:
    """The paths an ignore rule matches, tracked or not (``--no-index``), as a file or inside a folder."""
    probes = {probe: path for path in paths for probe in (path, f"{path}/run.json")}
    done = subprocess.run(["git", "check-ignore", "--no-index", "--stdin"], input="\n".join(probes), cwd=ROOT,
                          capture_output=True, text=True)
    assert done.returncode in (0, 1), done.stderr
    return {probes[line] for line in done.stdout.splitlines() if line}


def test_the_docs_name_paths_under_docs():
    assert "docs/learning.md" in named_paths() and "docs/learning/dmc3_s1/metrics/eval.csv" in named_paths()


def test_no_path_the_docs_name_is_ignored_by_git():
    assert ignored(named_paths()) == set()


def test_the_guard_sees_an_ignore_rule_that_matches_at_any_depth(tmp_path):
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / ".gitignore").write_text("runs/\n/sweeps/\n")
    done = subprocess.run(["git", "check-ignore", "--no-index", "docs/study/runs/run.json", "docs/sweeps/run.json"],
                          cwd=tmp_path, capture_output=True, text=True)
    assert done.stdout.split() == ["docs/study/runs/run.json"]  # the unanchored rule, not the anchored one


def test_every_run_folder_the_docs_name_is_committed():
    tracked = set(subprocess.run(["git", "ls-files", "docs"], cwd=ROOT, capture_output=True, text=True,
                                 check=True).stdout.split())
    run_folders = [p for p in named_paths() if re.search(r"(^|/)runs$|_s\d+$", p)]
    missing = [p for p in run_folders if f"{p}/run.json" not in tracked
               and not any(t.startswith(f"{p}/") and t.endswith("/run.json") for t in tracked)]
    assert missing == [], f"run folders named in the docs but not committed: {missing}"
