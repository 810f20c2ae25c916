"""Dev probe (not shipped): an instrumented program-store call of the deployed estimator's packed program (time per step)."""
import tempfile, time
import jax, numpy as np
from s2g_jax import program_store as ps
from s2g_jax.assets import ESTIMATOR, asset_path
from s2g_jax.estimator import INPUT_NAMES, _pack_inputs, load_estimator
from s2g_jax.sim.batches import simulated_observations
DT = (np.float32, bool, np.float32, np.int32, bool)
ps.enable_program_store(tempfile.mkdtemp())
est = load_estimator(asset_path(ESTIMATOR))
obs = simulated_observations(2, 0, num_segments=int(est.header["num_segments"]))
args = [np.asarray(obs[k][:1]).astype(dt) for k, dt in zip(INPUT_NAMES, DT)]
buf = jax.device_put(_pack_inputs(args))
w, sp = est._weights, est._packed_call
jax.block_until_ready(sp(w, buf))
T = {k: [] for k in "flatten platform sig lookup call unflatten block total".split()}
def timed(args):
    t0 = time.perf_counter()
    leaves, tree = jax.tree.flatten(args); t1 = time.perf_counter()
    platform = ps._platform(leaves); t2 = time.perf_counter()
    sig = (tree, tuple(ps._signature(l) for l in leaves), platform, ()); t3 = time.perf_counter()
    call, out_tree = sp._programs.get(sig); t4 = time.perf_counter()
    out = call(*leaves); t5 = time.perf_counter()
    res = jax.tree.unflatten(out_tree, out); t6 = time.perf_counter()
    jax.block_until_ready(res); t7 = time.perf_counter()
    for k, a, b in zip(T, (t0, t1, t2, t3, t4, t5, t6, t0), (t1, t2, t3, t4, t5, t6, t7, t7)):
        T[k].append(b - a)
((call0, _),) = sp._programs.values()
leaves0 = jax.tree.leaves((w, buf))
D = []
S = []
for _ in range(300):
    timed((w, buf))
    t = time.perf_counter(); jax.block_until_ready(call0(*leaves0)); D.append(time.perf_counter() - t)
    t = time.perf_counter(); jax.block_until_ready(sp(w, buf)); S.append(time.perf_counter() - t)
for k, v in T.items(): print(f"{k:10s} {np.median(v)*1e3:.3f} ms")
print("direct", np.median(D)*1e3, "store", np.median(S)*1e3)
