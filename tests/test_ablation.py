"""The one-command ablation of the defaults: one changed key per arm, resumable through the sweep manifest."""
import json

from launch import ablation


def test_ablation_plans_one_change_per_arm_for_every_seed(tmp_path):
    _, entries = ablation.ablation_entries(ablation.parse_args(["--sweep-dir", str(tmp_path)]))
    assert len(entries) == len(ablation.ARMS) * 3 == 15 and len({e.run_dir for e in entries}) == 15
    base = ["tasks=minatar3", "+experiment=minatar_cpu", "model.nlayer=2"]
    changes = {}
    for entry in entries:
        extra = [o for o in entry.overrides if o not in base and not o.startswith("train.seed=")]
        assert len(extra) <= 1, entry.overrides  # one default changed at a time
        changes.setdefault(tuple(extra), set()).add(entry.seed)
    assert changes == {(): {0, 1, 2}, ("train.latent_loss=l2_sum",): {0, 1, 2}, ("train.latent_loss=mse",): {0, 1, 2},
                       ("train.adam_beta2=0.999",): {0, 1, 2}, ("train.reanalyze_freq=0",): {0, 1, 2}}


def test_ablation_dry_run_writes_a_manifest_that_a_rerun_reuses(tmp_path):
    argv = ["--sweep-dir", str(tmp_path), "--arms", "latent_l2_sum", "--seeds", "0", "--dry-run"]
    assert ablation.main(argv) == 0
    jobs = json.loads((tmp_path / "manifest.json").read_text())["jobs"]
    assert [j["name"] for j in (jobs.values() if isinstance(jobs, dict) else jobs)] == ["nl2_latent_loss-l2-sum_s0"]
    assert ablation.main(argv) == 0
    assert len(json.loads((tmp_path / "manifest.json").read_text())["jobs"]) == 1
