"""``campaign grid.toml``: validate, prepare the store, schedule, gather, report.

Every rank validates the grid file itself and the ranks agree (``allgather``) before anything
else happens, so a bad grid file gives exit status 2 on every rank, with the message printed
once by rank 0. Rank 0 then prepares the output directory (lock, ``--fresh``, resume) and
broadcasts the go-ahead; it runs the :class:`~campaign.manager.Manager` while ranks > 0 run
:func:`~campaign.worker.worker_loop`. At the end rank 0 gathers the dataset and writes the
report.

Exit status: 0 all realizations finished; 1 some failed (the others finished); 2 bad grid file,
unusable output directory or a point whose cost cannot be estimated; 3 interrupted by a signal or incomplete (rerun to resume);
4 finished but the dataset could not be written. Rank 0 also records how the run ended in
``<output>/status.json`` (and ``--status-file``; :func:`campaign.store.write_status`): exit
statuses pass through launchers that may report any rank's, so the job scripts decide from
that record whether to resubmit.

Ranks end together: every rank waits on a (sleeping) barrier before it exits, so that a launcher
which kills the job step at the first non-zero exit (``srun --kill-on-bad-exit``) never kills
rank 0 while it writes the history, the status or the dataset.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from campaign.costs import CostEstimateError, point_costs
from campaign.grid import Grid, GridError, Task, load_grid
from campaign.history import DONE, FAILED, PENDING, History
from campaign.store import (OutputInUse, OutputLock, Store, job_id, packing_cache_dir,
                            write_status)
from campaign.worker import StopFlag

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INCOMPLETE, EXIT_GATHER = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class RunOptions:
    grid_path: Path
    output: Path | None = None
    fresh: bool = False
    retry_failed: bool = False
    report: bool = True
    gather: bool = True
    packing_cache: str | None = None
    keep_packings: bool = False
    deadline: float | None = None
    """Unix time at which rank 0 stops handing out tasks and has every running realization
    checkpointed (as on SIGUSR1): a walltime warning that needs no signal from the launcher."""
    status_file: Path | None = None
    argv: tuple[str, ...] | None = None
    target_overrides: dict | None = None
    """[target] keys from the command line (a :class:`campaign.grid.TargetOverrides`)."""


def parse_deadline(text: str, now: float | None = None) -> float:
    """``--deadline``: seconds of wall time from now (``3000``, ``+3000``), an absolute Unix time
    (``@1765771200``) or an ISO 8601 date-time (``2026-12-15T04:35:00``, local time unless it
    carries an offset). Returns the Unix time; raises ValueError naming the forms allowed."""
    import datetime

    now = time.time() if now is None else now
    value = text.strip()
    try:
        if value.startswith("@"):
            return float(value[1:])
        seconds = float(value[1:] if value.startswith("+") else value)
        if seconds != seconds or seconds in (float("inf"), float("-inf")):
            raise ValueError
        return now + seconds
    except ValueError:
        pass
    try:
        when = datetime.datetime.fromisoformat(value)
    except ValueError:
        raise ValueError(f"--deadline {text!r}: expected seconds from now (e.g. 3000), @UNIX_TIME "
                         "or an ISO date-time (e.g. 2026-12-15T04:35:00)") from None
    return when.timestamp()  # naive: local time


def run_campaign(options: RunOptions) -> int:
    stop = StopFlag().install()
    try:
        return _run_campaign(options, stop)
    finally:
        stop.restore()


def _status(options: RunOptions, store: Store | None, state: str, code: int, message: str = "",
            counts: dict[str, int] | None = None) -> None:
    """Rank 0's record of how the run ended, in the output and in ``--status-file``."""
    paths = [p for p in (store.status_path if store is not None else None,
                         options.status_file) if p is not None]
    for path in paths:
        try:
            write_status(path, state, code, message, counts)
        except OSError as exc:
            print(f"campaign: warning: could not write the status file {path}: {exc}",
                  file=sys.stderr)


def _guarded(comm, body):
    """Run ``body()``; on an unexpected exception print it and abort every rank (a bug on one
    rank must not leave the others waiting for its messages)."""
    try:
        return body()
    except Exception:
        import traceback

        traceback.print_exc()
        print(f"campaign: rank {comm.rank}: unexpected error; aborting all ranks (finished "
              "realizations are safe on disk; rerun to resume)", file=sys.stderr)
        sys.stderr.flush()
        if comm.size > 1:
            comm.abort(EXIT_FAILED)
        raise


