#!/usr/bin/env bash
# FlyBy workers on a Slurm cluster: one worker per allocated GPU node, each
# claiming jobs from a FlyBy server over HTTP (the server runs elsewhere,
# e.g. under systemd or Kubernetes; workers never touch its database).
#
#   export FLYBY_SERVER=https://HOST:8080
#   export FLYBY_WORKER_TOKEN_FILE=$HOME/.flyby/worker-token   # mode 0600, one line
#   sbatch --nodes=4 deploy/slurm/flyby-workers.sbatch
#
# (or FLYBY_WORKER_TOKEN=... itself; FLYBY_CA_FILE=... for an internal CA.)
# The environment is passed on to sbatch and from there to every worker
# (Slurm's default --export=ALL), so the token never appears on a command
# line; a token file on the shared home directory keeps it out of the job's
# environment too. `flyby` must be on PATH on the compute nodes.
#
# Stopping: 180 s before the time limit Slurm sends SIGTERM to this script
# (--signal=B:TERM@180), which passes it on to the workers; each stops
# claiming and finishes its running job within --grace-s (120 s) or hands
# its lease back to the server. To stop early the same way:
#   scancel --signal=TERM JOBID
# (that signals the workers directly). A plain `scancel JOBID` sends SIGKILL
# after Slurm's KillWait (usually 30 s), which may cut a job short; the
# server requeues such jobs only when their leases expire.
#
#SBATCH --job-name=flyby-workers
#SBATCH --nodes=1
#SBATCH --ntasks-per-node=1
#SBATCH --gres=gpu:1
#SBATCH --cpus-per-task=8
#SBATCH --time=24:00:00
#SBATCH --signal=B:TERM@180
#SBATCH --output=flyby-workers-%j.out

set -euo pipefail

die() {
  echo "flyby-workers: $*" >&2
  exit 1
}

[ -n "${SLURM_JOB_ID:-}" ] \
  || die "not inside a Slurm job; submit this script with sbatch"
[ -n "${FLYBY_SERVER:-}" ] \
  || die "FLYBY_SERVER is not set; export the server's URL, e.g. FLYBY_SERVER=http://HOST:8080, before sbatch"
[ -n "${FLYBY_WORKER_TOKEN:-}" ] || [ -r "${FLYBY_WORKER_TOKEN_FILE:-}" ] \
  || die "neither FLYBY_WORKER_TOKEN_FILE (a readable file) nor FLYBY_WORKER_TOKEN is set; export one before sbatch"
command -v flyby >/dev/null \
  || die "flyby is not on PATH (install it, or export PATH=/path/to/bin:\$PATH before sbatch)"
export FLYBY_SERVER
export FLYBY_LOG="${FLYBY_LOG:-info}"

nodes="${SLURM_JOB_NUM_NODES:-1}"
echo "flyby-workers: job ${SLURM_JOB_ID:-?}, ${nodes} node(s), server ${FLYBY_SERVER}"

# SIGTERM for this shell goes to the workers through scancel, not to srun:
# srun answers SIGTERM with "forcing job termination" and SIGKILLs its tasks
# at once, while `scancel --signal=TERM JOB` (no --batch, no --full) signals
# only the job's steps, i.e. each worker, and srun waits for them.
trap 'echo "flyby-workers: SIGTERM, asking the workers to hand back their jobs" >&2
      scancel --signal=TERM "${SLURM_JOB_ID}" || true' TERM

# One task per node, each with the node's GPU and the job's CPUs; in the
# background so that this shell can take the signal while waiting.
srun --nodes="${nodes}" --ntasks="${nodes}" --ntasks-per-node=1 --gres=gpu:1 \
  --cpus-per-task="${SLURM_CPUS_PER_TASK:-1}" --kill-on-bad-exit=0 \
  flyby worker --backend auto --concurrency 1 --grace-s 120 &
srun_pid=$!

# `wait` returns early when the trap runs; wait again until srun (and so
# every worker) has exited, and end with its status.
status=0
wait "${srun_pid}" || status=$?
while kill -0 "${srun_pid}" 2>/dev/null; do
  status=0
  wait "${srun_pid}" || status=$?
done
exit "${status}"
