"""Benchmark: Eq. 13 refinement time per skeleton (batch 1 and a larger batch) for the
exact energy and the candidate-edge variants, with each variant's deviation from the
exact result.

    python experiments/bench_geometry.py --batch 256 --repeats 5

Inputs (``--inputs``):

- ``rendered`` (default): dressed S shirts from the simulator, observed by the fast
  path (2048 points, 64 segments), and the raw skeleton from the shipped Full network,
  so Omega and the raw error are what the estimator meets.
- ``synthetic``: points and seams sampled round the template's edges (every point
  within 1 cm of an edge, so Omega holds all 2048) and a perturbed template.

The deviation columns compare each variant's refined vertices with the exact
method's. The "floor" row is the exact method against itself with its input moved by
0.1 um: the refinement is that sensitive (see `s2g_jax.geometry.refine`), so a
variant is as good as exact when its deviation sits at the floor. All ratios come
from one run; runs on the default JAX backend. On a GPU the last rows time the same
candidate refinement as one Pallas kernel (`s2g_jax.geometry.refine_fused`), one row
per ``--fused-settings`` item: ``default`` (the library's choice per batch size) or
``warps/chunk[/held_chunks]``; ``--fused on`` runs it in Pallas's interpreter
elsewhere (a check, not a timing). On a GPU the "on device" column is batch 1 on the
device alone (the busy time of a call's kernels in a `jax.profiler` trace); "batch 1
ms" is the wall time of a call, which adds the host's dispatch and wait. "stream" is
the wall time per skeleton of a stream of batch-1 calls on distinct skeletons with
``--stream-depth`` of them in flight (`_timing.stream_time`): the host's side of each
call overlaps the device's work on the one before, as in a camera stream.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from _timing import device_time, median_time, parse_config, stream_time

from s2g_jax import tshirt_skeleton
from s2g_jax.geometry import refine_skeleton
from s2g_jax.geometry.refine_fused import refine_skeletons_fused
from s2g_jax.geometry.synthetic import refinement_problem

KEYS = ("points", "point_mask", "segments", "segment_mask")


@dataclasses.dataclass
class Config:
    batch: int = 256
    inputs: str = "rendered"  # or "synthetic"
    num_iters: int = 50
    repeats: int = 5
    unrolls: str = "1"  # comma-separated lax.scan unroll factors for the default variant
    fused: str = "auto"  # the one-kernel form: auto (on a GPU), on (interpreted off a GPU), off
    # the kernel's launch settings, one row each, comma-separated: "default" (the
    # library's choice for each batch size), "warps/chunk" or "warps/chunk/held_chunks"
    fused_settings: str = "default"
    seed: int = 0
    # batch 1 on the device alone, from a jax.profiler trace (a GPU; "-" elsewhere)
    device_time: bool = True
    # batch-1 calls in flight in the stream column (0: no stream column)
    stream_depth: int = 4
    stream_frames: int = 16  # distinct skeletons in the stream (at most --batch)


def synthetic_inputs(n: int, seed: int = 0):
    """(x_raw (n, V, 3), observations) sampled round the template's edges."""
    sk = tshirt_skeleton("M")
    keys = jax.random.split(jax.random.PRNGKey(seed), n)

    def one(k):
        return refinement_problem(k, sk.template, sk.edges, sk.edge_category, 0.005, 0.002)

    return jax.vmap(one)(keys)


def rendered_inputs(n: int, seed: int = 0):
    """(x_raw (n, V, 3), observations): n simulated states, observed once, and the
    shipped network's raw prediction for each."""
    from s2g_jax.assets import ESTIMATOR, asset_path
    from s2g_jax.estimator import load_estimator
    from s2g_jax.sim.batches import simulated_observations

    est = load_estimator(asset_path(ESTIMATOR))
    obs = simulated_observations(n, seed, num_segments=int(est.header["num_segments"]))
    out = est(*(obs[k] for k in ("points", "point_mask", "segments")),
              obs["segment_category"], obs["segment_mask"])  # fmt: skip
    return jnp.asarray(out["x_raw"]), obs


def _percentiles_mm(a, b) -> tuple[float, float, float]:
    d = 1e3 * np.linalg.norm(np.asarray(a) - np.asarray(b), axis=-1)
    return float(d.max()), float(np.percentile(d, 99)), float(np.median(d))


_SETTING_WORDS = {"num_warps": "{} warps", "chunk": "chunk {}", "held_chunks": "held {}"}


def _settings(text: str) -> list[dict]:
    """ "default,8/32,4/64/4" -> [{}, {num_warps: 8, chunk: 32}, {.., held_chunks: 4}]:
    the fused rows' keyword arguments ({} keeps the library's defaults)."""
    out = []
    for item in text.split(","):
        if item == "default":
            out.append({})
            continue
        try:
            vals = [int(v) for v in item.split("/")]
        except ValueError:
            vals = []
        if len(vals) not in (2, 3):
            msg = (f"--fused-settings {text!r}: give 'default' or warps/chunk[/held_chunks] "
                   "items, e.g. default,4/128,4/64/4")  # fmt: skip
            raise SystemExit(msg)
        keys = ("num_warps", "chunk", "held_chunks")[: len(vals)]
        out.append(dict(zip(keys, vals, strict=True)))
    return out


def _ms(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f}"


