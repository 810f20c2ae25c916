"""Table I: the Seam-to-Graph network (Full) against its ablations (W/o S, W/o P),
trained on the same simulated data, evaluated on the held-out test split and on the
unseen-garment split (a larger size and long sleeves in another size).

The data set is generated first if ``--data`` holds none (resumable), then each
variant trains (resumable, in ``--out/<variant>``) on fresh randomized observations
of the training states, and all are evaluated on the same fixed test batches.

    python experiments/perception_ablation.py --data data/sim --train 20000 --steps 3000
    python experiments/perception_ablation.py --quick      # a tiny CPU run of the whole path
    python experiments/perception_ablation.py --sleeves long --variants full   # M/L long shirts
    python experiments/perception_ablation.py --mirror-prob 0.5   # left-right mirrored samples
    python experiments/perception_ablation.py --stored --segments 64   # the design's budget
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import jax
from _timing import parse_config  # experiments/_timing.py

from s2g_jax._io import write_atomic
from s2g_jax.compile_cache import enable_compilation_cache
from s2g_jax.estimator import export_estimator, vertex_errors
from s2g_jax.sim.batches import observation_batch_fn, stored_batch_fn
from s2g_jax.sim.dataset import Dataset, GenerateConfig, garments_by_split, generate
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
    segments: int = 128  # seam-segment budget of the observations, stored or fresh
    export: bool = True  # <out>/<variant>.s2g (network + refinement) per variant
    refine_iters: int = 50  # Eq. 13 iterations for the refined vertex error
    sleeves: str = "short"  # short: S/M/L short (unseen XL); long: M long (unseen L long)
    # Garments the data set holds: "both" (one set serves both models) or only --sleeves'
    data_sleeves: str = "both"
    mirror_prob: float = 0.0  # training augmentation, see s2g_jax.augment
    max_rotation: float = 0.0  # rad
    quick: bool = False


def _quick(cfg: Config) -> tuple[Config, GenerateConfig, dict]:
    """A minute-sized CPU run of the same path (coarse mesh, few steps)."""
    # shard k holds garment k % 4 of its split: long sleeves come in the 4th shard
    n = {"short": (8, 4, 4), "long": (16, 16, 8)}[cfg.sleeves]
    cfg = dataclasses.replace(cfg, train=n[0], test=n[1], unseen=n[2], shard_size=4, steps=6,
                              batch_size=4, eval_batches=1)  # fmt: skip
    gen = GenerateConfig(
        counts={"train": n[0], "test": n[1], "unseen": n[2]}, shard_size=4, spacing=0.08,
        free_steps=4, held_steps=4, move_steps=2, num_substeps=2, sleeves=cfg.data_sleeves,
        store_observations=cfg.stored, stored_segments=cfg.segments,
    )  # fmt: skip
    net = {"width": 32, "heads": 2, "transformer_layers": 1, "gat_layers": 1}
    return cfg, gen, net


def main(cfg: Config) -> dict:
    if cfg.sleeves not in ("short", "long"):
        raise SystemExit(f"--sleeves must be short or long, got {cfg.sleeves!r}")
    if cfg.segments < 1:
        raise SystemExit(f"--segments must be >= 1, got {cfg.segments}")
    if cfg.data_sleeves not in ("both", cfg.sleeves):
        raise SystemExit(f"--data-sleeves must be both or {cfg.sleeves}, got {cfg.data_sleeves!r}")
    if cfg.quick:
        cfg, gen, net = _quick(cfg)
        obs_kw = {"num_points": 256, "num_segments": 16, "scale": 0.2, "tile": 8}
    else:
        gen = GenerateConfig(
            counts={"train": cfg.train, "test": cfg.test, "unseen": cfg.unseen},
            shard_size=cfg.shard_size,
            spacing=cfg.spacing,
            store_observations=cfg.stored,
            sleeves=cfg.data_sleeves,
            stored_segments=cfg.segments,
        )
        net, obs_kw = {"width": cfg.width}, {"num_segments": cfg.segments}
    long_sleeve = cfg.sleeves == "long"
    _check_splits(gen, long_sleeve)  # before hours of generation, not after
    generate(gen, cfg.data)
    ds = Dataset(cfg.data)
    sk = tshirt_skeleton("M", long_sleeve=long_sleeve)
    obs_kw["num_vertices"] = sk.num_vertices  # the garments with this skeleton's sleeves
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
            "L_vtx": None, "L_edge": None, "MV2E": None,  # no network, no loss
            "vertex_median_mm": float(np.median(err) * 1000),
            "vertex_p95_mm": float(np.percentile(err, 95) * 1000),
        }  # fmt: skip
    os.makedirs(cfg.out, exist_ok=True)
    n_pts, n_seg = obs_kw.get("num_points", 2048), obs_kw["num_segments"]
    if cfg.stored:  # the stored observations' budget (also in --quick)
        n_seg = cfg.segments
    for name in cfg.variants.split(","):
        use_points, use_seams = VARIANTS[name]
        tcfg = TrainConfig(
            steps=cfg.steps, batch_size=cfg.batch_size, use_points=use_points,
            use_seams=use_seams, mirror_prob=cfg.mirror_prob, max_rotation=cfg.max_rotation,
            out_dir=os.path.join(cfg.out, name), **net,
        )  # fmt: skip
        write_run_config(tcfg, "M", n_pts, n_seg, cfg.data, long_sleeve)
        t0 = time.perf_counter()
        state, rows = train(tcfg, sk, src)
        seconds = time.perf_counter() - t0
        model = make_model(tcfg, sk)
        r = {split: evaluate(model, state.params, b) for split, b in fixed.items()}
        for split, b in fixed.items():  # raw and refined vertex errors (mm)
            r[split] |= vertex_errors(model, state.params, b, num_iters=cfg.refine_iters)
        r["train_samples_per_s"] = rows[-1]["samples_per_s"] if rows else None
        r["train_seconds"] = seconds  # this call's training wall time (a resumed run: less)
        r["final_train_loss"] = rows[-1]["loss"] if rows else None
        results[name] = r
        if cfg.export:
            export_estimator(
                os.path.join(cfg.out, f"{name}.s2g"), model, state.params, n_pts, n_seg,
                metadata={"run": json.load(open(os.path.join(tcfg.out_dir, "config.json"))),
                          "step": int(state.step)},
            )  # fmt: skip
        _write(cfg, results)
    dev = jax.devices()[0]
    print(f"device: {dev.platform} ({dev.device_kind}); {cfg.steps} steps x {cfg.batch_size}")
    for split in ("test", "unseen"):
        print(f"\n{split}: {'variant':8s} {'L_vtx':>9s} {'L_edge':>9s} {'MV2E':>9s} "
              f"{'vtx med mm':>11s} {'vtx p95 mm':>11s} {'refined med':>11s} "
              f"{'refined p95':>11s}")  # fmt: skip
        for name, r in results.items():
            m = r[split]
            cells = [float("nan") if m[k] is None else m[k] for k in ("L_vtx", "L_edge", "MV2E")]
            mm = [m["vertex_median_mm"], m["vertex_p95_mm"]]
            mm += [m.get("refined_median_mm", float("nan")), m.get("refined_p95_mm", float("nan"))]
            print(" " * (len(split) + 2) + f"{name:8s} " + " ".join(f"{c:9.5f}" for c in cells)
                  + " " + " ".join(f"{c:11.2f}" for c in mm))  # fmt: skip
    _write(cfg, results)
    return results


def _check_splits(gen: GenerateConfig, long_sleeve: bool) -> None:
    """Refuse a data set whose train, test or unseen shards hold no garment with the
    requested sleeves (shards rotate through a split's garments, so a split of fewer
    shards than garments misses some)."""
    have = garments_by_split(gen)
    for split in ("train", "test", "unseen"):
        got = sorted(g for g in have.get(split, ()) if g.endswith("-long") == long_sleeve)
        if not got:
            n = gen.counts.get(split, 0)
            raise SystemExit(
                f"the {split} split ({n} states in shards of {gen.shard_size}) holds no "
                f"{'long' if long_sleeve else 'short'}-sleeve garment: it has "
                f"{sorted(have.get(split, ())) or 'none'}. Use a --shard-size of at most "
                f"{max(1, n // len(gen.garments(split)))} so every garment gets a shard."
            )


def _write(cfg: Config, results: dict) -> None:
    """``<out>/table1.json``, rewritten (atomically) after every variant."""
    doc = {"config": dataclasses.asdict(cfg), "results": results}
    write_atomic(os.path.join(cfg.out, "table1.json"), json.dumps(doc, indent=1).encode())


if __name__ == "__main__":
    enable_compilation_cache()  # a rerun of the same rows skips compiling
    main(parse_config(Config, __doc__))
