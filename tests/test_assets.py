"""The shipped files: tuned gains load; the shipped estimator loads, checks its
checksum, agrees with its training record and Table I file, and beats the template
on a freshly simulated, unseen dressed state."""

import json
import os

import jax
import numpy as np
import pytest

from s2g_jax.assets import ESTIMATOR, SERVO_GAINS, asset_path, estimator_asset
from s2g_jax.estimator import load_estimator
from s2g_jax.servo.gains import load_gains
from s2g_jax.sim import ClothParams, build_cloth, dress, grasp_vertices
from s2g_jax.sim.cameras import make_rig
from s2g_jax.sim.observation import Randomization, fast_observation
from s2g_jax.sim.render import cell_solids, garment_geometry, gripper_solids
from s2g_jax.sim.tshirt_mesh import tshirt_mesh
from s2g_jax.skeleton import tshirt_skeleton


def test_shipped_gains_load():
    g = load_gains(asset_path(SERVO_GAINS))
    assert 0 < float(g.k_min) <= float(g.k_max)


def test_shipped_demo_print_model_fits_the_demo_and_its_record():
    """The demo's print model was fitted on the demo's own closed loop (what
    `demo --print-model` checks; the loop then runs on the mesh the model was fitted
    on), and its file holds the model its record chose."""
    from s2g_jax.assets import DEMO_PRINT_MODEL
    from s2g_jax.demo import DEMO_STEPS_PER_TICK, DEMO_TICKS
    from s2g_jax.geometry import Platen
    from s2g_jax.servo.print_model import load_print_model, predict_marks, print_model_meta

    path = asset_path(DEMO_PRINT_MODEL)
    meta = print_model_meta(path)
    demo = {"spacing": meta["spacing"], "ticks": DEMO_TICKS, "steps_per_tick": DEMO_STEPS_PER_TICK}
    model = load_print_model(path, garment="M-short", **demo)  # raises on another setup
    with open(os.path.splitext(path)[0] + ".json") as f:
        record = json.load(f)
    assert meta["ridge"] == record["ridge"] and meta["estimator"] == os.path.basename(ESTIMATOR)
    chosen = np.median(record["heldout_mm"][f"linear model, ridge {record['ridge']:g}"])
    bound = np.median(record["heldout_mm"]["bound: the anchors' rigid motion"])
    assert chosen < 0.5 * bound  # held out, it places the print better than the skeleton
    marks = predict_marks(model, tshirt_skeleton("M").template, Platen())
    assert marks.shape == (4, 2) and np.isfinite(marks).all()


@pytest.mark.parametrize("long_sleeve", [False, True])
def test_shipped_estimator_matches_its_training_record_and_table(long_sleeve):
    """The ``.train.json`` beside an artifact is how its weights are reproduced, and
    ``.table1.json`` what they scored; both must describe the model that ships."""
    path = estimator_asset(long_sleeve)
    header = load_estimator(path).header
    stem = os.path.splitext(path)[0]
    with open(stem + ".train.json") as f:
        record = json.load(f)
    with open(stem + ".table1.json") as f:
        table = json.load(f)
    assert record["long_sleeve"] is long_sleeve
    for key in ("num_points", "num_segments"):
        assert record[key] == header[key], key
    assert record["steps"] == header["step"]
    assert "perception_ablation.py" in record["command"] and record["card"]
    config = table["config"]
    budget = config.get("segments", config.get("stored_segments"))
    assert budget == header["num_segments"]
    assert config["sleeves"] == ("long" if long_sleeve else "short")
    assert config["steps"] == header["step"]
    full = table["results"]["full"]["test"]
    assert full["L_vtx"] < table["results"]["wo_s"]["test"]["L_vtx"]


