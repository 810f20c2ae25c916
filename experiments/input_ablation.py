"""Why W/o P ends last in Table I here: the three shipped models under cleaner inputs.

The paper's Table I has W/o S (points only) worst; here W/o P (seams only) is. This
script asks whether that is the seams' quality. Held-out dressed states (the "test"
split's short-sleeve garments, a seed no training set used) are observed by the fast
path under four settings of the domain randomization the models were trained with:

- ``training``: `Randomization()` as in training (crops, occluders, depth noise and
  holes, calibration error, 10 % of seam segments dropped, 2 mm endpoint jitter,
  5 % category flips);
- ``clean seams``: the same, with no segment drop, jitter or flips;
- ``clean depth``: the seam knobs as in training, no crops, occluders or sensor error;
- ``clean``: every knob off (`no_randomization`).

Each model (exported artifacts: network + Eq. 13 refinement) is run on every setting,
and the vertex error against the true skeleton is reported (median / p95, mm), with the
mean number of seam segments and points the observations hold. A second table splits
the error of each vertex by whether the observation has seam evidence near it (a
segment within ``near_mm`` of the true vertex), in the ``training`` setting.

    python experiments/input_ablation.py --states 120 --out outputs/input_ablation
"""

from __future__ import annotations

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
from _timing import parse_config  # experiments/_timing.py

from s2g_jax.estimator import INPUT_NAMES, load_estimator
from s2g_jax.geometry.distance import point_segment_sq_distance
from s2g_jax.sim.batches import stack_split
from s2g_jax.sim.cameras import make_rig
from s2g_jax.sim.dataset import Dataset, GenerateConfig, generate
from s2g_jax.sim.observation import Randomization, fast_observation, no_randomization
from s2g_jax.sim.render import cell_solids, gripper_solids


@dataclasses.dataclass
class Config:
    data: str = "data/input_ablation"
    states: int = 120
    seed: int = 8
    estimators: str = (
        "../s2g_jax/assets/tshirt_short_full.s2g,models/tshirt_short_wo_s.s2g,"
        "models/tshirt_short_wo_p.s2g"
    )
    labels: str = "Full,W/o S,W/o P"
    batch: int = 40
    near_mm: float = 20.0
    out: str = "outputs/input_ablation"


def settings() -> dict[str, Randomization]:
    """The four randomization settings (see the module docstring)."""
    train, off = Randomization(), no_randomization()
    seams_off = {"segment_drop": 0.0, "endpoint_jitter": 0.0, "label_flip": 0.0}
    depth_off = {"clip_prob": 0.0, "occluder_prob": 0.0, "sensor": off.sensor}
    return {
        "training": train,
        "clean seams": train.replace(**seams_off),
        "clean depth": train.replace(**depth_off),
        "clean": off,
    }


def make_observer(ds: Dataset, batch: int):
    """``observe(rand, seed) -> (obs, truth)``: fast-path observations (2048 points,
    64 segments) of every test state, in order, and their true skeletons. The states
    are loaded and the program compiled once; ``rand`` is traced, so the four settings
    share it."""
    arrays, geometry, _ = stack_split(ds, "test", num_vertices=46)
    data = {k: jnp.asarray(arrays[k]) for k in ("x", "tools", "garment")}
    rig, base = make_rig(scale=0.5), cell_solids()

    @jax.jit
    def one_batch(rand, keys, x, tools, garment):
        geo = jax.tree_util.tree_map(lambda a: a[garment], geometry)
        return jax.vmap(
            lambda k, xi, ti, gi: fast_observation(
                k, rig, xi, gi, gripper_solids(base, ti), rand, 2048, 64, 3
            )
        )(keys, x, tools, geo)

    n = len(arrays["x"])

    def observe(rand: Randomization, seed: int) -> tuple[dict, np.ndarray]:
        keys = jax.random.split(jax.random.PRNGKey(seed), n)
        parts = []
        for i in range(0, n, batch):
            s = slice(i, i + batch)
            o = one_batch(rand, keys[s], data["x"][s], data["tools"][s], data["garment"][s])
            parts.append({k: np.asarray(o[k]) for k in INPUT_NAMES})
        return {k: np.concatenate([p[k] for p in parts]) for k in INPUT_NAMES}, arrays["skeleton"]

    return observe


