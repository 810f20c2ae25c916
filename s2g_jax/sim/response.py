"""How the print follows the grasps: the plant the servo drives, measured.

The servo's Eq. 17 assumes a rigid garment, so that turning and shifting the two hem
grasps turns and shifts the print alike. `print_response` measures what the simulated
cloth does instead: from one state, the tool pair makes one rigid in-plane move about
its midpoint, the cloth settles, and the print's rigid motion (2D Kabsch of its four
marks) is expressed as the same kind of move, so a rigid garment gives back the
command and the ratio of the two is the transmission of each axis.

One world: ``print_response(scene, params, state, move, ...) -> ((3,), ())``; vmap over
moves. `after_moves` runs a sequence of such moves (a drag in several pulls, a pull
and a step back), whose end state says how the print's shape changed on the way;
`plant_jacobian` differences the answers into the (3, 3) plant that a plant-aware
servo (`ServoParams.plant`) fits its commands to.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from s2g_jax._checks import check_shape
from s2g_jax.geometry.kabsch import kabsch_2d, rot2, se2_error
from s2g_jax.sim.cloth import ClothParams
from s2g_jax.sim.scene import Scene, SceneState, Workspace, command_move, observe, scene_step


def pair_move(tools: jax.Array, move: jax.Array) -> jax.Array:
    """(2, 3) displacement of the tool points ``tools`` (2, 3) for the rigid in-plane
    move ``move`` (3,) = (dx, dy, dtheta) (m, m, rad) about their midpoint; z stays."""
    check_shape("tools", tools, (2, 3))
    check_shape("move", move, (3,))
    xy = tools[:, :2]
    mid = jnp.mean(xy, axis=0)
    new = (xy - mid) @ rot2(move[2]).T + mid + move[:2]
    return jnp.concatenate([new - xy, jnp.zeros((2, 1), tools.dtype)], axis=1)


def after_moves(
    scene: Scene,
    params: ClothParams,
    state: SceneState,
    moves: jax.Array,
    num_steps: int = 360,
    num_substeps: int = 8,
    duration: jax.Array | float = 0.5,
    workspace: Workspace = Workspace(),
) -> SceneState:
    """The cell after the tool pair makes the rigid moves ``moves`` (N, 3) (`pair_move`,
    each about the pair's midpoint at its start) one after another, each over
    ``duration`` s and followed by the rest of ``num_steps`` steps (static) from its
    start. An all-zero row is a pause of ``num_steps`` steps.

    Example:
        >>> st = after_moves(scene, ClothParams(), taught, jnp.array([[-0.01, 0, 0]] * 3))
    """
    check_shape("moves", moves, (None, 3))

    def one(st, move):
        disp = pair_move(observe(scene, st)["tools"], move)
        st, _ = command_move(st, scene, disp, duration, workspace)
        step = lambda _, s: scene_step(scene, params, s, num_substeps)  # noqa: E731
        return jax.lax.fori_loop(0, num_steps, step, st), None

    return jax.lax.scan(one, state, moves)[0]


def print_response(
    scene: Scene,
    params: ClothParams,
    state: SceneState,
    move: jax.Array,
    num_steps: int = 360,
    num_substeps: int = 8,
    duration: jax.Array | float = 0.5,
    workspace: Workspace = Workspace(),
) -> tuple[jax.Array, jax.Array]:
    """The print's rigid motion (3,) = (dx, dy, dtheta) about the tools' midpoint after
    the tools move by ``move`` (3,) (`pair_move`) over ``duration`` s and the cell runs
    ``num_steps`` steps (static) from the start of the move, and whether it is valid
    (); a rigid garment that follows its grasps gives back ``move``. Where the marks'
    fit is degenerate (collinear or non-finite marks) the motion is 0 and not valid.

    Example:
        >>> r, ok = print_response(scene, ClothParams(), taught, jnp.array([0.0, 0.01, 0.0]))
    """
    check_shape("move", move, (3,))
    before = observe(scene, state)
    st = after_moves(scene, params, state, move[None], num_steps, num_substeps, duration, workspace)
    after = observe(scene, st)
    fit = kabsch_2d(before["features"][:, :2], after["features"][:, :2])
    e = se2_error(fit)
    # the fitted motion as a move about the tools' midpoint: where it takes that point
    mid = jnp.mean(before["tools"][:, :2], axis=0)
    t_mid = fit.R @ mid + fit.t - mid
    out = jnp.concatenate([t_mid, e[2:]])
    return jnp.where(fit.valid, out, 0.0), fit.valid


def plant_jacobian(
    scene: Scene,
    params: ClothParams,
    state: SceneState,
    step: jax.Array | tuple[float, float, float] = (0.01, 0.01, 0.04),
    num_steps: int = 360,
    num_substeps: int = 8,
    duration: jax.Array | float = 0.5,
    workspace: Workspace = Workspace(),
) -> tuple[jax.Array, jax.Array]:
    """The plant (3, 3) that `ServoParams.plant` takes, by central differences of
    `print_response` at ``state``: column j is (answer(+step_j) - answer(-step_j)) /
    (2 step_j) along axis j of (dx, dy, dtheta) (m, m, rad); and whether all six
    answers were valid (). A rigid garment that follows its grasps gives the identity.
    The cloth answers a pull and a push differently, so this is a local, averaged
    description, not a model of the cloth.

    Example:
        >>> plant, ok = plant_jacobian(scene, ClothParams(), taught)
    """
    run = jax.vmap(
        lambda m: print_response(
            scene, params, state, m, num_steps, num_substeps, duration, workspace
        )
    )
    answers, valid = run(plant_moves(step))
    return plant_from_answers(answers, step), jnp.all(valid)


def plant_moves(step: jax.Array | tuple[float, float, float]) -> jax.Array:
    """(6, 3) the pair moves `plant_jacobian` answers: +step_j along each axis j,
    then -step_j (a caller that runs other moves too can batch these with them)."""
    h = jnp.asarray(step, jnp.float32)
    check_shape("step", h, (3,))
    return jnp.concatenate([jnp.diag(h), -jnp.diag(h)])


def plant_from_answers(answers: jax.Array, step: jax.Array | tuple[float, float, float]):
    """(3, 3) plant from the print's answers (6, 3) to `plant_moves(step)`."""
    check_shape("answers", answers, (6, 3))
    h = jnp.asarray(step, answers.dtype)
    return (answers[:3] - answers[3:]).T / (2.0 * h)[None, :]
