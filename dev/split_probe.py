"""Probe: one tick of the demo's cell (150 steps) with the arms and the cloth in one
program on one device, against the arms on the host CPU and the cloth in its own
program (on the GPU where there is one). The arms never read the cloth, so the two
halves can run apart (`scene.arm_rollout`, `scene.cloth_rollout`); prints ms per
tick and the largest position difference to the coupled steps on the same device.

    python dev/split_probe.py [--steps 150] [--repeats 5]
"""

import argparse
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax.sim.closed_loop import AlignmentSetup, setup_cell, taught_state
from s2g_jax.sim.scene import arm_rollout, cloth_rollout, command_move, scene_step

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))
from _timing import median_time  # experiments/_timing.py


def _ms(f, *a, n: int) -> float:
    return 1000 * median_time(f, *a, repeats=n)


def _rows(pass_: str, steps: int, repeats: int) -> list[tuple]:
    cpu, dev = jax.devices("cpu")[0], jax.devices()[0]
    setup = AlignmentSetup(garment="M-short", spacing=0.05, regions="board",
                           steps_per_tick=steps, distance_pass=pass_)  # fmt: skip
    _, scene, params, _ = setup_cell(setup)
    st = taught_state(setup, cpu)
    with jax.default_device(cpu):
        st, _ = command_move(st, scene, jnp.array([[0.01, 0, 0], [0.01, 0.005, 0]]), 1.0)
    full = jax.jit(
        lambda s: jax.lax.fori_loop(0, steps, lambda _, q: scene_step(scene, params, q, 8), s)
    )
    arms = jax.jit(lambda s: arm_rollout(scene, s.replace(cloth=None), steps))
    cloth = jax.jit(lambda c, g, t: cloth_rollout(scene, params, c, g, t, 8))
    places = [("cpu", cpu)] if pass_ == "xla" else []
    places += [("gpu", dev)] if dev.platform == "gpu" else []
    rows = []
    on_cpu = jax.device_put(st, cpu)
    _, tools = arms(on_cpu)
    for where, d in places:
        s_d = jax.device_put(st, d)
        c_d, g_d, t_d = jax.device_put((st.cloth, st.grasp, tools), d)

        def split(c_d=c_d, g_d=g_d, d=d):
            return cloth(c_d, g_d, jax.device_put(arms(on_cpu)[1], d))

        ref = np.asarray(full(s_d).cloth.x)
        diff = float(np.max(np.abs(np.asarray(split().x) - ref)))
        rows += [
            (pass_, f"arms+cloth on {where}", _ms(full, s_d, n=repeats), 0.0),
            (pass_, f"arms on cpu, cloth on {where}", _ms(split, n=repeats), diff),
            (pass_, "  arms alone (cpu)", _ms(arms, on_cpu, n=repeats), 0.0),
            (pass_, f"  cloth alone ({where})", _ms(cloth, c_d, g_d, t_d, n=repeats), 0.0),
        ]
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    passes = ["xla"] + (["fused"] if jax.devices()[0].platform == "gpu" else [])
    rows = [r for p in passes for r in _rows(p, args.steps, args.repeats)]
    print(f"{'pass':6} {'placement':32} {'ms/tick':>9} {'max |dx| m':>11}")
    for r in rows:
        print(f"{r[0]:6} {r[1]:32} {r[2]:9.1f} {r[3]:11.2e}")


if __name__ == "__main__":
    main()
