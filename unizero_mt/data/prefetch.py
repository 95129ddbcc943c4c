"""The update phase's minibatches, drawn (and on a GPU pinned) in a thread while the current update runs.

Drawing a balanced batch is host work: gather every task's windows, concatenate, then copy into pinned
memory for an asynchronous upload (about 47 MB each for atari8), with the GPU idle if the update waits
for it. ``Prefetcher`` draws batch i + 1 while update i runs, with the run's generator, in the order and
number (the updates owed) that drawing each batch just before its update would use, so the stream
after the phase is the sequential one. ``rng_state`` is the generator's state before the batch of the
update in flight, the state a checkpoint saved mid-phase (by a preemption handler) must keep: the
resumed run redraws that batch and redoes that update.
"""
from __future__ import annotations

import copy
import queue
import threading
from dataclasses import fields
from typing import Any, Callable, Iterator

import numpy as np
import torch

from unizero_mt.data.replay import Windows


def pinned(w: Windows) -> Windows:
    """``w`` with every array in pinned host memory (views of pinned tensors: a later ``pin_memory`` is free)."""
    return Windows(**{f.name: torch.from_numpy(np.ascontiguousarray(getattr(w, f.name))).pin_memory().numpy()
                      for f in fields(Windows)})


class Prefetcher:
    """``count`` batches of ``draw()``, which must draw from ``rng`` only; iterate once, then ``close``."""

    def __init__(self, draw: Callable[[], Windows], count: int, rng: np.random.Generator, *, pin: bool,
                 background: bool):
        self.draw, self.count, self.rng, self.pin = draw, count, rng, pin
        self.rng_state: dict[str, Any] = copy.deepcopy(rng.bit_generator.state)
        self._queue: queue.Queue = queue.Queue(maxsize=1)  # one batch ready beside the one in use
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._produce, daemon=True) if background else None

    def _next(self) -> tuple[Windows, dict[str, Any]]:
        batch = self.draw()
        state = copy.deepcopy(self.rng.bit_generator.state)
        return (pinned(batch) if self.pin else batch), state

    def _produce(self) -> None:
        for _ in range(self.count):
            try:
                item: Any = self._next()
            except BaseException as err:  # handed to the consumer, which raises it
                item = err
            while not self._stop.is_set():
                try:
                    self._queue.put(item, timeout=0.1)
                    break
                except queue.Full:
                    continue
            if self._stop.is_set() or isinstance(item, BaseException):
                return

    def __iter__(self) -> Iterator[Windows]:
        if self._thread is not None:
            self._thread.start()
        for _ in range(self.count):
            item = self._queue.get() if self._thread is not None else self._next()
            if isinstance(item, BaseException):
                raise item
            batch, after = item
            yield batch  # its update runs now; rng_state stays the state before this batch
            self.rng_state = after

    def close(self) -> None:
        """Stop drawing (after the phase, or when it ends early) and wait for the thread."""
        self._stop.set()
        if self._thread is not None and self._thread.is_alive():
            self._thread.join()
