"""gdbn: Bayesian active inference with Generalized Dynamic Bayesian Networks.

The top-level package is the model-agnostic GDBN framework (growing neural gas
vocabularies, transition tables, divergences, Kalman attractors, the Markov
jump particle filter and the ``GDBN`` base class). The UAV anti-jamming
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


__all__ = ["__version__", "enable_validation", "is_validation_enabled"]
