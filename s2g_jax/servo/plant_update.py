"""Learning the plant online: a Broyden update from the servo's own moves.

`ServoParams.plant` is one fixed answer of the print to a move of the grasp pair.
The cloth answers differently from start to start (it sticks, slips, and can even turn
the print against the pair), so a servo may instead refine its plant after every
command from what the move did, as uncalibrated visual servoing does. Two pieces,
each for one world:

- `measured_pair_move`: the rigid move (dx, dy, dtheta) that took the grasp pair from one
  position to the next (midpoint shift, turn of the line between the grasps).
- `broyden_update`: the rank-one change of the plant that makes it predict the last
  answer (the secant condition), scaled by a learning rate, in the same turn-weighted
  metric as `controller.invert_plant`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from s2g_jax._checks import check_shape


def wrap_angle(a: jax.Array) -> jax.Array:
    """Angle(s) wrapped to [-pi, pi) (rad)."""
    return jnp.mod(a + jnp.pi, 2.0 * jnp.pi) - jnp.pi


def measured_pair_move(before: jax.Array, after: jax.Array) -> jax.Array:
    """(3,) = (dx, dy, dtheta) (m, m, rad): the rigid move about the grasps' midpoint
    that takes the pair ``before`` (2, 2) to ``after`` (2, 2) (rows: left, right grasp
    in the plane); the inverse of `sim.response.pair_move`. dx, dy shift the midpoint;
    dtheta turns the line between the grasps (CCW positive, in [-pi, pi]). A pair whose
    grasps coincide has no line: its turn is 0.

    Example:
        >>> before = jnp.array([[0.0, 0.1], [0.0, -0.1]])
        >>> measured_pair_move(before, before + jnp.array([0.01, 0.0]))
        Array([0.01, 0.  , 0.  ], dtype=float32)
    """
    check_shape("before", before, (2, 2))
    check_shape("after", after, (2, 2))
    shift = jnp.mean(after, axis=0) - jnp.mean(before, axis=0)
    d0, d1 = before[0] - before[1], after[0] - after[1]
    cross = d0[0] * d1[1] - d0[1] * d1[0]
    dot = jnp.dot(d0, d1)
    turn = jnp.where((cross == 0) & (dot == 0), 0.0, jnp.arctan2(cross, dot))
    return jnp.concatenate([shift, turn[None].astype(shift.dtype)])


def broyden_update(
    plant: jax.Array,
    move: jax.Array,
    answer: jax.Array,
    rate: jax.Array | float,
    radius: jax.Array | float = 0.1,
    min_move: jax.Array | float = 0.0,
) -> tuple[jax.Array, jax.Array]:
    """Broyden's rank-one update of ``plant`` (3, 3) after the pair ``move`` (3,)
    brought the print ``answer`` (3,) (both (dx, dy, dtheta); m, m, rad).

    With W = diag(1, 1, radius) (turns counted as arc length at ``radius`` m, as in
    `invert_plant`): plant + rate (answer - plant move) (W^2 move)^T / |W move|^2.
    Rate 1 makes the new plant predict ``answer`` for ``move`` exactly; rate 0 keeps
    ``plant``. Returns (plant (3, 3), learned () bool). Nothing is learned (the plant
    comes back unchanged, learned False) for a move shorter than ``min_move`` (|W move|,
    m; a move lost in the measurement noise), a zero move, or anything not finite.

    Example:
        >>> pull, went = jnp.array([0.01, 0.0, 0.0]), jnp.array([0.004, 0.0, 0.0])
        >>> b, ok = broyden_update(jnp.eye(3), pull, went, 1.0)
        >>> round(float(b[0, 0]), 6)  # the print followed 40 % of the pull
        0.4
    """
    check_shape("plant", plant, (3, 3))
    check_shape("move", move, (3,))
    check_shape("answer", answer, (3,))
    dt = plant.dtype
    move, answer = move.astype(dt), answer.astype(dt)
    w2 = jnp.stack([jnp.ones((), dt), jnp.ones((), dt), jnp.asarray(radius, dt) ** 2])
    size2 = jnp.sum(w2 * move * move)
    step = jnp.outer(answer - plant @ move, w2 * move) / jnp.where(size2 > 0, size2, 1.0)
    new = plant + jnp.asarray(rate, dt) * step
    learned = (size2 > 0) & (size2 >= jnp.asarray(min_move, dt) ** 2) & jnp.all(jnp.isfinite(new))
    return jnp.where(learned, new, plant), learned
