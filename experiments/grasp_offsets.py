"""Robustness to the initial grasp (Table II): the hierarchical servo with both grasps
shifted 0, 2 and 4 cm along the hem, N trials each from the same random starts,
two-sided Welch t-tests between the groups' final feature RMSE, and boxplots.

    python experiments/grasp_offsets.py --trials 30 --out outputs/grasp_offsets
    python experiments/grasp_offsets.py --quick
    python experiments/grasp_offsets.py --estimator s2g_jax/assets/tshirt_short_full.s2g

By default the servo sees the true skeleton plus noise; ``--estimator`` puts an
exported estimator in the loop instead (rendered views, seams, network, Eq. 13).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os

import numpy as np
from _timing import parse_config  # experiments/_timing.py

from s2g_jax.servo import ServoParams
from s2g_jax.servo.gains import load_gains
from s2g_jax.sim.closed_loop import AlignmentSetup, TrialConfig, run_alignment
from s2g_jax.stats import welch_t_test


@dataclasses.dataclass
class Config:
    garment: str = "M-short"
    offsets_cm: str = "0,2,4"
    method: str = "hierarchical"
    regions: str = "paper"
    trials: int = 30
    batch_size: int = 30
    seed: int = 0
    spacing: float = 0.04
    ticks: int = 40
    steps_per_tick: int = 180
    gains: str = ""
    estimator: str = ""  # an exported .s2g in the loop; empty: truth + noise
    out: str = "outputs/grasp_offsets"
    quick: bool = False


def main(cfg: Config) -> dict:
    if cfg.quick:
        cfg = dataclasses.replace(cfg, trials=3, batch_size=3)
    params = load_gains(cfg.gains) if cfg.gains else ServoParams()
    est = None
    if cfg.estimator:
        from s2g_jax.estimator import load_estimator

        est = load_estimator(cfg.estimator)
    offsets = [float(v) for v in cfg.offsets_cm.split(",")]
    rmse = {}
    for off in offsets:
        setup = AlignmentSetup(
            garment=cfg.garment,
            method=cfg.method,
            regions=cfg.regions,
            grasp_offset=off / 100,
            spacing=cfg.spacing,
            num_ticks=cfg.ticks,
            steps_per_tick=cfg.steps_per_tick,
        )
        setup = setup.quick() if cfg.quick else setup
        res = run_alignment(
            setup, cfg.trials, cfg.batch_size, cfg.seed, params, TrialConfig(), estimator=est
        )
        rmse[off] = res["rmse"] * 1000
    seen = f"estimator {os.path.basename(cfg.estimator)}" if est is not None else "truth + noise"
    print(f"\n{cfg.garment}, {seen}, {cfg.trials} trials per offset; final feature RMSE (mm)")
    for off, r in rmse.items():
        print(
            f"  {off:g} cm: median {np.median(r):.2f}  mean {np.mean(r):.2f}"
            f"  sd {np.std(r, ddof=1):.2f}"
        )
    print(f"\n{'Offset':18s} {'t-value':>8s} {'p-value':>8s}  significance")
    tests = []
    for a, b in itertools.combinations(offsets, 2):
        ra, rb = rmse[a][np.isfinite(rmse[a])], rmse[b][np.isfinite(rmse[b])]
        t = welch_t_test(ra, rb)
        sig = "n.s." if not t.p < 0.05 else "*" if t.p >= 0.01 else "**"
        print(f"{a:g} cm vs. {b:g} cm{'':6s} {t.t:8.3f} {t.p:8.4f}  {sig}")
        tests.append({"a_cm": a, "b_cm": b, "t": t.t, "df": t.df, "p": t.p, "significance": sig})
    os.makedirs(cfg.out, exist_ok=True)
    doc = {
        "config": dataclasses.asdict(cfg),
        "rmse_mm": {str(k): v.tolist() for k, v in rmse.items()},
        "tests": tests,
    }
    with open(os.path.join(cfg.out, "grasp_offsets.json"), "w") as f:
        json.dump(doc, f, indent=1)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4, 3.4))
    ax.boxplot([rmse[o] for o in offsets])
    ax.set_xticks(range(1, len(offsets) + 1), [f"{o:g} cm" for o in offsets])
    ax.set_xlabel("initial grasp offset")
    ax.set_ylabel("final feature RMSE (mm)")
    fig.tight_layout()
    fig.savefig(os.path.join(cfg.out, "grasp_offsets.png"), dpi=120)
    plt.close(fig)
    return doc


if __name__ == "__main__":
    main(parse_config(Config, __doc__))
