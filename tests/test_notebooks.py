"""Both analysis notebooks execute headless against a sweep folder and write their figures."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import nbformat
import numpy as np
import pandas as pd
import pytest
from nbclient import NotebookClient
from test_analysis import GAMES8, write_sweep

from analysis import tsne

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
TINY = ["+experiment=smoke", "train.env_steps=40", "train.warmup_env_steps=16", "train.collect_steps_per_iter=4",
        "train.checkpoint_interval=40", "eval.interval=20", "eval.episodes=1", "eval.max_episode_steps=10",
        "train.replay_ratio=0.25", "train.task_batch_size=2"]


@pytest.fixture(scope="module")
def smoke_sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real local sweep over nlayer 1, 2 on Pong + Boxing at smoke size."""
    sweep = tmp_path_factory.mktemp("smoke") / "sweep"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    out = subprocess.run([sys.executable, "-m", "launch.sweep", "--suite", "atari2", "--nlayers", "1", "2",
                          "--seeds", "0", "--backend", "local", "--max-parallel", "1", "--sweep-dir", str(sweep),
                          "--", *TINY], capture_output=True, text=True, timeout=600, env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    return sweep


def execute(name: str) -> nbformat.NotebookNode:
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    NotebookClient(nb, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(NOTEBOOKS)}}).execute()
    return nb


def test_scaling_notebook_on_a_real_smoke_sweep(smoke_sweep: Path, tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "figures"
    monkeypatch.setenv("UNIZERO_SWEEP_DIR", str(smoke_sweep))
    monkeypatch.setenv("UNIZERO_ANALYSIS_OUT", str(out))
    monkeypatch.delenv("UNIZERO_ENV_STEPS", raising=False)
    execute("scaling.ipynb")
    for stem in ("curves_per_game", "curves_aggregate", "scaling"):
        assert (out / f"{stem}.png").stat().st_size > 0
    table = pd.read_csv(out / "scaling.csv")
    assert len(table) == 3 * 2 and set(table["nlayer"]) == {1, 2}, table  # a row per metric and model size


def test_tsne_notebook_on_a_real_run(smoke_sweep: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    run_dir = next(p.parent for p in sorted(smoke_sweep.rglob("run.json")))
    monkeypatch.delenv("UNIZERO_LATENTS", raising=False)
    monkeypatch.setenv("UNIZERO_RUN_DIR", str(run_dir))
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
    assert len(images) == 3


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
