#!/usr/bin/env bash
# Dev (not shipped): registers and spills of the refinement kernels as ptxas reports
# them. Dumps the PTX of one batch-1 call (XLA's --xla_dump_to), then runs ptxas -v on
# each dumped .ptx file that holds an s2g kernel. Run from the repository root on a GPU
# machine (`dev/gpu_job.sh` step `ptx`); writes into ${1:-/tmp/res}/ptx.
out=${1:-/tmp/res}/ptx; mkdir -p $out
d=/tmp/ptxdump; rm -rf $d
XLA_FLAGS="--xla_dump_to=$d" python3 dev/ncu_refine.py
cp $(grep -l "s2g_refine" $d/*.ptx 2>/dev/null) $out/
PTXAS=$(command -v ptxas || find / -name ptxas -type f 2>/dev/null | head -1)
echo "ptxas: $PTXAS"
for f in $out/*.ptx; do
  echo "== $f"; arch=$(grep -m1 "^.target" $f | awk '{print $2}' | tr -d ,)
  "$PTXAS" -arch=${arch:-sm_90a} -v -o /dev/null $f 2>&1 | grep -B1 -A3 "s2g_refine" | head -40
done
ls -la $out; ls $d | wc -l
