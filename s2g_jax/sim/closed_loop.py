"""Closed-loop alignment in simulation: observe -> estimate -> servo -> arms -> cloth.

One servo tick observes the skeleton (ground truth plus Gaussian noise, the stand-in
for the trained estimator), computes the regional errors against the desired
skeleton, runs one tick of Algorithm 1, starts the commanded bimanual move and
simulates the cell for ``steps_per_tick`` steps. `servo_trial` scans a fixed number
of ticks (a finished servo commands nothing), so trials vmap and jit.

Methods compared by `experiments/alignment.py` (`METHODS`):

- ``hierarchical``: the paper's controller on the skeleton's control regions.
- ``global``: the same PBVS with the whole skeleton as one rigid region.
- ``open_loop``: one global rigid correction from the first estimate, no feedback.
- ``coarse_to_fine``: the hierarchical controller with the whole skeleton as its
  first region: the outer loop corrects the global pose before any region, and goes
  back to it whenever a regional correction has moved the whole out of tolerance.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax import _struct as struct
from s2g_jax.garment import SIZES
from s2g_jax.servo.controller import (
    ALIGNED,
    MAX_LOOPS,
    MOVING,
    ServoParams,
    ServoState,
    arm_displacements,
    compensate,
    init_servo,
    region_centroids,
    regional_errors,
    servo_update,
)
from s2g_jax.servo.print_model import PrintModel, predict_marks
from s2g_jax.sim.cloth import ClothParams, check_distance_pass, check_distance_passes
from s2g_jax.sim.control_regions import (
    bound_vertices,
    servo_skeleton,
)
from s2g_jax.sim.dress import dress, grasp_vertices
from s2g_jax.sim.print_metrics import (
    feature_rmse_xy,
    rigid_floor_xy,
    skeleton_bound_xy,
    strain_entries,
)
from s2g_jax.sim.scene import (
    Scene,
    SceneState,
    Workspace,
    command_move,
    init_state,
    make_scene,
    observe,
    scene_step,
    state_shapes,
)
from s2g_jax.sim.taught_store import load_taught, taught_dir, taught_key, taught_path
from s2g_jax.sim.tshirt_mesh import tshirt_mesh
from s2g_jax.skeleton import Skeleton

METHODS = ("hierarchical", "global", "open_loop", "coarse_to_fine")
#: Control-region sets (`control_regions`); ``print`` (the 4 printed marks, observed
#: like the skeleton, as a detector of the print would give them) goes beyond the
#: paper, whose servo sees the skeleton only (`skeleton_bound_xy`).
REGION_SETS = ("paper", "board", "print")


@struct.dataclass
class TrialConfig:
    """Traced settings of a closed-loop trial.

    Attributes:
        estimate_noise: () std of the per-vertex estimate noise (m).
        move_duration: () length of each commanded move (s).
        workspace: where the tools may go and the largest step per command.
        print_model: with the ``print`` regions, where the servo's marks come from:
            None, the true marks plus noise (a print detector); a `PrintModel`, the
            marks predicted from the noisy skeleton estimate (no print seen).
    """

    estimate_noise: jax.Array | float = 0.001
    move_duration: jax.Array | float = 0.5
    workspace: Workspace = struct.field(default_factory=Workspace)
    print_model: PrintModel | None = None


def servo_goal(
    taught_skeleton: jax.Array, taught_features: jax.Array, estimate_noise, marks: bool
) -> jax.Array:
    """What the servo aligns to: the taught skeleton (Vs, 3), with ``marks`` the taught
    features (4, 3) appended, plus one fixed noise draw of std ``estimate_noise`` (the
    same for every trial, batch and resumed run)."""
    goal = jnp.concatenate([taught_skeleton, taught_features]) if marks else taught_skeleton
    return goal + estimate_noise * jax.random.normal(jax.random.PRNGKey(7), goal.shape)


def servo_trial(
    scene: Scene,
    skeleton: Skeleton,
    cloth_params: ClothParams,
    servo_params: ServoParams,
    config: TrialConfig,
    state: SceneState,
    desired_skeleton: jax.Array,
    key: jax.Array,
    num_ticks: int,
    steps_per_tick: int,
    num_substeps: int = 8,
    open_loop: bool = False,
    print_marks: bool = False,
) -> tuple[SceneState, ServoState, dict[str, jax.Array]]:
    """Run one closed-loop trial for ``num_ticks`` servo ticks (static).

    Args:
        scene, skeleton: the cell and the skeleton definition (regions).
        cloth_params, servo_params, config: traced parameters.
        state: the dressed starting state.
        desired_skeleton: (Vs, 3) the skeleton of the taught, aligned state; with
            ``print_marks`` (Vs + 4, 3), the taught marks appended.
        key: PRNG key for the estimate noise.
        open_loop: static; instead of Algorithm 1, command the full compensated
            error of region 0 once, from the first estimate, and nothing after.
        print_marks: static; the servo also observes the 4 printed marks (truth plus
            the same noise, or predicted from the estimate by ``config.print_model``)
            as vertices Vs..Vs+3 (on the board's top, z = 0), which ``skeleton``'s
            regions may use.

    Returns:
        final scene state, final servo state, and per-tick records: ``reason``,
        ``region`` (commanded, -1 none), ``errors`` (R, 3), and after the tick
        ``features`` (4, 3) and ``tools`` (2, 3), the tool points (m).
    """
    platen = cloth_params.platen

    def tick(carry, inp):
        st, servo = carry
        k, i = inp
        obs = observe(scene, st)
        noise = config.estimate_noise * jax.random.normal(k, obs["skeleton"].shape)
        estimate = obs["skeleton"] + noise
        if print_marks and config.print_model is not None:  # marks from the skeleton
            xy = predict_marks(config.print_model, estimate, platen)
            estimate = jnp.concatenate([estimate, jnp.pad(xy, ((0, 0), (0, 1)))])
        elif print_marks:
            marks = obs["features"]
            marks = marks + config.estimate_noise * jax.random.normal(
                jax.random.fold_in(k, 1), marks.shape
            )
            estimate = jnp.concatenate([estimate, marks])
        errors, ok = regional_errors(
            estimate, desired_skeleton, skeleton.region_vertices, skeleton.region_mask, platen
        )
        tools = obs["tools"][:, :2]
        if open_loop:
            p_ctrl = jnp.mean(tools, axis=0)
            first = (i == 0) & ok[0] & jnp.all(jnp.isfinite(errors))
            disp = arm_displacements(compensate(errors[0], p_ctrl), tools, p_ctrl)
            reason = jnp.where(first, MOVING, MAX_LOOPS).astype(jnp.int32)
            region = jnp.where(first, 0, -1)
            # One loop and done, never checked: it stops "out of loops", not aligned.
            servo = servo.replace(
                done=jnp.ones((), bool),
                stop_reason=jnp.asarray(MAX_LOOPS, jnp.int32),
                regional_loops=jnp.ones((), jnp.int32),
                ticks=servo.ticks + 1,
            )
        else:
            centroids = region_centroids(
                estimate, skeleton.region_vertices, skeleton.region_mask, platen
            )
            servo, disp, info = servo_update(
                servo_params, servo, errors, ok, True, tools, centroids
            )
            reason, region = info.reason, info.region
        disp3 = jnp.concatenate([disp, jnp.zeros((2, 1), disp.dtype)], axis=1)
        st, _ = command_move(
            st, scene, disp3, config.move_duration, config.workspace, valid=reason == MOVING
        )
        st = jax.lax.fori_loop(
            0, steps_per_tick, lambda _, s: scene_step(scene, cloth_params, s, num_substeps), st
        )
        after = observe(scene, st)
        rec = {
            "reason": reason,
            "region": region,
            "errors": errors,
            "features": after["features"],
            "tools": after["tools"],
        }
        return (st, servo), rec

    keys = jax.random.split(key, num_ticks)
    (state, servo), recs = jax.lax.scan(tick, (state, init_servo()), (keys, jnp.arange(num_ticks)))
    return state, servo, recs


def random_start_offset(
    key: jax.Array, max_shift_x: float = 0.03, max_shift_y: float = 0.02, max_angle: float = 0.06
) -> jax.Array:
    """(3,) offset of a dressed starting state: x in [0, max_shift_x] (the shirt sits
    too far onto the board: two hem grasps can pull it back but cannot push cloth),
    y in [-max_shift_y, max_shift_y] (m), angle in [-max_angle, max_angle] (rad)."""
    u = jax.random.uniform(key, (3,), minval=-1.0, maxval=1.0)
    return jnp.stack([0.5 * (u[0] + 1.0) * max_shift_x, u[1] * max_shift_y, u[2] * max_angle])


@dataclasses.dataclass(frozen=True)
class AlignmentSetup:
    """Static description of a batch of alignment trials on one garment.

    Attributes:
        garment: "<size>-short" or "<size>-long", e.g. "M-short".
        method: one of `METHODS`.
        regions: one of `REGION_SETS`; ``global`` and ``open_loop`` merge them.
        grasp_offset: shift of both grasps along the hem toward +y (m).
        spacing: cloth mesh edge length (m).
        num_ticks, steps_per_tick: servo ticks per trial and cell steps per tick.
        num_substeps: XPBD substeps per step.
        free_steps, held_steps: dressing steps (see `dress`).
        pull: how far past the laid-flat hem the grippers hold it (m).
        friction: Coulomb coefficient of the cloth on the board and table
            (`ClothParams.friction`).
        side_friction: `ClothParams.side_friction_scale`, the share of ``friction``
            on the board's ends, sides and edges (1: the same everywhere).
        distance_pass: how the cloth is stepped (`ClothModel.distance_pass`):
            ``"xla"``, or ``"fused"`` (the whole step as one Pallas kernel; GPUs; on
            an H100 the coupled scene stepped 2.8x faster for one world and 1.4x for
            1024).
        distance_passes: `ClothModel.distance_passes`, Gauss-Seidel passes over the
            cloth's distance constraints per substep (more: stiffer, closer to
            MuJoCo C flex, slower).
        shear_compliance: `ClothParams.shear_compliance`: None (the shear edges as
            every other edge) or the compliance of the mesh's cell diagonals alone
            (m/N; larger shears more easily). Needs ``distance_pass="xla"``.
    """

    garment: str = "M-short"
    method: str = "hierarchical"
    regions: str = "paper"
    grasp_offset: float = 0.0
    spacing: float = 0.04
    num_ticks: int = 40
    steps_per_tick: int = 180
    num_substeps: int = 8
    free_steps: int = 120
    held_steps: int = 120
    pull: float = 0.02
    friction: float = 0.4
    side_friction: float = 1.0
    distance_pass: str = "xla"
    distance_passes: int = 1
    shear_compliance: float | None = None

    def __post_init__(self) -> None:
        check_distance_pass(self.distance_pass)
        check_distance_passes(self.distance_passes)
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.regions not in REGION_SETS:
            raise ValueError(f"regions must be one of {REGION_SETS}, got {self.regions!r}")
        size, _, sleeves = self.garment.partition("-")
        if size not in SIZES or sleeves not in ("short", "long"):
            raise ValueError(f"garment must look like 'M-short' or 'L-long', got {self.garment!r}")
        if self.num_ticks < 1 or self.steps_per_tick < 1:
            raise ValueError("num_ticks and steps_per_tick must be positive")
        if not self.friction >= 0:
            raise ValueError(f"friction must be >= 0, got {self.friction}")
        if not 0 <= self.side_friction <= 1:
            raise ValueError(f"side_friction must be in [0, 1], got {self.side_friction}")
        if self.shear_compliance is not None:
            if not self.shear_compliance >= 0:
                raise ValueError(f"shear_compliance must be >= 0, got {self.shear_compliance}")
            if self.distance_pass != "xla":
                raise ValueError("shear_compliance needs distance_pass='xla'")

    def quick(self) -> AlignmentSetup:
        """A coarse, short version of this setup for a minute-sized CPU check."""
        return dataclasses.replace(
            self, spacing=0.07, num_ticks=min(self.num_ticks, 4), steps_per_tick=40,
            num_substeps=4, free_steps=30, held_steps=30,
        )  # fmt: skip


#: the fields of an `AlignmentSetup` that do not change how its shirts are dressed
SERVO_FIELDS = ("method", "regions", "grasp_offset", "num_ticks", "steps_per_tick")


def dressing_setup(setup: AlignmentSetup) -> AlignmentSetup:
    """``setup`` with its servo-only fields (`SERVO_FIELDS`: the method, regions,
    grasp offset and tick counts) at their defaults. Setups that dress alike map to
    one value, so they can share one taught state and one dressing program.

    Example:
        >>> a = AlignmentSetup(method="global", num_ticks=4)
        >>> dressing_setup(a) == dressing_setup(AlignmentSetup(regions="board"))
        True
    """
    defaults = AlignmentSetup()
    return dataclasses.replace(setup, **{f: getattr(defaults, f) for f in SERVO_FIELDS})


def dressed_start(setup: AlignmentSetup, mesh, scene: Scene, params: ClothParams):
    """``start(offset (3,), grasp_ids) -> SceneState``: the shirt dressed at offset
    with ``setup``'s dressing settings and the arms posed at the grasps (jit-able)."""

    def start(offset, ids):
        cloth, grasp, tool = dress(
            scene.cloth, params, mesh, ids, offset, pull=setup.pull,
            free_steps=setup.free_steps, held_steps=setup.held_steps,
            num_substeps=setup.num_substeps,
        )  # fmt: skip
        return init_state(scene, cloth, grasp, tool)[0]

    return start


