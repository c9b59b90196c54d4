"""Look inside a trained world model: its summary and pictures of its vocabularies.

This module owns what ``gdbn inspect MODEL`` shows of a model bundle written
by ``gdbn train``: :func:`summarise_model` (and :func:`inspect_model`, which
loads the bundle first) gathers the training data summary the bundle records,
the vocabulary sizes of the three dictionaries, the motion tokens
``(radius_m, power_w)``, the signal detector's threshold and calibration and
the plan's cost weight into one strict-JSON dict; :func:`format_summary`
renders it as text; :func:`plot_model` draws the learned vocabularies (signal
letters in ``[Gamma, dGamma]``, motion words around their jammer, plan-letter
transition graph) as PNGs, each written atomically. It reads the dictionaries
only through their fitted attributes and public accessors. See
``docs/design.md``, "Architecture" and "State dicts".
"""

from __future__ import annotations

import contextlib
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "PLOT_NAMES",
    "check_plot_dir",
    "format_summary",
    "inspect_model",
    "plot_model",
    "summarise_model",
]

#: File names :func:`plot_model` writes, in order.
PLOT_NAMES = ("signal_letters.png", "motion_words.png", "plan_graph.png")
# One colour per signal-letter kind (KIND_NAMES order: nominal, entry, jammed, exit).
_KIND_COLOURS = ("tab:blue", "tab:orange", "tab:red", "tab:green")
_DPI = 110
# Training keys the text shows on their own lines; any other recorded key follows them.
_SHOWN = ("dataset", "dataset_manifest_sha256", "missions", "dataset_config", "random_state",
          "options", "fit_seconds")


def _plain(value: Any) -> Any:
    """Turn tensors, arrays and NumPy scalars into JSON types; non-finite floats into None."""
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):
        value = value.tolist()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _training_summary(model: Any) -> dict[str, Any]:
    training = model.training_
    if not isinstance(training, dict):
        raise ValueError(f"training: expected a dict, got {type(training).__name__}")
    for key in ("dataset_config", "options", "fit_seconds"):
        if not isinstance(training.get(key, {}), dict):
            raise ValueError(
                f"training.{key}: expected a dict, got {type(training[key]).__name__}"
            )
    config = training.get("dataset_config", {})
    known = {
        "dataset": training.get("dataset"),
        "dataset_manifest_sha256": training.get("dataset_manifest_sha256"),
        "missions": config.get("missions"),
        "dataset_config": config,
        "random_state": training.get("random_state", model.random_state),
        "options": training.get("options", {}),
        "fit_seconds": training.get("fit_seconds", {}),
    }
    # what later bundles record beside these (the world, the training config) is shown as is
    return {**known, **{k: v for k, v in training.items() if k not in known}}


def _plan_summary(plan: Any) -> dict[str, Any]:
    mean, std = plan.reference_cost_
    return {
        "n_letters": int(plan.n_letters_),
        "n_transitions": plan.table_.to_networkx().number_of_edges(),
        "n_missions": int(plan.n_missions_),
        "cost_weight": float(plan.cost_weight_),
        "calibration": dict(plan.calibration_),
        "reference_cost": {"mean": float(mean), "std": float(std)},
    }


def _motion_summary(motion: Any) -> dict[str, Any]:
    tokens = []
    for j, (radius, power) in enumerate(motion.tokens):
        tokens.append({
            "token": j,
            "radius_m": radius,
            "power_w": power,
            "legs": int(motion.token_counts_[j]),
            "prior": float(motion.token_probs_[j]),
            "words": len(motion.words_of(j)),
        })
    return {
        "n_tokens": motion.n_tokens,
        "n_words": motion.n_words,
        "n_letters": motion.n_letters,
        "tokens": tokens,
        "legs": dict(motion.n_legs_),
    }


def _signal_summary(signal: Any) -> dict[str, Any]:
    from gdbn.models.signal.features import KIND_NAMES

    kinds = np.asarray(signal.letter_kinds_)
    return {
        "n_letters": int(kinds.shape[0]),
        "letters_per_kind": {name: int((kinds == k).sum()) for k, name in enumerate(KIND_NAMES)},
        "threshold": float(signal.threshold_),
        "persistence": int(signal.persistence),
        "false_alarm_per_km": float(signal.false_alarm_per_km),
        "sinr_noise_db": float(signal.sinr_noise_db_),
        "calibration": dict(signal.calibration_),
    }


