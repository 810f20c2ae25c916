"""Dev probe (not shipped): the deployed estimator's packed program at batch 1 on
device inputs, called three ways (through the program store, the store's resolved
program directly, a fresh jit), with its packed input as numpy (copied by the call)
or put on the device first, and host-to-device copies of that input."""

import tempfile
import time

import jax
import numpy as np

from s2g_jax import program_store as ps
from s2g_jax.assets import ESTIMATOR, asset_path
from s2g_jax.estimator import INPUT_NAMES, _pack_inputs, load_estimator
from s2g_jax.sim.batches import simulated_observations

DT = (np.float32, bool, np.float32, np.int32, bool)


def main() -> None:
    ps.enable_program_store(tempfile.mkdtemp())
    est = load_estimator(asset_path(ESTIMATOR))
    print("device", jax.devices()[0].device_kind, jax.__version__, est.program)
    obs = simulated_observations(2, 0, num_segments=int(est.header["num_segments"]))
    args = [np.asarray(obs[k][:1]).astype(dt) for k, dt in zip(INPUT_NAMES, DT, strict=True)]
    host = _pack_inputs(args)
    buf = jax.device_put(host)
    w, sp = est._weights, est._packed_call
    jax.block_until_ready(sp(w, buf))
    ((call, _),) = sp._programs.values()
    leaves = jax.tree.leaves((w, buf))
    fresh = jax.jit(sp._fn)
    jax.block_until_ready(fresh(w, host))
    dev = jax.devices()[0]
    rows = {
        "through the store": lambda: sp(w, buf),
        "store's program, direct": lambda: call(*leaves),
        "fresh jit": lambda: fresh(w, buf),
        "fresh jit, numpy input": lambda: fresh(w, host),
        "through the store, numpy input": lambda: sp(w, host),
        "fresh jit, device_put input": lambda: fresh(w, jax.device_put(host)),
        "est(*numpy)": lambda: est(*args),
        "device_put(numpy)": lambda: jax.device_put(host),
        "device_put(numpy, device)": lambda: jax.device_put(host, dev),
        "jnp.asarray(numpy)": lambda: jax.numpy.asarray(host),
        "flatten + signature + platform": lambda: (
            [ps._signature(x) for x in jax.tree.flatten((w, buf))[0]],
            ps._platform(leaves),
        )[1],
    }
    times = {k: [] for k in rows}
    for f in rows.values():
        jax.block_until_ready(f())
    for _ in range(300):
        for k, f in rows.items():
            t = time.perf_counter()
            jax.block_until_ready(f())
            times[k].append(time.perf_counter() - t)
    for k, v in times.items():
        print(f"{k:34s} {np.median(v) * 1e3:8.3f} ms   p10 {np.percentile(v, 10) * 1e3:8.3f}")


if __name__ == "__main__":
    main()
