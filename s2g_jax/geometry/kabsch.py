"""Weighted rigid registration (Kabsch) in 2D and 3D with the reflection fix, and the
SE(2) pose error (t_x, t_y, theta_z) of Eq. 14-16.

Convention: the returned (R, t) maps source onto target, target ~ R @ source + t.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from s2g_jax import _struct as struct
from s2g_jax._checks import check_shape


@struct.dataclass
class RigidFit:
    """Result of a rigid registration.

    Attributes:
        R: (D, D) float rotation (identity when not valid).
        t: (D,) float translation (0 when not valid).
        valid: () bool, False for degenerate input (too few points, no spread,
            collinear points in 3D, non-finite values).
        rmse: () float, weighted RMS residual of the fit (0 when not valid).
    """

    R: jax.Array
    t: jax.Array
    valid: jax.Array
    rmse: jax.Array


def _prepare(source, target, weights, dim):
    n = check_shape("source", source, ("N", dim))["N"]
    check_shape("target", target, (n, dim))
    w = jnp.ones((n,), source.dtype) if weights is None else jnp.asarray(weights, source.dtype)
    check_shape("weights", w, (n,))
    finite = jnp.all(jnp.isfinite(source), -1) & jnp.all(jnp.isfinite(target), -1) & jnp.isfinite(w)
    w = jnp.where(finite & (w > 0), w, 0.0)
    src = jnp.where(w[:, None] > 0, source, 0.0)
    tgt = jnp.where(w[:, None] > 0, target, 0.0)
    wsum = jnp.sum(w)
    ws = jnp.maximum(wsum, 1e-30)
    cs = jnp.sum(w[:, None] * src, 0) / ws
    ct = jnp.sum(w[:, None] * tgt, 0) / ws
    ps = jnp.where(w[:, None] > 0, src - cs, 0.0)
    pt = jnp.where(w[:, None] > 0, tgt - ct, 0.0)
    count = jnp.sum(w > 0)
    return w, ws, cs, ct, ps, pt, count


def _finish(R, cs, ct, ps, pt, w, ws, valid, dim):
    R = jnp.where(valid, R, jnp.eye(dim, dtype=ps.dtype))
    t = jnp.where(valid, ct - R @ cs, 0.0)
    res = pt - ps @ R.T
    rmse = jnp.sqrt(jnp.sum(w * jnp.sum(res * res, -1)) / ws)
    return RigidFit(R=R, t=t, valid=valid, rmse=jnp.where(valid, rmse, 0.0))


def kabsch_2d(
    source: jax.Array,
    target: jax.Array,
    weights: jax.Array | None = None,
    min_spread: float = 1e-6,
) -> RigidFit:
    """Best rotation and translation in the plane mapping source onto target.

    Closed form of the SVD solution with the reflection fix (Eq. 14-15): for centred
    points the optimal angle is atan2(sum w (p x q), sum w (p . q)).

    Args:
        source: (N, 2) float, e.g. the unfolded current region.
        target: (N, 2) float, e.g. the unfolded desired region.
        weights: (N,) float >= 0, 0 for points to ignore (a mask); None for all 1.
        min_spread: () float, RMS distance from the centroid (m) below which the
            source is treated as one point (degenerate).

    Returns:
        `RigidFit` with R (2, 2), t (2,). Degenerate when fewer than 2 valid points or
        the source has no spread: identity, zero translation, valid False.

    Example:
        >>> fit = kabsch_2d(p, p @ rot(0.1).T + jnp.array([0.01, 0.0]))
    """
    w, ws, cs, ct, ps, pt, count = _prepare(source, target, weights, 2)
    dot = jnp.sum(w * jnp.sum(ps * pt, -1))
    cross = jnp.sum(w * (ps[:, 0] * pt[:, 1] - ps[:, 1] * pt[:, 0]))
    spread_s = jnp.sqrt(jnp.sum(w * jnp.sum(ps * ps, -1)) / ws)
    spread_t = jnp.sqrt(jnp.sum(w * jnp.sum(pt * pt, -1)) / ws)
    valid = (count >= 2) & (spread_s > min_spread) & (spread_t > min_spread)
    valid = valid & ((jnp.abs(dot) + jnp.abs(cross)) > 0)
    R = rot2(jnp.arctan2(cross, dot))
    return _finish(R, cs, ct, ps, pt, w, ws, valid, 2)


def kabsch_3d(
    source: jax.Array,
    target: jax.Array,
    weights: jax.Array | None = None,
    min_spread: float = 1e-6,
) -> RigidFit:
    """Best rotation and translation in 3D mapping source onto target (SVD + reflection fix).

    Args:
        source, target: (N, 3) float; weights: (N,) float >= 0 or None.
        min_spread: () float, the second principal spread (RMS, m) of the source below
            which it counts as collinear (rotation about the line undetermined).

    Returns:
        `RigidFit` with R (3, 3), t (3,). Degenerate when fewer than 3 valid points,
        collinear or coincident source or target: identity, zero, valid False.
    """
    w, ws, cs, ct, ps, pt, count = _prepare(source, target, weights, 3)
    H = (w[:, None] * ps).T @ pt  # (3, 3) cross-covariance source -> target
    U, _, Vt = jnp.linalg.svd(H)
    d = jnp.sign(jnp.linalg.det(Vt.T @ U.T))
    d = jnp.where(d == 0, 1.0, d)
    S = jnp.diag(jnp.stack([jnp.ones_like(d), jnp.ones_like(d), d]))
    R = Vt.T @ S @ U.T
    spread = lambda q: jnp.sqrt(jnp.linalg.eigvalsh((w[:, None] * q).T @ q / ws)[1])  # noqa: E731
    valid = (count >= 3) & (spread(ps) > min_spread) & (spread(pt) > min_spread)
    valid = valid & jnp.all(jnp.isfinite(R))
    return _finish(R, cs, ct, ps, pt, w, ws, valid, 3)


def se2_error(fit: RigidFit) -> jax.Array:
    """(3,) planar pose error [t_x, t_y, theta_z] of a 2D fit (Eq. 16).

    theta_z = atan2(R[1, 0], R[0, 0]) in (-pi, pi].
    """
    check_shape("fit.R", fit.R, (2, 2))
    return jnp.stack([fit.t[0], fit.t[1], jnp.arctan2(fit.R[1, 0], fit.R[0, 0])])


def rot2(theta: jax.Array) -> jax.Array:
    """(2, 2) rotation matrix by angle theta (rad)."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack([jnp.stack([c, -s]), jnp.stack([s, c])])
