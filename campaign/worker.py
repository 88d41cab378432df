"""Running one task: a realization advanced chunk by chunk, checkpointed, written to its file.

:func:`run_task` is the same on every rank. Between kernel chunks it calls ``between_chunks()``
(rank 0 services the other ranks there; every rank looks at its stop flag), checkpoints when a
stop is requested or the wall-clock checkpoint interval has passed, and adapts the chunk so that
one chunk takes about ``service_interval`` seconds of wall time. After every chunk it hands
``on_chunk`` a :class:`ChunkProgress` (simulated time, grains left, grain-steps run), which
ranks > 0 send to rank 0 so that the progress line moves before any realization finishes.
Whatever the task raises is
caught and comes back as a ``failed`` :class:`TaskReport` (with message and traceback, also
written to the task's file): one bad realization never stops a campaign.

:func:`worker_loop` is the loop of ranks > 0: ask rank 0 for a task, run it, report, repeat.
"""

from __future__ import annotations

import contextlib
import errno
import signal
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from campaign.grid import Task
from campaign.history import DONE, FAILED
from campaign.schema import FINISHED_STATUSES
from campaign.store import Store, commit_tmp, tmp_name
from campaign.tags import Tag

INTERRUPTED = "interrupted"
KERNEL_STATUSES = FINISHED_STATUSES  # the statuses a finished realization can report
MIN_CHUNK, MAX_CHUNK, FIRST_CHUNK = 1e-4, 5.0, 0.01  # simulated seconds
WORKER_CHUNK_WALL = 0.2
"""Target wall seconds of a chunk on ranks > 0, which only look for signals and SHUTDOWN
between chunks (rank 0 uses the shorter ``service_interval``: other ranks wait on it)."""


@dataclass(frozen=True)
class TaskReport:
    """What a rank tells the manager about a task it ran (small: no results)."""

    task_id: str
    rank: int
    outcome: str  # "done", "failed" or "interrupted"
    result_status: str = ""
    error: str = ""
    traceback: str = ""
    checkpointed: bool = False
    compute_time: float = 0.0
    io_time: float = 0.0
    service_time: float = 0.0
    grain_steps: int = 0
    started: float = 0.0
    finished: float = 0.0
    attempt_grain_steps: int = 0
    """Grain-steps this attempt computed (``grain_steps`` is the realization's total, which
    includes a checkpoint's earlier work and a cached packing's settling)."""
    summary: dict | None = None
    """A finished realization's :class:`campaign.adaptive.Outcome` as a dict (a few numbers:
    what an adaptive campaign's allocator reads)."""


@dataclass(frozen=True)
class ChunkProgress:
    """Where a running task stands after a kernel chunk (a few dozen bytes: sent every chunk)."""

    task_id: str
    rank: int
    phase: str
    """"settling" or "flowing" (the outlet is open)."""
    time: float
    """Simulated seconds since the outlet opened (while settling: of settling)."""
    grains_left: int
    grain_steps: int
    """Grain-steps this attempt has computed so far."""
    reported: float
    """When (Unix time, the running rank's clock)."""


def chunk_grain_steps(run, before: int, was_settling: bool, fresh: bool) -> int:
    """Grain-steps the chunk just advanced computed, from the realization's counter, which was
    ``before`` ahead of the chunk. The kernel restarts the counter when the outlet opens, so a
    chunk that ends the settling adds the settling's whole count (every grain moves at every
    settling step) less what earlier chunks counted; a packing loaded from the cache is opened
    before its first chunk discharges, and its settling was not computed here."""
    if was_settling and run.phase != "settling" and not (fresh and run.packing_from_cache):
        settled = int(round(run.settle_time / run.scene.time_step)) * run.scene.n_grains
        return max(settled - before, 0) + run.grain_steps
    return max(run.grain_steps - before, 0)


class StopFlag:
    """Set by SIGTERM, SIGINT or SIGUSR1 (a walltime warning); acted on between chunks."""

    SIGNALS = tuple(s for s in (getattr(signal, n, None) for n in ("SIGTERM", "SIGINT",
                                                                  "SIGUSR1")) if s)

    def __init__(self):
        self.signum: int | None = None
        self._previous = {}

    def install(self) -> "StopFlag":
        for s in self.SIGNALS:
            with contextlib.suppress(ValueError, OSError):  # not in the main thread
                self._previous[s] = signal.signal(s, self._handler)
        return self

    def restore(self) -> None:
        for s, previous in self._previous.items():
            with contextlib.suppress(ValueError, OSError, TypeError):
                signal.signal(s, previous)
        self._previous = {}

    def _handler(self, signum, frame) -> None:
        self.signum = signum

    def set(self, signum: int) -> None:
        self.signum = self.signum or signum

    def __bool__(self) -> bool:
        return self.signum is not None

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum else ""


