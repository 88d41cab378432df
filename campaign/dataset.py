"""``campaign gather``: the task files of a campaign -> ``<output>/campaign.nc``.

The dataset is built from the grid stored in the output directory (``grid.toml``), so every
task of the grid has a row on ``task``, finished or not, in grid order (point, then
realization), whatever the number of ranks or the order in which tasks finished. Jams and shakes
are CF contiguous ragged arrays; N(t) is put on a common time axis. The file is written to a
temporary name and renamed, so a reader never sees a half-written dataset. The layout, units,
long names and statuses are those of :mod:`campaign.schema` (described in docs/dataset.md),
whose ``assemble`` builds the dataset.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from campaign import schema
from campaign.grid import Grid, load_grid
from campaign.history import History
from campaign.store import Store, commit_tmp, tmp_name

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
    # Here, not at the top: importing campaign loads no kernel (the grid's Scenes have by now).
    from kernel.scene import disk_mass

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

    for k, task in enumerate(tasks):
        tf = store.load_task(task.task_id)  # one open per task file
        if tf is None or tf.meta.get("identity") != task.identity():
            continue  # absent, unreadable or stale: the task counts as pending
        per_task["rank"][k] = _float(tf.meta.get("rank"))
        if tf.meta.get("outcome") != "done" or tf.result is None:
            per_task["status"][k] = "failed"
            per_task["error"][k] = str(tf.meta.get("error", ""))
            if grid.adaptive:
                from campaign.adaptive import failed_outcome

                finished.append((task.point, task.realization,
                                 failed_outcome(tf.meta.get("compute_time", 0.0))))
            continue
        r = tf.result
        if grid.adaptive:
            from campaign.adaptive import outcome_from_result

            finished.append((task.point, task.realization, outcome_from_result(r)))
        scene = points[task.point].scene_dict
        per_task["status"][k] = str(r["status"])
        for key in _RESULT_FLOATS:
            per_task[key][k] = _float(r.get(key))
        diameters = np.asarray(r["grain_diameter"], dtype=float)
        per_task["mean_diameter"][k] = float(diameters.mean()) if diameters.size else math.nan
        per_task["grain_mass"][k] = float(np.sum(disk_mass(scene["density"], scene["thickness"],
                                                           diameters)))
        exit_time = np.asarray(r["exit_time"], dtype=float)
        per_task["grains_exited"][k] = int(np.isfinite(exit_time).sum())
        per_task["n_steps"][k] = int(r["n_steps"])
        per_task["grain_steps"][k] = int(r["grain_steps"])
        # Task files written before the settling cost was recorded lack these: missing.
        for key in ("settle_grain_steps", "packing_from_cache"):
            per_task[key][k] = _float(r.get(key))
        jam_time = np.atleast_1d(np.asarray(r["jam_time"], dtype=float))
        per_task["n_jams"][k] = jam_time.size
        per_task["final_flow_censored"][k] = int(_float(r.get("final_flow_time")) > 0)
        jams["jam_task"].append(np.full(jam_time.size, k, dtype=np.int64))
        jams["jam_time"].append(jam_time)
        for key in ("detection_time", "survival_time", "shakes", "jam_grains_remaining"):
            jams[key].append(np.atleast_1d(np.asarray(r[key])))
        shake_start = np.atleast_1d(np.asarray(r["shake_start"], dtype=float))
        shakes["shake_task"].append(np.full(shake_start.size, k, dtype=np.int64))
        shakes["shake_start"].append(shake_start)
        series.append((k, np.asarray(r["sample_time"], dtype=float),
                       np.asarray(r["grains_remaining"], dtype=np.int64)))
        if isinstance(r.get("fields"), dict):
            fields[k] = r["fields"]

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
    from campaign.run import point_costs

    allocated: dict[int, int] = {}
    for task in tasks:
        allocated[task.point] = max(allocated.get(task.point, 0), task.realization + 1)
    allocator = replay(grid.target, point_costs(grid), allocated, finished)
    return np.array([allocator.reason(t.point) for t in tasks], dtype=object)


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
