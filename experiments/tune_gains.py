"""Batched gain tuning: the same as ``s2g tune`` (this script only forwards to it).

Random search over (k_min, k_max, epsilon, tolerances) on simulated closed-loop
trials, the Pareto front of final feature RMSE vs regional loops, and the chosen
gains in ``<out>/gains.json``, which ``experiments/alignment.py --gains`` and
``s2g demo --gains`` read. Resumable: rerun the same command after a kill.

    python experiments/tune_gains.py --out outputs/tune --method global --regions board \\
        --candidates 256 --trials-per-candidate 8
"""

from __future__ import annotations

import sys

from s2g_jax.cli import main

if __name__ == "__main__":
    sys.exit(main(["tune", *sys.argv[1:]]))
