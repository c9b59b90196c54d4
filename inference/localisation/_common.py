"""Shared pieces of the localisation package: its float dtype, a constant and its error type."""

from __future__ import annotations

import math

import torch

__all__ = ["DTYPE", "LocalisationError"]

DTYPE = torch.float64
LOG_2PI = math.log(2.0 * math.pi)


class LocalisationError(ValueError):
    """A localiser argument or state that cannot be used (names the parameter)."""

