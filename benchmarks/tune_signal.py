"""Sweep the signal detector's persistence and false-alarm budget and print the table.

:class:`gdbn.models.signal.SignalDictionary` defaults to ``persistence=2``
(two consecutive steps above the threshold make a detection) and
``false_alarm_per_km=0.05`` (the calibration budget: half the 0.1 per km
requirement, so the 90 %-confidence calibration leaves room for held-out
variation). How they were first chosen is not recorded in the repository, so
this is a fresh sweep showing whether the defaults are still the choice: a
row is admissible when its false detections per km on held-out and on
jammer-free missions are both <= 0.1 and it misses no crossing; among those,
the smallest mean detection delay, then the fewest false detections, wins.

Tuning data (disjoint from every benchmark's and evaluation's data): datasets
generated with root seeds 500 101 (training and calibration), 500 202
(held-out with jammers) and 500 303 (jammer-free), N = 10, J = 3; the
benchmarks use roots 101/202/303, 3101/3202/3303, 1 000 001/2 000 002 and 0,
the evaluation scenario seeds 100 000+, 200 000+, 1 000 000+ and 2 000 000+
(inference/suites/*.toml). ``--quick`` uses 40/10/10 missions and three
rows, to check the script runs; the full sweep 300/100/100 missions.

Run ``python -m benchmarks.tune_signal [--quick]``.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import torch

from benchmarks.tune_table import mark_default, print_table, signature_defaults

SEEDS = {"train": 500_101, "heldout": 500_202, "jammer_free": 500_303}
PERSISTENCE = (1, 2, 3)
FALSE_ALARM_PER_KM = (0.02, 0.05, 0.1)


def _defaults() -> dict:
    from gdbn.models.signal import SignalDictionary

    return signature_defaults(SignalDictionary, ("persistence", "false_alarm_per_km"))


def _data(root: Path, quick: bool) -> dict:
    from gdbn.datasets.generate import generate_dataset
    from gdbn.datasets.storage import load_dataset

    sizes = {"train": 40, "heldout": 10, "jammer_free": 10} if quick else {
        "train": 300, "heldout": 100, "jammer_free": 100}
    out = {}
    for name, k in sizes.items():
        path = generate_dataset(root / name, missions=k, regions=10,
                                jammers=0 if name == "jammer_free" else 3,
                                seed=SEEDS[name], workers=2, progress=False)
        out[name] = load_dataset(path, verify=False)
    return out


def score(data: dict, persistence: int, false_alarm_per_km: float) -> dict:
    """Fit, calibrate and evaluate one setting on the tuning data."""
    from gdbn.models.signal import SignalDictionary

    sig = SignalDictionary(persistence=persistence, false_alarm_per_km=false_alarm_per_km,
                           random_state=0).fit_dataset(data["train"])
    h = sig.evaluate(data["heldout"])
    jf = sig.evaluate(data["jammer_free"])
    row = {
        "persistence": persistence,
        "false_alarm_per_km": false_alarm_per_km,
        "auc_h1_legs": h["auc_h1_legs"],
        "delay_mean_steps": h["delay_mean_steps"],
        "delay_max_steps": h["delay_max_steps"],
        "missed_crossings": h["missed_crossings"],
        "false_per_km_heldout": h["false_detections_per_km"],
        "false_per_km_jammer_free": jf["false_detections_per_km"],
    }
    row["admissible"] = (max(row["false_per_km_heldout"], row["false_per_km_jammer_free"]) <= 0.1
                         and row["missed_crossings"] == 0)
    return row


def main(argv: list[str] | None = None) -> list[dict]:
    """Run the sweep and print its table, best first; return the rows."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    d = _defaults()
    grid = [(p, f) for p in PERSISTENCE for f in FALSE_ALARM_PER_KM]
    if args.quick:
        grid = [(p, d["false_alarm_per_km"]) for p in PERSISTENCE]
    with tempfile.TemporaryDirectory(prefix="tune_signal_") as tmp:
        data = _data(Path(tmp), args.quick)
        rows = [score(data, p, f) for p, f in grid]
    rows.sort(key=lambda r: (not r["admissible"], r["delay_mean_steps"],
                             r["false_per_km_heldout"] + r["false_per_km_jammer_free"]))
    mark_default(rows, lambda r: r["persistence"] == d["persistence"]
                 and r["false_alarm_per_km"] == d["false_alarm_per_km"])
    print_table(f"Signal detector sweep (seeds {SEEDS}); best first", rows,
                ["default", "persistence", "false_alarm_per_km", "admissible", "auc_h1_legs",
                 "delay_mean_steps", "delay_max_steps", "missed_crossings",
                 "false_per_km_heldout", "false_per_km_jammer_free"])
    return rows


if __name__ == "__main__":
    main()
