"""Probe: would long-range tethers from the grasps stop a drag stretching the print? (CPU)

PASSES=4 SLACKS="inf,0.01,0" FRONT=0 python dev/tether_probe.py
A prototype, outside the library: after every cell step, each cloth vertex is pulled
back to within (1 + slack) x its rest geodesic distance along the stretch edges
(`_probe_cell.tether_limits`) from the nearest held vertex of each gripper, the "long range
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
from _probe_cell import print_cell, tether, tether_limits

from s2g_jax.sim.cloth import edge_stretch
from s2g_jax.sim.print_metrics import print_strain_xy, rigid_floor_xy, rigid_offset_xy
from s2g_jax.sim.response import pair_move
from s2g_jax.sim.scene import command_move, observe, scene_step

slacks = [float(v) for v in os.environ.get("SLACKS", "inf,0.01,0").split(",")]
cell = print_cell(int(os.environ.get("PASSES", "4")))
scene, params, taught, desired = cell.scene, cell.params, cell.taught, cell.desired
anchor, reach = tether_limits(scene, cell.mesh, cell.grasp, os.environ.get("FRONT", "0") == "1")


@jax.jit
def run(slack):
    def step(_, s):
        s = scene_step(scene, params, s, cell.setup.num_substeps)
        return s.replace(cloth=s.cloth.replace(x=tether(s.cloth.x, anchor, reach, slack)))

    def pull(st, _):
        disp = pair_move(observe(scene, st)["tools"], jnp.array([-0.01, 0.0, 0.0]))
        st, _ = command_move(st, scene, disp, 0.5)
        return jax.lax.fori_loop(0, 360, step, st), None

    end, _ = jax.lax.scan(pull, taught, None, length=6)
    f = observe(scene, end)["features"]
    travel = jnp.linalg.norm(rigid_offset_xy(f, desired)[:2])
    e = edge_stretch(scene.cloth, end.cloth.x)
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
