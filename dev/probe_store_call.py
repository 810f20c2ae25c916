"""Dev probe (not shipped): a program-store call of the deployed estimator's packed
program taken apart step by step (flatten, platform, signature, lookup, dispatch,
wait), alternated with the store's resolved program called directly and with the
store's own call. Prints the median of each step in ms.

    python dev/probe_store_call.py
"""

import tempfile
import time

import jax
import numpy as np

from s2g_jax import program_store as ps
from s2g_jax.assets import ESTIMATOR, asset_path
from s2g_jax.estimator import INPUT_NAMES, _pack_inputs, load_estimator
from s2g_jax.sim.batches import simulated_observations

DT = (np.float32, bool, np.float32, np.int32, bool)
STEPS = ("flatten", "platform", "signature", "lookup", "dispatch", "unflatten", "wait")


def main() -> None:
    ps.enable_program_store(tempfile.mkdtemp())
    est = load_estimator(asset_path(ESTIMATOR))
    obs = simulated_observations(2, 0, num_segments=int(est.header["num_segments"]))
    args = [np.asarray(obs[k][:1]).astype(dt) for k, dt in zip(INPUT_NAMES, DT, strict=True)]
    buf = jax.device_put(_pack_inputs(args))
    w, sp = est._weights, est._packed_call
    jax.block_until_ready(sp(w, buf))
    ((direct, _),) = sp._programs.values()
    direct_leaves = jax.tree.leaves((w, buf))
    steps = {k: [] for k in (*STEPS, "total", "direct", "store")}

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

    def timed(name, f):
        t = time.perf_counter()
        jax.block_until_ready(f())
        steps[name].append(time.perf_counter() - t)

    for _ in range(300):
        taken_apart()
        timed("direct", lambda: direct(*direct_leaves))
        timed("store", lambda: sp(w, buf))
    print("device", jax.devices()[0].device_kind, jax.__version__, est.program)
    for k, v in steps.items():
        print(f"{k:10s} {np.median(v) * 1e3:.3f} ms")


if __name__ == "__main__":
    main()
