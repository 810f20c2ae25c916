"""Closed loop with the real estimator in it, run tick by tick on the host, as the
real cell runs: render the views, build P and S, estimate the skeleton with an
exported estimator, compute the regional errors, one servo tick, move the arms.

Slower than `closed_loop.servo_trial` (which scans ground truth plus noise on the
device), but it tests the estimator and the servo together. The desired skeleton is
the estimate of the taught state, as in the paper.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import time
import types

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from s2g_jax.estimator import INPUT_NAMES, LoadedEstimator
from s2g_jax.geometry.platen import unfold_to_platen
from s2g_jax.program_store import stored_jit
from s2g_jax.servo.controller import (
    ALIGNED,
    MOVING,
    REASONS,
    ServoParams,
    init_servo,
    region_centroids,
    regional_errors,
    servo_update,
)
from s2g_jax.servo.print_model import PrintModel, predict_marks
from s2g_jax.sim.cameras import SensorModel, make_rig
from s2g_jax.sim.closed_loop import (
    AlignmentSetup,
    TrialConfig,
    dressing_setup,
    setup_cell,
    taught_state,
)
from s2g_jax.sim.control_regions import bound_vertices, servo_skeleton
from s2g_jax.sim.dress import grasp_vertices
from s2g_jax.sim.observation import Randomization, fast_observation
from s2g_jax.sim.print_metrics import (
    feature_rmse_xy,
    rigid_floor_xy,
    skeleton_bound_xy,
    strain_entries,
)
from s2g_jax.sim.render import cell_solids, garment_geometry, gripper_solids
from s2g_jax.sim.scene import arm_rollout, cloth_rollout, command_move, observe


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
        region_vertices: list of index arrays of the control regions (with the
            ``print`` regions, of the board regions the print model reads).
        skeleton_bound: the final feature RMSE (m) that exact alignment of the true
            skeleton would leave (`closed_loop.skeleton_bound_xy`); estimate_bound:
            the same for the last estimate aligned onto the estimated goal.
        seconds: wall-clock seconds per phase of the run, compiles included
            (`estimated_trials`' ``run.seconds``).
        predicted_marks: (T+1, 4, 2) the marks (m, platen plane) the print model
            predicted from each estimate, what the servo saw; None without one.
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
    skeleton_bound: float
    estimate_bound: float
    seconds: dict
    predicted_marks: np.ndarray | None = None


def on_device(device: jax.Device | None):
    """Context that places new computations on ``device`` (None: no change)."""
    return contextlib.nullcontext() if device is None else jax.default_device(device)


def _over_worlds(f, *args):
    """``jax.vmap(f)(*args)`` over the leading (world) axis; one world is run
    unbatched (on a CPU the batched cloth step of one world is slower)."""
    if jax.tree.leaves(args)[0].shape[0] == 1:
        out = f(*jax.tree.map(lambda a: a[0], args))
        return jax.tree.map(lambda a: a[None], out)
    return jax.vmap(f)(*args)


_feature_rmse = jax.jit(feature_rmse_xy)  # jitted: eager, each op compiles on its own
_rigid_floors = jax.jit(jax.vmap(rigid_floor_xy, (0, None)))  # (N, 4, 3), (4, 3) -> (N,)
_strains = jax.jit(jax.vmap(strain_entries, (0, None)))  # affine_floor (N,), print_stretch (N, 2)
# (N, Vs, 3), (N, 4, 3), (Vs, 3), (4, 3), ids, mask, platen -> (N,)
_skeleton_bounds = jax.jit(jax.vmap(skeleton_bound_xy, (0, 0, None, None, None, None, None)))
_unfold = jax.jit(unfold_to_platen)


@functools.partial(jax.jit, static_argnums=1)
def _copies(tree, n: int):
    """``n`` copies of every leaf of ``tree`` along a new leading axis, as one
    program (eager broadcasts compile one program per leaf)."""
    return jax.tree.map(lambda a: jnp.broadcast_to(a, (n, *jnp.shape(a))), tree)


@functools.partial(jax.jit, static_argnums=0)
def _init_servos(n: int):
    """``n`` fresh servo states (a leading axis), as one program."""
    return jax.vmap(lambda _: init_servo())(jnp.arange(n))


@functools.lru_cache(maxsize=8)
def _start_program(dressing: AlignmentSetup):
    """The stored program dressing a batch of shirts, ``start(offsets (N, 3),
    grasp_ids) -> SceneState``, one for all setups with this `dressing_setup`."""
    one_start = setup_cell(dressing)[3]
    return stored_jit(
        lambda offsets, ids: _over_worlds(lambda o: one_start(o, ids), offsets),
        "estimator_loop.start", repr(dressing),
    )  # fmt: skip


@functools.lru_cache(maxsize=8)
def _cell_functions(setup: AlignmentSetup, num_points: int, num_segments: int):
    """The jitted pieces of the loop for ``setup`` and one observation size, cached
    so that several estimators run on one setup compile the cell only once."""
    skeleton = servo_skeleton(setup)
    mesh, scene, params, _ = setup_cell(setup)
    platen = params.platen
    # stored programs: a warm process reads them back instead of tracing (`program_store`)
    context = f"{setup!r};{num_points};{num_segments}"
    start = _start_program(dressing_setup(setup))
    geo, rig, base = garment_geometry(mesh), make_rig(scale=0.5), cell_solids()
    # Per-frame sensor and detector noise; no crops or occluders in this loop.
    rand = Randomization(clip_prob=0.0, occluder_prob=0.0,
                         sensor=SensorModel(5e-4, 0.004, 0.01, 0.0, 0.0))  # fmt: skip

    @functools.partial(stored_jit, name="estimator_loop.sense", context=context)
    def sense(keys, st):
        def one(key, s):
            tools = s.tool_points(scene)
            obs = fast_observation(key, rig, s.cloth.x, geo, gripper_solids(base, tools), rand,
                                   num_points, num_segments, 3)  # fmt: skip
            return obs, observe(scene, s)

        return _over_worlds(one, keys, st)

    def command(sv, s, x, ok_est, desired, servo_params, config):
        """One world's servo update and the move it commands."""
        if config.print_model is not None:  # the marks, predicted from the estimate
            marks = predict_marks(config.print_model, x, platen)
            x = jnp.concatenate([x, jnp.pad(marks, ((0, 0), (0, 1)))])
        errors, ok = regional_errors(
            x, desired, skeleton.region_vertices, skeleton.region_mask, platen
        )
        tools = s.tool_points(scene)
        centroids = region_centroids(x, skeleton.region_vertices, skeleton.region_mask, platen)
        sv, disp, info = servo_update(servo_params, sv, errors, ok, ok_est, tools[:, :2], centroids)
        disp3 = jnp.concatenate([disp, jnp.zeros((2, 1), disp.dtype)], axis=1)
        s, _ = command_move(s, scene, disp3, config.move_duration, config.workspace,
                            valid=info.reason == MOVING)  # fmt: skip
        return sv, s, info, errors

    # A tick in two halves, so that the arms and the cloth can run on two devices: the
    # servo and the arms' steps first (IK, MJX; cloth=None), then the cloth after the
    # tool points they recorded. The arithmetic of `scene_step`'s coupled steps.
    @functools.partial(stored_jit, name="estimator_loop.tick_arms", context=context)
    def tick_arms(servo, st, x_hat, valid, desired, servo_params, config):
        def one(sv, s, x, ok_est):
            sv, s, info, errors = command(sv, s, x, ok_est, desired, servo_params, config)
            s, tools = arm_rollout(scene, s, setup.steps_per_tick)
            return sv, s, info, errors, tools

        return _over_worlds(one, servo, st, x_hat, valid)

    @functools.partial(stored_jit, name="estimator_loop.tick_cloth", context=context)
    def tick_cloth(cloth, grasp, tools):
        def one(c, g, t):
            return cloth_rollout(scene, params, c, g, t, setup.num_substeps)

        return _over_worlds(one, cloth, grasp, tools)

    return types.SimpleNamespace(
        mesh=mesh, scene=scene, skeleton=skeleton, platen=platen,
        start=start, sense=sense, tick_arms=tick_arms, tick_cloth=tick_cloth,
    )  # fmt: skip


