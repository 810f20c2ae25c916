"""The coupled cell: MJX arms + XPBD T-shirt, stepped together; batched rollouts.

One step: the grippers' Cartesian waypoints advance along their fifth-order
interpolation, differential IK turns them into joint position commands, MJX advances
the arms, and the cloth is stepped with the held hem vertices following the tool
points (the shirt's pull on the arms is neglected: it weighs ~0.15 kg against
position-controlled arms). ``scene_step(scene, params, state) -> state`` is one
world; vmap over worlds, jit at the boundary.
"""

from __future__ import annotations

import contextlib
import functools
import io

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from s2g_jax import _struct as struct
from s2g_jax.geometry.kabsch import rot2
from s2g_jax.sim.arms import TOOL_ROTATION, CellLayout, cell_mjcf, min_jerk, solve_ik
from s2g_jax.sim.cloth import ClothModel, ClothParams, ClothState, build_cloth, cloth_step
from s2g_jax.sim.dress import Grasp
from s2g_jax.sim.tshirt_mesh import TShirtMesh

# mujoco.mjx prints a notice on stdout when its optional Warp backend is missing. The
# cell never uses Warp, and commands such as `s2g estimate` write JSON to stdout.
with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx


@struct.dataclass
class Workspace:
    """Where the tools may go. Traced.

    Attributes:
        lower, upper: (3,) axis-aligned box the tool points must stay in (m).
        max_step: () largest displacement one command may ask of a tool (m).
        max_pair_turn: () largest turn of the grasp pair (rad, `pair_turn`): the line
            from the right grasp to the left one may point at most this far from +y,
            the hem's direction on the aligned board (a negative bound counts as 0).
            A goal beyond it is turned back about the pair's midpoint (its midpoint
            kept). inf (the default): no bound. The grippers keep their orientation
            while servoing, so a pair turned far round folds the hem between them.
    """

    lower: jax.Array = struct.field(default_factory=lambda: jnp.array([-0.60, -0.42, -0.25]))
    upper: jax.Array = struct.field(default_factory=lambda: jnp.array([-0.22, 0.42, 0.08]))
    max_step: jax.Array | float = 0.05
    max_pair_turn: jax.Array | float = float("inf")


def pair_turn(tools: jax.Array) -> jax.Array:
    """() heading from +y (rad, counter-clockwise seen from above) of the grasp pair
    ``tools`` (2, 2) or (2, 3) (left first, m): the angle of left - right in the plane.

    Example:
        >>> pair_turn(jnp.array([[-0.4, 0.1], [-0.4, -0.1]]))  # 0.0
    """
    u = tools[0, :2] - tools[1, :2]
    return jnp.arctan2(-u[0], u[1])


def bound_pair_turn(goal: jax.Array, max_turn: jax.Array | float) -> tuple[jax.Array, jax.Array]:
    """Turn the pair of goals (2, 3) (left first, m) about their midpoint in the plane
    so that `pair_turn` is within [-max_turn, max_turn] (rad); returns (goals (2, 3),
    () bool, whether they were turned). Goals within the bound come back unchanged.

    Example:
        >>> g, turned = bound_pair_turn(goals, jnp.radians(10.0))
    """
    phi = pair_turn(goal)
    lim = jnp.maximum(jnp.asarray(max_turn, goal.dtype), 0.0)
    back = jnp.clip(phi, -lim, lim) - phi
    mid = jnp.mean(goal[:, :2], axis=0)
    xy = mid + (goal[:, :2] - mid) @ rot2(back).T
    turned = jnp.abs(phi) > lim
    return jnp.where(turned, goal.at[:, :2].set(xy), goal), turned


