"""Closed-loop trial plumbing, control-region sets, gains files and the gain search."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from references import kabsch_svd_reference

from s2g_jax.geometry.platen import Platen
from s2g_jax.servo import ServoParams
from s2g_jax.servo.gains import GainsFileError, load_gains, save_gains
from s2g_jax.sim.closed_loop import (
    METHODS,
    AlignmentSetup,
    trial_starts,
)
from s2g_jax.sim.control_regions import (
    bound_vertices,
    global_skeleton,
    servo_skeleton,
    with_global_region,
)
from s2g_jax.sim.print_metrics import (
    coupled_floor_xy,
    feature_rmse_xy,
    print_strain_xy,
    rigid_floor_xy,
    rigid_offset_xy,
    skeleton_bound_xy,
)
from s2g_jax.sim.tuning import TuneConfig, pareto_front, sample_candidates, tune
from s2g_jax.skeleton import BOARD_REGIONS, tshirt_skeleton, with_regions


def test_region_sets():
    sk = tshirt_skeleton("M")
    b = with_regions(sk, BOARD_REGIONS)
    assert b.region_names == ("collar", "hem")
    assert [sk.vertex_names[i] for i in b.region("hem")] == [f"hem_front_{i}" for i in range(3)]
    g = global_skeleton(sk)
    union = set().union(*(set(sk.region(n).tolist()) for n in sk.region_names))
    assert g.region_names == ("global",) and set(g.region("global").tolist()) == union
    for base in (sk, b):  # coarse to fine: the union first, then the regions unchanged
        c = with_global_region(base)
        assert c.region_names == ("global", *base.region_names)
        whole = set().union(*(set(base.region(n).tolist()) for n in base.region_names))
        assert set(c.region("global").tolist()) == whole
        for n in base.region_names:
            assert c.region(n).tolist() == base.region(n).tolist()
    for regions in ("paper", "board"):
        names = {m: servo_skeleton(AlignmentSetup(method=m, regions=regions)).region_names
                 for m in METHODS}  # fmt: skip
        base = sk if regions == "paper" else b
        assert names["hierarchical"] == base.region_names
        assert names["global"] == names["open_loop"] == ("global",)
        assert names["coarse_to_fine"] == ("global", *base.region_names)
    for m in METHODS:  # the printed marks, appended after the skeleton's vertices
        p = servo_skeleton(AlignmentSetup(method=m, regions="print"))
        assert p.region_names == ("print",) and p.region("print").tolist() == [46, 47, 48, 49]
    ids, mask = bound_vertices(AlignmentSetup(regions="print"))
    assert sorted(np.asarray(ids)[np.asarray(mask)].tolist()) == sorted(
        set(b.region("collar").tolist()) | set(b.region("hem").tolist())
    )  # the bound is still the skeleton's, over the board regions
    with pytest.raises(ValueError, match="unknown vertices"):
        with_regions(sk, {"x": ("hps_L", "nope")})
    with pytest.raises(ValueError, match="at least 2"):
        with_regions(sk, {"x": ("hps_L", "hps_L")})


def test_setup_rejects_bad_input():
    with pytest.raises(ValueError, match="method"):
        AlignmentSetup(method="magic")
    with pytest.raises(ValueError, match="garment"):
        AlignmentSetup(garment="XXL-short")
    with pytest.raises(ValueError, match="distance_pass"):
        AlignmentSetup(distance_pass="magic")
    from s2g_jax.sim.closed_loop import setup_cell

    fused = AlignmentSetup(spacing=0.08, distance_pass="fused")
    assert setup_cell(fused)[1].cloth.distance_pass == "fused"
    with pytest.raises(ValueError, match="regions"):
        AlignmentSetup(regions="sleeves")
    with pytest.raises(ValueError, match="positive"):
        AlignmentSetup(num_ticks=0)
    with pytest.raises(ValueError, match="side_friction"):
        AlignmentSetup(side_friction=1.5)
    cloth_params = setup_cell(AlignmentSetup(spacing=0.08, side_friction=0.25))[2]
    assert float(cloth_params.side_friction_scale) == 0.25


def test_trial_starts_depend_only_on_seed_and_index():
    o5, k5 = trial_starts(3, 5)
    o2, k2 = trial_starts(3, 2)
    np.testing.assert_array_equal(o5[:2], o2)
    np.testing.assert_array_equal(k5[:2], k2)
    o = np.asarray(o5)
    assert np.all((o[:, 0] >= 0) & (o[:, 0] <= 0.03))
    assert np.all(np.abs(o[:, 1]) <= 0.02) and np.all(np.abs(o[:, 2]) <= 0.06)
    assert not np.array_equal(np.asarray(trial_starts(4, 2)[0]), np.asarray(o2))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 6), st.integers(0, 6)), min_size=1, max_size=20))
def test_pareto_front_matches_brute_force(points):
    e = np.array([p[0] for p in points], float)
    c = np.array([p[1] for p in points], float)
    got = pareto_front(e, c)
    for i in range(len(points)):
        dominated = any(
            e[j] <= e[i] and c[j] <= c[i] and (e[j] < e[i] or c[j] < c[i])
            for j in range(len(points))
        )
        assert got[i] == (not dominated)
    assert not pareto_front(np.array([np.nan, 1.0]), np.array([0.0, 1.0]))[0]


@settings(deadline=None, max_examples=25)
@given(seed=st.integers(0, 2**16), scale=st.floats(0.0, 0.02))
def test_rigid_floor_matches_a_brute_force_fit(seed, scale):
    """The rigid floor is the RMSE after the best SE(2) fit: zero for a rigid motion
    of the features, the minimum of a float64 brute-force search over the angle
    (with each angle's optimal translation) otherwise."""
    rng = np.random.default_rng(seed)
    desired = np.c_[rng.uniform(-0.1, 0.1, (4, 2)), rng.uniform(0, 0.01, 4)]
    th, t = rng.uniform(-0.3, 0.3), rng.uniform(-0.05, 0.05, 2)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    moved = desired.copy()
    moved[:, :2] = desired[:, :2] @ rot.T + t + scale * rng.normal(size=(4, 2))

    def rmse(angles):  # (A,) -> (A,), each angle with its optimal translation
        c, s_ = np.cos(angles)[:, None], np.sin(angles)[:, None]
        x, y = moved[:, 0][None], moved[:, 1][None]
        rx, ry = c * x - s_ * y, s_ * x + c * y
        dx = rx - desired[:, 0][None]
        dy = ry - desired[:, 1][None]
        dx, dy = dx - dx.mean(1, keepdims=True), dy - dy.mean(1, keepdims=True)
        return np.sqrt(np.mean(dx * dx + dy * dy, 1))

    grid = np.linspace(-np.pi, np.pi, 20001)  # brute force, then a finer grid
    a0 = grid[np.argmin(rmse(grid))]
    best = float(rmse(np.linspace(a0 - 1e-3, a0 + 1e-3, 20001)).min())
    f32 = (jnp.asarray(moved, jnp.float32), jnp.asarray(desired, jnp.float32))
    floor = float(rigid_floor_xy(*f32))
    assert floor == pytest.approx(best, abs=2e-5)
    assert floor <= float(feature_rmse_xy(jnp.asarray(moved), jnp.asarray(desired))) + 1e-6
    if scale == 0.0:
        assert floor < 1e-5


@settings(deadline=None, max_examples=25)
@given(seed=st.integers(0, 2**16), scale=st.floats(0.0, 0.01))
def test_rigid_offset_is_the_centroid_shift_and_the_best_turn(seed, scale):
    """Against float64: the centroids' difference, and the angle of a brute-force
    search for the best turn about the centroid; a rigid motion gives itself back."""
    rng = np.random.default_rng(seed)
    desired = np.c_[rng.uniform(-0.1, 0.1, (4, 2)), np.zeros(4)]
    th, t = rng.uniform(-0.3, 0.3), rng.uniform(-0.05, 0.05, 2)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    cur = desired.copy()  # desired = R (cur - c) + c + shift, c the current centroid
    cur[:, :2] = (desired[:, :2] - t) @ rot + scale * rng.normal(size=(4, 2))
    got = np.asarray(rigid_offset_xy(jnp.asarray(cur, jnp.float32), jnp.asarray(desired)))
    c0, d0 = cur[:, :2] - cur[:, :2].mean(0), desired[:, :2] - desired[:, :2].mean(0)
    grid = np.linspace(-np.pi, np.pi, 200001)
    res = [np.sum((c0 @ np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]).T - d0) ** 2)
           for a in grid[::100]]  # fmt: skip
    a0 = grid[::100][int(np.argmin(res))]
    fine = np.linspace(a0 - 4e-3, a0 + 4e-3, 8001)
    cs, sn = np.cos(fine)[:, None], np.sin(fine)[:, None]
    err = np.sum((cs * c0[:, 0] - sn * c0[:, 1] - d0[:, 0]) ** 2
                 + (sn * c0[:, 0] + cs * c0[:, 1] - d0[:, 1]) ** 2, axis=1)  # fmt: skip
    np.testing.assert_allclose(got[:2], desired[:, :2].mean(0) - cur[:, :2].mean(0), atol=1e-6)
    assert got[2] == pytest.approx(fine[np.argmin(err)], abs=2e-5)
    if scale == 0.0:  # desired = R cur + t: the centroid moves by (R - I) c + t
        np.testing.assert_allclose(got[2], th, atol=2e-5)
        c = cur[:, :2].mean(0)
        np.testing.assert_allclose(got[:2], (rot - np.eye(2)) @ c + t, atol=1e-6)


