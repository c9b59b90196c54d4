"""Test configuration: validation on in every test, seeded hypothesis profile."""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "gdbn",
    deadline=None,
    derandomize=True,  # CI runs must be reproducible
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile(os.environ.get("GDBN_HYPOTHESIS_PROFILE", "gdbn"))


@pytest.fixture(autouse=True)
def _validation():
    import gdbn

    gdbn.enable_validation(True)
    yield
    gdbn.enable_validation(False)
