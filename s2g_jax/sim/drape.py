"""How faithfully a dressed shirt follows the in-plane offset it was dressed at.

A dressing (`closed_loop.dressed_start`) wraps the pattern on the board moved by an
offset (t_x, t_y, theta) about the board's centre, lets it drape and pulls the hem
taut. If the cloth followed the offset rigidly, the print points of a shirt dressed at
offset o_i would be those of a reference dressing (offset o_r) moved by the relative
offset. These functions measure how far the drape departs from that: the pose the
print points actually took (`achieved_poses`) against the commanded one
(`commanded_poses`), and how the departures group into separate rest poses
(`gap_modes`). `experiments/drape_repeatability.py` reports them.
"""

from __future__ import annotations

import contextlib
import functools

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax.geometry.kabsch import kabsch_2d, se2_error


def commanded_poses(offsets: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(K, 3) [t_x, t_y, theta] (m, rad) of the rigid motion taking a shirt dressed at
    ``reference`` (3,) to one dressed at each of ``offsets`` (K, 3), if the cloth
    followed the offsets exactly (float64).

    An offset moves the flat pattern p to R(theta) p + t, so the relative motion is
    R(theta_i - theta_r) and t_i - R(theta_i - theta_r) t_r.

    Example:
        >>> commanded_poses(np.array([[0.01, 0.0, 0.0]]), np.zeros(3))
        array([[0.01, 0.  , 0.  ]])
    """
    off = np.asarray(offsets, np.float64).reshape(-1, 3)
    ref = np.asarray(reference, np.float64).reshape(3)
    dth = off[:, 2] - ref[2]
    c, s = np.cos(dth), np.sin(dth)
    tx = off[:, 0] - (c * ref[0] - s * ref[1])
    ty = off[:, 1] - (s * ref[0] + c * ref[1])
    return np.stack([tx, ty, np.arctan2(np.sin(dth), np.cos(dth))], 1)


@jax.jit
def achieved_poses(features: jax.Array, reference: jax.Array) -> jax.Array:
    """(K, 3) [t_x, t_y, theta] of the best in-plane rigid fit (2D Kabsch) of the
    ``reference`` print points (4, 3) onto each set of ``features`` (K, 4, 3); only
    x and y are used. With fewer than 2 distinct points the fit is the identity
    (`kabsch_2d`'s flag), so the pose is 0, never NaN."""
    ref = jnp.asarray(reference)[:, :2]
    return jax.vmap(lambda f: se2_error(kabsch_2d(ref, f[:, :2])))(jnp.asarray(features))


def gap_modes(values: np.ndarray, gap: float) -> np.ndarray:
    """(K,) int labels grouping 1-D ``values`` (K,): sorted, a new group starts
    wherever two neighbours are more than ``gap`` apart. Labels count up with the
    values (0 holds the smallest).

    Example:
        >>> gap_modes(np.array([0.03, 0.0, 0.031, 0.001]), gap=0.01).tolist()
        [1, 0, 1, 0]
    """
    v = np.asarray(values, np.float64).ravel()
    if v.size == 0:
        return np.zeros(0, np.int64)
    order = np.argsort(v, kind="stable")
    starts = np.concatenate([[0], (np.diff(v[order]) > gap).astype(np.int64)])
    labels = np.empty(v.size, np.int64)
    labels[order] = np.cumsum(starts)
    return labels


@functools.lru_cache(maxsize=8)
def _dressing_fn(setup):
    """Jitted ``offsets (K, 3) -> print points (K, 4, 3)`` for ``setup`` (cached, so
    calls on one setup trace it once per K, not once per call)."""
    from s2g_jax.sim.closed_loop import setup_cell
    from s2g_jax.sim.dress import grasp_vertices
    from s2g_jax.sim.scene import observe

    mesh, scene, _, start = setup_cell(setup)
    ids = grasp_vertices(mesh, 0.0)
    return jax.jit(jax.vmap(lambda o: observe(scene, start(o, ids))["features"]))


def dressed_features(setup, offsets: np.ndarray, device: jax.Device | None = None) -> np.ndarray:
    """(K, 4, 3) print points (m) of shirts dressed at ``offsets`` (K, 3) with the
    dressing of ``setup`` (an `closed_loop.AlignmentSetup`: garment, mesh, dressing
    steps, friction, symmetric grasp), in one batch on ``device`` (None: default)."""
    off = np.asarray(offsets, np.float32)
    if off.ndim != 2 or off.shape[1] != 3 or off.shape[0] == 0:
        raise ValueError(f"offsets must have shape (K, 3) with K >= 1, got {off.shape}")
    if not np.all(np.isfinite(off)):
        raise ValueError("offsets must be finite")
    run = _dressing_fn(setup)
    with contextlib.nullcontext() if device is None else jax.default_device(device):
        return np.asarray(run(jnp.asarray(off)))
