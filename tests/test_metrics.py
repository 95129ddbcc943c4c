"""The training log's evaluation summary scores a suite as analysis does (one normalization rule)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_analysis import write_run  # the tests' own run-folder writer

from analysis import study
from unizero_mt.metrics import eval_rows, eval_summary
from unizero_mt.run_files import EVAL_COLUMNS, CsvLog, read_rows

# Hand-computed: MinAtar is random-normalized, (R - random) / |random|; Atari human-normalized.
SUITES = {
    "minatar": ({"MinAtarBreakout": [1.48, 1.48], "MinAtarSeaquest": [0.295, 0.413]},  # random 0.740, 0.118
                "random-normalized", [1.0, 2.0]),
    "atari": ({"Pong": [-3.05, -3.05], "Boxing": [11.1, 13.1]},  # random -20.7 / human 14.6, 0.1 / 12.1
              "human-normalized", [0.5, 1.0]),
}


@pytest.mark.parametrize("suite", SUITES)
def test_eval_summary_and_analysis_give_a_suite_the_same_normalized_score(tmp_path: Path, suite: str) -> None:
    returns, label, expected = SUITES[suite]
    rows = eval_rows(40, {g: np.array(r) for g, r in returns.items()}, updates=10, wall_time_s=1.0)
    summary = eval_summary(rows)
    assert summary["normalization"] == label
    assert summary["normalized_mean"] == pytest.approx(np.mean(expected))
    assert summary["normalized_median"] == pytest.approx(np.median(expected))

    run = write_run(tmp_path / "sweep" / "r", "r", 4, 0, games=list(returns))
    (run / "metrics" / "eval.csv").unlink()
    CsvLog(run / "metrics" / "eval.csv", EVAL_COLUMNS).append(rows)  # as the trainer writes it
    assert eval_summary(read_rows(run / "metrics" / "eval.csv")) == summary  # as a resumed run reads it back
    loaded = study.load_study(tmp_path / "sweep")
    final = study.final_scores(loaded).set_index("task")[loaded.score]
    assert final.to_dict() == pytest.approx(dict(zip(returns, expected)))
    assert final.mean() == pytest.approx(summary["normalized_mean"])
