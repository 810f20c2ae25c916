"""Probe: would long-range tethers from the grasps stop a drag stretching the print? (CPU)

PASSES=4 SLACKS="inf,0.01,0" FRONT=0 python dev/tether_probe.py
A prototype, outside the library: after every cell step, each cloth vertex is pulled
back to within (1 + slack) x its rest geodesic distance (Dijkstra over the stretch
edges' rest lengths) from the nearest held vertex of each gripper, the "long range
attachment" constraints of game cloth solvers (inf: none); with FRONT=1 only the
front layer's vertices (the print's) are tethered. From the taught state the
grasps then pull the hem back along x in six 10 mm pulls, as `print_response.py`'s
sequences; it prints the print's travel, stretch and rigid floor against the taught
print, and the largest edge elongation.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from s2g_jax.sim.closed_loop import AlignmentSetup, setup_cell, taught_state
from s2g_jax.sim.cloth import edge_stretch
from s2g_jax.sim.print_metrics import print_strain_xy, rigid_floor_xy, rigid_offset_xy
from s2g_jax.sim.response import pair_move
from s2g_jax.sim.scene import command_move, observe, scene_step

setup = AlignmentSetup(
    garment="M-short", method="global", regions="print", spacing=0.02,
    distance_passes=int(os.environ.get("PASSES", "4")),
)  # fmt: skip
slacks = [float(v) for v in os.environ.get("SLACKS", "inf,0.01,0").split(",")]
mesh, scene, params, _ = setup_cell(setup)
taught = taught_state(setup)
desired = jax.jit(observe)(scene, taught)["features"]

# rest geodesic distances from the held vertices over the stretch edges
cl = scene.cloth
ij = np.asarray(cl.con_idx).reshape(-1, 2)
keep = (np.asarray(cl.con_valid) & ~np.asarray(cl.con_bend)).reshape(-1)
ij, rest = ij[keep], np.asarray(cl.con_rest).reshape(-1)[keep]
nv = cl.num_vertices
graph = coo_matrix((rest, (ij[:, 0], ij[:, 1])), shape=(nv, nv)).tocsr()
held = np.asarray(taught.grasp.index)  # (2, K)
dist = dijkstra(graph, directed=False, indices=held.reshape(-1)).reshape(*held.shape, nv)
near = np.argmin(dist, axis=1)  # (2, V): nearest held vertex of each gripper
anchor = jnp.asarray(np.take_along_axis(held[:, :, None], near[:, None], 1)[:, 0], jnp.int32)
reach = np.min(dist, axis=1)  # (2, V)
if os.environ.get("FRONT", "0") == "1":
    reach[:, np.asarray(mesh.layer) != 0] = np.inf
reach = jnp.asarray(reach, jnp.float32)


def tether(x, slack):
    for g in range(2):
        a = x[anchor[g]]
        d = x - a
        n = jnp.linalg.norm(d, axis=-1, keepdims=True)
        lim = reach[g][:, None] * (1.0 + slack)
        x = jnp.where(n > lim, a + d * lim / jnp.maximum(n, 1e-12), x)
    return x


@jax.jit
def run(slack):
    def step(_, s):
        s = scene_step(scene, params, s, setup.num_substeps)
        return s.replace(cloth=s.cloth.replace(x=tether(s.cloth.x, slack)))

    def pull(st, _):
        disp = pair_move(observe(scene, st)["tools"], jnp.array([-0.01, 0.0, 0.0]))
        st, _ = command_move(st, scene, disp, 0.5)
        return jax.lax.fori_loop(0, 360, step, st), None

    end, _ = jax.lax.scan(pull, taught, None, length=6)
    f = observe(scene, end)["features"]
    travel = jnp.linalg.norm(rigid_offset_xy(f, desired)[:2])
    e = edge_stretch(cl, end.cloth.x)
    tools = jnp.linalg.norm(
        jnp.mean(observe(scene, end)["tools"] - observe(scene, taught)["tools"], 0)
    )
    return travel, rigid_floor_xy(f, desired), print_strain_xy(f, desired)[1], jnp.nanmax(e), tools


for slack in slacks:
    tr, fl, st, emax, tools = jax.tree.map(np.asarray, run(slack))
    print(f"slack {slack:g}: grasps moved {1e3 * tools:.1f} mm, print travel {1e3 * tr:.1f} mm, "
          f"floor {1e3 * fl:.2f} mm, "
          f"stretch {st[0]:.4f}/{st[1]:.4f}, largest edge elongation {100 * emax:.1f} %",
          flush=True)  # fmt: skip
