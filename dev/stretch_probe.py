"""Probe: is the print's stretch after a drag locked by friction or left by the solver?

From the 2 cm taught cell (the 1-pass taught state): six -10 mm pulls, then extra
holds; the print's stretch and rigid floor after each phase, with 1 / 2 / 4
Gauss-Seidel distance passes per substep (`ClothModel.distance_passes`).
Env: PASSES "1,2,4"; PULLS, HOLD (moves); GARMENT.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax.sim.closed_loop import AlignmentSetup, setup_cell, taught_state
from s2g_jax.sim.cloth import stretch_ratio
from s2g_jax.sim.print_metrics import print_strain_xy, rigid_floor_xy
from s2g_jax.sim.response import after_moves
from s2g_jax.sim.scene import observe

setup = AlignmentSetup(garment=os.environ.get("GARMENT", "M-short"), spacing=0.02)
_, scene1, params, _ = setup_cell(setup)
taught = taught_state(setup)
f0 = observe(scene1, taught)["features"]
npull = int(os.environ.get("PULLS", "6"))
nhold = int(os.environ.get("HOLD", "6"))
phases = [
    ("pull", np.array([[-0.01, 0, 0]] * npull, np.float32)),
    ("hold", np.zeros((nhold, 3), np.float32)),
]


def report(label, scene, st):
    f = observe(scene, st)["features"]
    travel = 1e3 * np.asarray(jnp.mean(f - f0, 0)[:2])
    s = np.asarray(print_strain_xy(f, f0)[1])
    fl = 1e3 * float(rigid_floor_xy(f, f0))
    edge = float(stretch_ratio(scene.cloth, st.cloth.x))
    print(f"{label}: travel {travel.round(2)} mm stretch {s.round(4)} floor {fl:.2f} mm,"
          f" max edge stretch {edge:.3f}", flush=True)  # fmt: skip


for k in [int(v) for v in os.environ.get("PASSES", "1,2,4").split(",")]:
    scene = scene1.replace(cloth=scene1.cloth.replace(distance_passes=k))
    run = jax.jit(lambda s, m, scene=scene: after_moves(scene, params, s, m))
    if k > 1:  # the 1-pass taught state held 6 s under k passes: its own relaxation
        report(f"passes {k}: taught held 6 s", scene, run(taught, jnp.zeros((4, 3))))
    st = taught
    for name, moves in phases:
        st = run(st, jnp.asarray(moves))
        report(f"passes {k} after {name}", scene, st)