def setup_cell(setup: AlignmentSetup):
    """``(mesh, scene, cloth params, start)`` for ``setup``: its garment's mesh, the
    cell (`make_scene`, 2 IK iterations), the cloth parameters (its friction) and
    `dressed_start`'s ``start(offset, grasp_ids)``."""
    size, _, sleeves = setup.garment.partition("-")
    mesh = tshirt_mesh(size, sleeves == "long", spacing=setup.spacing)
    scene = make_scene(mesh, ik_iters=2)
    cloth = scene.cloth.replace(
        distance_pass=setup.distance_pass, distance_passes=setup.distance_passes
    )
    scene = scene.replace(cloth=cloth)
    params = ClothParams(
        friction=setup.friction,
        side_friction_scale=setup.side_friction,
        shear_compliance=setup.shear_compliance,
    )
    return mesh, scene, params, dressed_start(setup, mesh, scene, params)


@jax.jit
def medoid(points: jax.Array) -> jax.Array:
    """() int32 index of the medoid of ``points`` (K, ...): the sample whose summed
    RMS distance to all K samples is smallest. Of a sample drawn from two modes it
    picks one in the larger mode (where an elementwise median of an even split may
    fall between them).

    Example:
        >>> int(medoid(jnp.array([[0.0], [1.0], [1.3], [5.0], [9.0]])))
        2
    """
    flat = points.reshape(points.shape[0], -1)
    d2 = jnp.mean((flat[:, None, :] - flat[None, :, :]) ** 2, axis=-1)
    return jnp.argmin(jnp.sum(jnp.sqrt(jnp.maximum(d2, 0.0)), axis=1))


