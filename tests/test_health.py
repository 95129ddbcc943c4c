"""Each injected learning defect fires its health signal; a healthy run fires none and writes health.csv."""
import copy
import csv

import numpy as np
import pytest
import torch
import torch.nn.functional as F

import unizero_mt.learn.learner as learner_module
import unizero_mt.train as train_module
from unizero_mt.health import THRESHOLDS, HealthMonitor, merge_ranks, relative_gap, update_signals
from unizero_mt.hydra_app import compose
from unizero_mt.model.packed_linear import MKL_PACKED, PACK_MAX_ROWS, PackedLinear
from unizero_mt.train import train

from test_latent_gap import TINY, train_gap, windows

RUN = ["+experiment=smoke", "tasks=minatar2", "model.latent_dim=32", "model.head_hidden=32", "train.precision=fp32",
       "train.env_steps=200", "eval.interval=200", "train.checkpoint_interval=200", "train.health.interval=4",
       "train.replay_ratio=0.1", "logging.progress_interval_s=1000"]


def health_rows(run_dir) -> list[dict]:
    with (run_dir / "metrics" / "health.csv").open() as f:
        return list(csv.DictReader(f))


def test_a_healthy_run_fires_no_warning_and_logs_every_signal(tmp_path, capsys):
    train(compose(RUN), tmp_path)
    err = capsys.readouterr().err
    assert "health:" not in err
    rows = health_rows(tmp_path)
    names = {r["signal"] for r in rows}
    assert {"latent_gap", "acting_error", "latent_cosine", "latent_rank", "dormant", "grad_cosine", "grad_share",
            "value_error", "value_gap", "visit_entropy", "prior_agreement"} <= names
    acting = [float(r["value"]) for r in rows if r["signal"] == "acting_error"]
    assert acting and max(acting) < 1e-6  # the same weights on both paths: float rounding only


def _stale_forward(self, x):
    """PackedLinear.forward with the refresh removed: the first packed copy of each row count is kept for good."""
    rows = x.numel() // self.in_features
    if not 0 < rows <= PACK_MAX_ROWS or not self._packs(x, self.weight):
        return F.linear(x, self.weight, self.bias)
    if rows not in self._packed:
        self._packed[rows] = (None, torch.ops.mkl._mkl_reorder_linear_weight(self.weight.detach(), rows))
    return torch.ops.mkl._mkl_linear(x, self._packed[rows][1], self.weight, self.bias, rows)


