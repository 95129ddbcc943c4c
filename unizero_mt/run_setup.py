"""Building the pieces a run needs from its config: device, action sets, the world model."""
from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path

import torch
from omegaconf import OmegaConf

from unizero_mt.config import Config
from unizero_mt.model.world_model import WorldModel
from unizero_mt.tasks.factory import action_count


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def legal_actions(cfg: Config, device: torch.device) -> torch.Tensor:
    """[T, A] bool: each game's full or minimal action set, padded to the largest."""
    counts = [action_count(game, cfg.env, cfg.tasks.full_action_space) for game in cfg.tasks.games]
    legal = torch.zeros(len(counts), max(counts), dtype=torch.bool, device=device)
    for k, n in enumerate(counts):
        legal[k, :n] = True
    return legal


def build_model(cfg: Config, legal: torch.Tensor) -> WorldModel:
    model = WorldModel(cfg.model, num_tasks=legal.shape[0], num_actions=legal.shape[1], horizon=cfg.train.horizon)
    return model.to(legal.device)


def code_version() -> str:
    repo = Path(__file__).resolve().parent.parent
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True,
                             timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=repo,
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{sha}{'-dirty' if dirty else ''}" if sha else "unknown"


@dataclass
class LoadedRun:
    cfg: Config
    model: WorldModel
    legal: torch.Tensor  # [T, A]
    env_steps: int


def load_run(run_dir: Path, device: torch.device) -> LoadedRun:
    """The config and latest weights of a run folder."""
    from unizero_mt import checkpoint
    from unizero_mt.hydra_app import to_typed

    config_file = run_dir / "config.yaml"
    if not config_file.exists():
        raise FileNotFoundError(f"{config_file} not found: is {run_dir} a run folder?")
    cfg = to_typed(OmegaConf.merge(OmegaConf.structured(Config), OmegaConf.load(config_file)))
    path = checkpoint.latest(run_dir)
    if path is None:
        raise FileNotFoundError(f"{run_dir}/checkpoints has no checkpoint yet")
    state = checkpoint.load_state(path, device)
    legal = legal_actions(cfg, device)
    model = build_model(cfg, legal)
    model.load_state_dict(state["model"])
    model.eval()
    return LoadedRun(cfg, model, legal, int(state["env_steps"]))
