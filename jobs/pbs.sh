#!/bin/bash
# Run a hopperflow campaign across nodes under PBS Pro / OpenPBS (Torque: adapt the -l lines),
# resubmitting itself until it is complete. PBS scripts take no arguments, so the grid file
# (and any campaign options) are passed in the environment:
#
#     qsub -v GRID=examples/kondic2013.toml jobs/pbs.sh        # from the repository root
#     qsub -l select=8:ncpus=32:mpiprocs=32 -A ab123 -v GRID=grid.toml,HOPPERFLOW_ARGS=--retry-failed jobs/pbs.sh
#
# - Walltime: PBS sends no warning before the walltime, so rank 0 checkpoints and stops by
#   itself HOPPERFLOW_WARN_SECONDS (600; at most a quarter of the walltime) before the end of the
#   walltime counted from the start of this script (`campaign --deadline`; the walltime comes
#   from PBS_WALLTIME or `qstat -f`). SIGTERM at the walltime is passed on to mpirun.
# - The chain: the campaign writes how it ended to a status file; this script resubmits only
#   when the campaign was interrupted with work left, with the options of this job read back
#   from `qstat -f` (select, place, walltime, account, queue, project, name and the -v
#   variables). Finished, only permanent failures left, bad grid file, crash (no status) or
#   HOPPERFLOW_MAX_SUBMITS jobs end the chain; a refused qsub is reported. --fresh and
#   --retry-failed in HOPPERFLOW_ARGS act on the first job only.
# - Numba's cache on node-local disk ($TMPDIR or /tmp), filled once per node
#   (`campaign warm`); HDF5 file locking off (see docs/clusters.md).
#   HOPPERFLOW_VENV, HOPPERFLOW_MODULES, HOPPERFLOW_OUTPUT, HOPPERFLOW_MAX_SUBMITS,
#   HOPPERFLOW_WARN_SECONDS, HOPPERFLOW_NUMBA_CACHE, HOPPERFLOW_JOBS: as in jobs/slurm.sh.
#
#PBS -N hopperflow
#PBS -l select=2:ncpus=32:mpiprocs=32
#PBS -l walltime=24:00:00
#PBS -j oe

set -uo pipefail
START=$(date +%s)
: "${GRID:?submit with qsub -v GRID=path/to/grid.toml jobs/pbs.sh}"
cd "${PBS_O_WORKDIR:-.}" || exit 2

# The node environment, the campaign's options and the end of a job, shared with jobs/slurm.sh.
COMMON=${HOPPERFLOW_JOBS:-$PWD/jobs}/common.sh
source "$COMMON" || { echo "== error: ${COMMON} not found: submit from the repository root" \
                           "or set HOPPERFLOW_JOBS to its jobs/ directory"; exit 2; }
JOB=${PBS_JOBID%%.*}
hf_environment "$JOB"
SUBMIT=${HOPPERFLOW_SUBMIT:-1}
MAX_SUBMITS=${HOPPERFLOW_MAX_SUBMITS:-20}
NODES=$(sort -u "$PBS_NODEFILE" | wc -l)
RANKS=$(wc -l < "$PBS_NODEFILE")
STATUS="$PWD/.hopperflow-${JOB}.status.json"
rm -f "$STATUS"
echo "== $(date -u +%FT%TZ) job ${PBS_JOBID} (submission ${SUBMIT}/${MAX_SUBMITS}):" \
     "${NODES} nodes, ${RANKS} ranks, grid ${GRID}"

read -r -a EXTRA <<< "${HOPPERFLOW_ARGS:-}"   # words, not globs
hf_campaign_args "$SUBMIT" "${EXTRA[@]}"
if WALLTIME=$(python -m campaign.chain pbs-walltime "$PBS_JOBID"); then
    ARGS+=(--deadline "$(python -m campaign.chain deadline "$START" $((START + WALLTIME)) "${HOPPERFLOW_WARN_SECONDS:-600}")")
else
    echo "== warning: the walltime is unknown; nothing will checkpoint the campaign before PBS" \
         "ends the job (SIGTERM at the limit still checkpoints if PBS waits long enough)"
fi

# A bad grid file fails here, in a second, not after every node has compiled the kernels.
campaign plan "$GRID" > /dev/null || exit 2

# Compile (or load) the kernels once per node into its local cache.
mpirun -n "$NODES" --map-by ppr:1:node campaign warm 2>/dev/null \
    || mpirun -n "$NODES" -ppn 1 campaign warm || exit 1

mpirun -n "$RANKS" campaign "$GRID" "${ARGS[@]}" --status-file "$STATUS" &
hf_wait $!
hf_decide "$STATUS"
# The node-local Numba cache goes with the job (as in slurm.sh).
if [ "$CLEAN_CACHE" = 1 ]; then
    mpirun -n "$NODES" --map-by ppr:1:node rm -rf "$NUMBA_CACHE_DIR" 2>/dev/null \
        || mpirun -n "$NODES" -ppn 1 rm -rf "$NUMBA_CACHE_DIR" || true
fi
case $decision in
    resubmit:*)
        SCRIPT=${HOPPERFLOW_JOB_SCRIPT:-$PWD/jobs/pbs.sh}
        if [ "$SUBMIT" -ge "$MAX_SUBMITS" ]; then
            echo "== ${MAX_SUBMITS} submissions reached (HOPPERFLOW_MAX_SUBMITS); not resubmitting"
        elif ! options=$(python -m campaign.chain pbs-resubmit "$PBS_JOBID" $((SUBMIT + 1))); then
            echo "== error: could not read this job's options back from qstat; not resubmitting" \
                 "(submit the same qsub command again to resume)"
            exit 6
        else
            mapfile -t QSUB <<< "$options"
            if out=$(qsub "${QSUB[@]}" "$SCRIPT" 2>&1); then
                echo "== resubmitted as job ${out} (submission $((SUBMIT + 1)) of at most ${MAX_SUBMITS})"
            else
                echo "== error: the resubmission was refused (qsub: ${out}); submit the same" \
                     "qsub command again to resume"
                exit 6
            fi
        fi ;;
esac
exit $status
