"""Writing a file so that a reader never sees it half-written: a temporary file beside it, fsync, rename.

Every writer of a file another process may read while it is written (run.json, a checkpoint's index,
bench results, analysis tables) goes through here.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

if TYPE_CHECKING:
    import pandas as pd


def write_atomic(path: str | Path, write: Callable[[Path], None]) -> Path:
    """``write(tmp)`` into a temporary file beside ``path``, then fsync and rename it onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        write(tmp)
        with tmp.open("rb") as f:
            os.fsync(f.fileno())  # the rename publishes the bytes, even across a power cut
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(path: str | Path, text: str) -> Path:
    return write_atomic(path, lambda tmp: tmp.write_text(text))


def write_json_atomic(path: str | Path, obj: Any) -> Path:
    return write_text_atomic(path, json.dumps(obj, indent=2, default=str))


def write_csv_atomic(df: pd.DataFrame, path: str | Path) -> Path:
    """``df`` as CSV without its index."""
    return write_atomic(path, lambda tmp: df.to_csv(tmp, index=False))
