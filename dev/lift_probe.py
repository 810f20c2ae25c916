"""Probe: does holding the hem higher make a drag stretch the print less? (CPU)

PASSES=4 LIFTS="0,0.02,0.04" python dev/lift_probe.py
From the taught state, both grasps are raised by each lift (m), the cloth settles, and
then pulled back along x in six 10 mm pulls (`sim.response.after_moves`, as
print_response.py's sequences). Prints, per lift, the print's travel, its stretch
along x and y and its rigid floor against the taught print, before and after the pulls.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
from _probe_cell import print_cell

from s2g_jax.sim.print_metrics import print_strain_xy, rigid_floor_xy, rigid_offset_xy
from s2g_jax.sim.response import after_moves
from s2g_jax.sim.scene import command_move, observe, scene_step

lifts = [float(v) for v in os.environ.get("LIFTS", "0,0.02,0.04").split(",")]
cell = print_cell(int(os.environ.get("PASSES", "4")))
scene, params, taught, desired = cell.scene, cell.params, cell.taught, cell.desired
pulls = jnp.array([[-0.01, 0.0, 0.0]] * 6)


@jax.jit
def run(lift):
    disp = jnp.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]) * lift
    st, _ = command_move(taught, scene, disp, 0.5)
    st = jax.lax.fori_loop(0, 360, lambda _, s: scene_step(scene, params, s, 8), st)
    lifted = observe(scene, st)["features"]
    end = observe(scene, after_moves(scene, params, st, pulls))["features"]

    def shape(f):
        return rigid_floor_xy(f, desired), print_strain_xy(f, desired)[1]

    travel = jnp.linalg.norm(rigid_offset_xy(lifted, end)[:2])
    return shape(lifted), shape(end), travel


for lift in lifts:
    (f0, s0), (f1, s1), tr = jax.tree.map(np.asarray, run(lift))
    print(f"lift {1e3 * lift:4.0f} mm: lifted floor {1e3 * f0:.2f} mm stretch "
          f"{s0[0]:.4f}/{s0[1]:.4f}; after six 10 mm pulls travel {1e3 * tr:.1f} mm, "
          f"floor {1e3 * f1:.2f} mm, stretch {s1[0]:.4f}/{s1[1]:.4f}", flush=True)  # fmt: skip
