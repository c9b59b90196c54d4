"""The hierarchical world model: the three dictionaries fitted and stored together.

This module owns :class:`WorldModel`, which composes Dictionary 1 (plans,
:class:`~gdbn.models.plan.PlanDictionary`), Dictionary 2 (motion,
:class:`~gdbn.models.motion.MotionDictionary`) and Dictionary 3 (signal,
:class:`~gdbn.models.signal.SignalDictionary`), fits them on a demonstration
dataset written by ``gdbn generate``, and saves or loads them as one model
bundle (``manifest.json`` + ``arrays.safetensors``, see :mod:`gdbn.bundle`).
The manifest records the bundle schema, the package version, the training
configuration and the checksum of the dataset's own manifest, so a model can
always be traced back to the data it learnt from.

References
----------
Krayani et al., Section III-B and Fig. 4.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from threadpoolctl import threadpool_limits

from gdbn.bundle import BundleError, read_bundle, sha256_file, write_bundle
from gdbn.executors import limit_threads
from gdbn.models.training import DICTIONARIES, dictionary_classes

__all__ = ["DICTIONARIES", "WORLD_MODEL_KIND", "WorldModel"]

WORLD_MODEL_KIND = "gdbn-world-model"
_PARTS = DICTIONARIES


@dataclass
class WorldModel:
    """Dictionaries 1-3 of the paper, fitted on expert demonstrations.

    Parameters
    ----------
    plan, motion, signal : dictionaries, optional
        Unfitted or fitted dictionaries; :meth:`fit` builds default ones.
    random_state : int
        Seed passed to every dictionary that :meth:`fit` builds.

    Attributes
    ----------
    training_ : dict
        What the model was trained on (dataset path, its manifest checksum,
        the dataset config, fit times per dictionary).
    """

    plan: Any = None
    motion: Any = None
    signal: Any = None
    random_state: int = 0
    training_: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def fit(
        cls,
        dataset_dir: str | os.PathLike[str],
        *,
        random_state: int = 0,
        options: dict[str, dict[str, Any]] | None = None,
        progress: Any = None,
        shard_map: Any = None,
    ) -> WorldModel:
        """Fit the three dictionaries on a demonstration dataset.

        Parameters
        ----------
        dataset_dir : path
            A dataset written by ``gdbn generate``; its checksums are verified.
        random_state : int
            Seed of every dictionary (training is deterministic given it).
        options : dict, optional
            Constructor keyword arguments per dictionary, e.g.
            ``{"signal": {"false_alarm_per_km": 0.05}}``; checked by
            :func:`~gdbn.models.training.check_training_options` before any fit.
        progress : callable, optional
            Called with a short message before each stage.
        shard_map : callable, optional
            ``shard_map(fn, tasks) -> list`` on which every dictionary runs its
            per-shard passes (:mod:`gdbn.models.training`); None runs them
            inline. The fitted model is the same for any map.

        Returns
        -------
        WorldModel
        """
        from gdbn.datasets.storage import load_dataset
        from gdbn.models.training import TrainingConfigError, check_training_options

        try:
            checked = check_training_options(options or {})
        except TrainingConfigError as exc:
            raise TrainingConfigError(f"options: {exc}") from None
        options = {name: section for name, section in checked.items() if section}
        dataset = load_dataset(dataset_dir)
        say = progress or (lambda _msg: None)
        parts: dict[str, Any] = {}
        timings: dict[str, float] = {}
        for name, klass in dictionary_classes().items():
            say(f"fitting the {name} dictionary")
            t0 = time.perf_counter()
            kwargs = {"random_state": random_state, **options.get(name, {})}
            # One BLAS and one torch thread in this process: the merges and the
            # vocabulary fits then give the same bits whatever threads the
            # environment allows (a Dask nanny exports OMP_NUM_THREADS=1, a
            # shell does not), so the bundle is the same on every engine.
            with threadpool_limits(limits=1), limit_threads(1):
                parts[name] = klass(**kwargs).fit_dataset(dataset, shard_map=shard_map)
            timings[f"{name}_s"] = round(time.perf_counter() - t0, 3)
        manifest_path = Path(dataset.path) / "manifest.json"
        training = {
            "dataset": str(Path(dataset_dir)),
            "dataset_manifest_sha256": sha256_file(manifest_path),
            "dataset_config": dataset.config,
            "random_state": random_state,
            "options": options,
            "fit_seconds": timings,
        }
        return cls(random_state=random_state, training_=training, **parts)

    def _check_fitted(self) -> None:
        missing = [name for name in _PARTS if getattr(self, name) is None]
        if missing:
            raise ValueError(f"WorldModel: dictionaries {missing} are not fitted; call fit first")

    def save(self, directory: str | os.PathLike[str]) -> Path:
        """Write the model bundle (``manifest.json`` + ``arrays.safetensors``).

        The same fitted model always gives byte-identical arrays; the manifest
        carries no timestamp.
        """
        self._check_fitted()
        arrays: dict[str, torch.Tensor] = {}
        configs: dict[str, Any] = {}
        for name in _PARTS:
            part_arrays, part_config = getattr(self, name).state_dict()
            for key, value in part_arrays.items():
                arrays[f"{name}.{key}"] = torch.as_tensor(value)
            configs[name] = part_config
        meta = {
            "random_state": self.random_state,
            "training": self.training_,
            "dictionaries": configs,
        }
        return write_bundle(directory, WORLD_MODEL_KIND, arrays, meta)

    @classmethod
    def load(cls, directory: str | os.PathLike[str]) -> WorldModel:
        """Read a model bundle written by :meth:`save`.

        Raises
        ------
        BundleError
            On a missing, truncated, tampered or foreign bundle.
        """
        arrays, manifest = read_bundle(directory, WORLD_MODEL_KIND)
        meta = manifest.get("meta", {})
        if not isinstance(meta, dict):
            raise BundleError(
                f"bundle {str(directory)!r}: manifest.json 'meta' must be an object; got {meta!r}"
            )
        configs = meta.get("dictionaries")
        if not isinstance(configs, dict) or sorted(configs) != sorted(_PARTS):
            raise BundleError(
                f"bundle {str(directory)!r}: manifest.json must describe the dictionaries "
                f"{list(_PARTS)}, got {sorted(configs) if isinstance(configs, dict) else configs!r}"
            )
        parts = {}
        for name, klass in dictionary_classes().items():
            prefix = f"{name}."
            part = {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}
            try:
                parts[name] = klass.from_state_dict(part, configs[name])
            except (KeyError, ValueError, TypeError, RuntimeError) as exc:
                raise BundleError(
                    f"bundle {str(directory)!r}: the {name} dictionary cannot be rebuilt: {exc}"
                ) from None
        return cls(
            random_state=int(meta.get("random_state", 0)),
            training_=dict(meta.get("training", {})),
            **parts,
        )