@settings(deadline=None, max_examples=25)
@given(
    seed=st.integers(0, 2**16),
    sx=st.floats(0.8, 1.25),
    sy=st.floats(0.8, 1.25),
    noise=st.floats(0.0, 0.01),
)
def test_print_strain_matches_a_float64_reference(seed, sx, sy, noise):
    """Marks stretched by (sx, sy) along the board's axes, then rotated and moved:
    the stretch comes back and the affine floor is zero without noise; with noise,
    both equal a float64 least-squares fit (numpy lstsq, scipy-free polar via
    eigh), and the affine floor never exceeds the rigid floor."""
    rng = np.random.default_rng(seed)
    desired = np.c_[rng.uniform(-0.12, 0.12, (4, 2)), np.zeros(4)]
    th, t = rng.uniform(-0.2, 0.2), rng.uniform(-0.05, 0.05, 2)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    c = desired[:, :2].mean(0)
    moved = desired.copy()
    moved[:, :2] = ((desired[:, :2] - c) * [sx, sy]) @ rot.T + c + t
    moved[:, :2] += noise * rng.normal(size=(4, 2))
    floor, stretch = print_strain_xy(jnp.asarray(moved, jnp.float32), jnp.asarray(desired))
    # float64 reference
    d0 = desired[:, :2] - c
    c0 = moved[:, :2] - moved[:, :2].mean(0)
    a = np.linalg.lstsq(d0, c0, rcond=None)[0].T  # current ~ A desired
    w, v = np.linalg.eigh(a.T @ a)
    s_ref = v @ np.diag(np.sqrt(w)) @ v.T  # A = R S, S = sqrt(A^T A)
    b = np.linalg.lstsq(c0, d0, rcond=None)[0]
    floor_ref = np.sqrt(np.mean(np.sum((c0 @ b - d0) ** 2, -1)))
    cond = np.linalg.cond(d0.T @ d0)
    tol = 1e-5 * max(1.0, cond / 100)
    np.testing.assert_allclose(np.asarray(stretch), np.diag(s_ref), atol=tol)
    assert float(floor) == pytest.approx(floor_ref, abs=2e-5)
    assert float(floor) <= float(rigid_floor_xy(jnp.asarray(moved), jnp.asarray(desired))) + 2e-5
    if noise == 0.0:
        np.testing.assert_allclose(np.asarray(stretch), [sx, sy], atol=tol)
        assert float(floor) < 2e-5
    # jit and vmap give the plain call's values
    jf, js = jax.jit(print_strain_xy)(jnp.asarray(moved), jnp.asarray(desired))
    vf, vs = jax.vmap(print_strain_xy, (0, None))(jnp.asarray(moved)[None], jnp.asarray(desired))
    np.testing.assert_allclose([float(jf), float(vf[0])], float(floor), atol=1e-6)
    np.testing.assert_allclose(np.stack([js, vs[0]]), np.stack([stretch] * 2), atol=1e-6)


