"""Benchmark: Eq. 13 refinement time per skeleton (batch 1 and a large batch), exact vs
candidate edges, and the candidates' deviation from the exact result.

    python experiments/bench_geometry.py --batch 256 --repeats 5

Prints one table; all ratios come from the same run. Runs on whatever JAX backend is
the default (CPU here, GPU on the device machine).
"""

from __future__ import annotations

import argparse
import dataclasses

import jax
import jax.numpy as jnp
from _timing import median_time  # experiments/_timing.py

from s2g_jax import tshirt_skeleton
from s2g_jax.geometry import refine_skeleton
from s2g_jax.geometry.synthetic import perturb_skeleton, sample_skeleton_observation


@dataclasses.dataclass
class Config:
    batch: int = 256
    num_points: int = 2048
    num_segments: int = 64
    num_iters: int = 50
    repeats: int = 5
    seed: int = 0


def make_batch(cfg: Config, n: int):
    sk = tshirt_skeleton("M")
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), n)

    def one(k):
        k1, k2 = jax.random.split(k)
        obs = sample_skeleton_observation(
            k1,
            sk.template,
            sk.edges,
            sk.edge_category,
            cfg.num_points,
            cfg.num_segments,
            surface_spread=0.01,
            noise=0.001,
        )
        return perturb_skeleton(k2, sk.template, 0.005, 0.002), obs

    xr, obs = jax.vmap(one)(keys)
    return sk, xr, obs


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    for f in dataclasses.fields(Config):
        p.add_argument(f"--{f.name.replace('_', '-')}", type=int, default=f.default)
    cfg = Config(**vars(p.parse_args()))
    sk, xr, obs = make_batch(cfg, cfg.batch)
    keys = ("points", "point_mask", "segments", "segment_mask")
    dev = jax.devices()[0]
    print(
        f"device: {dev.platform} {getattr(dev, 'device_kind', '')}, jax {jax.__version__}, "
        f"V={sk.num_vertices} E={sk.num_edges} Np={cfg.num_points} Ns={cfg.num_segments} "
        f"iters={cfg.num_iters}"
    )
    rows, results = [], {}
    for method in ("exact", "candidates"):

        def single(x, *o, method=method):
            return refine_skeleton(x, sk.edges, *o, num_iters=cfg.num_iters, method=method).x

        f1 = jax.jit(single)
        fb = jax.jit(jax.vmap(single))
        args1 = (xr[0], *[obs[k][0] for k in keys])
        argsb = (xr, *[obs[k] for k in keys])
        t1 = median_time(f1, *args1, repeats=cfg.repeats)
        tb = median_time(fb, *argsb, repeats=max(1, cfg.repeats // 2))
        results[method] = fb(*argsb)
        rows.append((method, t1 * 1e3, tb * 1e3 / cfg.batch, cfg.batch / tb))
    dev_mm = 1e3 * jnp.linalg.norm(results["candidates"] - results["exact"], axis=-1)
    print(f"{'method':<12}{'batch 1 ms':>12}{f'batch {cfg.batch} ms/skel':>20}{'skel/s':>12}")
    for m, a, b, c in rows:
        print(f"{m:<12}{a:>12.3f}{b:>20.4f}{c:>12.0f}")
    print(
        f"speed-up candidates vs exact: batch 1 {rows[0][1] / rows[1][1]:.1f}x, "
        f"batch {cfg.batch} {rows[0][2] / rows[1][2]:.1f}x"
    )
    print(
        f"candidates vs exact result over {cfg.batch} skeletons: max {float(dev_mm.max()):.5f} mm, "
        f"mean {float(dev_mm.mean()):.6f} mm"
    )


if __name__ == "__main__":
    main()
