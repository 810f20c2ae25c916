"""Dev probe (not shipped): where the one-kernel refinement's time goes at batch 1 on a
GPU. Variants of `refine_fused` with one phase of the kernel replaced by a trivial
stand-in (wrong results; timings only), built by editing the module's source."""

import inspect
import os
import sys
import time
import types

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, "experiments")
from bench_geometry import KEYS, rendered_inputs

from s2g_jax.geometry import refine as R
from s2g_jax.geometry import refine_fused as F
from s2g_jax.skeleton import tshirt_skeleton

INTERP = bool(int(os.environ.get("INTERP", "0")))
REPS = int(os.environ.get("REPS", "200"))
# which groups of rows to run: head (XLA and the kernel at 50 and 1 iterations, batch
# 256), dot (matrix-product forms), settings (warps and chunks), ablate
PARTS = os.environ.get("PROBE_PARTS", "head,dot,settings,ablate").split(",")
# also: split (the pre-pass set-up and its variants), final (the shipped defaults),
# chunkred (the per-chunk reduction variant), held (slot data kept in registers),
# combos (warps / chunk / held chunks, PROBE_SETTINGS)
ABLATIONS = {
    "no_dense": [("jnp.min(dense_d2(pc), axis=1) < delta2", "(q % 10) < 1")],
    "no_scan": [
        ("jnp.cumsum(keep.astype(i32))", "keep.astype(i32)"),
        ("jnp.cumsum(om.astype(i32))", "om.astype(i32)"),
    ],
    "no_topk": [
        (
            "j = jnp.min(jnp.where(d2 == jnp.min(d2, axis=1)[:, None], eid[None, :], en), 1)",
            "j = jnp.zeros((chunk,), i32) + r",
        )
    ],
    "no_energy": [
        ("e_init = energy()", "e_init = jnp.float32(0.0)"),
        ("e_fit = energy()", "e_fit = jnp.float32(0.0)"),
    ],
    "no_incidence": [
        ("jax.lax.fori_loop(0, jnp.maximum(max_deg, _ROUNDS), incidence_round, inc)", "None")
    ],
    "no_edge_term": [("            for u, r in rounds:\n", "            for u, r in []:\n")],
    "no_points": [
        ("acc = jax.lax.fori_loop(0, n_chunks, points_chunk, [tile0] * 3)", "acc = [tile0] * 3")
    ],
}

# Alternatives (correct results): the vertex gradient summed by one matrix product per
# chunk, (vn x chunk) one-hot weights times (chunk x 16) slot gradients, instead of
# three (vn x chunk) tiles carried through the chunk loop.
_DOT_DEF = """        def points_chunk(ci, acc):
            w, _, ia, ib, t, dv = nearest(ci)
            at_a, at_b = vcol == ia[None, :], vcol == ib[None, :]
            amat = jnp.where(at_a, 1.0 - t[None, :], jnp.where(at_b, t[None, :], 0.0))
            col = jnp.arange(16, dtype=i32)[None, :]
            gq = [(-2.0 * w * d)[:, None] for d in dv]
            gmat = jnp.where(col == 0, gq[0], jnp.where(col == 1, gq[1],
                                                        jnp.where(col == 2, gq[2], 0.0)))
            return acc + jax.lax.dot(amat, gmat, precision=PRECISION)

        def step(it, carry):"""
_STEP_OLD = """            acc = jax.lax.fori_loop(0, n_chunks, points_chunk, [tile0] * 3)
            g = [jnp.sum(a, axis=1) for a in acc]"""
_STEP_DOT = """            acc0 = jnp.zeros((vn, 16), f32)
            acc = jax.lax.fori_loop(0, n_chunks, points_chunk, acc0)
            col = jnp.arange(16, dtype=i32)[None, :]
            g = [jnp.sum(jnp.where(col == c, acc, 0.0), axis=1) for c in range(3)]"""


