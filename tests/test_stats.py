"""Welch's t-test against SciPy on random samples."""

import math

import numpy as np
import pytest
import scipy.special
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st

from s2g_jax.stats import regularized_beta, welch_t_test


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(2, 30),
    m=st.integers(2, 30),
    shift=st.floats(-3, 3),
    scale=st.floats(0.05, 5),
    seed=st.integers(0, 2**31 - 1),
)
def test_welch_matches_scipy(n, m, shift, scale, seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(0.0, 1.0, n)
    b = rng.normal(shift, scale, m)
    got = welch_t_test(a, b)
    ref = scipy.stats.ttest_ind(a, b, equal_var=False)
    assert math.isclose(got.t, ref.statistic, rel_tol=1e-9, abs_tol=1e-12)
    assert math.isclose(got.p, ref.pvalue, rel_tol=1e-6, abs_tol=1e-12)


@settings(max_examples=60, deadline=None)
@given(a=st.floats(0.1, 50), b=st.floats(0.1, 50), x=st.floats(0, 1))
def test_regularized_beta_matches_scipy(a, b, x):
    assert math.isclose(regularized_beta(a, b, x), scipy.special.betainc(a, b, x), abs_tol=1e-10)


def test_bad_samples_get_clear_errors():
    with pytest.raises(ValueError, match="at least 2"):
        welch_t_test(np.array([1.0]), np.array([1.0, 2.0]))
    with pytest.raises(ValueError, match="non-finite"):
        welch_t_test(np.array([1.0, np.nan]), np.array([1.0, 2.0]))
    r = welch_t_test(np.ones(3), np.ones(4))
    assert math.isnan(r.t) and math.isnan(r.p)
