"""Test configuration: CPU only, hypothesis small and derandomized."""

import jax
import numpy as np
import pytest
from hypothesis import settings

jax.config.update("jax_platforms", "cpu")

settings.register_profile("ci", max_examples=20, deadline=None, derandomize=True)
settings.load_profile("ci")


@pytest.fixture
def rng():
    return np.random.default_rng(0)
