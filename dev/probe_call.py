"""Dev probe (not shipped): where a deployed estimator call's time goes at batch 1
(host-side checks and packing, the transfers, the program) and whether handing the
98 weight arrays over as one buffer shortens the call. Prints a table and a profile.

    python dev/probe_call.py            # REPS=300 by default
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
from s2g_jax.estimator import INPUT_NAMES, _pack_inputs, _unpack_inputs, load_estimator
from s2g_jax.sim.batches import simulated_observations

REPS = int(os.environ.get("REPS", "300"))
DTYPES = (np.float32, bool, np.float32, np.int32, bool)


def main() -> None:
    est = load_estimator(asset_path(ESTIMATOR))
    print("device", jax.devices()[0].device_kind, jax.__version__, "program", est.program)
    obs = simulated_observations(2, 0, num_segments=int(est.header["num_segments"]))
    args = [np.asarray(obs[k][:1]).astype(dt) for k, dt in zip(INPUT_NAMES, DTYPES, strict=True)]
    buf = jax.device_put(_pack_inputs(args))
    packed = est._packed_call
    out = jax.block_until_ready(packed(est._weights, buf))

    # the weights as one flat buffer, split back inside the program
    shapes = [w.shape for w in est._weights]
    sizes = [int(np.prod(s)) for s in shapes]
    wflat = jax.device_put(np.concatenate([np.asarray(w).ravel() for w in est._weights]))

    def flat_fn(wf, b):
        parts = jnp.split(wf, np.cumsum(sizes)[:-1])
        return packed._fn([p.reshape(s) for p, s in zip(parts, shapes, strict=True)], b)

    flat = jax.jit(flat_fn)
    same = np.array_equal(np.asarray(flat(wflat, buf)), np.asarray(out))
    print("flat-weights program gives the same output:", same)

    with tempfile.TemporaryDirectory() as d:
        ps.enable_program_store(d)
        est_store = load_estimator(asset_path(ESTIMATOR))
        est_store(*args)
        run = est._call._fn  # f(weights, *inputs) -> outputs, as the artifact runs it
        n_pts, n_seg = est.header["num_points"], est.header["num_segments"]
        dev_args = jax.device_put(args)
        host_buf = _pack_inputs(args)

        def out_packed(w, *a):
            outs = run(w, *a)
            return jnp.concatenate([o.reshape(o.shape[0], -1).astype(jnp.float32) for o in outs], 1)

        variants = {
            "raw program (5 inputs, tuple out)": (jax.jit(run), dev_args),
            "packed input only": (
                jax.jit(lambda w, b: run(w, *_unpack_inputs(b, n_pts, n_seg))),
                [buf],
            ),
            "packed output only": (jax.jit(out_packed), dev_args),
            "packed both, fresh jit": (jax.jit(packed._fn), [buf]),
            "packed both, the estimator's": (packed, [buf]),
        }
        rows = {
            "est(*numpy) (the deployed call)": lambda: est(*args),
            "est(*numpy), program store on": lambda: est_store(*args),
            "pack + device_put (blocking)": lambda: jax.device_put(
                _pack_inputs(args)
            ).block_until_ready(),
            "device_put of the packed buffer": lambda: jax.device_put(host_buf).block_until_ready(),
            "device_put of the 5 arrays": lambda: jax.block_until_ready(jax.device_put(args)),
            "device_get of the output": lambda: np.asarray(jax.device_get(out)),
            "flat weights: program on device": lambda: jax.block_until_ready(flat(wflat, buf)),
        }
        for name, (fn, a) in variants.items():
            rows["on device: " + name] = lambda fn=fn, a=a: jax.block_until_ready(
                fn(est._weights, *a)
            )
        times = {k: [] for k in rows}
        for f in rows.values():
            f()
        for _ in range(REPS):
            for k, f in rows.items():
                t = time.perf_counter()
                f()
                times[k].append(time.perf_counter() - t)
        for k, v in times.items():
            print(f"{k:40s} {np.median(v) * 1e3:8.3f} ms   p10 {np.percentile(v, 10) * 1e3:8.3f}")
        ps.enable_program_store(None)

    pr = cProfile.Profile()
    pr.enable()
    for _ in range(200):
        est(*args)
    pr.disable()
    pstats.Stats(pr).sort_stats("tottime").print_stats(18)


if __name__ == "__main__":
    main()