def split_rows(sk, args, row, xla):
    """The set-up split into a pre-pass kernel against the one-kernel form, the XLA
    loop in the same run, at 50 and 1 iterations, k=8 and k=4. (On 2026-12-22 this
    also timed the shared-weight gradient tiles, now the module's own form.)"""

    def fx(mod, ni, split, k=8, w=8):
        return jax.jit(lambda *a: mod.refine_skeletons_fused(
            a[0], sk.edges, *a[1:], num_iters=ni, num_candidates=k, num_warps=w,
            split_setup=split, interpret=INTERP).x)  # fmt: skip

    ref = xla(50)(*args)
    ref4 = jax.jit(jax.vmap(lambda *o: R.refine_skeleton(o[0], sk.edges, *o[1:],
                                                         num_candidates=4).x))(*args)  # fmt: skip
    for name, f, r in (("split", fx(F, 50, True), ref), ("one kernel", fx(F, 50, False), ref),
                       ("split k=4", fx(F, 50, True, 4), ref4)):  # fmt: skip
        dev = 1e3 * float(jnp.max(jnp.abs(f(*args) - r)))
        print(f"{name}: max |dx| against the XLA loop (same k), 50 it: {dev:.5f} mm", flush=True)
    for ni in (50, 1):
        row(f"XLA it={ni}", xla(ni), *args)
        row(f"fused one kernel w8 it={ni}", fx(F, ni, False), *args)
        row(f"fused split w8 it={ni}", fx(F, ni, True), *args)
    row("fused split w4 it=50", fx(F, 50, True, w=4), *args)
    row("fused split k=4 it=50", fx(F, 50, True, 4), *args)
    row("fused split again it=50", fx(F, 50, True), *args)
    row("XLA again it=50", xla(50), *args)
    ab = tuple(jnp.repeat(v, 256, 0) for v in args)
    for sp in (False, True):
        row(f"fused batch 256 split={sp} per skeleton", fx(F, 50, sp, w=4), *ab, reps=20,
            per=256)  # fmt: skip


# Per-chunk reduction (correct results): each chunk of slots sums its one-hot tile
# into the (vn,) vertex gradient at once, so no (vn, chunk) tiles are carried through
# the chunk loop; fewer live registers, which may let one chunk of 256 slots replace
# two of 128 (one round of gathers per iteration instead of two in sequence).
_CHUNK_RED = [
    (
        "            return [acc[c] + wt * (-2.0 * w * dv[c])[None, :] for c in range(3)]",
        "            return [acc[c] + jnp.sum(wt * (-2.0 * w * dv[c])[None, :], axis=1)\n"
        "                    for c in range(3)]",
    ),
    (
        "            acc = jax.lax.fori_loop(0, n_chunks, points_chunk, [tile0] * 3)\n"
        "            g = [jnp.sum(a, axis=1) for a in acc]",
        "            g = jax.lax.fori_loop(0, n_chunks, points_chunk, [jnp.zeros((vn,), f32)] * 3)",
    ),
]


def chunkred_rows(sk, args, row, xla):
    """The per-chunk reduction variant at chunks of 128 and 256 (8 and 16 warps)
    against the shipped kernel and the XLA loop, alternated, batch 1, 50 iterations;
    then batch 256."""
    mod = edited("chunkred", _CHUNK_RED)

    def kern(m, **kw):
        return jax.jit(lambda *a: m.refine_skeletons_fused(a[0], sk.edges, *a[1:],
                                                           interpret=INTERP, **kw).x)  # fmt: skip

    ref = xla(50)
    fs = {"XLA loop": ref, "kernel default": kern(F)}
    for w, c in ((8, 128), (8, 256), (16, 256), (4, 256)):
        fs[f"chunk-reduced w{w} c{c}"] = kern(mod, num_warps=w, chunk=c)
    r = ref(*args)
    for name, f in fs.items():
        try:
            print(f"{name}: max |dx| vs XLA {1e3 * float(jnp.max(jnp.abs(f(*args) - r))):.5f} mm",
                  flush=True)  # fmt: skip
        except Exception as e:
            print(name, "failed:", str(e)[:300], flush=True)
    for i in range(3):
        for name, f in fs.items():
            row(f"{name} it=50 (round {i})", f, *args)
    ab = tuple(jnp.repeat(v, 256, 0) for v in args)
    row("kernel default batch 256 per skeleton", fs["kernel default"], *ab, reps=20, per=256)
    row("chunk-reduced w4 c256 batch 256 per skeleton", fs["chunk-reduced w4 c256"], *ab,
        reps=20, per=256)  # fmt: skip
    row("chunk-reduced w4 c128 batch 256 per skeleton", kern(mod, num_warps=4, chunk=128), *ab,
        reps=20, per=256)  # fmt: skip


