"""Benchmark of Dictionary 1 (the plan dictionary): held-out plan scoring and fit time.

Generates a training and a held-out dataset (disjoint seeds), fits
:class:`gdbn.models.plan.PlanDictionary` on the training missions and
reports, on the held-out missions:

- ``expert_vs_random``: for each mission, the fraction of random permutations
  of the same regions that the dictionary scores as more abnormal than the
  expert's own tour; the mean, the minimum and the fraction of missions where
  it is at least 95 % (the acceptance figure);
- ``spearman``: Spearman correlation between ``A(w)`` and tour length over
  random permutations, 2-opt neighbours of the expert and model samples;
- ``argmin_ratio``: length of ``argmin A`` over model samples plus the
  expert's tour and its 2-opt neighbours, over the expert's (2-opt) length;
  ``argmin_ratio_no_expert``: the same without the expert's own tour;
- ``select_ratio``: length ratio of :meth:`PlanDictionary.select_plan`
  (32 samples, then descent on ``A`` from the 3 best, at most 30 rounds),
  with the number of candidates scored;
- ``sample_ratio``: mean length ratio of single model samples;
- ``learned_terms_only``: the expert-vs-random and Spearman figures of the
  letter and cost layers alone (``A`` without ``cost_weight_ * z_T``);
- ``jammer_aware``: with ``edge_extra_cost`` set to the true jammers'
  expected interference of every straight leg (``lambda_2 / lambda_1`` times
  the interference, what a perfect jammer estimate would give the agent),
  the eq. (7) H1 cost of the selected order over that of the expert's
  interference-aware H1 tour, and the same ratio for the expert's H0 order
  (what ignoring the jammers costs);
- ``trivial_baseline``: the same figures for a length-only score (the
  candidate's total length, no learned term) on the same candidates of the
  same missions: the fraction of random permutations longer than the
  expert's tour (and the missions where it is at least 95 %), and the length
  ratio of the shortest candidate of the same pool, with and without the
  expert's own tour;
- the same figures on held-out missions with twice as many regions
  (``held_out_2n``: the leg features are meant to transfer to region sets of
  any size);
- timing of fit, of scoring 200 candidates of N = 30 and of drawing 16
  orders of N = 30 from the Pyro model (``sample_16x31_ms``: the base's
  ``GDBN.model`` running the plan's level hooks), best of 20 runs each.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from scipy.stats import spearmanr

from gdbn.datasets.generate import generate_dataset
from gdbn.datasets.storage import load_dataset
from gdbn.datasets.tour import distance_matrix, tour_cost
from gdbn.models.plan import PlanDictionary, expert_plans, two_opt_neighbours


def _lengths(points, orders):
    D = distance_matrix(points)
    o = np.asarray(orders)
    return D[o, np.roll(o, -1, axis=1)].sum(1)


def _learned(plan, points, orders):
    # A without the cumulative-cost term: what the letter and cost layers alone say.
    t = plan.abnormality_terms(points, orders)
    return (t["letter"] + t["cost"]).numpy()


def evaluate(plan: PlanDictionary, plans, *, n_random=200, n_samples=32, seed=0, rounds=30):
    rng = np.random.default_rng(seed)
    beats, rho, arg, arg_ne, sel, sel_n, samp = [], [], [], [], [], [], []
    beats_learned, rho_learned = [], []
    beats_len, arg_len, arg_ne_len = [], [], []
    for k, (P, o) in enumerate(plans):
        M = len(o)
        L0 = tour_cost(o, distance_matrix(P))
        rand = np.stack([np.r_[0, rng.permutation(np.arange(1, M))] for _ in range(n_random)])
        a_exp = float(plan.abnormality(P, o)[0])
        a_rand = plan.abnormality(P, rand).numpy()
        beats.append(float((a_rand > a_exp).mean()))
        beats_len.append(float((_lengths(P, rand) > L0).mean()))
        learned = _learned(plan, P, np.concatenate([o[None], rand]))
        beats_learned.append(float((learned[1:] > learned[0]).mean()))
        nb = two_opt_neighbours(o).numpy()
        samples = plan.sample_orders(P, n_samples, seed=seed + k).numpy()
        cands = np.concatenate([rand[:50], nb, samples])
        a = plan.abnormality(P, cands).numpy()
        rho.append(float(spearmanr(a, _lengths(P, cands)).statistic))
        rho_learned.append(float(spearmanr(_learned(plan, P, cands), _lengths(P, cands)).statistic))
        pool = np.concatenate([o[None], nb, samples])
        a_pool = plan.abnormality(P, pool).numpy()
        lp = _lengths(P, pool)
        arg.append(lp[np.argmin(a_pool)] / L0)
        arg_ne.append(lp[1:][np.argmin(a_pool[1:])] / L0)
        arg_len.append(lp.min() / L0)
        arg_ne_len.append(lp[1:].min() / L0)
        samp.append(float(np.mean(_lengths(P, samples) / L0)))
        s = plan.select_plan(P, n_samples=n_samples, max_rounds=rounds, seed=seed + k)
        sel.append(tour_cost(s.order.numpy(), distance_matrix(P)) / L0)
        sel_n.append(s.n_scored)
    beats, beats_len = np.array(beats), np.array(beats_len)
    return {
        "missions": len(plans),
        "expert_vs_random": {
            "mean_fraction_beaten": float(beats.mean()),
            "min_fraction_beaten": float(beats.min()),
            "missions_at_least_95pct": float((beats >= 0.95).mean()),
        },
        "learned_terms_only": {
            "mean_fraction_beaten": float(np.mean(beats_learned)),
            "min_fraction_beaten": float(np.min(beats_learned)),
            "spearman_mean": float(np.mean(rho_learned)),
        },
        "spearman_mean": float(np.mean(rho)),
        "spearman_min": float(np.min(rho)),
        "argmin_ratio_mean": float(np.mean(arg)),
        "argmin_ratio_max": float(np.max(arg)),
        "argmin_ratio_no_expert_mean": float(np.mean(arg_ne)),
        "argmin_ratio_no_expert_max": float(np.max(arg_ne)),
        "select_ratio_mean": float(np.mean(sel)),
        "select_ratio_max": float(np.max(sel)),
        "select_candidates_scored_mean": float(np.mean(sel_n)),
        "sample_ratio_mean": float(np.mean(samp)),
        "trivial_baseline": {
            "how": "length-only score: a candidate's total length, no learned term, on the "
            "same candidates of the same missions",
            "mean_fraction_beaten": float(beats_len.mean()),
            "min_fraction_beaten": float(beats_len.min()),
            "missions_at_least_95pct": float((beats_len >= 0.95).mean()),
            "argmin_ratio_mean": float(np.mean(arg_len)),
            "argmin_ratio_max": float(np.max(arg_len)),
            "argmin_ratio_no_expert_mean": float(np.mean(arg_ne_len)),
            "argmin_ratio_no_expert_max": float(np.max(arg_ne_len)),
        },
    }


def jammer_aware(plan: PlanDictionary, dataset, n_missions=50, seed=0):
    from gdbn.datasets.expert import ExpertPlanner
    from gdbn.datasets.scenario import parse_scenario

    table = dataset.missions(columns=["scenario_json", "h0_order", "h1_tour", "n_jammers"])
    chosen, h0 = [], []
    for k, row in enumerate(table.to_pylist()[:n_missions]):
        if row["n_jammers"] == 0:
            continue
        expert = ExpertPlanner(parse_scenario(json.loads(row["scenario_json"])))
        lam = expert.lambda_distance
        dist = expert.edge_costs(0)
        cost1 = expert.edge_costs(1)
        live = np.sort(np.asarray(row["h0_order"]))
        relabel = np.full(len(dist), -1)
        relabel[live] = np.arange(len(live))
        sub = np.ix_(live, live)
        extra = np.clip((cost1 - lam * dist) / lam, 0.0, None)[sub]
        P = expert.nodes_xy[live]
        s = plan.select_plan(P, n_samples=32, max_rounds=30, edge_extra_cost=extra, seed=seed + k)
        ref = tour_cost(relabel[np.asarray(row["h1_tour"])], cost1[sub])
        chosen.append(tour_cost(s.order.numpy(), cost1[sub]) / ref)
        h0.append(tour_cost(relabel[np.asarray(row["h0_order"])], cost1[sub]) / ref)
    return {
        "missions": len(chosen),
        "selected_h1_cost_ratio_mean": float(np.mean(chosen)),
        "selected_h1_cost_ratio_max": float(np.max(chosen)),
        "h0_order_h1_cost_ratio_mean": float(np.mean(h0)),
        "h0_order_h1_cost_ratio_max": float(np.max(h0)),
    }


def scoring_time_ms(plan: PlanDictionary, n_nodes=31, n_candidates=200, repeats=20):
    rng = np.random.default_rng(0)
    P = rng.uniform(0, 1000, size=(n_nodes, 2))
    W = np.stack([np.r_[0, rng.permutation(np.arange(1, n_nodes))] for _ in range(n_candidates)])
    plan.abnormality(P, W)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        plan.abnormality(P, W)
        best = min(best, time.perf_counter() - t0)
    return 1000 * best


def sampling_time_ms(plan: PlanDictionary, n_nodes=31, n_samples=16, repeats=20):
    P = np.random.default_rng(0).uniform(0, 1000, size=(n_nodes, 2))
    plan.sample_orders(P, n_samples, seed=0, prefix=[0, 1, 2])
    best = float("inf")
    for r in range(repeats):
        t0 = time.perf_counter()
        plan.sample_orders(P, n_samples, seed=r, prefix=[0, 1, 2])
        best = min(best, time.perf_counter() - t0)
    return 1000 * best


def run(quick: bool = False) -> dict:
    torch.set_num_threads(1)
    n_train, n_test = (150, 50) if quick else (1000, 100)
    with tempfile.TemporaryDirectory() as tmp:
        train_dir, test_dir = Path(tmp) / "train", Path(tmp) / "test"
        t0 = time.perf_counter()
        generate_dataset(
            train_dir, missions=n_train, regions=10, jammers=3, seed=101, workers=2, progress=False
        )
        generate_dataset(
            test_dir, missions=n_test, regions=10, jammers=3, seed=202, workers=2, progress=False
        )
        generate_dataset(
            Path(tmp) / "test_2n",
            missions=30 if quick else 50,
            regions=20,
            jammers=3,
            seed=303,
            workers=2,
            progress=False,
        )
        gen_s = time.perf_counter() - t0
        train, test = load_dataset(train_dir), load_dataset(test_dir)
        t0 = time.perf_counter()
        plan = PlanDictionary(random_state=0).fit_dataset(train)
        fit_s = time.perf_counter() - t0
        held_out = expert_plans(test)
        t0 = time.perf_counter()
        result = evaluate(plan, held_out)
        result["jammer_aware"] = jammer_aware(plan, test)
        result_2n = evaluate(plan, expert_plans(load_dataset(Path(tmp) / "test_2n")))
        eval_s = time.perf_counter() - t0
    return {
        "benchmark": "plan_dictionary",
        "quick": quick,
        "train_missions": n_train,
        "regions": 10,
        "n_letters": plan.n_letters_,
        "cost_weight": plan.cost_weight_,
        "fit_s": round(fit_s, 3),
        "generate_s": round(gen_s, 1),
        "eval_s": round(eval_s, 1),
        "score_200x31_ms": round(scoring_time_ms(plan), 2),
        "sample_16x31_ms": round(sampling_time_ms(plan), 2),
        "held_out": result,
        # The headline (held-out missions where the expert beats >= 95 % of
        # random permutations) beside its length-only baseline, at top level.
        "trivial_baseline": {
            "how": result["trivial_baseline"]["how"],
            "missions_at_least_95pct": result["trivial_baseline"]["missions_at_least_95pct"],
            "dictionary_missions_at_least_95pct": result["expert_vs_random"][
                "missions_at_least_95pct"
            ],
        },
        "held_out_2n": result_2n,
    }


if __name__ == "__main__":
    print(json.dumps(run(quick="--quick" in sys.argv[1:]), indent=2))