def test_print_strain_of_collinear_marks_is_flagged_by_an_identity_map():
    """Collinear taught marks (no 2D fit): stretch (1, 1) and a finite floor."""
    desired = jnp.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0]])
    moved = desired.at[:, 1].add(jnp.array([0.0, 0.01, -0.01, 0.0]))
    floor, stretch = print_strain_xy(moved, desired)
    np.testing.assert_allclose(np.asarray(stretch), [1.0, 1.0])
    assert np.isfinite(float(floor))


@settings(deadline=None, max_examples=25)
@given(seed=st.integers(0, 2**16), scale=st.floats(0.0, 0.02), drift=st.floats(0.0, 0.03))
def test_skeleton_bound_matches_a_float64_reference(seed, scale, drift):
    """On the board's top (where unfolding is a projection) the bound is the feature
    RMSE after the float64 SVD fit of the valid skeleton vertices: zero when skeleton
    and features move rigidly together, the features' own drift when only they move.
    Masked vertices, however far off, do not count."""
    rng = np.random.default_rng(seed)
    n, n_valid = 8, 5
    goal_sk = np.c_[rng.uniform(-0.25, 0.25, (n, 1)), rng.uniform(-0.12, 0.12, (n, 1)),
                    np.zeros((n, 1))]  # fmt: skip
    goal_f = np.c_[rng.uniform(-0.1, 0.1, (4, 2)), np.zeros(4)]
    th, t = rng.uniform(-0.1, 0.1), rng.uniform(-0.02, 0.02, 2)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    sk, f = goal_sk.copy(), goal_f.copy()
    sk[:, :2] = goal_sk[:, :2] @ rot.T + t + scale * rng.normal(size=(n, 2))
    sk[n_valid:, :2] += 0.05  # masked out: must not move the fit
    shift = drift * np.array([np.cos(seed), np.sin(seed)])
    f[:, :2] = goal_f[:, :2] @ rot.T + t + shift
    ids = np.arange(n, dtype=np.int32)
    mask = ids < n_valid
    # the fit maps current onto goal: invert it for the features, in float64
    r, tt = kabsch_svd_reference(sk[:n_valid, :2], goal_sk[:n_valid, :2])
    want = np.sqrt(np.mean(np.sum((f[:, :2] @ r.T + tt - goal_f[:, :2]) ** 2, -1)))
    args = [jnp.asarray(a, jnp.float32) for a in (sk, f, goal_sk, goal_f)]
    got = float(skeleton_bound_xy(*args, jnp.asarray(ids), jnp.asarray(mask), Platen()))
    assert got == pytest.approx(want, abs=2e-5)
    if scale == 0.0:
        assert got == pytest.approx(drift, abs=2e-5)  # the fit undoes the rigid part
    # jit and vmap agree with the plain call
    jitted = jax.jit(skeleton_bound_xy)(*args, jnp.asarray(ids), jnp.asarray(mask), Platen())
    assert float(jitted) == pytest.approx(got, abs=1e-6)
    both = jax.vmap(skeleton_bound_xy, (0, 0, None, None, None, None, None))(
        jnp.stack([args[0]] * 2), jnp.stack([args[1]] * 2), *args[2:],
        jnp.asarray(ids), jnp.asarray(mask), Platen(),
    )  # fmt: skip
    np.testing.assert_allclose(np.asarray(both), got, rtol=0, atol=1e-6)


