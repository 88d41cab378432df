"""``campaign gather``: the task files of a campaign -> ``<output>/campaign.nc``.

The dataset is built from the grid stored in the output directory (``grid.toml``), so every
task of the grid has a row on ``task``, finished or not, in grid order (point, then
realization), whatever the number of ranks or the order in which tasks finished. Jams and shakes
are CF contiguous ragged arrays; N(t) is put on a common time axis. The file is written to a
temporary name and renamed, so a reader never sees a half-written dataset. The layout, units,
long names and statuses are those of :mod:`campaign.schema` (described in docs/dataset.md),
whose ``assemble`` builds the dataset.

A gather can resume: what it takes from each task file is saved as it goes, a shard of
:data:`SHARD_TASKS` tasks at a time, under ``<output>/gather/`` (:class:`GatherCache`). A
gather killed half-way through 10⁵ task files, or run again after more tasks finished, reads
only the task files it has not read yet or that changed since (size and modification time),
each in one open. The shards are a cache: deleting them costs one full read.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from campaign import schema
from campaign.grid import Grid
from campaign.history import History
from campaign.store import TMP_MARK, Store, commit_tmp, tmp_name

VARIABLES = schema.VARIABLES
RUN_DEPENDENT = schema.RUN_DEPENDENT
FIELD_QUANTITIES = tuple(schema.FIELD_QUANTITIES)

# Per-task variables read from a finished task's result as they are.
_RESULT_FLOATS = ("empty_time", "end_time", "shaking_time", "final_flow_time", "mass_flux",
                  "bulk_density", "packing_fraction", "wall_time", "settle_wall_time",
                  "packing_settle_wall_time", "settle_time", "grain_steps_per_second", "max_overlap_fraction", "time_step",
                  "hertz_collision_time")


def gather(output: str | Path, grid: Grid | None = None) -> Path:
    """Consolidate the task files under ``output`` into ``output/campaign.nc`` (atomically)
    and return its path."""
    store = Store(output)
    if grid is None:
        if not store.grid_path.exists():
            raise FileNotFoundError(f"{store.grid_path} not found: is {output} a campaign "
                                    "output directory?")
        from campaign.adaptive import load_campaign_grid

        grid = load_campaign_grid(store)
    dataset = build_dataset(store, grid)
    path = store.dataset_path
    tmp = tmp_name(path)
    # to_netcdf's encoding replaces a variable's own (dtype, _FillValue): add to it.
    encoding = {name: {**v.encoding, "zlib": True, "complevel": 4}
                for name, v in dataset.variables.items()
                if v.dtype.kind in "fiu" and v.size > 1024}
    dataset.to_netcdf(tmp, format="NETCDF4", engine="netcdf4", encoding=encoding)
    commit_tmp(tmp, path)
    return path


def build_dataset(store: Store, grid: Grid):
    """The xarray Dataset of a campaign (docs/dataset.md), assembled by
    :func:`campaign.schema.assemble`."""
    if grid.adaptive:
        from campaign.adaptive import handed_out

        rows, _ = History.load_rows(store.history_path)
        with_file, with_checkpoint = store.existing()
        tasks = grid.tasks(handed_out(grid, rows, with_file | with_checkpoint))
    else:
        tasks = grid.tasks()
    finished = []  # (point, realization, outcome) for the allocator's stop reasons
    points = {p.index: p for p in grid.points}
    n = len(tasks)
    per_task: dict[str, Any] = {name: np.full(n, np.nan) for name in schema.TASK_INPUTS}
    per_task["status"] = np.full(n, "pending", dtype=object)
    per_task["error"] = np.full(n, "", dtype=object)
    per_task["task_id"] = np.array([t.task_id for t in tasks], dtype=object)
    per_task["point"] = np.array([t.point for t in tasks], dtype=np.int64)
    per_task["realization"] = np.array([t.realization for t in tasks], dtype=np.int64)
    per_task["seed"] = np.array([t.seed for t in tasks], dtype=np.int64)
    per_task["n_grains"] = np.array([points[t.point].scene_dict["n_grains"] for t in tasks],
                                    dtype=np.int64)
    jams: dict[str, list] = {k: [] for k in schema.JAM_INPUTS}
    shakes: dict[str, list] = {k: [] for k in schema.SHAKE_INPUTS}
    series: list[tuple[int, np.ndarray, np.ndarray]] = []
    fields: dict[int, dict[str, Any]] = {}

    for k, record in enumerate(task_records(store, grid, tasks)):
        if record is None:
            continue  # absent, unreadable or stale: the task counts as pending
        for key, value in record.scalars.items():
            if key in per_task:  # compute_time is the allocator's only
                per_task[key][k] = value
        if grid.adaptive:
            finished.append((tasks[k].point, tasks[k].realization, _outcome(record)))
        if not record.arrays:
            continue  # failed: status, error and rank only
        a = record.arrays
        jams["jam_task"].append(np.full(a["jam_time"].size, k, dtype=np.int64))
        for key in ("jam_time", "detection_time", "survival_time", "shakes",
                    "jam_grains_remaining"):
            jams[key].append(a[key])
        for key in ARCH_STATISTICS:
            # Records of task files (and gather caches) from before arches were stored.
            jams[key].append(a.get(key, np.full(a["jam_time"].size, np.nan)))
        jams["jam_grains_discharged"].append(_jam_grains_discharged(
            a.get("jam_grains_discharged"), a["jam_grains_remaining"],
            points[tasks[k].point].scene_dict["n_grains"]))
        shakes["shake_task"].append(np.full(a["shake_start"].size, k, dtype=np.int64))
        shakes["shake_start"].append(a["shake_start"])
        interval, repeat = schema.shake_intervals(a["shake_start"], a["shakes"],
                                           points[tasks[k].point].scene_dict["shake_period"])
        shakes["shake_interval"].append(interval)
        shakes["shake_repeat"].append(repeat.astype(np.int64))
        series.append((k, a["sample_time"], a["grains_remaining"]))
        if record.fields is not None:
            fields[k] = record.fields

    # N(t) on a common axis: the finest sample interval, up to the latest sample of any task.
    intervals = [points[t.point].scene_dict["sample_interval"] for t in tasks]
    dt = min(intervals) if intervals else 0.01
    t_end = max((float(s[-1]) for _, s, _ in series if len(s)), default=0.0)
    sample_time = schema.sample_times(dt, t_end if series else -1.0)
    grains_remaining = np.full((n, sample_time.size), np.nan)
    for k, t, values in series:
        if len(t) == 0:
            continue
        # Value at the latest sample not after each common time (carried past the end).
        index = np.searchsorted(t, sample_time + 1e-9 * dt, side="right") - 1
        grains_remaining[k] = np.where(index >= 0, values[np.clip(index, 0, None)], values[0])

    per_task["stop_reason"] = _stop_reasons(grid, tasks, finished)
    varying = list(grid.varying())
    scene_coords = list(schema.ALWAYS_COORDINATES) + [
        k for k in varying if k not in schema.ALWAYS_COORDINATES]
    return schema.assemble(
        per_task,
        {k: np.concatenate(v) if v else np.zeros(0) for k, v in jams.items()},
        {k: np.concatenate(v) if v else np.zeros(0) for k, v in shakes.items()},
        sample_time, grains_remaining,
        scene={key: [points[t.point].scene_dict[key] for t in tasks] for key in scene_coords},
        attrs=_attributes(store, grid), fields=_fields(fields, n) if fields else None,
        scene_parameters=varying)


def _stop_reasons(grid: Grid, tasks, finished) -> np.ndarray:
    """Each task's point's stop reason (campaign.schema.STOP_REASONS): ``fixed_design`` for a
    fixed grid; for an adaptive one the allocator's, replayed from the finished realizations
    (the same rule the run applied, so the same answer)."""
    if not grid.adaptive:
        return np.full(len(tasks), "fixed_design", dtype=object)
    from campaign.adaptive import replay
    from campaign.costs import point_costs

    allocated: dict[int, int] = {}
    for task in tasks:
        allocated[task.point] = max(allocated.get(task.point, 0), task.realization + 1)
    allocator = replay(grid.target, point_costs(grid), allocated, finished)
    return np.array([allocator.reason(t.point) for t in tasks], dtype=object)


def _outcome(record: TaskRecord):
    """The allocator's :class:`campaign.adaptive.Outcome` of a task record (the values the
    worker's own report gave it when the realization finished)."""
    from campaign.adaptive import failed_outcome, outcome

    s = record.scalars
    if not record.arrays:
        return failed_outcome(s.get("compute_time", 0.0))
    return outcome(n_jams=s["n_jams"], grains_discharged=s["grains_exited"],
                   survival_time=record.arrays["survival_time"],
                   final_flow_time=s["final_flow_time"], mass_flux=s["mass_flux"],
                   empty_time=s["empty_time"], wall_time=s["wall_time"],
                   packing_settle_wall_time=s["packing_settle_wall_time"],
                   settle_wall_time=s["settle_wall_time"])


