"""Dev probe (not shipped): where a deployed estimator call's time goes at batch 1.
Each part prints a table of medians (ms); rows of one part alternate in one loop, so
compare rows only within a part (on a GPU a row's time moved up to 2x with what ran
beside it).

- ``rows``: the whole call, host-to-device copies of the packed input, the download,
  the artifact's program with packed or unpacked inputs and outputs, and with the 98
  weight arrays passed as one buffer (split inside the program); then a profile.
- ``store``: the packed program through the program store, the store's resolved
  program called directly, a fresh jit of the same function; the packed input as
  numpy (copied by the call) or put on the device first.
- ``steps``: one store call taken apart (flatten, platform, signature, lookup,
  dispatch, wait), alternated with the direct and the store call.
- ``pinned``: the packed input through page-locked host memory (``pinned_host``)
  and moved onto the device inside the program, against the plain `jax.device_put`
  and against numpy passed to the jitted program (which copies it itself); then the
  output left in pinned host memory by the program, against `jax.device_get`; each
  alone and end to end (numpy in, numpy out).
- ``paths``: the whole numpy-in, numpy-out call by four host paths around the same
  packed program: ``jax.device_put`` first or numpy straight into the call, and
  ``jax.device_get`` or a download queued at dispatch (``copy_to_host_async``) read
  by ``np.asarray``; and the last with the weights closed over (constants of a
  one-argument program instead of 98 arguments); blocked calls alternated, then a
  stream of frames per path (4 in flight), paths alternated over rounds.

    PROBE_PARTS=rows,store,steps,pinned,paths REPS=300 python dev/probe_call.py
"""

import cProfile
import os
import pstats
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax import program_store as ps
from s2g_jax.assets import ESTIMATOR, asset_path
from s2g_jax.estimator import INPUT_NAMES
from s2g_jax.loaded_estimator import _pack_inputs, _unpack_inputs, load_estimator
from s2g_jax.sim.batches import simulated_observations

REPS = int(os.environ.get("REPS", "300"))
PARTS = os.environ.get("PROBE_PARTS", "rows,store,steps").split(",")
DTYPES = (np.float32, bool, np.float32, np.int32, bool)


def alternate(rows: dict, title: str, extra: dict | None = None) -> None:
    """Time the zero-argument calls in ``rows`` (each blocked on), alternated REPS
    times; ``extra`` holds lists of times filled by a row itself."""
    times = {k: [] for k in rows}
    for f in rows.values():
        jax.block_until_ready(f())
    for _ in range(REPS):
        for k, f in rows.items():
            t = time.perf_counter()
            jax.block_until_ready(f())
            times[k].append(time.perf_counter() - t)
    print(f"-- {title}")
    for k, v in {**times, **(extra or {})}.items():
        print(f"{k:42s} {np.median(v) * 1e3:8.3f} ms   p10 {np.percentile(v, 10) * 1e3:8.3f}")


_PACKED = None  # the packed program with the weights as arguments (`_unbaked`), set by main


def _unbaked(est):
    """``f(weights, packed buffer)`` through the program store: the deployed packed
    program as it was before the weights became its constants (2026-12-24), for the
    parts that take the weights as arguments apart."""
    run, n_pts, n_seg = est._run, est.header["num_points"], est.header["num_segments"]

    def packed(w, b):
        outs = run(w, *_unpack_inputs(b, n_pts, n_seg))
        return jnp.concatenate([o.reshape(o.shape[0], -1).astype(jnp.float32) for o in outs], 1)

    return ps.stored_jit(packed, "probe.packed_unbaked", est.sha256)


