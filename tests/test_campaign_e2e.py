"""End-to-end campaigns on tiny grids, run as the user runs them: ``mpiexec -n N python -m
campaign`` (and without mpiexec). Rank counts, kill -9, SIGTERM, a failing point, bad grid files.

Every run gets its own packing cache, so each realization settles for itself and the
comparisons cover settling as well as discharge.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from campaign.dataset import RUN_DEPENDENT, VARIABLES
from campaign.schema import status_names
from campaign.store import Store

pytestmark = pytest.mark.mpi

PYTHON = sys.executable
MPIEXEC = str(Path(sys.executable).parent / "mpiexec") \
    if (Path(sys.executable).parent / "mpiexec").exists() else shutil.which("mpiexec")

# 2 points x 4 realizations of ~150 grains: about 1 s of CPU per realization.
GRID = """\
[campaign]
name = "tiny"
realizations = 4
seed = 20131205
progress_interval = 1.0
{extra}
[scene]
n_grains = 150
hopper_width = 0.08
max_time = 4.0
wall_angle = 45.0
[grid]
outlet_width = [0.021, 0.026]
"""


def write_grid(directory: Path, extra: str = "", text: str | None = None) -> Path:
    path = directory / "grid.toml"
    path.write_text(text if text is not None else GRID.format(extra=extra))
    return path


def command(grid: Path, output: Path, ranks: int | None, *more: str) -> list[str]:
    base = [PYTHON, "-m", "campaign", str(grid), "--output", str(output), "--no-report", *more]
    if ranks is None:
        return base
    if MPIEXEC is None:
        pytest.skip("mpiexec not found")
    return [MPIEXEC, "-n", str(ranks), *base]


def environment(output: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["HOPPERFLOW_CACHE"] = str(output) + "-packings"
    env.pop("HOPPERFLOW_MPI", None)
    return env


def run(grid: Path, output: Path, ranks: int | None = None, *more: str, timeout: float = 240
        ) -> subprocess.CompletedProcess:
    return subprocess.run(command(grid, output, ranks, *more), env=environment(output),
                          capture_output=True, text=True, timeout=timeout)


def start(grid: Path, output: Path, ranks: int) -> subprocess.Popen:
    return subprocess.Popen(command(grid, output, ranks), env=environment(output),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def physics(path: Path) -> xr.Dataset:
    """The dataset without what legitimately differs between runs (timings, ranks, attrs)."""
    ds = xr.load_dataset(path)
    ds = ds.drop_vars([v for v in RUN_DEPENDENT if v in ds])
    ds.attrs = {}
    return ds


def assert_same(a: Path, b: Path) -> None:
    xr.testing.assert_identical(physics(a / "campaign.nc"), physics(b / "campaign.nc"))


def wait_for_tasks(output: Path, count: int, proc: subprocess.Popen, timeout: float = 120):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"the campaign ended before it could be interrupted:\n"
                        f"{proc.stdout.read()}\n{proc.stderr.read()}")
        if len(list((output / "tasks").glob("*.h5"))) >= count:
            return
        time.sleep(0.05)
    pytest.fail("no task finished in time")


def finished_by(output: Path, rank: int) -> set[str]:
    """Task files written by ``rank`` (each file records the rank that ran it)."""
    store = Store(output)
    found = set()
    for path in (output / "tasks").glob("*.h5"):
        task = store.load_task(path.stem)
        if task is not None and task.meta.get("rank") == rank:
            found.add(path.stem)
    return found


def wait_for_a_task_of(output: Path, rank: int, proc: subprocess.Popen, seen: set[str],
                       timeout: float = 120) -> None:
    """Until ``rank`` has finished a task not in ``seen``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"the campaign ended before it could be interrupted:\n"
                        f"{proc.stdout.read()}\n{proc.stderr.read()}")
        if finished_by(output, rank) - seen:
            return
        time.sleep(0.05)
    pytest.fail(f"rank {rank} finished no task in time")


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[Path, Path]:
    """An uninterrupted run without mpiexec: (grid file, output directory)."""
    directory = tmp_path_factory.mktemp("reference")
    grid = write_grid(directory)
    output = directory / "out"
    result = run(grid, output, None)
    assert result.returncode == 0, result.stderr
    return grid, output


