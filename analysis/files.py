"""Writing analysis tables so a reader never sees a half-written file."""
from __future__ import annotations

import os
from pathlib import Path

import pandas as pd


def write_csv_atomic(df: pd.DataFrame, path: str | Path) -> Path:
    """`df` as CSV without its index, via a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        df.to_csv(tmp, index=False)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