def rows_part(est, args, host, buf) -> None:
    packed, w = _PACKED, est._weights
    run = est._run  # f(weights, *inputs) -> outputs, as the artifact runs it
    n_pts, n_seg = est.header["num_points"], est.header["num_segments"]
    shapes = [a.shape for a in w]
    sizes = [int(np.prod(s)) for s in shapes]
    wflat = jax.device_put(np.concatenate([np.asarray(a).ravel() for a in w]))

    def flat_fn(wf, b):  # the weights as one flat buffer, split back inside
        parts = jnp.split(wf, np.cumsum(sizes)[:-1])
        return packed._fn([p.reshape(s) for p, s in zip(parts, shapes, strict=True)], b)

    def out_packed(w, *a):
        outs = run(w, *a)
        return jnp.concatenate([o.reshape(o.shape[0], -1).astype(jnp.float32) for o in outs], 1)

    flat, out = jax.jit(flat_fn), packed(w, buf)
    dev_args = jax.device_put(args)
    on_device = {
        "raw program (5 inputs, tuple out)": (jax.jit(run), dev_args),
        "packed input only": (
            jax.jit(lambda w, b: run(w, *_unpack_inputs(b, n_pts, n_seg))),
            [buf],
        ),
        "packed output only": (jax.jit(out_packed), dev_args),
        "packed both, fresh jit": (jax.jit(packed._fn), [buf]),
    }
    rows = {
        "est(*numpy) (the deployed call)": lambda: est(*args),
        "pack + device_put": lambda: jax.device_put(_pack_inputs(args)),
        "device_put of the packed buffer": lambda: jax.device_put(host),
        "device_put of the 5 arrays": lambda: jax.device_put(args),
        "device_get of the output": lambda: np.asarray(jax.device_get(out)),
        "flat weights: program on device": lambda: flat(wflat, buf),
    }
    for name, (fn, a) in on_device.items():
        rows["on device: " + name] = lambda fn=fn, a=a: fn(w, *a)
    alternate(rows, "rows")
    pr = cProfile.Profile()
    pr.enable()
    for _ in range(200):
        est(*args)
    pr.disable()
    pstats.Stats(pr).sort_stats("tottime").print_stats(18)


def store_part(est, args, host, buf) -> None:
    w, sp = est._weights, _PACKED
    ((direct, _),) = sp._programs.values()
    leaves = jax.tree.leaves((w, buf))
    fresh, dev = jax.jit(sp._fn), jax.devices()[0]
    rows = {
        "through the store": lambda: sp(w, buf),
        "store's program, direct": lambda: direct(*leaves),
        "fresh jit": lambda: fresh(w, buf),
        "fresh jit, numpy input": lambda: fresh(w, host),
        "through the store, numpy input": lambda: sp(w, host),
        "fresh jit, device_put input": lambda: fresh(w, jax.device_put(host)),
        "est(*numpy)": lambda: est(*args),
        "device_put(numpy)": lambda: jax.device_put(host),
        "device_put(numpy, device)": lambda: jax.device_put(host, dev),
        "jnp.asarray(numpy)": lambda: jnp.asarray(host),
    }
    alternate(rows, "store")


STEPS = ("flatten", "platform", "signature", "lookup", "dispatch", "unflatten", "wait")


def steps_part(est, args, host, buf) -> None:
    w, sp = est._weights, _PACKED
    ((direct, _),) = sp._programs.values()
    direct_leaves = jax.tree.leaves((w, buf))
    steps = {k: [] for k in (*STEPS, "total")}

    def taken_apart():
        t = [time.perf_counter()]
        leaves, tree = jax.tree.flatten((w, buf))
        t.append(time.perf_counter())
        platform = ps._platform(leaves)
        t.append(time.perf_counter())
        sig = (tree, tuple(ps._signature(x) for x in leaves), platform, ())
        t.append(time.perf_counter())
        call, out_tree = sp._programs[sig]
        t.append(time.perf_counter())
        out = call(*leaves)
        t.append(time.perf_counter())
        res = jax.tree.unflatten(out_tree, out)
        t.append(time.perf_counter())
        jax.block_until_ready(res)
        t.append(time.perf_counter())
        for k, a, b in zip(STEPS, t[:-1], t[1:], strict=True):
            steps[k].append(b - a)
        steps["total"].append(t[-1] - t[0])

    rows = {"taken apart": taken_apart, "direct": lambda: direct(*direct_leaves),
            "store": lambda: sp(w, buf)}  # fmt: skip
    alternate(rows, "steps", steps)


