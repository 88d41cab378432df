"""Rank 0: the manager, which schedules and also computes.

The loop is plain: receive, record, allocate, send (:meth:`Manager.service`). Rank 0 runs
tasks itself and calls :meth:`Manager.service` between kernel chunks, so the other ranks are
answered within about one chunk (``service_interval``) and two ranks keep two cores busy.
Scheduling is dynamic pull, longest expected realization first. The manager keeps only the
history (status per task) in memory; results go straight from the ranks to their task files.

A signal on any rank (SIGTERM, SIGINT, SIGUSR1), the ``deadline`` passing on rank 0, or a
rank reporting that the machine cannot take more results (disk full, quota) starts a shutdown:
no new tasks, every running task is told to checkpoint (``SHUTDOWN``), and rank 0 returns once
every rank has stopped or ``shutdown_timeout`` has passed.

Running tasks report after every chunk (``PROGRESS``: simulated time, grains left,
grain-steps); rank 0 feeds the progress line with them and rewrites ``<output>/progress.json``
(the latest report of each running or interrupted task: O(ranks), not O(tasks)) at most every
``save_interval`` seconds, for ``campaign status``.

An adaptive campaign (a grid with [target]) hands the manager an
:class:`~campaign.adaptive.Allocator`: once the queue (the pilot realizations, and those a
killed run had handed out) is empty, each free rank gets the realization the allocator chooses
from the results recorded so far. The new task's history row is made durable (fsync) before the
task is sent, so a kill -9 at any moment leaves a store from which a rerun knows every
realization handed out: none is lost or run twice. A rank that asks when the allocator has
nothing to hand out while realizations are still running is kept waiting (not stopped) until
one of them reports, since a measured cost below its estimate may free budget; it is stopped
once nothing is running and the allocator is finished.

Every step costs the same whatever the number of tasks: the queue is a deque, status counts
are kept by the history as tasks change, and the periodic save only flushes the changes the
history has logged since (:meth:`History.append`).
"""

from __future__ import annotations

import collections
import sys
import time

from campaign.grid import Task
from campaign.history import DONE, FAILED, PENDING, RUNNING, History
from campaign.progress import Progress
from campaign.store import Store
from campaign.tags import Tag
from campaign.worker import INTERRUPTED, ChunkProgress, StopFlag, TaskReport, run_task


