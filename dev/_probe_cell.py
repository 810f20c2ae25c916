"""What the dev/ probes share: the M short cell at 2 cm with the print regions, its
taught state and servo goal, the patch a pad or clamp holds, and the long-range
tethers of the tether probes.
(Scripts in dev/ run as ``python dev/NAME.py``, so this imports as ``_probe_cell``.)"""

from __future__ import annotations

import types

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax.sim.closed_loop import (
    AlignmentSetup,
    TrialConfig,
    servo_goal,
    setup_cell,
    taught_state,
)
from s2g_jax.sim.control_regions import servo_skeleton
from s2g_jax.sim.dress import grasp_vertices
from s2g_jax.sim.scene import observe


def print_cell(
    passes: int, garment: str = "M-short", shear: float | None = None
) -> types.SimpleNamespace:
    """The global print-region servo's cell at 2 cm with ``passes`` distance passes
    (and ``shear``, `AlignmentSetup.shear_compliance`; None: the default mesh):
    setup, mesh, scene, params, start, skeleton, grasp (ids), taught (state), desired
    (the taught marks (4, 3)) and goal (`servo_goal` with the default estimate noise)."""
    setup = AlignmentSetup(
        garment=garment, method="global", regions="print", spacing=0.02,
        distance_passes=passes, shear_compliance=shear,
    )  # fmt: skip
    mesh, scene, params, start = setup_cell(setup)
    taught = taught_state(setup)
    seen = jax.jit(observe)(scene, taught)
    goal = servo_goal(seen["skeleton"], seen["features"], TrialConfig().estimate_noise, True)
    return types.SimpleNamespace(
        setup=setup, mesh=mesh, scene=scene, params=params, start=start,
        skeleton=servo_skeleton(setup), grasp=grasp_vertices(mesh, setup.grasp_offset),
        taught=taught, desired=seen["features"], goal=goal,
    )  # fmt: skip


def top_patch(mesh, x: np.ndarray, centre, radius: float) -> np.ndarray:
    """Ids of the vertices off the back layer that lie on the board's top (within 1 cm
    of the highest of them) within ``radius`` (m) of ``centre`` (x, y) in the plane, for
    cloth positions x (V, 3): what a pad or clamp pressed there holds."""
    top = np.asarray(mesh.layer) != 1
    near = np.hypot(x[:, 0] - centre[0], x[:, 1] - centre[1]) < radius
    return np.flatnonzero(top & near & (x[:, 2] > x[top, 2].max() - 0.01))


def tether_limits(scene, mesh, held: np.ndarray, front_only: bool) -> tuple[jax.Array, jax.Array]:
    """For each gripper g and vertex i, the nearest held vertex of g along the cloth,
    anchor (2, V) int32, and its rest geodesic distance, reach (2, V) float32 (m;
    Bellman-Ford over the stretch edges' rest lengths). With ``front_only`` the
    vertices off the front layer get inf: they are not tethered."""
    cl = scene.cloth
    ij = np.asarray(cl.con_idx).reshape(-1, 2)
    keep = (np.asarray(cl.con_valid) & ~np.asarray(cl.con_bend)).reshape(-1)
    ij, rest = ij[keep], np.asarray(cl.con_rest).reshape(-1)[keep].astype(np.float64)
    nv = cl.num_vertices
    reach, anchor = np.full((2, nv), np.inf), np.zeros((2, nv), np.int64)
    for g in range(2):
        for k in np.asarray(held)[g]:
            d = np.full(nv, np.inf)
            d[k] = 0.0
            while True:
                new = d.copy()
                np.minimum.at(new, ij[:, 1], d[ij[:, 0]] + rest)
                np.minimum.at(new, ij[:, 0], d[ij[:, 1]] + rest)
                if np.array_equal(new, d):
                    break
                d = new
            closer = d < reach[g]
            reach[g, closer], anchor[g, closer] = d[closer], k
    if front_only:
        reach[:, np.asarray(mesh.layer) != 0] = np.inf
    return jnp.asarray(anchor, jnp.int32), jnp.asarray(reach, jnp.float32)


def tether(x: jax.Array, anchor: jax.Array, reach: jax.Array, slack) -> jax.Array:
    """Positions x (V, 3) with every vertex pulled straight back to within (1 + slack)
    x reach of its anchor (`tether_limits`), one gripper after the other."""
    for g in range(2):
        a = x[anchor[g]]
        n = jnp.linalg.norm(x - a, axis=-1, keepdims=True)
        lim = reach[g][:, None] * (1.0 + slack)
        x = jnp.where(n > lim, a + (x - a) * lim / jnp.maximum(n, 1e-12), x)
    return x
