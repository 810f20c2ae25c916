"""The deployable estimator: exported == in process, file round trip, refusals."""

import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from s2g_jax.estimator import (
    INPUT_NAMES,
    OUTPUT_NAMES,
    ArtifactError,
    estimate,
    export_estimator,
    load_estimator,
    make_estimate_fn,
    vertex_errors,
)
from s2g_jax.skeleton import tshirt_skeleton
from s2g_jax.train import TrainConfig, evaluate, init_state, make_model, synthetic_batch_fn

NP, NS = 128, 8


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    sk = tshirt_skeleton("M")
    cfg = TrainConfig(width=32, heads=2, transformer_layers=1, gat_layers=1)
    model = make_model(cfg, sk)
    batch = synthetic_batch_fn(sk, 3, NP, NS)(jax.random.PRNGKey(0))
    params = init_state(cfg, model, batch).params
    path = str(tmp_path_factory.mktemp("est") / "estimator.s2g")
    export_estimator(path, model, params, NP, NS, num_iters=5)
    return model, params, batch, path


def test_exported_matches_in_process_for_any_batch_size(exported):
    model, params, batch, path = exported
    est = load_estimator(path)
    f = make_estimate_fn(model.apply, model.edges, num_iters=5)
    args = [np.asarray(batch[k]) for k in INPUT_NAMES]  # batch of 3
    out = est(*args)
    ref = dict(zip(OUTPUT_NAMES, jax.jit(jax.vmap(lambda *a: f(params, *a)))(*args), strict=True))
    for k in ("x_raw", "valid", "num_points", "num_segments"):
        np.testing.assert_allclose(np.asarray(out[k], float), np.asarray(ref[k], float), atol=1e-5)
    _close_refined(out["x"], ref["x"])
    # Batch 1 of the same symbolic-batch program gives the first row of batch 3, and
    # the plain one-observation call agrees with it.
    one_args = [a[:1] for a in args]
    first = est(*one_args)
    for k in OUTPUT_NAMES:
        assert first[k].shape == (1, *out[k].shape[1:]) and first[k].dtype == out[k].dtype
    for k in ("x_raw", "valid", "num_points", "num_segments"):
        np.testing.assert_allclose(np.asarray(first[k], float), np.asarray(out[k][:1], float),
                                   atol=1e-5)  # fmt: skip
    _close_refined(first["x"], out["x"][:1])
    one = estimate(model, params, {k: batch[k][0] for k in INPUT_NAMES}, num_iters=5)
    _close_refined(one["x"][None], first["x"])
    # small batches travel packed into one buffer; the per-array path agrees
    est.pack_max_batch = 0
    unpacked = est(*one_args)
    est.pack_max_batch = 16
    for k in OUTPUT_NAMES:
        assert unpacked[k].dtype == first[k].dtype and unpacked[k].shape == first[k].shape
    for k in ("x_raw", "valid", "num_points", "num_segments", "seam_distance"):
        np.testing.assert_allclose(np.asarray(unpacked[k], float), first[k], atol=1e-5)
    _close_refined(unpacked["x"], first["x"])


def test_refinement_settings_are_compiled_in_and_recorded(exported, tmp_path):
    from s2g_jax.geometry import RefineParams

    model, params, batch, _ = exported
    rp = RefineParams(delta=0.005, lambda_len=0.3)
    path = str(tmp_path / "delta.s2g")
    header = export_estimator(path, model, params, NP, NS, num_iters=5, refine_params=rp)
    assert header["refine"]["delta"] == pytest.approx(0.005)
    assert header["refine"]["lambda_len"] == pytest.approx(0.3)
    est = load_estimator(path)
    assert est.header["refine"] == header["refine"]
    args = [np.asarray(batch[k])[:2] for k in INPUT_NAMES]
    f = make_estimate_fn(model.apply, model.edges, rp, num_iters=5)
    ref = dict(zip(OUTPUT_NAMES, jax.jit(jax.vmap(lambda *a: f(params, *a)))(*args), strict=True))
    _close_refined(est(*args)["x"], ref["x"])


