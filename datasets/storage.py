"""Reading demonstration datasets D0/D1: the manifest, the shards and their checks.

This module owns the on-disk layout of a dataset written by
:mod:`gdbn.datasets.generate` and everything needed to read it back safely::

    DIR/manifest.json                 schema, versions, config, seeds, shard checksums
    DIR/missions/part-00000.parquet   one row per mission (both hypotheses)
    DIR/steps/part-00000.parquet      one row per trajectory point per hypothesis

:func:`load_dataset` validates the manifest and every shard it lists (present,
expected size, sha256) and returns a :class:`Dataset` that hands out pyarrow
tables, pandas frames, per-mission numpy arrays and a :meth:`Dataset.summary`.
Each error names what is wrong and where. Only Parquet and JSON are read;
nothing here loads pickle.

Column conventions of the ``steps`` table (rows ordered by ``mission_id``,
``hypothesis``, ``step``). Both trajectories of a mission are evaluated in
the mission's true world, jammers included: the H0 rows are the nominal plan
flown through the jammers (so their ``jammed`` steps are the jamming the
detector must learn to see), the H1 rows the expert's evasive flight. Under
the gated model, ``sinr_db`` equals the jammer-free SINR wherever ``jammed``
is False.

- ``x, y`` (m): UAV position at the step; points are ``step_m`` apart along
  the expert's path, start and end (the return to the start) included.
- ``vx, vy, vz`` (m/s): the velocity letter ``[v_x, v_y, v_z]`` of
  Dictionary 2, the forward difference ``(p[t+1] - p[t]) / step_duration_s``;
  ``vz = 0`` (fixed altitude); the last point repeats the previous velocity,
  so a mission's word has no artificial "stop" letter.
- ``sinr_db`` (dB): the measured SINR (truth plus the scenario's measurement
  noise, seeded by the scenario and hypothesis); ``dsinr_db`` its per-step
  difference (0 at step 0); ``sinr_true_db`` the noiseless eq. (4).
- ``interference_w`` (W): ``sum_j I_j beta_j`` at the step, the objective's
  summand; ``jammed``: whether any jammer's gate ``beta_j`` is on (the
  jammer indicator J_t of Dictionary 3).
- ``leg``: index of the tour leg (leg k flies from ``order[k]`` to
  ``order[k+1]``, the last leg returns to the start); ``target_at``: the
  target index visited at this point, -1 elsewhere.
- ``leg_jammer``: the jammer the expert evades on this leg (-1 for a nominal
  leg); ``jammer_radius_m``, ``jammer_power_w``: its type ``(r_j, p_j)``, the
  token key of Dictionary 2; ``jammer_dx_m, jammer_dy_m``: its position in the
  leg frame (origin at the leg's start region, x along the leg, y to the
  left). NaN on nominal legs.

The ``missions`` table holds, per mission, the scenario (``scenario_json``,
enough to rebuild everything), its targets and jammers as lists, and per
hypothesis ``h`` the region ``h{h}_order`` flown, the eq. (7) ``h{h}_tour``,
``h{h}_length_m``, ``h{h}_interference_w`` (sum over the steps, true world),
``h{h}_jammed_steps``, ``h{h}_min_sinr_db`` (true SINR), ``h{h}_feasible``
(whether the true SINR kept Gamma_min at every step of that trace) and
``h{h}_steps`` (T_h).
"""

from __future__ import annotations

import functools
import json
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from gdbn.bundle import sha256_file

__all__ = [
    "DATASET_KIND",
    "DATASET_SCHEMA",
    "MANIFEST_NAME",
    "Dataset",
    "DatasetError",
    "DatasetWriteError",
    "MissionDemo",
    "load_dataset",
    "shard_name",
]

DATASET_SCHEMA = 1
DATASET_KIND = "gdbn-demonstrations"
MANIFEST_NAME = "manifest.json"
TABLES = ("missions", "steps")
# Parquet key-value metadata written into every shard, so that a shard is
# self-describing: a resumed job can tell a finished shard of *this* config
# from one of another run without any side file.
META_PREFIX = "gdbn."


