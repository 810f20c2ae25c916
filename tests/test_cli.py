"""The s2g command: help for each job, clear errors for what is missing."""

import types

import jax
import pytest

from s2g_jax.cli import ESTIMATE_IN_FLIGHT, main


@pytest.mark.parametrize("cmd", ["generate", "train", "eval", "export", "estimate", "tune", "demo"])
def test_help(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        main([cmd, "--help"])
    assert e.value.code == 0
    assert "usage: s2g" in capsys.readouterr().out


def test_eval_without_a_run_says_what_to_do(tmp_path, capsys):
    assert main(["eval", "--out-dir", str(tmp_path)]) == 2
    assert "train first" in capsys.readouterr().err


@pytest.mark.parametrize("kernel", ["fused"])
def test_demo_refuses_the_fused_cloth_off_a_gpu(tmp_path, capsys, kernel):
    with pytest.raises(SystemExit) as e:
        main(["demo", "--out", str(tmp_path), "--distance-pass", kernel])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "--sim-device split or default" in err and kernel in err  # the tests run on the CPU
    assert not any(tmp_path.iterdir())  # refused before anything ran


def test_demo_refuses_the_fused_refinement_off_a_gpu(tmp_path, capsys):
    out = tmp_path / "demo"
    with pytest.raises(SystemExit) as e:
        main(["demo", "--out", str(out), "--refinement", "fused"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "needs a GPU" in err and "--refinement exported" in err  # the tests run on the CPU
    assert not out.exists()  # refused before anything ran


def test_demo_places_the_cell_and_the_arms_as_sim_device_says():
    from s2g_jax.demo import _arms_device, _sim_device

    cpu = jax.devices("cpu")[0]  # the tests run on the CPU: auto is the CPU for both
    placed = {c: (_sim_device(c), _arms_device(c)) for c in ("auto", "split", "cpu", "default")}
    assert placed == {"auto": (None, None), "split": (None, cpu), "cpu": (cpu, None),
                      "default": (None, None)}  # fmt: skip


def test_demo_refuses_bad_estimator_and_gains_files_before_running(tmp_path, capsys):
    bad = tmp_path / "bad.s2g"
    bad.write_text("garbage")
    gains = tmp_path / "gains.json"
    gains.write_text("[]")
    out = tmp_path / "demo"
    for flag, path, says in [
        ("--estimator", bad, "not an s2g_jax estimator artifact"),
        ("--estimator", tmp_path / "none.s2g", "s2g export"),
        ("--gains", gains, "gains file"),
    ]:
        with pytest.raises(SystemExit) as e:
            main(["demo", "--out", str(out), flag, str(path)])
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert says in err and str(path) in err, err
        assert not out.exists()  # refused before anything ran


def test_demo_refuses_a_print_model_of_another_setup_before_running(tmp_path, capsys):
    import jax.numpy as jnp

    from s2g_jax.servo.print_model import PrintModel, save_print_model

    model = PrintModel(jnp.arange(8, dtype=jnp.int32), jnp.zeros((8, 2)), jnp.zeros((4, 2)),
                       jnp.zeros(16), jnp.zeros(8), jnp.zeros((16, 8)))  # fmt: skip
    paths = {name: tmp_path / f"{name}.npz" for name in ("long", "fine", "junk", "none")}
    fitted = {"spacing": 0.05, "ticks": 12, "steps_per_tick": 150}
    save_print_model(str(paths["long"]), model, garment="M-long", **fitted)
    save_print_model(str(paths["fine"]), model, garment="M-short", **fitted | {"spacing": 0.04})
    paths["junk"].write_bytes(b"not a zip")
    out = tmp_path / "demo"
    for name, extra, says in [
        ("long", [], "fitted on garment M-long, not M-short"),
        ("fine", ["--spacing", "0.05"], "fitted on spacing 0.04, not 0.05"),
        ("long", ["--ticks", "8"], "ticks 12, not 8"),
        ("junk", [], "zip"),
        ("none", [], "none.npz"),
    ]:
        with pytest.raises(SystemExit) as e:
            main(["demo", "--out", str(out), "--print-model", str(paths[name]), *extra])
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert says in err, err
        assert not out.exists()  # refused before anything ran
    # without --spacing the closed loop takes the spacing the model was fitted at
    from s2g_jax.demo import DEMO_SPACING, DEMO_TICKS, _demo_print_model

    for spacing, want in [(None, 0.04), (0.04, 0.04)]:
        args = types.SimpleNamespace(size="M", long_sleeve=False, spacing=spacing,
                                     ticks=DEMO_TICKS, print_model=str(paths["fine"]))  # fmt: skip
        assert _demo_print_model(args) is not None and args.spacing == want
    assert DEMO_SPACING != 0.04
    with pytest.raises(SystemExit) as e:
        main(["demo", "--out", str(out), "--spacing", "0.5"])
    assert e.value.code == 2 and "--spacing must be between" in capsys.readouterr().err


def test_unknown_command_is_refused():
    with pytest.raises(SystemExit) as e:
        main(["fly"])
    assert e.value.code == 2


def test_generate_writes_a_data_set_and_refuses_an_empty_request(tmp_path, capsys):
    out = str(tmp_path / "ds")
    args = ["generate", "--out", out, "--train", "2", "--shard-size", "2", "--spacing", "0.08"]
    args += ["--free-steps", "2", "--held-steps", "2", "--move-steps", "0", "--num-substeps", "1"]
    assert main(args) == 0
    assert '"samples": 2' in capsys.readouterr().out
    assert main(args) == 0  # resumes: nothing left to do
    assert main(["generate", "--out", out]) == 2
    assert "nothing to generate" in capsys.readouterr().err
    bad = ["generate", "--out", out, "--train", "2", "--shard-size", "1"]
    assert main(bad) == 2
    assert "different config" in capsys.readouterr().err


def _write_frames(path) -> str:
    """A calibrated-frames file (four small views of flat depth, 4 seams each)."""
    import numpy as np

    from s2g_jax.sim.cameras import make_rig

    rig = make_rig(scale=0.1)
    k, h, w = rig.num_views, rig.height, rig.width
    np.savez(
        path, depth=np.full((k, h, w), 1.0, np.float32), mask=np.ones((k, h, w), bool),
        segments_uv=np.tile(np.array([[[5.0, 5.0], [20.0, 9.0]]], np.float32), (k, 4, 1, 1)),
        segment_category=np.zeros((k, 4), np.int32), segment_mask=np.ones((k, 4), bool),
        K=np.asarray(rig.cams.K), R=np.asarray(rig.cams.R), t=np.asarray(rig.cams.t),
    )  # fmt: skip
    return str(path)


def test_train_export_estimate_round_trip(tmp_path, capsys):
    import json

    import numpy as np

    run = str(tmp_path / "run")
    small = ["--width", "32", "--heads", "2", "--transformer-layers", "1", "--gat-layers", "1"]
    args = ["train", "--steps", "2", "--batch-size", "2", "--num-points", "64"]
    args += ["--num-segments", "8", "--out-dir", run, "--checkpoint-every", "2", *small]
    assert main(args) == 0
    art = str(tmp_path / "est.s2g")
    assert main(["export", "--run-dir", run, "--out", art, "--num-iters", "3"]) == 0
    capsys.readouterr()
    rng = np.random.default_rng(0)
    obs = str(tmp_path / "obs.npz")
    np.savez(
        obs, points=rng.normal(size=(64, 3)).astype(np.float32), point_mask=np.ones(64, bool),
        segments=rng.normal(size=(8, 2, 3)).astype(np.float32),
        segment_category=np.zeros(8, np.int32), segment_mask=np.ones(8, bool),
    )  # fmt: skip
    frames = _write_frames(tmp_path / "frames.npz")
    # Re-exported from the artifact alone (as on a cell with another jax): same outputs.
    again = str(tmp_path / "again.s2g")
    argv = ["export", "--artifact", art, "--out", again, "--num-iters", "3", "--delta", "0.005"]
    assert main(argv) == 0
    assert main(["export", "--artifact", str(tmp_path / "none.s2g"), "--out", again]) == 2
    from s2g_jax.estimator import load_estimator
    from s2g_jax.geometry import RefineParams

    # the refinement radius is part of the artifact: default for the first, as set here
    assert load_estimator(art).header["refine"]["delta"] == pytest.approx(RefineParams().delta)
    assert load_estimator(again).header["refine"]["delta"] == pytest.approx(0.005)
    # re-exported without refinement flags, an artifact keeps its own refinement
    # settings; the network's compute dtype is a flag of its own
    third = str(tmp_path / "third.s2g")
    assert main(["export", "--artifact", again, "--out", third, "--network-dtype", "bfloat16"]) == 0
    h2, h3 = load_estimator(again).header, load_estimator(third).header
    assert (h3["refine"], h3["num_iters"], h3["min_points"]) == (h2["refine"], 3, h2["min_points"])
    assert (h2["network_dtype"], h3["network_dtype"]) == ("float32", "bfloat16")
    assert h3["reexported_from"] == h2["reexported_from"] == load_estimator(art).sha256
    capsys.readouterr()
    assert main(["estimate", "--artifact", again, obs]) == 0
    re_out = json.loads(capsys.readouterr().out)
    assert main(["estimate", "--artifact", art, obs, frames]) == 0
    out = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(re_out["x_raw"], out[0]["x_raw"], atol=1e-6)
    assert len(out) == 2
    for r in out:
        assert np.asarray(r["x"]).shape == (1, 46, 3) and np.all(np.isfinite(r["x"]))
    assert out[1]["num_points"] == [64] and out[1]["num_segments"][0] > 0
    # more files than it keeps in flight: every one, in the order given, each as alone
    many = [obs, frames] * 3
    assert len(many) > ESTIMATE_IN_FLIGHT
    assert main(["estimate", "--artifact", art, *many]) == 0
    out6 = json.loads(capsys.readouterr().out)
    assert [r["input"] for r in out6] == many
    for r, alone in zip(out6, out * 3, strict=True):
        assert r == alone
    assert main(["estimate", "--artifact", str(tmp_path / "none.s2g"), obs]) == 2
    err = capsys.readouterr().err
    assert "s2g export" in err and "--artifact shipped" in err
    assert main(["estimate", "--artifact", art, "--refinement", "fused", obs]) == 2
    assert "needs a GPU" in capsys.readouterr().err  # the tests run on the CPU
    np.savez(tmp_path / "bad.npz", points=np.zeros((3, 3)))
    assert main(["estimate", "--artifact", art, str(tmp_path / "bad.npz")]) == 2
    assert "lacks" in capsys.readouterr().err


def test_tune_refuses_bad_ranges_before_simulating(tmp_path, capsys):
    assert main(["tune", "--out", str(tmp_path), "--k-min", "0.5", "0.1"]) == 2
    assert "range" in capsys.readouterr().err
    assert main(["tune", "--out", str(tmp_path), "--garment", "XXL-short"]) == 2


def test_estimate_writes_only_json_to_stdout_and_loads_no_training_or_sim_code(tmp_path):
    """A fresh `s2g estimate` process can be piped into a JSON reader, and on a cell it
    needs neither MuJoCo nor Flax, optax or orbax, for P/S files and camera frames alike."""
    import json
    import subprocess
    import sys

    import numpy as np

    rng = np.random.default_rng(1)
    obs = tmp_path / "obs.npz"
    np.savez(
        obs, points=rng.normal(size=(32, 3)).astype(np.float32), point_mask=np.ones(32, bool),
        segments=rng.normal(size=(4, 2, 3)).astype(np.float32),
        segment_category=np.zeros(4, np.int32), segment_mask=np.ones(4, bool),
    )  # fmt: skip
    frames = _write_frames(tmp_path / "frames.npz")
    code = (  # 'shipped-long': the long-sleeve model in s2g_jax/assets, by name
        "import sys\n"
        "from s2g_jax.cli import main\n"
        f"rc = main(['estimate', '--artifact', 'shipped-long', {str(obs)!r}, {str(frames)!r}])\n"
        "top = {m.split('.')[0] for m in sys.modules}\n"
        "heavy = {'mujoco', 'flax', 'optax', 'orbax'}\n"
        "sys.stderr.write('\\nLOADED=' + ','.join(sorted(top & heavy)))\n"
        "sys.exit(rc)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    out = json.loads(done.stdout)
    assert [np.asarray(r["x"]).shape for r in out] == [(1, 50, 3)] * 2
    assert out[1]["num_points"][0] > 0  # the frames went through Eq. 2-4
    assert done.stderr.rsplit("LOADED=", 1)[1].strip() == ""


def test_a_corrupt_data_set_is_an_error_message_not_a_traceback(tmp_path, capsys):
    (tmp_path / "manifest.json").write_text("garbage")
    args = ["train", "--data", str(tmp_path), "--steps", "1", "--out-dir", str(tmp_path / "r")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "manifest is not valid JSON" in err
    assert "Traceback" not in err
    assert not (tmp_path / "r").exists()  # no run folder for a run that cannot start
    args[2] = str(tmp_path / "none")
    assert main(args) == 2
    assert "s2g generate" in capsys.readouterr().err


def test_demo_geometry_part_writes_its_report_and_picture(tmp_path):
    """`s2g demo --no-sim`: the geometry part's report and picture."""
    import json

    from s2g_jax import demo

    out = tmp_path / "demo"
    report = demo.main(["--out", str(out), "--no-sim", "--no-compile-cache"])
    assert report == json.loads((out / "report.json").read_text())
    assert report["energy"][1] < report["energy"][0]
    assert report["mv2e_to_truth_mm"][1] < report["mv2e_to_truth_mm"][0]
    assert (out / "skeleton.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
@pytest.mark.parametrize("spacing", [None, 0.05])
def test_the_whole_demo_runs_and_reports_its_closed_loop(tmp_path, spacing):
    """`s2g demo --no-plot --ticks 2` end to end (slow, out of CI): every part reports,
    and the closed loop runs on the mesh asked for (the default 2 cm without one)."""
    import json

    from s2g_jax import demo

    out = tmp_path / "demo"
    extra = [] if spacing is None else ["--spacing", str(spacing)]
    report = demo.main(["--out", str(out), "--no-plot", "--ticks", "2", *extra])
    assert report == json.loads((out / "report.json").read_text())
    loop = report["closed_loop"]
    want = demo.DEMO_SPACING if spacing is None else spacing
    assert loop["mesh_spacing_m"] == want and f"{want * 100:g} cm mesh" in loop["setup"]
    assert 1 <= loop["ticks"] <= 2 and len(loop["rmse_per_tick_mm"]) == loop["ticks"] + 1
    assert all(v >= 0 for v in loop["rmse_per_tick_mm"])  # finite, in mm
    assert report["simulated_cell"]["estimator"]["valid"]
