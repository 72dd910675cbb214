"""Run every benchmark module and print a table, or one JSON object with ``--json``."""

from __future__ import annotations

import argparse
import importlib
import json
import os
import pkgutil
import sys
import time
from pathlib import Path

os.environ.setdefault("CI", "1")  # no Rerun analytics


def discover(only: list[str] | None) -> list:
    here = Path(__file__).parent
    names = sorted(m.name for m in pkgutil.iter_modules([str(here)]) if m.name.startswith("bench_"))
    if only:
        names = [n for n in names if any(key in n for key in only)]
    return [importlib.import_module(f"bench.{name}") for name in names]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    parser.add_argument("--json", action="store_true", help="print one JSON object of all figures")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    parser.add_argument("only", nargs="*", help="run only modules whose name contains one of these")
    args = parser.parse_args(argv)
    figures: dict[str, float] = {}
    if not args.json:
        print(
            f"{'figure':34s} {'value':>14s}  {'baseline':34s} {'value':>14s}  {'unit':14s} {'speed-up':>8s}", flush=True
        )
    for module in discover(args.only):
        name = module.__name__.rsplit(".", 1)[-1]
        start = time.perf_counter()
        if args.json:
            print(f"bench: {name} ...", file=sys.stderr, flush=True)
        measured = module.measure(quick=args.quick)
        figures.update(measured)
        if args.json:  # stdout stays one JSON object; each module's figures as it finishes on stderr
            done = ", ".join(f"{k} = {v:.4g}" for k, v in measured.items())
            print(f"bench: {name} done in {time.perf_counter() - start:.0f} s: {done}", file=sys.stderr, flush=True)
            continue
        for row in rows_of(module, measured):
            print(format_row(*row), flush=True)
    if args.json:
        print(json.dumps(figures, indent=2, sort_keys=True))
    return 0


def rows_of(module, measured: dict[str, float]) -> list[tuple]:
    """(name, value, baseline, baseline value, unit, ratio) for each figure the module measured."""
    rows = []
    for name, baseline, unit, better in module.FIGURES:
        if name not in measured:
            continue
        base = measured.get(baseline) if baseline else None
        ratio = None
        if base:
            ratio = (measured[name] / base) if better == "higher" else (base / measured[name])
        rows.append((name, measured[name], baseline, base, unit, ratio))
    return rows


def format_row(name, value, baseline, base, unit, ratio) -> str:
    b = f"{base:14.4g}" if base is not None else " " * 14
    r = f"{ratio:7.1f}x" if ratio is not None else ""
    return f"{name:34s} {value:14.4g}  {baseline or '':34s} {b}  {unit:14s} {r:>8s}"


if __name__ == "__main__":
    sys.exit(main())