def test_skeleton_bound_without_a_valid_fit_is_the_plain_rmse():
    """Fewer than 2 valid vertices: no fit (identity), the plain feature RMSE, finite."""
    rng = np.random.default_rng(0)
    sk, goal_sk = rng.normal(size=(6, 3)), rng.normal(size=(6, 3))
    f, goal_f = rng.normal(size=(4, 3)) * 0.1, rng.normal(size=(4, 3)) * 0.1
    ids = jnp.arange(6, dtype=jnp.int32)
    mask = jnp.zeros(6, bool).at[2].set(True)
    args = [jnp.asarray(a, jnp.float32) for a in (sk, f, goal_sk, goal_f)]
    got = float(skeleton_bound_xy(*args, ids, mask, Platen()))
    assert got == pytest.approx(float(feature_rmse_xy(args[1], args[3])), abs=1e-6)


def test_candidates_lie_in_their_ranges():
    cfg = TuneConfig(candidates=200)
    c = sample_candidates(jax.random.PRNGKey(0), cfg)
    k_min, k_max = np.asarray(c.k_min), np.asarray(c.k_max)
    assert np.all((k_min >= 0.2) & (k_min <= 1.5)) and np.all(k_max >= k_min)
    assert np.all((k_max >= 0.5) & (k_max <= 3.0 + 1e-6))
    eps, tol = np.asarray(c.epsilon), np.asarray(c.tolerance)
    assert np.all((eps[:, 0] >= 0.002 - 1e-7) & (eps[:, 0] <= 0.03 + 1e-7))
    assert np.all((tol[:, 2] >= 0.003) & (tol[:, 2] <= 0.02)) and np.all(eps[:, 0] == eps[:, 1])
    stall = np.asarray(c.stall_ratio)
    assert np.all((stall >= 0.8) & (stall <= 1.0)) and np.ptp(stall) > 0.1
    off = sample_candidates(
        jax.random.PRNGKey(0), TuneConfig(candidates=5, stall_ratio=(np.inf,) * 2)
    )
    assert np.all(np.isinf(np.asarray(off.stall_ratio)))  # the paper's loop
    with pytest.raises(ValueError, match="range"):
        TuneConfig(k_min=(0.5, 0.1))
    for bad in ((0.9, np.inf), (0.0, 1.0), (1.0, 0.9)):
        with pytest.raises(ValueError, match="stall_ratio"):
            TuneConfig(stall_ratio=bad)
    # the swing compensation: fixed at Eq. 17's 1 unless given a range, drawn on its
    # own so that the other gains of a seed do not change with it
    assert np.all(np.asarray(c.swing_compensation) == 1.0)
    swung = TuneConfig(candidates=200, swing_compensation=(0.0, 1.0))
    sw = sample_candidates(jax.random.PRNGKey(0), swung)
    swing = np.asarray(sw.swing_compensation)
    assert np.all((swing >= 0) & (swing <= 1)) and np.ptp(swing) > 0.5
    for name in ("k_min", "k_max", "epsilon", "tolerance", "stall_ratio"):
        np.testing.assert_array_equal(getattr(sw, name), getattr(c, name))
    for bad in ((-0.1, 1.0), (0.5, 1.2), (0.8, 0.2)):
        with pytest.raises(ValueError, match="swing_compensation"):
            TuneConfig(swing_compensation=bad)


