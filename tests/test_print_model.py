"""The print-from-skeleton model: fit against exact synthetic data and a float64
reference, SE(2) equivariance, jit/vmap, files, bad input, and its use in the loop."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from references import kabsch_svd_reference as _kabsch

from s2g_jax.geometry.platen import Platen, unfold_to_platen
from s2g_jax.servo import regional_errors
from s2g_jax.servo.print_model import (
    PrintModel,
    fit_print_model,
    load_print_model,
    predict_marks,
    print_model_meta,
    print_model_mismatch,
    save_print_model,
)

PLATEN = Platen()
V, IDS = 7, np.array([0, 2, 3, 5])  # a small skeleton, 4 anchors


def _rot(a):
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def _on_top(xy):
    """Points (…, 2) on the board's top (z = 3 mm), where unfolding is the identity."""
    return np.concatenate([xy, np.full((*xy.shape[:-1], 1), 0.003)], -1)


def _synthetic(rng, n, truth_w):
    """n states whose marks follow the model exactly: anchors = reference + noise;
    in the frame where they lie best on the reference (float64 Kabsch), marks =
    reference marks + offsets @ truth_w; then the state is moved by a random SE(2)."""
    ref = rng.uniform([-0.2, -0.1], [0.2, 0.1], (V, 2))
    ref_marks = rng.uniform([-0.1, -0.08], [0.1, 0.08], (4, 2))
    sk, mk = [], []
    for _ in range(n):
        s = ref + 0.01 * rng.standard_normal((V, 2))
        R, t = _kabsch(s[IDS], ref[IDS])
        x = (s[IDS] @ R.T + t - ref[IDS]).ravel()
        m = (ref_marks + (x @ truth_w).reshape(4, 2) - t) @ R  # back out of the frame
        R2, t2 = _rot(rng.uniform(-0.05, 0.05)), rng.uniform(-0.01, 0.01, 2)
        sk.append(s @ R2.T + t2)
        mk.append(m @ R2.T + t2)
    return _on_top(ref), _on_top(ref_marks), _on_top(np.array(sk)), _on_top(np.array(mk))


@settings(deadline=None, max_examples=10)
@given(st.integers(0, 2**31 - 1))
def test_fit_recovers_marks_that_are_linear_in_the_anchors(seed):
    rng = np.random.default_rng(seed)
    w = 0.5 * rng.standard_normal((2 * len(IDS), 8))
    ref, ref_marks, sk, mk = _synthetic(rng, 60, w)
    model = fit_print_model(sk[:40], mk[:40], ref, ref_marks, IDS, PLATEN, ridge=0.0)
    pred = np.asarray(jax.vmap(predict_marks, in_axes=(None, 0, None))(model, sk[40:], PLATEN))
    base = np.sqrt(np.mean(np.sum((mk[40:, :, :2] - ref_marks[:, :2]) ** 2, -1)))
    err = np.sqrt(np.mean(np.sum((pred - mk[40:, :, :2]) ** 2, -1)))
    assert err < 0.01 * base and err < 2e-5  # 0.02 mm against centimetres of offset


def _reference_fit(sk, mk, ref, ref_marks, ridge):
    """Float64 NumPy: each state's anchors fitted onto the reference, then ridge
    regression of the mark offsets on the anchor offsets in that frame (normal
    equations; the pseudo-inverse gives the minimum-norm weights at ridge 0)."""
    xs, ys = [], []
    for s, m in zip(sk[:, IDS, :2], mk[..., :2], strict=True):
        R, t = _kabsch(s, ref[IDS, :2])
        xs.append((s @ R.T + t - ref[IDS, :2]).ravel())
        ys.append((m @ R.T + t - ref_marks[:, :2]).ravel())
    x, y = np.array(xs), np.array(ys)
    xc, yc = x - x.mean(0), y - y.mean(0)
    w = np.linalg.pinv(xc.T @ xc + ridge * np.eye(x.shape[1]), rcond=1e-10) @ xc.T @ yc
    return x.mean(0), y.mean(0), w