def test_reference_dataset_is_complete_and_labelled(reference):
    grid, output = reference
    ds = xr.load_dataset(output / "campaign.nc")
    assert ds.sizes["task"] == 8
    assert set(status_names(ds["status"])) <= {"empty", "unjammable", "stalled", "jammed",
                                               "time_limit"}
    for name in ("outlet_width", "wall_angle", "realization", "seed", "point"):
        assert name in ds.coords and ds[name].dims == ("task",)
    assert list(ds["outlet_width"].values) == [0.021] * 4 + [0.026] * 4
    for name in ("status", "empty_time", "shaking_time", "n_jams", "mass_flux", "wall_time",
                 "grain_steps_per_second", "jam_task", "jam_time", "detection_time",
                 "survival_time", "shakes", "final_flow_time", "grains_remaining"):
        assert name in ds, name
    for name, variable in ds.variables.items():
        # CF: units on every number but the flags (status, stop_reason), none on strings.
        assert variable.attrs.get("long_name"), name
        assert ("units" in variable.attrs) == (variable.dtype.kind not in "OUS"
                                               and "flag_meanings" not in variable.attrs), name
        assert name in VARIABLES or name in ("outlet_width", "wall_angle"), name
    # The ragged jam array is consistent with the per-task counts.
    assert int(ds["jam_count"].sum()) == ds.sizes["jam"]
    assert (ds["n_jams"].values == ds["jam_count"].values).all()
    starts = np.concatenate([[0], np.cumsum(ds["jam_count"].values)[:-1]])
    for k in range(ds.sizes["task"]):
        jams = ds["jam_task"].values[starts[k]:starts[k] + ds["jam_count"].values[k]]
        assert (jams == k).all()
    # N(t) starts full and never rises.
    n_t = ds["grains_remaining"].values
    assert (n_t[:, 0] == 150).all() and (np.diff(n_t, axis=1) <= 0).all()
    # Provenance.
    for attr in ("hopperflow_version", "git_commit", "numba_version", "numpy_version",
                 "mpi4py_version", "mpi_library", "host", "command_line", "grid_file",
                 "grid_sha256", "root_seed", "started", "finished"):
        assert attr in ds.attrs, attr
    assert ds.attrs["grid_file"] == grid.read_text()
    assert int(ds.attrs["root_seed"]) == 20131205


@pytest.mark.parametrize("ranks", [1, 2, 3])
def test_rank_count_does_not_change_the_dataset(reference, tmp_path, ranks):
    grid, ref = reference
    output = tmp_path / "out"
    result = run(grid, output, ranks)
    assert result.returncode == 0, result.stderr
    assert_same(ref, output)
    used = {row["rank"] for row in json.loads((output / "history.json").read_text())["tasks"]}
    assert used == set(range(ranks))  # rank 0 computes too


def test_kill_9_then_rerun_equals_an_uninterrupted_run(reference, tmp_path):
    grid, ref = reference
    output = tmp_path / "out"
    proc = start(grid, output, 2)
    wait_for_tasks(output, 2, proc)
    ranks = [p for p in descendants(proc.pid)
             if b"PMI_RANK=" in Path(f"/proc/{p}/environ").read_bytes()]
    kill_all(proc)
    time.sleep(0.5)
    assert len(ranks) == 2 and not any(alive(p) for p in ranks)
    done_before = len(list((output / "tasks").glob("*.h5")))
    assert 2 <= done_before < 8
    # A half-written task file (as a crash in the middle of writing would leave, were files
    # not renamed into place) must not count as finished work.
    victim = sorted((output / "tasks").glob("*.h5"))[0]
    victim.write_bytes(victim.read_bytes()[:200])
    (output / "tasks" / ".leftover.h5.tmp-host-1").write_bytes(b"partial")
    result = run(grid, output, 2)
    assert result.returncode == 0, result.stderr
    assert "unreadable" in result.stdout
    assert not list((output / "tasks").glob(".*tmp-*"))
    assert_same(ref, output)


