"""The history: one row per task (id, parameters, status, times, rank), the campaign's status.

Rank 0 keeps the history in memory (a few hundred bytes per task, never results). It writes the
whole table to ``<output>/history.json`` (atomically) when a run starts and ends; in between,
every change of a task's state is written as one JSON line to ``<output>/history.log``
(buffered, flushed and fsynced at most every few seconds), so that neither the cost of saving
nor rank 0's memory grows with the campaign (a 10⁵-task history is ~40 MB). The log is folded into the table whenever it has grown larger than the table itself,
which keeps the amortised cost per changed row constant. :meth:`History.load_rows` reads the
table and then the log. Status counts are kept incrementally, not recounted per call. Resuming
means handing the old history back in: :meth:`History.resume` takes the rows of a previous
run and reconciles them with the task files, which are the durable record of finished work
(a task file is written by temp + fsync + rename, so it is either complete or absent; a
history saved just before a kill -9 may lag behind it, never the other way round).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from campaign.grid import Task

PENDING, RUNNING, DONE, FAILED = "pending", "running", "done", "failed"
STATUSES = (PENDING, RUNNING, DONE, FAILED)


@dataclass
class TaskRecord:
    """One row of the history. Times are Unix seconds (wall clock); durations in seconds."""

    task_id: str
    point: int
    realization: int
    seed: int
    params: dict[str, Any]
    status: str = PENDING
    rank: int = -1
    allocated: float = 0.0
    """When the manager handed the task out (rank 0's clock)."""
    started: float = 0.0
    finished: float = 0.0
    """When the running rank started and finished the last attempt (that rank's clock)."""
    attempts: int = 0
    checkpointed: bool = False
    result_status: str = ""
    """The kernel's status of a finished task (empty, jammed, ...)."""
    error: str = ""
    """First line of the error of a failed task (the traceback is in its task file)."""
    cost: float = 0.0
    """Estimated core-seconds (for longest-first scheduling and the ETA)."""
    compute_time: float = 0.0
    """Wall seconds inside the kernel (settling and discharge) in the last attempt."""
    io_time: float = 0.0
    """Wall seconds writing the task file and checkpoints in the last attempt."""
    service_time: float = 0.0
    """Wall seconds the running rank spent servicing other ranks (rank 0 only)."""
    grain_steps: int = 0

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def changes(self) -> dict[str, Any]:
        """The fields a run changes (the log's rows; the rest is fixed by the task)."""
        return {k: getattr(self, k) for k in _MUTABLE}


_FIXED = ("point", "realization", "seed", "params", "cost")
_MUTABLE = tuple(f.name for f in dataclasses.fields(TaskRecord) if f.name not in _FIXED)
LOG_MIN_BYTES = 1 << 20
"""The log is not folded into the table before it reaches this size."""


def log_path(path: Path) -> Path:
    """The append-only log beside a history table (``history.json`` -> ``history.log``)."""
    return Path(path).with_suffix(".log")


@dataclass
class History:
    records: dict[str, TaskRecord]
    order: list[str]
    info: dict[str, Any] = field(default_factory=dict)
    """Campaign-level provenance: first start, sessions, versions, ..."""
    _counts: dict[str, int] | None = field(default=None, repr=False)
    _log_path: Path | None = field(default=None, repr=False)
    """The log beside the table last saved; changes are logged only once a table exists."""
    _log: Any = field(default=None, repr=False)
    _table_bytes: int = field(default=0, repr=False)
    _log_bytes: int = field(default=0, repr=False)

    @classmethod
    def from_tasks(cls, tasks: Iterable[Task], costs: dict[str, float] | None = None
                   ) -> "History":
        records, order = {}, []
        for task in tasks:
            records[task.task_id] = TaskRecord(task.task_id, task.point, task.realization,
                                               task.seed, task.params_dict,
                                               cost=(costs or {}).get(task.task_id, 0.0))
            order.append(task.task_id)
        return cls(records, order)

    # --- queries --------------------------------------------------------------------------
    def __getitem__(self, task_id: str) -> TaskRecord:
        return self.records[task_id]

    def __iter__(self):
        return (self.records[t] for t in self.order)

    def counts(self) -> dict[str, int]:
        """Tasks per status (a copy; kept up to date by the transitions, O(1))."""
        if self._counts is None:
            self.recount()
        return dict(self._counts)

    def recount(self) -> None:
        """Count the statuses afresh: after statuses were set directly (campaign.run.prepare)."""
        out = {s: 0 for s in STATUSES}
        for record in self.records.values():
            out[record.status] += 1
        self._counts = out

    # --- transitions ----------------------------------------------------------------------
    def add(self, task: Task, cost: float = 0.0) -> TaskRecord:
        """A task made during the run (an adaptive campaign's next realization), pending. Its
        whole row is logged, so that :meth:`load_rows` knows it after a kill."""
        record = TaskRecord(task.task_id, task.point, task.realization, task.seed,
                            task.params_dict, cost=float(cost))
        self.records[task.task_id] = record
        self.order.append(task.task_id)
        if self._counts is not None:
            self._counts[PENDING] += 1
        if self._log_path is not None:
            if self._log is None:
                self._log = open(self._log_path, "a")
            line = json.dumps(record.to_json(), separators=(",", ":")) + "\n"
            self._log.write(line)
            self._log_bytes += len(line)
        return record

    def _set_status(self, r: TaskRecord, status: str) -> None:
        if self._counts is not None:
            self._counts[r.status] -= 1
            self._counts[status] += 1
        r.status = status

    def _logged(self, r: TaskRecord) -> None:
        if self._log_path is None:
            return
        if self._log is None:
            self._log = open(self._log_path, "a")
        line = json.dumps(r.changes(), separators=(",", ":")) + "\n"
        self._log.write(line)
        self._log_bytes += len(line)

    def start(self, task_id: str, rank: int) -> None:
        r = self.records[task_id]
        self._set_status(r, RUNNING)
        r.rank, r.allocated, r.finished = rank, time.time(), 0.0
        r.attempts += 1
        self._logged(r)

    def finish(self, task_id: str, report: "Any") -> None:
        """Record a worker's :class:`campaign.worker.TaskReport`."""
        r = self.records[task_id]
        self._set_status(r, report.outcome if report.outcome in (DONE, FAILED) else PENDING)
        r.rank = report.rank
        r.started = report.started
        r.finished = report.finished if r.status != PENDING else 0.0
        r.checkpointed = report.checkpointed
        r.result_status = report.result_status
        r.error = report.error
        r.compute_time, r.io_time = report.compute_time, report.io_time
        r.service_time, r.grain_steps = report.service_time, report.grain_steps
        self._logged(r)

    # --- persistence ----------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        return {"format": "hopperflow-history-1", "info": self.info,
                "tasks": [self.records[t].to_json() for t in self.order]}

    def save(self, path: Path) -> None:
        """Write the whole table atomically, then empty the log it now contains. (A kill
        between the two leaves log rows that the table already has: reading them again is
        harmless, each row is the task's whole changing state.)"""
        from campaign.store import atomic_write_text

        text = json.dumps(self.to_json(), separators=(",", ":"))
        atomic_write_text(path, text)
        self.close()
        self._log_path = log_path(path)
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self._log_path)
        self._table_bytes, self._log_bytes = len(text), 0

    def append(self, path: Path) -> None:
        """Make the changes logged since the last call durable (flush + fsync: O(changes));
        fold the log into the table once it is larger than the table."""
        if self._log_path != log_path(path) or not Path(path).exists():
            self.save(path)
            return
        if self._log is None:
            return
        if self._log_bytes > max(self._table_bytes, LOG_MIN_BYTES):
            self.save(path)
            return
        self._log.flush()
        os.fsync(self._log.fileno())

    def close(self) -> None:
        """Close the log (it stays readable; :meth:`save` empties it)."""
        if self._log is not None:
            with contextlib.suppress(OSError):
                self._log.close()
            self._log = None

    @staticmethod
    def load_rows(path: Path) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
        """Rows (by task id) and info of a saved history, the log's changes applied; empty if
        missing or unreadable. A torn last line of the log (a kill while appending) is
        ignored."""
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, ValueError):
            return {}, {}
        rows = {row["task_id"]: row for row in data.get("tasks", []) if "task_id" in row}
        try:
            with open(log_path(path)) as fh:
                for line in fh:
                    try:
                        change = json.loads(line)
                    except ValueError:
                        continue
                    row = rows.get(change.get("task_id"))
                    if row is not None:
                        row.update(change)
                    elif "point" in change and "realization" in change:
                        rows[change["task_id"]] = change  # a task added during the run
        except OSError:
            pass
        return rows, data.get("info", {})

    def resume(self, rows: dict[str, dict[str, Any]]) -> None:
        """Take over attempts, times and ranks of a previous run's rows (by task id). Status is
        not taken over: the caller sets it from the task files and checkpoints."""
        for task_id, row in rows.items():
            record = self.records.get(task_id)
            if record is None:
                continue
            for key in ("rank", "allocated", "started", "finished", "attempts", "compute_time",
                        "io_time",
                        "service_time", "grain_steps"):
                if key in row:
                    setattr(record, key, type(getattr(record, key))(row[key]))
