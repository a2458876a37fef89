#!/bin/bash
# Generate a VEGA-Bench job on a SLURM allocation: the coordinator on the first node (as the Zenoh router),
# one worker per node using all of its cores, shards pulled into $OUT at the end.
#
#   sbatch --nodes=8 deploy/slurm/vega-job.sbatch job.toml /shared/out
#
#SBATCH --job-name=vega
#SBATCH --nodes=4
#SBATCH --ntasks-per-node=1
#SBATCH --exclusive
#SBATCH --time=12:00:00
#SBATCH --output=vega-%j.log
set -euo pipefail

SPEC=${1:?usage: sbatch vega-job.sbatch JOB.toml OUT_DIR}
OUT=${2:?usage: sbatch vega-job.sbatch JOB.toml OUT_DIR}
VEGA=${VEGA:-vega}
PORT=${VEGA_PORT:-7447}
COORD_HOST=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n1)
ENDPOINT="tcp/${COORD_HOST}:${PORT}"
STATE=${VEGA_STATE:-$OUT/.vega-coordinator}
mkdir -p "$OUT"

# Coordinator (router) on the first node; its state survives a requeue of this batch job.
srun --nodes=1 --ntasks=1 --nodelist="$COORD_HOST" --overlap \
  "$VEGA" coordinator --listen "tcp/0.0.0.0:${PORT}" --state "$STATE" &
COORD=$!

JOB=$("$VEGA" submit "$SPEC" --connect "$ENDPOINT" --wait 60)
echo "vega job $JOB on $ENDPOINT"

# One worker per node (the first node too), all cores each; node-local scratch for shards in flight.
srun --nodes="$SLURM_NNODES" --ntasks-per-node=1 --overlap \
  bash -c "exec \"$VEGA\" worker --connect \"$ENDPOINT\" --threads \"\${SLURM_CPUS_ON_NODE:-0}\" --work-dir \"\${TMPDIR:-/tmp}/vega-worker-\$SLURM_JOB_ID\" --exit-when-idle 60" &
WORKERS=$!

# Follow progress, pulling shards as they finish; returns when the job is done.
"$VEGA" pull "$JOB" --to "$OUT" --connect "$ENDPOINT" --follow
"$VEGA" status "$JOB" --connect "$ENDPOINT" --json > "$OUT/status.json"
"$VEGA" status "$JOB" --connect "$ENDPOINT"

kill -TERM "$WORKERS" 2>/dev/null || true
wait "$WORKERS" 2>/dev/null || true
kill -TERM "$COORD" 2>/dev/null || true
wait "$COORD" 2>/dev/null || true
