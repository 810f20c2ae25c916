"""Servo: Eq. 14-20 against float64 NumPy, Algorithm 1 on a rigid garment, bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from references import kabsch_svd_reference

from s2g_jax.geometry import Platen
from s2g_jax.servo import (
    ALIGNED,
    DEGENERATE_REGION,
    INVALID_ESTIMATE,
    MAX_LOOPS,
    MOVING,
    ServoParams,
    adaptive_gain,
    arm_displacements,
    compensate,
    init_servo,
    invert_plant,
    region_centroids,
    regional_errors,
    servo_update,
)
from s2g_jax.skeleton import tshirt_skeleton

SK = tshirt_skeleton("M")
FLAT = np.asarray(SK.template).copy()
FLAT[:, 2] = 0.0  # every region lies on the board's top: unfolding is a projection


def rot(th):
    return np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])


def move_plane(x, th, t, about=np.zeros(2)):
    y = x.copy()
    y[:, :2] = (x[:, :2] - about) @ rot(th).T + about + t
    return y


def test_rigid_motion_gives_back_its_se2_error(rng):
    for _ in range(10):
        th, t = rng.uniform(-0.2, 0.2), rng.uniform(-0.05, 0.05, 2)
        desired = FLAT
        current = move_plane(desired, th, t)
        e, ok = regional_errors(
            jnp.asarray(current, jnp.float32),
            jnp.asarray(desired, jnp.float32),
            SK.region_vertices,
            SK.region_mask,
            Platen(),
        )
        assert bool(jnp.all(ok))
        # current = R desired + t  =>  desired = R^T current - R^T t
        expect_t = -rot(th).T @ t
        np.testing.assert_allclose(np.asarray(e[:, 2]), -th, atol=2e-5)
        np.testing.assert_allclose(np.asarray(e[:, :2]), np.tile(expect_t, (4, 1)), atol=2e-5)


def test_regional_errors_match_float64_svd_kabsch(rng):
    desired = np.asarray(SK.template, np.float64)
    current = move_plane(desired, 0.05, np.array([0.01, -0.02])) + rng.normal(
        0, 0.003, desired.shape
    )
    e, _ = regional_errors(
        jnp.asarray(current), jnp.asarray(desired), SK.region_vertices, SK.region_mask, Platen()
    )
    from s2g_jax.geometry import unfold_to_platen

    c2 = np.asarray(unfold_to_platen(jnp.asarray(current), Platen()), np.float64)
    d2 = np.asarray(unfold_to_platen(jnp.asarray(desired), Platen()), np.float64)
    for r, name in enumerate(SK.region_names):
        idx = SK.region(name)
        R, t = kabsch_svd_reference(c2[idx], d2[idx])
        np.testing.assert_allclose(np.asarray(e[r, :2]), t, atol=1e-5)
        assert float(e[r, 2]) == pytest.approx(np.arctan2(R[1, 0], R[0, 0]), abs=1e-5)


def test_compensation_rotates_about_the_control_point(rng):
    for _ in range(10):
        e = np.array([*rng.uniform(-0.05, 0.05, 2), rng.uniform(-0.3, 0.3)])
        c = rng.uniform(-0.5, 0.5, 2)
        ec = np.asarray(compensate(jnp.asarray(e), jnp.asarray(c)), np.float64)
        p = rng.uniform(-0.5, 0.5, (5, 2))
        R = rot(e[2])
        np.testing.assert_allclose(p @ R.T + e[:2], (p - c) @ R.T + c + ec[:2], atol=1e-6)
        assert ec[2] == pytest.approx(e[2])


def test_partial_compensation_blends_eq17_with_the_pivots_translation(rng):
    for _ in range(10):
        e = np.array([*rng.uniform(-0.05, 0.05, 2), rng.uniform(-0.3, 0.3)])
        c, piv = rng.uniform(-0.5, 0.5, 2), rng.uniform(-0.5, 0.5, 2)
        R = rot(e[2])
        full = c @ R.T + e[:2] - c  # Eq. 17: the motion of the control point
        own = piv @ R.T + e[:2] - piv  # the pivot's own translation
        for w in (0.0, 0.3, 1.0):
            got = np.asarray(compensate(*map(jnp.asarray, (e, c, piv)), w), np.float64)
            np.testing.assert_allclose(got[:2], own + w * (full - own), atol=1e-6)
            assert got[2] == pytest.approx(e[2])


def test_region_centroids_are_masked_means_of_the_unfolded_regions(rng):
    x = FLAT.copy()
    x[:, :2] += rng.normal(0, 0.01, (len(x), 2))
    x[:, 2] = rng.uniform(0.0, 0.01, len(x))  # above the top: unfolding drops z
    got = np.asarray(region_centroids(jnp.asarray(x), SK.region_vertices, SK.region_mask,
                                      Platen()), np.float64)  # fmt: skip
    idx, mask = np.asarray(SK.region_vertices), np.asarray(SK.region_mask)
    for r in range(len(idx)):
        want = x[idx[r][mask[r]], :2].astype(np.float64).mean(0)
        np.testing.assert_allclose(got[r], want, atol=1e-6)


def test_without_swing_compensation_the_grasps_midpoint_takes_the_regions_translation(rng):
    arms = jnp.array([[-0.4, 0.2], [-0.4, -0.2]])
    c = region_centroids(jnp.asarray(FLAT), SK.region_vertices, SK.region_mask, Platen())
    for _ in range(5):
        e = jnp.asarray(np.c_[rng.uniform(-0.02, 0.02, (4, 2)), rng.uniform(-0.05, 0.05, 4)],
                        jnp.float32)  # fmt: skip
        ok = jnp.ones(4, bool)
        p = ServoParams(k_min=1.0, k_max=1.0, tolerance=jnp.full(3, 1e-9))
        _, d_none, _ = servo_update(p, init_servo(), e, ok, True, arms)
        _, d_one, _ = servo_update(p, init_servo(), e, ok, True, arms, c)
        np.testing.assert_allclose(d_one, d_none, atol=1e-6)  # weight 1 is Eq. 17
        p0 = p.replace(swing_compensation=0.0)
        _, d0, info = servo_update(p0, init_servo(), e, ok, True, arms, c)
        r = int(info.region)
        R = rot(float(e[r, 2]))
        piv = np.asarray(c[r], np.float64)
        want = piv @ R.T + np.asarray(e[r, :2], np.float64) - piv
        np.testing.assert_allclose(np.asarray(d0).mean(0), want, atol=1e-6)
    # a non-finite centroid is a bad estimate: no motion
    _, d, info = servo_update(p0, init_servo(), e, ok, True, arms, c.at[0, 0].set(jnp.nan))
    assert int(info.reason) == INVALID_ESTIMATE and float(jnp.abs(d).max()) == 0.0
    with pytest.raises(ValueError, match="centroids"):
        servo_update(p0, init_servo(), e, ok, True, arms, c[:2])


def test_adaptive_gain_formula_and_limits(rng):
    e = rng.normal(0, 0.01, (20, 3))
    eps = np.array([0.005, 0.005, 0.01])
    got = jax.vmap(lambda x: adaptive_gain(x, 0.3, 0.9, jnp.asarray(eps)))(jnp.asarray(e))
    want = (0.3 + 0.6 * eps / (np.abs(e) + eps)) * e
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5, atol=1e-9)
    tiny, huge = jnp.full(3, 1e-9), jnp.full(3, 1e3)
    assert np.allclose(adaptive_gain(tiny, 0.3, 0.9, eps) / tiny, 0.9, atol=1e-4)
    assert np.allclose(adaptive_gain(huge, 0.3, 0.9, eps) / huge, 0.3, atol=1e-4)


def test_arm_displacements_are_a_rigid_motion_about_the_control_point(rng):
    for _ in range(10):
        p = rng.uniform(-0.5, 0.5, (2, 2))
        c = p.mean(0)
        d = np.array([*rng.uniform(-0.02, 0.02, 2), rng.uniform(-0.1, 0.1)])
        got = np.asarray(arm_displacements(jnp.asarray(d), jnp.asarray(p), jnp.asarray(c)))
        want = (p - c) @ rot(d[2]).T + c + d[:2] - p
        np.testing.assert_allclose(got, want, atol=1e-6)
        # the grasps keep their distance
        q = p + got
        assert np.linalg.norm(q[0] - q[1]) == pytest.approx(np.linalg.norm(p[0] - p[1]), abs=1e-6)


def _rigid_loop(params, th, t, max_ticks=200, centroids=False):
    """Servo a rigid flat garment held at two hem points until the servo stops."""
    desired = jnp.asarray(FLAT, jnp.float32)
    hem = [SK.vertex_index("hem_front_0"), SK.vertex_index("hem_front_2")]

    def cond(c):
        return ~c[2].done & (c[2].ticks < max_ticks)

    def body(c):
        x, arms, s = c
        e, ok = regional_errors(x, desired, SK.region_vertices, SK.region_mask, Platen())
        c = region_centroids(x, SK.region_vertices, SK.region_mask, Platen()) if centroids else None
        s, disp, _ = servo_update(params, s, e, ok, True, arms, c)
        # The rigid garment follows the planar rigid motion of its two grasps.
        a0, a1 = arms, arms + disp
        ang = jnp.arctan2(*(a1[0] - a1[1])[::-1]) - jnp.arctan2(*(a0[0] - a0[1])[::-1])
        c0, c1 = a0.mean(0), a1.mean(0)
        cs, sn = jnp.cos(ang), jnp.sin(ang)
        R = jnp.array([[cs, -sn], [sn, cs]])
        xy = (x[:, :2] - c0) @ R.T + c1
        return x.at[:, :2].set(xy), a1, s

    c, sn = jnp.cos(th), jnp.sin(th)
    x0 = desired.at[:, :2].set(desired[:, :2] @ jnp.array([[c, -sn], [sn, c]]).T + t)
    arms0 = x0[jnp.asarray(hem), :2]
    x, _, s = jax.lax.while_loop(cond, body, (x0, arms0, init_servo()))
    e, _ = regional_errors(x, desired, SK.region_vertices, SK.region_mask, Platen())
    return s, e


def test_loop_converges_on_a_rigid_garment(rng):
    params = ServoParams()
    run = jax.jit(jax.vmap(lambda th, t: _rigid_loop(params, th, t)))
    th = jnp.asarray(rng.uniform(-0.17, 0.17, 8), jnp.float32)
    t = jnp.asarray(rng.uniform(-0.05, 0.05, (8, 2)), jnp.float32)
    s, e = run(th, t)
    assert bool(jnp.all(s.done)) and bool(jnp.all(s.stop_reason == ALIGNED))
    assert bool(jnp.all(jnp.abs(e) <= params.tolerance + 1e-6))
    assert int(jnp.max(s.regional_loops)) <= 10


def test_loop_without_swing_compensation_converges_on_a_rigid_garment(rng):
    # on a rigid garment the uncompensated swing is corrected by the next commands
    params = ServoParams(swing_compensation=0.0)
    run = jax.jit(jax.vmap(lambda th, t: _rigid_loop(params, th, t, centroids=True)))
    th = jnp.asarray(rng.uniform(-0.17, 0.17, 8), jnp.float32)
    t = jnp.asarray(rng.uniform(-0.05, 0.05, (8, 2)), jnp.float32)
    s, e = run(th, t)
    assert bool(jnp.all(s.stop_reason == ALIGNED))
    assert bool(jnp.all(jnp.abs(e) <= params.tolerance + 1e-6))


def test_zero_gain_stops_after_max_loops():
    params = ServoParams(k_min=0.0, k_max=0.0, max_inner_ticks=3)
    s, _ = jax.jit(lambda: _rigid_loop(params, 0.1, jnp.array([0.02, 0.0])))()
    assert bool(s.done) and int(s.stop_reason) == MAX_LOOPS and int(s.regional_loops) == 10


def test_bad_estimates_and_degenerate_regions_do_not_move():
    params = ServoParams()
    arms = jnp.array([[-0.3, 0.1], [-0.3, -0.1]])
    e = jnp.array([[0.01, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    ok = jnp.ones(4, bool)
    s0 = init_servo()
    s, d, info = servo_update(params, s0, e, ok, True, arms)
    assert int(info.reason) == MOVING and float(jnp.abs(d).max()) > 0
    for bad_e, est in ((e.at[0, 0].set(jnp.nan), True), (e, False)):
        s, d, info = servo_update(params, s0, bad_e, ok, est, arms)
        assert int(info.reason) == INVALID_ESTIMATE and float(jnp.abs(d).max()) == 0.0
        assert bool(jnp.all(jnp.isfinite(d))) and int(s.regional_loops) == 0
    s, d, info = servo_update(params, s0, e, ok, True, arms.at[0, 0].set(jnp.inf))
    assert int(info.reason) == INVALID_ESTIMATE and float(jnp.abs(d).max()) == 0.0
    # A degenerate region (all its vertices at one point) is flagged, not aligned.
    x = jnp.asarray(FLAT, jnp.float32)
    x = x.at[SK.region_vertices[0]].set(x[SK.region_vertices[0][0]])
    e2, ok2 = regional_errors(x, jnp.asarray(FLAT), SK.region_vertices, SK.region_mask, Platen())
    assert not bool(ok2[0]) and bool(jnp.all(ok2[1:])) and bool(jnp.all(jnp.isfinite(e2)))
    s, d, info = servo_update(params, s0, e2, ok2, True, arms)
    assert int(info.reason) == DEGENERATE_REGION and float(jnp.abs(d).max()) == 0.0
    assert not bool(s.done)


def test_wrong_shapes_raise():
    with pytest.raises(ValueError, match="p_arms"):
        servo_update(
            ServoParams(),
            init_servo(),
            jnp.zeros((4, 3)),
            jnp.ones(4, bool),
            True,
            jnp.zeros((3, 2)),
        )


def test_stalled_inner_loop_gives_its_region_up():
    errors = jnp.array([[0.02, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    ok = jnp.ones(4, bool)
    arms = jnp.array([[-0.4, 0.2], [-0.4, -0.2]])
    for ratio, loops, inner in ((1.0, 2, 1), (float("inf"), 1, 2)):
        p = ServoParams(stall_ratio=ratio)
        s, _, _ = servo_update(p, init_servo(), errors, ok, True, arms)
        assert int(s.regional_loops) == 1 and float(s.last_norm) == pytest.approx(10.0)
        # The same error again: not improving, so a stalling servo starts a new loop.
        s, d, info = servo_update(p, s, errors, ok, True, arms)
        assert int(s.regional_loops) == loops and int(s.inner_ticks) == inner
        assert int(info.reason) == MOVING and float(jnp.abs(d).max()) > 0
        # A smaller error keeps the inner loop going either way.
        s2, _, _ = servo_update(p, s, errors * 0.5, ok, True, arms)
        assert int(s2.regional_loops) == loops


def test_a_region_given_up_hands_over_to_the_next_one_out_of_tolerance():
    errors = jnp.array([[0.02, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.0]])
    ok = jnp.ones(4, bool)
    arms = jnp.array([[-0.4, 0.2], [-0.4, -0.2]])
    p = ServoParams(stall_ratio=1.0)
    s, _, info = servo_update(p, init_servo(), errors, ok, True, arms)
    assert int(info.region) == 0
    s, _, info = servo_update(p, s, errors, ok, True, arms)  # region 0 stalled
    assert int(info.region) == 2 and int(s.regional_loops) == 2
    s, _, info = servo_update(p, s, errors, ok, True, arms)  # region 2 stalled: wrap to 0
    assert int(info.region) == 0 and int(s.regional_loops) == 3
    # The tick limit hands over the same way.
    q = ServoParams(max_inner_ticks=1)
    s, _, info = servo_update(q, init_servo(), errors, ok, True, arms)
    s, _, info = servo_update(q, s, errors * 0.5, ok, True, arms)
    assert int(info.region) == 2


def _plant_fit_reference(wanted, plant, damping, radius):
    w = np.array([1.0, 1.0, radius])
    a = w[:, None] * np.asarray(plant, np.float64)
    return np.linalg.solve(a.T @ a + damping * np.diag(w * w), a.T @ (w * wanted))


def test_invert_plant_against_float64_least_squares(rng):
    wanted = jnp.asarray(rng.normal(0, 0.01, 3), jnp.float32)
    # the rigid garment gives the wanted move back exactly
    assert bool(jnp.all(invert_plant(wanted, jnp.eye(3)) == wanted))
    plants = rng.normal(0, 0.5, (6, 3, 3)) + np.eye(3)
    dampings, radii = [0, 0, 0.1, 0.5, 1e-3, 2.0], [0.1, 0.2, 0.1, 0.05, 0.1, 0.3]
    for plant, damping, radius in zip(plants, dampings, radii, strict=True):
        got = invert_plant(wanted, jnp.asarray(plant, jnp.float32), damping, radius)
        want = _plant_fit_reference(np.asarray(wanted, np.float64), plant, damping, radius)
        np.testing.assert_allclose(got, want, rtol=2e-3, atol=1e-6)
        if damping == 0:  # an exact fit: the plant's answer is the wanted move
            np.testing.assert_allclose(plant @ np.asarray(got), wanted, atol=2e-6)
    # jit and vmap equal the plain call; a singular plant without damping: no move
    pj = jnp.asarray(plants, jnp.float32)
    batched = jax.jit(jax.vmap(invert_plant, (None, 0, None, None)))(wanted, pj, 0.1, 0.1)
    for b, pl in zip(batched, pj, strict=True):
        np.testing.assert_allclose(b, invert_plant(wanted, pl, 0.1, 0.1), rtol=1e-5, atol=1e-8)
    singular = jnp.zeros((3, 3)).at[0, 0].set(1.0)
    assert bool(jnp.all(invert_plant(wanted, singular) == 0.0))
    assert bool(jnp.all(jnp.isfinite(invert_plant(wanted, singular, 0.1))))
    with pytest.raises(ValueError, match="plant"):
        invert_plant(wanted, jnp.eye(2))


def test_a_servo_that_knows_the_plant_aligns_in_fewer_moves():
    """A linear stand-in for the cloth: the print answers a pair move m (about the
    grasps' midpoint) with plant @ m, barely turns with the pair and turns against a
    sideways shift (as the 4-pass cloth does, `print_response.py`). The rigid servo
    gets there by feedback alone; told the plant, the same gains need far fewer
    moves, and the move each command makes is the fitted one."""
    plant = jnp.array([[0.35, 0.04, 0.01], [0.15, 0.9, 0.07], [-0.2, -1.1, -0.03]])
    arms = jnp.array([[-0.4, 0.25], [-0.4, -0.25]])
    mid = jnp.mean(arms, 0)

    def pair_move(d):  # the rigid move about the midpoint that gives displacements d
        t = jnp.mean(d, 0)
        a, b = arms[0] - mid, arms[0] + d[0] - t - mid
        th = jnp.arctan2(a[0] * b[1] - a[1] * b[0], a @ b)
        return jnp.concatenate([t, th[None]])

    def loop(params):
        def tick(carry, _):
            s, err, moves = carry
            e = jnp.zeros((4, 3)).at[0].set(err)
            s, d, info = servo_update(params, s, e, jnp.ones(4, bool), True, arms)
            m = pair_move(d)
            return (s, err - plant @ m, moves + (info.reason == MOVING)), None

        start = (init_servo(), jnp.array([0.004, -0.006, 0.03]), 0)
        return jax.lax.scan(tick, start, None, 200)[0]

    base = ServoParams(tolerance=jnp.array([0.001, 0.001, 0.005]))
    s_rigid, e_rigid, n_rigid = jax.jit(loop)(base)
    knows = base.replace(plant=plant, plant_damping=1e-4, plant_radius=0.11)
    s_plant, e_plant, n_plant = jax.jit(loop)(knows)
    for s, e in ((s_rigid, e_rigid), (s_plant, e_plant)):
        assert int(s.stop_reason) == ALIGNED
        assert bool(jnp.all(jnp.abs(e) <= base.tolerance + 1e-6))
    assert 0 < int(n_plant) < int(n_rigid) / 2, (int(n_plant), int(n_rigid))
    # one command: its pair move is `invert_plant` of the rigid servo's move
    e = jnp.zeros((4, 3)).at[0].set(jnp.array([0.004, -0.006, 0.03]))
    _, d0, _ = servo_update(base, init_servo(), e, jnp.ones(4, bool), True, arms)
    _, d1, _ = servo_update(knows, init_servo(), e, jnp.ones(4, bool), True, arms)
    np.testing.assert_allclose(
        pair_move(d1), invert_plant(pair_move(d0), plant, 1e-4, 0.11), rtol=1e-3, atol=1e-6
    )