class DatasetError(ValueError):
    """A dataset directory that cannot be read: missing, incomplete, altered or foreign."""


class DatasetWriteError(OSError):
    """The output directory cannot be written (read-only, full, not a directory...).

    Subclasses :class:`OSError` and keeps its ``errno``, so callers can still
    tell ``ENOSPC`` from ``EROFS``; the message names the path.
    """


def shard_name(index: int) -> str:
    """File name of shard ``index``, e.g. ``part-00003.parquet``."""
    return f"part-{index:05d}.parquet"


def shard_metadata(path: str | os.PathLike[str]) -> tuple[int, dict[str, str]]:
    """Row count and ``gdbn.*`` key-value metadata of a Parquet shard (footer only).

    Raises
    ------
    OSError, pyarrow.ArrowInvalid
        If the file is missing or not a readable Parquet file.
    """
    meta = pq.read_metadata(path)
    kv = meta.metadata or {}
    gdbn = {
        k.decode()[len(META_PREFIX) :]: v.decode()
        for k, v in kv.items()
        if k.decode().startswith(META_PREFIX)
    }
    return meta.num_rows, gdbn


@dataclass
class MissionDemo:
    """One mission of the dataset with the steps of both hypotheses.

    Attributes
    ----------
    mission_id : int
    mission : dict
        The mission's row of the ``missions`` table (list columns as numpy arrays).
    steps : dict of int to dict of str to ndarray
        ``steps[h][column]`` is an array of shape (T_h,) for hypothesis ``h``.
    """

    mission_id: int
    mission: dict[str, Any]
    steps: dict[int, dict[str, np.ndarray]]

    def scenario(self):
        """Parse the mission's :class:`~gdbn.datasets.scenario.Scenario` from ``scenario_json``."""
        from gdbn.datasets.scenario import parse_scenario

        return parse_scenario(json.loads(self.mission["scenario_json"]), source="dataset")

    def path_xy(self, hypothesis: int) -> np.ndarray:
        """Trajectory points of one hypothesis, shape (T_h, 2)."""
        s = self.steps[hypothesis]
        return np.stack([s["x"], s["y"]], axis=-1)


def _read_manifest(root: Path) -> dict[str, Any]:
    if not root.exists():
        raise DatasetError(f"dataset directory '{root}' does not exist")
    if not root.is_dir():
        raise DatasetError(f"'{root}' is not a directory; expected a dataset directory")
    path = root / MANIFEST_NAME
    if not path.exists():
        partial = any(any((root / t).glob("part-*.parquet")) for t in TABLES)
        hint = (
            "its generation did not finish; rerun the same `gdbn generate` command to resume"
            if partial
            else "it is not a gdbn dataset"
        )
        raise DatasetError(f"no {MANIFEST_NAME} in '{root}': {hint}")
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"cannot read {MANIFEST_NAME} in '{root}': {exc}") from None
    if not isinstance(manifest, dict):
        raise DatasetError(f"{MANIFEST_NAME} in '{root}' is not a JSON object")
    if manifest.get("kind") != DATASET_KIND:
        raise DatasetError(
            f"{MANIFEST_NAME} in '{root}' has kind {manifest.get('kind')!r}; "
            f"expected {DATASET_KIND!r} (a demonstration dataset)"
        )
    schema = manifest.get("schema")
    if schema != DATASET_SCHEMA or isinstance(schema, bool):
        raise DatasetError(
            f"{MANIFEST_NAME} in '{root}' has dataset schema {schema!r}; "
            f"this gdbn reads schema {DATASET_SCHEMA}"
        )
    shards = manifest.get("shards")
    if not isinstance(shards, list) or not shards:
        raise DatasetError(f"{MANIFEST_NAME} in '{root}' lists no shards")
    for i, shard in enumerate(shards):
        for table in TABLES:
            entry = shard.get(table) if isinstance(shard, dict) else None
            if not isinstance(entry, dict) or not {"path", "rows", "sha256", "bytes"} <= set(entry):
                raise DatasetError(
                    f"{MANIFEST_NAME} in '{root}': shards[{i}].{table} must give path, rows, "
                    f"bytes and sha256; got {entry!r}"
                )
            if not isinstance(entry["path"], str) or not entry["path"] or "\x00" in entry["path"]:
                raise DatasetError(
                    f"{MANIFEST_NAME} in '{root}': shards[{i}].{table}.path must be a relative "
                    f"file path, got {entry['path']!r}"
                )
            rel = Path(entry["path"])
            if rel.is_absolute() or ".." in rel.parts:
                raise DatasetError(
                    f"{MANIFEST_NAME} in '{root}': shards[{i}].{table}.path {entry['path']!r} "
                    "must be a relative path inside the dataset"
                )
    return manifest


