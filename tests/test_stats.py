"""Welch's and the paired t-test and Spearman's rho against SciPy on random samples."""

import math

import numpy as np
import pytest
import scipy.special
import scipy.stats
from hypothesis import given, settings
from hypothesis import strategies as st

from s2g_jax.stats import (
    mann_whitney_u,
    paired_t_test,
    regularized_beta,
    spearman_rho,
    welch_t_test,
)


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


@settings(max_examples=60, deadline=None)
@given(n=st.integers(2, 40), shift=st.floats(-2, 2), noise=st.floats(0.01, 3),
       seed=st.integers(0, 2**31 - 1))  # fmt: skip
def test_paired_t_test_matches_scipy(n, shift, noise, seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(0.0, 1.0, n)
    b = a + shift + rng.normal(0.0, noise, n)
    got = paired_t_test(a, b)
    ref = scipy.stats.ttest_rel(a, b)
    assert got.df == n - 1
    assert math.isclose(got.t, ref.statistic, rel_tol=1e-9, abs_tol=1e-12)
    assert math.isclose(got.p, ref.pvalue, rel_tol=1e-6, abs_tol=1e-12)


@settings(max_examples=80, deadline=None)
@given(n=st.integers(3, 40), coupling=st.floats(-2, 2), levels=st.integers(2, 50),
       seed=st.integers(0, 2**31 - 1))  # fmt: skip
def test_spearman_matches_scipy_with_and_without_ties(n, coupling, levels, seed):
    rng = np.random.default_rng(seed)
    a = rng.integers(0, levels, n).astype(float)  # few levels: many ties
    b = coupling * a + rng.normal(0.0, 1.0, n)
    if np.all(a == a[0]):
        assert all(math.isnan(v) for v in spearman_rho(a, b))
        return
    rho, p = spearman_rho(a, b)
    ref = scipy.stats.spearmanr(a, b)
    assert math.isclose(rho, ref.statistic, rel_tol=1e-9, abs_tol=1e-12)
    assert math.isclose(p, ref.pvalue, rel_tol=1e-6, abs_tol=1e-9)


@settings(max_examples=80, deadline=None)
@given(n=st.integers(1, 40), m=st.integers(1, 40), shift=st.floats(-2, 2),
       levels=st.integers(2, 50), seed=st.integers(0, 2**31 - 1))  # fmt: skip
def test_mann_whitney_matches_scipy_with_and_without_ties(n, m, shift, levels, seed):
    rng = np.random.default_rng(seed)
    a = rng.integers(0, levels, n).astype(float)  # few levels: many ties
    b = rng.integers(0, levels, m).astype(float) + np.round(shift * levels / 4)
    u, p = mann_whitney_u(a, b)
    ref = scipy.stats.mannwhitneyu(a, b, alternative="two-sided", method="asymptotic")
    assert math.isclose(u, ref.statistic, rel_tol=1e-12, abs_tol=1e-12)
    if np.all(np.concatenate([a, b]) == a[0]):
        assert math.isnan(p)
    else:
        assert math.isclose(p, ref.pvalue, rel_tol=1e-9, abs_tol=1e-12)


def test_paired_and_rank_tests_refuse_bad_samples():
    with pytest.raises(ValueError, match="same size"):
        paired_t_test(np.ones(3), np.ones(4))
    with pytest.raises(ValueError, match="at least 3"):
        spearman_rho(np.array([1.0, 2.0]), np.array([2.0, 1.0]))
    with pytest.raises(ValueError, match="non-finite"):
        spearman_rho(np.array([1.0, 2.0, np.inf]), np.array([2.0, 1.0, 0.0]))
    with pytest.raises(ValueError, match="at least 1"):
        mann_whitney_u(np.array([]), np.array([2.0, 1.0]))
    with pytest.raises(ValueError, match="non-finite"):
        mann_whitney_u(np.array([1.0, np.nan]), np.array([2.0, 1.0]))
    r = paired_t_test(np.arange(4.0), np.arange(4.0) + 1)  # every difference the same
    assert math.isnan(r.t) and math.isnan(r.p)
    assert spearman_rho(np.arange(5.0), 2 * np.arange(5.0)) == (1.0, 0.0)


def _rot(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), angle=st.floats(0.001, 0.5))
def test_rigid_fit_recovers_a_motion_and_agrees_with_the_library(seed, angle):
    import jax.numpy as jnp

    from s2g_jax.geometry import kabsch_3d
    from s2g_jax.stats import _rigid_fit

    rng = np.random.default_rng(seed)
    src = rng.normal(size=(12, 3))
    R0 = _rot(rng.normal(size=3), angle)
    t0 = rng.normal(size=3)
    R, t = _rigid_fit(src, src @ R0.T + t0)
    np.testing.assert_allclose(R, R0, atol=1e-9)
    np.testing.assert_allclose(t, t0, atol=1e-9)
    fit = kabsch_3d(jnp.asarray(src, jnp.float32), jnp.asarray(src @ R0.T + t0, jnp.float32))
    np.testing.assert_allclose(np.asarray(fit.R), R0, atol=1e-4)


def test_temporal_drift():
    from s2g_jax.stats import temporal_drift

    rng = np.random.default_rng(0)
    x = rng.normal(size=(20, 3))
    x -= x.mean(0)
    same = temporal_drift(np.stack([x, x, x]))
    assert np.all(same["vertex_rmse"] < 1e-12) and np.all(same["rotation"] < 1e-6)
    # Two frames turned by +-theta about one axis through the centroid: each is theta
    # away from their mean; a pure shift of +-d moves each centroid by d.
    th, d = 0.03, np.array([0.001, -0.002, 0.0005])
    pair = np.stack([x @ _rot([0, 0, 1], th).T + d, x @ _rot([0, 0, 1], -th).T - d])
    out = temporal_drift(pair)
    # (the mean is shrunk in the plane only, so the fit is theta to about 1e-5)
    np.testing.assert_allclose(out["rotation"], th, rtol=1e-4)
    np.testing.assert_allclose(out["translation"], np.linalg.norm(d), rtol=1e-6)
    with pytest.raises(ValueError, match="shape"):
        temporal_drift(x[None])
    with pytest.raises(ValueError, match="non-finite"):
        temporal_drift(np.stack([x, x * np.nan]))
