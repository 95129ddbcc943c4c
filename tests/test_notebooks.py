"""Both analysis notebooks execute headless against a sweep folder and write their figures.

The real sweep is the study's smoke run (`study_smoke` in conftest.py): multitask and single-task runs.
"""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

import nbformat
import numpy as np
import pandas as pd
import pytest
from nbclient import NotebookClient
from test_analysis import GAMES8, write_sweep

from analysis import tsne

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"


@pytest.fixture(autouse=True)
def kernel_imports_this_checkout(monkeypatch: pytest.MonkeyPatch) -> None:
    """The kernel starts in notebooks/: put this checkout first, whatever the installed package is."""
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))


def settings(name: str, monkeypatch: pytest.MonkeyPatch) -> dict:
    """The names a notebook's settings cell (its first code cell) defines, run in notebooks/ as Jupyter would."""
    for key in [k for k in os.environ if k.startswith("UNIZERO_")]:
        monkeypatch.delenv(key)
    monkeypatch.chdir(NOTEBOOKS)
    cell = next(c for c in nbformat.read(NOTEBOOKS / name, as_version=4).cells if c.cell_type == "code")
    namespace: dict = {}
    exec("\n".join(line for line in cell.source.splitlines() if not line.startswith("%")), namespace)
    return namespace


@pytest.mark.parametrize("name", ["scaling.ipynb", "tsne.ipynb"])
def test_on_the_committed_study_a_notebook_writes_into_a_git_ignored_folder_not_docs(
        name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    if not (ROOT / "docs" / "study" / "runs").is_dir() or not (ROOT / "docs" / "study" / "latents.npz").is_file():
        pytest.skip("no committed study in this checkout")
    defined = settings(name, monkeypatch)
    source = Path(defined.get("SWEEP_DIR") or defined["LATENTS"]).resolve()
    out = Path(defined["OUT_DIR"]).resolve().relative_to(ROOT)
    assert source.is_relative_to(ROOT / "docs" / "study")  # the default input is the committed study
    assert not out.is_relative_to("docs"), out
    done = subprocess.run(["git", "check-ignore", "--no-index", "-q", f"{out}/figure.png"], cwd=ROOT)
    assert done.returncode == 0, f"{out} is not ignored by git"


def execute(name: str) -> nbformat.NotebookNode:
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    NotebookClient(nb, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(NOTEBOOKS)}}).execute()
    return nb


def test_scaling_notebook_on_a_real_smoke_sweep(study_smoke: Path, tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "figures"
    monkeypatch.setenv("UNIZERO_SWEEP_DIR", str(study_smoke))
    monkeypatch.setenv("UNIZERO_ANALYSIS_OUT", str(out))
    monkeypatch.delenv("UNIZERO_ENV_STEPS", raising=False)
    execute("scaling.ipynb")
    for stem in ("curves_per_game", "curves_aggregate", "scaling", "study/curves", "study/poi"):
        assert (out / f"{stem}.png").stat().st_size > 0, stem
    table = pd.read_csv(out / "scaling.csv")
    assert len(table) == 3 and set(table["nlayer"]) == {1}, table  # a row per metric, UniZero multitask runs only
    curves = pd.read_csv(out / "curves_aggregate.csv")
    assert set(curves["group"]) == {"multitask nlayer=1", "single-task nlayer=1", "muzero multitask"}
    assert "Probability of improvement" in (out / "study" / "results.md").read_text()


def test_tsne_notebook_on_a_real_run(study_smoke: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("UNIZERO_LATENTS", raising=False)
    monkeypatch.setenv("UNIZERO_RUN_DIR", str(study_smoke / "runs" / "nl1_s0"))
    monkeypatch.setenv("UNIZERO_ANALYSIS_OUT", str(tmp_path))
    execute("tsne.ipynb")
    coords = (tmp_path / "tsne.csv").read_text().splitlines()
    assert len(coords) == 1 + 2 * tsne.TRANSITIONS_PER_GAME


def test_scaling_notebook_on_a_synthetic_sweep(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    sweep = write_sweep(tmp_path / "sweep")
    out = tmp_path / "figures"
    monkeypatch.setenv("UNIZERO_SWEEP_DIR", str(sweep))
    monkeypatch.setenv("UNIZERO_ANALYSIS_OUT", str(out))
    monkeypatch.setenv("UNIZERO_ENV_STEPS", "50000")
    nb = execute("scaling.ipynb")
    for stem in ("curves_per_game", "curves_aggregate", "scaling"):
        for ext in ("png", "pdf"):
            assert (out / f"{stem}.{ext}").stat().st_size > 0
    assert (out / "scaling.csv").is_file()
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if "image/png" in o.get("data", {})]
    assert len(images) == 4  # curves per game, aggregate, scaling, and P(X > Y) of the deeper multitask groups
    assert "| multitask nlayer=" in (out / "study" / "results.md").read_text().split("Probability of improvement")[1]


def test_tsne_notebook_on_saved_latents(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(0)
    latents = {g: rng.normal(5.0 * i, 1.0, size=(tsne.TRANSITIONS_PER_GAME, 32))
               for i, g in enumerate(GAMES8)}
    path = tsne.save_latents(latents, tmp_path / "latents.npz")
    monkeypatch.delenv("UNIZERO_RUN_DIR", raising=False)
    monkeypatch.setenv("UNIZERO_LATENTS", str(path))
    execute("tsne.ipynb")
    coords = (tmp_path / "tsne.csv").read_text().splitlines()
    assert len(coords) == 1 + len(GAMES8) * tsne.TRANSITIONS_PER_GAME
    assert (tmp_path / "tsne.png").stat().st_size > 0