SHARD_TASKS = 500
"""Task records per gather-cache shard: a killed gather re-reads fewer task files than this."""

ARCH_STATISTICS = ("arch_size", "arch_span_x", "arch_span_y", "arch_rim_feet")
"""Per-jam arch statistics of a task file (kernel.arches); NaN where it has none."""


@dataclass
class TaskRecord:
    """What the dataset takes from one task file: per-task ``scalars`` (the names of
    ``per_task`` in :func:`build_dataset`), for a finished task its jam, shake and N(t)
    ``arrays`` and its coarse-grained ``fields`` (None without)."""

    scalars: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    fields: dict[str, np.ndarray] | None = None


def read_task_record(store: Store, task, scene: dict[str, Any]) -> TaskRecord | None:
    """The record of ``task`` from its file (one open), or None when the file is absent,
    unreadable or another grid's (stale)."""
    # Here, not at the top: importing campaign loads no kernel (the grid's Scenes have by now).
    from kernel.scene import disk_mass

    tf = store.load_task(task.task_id)
    if tf is None or tf.meta.get("identity") != task.identity():
        return None
    rank = _float(tf.meta.get("rank"))
    if tf.meta.get("outcome") != "done" or tf.result is None:
        return TaskRecord({"rank": rank, "status": "failed",
                           "error": str(tf.meta.get("error", "")),
                           "compute_time": _float(tf.meta.get("compute_time", 0.0))})
    r = tf.result
    scalars: dict[str, Any] = {"rank": rank, "status": str(r["status"])}
    for key in _RESULT_FLOATS:
        scalars[key] = _float(r.get(key))
    diameters = np.asarray(r["grain_diameter"], dtype=float)
    scalars["mean_diameter"] = float(diameters.mean()) if diameters.size else math.nan
    scalars["grain_mass"] = float(np.sum(disk_mass(scene["density"], scene["thickness"],
                                                   diameters)))
    # A recirculated grain leaves many times: the kernel's count, where the file has it.
    scalars["grains_exited"] = int(r["grains_discharged"]) if "grains_discharged" in r else \
        int(np.isfinite(np.asarray(r["exit_time"], dtype=float)).sum())
    scalars["n_steps"] = int(r["n_steps"])
    scalars["grain_steps"] = int(r["grain_steps"])
    # Task files written before the settling cost was recorded lack these: missing.
    for key in ("settle_grain_steps", "packing_from_cache"):
        scalars[key] = _float(r.get(key))
    arrays = {"jam_time": np.atleast_1d(np.asarray(r["jam_time"], dtype=float)),
              "shake_start": np.atleast_1d(np.asarray(r["shake_start"], dtype=float)),
              "sample_time": np.asarray(r["sample_time"], dtype=float),
              "grains_remaining": np.asarray(r["grains_remaining"], dtype=np.int64)}
    for key in ("detection_time", "survival_time", "shakes", "jam_grains_remaining"):
        arrays[key] = np.atleast_1d(np.asarray(r[key]))
    arrays["jam_grains_discharged"] = _jam_grains_discharged(
        r.get("jam_grains_discharged"), arrays["jam_grains_remaining"], scene["n_grains"])
    n_jams = arrays["jam_time"].size
    for key in ARCH_STATISTICS:
        value = np.atleast_1d(np.asarray(r.get(key, np.full(n_jams, np.nan)), dtype=float))
        # -1 in a task file: no snapshot (arch_size) or no arch (arch_rim_feet).
        arrays[key] = np.where(value < 0, np.nan, value)
    scalars["n_jams"] = n_jams
    scalars["final_flow_censored"] = int(_float(r.get("final_flow_time")) > 0)
    fields = None
    if isinstance(r.get("fields"), dict):
        fields = {name: np.asarray(value) for name, value in r["fields"].items()}
    return TaskRecord(scalars, arrays, fields)


