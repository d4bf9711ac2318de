#!/usr/bin/env bash
# Smoke test of the CI Slurm cluster and of the batch-script shape the campaign engine uses:
# a job array whose tasks checkpoint on USR1/TERM, exit 75, and are requeued after USR1 only.
#
#   usage: smoke.sh [SCRATCH_DIR]     (the cluster must be up: start.sh SCRATCH_DIR)
#
# Task 0 gets `scancel --batch --signal=USR1` and must come back (Restarts=1, output of both
# runs kept, SLURM_RESTART_COUNT=1) and complete; task 1 gets a plain `scancel` and must end
# CANCELLED without being requeued. Takes about 30 s. Exits non-zero on any mismatch.
set -euo pipefail

scratch="${1:-/tmp/shakerd-slurm}"
export SLURM_CONF="${SLURM_CONF:-$scratch/slurm.conf}"
work="$(mktemp -d "$scratch/smoke.XXXXXX")"
fail() { echo "slurm/smoke: FAIL: $*" >&2; for f in "$work"/*.out; do echo "--- $f" >&2; cat "$f" >&2; done; exit 1; }
log() { echo "slurm/smoke: $*" >&2; }

# Stand-in for `BINARY campaign task DIR ID`: ~10 s of work in 100 steps; on USR1/TERM it saves
# the step reached and exits 75; a later run resumes from that step.
cat >"$work/fakebin" <<'EOF'
#!/bin/bash
dir=$3 id=$4 ck=$3/ckpt.$4
step=$(cat "$ck" 2>/dev/null || echo 0)
stop=""
trap 'stop=${stop:-USR1}' USR1
trap 'stop=TERM' TERM
echo "payload task $id resumes at step $step"
while ((step < 100)); do
  if [[ -n "$stop" ]]; then echo "$step" >"$ck"; echo "payload $stop: checkpoint $step, exit 75"; exit 75; fi
  sleep 0.1
  step=$((step + 1))
done
echo "payload task $id done"
EOF
chmod +x "$work/fakebin"

# The recommended batch-script shape.
cat >"$work/task.sbatch" <<'EOF'
#!/bin/bash
#SBATCH --job-name=campaign-smoke
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output=%x-%A_%a.out
id="${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}"
echo "task $id job $SLURM_JOB_ID start, restart ${SLURM_RESTART_COUNT:-0}"
why=""
trap 'why=${why:-USR1}; kill -USR1 "$child" 2>/dev/null' USR1
trap 'why=TERM; kill -TERM "$child" 2>/dev/null' TERM
"$BINARY" campaign task "$DIR" "$SLURM_ARRAY_TASK_ID" &
child=$!
while :; do
  wait "$child"; rc=$?
  kill -0 "$child" 2>/dev/null || break
done
echo "task $id payload exit $rc (signal ${why:-none})"
if [ "$rc" -eq 75 ] && [ "$why" = USR1 ]; then
  scontrol requeue "$id" && { echo "task $id requeued"; exit 0; }
fi
exit "$rc"
EOF

cd "$work"
jid="$(BINARY="$work/fakebin" DIR="$work" sbatch --parsable --array=0-1 task.sbatch)"
[[ "$jid" =~ ^[0-9]+$ ]] || fail "sbatch --parsable printed '$jid'"
log "submitted array $jid"

started() { grep -q '^payload task' "campaign-smoke-${jid}_$1.out" 2>/dev/null; }
deadline=$((SECONDS + 60))
until started 0 && started 1; do
  ((SECONDS < deadline)) || fail "tasks did not start"
  sleep 0.2
done
sleep 1
# scancel of an array task while the array still has never-started tasks delivers the signal
# but then retries for ~70 s (Slurm 22.05 bug); bound it. Not an issue here, but the same call
# is what the engine will make.
timeout 5 scancel --batch --signal=USR1 "${jid}_0" || true
scancel "${jid}_1"

state() { scontrol -o show job "${jid}_$1" | grep -oE "(JobState|Restarts)=[^ ]+" | tr '\n' ' '; }
deadline=$((SECONDS + 90))
while [[ -n "$(squeue -h -j "$jid" 2>/dev/null)" ]]; do
  ((SECONDS < deadline)) || fail "array not finished after 90 s: $(state 0) / $(state 1)"
  sleep 0.5
done

s0="$(state 0)" s1="$(state 1)"
log "task 0: $s0; task 1: $s1"
[[ "$s0" == "JobState=COMPLETED Restarts=1 " ]] || fail "task 0: $s0"
[[ "$s1" == "JobState=CANCELLED Restarts=0 " ]] || fail "task 1: $s1"
o0="campaign-smoke-${jid}_0.out"
grep -q "start, restart 0" "$o0" || fail "first run's output lost"
grep -q "start, restart 1" "$o0" || fail "no second run / SLURM_RESTART_COUNT"
grep -q "payload task 0 done" "$o0" || fail "task 0 did not finish"
step="$(cat ckpt.0)"
grep -q "resumes at step $step" "$o0" || fail "task 0 did not resume from its checkpoint"
log "ok (requeued task resumed at step $step; cancelled task stayed cancelled)"
rm -rf "$work"
