"""Test configuration: CPU only, hypothesis small and derandomized."""

import os
import tempfile

import jax
import numpy as np
import pytest
from hypothesis import settings

jax.config.update("jax_platforms", "cpu")
# Tests compile the same functions several times (resumed runs, subprocesses): keep
# compiled programs on disk for the session.
CACHE_DIR = os.path.join(tempfile.gettempdir(), "s2g_jax_test_cache")
jax.config.update("jax_compilation_cache_dir", CACHE_DIR)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

settings.register_profile("ci", max_examples=20, deadline=None, derandomize=True)
settings.load_profile("ci")


@pytest.fixture
def rng():
    return np.random.default_rng(0)
