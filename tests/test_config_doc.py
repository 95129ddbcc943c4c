"""docs/config.md and the training help are generated from the code, and stay so.

A new or renamed key, a changed default or a new preset makes them stale: rerun `python -m unizero_mt.config_doc`.
"""
from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

from unizero_mt import config_doc
from unizero_mt.bench.__main__ import BENCHES, help_text
from unizero_mt.config import Config

ROOT = Path(__file__).resolve().parents[1]


def test_the_generated_files_are_up_to_date():
    stale = [p.relative_to(ROOT).as_posix() for p in config_doc.stale()]
    assert stale == [], f"{', '.join(stale)} out of date: run `python -m unizero_mt.config_doc` and commit the result"


def _leaf_keys(prefix: str, obj) -> list[str]:
    """Every dotted key under a config dataclass, nested ones (train.health.*) flattened."""
    keys = []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        keys += _leaf_keys(f"{prefix}.{f.name}", value) if dataclasses.is_dataclass(value) else [f"{prefix}.{f.name}"]
    return keys


def test_every_key_is_in_the_reference_with_its_default():
    doc = config_doc.render_doc()
    for part in dataclasses.fields(Config):
        for key in _leaf_keys(part.name, part.default_factory()):  # type: ignore[misc]
            assert f"| `{key}` | `" in doc, f"{key} is missing from docs/config.md"
    assert "| `train.lr` | `1e-4` | 1e-4 |" in doc and "| `train.reanalyze_freq` | `0.02 (1/50)` |" in doc
    assert "`group_kl`: KL(target" in doc  # enum members carry their comments
    assert all(key.count(".") == 1 for key in config_doc.PAPER)
    keys = {f"{p.name}.{f.name}" for p in dataclasses.fields(Config) for f in dataclasses.fields(p.default_factory())}
    assert set(config_doc.PAPER) <= keys, "PAPER names a key the config does not have"


def test_comments_above_on_and_below_a_key_describe_it():
    source = '''
class A:
    # Block above b,
    # two lines.
    b: int = 1  # b's own
    # continued in lower case
    # Block above c.
    c: int = 2
    d: int = 3
'''
    docs = config_doc.member_docs(source)["A"]
    assert docs == {"b": "b's own continued in lower case. Block above b, two lines.", "c": "Block above c.", "d": ""}


def test_train_help_says_what_the_presets_and_groups_are():
    done = subprocess.run([sys.executable, "-m", "unizero_mt.train", "--help"], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    text = done.stdout
    assert "== Presets (+experiment=NAME) ==" in text and "powered by Hydra" not in text
    for preset in sorted((ROOT / "conf" / "experiment").glob("*.yaml")):
        assert f"  {preset.stem} " in text, f"+experiment={preset.stem} is not described in --help"
    for group in set(config_doc.groups()) - {"experiment"}:
        assert f"  {group} " in text, f"config group {group} is not described in --help"
    assert "docs/config.md" in text and "tasks: acrobot_swingup" in text  # Hydra's own list of every option


def test_bench_help_lists_every_bench():
    text = help_text()
    for name in BENCHES:
        assert f"\n  {name} " in text and (ROOT / "unizero_mt" / "bench" / f"{name}.py").is_file()
    done = subprocess.run([sys.executable, "-m", "unizero_mt.bench", "--help"], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0 and done.stdout.strip() == text
