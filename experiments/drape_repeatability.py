"""Does a dressed shirt end where its offset says? The drape's repeatability.

Dresses the alignment trials' shirt (`closed_loop.AlignmentSetup`'s dressing) at three
sets of offsets and compares the pose its print points took with the pose the offset
commanded, both relative to the taught state (`closed_loop.taught_state`):

- ``rounding``: offsets 1 um apart at the taught offset (what rounding alone does);
- ``mm line``: the taught offset plus -5..5 mm in x, 1 mm apart;
- ``random``: offsets drawn as the alignment trials draw them (up to 5 cm, 10 deg).

For each set it prints the departure of the achieved pose from the commanded one
(t_x, t_y in mm, theta in mrad; median of |departure| and the largest), and how the
x departures group into rest poses more than ``gap_mm`` apart. Writes
``drape_repeatability.json`` and ``drape_repeatability.png`` (achieved against
commanded).

    python experiments/drape_repeatability.py --out outputs/drape
    python experiments/drape_repeatability.py --garment M-long --random 64
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import jax
import matplotlib
import numpy as np
from _timing import parse_config  # experiments/_timing.py

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from s2g_jax.sim.closed_loop import AlignmentSetup, setup_cell, taught_offset, taught_state
from s2g_jax.sim.drape import achieved_poses, commanded_poses, dressed_features, gap_modes
from s2g_jax.sim.dress import random_offset
from s2g_jax.sim.scene import observe


@dataclasses.dataclass
class Config:
    garment: str = "M-short"
    spacing: float = 0.04
    friction: float = 0.4
    rounding: int = 16
    line_mm: int = 5
    random: int = 32
    seed: int = 0
    gap_mm: float = 10.0
    out: str = "outputs/drape"


def offset_sets(cfg: Config, taught: np.ndarray) -> dict[str, np.ndarray]:
    """The three sets of (K, 3) offsets (m, rad)."""
    r = np.tile(taught, (cfg.rounding, 1)).astype(np.float64)
    r[:, 0] += 1e-6 * np.arange(cfg.rounding)
    steps = np.arange(-cfg.line_mm, cfg.line_mm + 1)
    line = np.tile(taught, (len(steps), 1)).astype(np.float64)
    line[:, 0] += 1e-3 * steps
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), cfg.random)
    rand = np.asarray(jax.vmap(random_offset)(keys), np.float64)
    return {"rounding": r, "mm line": line, "random": rand}


def main(cfg: Config) -> dict:
    os.makedirs(cfg.out, exist_ok=True)
    setup = AlignmentSetup(garment=cfg.garment, spacing=cfg.spacing, friction=cfg.friction)
    scene = setup_cell(setup)[1]
    t0 = time.perf_counter()
    goal = taught_state(setup)
    ref = np.asarray(jax.jit(observe)(scene, goal)["features"])
    taught = taught_offset(setup)  # the offset the taught shirt was dressed at
    out = {"config": dataclasses.asdict(cfg), "taught_offset": taught.tolist(), "sets": {}}
    print(f"{cfg.garment}, {cfg.spacing * 100:.0f} cm mesh; departures of the achieved print")
    print("pose from the commanded one, relative to the taught state (|.| median / max)")
    print(
        f"{'set':10s} {'K':>3s}  {'t_x (mm)':>13s}  {'t_y (mm)':>13s}  {'theta (mrad)':>13s}  modes"
    )
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for name, offs in offset_sets(cfg, taught).items():
        feats = dressed_features(setup, offs)
        want = commanded_poses(offs, taught)
        got = np.asarray(achieved_poses(feats, ref), np.float64)
        dep = got - want
        dep[:, 2] = np.arctan2(np.sin(dep[:, 2]), np.cos(dep[:, 2]))
        labels = gap_modes(dep[:, 0], cfg.gap_mm / 1000)
        modes = [
            {
                "size": int(np.sum(labels == k)),
                "t_x_mm": 1e3 * float(np.median(dep[labels == k, 0])),
            }
            for k in range(labels.max() + 1)
        ]
        scale = np.array([1e3, 1e3, 1e3])
        med = np.median(np.abs(dep), 0) * scale
        big = np.max(np.abs(dep), 0) * scale
        cols = "  ".join(f"{m:5.1f} / {b:5.1f}" for m, b in zip(med, big, strict=True))
        desc = ", ".join(f"{m['size']} at {m['t_x_mm']:+.0f}" for m in modes)
        print(f"{name:10s} {len(offs):3d}  {cols}  {desc}")
        out["sets"][name] = {
            "offsets": offs.tolist(),
            "commanded": want.tolist(),
            "achieved": got.tolist(),
            "departure_median_abs": (med / scale).tolist(),
            "departure_max_abs": (big / scale).tolist(),
            "modes": modes,
        }
        for i, ax in enumerate(axes):
            ax.scatter(want[:, i] * 1e3, got[:, i] * 1e3, s=14, label=name)
    for i, (ax, what) in enumerate(
        zip(axes, ("t_x (mm)", "t_y (mm)", "theta (mrad)"), strict=True)
    ):
        lim = np.array(ax.get_xlim())
        ax.plot(lim, lim, "k--", lw=0.8, label="followed exactly" if i == 0 else None)
        ax.set_xlabel(f"commanded {what}")
        ax.set_ylabel(f"achieved {what}")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{cfg.garment}: print pose after dressing against the offset's pose")
    fig.tight_layout()
    fig.savefig(os.path.join(cfg.out, "drape_repeatability.png"), dpi=110)
    plt.close(fig)
    out["seconds"] = time.perf_counter() - t0
    with open(os.path.join(cfg.out, "drape_repeatability.json"), "w") as f:
        json.dump(out, f, indent=1)
    print(f"{out['seconds']:.0f} s; wrote {cfg.out}/drape_repeatability.json and .png")
    return out


if __name__ == "__main__":
    main(parse_config(Config, __doc__))
