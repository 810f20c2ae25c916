"""Closed loop with the real estimator in it, run tick by tick on the host, as the
real cell runs: render the views, build P and S, estimate the skeleton with an
exported estimator, compute the regional errors, one servo tick, move the arms.

Slower than `closed_loop.servo_trial` (which scans ground truth plus noise on the
device), but it tests the estimator and the servo together. The desired skeleton is
the estimate of the taught state, as in the paper.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from s2g_jax.estimator import INPUT_NAMES, LoadedEstimator
from s2g_jax.geometry.platen import unfold_to_platen
from s2g_jax.servo.controller import (
    MOVING,
    REASONS,
    ServoParams,
    init_servo,
    regional_errors,
    servo_update,
)
from s2g_jax.sim.cameras import SensorModel, make_rig
from s2g_jax.sim.closed_loop import (
    AlignmentSetup,
    dressed_start,
    feature_rmse_xy,
    servo_skeleton,
)
from s2g_jax.sim.cloth import ClothParams
from s2g_jax.sim.dress import grasp_vertices
from s2g_jax.sim.observation import Randomization, fast_observation
from s2g_jax.sim.render import cell_solids, garment_geometry, gripper_solids
from s2g_jax.sim.scene import command_move, make_scene, observe, scene_step
from s2g_jax.sim.tshirt_mesh import tshirt_mesh


@dataclasses.dataclass
class LoopRecord:
    """What `estimated_servo_loop` saw, per tick (T ticks run, T+1 states).

    Attributes:
        rmse: (T+1,) feature RMSE in the xy-plane to the taught state (m), start first.
        reasons: T reason names. regions: (T,) commanded region (-1 none).
        x: (T+1, N, 3) cloth vertices. features: (T+1, 4, 3). desired_features: (4, 3).
        estimates: (T+1, V, 3) skeleton estimates; desired: (V, 3) estimated goal.
        truth: (T+1, V, 3) true skeletons; unfolded truth of start, end and goal in
            ``unfolded`` (3, V, 2). loops: regional loops used. valid: (T+1,) flags.
        region_vertices: list of index arrays of the control regions.
    """

    rmse: np.ndarray
    reasons: list[str]
    regions: np.ndarray
    x: np.ndarray
    features: np.ndarray
    desired_features: np.ndarray
    estimates: np.ndarray
    desired: np.ndarray
    truth: np.ndarray
    unfolded: np.ndarray
    loops: int
    valid: np.ndarray
    region_vertices: list
    faces: np.ndarray


def estimated_servo_loop(
    estimator: LoadedEstimator,
    setup: AlignmentSetup,
    offset: np.ndarray,
    servo_params: ServoParams,
    seed: int = 0,
    move_duration: float = 0.5,
    progress: bool = True,
) -> LoopRecord:
    """Servo a shirt dressed at ``offset`` (3,) toward the taught state (offset 0).

    Uses ``setup``'s garment, method (``hierarchical`` or ``global``), regions, mesh
    spacing and tick counts. The estimator's skeleton must match the garment's.
    Stops when the servo is done or after ``setup.num_ticks`` ticks.
    """
    if setup.method == "open_loop":
        raise ValueError("estimated_servo_loop runs the feedback methods only")
    size, _, sleeves = setup.garment.partition("-")
    long_sleeve = sleeves == "long"
    skeleton = servo_skeleton(setup)
    if estimator.header["num_vertices"] != skeleton.num_vertices:
        raise ValueError(
            f"the estimator has a {estimator.header['num_vertices']}-vertex skeleton, "
            f"{setup.garment} has {skeleton.num_vertices}"
        )
    mesh = tshirt_mesh(size, long_sleeve, spacing=setup.spacing)
    scene = make_scene(mesh, ik_iters=2)
    params = ClothParams()
    platen = params.platen

    start = jax.jit(dressed_start(setup, mesh, scene, params))

    geo, rig, base = garment_geometry(mesh), make_rig(scale=0.5), cell_solids()
    # Per-frame sensor and detector noise; no crops or occluders in this loop.
    rand = Randomization(clip_prob=0.0, occluder_prob=0.0,
                         sensor=SensorModel(5e-4, 0.004, 0.01, 0.0, 0.0))  # fmt: skip
    h = estimator.header

    @jax.jit
    def sense(key, st):
        tools = st.tool_points(scene)
        obs = fast_observation(key, rig, st.cloth.x, geo, gripper_solids(base, tools), rand,
                               h["num_points"], h["num_segments"], 3)  # fmt: skip
        return obs, observe(scene, st)

    def estimate(key, st):
        obs, truth = sense(key, st)
        out = estimator(*[np.asarray(obs[k])[None] for k in INPUT_NAMES])
        return out["x"][0], bool(out["valid"][0]), truth

    @jax.jit
    def tick(servo, st, x_hat, valid, desired):
        errors, ok = regional_errors(
            jnp.asarray(x_hat), desired, skeleton.region_vertices, skeleton.region_mask, platen
        )
        tools = st.tool_points(scene)
        servo, disp, info = servo_update(servo_params, servo, errors, ok, valid, tools[:, :2])
        disp3 = jnp.concatenate([disp, jnp.zeros((2, 1), disp.dtype)], axis=1)
        st, _ = command_move(st, scene, disp3, move_duration, valid=info.reason == MOVING)
        st = jax.lax.fori_loop(
            0, setup.steps_per_tick,
            lambda _, s: scene_step(scene, params, s, setup.num_substeps), st,
        )  # fmt: skip
        return servo, st, info

    key = jax.random.PRNGKey(seed)
    taught = start(jnp.zeros(3), grasp_vertices(mesh, 0.0))
    desired, _, taught_truth = estimate(jax.random.fold_in(key, 10_000), taught)
    st = start(jnp.asarray(offset, jnp.float32), grasp_vertices(mesh, setup.grasp_offset))
    servo = init_servo()
    xs, feats, ests, truths, valids, reasons, regions = [], [], [], [], [], [], []
    for t in tqdm(range(setup.num_ticks + 1), desc="servo", disable=not progress):
        x_hat, valid, truth = estimate(jax.random.fold_in(key, t), st)
        xs.append(np.asarray(st.cloth.x))
        feats.append(np.asarray(truth["features"]))
        ests.append(x_hat)
        truths.append(np.asarray(truth["skeleton"]))
        valids.append(valid)
        if t == setup.num_ticks or bool(servo.done):
            break
        servo, st, info = tick(servo, st, x_hat, valid, jnp.asarray(desired))
        reasons.append(REASONS[int(info.reason)])
        regions.append(int(info.region))
    feats_a = np.stack(feats)
    goal_f = np.asarray(taught_truth["features"])
    unf = [np.asarray(unfold_to_platen(jnp.asarray(s), platen)) for s in
           (truths[0], truths[-1], np.asarray(taught_truth["skeleton"]))]  # fmt: skip
    return LoopRecord(
        rmse=np.asarray(feature_rmse_xy(jnp.asarray(feats_a), jnp.asarray(goal_f))),
        reasons=reasons,
        regions=np.asarray(regions, int),
        x=np.stack(xs),
        features=feats_a,
        desired_features=goal_f,
        estimates=np.stack(ests),
        desired=np.asarray(desired),
        truth=np.stack(truths),
        unfolded=np.stack(unf),
        loops=int(servo.regional_loops),
        valid=np.asarray(valids),
        region_vertices=[skeleton.region(n) for n in skeleton.region_names],
        faces=np.asarray(mesh.faces),
    )
