"""The store, the dataset, one task in-process (checkpoint, resume, failure), progress, report."""

from __future__ import annotations

import io
import sys
import textwrap
import types
from pathlib import Path

import numpy as np
import xarray as xr

from campaign.dataset import VARIABLES, build_dataset, gather
from campaign.grid import parse_grid
from campaign.history import History
from campaign.progress import Progress
from campaign.schema import status_names
from campaign.store import Store, atomic_write_text
from campaign.worker import INTERRUPTED, run_task

GRID = textwrap.dedent("""\
    [campaign]
    name = "unit"
    realizations = 2
    seed = 9
    [scene]
    n_grains = 80
    hopper_width = 0.07
    max_time = 3.0
    [grid]
    outlet_width = [0.024, 0.027]
    """)


def synthetic_result(n_jams: int, n_samples: int, fields: bool = False) -> dict:
    """A result shaped like RunResult.to_dict(), with known values."""
    jam_time = np.arange(1, n_jams + 1, dtype=float)
    result = {
        "status": "empty", "jam_time": jam_time, "detection_time": jam_time + 0.05,
        "survival_time": np.full(n_jams, 0.9), "shakes": np.ones(n_jams, dtype=np.int64),
        "jam_grains_remaining": np.arange(n_jams, dtype=np.int64) + 10,
        "final_flow_time": 0.5, "shake_start": jam_time + 0.05,
        "exit_time": np.r_[np.linspace(0.1, 2.0, 70), np.full(10, np.nan)],
        "grain_diameter": np.full(80, 0.007), "sample_time": np.arange(n_samples) * 0.01,
        "grains_remaining": 80 - np.arange(n_samples), "empty_time": 2.0, "end_time": 2.1,
        "shaking_time": 0.04 * n_jams, "mass_flux": 0.01, "packing_fraction": 0.8,
        "bulk_density": 2.5, "n_steps": 1000, "grain_steps": 80000, "wall_time": 1.5,
        "settle_wall_time": 0.5, "grain_steps_per_second": 5e4, "max_overlap_fraction": 0.03,
        "time_step": 1.6e-5, "hertz_collision_time": 8.9e-4, "fields": None,
    }
    if fields:
        result["fields"] = {"x_edges": np.linspace(-0.03, 0.03, 4),
                            "y_edges": np.linspace(0.0, 0.04, 3),
                            "window_count": np.ones((2, 3), dtype=np.int64)}
        for q in ("speed", "vx", "vy", "pressure"):
            result["fields"][f"{q}_mean"] = np.full((2, 3), 0.1)
            result["fields"][f"{q}_std"] = np.full((2, 3), 0.01)
    return result


def test_atomic_write_leaves_only_the_final_file(tmp_path):
    atomic_write_text(tmp_path / "a.json", "{}")
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]


def test_task_file_round_trip_and_identity(tmp_path):
    grid = parse_grid(GRID, tmp_path / "g.toml")
    store = Store(tmp_path / "out")
    store.create()
    task = grid.tasks()[0]
    result = synthetic_result(2, 5, fields=True)
    store.write_task(task, {"outcome": "done", "rank": 1}, result)
    back = store.read_task(task.task_id)
    assert back.meta["identity"] == task.identity() and back.meta["rank"] == 1
    assert back.result["fields"]["speed_mean"].shape == (2, 3)
    np.testing.assert_array_equal(back.result["exit_time"], result["exit_time"])
    assert store.task_identity(task.task_id) == (task.identity(), "done")
    assert not [p for p in store.tasks_dir.iterdir() if "tmp" in p.name]


def _campaign_output(tmp_path):
    """An output directory holding GRID and no task file yet, as `campaign run` leaves it:
    (output path, its Store, the grid's tasks)."""
    output = tmp_path / "out"
    store = Store(output)
    store.create()
    atomic_write_text(store.grid_path, GRID)
    return output, store, parse_grid(GRID, tmp_path / "g.toml").tasks()


