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
    python experiments/input_ablation.py --sleeves long --settings training   # M long

Each artifact is observed with the segment budget it was exported with, so models
trained with another budget (`perception_ablation.py --segments`) can be
compared on the same states.
"""

from __future__ import annotations

import dataclasses
import functools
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
from s2g_jax.skeleton import tshirt_skeleton
from s2g_jax.train import table1_losses


@dataclasses.dataclass
class Config:
    data: str = "data/input_ablation"
    states: int = 120
    seed: int = 8
    estimators: str = ""  # comma-separated artifacts; "": the three of --sleeves
    labels: str = "Full,W/o S,W/o P"
    settings: str = "training,clean seams,clean depth,clean"  # comma-separated subset
    sleeves: str = "short"  # short: the test split's S/M short shirts; long: M long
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


def make_observer(ds: Dataset, batch: int, num_vertices: int = 46):
    """``observe(rand, seed, num_segments) -> (obs, truth)``: fast-path observations
    (2048 points, ``num_segments`` seam segments) of every test state, in order, and
    their true skeletons. The states are loaded once and the program compiled once per
    segment budget; ``rand`` is traced, so the four settings share it."""
    arrays, geometry, _ = stack_split(ds, "test", num_vertices=num_vertices)
    data = {k: jnp.asarray(arrays[k]) for k in ("x", "tools", "garment")}
    rig, base = make_rig(scale=0.5), cell_solids()

    @functools.partial(jax.jit, static_argnums=5)
    def one_batch(rand, keys, x, tools, garment, num_segments):
        geo = jax.tree_util.tree_map(lambda a: a[garment], geometry)
        return jax.vmap(
            lambda k, xi, ti, gi: fast_observation(
                k, rig, xi, gi, gripper_solids(base, ti), rand, 2048, num_segments, 3
            )
        )(keys, x, tools, geo)

    n = len(arrays["x"])

    def observe(rand: Randomization, seed: int, num_segments: int) -> tuple[dict, np.ndarray]:
        keys = jax.random.split(jax.random.PRNGKey(seed), n)
        parts = []
        for i in range(0, n, batch):
            s = slice(i, i + batch)
            o = one_batch(rand, keys[s], data["x"][s], data["tools"][s], data["garment"][s],
                          num_segments)  # fmt: skip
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


def raw_losses(x_raw: np.ndarray, truth: np.ndarray, edges, obs: dict) -> dict:
    """Table I's losses (means over states, `table1_losses`) and the raw vertex error
    (median / p95, mm) of the network's raw predictions (N, V, 3)."""
    edges = jnp.asarray(np.asarray(edges, np.int32))
    keys = ("points", "point_mask", "segments", "segment_mask")
    vtx, edge, mv2e = jax.vmap(lambda x, g, *o: table1_losses(x, g, edges, *o))(
        jnp.asarray(x_raw), jnp.asarray(truth), *[jnp.asarray(obs[k]) for k in keys]
    )
    e = 1000 * np.linalg.norm(x_raw - truth, axis=-1)
    out = {"L_vtx": vtx, "L_edge": edge, "MV2E": mv2e}
    out = {k: float(np.mean(v)) for k, v in out.items()}
    return out | {"raw_median_mm": float(np.median(e)), "raw_p95_mm": float(np.percentile(e, 95))}