def estimated_trials(
    estimator: LoadedEstimator,
    setup: AlignmentSetup,
    keep_states: bool = False,
    progress: bool = False,
    sim_device: jax.Device | None = None,
    print_model: PrintModel | None = None,
    arms_device: jax.Device | None = None,
    sense_device: jax.Device | None = None,
):
    """``run(offsets (N, 3), keys (N, 2), servo_params, config) -> dict``, like
    `closed_loop.alignment_trials` but with ``estimator`` in the loop: every tick all N
    worlds are observed (fresh sensor noise from each trial's key), estimated in one
    batched call, and servoed; ticks stop early once every trial is done.

    Returns numpy arrays with the keys of `alignment_trials` (``rmse``,
    ``initial_rmse``, ``rmse_per_tick`` (N, T), ``errors_per_tick`` (N, T, R, 3),
    ``region_per_tick``, ``loops``, ``ticks``, ``aligned``, ``reason``; T = ticks run)
    plus ``estimate_error_mm`` (N,), the median vertex error of the estimates,
    ``final_skeleton`` (N, V, 3), ``final_features`` (N, 4, 3) and ``final_estimate``
    (N, V, 3) the true skeleton, marks and the estimate of the last observed state, and
    ``skeleton_bound`` (N,) (`closed_loop.skeleton_bound_xy` of the true skeletons),
    ``estimate_bound`` (N,) (the same for the last estimate against the estimated
    goal: the print error left if the servo's view were aligned exactly). With
    ``keep_states`` also the records of the S = ``ticks_run`` + 1 observed states:
    ``x`` (N, S, Nv, 3), ``features``, ``estimates``, ``truth`` (N, S, V, 3),
    ``valid`` (N, S), and ``desired`` (V, 3), ``desired_features``, ``taught_truth``.
    The goal is the estimate of the taught state (`closed_loop.taught_state`), as in
    the paper. ``run.seconds`` sums the wall-clock seconds of every call by phase:
    ``taught`` and ``start`` (dressing), ``sense`` (rendering and seams), ``estimate``
    and ``tick`` (servo and simulation).

    ``sim_device`` runs the cloth and arms (dressing, servo ticks) there instead of
    on the default device, while rendering and the estimator stay on the default
    device: a few worlds simulate faster on the host CPU than on a GPU, whose many
    small kernels per cloth step leave it idle, but rendering four views is faster
    on the GPU (see README, "Demo"). The state crosses over once per tick.

    A tick runs in two halves: the servo and the arms' steps (IK, MJX), then the
    cloth following the tool points they recorded (`scene.arm_rollout`,
    `scene.cloth_rollout`; the arms never read the cloth). ``arms_device`` runs the
    first half there and the cloth where the rest of the cell is. On a GPU machine
    the host CPU runs the arms' many small steps faster, the GPU the cloth (with the
    fused step kernel); only the arms' state and the tool points cross over.

    ``sense_device`` renders the views and detects the seams there (None: with the
    estimator, on the default device). With ``sense_device`` = ``arms_device`` (the
    host) only the cloth's vertices cross over to be seen. At batch 1 the host renders
    as fast as a GPU and compiles those programs much sooner (2.9 against 19.2 s for
    the demo's first run on an H200 machine).

    With ``setup.regions == "print"``, ``print_model`` (`servo.print_model`) predicts
    the 4 printed marks from each estimate, and the servo moves them onto the taught
    state's true marks (the print's place, as taught); the estimate error and both
    bounds stay the skeleton's.
    """
    if setup.method == "open_loop":
        raise ValueError("estimated_trials runs the feedback methods only")
    if setup.regions == "print" and print_model is None:
        raise ValueError(
            "regions 'print' servos on the printed marks, which the estimator does not "
            "give: pass a print_model (marks predicted from the estimate), or run it "
            "with the ground-truth estimator (closed_loop.alignment_trials)"
        )
    skeleton = servo_skeleton(setup)
    if estimator.header["num_vertices"] != skeleton.num_vertices:
        raise ValueError(
            f"the estimator has a {estimator.header['num_vertices']}-vertex skeleton, "
            f"{setup.garment} has {skeleton.num_vertices}"
        )
    bound_ids, bound_mask = bound_vertices(setup)
    h = estimator.header
    cell = _cell_functions(setup, h["num_points"], h["num_segments"])
    mesh, start, sense = cell.mesh, cell.start, cell.sense

    # the estimator runs on the default backend's device, the cell on sim_device
    est_device = None if sim_device is None else jax.devices()[0]
    on_sim = functools.partial(on_device, sim_device)
    on_estimator = functools.partial(on_device, est_device)
    sense_dev = est_device if sense_device is None else sense_device
    # with the sense on the arms' device, the arms' half is read where it already is
    sense_with_arms = arms_device is not None and sense_device == arms_device

    # Wall-clock seconds per phase over every call of ``run`` (compiles included):
    # where a closed loop spends its time, on whatever device it runs.
    seconds = dict.fromkeys(("taught", "start", "sense", "estimate", "tick"), 0.0)

    @contextlib.contextmanager
    def timed(phase: str):
        t0 = time.perf_counter()
        yield
        seconds[phase] += time.perf_counter() - t0

    def estimate(keys, st, arms=None):
        # Rendering and the seam detector are image-sized work: by default they run
        # with the estimator (on a GPU when there is one), not with the one-world cloth.
        with on_device(sense_dev), timed("sense"):
            if arms is not None and sense_with_arms:
                st = arms.replace(cloth=st.cloth)
            if sense_dev is not None:
                keys, st = jax.device_put((keys, st), sense_dev)
            obs, truth = sense(keys, st)
            inputs = [np.asarray(obs[k]) for k in INPUT_NAMES]
        with on_estimator(), timed("estimate"):
            out = estimator(*inputs)
        return out["x"], out["valid"], truth

    goals: dict = {}  # batch size -> (estimated goal, truth of the taught state)
    cell_device = sim_device or jax.devices()[0]

    def tick(servo, st, arms, grasp, x_hat, valid, desired_view, servo_params, config):
        """One tick; ``arms`` is the arms' half of ``st`` kept on ``arms_device`` from
        the last tick (None: take it from ``st``), so it crosses over one way only,
        and ``desired_view`` is already there; ``grasp`` (fixed for the trial) is on
        the cell's device. With the sense on ``arms_device`` the returned state's arms'
        half stays there (nothing on the cell's device reads it)."""
        if arms is None:
            arms = st.replace(cloth=None)
        inputs = (servo, arms, x_hat, valid)
        if arms_device is not None:
            inputs = jax.device_put(inputs, arms_device)
        with on_device(arms_device):
            servo, arms, info, errors, tools = cell.tick_arms(
                *inputs, desired_view, servo_params, config
            )
        there = arms
        if arms_device is not None:
            tools = jax.device_put(tools, cell_device)
            if not sense_with_arms:  # the sense reads the whole state on its device
                there = jax.device_put(arms, cell_device)
        cloth = cell.tick_cloth(st.cloth, grasp, tools)
        st = there.replace(cloth=cloth)
        return (*jax.block_until_ready((servo, st, info, errors)), arms)

    def run(offsets, keys, servo_params: ServoParams, config: TrialConfig) -> dict:
        with on_sim():  # the cell's arrays live there, the estimator's on the default
            return _run(offsets, keys, servo_params, config)

    def _run(offsets, keys, servo_params: ServoParams, config: TrialConfig) -> dict:
        n = len(offsets)
        # The taught state comes from the same program as the ground-truth trials'
        # goal (`dress_taught`, the medoid of 16 dressings), estimated as N identical
        # copies so that the estimator runs at one batch size only; once per batch
        # size, not once per batch.
        if n not in goals:
            with timed("taught"):  # dressed once per setup and device
                taught = _copies(taught_state(setup, sim_device), n)
            goal_keys = jnp.broadcast_to(jax.random.PRNGKey(10_000), (n, 2))
            x_goal, _, truth_goal = estimate(goal_keys, taught)
            goals[n] = (jnp.asarray(x_goal[0]), truth_goal)
        desired, taught_truth = goals[n]
        if setup.regions == "print":  # the taught marks after the estimated skeleton
            config = config.replace(print_model=print_model)
            desired_view = jnp.concatenate([desired, jnp.asarray(taught_truth["features"][0])])
        else:  # the skeleton's regions: no marks, whatever the config holds
            config = config.replace(print_model=None)
            desired_view = desired
        with timed("start"):
            ids = grasp_vertices(mesh, setup.grasp_offset)
            st = jax.block_until_ready(start(np.asarray(offsets, np.float32), ids))
        servo, arms, grasp = _init_servos(n), None, st.grasp
        # the goal the servo reads, placed with the arms' half once for all ticks
        desired_arms = desired_view
        if arms_device is not None:
            desired_arms = jax.device_put(desired_view, arms_device)
        keys = jnp.asarray(keys)
        fold_in = jax.vmap(jax.random.fold_in, in_axes=(0, None))
        rec: dict[str, list] = {k: [] for k in ("x", "features", "estimates", "truth", "valid")}
        ticks: dict[str, list] = {"errors": [], "region": [], "reason": []}
        for t in tqdm(range(setup.num_ticks + 1), desc="servo", disable=not progress):
            x_hat, valid, truth = estimate(fold_in(keys, t), st, arms)
            rec["x"].append(np.asarray(st.cloth.x))
            rec["features"].append(np.asarray(truth["features"]))
            rec["estimates"].append(np.asarray(x_hat))
            rec["truth"].append(np.asarray(truth["skeleton"]))
            rec["valid"].append(np.asarray(valid))
            if t == setup.num_ticks or bool(np.asarray(servo.done).all()):
                break
            with timed("tick"):
                servo, st, info, errors, arms = tick(
                    servo, st, arms, grasp, x_hat, valid, desired_arms, servo_params, config
                )
            ticks["errors"].append(np.asarray(errors))
            ticks["region"].append(np.asarray(info.region))
            ticks["reason"].append(np.asarray(info.reason))
        out = {k: np.stack(v, axis=1) for k, v in rec.items()}
        goal_f = np.asarray(taught_truth["features"][0])
        # the jitted helpers take host arrays as they are: no eager copy programs
        per_tick = np.asarray(_feature_rmse(out["features"], goal_f))
        done, stop = np.asarray(servo.done), np.asarray(servo.stop_reason)
        est_err = np.linalg.norm(out["estimates"] - out["truth"], axis=-1)
        bounds = _skeleton_bounds(
            out["truth"][:, -1], out["features"][:, -1],
            taught_truth["skeleton"][0], goal_f,
            bound_ids, bound_mask, cell.platen,
        )  # fmt: skip
        # the same with the servo's own view: the last estimate aligned exactly onto
        # the estimated goal (how well the estimate stands in for the print)
        est_bounds = _skeleton_bounds(
            out["estimates"][:, -1], out["features"][:, -1], desired, goal_f,
            bound_ids, bound_mask, cell.platen,
        )  # fmt: skip
        res = {
            "rmse": per_tick[:, -1],
            "initial_rmse": per_tick[:, 0],
            "rigid_floor": np.asarray(_rigid_floors(out["features"][:, -1], goal_f)),
            "initial_rigid_floor": np.asarray(_rigid_floors(out["features"][:, 0], goal_f)),
            **{k: np.asarray(v) for k, v in _strains(out["features"][:, -1], goal_f).items()},
            "skeleton_bound": np.asarray(bounds),
            "estimate_bound": np.asarray(est_bounds),
            "loops": np.asarray(servo.regional_loops),
            "aligned": done & (stop == ALIGNED),
            "reason": np.where(done, stop, MOVING),
            "estimate_error_mm": 1000 * np.median(est_err.reshape(n, -1), axis=1),
            "final_skeleton": out["truth"][:, -1],
            "final_features": out["features"][:, -1],
            "final_estimate": out["estimates"][:, -1],
        }
        # Per-tick records, padded to num_ticks with their last values when every
        # trial stopped early (later ticks would command nothing).
        pad = setup.num_ticks - len(ticks["reason"])
        per = {
            "rmse_per_tick": per_tick[:, 1:],
            "errors_per_tick": np.stack(ticks["errors"], 1),
            "region_per_tick": np.stack(ticks["region"], 1),
            "reason_per_tick": np.stack(ticks["reason"], 1),
        }
        res["ticks"] = np.sum(per["reason_per_tick"] == MOVING, axis=1)
        if keep_states:
            res |= out | {"desired": np.asarray(desired), "desired_features": goal_f,
                          "taught_truth": np.asarray(taught_truth["skeleton"][0]),
                          "ticks_run": len(ticks["reason"])}  # fmt: skip
        for k, v in per.items():
            widths = [(0, 0), (0, pad)] + [(0, 0)] * (v.ndim - 2)
            res[k] = np.pad(v, widths, mode="edge") if pad and v.shape[1] else v
        return res

    run.skeleton, run.mesh, run.platen, run.seconds = skeleton, mesh, cell.platen, seconds
    run.print_model = print_model if setup.regions == "print" else None
    # the skeleton regions a record shows: with the print regions, the board regions
    # the print model reads (the servo's own region is the 4 appended marks)
    run.shown_skeleton = (
        servo_skeleton(dataclasses.replace(setup, regions="board"))
        if setup.regions == "print"
        else skeleton
    )
    return run