def main(cfg: Config) -> list[dict]:
    settings = _settings(cfg.fused_settings)  # before the inputs: a typo fails at once
    sk = tshirt_skeleton("M")
    make = rendered_inputs if cfg.inputs == "rendered" else synthetic_inputs
    xr, obs = make(cfg.batch, cfg.seed)
    argsb = (xr, *[obs[k] for k in KEYS])
    args1 = tuple(a[0] for a in argsb)
    frames = [tuple(a[i] for a in argsb) for i in range(min(cfg.stream_frames, cfg.batch))]
    dev = jax.devices()[0]
    print(
        f"device: {dev.platform} {getattr(dev, 'device_kind', '')}, jax {jax.__version__}, "
        f"inputs={cfg.inputs}, V={sk.num_vertices} E={sk.num_edges} "
        f"Np={obs['points'].shape[-2]} Ns={obs['segments'].shape[-3]} "
        f"iters={cfg.num_iters}"
    )
    variants = [("exact", {"method": "exact"})]
    variants += [("candidates k=4, all Omega", {"max_omega": None})]
    variants += [
        (f"candidates k=4, Omega<=256, unroll {u}", {"unroll": int(u)})
        for u in cfg.unrolls.split(",")
    ]
    variants += [("candidates k=8, Omega<=256", {"num_candidates": 8})]
    fns = []
    for name, kw in variants:

        def single(x, *o, kw=kw):
            return refine_skeleton(x, sk.edges, *o, num_iters=cfg.num_iters, **kw)

        f1 = jax.jit(lambda *a, single=single: single(*a).x)
        fns.append((name, f1, jax.jit(jax.vmap(single))))
    fused = cfg.fused == "on" or (cfg.fused == "auto" and dev.platform == "gpu")
    for setting in settings if fused else []:
        # one Pallas kernel (s2g_jax.geometry.refine_fused); Triton needs a GPU

        def batched(*a, setting=setting):
            return refine_skeletons_fused(a[0], sk.edges, *a[1:], num_iters=cfg.num_iters,
                                          interpret=dev.platform != "gpu", **setting)  # fmt: skip

        label = ", ".join(_SETTING_WORDS[k].format(v) for k, v in setting.items()) or "defaults"
        fns.append((
            f"fused kernel (Pallas), {label}",
            jax.jit(lambda *a, batched=batched: batched(*[v[None] for v in a]).x[0]),
            jax.jit(batched),
        ))  # fmt: skip
    rows, exact = [], None
    for name, f1, fb in fns:
        try:  # a kernel that fails to compile must not cost the other rows
            t1 = median_time(f1, *args1, repeats=cfg.repeats)
        except Exception as e:
            if exact is None:
                raise
            print(f"{name}: failed: {str(e)[:300]}")
            continue
        tb = median_time(lambda *a, fb=fb: fb(*a).x, *argsb, repeats=max(1, cfg.repeats // 2))
        res = fb(*argsb)
        row = {"variant": name, "batch1_ms": t1 * 1e3, "batch_ms": tb * 1e3 / cfg.batch}
        d1 = None
        if cfg.device_time and dev.platform == "gpu":
            d1, _ = device_time(f1, *args1, repeats=max(cfg.repeats, 20))
        row["batch1_device_ms"] = None if d1 is None else d1 * 1e3
        ts = None
        if cfg.stream_depth > 0:
            rounds = max(1, cfg.repeats // 2)
            ts = stream_time(f1, jax.block_until_ready, frames, cfg.stream_depth, rounds)
        row["stream_ms"] = None if ts is None else ts * 1e3
        row["omega"] = float(np.mean(np.asarray(res.num_omega)))
        row["omega_used"] = float(np.mean(np.asarray(res.num_omega_used)))
        if exact is None:
            exact = res
            nudged = xr + 1e-7 * jax.random.normal(jax.random.PRNGKey(99), xr.shape)
            floor = fb(nudged, *argsb[1:])
            row["dev_mm"] = _percentiles_mm(floor.x, exact.x)
            row["energy_rel"] = 0.0
        else:
            row["dev_mm"] = _percentiles_mm(res.x, exact.x)
            e, e0 = np.asarray(res.energy_final), np.asarray(exact.energy_final)
            row["energy_rel"] = float(np.median((e - e0) / np.maximum(e0, 1e-12)))
        rows.append(row)
    w = 40
    print(
        f"{'variant':<{w}}{'batch 1 ms':>11}{'on device':>10}{'stream':>8}"
        f"{f'b{cfg.batch} ms/skel':>14}"
        f"{'Omega':>7}{'used':>6}"
        f"{'dev max mm':>11}{'p99':>8}{'median':>9}{'dE/E med':>10}"
    )
    for r in rows:
        print(
            f"{r['variant']:<{w}}{r['batch1_ms']:>11.3f}{_ms(r['batch1_device_ms']):>10}"
            f"{_ms(r['stream_ms']):>8}"
            f"{r['batch_ms']:>14.4f}{r['omega']:>7.0f}"
            f"{r['omega_used']:>6.0f}{r['dev_mm'][0]:>11.4f}{r['dev_mm'][1]:>8.4f}"
            f"{r['dev_mm'][2]:>9.5f}{r['energy_rel']:>10.1e}"
        )
    print("exact row's deviation: the floor (exact vs exact with the input moved 0.1 um)")
    print("on device: batch 1, the device's busy time per call in a profiler trace (GPU)")
    if cfg.stream_depth > 0:
        print(f"stream: ms per skeleton, {len(frames)} batch-1 calls, {cfg.stream_depth} in flight")
    base = rows[0]
    for r in rows[1:]:
        one, many = base["batch1_ms"] / r["batch1_ms"], base["batch_ms"] / r["batch_ms"]
        print(
            f"speed-up vs exact, {r['variant']}: batch 1 {one:.1f}x, batch {cfg.batch} {many:.1f}x"
        )
    return rows


if __name__ == "__main__":
    main(parse_config(Config, __doc__))
