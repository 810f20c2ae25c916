"""Deformation-aware hierarchical visual servo (Eq. 14-20, Algorithm 1) as pure functions.

Pieces, each for one world (vmap for batches):

- `regional_errors`: every control region of the current and desired skeletons is
  unfolded onto the platen plane and registered with 2D Kabsch; e_r = (t_x, t_y,
  theta_z) moves the current region onto the desired one.
- `compensate` (Eq. 17), `adaptive_gain` (Eq. 18), `arm_displacements` (Eq. 20).
- `servo_update`: one tick of Algorithm 1's two loops written as a state machine,
  so a closed loop can run inside `lax.while_loop` / `lax.scan`. Each tick takes the
  latest regional errors and returns the bimanual command and why (a reason code).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from s2g_jax import _struct as struct
from s2g_jax._checks import check_shape
from s2g_jax.geometry.distance import masked_mean
from s2g_jax.geometry.kabsch import kabsch_2d, rot2, se2_error
from s2g_jax.geometry.platen import Platen, unfold_to_platen
from s2g_jax.servo.plant_update import broyden_update, measured_pair_move, wrap_angle

#: Reason codes of `ServoInfo.reason`.
MOVING, ALIGNED, MAX_LOOPS, INVALID_ESTIMATE, DEGENERATE_REGION = 0, 1, 2, 3, 4
REASONS = ("moving", "aligned", "max_loops", "invalid_estimate", "degenerate_region")


@struct.dataclass
class ServoParams:
    """Controller gains and tolerances (traced, so sweeps do not recompile).

    Attributes:
        k_min: () gain for large errors. k_max: () gain for small errors.
        epsilon: (3,) transition scale of the adaptive gain (m, m, rad).
        tolerance: (3,) per-component tolerance of a region's error (m, m, rad).
        max_regional_loops: () int, the outer loop stops after this many regional
            PBVS loops (Algorithm 1 with the paper's 10).
        max_inner_ticks: () int, an inner loop gives its region up after this many
            commands (the paper's inner loop has no limit; a region that cannot be
            corrected would otherwise hold the servo forever).
        stall_ratio: () an inner loop also gives its region up when the region's
            error, in units of its tolerance (largest component), is not below
            ``stall_ratio`` times its value at the previous command: with only the
            hem held, a far region may not follow the grasps, and pushing on
            only drags the others away. inf (the default) is the paper's loop.
        swing_compensation: () in [0, 1], how much of Eq. 17's compensation is
            applied (`compensate`): 1 (the default) is the paper's rigid garment,
            where turning the grasps about their midpoint swings the region round
            it and the command's translation cancels that swing; 0 commands the
            region's own translation (of its centroid) and turns the grasps in
            place. A cloth that turns little when its hem is turned gets a lateral
            push out of the full compensation (docs/paper_results.md, "How the
            print follows the grasps"). Needs the regions' centroids
            (`servo_update`'s ``centroids``); without them it has no effect.
        plant: (3, 3) how the print answers a rigid move of the grasp pair about its
            midpoint, both as (dx, dy, dtheta) (m, m, rad): column j is the print's
            motion per unit move along j (`sim.response.plant_jacobian` measures it).
            The identity (the default) is the paper's rigid garment; with another
            plant the commanded move is the one whose predicted answer best matches
            the wanted one (`invert_plant`).
        plant_damping: () >= 0, Tikhonov weight on the move's size in that fit (0:
            none; needed when the plant is nearly singular).
        plant_radius: () m, weighs turns against shifts in the fit (a turn of
            theta counts as theta x radius of motion, the print's RMS radius).
        plant_rate: () in [0, 1], how much of each measured answer the servo learns
            (`plant_update.broyden_update`): after every command it compares the move
            the grasp pair made with how far the commanded region went, and corrects
            its own copy of the plant (`ServoState.plant_change`), starting each trial
            from ``plant``. 0 (the default) learns nothing: the fixed plant.
        plant_min_move: () m, moves shorter than this (turns counted at
            ``plant_radius``) teach nothing: their answer is mostly estimate noise.
    """

    k_min: jax.Array | float = 0.4
    k_max: jax.Array | float = 0.9
    epsilon: jax.Array = struct.field(default_factory=lambda: jnp.array([0.005, 0.005, 0.01]))
    tolerance: jax.Array = struct.field(default_factory=lambda: jnp.array([0.002, 0.002, 0.005]))
    max_regional_loops: jax.Array | int = 10
    max_inner_ticks: jax.Array | int = 25
    stall_ratio: jax.Array | float = float("inf")
    swing_compensation: jax.Array | float = 1.0
    plant: jax.Array = struct.field(default_factory=lambda: jnp.eye(3))
    plant_damping: jax.Array | float = 0.0
    plant_radius: jax.Array | float = 0.1
    plant_rate: jax.Array | float = 0.0
    plant_min_move: jax.Array | float = 0.002


def regional_errors(
    current: jax.Array,
    desired: jax.Array,
    region_vertices: jax.Array,
    region_mask: jax.Array,
    platen: Platen,
) -> tuple[jax.Array, jax.Array]:
    """Per-region SE(2) error that moves the current skeleton onto the desired one.

    Args:
        current, desired: (V, 3) skeleton vertices (m).
        region_vertices, region_mask: (R, M) from `Skeleton`.
        platen: the board (for unfolding).

    Returns:
        errors (R, 3) = (t_x, t_y, theta_z) with desired ~ R(theta) current + t in the
        unfolded plane, and valid (R,) bool (False for a degenerate or non-finite
        region; its error is then 0).

    Example:
        >>> e, ok = regional_errors(x, x_star, sk.region_vertices, sk.region_mask, Platen())
    """
    nv = check_shape("current", current, ("V", 3))["V"]
    check_shape("desired", desired, (nv, 3))
    cur2 = unfold_to_platen(current, platen)
    des2 = unfold_to_platen(desired, platen)

    def one(idx, mask):
        fit = kabsch_2d(cur2[idx], des2[idx], mask.astype(cur2.dtype))
        return se2_error(fit), fit.valid

    return jax.vmap(one)(region_vertices, region_mask)


def compensate(
    error: jax.Array,
    p_ctrl: jax.Array,
    pivot: jax.Array | None = None,
    weight: jax.Array | float = 1.0,
) -> jax.Array:
    """Eq. 17: express the region's correction as a rotation about the control point.

    error (3,) = (t_x, t_y, theta); p_ctrl (2,) -> e' (3,) with
    t' = t - (I - R(theta)) p_ctrl, so that R(theta) (p - p_ctrl) + p_ctrl + t' equals
    R(theta) p + t for every p.

    With a ``pivot`` (2,), the region's centroid, t' is blended between that and the
    translation the error gives the pivot, t_c = R(theta) pivot + t - pivot:
    t' = t_c + weight (R(theta) - I)(p_ctrl - pivot); weight 1 is Eq. 17 for any pivot,
    0 is t_c (`ServoParams.swing_compensation`).

    Example:
        >>> e_comp = compensate(jnp.array([0.01, 0.0, 0.02]), jnp.array([-0.4, 0.0]))
    """
    R = rot2(error[2])
    eye = jnp.eye(2, dtype=error.dtype)
    if pivot is None:
        t = error[:2] - (eye - R) @ p_ctrl
    else:
        t_c = (R - eye) @ pivot + error[:2]
        t = t_c + jnp.asarray(weight, error.dtype) * ((R - eye) @ (p_ctrl - pivot))
    return jnp.concatenate([t, error[2:]])


def region_centroids(
    current: jax.Array,
    region_vertices: jax.Array,
    region_mask: jax.Array,
    platen: Platen,
) -> jax.Array:
    """(R, 2) centroid of each control region of ``current`` (V, 3) unfolded onto the
    platen plane (m), the masked mean of its vertices (the centre of `regional_errors`'
    Kabsch fit); 0 for a region with no vertex.

    Example:
        >>> c = region_centroids(x, sk.region_vertices, sk.region_mask, Platen())
    """
    check_shape("current", current, ("V", 3))
    cur2 = unfold_to_platen(current, platen)
    per_axis = jax.vmap(masked_mean, in_axes=(1, None))  # (M, 2), (M,) -> (2,)
    return jax.vmap(lambda idx, mask: per_axis(cur2[idx], mask))(region_vertices, region_mask)


def adaptive_gain(
    e_comp: jax.Array, k_min: jax.Array, k_max: jax.Array, epsilon: jax.Array
) -> jax.Array:
    """Eq. 18: (Delta t_x, Delta t_y, Delta theta) = K(e') e', gain per component
    k_min + (k_max - k_min) eps / (|e'| + eps): near k_max for small errors, k_min
    for large ones."""
    eps = jnp.asarray(epsilon)
    k = k_min + (k_max - k_min) * eps / (jnp.abs(e_comp) + eps)
    return k * e_comp


def arm_displacements(delta: jax.Array, p_arms: jax.Array, p_ctrl: jax.Array) -> jax.Array:
    """Eq. 20: planar displacement (2, 2) of the two grasps for the increment
    delta (3,) = (Delta t_x, Delta t_y, Delta theta) about p_ctrl (2,); p_arms (2, 2)."""
    R = rot2(delta[2])
    return delta[:2] + (p_arms - p_ctrl) @ (R - jnp.eye(2, dtype=delta.dtype)).T


def invert_plant(
    wanted: jax.Array,
    plant: jax.Array,
    damping: jax.Array | float = 0.0,
    radius: jax.Array | float = 0.1,
) -> jax.Array:
    """The pair move m (3,) whose predicted answer ``plant @ m`` best matches
    ``wanted`` (3,) (both (dx, dy, dtheta) about the grasps' midpoint, m, m, rad):
    argmin |W (plant m - wanted)|^2 + damping |W m|^2 with W = diag(1, 1, radius).
    The identity plant with no damping gives ``wanted`` back. A fit that is not
    finite (a singular plant with no damping) gives a zero move.

    Example:
        >>> m = invert_plant(jnp.array([0.01, 0.0, 0.0]), 0.5 * jnp.eye(3))  # 0.02 m
    """
    check_shape("wanted", wanted, (3,))
    check_shape("plant", plant, (3, 3))
    dt = wanted.dtype
    w = jnp.stack([jnp.ones((), dt), jnp.ones((), dt), jnp.asarray(radius, dt)])
    a = w[:, None] * plant.astype(dt)
    lhs = a.T @ a + jnp.asarray(damping, dt) * jnp.diag(w * w)
    m = jnp.linalg.solve(lhs, a.T @ (w * wanted))
    m = jnp.where(jnp.all(jnp.isfinite(m)), m, jnp.zeros_like(m))
    # the rigid garment exactly (no rounding of the solve): the paper's servo
    rigid = jnp.all(plant == jnp.eye(3, dtype=plant.dtype)) & (jnp.asarray(damping) == 0)
    return jnp.where(rigid, wanted, m)


def within_tolerance(errors: jax.Array, tolerance: jax.Array) -> jax.Array:
    """(R,) bool, every component of each region's error within tolerance."""
    return jnp.all(jnp.abs(errors) <= tolerance, axis=-1)


@struct.dataclass
class ServoState:
    """Where Algorithm 1 is.

    Attributes:
        region: () int32, the region being corrected by the inner loop, -1 when
            the outer loop is scanning.
        regional_loops: () int32, inner loops started so far.
        inner_ticks: () int32, commands sent in the current inner loop.
        done: () bool, the servo has stopped (aligned or out of loops).
        stop_reason: () int32, ALIGNED or MAX_LOOPS once done, else MOVING.
        ticks: () int32, servo iterations so far.
        last_norm: () float32, the commanded region's error at the previous command,
            in units of its tolerance (inf before the first command of a loop).
        plant_change: (3, 3) float32, what this trial has learned: the plant in use
            is ``ServoParams.plant + plant_change`` (zero unless ``plant_rate`` > 0).
        last_region: () int32, the region the previous tick commanded (-1: none).
        last_wanted: (3,) float32, that region's compensated error then (its wanted
            motion, as `compensate` gives it).
        last_arms: (2, 2) float32, the grasps then (m); their mean was the
            control point.
    """

    region: jax.Array
    regional_loops: jax.Array
    inner_ticks: jax.Array
    done: jax.Array
    stop_reason: jax.Array
    ticks: jax.Array
    last_norm: jax.Array
    plant_change: jax.Array
    last_region: jax.Array
    last_wanted: jax.Array
    last_arms: jax.Array


def init_servo() -> ServoState:
    """A servo that has not started: scanning, no loops, not done, nothing learned."""
    i = jnp.zeros((), jnp.int32)
    return ServoState(
        region=i - 1,
        regional_loops=i,
        inner_ticks=i,
        done=jnp.zeros((), bool),
        stop_reason=i,
        ticks=i,
        last_norm=jnp.full((), jnp.inf, jnp.float32),
        plant_change=jnp.zeros((3, 3), jnp.float32),
        last_region=i - 1,
        last_wanted=jnp.zeros((3,), jnp.float32),
        last_arms=jnp.zeros((2, 2), jnp.float32),
    )


@struct.dataclass
class ServoInfo:
    """What one tick did. reason: () int (see `REASONS`); region: () int, the region
    commanded (-1 if none); errors: (R, 3) the errors used; e_comp: (3,) the
    compensated error of the commanded region."""

    reason: jax.Array
    region: jax.Array
    errors: jax.Array
    e_comp: jax.Array


def servo_update(
    params: ServoParams,
    state: ServoState,
    errors: jax.Array,
    errors_valid: jax.Array,
    estimate_valid: jax.Array | bool,
    p_arms: jax.Array,
    centroids: jax.Array | None = None,
) -> tuple[ServoState, jax.Array, ServoInfo]:
    """One servo tick of Algorithm 1 for fresh regional errors.

    The outer loop corrects the first region out of tolerance; its inner loop keeps
    commanding that region until it is within tolerance, then the outer loop scans
    again from the first region. An inner loop that hits ``max_inner_ticks`` or
    stalls (see `ServoParams.stall_ratio`) hands over to the next region out of
    tolerance after it instead, so one stuck region does not take every loop. The
    servo stops when every region is valid and within tolerance (ALIGNED) or when a
    new inner loop would exceed
    ``max_regional_loops`` (MAX_LOOPS). A degenerate region counts as not aligned;
    when it is the one to correct, the tick commands nothing (DEGENERATE_REGION) and
    the next tick, with a fresh estimate, tries again. A flagged or non-finite
    estimate commands nothing and changes no state (INVALID_ESTIMATE). With
    ``params.plant_rate`` > 0 each tick first learns from the previous command
    (`plant_update.broyden_update`, on the pair's move as measured from ``p_arms``
    and the commanded region's answer) and fits its command to the learned plant.

    Args:
        params: gains and tolerances.
        state: from `init_servo` or the previous tick.
        errors: (R, 3) regional errors; errors_valid: (R,) bool.
        estimate_valid: () bool, False if the skeleton estimate is flagged.
        p_arms: (2, 2) grasp positions in the plane (m), left arm first.
        centroids: (R, 2) the regions' centroids (`region_centroids`), for
            ``params.swing_compensation``; None applies Eq. 17 in full.

    Returns:
        (new state, displacement (2, 2) of the two grasps in the plane (m), info);
        the displacement is zero unless the reason is MOVING.
    """
    n_r = check_shape("errors", errors, ("R", 3))["R"]
    check_shape("errors_valid", errors_valid, (n_r,))
    check_shape("p_arms", p_arms, (2, 2))
    finite = jnp.all(jnp.isfinite(errors)) & jnp.all(jnp.isfinite(p_arms))
    if centroids is not None:
        check_shape("centroids", centroids, (n_r, 2))
        finite = finite & jnp.all(jnp.isfinite(centroids))
    est_ok = jnp.asarray(estimate_valid) & finite
    err = jnp.where(finite, errors, 0.0)
    ok_r = within_tolerance(err, params.tolerance) & errors_valid
    out_of_tol = ~ok_r
    aligned = ~jnp.any(out_of_tol)
    # Inner loop carries on with its region while that region is out of tolerance;
    # otherwise the outer loop picks the first region out of tolerance.
    norms = jnp.max(jnp.abs(err) / params.tolerance, axis=-1)  # (R,)
    here = jnp.maximum(state.region, 0)
    staying = (
        (state.region >= 0)
        & out_of_tol[here]
        & (state.inner_ticks < params.max_inner_ticks)
        & (norms[here] < params.stall_ratio * state.last_norm)
    )
    # A region given up (tick limit or stall) hands over to the next region out of
    # tolerance after it (cyclically); otherwise the scan starts from the first.
    gave_up = (state.region >= 0) & out_of_tol[here] & ~staying
    start = jnp.where(gave_up, here + 1, 0)
    first = (jnp.argmax(jnp.roll(out_of_tol, -start)) + start) % n_r
    region = jnp.where(staying, state.region, first).astype(jnp.int32)
    starts_loop = ~staying & ~aligned
    out_of_loops = starts_loop & (state.regional_loops >= params.max_regional_loops)
    degenerate = ~errors_valid[region]

    live = ~state.done & est_ok
    stop_aligned = live & aligned
    stop_loops = live & ~aligned & out_of_loops
    move = live & ~aligned & ~out_of_loops & ~degenerate
    reason = jnp.select(
        [state.done, ~est_ok, stop_aligned, stop_loops, degenerate],
        [state.stop_reason, INVALID_ESTIMATE, ALIGNED, MAX_LOOPS, DEGENERATE_REGION],
        MOVING,
    ).astype(jnp.int32)

    p_ctrl = jnp.mean(p_arms, axis=0)

    def wanted(r, ctrl):  # region r's compensated error about ``ctrl``
        if centroids is None:
            return compensate(err[r], ctrl)
        pivot = jnp.where(finite, centroids[r], ctrl)
        return compensate(err[r], ctrl, pivot, params.swing_compensation)

    # What the previous command did: the pair's move and the answer of its region.
    # The plant in use learns from them (Broyden) before this tick's command.
    plant = params.plant + state.plant_change
    before = jnp.maximum(state.last_region, 0)
    answer = state.last_wanted - wanted(before, jnp.mean(state.last_arms, axis=0))
    answer = answer.at[2].set(wrap_angle(answer[2]))
    learned_plant, learned = broyden_update(
        plant, measured_pair_move(state.last_arms, p_arms), answer, params.plant_rate,
        params.plant_radius, params.plant_min_move,
    )  # fmt: skip
    learns = (state.last_region >= 0) & ~state.done & est_ok & errors_valid[before] & learned
    learns = learns & (jnp.asarray(params.plant_rate) > 0)
    plant = jnp.where(learns, learned_plant, plant)

    e_comp = wanted(region, p_ctrl)
    delta = adaptive_gain(e_comp, params.k_min, params.k_max, params.epsilon)
    delta = invert_plant(delta, plant, params.plant_damping, params.plant_radius)
    disp = jnp.where(move, arm_displacements(delta, p_arms, p_ctrl), 0.0)

    done = state.done | stop_aligned | stop_loops
    new = ServoState(
        region=jnp.where(move, region, jnp.where(live & aligned, -1, state.region)),
        regional_loops=state.regional_loops + (move & starts_loop).astype(jnp.int32),
        inner_ticks=jnp.where(
            move, jnp.where(starts_loop, 1, state.inner_ticks + 1), state.inner_ticks
        ).astype(jnp.int32),
        done=done,
        stop_reason=jnp.where(state.done, state.stop_reason, jnp.where(done, reason, MOVING)),
        ticks=state.ticks + 1,
        last_norm=jnp.where(move, norms[region], state.last_norm).astype(jnp.float32),
        plant_change=jnp.where(learns, plant - params.plant, state.plant_change).astype(
            jnp.float32
        ),
        last_region=jnp.where(move, region, jnp.where(live, -1, state.last_region)).astype(
            jnp.int32
        ),
        last_wanted=jnp.where(move, e_comp, state.last_wanted).astype(jnp.float32),
        last_arms=jnp.where(move, p_arms, state.last_arms).astype(jnp.float32),
    )
    info = ServoInfo(reason=reason, region=jnp.where(move, region, -1), errors=err, e_comp=e_comp)
    return new, disp, info