def taught_offsets(num_dressings: int, radius: float) -> np.ndarray:
    """(K, 3) in-plane offsets (x, y in m, angle 0) spread evenly over a disc of
    ``radius`` (a sunflower spiral): the dressings `dress_taught` chooses from."""
    k = np.arange(num_dressings)
    r = radius * np.sqrt((k + 0.5) / num_dressings)
    phi = k * np.pi * (3.0 - np.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.zeros(num_dressings)], 1)


TAUGHT_DRESSINGS, TAUGHT_RADIUS = 16, 0.002  # `dress_taught`'s defaults


def dress_taught(
    start, mesh, scene: Scene, num_dressings: int = TAUGHT_DRESSINGS, radius: float = TAUGHT_RADIUS
):
    """(state, offset (3,)): the taught state (symmetric grasp) and the offset it was
    dressed at (within ``radius`` m of 0). The state is the medoid,
    by print-point positions (xy), of ``num_dressings`` (static) dressings by ``start``
    (from `dressed_start`) at `taught_offsets`.

    Why not one dressing at offset 0: the drape is multistable. The shirt slides along
    the board while it drapes and comes to rest in one of a few poses some 3 cm apart;
    which one depends on millimetres of offset and, at a given offset, on rounding
    (another batch size or device is another XLA program). Of 16 dressings within 2 mm
    of offset 0 (M shirt, 4 cm mesh, 2 CPU cores) 13 put the print points' centroid
    28-46 mm past the board's centre in x and 3 put it -7 to 8 mm. A goal taught from
    one dressing can land in the rare pose, and every trial then starts about twice as
    far off. Sub-millimetre perturbations are not enough: on a GPU 8 dressings 1 um
    apart all chose the rare pose. The medoid takes the pose most of these 16
    dressings share. How often each pose comes still depends on the program: for the M
    long shirt, 16 redressings at the chosen offset in another batch mostly took the
    other pose (`experiments/drape_repeatability.py`). So `taught_state` takes the
    goal from a file when one was taught for the setup (`taught_store`)."""
    ids = grasp_vertices(mesh, 0.0)
    offsets = jnp.asarray(taught_offsets(num_dressings, radius), jnp.float32)

    def pick():
        states = jax.vmap(lambda o: start(o, ids))(offsets)
        xy = jax.vmap(lambda s: observe(scene, s)["features"][:, :2])(states)  # (K, 4, 2)
        i = medoid(xy)
        return jax.tree.map(lambda a: a[i], states), offsets[i]

    return jax.jit(pick)()


