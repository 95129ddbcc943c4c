"""MinAtar's own observations: the plane encoder, its channel mask, replay and checkpoint round trips,
and both MinAtar paths (planes and frames) training end to end."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from unizero_mt.config import LatentNorm, ModelConfig
from unizero_mt.data.replay import TaskReplay, replay_nbytes
from unizero_mt.model.latent_norm import LatentNormLayer
from unizero_mt.model.plane_encoder import PlaneEncoder, plane_encoder_cost
from unizero_mt.model.representation import ObsKind, ObsSpec, build_representation
from unizero_mt.model.unizero.world_model import WorldModel

CHANNELS = [4, 6]  # Breakout, SpaceInvaders
CFG = ModelConfig(latent_dim=128, nlayer=1, nhead=2, plane_channels=16, head_hidden=32)


def planes(*lead, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 2, (*lead, 6, 10, 10), dtype=torch.uint8, generator=g)


def test_plane_encoder_shapes_and_parameter_count():
    spec = ObsSpec.planes(CHANNELS)
    assert spec.shape == (6, 10, 10) and spec.dtype == np.uint8 and spec.per_task
    encoder = build_representation(CFG, spec)
    assert isinstance(encoder, PlaneEncoder)
    # conv 16 x 6 x 3 x 3 + 16 bias; feature norm 2 x 16; linear (16 x 8 x 8) x 128 + 128
    assert sum(p.numel() for p in encoder.parameters()) == 16 * 6 * 9 + 16 + 32 + 1024 * 128 + 128 == 132_112
    assert plane_encoder_cost(6, 16, 128)[0] == 132_112
    task_ids = torch.tensor([0, 1, 1])
    z = encoder(planes(3, 5), task_ids)
    assert z.shape == (3, 5, 128)
    torch.testing.assert_close(z.view(3, 5, 16, 8).sum(-1), torch.ones(3, 5, 16))  # SimNorm groups of 8
    with FlopCounterMode(display=False) as counter:
        encoder(planes(1), torch.tensor([0]))
    assert counter.get_total_flops() == plane_encoder_cost(6, 16, 128)[1] == 2 * 64 * 16 * 54 + 2 * 1024 * 128
    with pytest.raises(ValueError, match="task_ids"):
        encoder(planes(2))
    with pytest.raises(ValueError, match=r"\[B, \.\.\., 6, 10, 10\]"):
        encoder(torch.zeros(2, 4, 10, 10, dtype=torch.uint8), torch.tensor([0, 0]))


def test_residual_blocks_add_their_parameters_and_flops_and_keep_the_mask():
    from dataclasses import replace

    encoder = build_representation(replace(CFG, plane_res_blocks=2), ObsSpec.planes(CHANNELS))
    # per block: two bias-free 16 x 16 x 3 x 3 convs and two GroupNorms (scale and shift)
    assert sum(p.numel() for p in encoder.parameters()) == 132_112 + 2 * (2 * 16 * 16 * 9 + 4 * 16)
    assert plane_encoder_cost(6, 16, 128, res_blocks=2)[0] == 132_112 + 2 * 4_672
    with FlopCounterMode(display=False) as counter:
        encoder(planes(1), torch.tensor([0]))
    assert counter.get_total_flops() == plane_encoder_cost(6, 16, 128, res_blocks=2)[1]
    assert plane_encoder_cost(6, 16, 128, res_blocks=1)[1] - plane_encoder_cost(6, 16, 128)[1] == 589_824
    x = planes(2)
    garbage = x.clone()
    garbage[:, 4:] = 1  # Breakout (task 0) has 4 planes; the rest are padding
    tasks = torch.tensor([0, 0])
    torch.testing.assert_close(encoder(x, tasks), encoder(garbage, tasks))


def test_a_padded_channel_never_changes_a_latent_even_nan():
    torch.manual_seed(0)
    encoder = PlaneEncoder(ObsSpec.planes(CHANNELS).mask, 16, 32, LatentNormLayer(LatentNorm.simnorm, 8))
    clean = planes(4).float()
    clean[:, 4:] = 0  # task 0 (Breakout) has 4 channels
    task_ids = torch.zeros(4, dtype=torch.long)
    garbage = clean.clone()
    garbage[0, 4:] = 1.0
    garbage[1, 4:] = 255.0
    garbage[2:, 4:] = float("nan")
    reference = encoder(clean, task_ids)
    torch.testing.assert_close(encoder(garbage, task_ids), reference, rtol=0, atol=0)
    torch.testing.assert_close(encoder(garbage.to(torch.uint8), task_ids), reference, rtol=0, atol=0)
    encoder(garbage, task_ids).square().sum().backward()
    grad = encoder.conv.weight.grad
    assert torch.isfinite(grad).all() and (grad[:, 4:] == 0).all() and (grad[:, :4] != 0).any()
    # task 1 has all 6 channels: the same garbage does change its latent
    assert not torch.equal(encoder(garbage[:2], torch.ones(2, dtype=torch.long)), reference[:2])


def test_world_model_encodes_planes_per_task():
    model = WorldModel(CFG, num_tasks=2, num_actions=6, horizon=3, obs=ObsSpec.planes(CHANNELS))
    assert model.obs.kind is ObsKind.planes and model.obs_shape == (6, 10, 10)
    obs = planes(2, 3)
    out = model(obs, torch.zeros(2, 3, dtype=torch.long), torch.tensor([0, 1]))
    assert out.next_latents.shape == (2, 3, 128) and out.policy_logits.shape == (2, 3, 6)
    with pytest.raises(ValueError, match="pass task_ids"):
        model.encode(obs)
    assert model.num_parameters()["encoder"] == 132_112


def test_replay_and_its_checkpoint_round_trip_planes():
    shape = (6, 10, 10)
    replay = TaskReplay(40, 2, 6, 0, obs_shape=shape, obs_dtype=np.uint8)
    rng = np.random.default_rng(0)
    stored = []
    for t in range(8):
        obs = rng.integers(0, 2, (2, *shape), dtype=np.uint8)
        stored.append(obs)
        replay.add_step(obs, rng.integers(0, 6, 2), np.ones(2, np.float32), np.ones(2, np.float32),
                        np.zeros(2, bool), np.full((2, 6), 1 / 6, np.float32), np.zeros(2, np.float32),
                        np.zeros(2, bool), obs)
    windows = replay.sample(3, 5, rng)
    assert windows.frames.shape == (3, 5, *shape) and windows.frames.dtype == np.uint8
    np.testing.assert_array_equal(windows.frames[0], np.stack(stored)[windows.start[0]:windows.start[0] + 5,
                                                                     windows.slot[0]])
    restored = TaskReplay(40, 2, 6, 0, obs_shape=shape, obs_dtype=np.uint8)
    restored.load_state_dict(replay.state_dict())
    np.testing.assert_array_equal(restored.frames, replay.frames)
    # bytes per stored transition: 600 for the planes + 54 for action, rewards, flags, episode, policy, value
    per_row = (replay_nbytes(2000, 2, 6, shape) - replay_nbytes(2, 2, 6, shape)) // 1998
    assert per_row == 600 + 8 + 4 + 4 + 1 + 1 + 8 + 24 + 4 == 654
    assert (replay_nbytes(2000, 2, 6) - replay_nbytes(2, 2, 6)) // 1998 == 12_288 + 54
    frames_replay = TaskReplay(40, 2, 6, 0)
    with pytest.raises(ValueError, match="replay frames"):
        frames_replay.load_state_dict(replay.state_dict())


TINY = ["tasks=minatar2", "+experiment=smoke", "train.env_steps=40", "train.warmup_env_steps=16",
        "train.collect_steps_per_iter=4", "train.checkpoint_interval=20", "eval.interval=40", "eval.episodes=1",
        "eval.max_episode_steps=10", "train.replay_ratio=0.25", "train.task_batch_size=2",
        "logging.progress_interval_s=0", "train.reanalyze_freq=0.5", "train.reanalyze_batch_size=1"]


def train(run_dir, *overrides):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    return subprocess.run([sys.executable, "-m", "unizero_mt.train", *TINY, *overrides, f"hydra.run.dir={run_dir}"],
                          capture_output=True, text=True, timeout=600, env=env)


@pytest.mark.parametrize("obs", ["planes", "frames"])
def test_minatar_trains_end_to_end_on_planes_and_on_frames_then_resumes(tmp_path, obs):
    run = tmp_path / obs
    first = train(run, f"env.minatar_obs={obs}")
    assert first.returncode == 0, first.stderr[-3000:]
    assert json.loads((run / "run.json").read_text())["updates"] == 10
    state = torch.load(run / "checkpoints" / "step_000000040" / "state.pt", weights_only=False)
    stem = "encoder.conv.weight" if obs == "planes" else "encoder.stem.0.weight"
    assert state["model"][stem].shape[1] == (6 if obs == "planes" else 3)
    second = train(run, f"env.minatar_obs={obs}", "train.env_steps=60")
    assert second.returncode == 0, second.stderr[-3000:]
    assert "[resume] step_000000040" in second.stdout
    assert json.loads((run / "run.json").read_text())["updates"] == 15