@settings(deadline=None, max_examples=10)
@given(st.integers(0, 2**31 - 1), st.sampled_from([0.0, 1e-4, 1e-2]))
def test_fit_matches_a_float64_reference(seed, ridge):
    rng = np.random.default_rng(seed)
    ref, ref_marks, sk, mk = _synthetic(rng, 30, rng.standard_normal((8, 8)))
    mk = mk + _on_top(0.002 * rng.standard_normal(mk[..., :2].shape)) * [1, 1, 0]
    model = fit_print_model(sk, mk, ref, ref_marks, IDS, PLATEN, ridge=ridge)
    xm, ym, w = _reference_fit(sk, mk, ref, ref_marks, ridge)
    np.testing.assert_allclose(model.x_mean, xm, atol=1e-6)
    np.testing.assert_allclose(model.y_mean, ym, atol=1e-6)
    np.testing.assert_allclose(model.weights, w, atol=2e-3 * (1 + np.abs(w).max()))


def _some_model(rng):
    ref, ref_marks, sk, mk = _synthetic(rng, 20, rng.standard_normal((8, 8)))
    return fit_print_model(sk, mk, ref, ref_marks, IDS, PLATEN, ridge=1e-3), sk


@settings(deadline=None, max_examples=10)
@given(st.integers(0, 2**31 - 1), st.floats(-0.3, 0.3), st.floats(-0.02, 0.02))
def test_predicted_marks_move_with_the_skeleton(seed, angle, shift):
    rng = np.random.default_rng(seed)
    model, sk = _some_model(rng)
    s = sk[0]
    R, t = _rot(angle), np.array([shift, -shift / 2])
    moved = _on_top(s[:, :2] @ R.T + t)
    a = np.asarray(predict_marks(model, jnp.asarray(s, jnp.float32), PLATEN))
    b = np.asarray(predict_marks(model, jnp.asarray(moved, jnp.float32), PLATEN))
    np.testing.assert_allclose(b, a @ R.T + t, atol=2e-5)


def test_jit_and_vmap_equal_the_plain_call():
    model, sk = _some_model(np.random.default_rng(3))
    sk = jnp.asarray(sk[:5], jnp.float32)
    plain = np.stack([np.asarray(predict_marks(model, s, PLATEN)) for s in sk])
    jitted = jax.jit(predict_marks)(model, sk[0], PLATEN)
    batched = jax.vmap(predict_marks, in_axes=(None, 0, None))(model, sk, PLATEN)
    np.testing.assert_allclose(jitted, plain[0], atol=1e-6)
    np.testing.assert_allclose(batched, plain, atol=1e-6)


def test_a_bad_skeleton_gives_marks_the_servo_refuses():
    model, sk = _some_model(np.random.default_rng(4))
    good = jnp.asarray(sk[0], jnp.float32)
    nan = good.at[IDS[0]].set(jnp.nan)
    collapsed = good.at[IDS].set(good[IDS[0]])  # every anchor on one point
    goal = jnp.pad(predict_marks(model, good, PLATEN), ((0, 0), (0, 1)))
    for bad in (nan, collapsed):
        marks = predict_marks(model, bad, PLATEN)
        assert not np.any(np.isfinite(np.asarray(marks)))
        cur = jnp.pad(marks, ((0, 0), (0, 1)))
        regions = jnp.arange(4)[None], jnp.ones((1, 4), bool)
        _, ok = regional_errors(cur, goal, *regions, PLATEN)
        assert not bool(ok[0])  # no motion: the servo's invalid-estimate path
    with pytest.raises(ValueError, match="skeleton"):
        predict_marks(model, jnp.zeros((V, 2)), PLATEN)