class Manager:
    def __init__(self, comm, history: History, queue: list[Task], store: Store, settings,
                 progress: Progress, stop: StopFlag, *, labels: dict[int, str] | None = None,
                 packing_cache=None, keep_packings: bool = False,
                 deadline: float | None = None, heartbeat=None, save_interval: float = 5.0,
                 shutdown_timeout: float = 300.0, allocator=None, grid=None,
                 costs: dict[int, float] | None = None):
        self.comm, self.history, self.store, self.settings = comm, history, store, settings
        self.queue = collections.deque(queue)  # sorted: longest expected first
        self.progress, self.stop = progress, stop
        self.labels = labels or {}
        self.packing_cache, self.keep_packings = packing_cache, keep_packings
        self.deadline = deadline
        """Unix time at which the shutdown starts (None: only on a signal)."""
        self.heartbeat = heartbeat or (lambda: None)
        """Called at every save (the output lock's owner record; cheap, rate-limited)."""
        self.fatal = ""
        """Why the campaign stopped on a problem a rerun would meet again, or ""."""
        self.save_interval, self.shutdown_timeout = save_interval, shutdown_timeout
        self.active = set(range(1, comm.size))  # ranks that have not been stopped
        self.running: dict[int, str] = {}  # rank -> task id
        self.shutting_down = False
        self.shutdown_started = 0.0
        self.last_save = 0.0
        self.failures = 0
        self.chunks: dict[str, dict] = {
            task_id: row for task_id, row in store.read_progress().items()
            if task_id in history.records and history[task_id].status == PENDING
            and history[task_id].checkpointed and isinstance(row, dict)}
        """Latest chunk report of each running (or interrupted) task, as in progress.json;
        a previous run's rows are kept for the checkpoints they describe until resumed."""
        self.chunks_changed = True
        self.allocator, self.grid = allocator, grid
        """An adaptive campaign's allocator and grid (new tasks are ``grid.task(point, r)``)."""
        self.costs = costs or {}
        """Estimated core-seconds of a realization per point, for new tasks' history rows."""
        self.waiting: list[int] = []
        """Ranks > 0 kept waiting for a realization the budget may still allow."""

    # --- the loop ---------------------------------------------------------------------------
    def run(self) -> None:
        """Rank 0's work: compute tasks while servicing, then wait for the other ranks."""
        self.save(force=True)
        # Hand the other ranks their first tasks before rank 0 starts its own: its first chunk
        # also loads the compiled kernels, and a worker must not wait that long.
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and self.queue and not self.shutting_down and any(
                rank in self.active and rank not in self.running
                for rank in range(1, self.comm.size)):
            self.service()
            time.sleep(0.0005)
        while True:
            self.service()
            task = self.allocate(0)
            while task is None and self.may_allocate_later():
                time.sleep(0.002)
                self.service()
                task = self.allocate(0)
            if task is None:
                break
            report = run_task(task, self.store, 0,
                              service_interval=self.settings.service_interval,
                              checkpoint_interval=self.settings.checkpoint_interval,
                              between_chunks=self.service, packing_cache=self.packing_cache,
                              keep_packings=self.keep_packings, on_chunk=self.chunk)
            self.running.pop(0, None)
            self.record(report)
        while self.active:
            self.service()
            if self.shutting_down and (time.monotonic() - self.shutdown_started
                                       > self.shutdown_timeout):
                self.progress.message(
                    f"campaign: ranks {sorted(self.active)} did not stop within "
                    f"{self.shutdown_timeout:.0f} s of the shutdown; leaving them",
                    sys.stderr)
                break
            time.sleep(0.002)
        self.comm.test_sends()
        self.save(force=True)
        self.progress.close(self.history.counts())

    def service(self) -> bool:
        """Answer every waiting message; return True if the campaign is shutting down."""
        if self.stop and not self.shutting_down:
            self.begin_shutdown(f"{self.stop.name} received on rank 0")
        if (self.deadline is not None and not self.shutting_down
                and time.time() >= self.deadline):
            self.begin_shutdown(f"the deadline ({time.ctime(self.deadline)}) has come")
        while (probe := self.comm.iprobe()) is not None:
            source, tag = probe
            payload = self.comm.recv(source, tag)  # receive
            tag = Tag(tag)
            if tag == Tag.PROGRESS:  # no answer: the sender is computing
                self.chunk(payload)
                continue
            if isinstance(payload, TaskReport):
                self.running.pop(source, None)
                self.record(payload)  # record
            if tag == Tag.INTERRUPTED:
                self.active.discard(source)
                self.begin_shutdown(f"rank {source} was interrupted")
                continue
            self.answer(source)  # allocate, send
        if self.waiting:
            for rank in list(self.waiting):
                self.waiting.remove(rank)
                self.answer(rank)
        self.comm.test_sends()
        self.save()
        self.progress.tick(self.history.counts())
        return self.shutting_down

    # --- steps ------------------------------------------------------------------------------
    def answer(self, rank: int) -> None:
        """Send a rank > 0 its next task, keep it waiting, or stop it."""
        task = self.allocate(rank)
        if task is not None:
            self.comm.isend(task, rank, Tag.TASK)
        elif self.may_allocate_later():
            self.waiting.append(rank)
        else:
            self.comm.isend(None, rank, Tag.STOP)
            self.active.discard(rank)

    def may_allocate_later(self) -> bool:
        """Whether the allocator has nothing to hand out now but may once a running
        realization reports (the budget's share of what is running)."""
        return (self.allocator is not None and not self.shutting_down and bool(self.running)
                and not self.allocator.finished())

    def allocate(self, rank: int) -> Task | None:
        if self.shutting_down:
            return None
        new = False
        if self.queue:
            task = self.queue.popleft()
        elif self.allocator is not None:
            chosen = self.allocator.allocate()
            if chosen is None:
                return None
            task = self.grid.task(*chosen)
            cost = self.costs.get(task.point, 0.0)
            self.history.add(task, cost)
            self.progress.total += 1
            self.progress.remaining_cost += cost
            new = True
        else:
            return None
        self.history.start(task.task_id, rank)
        self.running[rank] = task.task_id
        if new:  # durable before it is sent: a rerun after kill -9 must know it was handed out
            self.history.append(self.store.history_path)
            self.last_save = time.monotonic()
        return task

    def chunk(self, progress: ChunkProgress) -> None:
        """A running task's report after a chunk (O(1): the file is rewritten by :meth:`save`)."""
        if self.history[progress.task_id].status != RUNNING:
            return  # cannot happen (MPI keeps one sender's order); never resurrect a task
        self.progress.chunk(progress.task_id, progress.grain_steps,
                            self.history[progress.task_id].cost)
        self.chunks[progress.task_id] = {
            "rank": progress.rank, "phase": progress.phase, "time": progress.time,
            "grains_left": progress.grains_left, "grain_steps": progress.grain_steps,
            "reported": progress.reported, "checkpointed": False}
        self.chunks_changed = True

    def record(self, report: TaskReport) -> None:
        record = self.history[report.task_id]
        self.history.finish(report.task_id, report)
        if self.allocator is not None and report.outcome in (DONE, FAILED):
            from campaign.adaptive import Outcome, failed_outcome

            outcome = (Outcome(**report.summary) if report.outcome == DONE and report.summary
                       else failed_outcome(report.compute_time))
            self.allocator.record(record.point, record.realization, outcome)
        if report.task_id in self.chunks:
            self.chunks_changed = True
            if report.outcome == INTERRUPTED and report.checkpointed:
                self.chunks[report.task_id]["checkpointed"] = True  # resumes from there
            else:
                del self.chunks[report.task_id]
        if report.outcome == INTERRUPTED:
            if report.error and not self.fatal:  # the machine, not the realization
                self.fatal = f"rank {report.rank}: {report.error}"
                self.begin_shutdown(self.fatal)
            return
        self.progress.record(record.cost, report.attempt_grain_steps, report.task_id)
        if report.outcome == FAILED:
            self.failures += 1
            last = report.traceback.strip().splitlines()[-3:] if report.traceback else []
            where = self.labels.get(record.point, f"point {record.point}")
            self.progress.message(
                f"campaign: FAILED task {record.task_id} ({where}, realization "
                f"{record.realization}) on rank {report.rank}: {report.error}"
                + ("\n    " + "\n    ".join(last) if last else ""), sys.stderr)
        self.save()

    def begin_shutdown(self, why: str) -> None:
        if self.shutting_down:
            return
        self.shutting_down = True
        self.shutdown_started = time.monotonic()
        self.progress.message(f"campaign: {why}; checkpointing running realizations and "
                              "stopping (rerun the same command to resume)", sys.stderr)
        signum = int(self.stop.signum or 15)
        for rank in sorted(self.running):
            if rank != 0:
                self.comm.isend(signum, rank, Tag.SHUTDOWN)
        for rank in self.waiting:  # waiting for a task that will now never come
            self.comm.isend(None, rank, Tag.STOP)
            self.active.discard(rank)
        self.waiting = []
        if self.stop.signum is None:
            self.stop.set(signum)  # rank 0's own task checkpoints at its next chunk

    def save(self, force: bool = False) -> None:
        now = time.monotonic()
        if force:
            self.history.save(self.store.history_path)
            self.last_save = now
        elif now - self.last_save >= self.save_interval:
            self.history.append(self.store.history_path)
            self.last_save = now
        else:
            self.heartbeat()
            return
        if self.chunks_changed:
            self.store.write_progress(self.chunks)
            self.chunks_changed = False
        self.heartbeat()

    # --- outcome ----------------------------------------------------------------------------
    def complete(self) -> bool:
        counts = self.history.counts()
        return (counts[PENDING] == 0 and counts["running"] == 0
                and (self.allocator is None or self.allocator.finished()))