def estimated_servo_loop(
    estimator: LoadedEstimator,
    setup: AlignmentSetup,
    offset: np.ndarray,
    servo_params: ServoParams,
    seed: int = 0,
    move_duration: float = 0.5,
    progress: bool = True,
    sim_device: jax.Device | None = None,
    print_model: PrintModel | None = None,
    arms_device: jax.Device | None = None,
    sense_device: jax.Device | None = None,
) -> LoopRecord:
    """Servo one shirt dressed at ``offset`` (3,) toward the taught state
    (`closed_loop.taught_state`), with ``estimator`` in the loop (`estimated_trials`
    with one trial).

    Uses ``setup``'s garment, method (``hierarchical``, ``global`` or
    ``coarse_to_fine``), regions, mesh spacing and tick counts. The estimator's
    skeleton must match the garment's. Stops when the servo is done or after
    ``setup.num_ticks`` ticks. ``sim_device``, ``print_model`` (needed with the
    ``print`` regions), ``arms_device``, ``sense_device``: see `estimated_trials`.
    """
    run = estimated_trials(estimator, setup, keep_states=True, progress=progress,
                           sim_device=sim_device, print_model=print_model,
                           arms_device=arms_device, sense_device=sense_device)  # fmt: skip
    key = jax.random.PRNGKey(seed)[None]
    r = run(np.asarray(offset, np.float32)[None], key, servo_params,
            TrialConfig(move_duration=move_duration))  # fmt: skip
    return loop_record(run, r, 0)


