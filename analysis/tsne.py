"""t-SNE of encoder latents per game: does one shared encoder keep games apart?

Latents come either from a run folder (rolling out the trained policy on real envs, via
`unizero_mt.evaluate.rollout_latents`) or from a saved `.npz` file holding one [n, D]
array per game, so the embedding can be redone without touching envs or checkpoints.
"""
from __future__ import annotations

import argparse
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from sklearn.manifold import TSNE
from threadpoolctl import threadpool_limits

from analysis.plotting import group_colors, save_figure
from analysis.runs import RunLoadError
from unizero_mt.atomic_io import write_csv_atomic

TRANSITIONS_PER_GAME = 40


def gather_latents(run_dir: str | Path, transitions_per_game: int = TRANSITIONS_PER_GAME,
                   seed: int = 0, device: str = "cpu") -> dict[str, np.ndarray]:
    """Encoder latents of transitions from rolling out the run's trained policy, per game."""
    from unizero_mt.evaluate import rollout_latents  # torch and the envs, only when rolling out

    latents = rollout_latents(str(run_dir), transitions_per_game=transitions_per_game,
                              seed=seed, device=device)
    out = {str(game): np.asarray(z, dtype=np.float32) for game, z in latents.items()}
    for game, z in out.items():
        if z.ndim != 2 or len(z) != transitions_per_game:
            raise ValueError(f"rollout_latents gave {game} latents of shape {z.shape}; "
                             f"expected [{transitions_per_game}, D]")
    return out


def save_latents(latents: Mapping[str, np.ndarray], path: str | Path) -> Path:
    """Latents as an .npz file with one array per game."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **{game: np.asarray(z) for game, z in latents.items()})
    return path


def load_latents(path: str | Path) -> dict[str, np.ndarray]:
    """Latents saved by `save_latents` (one [n, D] array per game)."""
    with np.load(path) as data:
        return {game: data[game] for game in data.files}


def _stack(latents_by_game: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    if not latents_by_game:
        raise ValueError("no latents given")
    dims = {game: np.shape(z) for game, z in latents_by_game.items()}
    bad = {g: s for g, s in dims.items() if len(s) != 2 or s[0] == 0}
    if bad or len({s[1] for s in dims.values()}) != 1:
        raise ValueError(f"expected non-empty [n, D] arrays with one D for all games, got {dims}")
    x = np.concatenate([np.asarray(z, dtype=np.float64) for z in latents_by_game.values()])
    games = np.concatenate([[g] * len(z) for g, z in latents_by_game.items()])
    return x, games


def embed(latents_by_game: Mapping[str, np.ndarray], seed: int = 0, perplexity: float = 30.0,
          n_threads: int = 1) -> pd.DataFrame:
    """2-D t-SNE coordinates, one row (game, x, y) per transition, in the input order.

    Single-threaded by default: the result is then reproducible for a seed and the
    reduction stays well-behaved on small machines.
    """
    x, games = _stack(latents_by_game)
    if not 0 < perplexity < len(x):
        raise ValueError(f"perplexity must be in (0, {len(x)}) for {len(x)} points, got {perplexity}")
    tsne = TSNE(n_components=2, perplexity=perplexity, init="pca", learning_rate="auto",
                random_state=seed, n_jobs=n_threads)
    with threadpool_limits(limits=n_threads):
        xy = tsne.fit_transform(x)
    return pd.DataFrame({"game": games, "x": xy[:, 0], "y": xy[:, 1]})


def plot(df: pd.DataFrame, title: str | None = None) -> Figure:
    """Scatter of the embedding colored by game, one legend entry per game."""
    colors = group_colors(list(dict.fromkeys(df["game"])))
    fig = Figure(figsize=(7.0, 5.2), layout="constrained")
    ax = fig.subplots()
    for game, color in colors.items():
        pts = df[df["game"] == game]
        ax.scatter(pts["x"], pts["y"], s=18, color=color, label=game,
                   alpha=0.85, linewidths=0)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_xlabel("t-SNE 1")
    ax.set_ylabel("t-SNE 2")
    ax.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), frameon=False, markerscale=1.5)
    ax.set_title(title or f"t-SNE of encoder latents ({len(df)} transitions)")
    return fig


def save_tsne(coords: pd.DataFrame, fig: Figure, out_dir: str | Path) -> list[Path]:
    """Write tsne.csv (coordinates per transition), tsne.png and tsne.pdf into `out_dir`."""
    out = Path(out_dir)
    return [write_csv_atomic(coords, out / "tsne.csv"), *save_figure(fig, out / "tsne")]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m analysis.tsne",
                                     description="t-SNE of encoder latents, colored by game.")
    parser.add_argument("source", help="run folder (rolls out its checkpoint) or latents .npz file")
    parser.add_argument("--out", required=True, help="folder for tsne.csv/.png/.pdf")
    parser.add_argument("--transitions", type=int, default=TRANSITIONS_PER_GAME,
                        help="transitions per game when rolling out a run")
    parser.add_argument("--seed", type=int, default=0, help="rollout and t-SNE seed")
    parser.add_argument("--perplexity", type=float, default=30.0)
    parser.add_argument("--device", default="cpu", help="device for the rollout")
    args = parser.parse_args(argv)
    source = Path(args.source)
    try:
        if source.is_dir():
            latents = gather_latents(source, args.transitions, seed=args.seed, device=args.device)
            print(f"wrote {save_latents(latents, Path(args.out) / 'latents.npz')}")
        else:
            latents = load_latents(source)
    except RunLoadError as e:
        parser.exit(2, f"{parser.prog}: error: {e}\n")
    except (OSError, ValueError) as e:
        parser.exit(2, f"{parser.prog}: error: {source}: not a run folder or a latents .npz file ({e})\n")
    coords = embed(latents, seed=args.seed, perplexity=args.perplexity)
    for path in save_tsne(coords, plot(coords), args.out):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
