"""Batched gain tuning (same as ``s2g tune``): random search over (k_min, k_max,
epsilon, tolerances) on simulated closed-loop trials, the Pareto front of final
feature RMSE vs regional loops, and the chosen gains in ``<out>/gains.json``, which
``experiments/alignment.py --gains`` and ``s2g demo --gains`` read. Resumable.

    python experiments/tune_gains.py --candidates 256 --trials-per-candidate 4 --out outputs/tune
"""

from __future__ import annotations

import dataclasses

from _timing import parse_config  # experiments/_timing.py

from s2g_jax.sim.tuning import TuneConfig, tune


@dataclasses.dataclass
class Config:
    out: str = "outputs/tune"
    garment: str = "M-short"
    regions: str = "paper"
    candidates: int = 256
    trials_per_candidate: int = 4
    batch_size: int = 256
    seed: int = 0
    spacing: float = 0.04
    ticks: int = 40
    steps_per_tick: int = 180


def main(cfg: Config) -> dict:
    tc = TuneConfig(
        garment=cfg.garment,
        regions=cfg.regions,
        candidates=cfg.candidates,
        trials_per_candidate=cfg.trials_per_candidate,
        batch_size=cfg.batch_size,
        seed=cfg.seed,
        spacing=cfg.spacing,
        num_ticks=cfg.ticks,
        steps_per_tick=cfg.steps_per_tick,
    )
    summary = tune(tc, cfg.out)
    print_front(summary)
    return summary


def print_front(summary: dict) -> None:
    print(f"\nPareto front ({summary['trials']} trials): median final RMSE vs mean loops")
    print(f"{'cand':>5s} {'rmse mm':>8s} {'loops':>6s} {'aligned':>8s} {'k_min':>6s} {'k_max':>6s}")
    for r in summary["front"]:
        mark = " <- chosen" if r["candidate"] == summary["chosen"] else ""
        print(
            f"{r['candidate']:5d} {r['median_rmse_mm']:8.2f} {r['mean_loops']:6.2f} "
            f"{100 * r['aligned_share']:7.0f}% {r['k_min']:6.2f} {r['k_max']:6.2f}{mark}"
        )


if __name__ == "__main__":
    main(parse_config(Config, __doc__))
