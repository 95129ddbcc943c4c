"""One learner update on this torchrun rank's tasks (3 tasks over 2 ranks: an uneven split).

``python -m torch.distributed.run --nproc_per_node=2 tests/dist_update.py OUT GRAD_CLIP``: rank 0
saves the weights and gradients after the update to OUT; ``test_distributed.py`` compares them
with one single-process update on the same global batch (``setup`` builds both the same way).
"""
import sys
from dataclasses import fields

import numpy as np
import torch

from unizero_mt.config import Config, ModelConfig, Precision, TasksConfig
from unizero_mt.data.replay import TaskReplay, Windows, sample_balanced
from unizero_mt.distributed import GradientSum, init_from_env, split_tasks
from unizero_mt.learn.learner import Learner
from unizero_mt.model.unizero.world_model import WorldModel

GAMES = ["Pong", "Boxing", "Alien"]


def setup(grad_clip: float) -> tuple[Config, WorldModel, torch.Tensor, Windows]:
    """Config, model (seeded weights, no dropout), legal actions and the global batch (3 windows per task)."""
    model_cfg = ModelConfig(latent_dim=32, nlayer=1, nhead=2, encoder_channels=8, head_hidden=32, dropout=0.0)
    cfg = Config(tasks=TasksConfig(name="t", games=GAMES), model=model_cfg)
    cfg.train.grad_clip = grad_clip
    cfg.train.precision = Precision.fp32
    torch.manual_seed(0)
    model = WorldModel(model_cfg, num_tasks=len(GAMES), num_actions=18, horizon=cfg.train.horizon)
    rng = np.random.default_rng(0)
    replays = [TaskReplay(200, 2, 18, k) for k in range(len(GAMES))]
    for r in replays:
        for t in range(40):
            r.add_step(rng.integers(0, 255, (2, 3, 64, 64), dtype=np.uint8), rng.integers(0, 18, 2),
                       rng.normal(size=2).astype(np.float32), np.zeros(2, np.float32), np.full(2, t == 20),
                       rng.dirichlet(np.ones(18), 2).astype(np.float32), np.zeros(2, np.float32),
                       np.full(2, t == 20), rng.integers(0, 255, (2, 3, 64, 64), dtype=np.uint8))
    batch = sample_balanced(replays, 3, cfg.train.horizon + cfg.train.td_steps, rng)
    return cfg, model, torch.ones(len(GAMES), 18, dtype=torch.bool), batch


def snapshot(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """Weights and gradients after an update, by parameter name."""
    out = {f"weight/{n}": p.detach().clone() for n, p in model.named_parameters()}
    out.update({f"grad/{n}": p.grad.clone() for n, p in model.named_parameters()})
    return out


def main() -> None:
    out, grad_clip = sys.argv[1], float(sys.argv[2])
    torch.set_num_threads(1)
    ctx = init_from_env(torch.device("cpu"))
    cfg, model, legal, batch = setup(grad_clip)
    own = split_tasks(len(GAMES), ctx)
    mine = np.isin(batch.task_ids, own)
    windows = Windows(**{f.name: getattr(batch, f.name)[mine] for f in fields(Windows)})
    learner = Learner(model, cfg, legal, own_tasks=own, grad_sync=GradientSum(model, ctx))
    result = learner.update(windows)
    if ctx.is_main:
        torch.save({"model": snapshot(model), "grad_norm": result.grad_norm}, out)


if __name__ == "__main__":
    main()
