"""Temporal repeatability of the estimator (the paper's Fig. 6 metrics) on a static
simulated garment: F frames of one dressed shirt, each with fresh depth noise and
holes, seam-detector jitter and dropped segments (the calibration stays fixed, as
in a real recording). Reports per-frame vertex RMSE to the mean skeleton, the
rotation and translation of the 3D Kabsch motion to the mean skeleton, the mean
seam-endpoint-to-skeleton distance, and the error against the true skeleton.

    python experiments/repeatability.py --frames 100 --out outputs/repeatability
    python experiments/repeatability.py --estimator outputs/wo_p.s2g   # another model
"""

from __future__ import annotations

import dataclasses
import json
import os

import jax
import numpy as np
from _timing import parse_config  # experiments/_timing.py

from s2g_jax.assets import ESTIMATOR, asset_path
from s2g_jax.estimator import INPUT_NAMES, load_estimator
from s2g_jax.sim import ClothParams, build_cloth, dress, grasp_vertices
from s2g_jax.sim.cameras import SensorModel, make_rig
from s2g_jax.sim.observation import Randomization, fast_observation
from s2g_jax.sim.render import cell_solids, garment_geometry, gripper_solids
from s2g_jax.sim.tshirt_mesh import tshirt_mesh
from s2g_jax.stats import temporal_drift


@dataclasses.dataclass
class Config:
    estimator: str = ""
    size: str = "M"
    frames: int = 100
    seed: int = 0
    spacing: float = 0.03
    out: str = "outputs/repeatability"


def main(cfg: Config) -> dict:
    est = load_estimator(cfg.estimator or asset_path(ESTIMATOR))
    h = est.header
    mesh = tshirt_mesh(cfg.size, spacing=cfg.spacing)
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
    observe = jax.jit(jax.vmap(
        lambda k: fast_observation(k, rig, state.x, geo, solids, rand, h["num_points"],
                                   h["num_segments"], 3)
    ))  # fmt: skip
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), cfg.frames)
    obs = observe(keys)
    out = est(*[np.asarray(obs[k]) for k in INPUT_NAMES])
    x = out["x"]
    truth = np.asarray(state.x)[mesh.skeleton_ids]
    drift = temporal_drift(x)
    err = np.linalg.norm(x - truth, axis=-1)

    def stats(v, scale):
        v = np.asarray(v) * scale
        return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)),
                "max": float(np.max(v))}  # fmt: skip

    report = {
        "estimator_sha256": est.sha256[:16],
        "frames": cfg.frames,
        "valid_share": float(np.mean(out["valid"])),
        "vertex_rmse_to_mean_mm": stats(drift["vertex_rmse"], 1000),
        "rotation_drift_mrad": stats(drift["rotation"], 1000),
        "translation_drift_mm": stats(drift["translation"], 1000),
        "seam_to_skeleton_mm": stats(out["seam_distance"], 1000),
        "error_vs_truth_median_mm": float(np.median(err) * 1000),
        "mean_skeleton_error_median_mm": float(
            np.median(np.linalg.norm(x.mean(0) - truth, axis=-1)) * 1000
        ),
    }
    print(f"\nrepeatability over {cfg.frames} frames of one static shirt (median / p95 / max)")
    for k in ("vertex_rmse_to_mean_mm", "rotation_drift_mrad", "translation_drift_mm",
              "seam_to_skeleton_mm"):  # fmt: skip
        s = report[k]
        print(f"  {k:26s} {s['median']:8.3f} {s['p95']:8.3f} {s['max']:8.3f}")
    print(f"  error vs truth, median mm  {report['error_vs_truth_median_mm']:8.2f}")
    os.makedirs(cfg.out, exist_ok=True)
    with open(os.path.join(cfg.out, "repeatability.json"), "w") as f:
        json.dump(report, f, indent=1)
    return report


if __name__ == "__main__":
    main(parse_config(Config, __doc__))
