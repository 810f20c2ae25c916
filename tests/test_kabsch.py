import jax.numpy as jnp
import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from references import kabsch_svd_reference
from scipy.spatial.transform import Rotation

from s2g_jax.geometry import kabsch_2d, kabsch_3d, rot2, se2_error

seeds = st.integers(0, 2**31 - 1)


@given(seeds)
def test_2d_recovers_exact_se2(seed):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-0.3, 0.3, (12, 2))
    th = rng.uniform(-np.pi, np.pi)
    t = rng.uniform(-0.1, 0.1, 2)
    q = p @ np.asarray(rot2(th)).T + t
    fit = kabsch_2d(jnp.asarray(p, jnp.float32), jnp.asarray(q, jnp.float32))
    e = np.asarray(se2_error(fit))
    assert bool(fit.valid)
    np.testing.assert_allclose(e[:2], t, atol=2e-6)
    assert abs(np.angle(np.exp(1j * (e[2] - th)))) < 2e-6


@given(seeds)
def test_2d_matches_svd_reference_and_is_optimal_on_noisy_data(seed):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-0.3, 0.3, (15, 2))
    q = p @ np.asarray(rot2(rng.uniform(-3, 3))).T + rng.uniform(-0.1, 0.1, 2)
    q += rng.normal(0, 0.02, q.shape)
    w = rng.uniform(0.1, 1.0, 15)
    fit = kabsch_2d(jnp.asarray(p), jnp.asarray(q), jnp.asarray(w))
    R_ref, t_ref = kabsch_svd_reference(p, q, w)
    np.testing.assert_allclose(np.asarray(fit.R), R_ref, atol=1e-5)
    np.testing.assert_allclose(np.asarray(fit.t), t_ref, atol=1e-5)

    def cost(th, t):
        r = q - (p @ np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]]).T + t)
        return np.sum(w * np.sum(r**2, 1))

    th0 = np.arctan2(R_ref[1, 0], R_ref[0, 0])
    best = cost(th0, t_ref)
    for _ in range(50):
        assert cost(th0 + rng.normal(0, 0.02), t_ref + rng.normal(0, 0.005, 2)) >= best - 1e-12


@given(seeds)
def test_3d_matches_scipy_align_vectors(seed):
    rng = np.random.default_rng(seed)
    p = rng.normal(0, 0.2, (20, 3))
    R_true = Rotation.random(random_state=seed % (2**32)).as_matrix()
    q = p @ R_true.T + rng.normal(0, 0.1, 3) + rng.normal(0, 0.01, (20, 3))
    w = rng.uniform(0.1, 1.0, 20)
    fit = kabsch_3d(jnp.asarray(p), jnp.asarray(q), jnp.asarray(w))
    cp, cq = (w / w.sum()) @ p, (w / w.sum()) @ q
    ref, _ = Rotation.align_vectors(q - cq, p - cp, weights=w)
    np.testing.assert_allclose(np.asarray(fit.R), ref.as_matrix(), atol=1e-4)
    np.testing.assert_allclose(np.asarray(fit.t), cq - ref.as_matrix() @ cp, atol=1e-4)
    assert bool(fit.valid) and np.linalg.det(np.asarray(fit.R)) > 0


def test_reflection_is_never_returned():
    p = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    q = p * np.array([1, 1, -1])  # mirrored: best proper rotation, not the reflection
    fit = kabsch_3d(jnp.asarray(p), jnp.asarray(q))
    assert np.linalg.det(np.asarray(fit.R)) > 0.999
    p2 = np.array([[0.0, 0], [1, 0], [0, 1]])
    fit2 = kabsch_2d(jnp.asarray(p2), jnp.asarray(p2 * np.array([1, -1])))
    assert np.linalg.det(np.asarray(fit2.R)) > 0.999


def test_degenerate_inputs_flagged_never_nan():
    eye2, eye3 = np.eye(2), np.eye(3)
    one = kabsch_2d(
        jnp.array([[0.1, 0.2], [5.0, 5.0]]),
        jnp.array([[0.3, 0.2], [1.0, 1.0]]),
        jnp.array([1.0, 0.0]),
    )
    same = kabsch_2d(jnp.ones((4, 2)), jnp.zeros((4, 2)))
    nan = kabsch_2d(jnp.full((4, 2), jnp.nan), jnp.zeros((4, 2)))
    zero_w = kabsch_2d(jnp.ones((4, 2)), jnp.zeros((4, 2)), jnp.zeros(4))
    line3 = kabsch_3d(
        jnp.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]]),
        jnp.array([[0.0, 0, 0], [0, 1, 0], [0, 2, 0], [0, 3, 0]]),
    )
    two3 = kabsch_3d(
        jnp.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]),
        jnp.zeros((3, 3)),
        jnp.array([1.0, 1.0, 0.0]),
    )
    for fit, eye in (
        (one, eye2),
        (same, eye2),
        (nan, eye2),
        (zero_w, eye2),
        (line3, eye3),
        (two3, eye3),
    ):
        assert not bool(fit.valid)
        np.testing.assert_array_equal(np.asarray(fit.R), eye)
        assert np.all(np.asarray(fit.t) == 0) and np.isfinite(float(fit.rmse))
    # collinear points in 2D still fix the rotation
    line2 = np.array([[0.0, 0], [1, 0], [2, 0]])
    fit = kabsch_2d(jnp.asarray(line2), jnp.asarray(line2 @ np.asarray(rot2(0.3)).T))
    assert bool(fit.valid) and abs(float(se2_error(fit)[2]) - 0.3) < 1e-6
