"""A typo'd key and a missing extra each end in one line that says what to do, and exit 2."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from launch import sweep
from unizero_mt.config import ConfigError
from unizero_mt.extras import MissingExtra, require
from unizero_mt.hydra_app import compose

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}


def run_module(module: str, *args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, timeout=600,
                          env=env or ENV)


@pytest.mark.parametrize("typo", ["+train.lrr=1e-3", "train.lrr=1e-3"])
def test_an_unknown_key_is_refused_with_or_without_plus_naming_the_nearest_key(tmp_path, typo):
    run = tmp_path / "run"
    out = run_module("unizero_mt.train", "+experiment=smoke", "tasks=atari2", typo, f"hydra.run.dir={run}")
    assert out.returncode == 2
    assert out.stderr == "config error: train.lrr: not a config key; did you mean train.lr?\n"
    assert not run.exists()
    with pytest.raises(ConfigError, match=r"^modle\.nlayer: not a config key; did you mean model\.nlayer\?$"):
        compose(["tasks=atari2", "+modle.nlayer=2"])
    compose(["tasks=atari2", "+experiment=smoke", "model=single", "train.lr=1e-3"])  # groups and keys pass


@pytest.mark.parametrize(("grid", "message"), [
    ("train.lr", "--grid 'train.lr': no values; expected KEY=V1,V2,... (e.g. train.lr=1e-4,3e-4)"),
    ("train.lr=abc,1e-4", "train.lr: Value 'abc' of type 'str' could not be converted to Float"),
    ("train.lrr=1e-3,2e-3", "--grid 'train.lrr=1e-3,2e-3': train.lrr: not a config key; did you mean train.lr?"),
    ("+train.lrr=1e-3,2e-3", "--grid '+train.lrr=1e-3,2e-3': train.lrr: not a config key; did you mean train.lr?"),
])
def test_sweep_grid_errors_name_the_key_and_the_reason(tmp_path, capsys, grid, message):
    code = sweep.main(["--backend", "local", "--dry-run", "--sweep-dir", str(tmp_path / "s"), "--suite", "atari2",
                       "--nlayers", "1", "--grid", grid])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and err.startswith("launch.sweep: error: ") and message in err, err


@pytest.fixture
def without(tmp_path):
    """An environment where importing the given modules fails as if they were not installed."""

    def env(*modules: str) -> dict:
        for module in modules:
            (tmp_path / f"{module}.py").write_text(
                f"raise ModuleNotFoundError(\"No module named '{module}'\", name={module!r})\n")
        return {**ENV, "PYTHONPATH": f"{tmp_path}{os.pathsep}{ENV.get('PYTHONPATH', '')}"}

    return env


def test_a_missing_extra_is_one_line_naming_it_in_train_bench_and_analysis(tmp_path, without):
    env = without("minatar", "dm_control", "matplotlib", "scipy", "sklearn")
    cases = [
        (["unizero_mt.train", "+experiment=minatar_cpu", f"hydra.run.dir={tmp_path / 'm'}"], "minatar",
         "MinAtar games"),
        (["unizero_mt.train", "+experiment=smoke", "tasks=dmc3", f"hydra.run.dir={tmp_path / 'd'}"], "dmc",
         "DMControl tasks"),
        (["unizero_mt.bench", "dmc", "--seconds", "0.1"], "dmc", "DMControl tasks"),
        (["analysis.curves", "--help"], "analysis", "the analysis modules and notebooks"),
        (["analysis.tsne", "--help"], "analysis", "the analysis modules and notebooks"),
    ]
    for args, extra, who in cases:
        out = run_module(*args, env=env)
        line = out.stderr.strip().splitlines()
        assert out.returncode == 2 and len(line) == 1, (args, out.stderr[-2000:])
        assert line[0].startswith(f"error: {who} need the '{extra}' extra") and f"pip install -e '.[{extra}]'" in line[0]


def test_a_notebook_without_the_analysis_extra_shows_one_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # what an import of a module not installed meets
    with pytest.raises(MissingExtra) as missing:
        require("analysis")
    assert missing.value._render_traceback_() == [
        "MissingExtra: the analysis modules and notebooks need the 'analysis' extra (matplotlib is not installed): "
        "pip install -e '.[analysis]'"]
    for notebook in ("scaling", "tsne"):
        text = (Path(__file__).parent.parent / "notebooks" / f"{notebook}.ipynb").read_text()
        assert text.index('require(\\"analysis\\")') < text.index("%matplotlib inline")
