"""Dispatch `python -m unizero_mt.bench <name> [args]` to ``unizero_mt.bench.<name>.main``."""
from __future__ import annotations

import importlib
import sys

BENCHES = ("envs", "dmc", "model", "search", "collect", "train", "gpu", "visual_match")


def main() -> None:
    if len(sys.argv) < 2 or sys.argv[1] not in BENCHES:
        print(f"usage: python -m unizero_mt.bench {{{','.join(BENCHES)}}} [options]", file=sys.stderr)
        sys.exit(2)
    name = sys.argv.pop(1)
    sys.argv[0] = f"unizero_mt.bench {name}"
    importlib.import_module(f"unizero_mt.bench.{name}").main()


if __name__ == "__main__":
    main()
