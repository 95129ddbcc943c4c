"""Analysis of a suite without human reference scores (DMControl): return / 1000, its aggregates and labels."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis import curves, runs, scaling, scores
from unizero_mt.tasks.normalization import HUMAN, MAX_RETURN, RANDOM

from test_analysis import write_run  # the tests' own run-folder writer

DMC3 = ["cartpole_swingup", "reacher_easy", "ball_in_cup_catch"]


def test_dmc_suite_scores_return_over_1000(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    returns = {"cartpole_swingup": [800.0, 600.0], "reacher_easy": [100.0, 300.0], "ball_in_cup_catch": [950.0, 50.0]}
    rows = [{"game": g, "ours": r} for g, rs in returns.items() for r in rs]
    path = tmp_path / "dmc.csv"
    pd.DataFrame(rows).to_csv(path, index=False)
    per_game, agg = scores.summarize_csv(path, reps=50)
    assert per_game["ours"].to_dict() == pytest.approx({g: np.mean(rs) / 1000 for g, rs in returns.items()})
    assert set(agg["normalization"]) == {"max_return"}
    value = agg.set_index("metric")["value"]
    means = [0.7, 0.2, 0.5]
    flat = np.sort(np.concatenate(list(returns.values())) / 1000)
    assert value["mean"] == pytest.approx(np.mean(means)) and value["median"] == pytest.approx(0.5)
    assert value["iqm"] == pytest.approx(flat[1:5].mean())  # 6 scores: the middle 4 after trimming 25% each side
    scores.main([str(path)])
    assert "normalization: return / 1000" in capsys.readouterr().out
    assert scores.normalization_for(DMC3) is MAX_RETURN
    assert scores.normalization_for(["Pong", "Alien"]) is HUMAN
    assert scores.normalization_for(["Pong", "MinAtarBreakout"]) is RANDOM

    for n in (4, 8):
        write_run(tmp_path / "dmc" / str(n), f"dmc{n}", n, 0, games=DMC3)
    ev = runs.load_runs(tmp_path / "dmc").eval
    assert ev["normalized_score"].isna().all()
    assert ev["max_normalized"].to_numpy() == pytest.approx(ev["return"].to_numpy() / 1000)
    assert scores.default_score(ev) == "max_normalized"
    agg_curves = curves.aggregate_curves(ev, score="max_normalized", reps=50)
    assert set(agg_curves["metric"]) == set(scores.METRICS)
    out = tmp_path / "out"
    curves.main([str(tmp_path / "dmc"), "--out", str(out), "--reps", "50"])
    scaling.main([str(tmp_path / "dmc"), "--out", str(out), "--reps", "50"])
    printed = capsys.readouterr().out
    assert printed.count("score: max_normalized (return / 1000") == 2
    assert (pd.read_csv(out / "scaling.csv")["score"] == "max_normalized").all()


def test_dmc_tables_may_name_tasks_domain_dash_task(tmp_path: Path) -> None:
    """TD-MPC2's and DreamerV3's tables write dm_control's names (cartpole-swingup): aliases of the registry's."""
    path = tmp_path / "tdmpc2.csv"
    pd.DataFrame({"game": ["cartpole-swingup", "reacher-easy", "ball_in_cup-catch", "cartpole_swingup"],
                  "theirs": [860.0, 980.0, 980.0, 840.0]}).to_csv(path, index=False)
    per_game, agg = scores.summarize_csv(path, reps=20)
    assert per_game["theirs"].to_dict() == pytest.approx({"cartpole_swingup": 0.85, "reacher_easy": 0.98,
                                                          "ball_in_cup_catch": 0.98})
    assert set(agg["normalization"]) == {"max_return"}
    assert scores.normalization_for(["cartpole-swingup", "walker-walk"]) is MAX_RETURN
    assert scores.canonical_game("hopper-hop") == "hopper_hop" and scores.canonical_game("Pong") == "Pong"
    with pytest.raises(ValueError, match="cartpole-swingdown"):
        scores.normalization_for(["cartpole-swingdown"])
