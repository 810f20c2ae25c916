"""Probe: after the servo, does a clamp near the collar let the hem turn the print back? (CPU)

TRIALS="17,23,28,0,6" PASSES=4 GAINS=dev/gains/tol07_long.json CLAMP_X=0.20 CLAMP_R=0.03 \
    ROUNDS=8 python dev/clamp_probe.py
Each trial first runs the print-region servo as `print_floor.py` does. Then a clamp
pins the top layer's vertices within CLAMP_R (m) of (CLAMP_X, 0), where they lie, and
stays down. With the clamp as the pivot, a sideways move of the hem turns the print
about it (by -1 / (CLAMP_X - hem x) rad per m) and moves it less; ROUNDS rounds of a
proportional correction then command the hem pair: a shift along y for the print's
turn (geometric gain, halved) and a shift along x for its x error (halved; the
pair's turn and y shift are not used for the print's y, which the clamp pins).
Prints per round the print's RMSE, shift and turn against the taught marks and the
grasps' midpoint, clamp down, and at the end after the clamp lifts and the cloth
settles 1.5 s.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
from _probe_cell import print_cell, top_patch

from s2g_jax import _struct as struct
from s2g_jax.servo.gains import load_gains
from s2g_jax.sim.closed_loop import TrialConfig, servo_trial, trial_starts
from s2g_jax.sim.cloth import Pins
from s2g_jax.sim.dress import Grasp
from s2g_jax.sim.print_metrics import feature_rmse_xy, rigid_offset_xy
from s2g_jax.sim.scene import command_move, observe, scene_step


@struct.dataclass
class ClampedGrasp(Grasp):
    """The grippers' grasp plus a clamp that holds clamp_index (C,) at clamp_target
    (C, 3) (m) while clamp_on."""

    clamp_index: jax.Array
    clamp_target: jax.Array
    clamp_on: jax.Array

    def pins(self, tool, active=True):
        held = Grasp.pins(self, tool, active)
        on = jnp.broadcast_to(self.clamp_on, self.clamp_index.shape)
        return Pins(
            jnp.concatenate([held.index, self.clamp_index]),
            jnp.concatenate([held.target, self.clamp_target]),
            jnp.concatenate([held.active, on]),
        )


ids = [int(v) for v in os.environ.get("TRIALS", "17,23,28,0,6").split(",")]
cell = print_cell(int(os.environ.get("PASSES", "4")))
sp = load_gains(os.environ.get("GAINS", "dev/gains/tol07_long.json"))
cx, cr = float(os.environ.get("CLAMP_X", "0.20")), float(os.environ.get("CLAMP_R", "0.03"))
rounds = int(os.environ.get("ROUNDS", "8"))
scene, params, desired = cell.scene, cell.params, cell.desired
offsets, keys = trial_starts(0, max(ids) + 1)
top = np.asarray(cell.mesh.layer) != 1


@jax.jit
def servo(offset, key):
    first = cell.start(offset, cell.grasp)
    st, _, _ = servo_trial(
        scene, cell.skeleton, params, sp, TrialConfig(), first, cell.goal, key,
        cell.setup.num_ticks, cell.setup.steps_per_tick, cell.setup.num_substeps,
        print_marks=True,
    )  # fmt: skip
    return st


def settle(st, steps):
    return jax.lax.fori_loop(0, steps, lambda _, s: scene_step(scene, params, s, 8), st)


@jax.jit
def correct(st):
    seen = observe(scene, st)
    off = rigid_offset_xy(seen["features"], desired)  # the move that takes the print back
    hem_x = jnp.mean(seen["tools"][:, 0])
    dy = 0.5 * off[2] * (cx - hem_x) * -1.0  # hem shift that turns the print by off[2]
    dx = 0.5 * off[0] / 0.4  # x transmission of a pull, about 0.4
    disp = jnp.array([[dx, dy, 0.0], [dx, dy, 0.0]])
    st, _ = command_move(st, scene, disp, 0.5)
    return settle(st, 360)


@jax.jit
def lift(st):
    return settle(st.replace(grasp=st.grasp.replace(clamp_on=jnp.zeros((), bool))), 360)


def report(tag, st):
    seen = observe(scene, st)
    off = np.asarray(rigid_offset_xy(seen["features"], desired))
    rmse = float(feature_rmse_xy(seen["features"], desired))
    mid = 1e3 * np.asarray(seen["tools"][:, :2]).mean(0)
    print(f"  {tag:15s} RMSE {1e3 * rmse:6.2f} mm  shift {1e3 * np.hypot(*off[:2]):6.2f} mm  "
          f"turn {np.degrees(off[2]):6.2f} deg  grasps' midpoint ({mid[0]:.1f}, {mid[1]:.1f}) mm",
          flush=True)  # fmt: skip


for i in ids:
    st = servo(offsets[i], keys[i])
    print(f"trial {i}:")
    report("servo end", st)
    x = np.asarray(st.cloth.x)
    clamp = top_patch(cell.mesh, x, (cx, np.mean(x[top, 1])), cr)
    g = st.grasp
    clamped = ClampedGrasp(
        index=g.index, offset=g.offset, clamp_index=jnp.asarray(clamp, jnp.int32),
        clamp_target=jnp.asarray(x[clamp]), clamp_on=jnp.ones((), bool),
    )  # fmt: skip
    st = st.replace(grasp=clamped)
    for r in range(rounds):
        st = correct(st)
        report(f"clamp, round {r + 1}", st)
    report("lifted", lift(st))