def test_gains_file_round_trip_and_bad_files(tmp_path):
    p = ServoParams(k_min=0.7, k_max=1.9, epsilon=jnp.array([0.004, 0.004, 0.02]))
    path = str(tmp_path / "g.json")
    save_gains(path, p, note="x")
    q = load_gains(path)
    assert float(q.k_min) == pytest.approx(0.7) and float(q.k_max) == pytest.approx(1.9)
    np.testing.assert_allclose(q.epsilon, [0.004, 0.004, 0.02], rtol=1e-6)
    assert int(q.max_regional_loops) == 10
    assert float(q.swing_compensation) == 1.0  # absent from older files: Eq. 17
    save_gains(path, p.replace(swing_compensation=0.25))
    assert float(load_gains(path).swing_compensation) == pytest.approx(0.25)
    np.testing.assert_array_equal(q.plant, np.eye(3))  # absent: the rigid garment
    plant = jnp.array([[0.35, 0.04, 0.01], [0.15, 0.9, 0.07], [-0.2, -1.1, -0.03]])
    save_gains(path, p.replace(plant=plant, plant_damping=0.01, plant_radius=0.11))
    q = load_gains(path)
    np.testing.assert_allclose(q.plant, plant, rtol=1e-6)
    assert float(q.plant_damping) == pytest.approx(0.01)
    assert float(q.plant_radius) == pytest.approx(0.11)
    with pytest.raises(GainsFileError, match="no such"):
        load_gains(str(tmp_path / "missing.json"))
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(GainsFileError, match="not a JSON"):
        load_gains(str(bad))
    for servo, msg in (
        ({"k_min": 2.0, "k_max": 1.0}, "k_min <= k_max"),
        ({"epsilon": [1, 2]}, "3 values"),
        ({"k_min": float("nan")}, "finite"),
        ({"max_inner_ticks": 2.5}, "integer"),
        ({"gain": 1}, "unknown"),
        ({"swing_compensation": 1.5}, r"\[0, 1\]"),
        ({"swing_compensation": float("nan")}, "finite"),
        ({"plant": [[1, 0], [0, 1]]}, "3 x 3"),
        ({"plant": [[1, 0, 0], [0, 1, 0], [0, 0, float("nan")]]}, "finite"),
        ({"plant": [[1, 0, 0], [0, 1, 0], [0, 0, 0]]}, "singular"),
        ({"plant_damping": -1.0}, "plant_damping"),
        ({"plant_radius": 0.0}, "plant_radius"),
    ):
        bad.write_text(json.dumps({"version": 1, "servo": servo}))
        with pytest.raises(GainsFileError, match=msg):
            load_gains(str(bad))