def test_fit_rejects_bad_input():
    rng = np.random.default_rng(5)
    ref, ref_marks, sk, mk = _synthetic(rng, 6, rng.standard_normal((8, 8)))
    fit = lambda *a, **k: fit_print_model(*a, PLATEN, **k)  # noqa: E731
    with pytest.raises(ValueError, match="N >= 2"):
        fit(sk[:1], mk[:1], ref, ref_marks, IDS)
    with pytest.raises(ValueError, match="marks"):
        fit(sk, mk[..., :2], ref, ref_marks, IDS)
    with pytest.raises(ValueError, match="anchor_ids"):
        fit(sk, mk, ref, ref_marks, [0])
    with pytest.raises(ValueError, match="anchor_ids"):
        fit(sk, mk, ref, ref_marks, [0, V])
    with pytest.raises(ValueError, match="finite"):
        fit(sk.copy() * np.nan, mk, ref, ref_marks, IDS)
    with pytest.raises(ValueError, match="ridge"):
        fit(sk, mk, ref, ref_marks, IDS, ridge=-1.0)


def test_file_round_trip_and_bad_files(tmp_path):
    model, _ = _some_model(np.random.default_rng(6))
    path = tmp_path / "pm.npz"
    save_print_model(str(path), model, ridge=1e-3, garment="M-short")
    back = load_print_model(str(path))
    assert print_model_meta(str(path)) == {"ridge": 1e-3, "garment": "M-short"}
    load_print_model(str(path), garment="M-short")  # fitted on that setup
    with pytest.raises(ValueError, match="does not fit this setup: fitted on garment M-short"):
        load_print_model(str(path), garment="M-long")
    with pytest.raises(ValueError, match="spacing not recorded"):
        load_print_model(str(path), garment="M-short", spacing=0.04)
    for name in ("anchor_ids", "ref_skeleton", "ref_marks", "x_mean", "y_mean", "weights"):
        np.testing.assert_array_equal(getattr(back, name), getattr(model, name))
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="zip"):
        load_print_model(str(tmp_path / "junk.npz"))
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not a print model"):
        load_print_model(str(tmp_path / "other.npz"))
    arrays = {k: np.asarray(getattr(model, k)) for k in PrintModel.__dataclass_fields__}
    np.savez(tmp_path / "cut.npz", **{**arrays, "weights": arrays["weights"][:3]})
    with pytest.raises(ValueError, match="weights"):
        load_print_model(str(tmp_path / "cut.npz"))
    with pytest.raises(FileNotFoundError):
        load_print_model(str(tmp_path / "missing.npz"))


def test_setup_mismatch_names_each_value_that_differs():
    meta = {"garment": "M-short", "spacing": 0.04, "ticks": 40}
    assert print_model_mismatch(meta, garment="M-short", spacing=0.04, ticks=40) == ""
    off = print_model_mismatch(meta, garment="M-long", spacing=0.04, ticks=12)
    assert off == "fitted on garment M-short, not M-long, ticks 40, not 12"
    # a file that does not say what it was fitted on fits nothing
    assert "steps_per_tick not recorded" in print_model_mismatch(meta, steps_per_tick=180)


def test_the_loop_servos_on_the_predicted_marks(tiny_setup):
    """With no estimate noise and a model that predicts the reference marks carried by
    the anchors' rigid motion, the print region's first error is the anchors' own
    rigid error: the same as the global servo's first error on those vertices."""
    from s2g_jax.sim.closed_loop import TrialConfig, alignment_trials, run_alignment
    from s2g_jax.sim.control_regions import global_skeleton, servo_skeleton

    glob = tiny_setup(method="global")
    cfg = TrialConfig(estimate_noise=0.0)
    ref_run = run_alignment(glob, 2, 2, seed=5, config=cfg, progress=False)
    taught = alignment_trials(glob).taught
    ids = np.asarray(global_skeleton(servo_skeleton(glob)).region_vertices)[0]
    ref2 = np.asarray(unfold_to_platen(jnp.asarray(taught["skeleton"]), PLATEN))[ids]
    m = len(ids)
    zero = PrintModel(
        jnp.asarray(ids, jnp.int32), jnp.asarray(ref2), jnp.asarray(taught["features"])[:, :2],
        jnp.zeros(2 * m), jnp.zeros(8), jnp.zeros((2 * m, 8)),
    )  # fmt: skip
    printed = tiny_setup(method="global", regions="print")
    run = run_alignment(
        printed, 2, 2, seed=5, config=TrialConfig(estimate_noise=0.0, print_model=zero),
        progress=False,
    )  # fmt: skip
    np.testing.assert_allclose(run["first_errors"], ref_run["first_errors"], rtol=0, atol=3e-5)
    assert np.all(np.isfinite(run["rmse"]))
    # a model that shifts the predicted marks by 1 cm in x asks for 1 cm less in x
    shifted = zero.replace(y_mean=jnp.tile(jnp.array([0.01, 0.0]), 4))
    run2 = run_alignment(
        printed, 2, 2, seed=5, config=TrialConfig(estimate_noise=0.0, print_model=shifted),
        progress=False,
    )  # fmt: skip
    d = run2["first_errors"] - run["first_errors"]
    assert np.all(np.abs(d[:, 0, 2]) < 1e-5)  # same rotation
    np.testing.assert_allclose(
        np.hypot(d[:, 0, 0], d[:, 0, 1]), 0.01, atol=2e-4
    )  # the 1 cm, turned by the frame's small rotation


