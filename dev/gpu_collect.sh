#!/usr/bin/env bash
# Wait up to $1 s for dev/gpu_job.sh to finish, then pack /tmp/res (no checkpoints)
# into $OUT/res.tar, the folder the remote machine sends back.
end=$(( $(date +%s) + ${1:-60} ))
while [ $(date +%s) -lt $end ] && ! grep -q ALLDONE /tmp/res/job.log 2>/dev/null; do sleep 5; done
cat /tmp/res/job.log
for f in /tmp/res/*.log; do echo "== $f"; tail -c 1500 $f; done
tar -C /tmp -cf $OUT/res.tar --exclude='*/checkpoints*' --exclude='*/ckpt*' res 2>/dev/null
ls -la $OUT
