"""The Hydra app resolves the paper's configs and rejects bad input with a message naming the key."""
import subprocess
import sys

import pytest
import yaml


def run_train(*overrides, tmp_path=None):
    args = [sys.executable, "-m", "unizero_mt.train", *overrides]
    if tmp_path is not None:
        args.append(f"hydra.run.dir={tmp_path}")
    return subprocess.run(args, capture_output=True, text=True, timeout=120)


def test_atari8_resolves_with_paper_defaults():
    out = run_train("tasks=atari8", "model.nlayer=12", "--cfg", "job")
    assert out.returncode == 0, out.stderr
    cfg = yaml.safe_load(out.stdout)
    assert cfg["tasks"]["games"] == ["Alien", "Boxing", "ChopperCommand", "Hero", "MsPacman", "Pong",
                                     "RoadRunner", "Seaquest"]
    assert cfg["model"]["nlayer"] == 12 and cfg["model"]["nhead"] == 12
    assert cfg["model"]["encoder_channels"] == 256 and cfg["model"]["latent_dim"] == 768
    assert cfg["train"]["task_batch_size"] == 32 and cfg["tasks"]["full_action_space"] is True
    assert cfg["search"]["num_simulations"] == 50 and cfg["search"]["c1"] == 1.25
    assert cfg["train"]["lr"] == 1e-4 and cfg["train"]["target_momentum"] == 0.05


def test_atari26_resolves_to_26_games():
    out = run_train("tasks=atari26", "--cfg", "job")
    assert out.returncode == 0, out.stderr
    assert len(yaml.safe_load(out.stdout)["tasks"]["games"]) == 26


def test_single_game_uses_minimal_actions():
    out = run_train("tasks=pong", "model=single", "--cfg", "job")
    cfg = yaml.safe_load(out.stdout)
    assert cfg["tasks"]["games"] == ["Pong"] and cfg["tasks"]["full_action_space"] is False
    assert cfg["model"]["nlayer"] == 2


def test_single_task_preset_trains_on_batch_64_unless_overridden():
    cfg = yaml.safe_load(run_train("tasks=pong", "model=single", "--cfg", "job").stdout)
    assert cfg["train"]["task_batch_size"] == 64 and cfg["model"]["nhead"] == 8
    out = run_train("tasks=pong", "model=single", "train.task_batch_size=16", "--cfg", "job")
    assert yaml.safe_load(out.stdout)["train"]["task_batch_size"] == 16


@pytest.mark.parametrize("override, key", [
    ("tasks=atari9", "tasks/atari9"),
    ("tasks.games=[Pong,Foo]", "Foo"),
    ("model.nhead=7", "model.nhead"),
    ("train.env_steps=0", "train.env_steps"),
    ("search.num_simulations=-1", "search.num_simulations"),
    ("env.num_envs=0", "env.num_envs"),
    ("env.noop_max=-1", "env.noop_max"),
    ("env.screen_size=84", "env.screen_size"),  # frames are 64x64 everywhere: not a knob
    ("model.latent_norm=banana", "model.latent_norm"),
    ("model.simnorm_temperature=0", "model.simnorm_temperature"),
    ("model.bogus=1", "model.bogus"),
    ("train.target=sometimes", "train.target"),
    ("train.latent_coef=-1", "train.latent_coef"),
    ("search.infer_context=10", "search.infer_context"),
    ("model.nhead=256", "model.nhead"),  # head size 3: rotary positions need an even one
    ("search.discount=1.5", "search.discount"),
    ("train.max_skipped_updates=0", "train.max_skipped_updates"),
    ("train.keep_checkpoints=0", "train.keep_checkpoints"),
    ("train.overwrite=true", "train.overwrite"),  # only with train.resume=false
    ("logging.progress_interval_s=-1", "logging.progress_interval_s"),
    ("train.reanalyze_freq=0.3", "train.reanalyze_freq"),  # not 1/n: no whole number of phases between
    ("train.reanalyze_freq=2", "train.reanalyze_freq"),
    # removed keys: the line says what to set instead
    ("train.reanalyze_interval=2000",
     "train.reanalyze_interval: was removed (it counted updates): set train.reanalyze_freq"),
    ("train.discount=0.99", "train.discount: was removed: one discount serves the search and the value targets, set "
                            "search.discount"),
])
def test_bad_config_fails_fast_naming_the_key(override, key, capsys):
    """The entry point's pre-flight check, in process (the subprocess test below covers the real CLI)."""
    from unizero_mt.hydra_app import preflight

    with pytest.raises(SystemExit) as exit_info:
        preflight([override])
    assert exit_info.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("config error:"), lines
    assert key in lines[0]


def test_bad_config_on_the_command_line_is_one_line_and_exit_2(tmp_path):
    out = run_train("model.nhead=7", tmp_path=tmp_path)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        "config error: model.nhead: 7 does not divide model.latent_dim=768"], out.stderr


def test_one_discount_key():
    from unizero_mt.hydra_app import compose

    cfg = compose(["search.discount=0.99"])
    assert cfg.search.discount == 0.99 and not hasattr(cfg.train, "discount")


def test_dmc_task_files_resolve_to_the_papers_dmc_loss_weights_and_no_reanalyze():
    """The paper's table: reward, policy and value coefficients 0.1 and buffer reanalyze 0 on DMC; Atari keeps 1, 1,
    0.5 and 1/50."""
    from unizero_mt.hydra_app import compose

    def protocol(cfg):
        t = cfg.train
        return t.reward_coef, t.policy_coef, t.value_coef, t.reanalyze_freq, t.env_steps

    dmc = (0.1, 0.1, 0.1, 0.0, 500_000)
    assert protocol(compose(["tasks=cartpole_swingup", "model=single"])) == dmc
    assert protocol(compose(["tasks=dmc18"])) == dmc
    assert protocol(compose(["+experiment=dmc_cpu"]))[:4] == dmc[:4]
    assert protocol(compose(["tasks=atari8"])) == (1.0, 1.0, 0.5, 1 / 50, 400_000)
    assert protocol(compose(["tasks=pong", "model=single"])) == (1.0, 1.0, 0.5, 1 / 50, 400_000)
    assert protocol(compose(["tasks=minatar2"]))[:4] == (1.0, 1.0, 0.5, 1 / 50)
    override = compose(["tasks=dmc3", "train.value_coef=0.25", "train.reanalyze_freq=0.02"])
    assert protocol(override)[2:4] == (0.25, 0.02)  # the command line still wins