def test_the_estimator_loop_servos_on_the_predicted_marks(tiny_setup):
    """The same with the shipped estimator in the loop: a zero model anchored on the
    estimated goal makes the print region's first error the board region's."""
    from s2g_jax.assets import ESTIMATOR, asset_path
    from s2g_jax.estimator import load_estimator
    from s2g_jax.servo import ServoParams
    from s2g_jax.sim.closed_loop import TrialConfig
    from s2g_jax.sim.control_regions import bound_vertices
    from s2g_jax.sim.estimator_loop import estimated_trials, loop_record

    est = load_estimator(asset_path(ESTIMATOR))
    board = tiny_setup(method="global", regions="board")
    offsets = np.array([[0.02, 0.0, 0.0], [0.0, 0.01, 0.02]], np.float32)
    keys = np.stack([np.asarray(jax.random.PRNGKey(i)) for i in range(2)])
    run_board = estimated_trials(est, board, keep_states=True)
    res = run_board(offsets, keys, ServoParams(), TrialConfig())
    ids = np.asarray(bound_vertices(board)[0])
    goal = np.asarray(unfold_to_platen(jnp.asarray(res["desired"]), PLATEN))[ids]
    m = len(ids)
    zero = PrintModel(
        jnp.asarray(ids, jnp.int32), jnp.asarray(goal),
        jnp.asarray(res["desired_features"])[:, :2],
        jnp.zeros(2 * m), jnp.zeros(8), jnp.zeros((2 * m, 8)),
    )  # fmt: skip
    printed = tiny_setup(method="global", regions="print")
    with pytest.raises(ValueError, match="print_model"):
        estimated_trials(est, printed)
    run = estimated_trials(est, printed, keep_states=True, print_model=zero)
    out = run(offsets, keys, ServoParams(), TrialConfig())
    # a record of one trial shows the board regions the model reads, not the marks
    # appended after the skeleton's vertices
    rec = loop_record(run, out, 1)
    assert [list(v) for v in rec.region_vertices] == [list(ids)]
    # ... and the marks the servo saw: the model's prediction from each estimate
    want = jax.vmap(lambda x: predict_marks(zero, x, PLATEN))(jnp.asarray(rec.estimates))
    assert rec.predicted_marks.shape == (len(rec.rmse), 4, 2)
    np.testing.assert_allclose(rec.predicted_marks, want, rtol=0, atol=1e-6)
    assert loop_record(run_board, res, 1).predicted_marks is None
    assert rec.rmse[0] == out["initial_rmse"][1]
    np.testing.assert_allclose(
        out["errors_per_tick"][:, 0], res["errors_per_tick"][:, 0], rtol=0, atol=3e-5
    )
    # the estimate error and the bounds stay the skeleton's
    np.testing.assert_allclose(out["estimate_error_mm"], res["estimate_error_mm"], atol=1e-4)
    # on the skeleton's own regions a model in the config is left out, not appended
    again = run_board(offsets, keys, ServoParams(), TrialConfig(print_model=zero))
    np.testing.assert_allclose(again["rmse"], res["rmse"], rtol=0, atol=1e-6)
