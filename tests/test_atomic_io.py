"""Atomic writes: a reader sees the old file or the new one, never a part, and no temp file is left."""
from __future__ import annotations

import json
import os
from pathlib import Path

import pandas as pd
import pytest

from unizero_mt.atomic_io import write_csv_atomic, write_json_atomic, write_text_atomic


def test_csv_tables_are_replaced_atomically(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = write_csv_atomic(pd.DataFrame({"a": [1, 2]}), tmp_path / "table.csv")
    assert path == tmp_path / "table.csv" and pd.read_csv(path)["a"].tolist() == [1, 2]
    renames = []

    def interrupted(src: str | Path, dst: str | Path) -> None:
        renames.append((Path(src), Path(dst)))
        raise OSError("interrupted")

    monkeypatch.setattr(os, "replace", interrupted)
    with pytest.raises(OSError, match="interrupted"):
        write_csv_atomic(pd.DataFrame({"a": [3]}), path)
    assert renames[0][0].parent == tmp_path and renames[0][1] == path  # a temp file beside the table
    assert pd.read_csv(path)["a"].tolist() == [1, 2]  # the old table is untouched
    assert [p.name for p in tmp_path.iterdir()] == ["table.csv"]  # and the temp file is gone


def test_text_and_json_are_fsynced_before_the_rename(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    events = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: (events.append("fsync"), real_fsync(fd)))
    monkeypatch.setattr(os, "replace", lambda a, b: (events.append("replace"), real_replace(a, b)))
    write_json_atomic(tmp_path / "sub" / "run.json", {"status": "done", "steps": 3})
    write_text_atomic(tmp_path / "latest", "step_000000003")
    assert events == ["fsync", "replace", "fsync", "replace"]
    assert json.loads((tmp_path / "sub" / "run.json").read_text()) == {"status": "done", "steps": 3}
    assert (tmp_path / "latest").read_text() == "step_000000003"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest", "sub"]
