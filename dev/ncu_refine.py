"""Dev (not shipped): one call of the one-kernel refinement at batch 1 on a rendered
observation, after a warm-up, for Nsight Compute (`dev/gpu_job.sh` step `ncu`)."""

import sys

import jax

sys.path.insert(0, "experiments")
from bench_geometry import KEYS, rendered_inputs

from s2g_jax.geometry.refine_fused import refine_skeletons_fused
from s2g_jax.skeleton import tshirt_skeleton

sk = tshirt_skeleton("M")
xr, obs = rendered_inputs(1, 0)
args = (xr, *[obs[k] for k in KEYS])
f = jax.jit(lambda *a: refine_skeletons_fused(a[0], sk.edges, *a[1:]).x)
for _ in range(3):  # compile, then the profiled launches (ncu picks by name and count)
    jax.block_until_ready(f(*args))
print("done")
