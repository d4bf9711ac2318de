#!/usr/bin/env bash
# Stop the one-node CI Slurm cluster that start.sh started in SCRATCH_DIR.
#
#   usage: stop.sh [SCRATCH_DIR]          (default: /tmp/shakerd-slurm)
#
# Cancels every job still known to it, kills job steps that outlive that, then stops slurmd,
# slurmctld (and its slurmscriptd) and munged, each by the pid in SCRATCH_DIR/run, and waits
# for them to exit (SIGKILL after a grace period). Only processes tied to SCRATCH_DIR are
# touched: a system Slurm/MUNGE, if any, is left alone. Leaves SCRATCH_DIR's files (logs,
# jobcomp.txt) in place. Exits 0 when nothing of this cluster runs any more, else 1.
set -uo pipefail

scratch="${1:-/tmp/shakerd-slurm}"
case "$scratch" in /*) ;; *) scratch="$PWD/$scratch" ;; esac
conf="$scratch/slurm.conf"
run="$scratch/run"
grace="${SLURM_CI_STOP_GRACE:-20}"          # s between SIGTERM and SIGKILL for a daemon
job_grace="${SLURM_CI_STOP_JOB_GRACE:-10}"  # s cancelled jobs get before their steps are killed

log() { echo "slurm/stop: $*" >&2; }

# Is pid $1 a live (not zombie) process? The state follows the last ')' in /proc/PID/stat.
alive() {
  local st=""
  [[ -n "$1" ]] && { read -r st <"/proc/$1/stat"; } 2>/dev/null || return 1
  st="${st##*) }"
  [[ "${st:0:1}" != Z ]]
}

# pid from pid file $1 if that process is alive and is program $2.
pid_of() {
  local pid
  [[ -s "$1" ]] || return 1
  pid="$(cat "$1" 2>/dev/null)"
  [[ "$pid" =~ ^[0-9]+$ ]] && alive "$pid" || return 1
  [[ "$(cat "/proc/$pid/comm" 2>/dev/null)" == "$2"* ]] || return 1
  echo "$pid"
}

children_of() { # direct children of pid $1
  local st d
  for d in /proc/[0-9]*; do
    st=""
    { read -r st <"$d/stat"; } 2>/dev/null || continue
    st="${st##*) }"                # "S PPID PGRP ..."
    st="${st#* }"
    [[ "${st%% *}" == "$1" ]] && echo "${d#/proc/}"
  done
}

# Does pid dir $1 hold a file under the scratch dir open (e.g. our slurmd.log)?
opens_scratch() {
  local fd
  for fd in "$1"/fd/*; do
    [[ "$(readlink "$fd" 2>/dev/null)" == "$scratch"/* ]] && return 0
  done
  return 1
}

# slurmstepd processes of this cluster: slurmd started them with our SLURM_CONF in their
# environment and our slurmd.log open.
our_stepds() {
  local d c
  for d in /proc/[0-9]*; do
    c=""
    { read -r c <"$d/comm"; } 2>/dev/null
    [[ "$c" == slurmstepd ]] || continue
    if { tr '\0' '\n' <"$d/environ"; } 2>/dev/null | grep -qxF "SLURM_CONF=$conf" || opens_scratch "$d"; then
      echo "${d#/proc/}"
    fi
  done
}

descendants() { # pid $1 and all its descendants
  local c
  echo "$1"
  for c in $(children_of "$1"); do descendants "$c"; done
}

# Send TERM to the pids given, wait up to $grace s, then KILL what is left and wait again.
stop_pids() {
  local name="$1"; shift
  local pids=("$@") p left t
  ((${#pids[@]})) || return 0
  log "stopping $name (pid ${pids[*]})"
  kill -TERM "${pids[@]}" 2>/dev/null
  for ((t = 0; t < grace * 10; t++)); do
    left=()
    for p in "${pids[@]}"; do alive "$p" && left+=("$p"); done
    ((${#left[@]})) || return 0
    sleep 0.1
  done
  log "$name still running after ${grace} s: SIGKILL ${left[*]}"
  kill -KILL "${left[@]}" 2>/dev/null
  pids=("${left[@]}")
  for ((t = 0; t < 50; t++)); do
    left=()
    for p in "${pids[@]}"; do alive "$p" && left+=("$p"); done
    ((${#left[@]})) || return 0
    sleep 0.1
  done
}

if [[ ! -d "$scratch" ]]; then
  log "no scratch dir $scratch: nothing to stop"
  exit 0
fi
export SLURM_CONF="$conf"

ctld="$(pid_of "$run/slurmctld.pid" slurmctld || true)"
slurmd="$(pid_of "$run/slurmd.pid" slurmd || true)"
munged="$(pid_of "$run/munged.pid" munged || true)"

# 1. Jobs: cancel them all through slurmctld, give their steps a few seconds, then kill
#    whatever of them is left (slurmd does not take running steps down with it).
if [[ -n "$ctld" && -f "$conf" ]]; then
  jobs="$(timeout 10 squeue -h -o '%A' 2>/dev/null | sort -u | tr '\n' ' ')"
  if [[ -n "${jobs// /}" ]]; then
    log "cancelling jobs: $jobs"
    # shellcheck disable=SC2086
    timeout 10 scancel $jobs 2>/dev/null
  fi
fi
# (SECONDS-based deadlines: one scan of /proc takes a noticeable fraction of a second.)
deadline=$((SECONDS + job_grace))
while [[ -n "$(our_stepds)" ]] && ((SECONDS < deadline)); do sleep 0.2; done
stepds="$(our_stepds)"
if [[ -n "$stepds" ]]; then
  victims=()
  for s in $stepds; do mapfile -t -O "${#victims[@]}" victims < <(descendants "$s"); done
  log "killing leftover job steps: ${victims[*]}"
  kill -KILL "${victims[@]}" 2>/dev/null
  deadline=$((SECONDS + 5))
  while [[ -n "$(our_stepds)" ]] && ((SECONDS < deadline)); do sleep 0.2; done
fi

# 2. Daemons, in reverse start order. slurmscriptd is slurmctld's child.
[[ -n "$slurmd" ]] && stop_pids slurmd "$slurmd"
if [[ -n "$ctld" ]]; then
  mapfile -t ctld_kids < <(children_of "$ctld")
  stop_pids slurmctld "$ctld" "${ctld_kids[@]}"
fi
[[ -n "$munged" ]] && stop_pids munged "$munged"

# 3. Verify.
rc=0
for f in slurmd:slurmd slurmctld:slurmctld munged:munged; do
  if pid_of "$run/${f%%:*}.pid" "${f##*:}" >/dev/null; then
    log "ERROR: ${f%%:*} still running"
    rc=1
  fi
done
if [[ -n "$(our_stepds)" ]]; then
  log "ERROR: slurmstepd still running: $(our_stepds | tr '\n' ' ')"
  rc=1
fi
if ((rc == 0)); then
  rm -f "$run"/slurmd.pid "$run"/slurmctld.pid "$run"/munged.pid "$scratch/munge/munged.pid"
  log "stopped (scratch $scratch kept)"
fi
exit "$rc"
