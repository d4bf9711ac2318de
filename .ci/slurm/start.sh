#!/usr/bin/env bash
# Start a throw-away one-node Slurm cluster (Debian 12's Slurm 22.05 + MUNGE) for CI.
#
#   usage: start.sh [SCRATCH_DIR]          (default: /tmp/shakerd-slurm)
#   then:  eval "$(bash .ci/slurm/start.sh /tmp/ci-slurm)"     # or: . /tmp/ci-slurm/env.sh
#
# Runs as root, needs no systemd/init: installs the packages if missing, creates a MUNGE key
# if missing, starts munged, slurmctld and slurmd as root daemons whose pid, state, spool,
# socket and log files all live in SCRATCH_DIR, and waits until the node is idle.
# Progress goes to stderr; stdout carries only the `export ...` lines for the caller to eval
# (they are also written to SCRATCH_DIR/env.sh). On failure it prints the daemons' logs and
# exits non-zero. stop.sh SCRATCH_DIR stops what this started.
#
# Re-running it on a scratch dir whose daemons are alive keeps them and just re-checks the
# node. A fresh start clears any job state a previous run left in SCRATCH_DIR (slurmctld -c).
#
# Environment knobs (all optional):
#   SLURM_CI_TIMEOUT      seconds to wait for the node to become idle (default 60)
#   SLURM_CI_CTLD_PORT    slurmctld port (default 6817)
#   SLURM_CI_SLURMD_PORT  slurmd port (default 6818)
#   SLURM_CI_CRED_EXPIRE  AuthInfo cred_expire: a requeued batch job becomes eligible
#                         cred_expire+1 s after its previous run finished. Default 10; Slurm's
#                         own default is 120; values below 5 are rejected by Slurm (it then
#                         logs "AuthInfo=cred_expire=N invalid" and uses 120); "none" leaves
#                         it out of slurm.conf.
#   SLURM_CI_SCHED_PARAMS SchedulerParameters (default sched_interval=1: the main scheduling
#                         loop runs every second, so a requeued job starts as soon as it is
#                         eligible; with Slurm's default of 60 s it waited 13-27 s longer)
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
scratch="${1:-/tmp/shakerd-slurm}"
timeout="${SLURM_CI_TIMEOUT:-60}"
ctld_port="${SLURM_CI_CTLD_PORT:-6817}"
slurmd_port="${SLURM_CI_SLURMD_PORT:-6818}"
cred_expire="${SLURM_CI_CRED_EXPIRE:-10}"
sched_params="${SLURM_CI_SCHED_PARAMS:-sched_interval=1}"

