"""Dev probe (not shipped): how long the shipped estimator's programs take to trace,
lower and compile, and the median of 200 blocked calls after that, each variant in a fresh
process with no compile cache.

Variants: the artifact's network program alone (``network``), its whole exported
program (``exported``) and the network followed by the fused refinement kernel
(``fused``, GPUs only); each with the 98 weight arrays closed over as constants of the
program (``_const``, as `LoadedEstimator` does) or passed as arguments (``_args``).
``+nofold`` runs a variant with XLA's constant folding pass turned off; ``fused-heldN``
the fused kernel with N chunks of slots held in registers (default `HELD_CHUNKS`).

    python dev/probe_compile.py                 # every variant this backend can run
    python dev/probe_compile.py exported_const  # one, in this process
    python dev/probe_compile.py --rows fused_const,fused-held0_const
"""

import json
import os
import subprocess
import sys
import time

VARIANTS = ("network", "exported", "fused")


def one(variant: str, batch: int = 1) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from s2g_jax.assets import ESTIMATOR, asset_path
    from s2g_jax.loaded_estimator import _fused_program, load_estimator

    kind, how = variant.split("_")
    kind, _, held = kind.partition("-held")
    if held:  # the fused kernel with this many chunks of slots held in registers
        from s2g_jax.geometry import refine_fused

        refine_fused.HELD_CHUNKS = int(held)
    est = load_estimator(asset_path(ESTIMATOR), refinement="exported")
    h = est.header
    if kind == "network":
        from s2g_jax._io import read_npz

        z = read_npz(asset_path(ESTIMATOR))
        run = jax.export.deserialize(bytearray(z["exported_network"].tobytes())).call
    elif kind == "exported":
        run = est._exported.call
    else:
        from s2g_jax._io import read_npz

        z = read_npz(asset_path(ESTIMATOR))
        net = jax.export.deserialize(bytearray(z["exported_network"].tobytes()))
        run = _fused_program(h, net, interpret=False)
    # one rendered observation (the refinement's work depends on what it sees)
    from s2g_jax.estimator import INPUT_NAMES
    from s2g_jax.sim.batches import simulated_observations

    with jax.default_device(jax.devices("cpu")[0]):  # made on the host: no GPU compile
        obs = simulated_observations(2, 0, num_segments=int(h["num_segments"]))
    dtypes = (np.float32, bool, np.float32, np.int32, bool)
    inputs = tuple(
        jnp.asarray(np.asarray(obs[k][:batch]).astype(dt))
        for k, dt in zip(INPUT_NAMES, dtypes, strict=True)
    )
    w = est._weights
    if how == "const":
        f, args = jax.jit(lambda *a: run(w, *a)), inputs
    else:
        f, args = jax.jit(run), (w, *inputs)
    t0 = time.perf_counter()
    traced = f.trace(*args)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    compiled = lowered.compile()
    t3 = time.perf_counter()
    jax.block_until_ready(compiled(*args))
    t4 = time.perf_counter()
    calls = []
    for _ in range(200):  # blocked calls on device-resident inputs
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        calls.append(time.perf_counter() - t)
    hlo = lowered.as_text()
    return {
        "trace_s": t1 - t0,
        "lower_s": t2 - t1,
        "compile_s": t3 - t2,
        "first_run_s": t4 - t3,
        "call_ms": 1e3 * float(np.median(calls)),
        "hlo_kchars": len(hlo) / 1000,
        "weights_mb": sum(np.asarray(a).nbytes for a in w) / 1e6,
        "backend": jax.default_backend(),
    }


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] != "--rows":
        print(json.dumps(one(sys.argv[1])))
        return
    import jax

    kinds = VARIANTS if jax.default_backend() == "gpu" else VARIANTS[:2]
    rows = [f"{k}_{h}" for k in kinds for h in ("const", "args")]
    rows += [f"{k}_const+nofold" for k in kinds]
    if len(sys.argv) > 2:
        rows = sys.argv[2].split(",")
    env0 = {k: v for k, v in os.environ.items() if not k.startswith("S2G_")}
    env0["S2G_NO_COMPILE_CACHE"] = "1"
    print(
        f"{'variant':<24}{'trace s':>9}{'lower s':>9}{'compile s':>11}{'1st run s':>11}"
        f"{'HLO kB':>9}{'call ms':>9}  ({jax.default_backend()})"
    )
    for row in rows:
        variant, _, flag = row.partition("+")
        env = dict(env0)
        if flag == "nofold":
            env["XLA_FLAGS"] = (
                env.get("XLA_FLAGS", "") + " --xla_disable_hlo_passes=constant_folding"
            ).strip()
        out = subprocess.run(
            [sys.executable, __file__, variant], env=env, capture_output=True, text=True
        )
        if out.returncode != 0:
            print(f"{row:<24} failed: {out.stderr.strip().splitlines()[-1][:100]}")
            continue
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(
            f"{row:<24}{r['trace_s']:9.2f}{r['lower_s']:9.2f}{r['compile_s']:11.2f}"
            f"{r['first_run_s']:11.2f}{r['hlo_kchars']:9.0f}{r['call_ms']:9.3f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