@functools.lru_cache(maxsize=8)
def _taught(setup: AlignmentSetup, device: jax.Device, folder: Path | None):
    mesh, scene, _, start = setup_cell(setup)
    key = taught_key(setup, TAUGHT_DRESSINGS, TAUGHT_RADIUS)
    with jax.default_device(device):
        if folder is not None and taught_path(folder, key).exists():
            like = state_shapes(scene, grasp_vertices(mesh, 0.0))
            return load_taught(taught_path(folder, key), key, like)
        return dress_taught(start, mesh, scene)


def taught_state(setup: AlignmentSetup, device: jax.Device | None = None) -> SceneState:
    """The taught state for ``setup`` (its garment, mesh and dressing settings): read
    from the taught-state file of the setup if there is one (`taught_store`), else
    `dress_taught`'s. Once per process for each device (None: the default device) and
    each way of dressing (`dressing_setup`: setups that differ only in how they servo
    share it), for the ground-truth and the estimator-in-the-loop runners alike."""
    return _taught(dressing_setup(setup), _placement(device), taught_dir())[0]


def taught_offset(setup: AlignmentSetup, device: jax.Device | None = None) -> np.ndarray:
    """(3,) the offset (m, m, rad) that `taught_state`'s shirt was dressed at."""
    return np.asarray(
        _taught(dressing_setup(setup), _placement(device), taught_dir())[1], np.float64
    )