def pinned_part(est, args, host, buf) -> None:
    """Input side first, then output side, each in its own table, so that a program
    that compiles slowly or hangs (the pinned-output one did not finish within about
    100 s on an H200, 2026-12-23) leaves the earlier table printed."""
    from jax.sharding import SingleDeviceSharding

    w, fn, dev = est._weights, _PACKED._fn, jax.devices()[0]
    kinds = [m.kind for m in dev.addressable_memories()]
    if "pinned_host" not in kinds:
        print(f"-- pinned: no pinned_host memory on {dev} ({kinds})")
        return
    on_dev = SingleDeviceSharding(dev, memory_kind="device")
    pinned = SingleDeviceSharding(dev, memory_kind="pinned_host")
    plain = jax.jit(fn)
    b_pin, out_dev = jax.device_put(host, pinned), plain(w, buf)
    ref = np.asarray(out_dev)

    def checked(name, f, *a):
        t = time.perf_counter()
        print(f"compiling {name} ...", flush=True)
        diff = float(np.max(np.abs(np.asarray(f(w, *a)) - ref)))
        print(f"{name}: {time.perf_counter() - t:.1f} s, max |diff| against the plain "
              f"program {diff}", flush=True)  # fmt: skip
        return f

    moved_in = checked("pinned in", jax.jit(lambda w, b: fn(w, jax.device_put(b, on_dev))), b_pin)
    rows = {
        "est(*numpy) (the deployed call)": lambda: est(*args),
        "device_put(numpy)": lambda: jax.device_put(host),
        "device_put(numpy, pinned_host)": lambda: jax.device_put(host, pinned),
        "program, device buffer in": lambda: plain(w, buf),
        "program, pinned buffer in (moved inside)": lambda: moved_in(w, b_pin),
        "device_get(device output)": lambda: np.asarray(jax.device_get(out_dev)),
        "whole: device_put, program, device_get": lambda: np.asarray(
            plain(w, jax.device_put(host))
        ),
        "whole: numpy into the jitted program": lambda: np.asarray(plain(w, host)),
        "whole: pinned in": lambda: np.asarray(moved_in(w, jax.device_put(host, pinned))),
    }
    alternate(rows, "pinned: input side")
    pinned_out = checked("pinned out", jax.jit(fn, out_shardings=pinned), buf)
    rows = {
        "program, device output": lambda: plain(w, buf),
        "program, pinned output": lambda: pinned_out(w, buf),
        "whole: device_put, program, device_get": lambda: np.asarray(
            plain(w, jax.device_put(host))
        ),
        "whole: pinned out": lambda: np.asarray(pinned_out(w, jax.device_put(host))),
    }
    alternate(rows, "pinned: output side")


def paths_part(est, args, host, buf) -> None:
    import sys

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))
    from _timing import stream_time

    w, call = est._weights, _PACKED
    const = est._packed_call  # the weights closed over, as the deployed call has them

    def submit(put: bool, queued: bool, baked: bool = False):
        def f(*a):
            _, checked = est._checked_inputs(*a)
            b = _pack_inputs(checked)
            b = jax.device_put(b) if put else b
            out = const(b) if baked else call(w, b)
            if queued:
                out.copy_to_host_async()
            return out

        return f

    def finish(queued: bool):
        return (lambda o: np.asarray(o)) if queued else (lambda o: np.asarray(jax.device_get(o)))

    paths = {
        "device_put in, device_get out (before)": (True, False),
        "numpy in, device_get out": (False, False),
        "device_put in, queued download": (True, True),
        "numpy in, queued download": (False, True),
        "numpy in, queued download, weights baked in": (False, True, True),
    }
    rows = {k: (lambda s=submit(*v), f=finish(v[1]): f(s(*args))) for k, v in paths.items()}
    rows["est(*numpy) (the deployed call)"] = lambda: est(*args)
    one, inc = jax.device_put(np.float32(1)), jax.jit(lambda x: x + 1)
    rows["floor: jit(x + 1) on the device"] = lambda: inc(one)
    ref = np.asarray(rows["device_put in, device_get out (before)"]())
    for k, f in list(rows.items())[:-2]:
        print(f"{k}: max |output - before's| {np.abs(np.asarray(f()) - ref).max():.2e}")
    alternate(rows, "paths: blocked batch-1 calls")
    frames = [tuple(a + 0 for a in args) for _ in range(64)]
    per = {k: [] for k in paths}
    for _ in range(max(1, REPS // 30)):
        for k, v in paths.items():
            per[k].append(stream_time(submit(*v), finish(v[1]), frames, depth=4, rounds=1))
    print("-- paths: stream of 64 frames, 4 in flight (ms per frame)")
    for k, v in per.items():
        print(f"{k:42s} {np.median(v) * 1e3:8.3f} ms   p10 {np.percentile(v, 10) * 1e3:8.3f}")


def main() -> None:
    ps.enable_program_store(tempfile.mkdtemp())  # as `s2g estimate` and the demo run
    est = load_estimator(asset_path(ESTIMATOR))
    print("device", jax.devices()[0].device_kind, jax.__version__, "program", est.program)
    obs = simulated_observations(2, 0, num_segments=int(est.header["num_segments"]))
    args = [np.asarray(obs[k][:1]).astype(dt) for k, dt in zip(INPUT_NAMES, DTYPES, strict=True)]
    host = _pack_inputs(args)
    buf = jax.device_put(host)
    global _PACKED
    _PACKED = _unbaked(est)
    jax.block_until_ready(_PACKED(est._weights, buf))  # resolves the stored program
    parts = (
        ("rows", rows_part),
        ("store", store_part),
        ("steps", steps_part),
        ("pinned", pinned_part),
        ("paths", paths_part),
    )
    for name, part in parts:
        if name in PARTS:
            part(est, args, host, buf)


if __name__ == "__main__":
    main()