@pytest.mark.parametrize("long_sleeve", [False, True])
def test_shipped_estimator_beats_the_template_on_a_fresh_state(long_sleeve):
    est = load_estimator(estimator_asset(long_sleeve))
    assert est.header["num_vertices"] == (50 if long_sleeve else 46)
    mesh = tshirt_mesh("M", long_sleeve, spacing=0.04)
    model = build_cloth(mesh.flat, mesh.faces, layer_pairs=mesh.layer_pairs)
    offset = np.array([0.02, -0.015, 0.05], np.float32)  # not a training draw
    state, _, tool = jax.jit(
        lambda o: dress(
            model, ClothParams(), mesh, grasp_vertices(mesh, 0.02), o, free_steps=60, held_steps=60
        )
    )(offset)
    geo = garment_geometry(mesh)
    obs = jax.jit(
        lambda k: fast_observation(
            k,
            make_rig(scale=0.5),
            state.x,
            geo,
            gripper_solids(cell_solids(), tool),
            Randomization(),
            est.header["num_points"],
            est.header["num_segments"],
            3,
        )
    )(jax.random.PRNGKey(123))
    names = ("points", "point_mask", "segments", "segment_category", "segment_mask")
    out = est(*[np.asarray(obs[k])[None] for k in names])
    truth = np.asarray(state.x)[mesh.skeleton_ids]
    err = np.median(np.linalg.norm(out["x"][0] - truth, axis=-1))
    err_template = np.median(
        np.linalg.norm(np.asarray(tshirt_skeleton("M", long_sleeve).template) - truth, -1)
    )
    assert bool(out["valid"][0])
    assert err < 0.6 * err_template, (err, err_template)


def test_estimator_in_the_loop_runs_and_refuses_a_mismatched_skeleton(taught_features, tiny_setup):
    from s2g_jax.servo import ServoParams
    from s2g_jax.sim.closed_loop import AlignmentSetup, TrialConfig
    from s2g_jax.sim.estimator_loop import estimated_servo_loop, estimated_trials, loop_record

    est = load_estimator(asset_path(ESTIMATOR))
    with pytest.raises(ValueError, match="46-vertex"):
        estimated_servo_loop(est, AlignmentSetup(garment="M-long"), np.zeros(3), ServoParams())
    with pytest.raises(ValueError, match="feedback"):
        estimated_servo_loop(est, AlignmentSetup(method="open_loop"), np.zeros(3), ServoParams())
    with pytest.raises(ValueError, match="printed marks"):
        estimated_servo_loop(est, AlignmentSetup(regions="print"), np.zeros(3), ServoParams())
    setup = tiny_setup(method="global", regions="board")
    # The cell placed on an explicit device (the host CPU), and the arms' half of each
    # tick and the sensing on one too (the sense then reads the arms' half kept for the
    # next tick); on a CPU-only machine that checks the placement plumbing only, not a
    # transfer between devices (test_scene checks that the halves are the step).
    cpu = jax.devices("cpu")[0]
    run = estimated_trials(est, setup, keep_states=True, sim_device=cpu, arms_device=cpu,
                           sense_device=cpu)  # fmt: skip
    goal, taught_offset = taught_features(setup)
    moved = np.array([0.02, 0.0, 0.0], np.float32)
    keys = np.stack([np.asarray(jax.random.PRNGKey(0))] * 2)
    res = run(np.stack([moved, taught_offset]).astype(np.float32), keys, ServoParams(),
              TrialConfig())  # fmt: skip
    assert res["rmse_per_tick"].shape == (2, setup.num_ticks)
    assert res["errors_per_tick"].shape[:2] == (2, setup.num_ticks)
    # The second trial starts where the goal was taught, the first 2 cm away.
    assert res["initial_rmse"][1] < 1e-3 < res["initial_rmse"][0] - 0.01
    # The goal is `dress_taught`'s taught state, as for the ground-truth trials, not
    # the taught offset dressed in the trials' batch (0.5 mm off here, cm elsewhere).
    np.testing.assert_allclose(res["desired_features"], goal, rtol=0, atol=1e-6)
    # Trials do not interact: the same two in the other order swap their results
    # (the same compiled program; the cloth's batch-size independence is checked in
    # test_cloth, the estimator's in test_estimator). This runner senses the state the
    # tick returns whole, so the two also agree on what each way of sensing saw.
    plain = estimated_trials(est, setup, keep_states=True, sim_device=cpu, arms_device=cpu)
    swapped = plain(np.stack([taught_offset, moved]).astype(np.float32), keys, ServoParams(),
                  TrialConfig())  # fmt: skip
    assert res["skeleton_bound"].shape == (2,) and np.all(np.isfinite(res["skeleton_bound"]))
    for k in ("initial_rmse", "rmse", "rmse_per_tick", "loops", "skeleton_bound"):
        np.testing.assert_allclose(swapped[k][::-1], res[k], rtol=0, atol=1e-6, err_msg=k)
    # The bound with the servo's own view: the last estimate aligned onto the goal.
    from s2g_jax.sim.control_regions import bound_vertices
    from s2g_jax.sim.print_metrics import skeleton_bound_xy

    ids, mask = bound_vertices(setup)
    for i in range(2):
        want = skeleton_bound_xy(res["estimates"][i, -1], res["features"][i, -1],
                                 res["desired"], res["desired_features"], ids, mask,
                                 run.platen)  # fmt: skip
        assert abs(float(want) - res["estimate_bound"][i]) < 1e-6
    # The last observed state, kept apart from the records (what print_model fits on)
    for k, rk in (("final_estimate", "estimates"), ("final_features", "features"),
                  ("final_skeleton", "truth")):  # fmt: skip
        np.testing.assert_array_equal(res[k], res[rk][:, -1], err_msg=k)
    # One trial as a LoopRecord (what `estimated_servo_loop` returns).
    rec = loop_record(run, res, 0)
    n = len(rec.reasons) + 1
    assert rec.rmse.shape == (n,) and rec.estimates.shape == (n, 46, 3)
    assert np.all(np.isfinite(rec.rmse)) and np.all(np.isfinite(rec.estimates))
    assert rec.reasons[0] == "moving"  # a 2 cm offset is out of tolerance
    assert rec.rmse[0] == res["initial_rmse"][0] and rec.unfolded.shape == (3, 46, 2)
    assert rec.skeleton_bound == res["skeleton_bound"][0]
    assert rec.estimate_bound == res["estimate_bound"][0]
    # every phase of the loop was timed
    assert set(rec.seconds) == {"taught", "start", "sense", "estimate", "tick"}
    assert all(v > 0 for v in rec.seconds.values()), rec.seconds