@struct.dataclass
class Scene:
    """Everything static about a simulated cell (build with `make_scene`).

    Attributes:
        mjx_model: the arms and fixtures on the device.
        cloth: the garment's constraint model.
        bases: (2, 3) arm base positions (left, right).
        skeleton_ids: (Vs,) int32 mesh vertex of each skeleton vertex.
        feature_faces: (4, 3) int32 vertex ids of the faces holding the feature points.
        feature_bary: (4, 3) barycentric weights of the feature points.
        tool_sites: static (left, right) MuJoCo site ids of the tool points.
        layout: static cell layout.
        ik_iters: static IK iterations per step.
        arm_substeps: static MJX steps per scene step.
    """

    mjx_model: mjx.Model
    cloth: ClothModel
    bases: jax.Array
    skeleton_ids: jax.Array
    feature_faces: jax.Array
    feature_bary: jax.Array
    tool_sites: tuple[int, int] = struct.field(pytree_node=False)
    layout: CellLayout = struct.field(pytree_node=False)
    ik_iters: int = struct.field(pytree_node=False, default=3)
    arm_substeps: int = struct.field(pytree_node=False, default=1)


@struct.dataclass
class SceneState:
    """State of one simulated world.

    Attributes:
        data: MJX data of the arms.
        cloth: cloth positions and velocities.
        grasp: held vertices and their offsets from the tool points.
        q_cmd: (12,) joint position commands (left arm first).
        move_from, move_to: (2, 3) start and goal of the current Cartesian move.
        move_time, move_duration: () time into the current move and its length (s).
        time: () simulated time (s).
    """

    data: mjx.Data
    cloth: ClothState
    grasp: Grasp
    q_cmd: jax.Array
    move_from: jax.Array
    move_to: jax.Array
    move_time: jax.Array
    move_duration: jax.Array
    time: jax.Array

    def tool_points(self, scene: Scene) -> jax.Array:
        """(2, 3) the grippers' tool points now (m)."""
        return self.data.site_xpos[jnp.asarray(scene.tool_sites)]


def make_scene(
    mesh: TShirtMesh, layout: CellLayout = CellLayout(), ik_iters: int = 3, arm_substeps: int = 1
) -> Scene:
    """Compile the cell's MJCF and the shirt's cloth model."""
    m = mujoco.MjModel.from_xml_string(cell_mjcf(layout))
    sites = tuple(
        mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n) for n in ("left_tool", "right_tool")
    )
    return Scene(
        mjx_model=mjx.put_model(m),
        cloth=build_cloth(mesh.flat, mesh.faces, layer_pairs=mesh.layer_pairs),
        bases=jnp.asarray(layout.bases, jnp.float32),
        skeleton_ids=jnp.asarray(mesh.skeleton_ids),
        feature_faces=jnp.asarray(mesh.faces[mesh.feature_faces]),
        feature_bary=jnp.asarray(mesh.feature_bary, jnp.float32),
        tool_sites=sites,
        layout=layout,
        ik_iters=ik_iters,
        arm_substeps=arm_substeps,
    )


#: A comfortable arm posture to start IK from (elbow up, wrist level).
IK_SEED = np.array([0.0, -0.5, 2.4, 0.0, -0.4, 0.0])


def arm_ik(scene: Scene, q0: jax.Array, targets: jax.Array, num_iters: int):
    """IK of both arms for tool points (2, 3): (q (12,), position errors (2,))."""
    q0 = q0.reshape(2, 6)
    R = jnp.asarray(TOOL_ROTATION, jnp.float32)
    solve = functools.partial(solve_ik, tool_length=scene.layout.tool_length, num_iters=num_iters)
    q, err = jax.vmap(lambda q, b, t: solve(q, b, t, R))(q0, scene.bases, targets)
    return q.reshape(12), err


def init_state(
    scene: Scene, cloth: ClothState, grasp: Grasp, tool: jax.Array
) -> tuple[SceneState, jax.Array]:
    """Arms posed (by IK) with their tool points at ``tool`` (2, 3), at rest.

    Returns the state and the IK position error per arm (m).
    """
    seed = jnp.asarray(np.concatenate([IK_SEED, IK_SEED]), jnp.float32)
    q, err = arm_ik(scene, seed, tool, num_iters=60)
    data = mjx.make_data(scene.mjx_model)
    data = data.replace(qpos=q, ctrl=q)
    # Kinematics only (frames and sites: the tool points): every step recomputes the
    # rest (dynamics, contacts) from qpos and ctrl, so a full mjx.forward here would
    # change no later state, and it doubled the XLA time of every dressing program.
    data = mjx.kinematics(scene.mjx_model, data)
    zero = jnp.zeros((), jnp.float32)
    st = SceneState(data, cloth, grasp, q, tool, tool, zero, zero, zero)
    return st, err


