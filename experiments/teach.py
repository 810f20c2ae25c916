"""Teach the goal of the closed-loop trials once and keep it (`sim.taught_store`).

For each garment and mesh spacing, dresses `closed_loop.dress_taught`'s taught state
(the medoid of 16 dressings near offset 0) and writes it where
`closed_loop.taught_state` looks for it, so that later runs on any device servo
toward this goal instead of teaching their own:

    python experiments/teach.py                                   # the shipped set
    python experiments/teach.py --garments M-short --spacings 0.05 --out /tmp/taught
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from _timing import parse_config  # experiments/_timing.py

from s2g_jax.sim.closed_loop import (
    TAUGHT_DRESSINGS,
    TAUGHT_RADIUS,
    AlignmentSetup,
    dress_taught,
    setup_cell,
)
from s2g_jax.sim.taught_store import save_taught, taught_dir, taught_key, taught_path


@dataclasses.dataclass
class Config:
    garments: str = "S-short,M-short,L-short,M-long"
    # 0.04: alignment.py, grasp_offsets.py; 0.05: the demo and s2g tune; 0.02: the
    # finer cell (alignment.py --spacing 0.02, docs/paper_results.md)
    spacings: str = "0.02,0.04,0.05"
    out: str = ""  # default: $S2G_TAUGHT_DIR, else s2g_jax/assets/taught
    force: bool = False  # rewrite files that exist
    distance_passes: int = 1  # the cloth's Gauss-Seidel passes (ClothModel.distance_passes)


def main(cfg: Config) -> list[str]:
    folder = cfg.out or taught_dir()
    if folder is None:
        raise SystemExit("S2G_TAUGHT_DIR is set empty (files off); pass --out")
    written = []
    for garment in cfg.garments.split(","):
        for spacing in (float(s) for s in cfg.spacings.split(",")):
            setup = AlignmentSetup(
                garment=garment, spacing=spacing, distance_passes=cfg.distance_passes
            )
            key = taught_key(setup, TAUGHT_DRESSINGS, TAUGHT_RADIUS)
            path = taught_path(folder, key)
            if path.exists() and not cfg.force:
                print(f"{path} exists (--force rewrites it)")
                continue
            t0 = time.perf_counter()
            mesh, scene, _, start = setup_cell(setup)
            state, offset = dress_taught(start, mesh, scene, TAUGHT_DRESSINGS, TAUGHT_RADIUS)
            save_taught(path, key, state, offset)
            o = np.asarray(offset) * 1000
            print(f"{path}: {garment}, spacing {spacing}, taught at ({o[0]:.2f}, {o[1]:.2f}) mm, "
                  f"{time.perf_counter() - t0:.0f} s")  # fmt: skip
            written.append(str(path))
    return written


if __name__ == "__main__":
    main(parse_config(Config, __doc__))
