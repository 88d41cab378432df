#!/bin/bash
# Run a hopperflow campaign across nodes under SLURM, requeueing itself until it is complete.
#
#     sbatch jobs/slurm.sh examples/kondic2013.toml            # from the repository root
#     sbatch --nodes=8 --time=12:00:00 --account=ab123 jobs/slurm.sh grid.toml --retry-failed
#
# - Walltime: rank 0 checkpoints and stops HOPPERFLOW_WARN_SECONDS (600; at most a quarter of
#   the walltime) before the job's end, which it reads from Slurm (`campaign --deadline`), so it
#   works with srun and with mpirun alike. SLURM_SIGNAL's SIGUSR1 (--signal, no "B:" so it
#   reaches the ranks, not only this shell) does the same under srun, as a second guard.
# - The chain: the campaign writes how it ended to a status file; this script requeues the job
#   (`scontrol requeue`: same job id, nodes, time, account, partition, arguments) only when the
#   campaign was interrupted with work left. Where requeue is refused (disabled by the site,
#   or the job not requeueable), it submits a new job with sbatch, its options rebuilt from
#   this job's record (`scontrol show job`: name, partition, account, QOS, nodes, tasks, time,
#   memory, constraint, log) and the same arguments; the log names each refusal. A finished campaign, one with only permanent
#   failures left, a bad grid file, a crash (no status written) or HOPPERFLOW_MAX_SUBMITS jobs
#   end the chain, with the reason in the log. --fresh and --retry-failed act on the first job
#   only (requeued jobs run this script with the same arguments).
# - A rank that crashes (segfault, out of memory) ends the whole step at once
#   (--kill-on-bad-exit=1) instead of leaving rank 0 waiting until the walltime; the ranks of
#   a clean run all exit together, after rank 0 has written everything.
# - Numba's cache goes to node-local disk ($TMPDIR or /tmp), filled once per node before the
#   campaign starts (`campaign warm`), so hundreds of ranks do not compile or read one shared
#   cache on the network filesystem.
# - HDF5 file locking is off: the output usually lives on a network filesystem without POSIX
#   locks, and every file of the store has one writer and is renamed into place complete.
# Settings, in the #SBATCH lines or the environment of sbatch (docs/clusters.md):
#   HOPPERFLOW_VENV         virtual environment with hopperflow and mpi4py built against the
#                           site MPI (default: $SLURM_SUBMIT_DIR/.venv)
#   HOPPERFLOW_MODULES      modules to load first, e.g. "gcc/12 openmpi/4.1 python/3.11"
#   HOPPERFLOW_OUTPUT       campaign output directory (default: the grid file's; put it on
#                           scratch, not in the home directory)
#   HOPPERFLOW_LAUNCHER     srun (default) or mpirun (an MPI built without Slurm's PMI)
#   HOPPERFLOW_MAX_SUBMITS  jobs in the chain at most (default 20)
#   HOPPERFLOW_WARN_SECONDS seconds before the walltime to checkpoint (default 600)
#   HOPPERFLOW_NUMBA_CACHE  a persistent Numba cache directory instead of the per-job one
#   HOPPERFLOW_JOBS         directory of jobs/common.sh, the part shared with jobs/pbs.sh
#                           (default: jobs/ of the submit directory)
#
#SBATCH --job-name=hopperflow
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=32
#SBATCH --cpus-per-task=1
#SBATCH --time=24:00:00
#SBATCH --signal=USR1@600
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --output=hopperflow-%x.log

set -uo pipefail
START=$(date +%s)
GRID=${1:?usage: sbatch jobs/slurm.sh GRID.toml [campaign options]}
shift
GIVEN=("$@")   # as submitted: a job submitted anew gets them all (the next job drops --fresh)
cd "${SLURM_SUBMIT_DIR:-.}" || exit 2

# The node environment, the campaign's options and the end of a job, shared with jobs/pbs.sh.
COMMON=${HOPPERFLOW_JOBS:-$PWD/jobs}/common.sh
source "$COMMON" || { echo "== error: ${COMMON} not found: submit from the repository root" \
                           "or set HOPPERFLOW_JOBS to its jobs/ directory"; exit 2; }