def _placement(device: jax.Device | None) -> jax.Device:
    """The device that ``device`` names (None: where computations go now, the
    `jax.default_device` in force or the first device), so that each spelling of one
    place shares one cached taught state instead of dressing it again."""
    if device is not None:
        return device
    default = jax.config.jax_default_device
    if isinstance(default, str):
        return jax.devices(default)[0]
    return default if default is not None else jax.devices()[0]


@functools.lru_cache(maxsize=8)
def alignment_trials(setup: AlignmentSetup):
    """A jitted function running a batch of trials of ``setup`` (cached per setup, so
    a second search or table on the same setup in one process does not recompile).

    The returned ``run(offsets (N, 3), keys (N, 2), servo_params, trial_config)``
    dresses N starting states (and, on its first call, the taught state, `taught_state`),
    servos each one toward the taught skeleton plus one fixed noise draw, and
    returns numpy arrays: ``rmse`` (N,) final feature RMSE in the xy-plane (m),
    ``initial_rmse`` (N,), ``rigid_floor`` and ``initial_rigid_floor`` (N,) what
    remains of the final and starting RMSE after the best rigid in-plane fit
    (`rigid_floor_xy`), ``first_errors`` (N, R, 3) the regional errors the servo
    saw at its first tick, ``errors_per_tick`` (N, T, R, 3) those errors at every tick,
    ``region_per_tick`` (N, T) the region each tick corrected (-1: none),
    ``rmse_per_tick`` (N, T), ``final_features`` (N, 4, 3), ``final_skeleton`` (N, Vs, 3)
    and ``final_tools`` (N, 2, 3) the true feature points, skeleton and tool points at
    the end (m), ``skeleton_bound`` (N,) the
    final feature RMSE that exact alignment of the true skeleton would leave
    (`skeleton_bound_xy`, over every region's vertices), ``loops`` (N,) regional loops,
    ``ticks`` (N,) ticks that commanded a move, ``aligned`` (N,) whether the servo
    stopped with every region within tolerance, ``reason`` (N,) the final stop reason.
    Servo gains and trial settings are traced: sweeping them does not recompile.
    """
    mesh, scene, params, start = setup_cell(setup)
    skeleton = servo_skeleton(setup)
    grasp_ids = grasp_vertices(mesh, setup.grasp_offset)

    bound_ids, bound_mask = bound_vertices(setup)
    marks = setup.regions == "print"

    def one(offset, key, desired_skeleton, desired_features, servo_params, config, taught_sk):
        state = start(offset, grasp_ids)
        f0 = observe(scene, state)["features"]
        final, servo, recs = servo_trial(
            scene,
            skeleton,
            params,
            servo_params,
            config,
            state,
            desired_skeleton,
            key,
            setup.num_ticks,
            setup.steps_per_tick,
            setup.num_substeps,
            open_loop=setup.method == "open_loop",
            print_marks=marks,
        )
        per_tick = feature_rmse_xy(recs["features"], desired_features)
        final_skeleton = observe(scene, final)["skeleton"]
        bound = skeleton_bound_xy(
            final_skeleton, recs["features"][-1], taught_sk, desired_features,
            bound_ids, bound_mask, params.platen,
        )  # fmt: skip
        return {
            "rmse": per_tick[-1],
            "initial_rmse": feature_rmse_xy(f0, desired_features),
            "rigid_floor": rigid_floor_xy(recs["features"][-1], desired_features),
            "initial_rigid_floor": rigid_floor_xy(f0, desired_features),
            **strain_entries(recs["features"][-1], desired_features),
            "first_errors": recs["errors"][0],
            "errors_per_tick": recs["errors"],
            "region_per_tick": recs["region"],
            "rmse_per_tick": per_tick,
            "final_features": recs["features"][-1],
            "final_skeleton": final_skeleton,
            "final_tools": recs["tools"][-1],
            "skeleton_bound": bound,
            "loops": servo.regional_loops,
            "ticks": jnp.sum(recs["reason"] == MOVING),
            "aligned": servo.done & (servo.stop_reason == ALIGNED),
            "reason": jnp.where(servo.done, servo.stop_reason, MOVING),
        }

    taught: dict = {}  # the taught state is dressed once, on the first call

    @jax.jit
    def batch(offsets, keys, servo_params, config, taught_skeleton, taught_features):
        # One fixed noise draw for the goal, so every trial in every batch (and every
        # resumed run) servos toward the same estimated taught skeleton.
        goal = servo_goal(taught_skeleton, taught_features, config.estimate_noise, marks)
        return jax.vmap(one, in_axes=(0, 0, None, None, 0, None, None))(
            offsets, keys, goal, taught_features, servo_params, config, taught_skeleton
        )

    def run(offsets, keys, servo_params: ServoParams, config: TrialConfig) -> dict:
        if not taught:
            taught.update(jax.jit(observe)(scene, taught_state(setup)))
        n = len(offsets)
        per_trial = (
            jax.tree.map(
                lambda a, d: jnp.broadcast_to(
                    jnp.asarray(a, jnp.asarray(d).dtype), (n, *jnp.shape(d))
                ),
                servo_params,
                ServoParams(),
            )
            if jnp.ndim(servo_params.k_min) == 0
            else servo_params
        )
        out = batch(
            jnp.asarray(offsets, jnp.float32), keys, per_trial, config,
            taught["skeleton"], taught["features"],
        )  # fmt: skip
        return {k: np.asarray(v) for k, v in out.items()}

    run.taught = taught  # observe() of the taught state, once the first batch has run
    return run


