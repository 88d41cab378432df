"""Progress within realizations: chunk reports, the live grain-steps/s and ETA, and
``campaign status`` on running and checkpointed tasks."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from campaign.progress import ESTIMATE, MEASURED, SPEED, Progress, eta

sys.path.insert(0, str(Path(__file__).parent))
from test_campaign_e2e import command, environment  # noqa: E402

LINE = re.compile(r"(\d+)/(\d+) done.*\| ETA (~?)(\S+)(?: \(([^)]*)\))? \| ([0-9.e+]+) "
                  r"grain-steps/s \(([0-9.e+]+) so far\)")


def test_eta_is_the_estimate_then_the_estimate_at_the_observed_speed_then_measured():
    # Nothing run: 400 estimated core-seconds on 4 ranks.
    assert eta(400.0, 4, elapsed=10.0) == (100.0, ESTIMATE)
    # 20 estimated core-seconds of chunks in 10 s on 4 ranks: 2 core-s/s, half the speed
    # the estimate assumed, so the remaining 380 take 190 s (= 380 / 4 ranks × ratio 2).
    assert eta(400.0, 4, elapsed=10.0, running_cost=20.0) == pytest.approx((190.0, SPEED))
    # One realization of 30 core-s finished and 10 core-s of chunks, in 20 s: 2 core-s/s.
    seconds, basis = eta(370.0, 4, elapsed=20.0, finished_cost=30.0, running_cost=10.0,
                         finished=1)
    assert basis == MEASURED and seconds == pytest.approx(360.0 / 2.0)
    # Chunks beyond what is left never give a negative ETA.
    assert eta(5.0, 2, elapsed=1.0, running_cost=8.0)[0] == 0.0


def test_progress_line_moves_with_every_chunk_before_any_realization_finishes():
    out = io.StringIO()
    rate = 1e6  # the estimate's grain-steps per core-second
    progress = Progress("demo", 4, 40.0, interval=0.0, stream=out, tty=False, ranks=2,
                        reference_rate=rate)
    counts = {"done": 0, "running": 2, "failed": 0, "pending": 2}
    progress.tick(counts, force=True)
    for k in range(1, 6):
        progress.chunk("a", k * 1_000_000, cost=10.0)
        progress.chunk("b", k * 500_000, cost=10.0)
        progress.tick(counts, force=True)
    first, *rest = out.getvalue().splitlines()
    # Before any work is reported the ranks compile and settle: no speed, the estimate's ETA.
    assert "ETA ~20s (estimate) | no speed yet (compiling, settling) (0 so far)" in first
    lines = [LINE.search(line) for line in rest]
    assert all(lines)
    so_far = [float(m.group(7)) for m in lines]
    assert so_far == [1.5e6, 3e6, 4.5e6, 6e6, 7.5e6]
    assert all(m.group(5) == SPEED and m.group(3) == "~" for m in lines)
    assert all(float(m.group(6)) > 0 for m in lines)
    # A task that outruns its estimate counts at most its whole cost toward the ETA.
    progress.chunk("a", 50_000_000, cost=10.0)
    assert progress.running_cost == pytest.approx(10.0 + 2.5)
    # Finishing replaces the task's chunk reports by its attempt's total.
    progress.record(10.0, 50_000_000, "a")
    assert progress.grain_steps() == 50_000_000 + 2_500_000
    assert progress.running_cost == pytest.approx(2.5)


def test_speed_and_eta_leave_out_the_time_before_the_first_report(monkeypatch):
    """Compiling and settling take minutes before the first chunk: the speed and the ETA
    are those of the work since the first report, not diluted by that wait."""
    import campaign.progress as cp

    now = [0.0]
    monkeypatch.setattr(cp.time, "monotonic", lambda: now[0])
    out = io.StringIO()
    progress = Progress("demo", 2, 200.0, interval=0.0, stream=out, tty=False, ranks=1,
                        reference_rate=1e6)
    counts = {"done": 0, "running": 1, "failed": 0, "pending": 1}
    now[0] = 300.0  # five minutes of compiling and settling
    progress.chunk("a", 1_000_000, cost=100.0)
    now[0] = 310.0  # then 10 s at the estimate's own speed: 1e6 grain-steps/s
    progress.chunk("a", 11_000_000, cost=100.0)
    progress.tick(counts, force=True)
    m = LINE.search(out.getvalue())
    assert float(m.group(6)) == pytest.approx(1e6)
    # 189 estimated core-seconds left at 1 core-s/s (timed from the start: 1h29m)
    assert m.group(5) == SPEED and m.group(4) == "3m09s"


def test_run_task_reports_every_chunk(tmp_path):
    from campaign.grid import load_grid
    from campaign.store import Store
    from campaign.worker import run_task

    grid_path = tmp_path / "grid.toml"
    grid_path.write_text(GRID.format(grains=60))
    grid = load_grid(grid_path)
    store = Store(tmp_path / "out")
    store.create()
    task = grid.tasks()[0]
    reports = []
    report = run_task(task, store, 0, service_interval=0.005, checkpoint_interval=1e9,
                      between_chunks=lambda: False, packing_cache=str(tmp_path / "cache"),
                      on_chunk=reports.append)
    assert report.outcome == "done" and len(reports) >= 3
    steps = [r.grain_steps for r in reports]
    assert steps == sorted(steps) and steps[-1] > 0 and report.attempt_grain_steps >= steps[-1]
    flowing = [r for r in reports if r.phase == "flowing"]
    assert flowing and all(r.task_id == task.task_id for r in reports)
    left = [r.grains_left for r in flowing]
    assert left == sorted(left, reverse=True) and left[-1] < 60
    times = [r.time for r in flowing]
    assert times == sorted(times)
    # Settling plus discharge: more than the result's count, which starts at the opening.
    result = store.read_task(task.task_id).result
    assert report.attempt_grain_steps > int(result["grain_steps"])


GRID = """\
[campaign]
name = "chunks"
realizations = 2
seed = 7
progress_interval = 0.05
service_interval = 0.005
[scene]
n_grains = {grains}
hopper_width = 0.08
max_time = 4.0
wall_angle = 45.0
outlet_width = 0.021
"""


def _status(output: Path) -> str:
    done = subprocess.run([sys.executable, "-m", "campaign", "status", str(output)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return done.stdout


@pytest.mark.mpi
def test_mpi_progress_is_live_before_the_first_realization_finishes(tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text(GRID.format(grains=150))
    output = tmp_path / "out"
    done = subprocess.run(command(grid, output, 2, "--no-gather"), env=environment(output),
                          capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    lines = [m for m in map(LINE.search, done.stdout.splitlines()) if m]
    before = [m for m in lines if m.group(1) == "0"]
    live = [m for m in before if float(m.group(6)) > 0]
    assert len(live) >= 3, done.stdout  # chunks of both ranks moved the line
    assert all(m.group(5) == SPEED and m.group(3) == "~" for m in live)
    assert all(m.group(4) != "?" for m in before)
    so_far = [float(m.group(7)) for m in live]
    assert so_far == sorted(so_far) and so_far[0] < so_far[-1]
    assert lines[-1].group(1) == "2"
    assert json.loads((output / "progress.json").read_text())["tasks"] == {}
    assert "tasks in hand" not in _status(output)


def _in_hand(text: str, state: str) -> list[list[str]]:
    return [line.split() for line in text.splitlines() if f" {state} " in line
            and ("settling" in line or "discharging" in line)]


@pytest.mark.mpi
def test_status_shows_where_running_and_checkpointed_tasks_stand(tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text(GRID.format(grains=1000))  # ~15 s a realization: progress.json is
    # rewritten every 5 s
    output = tmp_path / "out"
    env = environment(output)
    proc = subprocess.Popen(command(grid, output, 2, "--no-gather"), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        saved = {}
        while time.monotonic() < deadline and proc.poll() is None:
            with contextlib.suppress(OSError, ValueError):
                saved = json.loads((output / "progress.json").read_text())["tasks"]
            if len(saved) == 2 and all(r["phase"] == "flowing" for r in saved.values()):
                break
            time.sleep(0.05)
        assert len(saved) == 2, "no chunk report of both ranks' tasks"
        text = _status(output)  # during the run
        rows = _in_hand(text, "running")
        assert len(rows) == 2 and {r[3] for r in rows} == {"0", "1"}, text
        for row in rows:  # grains left, grain-steps
            assert int(row[7]) <= 1000 and float(row[8]) > 0, text
        proc.send_signal(signal.SIGTERM)  # both realizations checkpoint mid-discharge
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 3, out + err
    text = _status(output)
    rows = _in_hand(text, "checkpointed")
    if len(rows) < 2:  # a realization may have finished just before the signal
        assert "1 done" in text.splitlines()[0], text
    assert rows, text
    saved = json.loads((output / "progress.json").read_text())["tasks"]
    assert all(r["checkpointed"] for r in saved.values()) and len(saved) == len(rows)
    # The rerun resumes from the checkpoints and the rows go once the tasks are done.
    done = subprocess.run(command(grid, output, 2, "--no-gather"), env=env,
                          capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    assert "tasks in hand" not in _status(output)
    assert json.loads((output / "progress.json").read_text())["tasks"] == {}