TWO_DEVICE_LOOP = """
import json
import jax, numpy as np
from s2g_jax.assets import ESTIMATOR, asset_path
from s2g_jax.estimator import load_estimator
from s2g_jax.servo import ServoParams
from s2g_jax.sim.closed_loop import AlignmentSetup, TrialConfig
from s2g_jax.sim.estimator_loop import estimated_trials

est = load_estimator(asset_path(ESTIMATOR))
setup = AlignmentSetup(spacing=0.08, num_ticks=2, steps_per_tick=8, num_substeps=2,
                       free_steps=8, held_steps=8, method="global", regions="board")
offsets = np.array([[0.02, 0.0, 0.0], [0.0, 0.01, 0.02]], np.float32)
keys = np.stack([np.asarray(jax.random.PRNGKey(i)) for i in range(2)])
second = jax.devices()[1]
runs = [estimated_trials(est, setup, keep_states=True, arms_device=second, sense_device=second),
        estimated_trials(est, setup, keep_states=True)]
a, b = (run(offsets, keys, ServoParams(), TrialConfig()) for run in runs)
diff = {k: float(np.max(np.abs(np.asarray(a[k], float) - np.asarray(b[k], float))))
        for k in ("rmse", "rmse_per_tick", "estimates", "x", "loops")}
print(json.dumps({"devices": len(jax.devices()), "diff": diff}))
"""


@pytest.mark.slow
def test_the_split_cell_on_two_devices_gives_the_one_device_result():
    """The split cell across two real devices (two host devices here): the arms' half
    of each tick and the sensing on the second, the cloth and the estimator on the
    first. Every transfer between them is real, and the trials end as on one device.
    About 70 s on 2 cores, so kept out of the default run."""
    import subprocess
    import sys

    env = dict(
        os.environ,
        XLA_FLAGS=os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2",
        JAX_PLATFORMS="cpu",
        JAX_COMPILATION_CACHE_DIR=jax.config.jax_compilation_cache_dir,  # the suite's
    )
    res = subprocess.run([sys.executable, "-c", TWO_DEVICE_LOOP], capture_output=True,
                         text=True, env=env, check=True)  # fmt: skip
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["devices"] == 2
    for k, d in out["diff"].items():
        assert d <= 1e-6, (k, d)
