"""Temporal repeatability of the estimator (the paper's Fig. 6 metrics) on a static
simulated garment: F frames of one dressed shirt, each with fresh depth noise and
holes, seam-detector jitter and dropped segments (the calibration stays fixed, as
in a real recording). Reports per-frame vertex RMSE to the mean skeleton, the
rotation and translation of the 3D Kabsch motion to the mean skeleton, the mean
seam-endpoint-to-skeleton distance, and the error against the true skeleton, for
the raw network output and after the Eq. 13 refinement, for one or more exported
estimators (e.g. Full, W/o S, W/o P). Writes ``repeatability.json`` and boxplots.

    python experiments/repeatability.py --frames 100 --out outputs/repeatability
    python experiments/repeatability.py --estimators full.s2g,wo_s.s2g,wo_p.s2g \
        --labels Full,W/o-S,W/o-P
    python experiments/repeatability.py --long-sleeve   # the M long shirt and model
"""

from __future__ import annotations

import dataclasses
import json
import os

import jax
import numpy as np
from _timing import parse_config  # experiments/_timing.py

from s2g_jax.assets import estimator_asset
from s2g_jax.compile_cache import enable_compilation_cache
from s2g_jax.estimator import INPUT_NAMES, load_estimator
from s2g_jax.geometry import mean_seam_distance
from s2g_jax.sim import ClothParams, build_cloth, dress, grasp_vertices
from s2g_jax.sim.cameras import SensorModel, make_rig
from s2g_jax.sim.observation import Randomization, fast_observation
from s2g_jax.sim.render import cell_solids, garment_geometry, gripper_solids
from s2g_jax.sim.tshirt_mesh import tshirt_mesh
from s2g_jax.skeleton import tshirt_skeleton
from s2g_jax.stats import temporal_drift

METRICS = ("vertex_rmse_to_mean_mm", "rotation_drift_mrad", "translation_drift_mm",
           "seam_to_skeleton_mm")  # fmt: skip


@dataclasses.dataclass
class Config:
    estimators: str = ""  # comma-separated artifacts; empty: the shipped Full model
    long_sleeve: bool = False  # the long-sleeve shirt (its estimators: 50 vertices)
    labels: str = ""  # comma-separated names for them (default: file names)
    size: str = "M"
    frames: int = 100
    seed: int = 0
    spacing: float = 0.03
    out: str = "outputs/repeatability"


def _stats(v, scale: float) -> dict:
    v = np.asarray(v) * scale
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)),
            "max": float(np.max(v))}  # fmt: skip


def seam_to_skeleton(x: np.ndarray, edges, segments, segment_mask) -> np.ndarray:
    """(F,) mean distance (m) of each frame's valid seam endpoints to its skeleton
    x (F, V, 3); 0 for a frame without seams."""
    f = jax.jit(jax.vmap(lambda xf, seg, m: mean_seam_distance(seg, m, xf, edges)))
    return np.asarray(f(x, segments, segment_mask))


def metrics(x: np.ndarray, truth: np.ndarray, edges, obs: dict) -> dict:
    """The repeatability metrics of estimates x (F, V, 3) of one static shirt."""
    drift = temporal_drift(x)
    seam = seam_to_skeleton(x, edges, obs["segments"], obs["segment_mask"])
    err = np.linalg.norm(x - truth, axis=-1)
    return {
        "per_frame": {
            "vertex_rmse_to_mean_mm": (drift["vertex_rmse"] * 1000).tolist(),
            "rotation_drift_mrad": (drift["rotation"] * 1000).tolist(),
            "translation_drift_mm": (drift["translation"] * 1000).tolist(),
            "seam_to_skeleton_mm": (seam * 1000).tolist(),
        },
        "vertex_rmse_to_mean_mm": _stats(drift["vertex_rmse"], 1000),
        "rotation_drift_mrad": _stats(drift["rotation"], 1000),
        "translation_drift_mm": _stats(drift["translation"], 1000),
        "seam_to_skeleton_mm": _stats(seam, 1000),
        "error_vs_truth_median_mm": float(np.median(err) * 1000),
        "mean_skeleton_error_median_mm": float(
            np.median(np.linalg.norm(x.mean(0) - truth, axis=-1)) * 1000
        ),
    }


