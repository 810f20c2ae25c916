"""The written-out xyz reductions against NumPy float64, on random shapes and values."""

import jax
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from s2g_jax._xyz import dot3, max3, min3


@given(st.lists(st.integers(1, 5), min_size=0, max_size=2), st.integers(0, 2**31 - 1))
def test_match_numpy_reductions(lead, seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(*lead, 3)).astype(np.float32)
    b = rng.normal(size=(*lead, 3)).astype(np.float32)
    a64, b64 = a.astype(np.float64), b.astype(np.float64)
    got = np.asarray(dot3(a, b))
    assert got.shape == tuple(lead)
    np.testing.assert_allclose(got, np.sum(a64 * b64, -1), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(max3(a)), np.max(a, -1))
    np.testing.assert_array_equal(np.asarray(min3(a)), np.min(a, -1))
    # the same under jit and vmap
    if lead:
        jitted = jax.jit(jax.vmap(dot3))(a, b)  # may fuse multiply-adds: rounding only
        np.testing.assert_allclose(np.asarray(jitted), got, rtol=1e-6, atol=1e-6)
