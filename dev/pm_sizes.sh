#!/usr/bin/env bash
# The print model on other sizes (dev/gpu_job.sh step pm_sizes, or on the CPU with
# PM_PARALLEL=0 PM_TRIALS=30 PM_BATCH=30). Per garment of PM_GARMENTS and per estimator of
# PM_EST ("truth": ground truth + 1 mm; "full": the shipped short-sleeve Full): fit a model
# on the final states of 90 trials of seed 1, run the board row, then the print row with
# that model, both on the same PM_TRIALS starts of seed 0. Phase 1 (fits and board rows)
# and phase 2 (print rows) each run their jobs in parallel unless PM_PARALLEL=0.
# Writes $R/pm_*.log, $R/print_model_*.npz/json and the alignment outputs.
# PM_FIT=0: no fits; the print rows use the committed models/print_model_<garment>[_full].npz
# and start together with the board rows (every row in parallel unless PM_PARALLEL=0).
R=${R:-/tmp/res}
GAINS=../s2g_jax/assets/servo_gains.json
FULL=${PM_FULL:-../s2g_jax/assets/tshirt_short_full.s2g}  # the estimator of "full"
N=${PM_TRIALS:-100}
B=${PM_BATCH:-$N}
PY=${PY:-python3}
export XLA_PYTHON_CLIENT_PREALLOCATE=false
cd "$(dirname "$0")/../experiments" || exit 1
job() {  # job LOG command...: in the background unless PM_PARALLEL=0
  local log=$1; shift
  echo "[$(date +%T)] start $log" >> $R/job.log
  if [ "${PM_PARALLEL:-1}" = 0 ]; then "$@" > $R/$log.log 2>&1; local rc=$?; echo "[$(date +%T)] done $log rc=$rc" >> $R/job.log
  else "$@" > $R/$log.log 2>&1 & fi
}
A="--methods global --trials $N --batch-size $B --gains $GAINS"
F="--trials 90 --batch-size ${PM_FIT_BATCH:-90} --seed 1 --gains $GAINS"
for e in ${PM_EST:-truth full}; do
  for g in ${PM_GARMENTS:-S-short L-short}; do
    if [ $e = truth ]; then est=(); lab=(); else est=(--estimator $FULL); lab=(--estimators $FULL --labels Full); fi
    if [ "${PM_FIT:-1}" = 0 ]; then
      m=models/print_model_$g$([ $e = full ] && echo _full).npz
      job pm_print_${e}_$g $PY alignment.py --garments $g $A --regions print \
        --print-model $m "${lab[@]}" --out $R/align_pm_${e}_$g
    else
      job pm_fit_${e}_$g $PY print_model.py --garment $g $F "${est[@]}" --out $R/print_model_${g}_$e.npz
    fi
    job pm_board_${e}_$g $PY alignment.py --garments $g $A --regions board "${lab[@]}" --out $R/align_board_${e}_$g
  done
done
wait
[ "${PM_FIT:-1}" = 0 ] && exit 0
for e in ${PM_EST:-truth full}; do
  for g in ${PM_GARMENTS:-S-short L-short}; do
    if [ $e = truth ]; then lab=(); else lab=(--estimators $FULL --labels Full); fi
    job pm_print_${e}_$g $PY alignment.py --garments $g $A --regions print \
      --print-model $R/print_model_${g}_$e.npz "${lab[@]}" --out $R/align_pm_${e}_$g
  done
done
wait