def state_shapes(scene: Scene, grasp_ids: np.ndarray) -> SceneState:
    """The `jax.ShapeDtypeStruct` tree of `init_state`'s state for grasp ids (2, K),
    without tracing a dressing, the IK or ``mjx.kinematics`` (seconds each): what a
    stored state is checked against before it is loaded."""
    v, k = scene.cloth.num_vertices, np.shape(grasp_ids)[1]

    def build():
        x = jnp.zeros((v, 3), jnp.float32)
        grasp = Grasp(jnp.zeros((2, k), jnp.int32), jnp.zeros((2, k, 3), jnp.float32))
        q, tool, zero = jnp.zeros(12, jnp.float32), jnp.zeros((2, 3), jnp.float32), jnp.zeros(())
        data = mjx.make_data(scene.mjx_model).replace(qpos=q, ctrl=q)
        return SceneState(data, ClothState(x, x), grasp, q, tool, tool, zero, zero, zero)

    return jax.eval_shape(build)


@struct.dataclass
class MoveReport:
    """What `command_move` did: clipped (2,) bool per arm (goal moved by the box or the
    pair-turn bound, or no motion for a bad command), per_step_clipped (2,) bool,
    turn_clipped () bool (the pair-turn bound turned the goals back)."""

    clipped: jax.Array
    per_step_clipped: jax.Array
    turn_clipped: jax.Array


def command_move(
    state: SceneState,
    scene: Scene,
    displacement: jax.Array,
    duration: jax.Array | float,
    workspace: Workspace = Workspace(),
    valid: jax.Array | bool = True,
) -> tuple[SceneState, MoveReport]:
    """Start a smooth Cartesian move of both tools by displacement (2, 3) (m).

    The displacement is clipped to ``workspace.max_step`` per arm, the goals turned back
    within ``workspace.max_pair_turn`` (`bound_pair_turn`) and clipped to the workspace
    box; a non-finite displacement, or ``valid=False``, starts no motion.
    The move begins from where the current one is now (its interpolated waypoint).
    """
    disp = jnp.asarray(displacement, jnp.float32)
    ok = jnp.asarray(valid) & jnp.all(jnp.isfinite(disp))
    disp = jnp.where(ok, disp, 0.0)
    norm = jnp.linalg.norm(disp, axis=-1, keepdims=True)
    scale = jnp.minimum(1.0, jnp.asarray(workspace.max_step) / jnp.maximum(norm, 1e-12))
    per_step = scale[:, 0] < 1.0
    here = _waypoint(state)
    goal_raw = here + disp * scale
    goal, turned = bound_pair_turn(goal_raw, workspace.max_pair_turn)
    turned = turned & ok
    goal = jnp.where(ok, goal, goal_raw)  # no motion is no motion, wherever the pair is
    goal = jnp.clip(goal, workspace.lower, workspace.upper)
    clipped = jnp.any(goal != goal_raw, axis=-1)
    state = state.replace(
        move_from=here,
        move_to=goal,
        move_time=jnp.zeros((), jnp.float32),
        move_duration=jnp.asarray(duration, jnp.float32),
    )
    return state, MoveReport(clipped=clipped | ~ok, per_step_clipped=per_step, turn_clipped=turned)


def _waypoint(state: SceneState) -> jax.Array:
    s = min_jerk(state.move_time, state.move_duration)
    return state.move_from + s * (state.move_to - state.move_from)


