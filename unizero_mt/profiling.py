"""Optional stage timers for benchmarks; a no-op unless a benchmark installs one."""
from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager, nullcontext
from typing import Iterator

import torch

from unizero_mt.search.interface import NodeEval, SearchSession


class StageTimer:
    """Accumulates wall time per named stage, synchronizing the device around each stage."""

    def __init__(self, device: torch.device):
        self.device = device
        self.totals: dict[str, float] = defaultdict(float)
        self.counts: dict[str, int] = defaultdict(int)

    def _sync(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        self._sync()
        start = time.perf_counter()
        yield
        self._sync()
        self.totals[name] += time.perf_counter() - start
        self.counts[name] += 1

    def reset(self) -> None:
        self.totals.clear()
        self.counts.clear()


def stage(timer: StageTimer | None, name: str):
    """``with stage(timer, "name"):`` times the block when a timer is installed."""
    return nullcontext() if timer is None else timer(name)


class TimedSession:
    """A search session whose ``expand`` calls (the model's share of a search) are timed as ``name``."""

    def __init__(self, inner: SearchSession, timer: StageTimer, name: str = "search_model"):
        self.inner = inner
        self.max_depth = inner.max_depth
        self.timer = timer
        self.name = name

    def expand(self, parent: torch.Tensor, action: torch.Tensor, node: torch.Tensor) -> NodeEval:
        with self.timer(self.name):
            return self.inner.expand(parent, action, node)