def run_task(task: Task, store: Store, rank: int, *, service_interval: float,
             checkpoint_interval: float, between_chunks: Callable[[], bool],
             packing_cache=None, keep_packings: bool = True,
             on_chunk: Callable[[ChunkProgress], None] | None = None) -> TaskReport:
    """Run (or resume) one realization to its end, or until ``between_chunks()`` returns True.

    Returns a report; never raises for a failure of the realization. A full disk or an
    exceeded quota (ENOSPC, EDQUOT) is not the realization's failure: the task is given back
    as interrupted, with the error, so that it stays to run and the campaign stops (a rerun
    would meet the same wall). Unless ``keep_packings``, the task's settled packing is removed
    from the cache once its task file exists: seeds are per task, so nothing else can use it,
    and at 10⁵ tasks of 4 MB they would fill the filesystem.
    """
    started = time.time()
    compute = io = service = 0.0
    attempt_steps = 0
    checkpoint = store.checkpoint_path(task.task_id)
    try:
        from kernel import Realization, Scene

        run = None
        if checkpoint.exists():
            t0 = time.perf_counter()
            try:
                run = Realization.load_checkpoint(str(checkpoint))
            except Exception as exc:  # a damaged checkpoint is set aside and the task restarts
                moved = store.set_aside(checkpoint, "unreadable")
                print(f"campaign: rank {rank}: checkpoint of task {task.task_id} unreadable "
                      f"({type(exc).__name__}: {exc}); moved to {moved.name}, starting over",
                      file=sys.stderr)
            io += time.perf_counter() - t0
        if run is None:
            scene = Scene.from_dict(task.scene_dict)
            kwargs = {} if packing_cache is None else {"packing_cache": packing_cache}
            run = Realization(scene, seed=task.seed, **kwargs)

        chunk = FIRST_CHUNK
        last_checkpoint = time.monotonic()
        while not run.finished:
            fresh, before, was_settling = run.state is None, run.grain_steps, \
                run.phase == "settling"
            t0 = time.perf_counter()
            run.advance(chunk)
            elapsed = time.perf_counter() - t0
            compute += elapsed
            attempt_steps += chunk_grain_steps(run, before, was_settling, fresh)
            # Aim for one chunk per service_interval of wall time; change by at most 4x a step.
            if elapsed > 0:
                chunk = min(max(chunk * service_interval / elapsed, chunk / 4, MIN_CHUNK),
                            chunk * 4, MAX_CHUNK)
            if run.finished:
                break
            t0 = time.perf_counter()
            if on_chunk is not None:
                on_chunk(ChunkProgress(task.task_id, rank, run.phase, run.time,
                                       run.n_grains_left, attempt_steps, time.time()))
            stop = between_chunks()
            service += time.perf_counter() - t0
            due = time.monotonic() - last_checkpoint >= checkpoint_interval
            if stop or due:
                io += _save_checkpoint(run, checkpoint)
                last_checkpoint = time.monotonic()
            if stop:
                return TaskReport(task.task_id, rank, INTERRUPTED, checkpointed=True,
                                  compute_time=compute, io_time=io, service_time=service,
                                  started=started, finished=time.time(),
                                  attempt_grain_steps=attempt_steps)

        result = run.result().to_dict()
        status = str(result.get("status", ""))
        if status not in KERNEL_STATUSES:
            raise RuntimeError(f"the kernel returned the unknown status {status!r}; "
                               f"expected one of {', '.join(KERNEL_STATUSES)}")
        t0 = time.perf_counter()
        meta = {"outcome": DONE, "rank": rank, "started": started, "finished": time.time(),
                "compute_time": compute, "result_status": status, "error": "",
                "traceback": ""}
        store.write_task(task, meta, result)
        with contextlib.suppress(FileNotFoundError):
            checkpoint.unlink()
        if not keep_packings:
            _remove_packing(run)
        io += time.perf_counter() - t0
        from campaign.adaptive import outcome_from_result

        return TaskReport(task.task_id, rank, DONE, result_status=status,
                          compute_time=compute, io_time=io, service_time=service,
                          grain_steps=int(result.get("grain_steps", 0)),
                          started=started, finished=time.time(),
                          attempt_grain_steps=attempt_steps,
                          summary=outcome_from_result(result).to_dict())
    except OSError as exc:
        if exc.errno not in MACHINE_ERRNOS:
            return _failed(task, store, rank, exc, started, compute, io, service, attempt_steps)
        return TaskReport(task.task_id, rank, INTERRUPTED, error=f"{exc} (task {task.task_id}"
                          "; free space or raise the quota, then rerun)",
                          traceback=traceback.format_exc(), compute_time=compute, io_time=io,
                          service_time=service, started=started, finished=time.time())
    except Exception as exc:
        return _failed(task, store, rank, exc, started, compute, io, service, attempt_steps)


