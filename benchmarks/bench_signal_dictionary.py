"""Dictionary 3 (SignalDictionary): fit time, detection accuracy and detector speed.

Generates its own datasets under a temporary directory with disjoint seeds -
a training set (K = 1000 missions, N = 10, J = 3; K = 60 with ``quick``), a
held-out set with jammers and a held-out jammer-free set - fits the
dictionary (which holds out 20% of the training missions to calibrate the
detection threshold for 0.05 false detections per km) and reports:

- ``fit``: ``fit_dataset`` wall time (``total_s``; ``gdbn_s`` without the
  calibration), training steps, letters per kind, the calibration record;
- ``heldout``: :meth:`SignalDictionary.evaluate` on the held-out missions -
  ``auc_h1_legs`` (per-step AUC of ``A_t^sig`` against the true ``jammed``
  label on the legs the H1 expert evades, both hypotheses' steps), detection
  delays (steps after the first jammed step of a crossing) and false
  detections per km on the held-out H1 (jammer-free) flights;
- ``jammer_free``: false detections per km on the jammer-free missions
  (both hypotheses: the same tours, no jammer);
- ``speed``: microseconds per ``SignalDetector.step`` and per step of
  ``step_block`` (blocks of 100), and for comparison the framework's Markov
  jump particle filter step at 1000 and 100 particles on the same GDBN;
- ``enumeration``: seconds of ``TraceEnum_ELBO`` and of ``infer_discrete``
  (MAP) enumerating ``J_t`` and the letters of a 200-step trace of the model;
- ``trivial_baseline``: the same figures (AUC on the H1 legs, delays, false
  detections per km on the held-out and the jammer-free missions) for a
  plain SINR threshold detector: score ``-Gamma_t`` alone, the same
  persistence rule, its threshold calibrated with the same
  :func:`~gdbn.models.signal.calibration.calibrate_threshold` on the same
  held-out jammer-free calibration streams to the same false-alarm rate;
- ``targets``: the done-when figures (AUC >= 0.99, fit <= 15 s at K = 1000,
  false detections <= 0.1 per km, detector step well under 0.5 ms).

Run ``python -m benchmarks.bench_signal_dictionary [--quick]``; it prints JSON.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch

REGIONS, JAMMERS, WORKERS = 10, 3, 2
SEEDS = {"train": 3101, "heldout": 3202, "jammer_free": 3303}


def _generate(root: Path, name: str, missions: int, jammers: int) -> Path:
    from gdbn.datasets.generate import generate_dataset

    out = root / name
    generate_dataset(
        out,
        missions=missions,
        regions=REGIONS,
        jammers=jammers,
        seed=SEEDS[name],
        workers=WORKERS,
        progress=False,
    )
    return out


def _per_step_us(fn, n: int) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) / n * 1e6


def _enumeration(signal, T: int = 200) -> dict:
    # Pyro's exact enumeration of J_t and the letters of a T-step trace of the
    # model (x_t and z_t observed), as tests/test_signal_dictionary_pyro.py runs it.
    from pyro import poutine
    from pyro.infer import TraceEnum_ELBO, config_enumerate, infer_discrete

    s = signal.generate(T, seed=0)
    model = config_enumerate(lambda: signal.model(T, s["z"], data={"x": s["x"]}), "parallel")
    t0 = time.perf_counter()
    loss = TraceEnum_ELBO(max_plate_nesting=0).loss(model, lambda: None)
    t1 = time.perf_counter()
    trace = poutine.trace(infer_discrete(model, first_available_dim=-1, temperature=0)).get_trace()
    t2 = time.perf_counter()
    J = torch.stack([trace.nodes[f"J_{t}"]["value"] for t in range(T)])
    return {
        "steps": T,
        "trace_enum_loss_s": round(t1 - t0, 2),
        "infer_discrete_map_s": round(t2 - t1, 2),
        "log_evidence": float(-loss),
        "map_J_agreement": float((J == s["J"]).double().mean()),
    }


def _persistence_rule(score: np.ndarray, threshold: float, k: int) -> tuple:
    # The detector's rule on one padded batch: detected at t iff the last k
    # valid scores all exceed the threshold; an onset is a rise of it. NaN
    # steps (dropouts, padding) are skipped, as the detector and the
    # calibration skip them: a dropout inside a detection starts no new one.
    detected = np.zeros(score.shape, dtype=bool)
    onset = np.zeros(score.shape, dtype=bool)
    for i, row in enumerate(score):
        valid = np.flatnonzero(np.isfinite(row))
        above = row[valid] > threshold
        run = np.zeros(len(valid), dtype=np.int64)
        for t, a in enumerate(above):
            run[t] = run[t - 1] + 1 if a and t else int(a)
        det = run >= k
        detected[i, valid] = det
        onset[i, valid] = det & ~np.concatenate([[False], det[:-1]])
    return detected, onset


def _streams(dataset, mission_ids=None) -> tuple:
    # Every (mission, hypothesis) stream's SINR and jammed labels, in order.
    cols = ["mission_id", "hypothesis", "sinr_db", "jammed"]
    steps = dataset.steps(columns=cols)
    c = {k: steps.column(k).to_numpy() for k in cols}
    key = c["mission_id"].astype(np.int64) * 2 + c["hypothesis"].astype(np.int64)
    if mission_ids is not None:
        keep = np.isin(c["mission_id"].astype(np.int64), np.asarray(mission_ids, np.int64))
        c, key = {k: v[keep] for k, v in c.items()}, key[keep]
    cuts = np.flatnonzero(np.diff(key)) + 1
    return (np.split(c["sinr_db"].astype(np.float64), cuts),
            np.split(c["jammed"].astype(bool), cuts))


def sinr_threshold_baseline(signal, train, heldout, free) -> dict:
    """The trivial detector: a threshold on ``-Gamma_t``, calibrated as the dictionary's.

    Parameters
    ----------
    signal : SignalDictionary
        Fitted; gives the calibration missions, persistence, false-alarm rate
        and step length, so the baseline is calibrated on the very streams
        the dictionary's threshold was.
    train, heldout, free : gdbn.datasets.storage.Dataset

    Returns
    -------
    dict
        ``threshold_db`` (detect when ``Gamma_t`` stays below it), the
        calibration record, ``heldout`` (AUC, delays, false detections) and
        ``jammer_free`` (false detections per km), and a one-line ``how``.
    """
    from gdbn.models.signal.calibration import calibrate_threshold
    from gdbn.models.signal.evaluation import _crossings, _on_h1_legs, auc, pad_streams

    sinr, jammed = _streams(train, signal.calibration_missions_)
    nominal = [-s for s, j in zip(sinr, jammed, strict=True) if not j.any()]
    km = sum(len(s) for s in nominal) * signal.step_m_ / 1000.0
    calib = calibrate_threshold(
        pad_streams(nominal), int(signal.persistence), signal.false_alarm_per_km, km
    )
    thr = calib["threshold"]

    def measure(dataset) -> dict:
        # The same definitions as SignalDictionary.evaluate (its private
        # helpers, so the baseline's figures cannot drift from the dictionary's).
        cols = ["mission_id", "hypothesis", "leg", "leg_jammer"]
        steps = dataset.steps(columns=cols)
        c = {k: steps.column(k).to_numpy().astype(np.int64) for k in cols}
        on_leg = _on_h1_legs(c["mission_id"], c["hypothesis"], c["leg"], c["leg_jammer"])
        s, j = _streams(dataset)
        score = pad_streams([-x for x in s])
        detected, onset = _persistence_rule(score, thr, int(signal.persistence))
        flat = np.concatenate([-x for x in s])
        lab = np.concatenate(j)
        block = SimpleNamespace(detected=detected, onset=onset)
        return {"auc_h1_legs": auc(flat[on_leg], lab[on_leg]), "auc_all_steps": auc(flat, lab),
                **_crossings(block, j, signal.step_m_)}

    h, jf = measure(heldout), measure(free)
    return {
        "how": "threshold on -Gamma_t alone (no learned term), same persistence, calibrated "
        "on the same held-out jammer-free streams to the same false-alarm rate",
        "threshold_db": -thr,
        "calibration": calib,
        "heldout": h,
        "jammer_free": {k: jf[k] for k in ("jammer_free_km", "false_detections",
                                           "false_detections_per_km")},
    }


def run(quick: bool = False) -> dict:
    torch.set_num_threads(1)
    from gdbn.datasets.storage import load_dataset
    from gdbn.models.signal import KIND_NAMES, SignalDictionary

    k_train, k_test = (60, 20) if quick else (1000, 100)
    out: dict = {"k_train": k_train, "k_test": k_test}
    with tempfile.TemporaryDirectory(prefix="bench_signal_") as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        train = load_dataset(_generate(root, "train", k_train, JAMMERS), verify=False)
        heldout = load_dataset(_generate(root, "heldout", k_test, JAMMERS), verify=False)
        free = load_dataset(_generate(root, "jammer_free", k_test, 0), verify=False)
        out["generate_s"] = round(time.perf_counter() - t0, 2)

        t0 = time.perf_counter()
        signal = SignalDictionary(random_state=0).fit_dataset(train)
        total = time.perf_counter() - t0
        g = signal.gdbn_
        out["fit"] = {
            "total_s": round(total, 3),
            "gdbn_s": round(signal.fit_seconds_, 3),
            "training_steps": int(g.letter_counts_.sum()),
            "letters": {
                name: int((g.letter_kinds_ == k).sum()) for k, name in enumerate(KIND_NAMES)
            },
            "jammer_transition": g.jammer_transition_.tolist(),
            "threshold": signal.threshold_,
            "calibration": signal.calibration_,
        }
        # Determinism: a second fit gives the same arrays bit for bit.
        twin = SignalDictionary(random_state=0).fit_dataset(train)
        a, b = signal.state_dict()[0], twin.state_dict()[0]
        out["fit"]["deterministic"] = all(torch.equal(a[k], b[k]) for k in a)

        t0 = time.perf_counter()
        out["heldout"] = signal.evaluate(heldout)
        out["heldout"]["evaluate_s"] = round(time.perf_counter() - t0, 2)
        jf = signal.evaluate(free)
        out["jammer_free"] = {
            k: jf[k] for k in ("missions", "jammer_free_km", "false_detections")
        } | {"false_detections_per_km": jf["false_detections_per_km"]}

        out["trivial_baseline"] = sinr_threshold_baseline(signal, train, heldout, free)

        # Speed on a held-out stream that crosses jammers.
        steps = heldout.steps(columns=["mission_id", "hypothesis", "sinr_db"], hypothesis=0)
        sinr = steps.column("sinr_db").to_numpy().astype(np.float64)[:20000]
        det = signal.detector()
        det.step_block(sinr[:200])
        det.reset()
        step_us = _per_step_us(lambda: [det.step(v) for v in sinr], len(sinr))
        det.reset()
        block_us = _per_step_us(
            lambda: [det.step_block(sinr[i : i + 100]) for i in range(0, len(sinr), 100)],
            len(sinr),
        )
        z = torch.from_numpy(np.stack([sinr[:300], np.diff(sinr[:301])], -1))
        speed = {"detector_step_us": round(step_us, 1), "detector_block100_us": round(block_us, 1)}
        for n in (1000, 100):
            mjpf = g.make_filter(n_particles=n, continuous_abnormalities=False)
            gen = torch.Generator().manual_seed(0)
            state = mjpf.init(generator=gen)

            def loop(state=state, mjpf=mjpf, gen=gen):
                for zt in z:
                    state, _ = mjpf.step(state, zt, generator=gen)

            speed[f"mjpf_{n}_particles_step_us"] = round(_per_step_us(loop, len(z)), 1)
        out["speed"] = speed
        out["enumeration"] = _enumeration(signal)

    h = out["heldout"]
    out["targets"] = {
        "auc_h1_legs>=0.99": h["auc_h1_legs"] >= 0.99,
        "fit_total_s<=15_at_k1000": (not quick) and out["fit"]["total_s"] <= 15.0,
        "false_detections_per_km<=0.1": max(
            h["false_detections_per_km"], out["jammer_free"]["false_detections_per_km"]
        )
        <= 0.1,
        "detector_step_us<=100": speed["detector_step_us"] <= 100.0,
        "delay_max_steps<=2": h["delay_max_steps"] <= 2,
    }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    print(json.dumps(run(quick=args.quick), indent=2, default=str))


if __name__ == "__main__":
    main()
