"""Run every benchmark suite and write their figures to one JSON report.

Each ``benchmarks/bench_*.py`` module exposes ``run(quick: bool = False) -> dict``.
``make bench`` runs them all in full; ``--quick`` gives a smoke run;
``--only NAME`` picks suites. Figures land in ``OUT/results.json`` and are
printed as they arrive. ``--tune`` runs instead the tuning scripts
(``benchmarks/tune_NAME.py``, :data:`TUNING`; ``--only`` picks among them),
each printing the table its default came from; their rows land in
``OUT/tuning.json``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import sys
import time
from pathlib import Path

SUITES = [
    "expert",
    "generate",
    "world_model",
    "training",
    "plan_dictionary",
    "motion_dictionary",
    "signal_dictionary",
    "localisation",
    "qlearning",
    "agent",
    "evaluate",
]

#: Every default chosen by tuning has one of these (issue 15, item 5).
TUNING = ["qlearning", "signal", "agent", "localiser", "rl"]


def _machine() -> dict:
    import os

    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("out/bench"))
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--only", nargs="*", default=None)
    parser.add_argument("--tune", action="store_true", help="run the tuning scripts")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.tune:
        return _tune(args)
    report = {"machine": _machine(), "quick": args.quick, "suites": {}}
    failed = False
    for name in args.only or SUITES:
        try:
            module = importlib.import_module(f"benchmarks.bench_{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"benchmarks.bench_{name}":
                print(f"[bench] {name}: not present, skipped", flush=True)
                continue
            raise
        print(f"[bench] {name} ...", flush=True)
        t0 = time.perf_counter()
        try:
            figures = module.run(quick=args.quick)
        except Exception as exc:  # report and carry on with the other suites
            failed = True
            figures = {"error": f"{type(exc).__name__}: {exc}"}
        figures["_seconds"] = round(time.perf_counter() - t0, 2)
        report["suites"][name] = figures
        print(json.dumps({name: figures}, indent=2, default=str), flush=True)
        (args.out / "results.json").write_text(json.dumps(report, indent=2, default=str))
    print(f"[bench] report: {args.out / 'results.json'}")
    return 1 if failed else 0


def _tune(args: argparse.Namespace) -> int:
    # The tuning scripts, each in quick mode with --quick; rows to tuning.json.
    report = {"machine": _machine(), "quick": args.quick, "tuning": {}}
    for name in args.only or TUNING:
        if name not in TUNING:
            raise ValueError(f"--only: expected tuning scripts among {TUNING}; got {name!r}")
        print(f"[tune] {name} ...", flush=True)
        module = importlib.import_module(f"benchmarks.tune_{name}")
        rows = module.main(["--quick"] if args.quick else [])
        report["tuning"][name] = rows
        (args.out / "tuning.json").write_text(json.dumps(report, indent=2, default=str))
    print(f"[tune] report: {args.out / 'tuning.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