def seam_near(obs: dict, truth: np.ndarray, radius: float) -> np.ndarray:
    """(N, V) bool: some unmasked seam segment passes within ``radius`` m of the true
    vertex."""
    seg, sm = jnp.asarray(obs["segments"]), jnp.asarray(obs["segment_mask"])
    d2 = jax.vmap(lambda x, s: point_segment_sq_distance(x[:, None], s[None, :, 0], s[None, :, 1]))(
        jnp.asarray(truth), seg
    )  # (N, V, S)
    return np.asarray(jnp.any((d2 < radius**2) & sm[:, None, :], -1))


def main(cfg: Config) -> dict:
    os.makedirs(cfg.out, exist_ok=True)
    gen = GenerateConfig(counts={"test": cfg.states}, shard_size=max(cfg.states // 2, 1),
                         seed=cfg.seed, sleeves="short")  # fmt: skip
    generate(gen, cfg.data)  # resumes: finished shards are kept
    ds = Dataset(cfg.data)
    models = dict(zip(cfg.labels.split(","), cfg.estimators.split(","), strict=True))
    ests = {name: load_estimator(path) for name, path in models.items()}
    observe = make_observer(ds, cfg.batch)
    table: dict = {}
    split: dict = {}
    for j, (setting, rand) in enumerate(settings().items()):
        obs, truth = observe(rand, cfg.seed + 100 + j)
        info = {"segments": float(obs["segment_mask"].sum(1).mean()),
                "points": float(obs["point_mask"].sum(1).mean())}  # fmt: skip
        for name, est in ests.items():
            outs = [est(*[obs[k][i : i + cfg.batch] for k in INPUT_NAMES])
                    for i in range(0, len(truth), cfg.batch)]  # fmt: skip
            x = np.concatenate([o["x"] for o in outs])
            e = 1000 * np.linalg.norm(x - truth, axis=-1)
            table[f"{setting}/{name}"] = {
                "median_mm": float(np.median(e)), "p95_mm": float(np.percentile(e, 95)), **info,
            }  # fmt: skip
            if setting == "training":
                near = seam_near(obs, truth, cfg.near_mm / 1000)
                split[name] = {
                    "near_share": float(near.mean()),
                    "near_median_mm": float(np.median(e[near])),
                    "far_median_mm": float(np.median(e[~near])),
                }
    n = len(truth)
    names = list(ests)
    print(f"{n} held-out states (seed {cfg.seed}); refined vertex error, median / p95 (mm)")
    print(
        f"{'setting':12s} {'segments':>8s} {'points':>7s}  " + "  ".join(f"{m:>13s}" for m in names)
    )
    for setting in settings():
        rows = [table[f"{setting}/{m}"] for m in names]
        r0 = rows[0]
        cells = "  ".join(f"{r['median_mm']:5.2f} / {r['p95_mm']:5.1f}" for r in rows)
        print(f"{setting:12s} {r0['segments']:8.1f} {r0['points']:7.0f}  {cells}")
    print(f"training setting: vertices with a seam segment within {cfg.near_mm:g} mm "
          f"(share) against the rest, median error (mm)")  # fmt: skip
    for name, r in split.items():
        print(f"{name:8s} near {r['near_share']:5.1%}: {r['near_median_mm']:6.2f}   "
              f"far: {r['far_median_mm']:6.2f}")  # fmt: skip
    out = {"config": dataclasses.asdict(cfg), "states": n, "table": table, "by_seam": split}
    with open(os.path.join(cfg.out, "input_ablation.json"), "w") as f:
        json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    main(parse_config(Config, __doc__))
