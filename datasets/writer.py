"""Writing a dataset directory: atomic files, resumable shards and the manifest.

This module owns the crash-safety side of ``gdbn generate``: every file is
written to a temporary name in its directory and renamed (so a killed job
never leaves a half-written shard), a shard already on disk is recognised as
complete for this config (resume) or refused as another dataset's, and the
manifest that lists every shard is built from their summaries.
"""

from __future__ import annotations

import errno
import json
import os
import platform
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

import gdbn
from gdbn.datasets.shards import MISSIONS_SCHEMA, STEPS_SCHEMA
from gdbn.datasets.storage import (
    DATASET_KIND,
    DATASET_SCHEMA,
    MANIFEST_NAME,
    TABLES,
    DatasetError,
    DatasetWriteError,
    sha256_file,
    shard_metadata,
    shard_name,
)


def _write_error(action: str, path: Path, exc: OSError) -> DatasetWriteError:
    reason = exc.strerror or str(exc)
    hint = ""
    if exc.errno == errno.ENOSPC:
        hint = "; free some space or choose another --out"
    elif exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        hint = "; choose a writable --out"
    return DatasetWriteError(exc.errno, f"cannot {action} '{path}': {reason}{hint}")


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same directory and a rename."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise _write_error("write a shard into", path.parent, exc) from exc
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            # fsync so a power loss after the rename cannot leave a renamed but
            # empty file; a SIGKILL alone would not need it.
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        _unlink_quietly(tmp)
        raise _write_error("write", path, exc) from exc
    except BaseException:
        _unlink_quietly(tmp)
        raise


def _unlink_quietly(path: str | Path) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass



def _existing_shard(
    root: Path, index: int, start: int, stop: int, fingerprint: str, versions: str
) -> dict | None:
    """Summary of shard ``index`` if it is complete for this config, else None.

    A shard written by other library versions is not reused: regenerating it
    keeps every shard of the dataset from the versions the manifest records.

    Raises
    ------
    DatasetError
        If a shard file of another configuration is in the way.
    """
    name = shard_name(index)
    paths = {table: root / table / name for table in TABLES}
    metas = {}
    for table, path in paths.items():
        if not path.exists():
            return None
        try:
            metas[table] = shard_metadata(path)
        except (OSError, pa.ArrowException):
            return None  # unreadable: regenerate (atomic writes make this rare)
    for table, (_, meta) in metas.items():
        if meta.get("config_sha256") != fingerprint:
            _refuse_foreign(root, paths[table], meta)
    m_rows, m_meta = metas["missions"]
    s_rows, _ = metas["steps"]
    if (
        m_meta.get("shard") != str(index)
        or m_meta.get("mission_start") != str(start)
        or m_meta.get("mission_stop") != str(stop)
        or m_rows != stop - start
        or m_meta.get("steps_rows") != str(s_rows)
        or m_meta.get("steps_bytes") != str(paths["steps"].stat().st_size)
        or any(meta.get("versions") != versions for _, meta in metas.values())
    ):
        return None
    steps_sha = sha256_file(paths["steps"])
    if steps_sha != m_meta.get("steps_sha256"):
        return None
    steps_h = pq.read_table(paths["steps"], columns=["hypothesis"]).column("hypothesis")
    return {
        "index": index,
        "missions": {
            "path": f"missions/{name}",
            "rows": m_rows,
            "bytes": paths["missions"].stat().st_size,
            "sha256": sha256_file(paths["missions"]),
        },
        "steps": {
            "path": f"steps/{name}",
            "rows": s_rows,
            "bytes": paths["steps"].stat().st_size,
            "sha256": steps_sha,
        },
        "steps_by_hypothesis": [int(v) for v in np.bincount(steps_h.to_numpy(), minlength=2)],
        "timings": {},
    }


def _refuse_foreign(root: Path, path: Path, meta: dict[str, str]) -> None:
    other = meta.get("config")
    detail = ""
    if other:
        try:
            c = json.loads(other)
            detail = (
                f" (missions={c.get('missions')}, regions={c.get('regions')}, "
                f"jammers={c.get('jammers')}, seed={c.get('seed')}, "
                f"shard_size={c.get('shard_size')})"
            )
        except json.JSONDecodeError:
            pass
    raise DatasetError(
        f"output directory '{root}' already holds a dataset generated with a different "
        f"configuration{detail} ({path.relative_to(root)}); rerun with the same options to "
        "resume it, or choose another --out"
    )


