"""The result store: one file per finished (or failed) realization, written atomically.

Layout of ``<output>/``::

    grid.toml              the grid file of the latest run (for gather/status/report)
    history.json           the history table (campaign.history)
    history.log            task changes since history.json was written (append-only)
    status.json            how the last run ended (state, exit status, counts): job scripts
                           decide on resubmission from it, not from exit codes
    packings/              settled packings of unfinished tasks (the default packing cache)
    .lock, .owner          the output lock and its owner record (see OutputLock)
    tasks/<task_id>.h5     one per finished or failed realization
    checkpoints/<task_id>.h5   in-flight realizations (deleted once the task file exists)
    campaign.nc            the dataset (campaign gather)

Every file is written under a temporary name in the same directory, flushed, fsynced and
renamed, so a file under its final name is complete; temporary files left by a killed run are
removed when the next run starts. A task file records the task's identity (the canonical JSON
of its resolved scene, realization index and seed): a file counts as finished work only if
that identity matches the task's, so a stale or foreign file never does.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

TASK_FORMAT = "hopperflow-task-1"
TMP_MARK = ".tmp-"


def tmp_name(path: Path) -> Path:
    """The temporary sibling a file is written to before :func:`commit_tmp` renames it into
    place: hidden, and unique per host and process so that two writers never share one."""
    return path.with_name(f".{path.name}{TMP_MARK}{socket.gethostname()}-{os.getpid()}")


def fsync_path(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):  # not every filesystem allows fsync on a directory
        fsync_path(path)


def commit_tmp(tmp: Path, path: Path) -> None:
    """fsync ``tmp``, rename it to ``path`` and fsync the directory."""
    fsync_path(tmp)
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def atomic_write_text(path: Path, text: str) -> None:
    path = Path(path)
    tmp = tmp_name(path)
    with open(tmp, "w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


@dataclass(frozen=True)
class TaskFile:
    """A task file as read back: ``meta`` (outcome, identity, rank, times, error, traceback)
    and ``result`` (``RunResult.to_dict()``; None for a failed task)."""

    meta: dict[str, Any]
    result: dict[str, Any] | None


class Store:
    """Paths and atomic file operations under one output directory."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.tasks_dir = self.root / "tasks"
        self.checkpoints_dir = self.root / "checkpoints"

    # --- paths ------------------------------------------------------------------------------
    @property
    def history_path(self) -> Path:
        return self.root / "history.json"

    @property
    def grid_path(self) -> Path:
        return self.root / "grid.toml"

    @property
    def dataset_path(self) -> Path:
        return self.root / "campaign.nc"

    @property
    def status_path(self) -> Path:
        return self.root / "status.json"

    @property
    def progress_path(self) -> Path:
        return self.root / "progress.json"

    def write_progress(self, tasks: dict[str, dict[str, Any]]) -> None:
        """Rewrite ``progress.json``: the latest chunk report of each running or interrupted
        task (a handful of rows, one per rank). Informative only, so neither fsynced nor
        allowed to fail the run (a full disk is met, and reported, by the task files)."""
        record = {"format": "hopperflow-progress-1", "written": time.time(), "tasks": tasks}
        tmp = tmp_name(self.progress_path)
        try:
            tmp.write_text(json.dumps(record, separators=(",", ":")))
            os.replace(tmp, self.progress_path)
        except OSError:
            with contextlib.suppress(OSError):
                tmp.unlink()

    def read_progress(self) -> dict[str, dict[str, Any]]:
        """The task rows of ``progress.json`` ({} when missing or unreadable)."""
        try:
            tasks = json.loads(self.progress_path.read_text()).get("tasks", {})
        except (OSError, ValueError, AttributeError):
            return {}
        return tasks if isinstance(tasks, dict) else {}

    @property
    def packings_dir(self) -> Path:
        return self.root / "packings"

    def task_path(self, task_id: str) -> Path:
        return self.tasks_dir / f"{task_id}.h5"

    def checkpoint_path(self, task_id: str) -> Path:
        return self.checkpoints_dir / f"{task_id}.h5"

    def create(self) -> None:
        for d in (self.root, self.tasks_dir, self.checkpoints_dir):
            d.mkdir(parents=True, exist_ok=True)

    def remove_temporaries(self) -> int:
        """Delete temporary files left by killed runs; return how many."""
        count = 0
        for d in (self.root, self.tasks_dir, self.checkpoints_dir, self.packings_dir,
                  self.root / "gather"):
            if d.is_dir():
                for p in d.iterdir():
                    if TMP_MARK in p.name:
                        with contextlib.suppress(OSError):
                            p.unlink()
                            count += 1
        return count

    # --- task files -----------------------------------------------------------------------
    def write_task(self, task, meta: dict[str, Any], result: dict[str, Any] | None) -> Path:
        """Write a task's file atomically. ``meta`` must hold ``outcome`` ("done" or
        "failed"); the task's id and identity are added here."""
        import h5py

        path = self.task_path(task.task_id)
        tmp = tmp_name(path)
        with h5py.File(tmp, "w") as h5:
            h5.attrs["format"] = TASK_FORMAT
            h5.attrs["task_id"] = task.task_id
            h5.attrs["identity"] = task.identity()
            h5.attrs["params"] = json.dumps(task.params_dict, sort_keys=True)
            h5.attrs["point"] = task.point
            h5.attrs["realization"] = task.realization
            h5.attrs["seed"] = np.int64(task.seed)
            for key, value in meta.items():
                h5.attrs[key] = _attr(value)
            if result is not None:
                _write_group(h5.create_group("result"), result)
        commit_tmp(tmp, path)
        return path

    def read_task(self, task_id: str) -> TaskFile:
        import h5py

        with h5py.File(self.task_path(task_id), "r") as h5:
            meta = {k: _from_attr(v) for k, v in h5.attrs.items()}
            result = _read_group(h5["result"]) if "result" in h5 else None
        return TaskFile(meta, result)

    def load_task(self, task_id: str) -> TaskFile | None:
        """A task's file read in one open, or None if it is absent, unreadable or not a task
        file of this format (what :meth:`task_identity` would refuse)."""
        import h5py

        path = self.task_path(task_id)
        if not path.exists():
            return None
        try:
            with h5py.File(path, "r") as h5:
                if (h5.attrs.get("format") != TASK_FORMAT or "identity" not in h5.attrs
                        or "outcome" not in h5.attrs):
                    return None
                meta = {k: _from_attr(v) for k, v in h5.attrs.items()}
                result = _read_group(h5["result"]) if "result" in h5 else None
        except (OSError, KeyError):
            return None
        return TaskFile(meta, result)

    def task_identity(self, task_id: str) -> tuple[str, str] | None:
        """(identity, outcome) stored in a task's file, or None if absent or unreadable."""
        import h5py

        path = self.task_path(task_id)
        if not path.exists():
            return None
        try:
            with h5py.File(path, "r") as h5:
                if h5.attrs.get("format") != TASK_FORMAT:
                    return None
                return str(h5.attrs["identity"]), str(h5.attrs["outcome"])
        except (OSError, KeyError):
            return None

    def existing(self) -> tuple[set[str], set[str]]:
        """Task ids with a task file and with a checkpoint, from one listing of each directory
        (not one stat per task: at 10⁵ tasks on a network filesystem that is minutes)."""
        def ids(directory: Path) -> set[str]:
            try:
                with os.scandir(directory) as entries:
                    return {e.name[:-3] for e in entries
                            if e.name.endswith(".h5") and TMP_MARK not in e.name}
            except FileNotFoundError:
                return set()

        return ids(self.tasks_dir), ids(self.checkpoints_dir)

    def set_aside(self, path: Path, why: str) -> Path:
        """Rename an unusable file out of the way (kept for inspection)."""
        target = path.with_name(f"{path.name}.{why}")
        os.replace(path, target)
        return target


