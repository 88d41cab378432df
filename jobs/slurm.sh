#!/bin/bash
# Run a hopperflow campaign across nodes under SLURM, resubmitting itself until it is complete.
#
#     sbatch jobs/slurm.sh examples/kondic2013.toml            # from the repository root
#     sbatch --nodes=8 --time=12:00:00 jobs/slurm.sh grid.toml  # override the defaults below
#
# - Ten minutes before the walltime SLURM sends SIGUSR1 to every rank (--signal, no "B:" so it
#   reaches the job step, not only this shell): running realizations checkpoint and the ranks
#   exit with status 3. Resubmitted, the campaign resumes where it stopped.
# - Numba's cache goes to node-local disk ($TMPDIR or /tmp), filled once per node before the
#   campaign starts (`campaign warm`), so hundreds of ranks do not compile or read one shared
#   cache on the network filesystem.
# - HDF5 file locking is off: the output usually lives on a network filesystem without POSIX
#   locks, and every file of the store has one writer and is renamed into place complete.
# Site settings (modules, partition, account) go in the #SBATCH lines or the environment:
#   HOPPERFLOW_VENV       virtual environment with hopperflow and mpi4py built against the
#                         site MPI (default: $SLURM_SUBMIT_DIR/.venv); see docs/clusters.md
#   HOPPERFLOW_MODULES    modules to load first, e.g. "gcc/12 openmpi/4.1"
#   HOPPERFLOW_MAX_SUBMITS   stop resubmitting after this many jobs (default 20)
#
#SBATCH --job-name=hopperflow
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=32
#SBATCH --cpus-per-task=1
#SBATCH --time=24:00:00
#SBATCH --signal=USR1@600
#SBATCH --open-mode=append
#SBATCH --output=hopperflow-%x.log

set -uo pipefail
GRID=${1:?usage: sbatch jobs/slurm.sh GRID.toml [campaign options]}
shift
cd "${SLURM_SUBMIT_DIR:-.}"

if [ -n "${HOPPERFLOW_MODULES:-}" ]; then
    module load ${HOPPERFLOW_MODULES}
fi
VENV=${HOPPERFLOW_VENV:-$PWD/.venv}
source "$VENV/bin/activate"

export NUMBA_CACHE_DIR="${TMPDIR:-/tmp}/hopperflow-numba-${SLURM_JOB_ID}"
export HDF5_USE_FILE_LOCKING=FALSE
export OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1      # one core per rank
SUBMIT=${HOPPERFLOW_SUBMIT:-1}
MAX_SUBMITS=${HOPPERFLOW_MAX_SUBMITS:-20}

echo "== $(date -u +%FT%TZ) job ${SLURM_JOB_ID} (submission ${SUBMIT}/${MAX_SUBMITS}):" \
     "${SLURM_NNODES} nodes, ${SLURM_NTASKS} ranks, grid ${GRID}"

# A bad grid file fails here, in a second, not after every node has compiled the kernels.
campaign plan "$GRID" > /dev/null || exit 2

# Compile (or load) the kernels once per node into its local cache.
srun --ntasks-per-node=1 --ntasks="${SLURM_NNODES}" campaign warm || exit 1

srun --kill-on-bad-exit=0 campaign "$GRID" "$@"
status=$?

case $status in
    0) echo "== campaign complete" ;;
    1) echo "== campaign complete; some realizations failed (campaign status <output>)" ;;
    3) if [ "$SUBMIT" -lt "$MAX_SUBMITS" ]; then
           echo "== campaign interrupted (walltime); resubmitting"
           HOPPERFLOW_SUBMIT=$((SUBMIT + 1)) sbatch --export=ALL \
               "${HOPPERFLOW_JOB_SCRIPT:-$PWD/jobs/slurm.sh}" "$GRID" "$@"
       else
           echo "== campaign interrupted; ${MAX_SUBMITS} submissions reached, not resubmitting"
       fi ;;
    *) echo "== campaign stopped with status $status; not resubmitting" ;;
esac
srun --ntasks-per-node=1 --ntasks="${SLURM_NNODES}" rm -rf "$NUMBA_CACHE_DIR" || true
exit $status
