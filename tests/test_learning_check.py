"""The learning-check table and figure from eval.csv files."""
import pandas as pd
import pytest

from analysis.learning_check import main, read_groups, summary_table


def eval_csv(path, returns):
    rows = [{"env_steps": step, "task": task, "return_mean": r}
            for step, per_task in returns.items() for task, r in per_task.items()]
    pd.DataFrame(rows).to_csv(path, index=False)
    return str(path)


def test_table_gives_final_and_best_per_group_and_game(tmp_path):
    a = eval_csv(tmp_path / "a.csv", {100: {"MinAtarBreakout": 1.0}, 200: {"MinAtarBreakout": 3.0}})
    b = eval_csv(tmp_path / "b.csv", {100: {"MinAtarBreakout": 4.0}, 200: {"MinAtarBreakout": 2.0}})
    table = summary_table(read_groups([f"new={a},{b}"])).set_index("task")
    row = table.loc["MinAtarBreakout"]
    assert row["seeds"] == 2 and row["final_steps"] == 200
    assert row["final_mean"] == pytest.approx(2.5) and row["best_mean"] == pytest.approx(3.5)
    assert row["final_per_seed"] == "3.0 / 2.0" and row["random"] > 0
    # late: mean of the last two evaluations per seed (2.0, 3.0); t(0.975, 1) = 12.706, std of the mean 0.5
    assert row["late_mean"] == pytest.approx(2.5)
    assert row["late_low"] == pytest.approx(2.5 - 12.706 * 0.5, abs=1e-3)
    assert row["final_high"] == pytest.approx(2.5 + 12.706 * 0.5, abs=1e-3)
    assert not row["late_above_random"]


def test_cli_writes_figure_and_table_and_names_bad_input(tmp_path, capsys):
    a = eval_csv(tmp_path / "a.csv", {100: {"MinAtarBreakout": 1.0, "MinAtarSeaquest": 0.5}})
    main(["--group", f"x={a}", "--out", str(tmp_path / "out" / "check")])
    assert (tmp_path / "out" / "check_curves.png").stat().st_size > 0
    assert len(pd.read_csv(tmp_path / "out" / "check_table.csv")) == 2
    with pytest.raises(SystemExit, match="nope.csv: no such file"):
        main(["--group", f"x={tmp_path / 'nope.csv'}", "--out", str(tmp_path / "o")])
    with pytest.raises(SystemExit, match="LABEL=CSV"):
        main(["--group", "just-a-label", "--out", str(tmp_path / "o")])
