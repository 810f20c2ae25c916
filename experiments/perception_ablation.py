"""Table I: the Seam-to-Graph network (Full) against its ablations (W/o S, W/o P),
trained on the same simulated data, evaluated on the held-out test split and on the
unseen-garment split (a larger size and long sleeves in another size).

The data set is generated first if ``--data`` holds none (resumable), then each
variant trains (resumable, in ``--out/<variant>``) on fresh randomized observations
of the training states, and all are evaluated on the same fixed test batches.

    python experiments/perception_ablation.py --data data/sim --train 20000 --steps 3000
    python experiments/perception_ablation.py --quick      # a tiny CPU run of the whole path
"""

from __future__ import annotations

import dataclasses
import json
import os

import jax
from _timing import parse_config  # experiments/_timing.py

from s2g_jax.sim.batches import observation_batch_fn, stored_batch_fn
from s2g_jax.sim.dataset import Dataset, GenerateConfig, generate
from s2g_jax.skeleton import tshirt_skeleton
from s2g_jax.train import TrainConfig, evaluate, make_model, train, write_run_config

VARIANTS = {"full": (True, True), "wo_s": (True, False), "wo_p": (False, True)}


@dataclasses.dataclass
class Config:
    data: str = "data/sim"
    out: str = "outputs/perception"
    train: int = 20000
    test: int = 2000
    unseen: int = 1000
    shard_size: int = 500
    steps: int = 3000
    batch_size: int = 128
    eval_batches: int = 8
    variants: str = "full,wo_s,wo_p"
    spacing: float = 0.03
    width: int = 128
    stored: bool = False
    quick: bool = False


def _quick(cfg: Config) -> tuple[Config, GenerateConfig, dict]:
    """A minute-sized CPU run of the same path (coarse mesh, few steps)."""
    cfg = dataclasses.replace(cfg, train=8, test=4, unseen=4, shard_size=4, steps=6,
                              batch_size=4, eval_batches=1)  # fmt: skip
    gen = GenerateConfig(
        counts={"train": 8, "test": 4, "unseen": 4}, shard_size=4, spacing=0.08,
        free_steps=4, held_steps=4, move_steps=2, num_substeps=2,
    )  # fmt: skip
    net = {"width": 32, "heads": 2, "transformer_layers": 1, "gat_layers": 1}
    return cfg, gen, net


def main(cfg: Config) -> dict:
    if cfg.quick:
        cfg, gen, net = _quick(cfg)
        obs_kw = {"num_points": 256, "num_segments": 16, "scale": 0.2, "tile": 8}
    else:
        gen = GenerateConfig(
            counts={"train": cfg.train, "test": cfg.test, "unseen": cfg.unseen},
            shard_size=cfg.shard_size,
            spacing=cfg.spacing,
            store_observations=cfg.stored,
        )
        net, obs_kw = {"width": cfg.width}, {}
    generate(gen, cfg.data)
    ds = Dataset(cfg.data)
    sk = tshirt_skeleton("M")
    obs_kw["num_vertices"] = sk.num_vertices  # short-sleeve garments (long ones: own template)
    if cfg.stored:  # one stored observation per state (faster on a CPU)
        nv = sk.num_vertices
        src = stored_batch_fn(ds, "train", cfg.batch_size, nv)
        evals = {s: stored_batch_fn(ds, s, cfg.batch_size, nv) for s in ("test", "unseen")}
    else:  # fresh randomized observations of the stored states
        src = observation_batch_fn(ds, "train", cfg.batch_size, **obs_kw)
        evals = {
            split: observation_batch_fn(ds, split, cfg.batch_size, **obs_kw)
            for split in ("test", "unseen")
        }
    fixed = {
        split: [fn(jax.random.PRNGKey(10_000 + i)) for i in range(cfg.eval_batches)]
        for split, fn in evals.items()
    }
    # baseline: the template itself as the prediction
    import numpy as np

    results = {}
    for split, bs in fixed.items():
        err = np.concatenate(
            [np.linalg.norm(np.asarray(b["x_gt"]) - np.asarray(sk.template), axis=-1) for b in bs]
        )
        results.setdefault("template", {})[split] = {
            "L_vtx": float("nan"), "L_edge": float("nan"), "MV2E": float("nan"),
            "vertex_median_mm": float(np.median(err) * 1000),
            "vertex_p95_mm": float(np.percentile(err, 95) * 1000),
        }  # fmt: skip
    for name in cfg.variants.split(","):
        use_points, use_seams = VARIANTS[name]
        tcfg = TrainConfig(
            steps=cfg.steps, batch_size=cfg.batch_size, use_points=use_points,
            use_seams=use_seams, out_dir=os.path.join(cfg.out, name), **net,
        )  # fmt: skip
        # Observation sizes: those of the stored / fast observations (2048 points, 64 seams).
        n_pts, n_seg = obs_kw.get("num_points", 2048), obs_kw.get("num_segments", 64)
        write_run_config(tcfg, "M", n_pts, n_seg, cfg.data)
        state, rows = train(tcfg, sk, src)
        model = make_model(tcfg, sk)
        results[name] = {split: evaluate(model, state.params, b) for split, b in fixed.items()}
        results[name]["train_samples_per_s"] = rows[-1]["samples_per_s"] if rows else None
    dev = jax.devices()[0]
    print(f"device: {dev.platform} ({dev.device_kind}); {cfg.steps} steps x {cfg.batch_size}")
    for split in ("test", "unseen"):
        print(f"\n{split}: {'variant':8s} {'L_vtx':>9s} {'L_edge':>9s} {'MV2E':>9s} "
              f"{'vtx med mm':>11s} {'vtx p95 mm':>11s}")  # fmt: skip
        for name, r in results.items():
            m = r[split]
            cells = [m["L_vtx"], m["L_edge"], m["MV2E"]]
            mm = [m["vertex_median_mm"], m["vertex_p95_mm"]]
            print(" " * (len(split) + 2) + f"{name:8s} " + " ".join(f"{c:9.5f}" for c in cells)
                  + " " + " ".join(f"{c:11.2f}" for c in mm))  # fmt: skip
    os.makedirs(cfg.out, exist_ok=True)
    with open(os.path.join(cfg.out, "table1.json"), "w") as f:
        json.dump({"config": dataclasses.asdict(cfg), "results": results}, f, indent=1)
    return results


if __name__ == "__main__":
    main(parse_config(Config, __doc__))
