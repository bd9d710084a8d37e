"""`python -m bench`: run every benchmark script in bench/, one after another."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
SKIP = {"__init__", "__main__", "harness"}


def main() -> int:
    topics = sorted(p.stem for p in HERE.glob("*.py") if p.stem not in SKIP)
    wanted = sys.argv[1:] or topics
    for topic in wanted:
        print(f"\n=== bench.{topic} ===", flush=True)
        runpy.run_module(f"bench.{topic}", run_name="__main__")
    return 0


if __name__ == "__main__":
    sys.exit(main())
