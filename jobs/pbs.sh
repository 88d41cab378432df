#!/bin/bash
# Run a hopperflow campaign across nodes under PBS Pro / OpenPBS (Torque: adapt the -l lines),
# resubmitting itself until it is complete. PBS scripts take no arguments, so the grid file
# is passed in the environment:
#
#     qsub -v GRID=examples/kondic2013.toml jobs/pbs.sh        # from the repository root
#
# - PBS has no pre-walltime signal, so a watchdog sends SIGUSR1 to mpirun (which forwards it
#   to every rank) HOPPERFLOW_WARN_SECONDS (default 600) before the walltime: running
#   realizations checkpoint and the ranks exit with status 3; the job then resubmits itself.
#   SIGTERM at the walltime itself is handled the same way, if anything is still running.
# - Numba's cache on node-local disk ($TMPDIR or /tmp), filled once per node
#   (`campaign warm`); HDF5 file locking off (see docs/clusters.md).
#   HOPPERFLOW_VENV, HOPPERFLOW_MODULES, HOPPERFLOW_MAX_SUBMITS: as in jobs/slurm.sh.
#
#PBS -N hopperflow
#PBS -l select=2:ncpus=32:mpiprocs=32
#PBS -l walltime=24:00:00
#PBS -j oe

set -uo pipefail
: "${GRID:?submit with qsub -v GRID=path/to/grid.toml jobs/pbs.sh}"
cd "${PBS_O_WORKDIR:-.}"

if [ -n "${HOPPERFLOW_MODULES:-}" ]; then
    module load ${HOPPERFLOW_MODULES}
fi
VENV=${HOPPERFLOW_VENV:-$PWD/.venv}
source "$VENV/bin/activate"

export NUMBA_CACHE_DIR="${TMPDIR:-/tmp}/hopperflow-numba-${PBS_JOBID%%.*}"
export HDF5_USE_FILE_LOCKING=FALSE
export OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1
SUBMIT=${HOPPERFLOW_SUBMIT:-1}
MAX_SUBMITS=${HOPPERFLOW_MAX_SUBMITS:-20}
NODES=$(sort -u "$PBS_NODEFILE" | wc -l)
RANKS=$(wc -l < "$PBS_NODEFILE")
echo "== $(date -u +%FT%TZ) job ${PBS_JOBID} (submission ${SUBMIT}/${MAX_SUBMITS}):" \
     "${NODES} nodes, ${RANKS} ranks, grid ${GRID}"

# A bad grid file fails here, in a second, not after every node has compiled the kernels.
campaign plan "$GRID" > /dev/null || exit 2

# Compile (or load) the kernels once per node into its local cache.
mpirun -n "$NODES" --map-by ppr:1:node campaign warm 2>/dev/null \
    || mpirun -n "$NODES" -ppn 1 campaign warm || exit 1

# Walltime in seconds, from the job's own resource list.
walltime=$(qstat -f "$PBS_JOBID" | awk -F' = ' '/Resource_List.walltime/{print $2}')
IFS=: read -r h m s <<< "${walltime:-24:00:00}"
seconds=$((10#$h * 3600 + 10#$m * 60 + 10#$s))
warn=$((seconds - ${HOPPERFLOW_WARN_SECONDS:-600}))

mpirun -n "$RANKS" campaign "$GRID" &
launcher=$!
( sleep "$warn" && kill -USR1 "$launcher" 2>/dev/null ) &
watchdog=$!
trap 'kill -TERM "$launcher" 2>/dev/null' TERM
wait "$launcher"
status=$?
while kill -0 "$launcher" 2>/dev/null; do  # a trapped signal interrupted wait: wait again
    wait "$launcher"
    status=$?
done
kill "$watchdog" 2>/dev/null

case $status in
    0) echo "== campaign complete" ;;
    1) echo "== campaign complete; some realizations failed (campaign status <output>)" ;;
    3) if [ "$SUBMIT" -lt "$MAX_SUBMITS" ]; then
           echo "== campaign interrupted (walltime); resubmitting"
           qsub -v "GRID=${GRID},HOPPERFLOW_SUBMIT=$((SUBMIT + 1)),HOPPERFLOW_MAX_SUBMITS=${MAX_SUBMITS},HOPPERFLOW_VENV=${VENV},HOPPERFLOW_MODULES=${HOPPERFLOW_MODULES:-}" \
               "${HOPPERFLOW_JOB_SCRIPT:-$PWD/jobs/pbs.sh}"
       else
           echo "== campaign interrupted; ${MAX_SUBMITS} submissions reached, not resubmitting"
       fi ;;
    *) echo "== campaign stopped with status $status; not resubmitting" ;;
esac
# The node-local Numba cache goes with the job (as in slurm.sh).
mpirun -n "$NODES" --map-by ppr:1:node rm -rf "$NUMBA_CACHE_DIR" 2>/dev/null \
    || mpirun -n "$NODES" -ppn 1 rm -rf "$NUMBA_CACHE_DIR" || true
exit $status
