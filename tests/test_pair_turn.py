"""The grasp pair's turn bound (`Workspace.max_pair_turn`) against float64 NumPy."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from s2g_jax.sim.scene import bound_pair_turn, pair_turn


def reference(goal: np.ndarray, lim: float) -> np.ndarray:
    """Float64: turn the pair about its midpoint to the nearest heading within the bound."""
    g = np.asarray(goal, np.float64).copy()
    u = g[0, :2] - g[1, :2]
    phi = np.arctan2(-u[0], u[1])
    if abs(phi) <= lim:
        return g
    back = np.clip(phi, -lim, lim) - phi
    c, s = np.cos(back), np.sin(back)
    mid = g[:, :2].mean(0)
    g[:, :2] = mid + (g[:, :2] - mid) @ np.array([[c, -s], [s, c]]).T
    return g


def pair(mid, half, phi, z):
    """(2, 3) left and right grasps at heading phi from +y, half-separation half."""
    d = half * np.array([-np.sin(phi), np.cos(phi)])
    return np.array([[*(mid + d), z[0]], [*(mid - d), z[1]]], np.float32)


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-0.6, -0.2),
    st.floats(-0.3, 0.3),
    st.floats(0.05, 0.3),
    st.floats(-3.1, 3.1),
    st.floats(0.01, 1.5),
    st.floats(-0.1, 0.1),
)
def test_bound_pair_turn_matches_float64(mx, my, half, phi, lim, z):
    goal = pair(np.array([mx, my]), half, phi, (z, -z))
    out, turned = bound_pair_turn(jnp.asarray(goal), lim)
    ref = reference(goal, lim)
    np.testing.assert_allclose(np.asarray(out), ref, atol=2e-6)
    phi32 = abs(float(pair_turn(jnp.asarray(goal))))
    if abs(phi32 - lim) > 1e-5:  # on the bound itself, rounding decides (either is right)
        assert bool(turned) == (phi32 > lim)
    # within the bound, midpoint, separation and heights kept
    assert abs(float(pair_turn(out))) <= lim + 1e-5
    np.testing.assert_allclose(np.asarray(out[:, :2]).mean(0), goal[:, :2].mean(0), atol=1e-6)
    sep = np.linalg.norm(np.asarray(out[0, :2] - out[1, :2]))
    np.testing.assert_allclose(sep, 2 * half, rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(out[:, 2]), goal[:, 2])


def test_within_the_bound_is_bit_exact_and_jit_vmap_agree():
    rng = np.random.default_rng(0)
    goals = np.stack(
        [pair(rng.uniform(-0.4, 0.0, 2), 0.15, p, (0.0, 0.01)) for p in (0.05, -0.2, 0.6, -1.4)]
    )
    lims = jnp.array([0.1, 0.1, 0.3, 0.3])
    plain = [bound_pair_turn(jnp.asarray(g), lim) for g, lim in zip(goals, lims, strict=True)]
    vm = jax.vmap(bound_pair_turn)(jnp.asarray(goals), lims)
    jt = jax.jit(jax.vmap(bound_pair_turn))(jnp.asarray(goals), lims)
    for k, (g, t) in enumerate(plain):
        np.testing.assert_array_equal(np.asarray(vm[0][k]), np.asarray(g))
        np.testing.assert_array_equal(np.asarray(jt[0][k]), np.asarray(g))
        assert bool(vm[1][k]) == bool(t)
    # first goal is within 0.1 rad: unchanged, bit for bit; no bound (inf) likewise
    np.testing.assert_array_equal(np.asarray(plain[0][0]), goals[0])
    assert not bool(plain[0][1]) and bool(plain[2][1]) and bool(plain[3][1])
    for g in goals:
        out, turned = bound_pair_turn(jnp.asarray(g), float("inf"))
        np.testing.assert_array_equal(np.asarray(out), g)
        assert not bool(turned)


def test_pair_turn_sign_and_coincident_grasps_are_finite():
    # left grasp moved toward +x (forward on the board): the pair turned clockwise
    assert float(pair_turn(jnp.array([[0.01, 0.1], [0.0, -0.1]]))) < 0
    out, _ = bound_pair_turn(jnp.zeros((2, 3)), 0.1)
    assert np.all(np.isfinite(np.asarray(out)))
    # a negative bound is no turn at all; a NaN bound turns nothing (never NaN goals)
    g = jnp.asarray(pair(np.array([-0.4, 0.0]), 0.2, 0.3, (0.0, 0.0)))
    out, turned = bound_pair_turn(g, -0.2)
    assert bool(turned) and abs(float(pair_turn(out))) < 1e-6
    out, turned = bound_pair_turn(g, float("nan"))
    assert not bool(turned)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(g))