def _jam_grains_discharged(logged, remaining, n_grains) -> np.ndarray:
    """Grains discharged at each jam: as logged, or (task files and gather caches from before
    recirculation, all discharges) the grains gone, N − grains remaining."""
    if logged is not None:
        return np.atleast_1d(np.asarray(logged, dtype=np.int64))
    return int(n_grains) - np.atleast_1d(np.asarray(remaining, dtype=np.int64))


def task_records(store: Store, grid: Grid, tasks) -> list[TaskRecord | None]:
    """The record of every task, in the order of ``tasks``: from the gather cache where the
    task file is unchanged since it was read, else read now (and added to the cache a shard
    at a time, so that a gather killed on the way resumes from there)."""
    points = {p.index: p for p in grid.points}
    cache = GatherCache(store)
    stamps = cache.stamps()
    cached = cache.load({t.task_id: stamps.get(t.task_id) for t in tasks})
    records: list[TaskRecord | None] = []
    new: dict[str, tuple[TaskRecord, tuple[int, int]]] = {}
    for task in tasks:
        if task.task_id in cached:
            records.append(cached[task.task_id])
            continue
        stamp = stamps.get(task.task_id)
        record = read_task_record(store, task, points[task.point].scene_dict) \
            if stamp is not None else None
        records.append(record)
        if record is not None:
            new[task.task_id] = (record, stamp)
            if len(new) >= SHARD_TASKS:
                cache.add(new)
                new = {}
    if new:
        cache.add(new)
    cache.drop_unused()
    return records


