"""Training: loss goes down, a killed run resumes to the same curve, 2-device data
parallel gives the same losses, evaluation metrics are finite."""

import json
import os
import subprocess
import sys
import tempfile
import textwrap

import jax
import numpy as np
import pytest

from s2g_jax.skeleton import tshirt_skeleton
from s2g_jax.train import (
    TrainConfig,
    evaluate,
    make_model,
    synthetic_batch_fn,
    table1_losses,
    train,
)

SK = tshirt_skeleton("M")
TINY = dict(width=16, heads=2, transformer_layers=1, gat_layers=1, batch_size=4, log_every=1)


def batches():
    return synthetic_batch_fn(SK, 4, num_points=64, num_segments=8)


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    cfg = TrainConfig(steps=6, checkpoint_every=2, out_dir=str(out), **TINY)
    return train(cfg, SK, batches(), progress=False)[1]


def test_resume_after_kill_gives_the_same_loss_curve(tmp_path, full_run):
    full = full_run
    cfg_b = TrainConfig(steps=6, checkpoint_every=2, out_dir=str(tmp_path / "b"), **TINY)
    train(cfg_b, SK, batches(), stop_after=3, progress=False)  # "killed" after step 3
    state, rest = train(cfg_b, SK, batches(), progress=False)  # resumes from step 2
    assert [r["step"] for r in rest] == [3, 4, 5, 6]
    with open(os.path.join(cfg_b.out_dir, "metrics.jsonl")) as f:
        logged = [json.loads(line) for line in f]
    assert [r["step"] for r in logged] == [1, 2, 3, 4, 5, 6]
    np.testing.assert_allclose(
        [r["loss"] for r in logged], [r["loss"] for r in full], rtol=1e-6, atol=1e-9
    )
    assert int(state.step) == 6