def main(cfg: Config) -> dict:
    paths = [p for p in cfg.estimators.split(",") if p] or [estimator_asset(cfg.long_sleeve)]
    labels = [n for n in cfg.labels.split(",") if n] or [
        os.path.splitext(os.path.basename(p))[0] for p in paths
    ]
    if len(labels) != len(paths):
        raise SystemExit(f"{len(paths)} estimators but {len(labels)} labels")
    ests = [load_estimator(p) for p in paths]
    sk = tshirt_skeleton(cfg.size, long_sleeve=cfg.long_sleeve)
    for p, est in zip(paths, ests, strict=True):
        if est.header["num_vertices"] != sk.num_vertices:
            sleeves = "long" if cfg.long_sleeve else "short"
            raise SystemExit(
                f"{p}: a {est.header['num_vertices']}-vertex estimator, but the {sleeves}-"
                f"sleeve skeleton has {sk.num_vertices} (--long-sleeve picks the shirt)"
            )
    mesh = tshirt_mesh(cfg.size, cfg.long_sleeve, spacing=cfg.spacing)
    edges = sk.edges
    model = build_cloth(mesh.flat, mesh.faces, layer_pairs=mesh.layer_pairs)
    offset = np.array([0.015, 0.01, 0.03], np.float32)
    state, _, tool = jax.jit(
        lambda o: dress(model, ClothParams(), mesh, grasp_vertices(mesh, 0.0), o)
    )(offset)
    geo = garment_geometry(mesh)
    # Per-frame noise only: no crops, occluders or label flips; fixed calibration.
    rand = Randomization(
        clip_prob=0.0, occluder_prob=0.0, label_flip=0.0,
        sensor=SensorModel(5e-4, 0.004, 0.01, 0.0, 0.0),
    )  # fmt: skip
    rig, solids = make_rig(scale=0.5), gripper_solids(cell_solids(), tool)
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), cfg.frames)
    truth = np.asarray(state.x)[mesh.skeleton_ids]
    report: dict = {"frames": cfg.frames, "long_sleeve": cfg.long_sleeve, "rows": {}}
    for label, est in zip(labels, ests, strict=True):
        h = est.header
        observe = jax.jit(jax.vmap(
            lambda k, h=h: fast_observation(k, rig, state.x, geo, solids, rand,
                                            h["num_points"], h["num_segments"], 3)
        ))  # fmt: skip
        obs = {k: np.asarray(v) for k, v in observe(keys).items()}  # same frames for each
        out = est(*[obs[k] for k in INPUT_NAMES])
        for stage, x in (("raw", out["x_raw"]), ("refined", out["x"])):
            row = metrics(np.asarray(x), truth, edges, obs)
            row["estimator_sha256"] = est.sha256[:16]
            row["valid_share"] = float(np.mean(out["valid"]))
            report["rows"][f"{label}/{stage}"] = row
    print(f"\nrepeatability over {cfg.frames} frames of one static shirt (median / p95)")
    heads = ("vertex RMSE to mean", "rotation drift", "translation drift", "seam to skeleton")
    print(f"{'estimator/stage':24s}" + "".join(f"{t:>21s}" for t in heads) + "  vs truth")
    for k, row in report["rows"].items():
        cells = "".join(f"{row[m]['median']:12.2f} /{row[m]['p95']:7.2f}" for m in METRICS)
        print(f"{k:24s}{cells}  {row['error_vs_truth_median_mm']:8.2f}")
    print("(mm, except rotation in mrad)")
    os.makedirs(cfg.out, exist_ok=True)
    with open(os.path.join(cfg.out, "repeatability.json"), "w") as f:
        json.dump(report, f, indent=1)
    boxplots(report["rows"], os.path.join(cfg.out, "repeatability.png"))
    return report


def boxplots(rows: dict, path: str) -> None:
    """One panel per metric, one box per estimator/stage (like the paper's Fig. 6)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(rows)
    fig, axes = plt.subplots(1, len(METRICS), figsize=(3.3 * len(METRICS), 3.4))
    for ax, m in zip(axes, METRICS, strict=True):
        ax.boxplot([rows[n]["per_frame"][m] for n in names], showfliers=True)
        ax.set_xticks(range(1, len(names) + 1), names, rotation=35, fontsize=7)
        ax.set_title(m.replace("_", " "), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    enable_compilation_cache()  # a rerun of the same rows skips compiling
    main(parse_config(Config, __doc__))