log() { echo "slurm/start: $*" >&2; }
# On failure: show the logs, then stop whatever this cluster has running (unless
# SLURM_CI_KEEP_ON_FAILURE=1), so that a failed start leaves no daemon behind.
die() {
  log "ERROR: $*"
  dump_logs
  if [[ "${SLURM_CI_KEEP_ON_FAILURE:-0}" != 1 && -d "$scratch/run" ]]; then
    bash "$here/stop.sh" "$scratch" >&2 || true
  fi
  exit 1
}
# Does something accept TCP connections on 127.0.0.1:$1?
port_busy() { (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null; }

dump_logs() {
  local f
  for f in "$scratch/log/munged.log" "$scratch/log/slurmctld.log" "$scratch/log/slurmd.log" \
           "$scratch/log/slurmctld.stderr" "$scratch/log/slurmd.stderr" "$scratch/log/munged.stderr"; do
    if [[ -s "$f" ]]; then
      echo "----- $f (last 60 lines) -----" >&2
      tail -n 60 "$f" >&2 || true
    fi
  done
  if [[ -n "${SLURM_CONF:-}" && -f "${SLURM_CONF}" ]] && pid_alive "$scratch/run/slurmctld.pid" slurmctld; then
    echo "----- scontrol show node -----" >&2
    timeout 10 scontrol show node >&2 2>&1 || true
  fi
}

# Is the process named in pid file $1 alive (and is it the program $2)?
pid_alive() {
  local pidfile="$1" prog="$2" pid
  [[ -s "$pidfile" ]] || return 1
  pid="$(cat "$pidfile" 2>/dev/null)" || return 1
  [[ "$pid" =~ ^[0-9]+$ ]] || return 1
  [[ -r "/proc/$pid/comm" ]] || return 1
  [[ "$(cat "/proc/$pid/comm" 2>/dev/null)" == "$prog"* ]]
}

[[ "$(id -u)" == 0 ]] || { echo "slurm/start: must run as root" >&2; exit 1; }
case "$scratch" in /*) ;; *) scratch="$PWD/$scratch" ;; esac

mkdir -p "$scratch/log"

# ---------------------------------------------------------------- packages
pkgs=(slurmctld slurmd slurm-client munge)
missing=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
done
if ((${#missing[@]})); then
  log "installing ${missing[*]} (apt-get)"
  t0=$SECONDS
  # policy-rc.d (if any) and the lack of an init system keep postinst from starting daemons;
  # any it did start would use the default /etc/slurm config, not ours.
  # A fresh machine's package lists may be empty or old: update them first.
  apt-get update >"$scratch/log/apt-update.log" 2>&1 ||
    { tail -n 40 "$scratch/log/apt-update.log" >&2; die "apt-get update failed"; }
  DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
    slurmctld slurmd slurm-client munge >"$scratch/log/apt.log" 2>&1 ||
    { tail -n 40 "$scratch/log/apt.log" >&2; die "apt-get install failed"; }
  log "installed in $((SECONDS - t0)) s"
fi
for c in munged mungekey slurmctld slurmd sinfo scontrol sbatch; do
  command -v "$c" >/dev/null || die "$c not found after install"
done

# ---------------------------------------------------------------- scratch layout
mkdir -p "$scratch"/{state,spool,run,log,munge}
chmod 0755 "$scratch" "$scratch"/{state,spool,run,log}
conf="$scratch/slurm.conf"
export SLURM_CONF="$conf"

# ---------------------------------------------------------------- munge
munge_user=root
if id munge >/dev/null 2>&1; then munge_user=munge; fi
keyfile=/etc/munge/munge.key
if [[ ! -s "$keyfile" ]]; then
  log "creating MUNGE key $keyfile"
  install -d -m 0700 -o "$munge_user" -g "$(id -gn "$munge_user")" /etc/munge
  mungekey --create --keyfile="$keyfile" --force
  chmod 0400 "$keyfile"
fi
# munged insists on owning its key (the package's postinst makes it munge's already).
if [[ "$(stat -c %U "$keyfile")" != "$munge_user" ]]; then
  chown "$munge_user:$(id -gn "$munge_user")" "$keyfile"
fi
msock="$scratch/munge/munge.socket.2"
mpid="$scratch/run/munged.pid"
# munged refuses group/world-writable directories for its socket, pid, log and seed files,
# and must own them when it does not run as root.
chown "$munge_user:$(id -gn "$munge_user")" "$scratch/munge"
chmod 0755 "$scratch/munge"
if pid_alive "$mpid" munged && munge -n -S "$msock" 2>/dev/null | unmunge -S "$msock" >/dev/null 2>&1; then
  log "munged already running (pid $(cat "$mpid"))"
else
  rm -f "$mpid" "$msock" "$msock.lock"
  log "starting munged as $munge_user"
  # The pid file is written by munged itself into a dir it owns; copy it to run/ afterwards.
  margs=(--socket="$msock" --key-file="$keyfile" --pid-file="$scratch/munge/munged.pid"
         --log-file="$scratch/munge/munged.log" --seed-file="$scratch/munge/munged.seed")
  if [[ "$munge_user" == root ]]; then
    munged --force "${margs[@]}" 2>"$scratch/log/munged.stderr" || die "munged failed to start"
  else
    runuser -u munge -- munged "${margs[@]}" 2>"$scratch/log/munged.stderr" ||
      die "munged failed to start"
  fi
  for _ in $(seq 1 50); do
    [[ -s "$scratch/munge/munged.pid" ]] && break
    sleep 0.1
  done
  cp "$scratch/munge/munged.pid" "$mpid" 2>/dev/null || die "munged wrote no pid file"
  ln -sf "$scratch/munge/munged.log" "$scratch/log/munged.log"
fi
munge -n -S "$msock" | unmunge -S "$msock" >/dev/null || die "munge round trip failed"

# ---------------------------------------------------------------- slurm.conf
nodename="$(hostname -s)"
cpus="$(nproc)"
mem_total_mb=$(($(awk '/^MemTotal:/ {print $2}' /proc/meminfo) / 1024))
memory_mb=$((mem_total_mb * 95 / 100))
# Placeholders are filled on setting lines only; the template's comments keep their names.
sed -e "/^#/!{s|@SCRATCH@|$scratch|g; s|@NODENAME@|$nodename|g; s|@CPUS@|$cpus|g}" \
    -e "/^#/!{s|@MEMORY_MB@|$memory_mb|g; s|@CTLD_PORT@|$ctld_port|g}" \
    -e "/^#/!{s|@SLURMD_PORT@|$slurmd_port|g; s|@CRED_EXPIRE@|$cred_expire|g}" \
    -e "/^#/!{s|,cred_expire=none||; s|@SCHED_PARAMS@|$sched_params|g}" \
    "$here/slurm.conf.in" >"$conf.new"
if grep -v '^#' "$conf.new" | grep -q '@[A-Z_]*@'; then die "unfilled placeholder in $conf.new"; fi
if [[ -f "$conf" ]] && ! cmp -s "$conf" "$conf.new" &&
   { pid_alive "$scratch/run/slurmctld.pid" slurmctld || pid_alive "$scratch/run/slurmd.pid" slurmd; }; then
  log "slurm.conf changed while daemons run: run stop.sh $scratch first"
fi
mv -f "$conf.new" "$conf"

# ---------------------------------------------------------------- slurmctld, slurmd
if pid_alive "$scratch/run/slurmctld.pid" slurmctld; then
  log "slurmctld already running (pid $(cat "$scratch/run/slurmctld.pid"))"
else
  rm -f "$scratch/run/slurmctld.pid"
  if port_busy "$ctld_port"; then
    die "port $ctld_port is in use (another slurmctld? set SLURM_CI_CTLD_PORT)"
  fi
  log "starting slurmctld (node $nodename, $cpus CPUs, ${memory_mb} MiB)"
  # -c: forget jobs and node state from an earlier run in this scratch dir.
  slurmctld -c -f "$conf" 2>"$scratch/log/slurmctld.stderr" || die "slurmctld failed to start"
fi
if pid_alive "$scratch/run/slurmd.pid" slurmd; then
  log "slurmd already running (pid $(cat "$scratch/run/slurmd.pid"))"
else
  rm -f "$scratch/run/slurmd.pid"
  if port_busy "$slurmd_port"; then
    die "port $slurmd_port is in use (another slurmd? set SLURM_CI_SLURMD_PORT)"
  fi
  log "starting slurmd"
  slurmd -f "$conf" -N "$nodename" 2>"$scratch/log/slurmd.stderr" || die "slurmd failed to start"
fi

# ---------------------------------------------------------------- wait for an idle node
deadline=$((SECONDS + timeout))
state=""
while :; do
  state="$(timeout 5 sinfo -h -N -n "$nodename" -o '%T' 2>/dev/null | head -n1 || true)"
  # "idle" (or "mixed"/"allocated" when re-run with jobs already going); anything with a
  # '*' (not responding), down, drain or invalid is not ready.
  case "$state" in
    idle|mixed|allocated|completing) break ;;
  esac
  if ((SECONDS >= deadline)); then
    die "node $nodename not idle after ${timeout} s (state: '${state:-no answer}')"
  fi
  pid_alive "$scratch/run/slurmctld.pid" slurmctld || { sleep 1; pid_alive "$scratch/run/slurmctld.pid" slurmctld || die "slurmctld died"; }
  pid_alive "$scratch/run/slurmd.pid" slurmd || { sleep 1; pid_alive "$scratch/run/slurmd.pid" slurmd || die "slurmd died"; }
  sleep 0.5
done
log "node $nodename is $state (scratch $scratch)"

printf 'export SLURM_CONF=%q\n' "$conf" >"$scratch/env.sh"
cat "$scratch/env.sh"