def _damage(step_dir):
    """Zero the second half of every file of a checkpoint (a disk or copy fault)."""
    for root, _, files in os.walk(step_dir):
        for name in files:
            path = os.path.join(root, name)
            data = bytearray(open(path, "rb").read())
            data[len(data) // 2 :] = bytes(len(data) - len(data) // 2)
            open(path, "wb").write(bytes(data))


def test_a_damaged_checkpoint_is_set_aside_and_the_run_resumes_from_an_older_one(
    tmp_path, full_run
):
    from s2g_jax.train import CorruptCheckpointError

    cfg = TrainConfig(steps=6, checkpoint_every=2, out_dir=str(tmp_path / "run"), **TINY)
    train(cfg, SK, batches(), stop_after=4, progress=False)  # checkpoints 2 and 4
    ckpt = os.path.join(cfg.out_dir, "checkpoints")
    _damage(os.path.join(ckpt, "4"))
    with pytest.warns(UserWarning, match="checkpoint 4 cannot be read back"):
        state, rest = train(cfg, SK, batches(), progress=False)
    assert [r["step"] for r in rest] == [3, 4, 5, 6]  # from checkpoint 2
    np.testing.assert_allclose(
        [r["loss"] for r in rest], [r["loss"] for r in full_run[2:]], rtol=1e-6, atol=1e-9
    )
    assert int(state.step) == 6
    assert os.path.isdir(os.path.join(ckpt + "_corrupt", "4"))  # kept for a look
    # every checkpoint damaged: a clear error, not a traceback from deep in orbax
    for step in os.listdir(ckpt):
        _damage(os.path.join(ckpt, step))
    with pytest.warns(UserWarning), pytest.raises(CorruptCheckpointError, match="new --out-dir"):
        train(cfg, SK, batches(), progress=False)


def test_augmented_run_resumes_to_the_same_curve(tmp_path):
    kw = dict(steps=4, checkpoint_every=2, mirror_prob=0.5, max_rotation=0.1, **TINY)
    full = train(TrainConfig(out_dir=str(tmp_path / "a"), **kw), SK, batches(), progress=False)[1]
    cfg_b = TrainConfig(out_dir=str(tmp_path / "b"), **kw)
    train(cfg_b, SK, batches(), stop_after=3, progress=False)
    _, rest = train(cfg_b, SK, batches(), progress=False)
    assert [r["step"] for r in rest] == [3, 4]
    np.testing.assert_allclose(
        [r["loss"] for r in rest], [r["loss"] for r in full[2:]], rtol=1e-6, atol=1e-9
    )
    plain = train(
        TrainConfig(out_dir=str(tmp_path / "c"), **{**kw, "mirror_prob": 0.0, "max_rotation": 0.0}),
        SK, batches(), progress=False,
    )[1]  # fmt: skip
    assert not np.allclose([r["loss"] for r in plain], [r["loss"] for r in full])


def test_loss_decreases_and_evaluation_is_finite(tmp_path):
    cfg = TrainConfig(
        steps=30, checkpoint_every=30, learning_rate=3e-3, out_dir=str(tmp_path), **TINY
    )
    state, rows = train(cfg, SK, batches(), progress=False)
    first = np.mean([r["loss"] for r in rows[:5]])
    last = np.mean([r["loss"] for r in rows[-5:]])
    assert last < 0.7 * first
    model = make_model(cfg, SK)
    src = batches()
    m = evaluate(model, state.params, [src(jax.random.PRNGKey(100 + i)) for i in range(2)])
    assert all(np.isfinite(v) and v >= 0 for v in m.values())


def _table1_reference(x, g, edges, p, pm, s, sm):
    """Float64 NumPy: joint RMS scale of the valid points and endpoints, then Eq. 12's
    terms and the mean distance of each predicted vertex to the true skeleton's edges."""
    pts = np.concatenate([p[pm], s[sm].reshape(-1, 3)]).astype(np.float64)
    scale = np.sqrt(np.mean(np.sum((pts - pts.mean(0)) ** 2, -1)))
    x, g = x / scale, g / scale
    vtx = np.mean(np.sum((x - g) ** 2, -1))
    length = lambda y: np.linalg.norm(y[edges[:, 0]] - y[edges[:, 1]], axis=-1)  # noqa: E731
    edge = np.mean(np.abs(length(x) - length(g)))
    a, b = g[edges[:, 0]], g[edges[:, 1]]
    ab = b - a
    t = np.clip(np.einsum("ved,ed->ve", x[:, None] - a, ab) / np.sum(ab * ab, -1), 0, 1)
    d = np.linalg.norm(x[:, None] - (a + t[..., None] * ab), axis=-1)
    return vtx, edge, d.min(1).mean()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_table1_losses_match_a_float64_reference(seed):
    b = synthetic_batch_fn(SK, 1, num_points=64, num_segments=8)(jax.random.PRNGKey(seed))
    b = {k: np.array(v[0]) for k, v in b.items()}
    rng = np.random.default_rng(seed)
    b["point_mask"][rng.random(64) < 0.3] = False  # masked points must not count
    x = b["x_gt"] + rng.normal(0, 0.01, b["x_gt"].shape).astype(np.float32)
    obs = [b[k] for k in ("points", "point_mask", "segments", "segment_mask")]
    got = table1_losses(x, b["x_gt"], SK.edges, *obs)
    want = _table1_reference(x, b["x_gt"], np.asarray(SK.edges), *obs)
    np.testing.assert_allclose(np.array(got, np.float64), want, rtol=2e-4)


SCRIPT = textwrap.dedent(
    """
    import json, sys
    import jax
    jax.config.update("jax_platforms", "cpu")
    from s2g_jax.skeleton import tshirt_skeleton
    from s2g_jax.train import TrainConfig, synthetic_batch_fn, train
    sk = tshirt_skeleton("M")
    cfg = TrainConfig(steps=6, checkpoint_every=2, out_dir=sys.argv[1], width=16, heads=2,
                      transformer_layers=1, gat_layers=1, batch_size=4, log_every=1)
    _, rows = train(cfg, sk, synthetic_batch_fn(sk, 4, num_points=64, num_segments=8),
                    progress=False)
    refused = False
    if jax.device_count() > 1:
        try:
            train(TrainConfig(steps=1, batch_size=3, out_dir=sys.argv[1] + "x"), sk,
                  synthetic_batch_fn(sk, 3, num_points=64, num_segments=8), progress=False)
        except ValueError as e:
            refused = "divide" in str(e)
    out = {"devices": jax.device_count(), "loss": [r["loss"] for r in rows], "refused": refused}
    print(json.dumps(out))
    """
)


def test_two_device_data_parallel_matches_one_device(tmp_path, full_run):
    env = dict(
        os.environ,
        XLA_FLAGS=os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2",
        JAX_PLATFORMS="cpu",
        JAX_COMPILATION_CACHE_DIR=os.path.join(tempfile.gettempdir(), "s2g_jax_test_cache"),
    )
    res = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(tmp_path / "d2")],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["devices"] == 2
    np.testing.assert_allclose(out["loss"], [r["loss"] for r in full_run], rtol=1e-4)
    # a batch that does not split over the devices is refused with a clear error
    assert out["refused"]