def test_bfloat16_network_export_matches_the_bfloat16_model(exported, tmp_path):
    import jax.numpy as jnp

    model, params, batch, f32_path = exported
    path = str(tmp_path / "bf16.s2g")
    header = export_estimator(path, model, params, NP, NS, num_iters=5, network_dtype="bfloat16")
    est = load_estimator(path)
    assert header["network_dtype"] == est.header["network_dtype"] == "bfloat16"
    assert all(w.dtype == np.float32 for w in est.weights)  # weights stay float32
    args = [np.asarray(batch[k])[:2] for k in INPUT_NAMES]
    m16 = model.clone(dtype=jnp.bfloat16)
    raw16 = jax.jit(jax.vmap(lambda *a: m16.apply(params, *a)))(*args)
    out, out32 = est(*args), load_estimator(f32_path)(*args)
    np.testing.assert_allclose(out["x_raw"], raw16, atol=1e-5)
    # bfloat16 rounding moves the raw skeleton, but not by centimetres
    d = np.linalg.norm(out["x_raw"] - out32["x_raw"], axis=-1)
    assert 0 < d.max() < 0.02, d.max()
    with pytest.raises(ValueError, match="network_dtype"):
        export_estimator(path, model, params, NP, NS, network_dtype="float16")


def _close_refined(a, b):
    """Refined skeletons of two XLA compilations of the same function. The refinement
    makes discrete choices (Omega, each point's candidate edge, the sign of the
    edge-length term's absolute value) and Adam normalises its steps, so float-level
    differences between compilations can flip a choice and move a vertex by up to a
    few learning-rate steps (1 mm each); measured up to 5.8 mm on an untrained
    network whose raw skeleton is far from the data. Most vertices agree closely."""
    d = np.linalg.norm(np.asarray(a, float) - np.asarray(b, float), axis=-1)
    assert np.median(d) < 2e-3 and np.mean(d < 1e-3) > 0.5 and d.max() < 1e-2, (
        np.median(d),
        d.max(),
    )


def test_empty_observation_is_flagged_not_nan(exported):
    _, _, batch, path = exported
    est = load_estimator(path)
    args = [np.asarray(batch[k])[:1] for k in INPUT_NAMES]
    args[1] = np.zeros_like(args[1])
    args[4] = np.zeros_like(args[4])
    args[0] = np.full_like(args[0], np.nan)
    out = est(*args)
    assert not out["valid"][0]
    assert np.all(np.isfinite(out["x"]))
    assert out["num_points"][0] == 0


def test_an_empty_batch_gives_empty_outputs(exported):
    _, _, batch, path = exported
    est = load_estimator(path)
    one = est(*[np.asarray(batch[k])[:1] for k in INPUT_NAMES])
    out = est(*[np.asarray(batch[k])[:0] for k in INPUT_NAMES])
    assert set(out) == set(OUTPUT_NAMES)
    for k in OUTPUT_NAMES:  # batch 0, each output's own shape and dtype
        assert out[k].shape == (0, *one[k].shape[1:]) and out[k].dtype == one[k].dtype, k