def _packing_cache_problem(cache: str | None, output: Path) -> str | None:
    """Why the packing cache directory cannot be used, or None. Checked before any work: the
    kernel writes a packing only after settling it, and a failure then would fail every task."""
    where = packing_cache_dir(cache, output)
    name = ("--packing-cache" if cache else "the packing cache (HOPPERFLOW_CACHE)"
            if os.environ.get("HOPPERFLOW_CACHE") else "the packing cache (<output>/packings)")
    try:
        where.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=where):
            pass
    except OSError as exc:
        return (f"{name} {str(where)!r} is not a writable directory ({exc.strerror or exc}); "
                "give --packing-cache a directory this user can write")
    return None


def _run_campaign(options: RunOptions, stop: StopFlag) -> int:
    from campaign.comm import MPIUnavailable, world

    try:
        comm = world()
    except MPIUnavailable as exc:
        print(f"campaign: error: {exc}", file=sys.stderr)
        _status(options, None, "error", EXIT_USAGE, str(exc))
        return EXIT_USAGE

    # 1. Validate on every rank, then agree.
    grid, problem = None, None
    try:
        grid = load_grid(options.grid_path, options.target_overrides)
    except GridError as exc:
        problem = str(exc)
    if problem is None:
        output = Path(options.output) if options.output else grid.settings.output
        problem = _packing_cache_problem(options.packing_cache, output)
    problems = comm.allgather(problem)
    if any(problems):
        if comm.rank == 0:
            first = next((p, r) for r, p in enumerate(problems) if p)
            where = "" if first[1] == 0 else f" (on rank {first[1]})"
            print(f"campaign: error{where}: {first[0]}", file=sys.stderr)
            _status(options, None, "error", EXIT_USAGE, first[0])
        comm.barrier()
        return EXIT_USAGE
    settings = grid.settings
    store = Store(output)
    cache = str(packing_cache_dir(options.packing_cache, output))
    keep = options.keep_packings

    # 2. Rank 0 prepares the store and the queue; the others wait for its go-ahead.
    if comm.rank != 0:
        if comm.bcast(None) != "go":
            comm.barrier()
            return EXIT_USAGE
        from campaign.worker import worker_loop

        _guarded(comm, lambda: worker_loop(comm, store, settings, stop, packing_cache=cache,
                                           keep_packings=keep))
        comm.barrier()
        # An interrupted rank says so itself: under a signal, Hydra's mpiexec may report the
        # status of whichever rank exits first rather than the highest.
        return EXIT_INCOMPLETE if stop else EXIT_OK

    _warn_home(store.root)
    lock = None
    try:
        lock = OutputLock(store.root).acquire()
        history, queue, notes = prepare(grid, store, options, comm)
    except (OSError, GridError, CostEstimateError) as exc:
        print(f"campaign: error: {exc}", file=sys.stderr)
        # An output held by another campaign keeps that campaign's status file.
        _status(options, None if isinstance(exc, OutputInUse) else store, "error",
                EXIT_USAGE, str(exc))
        if lock is not None:
            lock.close()
        comm.bcast("error")
        comm.barrier()
        return EXIT_USAGE
    comm.bcast("go")  # even with nothing to run: the workers ask, get STOP and exit
    if lock.note:
        notes.insert(0, lock.note)
    for note in notes:
        print(f"campaign: {note}")
    outcome = {"abandoned": False}
    try:
        code = _guarded(comm, lambda: _manage(grid, store, history, queue, options, comm, stop,
                                              cache, lock, outcome))
    finally:
        lock.close()
    if not outcome["abandoned"]:  # ranks that never answered would never reach the barrier
        comm.barrier()
    return code


def _warn_home(output: Path) -> None:
    """Under a batch scheduler, say so when the output is in the home directory: usually small
    (a quota error fails realizations) and slow for hundreds of ranks."""
    if not job_id():
        return
    try:
        output.resolve().relative_to(Path.home().resolve())
    except (ValueError, OSError, RuntimeError):
        return
    print(f"campaign: warning: the output {output} is in the home directory; on a cluster put "
          "it on the scratch filesystem ([campaign] output, --output or HOPPERFLOW_OUTPUT in "
          "the job scripts; docs/clusters.md)", file=sys.stderr)