def _hypothesis_filter(hypothesis: int | None) -> list | None:
    """Return the Parquet row filter keeping one hypothesis's steps (None: every row)."""
    if hypothesis is None:
        return None
    if hypothesis not in (0, 1) or isinstance(hypothesis, bool):
        raise ValueError(f"hypothesis must be 0, 1 or None; got {hypothesis!r}")
    return [("hypothesis", "=", int(hypothesis))]


class Dataset:
    """A demonstration dataset on disk (read-only view).

    Build one with :func:`load_dataset`.

    Attributes
    ----------
    path : Path
        The dataset directory.
    manifest : dict
        The parsed ``manifest.json``.
    """

    def __init__(self, path: Path, manifest: dict[str, Any]):
        self.path = path
        self.manifest = manifest

    @property
    def config(self) -> dict[str, Any]:
        """The generation config (missions, regions, jammers, seed, shard_size, ...)."""
        return self.manifest["config"]

    @property
    def n_missions(self) -> int:
        """Number of missions K."""
        return int(sum(s["missions"]["rows"] for s in self.manifest["shards"]))

    @property
    def n_shards(self) -> int:
        """Number of shards."""
        return len(self.manifest["shards"])

    def __len__(self) -> int:
        return self.n_missions

    def __repr__(self) -> str:
        c = self.config
        return (
            f"Dataset('{self.path}', missions={self.n_missions}, regions={c.get('regions')}, "
            f"jammers={c.get('jammers')}, seed={c.get('seed')}, shards={self.n_shards})"
        )

    def shard_paths(self, table: str) -> list[Path]:
        """Paths of one table's shards in mission order."""
        if table not in TABLES:
            raise ValueError(f"table must be one of {TABLES}; got {table!r}")
        return [self.path / s[table]["path"] for s in self.manifest["shards"]]

    def verify(self, checksums: bool = True) -> None:
        """Check that every listed shard exists, has its recorded size and (optionally) sha256.

        Raises
        ------
        DatasetError
            Naming the first shard that is missing, truncated or altered.
        """
        for shard in self.manifest["shards"]:
            for table in TABLES:
                entry = shard[table]
                path = self.path / entry["path"]
                if not path.is_file():
                    raise DatasetError(
                        f"shard {entry['path']} listed in {MANIFEST_NAME} is missing "
                        f"(dataset '{self.path}'); regenerate it by rerunning the same "
                        "`gdbn generate` command"
                    )
                size = path.stat().st_size
                if size != entry["bytes"]:
                    raise DatasetError(
                        f"shard {entry['path']} has {size} bytes but {MANIFEST_NAME} records "
                        f"{entry['bytes']} (dataset '{self.path}'): truncated or replaced"
                    )
                if checksums and sha256_file(path) != entry["sha256"]:
                    raise DatasetError(
                        f"shard {entry['path']} does not match the sha256 checksum recorded in "
                        f"{MANIFEST_NAME} (dataset '{self.path}'): the file was altered or "
                        "corrupted"
                    )

    def _read(self, table: str, entry: dict[str, Any], **kwargs: Any) -> pa.Table:
        path = self.path / entry["path"]
        try:
            return pq.read_table(path, **kwargs)
        except FileNotFoundError:
            raise DatasetError(
                f"shard {entry['path']} listed in {MANIFEST_NAME} is missing "
                f"(dataset '{self.path}')"
            ) from None
        except (OSError, pa.ArrowException) as exc:
            raise DatasetError(
                f"shard {entry['path']} of dataset '{self.path}' is not readable Parquet: {exc}"
            ) from None

    def _tables(
        self,
        table: str,
        columns: Sequence[str] | None,
        filters: list | None,
    ) -> pa.Table:
        parts = [
            self._read(table, s[table], columns=list(columns) if columns else None, filters=filters)
            for s in self.manifest["shards"]
        ]
        return pa.concat_tables(parts)

    def read_shard(
        self,
        table: str,
        index: int,
        columns: Sequence[str] | None = None,
        *,
        hypothesis: int | None = None,
    ) -> pa.Table:
        """Read one shard of one table: what streaming fits hold in memory at a time.

        Parameters
        ----------
        table : {"missions", "steps"}
        index : int
            Shard number, ``0 <= index < n_shards`` (shards are in mission order).
        columns : sequence of str, optional
            Columns to read (default all).
        hypothesis : {0, 1} or None
            For ``steps``: keep only the rows of H0 or H1.

        Returns
        -------
        pyarrow.Table
        """
        if table not in TABLES:
            raise ValueError(f"table must be one of {TABLES}; got {table!r}")
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not (
            0 <= int(index) < self.n_shards
        ):
            raise ValueError(f"index must be an integer in [0, {self.n_shards}); got {index!r}")
        filters = _hypothesis_filter(hypothesis) if table == "steps" else None
        entry = self.manifest["shards"][int(index)][table]
        return self._read(table, entry, columns=list(columns) if columns else None,
                          filters=filters)

    def missions(self, columns: Sequence[str] | None = None, *, as_pandas: bool = False):
        """Read the ``missions`` table: one row per mission, both hypotheses' summaries.

        Parameters
        ----------
        columns : sequence of str, optional
            Columns to read (default all).
        as_pandas : bool
            Return a pandas DataFrame instead of a pyarrow Table.

        Returns
        -------
        pyarrow.Table or pandas.DataFrame of K rows
        """
        out = self._tables("missions", columns, None)
        return out.to_pandas() if as_pandas else out

    def steps(
        self,
        columns: Sequence[str] | None = None,
        *,
        hypothesis: int | None = None,
        as_pandas: bool = False,
    ):
        """Read the ``steps`` table, optionally for one hypothesis only.

        Parameters
        ----------
        columns : sequence of str, optional
            Columns to read (default all).
        hypothesis : {0, 1} or None
            Keep only the rows of H0 (nominal) or H1 (jammed).
        as_pandas : bool
            Return a pandas DataFrame instead of a pyarrow Table.

        Returns
        -------
        pyarrow.Table or pandas.DataFrame of (sum of T_h) rows
        """
        out = self._tables("steps", columns, _hypothesis_filter(hypothesis))
        return out.to_pandas() if as_pandas else out

    def iter_missions(
        self,
        columns: Sequence[str] | None = None,
        *,
        hypothesis: int | None = None,
    ) -> Iterator[MissionDemo]:
        """Iterate over missions with their steps as numpy arrays, one shard in memory at a time.

        Parameters
        ----------
        columns : sequence of str, optional
            ``steps`` columns to include (``mission_id`` and ``hypothesis`` are
            always read).
        hypothesis : {0, 1} or None
            Include only this hypothesis's steps.

        Yields
        ------
        MissionDemo
        """
        cols = None
        if columns is not None:
            cols = list(dict.fromkeys(["mission_id", "hypothesis", *columns]))
        filters = None if hypothesis is None else [("hypothesis", "=", int(hypothesis))]
        for shard in self.manifest["shards"]:
            mtab = self._read("missions", shard["missions"])
            stab = self._read("steps", shard["steps"], columns=cols, filters=filters)
            arrays = {name: stab.column(name).to_numpy() for name in stab.column_names}
            key = arrays["mission_id"].astype(np.int64) * 2 + arrays["hypothesis"]
            # Rows are sorted by (mission_id, hypothesis, step): cut at key changes.
            cuts = np.flatnonzero(np.diff(key)) + 1
            bounds = np.concatenate([[0], cuts, [len(key)]]).astype(np.int64)
            groups: dict[int, dict[int, dict[str, np.ndarray]]] = {}
            for a, b in zip(bounds[:-1], bounds[1:], strict=True):
                if a == b:
                    continue
                mid, h = int(arrays["mission_id"][a]), int(arrays["hypothesis"][a])
                groups.setdefault(mid, {})[h] = {k: v[a:b] for k, v in arrays.items()}
            for row in mtab.to_pylist():
                mission = {k: np.asarray(v) if isinstance(v, list) else v for k, v in row.items()}
                mid = int(row["mission_id"])
                yield MissionDemo(mid, mission, groups.get(mid, {}))

    def summary(self) -> dict[str, Any]:
        """Headline numbers of the dataset (JSON-compatible), for the CLI and the demo.

        Returns
        -------
        dict
            ``missions``, ``shards``, ``regions``, ``jammers``, ``seed``,
            ``mean_jammers_placed``, and per hypothesis (keys ``"h0"``, ``"h1"``):
            ``steps``, ``mean_length_m``, ``mean_interference_w``,
            ``fraction_jammed_steps``, ``fraction_feasible``.
        """
        m = self.missions()
        out: dict[str, Any] = {
            "missions": m.num_rows,
            "shards": self.n_shards,
            "regions": self.config.get("regions"),
            "jammers": self.config.get("jammers"),
            "seed": self.config.get("seed"),
            "mean_jammers_placed": float(np.mean(m.column("n_jammers").to_numpy())),
        }
        for h in (0, 1):
            steps = m.column(f"h{h}_steps").to_numpy().astype(np.int64)
            jammed = m.column(f"h{h}_jammed_steps").to_numpy().astype(np.int64)
            out[f"h{h}"] = {
                "steps": int(steps.sum()),
                "mean_length_m": float(np.mean(m.column(f"h{h}_length_m").to_numpy())),
                "mean_interference_w": float(np.mean(m.column(f"h{h}_interference_w").to_numpy())),
                "fraction_jammed_steps": float(jammed.sum() / max(1, steps.sum())),
                "fraction_feasible": float(np.mean(m.column(f"h{h}_feasible").to_numpy())),
            }
        return out


