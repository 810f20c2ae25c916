"""Probe: does a pad pressed on the shirt near the collar turn the print? (CPU)

PASSES=4 PAD_X=0.20 PAD_R=0.03 DRAGS="0,0.02;0,-0.02;0.02,0;0,0;0,0,3" RELEASE=none \
    SHEAR=none python dev/press_probe.py
From the taught state, with the hem grasps held where they are (RELEASE=right lets the
right gripper go first, as when that arm is the one that presses), a pad pins the
front layer's vertices within PAD_R (m) of (PAD_X, 0) on the board's top, drags them
in-plane by each (dx, dy[, twist]) (m, m, degrees about the pad's centre) over 0.5 s,
holds 0.5 s, lifts, and the cloth settles 1.5 s. SHEAR: the cloth's
`AlignmentSetup.shear_compliance` (m/N; none: the default mesh). STRETCH: the
probe's own `ClothParams.stretch_compliance` (m/N; the taught state stays the default
cloth's, so a zero drag, "0,0", gives the baseline to subtract).

Prints the print's rigid offset from the taught print (shift mm, turn deg) with the
pad down and after it lifts, and the turn per mm of drag. The offsets are
`rigid_offset_xy(print, taught print)`, the move that would take the print back, so a
drag toward +y reads as a negative dy; a zero drag measures the release alone.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
from _probe_cell import print_cell, top_patch

from s2g_jax.sim.arms import min_jerk
from s2g_jax.sim.cloth import Pins, cloth_step
from s2g_jax.sim.print_metrics import rigid_floor_xy, rigid_offset_xy
from s2g_jax.sim.scene import observe

shear = os.environ.get("SHEAR", "none")
cell = print_cell(
    int(os.environ.get("PASSES", "4")), shear=None if shear == "none" else float(shear)
)
scene, params, taught, desired = cell.scene, cell.params, cell.taught, cell.desired
if "STRETCH" in os.environ:
    params = params.replace(stretch_compliance=float(os.environ["STRETCH"]))
pad_x, pad_r = float(os.environ.get("PAD_X", "0.20")), float(os.environ.get("PAD_R", "0.03"))
drags = [[float(v) for v in d.split(",")] for d in os.environ.get("DRAGS", "0,0.02").split(";")]
drags = [d + [0.0] * (3 - len(d)) for d in drags]  # (dx, dy, twist deg)
release = os.environ.get("RELEASE", "none")
x0 = np.asarray(taught.cloth.x)
pad = top_patch(cell.mesh, x0, (pad_x, 0.0), pad_r)
print(f"pad: {len(pad)} vertices at x {pad_x} m, radius {pad_r} m; release {release}")
dt = scene.layout.timestep * scene.arm_substeps
held = taught.grasp.pins(observe(scene, taught)["tools"])
if release == "right":
    k = held.index.shape[0] // 2
    held = held.replace(active=held.active.at[k:].set(False))
steps = lambda t: round(t / dt)  # noqa: E731


@jax.jit
def run(drag):
    drag3 = jnp.concatenate([drag[:2], jnp.zeros(1)])
    centre = jnp.asarray(x0[pad].mean(0))

    def step(cl, k, pressed):
        s = min_jerk(k * dt, 0.5)
        c, si = jnp.cos(s * jnp.radians(drag[2])), jnp.sin(s * jnp.radians(drag[2]))
        rot = jnp.array([[c, -si, 0.0], [si, c, 0.0], [0.0, 0.0, 1.0]])
        target = (jnp.asarray(x0[pad]) - centre) @ rot.T + centre + s * drag3
        pins = Pins(
            jnp.concatenate([held.index, jnp.asarray(pad, jnp.int32)]),
            jnp.concatenate([held.target, target]),
            jnp.concatenate([held.active, jnp.full(len(pad), pressed)]),
        )
        return cloth_step(scene.cloth, params, cl, pins, dt, cell.setup.num_substeps)

    cl = jax.lax.fori_loop(0, steps(1.0), lambda k, c: step(c, k + 1, True), taught.cloth)
    down = observe(scene, taught.replace(cloth=cl))["features"]
    cl = jax.lax.fori_loop(0, steps(1.5), lambda k, c: step(c, 0, False), cl)
    up = observe(scene, taught.replace(cloth=cl))["features"]
    return [(rigid_offset_xy(f, desired), rigid_floor_xy(f, desired)) for f in (down, up)]


for d in drags:
    (od, fd), (ou, fu) = jax.tree.map(np.asarray, run(jnp.asarray(d, jnp.float32)))
    mm = 1e3 * np.hypot(*d[:2])
    per_mm = f"{np.degrees(ou[2]) / mm:.3f} deg/mm" if mm > 0 else "no shift"
    print(f"drag ({1e3 * d[0]:.0f}, {1e3 * d[1]:.0f}) mm, twist {d[2]:g} deg: pad down: "
          f"print dx {1e3 * od[0]:.2f} "
          f"dy {1e3 * od[1]:.2f} mm turn {np.degrees(od[2]):.3f} deg floor {1e3 * fd:.2f} mm; "
          f"lifted: dx {1e3 * ou[0]:.2f} dy {1e3 * ou[1]:.2f} mm turn {np.degrees(ou[2]):.3f} "
          f"deg ({per_mm}) floor {1e3 * fu:.2f} mm",
          flush=True)  # fmt: skip
