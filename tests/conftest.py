"""Shared test helpers."""

import numpy as np
import pytest


@pytest.fixture
def rng():
    """A seeded generator: random tests are repeatable."""
    return np.random.default_rng(20081)
