"""The two observation paths side by side: rendered images + OpenCV seam extraction
(what a real cell does) against the fast JAX path used for training batches.

For a few dressed shirts, both paths observe the same state (noise off, then with the
default randomization); the table gives the share of points from each view, segment
counts per category, segment lengths, and seam accuracy (endpoint distance to the
true seam, share of points along segments within 5 mm, recall of the seen seam
length). A picture of the four views with the extracted segments is written too.

    python experiments/observation_paths.py --states 4 --out outputs/observation_paths
"""

from __future__ import annotations

import dataclasses
import os

import jax
import numpy as np
from _timing import parse_config  # experiments/_timing.py

from s2g_jax.plots import plot_views_with_seams
from s2g_jax.sim.cameras import make_rig
from s2g_jax.sim.dataset import GenerateConfig, _simulate
from s2g_jax.sim.observation import (
    Randomization,
    fast_observation,
    image_observation,
    no_randomization,
    seam_accuracy,
)
from s2g_jax.sim.render import cell_solids, garment_geometry, gripper_solids
from s2g_jax.sim.tshirt_mesh import tshirt_mesh


@dataclasses.dataclass
class Config:
    states: int = 4
    size: str = "M"
    scale: float = 0.5
    seed: int = 0
    out: str = "outputs/observation_paths"


def _stats(obs: dict, acc: dict) -> dict:
    pm, sm = np.asarray(obs["point_mask"]), np.asarray(obs["segment_mask"])
    share = np.bincount(np.asarray(obs["point_view"])[pm], minlength=4) / max(pm.sum(), 1)
    seg = np.asarray(obs["segments"])[sm]
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=-1) * 1000
    cats = np.bincount(np.asarray(obs["segment_category"])[sm], minlength=3)
    return {
        "view share": share,
        "segments": sm.sum(),
        "per category": cats,
        "len median mm": np.median(length) if len(length) else np.nan,
        "len p90 mm": np.percentile(length, 90) if len(length) else np.nan,
        **acc,
    }


def main(cfg: Config) -> dict:
    mesh = tshirt_mesh(cfg.size)
    states = _simulate(GenerateConfig(), mesh, 0.02)(
        jax.random.split(jax.random.PRNGKey(cfg.seed), cfg.states)
    )
    geo = garment_geometry(mesh)
    full, small = make_rig(), make_rig(scale=cfg.scale)
    fast = jax.jit(
        lambda k, x, t, r: fast_observation(
            k, small, x, geo, gripper_solids(cell_solids(), t), r, 2048, 64, 3
        )
    )
    rows: dict[str, list[dict]] = {}
    last_views = None
    for name, rand in (("noise off", no_randomization()), ("randomized", Randomization())):
        for i in range(cfg.states):
            x, tools = states["x"][i], states["tools"][i]
            key = jax.random.PRNGKey(100 + i)
            sp, sc = np.asarray(geo.seam_points(x)), np.asarray(geo.seam_category)
            img, views = image_observation(
                key, full, x, geo, gripper_solids(cell_solids(), tools), rand, 2048, 64, 3
            )
            seen = np.asarray(views.seam_visible).any(0)
            f = fast(key, x, tools, rand)
            rows.setdefault(f"image / {name}", []).append(
                _stats(img, seam_accuracy(img, sp, sc, seen))
            )
            rows.setdefault(f"fast / {name}", []).append(_stats(f, seam_accuracy(f, sp, sc, seen)))
            if name == "noise off" and i == 0:
                last_views = views
    print(
        f"{cfg.states} dressed {cfg.size} shirts; fast path at scale {cfg.scale}; means over states"
    )
    head = ["path", "view share", "segs", "per cat", "len med", "len p90", "end med", "end p95",
            "in 5mm", "recall"]  # fmt: skip
    print(" | ".join(head))
    keys = ["view share", "segments", "per category", "len median mm", "len p90 mm",
            "endpoint_median_mm", "endpoint_p95_mm", "within_5mm", "recall"]  # fmt: skip
    summary = {}
    for path, rs in rows.items():
        mean = {k: np.mean([r[k] for r in rs], axis=0) for k in keys}
        summary[path] = mean
        cells = [path] + [
            np.array2string(np.asarray(mean[k]), precision=2)
            if np.ndim(mean[k])
            else f"{mean[k]:.2f}"
            for k in keys
        ]
        print(" | ".join(cells))
    _picture(cfg, last_views)
    return summary


def _picture(cfg: Config, views) -> None:
    os.makedirs(cfg.out, exist_ok=True)
    path = os.path.join(cfg.out, "views_with_seams.png")
    plot_views_with_seams(views, make_rig().names, path)
    print("wrote", path)


if __name__ == "__main__":
    main(parse_config(Config, __doc__))