def arm_step(scene: Scene, state: SceneState) -> tuple[SceneState, jax.Array]:
    """The arms' half of `scene_step`: advance the move, IK, MJX. Returns the state with
    its cloth untouched (it may be None) and the tool points (2, 3) the cloth follows.

    The arms never read the cloth, so a run of arm steps can go first and the cloth
    follow the recorded tool points (`arm_rollout`, `cloth_rollout`), even on another
    device: the same arithmetic as `scene_step`.
    """
    dt = scene.layout.timestep
    st = state.replace(move_time=state.move_time + dt, time=state.time + dt)
    q_cmd, _ = arm_ik(scene, state.q_cmd, _waypoint(st), scene.ik_iters)
    data = state.data.replace(ctrl=q_cmd)
    for _ in range(scene.arm_substeps):
        data = mjx.step(scene.mjx_model, data)
    return st.replace(data=data, q_cmd=q_cmd), data.site_xpos[jnp.asarray(scene.tool_sites)]


def _cloth_follow(scene: Scene, params: ClothParams, cloth: ClothState, grasp: Grasp,
                  tool: jax.Array, num_substeps: int) -> ClothState:  # fmt: skip
    dt = scene.layout.timestep * scene.arm_substeps
    return cloth_step(scene.cloth, params, cloth, grasp.pins(tool), dt, num_substeps)


def scene_step(
    scene: Scene,
    params: ClothParams,
    state: SceneState,
    num_substeps: int = 8,
) -> SceneState:
    """Advance one world by one timestep of the cell (``scene.layout.timestep``)."""
    st, tool = arm_step(scene, state)
    cloth = _cloth_follow(scene, params, state.cloth, state.grasp, tool, num_substeps)
    return st.replace(cloth=cloth)


def arm_rollout(scene: Scene, state: SceneState, num_steps: int) -> tuple[SceneState, jax.Array]:
    """``num_steps`` (static) `arm_step` calls: the state after them and the tool points
    of every step (num_steps, 2, 3), for `cloth_rollout`. One world; jit/vmap-safe."""
    return jax.lax.scan(lambda s, _: arm_step(scene, s), state, None, length=num_steps)


def cloth_rollout(
    scene: Scene,
    params: ClothParams,
    cloth: ClothState,
    grasp: Grasp,
    tools: jax.Array,
    num_substeps: int = 8,
) -> ClothState:
    """The cloth's half of ``len(tools)`` `scene_step` calls: the held vertices follow
    the tool points (T, 2, 3) of `arm_rollout`. With the arm rollout first, the pair
    gives the same cloth as the steps taken together. One world; jit/vmap-safe."""

    def step(c, tool):
        return _cloth_follow(scene, params, c, grasp, tool, num_substeps), None

    return jax.lax.scan(step, cloth, tools)[0]


def observe(scene: Scene, state: SceneState) -> dict[str, jax.Array]:
    """Ground truth of one world: skeleton (Vs, 3), feature points (4, 3), tools (2, 3)."""
    x = state.cloth.x
    feats = jnp.einsum("fk,fkd->fd", scene.feature_bary, x[scene.feature_faces])
    return {
        "skeleton": x[scene.skeleton_ids],
        "features": feats,
        "tools": state.tool_points(scene),
    }


def rollout(
    scene: Scene,
    params: ClothParams,
    state: SceneState,
    policy,
    num_records: int,
    steps_per_record: int,
    num_substeps: int = 8,
) -> tuple[SceneState, dict[str, jax.Array]]:
    """Run ``num_records * steps_per_record`` steps (static), recording every
    ``steps_per_record`` steps; jit/vmap-safe.

    Args:
        policy: ``policy(state, k) -> state``, called before each recorded block k
            (e.g. to `command_move`); it must be a pure function.

    Returns:
        The final state and a dict of stacked records: ``observe`` fields plus the
        mesh positions ``x`` (num_records, V, 3) and ``time``.
    """

    def block(state, k):
        state = policy(state, k)
        state = jax.lax.fori_loop(
            0, steps_per_record, lambda _, s: scene_step(scene, params, s, num_substeps), state
        )
        rec = observe(scene, state)
        rec["x"] = state.cloth.x
        rec["time"] = state.time
        return state, rec

    return jax.lax.scan(block, state, jnp.arange(num_records))