def _manage(grid, store, history, queue, options, comm, stop, cache, lock, outcome) -> int:
    from campaign.manager import Manager
    from campaign.progress import Progress
    from campaign.provenance import utc_now

    settings = grid.settings
    counts = history.counts()
    remaining_cost = sum(history[t.task_id].cost for t in queue)
    from kernel.cost import MEASURED_RATE  # the rate behind the cost estimates

    progress = Progress(settings.name, len(history.order), remaining_cost,
                        interval=settings.progress_interval, ranks=comm.size,
                        reference_rate=MEASURED_RATE)
    print(f"campaign {settings.name}: {len(history.order)} realizations "
          f"({len(grid.points)} points), {counts[DONE]} done, "
          f"{counts[FAILED]} failed, {len(queue)} to run on {comm.size} rank"
          f"{'s' if comm.size > 1 else ''}; output {store.root}")
    sys.stdout.flush()
    labels = {p.index: p.label() for p in grid.points}
    allocator, costs = None, None
    if grid.adaptive:
        from campaign.adaptive import stored_outcomes

        costs = point_costs(grid)
        allocator = stored_outcomes(grid, store, history, costs)
        print(f"campaign {settings.name}: adaptive, {grid.target.describe()}")
    manager = Manager(comm, history, queue, store, settings, progress, stop, labels=labels,
                      packing_cache=cache, keep_packings=options.keep_packings,
                      deadline=options.deadline, heartbeat=lock.beat, allocator=allocator,
                      grid=grid, costs=costs)
    manager.run()
    outcome["abandoned"] = bool(manager.active)
    history.info["sessions"][-1]["finished"] = utc_now()
    history.save(store.history_path)

    counts = history.counts()
    if not manager.complete():
        left = counts[PENDING] + counts["running"]
        if manager.fatal:
            message = (f"{manager.fatal}; {left} realizations not finished, which a rerun "
                       "resumes once that is fixed")
            print(f"campaign: error: {message}", file=sys.stderr)
            _status(options, store, "stopped", EXIT_INCOMPLETE, message, counts)
            return EXIT_INCOMPLETE
        message = (f"stopped with {left} realizations not finished ({counts[DONE]} done, "
                   f"{counts[FAILED]} failed); rerun the same command to resume")
        print(f"campaign: {message}", file=sys.stderr)
        _status(options, store, "interrupted", EXIT_INCOMPLETE, message, counts)
        return EXIT_INCOMPLETE
    status = EXIT_FAILED if counts[FAILED] else EXIT_OK
    message = "every realization finished"
    if allocator is not None:
        from collections import Counter

        reasons = Counter(allocator.reason(p.index) for p in grid.points)
        message = ("every point stopped (" + ", ".join(f"{n} {why}" for why, n in
                                                       sorted(reasons.items())) + ")")
        print(f"campaign: {message}")
    if counts[FAILED]:
        message = (f"{counts[FAILED]} of {len(history.order)} realizations failed; "
                   f"`campaign status {store.root}` lists them (rerun with --retry-failed to "
                   "try them again)")
        print(f"campaign: {message}", file=sys.stderr)
    state = "failures" if counts[FAILED] else "complete"
    if options.gather:
        from campaign.dataset import gather

        try:
            path = gather(store.root)
            print(f"campaign: dataset written to {path}")
        except Exception as exc:
            message = (f"gathering the dataset failed: {type(exc).__name__}: {exc}; the task "
                       f"files are intact, retry with `campaign gather {store.root}`")
            print(f"campaign: error: {message}", file=sys.stderr)
            _status(options, store, "gather-failed", EXIT_GATHER, message, counts)
            return EXIT_GATHER
    # Written before the report: the campaign's work is done whatever the report does.
    _status(options, store, state, status, message, counts)
    if options.gather and options.report:
        # The pictures of the packings read the cache the realizations were settled into.
        write_report(store.root, {"packing_cache": packing_cache_dir(options.packing_cache,
                                                                      store.root)})
    return status


