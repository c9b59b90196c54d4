"""Model bundles: a directory of ``manifest.json`` plus ``arrays.safetensors``.

This module owns the on-disk format of fitted models. A bundle holds named
tensors in one safetensors file (a format that stores raw numbers and cannot
run code) and a JSON manifest with the bundle schema version, the kind of
model, the package version, the training configuration, the checksum of the
data it was trained on, and the name, dtype and shape of every array plus the
array file's SHA-256. Loading refuses a bundle whose schema, checksum, array
set or shapes disagree with its manifest, and never follows a path that
leaves the bundle directory. Nothing is unpickled.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # torch loads only when a bundle is read or written
    import torch

BUNDLE_SCHEMA_VERSION = 1
MANIFEST = "manifest.json"
ARRAYS = "arrays.safetensors"

__all__ = ["BUNDLE_SCHEMA_VERSION", "BundleError", "read_bundle", "sha256_file", "write_bundle"]


class BundleError(ValueError):
    """A model bundle that is missing, truncated, tampered with or of another schema."""


def sha256_file(path: str | os.PathLike[str], chunk: int = 1 << 20) -> str:
    """Return the hex SHA-256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


def _dtype_name(t: torch.Tensor) -> str:
    return str(t.dtype).removeprefix("torch.")


def write_bundle(
    directory: str | os.PathLike[str],
    kind: str,
    arrays: Mapping[str, torch.Tensor],
    meta: Mapping[str, Any],
) -> Path:
    """Write a bundle atomically (a temporary directory renamed into place).

    Parameters
    ----------
    directory : path
        Target directory; replaced if it already holds a bundle.
    kind : str
        Model kind recorded in the manifest and checked on load.
    arrays : mapping of str to Tensor
        Named tensors (made contiguous, saved on the CPU).
    meta : mapping
        JSON-serialisable metadata (training config, data checksum, ...).

    Returns
    -------
    Path
        The bundle directory.
    """
    from safetensors.torch import save_file

    import gdbn

    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise BundleError(f"bundle: {str(directory)!r} exists and is not a directory")
    if directory.is_dir() and any(directory.iterdir()) and not (directory / MANIFEST).exists():
        raise BundleError(
            f"bundle: {str(directory)!r} is a non-empty directory that is not a bundle; "
            "refusing to overwrite it"
        )
    parent = directory.parent if str(directory.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in sorted(arrays.items())}
    tmp = Path(tempfile.mkdtemp(prefix=f".{directory.name}.", dir=parent))
    try:
        save_file(tensors, str(tmp / ARRAYS))
        manifest = {
            "bundle_schema": BUNDLE_SCHEMA_VERSION,
            "kind": kind,
            "package_version": gdbn.__version__,
            "arrays_file": ARRAYS,
            "arrays_sha256": sha256_file(tmp / ARRAYS),
            "arrays": {
                k: {"dtype": _dtype_name(v), "shape": list(v.shape)} for k, v in tensors.items()
            },
            "meta": dict(meta),
        }
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
        if directory.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{directory.name}.old.", dir=parent))
            os.replace(directory, old / "b")
            os.replace(tmp, directory)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, directory)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return directory


def _inside(root: Path, name: Any, field: str) -> Path:
    if not isinstance(name, str) or not name or "\x00" in name:
        raise BundleError(f"manifest.json: {field} must be a file name, got {name!r}")
    path = (root / name).resolve()
    if path.parent != root.resolve():
        raise BundleError(
            f"manifest.json: {field} {name!r} points outside the bundle directory; refusing it"
        )
    return path


def read_bundle(
    directory: str | os.PathLike[str], kind: str
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Read and verify a bundle.

    Parameters
    ----------
    directory : path
    kind : str
        Expected model kind.

    Returns
    -------
    arrays : dict of str to Tensor
    manifest : dict

    Raises
    ------
    BundleError
        Missing files, another schema or kind, a checksum mismatch (tampered
        or truncated arrays), arrays missing or extra, or shapes and dtypes
        that disagree with the manifest.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    root = Path(directory)
    manifest = _read_manifest(root, kind)
    apath = _inside(root, manifest.get("arrays_file"), "arrays_file")
    if not apath.is_file():
        raise BundleError(f"bundle {str(root)!r}: {apath.name} is missing")
    digest = sha256_file(apath)
    if digest != manifest.get("arrays_sha256"):
        raise BundleError(
            f"bundle {str(root)!r}: {apath.name} does not match the checksum in manifest.json "
            "(the file was modified or truncated)"
        )
    declared = manifest.get("arrays")
    if not isinstance(declared, dict):
        raise BundleError(f"bundle {str(root)!r}: manifest.json has no 'arrays' table")
    try:
        arrays = load_file(str(apath))
    except (SafetensorError, OSError, ValueError) as exc:
        raise BundleError(f"bundle {str(root)!r}: cannot read {apath.name}: {exc}") from None
    _check_declared(root, arrays, declared)
    return arrays, manifest


def _read_manifest(root: Path, kind: str) -> dict[str, Any]:
    """Load ``root/manifest.json`` and check its schema version and kind."""
    if not root.is_dir():
        raise BundleError(f"bundle: {str(root)!r} is not a directory")
    mpath = root / MANIFEST
    if not mpath.is_file():
        raise BundleError(f"bundle {str(root)!r}: manifest.json is missing")
    try:
        manifest = json.loads(mpath.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BundleError(
            f"bundle {str(root)!r}: manifest.json is not valid JSON ({exc})"
        ) from None
    if not isinstance(manifest, dict):
        raise BundleError(f"bundle {str(root)!r}: manifest.json must hold a JSON object")
    schema = manifest.get("bundle_schema")
    if schema != BUNDLE_SCHEMA_VERSION:
        raise BundleError(
            f"bundle {str(root)!r}: bundle_schema {schema!r} is not supported; "
            f"expected {BUNDLE_SCHEMA_VERSION}"
        )
    if manifest.get("kind") != kind:
        raise BundleError(
            f"bundle {str(root)!r}: kind {manifest.get('kind')!r} is not a {kind!r} bundle"
        )
    return manifest


def _check_declared(root: Path, arrays: dict[str, torch.Tensor], declared: dict) -> None:
    """Check the loaded arrays are exactly those manifest.json declares, shapes and dtypes."""
    missing = sorted(set(declared) - set(arrays))
    extra = sorted(set(arrays) - set(declared))
    if missing or extra:
        raise BundleError(
            f"bundle {str(root)!r}: arrays disagree with manifest.json "
            f"(missing: {missing}, unexpected: {extra})"
        )
    for name, spec in declared.items():
        t = arrays[name]
        if not isinstance(spec, dict):
            raise BundleError(
                f"bundle {str(root)!r}: manifest.json arrays[{name!r}] must be an object with "
                f"'shape' and 'dtype'; got {spec!r}"
            )
        if list(t.shape) != list(spec.get("shape", [])) or _dtype_name(t) != spec.get("dtype"):
            raise BundleError(
                f"bundle {str(root)!r}: array {name!r} has shape {list(t.shape)} "
                f"{_dtype_name(t)}, manifest.json says {spec.get('shape')} {spec.get('dtype')}"
            )
