"""Which block a trained VisualMatch policy walks to, per target colour: memory, read off directly.

A success rate near 1/3 can be memory that half works or no memory at all; the choice matrix tells them
apart. Each row is a target colour, each column what the greedy policy's episode ended on (a block, or the
15-step timeout). A policy that remembers puts its mass on the diagonal; a memoryless one has the same row
for every target.

    python -m analysis.visual_match_choices RUN_DIR [RUN_DIR ...] [--episodes 96] [--out choices.csv]
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np
import torch

from unizero_mt.collect import Actor
from unizero_mt.tasks import visual_match as vm

OUTCOMES = ("blue", "red", "green", "timeout")  # columns: the block reached (colour index 0..2), or none
CHOICE_SEED = 2 * 10**6  # episodes apart from the training envs' and the evaluations' seeds


def block_choices(run_dir: Path, episodes: int = 96, seed: int = CHOICE_SEED) -> np.ndarray:
    """[3, 4] counts: target colour (blue, red, green) x outcome (``OUTCOMES``) of ``episodes`` greedy
    episodes, one per env, from the run's latest checkpoint."""
    from unizero_mt.run_setup import load_run

    run = load_run(Path(run_dir), torch.device("cpu"))
    actor = Actor(run.model, run.cfg, run.legal, num_envs=episodes, training=False, seed=seed)
    (env,) = actor.envs
    if not isinstance(env, vm.VisualMatchEnvs):
        raise ValueError(f"{run_dir}: not a VisualMatch run (its task is {env.game})")
    target = env.target.copy()  # [E] each env's first episode's target (the actor reset its envs)
    outcome = np.full(episodes, -1)  # [E] OUTCOMES index once the first episode ended
    generator = torch.Generator().manual_seed(seed)
    for _ in range(env.max_steps):
        out, latents = actor.search(generator)
        actions = out.action.cpu().numpy()  # [E]
        pos, grid, phase = env.pos.copy(), env.grid.copy(), env.phase()
        step = actor.step(out, latents, actions)[0]
        dest = pos + vm.MOVES[actions]  # where each move leads; blocks are never walls
        cell = grid[np.arange(episodes), dest[:, 0], dest[:, 1]]
        reached = (phase == 2) & np.isin(cell, vm.TARGET_COLOURS)
        ended = step.episode_end & (outcome < 0)
        outcome[ended] = np.where(reached[ended], cell[ended] - vm.BLUE, len(OUTCOMES) - 1)
        if (outcome >= 0).all():
            break
    actor.close()
    counts = np.zeros((3, len(OUTCOMES)), np.int64)
    np.add.at(counts, (target, outcome), 1)
    return counts


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m analysis.visual_match_choices", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--episodes", type=int, default=96)
    p.add_argument("--out", type=Path, help="CSV: run, target, one column per outcome")
    args = p.parse_args(argv)
    rows = []
    for run in args.runs:
        counts = block_choices(run, args.episodes)
        print(f"{run.name}: target -> {' / '.join(OUTCOMES)}")
        for colour, row in zip(OUTCOMES, counts):
            print(f"  {colour:6s} {' '.join(f'{c:4d}' for c in row)}")
            rows.append({"run": run.name, "target": colour, **dict(zip(OUTCOMES, map(int, row)))})
    if args.out:
        with open(args.out, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=["run", "target", *OUTCOMES])
            writer.writeheader()
            writer.writerows(rows)
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