def loop_record(run, results: dict, i: int) -> LoopRecord:
    """Trial ``i`` of ``results = run(...)`` as a `LoopRecord`; ``run`` is an
    `estimated_trials` runner made with ``keep_states=True``."""
    r = results
    platen = run.platen
    unf = [np.asarray(_unfold(jnp.asarray(s), platen)) for s in
           (r["truth"][i, 0], r["truth"][i, -1], r["taught_truth"])]  # fmt: skip
    sk = run.shown_skeleton
    t = r["ticks_run"]
    predicted = None
    if run.print_model is not None:  # the servo's view, with the cell's own platen
        predict = jax.jit(jax.vmap(lambda x: predict_marks(run.print_model, x, platen)))
        predicted = np.asarray(predict(jnp.asarray(r["estimates"][i])))
    return LoopRecord(
        rmse=np.concatenate([r["initial_rmse"][i : i + 1], r["rmse_per_tick"][i, :t]]),
        reasons=[REASONS[int(c)] for c in r["reason_per_tick"][i, :t]],
        regions=np.asarray(r["region_per_tick"][i, :t]),
        x=r["x"][i],
        features=r["features"][i],
        desired_features=r["desired_features"],
        estimates=r["estimates"][i],
        desired=r["desired"],
        truth=r["truth"][i],
        unfolded=np.stack(unf),
        loops=int(r["loops"][i]),
        valid=r["valid"][i],
        region_vertices=[sk.region(n) for n in sk.region_names],
        faces=np.asarray(run.mesh.faces),
        skeleton_bound=float(r["skeleton_bound"][i]),
        estimate_bound=float(r["estimate_bound"][i]),
        seconds={k: round(v, 2) for k, v in run.seconds.items()},
        predicted_marks=predicted,
    )
