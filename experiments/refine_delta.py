"""How the refinement's Omega radius (``RefineParams.delta``) changes the vertex error
of the shipped estimators, on freshly simulated held-out states.

Each estimator's raw skeleton (the network alone, from the artifact) is refined again
in process at every delta, with the other settings at their defaults; the artifact's
own refined output is reported too, so its built-in delta is checked against the table.

    python experiments/refine_delta.py --data /tmp/val8 --states 240 --seed 8
    python experiments/refine_delta.py --data /tmp/vallong --states 120 --seed 9 \\
        --sleeves long --estimators ../s2g_jax/assets/tshirt_long_full.s2g

The states come from the "test" split's garments (S and M short, or M long), made by
`s2g_jax.sim.dataset.generate` with a seed of their own (not the seed of any
training set), so they are held out from training and from whoever picked delta.
On 2 CPU cores a state takes about 1.5 s to simulate and observe.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
from _timing import parse_config  # experiments/_timing.py

from s2g_jax.estimator import INPUT_NAMES, load_estimator
from s2g_jax.geometry import RefineParams, refine_skeleton
from s2g_jax.sim.dataset import Dataset, GenerateConfig, generate
from s2g_jax.skeleton import tshirt_skeleton


@dataclasses.dataclass
class Config:
    data: str = "data/refine_delta"
    states: int = 240
    seed: int = 8
    sleeves: str = "short"  # short: S and M short; long: M long
    estimators: str = "../s2g_jax/assets/tshirt_short_full.s2g"  # comma-separated
    deltas: str = "0.02,0.015,0.01,0.0075,0.005"  # m, comma-separated
    num_iters: int = 50
    batch: int = 40


def held_out_states(cfg: Config, num_segments: int) -> tuple[dict, np.ndarray]:
    """Observations (stacked, ``num_segments`` segment slots) and true skeletons
    (N, V, 3) of the held-out states."""
    gen = GenerateConfig(counts={"test": cfg.states}, shard_size=max(cfg.states // 2, 1),
                         seed=cfg.seed, store_observations=True, sleeves=cfg.sleeves,
                         stored_segments=num_segments)  # fmt: skip
    generate(gen, cfg.data)  # resumes: finished shards are kept
    groups = Dataset(cfg.data).load_split("test").values()
    obs = {k: np.concatenate([g[k] for g in groups]) for k in INPUT_NAMES}
    return obs, np.concatenate([g["skeleton"] for g in groups])


def main(cfg: Config) -> list[dict]:
    paths = cfg.estimators.split(",")
    budgets = {int(load_estimator(p).header["num_segments"]) for p in paths}
    if len(budgets) > 1:  # one stored observation per state, at one budget
        raise SystemExit(f"the estimators have different seam-segment budgets {sorted(budgets)}; "
                         "run them separately (with another --data)")  # fmt: skip
    obs, truth = held_out_states(cfg, budgets.pop())
    sk = tshirt_skeleton("M", long_sleeve=cfg.sleeves == "long")
    refine = jax.jit(jax.vmap(
        lambda x, p, pm, s, sm, prm: refine_skeleton(x, sk.edges, p, pm, s, sm, prm,
                                                     num_iters=cfg.num_iters).x,
        (0, 0, 0, 0, 0, None),
    ))  # fmt: skip
    rows = []
    for path in paths:
        est = load_estimator(path)
        outs = [est(*[obs[k][i : i + cfg.batch] for k in INPUT_NAMES])
                for i in range(0, len(truth), cfg.batch)]  # fmt: skip
        raw = np.concatenate([o["x_raw"] for o in outs])
        name = path.rsplit("/", 1)[-1]
        rows.append({"estimator": name, "stage": "raw", **_row(raw, truth)})
        built_in = est.header.get("refine", {}).get("delta", float("nan"))
        art = np.concatenate([o["x"] for o in outs])
        rows.append({"estimator": name, "stage": f"artifact (delta {built_in:g})",
                     **_row(art, truth)})  # fmt: skip
        for d in (float(v) for v in cfg.deltas.split(",")):
            x = refine(raw, obs["points"], obs["point_mask"], obs["segments"],
                       obs["segment_mask"], RefineParams(delta=d))  # fmt: skip
            rows.append({"estimator": name, "stage": f"refined, delta {d:g}", **_row(x, truth)})
    print(f"{len(truth)} held-out states ({cfg.sleeves} sleeves, seed {cfg.seed}); "
          f"vertex error in mm")  # fmt: skip
    print(f"{'estimator':28s} {'stage':24s} {'median':>8s} {'p95':>8s}")
    for r in rows:
        print(f"{r['estimator']:28s} {r['stage']:24s} {r['median_mm']:8.2f} {r['p95_mm']:8.2f}")
    return rows


def _row(x, truth) -> dict:
    """Median and 95th percentile of the vertex error (mm)."""
    e = 1000 * np.linalg.norm(np.asarray(x) - truth, axis=-1)
    return {"median_mm": float(np.median(e)), "p95_mm": float(np.percentile(e, 95))}


if __name__ == "__main__":
    main(parse_config(Config, __doc__))