def _world_summary(model: Any) -> dict[str, Any]:
    # The world the model was trained in (a dataset without one: the paper's).
    from gdbn.datasets.world_check import trained_world

    world = trained_world(model.training_.get("dataset_config", {}).get("world"))
    data = world.to_dict()
    return {
        "paper": world.is_paper_world(),
        "channel": data["channel"],
        "jammers": data["jammers"],
        "targets": data["targets"],
        "uav_altitude_m": data["uav"]["altitude_m"],
        "base_station": data["base_station"],
    }


def _format_world(w: dict[str, Any]) -> list[str]:
    ch, jam, tg = w["channel"], w["jammers"], w["targets"]
    return [
        f"world ({'the paper' if w['paper'] else 'from a world file'}; docs/design.md, Worlds)",
        f"  channel            jamming {ch['jamming']}, noise {_fmt(ch['noise_power_dbm'])} dBm, "
        f"Gamma_min {_fmt(ch['sinr_min_db'])} dB, path loss exponent "
        f"{_fmt(ch['path_loss_exponent'])}",
        f"  jammer types       power_w {jam['power_w']} x radius_m {jam['radius_m']}, "
        f"placement {jam['placement']}, speed_mps {jam['speed_mps']}, "
        f"active_from_fraction {jam['active_from_fraction']}",
        f"  targets            appear_fraction {_fmt(tg['appear_fraction'])}; UAV at "
        f"{_fmt(w['uav_altitude_m'])} m, CBS {w['base_station']['position']} "
        f"{_fmt(w['base_station']['power_w'])} W",
    ]


def summarise_model(model: Any) -> dict[str, Any]:
    """Summarise a fitted world model as a strict-JSON dict.

    Parameters
    ----------
    model : WorldModel
        Fitted (or loaded) model.

    Raises
    ------
    ValueError
        When the recorded training summary is not made of dicts (a tampered
        manifest).

    Returns
    -------
    dict
        ``world`` (the world trained in: channel, jammer prior, targets,
        UAV altitude, CBS; ``paper`` when it is the paper's), ``training``
        (dataset path, manifest checksum, missions, dataset
        config, random_state, options, fit seconds), ``plan`` (edge letters,
        observed transitions, cost weight ``beta`` and its calibration),
        ``motion`` (tokens with ``radius_m``, ``power_w``, legs, prior and
        words; word and letter counts) and ``signal`` (letters per jamming
        kind, detection threshold, persistence and calibration). Non-finite
        numbers are None, so ``json.dumps(..., allow_nan=False)`` holds.
    """
    return _plain({
        "world": _world_summary(model),
        "training": _training_summary(model),
        "plan": _plan_summary(model.plan),
        "motion": _motion_summary(model.motion),
        "signal": _signal_summary(model.signal),
    })