def test_tune_resumes_to_the_same_result_and_validates_its_finalists(tmp_path, capsys):
    # The setup of `test_a_trial_does_not_depend_on_how_trials_are_batched` (batch 2,
    # global): one compiled trial runner serves both tests.
    cfg = TuneConfig(
        method="global",
        candidates=3,
        trials_per_candidate=1,
        batch_size=2,
        spacing=0.08,
        num_ticks=2,
        steps_per_tick=8,
        num_substeps=2,
        dress_steps=8,
        finalists=2,
        validation_trials=1,
    )
    # 3 search trials in batches of 2, then the 2 finalists and the default gains on 1
    # validation start
    part = tune(cfg, str(tmp_path / "a"), progress=False, stop_after=1)
    assert part == {"done": 2, "total": 6}
    part = tune(cfg, str(tmp_path / "a"), progress=False, stop_after=2)  # into validation
    assert part == {"done": 5, "total": 6}
    resumed = tune(cfg, str(tmp_path / "a"), progress=False)
    whole = tune(cfg, str(tmp_path / "b"), progress=False)
    for key in ("all_median_rmse_mm", "validation"):
        a = [r["median_rmse_mm"] for r in resumed[key]] if key == "validation" else resumed[key]
        b = [r["median_rmse_mm"] for r in whole[key]] if key == "validation" else whole[key]
        np.testing.assert_allclose(a, b, rtol=1e-5)
    assert np.all(np.isfinite(whole["all_median_rmse_mm"]))
    # the finalist is the lowest search median; the last row is the default gains
    rows = whole["validation"]
    order = np.argsort(whole["all_median_rmse_mm"], kind="stable")
    assert [r["candidate"] for r in rows] == [int(order[0]), int(order[1]), -1]
    assert rows[-1]["search_median_rmse_mm"] is None
    assert rows[-1]["k_min"] == pytest.approx(float(ServoParams().k_min))
    best = min(rows, key=lambda r: (r["median_rmse_mm"], r["mean_loops"]))
    assert whole["chosen"] == best["candidate"]
    chosen = load_gains(str(tmp_path / "a" / "gains.json"))
    assert float(chosen.k_min) == pytest.approx(best["k_min"])
    assert 0 < float(chosen.k_min) <= float(chosen.k_max)
    doc = json.loads((tmp_path / "a" / "gains.json").read_text())
    assert doc["median_rmse_mm"] == pytest.approx(best["median_rmse_mm"])
    with pytest.raises(ValueError, match="another configuration"):
        tune(TuneConfig(candidates=3, spacing=0.08), str(tmp_path / "a"), progress=False)
    # a damaged search state is reported and the search runs again to the same result
    for name, content in [
        ("text", b"garbage"),
        ("cut", (tmp_path / "a" / "search.npz").read_bytes()[:200]),
    ]:
        (tmp_path / name).mkdir()
        (tmp_path / name / "search.npz").write_bytes(content)
        again = tune(cfg, str(tmp_path / name), progress=False)
        np.testing.assert_allclose(
            again["all_median_rmse_mm"], whole["all_median_rmse_mm"], rtol=1e-5
        )
        assert "unreadable" in capsys.readouterr().out
    # The cloth's distance pass changes rounding only: a finished search reads back
    # under the other one (nothing is rerun), and a bad one is refused up front.
    again = tune(dataclasses.replace(cfg, distance_pass="fused"), str(tmp_path / "a"),
                 progress=False)  # fmt: skip
    assert again["chosen"] == whole["chosen"] and again["distance_pass"] == "fused"
    with pytest.raises(ValueError, match="distance_pass"):
        TuneConfig(distance_pass="magic")


def test_validation_trials_start_elsewhere_than_the_search():
    from s2g_jax.sim.tuning import VALIDATION_SEED_OFFSET

    search, _ = trial_starts(0, 4)
    val, _ = trial_starts(VALIDATION_SEED_OFFSET, 4)
    assert not np.any(np.all(np.isclose(np.asarray(search)[:, None], np.asarray(val)[None]), -1))


