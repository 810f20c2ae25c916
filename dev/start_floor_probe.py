"""Probe: the print's shape at the dressed starts, before any servoing (CPU).

PASSES=4 N=30 python dev/start_floor_probe.py [record.json "run name"]
Prints per start the rigid floor (mm) and the stretch along x / y of the print against
the taught state's (`print_metrics`), and with a print_floor record of the same starts
(its per-trial final floors) Spearman's rho between start and final floors: is a
squeezed print at the end already squeezed at the start?
"""

import json
import os
import sys

import jax
import numpy as np
from _probe_cell import print_cell

from s2g_jax.sim.closed_loop import trial_starts
from s2g_jax.sim.print_metrics import print_strain_xy, rigid_floor_xy
from s2g_jax.sim.scene import observe
from s2g_jax.stats import spearman_rho

n = int(os.environ.get("N", "30"))
cell = print_cell(int(os.environ.get("PASSES", "4")))
offsets, _ = trial_starts(0, n)


@jax.jit
def shape(offset):
    f = observe(cell.scene, cell.start(offset, cell.grasp))["features"]
    return rigid_floor_xy(f, cell.desired), print_strain_xy(f, cell.desired)[1]


rows = [tuple(np.asarray(a) for a in shape(o)) for o in offsets]
floors = np.array([1e3 * float(r[0]) for r in rows])
for i, (fl, st) in enumerate(rows):
    print(f"start {i:2d}: rigid floor {1e3 * float(fl):5.2f} mm, "
          f"stretch x/y {st[0]:.4f} / {st[1]:.4f}")  # fmt: skip
print(f"median start floor {np.median(floors):.2f} mm")
if len(sys.argv) > 2:
    run = json.load(open(sys.argv[1]))["runs"][sys.argv[2]]
    final = np.asarray(run["per_trial"]["rigid_floor_mm"][:n], float)
    rho, p = spearman_rho(floors, final)
    print(f"final floors ({sys.argv[2]}): median {np.median(final):.2f} mm; "
          f"Spearman rho(start, final) = {rho:.2f} (p = {p:.2g})")  # fmt: skip