def inspect_model(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Load a model bundle and summarise it (:func:`summarise_model`).

    Parameters
    ----------
    path : path
        A bundle directory written by ``gdbn train``.

    Returns
    -------
    dict
        The summary, with ``model`` set to ``str(path)``.

    Raises
    ------
    BundleError
        When ``path`` is not a readable, intact world-model bundle.
    """
    from gdbn.bundle import BundleError
    from gdbn.models.world import WorldModel

    try:
        model = WorldModel.load(path)
    except RecursionError:
        raise BundleError(f"bundle {str(path)!r}: manifest.json is nested too deep") from None
    return {"model": str(path), **summarise_model(model)}


def _fmt(value: Any, digits: int = 4) -> str:
    if isinstance(value, (dict, list)):
        return json.dumps(value)
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return "n/a" if value is None else str(value)


def _fmt_mapping(value: Any) -> str:
    if not isinstance(value, dict):
        return _fmt(value)
    return ", ".join(f"{k} {_fmt(v)}" for k, v in value.items()) or "n/a"


def _format_training(t: dict[str, Any]) -> list[str]:
    config = t["dataset_config"]
    fit = ", ".join(f"{k.removesuffix('_s')} {_fmt(v)} s" for k, v in t["fit_seconds"].items())
    return [
        "training data",
        f"  dataset            {t['dataset']}",
        f"  manifest sha256    {t['dataset_manifest_sha256']}",
        f"  missions           {_fmt(t['missions'])} (regions {_fmt(config.get('regions'))}, "
        f"jammers {_fmt(config.get('jammers'))}, hypotheses {_fmt(config.get('hypotheses'))}, "
        f"seed {_fmt(config.get('seed'))})",
        f"  scenario           {_fmt_mapping(config.get('scenario'))}",
        f"  random_state       {_fmt(t['random_state'])}",
        f"  options            {_fmt_mapping(t['options']) if t['options'] else 'defaults'}",
        f"  fit seconds        {fit or 'n/a'}",
    ] + [f"  {key:<18} {_fmt_mapping(value)}" for key, value in t.items() if key not in _SHOWN]


def format_summary(summary: dict[str, Any]) -> str:
    """Render :func:`inspect_model`'s summary as readable text (one section per part).

    Parameters
    ----------
    summary : dict
        As returned by :func:`inspect_model` or :func:`summarise_model`.

    Returns
    -------
    str
    """
    p, m, s = summary["plan"], summary["motion"], summary["signal"]
    lines = [f"world-model bundle {summary.get('model', '')}".rstrip()]
    if "world" in summary:
        lines += _format_world(summary["world"])
    lines += _format_training(summary["training"])
    lines += [
        "plan (Dictionary 1)",
        f"  edge letters       {p['n_letters']} ({p['n_transitions']} observed transitions, "
        f"{p['n_missions']} missions)",
        f"  cost weight beta   {_fmt(p['cost_weight'])} "
        f"(calibration: {_fmt(p['calibration'].get('method'))})",
        "motion (Dictionary 2)",
        f"  tokens / words / letters   {m['n_tokens']} / {m['n_words']} / {m['n_letters']}",
        "  token  radius_m  power_w   legs  prior  words",
    ]
    lines += [
        f"  {tok['token']:>5}  {tok['radius_m']:>8g}  {tok['power_w']:>7g}  {tok['legs']:>5}  "
        f"{tok['prior']:>5.3f}  {tok['words']:>5}"
        for tok in m["tokens"]
    ]
    kinds = ", ".join(f"{k} {n}" for k, n in s["letters_per_kind"].items())
    calibration = s["calibration"]
    lines += [
        "signal (Dictionary 3)",
        f"  letters            {s['n_letters']} ({kinds})",
        f"  threshold          {_fmt(s['threshold'])} on A_sig, persistence {s['persistence']}, "
        f"target {_fmt(s['false_alarm_per_km'])} false alarms/km",
        f"  calibration        {_fmt(calibration.get('method'))} on "
        f"{_fmt(calibration.get('n_missions'))} held-out missions, "
        f"{_fmt(calibration.get('km'))} km",
        f"  SINR noise         {_fmt(s['sinr_noise_db'])} dB",
    ]
    return "\n".join(lines)


# ------------------------------------------------------------------- plots


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _ellipse(mean: np.ndarray, cov: np.ndarray, colour: str) -> Any:
    """Return the 2-sigma ellipse patch of a 2-D Gaussian (eigenvectors give its axes)."""
    from matplotlib.patches import Ellipse

    values, vectors = np.linalg.eigh(cov)
    angle = math.degrees(math.atan2(vectors[1, 1], vectors[0, 1]))
    width, height = 2 * 2 * np.sqrt(np.clip(values[::-1], 0, None))
    return Ellipse(mean, width, height, angle=angle, fc=colour, ec=colour, alpha=0.18, lw=1.2)


def _plot_signal_letters(signal: Any, path: Path) -> Path:
    from gdbn.inference.plots import save_figure
    from gdbn.models.signal.features import KIND_NAMES

    plt = _pyplot()
    means = np.asarray(signal.letter_means_, dtype=float)
    covs = np.asarray(signal.letter_covs_, dtype=float)
    kinds = np.asarray(signal.letter_kinds_)
    fig, ax = plt.subplots(figsize=(7.5, 5.5), dpi=_DPI)
    for k, name in enumerate(KIND_NAMES):
        rows = np.flatnonzero(kinds == k)
        for i in rows:
            ax.add_patch(_ellipse(means[i], covs[i], _KIND_COLOURS[k]))
            ax.annotate(str(i), means[i], fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax.plot(means[rows, 0], means[rows, 1], "o", color=_KIND_COLOURS[k], ms=5,
                label=f"{name} ({len(rows)})")
    ax.autoscale_view()
    ax.axhline(0, color="0.6", lw=0.6)
    ax.set_xlabel("SINR Gamma (dB)")
    ax.set_ylabel("SINR change dGamma (dB per step)")
    ax.set_title(f"Signal letters (Dictionary 3): {len(kinds)} letters, 2-sigma ellipses")
    ax.legend(title="jamming kind", loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    return save_figure(fig, path, bbox_inches="tight")


def _plot_motion_words(motion: Any, path: Path) -> Path:
    from gdbn.inference.plots import save_figure

    plt = _pyplot()
    tokens = motion.tokens[1:]  # T_0 holds only the straight word
    n = max(len(tokens), 1)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.6 * rows + 0.4), dpi=_DPI,
                             squeeze=False)
    grid = np.asarray(motion.grid_, dtype=float)
    heights = np.asarray(motion.word_heights_, dtype=float)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    for ax, (j, (radius, power)) in zip(axes.flat, enumerate(tokens, start=1)):
        words = motion.words_of(j).tolist()
        ax.add_patch(plt.Circle((0, 0), radius, color="red", alpha=0.15, lw=0))
        ax.plot(0, 0, "x", color="red", ms=8, mew=2)
        for w in words:
            ax.plot(grid * radius, heights[w] * radius, "-", color="tab:blue", lw=0.8, alpha=0.6)
        ax.axhline(0, color="0.5", lw=0.8, ls="--")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"token {j}: r = {radius:g} m, P = {power:g} W ({len(words)} words)",
                     fontsize=9)
        ax.set_xlabel("along the leg (m)")
        ax.set_ylabel("across the leg (m)")
        ax.grid(alpha=0.3)
    fig.suptitle("Motion words (Dictionary 2) around their jammer (red disk), leg along +x")
    fig.tight_layout()
    return save_figure(fig, path)


def _plot_plan_graph(plan: Any, path: Path) -> Path:
    import networkx as nx
    from matplotlib import patheffects

    from gdbn.inference.plots import save_figure

    plt = _pyplot()
    graph = plan.table_.to_networkx()
    fig, ax = plt.subplots(figsize=(7.5, 7.0), dpi=_DPI)
    pos = nx.circular_layout(graph)
    initial = np.array([graph.nodes[i]["initial"] for i in graph.nodes])
    cost = np.asarray(plan.cost_mean_, dtype=float)
    weights = np.array([d["weight"] for _, _, d in graph.edges(data=True)])
    nodes = nx.draw_networkx_nodes(graph, pos, ax=ax, node_color=cost, cmap="viridis",
                                   node_size=300 + 2500 * initial)
    labels = nx.draw_networkx_labels(graph, pos, ax=ax, font_color="white", font_size=9)
    for text in labels.values():  # readable on the light end of the colour map too
        text.set_path_effects([patheffects.withStroke(linewidth=2, foreground="black")])
    width = 0.3 + 4 * weights / max(weights.max(initial=0.0), 1e-12)
    nx.draw_networkx_edges(graph, pos, ax=ax, width=width, alpha=0.55,
                           arrowsize=10, connectionstyle="arc3,rad=0.1",
                           node_size=300 + 2500 * initial)
    fig.colorbar(nodes, ax=ax, shrink=0.7, label="mean normalised leg cost c_t of the letter")
    ax.set_title(
        f"Plan letters (Dictionary 1): {graph.number_of_nodes()} edge letters, "
        f"{graph.number_of_edges()} observed transitions\n"
        "edge width ~ P(S_t = j | S_t-1 = i), node size ~ P(S_0 = i)"
    )
    ax.set_axis_off()
    return save_figure(fig, path, bbox_inches="tight")


def check_plot_dir(out_dir: str | os.PathLike[str]) -> Path:
    """Check that ``out_dir`` can hold the plots: a directory, or a new one in an existing parent.

    Parameters
    ----------
    out_dir : path

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        When ``out_dir`` is an existing file or its parent does not exist.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{str(out)!r} is a file, expected a directory")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise ValueError(f"directory {str(parent)!r} does not exist")
    return out


def plot_model(model: Any, out_dir: str | os.PathLike[str]) -> list[Path]:
    """Draw the learned vocabularies of a world model as PNGs in ``out_dir``.

    Writes :data:`PLOT_NAMES`: the signal letters in ``[Gamma, dGamma]``
    coloured by jamming kind with their covariance ellipses, the motion words
    of each jammer token around its disk (jammer frame, metres) and the plan
    letters' transition graph. Each file is written atomically; on a failure
    the files already written are removed, and so is ``out_dir`` if this call
    created it.

    Parameters
    ----------
    model : WorldModel
        Fitted (or loaded) model.
    out_dir : path
        Directory to write into (created if missing; its parent must exist).

    Returns
    -------
    list of Path
        The written files, in :data:`PLOT_NAMES` order.

    Raises
    ------
    ValueError
        When ``out_dir`` is an existing file or its parent does not exist
        (:func:`check_plot_dir`).
    """
    out = check_plot_dir(out_dir)
    created = not out.exists()
    out.mkdir(exist_ok=True)
    drawers = (
        (_plot_signal_letters, model.signal),
        (_plot_motion_words, model.motion),
        (_plot_plan_graph, model.plan),
    )
    written: list[Path] = []
    try:
        for (draw, part), name in zip(drawers, PLOT_NAMES):
            written.append(draw(part, out / name))
    except BaseException:
        for path in written:
            path.unlink(missing_ok=True)
        if created:
            with contextlib.suppress(OSError):  # never hide the first error
                out.rmdir()
        raise
    return written