MACHINE_ERRNOS = tuple(getattr(errno, n) for n in ("ENOSPC", "EDQUOT") if hasattr(errno, n))


def _remove_packing(run) -> None:
    path = run.packing_file()
    if path is not None:
        with contextlib.suppress(OSError):
            path.unlink()


def _failed(task, store, rank, exc, started, compute, io, service, attempt_steps=0
            ) -> TaskReport:
    message = f"{type(exc).__name__}: {exc}".strip()
    tb = traceback.format_exc()
    meta = {"outcome": FAILED, "rank": rank, "started": started, "finished": time.time(),
            "compute_time": compute, "result_status": "", "error": message,
            "traceback": tb}
    try:
        store.write_task(task, meta, None)
    except Exception as write_exc:  # the report still reaches the manager
        tb += f"\n(and writing the failure record failed: {write_exc})"
    return TaskReport(task.task_id, rank, FAILED, error=message, traceback=tb,
                      compute_time=compute, io_time=io, service_time=service,
                      started=started, finished=time.time(), attempt_grain_steps=attempt_steps)


def _save_checkpoint(run, path: Path) -> float:
    """Checkpoint to a temporary name, fsync, rename; return the wall time it took."""
    t0 = time.perf_counter()
    tmp = tmp_name(path).with_suffix(".h5")
    run.save_checkpoint(str(tmp))
    commit_tmp(tmp, path)
    return time.perf_counter() - t0


def worker_loop(comm, store: Store, settings, stop: StopFlag, packing_cache=None,
                keep_packings: bool = True, answer_timeout: float = 3600.0) -> None:
    """Ranks > 0: pull tasks from rank 0 until told to stop (see campaign.tags)."""
    request, payload = Tag.READY, None

    def between_chunks() -> bool:
        while comm.iprobe(0, Tag.SHUTDOWN) is not None:
            stop.set(comm.recv(0, Tag.SHUTDOWN) or signal.SIGTERM)
        return bool(stop)

    in_flight = None

    def on_chunk(progress: ChunkProgress) -> None:
        # At most one report in flight: when rank 0 is slow to receive, later chunks' reports
        # are dropped rather than queued (the next one supersedes them anyway).
        nonlocal in_flight
        if in_flight is None or in_flight.Test():
            in_flight = comm.isend(progress, 0, Tag.PROGRESS)

    while True:
        comm.send(payload, 0, request)
        tag, task = _wait_answer(comm, stop, answer_timeout)
        if tag != Tag.TASK:  # STOP, or no answer in time
            return
        if stop:  # a signal arrived before the task started: give it back
            comm.send(TaskReport(task.task_id, comm.rank, INTERRUPTED), 0, Tag.INTERRUPTED)
            return
        report = run_task(task, store, comm.rank,
                          service_interval=max(settings.service_interval, WORKER_CHUNK_WALL),
                          checkpoint_interval=settings.checkpoint_interval,
                          between_chunks=between_chunks, packing_cache=packing_cache,
                          keep_packings=keep_packings, on_chunk=on_chunk)
        if report.outcome == INTERRUPTED:
            comm.send(report, 0, Tag.INTERRUPTED)
            return
        request = Tag.DONE if report.outcome == DONE else Tag.FAILED
        payload = report


def _wait_answer(comm, stop: StopFlag, timeout: float):
    """Wait for the manager's TASK or STOP, polling (so signals are noticed) and consuming any
    SHUTDOWN on the way. Returns (tag, payload), or (None, None) after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        probe = comm.iprobe(0, None)
        if probe is None:
            time.sleep(0.002)
            continue
        tag = Tag(probe[1])
        payload = comm.recv(0, tag)
        if tag == Tag.SHUTDOWN:
            stop.set(payload or signal.SIGTERM)
            continue
        return tag, payload
    print(f"campaign: rank {comm.rank}: no answer from rank 0 in {timeout:.0f} s; exiting",
          file=sys.stderr)
    return None, None