def main(cfg: Config) -> dict:
    wanted = cfg.settings.split(",")
    if unknown := sorted(set(wanted) - set(settings())):
        raise SystemExit(f"unknown --settings {unknown}; choose from {list(settings())}")
    os.makedirs(cfg.out, exist_ok=True)
    if cfg.sleeves not in ("short", "long"):
        raise SystemExit(f"--sleeves must be short or long, got {cfg.sleeves!r}")
    gen = GenerateConfig(counts={"test": cfg.states}, shard_size=max(cfg.states // 2, 1),
                         seed=cfg.seed, sleeves=cfg.sleeves)  # fmt: skip
    generate(gen, cfg.data)  # resumes: finished shards are kept
    ds = Dataset(cfg.data)
    paths = cfg.estimators or ",".join(
        f"{d}/tshirt_{cfg.sleeves}_{v}.s2g"
        for d, v in (("../s2g_jax/assets", "full"), ("models", "wo_s"), ("models", "wo_p"))
    )
    models = dict(zip(cfg.labels.split(","), paths.split(","), strict=True))
    ests = {name: load_estimator(path) for name, path in models.items()}
    n_v = {int(e.header["num_vertices"]) for e in ests.values()}
    if n_v != {tshirt_skeleton("M", long_sleeve=cfg.sleeves == "long").num_vertices}:
        raise SystemExit(f"the estimators' skeletons ({sorted(n_v)} vertices) do not fit "
                         f"--sleeves {cfg.sleeves}")  # fmt: skip
    observe = make_observer(ds, cfg.batch, n_v.pop())
    chosen = {k: v for k, v in settings().items() if k in wanted}
    table: dict = {}
    split: dict = {}
    raw: dict = {}
    for j, (setting, rand) in enumerate(settings().items()):
        if setting not in chosen:
            continue
        # each model sees the segment budget it was exported with
        for budget in sorted({int(e.header["num_segments"]) for e in ests.values()}):
            obs, truth = observe(rand, cfg.seed + 100 + j, budget)
            info = {"segments": float(obs["segment_mask"].sum(1).mean()),
                    "points": float(obs["point_mask"].sum(1).mean()), "budget": budget}  # fmt: skip
            for name, est in ests.items():
                if int(est.header["num_segments"]) != budget:
                    continue
                outs = [est(*[obs[k][i : i + cfg.batch] for k in INPUT_NAMES])
                        for i in range(0, len(truth), cfg.batch)]  # fmt: skip
                x = np.concatenate([o["x"] for o in outs])
                e = 1000 * np.linalg.norm(x - truth, axis=-1)
                table[f"{setting}/{name}"] = {
                    "median_mm": float(np.median(e)), "p95_mm": float(np.percentile(e, 95)),
                    **info,
                }  # fmt: skip
                if setting == "training":
                    x_raw = np.concatenate([o["x_raw"] for o in outs])
                    raw[name] = raw_losses(x_raw, truth, est.header["edges"], obs)
                    near = seam_near(obs, truth, cfg.near_mm / 1000)
                    split[name] = {
                        "near_share": float(near.mean()),
                        "near_median_mm": float(np.median(e[near])),
                        "far_median_mm": float(np.median(e[~near])),
                    }
    n = len(truth)
    names = list(ests)
    print(f"{n} held-out states (seed {cfg.seed}); refined vertex error, median / p95 (mm)")
    print("segments per observation (budget: mean held): " + ", ".join(
        f"{m} {table[f'{st}/{m}']['budget']}: {table[f'{st}/{m}']['segments']:.1f}"
        for st in list(chosen)[:1] for m in names))  # fmt: skip
    print(f"{'setting':12s} {'points':>7s}  " + "  ".join(f"{m:>13s}" for m in names))
    for setting in chosen:
        rows = [table[f"{setting}/{m}"] for m in names]
        cells = "  ".join(f"{r['median_mm']:5.2f} / {r['p95_mm']:5.1f}" for r in rows)
        print(f"{setting:12s} {rows[0]['points']:7.0f}  {cells}")
    print(f"training setting: vertices with a seam segment within {cfg.near_mm:g} mm "
          f"(share) against the rest, median error (mm)")  # fmt: skip
    for name, r in split.items():
        print(f"{name:8s} near {r['near_share']:5.1%}: {r['near_median_mm']:6.2f}   "
              f"far: {r['far_median_mm']:6.2f}")  # fmt: skip
    print("training setting, raw network output: L_vtx, L_edge, MV2E (normalised units), "
          "raw vertex error median / p95 (mm)")  # fmt: skip
    for name, r in raw.items():
        print(f"{name:8s} {r['L_vtx']:.5f} {r['L_edge']:.5f} {r['MV2E']:.5f}  "
              f"{r['raw_median_mm']:5.2f} / {r['raw_p95_mm']:5.1f}")  # fmt: skip
    out = {"config": dataclasses.asdict(cfg), "states": n, "table": table, "by_seam": split,
           "raw": raw}  # fmt: skip
    with open(os.path.join(cfg.out, "input_ablation.json"), "w") as f:
        json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    main(parse_config(Config, __doc__))
