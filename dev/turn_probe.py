"""Probe: how the worst print-region trials turn, tick by tick (CPU, a few trials).

TRIALS="17,23,28" PASSES=4 GAINS=dev/gains/tol07_long.json BOUND_DEG=inf python dev/turn_probe.py
Prints per tick the print's rigid offset from its goal (shift mm, turn deg), the grasp
pair's heading change from the start (deg) and the servo's reason code.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax.servo.gains import load_gains
from s2g_jax.sim.closed_loop import (
    AlignmentSetup,
    TrialConfig,
    servo_goal,
    servo_trial,
    setup_cell,
    taught_state,
    trial_starts,
)
from s2g_jax.sim.control_regions import servo_skeleton
from s2g_jax.sim.dress import grasp_vertices
from s2g_jax.sim.print_metrics import rigid_offset_xy
from s2g_jax.sim.scene import Workspace, observe

ids = [int(v) for v in os.environ.get("TRIALS", "17,23,28").split(",")]
setup = AlignmentSetup(
    garment="M-short", method="global", regions="print", spacing=0.02,
    distance_passes=int(os.environ.get("PASSES", "4")),
)  # fmt: skip
sp = load_gains(os.environ.get("GAINS", "dev/gains/tol07_long.json"))
mesh, scene, params, start = setup_cell(setup)
skeleton = servo_skeleton(setup)
grasp = grasp_vertices(mesh, setup.grasp_offset)
taught = taught_state(setup)
seen = jax.jit(observe)(scene, taught)
bound = np.radians(float(os.environ.get("BOUND_DEG", "inf")))  # Workspace.max_pair_turn
config = TrialConfig(workspace=Workspace(max_pair_turn=bound))
goal = servo_goal(seen["skeleton"], seen["features"], config.estimate_noise, True)
desired = seen["features"]
offsets, keys = trial_starts(0, max(ids) + 1)


@jax.jit
def run(offset, key):
    first = start(offset, grasp)
    _, _, recs = servo_trial(
        scene, skeleton, params, sp, config, first, goal, key,
        setup.num_ticks, setup.steps_per_tick, setup.num_substeps, print_marks=True,
    )  # fmt: skip
    off = jax.vmap(lambda f: rigid_offset_xy(f, desired))(recs["features"])
    t0 = observe(scene, first)["tools"]
    d0 = t0[1, :2] - t0[0, :2]
    d = recs["tools"][:, 1, :2] - recs["tools"][:, 0, :2]
    heading = jnp.arctan2(d[:, 1], d[:, 0]) - jnp.arctan2(d0[1], d0[0])
    return off, heading, recs["reason"], rigid_offset_xy(observe(scene, first)["features"], desired)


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
        print(f"  tick {t:2d} shift {shift:6.2f} mm turn {turn:6.2f} deg"
              f"  pair heading {pair:6.2f} deg  reason {int(reason[t])}", flush=True)  # fmt: skip
