"""Probe: the print-region servo with the long-range tethers of dev/tether_probe.py (CPU).

PASSES=4 TRIALS="0,1,2,3,4,5,6,7,8,9,17,23,28" SLACK=0.01 python dev/tether_loop_probe.py
A prototype outside the library: `closed_loop.scene_step` is wrapped so that after
every cell step the front layer's vertices are pulled back within (1 + SLACK) x their
rest geodesic distance from each gripper's nearest held vertex. The starts are dressed
without tethers and the goal is the untethered taught print, so only the servo's drag
is tethered. Prints per trial the final RMSE, rigid floor, shift and turn against the
30-trial CPU record's `tol07_long` row (the same starts, untethered).
"""

import json
import os

import jax
import numpy as np
from _probe_cell import print_cell, tether, tether_limits

import s2g_jax.sim.closed_loop as closed_loop
from s2g_jax.servo.gains import load_gains
from s2g_jax.sim.closed_loop import TrialConfig, servo_trial, trial_starts
from s2g_jax.sim.print_metrics import feature_rmse_xy, rigid_floor_xy, rigid_offset_xy
from s2g_jax.sim.scene import observe

ids = [int(v) for v in os.environ.get("TRIALS", "0,1,2,3,4,5,6,7,8,9,17,23,28").split(",")]
slack = float(os.environ.get("SLACK", "0.01"))
cell = print_cell(int(os.environ.get("PASSES", "4")))
sp = load_gains("dev/gains/tol07_long.json")
anchor, reach = tether_limits(cell.scene, cell.mesh, cell.grasp, front_only=True)
plain_step = closed_loop.scene_step


def tethered_step(sc, p, s, n=8):
    t = plain_step(sc, p, s, n)
    return t.replace(cloth=t.cloth.replace(x=tether(t.cloth.x, anchor, reach, slack)))


closed_loop.scene_step = tethered_step
config = TrialConfig()
offsets, keys = trial_starts(0, max(ids) + 1)


@jax.jit
def run(offsets, keys):
    c = cell

    def one(offset, key):
        final, _, _ = servo_trial(
            c.scene, c.skeleton, c.params, sp, config, c.start(offset, c.grasp), c.goal, key,
            c.setup.num_ticks, c.setup.steps_per_tick, c.setup.num_substeps, print_marks=True,
        )  # fmt: skip
        f = observe(c.scene, final)["features"]
        return (feature_rmse_xy(f, c.desired), rigid_floor_xy(f, c.desired),
                rigid_offset_xy(f, c.desired))  # fmt: skip

    return jax.vmap(one)(offsets, keys)


sel = np.asarray(ids)
rmse, floor, off = (np.asarray(a) for a in run(offsets[sel], keys[sel]))
rec = json.load(open("experiments/models/print_floor_2cm_30_passes4_cpu.json"))
ref = rec["runs"]["4 passes, tol07_long"]["per_trial"]
for k, i in enumerate(ids):
    print(f"trial {i:2d}: tethered RMSE {1e3 * rmse[k]:5.2f} mm floor {1e3 * floor[k]:4.2f} "
          f"shift {1e3 * np.hypot(*off[k, :2]):5.2f} turn {np.degrees(off[k, 2]):+5.2f} deg | "
          f"untethered RMSE {ref['rmse_mm'][i]:5.2f} "
          f"floor {ref['rigid_floor_mm'][i]:4.2f}")  # fmt: skip
base = np.array([ref["rmse_mm"][i] for i in ids])
print(f"median over these trials: tethered {1e3 * np.median(rmse):.2f} mm, "
      f"untethered {np.median(base):.2f} mm; tethered better in {np.sum(1e3 * rmse < base)} "
      f"of {len(ids)}")  # fmt: skip