def _check_output_dir(root: Path, fingerprint: str) -> None:
    """Check that ``root`` can hold this dataset: a directory (or absent) with no foreign one.

    Creates nothing: :func:`_make_output_dirs` does, once the job can start.
    """
    if root.exists() and not root.is_dir():
        raise DatasetWriteError(
            errno.ENOTDIR, f"cannot write a dataset to '{root}': it exists and is not a directory"
        )
    manifest = root / MANIFEST_NAME
    if manifest.exists():
        try:
            recorded = json.loads(manifest.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            recorded = None
        if not isinstance(recorded, dict) or recorded.get("kind") != DATASET_KIND:
            raise DatasetError(
                f"output directory '{root}' holds a {MANIFEST_NAME} that is not a gdbn dataset "
                "manifest; choose another --out"
            )
        if recorded.get("config_sha256") != fingerprint:
            _refuse_foreign(root, manifest, {"config": json.dumps(recorded.get("config", {}))})


def _make_output_dirs(root: Path) -> list[Path]:
    """Create the table directories and check they are writable.

    Returns
    -------
    list of Path
        The directories this call created (``root``'s missing ancestors
        included), deepest first: what :func:`_remove_empty_dirs` may remove
        if the job fails.
    """
    created = [root / table for table in TABLES if not (root / table).exists()]
    ancestor = root
    while not ancestor.exists():  # ends at "." or "/", which exist
        created.append(ancestor)
        ancestor = ancestor.parent
    for table in TABLES:
        path = root / table
        try:
            path.mkdir(parents=True, exist_ok=True)
            fd, probe = tempfile.mkstemp(prefix=".write-probe.", suffix=".tmp", dir=path)
        except OSError as exc:
            _remove_empty_dirs(created)
            raise _write_error("write a dataset to", path, exc) from exc
        os.close(fd)
        _unlink_quietly(probe)
    return created


def _remove_empty_dirs(paths: list[Path]) -> None:
    """Remove each of ``paths`` that is an empty directory (a failed job's own, deepest first).

    ``os.rmdir`` refuses a directory that holds anything, so a shard already
    written (kept for the resume) is never lost.
    """
    for path in paths:
        try:
            os.rmdir(path)
        except OSError:
            pass


def _versions() -> dict[str, str]:
    """Versions of everything that shapes a shard's bytes."""
    import scipy
    import torch

    return {
        "gdbn": gdbn.__version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "pyarrow": pa.__version__,
        "torch": torch.__version__,
    }


def _manifest(config: dict[str, Any], fingerprint: str, shards: list[dict]) -> dict[str, Any]:
    steps_h = np.sum([s["steps_by_hypothesis"] for s in shards], axis=0)
    return {
        "schema": DATASET_SCHEMA,
        "kind": DATASET_KIND,
        "gdbn_version": gdbn.__version__,
        "versions": _versions(),
        "platform": {"system": platform.system(), "machine": platform.machine()},
        "config": config,
        "config_sha256": fingerprint,
        # Seed entropy as a string: JSON readers other than Python lose
        # integers above 2**53.
        "seed_entropy": str(np.random.SeedSequence(config["seed"]).entropy),
        "seeding": (
            "mission i uses child i of numpy.random.SeedSequence(seed); its scenario seed is "
            "generate_state(1, uint64)[0] >> 1; SINR measurement noise is seeded by the "
            "scenario seed and the hypothesis (gdbn.datasets.channel.scenario_generator)"
        ),
        "tables": {
            "missions": {
                "rows": int(sum(s["missions"]["rows"] for s in shards)),
                "columns": MISSIONS_SCHEMA.names,
            },
            "steps": {
                "rows": int(sum(s["steps"]["rows"] for s in shards)),
                "rows_by_hypothesis": [int(v) for v in steps_h],
                "columns": STEPS_SCHEMA.names,
            },
        },
        "shards": [
            {
                "index": s["index"],
                "missions": s["missions"],
                "steps": s["steps"],
            }
            for s in shards
        ],
    }