def final_rows(sk, args, row, xla):
    """The shipped defaults (k=4, set-up split off at batch 1) against the XLA loop,
    alternated five times in one run, then 1 iteration and batch 256."""

    def kern(ni=50, **kw):
        return jax.jit(lambda *a: F.refine_skeletons_fused(
            a[0], sk.edges, *a[1:], num_iters=ni, interpret=INTERP, **kw).x)  # fmt: skip

    f, ref = kern(), xla(50)
    dev = 1e3 * float(jnp.max(jnp.abs(f(*args) - ref(*args))))
    print(f"default kernel vs XLA loop, 50 it: max |dx| {dev:.5f} mm", flush=True)
    for i in range(5):
        row(f"XLA it=50 (round {i})", ref, *args)
        row(f"kernel default it=50 (round {i})", f, *args)
    row("kernel one launch (no split) it=50", kern(split_setup=False), *args)
    row("kernel default it=1", kern(1), *args)
    row("XLA it=1", xla(1), *args)
    ab = tuple(jnp.repeat(v, 256, 0) for v in args)
    row("kernel default batch 256 per skeleton", f, *ab, reps=20, per=256)
    row("XLA batch 256 per skeleton", ref, *ab, reps=20, per=256)


def alternate(fs, args, row):
    """Each of ``fs`` (its first entry the reference) against the first, then four
    alternating rounds of all of them, batch 1, 50 iterations."""
    r = next(iter(fs.values()))(*args)
    for name, f in fs.items():
        dev = 1e3 * float(jnp.max(jnp.abs(f(*args) - r)))
        print(f"{name}: max |dx| vs XLA {dev:.5f} mm", flush=True)
    for i in range(4):
        for name, f in fs.items():
            row(f"{name} it=50 (round {i})", f, *args)


def kernel_fn(sk, ni=50, **kw):
    """The kernel's refined x at batch shape, jitted, ``kw`` its settings."""
    return jax.jit(lambda *a: F.refine_skeletons_fused(
        a[0], sk.edges, *a[1:], num_iters=ni, interpret=INTERP, **kw).x)  # fmt: skip


def held_rows(sk, args, row, xla):
    """Slot data held in registers for the first 0 (the code before fd34182), 1, 2 or
    3 chunks at 8 warps and chunks of 128 (the twentieth session's probe), against the
    XLA loop, alternated, batch 1, 50 iterations; then batch 256 at 4 warps."""

    def kern(ni=50, **kw):
        return kernel_fn(sk, ni, num_warps=8, chunk=128, **kw)

    fs = {"XLA loop": xla(50), **{f"kernel held={h}": kern(held_chunks=h) for h in (0, 1, 2, 3)}}
    alternate(fs, args, row)
    row("kernel held=0 it=1", kern(1, held_chunks=0), *args)
    row("kernel held=2 it=1", kern(1, held_chunks=2), *args)
    ab = tuple(jnp.repeat(v, 256, 0) for v in args)
    for h in (0, 2, 0, 2):
        f = kernel_fn(sk, num_warps=4, chunk=128, held_chunks=h)
        row(f"kernel held={h} w4 batch 256 per skeleton", f, *ab, reps=20, per=256)


def settings_rows(sk, args, row, xla):
    """Warps / chunk / held chunks combinations (PROBE_SETTINGS, "w/c/h" items),
    alternated with the XLA loop, batch 1, 50 iterations."""
    items = os.environ.get("PROBE_SETTINGS", "8/128/0,8/128/2,8/64/4,16/128/2,16/64/4,4/64/4")
    fs = {"XLA loop": xla(50)}
    for item in items.split(","):
        w, c, h = (int(v) for v in item.split("/"))
        fs[f"kernel w{w} c{c} held{h}"] = kernel_fn(sk, num_warps=w, chunk=c, held_chunks=h)
    alternate(fs, args, row)


def edited(name, pairs, **names):
    """`refine_fused` with each (old, new) text of ``pairs`` replaced (every old text
    must be there), compiled as module ``name``; ``names`` are set in it first."""
    src = inspect.getsource(F)
    for a, b in pairs:
        assert a in src, (name, a)
        src = src.replace(a, b)
    mod = types.ModuleType(f"refine_fused_{name}")
    mod.__dict__.update(names)
    exec(compile(src, f"<{name}>", "exec"), mod.__dict__)
    return mod


def dot_variant(precision):
    src = inspect.getsource(F)
    i = src.index("        def points_chunk(ci, acc):")
    j = src.index("        def step(it, carry):") + len("        def step(it, carry):")
    preset = getattr(jax.lax.DotAlgorithmPreset, precision)
    return edited(f"dot_{precision}", [(src[i:j], _DOT_DEF), (_STEP_OLD, _STEP_DOT)],
                  PRECISION=preset)  # fmt: skip


def variant(name):
    return edited(name, ABLATIONS[name])


def timeit(f, *a, reps=None):
    jax.block_until_ready(f(*a))
    ts = []
    for _ in range(reps or REPS):
        t = time.perf_counter()
        jax.block_until_ready(f(*a))
        ts.append(time.perf_counter() - t)
    return 1e3 * float(np.median(ts))