def write_status(path: Path, state: str, exit_status: int, message: str = "",
                 counts: dict[str, int] | None = None, **extra: Any) -> None:
    """Record how a run ended (``status.json``), atomically. ``state`` is one of
    :data:`STATES`; ``resumable`` says whether running the same command again makes
    progress (the job scripts resubmit only then)."""
    record = {"format": "hopperflow-status-1", "state": state, "exit_status": exit_status,
              "resumable": state in RESUMABLE, "message": message, "counts": counts or {},
              "time": time.time(), "host": socket.gethostname(), "pid": os.getpid(),
              "job": job_id(), **extra}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(record, indent=1) + "\n")


STATES = ("complete", "failures", "interrupted", "error", "stopped", "gather-failed")
"""complete: every task done. failures: every task finished, some failed (rerunning does not
retry them). interrupted: stopped by a signal or the deadline with tasks left, resumable.
error: bad grid file, options or output directory, or a launcher mismatch; nothing ran.
stopped: a problem of the machine that a rerun would meet again (disk full, quota).
gather-failed: every task finished but the dataset could not be written."""
RESUMABLE = ("interrupted",)


def read_status(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def job_id() -> str:
    """The batch job this process runs in (SLURM or PBS), or ""."""
    return os.environ.get("SLURM_JOB_ID") or os.environ.get("PBS_JOBID") or ""


class OutputInUse(OSError):
    pass


class OutputLock:
    """Keep two campaigns from sharing one output directory, also across nodes.

    ``flock`` on ``<output>/.lock`` is the first guard, but on Lustre mounted with
    ``localflock``, NFS with ``nolock`` and BeeGFS (by default) it succeeds on every node and
    locks only within one: two job chains on different nodes would both get it. So the holder
    also keeps an owner record, ``<output>/.owner`` (host, pid, batch job, heartbeat time),
    rewritten every ``heartbeat_interval`` seconds by rank 0 while it schedules. A new campaign
    refuses an output whose record is held by a live process on this host, or by another host
    whose heartbeat is fresher than ``stale_after`` seconds, unless the record is its own job's
    (a requeued job restarting). A record whose holder is dead (same host) or silent (another
    host) is taken over, with a note. Clocks of the nodes are assumed to agree to a few
    seconds (NTP), far below ``stale_after``.
    """

    def __init__(self, root: Path, heartbeat_interval: float = 30.0,
                 stale_after: float = 150.0):
        self.root = Path(root)
        self.heartbeat_interval, self.stale_after = heartbeat_interval, stale_after
        self.fh = None
        self.flocked = False
        """Whether flock succeeded: then no other process of this host holds the output."""
        self.last_beat = 0.0
        self.note = ""

    @property
    def owner_path(self) -> Path:
        return self.root / ".owner"

    def acquire(self) -> "OutputLock":
        import fcntl

        self.root.mkdir(parents=True, exist_ok=True)
        fh = open(self.root / ".lock", "a+")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            self.flocked = True
        except BlockingIOError:
            fh.close()
            owner = self.read_owner()
            raise OutputInUse(f"{self.root} is in use by {_describe(owner)}; wait for it to "
                              "finish or use another output") from None
        except OSError:
            pass  # no flock on this filesystem: the owner record below still guards
        self.fh = fh
        try:
            self._check_owner()
        except OutputInUse:
            self.close(release=False)
            raise
        self.beat(force=True)
        return self

    def read_owner(self) -> dict[str, Any] | None:
        try:
            return json.loads(self.owner_path.read_text())
        except (OSError, ValueError):
            return None

    def _check_owner(self) -> None:
        owner = self.read_owner()
        if not owner or owner.get("released"):
            return
        host, pid, job = owner.get("host"), int(owner.get("pid", -1)), owner.get("job", "")
        age = time.time() - float(owner.get("heartbeat", 0.0))
        if host == socket.gethostname():
            # flock works between the processes of one host on every filesystem that has it,
            # so holding it means the recorded owner is gone (killed before it could clear
            # its record; its pid may survive as a zombie no one reaps).
            if self.flocked or pid == os.getpid() or not _alive(pid):
                self.note = f"took over the output lock of {_describe(owner)}, which is gone"
                return
            raise OutputInUse(f"{self.root} is in use by {_describe(owner)} on this host; "
                              "wait for it to finish or use another output")
        if job and job == job_id():
            self.note = f"took over the output lock of {_describe(owner)} (this job, requeued)"
            return
        if age < self.stale_after:
            raise OutputInUse(
                f"{self.root} is in use by {_describe(owner)} (heartbeat {age:.0f} s ago); "
                "flock on this filesystem locks within one node only (Lustre localflock, NFS "
                "nolock, BeeGFS), so the owner record decides. Wait for that campaign to "
                f"finish, or, if it is dead, for its record to be {self.stale_after:.0f} s "
                f"old, or delete {self.owner_path}")
        self.note = (f"took over the output lock of {_describe(owner)}, silent for "
                     f"{age:.0f} s")

    def beat(self, force: bool = False) -> None:
        """Refresh the owner record (cheap to call often: writes every heartbeat_interval)."""
        now = time.monotonic()
        if not force and now - self.last_beat < self.heartbeat_interval:
            return
        record = {"host": socket.gethostname(), "pid": os.getpid(), "job": job_id(),
                  "heartbeat": time.time(), "since": time.ctime(), "released": False}
        with contextlib.suppress(OSError):
            atomic_write_text(self.owner_path, json.dumps(record) + "\n")
            if self.fh is not None:  # the human-readable line other campaigns print
                self.fh.seek(0)
                self.fh.truncate()
                self.fh.write(f"{_describe(record)}\n")
                self.fh.flush()
        self.last_beat = now

    def close(self, release: bool = True) -> None:
        if release:
            with contextlib.suppress(OSError):
                owner = self.read_owner()
                if owner and owner.get("host") == socket.gethostname() \
                        and owner.get("pid") == os.getpid():
                    self.owner_path.unlink()
        if self.fh is not None:
            with contextlib.suppress(OSError):
                self.fh.close()
            self.fh = None


def _describe(owner: dict[str, Any] | None) -> str:
    if not owner:
        return "another process"
    job = f" (job {owner['job']})" if owner.get("job") else ""
    return f"pid {owner.get('pid')} on {owner.get('host')}{job} since {owner.get('since', '?')}"


def _alive(pid: int) -> bool:
    """Whether a process of this host runs (a zombie does not)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


def _attr(value: Any) -> Any:
    if value is None:
        return "null:"
    if isinstance(value, (bool, np.bool_)):
        return np.bool_(value)
    return value


def _from_attr(value: Any) -> Any:
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, str) and value == "null:":
        return None
    if isinstance(value, np.generic):
        return value.item()
    return value


def _write_group(group, values: dict[str, Any]) -> None:
    nones = []
    for key, value in values.items():
        if value is None:
            nones.append(key)
        elif isinstance(value, dict):
            _write_group(group.create_group(key), value)
        elif isinstance(value, np.ndarray) or isinstance(value, (list, tuple)):
            group.create_dataset(key, data=np.asarray(value))
        else:
            group.attrs[key] = _attr(value)
    group.attrs["__none__"] = json.dumps(nones)


def _read_group(group) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in group.attrs.items():
        if key == "__none__":
            for name in json.loads(_from_attr(value)):
                out[name] = None
        else:
            out[key] = _from_attr(value)
    for key, item in group.items():
        out[key] = _read_group(item) if hasattr(item, "keys") else item[()]
    return out


def packing_cache_dir(option: str | None, output: Path) -> Path:
    """The packing cache of a campaign: ``--packing-cache``, else ``HOPPERFLOW_CACHE``, else
    ``<output>/packings``, beside the results (on a cluster: the scratch filesystem, not the
    home directory's quota)."""
    if option:
        return Path(option)
    if os.environ.get("HOPPERFLOW_CACHE"):
        return Path(os.environ["HOPPERFLOW_CACHE"])
    return Store(output).packings_dir
