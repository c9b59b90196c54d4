"""Test configuration: validation on in every test, seeded hypothesis profile."""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "gdbn",
    deadline=None,
    derandomize=True,  # CI runs must be reproducible
    database=None,  # ...and a local example database must not make them differ
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile(os.environ.get("GDBN_HYPOTHESIS_PROFILE", "gdbn"))


@pytest.fixture(scope="session", autouse=True)
def _one_torch_thread():
    # Small per-step tensors: a second thread only adds contention (up to 80x
    # slower filters on a busy 2-core machine), and CI runs on 2 cores.
    import torch

    torch.set_num_threads(1)
    yield


@pytest.fixture(autouse=True)
def _validation():
    import gdbn

    gdbn.enable_validation(True)
    yield
    gdbn.enable_validation(False)
