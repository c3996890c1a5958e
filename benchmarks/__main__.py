"""Run every benchmark module (``bench_*.py``) with its default (short) settings.

``python -m benchmarks [NAME ...]`` runs only the named ones (e.g. ``rss planner``).
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    here = Path(__file__).parent
    names = [p.stem.removeprefix("bench_") for p in sorted(here.glob("bench_*.py"))]
    chosen = argv or names
    unknown = sorted(set(chosen) - set(names))
    if unknown:
        print(f"unknown benchmark(s): {', '.join(unknown)}; have: {', '.join(names)}", file=sys.stderr)
        return 2
    for name in chosen:
        print(f"\n## {name}\n", flush=True)
        mod = importlib.import_module(f"benchmarks.bench_{name}")
        rc = mod.main([])
        if rc:
            return int(rc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
