"""Data speed: generating dressed states (cloth simulation), and turning stored states
into training observations (fast JAX path, and the image path with OpenCV).

One table from one run. The issue's target is 100,000 training samples in under 10
minutes on one H100; the last column says how long 100,000 would take at the rate
measured.

    python experiments/bench_data.py --gen-batch 512 --obs-batch 256
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
from _timing import median_time, parse_config  # experiments/_timing.py

from s2g_jax.sim.cameras import make_rig
from s2g_jax.sim.dataset import GenerateConfig, _simulate
from s2g_jax.sim.observation import Randomization, fast_observation, image_observation
from s2g_jax.sim.render import cell_solids, garment_geometry, gripper_solids
from s2g_jax.sim.tshirt_mesh import tshirt_mesh


@dataclasses.dataclass
class Config:
    gen_batch: int = 16
    obs_batch: int = 16
    image_samples: int = 2
    repeats: int = 3
    scale: float = 0.5
    size: str = "M"


def main(cfg: Config) -> list[dict]:
    gcfg = GenerateConfig()
    mesh = tshirt_mesh(cfg.size, spacing=gcfg.spacing)
    sim = _simulate(gcfg, mesh, 0.02)
    keys = jax.random.split(jax.random.PRNGKey(0), cfg.gen_batch)
    t_gen = median_time(sim, keys, repeats=max(1, cfg.repeats - 1))
    states = sim(keys)
    rows = [
        {
            "job": f"generate (dress + move, {cfg.gen_batch} worlds)",
            "samples/s": cfg.gen_batch / t_gen,
        }
    ]

    geo = garment_geometry(mesh)
    rig = make_rig(scale=cfg.scale)
    rand = Randomization()
    xs = jnp.resize(states["x"], (cfg.obs_batch, *states["x"].shape[1:]))
    tools = jnp.resize(states["tools"], (cfg.obs_batch, 2, 3))
    base = cell_solids()

    @jax.jit
    def synth(key, xs, tools):
        ks = jax.random.split(key, xs.shape[0])
        return jax.vmap(
            lambda k, x, t: fast_observation(
                k, rig, x, geo, gripper_solids(base, t), rand, 2048, 64, 3
            )
        )(ks, xs, tools)

    t_obs = median_time(synth, jax.random.PRNGKey(1), xs, tools, repeats=cfg.repeats)
    rows.append({"job": f"fast observations (scale {cfg.scale}, batch {cfg.obs_batch})",
                 "samples/s": cfg.obs_batch / t_obs})  # fmt: skip

    full = make_rig()
    sol = gripper_solids(base, tools[0])
    image_observation(jax.random.PRNGKey(2), full, xs[0], geo, sol, rand, 2048, 64, 3)  # compile
    t = time.perf_counter()
    for i in range(cfg.image_samples):
        image_observation(
            jax.random.PRNGKey(3 + i), full, xs[i % len(xs)], geo, sol, rand, 2048, 64, 3
        )
    t_img = (time.perf_counter() - t) / cfg.image_samples
    rows.append({"job": "image path (full res + OpenCV, 1 at a time)", "samples/s": 1 / t_img})

    # the whole pipeline: one generated state observed once
    both = 1 / (1 / rows[0]["samples/s"] + 1 / rows[1]["samples/s"])
    rows.append({"job": "generate + fast observation", "samples/s": both})
    dev = jax.devices()[0]
    print(f"device: {dev.platform} ({dev.device_kind}), {cfg.size}, {mesh.num_vertices} vertices")
    print(f"{'job':52s} {'samples/s':>11s} {'100k samples':>14s}")
    for r in rows:
        mins = 1e5 / r["samples/s"] / 60
        print(f"{r['job']:52s} {r['samples/s']:11.1f} {mins:11.1f} min")
    return rows


if __name__ == "__main__":
    main(parse_config(Config, __doc__))