class GatherCache:
    """Shards ``<output>/gather/part-NNNNNN.npz`` of task records, each with the stamp (size,
    modification time in ns) of the task file it came from. A record counts only while its
    task file still has that stamp (a task run again writes a new file) and its task is in the
    grid (a task id is the hash of everything that determines the result, so a changed grid
    has other ids); each shard is written to a temporary name and renamed, so a kill leaves
    whole shards or none."""

    def __init__(self, store: Store):
        self.store = store
        self.directory = store.root / "gather"
        self._used: set[Path] = set()
        self._next = 0

    def stamps(self) -> dict[str, tuple[int, int]]:
        """(size, mtime in ns) of every task file, from one listing of the tasks directory."""
        out = {}
        try:
            with os.scandir(self.store.tasks_dir) as entries:
                for e in entries:
                    if e.name.endswith(".h5") and TMP_MARK not in e.name:
                        st = e.stat()
                        out[e.name[:-3]] = (st.st_size, st.st_mtime_ns)
        except FileNotFoundError:
            pass
        return out

    def _shards(self) -> list[Path]:
        if not self.directory.is_dir():
            return []
        return sorted(p for p in self.directory.glob("part-*.npz") if TMP_MARK not in p.name)

    def load(self, wanted: dict[str, tuple[int, int] | None]) -> dict[str, TaskRecord]:
        """The cached records of the tasks in ``wanted`` (task id -> stamp of its file, None
        without one) whose file still has that stamp."""
        found: dict[str, TaskRecord] = {}
        shards = self._shards()
        if shards:
            self._next = int(shards[-1].stem.split("-")[1]) + 1
        for path in shards:
            try:
                with np.load(path, allow_pickle=False) as npz:
                    index = json.loads(str(npz["index"]))
                    for j, entry in enumerate(index):
                        stamp = wanted.get(entry["task_id"])
                        if stamp is None or tuple(entry["stamp"]) != tuple(stamp):
                            continue
                        arrays = {k: npz[f"{j}/{k}"] for k in entry["arrays"]}
                        fields = ({k: npz[f"{j}/fields/{k}"] for k in entry["fields"]}
                                  if entry["fields"] is not None else None)
                        found[entry["task_id"]] = TaskRecord(entry["scalars"], arrays, fields)
                        self._used.add(path)
            except (OSError, ValueError, KeyError):
                continue  # a damaged shard: its tasks are read again
        return found

    def add(self, records: dict[str, tuple[TaskRecord, tuple[int, int]]]) -> None:
        """Write one shard of ``records`` (task id -> (record, stamp of its file))."""
        self.directory.mkdir(parents=True, exist_ok=True)
        index, arrays = [], {}
        for j, (task_id, (record, stamp)) in enumerate(records.items()):
            index.append({"task_id": task_id, "stamp": list(stamp), "scalars": record.scalars,
                          "arrays": list(record.arrays),
                          "fields": None if record.fields is None else list(record.fields)})
            for name, value in record.arrays.items():
                arrays[f"{j}/{name}"] = value
            for name, value in (record.fields or {}).items():
                arrays[f"{j}/fields/{name}"] = value
        path = self.directory / f"part-{self._next:06d}.npz"
        self._next += 1
        tmp = tmp_name(path)
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, index=np.array(json.dumps(index)), **arrays)
        commit_tmp(tmp, path)
        self._used.add(path)

    def drop_unused(self) -> None:
        """Delete the shards none of whose records is current any more."""
        for path in self._shards():
            if path not in self._used:
                path.unlink(missing_ok=True)


