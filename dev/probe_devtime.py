"""Dev probe (not shipped): the refinement's time on the device against the wall time
of a call, at batch 1, from a `jax.profiler` trace (its Perfetto JSON).

For a trivial program (the floor of a call on this host), the one-kernel refinement
(shipped defaults), the XLA loop and (part ``est``) the shipped estimator's deployed
call, REPS calls run inside a trace. Per call the probe
reports the wall time (perf_counter around a blocked call) and, from the trace, the
device events of that call: the sum of their durations ("busy") and the span from
the first one's start to the last one's end. On a GPU those events are the kernels
and copies the profiler saw; a CPU-only trace has no device track, and the probe
says so.

    REPS=200 python dev/probe_devtime.py          # INTERP=1 on a CPU (slow, tiny REPS)

A call whose device events have gaps over `_timing.CALL_GAP_US` (the XLA loop's, and
the estimator's, whose copies in and out stand apart from its kernels) counts as
several calls, so its busy and span figures are per group, below the call's own; the
last figure of a row, every event's duration summed and divided by REPS, is the
call's whole device time (what `_timing.device_time` reports).
"""

import glob
import gzip
import json
import os
import sys
import tempfile
import time

import jax
import numpy as np

sys.path.insert(0, "experiments")
from _timing import device_events, per_call
from bench_geometry import KEYS, rendered_inputs

from s2g_jax.assets import ESTIMATOR, asset_path
from s2g_jax.estimator import INPUT_NAMES, load_estimator
from s2g_jax.geometry import refine as R
from s2g_jax.geometry import refine_fused as F
from s2g_jax.sim.batches import simulated_observations
from s2g_jax.skeleton import tshirt_skeleton

INTERP = bool(int(os.environ.get("INTERP", "0")))
REPS = int(os.environ.get("REPS", "200"))
PARTS = os.environ.get("PROBE_PARTS", "refine,est").split(",")


def traced(name: str, f, args) -> None:
    jax.block_until_ready(f(*args))
    folder = tempfile.mkdtemp()
    walls = []
    with jax.profiler.trace(folder, create_perfetto_trace=True):
        for _ in range(REPS):
            t = time.perf_counter()
            jax.block_until_ready(f(*args))
            walls.append(time.perf_counter() - t)
            time.sleep(0.002)  # a gap between calls, so that their events separate
    (path,) = glob.glob(f"{folder}/**/perfetto_trace.json.gz", recursive=True)
    with gzip.open(path) as fh:
        events = device_events(json.load(fh))
    calls = per_call(events)
    total = 1e-3 * sum(d for _, d in events) / REPS  # every event, per call made
    wall = 1e3 * np.median(walls)
    if not calls:
        with gzip.open(path) as fh:
            ev = json.load(fh)
        ev = ev["traceEvents"] if isinstance(ev, dict) else ev
        names = sorted({str(e.get("args", {}).get("name")) for e in ev
                        if e.get("name") == "process_name"})  # fmt: skip
        print(f"{name:28s} wall {wall:.3f} ms; no device events (tracks: {names})")
        return
    busy, span = (1e-3 * np.median([c[i] for c in calls]) for i in (0, 1))
    print(f"{name:28s} wall {wall:.3f} ms   device busy {busy:.3f} ms   span {span:.3f} ms"
          f"   ({len(calls)} calls seen of {REPS}; all events {total:.3f} ms per call)",
          flush=True)  # fmt: skip


def main() -> None:
    sk = tshirt_skeleton("M")
    xr, obs = rendered_inputs(1, 0)
    args = (xr, *[obs[k] for k in KEYS])
    print("device", jax.devices()[0].device_kind, jax.__version__, "reps", REPS)
    kernel = jax.jit(lambda *a: F.refine_skeletons_fused(
        a[0], sk.edges, *a[1:], interpret=INTERP).x)  # fmt: skip
    xla = jax.jit(jax.vmap(lambda *o: R.refine_skeleton(o[0], sk.edges, *o[1:]).x))
    d = float(np.max(np.abs(np.asarray(kernel(*args)) - np.asarray(xla(*args)))))
    print(f"kernel vs XLA loop: max |dx| {1e3 * d:.5f} mm")
    one = jax.device_put(np.float32(1.0))
    rows = {
        "floor: jit(x + 1), one float": (jax.jit(lambda x: x + 1), (one,)),
        "kernel (defaults), 50 it": (kernel, args),
        "XLA loop, 50 it": (xla, args),
    }
    if "est" in PARTS:  # the shipped estimator's deployed call (numpy in, numpy out)
        est = load_estimator(asset_path(ESTIMATOR))
        o = simulated_observations(2, 0, num_segments=int(est.header["num_segments"]))
        dts = (np.float32, bool, np.float32, np.int32, bool)
        ea = [np.asarray(o[k][:1]).astype(t) for k, t in zip(INPUT_NAMES, dts, strict=True)]
        rows[f"estimator ({est.program}), batch 1"] = (est, ea)
    for _ in range(2):
        for name, (f, a) in rows.items():
            traced(name, f, a)


if __name__ == "__main__":
    main()
