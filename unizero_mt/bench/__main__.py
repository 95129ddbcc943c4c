"""Dispatch `python -m unizero_mt.bench <name> [args]` to ``unizero_mt.bench.<name>.main``."""
from __future__ import annotations

import ast
import importlib
import sys
import textwrap
from pathlib import Path

from unizero_mt.extras import exit_on_missing_extra

BENCHES = ("envs", "dmc", "model", "search", "collect", "train", "gpu", "visual_match")
USAGE = f"usage: python -m unizero_mt.bench {{{','.join(BENCHES)}}} [options]"


def summary(name: str) -> str:
    """The first paragraph of a bench's module docstring, read without importing it (torch, envs)."""
    source = (Path(__file__).parent / f"{name}.py").read_text()
    doc = ast.get_docstring(ast.parse(source)) or ""
    return " ".join(doc.split("\n\n")[0].split()).replace("``", "")


def help_text() -> str:
    lines = [USAGE, "", "Each bench prints its numbers; `python -m unizero_mt.bench NAME --help` shows its options.",
             "Measured results, each with its machine: docs/benchmarks.md.", "", "benches:"]
    wrap = textwrap.TextWrapper(width=110, subsequent_indent=" " * 16, break_on_hyphens=False)
    lines += [wrap.fill(f"  {name:<13} {summary(name)}") for name in BENCHES]
    return "\n".join(lines)


def main() -> None:
    if len(sys.argv) >= 2 and sys.argv[1] in ("-h", "--help"):
        print(help_text())
        sys.exit(0)
    if len(sys.argv) < 2 or sys.argv[1] not in BENCHES:
        print(f"{USAGE}\n(python -m unizero_mt.bench --help lists them)", file=sys.stderr)
        sys.exit(2)
    name = sys.argv.pop(1)
    sys.argv[0] = f"unizero_mt.bench {name}"
    with exit_on_missing_extra():  # a bench of MinAtar or DMControl without its extra: one line, exit 2
        importlib.import_module(f"unizero_mt.bench.{name}").main()


if __name__ == "__main__":
    main()