def test_gather_builds_the_documented_dataset(tmp_path):
    output, store, tasks = _campaign_output(tmp_path)
    store.write_task(tasks[0], {"outcome": "done", "rank": 0}, synthetic_result(2, 5, True))
    store.write_task(tasks[1], {"outcome": "done", "rank": 1}, synthetic_result(0, 8, True))
    store.write_task(tasks[2], {"outcome": "failed", "rank": 1, "error": "KernelError: boom",
                                "traceback": "Traceback ..."}, None)
    # tasks[3] pending
    path = gather(output)
    assert path == output / "campaign.nc"
    assert not [p for p in output.iterdir() if "tmp" in p.name]
    ds = xr.load_dataset(path)
    assert list(status_names(ds["status"])) == ["empty", "empty", "failed", "pending"]
    assert list(ds["error"].values) == ["", "", "KernelError: boom", ""]
    assert list(ds["jam_count"].values) == [2, 0, 0, 0]
    assert list(ds["jam_task"].values) == [0, 0]
    # Integers of unfinished tasks are missing (_FillValue), read back as NaN.
    np.testing.assert_array_equal(ds["n_jams"].values, [2, 0, np.nan, np.nan])
    np.testing.assert_array_equal(ds["final_flow_censored"].values, [1, 1, np.nan, np.nan])
    assert list(ds["grains_exited"].values)[:2] == [70, 70]
    np.testing.assert_array_equal(ds["rank"].values, [0, 1, 1, np.nan])
    # N(t): common axis up to the longest series; carried forward; missing when not finished.
    n_t = ds["grains_remaining"].values
    assert ds.sizes["sample_time"] == 8
    assert list(n_t[0]) == [80, 79, 78, 77, 76, 76, 76, 76]
    assert np.isnan(n_t[2]).all() and np.isnan(n_t[3]).all()
    assert ds["field_x"].dims == ("fx",) and ds["speed_mean"].shape == (4, 2, 3)
    assert np.isnan(ds["speed_mean"].values[2]).all()
    assert list(ds["outlet_width"].values) == [0.024, 0.024, 0.027, 0.027]
    assert ds["jam_count"].attrs["sample_dimension"] == "jam"
    for name, variable in ds.variables.items():
        if name.endswith("_bounds"):  # CF 7.1: bounds inherit their coordinate's attributes
            assert not variable.attrs, name
            continue
        assert variable.attrs.get("long_name"), name
        # CF: units on every number except the flags (status, stop_reason), none on strings.
        assert ("units" in variable.attrs) == (variable.dtype.kind not in "OUS"
                                               and "flag_meanings" not in variable.attrs), name
    # The schema in docs/dataset.md names every variable the code writes.
    doc = (Path(__file__).resolve().parent.parent / "docs" / "dataset.md").read_text()
    for name in ds.variables:
        assert f"`{name}`" in doc, f"{name} is not documented in docs/dataset.md"
    for name in VARIABLES:
        assert f"`{name}`" in doc, f"{name} is not documented in docs/dataset.md"


def test_a_stale_task_file_does_not_count(tmp_path):
    grid = parse_grid(GRID, tmp_path / "g.toml")
    other = parse_grid(GRID.replace("seed = 9", "seed = 10"), tmp_path / "g.toml")
    store = Store(tmp_path / "out")
    store.create()
    task, foreign = grid.tasks()[0], other.tasks()[0]
    # A file under this task's name but written for another task (e.g. copied by hand).
    store.write_task(foreign, {"outcome": "done"}, synthetic_result(0, 3))
    store.task_path(foreign.task_id).rename(store.task_path(task.task_id))
    ds = build_dataset(store, grid)
    assert status_names(ds["status"])[0] == "pending"


def _run(task, store, stop_after=None, interval=1e9, calls=None):
    count = {"n": 0}

    def between_chunks():
        count["n"] += 1
        if calls is not None:
            calls.append(store.checkpoint_path(task.task_id).exists())
        return stop_after is not None and count["n"] >= stop_after

    return run_task(task, store, 0, service_interval=0.01, checkpoint_interval=interval,
                    between_chunks=between_chunks, packing_cache=False)


