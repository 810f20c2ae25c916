#!/usr/bin/env bash
# The print model on other sizes, on one GPU (called by dev/gpu_job.sh, step pm_sizes).
# Phase 1, in parallel: per garment, fit a model on the true skeletons and one on the
# shipped Full estimator's last estimates (90 trials of seed 1), and run the board rows
# (truth + 1 mm and Full, 100 trials of seed 0). Phase 2, in parallel: the print rows
# with each model on the same 100 starts. Writes $R/pm_*.log and the outputs folders.
R=${R:-/tmp/res}
GAINS=../s2g_jax/assets/servo_gains.json
FULL=../s2g_jax/assets/tshirt_short_full.s2g
N=${PM_TRIALS:-100}
export XLA_PYTHON_CLIENT_PREALLOCATE=false
cd "$(dirname "$0")/../experiments" || exit 1
A="--methods global --trials $N --batch-size $N --gains $GAINS"
for g in ${PM_GARMENTS:-S-short L-short}; do
  python3 print_model.py --garment $g --trials 90 --batch-size 90 --seed 1 --gains $GAINS \
    --out $R/print_model_$g.npz > $R/pm_fit_$g.log 2>&1 &
  python3 print_model.py --garment $g --trials 90 --batch-size 90 --seed 1 --gains $GAINS \
    --estimator $FULL --out $R/print_model_${g}_full.npz > $R/pm_fitfull_$g.log 2>&1 &
  python3 alignment.py --garments $g $A --regions board --estimators truth,$FULL \
    --labels truth,Full --out $R/align_board_$g > $R/pm_board_$g.log 2>&1 &
done
wait
echo "[$(date +%T)] phase 1 done" >> $R/job.log
for g in ${PM_GARMENTS:-S-short L-short}; do
  python3 alignment.py --garments $g $A --regions print --print-model $R/print_model_$g.npz \
    --out $R/align_pm_$g > $R/pm_print_$g.log 2>&1 &
  python3 alignment.py --garments $g $A --regions print --print-model $R/print_model_${g}_full.npz \
    --estimators $FULL --labels Full --out $R/align_pmfull_$g > $R/pm_printfull_$g.log 2>&1 &
done
wait