def mini(sk, args):
    xla = jax.jit(jax.vmap(lambda *o: R.refine_skeleton(o[0], sk.edges, *o[1:]).x))
    fused = jax.jit(lambda *a: F.refine_skeletons_fused(a[0], sk.edges, *a[1:], interpret=INTERP).x)
    for name, f in (("fused it=50", fused), ("XLA it=50", xla)):
        print(f"{name:<45}{timeit(f, *args):9.4f} ms", flush=True)
    dev = 1e3 * float(jnp.max(jnp.abs(fused(*args) - xla(*args))))
    print(f"fused vs XLA, 50 it, max |dx| mm: {dev:.5f}", flush=True)


def main():
    sk = tshirt_skeleton("M")
    xr, obs = rendered_inputs(1, 0)
    args = (xr, *[obs[k] for k in KEYS])
    print("device", jax.devices()[0].device_kind, jax.__version__)
    if PARTS == ["mini"]:  # the two 50-iteration rows alone (a short call)
        return mini(sk, args)
    res = F.refine_skeletons_fused(args[0], sk.edges, *args[1:], interpret=INTERP)
    print("endpoints", int(res.num_endpoints[0]), "omega", int(res.num_omega[0]))
    ref = jax.vmap(lambda *o: R.refine_skeleton(o[0], sk.edges, *o[1:]).x)(*args)
    print("fused vs XLA, 50 it, max |dx| mm:", 1e3 * float(jnp.max(jnp.abs(res.x - ref))))

    def row(name, f, *a, reps=None, per=1):
        try:
            print(f"{name:<45}{timeit(f, *a, reps=reps) / per:9.4f} ms", flush=True)
        except Exception as e:  # a variant that fails must not cost the others
            print(name, "failed:", str(e)[:300], flush=True)

    def fused(mod, ni, w=8, c=128, dc=64):
        return jax.jit(lambda *a: mod.refine_skeletons_fused(
            a[0], sk.edges, *a[1:], num_iters=ni, num_warps=w, chunk=c, dense_chunk=dc,
            interpret=INTERP).x)  # fmt: skip

    def xla(ni):
        return jax.jit(jax.vmap(lambda *o: R.refine_skeleton(o[0], sk.edges, *o[1:],
                                                             num_iters=ni).x))  # fmt: skip

    if "split" in PARTS:
        split_rows(sk, args, row, xla)
    if "final" in PARTS:
        final_rows(sk, args, row, xla)
    if "combos" in PARTS:
        settings_rows(sk, args, row, xla)
    if "held" in PARTS:
        held_rows(sk, args, row, xla)
    if "chunkred" in PARTS:
        chunkred_rows(sk, args, row, xla)
    its = (1,) if INTERP else (50, 1)
    for ni in its if "head" in PARTS else ():  # the headline rows first
        row(f"XLA it={ni}", xla(ni), *args)
        row(f"fused w8 c128 d64 it={ni}", fused(F, ni), *args)
    if "head" in PARTS:
        ab = tuple(jnp.repeat(v, 256, 0) for v in args)
        row("fused batch 256 per skeleton it=50", fused(F, 50, w=4), *ab, reps=20, per=256)
        row("XLA batch 256 per skeleton it=50", xla(50), *ab, reps=20, per=256)
    precs = ["F32_F32_F32"] if INTERP else ["TF32_TF32_F32_X3", "TF32_TF32_F32"]
    precs = os.environ.get("DOT_PRECS", ",".join(precs)).split(",")
    dot_chunks = [
        int(c) for c in os.environ.get("DOT_CHUNKS", "128" if INTERP else "128,512").split(",")
    ]
    for prec in precs if "dot" in PARTS else ():  # matrix-product forms: accuracy, speed
        mod = dot_variant(prec)
        got = fused(mod, 50)(*args)
        dev = 1e3 * float(jnp.max(jnp.abs(got - ref)))
        print(f"dot {prec}: max |dx| against XLA after 50 iterations {dev:.5f} mm", flush=True)
        for w, c in [(8, c) for c in dot_chunks]:
            row(f"dot {prec} w{w} c{c} it=50", fused(mod, 50, w, c), *args)
    for w, c, dc in [(8, 128, 128), (16, 128, 64), (4, 128, 64)] if "settings" in PARTS else ():
        row(f"fused w{w} c{c} d{dc} it=50", fused(F, 50, w, c, dc), *args)
    for name in ABLATIONS if "ablate" in PARTS else ():
        row(f"{name} it=1", fused(variant(name), 1), *args)


if __name__ == "__main__":
    main()
