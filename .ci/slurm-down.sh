#!/usr/bin/env bash
# Stop the single-node CI cluster started by .ci/slurm-up.sh (slurmd, slurmctld, munged).
# Safe to run when nothing is running. Leaves packages and the munge key in place.
set -uo pipefail
D="${GALSURVEY_SLURM_DIR:-/tmp/galsurvey-slurm}"
export SLURM_CONF="$D/etc/slurm.conf"

# stop <pidfile>: SIGTERM the daemon, wait up to 10 s, then SIGKILL.
stop() {
  [ -f "$1" ] || return 0
  local pid; pid="$(cat "$1")"
  if kill -0 "$pid" 2>/dev/null; then
    kill "$pid"
    for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.2; done
    kill -0 "$pid" 2>/dev/null && kill -9 "$pid"
  fi
  rm -f "$1"
}

# Cancel all jobs first so no slurmstepd / job processes outlive slurmd.
if [ -f "$SLURM_CONF" ] && command -v scancel >/dev/null \
   && timeout 5 scontrol ping >/dev/null 2>&1; then
  scancel --quiet $(squeue -h -o %i 2>/dev/null) 2>/dev/null || true
  for _ in $(seq 20); do [ -z "$(squeue -h -o %i 2>/dev/null)" ] && break; sleep 0.5; done
fi
stop "$D/run/slurmd.pid"
stop "$D/run/slurmctld.pid"
stop /run/munge/munged.pid
rm -f "$D/env.sh"
echo "slurm-down: stopped"