def _fields(fields: dict[int, dict[str, Any]], n: int) -> dict[str, Any]:
    """The field inputs of :func:`campaign.schema.assemble`: cell edges shared when every task
    has the same, else per task ([task, nx + 1], [task, ny + 1]) padded with NaN; the maps on
    [task, fy, fx], NaN (0 windows) for tasks without fields."""
    shapes = [(len(f["y_edges"]) - 1, len(f["x_edges"]) - 1) for f in fields.values()]
    ny, nx = max(s[0] for s in shapes), max(s[1] for s in shapes)
    first = next(iter(fields.values()))
    same = all(np.array_equal(f["x_edges"], first["x_edges"])
               and np.array_equal(f["y_edges"], first["y_edges"]) for f in fields.values())
    out: dict[str, Any] = {f"{q}_{s}": np.full((n, ny, nx), np.nan)
                           for q in FIELD_QUANTITIES for s in ("mean", "std")}
    out["field_windows"] = np.zeros((n, ny, nx), dtype=np.int64)
    x_edges = np.full((n, nx + 1), np.nan)
    y_edges = np.full((n, ny + 1), np.nan)
    for k, f in fields.items():
        xe, ye = np.asarray(f["x_edges"], dtype=float), np.asarray(f["y_edges"], dtype=float)
        h, w = len(ye) - 1, len(xe) - 1
        x_edges[k, :w + 1] = xe
        y_edges[k, :h + 1] = ye
        out["field_windows"][k, :h, :w] = np.asarray(f["window_count"])
        for name in out:
            if name != "field_windows":
                out[name][k, :h, :w] = np.asarray(f[name])
    if same:
        out["x_edges"] = np.asarray(first["x_edges"], dtype=float)
        out["y_edges"] = np.asarray(first["y_edges"], dtype=float)
    else:
        out["x_edges"], out["y_edges"] = x_edges, y_edges
    return out


def _attributes(store: Store, grid: Grid) -> dict[str, Any]:
    from campaign.provenance import utc_now, versions

    _, info = History.load_rows(store.history_path)
    sessions = info.get("sessions") or [{}]
    last = sessions[-1]
    base = versions()
    version = last.get("hopperflow_version", base["hopperflow_version"])
    commit = last.get("git_commit", base["git_commit"])
    gathered = utc_now()
    # CF history: one line per run of the command, oldest first, then this gathering.
    history = [f"{s.get('started', '')}: {s.get('command_line', '')} (ranks: "
               f"{s.get('ranks', '?')}, host: {s.get('host', '?')})" for s in sessions if s]
    history.append(f"{gathered}: campaign gather (campaign.dataset.gather)")
    attrs = {
        "title": f"hopperflow campaign {grid.settings.name}",
        "source": f"hopperflow {version} (git {commit}): 2D discrete-element simulations of "
                  "hopper discharge",
        "history": "\n".join(history),
        "campaign_name": grid.settings.name,
        "hopperflow_version": version,
        "git_commit": commit,
        "numba_version": last.get("numba_version", base["numba_version"]),
        "numpy_version": last.get("numpy_version", base["numpy_version"]),
        "mpi4py_version": last.get("mpi4py_version", base["mpi4py_version"]),
        "mpi_library": last.get("mpi_library", ""),
        "host": last.get("host", ""),
        "command_line": last.get("command_line", ""),
        "ranks": int(last.get("ranks", 0) or 0),
        "grid_file": grid.text,
        "grid_sha256": grid.sha256,
        "root_seed": np.int64(grid.settings.seed),
        "started": info.get("started", ""),
        "finished": last.get("finished", ""),
        "gathered": gathered,
        "sessions": json.dumps(sessions),
        "scene_defaults": json.dumps(_common_scene(grid), sort_keys=True),
        "grid_axes": json.dumps(list(grid.axes)),
        "varying_parameters": json.dumps(list(grid.varying())),
    }
    if grid.adaptive:
        target = grid.target.to_dict()
        for name in schema.TARGET_ATTRIBUTES:
            value = target.get(name.removeprefix("target_"))
            if isinstance(value, list):
                value = " ".join(value)
            attrs[name] = value
    return {k: v for k, v in attrs.items() if v is not None}


def _common_scene(grid: Grid) -> dict[str, Any]:
    varying = set(grid.varying())
    first = grid.points[0].scene_dict if grid.points else {}
    return {k: v for k, v in first.items() if k not in varying}


def _float(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan
