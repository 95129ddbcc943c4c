"""LightZero 0.2.0 UniZero's collection search at the reference config, on random 64x64 frames.

    python lightzero_collect.py [ROOTS] [STEPS]     (in an environment with LightZero 0.2.0; see README.md)

Times ``policy.collect_mode.forward``: the root inference and the 50-simulation MCTS with its C++
tree for ROOTS envs (16 = 2 tasks x 8 envs of unizero-mt's reference config), no env stepping.
Model: 768-wide 2-layer transformer, 8 heads, LightZero's conv encoder (the same 3.46M parameters
as unizero-mt's 64-channel encoder), 18 actions, context of 4 steps, fp32 on the CPU, one thread.
Importing it as a module builds the policy only (``lightzero_learn.py`` reuses it).
"""
import sys
import time

import numpy as np
import torch
from ding.config import compile_config
from ding.policy import create_policy
from easydict import EasyDict

torch.set_num_threads(1)
ROOTS = int(sys.argv[1]) if len(sys.argv) > 1 else 16
ACTIONS = 18

world_model = dict(policy_entropy_weight=1e-4, continuous_action_space=False, max_blocks=10, max_tokens=20,
                   context_length=8, device="cpu", action_space_size=ACTIONS, num_layers=2, num_heads=8,
                   embed_dim=768, obs_type="image", env_num=ROOTS, rotary_emb=False)
main_config = EasyDict(dict(
    exp_name="/tmp/lightzero_bench",
    env=dict(stop_value=int(1e6), env_id="PongNoFrameskip-v4", observation_shape=(3, 64, 64), gray_scale=False,
             collector_env_num=ROOTS, evaluator_env_num=ROOTS, n_evaluator_episode=ROOTS,
             manager=dict(shared_memory=False)),
    policy=dict(model=dict(observation_shape=(3, 64, 64), action_space_size=ACTIONS, world_model_cfg=world_model),
                cuda=False, device="cpu", model_path=None, num_unroll_steps=10, replay_ratio=0.25, batch_size=64,
                learning_rate=1e-4, num_simulations=50, game_segment_length=20, replay_buffer_size=int(1e4),
                collector_env_num=ROOTS, evaluator_env_num=ROOTS)))
create_config = EasyDict(dict(
    env=dict(type="atari_lightzero", import_names=["zoo.atari.envs.atari_lightzero_env"]),
    env_manager=dict(type="base"), policy=dict(type="unizero", import_names=["lzero.policy.unizero"])))
cfg = compile_config(main_config, seed=0, env=None, auto=True, create_cfg=create_config, save_cfg=False)
policy = create_policy(cfg.policy, model=None, enable_field=["learn", "collect", "eval"])


def collect_step(rng: np.random.Generator, timestep: int) -> tuple[float, float]:
    """Wall and CPU seconds of one search for all roots."""
    obs = torch.from_numpy(rng.random((ROOTS, 3, 64, 64), dtype=np.float32))
    wall, busy = time.perf_counter(), time.process_time()
    policy.collect_mode.forward(obs, action_mask=np.ones((ROOTS, ACTIONS), dtype=np.int8), temperature=1.0,
                                to_play=[-1] * ROOTS, epsilon=0.0, ready_env_id=np.arange(ROOTS),
                                timestep=[timestep] * ROOTS)
    return time.perf_counter() - wall, time.process_time() - busy


if __name__ == "__main__":
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 3
    policy.collect_mode.reset()
    rng = np.random.default_rng(0)
    collect_step(rng, 0)
    times = np.array([collect_step(rng, t + 1) for t in range(steps)])
    wall, busy = times.mean(axis=0)
    print(f"lightzero collect search, {ROOTS} roots, 50 sims: {wall:.3f} s wall, {busy:.3f} s busy per step; "
          f"{1e3 * busy / 50:.1f} ms busy per simulation", flush=True)
