"""The cloth's Gauss-Seidel distance pass in three memory layouts, timed in one run.

The pass (`s2g_jax.sim.cloth._distance_pass`) dominates a cloth step. This script
times it alone on the M shirt for several world counts, as one step's worth of
passes (``--passes``, the cloth's substeps) in a jitted loop:

- ``world-major``: plain `jax.vmap` over worlds, state (B, V, 3);
- ``vertex-major``: the library's form under vmap, state (V, B, 3), every colour
  updating all V rows through a gather of the colour's corrections;
- ``vertex-major scatter``: the same layout, each colour adding its corrections to
  the two ends of its constraints only (one scatter of unique rows per colour), so a
  colour touches its own vertices instead of all V.

(A Pallas kernel of the pass alone was timed here too; the whole step as one kernel,
`s2g_jax.sim.cloth_fused`, beat it and replaced it. `experiments/bench_sim.py` times
that one.)

It prints vertex-substeps/s per form and the largest difference of each form's
result from the library's (they differ by rounding only: a colour's constraints share
no vertex).

    python experiments/bench_cloth_pass.py --envs 1 64 1024 4096
"""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
from _timing import median_time, parse_config

from s2g_jax._xyz import dot3
from s2g_jax.sim import ClothParams, build_cloth, tshirt_mesh
from s2g_jax.sim import cloth as cloth_mod


@dataclasses.dataclass
class Config:
    envs: tuple[int, ...] = (1, 64)
    passes: int = 8  # one step's substeps
    repeats: int = 5
    size: str = "M"
    out: str = ""


def scatter_topology(model) -> tuple:
    """Per colour: the 2M vertex rows a colour writes (padding: distinct rows past
    the end, dropped) and its constraints' rest lengths, bend flags and validity."""
    idx, rest, bend, valid = (np.asarray(getattr(model, n)) for n in cloth_mod._TOPOLOGY[:4])
    nv = model.num_vertices
    m = valid.shape[1]
    pad = nv + np.arange(m)  # out of range and unique: scatter drops them
    i = np.where(valid, idx[..., 0], pad[None])
    j = np.where(valid, idx[..., 1], pad[None])
    rows = np.concatenate([i, j], axis=1).astype(np.int32)  # (C, 2M)
    return tuple(map(jnp.asarray, (rows, rest, bend, valid)))


def scatter_pass(topo, x, w, alpha, alpha_b):
    """The distance pass with x (V, B, 3), w (V, B) and alpha, alpha_b (B,), each
    colour scattering its corrections into its own rows."""

    def colour(x, c):
        rows, rest, bend, valid = c
        m = rest.shape[0]
        i, j = rows[:m], rows[m:]
        xi = x.at[i].get(mode="fill", fill_value=0.0)
        xj = x.at[j].get(mode="fill", fill_value=0.0)
        wi = w.at[i].get(mode="fill", fill_value=0.0)
        wj = w.at[j].get(mode="fill", fill_value=0.0)
        d = xi - xj
        dist = jnp.sqrt(dot3(d, d) + 1e-18)
        n = d / dist[..., None]
        a = jnp.where(bend[:, None], alpha_b, alpha)
        dl = -(dist - rest[:, None]) / (wi + wj + a + 1e-12)
        dl = jnp.where(valid[:, None], dl, 0.0)
        corr = dl[..., None] * n
        upd = jnp.concatenate([wi[..., None] * corr, -wj[..., None] * corr])
        return x.at[rows].add(upd, mode="drop", unique_indices=True), None

    return jax.lax.scan(colour, x, topo)[0]


def pass_loops(topo, stopo, w, a, ab, passes: int) -> dict:
    """Jitted ``x -> x`` running ``passes`` distance passes, per form, for w (B, V)."""
    a_b, ab_b = jnp.full(w.shape[:1], a), jnp.full(w.shape[:1], ab)
    world_major = jax.vmap(cloth_mod._distance_pass, (None, 0, 0, None, None))
    one_pass = {
        "world-major": lambda y: world_major(topo, y, w, a, ab),
        "vertex-major": lambda y: cloth_mod._distance_pass(topo, y, w.T, a_b, ab_b),
        "vertex-major scatter": lambda y: scatter_pass(stopo, y, w.T, a_b, ab_b),
    }
    return {
        k: jax.jit(lambda x, f=f: jax.lax.fori_loop(0, passes, lambda _, y: f(y), x))
        for k, f in one_pass.items()
    }


def main(cfg: Config) -> list[dict]:
    mesh = tshirt_mesh(cfg.size)
    model = build_cloth(mesh.flat, mesh.faces, layer_pairs=mesh.layer_pairs)
    params = ClothParams()
    nv = model.num_vertices
    h = 1 / 240 / cfg.passes
    a = jnp.float32(params.stretch_compliance / h**2)
    ab = jnp.float32(params.bend_compliance / h**2)
    topo = tuple(getattr(model, n) for n in cloth_mod._TOPOLOGY)
    stopo = scatter_topology(model)
    w1 = model.inv_mass
    flat = np.concatenate([np.asarray(mesh.flat), np.zeros((nv, 1))], 1)
    rows = []
    print(f"M shirt, {nv} vertices, {topo[0].shape[0]} colours, {cfg.passes} passes per call")
    print(f"{'worlds':>6} | {'form':<22} | {'vertex-substeps/s':>17} | {'max diff (m)':>12}")
    for b in cfg.envs:
        key = jax.random.PRNGKey(b)
        x = jnp.asarray(flat, jnp.float32)[None] + 0.01 * jax.random.normal(key, (b, nv, 3))
        w = jnp.broadcast_to(w1, (b, nv))

        forms = pass_loops(topo, stopo, w, a, ab, cfg.passes)
        inputs = {"world-major": x, "vertex-major": jnp.swapaxes(x, 0, 1)}
        inputs["vertex-major scatter"] = inputs["vertex-major"]
        ref = np.asarray(forms["vertex-major"](inputs["vertex-major"]))
        for name, f in forms.items():
            t = median_time(f, inputs[name], repeats=cfg.repeats)
            out = np.asarray(f(inputs[name]))
            if name == "world-major":
                out = np.swapaxes(out, 0, 1)
            diff = float(np.max(np.abs(out - ref)))
            rate = b * nv * cfg.passes / t
            rows.append(
                {"worlds": b, "form": name, "vertex_substeps_per_s": rate, "max_diff_m": diff}
            )
            print(f"{b:>6} | {name:<22} | {rate:>17.3g} | {diff:>12.2e}")
    print("device:", jax.devices()[0].device_kind)
    if cfg.out:
        with open(cfg.out, "w") as f:
            json.dump(rows, f, indent=2)
    return rows


if __name__ == "__main__":
    main(parse_config(Config, __doc__))
