"""The history: one row per task (id, parameters, status, times, rank), the campaign's status.

Rank 0 keeps the history in memory (a few hundred bytes per task, never results) and saves it
to ``<output>/history.json`` atomically, at most every few seconds and at the end. Resuming
means handing the old history back in: :meth:`History.resume` takes the rows of a previous
run and reconciles them with the task files, which are the durable record of finished work
(a task file is written by temp + fsync + rename, so it is either complete or absent; a
history saved just before a kill -9 may lag behind it, never the other way round).
"""

from __future__ import annotations

import dataclasses
import json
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


@dataclass
class History:
    records: dict[str, TaskRecord]
    order: list[str]
    info: dict[str, Any] = field(default_factory=dict)
    """Campaign-level provenance: first start, sessions, versions, ..."""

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
        out = {s: 0 for s in STATUSES}
        for record in self.records.values():
            out[record.status] += 1
        return out

    # --- transitions ----------------------------------------------------------------------
    def start(self, task_id: str, rank: int) -> None:
        r = self.records[task_id]
        r.status, r.rank, r.allocated, r.finished = RUNNING, rank, time.time(), 0.0
        r.attempts += 1

    def finish(self, task_id: str, report: "Any") -> None:
        """Record a worker's :class:`campaign.worker.TaskReport`."""
        r = self.records[task_id]
        r.status = report.outcome if report.outcome in (DONE, FAILED) else PENDING
        r.rank = report.rank
        r.started = report.started
        r.finished = report.finished if r.status != PENDING else 0.0
        r.checkpointed = report.checkpointed
        r.result_status = report.result_status
        r.error = report.error
        r.compute_time, r.io_time = report.compute_time, report.io_time
        r.service_time, r.grain_steps = report.service_time, report.grain_steps

    # --- persistence ----------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        return {"format": "hopperflow-history-1", "info": self.info,
                "tasks": [self.records[t].to_json() for t in self.order]}

    def save(self, path: Path) -> None:
        from campaign.store import atomic_write_text

        atomic_write_text(path, json.dumps(self.to_json(), indent=1))

    @staticmethod
    def load_rows(path: Path) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
        """Rows (by task id) and info of a saved history; empty if missing or unreadable."""
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, ValueError):
            return {}, {}
        rows = {row["task_id"]: row for row in data.get("tasks", []) if "task_id" in row}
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
