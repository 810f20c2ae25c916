"""Simulator throughput: the T-shirt cloth, the MJX arms, and the coupled cell.

For each batch size (worlds simulated at once with vmap), times a jit-compiled
``lax.scan`` of steps after a warm-up call and prints env-steps/s (and
vertex-substeps/s for the cloth). Ratios between rows come from the same run.

    python experiments/bench_sim.py --envs 1 64 1024 4096 --steps 48
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
from _timing import write_json  # experiments/_timing.py
from mujoco import mjx

from s2g_jax.sim import (
    DISTANCE_PASSES,
    ClothParams,
    cloth_step,
    dress,
    grasp_vertices,
    init_state,
    make_scene,
    scene_step,
    tshirt_mesh,
)


@dataclasses.dataclass
class Config:
    envs: tuple[int, ...] = (1, 64, 1024, 4096)
    steps: int = 48  # steps per timed call (1/240 s each)
    repeats: int = 3
    substeps: int = 8
    size: str = "M"
    parts: tuple[str, ...] = ("cloth", "arms", "coupled")
    out: str = ""
    # how the cloth is stepped, each timed in this run: xla, fused (the whole step as
    # one Pallas kernel; GPUs), fused-interpret (the kernel interpreted: a check, not
    # a timing)
    distance_passes: tuple[str, ...] = ("xla",)


def _time(fn, *args, repeats: int) -> float:
    jax.block_until_ready(fn(*args))
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return best


def main(cfg: Config) -> list[dict]:
    mesh = tshirt_mesh(cfg.size)
    scene = make_scene(mesh)
    params = ClothParams()
    g = grasp_vertices(mesh)
    cloth0, grasp, tool = jax.jit(
        lambda o: dress(scene.cloth, params, mesh, g, o, free_steps=48, held_steps=48)
    )(jnp.zeros(3))
    state0, _ = jax.jit(lambda: init_state(scene, cloth0, grasp, tool))()
    nv = mesh.num_vertices
    pins = grasp.pins(tool)

    def scan(step, x):
        return jax.lax.scan(lambda s, _: (step(s), None), x, None, length=cfg.steps)[0]

    def runs(dp: str):
        sc = scene.replace(cloth=scene.cloth.replace(distance_pass=dp))

        def cloth_one(c):
            return scan(lambda s: cloth_step(sc.cloth, params, s, pins, 1 / 240, cfg.substeps), c)

        def coupled_one(st):
            return scan(lambda s: scene_step(sc, params, s, cfg.substeps), st)

        def cloth_step1(c):  # one step: for agreement (over many, the cloth is chaotic)
            return cloth_step(sc.cloth, params, c, pins, 1 / 240, cfg.substeps).x

        return (jax.jit(lambda c: jax.vmap(cloth_one)(c).x),
                jax.jit(lambda st: jax.vmap(coupled_one)(st).cloth.x),
                jax.jit(jax.vmap(cloth_step1)))  # fmt: skip

    def arms_one(d):
        return scan(lambda s: mjx.step(scene.mjx_model, s), d)

    arms_run = jax.jit(lambda d: jax.vmap(arms_one)(d).qpos)
    passes = {dp: runs(dp) for dp in cfg.distance_passes}
    # Worlds are split over all local devices (GPUs, or CPU "devices" with
    # XLA_FLAGS=--xla_force_host_platform_device_count=<cores>).
    devices = jax.devices()
    mesh_env = jax.sharding.Mesh(np.array(devices), ("env",))
    rows = []
    for n in cfg.envs:
        batch = jax.tree.map(lambda a, n=n: jnp.broadcast_to(a, (n, *a.shape)), state0)
        if n % len(devices) == 0 and len(devices) > 1:
            shard = jax.sharding.NamedSharding(mesh_env, jax.sharding.PartitionSpec("env"))
            batch = jax.device_put(batch, shard)
        failed = {}  # pass -> error: a kernel that fails to compile must not cost the rest
        for dp, (cloth_run, _, _) in passes.items():
            if "cloth" in cfg.parts:
                try:
                    rate = n * cfg.steps / _time(cloth_run, batch.cloth, repeats=cfg.repeats)
                except Exception as e:
                    failed[dp] = str(e)[:300]
                    continue
                rows.append({"part": "cloth", "pass": dp, "envs": n, "env_steps_s": rate,
                             "vertex_substeps_s": rate * nv * cfg.substeps})  # fmt: skip
        if "arms" in cfg.parts:
            data = batch.data.replace(ctrl=batch.data.ctrl + 0.05)
            rate = n * cfg.steps / _time(arms_run, data, repeats=cfg.repeats)
            rows.append({"part": "arms", "pass": "-", "envs": n, "env_steps_s": rate})
        for dp, (_, coupled_run, _) in passes.items():
            if "coupled" in cfg.parts and dp not in failed:
                rate = n * cfg.steps / _time(coupled_run, batch, repeats=cfg.repeats)
                rows.append(
                    {
                        "part": "coupled",
                        "pass": dp,
                        "envs": n,
                        "env_steps_s": rate,
                        "vertex_substeps_s": rate * nv * cfg.substeps,
                        # 1000 worlds x 30 s at 240 steps/s, at this batch's rate
                        "s_for_1000x30s": 1000 * 30 * 240 / rate,
                    }
                )
        ok = [r for dp, r in passes.items() if dp not in failed]
        if len(ok) > 1 and "cloth" in cfg.parts:  # do the passes agree after one step?
            runs_x = [np.asarray(r[2](batch.cloth)) for r in ok]
            d = max(float(np.abs(x - runs_x[0]).max()) for x in runs_x[1:])
            rows.append({"part": "agree", "pass": "1 step, |dx| m", "envs": n, "env_steps_s": d})
        for dp, err in failed.items():
            print(f"{dp} pass failed at {n} worlds: {err}")
    dev = jax.devices()[0]
    print(
        f"device: {dev.platform} {getattr(dev, 'device_kind', '')}, jax {jax.__version__}, "
        f"{nv} cloth vertices, {cfg.substeps} substeps per 1/240 s step"
    )
    head = ("part", "pass", "envs", "env-steps/s", "vertex-substeps/s", "1000x30s (s)")
    print(f"{head[0]:8s} {head[1]:16s} {head[2]:>6s} {head[3]:>14s} {head[4]:>18s} {head[5]:>13s}")
    for r in rows:
        vs = f"{r['vertex_substeps_s']:.3e}" if "vertex_substeps_s" in r else "-"
        t30 = f"{r['s_for_1000x30s']:.1f}" if "s_for_1000x30s" in r else "-"
        print(f"{r['part']:8s} {r['pass']:16s} {r['envs']:6d} {r['env_steps_s']:14.4g} "
              f"{vs:>18s} {t30:>13s}")  # fmt: skip
    if cfg.out:
        write_json(cfg.out, {"device": str(dev), "jax": jax.__version__, "rows": rows})
    return rows


def parse(argv=None) -> Config:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--envs", type=int, nargs="+", default=list(Config.envs))
    p.add_argument("--steps", type=int, default=Config.steps)
    p.add_argument("--repeats", type=int, default=Config.repeats)
    p.add_argument("--substeps", type=int, default=Config.substeps)
    p.add_argument("--size", default=Config.size, choices=["S", "M", "L", "XL"])
    p.add_argument("--parts", nargs="+", default=list(Config.parts), choices=list(Config.parts))
    p.add_argument("--out", default="", help="write the rows as JSON here")
    p.add_argument("--distance-passes", nargs="+", default=list(Config.distance_passes),
                   choices=list(DISTANCE_PASSES))  # fmt: skip
    a = p.parse_args(argv)
    return Config(tuple(a.envs), a.steps, a.repeats, a.substeps, a.size, tuple(a.parts), a.out,
                  tuple(a.distance_passes))  # fmt: skip


if __name__ == "__main__":
    main(parse())
