"""How far a trial's print is from its goal, in the board's plane.

The closed loop's result measures: the feature RMSE of the four printed marks, the part
no rigid move can remove (`rigid_floor_xy`), how the print area is stretched
(`print_strain_xy`), and how far the print can be off while the skeleton reads aligned
(`skeleton_bound_xy`). All take one trial's (4, 3) marks; vmap for a batch.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from s2g_jax.geometry.kabsch import kabsch_2d
from s2g_jax.geometry.platen import Platen, unfold_to_platen


def feature_rmse_xy(features: jax.Array, desired: jax.Array) -> jax.Array:
    """() RMS distance in the xy-plane of the feature points (4, 3) to their desired
    positions (m)."""
    d = features[..., :2] - desired[..., :2]
    return jnp.sqrt(jnp.mean(jnp.sum(d * d, -1), -1))


def rigid_floor_xy(features: jax.Array, desired: jax.Array) -> jax.Array:
    """() feature RMSE in the xy-plane (m) left after the best in-plane rigid motion of
    ``features`` (4, 3) onto ``desired``: the part of the error that no rigid move of
    the garment can remove (it deformed differently, e.g. a drape set by friction)."""
    fit = kabsch_2d(features[..., :2], desired[..., :2])
    return feature_rmse_xy(features[..., :2] @ fit.R.T + fit.t, desired)


def _affine_fit(src: jax.Array, dst: jax.Array) -> jax.Array:
    """(2, 2) least-squares A with dst ~ src A^T for centred (n, 2) point sets; the
    identity when ``src`` is collinear or not finite."""
    gram = src.T @ src
    ok = (jnp.linalg.det(gram) > 1e-12 * jnp.trace(gram) ** 2 + 1e-20) & jnp.all(
        jnp.isfinite(gram) & jnp.isfinite(dst.T @ src)
    )
    eye = jnp.eye(2, dtype=src.dtype)
    a = jnp.linalg.solve(jnp.where(ok, gram, eye), jnp.where(ok, src.T @ dst, eye)).T
    return jnp.where(ok, a, eye)


def print_strain_xy(features: jax.Array, desired: jax.Array) -> tuple[jax.Array, jax.Array]:
    """How the print area of ``features`` (4, 3) is deformed against ``desired`` (4, 3),
    in the xy-plane.

    The best affine map (least squares) takes the centred desired marks onto the
    centred current ones, current ~ A desired; A = R S with R a rotation and S
    symmetric (polar decomposition). Returns:

    - ``affine_floor`` (): the feature RMSE (m) left after the best affine map of
      ``features`` onto ``desired``: what even a uniform stretch and shear of the
      print area would not remove (wrinkles, non-linear drape).
    - ``stretch`` (2,): diag(S), the print area's length along the board's x and y
      axes relative to the taught one (1.05: 5 % longer).

    With collinear desired marks the map is the identity (stretch 1); non-finite
    marks give a NaN floor, as they give a NaN RMSE.

    Example:
        >>> floor, (sx, sy) = print_strain_xy(final_features, taught_features)
    """
    cur, des = features[..., :2], desired[..., :2]
    c0, d0 = cur - cur.mean(0), des - des.mean(0)
    _, sv, vt = jnp.linalg.svd(_affine_fit(d0, c0))  # current ~ A desired
    stretch = jnp.diagonal(vt.T @ (sv[:, None] * vt))
    back = c0 @ _affine_fit(c0, d0).T  # the best affine map of current onto desired
    floor = jnp.sqrt(jnp.mean(jnp.sum((back - d0) ** 2, -1)))
    return floor, stretch


def skeleton_bound_xy(
    skeleton: jax.Array,
    features: jax.Array,
    desired_skeleton: jax.Array,
    desired_features: jax.Array,
    vertex_ids: jax.Array,
    vertex_mask: jax.Array,
    platen: Platen,
) -> jax.Array:
    """() feature RMSE in the xy-plane (m) that would be left if the servo's skeleton
    vertices were moved exactly onto the desired ones by one rigid in-plane motion.

    The servo sees the skeleton, not the print: this is how far the print can be off
    while the skeleton says aligned. The skeletons (Vs, 3) are unfolded onto the
    board (`unfold_to_platen`, as the servo does), the best 2D rigid fit of
    ``skeleton[vertex_ids]`` onto ``desired_skeleton[vertex_ids]`` (``vertex_mask``
    (M,) bool weights them) is applied to ``features`` (4, 3), and the result is
    compared with ``desired_features`` (4, 3). With fewer than 2 valid vertices the
    fit is the identity (`kabsch_2d`'s flag), and the result is the plain RMSE.

    Example:
        >>> b = skeleton_bound_xy(sk_now, f_now, sk_goal, f_goal, ids, mask, Platen())
    """
    cur = unfold_to_platen(skeleton, platen)[vertex_ids]
    des = unfold_to_platen(desired_skeleton, platen)[vertex_ids]
    fit = kabsch_2d(cur, des, vertex_mask.astype(cur.dtype))
    return feature_rmse_xy(features[..., :2] @ fit.R.T + fit.t, desired_features)


def strain_entries(features: jax.Array, desired: jax.Array) -> dict[str, jax.Array]:
    """`print_strain_xy` as the two result entries of a trial (or, vmapped, a batch):
    ``affine_floor`` and ``print_stretch``."""
    floor, stretch = print_strain_xy(features, desired)
    return {"affine_floor": floor, "print_stretch": stretch}


def rigid_offset_xy(features: jax.Array, desired: jax.Array) -> jax.Array:
    """(3,) the rigid part of the print's error in the xy-plane: the shift (m) of the
    marks' centroid from ``features`` (4, 3) to ``desired`` (4, 3) and the turn (rad)
    of the best rigid fit between them, about that centroid. Its RMSE share is
    sqrt(shift^2 + (turn x the marks' RMS radius)^2) when the deformation is small.
    Collinear marks give turn 0 (`kabsch_2d`'s identity); non-finite marks give NaN,
    as they give a NaN RMSE.

    Example:
        >>> dx, dy, dth = rigid_offset_xy(final_features, taught_features)
    """
    cur, des = features[..., :2], desired[..., :2]
    fit = kabsch_2d(cur, des)
    turn = jnp.arctan2(fit.R[1, 0], fit.R[0, 0])
    return jnp.concatenate([des.mean(0) - cur.mean(0), turn[None]])


def coupled_floor_xy(
    offset: jax.Array, marks: jax.Array, turn_per_travel: jax.Array | float
) -> jax.Array:
    """The least feature RMSE (same units as ``marks``) that moves of a print coupled
    like the hem grasps' can leave from a start ``offset`` (3,): (x, y, angle) of the
    print against its goal (lengths in ``marks``' units, angle in rad).

    The model behind it (docs/paper_results.md, "Which starts end in the tail"): x is
    free, and travel ``s`` along y turns the print by ``-turn_per_travel * s`` (rad per
    unit length), so y and the turn cannot be set apart. Over ``s`` it minimises
    ``(y + s)**2 + r**2 * (angle - k s)**2``, the RMSE of ``marks`` (4, 2) about their
    centroid (radius of gyration ``r``) under a small residual turn. 0 turn per travel:
    y is free but the turn cannot be reached, r |angle|.
    """
    c = marks - jnp.mean(marks, axis=0)
    r2 = jnp.mean(jnp.sum(c * c, axis=-1))
    y, angle, k = offset[1], offset[2], jnp.asarray(turn_per_travel, offset.dtype)
    s = (r2 * k * angle - y) / (1.0 + r2 * k * k)
    return jnp.sqrt((y + s) ** 2 + r2 * (angle - k * s) ** 2)
