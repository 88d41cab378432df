# What jobs/slurm.sh and jobs/pbs.sh share, sourced by both from the submit directory (the
# repository root, or HOPPERFLOW_JOBS): the node environment, the campaign's options for this
# job of the chain, waiting for the launcher, and the decision whether to resubmit. What differs
# between the schedulers (job id, walltime, launcher, resubmission) stays in each script.

# hf_environment JOB: modules, the virtual environment, a node-local Numba cache named after
# JOB (CLEAN_CACHE=1: remove it at the end), no HDF5 file locking, one core per rank.
hf_environment() {
    if [ -n "${HOPPERFLOW_MODULES:-}" ]; then
        # Unquoted: the words are module names.
        module load ${HOPPERFLOW_MODULES} || { echo "== error: module load ${HOPPERFLOW_MODULES} failed"; exit 2; }
    fi
    VENV=${HOPPERFLOW_VENV:-$PWD/.venv}
    source "$VENV/bin/activate" || { echo "== error: no virtual environment at $VENV"; exit 2; }
    if [ -n "${HOPPERFLOW_NUMBA_CACHE:-}" ]; then
        export NUMBA_CACHE_DIR=$HOPPERFLOW_NUMBA_CACHE
        CLEAN_CACHE=0
    else
        # Node-local, so that hundreds of ranks do not compile or read one shared cache on
        # the network filesystem.
        export NUMBA_CACHE_DIR="${TMPDIR:-/tmp}/hopperflow-numba-$1"
        CLEAN_CACHE=1
    fi
    # The output usually lives on a network filesystem without POSIX locks, and every file of
    # the store has one writer and is renamed into place complete.
    export HDF5_USE_FILE_LOCKING=FALSE
    export OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1      # one core per rank
}

# hf_campaign_args SUBMIT ARG...: ARGS, the campaign options of job number SUBMIT of the chain:
# ARG... without --fresh and --retry-failed after the first job (they would delete the finished
# work, or re-run permanent failures, in every job), and --output HOPPERFLOW_OUTPUT.
hf_campaign_args() {
    local submit=$1 arg
    shift
    ARGS=()
    for arg in "$@"; do
        if [ "$submit" -gt 1 ] && { [ "$arg" = --fresh ] || [ "$arg" = --retry-failed ]; }; then
            echo "== ${arg} applied to the first job of the chain; not repeated"
            continue
        fi
        ARGS+=("$arg")
    done
    [ -n "${HOPPERFLOW_OUTPUT:-}" ] && ARGS+=(--output "$HOPPERFLOW_OUTPUT")
    return 0
}

# hf_wait PID [USR1]: wait for the launcher PID and set `status` to its exit status. SIGTERM
# (the walltime, scancel, qdel) reaching this shell is passed on to the launcher and sets
# terminated=1; with USR1, SIGUSR1 to this shell is passed on too. A trapped signal interrupts
# `wait`, so it waits again for the launcher's own status.
hf_wait() {
    local launcher=$1 trapped
    terminated=0
    trap 'trapped=1; terminated=1; kill -TERM "$launcher" 2>/dev/null' TERM
    [ "${2:-}" = USR1 ] && trap 'trapped=1; kill -USR1 "$launcher" 2>/dev/null' USR1
    while :; do
        trapped=0
        wait "$launcher"
        status=$?
        [ "$trapped" = 1 ] || break
    done
    trap - TERM USR1
}

# hf_decide STATUS_FILE: `decision` ("resubmit: why" or "stop: why") and `status`, the
# campaign's own exit status, from the status file it wrote (the launcher may report any
# rank's; none written means a rank crashed), then the file is removed. A job that got
# SIGTERM (cancelled, or its walltime came before the deadline had stopped the campaign) does
# not resubmit itself: the user must decide.
hf_decide() {
    decision=$(python -m campaign.chain decide "$1" "$status")
    status=$?
    echo "== $(date -u +%FT%TZ) campaign exit status ${status}; ${decision}"
    rm -f "$1"
    if [ "$terminated" = 1 ] && [[ $decision == resubmit:* ]]; then
        echo "== this job got SIGTERM (cancelled, or its walltime came before the deadline: raise" \
             "HOPPERFLOW_WARN_SECONDS); not resubmitting; submit again to resume"
        decision="stop: terminated"
    fi
}
