"""A run's console output, copied into its folder's train.log while it trains.

Whoever starts the run (a terminal, ``nohup``, a local sweep's submitit job, Slurm) sends the console
somewhere else; the copy keeps the output with the run. Hydra's own logger appends to the same file.
A write the disk refuses is dropped from the copy only: the console keeps every line, and the run's
own writes report the full disk.
"""
from __future__ import annotations

import io
import sys
from pathlib import Path
from typing import TextIO

LOG_FILE = "train.log"


class _Tee(io.TextIOBase):
    """A text stream that writes to ``stream`` and to its ``ConsoleCopy``."""

    def __init__(self, stream: TextIO, copy: ConsoleCopy):
        self.stream, self.copy = stream, copy

    def write(self, text: str) -> int:
        self.stream.write(text)
        self.copy.write(text)
        return len(text)

    def flush(self) -> None:
        self.stream.flush()

    def isatty(self) -> bool:
        return self.stream.isatty()

    def fileno(self) -> int:
        return self.stream.fileno()


class ConsoleCopy:
    """While entered, stdout and stderr are also kept: in memory until ``to_file`` (a start that is refused
    writes nothing into the folder), then appended to that file (a resume continues it)."""

    def __init__(self) -> None:
        self._held: list[str] | None = []
        self._file: TextIO | None = None

    def write(self, text: str) -> None:
        if self._file is None:
            if self._held is not None:
                self._held.append(text)
            return
        try:
            self._file.write(text)
            self._file.flush()
        except (OSError, ValueError):  # a full disk, or the file closed: the console still has it
            pass

    def to_file(self, path: Path) -> None:
        """Write what was held into ``path`` and copy into it from now on."""
        held, self._held = "".join(self._held or []), None
        try:
            self._file = Path(path).open("a", encoding="utf-8")
        except OSError:  # the folder's disk refuses even this: the console alone has the output
            return
        self.write(held)

    def __enter__(self) -> ConsoleCopy:
        self._streams = sys.stdout, sys.stderr
        sys.stdout, sys.stderr = _Tee(sys.stdout, self), _Tee(sys.stderr, self)
        return self

    def __exit__(self, *exc: object) -> None:
        sys.stdout, sys.stderr = self._streams
        if self._file is not None:
            self._file.close()