def test_corrupt_truncated_and_mismatched_artifacts_are_refused(exported, tmp_path):
    _, _, batch, path = exported
    data = open(path, "rb").read()
    bad = tmp_path / "flipped.s2g"
    b = bytearray(data)
    b[len(b) // 2] ^= 0x55
    bad.write_bytes(bytes(b))
    with pytest.raises(ArtifactError):
        load_estimator(str(bad))
    cut = tmp_path / "cut.s2g"
    cut.write_bytes(data[: len(data) // 3])
    with pytest.raises(ArtifactError):
        load_estimator(str(cut))
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(ArtifactError, match="not an s2g_jax"):
        load_estimator(str(other))
    for name, content in [("text.s2g", b"garbage\n"), ("empty.s2g", b"")]:
        (tmp_path / name).write_bytes(content)  # np.load would read these as pickles
        with pytest.raises(ArtifactError, match=r"not an s2g_jax .*not a zip archive"):
            load_estimator(str(tmp_path / name))
    np.save(tmp_path / "array.npy", np.zeros(3))
    with pytest.raises(ArtifactError, match="not a zip archive"):
        load_estimator(str(tmp_path / "array.npy"))
    with pytest.raises(FileNotFoundError, match="s2g export"):
        load_estimator(str(tmp_path / "none.s2g"))
    est = load_estimator(path)
    args = [np.asarray(batch[k])[:1] for k in INPUT_NAMES]
    with pytest.raises(ArtifactError, match="exported for 128 points"):
        est(args[0][:, :64], *args[1:])


def test_loading_needs_only_jax_and_numpy(exported):
    _, _, _batch, path = exported
    code = (
        "import sys, numpy as np\n"
        "from s2g_jax.estimator import load_estimator\n"
        f"est = load_estimator({path!r})\n"
        f"out = est(np.zeros((2, {NP}, 3), np.float32), np.ones((2, {NP}), bool),"
        f" np.zeros((2, {NS}, 2, 3), np.float32), np.zeros((2, {NS}), np.int32),"
        f" np.zeros((2, {NS}), bool))\n"
        "assert out['x'].shape == (2, 46, 3)\n"
        "bad = [m for m in sys.modules if m.startswith(('flax', 'optax', 'orbax', 's2g_jax.nets',"
        " 's2g_jax.train', 's2g_jax.geometry'))]\n"
        "assert not bad, bad\n"
        "print('ok')\n"
    )
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "ok" in r.stdout


def test_vertex_errors_match_evaluate_and_the_exported_estimator(exported):
    model, params, batch, path = exported
    res = vertex_errors(model, params, [batch], num_iters=5)
    ev = evaluate(model, params, [batch])
    np.testing.assert_allclose(res["raw_median_mm"], ev["vertex_median_mm"], rtol=1e-4)
    np.testing.assert_allclose(res["raw_p95_mm"], ev["vertex_p95_mm"], rtol=1e-4)
    out = load_estimator(path)(*[np.asarray(batch[k]) for k in INPUT_NAMES])
    err = np.linalg.norm(np.asarray(out["x"], float) - np.asarray(batch["x_gt"], float), axis=-1)
    np.testing.assert_allclose(res["refined_median_mm"], np.median(err) * 1000, rtol=0.05)


def test_fewer_slots_are_padded_and_more_are_refused(exported):
    _, _, batch, path = exported
    est = load_estimator(path)
    a = {k: np.asarray(batch[k])[:2].copy() for k in INPUT_NAMES}
    # Keep 5 of the 8 segment slots and 100 of the 128 point slots; the full-size
    # reference holds garbage, masked out, in the slots the short input lacks.
    keep_s, keep_p = 5, 100
    a["segment_mask"][:, keep_s:] = False
    a["segments"][:, keep_s:] = 7.0
    a["point_mask"][:, keep_p:] = False
    a["points"][:, keep_p:] = -3.0
    ref = est(*[a[k] for k in INPUT_NAMES])
    short = {k: a[k][:, :keep_p] if k.startswith("point") else a[k][:, :keep_s] for k in a}
    out = est(*[short[k] for k in INPUT_NAMES])
    for k in ("x_raw", "valid", "num_points", "num_segments", "seam_distance"):
        np.testing.assert_allclose(np.asarray(out[k], float), np.asarray(ref[k], float), atol=1e-5)
    _close_refined(out["x"], ref["x"])
    assert np.all(out["num_segments"] <= keep_s) and np.all(out["num_points"] <= keep_p)
    more = {k: np.concatenate([a[k], a[k][:, :1]], 1) if "segment" in k else a[k] for k in a}
    with pytest.raises(ArtifactError, match="at most 8"):
        est(*[more[k] for k in INPUT_NAMES])


def test_a_program_that_fails_on_the_device_says_what_to_do(exported):
    """A runtime failure of the exported program points at re-exporting; one of the
    fused kernel (large batches under auto) points at refinement='exported'."""
    _, _, batch, path = exported
    args = [np.asarray(batch[k])[:2] for k in INPUT_NAMES]

    def fail(*_):
        raise jax.errors.JaxRuntimeError("INTERNAL: no kernel image for this device")

    est = load_estimator(path)
    est._packed_call = fail
    with pytest.raises(ArtifactError, match="s2g export --artifact"):
        est(*args)
    auto = load_estimator(path, interpret=True)  # the fused kernel, for every batch
    auto._packed_call = fail
    with pytest.raises(ArtifactError, match="refinement='exported'"):
        auto(*args)
    auto = load_estimator(path, interpret=True)
    auto.pack_max_batch, auto._call = 1, fail  # the large-batch path
    with pytest.raises(ArtifactError, match="refinement='exported'"):
        auto(*args)


def test_submitted_batches_give_the_calls_outputs_in_any_order(exported):
    """`submit` leaves batches in flight; their results, read in reverse order and
    twice, equal the blocking call's, on the packed and the large-batch path, and
    each frame's agrees with the in-process estimate of that observation alone."""
    model, params, batch, path = exported
    est = load_estimator(path)
    frames = [[np.asarray(batch[k])[i : i + 1] for k in INPUT_NAMES] for i in range(3)]
    frames.append([np.asarray(batch[k]) for k in INPUT_NAMES])  # a batch of 3
    want = [est(*f) for f in frames]
    for i in range(3):  # an independent reference: the Flax model in process
        alone = estimate(model, params, {k: batch[k][i] for k in INPUT_NAMES}, num_iters=5)
        np.testing.assert_allclose(want[i]["x_raw"][0], alone["x_raw"], atol=1e-5)
        _close_refined(want[i]["x"], alone["x"][None])
    for pack in (16, 1):  # 1: batches over one observation take the per-array path
        est.pack_max_batch = pack
        pending = [est.submit(*f) for f in frames]
        assert [p.batch for p in pending] == [1, 1, 1, 3]
        for p, w in reversed(list(zip(pending, want, strict=True))):
            for _ in range(2):
                got = p.result()
                assert got.keys() == w.keys()
                for k in w:
                    assert got[k].dtype == w[k].dtype and got[k].shape == w[k].shape
                    np.testing.assert_array_equal(got[k], w[k])
    empty = est.submit(*[f[:0] for f in frames[0]])
    assert empty.batch == 0 and empty.result()["x"].shape == (0, *want[0]["x"].shape[1:])
    est.pack_max_batch = 16
    mine = [a.copy() for a in frames[3]]  # the packed path copies its inputs at submit
    pending = est.submit(*mine)
    for a in mine:
        a[...] = 0  # a caller reusing its buffers for the next frame
    np.testing.assert_array_equal(pending.result()["x"], want[3]["x"])
    with pytest.raises(ArtifactError, match="expected shape"):
        est.submit(*[f[..., None] if i == 0 else f for i, f in enumerate(frames[0])])


def test_stream_reads_frames_as_it_sends_them_and_gives_each_calls_outputs(exported):
    _, _, batch, path = exported
    est = load_estimator(path)
    frames = [[np.asarray(batch[k])[i % 3 : i % 3 + 1] for k in INPUT_NAMES] for i in range(5)]
    want = [est(*f) for f in frames]
    pulled = []

    def camera():  # a source that logs how many frames were taken from it
        for i, f in enumerate(frames):
            pulled.append(i)
            yield f

    seen = []
    for out, w in zip(est.stream(camera(), depth=2), want, strict=True):
        seen.append(len(pulled))
        for k in w:
            np.testing.assert_array_equal(out[k], w[k])
    # two in flight and the next one read before the oldest is waited for; no more
    assert seen == [3, 4, 5, 5, 5]
    with pytest.raises(ValueError, match="depth"):
        next(est.stream(iter(frames), depth=0))


def test_a_failure_seen_when_the_result_is_read_says_what_to_do(exported):
    """A device error that surfaces only when a submitted batch's outputs are read
    (as asynchronous dispatch reports it) gets the same advice as one at dispatch."""
    _, _, batch, path = exported
    args = [np.asarray(batch[k])[:1] for k in INPUT_NAMES]

    class Failing:  # stands for device outputs whose computation failed
        def copy_to_host_async(self):  # queued at dispatch, as a jax.Array's is
            pass

        def __array__(self, *_, **__):
            raise jax.errors.JaxRuntimeError("INTERNAL: an illegal memory access")

    est = load_estimator(path)
    est._packed_call = lambda *_: Failing()
    pending = est.submit(*args)  # dispatch itself succeeds
    with pytest.raises(ArtifactError, match="s2g export --artifact"):
        pending.result()


@pytest.mark.parametrize("fused", [False, True])
def test_batched_estimate_fn_matches_the_per_observation_one(exported, fused):
    from s2g_jax.estimator import make_batched_estimate_fn

    model, params, batch, _ = exported
    args = [np.asarray(batch[k]) for k in INPUT_NAMES]
    one = make_estimate_fn(model.apply, model.edges, num_iters=5)
    ref = jax.jit(jax.vmap(lambda *a: one(params, *a)))(*args)
    f = make_batched_estimate_fn(model.apply, model.edges, num_iters=5, fused=fused,
                                 interpret=True)  # fmt: skip
    out = jax.jit(f)(params, *args)
    for name, a, b in zip(OUTPUT_NAMES, out, ref, strict=True):
        assert a.shape == b.shape, name
        if name == "x":  # another compiled program: rounding, amplified by Eq. 13
            _close_refined(a, b)
        else:
            np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), atol=1e-5,
                                       err_msg=name)  # fmt: skip


def test_loaded_fused_refinement_matches_the_exported_program(exported, tmp_path):
    import json

    from s2g_jax.estimator import _digest

    _, _, batch, path = exported
    args = [np.asarray(batch[k])[:2] for k in INPUT_NAMES]
    ref = load_estimator(path, refinement="exported")(*args)
    fused = load_estimator(path, refinement="fused", interpret=True)
    assert fused.refinement == "fused" and fused.program == "fused"
    # auto: the exported program here (no GPU); with the kernel available, the fused
    # one for every batch (the large-batch path here: pack_max_batch 0)
    assert load_estimator(path).program == "exported"
    auto = load_estimator(path, interpret=True)
    assert auto.program == "fused"
    auto.pack_max_batch = 0
    ref1 = {k: v[:1] for k, v in ref.items()}
    for out, want in ((fused(*args), ref), (auto(*[a[:1] for a in args]), ref1)):
        for k in OUTPUT_NAMES:
            assert out[k].shape == want[k].shape and out[k].dtype == want[k].dtype, k
        for k in ("x_raw", "valid", "num_points", "num_segments"):
            np.testing.assert_allclose(np.asarray(out[k], float), np.asarray(want[k], float),
                                       atol=1e-5, err_msg=k)  # fmt: skip
        _close_refined(out["x"], want["x"])
    with pytest.raises(ValueError, match="needs a GPU"):
        load_estimator(path, refinement="fused")  # this test runs on the CPU
    with pytest.raises(ValueError, match="refinement must be"):
        load_estimator(path, refinement="magic")

    # An artifact made before it carried the network program: loads as before, and
    # refuses the fused refinement with what to do.
    with np.load(path) as z:
        d = {k: z[k] for k in z.files}
    header = json.loads(d["header"].tobytes())
    del header["network_program"], d["exported_network"]
    hb = json.dumps(header, sort_keys=True).encode()
    weights = [d[k] for k in sorted(k for k in d if k.startswith("w"))]
    d["header"] = np.frombuffer(hb, np.uint8)
    d["sha256"] = np.frombuffer(_digest(hb, d["exported"].tobytes(), weights).encode(), np.uint8)
    old = str(tmp_path / "old.npz")
    np.savez(old, **d)
    np.testing.assert_array_equal(load_estimator(old)(*args)["x"], ref["x"])
    with pytest.raises(ArtifactError, match="no network program"):
        load_estimator(old, refinement="fused", interpret=True)
    # ... and one whose header claims a network program it does not hold is refused
    header["network_program"] = True
    hb = json.dumps(header, sort_keys=True).encode()
    d["header"] = np.frombuffer(hb, np.uint8)
    d["sha256"] = np.frombuffer(_digest(hb, d["exported"].tobytes(), weights).encode(), np.uint8)
    np.savez(old, **d)
    with pytest.raises(ArtifactError, match="disagree"):
        load_estimator(old)


@pytest.mark.parametrize("refinement", ["exported", "fused"])
def test_a_stored_estimator_program_gives_the_same_outputs(exported, tmp_path, refinement):
    """With a program store set, the estimator's program is exported into it on the
    first call and read back by a second load: the outputs equal plain jit's."""
    from s2g_jax import program_store as ps

    _, _, batch, path = exported
    args = [np.asarray(batch[k])[:2] for k in INPUT_NAMES]
    before = ps.program_store_folder()
    try:
        ps.enable_program_store(None)
        want = load_estimator(path, refinement=refinement, interpret=True)(*args)
        folder = ps.enable_program_store(tmp_path / "store")
        outs, written = [], []
        for _ in range(2):
            est = load_estimator(path, refinement=refinement, interpret=True)
            outs.append(est(*args))
            assert est._packed_call.unstorable is None
            (entry,) = folder.glob("*estimator.packed*")
            written.append(entry.stat().st_mtime_ns)
        assert written[0] == written[1]  # the second load read it, did not export again
    finally:
        ps.enable_program_store(before)
    for out in outs:
        for k in OUTPUT_NAMES:
            np.testing.assert_array_equal(out[k], want[k], err_msg=k)
