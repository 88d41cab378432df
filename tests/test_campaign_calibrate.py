"""campaign calibrate: the calibration file's checks, the history-matching pieces, the
synthetic-truth coverage (small), and a tiny DEM calibration on 2 ranks through kill -9."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from analysis import history_matching as hmx
from campaign.calibrate import (estimate_counts, estimate_mean, estimate_rate,
                                parse_calibration)
from campaign.grid import GridError

GOOD = """\
[campaign]
name = "cal"
realizations = 2
seed = 5

[scene]
n_grains = 150
hopper_width = 0.07
max_time = 3.0

[parameters.wall_friction]
low = 0.1
high = 1.0

[[observation]]
outlet_width = 0.03
statistic = "mass_flux"
value = 0.02
standard_error = 0.001

[[observation]]
outlet_width = 0.02
statistic = "jams_per_realization"
uncertainty = "poisson"
count = 12
realizations = 8

[calibration]
design_points = 4
max_waves = 2
candidates = 1024
"""


def test_a_good_file_parses_with_its_observations_on_their_scales():
    cal = parse_calibration(GOOD)
    assert [p.name for p in cal.parameters] == ["wall_friction"]
    flux, jams = cal.observations
    assert flux.transform == "log" and jams.transform == "sqrt"
    assert jams.value == pytest.approx(1.5) and jams.variance == pytest.approx(12 / 64)
    # sqrt scale: the Poisson variance of the square root of a count over 8 realizations
    assert jams.target().observation_variance == pytest.approx(1 / 32)
    assert flux.target().observation_variance == pytest.approx((0.001 / 0.02) ** 2)
    assert len(cal.scene_points) == 2


@pytest.mark.parametrize("change, key, words", [
    (("[parameters.wall_friction]", "[parameters.wall_fricton]"), "parameters.wall_fricton",
     "unknown scene parameter"),
    (("high = 1.0", "high = 0.05"), "parameters.wall_friction.high", "must be above low"),
    (("low = 0.1", "low = 0.1\nscale = \"cubic\""), "parameters.wall_friction.scale",
     "'linear' or 'log'"),
    (('statistic = "mass_flux"', 'statistic = "flux"'), "observation.statistic",
     "must be one of"),
    (("standard_error = 0.001", ""), "observation.standard_error", "needs standard_error"),
    (('statistic = "mass_flux"', 'statistic = "mean_survival"'), "observation.convention",
     "needs convention"),
    (("count = 12", "count = -1"), "observation.count", "whole number >= 0"),
    (("outlet_width = 0.03", "outlet_width = 0.03\nwall_friction = 0.5"),
     "observation.wall_friction", "calibrated parameter"),
    (("outlet_width = 0.03", "outlet_widht = 0.03"), "observation.outlet_widht",
     "unknown key"),
    (("design_points = 4", "design_points = 2"), "calibration.design_points", ">= 3"),
    (("max_waves = 2", "max_wave = 2"), "calibration.max_wave", "unknown key"),
    (("low = 0.1", "low = -0.5"), "parameters.wall_friction", "narrow the box"),
    # Review of issue 23: a list where one value goes, a second name for one scene, a
    # statistic the scene cannot measure, a candidate count that would not fit in memory.
    (('statistic = "mass_flux"', 'statistic = ["mass_flux"]'), "observation.statistic",
     "must be one of"),
    (("outlet_width = 0.02", "outlet_width = 0.03\nshaking = true"), "observation",
     "same scene"),
    (("max_time = 3.0", "max_time = 3.0\njam_detection = false"), "observation.statistic",
     "jam_detection is off"),
    (("candidates = 1024", "candidates = 1000000000000"), "calibration.candidates",
     "256 ... 1048576"),
])
def test_bad_files_are_refused_naming_the_key_and_line(change, key, words):
    text = GOOD.replace(*change)
    with pytest.raises(GridError) as info:
        parse_calibration(text, "c.toml")
    assert info.value.key == key, str(info.value)
    assert words in str(info.value)
    assert info.value.line is not None and str(info.value).startswith(f"c.toml:{info.value.line}")


def test_a_poisson_count_of_zero_still_has_a_variance():
    value, var, floor, units = estimate_counts([0, 0, 0, 0])
    assert value == 0 and units == 4
    z, v = hmx.to_scale(value, var, "sqrt", floor)
    assert z == 0 and v == pytest.approx(1 / 16)  # 1/(4r)
    rate = estimate_rate(10, 20.0)
    assert rate[0] == 0.5 and rate[1] == pytest.approx(10 / 400)
    # Per realization: jams in clusters (0 and 10 in equal flowing times) widen the variance
    # beyond Poisson; evenly spread ones (5 and 5) keep the Poisson one.
    clustered = estimate_rate([0, 10], [10.0, 10.0])
    assert clustered[0] == 0.5 and clustered[1] == pytest.approx(2 * 50 / 400)
    assert estimate_rate([5, 5], [10.0, 10.0])[1] == pytest.approx(10 / 400)
    # An observed 0 ± se on a square-root scale is not exact, and 1e-6 ± se not vague.
    assert hmx.to_scale(0.0, 0.04, "sqrt")[1] == pytest.approx(0.05)
    assert hmx.to_scale(1e-6, 0.04, "sqrt")[1] == pytest.approx(0.05)
    assert math.isnan(estimate_mean([1.0])[0])
    mean, var, _, n = estimate_mean([1.0, 2.0, 3.0])
    assert (mean, n) == (2.0, 3) and var == pytest.approx(1 / 3)


def test_pooled_variances_replace_a_few_replicates_own_scatter():
    var = np.array([[0.1 / 4], [0.001 / 4], [0.1 / 8]])
    units = np.array([[4.0], [4.0], [8.0]])
    pooled = hmx.pooled_variances(var, units)
    per_unit = (0.1 * 4 + 0.001 * 4 + 0.1 * 8) / 16
    np.testing.assert_allclose(pooled[:, 0], per_unit / units[:, 0])


def test_an_emulator_of_a_smooth_noisy_function_covers_it():
    """95 % intervals of the emulated mean contain the true function at most test points."""
    rng = np.random.default_rng(3)
    u = rng.random((20, 1))
    truth = lambda x: np.sin(4 * x[:, 0]) + x[:, 0]  # noqa: E731
    noise = 0.05**2
    y = truth(u) + rng.normal(0, math.sqrt(noise), 20)
    em = hmx.Emulator(seed=1).fit(u, y, np.full(20, noise))
    test = np.linspace(0.05, 0.95, 50)[:, None]
    mu, var = em.predict(test)
    z = np.abs(mu - truth(test)) / np.sqrt(var)
    assert np.mean(z < 1.96) >= 0.9
    assert np.max(np.sqrt(var)) < 0.2  # and it has learnt something


def test_implausibility_rules_out_only_what_the_observation_excludes():
    """A one-parameter line f(u) = u observed at 0.3 ± 0.01: the space left is 0.3 ± 3σ."""
    u = np.linspace(0, 1, 15)[:, None]
    hm = hmx.HistoryMatch([hmx.Parameter("x", 0.0, 1.0)], seed=2)
    target = hmx.Target("f", "identity", 0.3, 0.01**2)
    hm.fit_wave([target], u, u.copy(), np.full((15, 1), 1e-6))
    grid = np.linspace(0, 1, 1001)[:, None]
    kept = grid[hm.plausible(grid), 0]
    assert 0.25 < kept.min() < 0.28 and 0.32 < kept.max() < 0.35
    design = hm.design(5, 1, avoid=u)
    assert len(design) == 5 and np.all(hm.plausible(design))


def test_plan_wave_stops_by_its_rules():
    hm = hmx.HistoryMatch([hmx.Parameter("x", 0.0, 1.0)], seed=2)
    settings = hmx.Settings(design_points=5, realizations=2, max_waves=1, candidates=1024)
    first = hmx.plan_wave(hm, None, settings)
    assert first.new_points.shape == (5, 1) and first.stop is None
    target = hmx.Target("f", "identity", 5.0, 0.01**2)  # far outside what f(u) = u reaches
    u = first.new_points
    runs = hmx.Runs(u, np.full(5, 2), u.copy(), np.full((5, 1), 1e-6), np.ones(5))
    hm.fit_wave([target], u, runs.values, runs.variances)
    assert hmx.plan_wave(hm, runs, settings).stop == "max_waves"
    more = hmx.Settings(design_points=5, realizations=2, max_waves=3, candidates=1024)
    assert hmx.plan_wave(hm, runs, more).stop == "empty"
    budget = hmx.Settings(design_points=5, realizations=2, max_waves=3, candidates=1024,
                          budget_core_hours=1e-3)
    hm2 = hmx.HistoryMatch([hmx.Parameter("x", 0.0, 1.0)], seed=2)
    hm2.fit_wave([hmx.Target("f", "identity", 0.5, 0.1**2)], u, runs.values, runs.variances)
    assert hmx.plan_wave(hm2, runs, budget, spent_core_seconds=3.0).stop == "budget"


def test_synthetic_truth_survives_and_the_space_shrinks():
    """A few trials of bench.calibration's synthetic study (the full one, 200 trials, is in
    docs/calibration.md): the truth is kept and most of the box is ruled out."""
    from bench import calibration as bc

    settings = hmx.Settings(candidates=2048)
    rng = np.random.default_rng(12)
    rows = []
    for k in range(6):
        truth = np.array([p.from_unit(rng.random()) for p in bc.PARAMETERS])
        rows.append(bc.history_match(truth, 100 + k, settings))
    assert sum(r["truth_survives"] for r in rows) >= 5
    assert np.median([r["fraction"] for r in rows]) < 0.1


# --- end to end on 2 ranks --------------------------------------------------------------------
from tests.test_campaign_e2e import MPIEXEC, PYTHON, descendants, kill_all  # noqa: E402

TINY = GOOD.replace('name = "cal"', 'name = "cal"\nprogress_interval = 1.0')


def calibrate_command(path: Path, output: Path) -> list[str]:
    if MPIEXEC is None:
        pytest.skip("mpiexec not found")
    return [MPIEXEC, "-n", "2", PYTHON, "-m", "campaign", "calibrate", str(path), "--output",
            str(output)]


@pytest.mark.mpi
def test_calibration_on_two_ranks_survives_kill_9(tmp_path):
    path = tmp_path / "cal.toml"
    path.write_text(TINY)
    reference = tmp_path / "reference"
    done = subprocess.run(calibrate_command(path, reference), capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr
    assert "best point" in done.stdout and "report written" in done.stdout
    ref = json.loads((reference / "calibration" / "summary.json").read_text())
    for name in ("report.html", "implausibility.png", "predicted.png", "waves.png",
                 "nroy_samples.csv", "calibrated-scene.toml"):
        assert (reference / "calibration" / name).exists(), name

    output = tmp_path / "out"
    proc = subprocess.Popen(calibrate_command(path, output), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    tasks = output / "wave-01" / "tasks"
    deadline = time.monotonic() + 300
    while len(list(tasks.glob("*.h5"))) < 3:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no task finished in time"
        time.sleep(0.05)
    assert descendants(proc.pid)
    kill_all(proc)
    before = {p.name: p.stat().st_mtime_ns for p in tasks.glob("*.h5")}
    assert 3 <= len(before) < 16
    again = subprocess.run(calibrate_command(path, output), capture_output=True, text=True,
                           timeout=600)
    assert again.returncode == 0, again.stderr
    for name, mtime in before.items():  # nothing finished before the kill ran again
        assert (tasks / name).stat().st_mtime_ns == mtime, name
    got = json.loads((output / "calibration" / "summary.json").read_text())
    # The same waves, the same verdict: a resumed calibration is the uninterrupted one.
    for k in range(1, got["waves"] + 1):
        a = (reference / f"wave-{k:02d}" / "grid.toml").read_text()
        b = (output / f"wave-{k:02d}" / "grid.toml").read_text()
        assert a == b
    assert got["nroy_fractions"] == ref["nroy_fractions"]
    assert got["best"]["parameters"] == pytest.approx(ref["best"]["parameters"])
    import xarray as xr

    for k in range(1, got["waves"] + 1):
        ds = xr.load_dataset(output / f"wave-{k:02d}" / "campaign.nc")
        assert len(set(ds["task_id"].values)) == ds.sizes["task"]  # each once, none lost


def test_bad_calibration_file_exits_2_naming_the_key(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(GOOD.replace("high = 1.0", "high = 0.05"))
    out = subprocess.run([sys.executable, "-m", "campaign", "calibrate", str(path)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert "parameters.wall_friction" not in out.stdout
    assert "high: must be above low" in out.stderr and "bad.toml:" in out.stderr
    plan = subprocess.run([sys.executable, "-m", "campaign", "plan", str(path)],
                          capture_output=True, text=True, timeout=120)
    assert plan.returncode == 2 and "must be above low" in plan.stderr


def test_the_dem_recovery_bench_writes_files_the_commands_accept(tmp_path):
    """bench.calibration_dem's generated truth grid and calibration file pass the same checks
    as a user's (the run itself is minutes of MPI: docs/calibration.md has its figures)."""
    from argparse import Namespace

    from bench import calibration_dem as bd
    from campaign.grid import load_grid

    path = tmp_path / "truth.toml"
    path.write_text(bd.truth_grid(bd.TRUTH, 8, 3))
    grid = load_grid(path)
    assert len(grid.points) == len(bd.POINTS)
    observed = [{**point, "statistic": s, "uncertainty": "poisson", "count": 9,
                 "realizations": 8} if s == "jams_per_realization" else
                {**point, "statistic": s, "value": 0.03, "standard_error": 3e-4}
                for point, s in bd.POINTS]
    args = Namespace(realizations=4, seed=1, design_points=6, max_waves=2)
    cal = parse_calibration(bd.calibration_file(observed, bd.BOX, args))
    assert [p.name for p in cal.parameters] == list(bd.BOX)
    assert [o.statistic for o in cal.observations] == [s for _, s in bd.POINTS]


def test_a_changed_file_is_not_resumed_and_a_budget_below_one_wave_starts_nothing(tmp_path):
    from campaign.calibrate import _changed_since

    cal = parse_calibration(GOOD, tmp_path / "c.toml", tmp_path / "out")
    assert _changed_since(cal) is None  # nothing started yet
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "calibration.toml").write_text("# a comment\n" + GOOD)
    assert _changed_since(cal) is None  # the same content
    (tmp_path / "out" / "calibration.toml").write_text(GOOD.replace("high = 1.0", "high = 0.9"))
    assert "--fresh" in _changed_since(cal)
    hm = hmx.HistoryMatch([hmx.Parameter("x", 0.0, 1.0)], seed=1)
    poor = hmx.Settings(design_points=4, realizations=2, budget_core_hours=1e-3)
    assert hmx.plan_wave(hm, None, poor, 0.0, expected_cost=10.0).stop == "budget"
    assert hmx.plan_wave(hm, None, poor, 0.0, expected_cost=0.1).stop is None