def test_interrupted_task_resumes_bit_identically(tmp_path):
    grid = parse_grid(GRID, tmp_path / "g.toml")
    task = grid.tasks()[0]
    whole = Store(tmp_path / "whole")
    whole.create()
    assert _run(task, whole).outcome == "done"
    parts = Store(tmp_path / "parts")
    parts.create()
    report = _run(task, parts, stop_after=5)
    assert report.outcome == INTERRUPTED and report.checkpointed
    assert parts.checkpoint_path(task.task_id).exists()
    assert not parts.task_path(task.task_id).exists()
    report = _run(task, parts, stop_after=3)  # resumes, interrupted again
    assert report.outcome == INTERRUPTED
    assert _run(task, parts).outcome == "done"
    assert not parts.checkpoint_path(task.task_id).exists()
    a = whole.read_task(task.task_id).result
    b = parts.read_task(task.task_id).result
    for key in ("exit_time", "jam_time", "grains_remaining", "grain_diameter"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    for key in ("status", "n_steps", "end_time", "empty_time", "mass_flux", "grain_steps",
                "max_overlap_fraction", "packing_fraction"):
        assert a[key] == b[key] or (a[key] != a[key] and b[key] != b[key]), key


def test_periodic_checkpoints_by_wall_clock(tmp_path):
    grid = parse_grid(GRID, tmp_path / "g.toml")
    task = grid.tasks()[1]
    store = Store(tmp_path / "out")
    store.create()
    seen: list[bool] = []
    report = _run(task, store, interval=0.0, calls=seen)
    assert report.outcome == "done"
    assert len(seen) > 2 and all(seen[1:])  # a checkpoint exists after every chunk
    assert not store.checkpoint_path(task.task_id).exists()  # removed once finished


def test_a_realization_that_raises_is_reported_failed(tmp_path):
    text = GRID.replace("max_time = 3.0", "max_time = 3.0\noverlap_limit = 0.001")
    grid = parse_grid(text, tmp_path / "g.toml")
    task = grid.tasks()[0]
    store = Store(tmp_path / "out")
    store.create()
    report = _run(task, store)
    assert report.outcome == "failed"
    assert report.error.startswith("KernelError") and "overlap" in report.error
    assert "Traceback" in report.traceback
    meta = store.read_task(task.task_id).meta
    assert meta["outcome"] == "failed" and "overlap" in meta["error"]


def test_history_resume_keeps_attempts(tmp_path):
    grid = parse_grid(GRID, tmp_path / "g.toml")
    history = History.from_tasks(grid.tasks())
    first = grid.tasks()[0].task_id
    history.start(first, 1)
    history.save(tmp_path / "history.json")
    rows, _ = History.load_rows(tmp_path / "history.json")
    again = History.from_tasks(grid.tasks())
    again.resume(rows)
    assert again[first].attempts == 1 and again[first].rank == 1
    assert again.counts()["pending"] == 4


def test_progress_line_has_counts_rate_eta_and_speed():
    out = io.StringIO()
    progress = Progress("demo", 10, 100.0, interval=0.0, stream=out, tty=False)
    progress.record(10.0, 5_000_000)  # the first report: the speed is timed from it
    progress.record(10.0, 5_000_000)
    progress.tick({"done": 2, "running": 2, "failed": 0, "pending": 6}, force=True)
    line = out.getvalue()
    for words in ("2/10 done", "2 running", "0 failed", "6 pending", "realizations/h", "ETA",
                  "grain-steps/s"):
        assert words in line, line
    assert line.endswith("\n") and "\r" not in line
    tty = io.StringIO()
    live = Progress("demo", 10, 100.0, stream=tty, tty=True)
    live.tick({"done": 0, "running": 1, "failed": 0, "pending": 9}, force=True)
    assert tty.getvalue().startswith("\r")


def test_a_failing_report_does_not_lose_the_dataset(tmp_path, monkeypatch, capsys):
    from campaign.run import write_report

    (tmp_path / "campaign.nc").write_bytes(b"dataset")
    broken = types.ModuleType("analysis.report")

    def write(output):
        raise ValueError("no fits today")

    broken.write_report = write
    monkeypatch.setitem(sys.modules, "analysis.report", broken)
    assert write_report(tmp_path) is None
    err = capsys.readouterr().err
    assert "the report failed" in err and "no fits today" in err and "intact" in err
    assert (tmp_path / "campaign.nc").read_bytes() == b"dataset"


def test_serial_without_a_launcher(monkeypatch):
    from campaign import comm

    for name in comm.LAUNCHER_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.delenv("HOPPERFLOW_MPI", raising=False)
    world = comm.world()
    assert world.size == 1 and world.rank == 0 and not world.is_mpi


def test_importing_campaign_compiles_nothing():
    import subprocess

    code = ("import sys, campaign, campaign.cli, campaign.run, campaign.manager, "
            "campaign.dataset; print(any(m.startswith(('numba', 'kernel', 'mpi4py')) "
            "for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.stdout.strip() == "False", out.stderr


def test_rank_0_memory_does_not_grow_with_finished_realizations(tmp_path):
    """The manager keeps status only: Python memory after each recorded realization stays
    flat (results, ~4 KB each here, go to their files)."""
    import gc
    import tracemalloc

    from campaign.comm import SerialComm
    from campaign.manager import Manager
    from campaign.worker import StopFlag

    text = GRID.replace("realizations = 2", "realizations = 16").replace(
        "n_grains = 80", "n_grains = 150").replace("max_time = 3.0", "max_time = 0.6")
    grid = parse_grid(text.replace("outlet_width = [0.024, 0.027]", "outlet_width = [0.03]"),
                      tmp_path / "g.toml")
    store = Store(tmp_path / "out")
    store.create()
    tasks = grid.tasks()
    history = History.from_tasks(tasks)
    progress = Progress("mem", len(tasks), 1.0, stream=io.StringIO(), tty=False)
    manager = Manager(SerialComm(), history, tasks, store, grid.settings, progress, StopFlag(),
                      packing_cache=False)
    sizes = []
    record = manager.record

    def measured(report):
        record(report)
        gc.collect()
        sizes.append(tracemalloc.get_traced_memory()[0])

    manager.record = measured
    tracemalloc.start()
    try:
        manager.run()
    finally:
        tracemalloc.stop()
    assert history.counts()["done"] == 16
    result_bytes = sum(np.asarray(v).nbytes for v in store.read_task(tasks[0].task_id)
                       .result.values() if isinstance(v, np.ndarray))
    assert result_bytes > 3000
    growth = (sizes[-1] - sizes[4]) / (len(sizes) - 5)
    assert growth < 0.25 * result_bytes, (growth, result_bytes, sizes)


def test_gather_opens_each_task_file_once(tmp_path, monkeypatch):
    import h5py

    output, store, tasks = _campaign_output(tmp_path)
    for task in tasks[:3]:
        store.write_task(task, {"outcome": "done", "rank": 0}, synthetic_result(1, 4))
    opened: list[str] = []
    real_file = h5py.File

    def counting(name, *args, **kwargs):
        opened.append(str(name))
        return real_file(name, *args, **kwargs)

    monkeypatch.setattr(h5py, "File", counting)
    gather(output)
    task_files = [p for p in opened if p.endswith(".h5")]
    assert sorted(task_files) == sorted(str(store.task_path(t.task_id)) for t in tasks[:3])


def test_a_killed_gather_resumes_reading_only_the_task_files_it_had_not_read(tmp_path,
                                                                             monkeypatch):
    """A gather killed after two shards of three task records reads only the remaining task
    files when run again, each once, and builds the dataset a gather from scratch builds; a
    gather after that opens nothing, one after a task ran again (or a new one finished) reads
    only those, and the records of a grid's tasks no longer in the grid are dropped."""
    import pytest

    import campaign.dataset as D

    grid_text = GRID.replace("realizations = 2", "realizations = 5")
    output = tmp_path / "out"
    store = Store(output)
    store.create()
    atomic_write_text(store.grid_path, grid_text)
    tasks = parse_grid(grid_text, tmp_path / "g.toml").tasks()
    assert len(tasks) == 10
    for k, task in enumerate(tasks[:9]):  # the last one pending
        if k == 4:
            store.write_task(task, {"outcome": "failed", "rank": 1, "error": "boom"}, None)
        else:
            store.write_task(task, {"outcome": "done", "rank": k % 2},
                             synthetic_result(k % 3, 4 + k, fields=k % 2 == 0))
    reference = xr.load_dataset(gather(output))
    import shutil

    shutil.rmtree(output / "gather")
    (output / "campaign.nc").unlink()

    monkeypatch.setattr(D, "SHARD_TASKS", 3)
    opened: list[str] = []
    real_load = Store.load_task

    def killed_at_the_eighth(self, task_id):
        if len(opened) == 7:
            raise KeyboardInterrupt  # the kill, while reading the eighth task file
        opened.append(task_id)
        return real_load(self, task_id)

    monkeypatch.setattr(Store, "load_task", killed_at_the_eighth)
    with pytest.raises(KeyboardInterrupt):
        gather(output)
    assert len(list((output / "gather").glob("part-*.npz"))) == 2
    assert not (output / "campaign.nc").exists()

    def counting(self, task_id):
        opened.append(task_id)
        return real_load(self, task_id)

    monkeypatch.setattr(Store, "load_task", counting)
    opened.clear()
    resumed = xr.load_dataset(gather(output))
    assert opened == [t.task_id for t in tasks[6:9]]  # unread; the pending one has no file
    for ds in (reference, resumed):
        for name in ("gathered", "history"):
            ds.attrs.pop(name)
    xr.testing.assert_identical(resumed, reference)

    opened.clear()
    gather(output)
    assert opened == []
    store.write_task(tasks[1], {"outcome": "done", "rank": 0}, synthetic_result(5, 3))
    store.write_task(tasks[9], {"outcome": "done", "rank": 1}, synthetic_result(1, 6))
    opened.clear()
    ds = xr.load_dataset(gather(output))
    assert opened == [tasks[1].task_id, tasks[9].task_id]
    assert list(ds["jam_count"].values)[:2] == [0, 5] and ds["jam_count"].values[9] == 1

    # Other seeds: other task ids (the hash of what determines a result), none with a file.
    atomic_write_text(store.grid_path, grid_text.replace("seed = 9", "seed = 10"))
    opened.clear()
    ds = xr.load_dataset(gather(output))
    assert opened == []
    assert list(status_names(ds["status"])) == ["pending"] * 10
    # Nothing current is left in the cache: its shards went.
    assert not list((output / "gather").glob("part-*.npz"))