def trial_starts(seed: int, num_trials: int) -> tuple[jax.Array, jax.Array]:
    """Starting offsets (N, 3) from `random_start_offset` and estimate-noise keys
    (N, 2) of trials 0..N-1 of ``seed``; trial i depends only on (seed, i), so runs
    of different methods or gains start from the same states."""
    base = jax.random.PRNGKey(seed)
    keys = jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(num_trials))
    split = jax.vmap(jax.random.split)(keys)
    return jax.vmap(random_start_offset)(split[:, 0]), split[:, 1]


def run_alignment(
    setup: AlignmentSetup,
    num_trials: int,
    batch_size: int,
    seed: int = 0,
    servo_params: ServoParams | None = None,
    config: TrialConfig | None = None,
    progress: bool = True,
    estimator=None,
) -> dict[str, np.ndarray]:
    """Run ``num_trials`` trials of ``setup`` in batches; returns `alignment_trials`'
    arrays concatenated over trials, plus ``seconds`` (per batch, wall clock).

    With an ``estimator`` (a loaded artifact) in place of ground truth plus noise,
    the trials run `estimator_loop.estimated_trials` from the same starts."""
    import time

    from tqdm.auto import tqdm

    if num_trials < 1 or batch_size < 1:
        raise ValueError("num_trials and batch_size must be positive")
    servo_params = ServoParams() if servo_params is None else servo_params
    config = TrialConfig() if config is None else config
    if estimator is None:
        run = alignment_trials(setup)
    else:
        from s2g_jax.sim.estimator_loop import estimated_trials

        run = estimated_trials(estimator, setup, print_model=config.print_model)
    offsets, keys = trial_starts(seed, num_trials)
    parts, seconds = [], []
    bar = tqdm(total=num_trials, desc=f"{setup.garment} {setup.method}", disable=not progress)
    for lo in range(0, num_trials, batch_size):
        hi = min(num_trials, lo + batch_size)
        # Pad the last batch to the full size so it reuses the compiled function.
        idx = np.minimum(np.arange(lo, lo + batch_size), hi - 1)
        t0 = time.perf_counter()
        out = run(offsets[idx], keys[idx], servo_params, config)
        seconds.append(time.perf_counter() - t0)
        parts.append({k: v[: hi - lo] for k, v in out.items()})
        bar.update(hi - lo)
    bar.close()
    res = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    res["seconds"] = np.asarray(seconds)
    return res
