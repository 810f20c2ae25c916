"""Probe: how the worst print-region trials turn, tick by tick (CPU, a few trials).

TRIALS="17,23,28" PASSES=4 GAINS=dev/gains/tol07_long.json BOUND_DEG=inf SHEAR=none \
    python dev/turn_probe.py
Prints per tick the print's rigid offset from its goal (shift mm, turn deg), the grasp
pair's heading change from the start (deg) and the servo's reason code. SHEAR: the
cloth's `AlignmentSetup.shear_compliance` (m/N; none: the default mesh).
"""

import os

import jax
import numpy as np
from _probe_cell import print_cell

from s2g_jax.servo.gains import load_gains
from s2g_jax.sim.closed_loop import TrialConfig, servo_trial, trial_starts
from s2g_jax.sim.print_metrics import rigid_offset_xy
from s2g_jax.sim.scene import Workspace, observe, pair_turn

ids = [int(v) for v in os.environ.get("TRIALS", "17,23,28").split(",")]
shear = os.environ.get("SHEAR", "none")
cell = print_cell(
    int(os.environ.get("PASSES", "4")), shear=None if shear == "none" else float(shear)
)
sp = load_gains(os.environ.get("GAINS", "dev/gains/tol07_long.json"))
bound = np.radians(float(os.environ.get("BOUND_DEG", "inf")))  # Workspace.max_pair_turn
config = TrialConfig(workspace=Workspace(max_pair_turn=bound))
offsets, keys = trial_starts(0, max(ids) + 1)


@jax.jit
def run(offset, key):
    c = cell
    first = c.start(offset, c.grasp)
    _, _, recs = servo_trial(
        c.scene, c.skeleton, c.params, sp, config, first, c.goal, key,
        c.setup.num_ticks, c.setup.steps_per_tick, c.setup.num_substeps, print_marks=True,
    )  # fmt: skip
    off = jax.vmap(lambda f: rigid_offset_xy(f, c.desired))(recs["features"])
    seen0 = observe(c.scene, first)
    heading = jax.vmap(pair_turn)(recs["tools"]) - pair_turn(seen0["tools"])
    return off, heading, recs["reason"], rigid_offset_xy(seen0["features"], c.desired)


for i in ids:
    off, heading, reason, off0 = (np.asarray(a) for a in run(offsets[i], keys[i]))
    print(f"trial {i}: start offset {np.asarray(offsets[i]).round(4)}, print start shift "
          f"{1e3 * np.hypot(*off0[:2]):.1f} mm turn {np.degrees(off0[2]):.2f} deg")  # fmt: skip
    for t in range(len(reason)):
        shift, turn, pair = (
            1e3 * np.hypot(*off[t, :2]),
            np.degrees(off[t, 2]),
            np.degrees(heading[t]),
        )
        print(f"  tick {t:2d} dx {1e3 * off[t, 0]:6.2f} dy {1e3 * off[t, 1]:6.2f} "
              f"shift {shift:6.2f} mm turn {turn:6.2f} deg"
              f"  pair heading {pair:6.2f} deg  reason {int(reason[t])}", flush=True)  # fmt: skip