def write_report(output: Path, options: dict | None = None,
                 traceback: bool = False) -> Path | None:
    """The analysis report of a gathered campaign (``options``: keyword arguments of
    :func:`analysis.report.write_report`); a failure is one message on stderr, never raised,
    with the whole traceback only when ``traceback`` is set."""
    try:
        from analysis.report import write_report as analysis_write_report
    except ImportError as exc:
        print(f"campaign: warning: skipping the report, analysis.report is not importable "
              f"({exc}); the dataset is complete", file=sys.stderr)
        return None
    try:
        path = analysis_write_report(Path(output), **(options or {}))
    except Exception as exc:  # every failure: a message, the dataset left as it is
        if traceback:
            import traceback as tb

            tb.print_exc()
        print(f"campaign: error: the report failed ({type(exc).__name__}: {exc}); the dataset "
              f"{Path(output) / 'campaign.nc'} is intact; retry with `campaign report "
              f"{output}`" + ("" if traceback else " (--traceback prints the details)"),
              file=sys.stderr)
        return None
    print(f"campaign: report written to {path}")
    return path


def prepare(grid: Grid, store: Store, options: RunOptions, comm
            ) -> tuple[History, list[Task], list[str]]:
    """Create/clean the output directory, rebuild the history from a previous run and the
    task files, and return the history and the queue (longest expected first)."""
    from campaign.adaptive import TARGET_FILE, handed_out, write_target
    from campaign.provenance import session_info

    # Costed first: a failing estimate stops the run before --fresh has deleted anything.
    costs = point_costs(grid)
    notes = []
    if options.fresh:
        for name in ("tasks", "checkpoints", "report", "gather"):
            shutil.rmtree(store.root / name, ignore_errors=True)
        for path in (store.history_path, store.history_path.with_suffix(".log"),
                     store.dataset_path, store.status_path, store.progress_path,
                     store.root / TARGET_FILE):
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
    store.create()
    removed = store.remove_temporaries()
    if removed:
        notes.append(f"removed {removed} partial file(s) left by an interrupted run")
    from campaign.store import atomic_write_text

    atomic_write_text(store.grid_path, grid.text)

    rows, info = History.load_rows(store.history_path)
    with_file, with_checkpoint = store.existing()
    # Also when the grid is fixed: a target given only on an earlier run's command line must
    # not make this run's gather, status and report adaptive.
    write_target(store, options.target_overrides)
    if grid.adaptive:
        tasks = grid.tasks(handed_out(grid, rows, with_file | with_checkpoint))
    else:
        tasks = grid.tasks()
    history = History.from_tasks(tasks, {t.task_id: costs[t.point] for t in tasks})
    history.resume(rows)
    known = {t.task_id for t in tasks}
    queue = []
    for task in tasks:
        record = history[task.task_id]
        if task.task_id not in with_file:  # the common case at scale: nothing to open
            record.status = PENDING
            record.checkpointed = task.task_id in with_checkpoint
            queue.append(task)
            continue
        stored = store.task_identity(task.task_id)
        if stored is not None and stored[0] != task.identity():
            moved = store.set_aside(store.task_path(task.task_id), "mismatch")
            notes.append(f"task file {moved.name} does not match its task; set aside")
            stored = None
        if stored is None and store.task_path(task.task_id).exists():
            moved = store.set_aside(store.task_path(task.task_id), "unreadable")
            notes.append(f"task file {moved.name} is unreadable; set aside")
        outcome = stored[1] if stored else None
        if outcome == DONE or (outcome == FAILED and not options.retry_failed):
            record.status = outcome
            if outcome == FAILED:
                meta = store.read_task(task.task_id).meta
                record.error = str(meta.get("error", ""))
            continue
        record.status = PENDING
        record.checkpointed = task.task_id in with_checkpoint
        queue.append(task)
    history.recount()
    orphans = [t for t in with_file if t not in known]
    if orphans:
        notes.append(f"{len(orphans)} task file(s) belong to points no longer in the grid; "
                     "kept on disk, left out of the dataset")
    # Longest expected first; checkpointed ones before equal-cost fresh ones; then grid order.
    queue.sort(key=lambda t: (-history[t.task_id].cost, not history[t.task_id].checkpointed,
                              t.point, t.realization))
    history.info = {
        "campaign_name": grid.settings.name,
        "root_seed": grid.settings.seed,
        "grid_file": grid.text,
        "grid_sha256": grid.sha256,
        "grid_path": str(grid.path),
        "started": info.get("started") or "",
        "sessions": list(info.get("sessions", [])),
    }
    session = session_info(list(options.argv) if options.argv is not None else None,
                           comm.size, comm.library_version())
    history.info["sessions"].append(session)
    if not history.info["started"]:
        history.info["started"] = session["started"]
    return history, queue, notes
