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
import jax.numpy as jnp
import numpy as np

import s2g_jax.sim.closed_loop as closed_loop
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
from s2g_jax.sim.print_metrics import feature_rmse_xy, rigid_floor_xy, rigid_offset_xy
from s2g_jax.sim.scene import observe

ids = [int(v) for v in os.environ.get("TRIALS", "0,1,2,3,4,5,6,7,8,9,17,23,28").split(",")]
slack = float(os.environ.get("SLACK", "0.01"))
setup = AlignmentSetup(
    garment="M-short", method="global", regions="print", spacing=0.02,
    distance_passes=int(os.environ.get("PASSES", "4")),
)  # fmt: skip
sp = load_gains("dev/gains/tol07_long.json")
mesh, scene, params, start = setup_cell(setup)
skeleton = servo_skeleton(setup)
grasp = grasp_vertices(mesh, setup.grasp_offset)
taught = taught_state(setup)

# the tethers: rest geodesic distances over the stretch edges from the held vertices
cl = scene.cloth
ij = np.asarray(cl.con_idx).reshape(-1, 2)
keep = (np.asarray(cl.con_valid) & ~np.asarray(cl.con_bend)).reshape(-1)
ij, rest = ij[keep], np.asarray(cl.con_rest).reshape(-1)[keep].astype(np.float64)
held = np.asarray(grasp)  # (2, K)
reach = np.full((2, cl.num_vertices), np.inf)
anchor = np.zeros((2, cl.num_vertices), np.int64)
for g in range(2):
    for k in held[g]:  # Bellman-Ford relaxation from each held vertex (numpy only)
        d = np.full(cl.num_vertices, np.inf)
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
reach[:, np.asarray(mesh.layer) != 0] = np.inf
reach_j, anchor_j = jnp.asarray(reach * (1 + slack), jnp.float32), jnp.asarray(anchor, jnp.int32)


def tether(x):
    for g in range(2):
        a = x[anchor_j[g]]
        n = jnp.linalg.norm(x - a, axis=-1, keepdims=True)
        lim = reach_j[g][:, None]
        x = jnp.where(n > lim, a + (x - a) * lim / jnp.maximum(n, 1e-12), x)
    return x


plain_step = closed_loop.scene_step


def tethered_step(sc, p, s, n=8):
    t = plain_step(sc, p, s, n)
    return t.replace(cloth=t.cloth.replace(x=tether(t.cloth.x)))


closed_loop.scene_step = tethered_step

seen = jax.jit(observe)(scene, taught)
config = TrialConfig()
goal = servo_goal(seen["skeleton"], seen["features"], config.estimate_noise, True)
desired = seen["features"]
offsets, keys = trial_starts(0, max(ids) + 1)


@jax.jit
def run(offsets, keys):
    def one(offset, key):
        final, _, _ = servo_trial(
            scene, skeleton, params, sp, config, start(offset, grasp), goal, key,
            setup.num_ticks, setup.steps_per_tick, setup.num_substeps, print_marks=True,
        )  # fmt: skip
        f = observe(scene, final)["features"]
        return feature_rmse_xy(f, desired), rigid_floor_xy(f, desired), rigid_offset_xy(f, desired)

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