@pytest.mark.skipif(not MKL_PACKED, reason="this torch build has no MKL packed GEMM")
def test_stale_packed_weights_stop_the_run_at_the_first_update_phase(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(PackedLinear, "forward", _stale_forward)
    with pytest.raises(train_module.HealthCheckFailed, match="acting_error"):
        train(compose(RUN), tmp_path)
    info = (tmp_path / "run.json").read_text()
    assert '"status": "failed"' in info and "acting_error" in info
    # The failing value is logged. Caught within two phases: a probe whose row count the actor never used packs a
    # fresh copy the first time, so the stale copy shows at the second probe (at once when the counts match).
    acting = [(int(r["update"]), float(r["value"])) for r in health_rows(tmp_path) if r["signal"] == "acting_error"]
    assert len(acting) <= 2 and acting[-1][1] > 1e-5


def test_an_actor_on_a_frozen_copy_of_the_model_stops_the_run(tmp_path, monkeypatch):
    real = train_module.Actor

    def frozen(model, *args, **kwargs):
        return real(copy.deepcopy(model), *args, **kwargs)

    monkeypatch.setattr(train_module, "Actor", frozen)
    with pytest.raises(train_module.HealthCheckFailed, match="acting_error"):
        train(compose(RUN), tmp_path)


def test_non_strict_health_warns_and_the_run_goes_on(tmp_path, monkeypatch, capsys):
    real = train_module.Actor
    monkeypatch.setattr(train_module, "Actor", lambda model, *a, **k: real(copy.deepcopy(model), *a, **k))
    train(compose(RUN + ["train.health.strict=false"]), tmp_path)
    assert "health: acting_error" in capsys.readouterr().err


def test_a_constant_ssl_projection_fires_the_latent_gap_warning():
    gap = train_gap(["model.kind=muzero", "train.recipe=small_budget"], 10, constant_projection=True)
    healthy = train_gap(["model.kind=muzero", "train.recipe=small_budget"], 20)
    threshold = THRESHOLDS["latent_gap"]
    assert threshold.crossed(gap, threshold.after_updates) and not threshold.crossed(healthy, threshold.after_updates)


def test_the_monitor_warns_once_per_crossing_and_once_on_recovery(tmp_path):
    seen = []
    monitor = HealthMonitor(tmp_path / "health.csv", warn=seen.append)
    after = THRESHOLDS["latent_gap"].after_updates
    monitor.record(after - 1, 10, {("Pong", "latent_gap"): 0.0})  # before the threshold applies
    bound = THRESHOLDS["latent_gap"].bound
    for update, value in ((after, 0.0), (after + 1, bound / 2), (after + 2, 0.5)):
        monitor.record(update, 10, {("Pong", "latent_gap"): value})
    assert len(seen) == 2 and f"below {bound}" in seen[0] and "back at" in seen[1]
    assert len(list(csv.DictReader((tmp_path / "health.csv").open()))) == 4


def value_gap_after(updates: int, shuffle_value_targets: bool, monkeypatch) -> float:
    """value_gap of a tiny UniZero learner on windows whose returns differ from window to window; the value head
    trains on another window's targets when ``shuffle_value_targets`` (the signal still measures the true ones)."""
    if shuffle_value_targets:
        real = learner_module.LossInputs

        def shuffled_values(**kwargs):
            kwargs["value_target"] = kwargs["value_target"].roll(1, dims=0)
            return real(**kwargs)

        monkeypatch.setattr(learner_module, "LossInputs", shuffled_values)
    cfg = compose(TINY + ["train.lr=3e-3", "search.infer_context=2", "train.value_coef=5"])
    from unizero_mt.run_setup import build_learner, build_model, legal_actions

    torch.manual_seed(0)
    legal = legal_actions(cfg, torch.device("cpu"))
    learner = build_learner(build_model(cfg, legal), cfg, legal)
    rng = np.random.default_rng(0)
    batch = windows(cfg, rng)
    batch.rewards[:] = np.arange(len(batch.rewards))[:, None] % 4  # each window its own return
    results = [learner.update(batch) for _ in range(updates)]
    return update_signals(["MinAtarBreakout", "MinAtarSpaceInvaders"], results[-5:])[("MinAtarBreakout", "value_gap")]


def test_a_value_head_trained_on_shuffled_targets_fires_the_value_gap(monkeypatch):
    threshold = THRESHOLDS["value_gap"]
    healthy = value_gap_after(60, False, monkeypatch)
    broken = value_gap_after(60, True, monkeypatch)
    assert not threshold.crossed(healthy, threshold.after_updates), healthy
    assert threshold.crossed(broken, threshold.after_updates), broken


def test_relative_gap_is_zero_for_equal_losses():
    assert relative_gap(np.array([0.3]), np.array([0.3]))[0] == 0.0


def test_analysis_draws_a_run_s_signals_and_names_its_crossings(tmp_path, capsys):
    from analysis import health as analysis_health

    run = tmp_path / "run_a"
    (run / "metrics").mkdir(parents=True)
    (run / "run.json").write_text("{}")
    after = THRESHOLDS["latent_gap"].after_updates
    rows = ["update,env_steps,task,signal,value"] + [
        f"{u},{4 * u},Pong,latent_gap,{0.5 if u < after + 100 else 0.0}" for u in range(after, after + 300, 50)]
    (run / "metrics" / "health.csv").write_text("\n".join(rows + ["100,400,all,acting_error,0.0"]) + "\n")
    analysis_health.main([str(run), "--out", str(tmp_path / "figs")])
    out = capsys.readouterr().out
    assert (tmp_path / "figs" / "run_a_health.png").is_file()
    assert f"latent_gap of Pong is 0 at update {after + 100}" in out and "acting_error" not in out.split("wrote")[0]


def test_analysis_draws_the_gradient_conflict_of_runs_side_by_side(tmp_path, capsys):
    from analysis import health as analysis_health

    run = tmp_path / "mt"
    (run / "metrics").mkdir(parents=True)
    (run / "run.json").write_text("{}")
    (run / "config.yaml").write_text("tasks:\n  games: [MinAtarBreakout, MinAtarSeaquest]\n")
    rows = ["update,env_steps,task,signal,value"] + [
        line for u in (500, 1000) for line in (f"{u},{4 * u},all,grad_cosine_0_1,0.1",
                                               f"{u},{4 * u},all,grad_cosine,0.1",
                                               f"{u},{4 * u},MinAtarBreakout,grad_share,0.4",
                                               f"{u},{4 * u},MinAtarSeaquest,grad_share,0.6")]
    (run / "metrics" / "health.csv").write_text("\n".join(rows) + "\n")
    analysis_health.main([str(run), "--conflict", str(tmp_path / "conflict")])
    assert (tmp_path / "conflict.png").stat().st_size > 0
    with pytest.raises(SystemExit):  # a run without per-task gradients (single-task) is named, exit 2
        (run / "metrics" / "health.csv").write_text("update,env_steps,task,signal,value\n1,4,all,latent_gap,0.5\n")
        analysis_health.main([str(run), "--conflict", str(tmp_path / "c2")])
    assert "no per-task gradient cosines" in capsys.readouterr().err


def test_ranks_that_split_the_tasks_merge_into_one_set_of_signals():
    merged = merge_ranks([{("Pong", "latent_gap"): 0.4, ("all", "latent_gap"): 0.4, ("all", "acting_error"): 1e-9},
                          {("Boxing", "latent_gap"): 0.2, ("all", "latent_gap"): 0.2, ("all", "acting_error"): 0.3}])
    assert merged[("Pong", "latent_gap")] == 0.4 and merged[("Boxing", "latent_gap")] == 0.2
    assert merged[("all", "latent_gap")] == pytest.approx(0.3) and merged[("all", "acting_error")] == 0.3
