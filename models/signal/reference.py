"""The reference Dictionary 3's letters are measured against: raw SINR or its deviation.

This module owns the choice of the signal the letters of Dictionary 3 are
learned on, and the one computation it needs: the *nominal* SINR
``Gamma_nominal(x_t)``, the jammer-free SINR a UAV predicts from its own
position and the CBS.

* ``"raw"``: letters on ``gamma_t = [Gamma_t, dGamma_t]``, the measured SINR
  (the paper's Dictionary 3). In the gated world the SINR is the nominal one
  outside the disks and falls by tens of dB inside them, so the raw SINR
  carries the jamming information with the CBS path loss on top.
* ``"nominal"``: letters on ``[Delta_t, dDelta_t]`` with
  ``Delta_t = Gamma_t - Gamma_nominal(x_t)``. Under physical jamming
  (every jammer interferes everywhere, ``docs/design.md``, "Worlds") the
  information is the deviation from the nominal SINR along the whole path;
  removing the CBS path loss leaves the letters only the interference.

:func:`dataset_reference` resolves ``"auto"``: ``"nominal"`` when the
dataset's world (its manifest's ``config["world"]``) jams physically,
``"raw"`` otherwise, so the paper world's bundles are those of the raw
reference bit for bit. The nominal SINR goes through
:class:`gdbn.datasets.point_channel.PointChannel` and
:func:`gdbn.datasets.physics.linear_to_db`, exactly as the agent computes it
in flight (``docs/design.md``, "Decisions on the paper's loose ends": one
physics).
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

__all__ = [
    "REFERENCES",
    "dataset_reference",
    "jammer_free_deviations",
    "mission_nominal_db",
    "nominal_db",
    "scenarios_of",
]

#: Accepted values of ``SignalDictionary(reference=...)``; "auto" resolves by world.
REFERENCES = ("auto", "raw", "nominal")


def dataset_reference(reference: str, dataset: Any) -> str:
    """Resolve ``reference`` for a dataset: ``"auto"`` becomes ``"raw"`` or ``"nominal"``.

    Parameters
    ----------
    reference : {"auto", "raw", "nominal"}
    dataset : gdbn.datasets.storage.Dataset
        Its ``manifest["config"]["world"]`` (absent: the paper's world) decides "auto".

    Returns
    -------
    str
        ``"raw"`` or ``"nominal"``.
    """
    if reference != "auto":
        return reference
    config = (getattr(dataset, "manifest", None) or {}).get("config", {})
    world = config.get("world") if isinstance(config, dict) else None
    if world is None:
        return "raw"
    from gdbn.datasets.world import parse_world

    jamming = parse_world(world, source="config.world").channel.jamming
    return "nominal" if jamming == "physical" else "raw"


def jammer_free_deviations(lengths: Any, sinr_noise_db: float, seed: int) -> list[np.ndarray]:
    """Deviation streams of jammer-free flights: the measurement noise alone.

    On a jammer-free flight the measured SINR is the nominal SINR plus the
    receiver's ``N(0, sinr_noise_db^2)`` dB noise, independent per step
    (:meth:`gdbn.datasets.channel.Channel.measure`), so ``Delta_t`` is that
    noise: the null hypothesis of the "nominal" reference is known without
    data. The threshold is calibrated on these streams because held-out
    physical-world demonstrations hold almost no jammer-free flight (3% of
    the missions of ``worlds/physical.toml`` draw no jammer, and every flight
    of the others feels more than 3 dB of interference on every step).

    Parameters
    ----------
    lengths : sequence of int
        Steps of every stream (the held-out streams': the same km).
    sinr_noise_db : float
        Standard deviation of the measurement noise (dB).
    seed : int
        Seed (the dictionary's ``random_state``; stream 5 of it).

    Returns
    -------
    list of ndarray of float64 of shape (T_k,)
    """
    rng = np.random.default_rng([int(seed), 5])
    return [float(sinr_noise_db) * rng.standard_normal(int(n)) for n in lengths]


def nominal_db(scenario: Any, x: Any, y: Any) -> np.ndarray:
    """Jammer-free SINR ``Gamma_nominal`` (dB) of one scenario at ground positions.

    Parameters
    ----------
    scenario : gdbn.datasets.scenario.Scenario
    x, y : array-like of float of shape (n,)
        UAV ground positions (m).

    Returns
    -------
    ndarray of float64 of shape (n,)
        ``10 log10(P_CBS(x, y) / N)``, what the agent's ``_nominal_db`` gives.
    """
    from gdbn.datasets import physics
    from gdbn.datasets.point_channel import PointChannel

    point = PointChannel(scenario)
    noise = point.noise_w
    # PointChannel is scalar (math) by design; a per-step loop keeps the
    # training's nominal SINR bit-identical to the one the agent computes.
    return np.array(
        [physics.linear_to_db(point.signal_w(float(a), float(b)) / noise)
         for a, b in zip(np.asarray(x), np.asarray(y), strict=True)],
        dtype=np.float64,
    )


def mission_nominal_db(
    mission_col: Any, scenario_json: dict[int, str], x: Any, y: Any
) -> np.ndarray:
    """Nominal SINR of rows of many missions, each with its own scenario.

    Parameters
    ----------
    mission_col : array-like of int of shape (n,)
        Mission of every row.
    scenario_json : dict of int to str
        The ``missions`` table's ``scenario_json`` of every mission in ``mission_col``.
    x, y : array-like of float of shape (n,)

    Returns
    -------
    ndarray of float64 of shape (n,)
    """
    from gdbn.datasets.scenario import Scenario

    mid = np.asarray(mission_col).astype(np.int64)
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    out = np.empty(len(mid), dtype=np.float64)
    for m in np.unique(mid):
        if int(m) not in scenario_json:
            raise ValueError(f"scenario_json must hold mission {int(m)}; it holds "
                             f"{sorted(scenario_json)[:5]}...")
        rows = mid == m
        scenario = Scenario.model_validate(json.loads(scenario_json[int(m)]))
        out[rows] = nominal_db(scenario, x[rows], y[rows])
    return out


def scenarios_of(table: Any) -> dict[int, str]:
    """``{mission_id: scenario_json}`` of a ``missions`` table (pyarrow)."""
    ids = table.column("mission_id").to_pylist()
    return dict(zip((int(i) for i in ids), table.column("scenario_json").to_pylist(), strict=True))