def open_for_shards(path: str | os.PathLike[str]) -> Dataset:
    """Open a dataset for shard tasks: once per process and manifest version, no checksums.

    A streaming fit sends each worker only the dataset's path; opening it per
    task would stat every shard file per task (shards^2 stats). The caller
    verified the checksums with :func:`load_dataset`; presence and sizes are
    still checked here, and a rewritten manifest (new mtime) opens afresh.
    """
    root = Path(path)
    return _open_cached(str(root), (root / MANIFEST_NAME).stat().st_mtime_ns)


@functools.lru_cache(maxsize=4)
def _open_cached(path: str, manifest_mtime_ns: int) -> Dataset:
    return load_dataset(path, verify=False)


def load_dataset(path: str | os.PathLike[str], *, verify: bool = True) -> Dataset:
    """Open a demonstration dataset written by :func:`gdbn.datasets.generate.generate_dataset`.

    Parameters
    ----------
    path : path-like
        The dataset directory (holding ``manifest.json``).
    verify : bool
        Check every shard's sha256 against the manifest (reads all bytes once;
        about a second per GB). Presence and size are always checked.

    Returns
    -------
    Dataset

    Raises
    ------
    DatasetError
        If the directory or manifest is missing or malformed, the schema is
        not supported, or a listed shard is missing, truncated or altered;
        the message names the shard.
    """
    root = Path(path)
    dataset = Dataset(root, _read_manifest(root))
    dataset.verify(checksums=verify)
    return dataset
