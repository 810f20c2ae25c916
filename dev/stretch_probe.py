"""Probe: is the print's stretch after a drag locked by friction or left by the solver?

From the 2 cm taught cell: six -10 mm pulls, then extra holds; the print's stretch and
rigid floor after each phase, with 1 / 2 / 4 Gauss-Seidel distance passes per substep
(monkeypatched `cloth._solve_distances`). Variant PASSES env "1,2,4"; HOLD env pauses.
"""

import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))
import s2g_jax.sim.cloth as cloth
from s2g_jax.sim.closed_loop import AlignmentSetup, setup_cell, taught_state
from s2g_jax.sim.print_metrics import print_strain_xy, rigid_floor_xy
from s2g_jax.sim.response import after_moves
from s2g_jax.sim.scene import observe

orig = cloth._solve_distances


def with_passes(k):
    def solve(model, params, x, w, h):
        for _ in range(k):
            x = orig(model, params, x, w, h)
        return x

    return solve


setup = AlignmentSetup(garment=os.environ.get("GARMENT", "M-short"), spacing=0.02)
_, scene, params, _ = setup_cell(setup)
taught = taught_state(setup)
f0 = observe(scene, taught)["features"]
npull = int(os.environ.get("PULLS", "6"))
nhold = int(os.environ.get("HOLD", "6"))
for k in [int(v) for v in os.environ.get("PASSES", "1,2,4").split(",")]:
    cloth._solve_distances = with_passes(k)
    rows = []
    st = taught
    phases = [
        ("pull", np.array([[-0.01, 0, 0]] * npull, np.float32)),
        ("hold", np.zeros((nhold, 3), np.float32)),
    ]
    if k > 1:  # the taught state relaxed under k passes first: its own stretch
        st0 = jax.jit(lambda s: after_moves(scene, params, s, jnp.zeros((4, 3))))(taught)
        f = observe(scene, st0)["features"]
        print(
            f"passes {k}: taught held 6 s: stretch {np.asarray(print_strain_xy(f, f0)[1])}"
            f" floor {1e3 * float(rigid_floor_xy(f, f0)):.2f} mm",
            flush=True,
        )
    for name, moves in phases:
        st = jax.jit(lambda s, m: after_moves(scene, params, s, m))(st, jnp.asarray(moves))
        f = observe(scene, st)["features"]
        travel = 1e3 * np.asarray(jnp.mean(f - f0, 0)[:2])
        s = np.asarray(print_strain_xy(f, f0)[1])
        fl = 1e3 * float(rigid_floor_xy(f, f0))
        edge = float(cloth.stretch_ratio(scene.cloth, st.cloth.x))
        print(
            f"passes {k} after {name}: travel {travel.round(2)} mm stretch {s.round(4)}"
            f" floor {fl:.2f} mm, max edge stretch {edge:.3f}",
            flush=True,
        )