def test_a_trial_does_not_depend_on_how_trials_are_batched(taught_features, tiny_setup):
    from s2g_jax.sim.closed_loop import (
        TrialConfig,
        alignment_trials,
        run_alignment,
        taught_offset,
        taught_offsets,
    )

    # `test_tune_resumes_...` runs this setup at this batch size too (one compile).
    setup = tiny_setup(method="global")
    # 3 trials in batches of 2: (0, 1), then (2, 2), the last padded by repeating trial 2.
    one = run_alignment(setup, 3, 2, seed=5, progress=False)
    # The same starts in the other order, in one batch of the same compiled runner.
    offsets, keys = trial_starts(5, 3)
    order = np.array([2, 0])
    two = alignment_trials(setup)(offsets[order], keys[order], ServoParams(), TrialConfig())
    # The goal is the same for every trial however they are batched: the first
    # regional errors (measured against it) agree; a goal redrawn per batch would
    # move them by about the 1 mm estimate noise.
    np.testing.assert_allclose(one["first_errors"][order], two["first_errors"], rtol=0, atol=2e-5)
    # The outcome agrees too, up to rounding that the cloth amplifies a little.
    np.testing.assert_allclose(one["rmse"][order], two["rmse"], rtol=0, atol=1e-4)
    assert one["rmse"].shape == (3,) and np.all(np.isfinite(one["rmse"]))
    assert one["skeleton_bound"].shape == (3,) and np.all(np.isfinite(one["skeleton_bound"]))
    assert one["final_skeleton"].shape == (3, 46, 3)
    assert one["errors_per_tick"].shape == (3, 2, 1, 3)
    np.testing.assert_array_equal(one["errors_per_tick"][:, 0], one["first_errors"])
    # The pair-turn bound reaches the cell (traced: the same program). With moves short
    # enough to end within a tick and no turn allowed, the grasps are taken most of the
    # way back to y in these two ticks (the arms lag the goal), further than without it.
    from s2g_jax.sim.scene import Workspace, pair_turn

    assert one["final_tools"].shape == (3, 2, 3)
    run = alignment_trials(setup)
    fast = TrialConfig(move_duration=0.02)
    flat = run(
        offsets[order],
        keys[order],
        ServoParams(),
        fast.replace(workspace=Workspace(max_pair_turn=0.0)),
    )
    free = run(offsets[order], keys[order], ServoParams(), fast)
    turns = np.abs([float(pair_turn(t)) for t in flat["final_tools"]])
    free_turns = np.abs([float(pair_turn(t)) for t in free["final_tools"]])
    starts = np.abs(np.asarray(offsets[order])[:, 2])  # the dressing's turn
    assert np.all(turns < 0.3 * starts) and np.all(turns < free_turns - 0.004), (turns, free_turns)
    # The learned plant reaches the cell (traced as well): the first command is the
    # fixed plant's, so both runs see the same errors at both ticks; the second is
    # fitted to what the first did, so the trials end elsewhere.
    damped = ServoParams(plant_damping=0.01, plant_min_move=0.0)
    fixed = run(offsets[order], keys[order], damped, fast)
    learned = run(offsets[order], keys[order], damped.replace(plant_rate=1.0), fast)
    np.testing.assert_array_equal(learned["errors_per_tick"], fixed["errors_per_tick"])
    assert np.all(np.isfinite(learned["rmse"]))
    assert np.all(np.abs(learned["rmse"] - fixed["rmse"]) > 1e-6), (learned["rmse"], fixed["rmse"])
    assert set(np.unique(one["region_per_tick"])) <= {-1, 0}
    assert len(one["seconds"]) == 2
    # The goal is `dress_taught`'s taught state.

    taught = alignment_trials(setup).taught["features"]
    goal, offset = taught_features(setup)
    np.testing.assert_allclose(taught, goal, rtol=0, atol=1e-6)
    # ... dressed at one of `taught_offsets`, the one `taught_offset` reports
    np.testing.assert_allclose(taught_offset(setup), offset, rtol=0, atol=1e-9)
    assert np.min(np.abs(taught_offsets(16, 0.002) - offset).sum(1)) < 1e-8
    # A setup that only servos otherwise shares that taught state: not dressed again.
    from s2g_jax.sim.closed_loop import taught_state

    other = dataclasses.replace(setup, method="open_loop", regions="print", num_ticks=5)
    assert taught_state(other) is taught_state(setup)
    np.testing.assert_array_equal(taught_offset(other), taught_offset(setup))