hf_environment "$SLURM_JOB_ID"
# Requeues count in SLURM_RESTART_COUNT; a job submitted anew when a requeue was refused gets
# its place in the chain in HOPPERFLOW_SUBMIT.
SUBMIT=$(( ${HOPPERFLOW_SUBMIT:-1} + ${SLURM_RESTART_COUNT:-0} ))
MAX_SUBMITS=${HOPPERFLOW_MAX_SUBMITS:-20}
LAUNCHER=${HOPPERFLOW_LAUNCHER:-srun}
STATUS="$PWD/.hopperflow-${SLURM_JOB_ID}.status.json"
rm -f "$STATUS"

echo "== $(date -u +%FT%TZ) job ${SLURM_JOB_ID} (submission ${SUBMIT}/${MAX_SUBMITS}):" \
     "${SLURM_NNODES} nodes, ${SLURM_NTASKS} ranks, grid ${GRID}, launcher ${LAUNCHER}"

hf_campaign_args "$SUBMIT" "$@"
if END=$(python -m campaign.chain slurm-end "$SLURM_JOB_ID"); then
    ARGS+=(--deadline "$(python -m campaign.chain deadline "$START" "$END" "${HOPPERFLOW_WARN_SECONDS:-600}")")
else
    echo "== warning: the job's end time is unknown; only SIGUSR1 will stop the campaign in time"
fi

# A bad grid file fails here, in a second, not after every node has compiled the kernels.
campaign plan "$GRID" > /dev/null || exit 2

# Compile (or load) the kernels once per node into its local cache.
srun --ntasks-per-node=1 --ntasks="${SLURM_NNODES}" campaign warm || exit 1

case $LAUNCHER in
    srun)   srun --kill-on-bad-exit=1 campaign "$GRID" "${ARGS[@]}" --status-file "$STATUS" & ;;
    mpirun) mpirun -n "${SLURM_NTASKS}" campaign "$GRID" "${ARGS[@]}" --status-file "$STATUS" & ;;
    *)      echo "== error: HOPPERFLOW_LAUNCHER=${LAUNCHER}: expected srun or mpirun"; exit 2 ;;
esac
hf_wait $! USR1
hf_decide "$STATUS"
if [ "$CLEAN_CACHE" = 1 ]; then
    srun --ntasks-per-node=1 --ntasks="${SLURM_NNODES}" rm -rf "$NUMBA_CACHE_DIR" || true
fi
case $decision in
    resubmit:*)
        if [ "$SUBMIT" -ge "$MAX_SUBMITS" ]; then
            echo "== ${MAX_SUBMITS} submissions reached (HOPPERFLOW_MAX_SUBMITS); not resubmitting"
        elif out=$(scontrol requeue "$SLURM_JOB_ID" 2>&1); then
            echo "== requeued job ${SLURM_JOB_ID} (submission $((SUBMIT + 1)) of at most ${MAX_SUBMITS})"
        else
            echo "== warning: scontrol requeue ${SLURM_JOB_ID} was refused (${out});" \
                 "submitting a new job with this job's options instead"
            if ! options=$(python -m campaign.chain slurm-resubmit "$SLURM_JOB_ID" $((SUBMIT + 1))); then
                echo "== error: the requeue was refused and this job's options could not be read" \
                     "back from scontrol (see above); not resubmitting: submit the same sbatch" \
                     "command again to resume"
                exit 6
            fi
            mapfile -t SBATCH_ARGS <<< "$options"
            # Without this job's SLURM_* variables: sbatch would hand them to the new job, whose
            # srun would take them for its own (e.g. a memory request it did not make).
            if out=$(for v in $(compgen -e); do [[ $v == SLURM_* ]] && unset "$v"; done
                     sbatch "${SBATCH_ARGS[@]}" "$GRID" "${GIVEN[@]}" 2>&1); then
                echo "== resubmitted: ${out} (submission $((SUBMIT + 1)) of at most ${MAX_SUBMITS};" \
                     "sbatch ${SBATCH_ARGS[*]})"
            else
                echo "== error: the resubmission was refused twice: scontrol requeue ${SLURM_JOB_ID}" \
                     "(see above), then sbatch ${SBATCH_ARGS[*]} (${out}); submit the same sbatch" \
                     "command again to resume"
                exit 6
            fi
        fi ;;
esac
exit $status
