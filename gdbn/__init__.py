"""gdbn: Bayesian active inference with Generalized Dynamic Bayesian Networks.

The top-level package is the model-agnostic GDBN framework (growing neural gas
vocabularies, transition tables, divergences, Kalman attractors, the Markov
jump particle filters and the ``GDBN`` base class). The UAV anti-jamming
application lives in the subpackages ``gdbn.datasets`` (world simulator,
expert, demonstration data), ``gdbn.models`` (the three dictionaries) and
``gdbn.inference`` (the online agent and baselines).

Importing ``gdbn`` does not import torch: the command line validates input
files before paying for it.
"""

from __future__ import annotations

__version__ = "0.1.0"

_VALIDATION = False


def enable_validation(is_validate: bool = True) -> None:
    """Turn on Pyro's validation and the toolkit's own costly checks.

    With validation on, fitted tables are checked to sum to one, shapes and
    supports are checked on every public call, and Pyro distributions validate
    their arguments. Tests switch it on; production runs may leave it off.

    Parameters
    ----------
    is_validate : bool
        Whether to validate.
    """
    global _VALIDATION
    _VALIDATION = bool(is_validate)
    import pyro

    pyro.enable_validation(is_validate)


def is_validation_enabled() -> bool:
    """Return whether :func:`enable_validation` is in effect."""
    return _VALIDATION


# Public names of the framework, imported on first access so that ``import
# gdbn`` stays free of torch (module-level __getattr__, PEP 562).
_LAZY = {
    "GDBN": "gdbn.base",
    "generalized_state": "gdbn.base",
    "GrowingNeuralGas": "gdbn.gng",
    "NotFittedError": "gdbn._checks",
    "TransitionTable": "gdbn.transitions",
    "KalmanFilter": "gdbn.kalman",
    "AttractorKalman": "gdbn.attractor",
    "KalmanState": "gdbn.kalman",
    "kalman_filter": "gdbn.kalman",
    "MarkovJumpParticleFilter": "gdbn.mjpf",
    "ParticleState": "gdbn.mjpf",
    "StepInfo": "gdbn.mjpf",
    "FilterRun": "gdbn.mjpf",
    "ModelParticleFilter": "gdbn.model_filter",
    "kl_categorical": "gdbn.divergences",
    "kl_gaussian": "gdbn.divergences",
    "symmetric_kl": "gdbn.divergences",
    "bhattacharyya_gaussian": "gdbn.divergences",
    "bhattacharyya_categorical": "gdbn.divergences",
    "diagnostic_message": "gdbn.divergences",
    "check_gdbn": "gdbn.testing",
}


def __getattr__(name: str):
    """Import a public name of the framework on first use."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'gdbn' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = ["__version__", "enable_validation", "is_validation_enabled", *_LAZY]