def descendants(pid: int) -> list[int]:
    """All processes below ``pid`` (Linux /proc). Hydra starts each rank in its own session,
    so a process-group kill of mpiexec would not reach the ranks."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            parent = int(stat.rsplit(")", 1)[1].split()[1])
            children.setdefault(parent, []).append(int(entry.name))
    out, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def rank_pid(launcher: subprocess.Popen, rank: int) -> int:
    """Process id of one MPI rank started by ``launcher`` (Hydra sets PMI_RANK)."""
    for pid in descendants(launcher.pid):
        try:
            environ = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if f"PMI_RANK={rank}".encode() in environ:
            return pid
    pytest.skip(f"cannot find the process of rank {rank}")


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def kill_all(launcher: subprocess.Popen) -> None:
    """kill -9 the launcher and every process under it at once (as a node failure would)."""
    for pid in [launcher.pid] + descendants(launcher.pid):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    launcher.wait(timeout=30)


@pytest.mark.parametrize("how", ["SIGTERM to mpiexec", "SIGUSR1 to rank 1 only"])
def test_signal_checkpoints_then_rerun_resumes_identically(reference, tmp_path, how):
    grid, ref = reference
    output = tmp_path / "out"
    # Signal just after rank 1 has finished a task: rank 0, whose chunks are short (it
    # services the others), is then mid-run and checkpoints. It may, rarely, be finishing its
    # own task at that moment, with nothing left to checkpoint: then nothing was lost either,
    # and the campaign is resumed and interrupted again, so that no timing of a busy machine
    # fails the test.
    for attempt in range(3):
        seen = finished_by(output, 1)
        proc = start(grid, output, 2)
        wait_for_a_task_of(output, 1, proc, seen)
        t0 = time.monotonic()
        if how.startswith("SIGTERM"):
            proc.send_signal(signal.SIGTERM)  # mpiexec forwards it to every rank
        else:  # a signal reaching one worker only: it tells rank 0, which stops everyone
            os.kill(rank_pid(proc, 1), signal.SIGUSR1)
        out, err = proc.communicate(timeout=60)
        assert time.monotonic() - t0 < 30, "ranks did not exit promptly"
        assert proc.returncode == 3, err
        assert "checkpointing" in err
        history = json.loads((output / "history.json").read_text())
        assert not [row for row in history["tasks"] if row["status"] == "running"], \
            "a task was left running, neither finished nor checkpointed"
        if list((output / "checkpoints").glob("*.h5")):
            break
    else:
        pytest.fail("no checkpoint written in three interruptions")
    history = json.loads((output / "history.json").read_text())
    assert any(row["checkpointed"] for row in history["tasks"])
    status = subprocess.run([PYTHON, "-m", "campaign", "status", str(output)],
                            capture_output=True, text=True, timeout=60)
    assert status.returncode == 0 and "checkpointed" in status.stdout
    result = run(grid, output, 2)
    assert result.returncode == 0, result.stderr
    assert not list((output / "checkpoints").glob("*.h5"))  # consumed
    assert_same(ref, output)


def test_rerun_of_a_finished_campaign_runs_nothing_and_fresh_starts_over(reference, tmp_path):
    grid, ref = reference
    output = tmp_path / "out"
    shutil.copytree(ref, output)
    shutil.copytree(str(ref) + "-packings", str(output) + "-packings")
    before = {p.name: p.stat().st_mtime_ns for p in (output / "tasks").glob("*.h5")}
    result = run(grid, output, None)
    assert result.returncode == 0, result.stderr
    assert "8 done, 0 failed, 0 to run" in result.stdout
    assert before == {p.name: p.stat().st_mtime_ns for p in (output / "tasks").glob("*.h5")}
    # Editing the grid adds points and keeps what was done.
    bigger = write_grid(tmp_path, text=grid.read_text().replace("[0.021, 0.026]",
                                                                "[0.021, 0.026, 0.031]"))
    result = run(bigger, output, None)
    assert result.returncode == 0, result.stderr
    assert "8 done, 0 failed, 4 to run" in result.stdout
    ds = xr.load_dataset(output / "campaign.nc")
    assert ds.sizes["task"] == 12
    old = physics(ref / "campaign.nc")
    new = physics(output / "campaign.nc").isel(task=slice(0, 8))
    for name in ("seed", "n_steps", "empty_time", "mass_flux", "status"):
        np.testing.assert_array_equal(old[name].values, new[name].values, err_msg=name)
    result = run(grid, output, None, "--fresh")
    assert result.returncode == 0, result.stderr
    assert "0 done, 0 failed, 8 to run" in result.stdout


def test_failing_point_is_recorded_and_the_others_finish(tmp_path):
    text = textwrap.dedent("""\
        [campaign]
        name = "failing"
        realizations = 2
        seed = 3
        [scene]
        n_grains = 80
        hopper_width = 0.07
        max_time = 3.0
        [[grid]]
        outlet_width = [0.026]
        [[grid]]
        outlet_width = [0.024]
        overlap_limit = [0.001]   # the kernel stops this as unstable (overlap) while settling
        """)
    grid = write_grid(tmp_path, text=text)
    output = tmp_path / "out"
    result = run(grid, output, 2)
    assert result.returncode == 1, result.stderr
    assert "FAILED task" in result.stderr and "overlap" in result.stderr
    ds = xr.load_dataset(output / "campaign.nc")
    status = status_names(ds["status"])
    assert list(status[2:]) == ["failed", "failed"]
    assert all(s in ("empty", "stalled", "jammed", "unjammable", "time_limit")
               for s in status[:2])
    assert all("KernelError" in e and "overlap" in e for e in ds["error"].values[2:])
    assert "overlap_limit" in ds.coords
    report = subprocess.run([PYTHON, "-m", "campaign", "status", str(output), "--failures"],
                            capture_output=True, text=True, timeout=60)
    assert report.returncode == 0
    assert report.stdout.count("failed: task") == 2 and "Traceback" in report.stdout
    # Failures are final unless asked: a rerun does not redo them.
    again = run(grid, output, None)
    assert again.returncode == 1 and "0 to run" in again.stdout
    retry = run(grid, output, None, "--retry-failed")
    assert retry.returncode == 1 and "2 to run" in retry.stdout


BAD_GRIDS = {
    "unknown key": ("[campaign]\nrealizations = 1\nseed = 1\n[scene]\noutlet = 0.03\n",
                    "outlet"),
    "empty axis": ("[campaign]\nrealizations = 1\nseed = 1\n[grid]\noutlet_width = []\n",
                   "outlet_width"),
    "out of range": ("[campaign]\nrealizations = 1\nseed = 1\n[grid]\nwall_angle = [95.0]\n",
                     "wall_angle"),
    "bad target": ("[campaign]\nseed = 1\n[target]\nstatistics = 'mass_flux'\n"
                   "relative_error = 2.0\nmax_realizations = 20\n", "[target] relative_error"),
}


def test_unusable_packing_cache_exits_2_before_any_work(tmp_path):
    """A packing cache that cannot be written is refused up front, naming the option: the
    kernel writes a packing only after settling it, so finding out then failed every task."""
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    grid = write_grid(tmp_path)
    output = tmp_path / "out"
    result = subprocess.run(command(grid, output, None, "--packing-cache",
                                    str(blocker / "cache")),
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert "--packing-cache" in result.stderr and "not a writable directory" in result.stderr
    assert not output.exists()


@pytest.mark.parametrize("case", list(BAD_GRIDS))
def test_bad_grid_exits_2_on_every_rank(tmp_path, case):
    text, key = BAD_GRIDS[case]
    grid = write_grid(tmp_path, text=text)
    if MPIEXEC is None:
        pytest.skip("mpiexec not found")
    script = ("import os, sys; from campaign.cli import main; rc = main(sys.argv[1:-1]); "
              "open(os.path.join(sys.argv[-1], 'rc-' + os.environ.get('PMI_RANK', 'x')), 'w')"
              ".write(str(rc)); sys.exit(rc)")
    result = subprocess.run([MPIEXEC, "-n", "2", PYTHON, "-c", script, str(grid), "--output",
                             str(tmp_path / "out"), str(tmp_path)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    assert sorted(p.read_text() for p in tmp_path.glob("rc-*")) == ["2", "2"]
    assert result.stderr.count("campaign: error") == 1, result.stderr  # once, by rank 0
    assert f"{key}" in result.stderr and "grid.toml:" in result.stderr
    assert not (tmp_path / "out").exists()  # nothing is created before validation passes
    serial = subprocess.run([PYTHON, "-m", "campaign", str(grid)], capture_output=True,
                            text=True, timeout=60)
    assert serial.returncode == 2 and key in serial.stderr


def test_plan_and_status_refuse_bad_arguments_with_a_message(tmp_path, capsys):
    from campaign.cli import main

    grid = write_grid(tmp_path)
    for option in (["--rate", "0"], ["--ranks", "-2"]):
        assert main(["plan", str(grid), *option]) == 2
        assert f"{option[0]} must be positive" in capsys.readouterr().err
    stale = tmp_path / "stale"
    stale.mkdir()
    (stale / "grid.toml").write_text(grid.read_text() + "garbage = [\n")
    assert main(["status", str(stale)]) == 2
    assert "not valid TOML" in capsys.readouterr().err


# --- adaptive campaigns ---------------------------------------------------------------------------
ADAPTIVE = GRID.format(extra="").replace("realizations = 4\n", "") + """
[target]
statistics = ["mass_flux", "mean_survival"]
relative_error = 0.1
min_realizations = 3
min_jams = 2
max_realizations = 9
jam_probability_bound = 0.01
"""


def stop_reasons(output: Path) -> dict[int, str]:
    from campaign.schema import STOP_REASONS

    ds = xr.load_dataset(output / "campaign.nc")
    names = status_names(ds["stop_reason"], STOP_REASONS)
    return {int(p): str(r) for p, r in zip(ds["point"].values, names)}


@pytest.mark.slow
def test_adaptive_campaign_survives_kill_9_and_stops_by_the_same_rule(tmp_path):
    """kill -9 of an adaptive campaign on 2 ranks once the allocator has handed out more than
    the pilot, then a rerun: no realization lost or run twice, every point stopped for a
    recorded reason, and the same reasons and results as an uninterrupted run."""
    grid = write_grid(tmp_path, text=ADAPTIVE)
    reference = tmp_path / "reference"
    result = run(grid, reference, 2)
    assert result.returncode == 0, result.stderr
    assert "every point stopped" in result.stdout
    expected = stop_reasons(reference)
    assert set(expected.values()) <= {"target_met", "jam_bound", "cap"}

    output = tmp_path / "out"
    proc = start(grid, output, 2)
    wait_for_tasks(output, 7, proc)  # the pilot is 2 x 3: the allocator has chosen one at least
    kill_all(proc)
    files = {p.name: p.stat().st_mtime_ns for p in (output / "tasks").glob("*.h5")}
    assert 7 <= len(files) < 2 * 9
    status = subprocess.run([PYTHON, "-m", "campaign", "status", str(output)],
                            capture_output=True, text=True, timeout=60)
    assert status.returncode == 0 and "core-h left" in status.stdout
    result = run(grid, output, 2)
    assert result.returncode == 0, result.stderr
    # Nothing finished before the kill ran again (its file untouched) ...
    for name, mtime in files.items():
        assert (output / "tasks" / name).stat().st_mtime_ns == mtime, name
    # ... nothing handed out was lost: every point has realizations 0 ... n-1, all finished,
    # each once.
    ds = xr.load_dataset(output / "campaign.nc")
    assert set(status_names(ds["status"])) <= {"empty", "unjammable", "stalled", "jammed",
                                               "time_limit"}
    assert len(set(ds["task_id"].values)) == ds.sizes["task"]
    for point in (0, 1):
        indices = sorted(ds["realization"].values[ds["point"].values == point])
        assert indices == list(range(len(indices)))
    assert stop_reasons(output) == expected
    # The same realizations are the same wherever and whenever they ran.
    ref = physics(reference / "campaign.nc").set_index(task="task_id")
    got = physics(output / "campaign.nc").set_index(task="task_id")
    common = sorted(set(ref["task"].values) & set(got["task"].values))
    assert len(common) >= 6
    for name in ("n_jams", "mass_flux", "empty_time", "status"):
        np.testing.assert_array_equal(ref[name].sel(task=common).values,
                                      got[name].sel(task=common).values)


RECIRCULATING = GRID.replace("max_time = 4.0", "max_time = 10.0\nrecirculate = true\n"
                             "target_grains = 500\npreset = \"fast\"")


def test_recirculating_campaign_survives_kill_9_and_counts_every_exit(tmp_path):
    """A campaign of recirculating realizations (issue 24) under mpirun -n 2, killed -9 and
    rerun, equals an uninterrupted run; each realization discharges past its target, more
    grains than the hopper holds."""
    grid = write_grid(tmp_path, text=RECIRCULATING.format(extra=""))
    reference = tmp_path / "reference"
    result = run(grid, reference, None)
    assert result.returncode == 0, result.stderr
    output = tmp_path / "out"
    proc = start(grid, output, 2)
    wait_for_tasks(output, 2, proc)
    kill_all(proc)
    assert 2 <= len(list((output / "tasks").glob("*.h5"))) < 8
    result = run(grid, output, 2)
    assert result.returncode == 0, result.stderr
    assert_same(reference, output)
    ds = xr.load_dataset(output / "campaign.nc")
    names = status_names(ds["status"])
    assert "grain_target" in set(names) <= {"grain_target", "unjammable", "time_limit"}
    reached = names == "grain_target"
    assert (ds["grains_exited"].values[reached] >= 500).all()
    assert (ds["grains_exited"].values[reached] > ds["n_grains"].values[reached]).all()
    jams = ds["jam_grains_discharged"].values
    assert jams.size == int(ds["n_jams"].sum()) and (jams >= 0).all()
