#!/usr/bin/env bash
# The project's GPU runs, one step after another, logging to /tmp/res (STEPS picks them).
# Meant to run detached (setsid nohup bash dev/gpu_job.sh &) on a rented GPU machine
# whose calls are limited in length; dev/gpu_collect.sh waits for it and packs /tmp/res.
# Needs PYTHONPATH with mujoco/mujoco-mjx installed at /tmp/site (wheels: dev/fetch_wheels.sh).
# Steps: demo_fine demo_fine_b demo2cm_pm held_kernel held_b data probe probe_combos probe_held probe_call probe_pinned probe_paths probe_devtime probe_mini probe_split split split_final cold_flags sense_split demo_final probe_final probe_head probe_rest ncu pass geo_iters sim_fused stream stream_e est_break demo_fused demo_cmp fused fused_geo fused_tune fused_quick long long_abl long128 seg128 seg128_70k align128 align_pm pm_sizes pm_rows spacing cell2cm swing2 tol2 passes turnb turng pfsizes shear teach4 p4rows p4split tune2 tune_h tune_g tune40 sim geo est estd bench demo demo_auto demo_dev align_est align_gains (estd: est without command buffers).
cd "$(dirname "$0")/.."
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
R=/tmp/res; mkdir -p $R
log() { echo "[$(date +%T)] $*" >> $R/job.log; }
run() { local name=$1; shift; log "start $name"; local t=$(date +%s.%N); "$@" > $R/$name.log 2>&1; local rc=$?; log "done $name rc=$rc $(awk "BEGIN{printf \"%.1f\", $(date +%s.%N) - $t}")s"; }
nvidia-smi -L >> $R/job.log 2>&1
python3 -c "import jax, mujoco; print(jax.__version__, jax.devices(), mujoco.__version__)" >> $R/job.log 2>&1
for step in ${STEPS:-tune40 demo_auto align_est}; do
  case $step in
  data) run data python3 experiments/bench_data.py --gen-batch 1024 --obs-batch 256 ;;
  probe) run probe python3 dev/probe_refine.py ;;
  probe_mini) run probe_mini env PROBE_PARTS=mini python3 dev/probe_refine.py ;;
  probe_head) run probe_head env PROBE_PARTS=head python3 dev/probe_refine.py ;;
  probe_final) run probe_final env PROBE_PARTS=final REPS=400 python3 dev/probe_refine.py ;;
  probe_split) run probe_split env PROBE_PARTS=split python3 dev/probe_refine.py ;;
  probe_combos) run probe_combos env PROBE_PARTS=combos python3 dev/probe_refine.py ;;
  probe_held) run probe_held env PROBE_PARTS=held python3 dev/probe_refine.py ;;
  probe_call) run probe_call python3 dev/probe_call.py ;;
  probe_pinned) run probe_pinned env PROBE_PARTS=pinned python3 dev/probe_call.py ;;
  probe_paths) run probe_paths env PROBE_PARTS=paths python3 dev/probe_call.py ;;
  probe_devtime) run probe_devtime python3 dev/probe_devtime.py ;;
  probe_rest) run probe_rest env PROBE_PARTS=dot,settings,ablate python3 dev/probe_refine.py ;;
  ncu) NCU=$(command -v ncu || ls /usr/local/cuda*/bin/ncu 2>/dev/null | head -1)
       if [ -n "$NCU" ]; then run ncu "$NCU" -k regex:s2g_refine_skeletons -s 1 -c 1 --set full \
           --print-details all python3 dev/ncu_refine.py
       else log "no ncu on this machine"; fi ;;
  long) run long python3 experiments/perception_ablation.py --data /tmp/dsl --out $R/perc_long \
        --sleeves long --data-sleeves long --shard-size 250 --train 17500 --test 1000 --unseen 500 \
        --steps 10000 --batch-size 256 --stored --variants full ;;
  long_abl) run long_abl python3 experiments/perception_ablation.py --data /tmp/dsl --out $R/perc_long \
        --sleeves long --data-sleeves long --shard-size 250 --train 17500 --test 1000 --unseen 500 \
        --steps 10000 --batch-size 256 --stored --variants ${VARIANTS:-wo_s,wo_p} ;;
  seg128) run seg128 python3 experiments/perception_ablation.py --data /tmp/ds128 --out $R/perc_seg128 \
        --train 30000 --test 1000 --unseen 500 --steps 10000 --batch-size 256 --stored \
        --segments 128 --variants ${VARIANTS128:-full,wo_s,wo_p} ;;
  seg128_70k) run seg128_70k python3 experiments/perception_ablation.py --data /tmp/ds128_70k \
        --out $R/perc_seg128_70k --train 70000 --test 1000 --unseen 500 --steps 10000 \
        --batch-size 256 --stored --segments 128 --variants ${VARIANTS128:-full,wo_s,wo_p} ;;
  long128) run long128 python3 experiments/perception_ablation.py --data /tmp/dsl128 --out $R/perc_long128 \
        --sleeves long --data-sleeves long --shard-size 250 --train 17500 --test 1000 --unseen 500 \
        --steps 10000 --batch-size 256 --stored --segments 128 --variants ${VARIANTS:-full,wo_s,wo_p} ;;
  align128) run align128 bash -c "cd experiments && python3 alignment.py --garments M-short --methods global,hierarchical --regions board --estimators ${ALIGN_EST:-truth,../s2g_jax/assets/tshirt_short_full.s2g,models/tshirt_short_wo_s.s2g,models/tshirt_short_full_seg64.s2g} --labels ${ALIGN_LABELS:-truth,Full,WoS,Full64} --trials ${ALIGN_TRIALS:-100} --batch-size 100 --gains ../s2g_jax/assets/servo_gains.json --out $R/align128" ;;
  align_pm) G=../s2g_jax/assets/servo_gains.json; A="--garments M-short --methods global --regions print --trials ${ALIGN_TRIALS:-100} --batch-size 100 --gains $G"
        run align_pm_truth bash -c "cd experiments && python3 alignment.py $A --print-model models/print_model_M-short.npz --out $R/align_pm_truth"
        run align_pm_full bash -c "cd experiments && python3 alignment.py $A --print-model models/print_model_M-short_full.npz --estimators ../s2g_jax/assets/tshirt_short_full.s2g --labels Full --out $R/align_pm_full" ;;
  pm_sizes) run pm_sizes bash dev/pm_sizes.sh ;;
  spacing) G=../s2g_jax/assets/servo_gains.json  # the print floor against the mesh (true marks)
        for sp in ${SPACINGS:-0.04 0.03 0.02}; do
          run spacing_$sp env XLA_PYTHON_CLIENT_PREALLOCATE=false bash -c "cd experiments && python3 alignment.py --garments M-short --methods global --regions print --spacing $sp --trials ${ALIGN_TRIALS:-100} --batch-size ${ALIGN_TRIALS:-100} --gains $G --out $R/spacing_$sp" &
        done; wait ;;
  cell2cm) G=../s2g_jax/assets/servo_gains.json; S=0.02; N=${ALIGN_TRIALS:-100}  # the paper's rows at a 2 cm mesh
        export XLA_PYTHON_CLIENT_PREALLOCATE=false
        A="--regions board --spacing $S --trials $N --batch-size $N --gains ${GAINS2:-$G}"
        run a2_est bash -c "cd experiments && python3 alignment.py --garments M-short --methods global $A --estimators truth,../s2g_jax/assets/tshirt_short_full.s2g,models/tshirt_short_wo_s.s2g --labels truth,Full,WoS --out $R/a2_est" &
        run a2_open bash -c "cd experiments && python3 alignment.py --garments M-short --methods open_loop,hierarchical $A --out $R/a2_open" &
        run a2_paper bash -c "cd experiments && python3 alignment.py --garments M-short --methods hierarchical $A --regions paper --out $R/a2_paper" &
        wait
        run a2_sizes bash -c "cd experiments && python3 alignment.py --garments S-short,L-short --methods global $A --estimators truth,../s2g_jax/assets/tshirt_short_full.s2g --labels truth,Full --out $R/a2_sizes" &
        run a2_long bash -c "cd experiments && python3 alignment.py --garments M-long --methods global $A --estimators truth,../s2g_jax/assets/tshirt_long_full.s2g --labels truth,Full --out $R/a2_long" &
        wait ;;
  swing2) G=../s2g_jax/assets/servo_gains.json; N=${ALIGN_TRIALS:-100}  # Eq. 17 in full vs no swing compensation, 2 cm
        export XLA_PYTHON_CLIENT_PREALLOCATE=false
        A="--garments M-short --methods global --regions print --spacing 0.02 --trials $N --batch-size $N --gains $G"
        P="--print-model models/print_model_M-short_2cm.npz"
        run sw_print_s1 bash -c "cd experiments && python3 alignment.py $A --out $R/sw_print_s1" &
        run sw_print_s0 bash -c "cd experiments && python3 alignment.py $A --swing 0 --out $R/sw_print_s0" &
        run sw_pm_s1 bash -c "cd experiments && python3 alignment.py $A $P --out $R/sw_pm_s1" &
        run sw_pm_s0 bash -c "cd experiments && python3 alignment.py $A $P --swing 0 --out $R/sw_pm_s0" &
        wait ;;
  tol2) N=${ALIGN_TRIALS:-100}  # tighter tolerances on the print regions, swing 0, 2 cm (dev/gains)
        export XLA_PYTHON_CLIENT_PREALLOCATE=false
        for g in ${TOL_GAINS:-swing0 tol07 tol04 tol04_long}; do
          run fl_$g bash -c "cd experiments && python3 print_floor.py --trials $N --spacing 0.02 --gains ../dev/gains/$g.json --out $R/fl_$g/print_floor.json" &
        done
        wait ;;
  passes) N=${ALIGN_TRIALS:-100}  # the print floor against the cloth's distance passes, 2 cm (dev/gains)
        export XLA_PYTHON_CLIENT_PREALLOCATE=false
        for p in ${PASSES:-2 4}; do for g in ${TOL_GAINS:-swing0 tol07_long}; do
          run fp${p}_$g bash -c "cd experiments && python3 print_floor.py --trials $N --spacing 0.02 --distance-passes $p --gains ../dev/gains/$g.json --out $R/fp${p}_$g/print_floor.json" &
        done; done
        wait ;;
  turnb) N=${ALIGN_TRIALS:-100}  # the grasp pair's turn bound (Workspace.max_pair_turn), 2 cm, tol07_long
        export XLA_PYTHON_CLIENT_PREALLOCATE=false
        for pb in ${PASS_BOUNDS:-4/5 4/10 4/20 8/10}; do p=${pb%/*}; b=${pb#*/}
          run tb${p}_$b bash -c "cd experiments && python3 print_floor.py --trials $N --spacing 0.02 --distance-passes $p --max-pair-turn-deg $b --gains ../dev/gains/${TB_GAINS:-tol07_long}.json --out $R/tb${p}_$b/print_floor.json" &
        done
        wait ;;
  turng) N=${ALIGN_TRIALS:-100}  # passes x gains on the print, 2 cm (PASS_GAINS: "passes/gains-file-stem ...")
        export XLA_PYTHON_CLIENT_PREALLOCATE=false
        for pg in ${PASS_GAINS:-4/tol07_long_turn0 4/tol07_long_turn05 16/tol07_long_turn0}; do p=${pg%%/*}; g=${pg#*/}
          run tg${p}_$g bash -c "cd experiments && python3 print_floor.py --trials $N --spacing 0.02 --distance-passes $p --gains ../dev/gains/$g.json --out $R/tg${p}_$g/print_floor.json" &
        done
        wait ;;
  pfsizes) N=${ALIGN_TRIALS:-100}; P=${PF_PASSES:-8}  # the print-region servo on other garments, 2 cm
        export XLA_PYTHON_CLIENT_PREALLOCATE=false
        for g in ${PF_GARMENTS:-S-short L-short M-long}; do
          run pf${P}_$g bash -c "cd experiments && python3 print_floor.py --garment $g --trials $N --spacing 0.02 --distance-passes $P --gains ../dev/gains/${PF_GAINS:-tol07_long}.json --out $R/pf${P}_$g/print_floor.json" &
        done
        wait ;;
  shear) N=${ALIGN_TRIALS:-100}; P=${PF_PASSES:-4}  # the print-region servo with softer shear edges, 2 cm
        export XLA_PYTHON_CLIENT_PREALLOCATE=false
        for c in ${SHEARS:-0.003 0.01 0.03}; do
          run sh${P}_$c bash -c "cd experiments && python3 print_floor.py --trials $N --spacing 0.02 --distance-passes $P --shear-compliance $c --gains ../dev/gains/${PF_GAINS:-tol07_long}.json --out $R/sh${P}_$c/print_floor.json" &
        done
        wait ;;
  teach4) mkdir -p $R/taught  # taught states of the 4-pass cloth at 2 cm (into the checkout and $R/taught)
        for g in ${TEACH_GARMENTS:-M-short S-short L-short M-long}; do
          run teach4_$g python3 experiments/teach.py --garments $g --spacings 0.02 --distance-passes 4 &
        done; wait
        cp -n s2g_jax/assets/taught/*.npz $R/taught/ ;;
  p4rows) G=../s2g_jax/assets/servo_gains.json; N=${ALIGN_TRIALS:-100}  # the issue's rows, 4-pass cloth, 2 cm
        export XLA_PYTHON_CLIENT_PREALLOCATE=false
        A="--methods global --regions board --spacing 0.02 --distance-passes 4 --trials $N --batch-size $N --gains $G"
        run p4_est bash -c "cd experiments && python3 alignment.py --garments M-short $A --estimators truth,../s2g_jax/assets/tshirt_short_full.s2g --labels truth,Full --out $R/p4_est" &
        run p4_sizes bash -c "cd experiments && python3 alignment.py --garments S-short,L-short,M-long $A --out $R/p4_sizes" &
        run p4_fl bash -c "cd experiments && python3 print_floor.py --trials $N --spacing 0.02 --distance-passes 4 --gains ../dev/gains/tol07_long.json --out $R/p4_fl/print_floor.json" &
        run p8_fl bash -c "cd experiments && python3 print_floor.py --trials $N --spacing 0.02 --distance-passes 8 --gains ../dev/gains/tol07_long.json --out $R/p8_fl/print_floor.json" &
        wait ;;
  p4split) G=../s2g_jax/assets/servo_gains.json; N=${ALIGN_TRIALS:-100}  # p4rows' sizes, one garment a job, + more passes on the print
        export XLA_PYTHON_CLIENT_PREALLOCATE=false
        A="--methods global --regions board --spacing 0.02 --distance-passes 4 --trials $N --batch-size $N --gains $G"
        for g in ${P4_GARMENTS:-S-short L-short M-long}; do
          run p4_$g bash -c "cd experiments && python3 alignment.py --garments $g $A --out $R/p4_$g" &
        done
        for p in ${MORE_PASSES:-16}; do
          run p${p}_fl bash -c "cd experiments && python3 print_floor.py --trials $N --spacing 0.02 --distance-passes $p --gains ../dev/gains/tol07_long.json --out $R/p${p}_fl/print_floor.json" &
        done
        wait ;;
  tune2) run tune2 timeout ${TUNE_LIMIT:-900} python3 -m s2g_jax.cli tune --out $R/tune2 --method global --regions board \
          --spacing 0.02 --candidates ${CANDS:-64} --trials-per-candidate 4 --batch-size 256 --finalists ${FINAL:-6} --validation-trials ${VALN:-32} ;;
  pm_rows) run pm_rows bash -c 'PM_FIT=0 PM_GARMENTS="S-short L-short" bash dev/pm_sizes.sh &
        PM_FIT=0 PM_GARMENTS=L-long PM_FULL=../s2g_jax/assets/tshirt_long_full.s2g bash dev/pm_sizes.sh &
        wait' ;;
  fused) run fused python3 experiments/bench_geometry.py --batch 256 --repeats 20 --unrolls 1
        run fused_est python3 experiments/bench_estimator.py --batch 256 --repeats 20 ;;
  geo_iters) for n in ${GEO_ITERS:-1 10}; do
          run geo_iters$n python3 experiments/bench_geometry.py --batch 256 --repeats 10 --unrolls 1 \
            --fused on --fused-settings ${FUSED_SETTINGS:-default,8/128} --num-iters $n
        done ;;
  held_kernel) B="python3 experiments/bench_geometry.py --batch 16 --repeats 20 --unrolls 1 --fused on"  # the kernel alone with 4, 2 and 0 chunks held, then again in another order
        run held_a $B --fused-settings 4/64/4,4/64/0,4/64/2
        run held_b $B --fused-settings 4/64/0,4/64/4 ;;
  held_b) run held_b python3 experiments/bench_geometry.py --batch 16 --repeats 20 --unrolls 1 --fused on --fused-settings 4/64/0,4/64/4 ;;
  fused_geo) run fused python3 experiments/bench_geometry.py --batch 256 --repeats 20 --unrolls 1 ;;
  fused_tune) run fused_tune python3 experiments/bench_geometry.py --batch 256 --repeats 10 --unrolls 1 \
        --fused on --fused-settings ${FUSED_SETTINGS:-4/128,8/128,16/128,4/64,8/64,2/32,4/32,8/32} ;;
  stream) run stream_geo python3 experiments/bench_geometry.py --batch ${STREAM_GEO_BATCH:-256} \
        --repeats 10 --stream-depth 4 --stream-frames 64  # STREAM_GEO_BATCH=64 etc.: a shorter run
        run stream_est python3 experiments/bench_estimator.py --batch 256 --repeats ${STREAM_EST_REPEATS:-20} \
        --in-process off --train off --bf16-export off --fused on --breakdown ${STREAM_BREAKDOWN:-on} \
        --stream ${STREAM_DEPTHS:-1,2,4,8} --stream-frames 256 ;;
  stream_e) run stream_est python3 experiments/bench_estimator.py --batch 256 --repeats ${STREAM_EST_REPEATS:-20} \
        --in-process off --train off --bf16-export off --fused on --breakdown ${STREAM_BREAKDOWN:-on} \
        --stream ${STREAM_DEPTHS:-1,2,4,8} --stream-frames 256 ;;  # the estimator half of 'stream'
  est_break) run est_break python3 experiments/bench_estimator.py --batch 256 --repeats 20 \
        --in-process off --train off --bf16-export off --fused on --breakdown on ;;
  fused_quick) run fused_est python3 experiments/bench_estimator.py --batch 256 --repeats 10 \
        --in-process off --train off --fused on ;;
  tune_h) run tune_h timeout ${TUNE_LIMIT:-420} python3 -m s2g_jax.cli tune --out $R/tune_h --method hierarchical --regions paper \
        --candidates ${CANDS:-128} --trials-per-candidate 4 --batch-size 256 --finalists ${FINAL:-8} --validation-trials ${VALN:-24} ;;
  tune_g) run tune_g python3 -m s2g_jax.cli tune --out $R/tune_g --method global --regions board \
        --candidates ${CANDS:-128} --trials-per-candidate 4 --batch-size 256 --finalists ${FINAL:-8} --validation-trials ${VALN:-24} ;;
  estd) run est_def python3 experiments/bench_estimator.py --batch 256 --repeats 20 ;;
  pass) run pass python3 experiments/bench_cloth_pass.py --envs 1 1024 4096 ;;
  sim_fused) run sim_fused python3 experiments/bench_sim.py --envs ${SIM_ENVS:-1 1024 4096} \
        --parts ${SIM_PARTS:-cloth coupled} --distance-passes ${SIM_PASSES:-xla fused} ;;
  sim) run sim python3 experiments/bench_sim.py --envs ${SIM_ENVS:-1 1024} --parts ${SIM_PARTS:-cloth coupled} ;;
  geo|est|bench) CB="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,DYNAMIC_SLICE_FUSION,WHILE,CONDITIONAL"
         if [ $step != est ]; then
           run geo_def python3 experiments/bench_geometry.py --batch 256 --repeats 20 --unrolls ${UNROLLS:-1,5,50}
           run geo_cmdbuf env XLA_FLAGS=$CB python3 experiments/bench_geometry.py --batch 256 --repeats 20 --unrolls ${UNROLLS:-1,5,50}
         fi
         if [ $step != geo ]; then
           run est_def python3 experiments/bench_estimator.py --batch 256 --repeats 20
           run est_cmdbuf env XLA_FLAGS=$CB python3 experiments/bench_estimator.py --batch 256 --repeats 20
         fi ;;
  split|split_final) D="python3 -m s2g_jax.cli demo --no-plot"  # the arms on the host, the cloth on the GPU (auto), against the cell on the host
        [ $step = split ] && run split_probe python3 dev/split_probe.py
        run demo_split_cold $D --out $R/demo_split_c
        run demo_cpucell_cold $D --out $R/demo_cpucell_c --sim-device cpu
        for i in 1 2; do
          run demo_split_warm$i $D --out $R/demo_split_w$i
          run demo_cpucell_warm$i $D --out $R/demo_cpucell_w$i --sim-device cpu
        done
        if [ $step = split_final ]; then  # and a profile of a warm split run
          run demo_split_prof python3 -m cProfile -o $R/demo_split.prof -m s2g_jax.cli demo --out $R/demo_split_f --no-plot
          run demo_split_plot python3 -m s2g_jax.cli demo --out $R/demo_split_p
        else
          run demo_split_plot python3 -m s2g_jax.cli demo --out $R/demo_split_p
          run demo_cpucell_plot python3 -m s2g_jax.cli demo --out $R/demo_cpucell_p --sim-device cpu
          run demo_cpuonly_cold env JAX_PLATFORMS=cpu $D --out $R/demo_cpuonly_c
          run demo_cpuonly_warm env JAX_PLATFORMS=cpu $D --out $R/demo_cpuonly_w
          run demo_cpuonly_plot env JAX_PLATFORMS=cpu python3 -m s2g_jax.cli demo --out $R/demo_cpuonly_p
        fi ;;
  cold_flags) D="python3 -m s2g_jax.cli demo --no-plot"  # first runs (empty caches): XLA's GPU autotuning on and off, and the host alone
        run cold_default env S2G_CACHE_DIR=/tmp/cA python3 -m cProfile -o $R/cold_default.prof -m s2g_jax.cli demo --no-plot --out $R/cA_c
        run cold_at0 env S2G_CACHE_DIR=/tmp/cB XLA_FLAGS=--xla_gpu_autotune_level=0 $D --out $R/cB_c
        run warm_default env S2G_CACHE_DIR=/tmp/cA $D --out $R/cA_w
        run warm_at0 env S2G_CACHE_DIR=/tmp/cB XLA_FLAGS=--xla_gpu_autotune_level=0 $D --out $R/cB_w
        run warm_prof env S2G_CACHE_DIR=/tmp/cA python3 -m cProfile -o $R/warm_default.prof -m s2g_jax.cli demo --no-plot --out $R/cA_p
        run cold_cpuonly env S2G_CACHE_DIR=/tmp/cC JAX_PLATFORMS=cpu $D --out $R/cC_c ;;
  sense_split) D="python3 -m s2g_jax.cli demo --no-plot"  # split with the sense on the host and the exported refinement (new) against b73fb21's split (old, a copy in _old/), first runs then warm, and the host alone
        O="cd _old && PYTHONPATH=/tmp/site python3 -m s2g_jax.cli demo --no-plot"
        run probe_held0 python3 dev/probe_compile.py --rows fused-held0_const
        run old_cold env S2G_CACHE_DIR=/tmp/cO bash -c "$O --out $R/cO_c"
        run new_cold env S2G_CACHE_DIR=/tmp/cN $D --out $R/cN_c
        for i in 1 2; do
          run old_warm$i env S2G_CACHE_DIR=/tmp/cO bash -c "$O --out $R/cO_w$i"
          run new_warm$i env S2G_CACHE_DIR=/tmp/cN $D --out $R/cN_w$i
        done
        run host_cold env S2G_CACHE_DIR=/tmp/cH JAX_PLATFORMS=cpu $D --out $R/cH_c
        run host_warm env S2G_CACHE_DIR=/tmp/cH JAX_PLATFORMS=cpu $D --out $R/cH_w
        run new_plot env S2G_CACHE_DIR=/tmp/cN python3 -m s2g_jax.cli demo --out $R/cN_p ;;
  demo_fine|demo_fine_b) D="python3 -m s2g_jax.cli demo --no-plot"  # the 2 cm demo (default since 2026-12-25): first runs then warm, split (auto) and the host alone; demo_fine adds all on the GPU, the 5 cm mesh and the pictures (demo_fine_b: a second card)
        run fine_cold env S2G_CACHE_DIR=/tmp/cF $D --out $R/cF_c
        run fine_warm1 env S2G_CACHE_DIR=/tmp/cF $D --out $R/cF_w1
        run fine_cpu_cold env S2G_CACHE_DIR=/tmp/cP JAX_PLATFORMS=cpu $D --out $R/cP_c
        run fine_warm2 env S2G_CACHE_DIR=/tmp/cF $D --out $R/cF_w2
        run fine_cpu_warm env S2G_CACHE_DIR=/tmp/cP JAX_PLATFORMS=cpu $D --out $R/cP_w
        if [ $step = demo_fine ]; then
          run fine_gpu_cold env S2G_CACHE_DIR=/tmp/cF $D --sim-device default --out $R/cG_c
          run fine_gpu_warm env S2G_CACHE_DIR=/tmp/cF $D --sim-device default --out $R/cG_w
          run coarse_cold env S2G_CACHE_DIR=/tmp/cF $D --spacing 0.05 --out $R/cC_c
          run coarse_warm env S2G_CACHE_DIR=/tmp/cF $D --spacing 0.05 --out $R/cC_w
          run fine_plot env S2G_CACHE_DIR=/tmp/cF python3 -m s2g_jax.cli demo --out $R/cF_p
        fi ;;
  demo2cm_pm) G=../s2g_jax/assets/servo_gains.json; E=../s2g_jax/assets/tshirt_short_full.s2g  # the demo's 2 cm setup: a print model fitted on Full's estimates, then 100 trials board against predicted marks
        S="--spacing 0.02 --ticks 12 --steps-per-tick 150 --gains $G"
        export XLA_PYTHON_CLIENT_PREALLOCATE=false
        run pm2_fit bash -c "cd experiments && python3 print_model.py --garment M-short --trials 90 --batch-size 90 --seed 1 $S --estimator $E --out $R/print_model_demo2cm_M-short.npz"
        A="--garments M-short --methods global $S --trials ${ALIGN_TRIALS:-100} --batch-size ${ALIGN_TRIALS:-100} --estimators $E --labels Full"
        run pm2_board bash -c "cd experiments && python3 alignment.py $A --regions board --out $R/pm2_board" &
        run pm2_print bash -c "cd experiments && python3 alignment.py $A --regions print --print-model $R/print_model_demo2cm_M-short.npz --out $R/pm2_print" &
        wait ;;
  demo_final) D="python3 -m s2g_jax.cli demo"  # the default demo, cold then warm, without and with the pictures
        run demo_final_cold $D --out $R/final_c --no-plot
        run demo_final_warm $D --out $R/final_w --no-plot
        run demo_final_plot $D --out $R/final_p ;;
  demo) run demo_default python3 -m s2g_jax.cli demo --out $R/demo_default --no-plot --sim-device default --no-compile-cache
        run demo_auto_cold python3 -m s2g_jax.cli demo --out $R/demo_auto_c1 --no-plot --sim-device auto
        run demo_auto_warm python3 -m s2g_jax.cli demo --out $R/demo_auto_c2 --no-plot --sim-device auto ;;
  demo_fused) run demo_fused_cold python3 -m s2g_jax.cli demo --out $R/demo_fused_c1 --no-plot --sim-device default --distance-pass fused
        run demo_fused_warm python3 -m s2g_jax.cli demo --out $R/demo_fused_c2 --no-plot --sim-device default --distance-pass fused
        run demo_auto_warm python3 -m s2g_jax.cli demo --out $R/demo_auto_c2 --no-plot --sim-device auto ;;
  demo_cmp) run demo_gpu_cold python3 -m s2g_jax.cli demo --out $R/demo_gpu_c1 --no-plot --sim-device default
        run demo_gpu_warm python3 -m s2g_jax.cli demo --out $R/demo_gpu_c2 --no-plot --sim-device default
        run demo_cpucell_cold python3 -m s2g_jax.cli demo --out $R/demo_cpucell_c1 --no-plot --sim-device cpu
        run demo_cpucell_warm python3 -m s2g_jax.cli demo --out $R/demo_cpucell_c2 --no-plot --sim-device cpu ;;
  demo_auto) run demo_auto_cold python3 -m s2g_jax.cli demo --out $R/demo_auto_c1 --no-plot --sim-device auto
        run demo_auto_warm python3 -m s2g_jax.cli demo --out $R/demo_auto_c2 --no-plot --sim-device auto ;;
  demo_dev) CB="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,DYNAMIC_SLICE_FUSION,WHILE,CONDITIONAL"
        run demo_dev_cold python3 -m s2g_jax.cli demo --out $R/demo_dev_c1 --no-plot --sim-device default
        run demo_dev_warm python3 -m s2g_jax.cli demo --out $R/demo_dev_c2 --no-plot --sim-device default
        run demo_cb_cold env XLA_FLAGS=$CB python3 -m s2g_jax.cli demo --out $R/demo_cb_c1 --no-plot --sim-device default
        run demo_cb_warm env XLA_FLAGS=$CB python3 -m s2g_jax.cli demo --out $R/demo_cb_c2 --no-plot --sim-device default ;;
  tune40) run tune40 timeout ${TUNE_LIMIT:-540} python3 -m s2g_jax.cli tune --out $R/tune40 --method global --regions board \
        --spacing 0.05 --num-ticks 40 --steps-per-tick 180 --stall-ratio 0.8 1.0 \
        --candidates ${CANDS:-128} --trials-per-candidate 4 --batch-size 256 --finalists ${FINAL:-8} --validation-trials ${VALN:-24} ;;
  align_est) run align_est bash -c "cd experiments && python3 alignment.py --garments M-short --methods global,hierarchical --regions board --estimators truth,../s2g_jax/assets/tshirt_short_full.s2g,models/tshirt_short_wo_s.s2g --labels truth,Full,WoS --trials 100 --batch-size 100 --out $R/align_est" ;;
  align_gains) G=../s2g_jax/assets/servo_gains.json
        run align_gains bash -c "cd experiments && python3 alignment.py --garments M-short --methods global,hierarchical --regions board --estimators truth,../s2g_jax/assets/tshirt_short_full.s2g,models/tshirt_short_wo_s.s2g --labels truth,Full,WoS --trials 100 --batch-size 100 --gains $G --out $R/align_gains"
        run align_long bash -c "cd experiments && python3 alignment.py --garments M-long --methods global --regions board --estimators truth,../s2g_jax/assets/tshirt_long_full.s2g --labels truth,Full --trials 100 --batch-size 100 --gains $G --out $R/align_long" ;;
  esac
done
log ALLDONE
