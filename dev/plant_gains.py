"""Measure the print's plant (`sim.response.plant_jacobian`) at a cell's taught state
and write a gains file: BASE gains plus that plant.

    python dev/plant_gains.py BASE.json OUT.json [passes] [damping]
"""

import json
import sys

import jax
import numpy as np

from s2g_jax.servo.gains import load_gains, save_gains
from s2g_jax.sim.closed_loop import AlignmentSetup, setup_cell, taught_state
from s2g_jax.sim.response import plant_jacobian
from s2g_jax.sim.scene import observe

base, out = sys.argv[1], sys.argv[2]
passes = int(sys.argv[3]) if len(sys.argv) > 3 else 4
damping = float(sys.argv[4]) if len(sys.argv) > 4 else 0.05
setup = AlignmentSetup(garment="M-short", spacing=0.02, distance_passes=passes)
_, scene, params, _ = setup_cell(setup)
taught = taught_state(setup)
plant, ok = jax.jit(lambda: plant_jacobian(scene, params, taught))()
feats = np.asarray(observe(scene, taught)["features"])[:, :2]
radius = float(np.sqrt(np.mean(np.sum((feats - feats.mean(0)) ** 2, -1))))
p = np.asarray(plant, np.float64)
w = np.array([1.0, 1.0, radius])
print("plant (columns: dx, dy, dtheta):\n", p.round(4), "valid", bool(ok))
print("weighted singular values", np.linalg.svd(w[:, None] * p / w[None, :])[1].round(4))
g = load_gains(base).replace(plant=plant, plant_damping=damping, plant_radius=radius)
src = json.load(open(base)).get("chosen_by", base)
save_gains(
    out,
    g,
    chosen_by=f"{base} plus the plant measured at the 2 cm M-short taught state "
    f"with {passes} distance passes (dev/plant_gains.py), damping {damping}; base: {src}",
)
print("wrote", out)