def test_dressing_setup_keeps_every_dressing_field():
    from s2g_jax.sim.closed_loop import SERVO_FIELDS, AlignmentSetup, dressing_setup

    base = AlignmentSetup()
    changed = {"garment": "L-long", "spacing": 0.05, "num_substeps": 3, "free_steps": 7,
               "held_steps": 9, "pull": 0.03, "friction": 0.2, "side_friction": 0.5,
               "distance_pass": "fused", "distance_passes": 2}  # fmt: skip
    servo = {"method": "global", "regions": "board", "grasp_offset": 0.02, "num_ticks": 3,
             "steps_per_tick": 11}  # fmt: skip
    assert set(servo) == set(SERVO_FIELDS)
    fields = {f.name for f in dataclasses.fields(AlignmentSetup)}
    assert fields == set(changed) | set(servo) | {"shear_compliance"}
    # the servo's fields fall back to their defaults, each dressing field is kept
    assert dressing_setup(dataclasses.replace(base, **servo)) == base
    for name, value in changed.items():
        kept = dressing_setup(dataclasses.replace(base, **servo, **{name: value}))
        assert getattr(kept, name) == value and kept == dataclasses.replace(base, **{name: value})
    shear = dataclasses.replace(base, shear_compliance=1e-3)
    assert dressing_setup(shear) == shear


@settings(deadline=None, max_examples=25)
@given(st.integers(3, 9), st.integers(1, 4), st.integers(0, 2**31 - 1))
def test_medoid_matches_brute_force(k, minority, seed):
    from s2g_jax.sim.closed_loop import medoid

    pts = np.random.default_rng(seed).normal(size=(k, 4, 2))
    minority = min(minority, (k - 1) // 2)
    pts[:minority] += 10.0  # the smaller of two modes never holds the medoid
    pts = pts.astype(np.float32).astype(np.float64)
    rms = np.sqrt(np.mean((pts[:, None] - pts[None]) ** 2, axis=(2, 3)))  # (k, k)
    cost = rms.sum(1)
    got = int(medoid(jnp.asarray(pts, jnp.float32)))
    assert got >= minority and cost[got] <= cost.min() * (1 + 1e-5)  # float32 near-ties


def test_taught_offsets_fill_the_disc():
    from s2g_jax.sim.closed_loop import taught_offsets

    off = taught_offsets(16, 0.002)
    r = np.hypot(off[:, 0], off[:, 1])
    assert off.shape == (16, 3) and np.all(off[:, 2] == 0)
    assert r.max() <= 0.002 and len(np.unique(np.round(off[:, :2], 9), axis=0)) == 16
    # Even spread: every quadrant holds some.
    assert len({(x > 0, y > 0) for x, y in off[:, :2]}) == 4


@settings(max_examples=20, deadline=None)
@given(
    y=st.floats(-30, 30), angle=st.floats(-0.08, 0.08), k=st.floats(0.0, 0.006),
    seed=st.integers(0, 2**16),
)  # fmt: skip
def test_coupled_floor_is_the_best_coupled_move(y, angle, k, seed):
    """The closed form against a brute-force search over the y travel, with the marks
    moved exactly (turned about their centroid, shifted), in float64 NumPy."""
    rng = np.random.default_rng(seed)
    marks = rng.uniform(-100, 100, (4, 2))
    offset = np.array([rng.uniform(-20, 20), y, angle])
    got = float(coupled_floor_xy(jnp.asarray(offset), jnp.asarray(marks), k))
    c = marks - marks.mean(0)
    s = np.linspace(-80, 80, 16001)[:, None]  # y travel, 0.01 steps
    phi, ey = angle - k * s, y + s  # what is left after the travel (x taken out)
    cos, sin = np.cos(phi), np.sin(phi)
    moved_x = cos * c[:, 0] - sin * c[:, 1]
    moved_y = sin * c[:, 0] + cos * c[:, 1] + ey
    rmse = np.sqrt(np.mean((moved_x - c[:, 0]) ** 2 + (moved_y - c[:, 1]) ** 2, axis=1))
    # small-angle closed form: within 0.5 % (and the grid's step) of the exact minimum
    assert abs(got - rmse.min()) <= 5e-3 * rmse.min() + 2e-3, (got, rmse.min())
    if k == 0.0:  # uncoupled: the travel takes y out, the turn stays
        r = np.sqrt(np.mean(np.sum(c**2, 1)))
        np.testing.assert_allclose(got, r * abs(angle), rtol=1e-5, atol=1e-6)
    jitted = float(jax.jit(coupled_floor_xy)(jnp.asarray(offset), jnp.asarray(marks), k))
    np.testing.assert_allclose(jitted, got, rtol=1e-6)
