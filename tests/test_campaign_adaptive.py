"""Adaptive campaigns without MPI: the [target] table, the allocator's rules, its replay from a
store, the history rows of tasks added during a run."""

from __future__ import annotations

import math
import statistics

import numpy as np
import pytest

from analysis import precision
from campaign import adaptive
from campaign.adaptive import Allocator, Outcome, Target, parse_target
from campaign.grid import GridError, TargetOverrides, parse_grid

GRID = """\
[campaign]
seed = 5
[scene]
n_grains = 150
hopper_width = 0.08
[grid]
outlet_width = [0.021, 0.026]
[target]
statistics = ["mean_survival", "mass_flux"]
relative_error = 0.1
max_realizations = 40
{extra}
"""


def outcome(n_jams=5, flux=1.0, empty=10.0, cost=60.0, grains=1000, failed=False):
    return Outcome(n_jams=n_jams, grains_discharged=grains, flow_time=empty, mass_flux=flux,
                   empty_time=empty, core_seconds=cost, failed=failed)


# --- the [target] table ---------------------------------------------------------------------------
@pytest.mark.parametrize("extra, key, message", [
    ("relative_error_ = 1", "target.relative_error_", "unknown key (did you mean "
                                                      "'relative_error'?)"),
    ("min_realizations = 1", "target.min_realizations", "at least 2"),
    ("min_jams = 0", "target.min_jams", "at least 1"),
    ("jam_probability_bound = 1.5", "target.jam_probability_bound", "in (0, 1)"),
    ("budget_core_hours = -2", "target.budget_core_hours", "> 0"),
    ("min_jams = 2.5", "target.min_jams", "whole number"),
])
def test_bad_target_values_name_the_key_and_what_is_allowed(extra, key, message):
    with pytest.raises(GridError) as info:
        parse_grid(GRID.format(extra=extra))
    assert info.value.key == key and message in str(info.value)
    assert info.value.line is not None  # the line of the grid file


def test_target_needs_statistics_a_stop_and_a_consistent_cap():
    cases = [({"relative_error": 0.1, "max_realizations": 5}, "target.statistics", "missing"),
             ({"statistics": "flux", "relative_error": 0.1, "max_realizations": 5},
              "target.statistics", "did you mean 'mass_flux'"),
             ({"statistics": ["mass_flux", "mass_flux"], "relative_error": 0.1,
               "max_realizations": 5}, "target.statistics", "twice"),
             ({"statistics": "mass_flux", "relative_error": 0.1}, "target.budget_core_hours",
              "give budget_core_hours, max_realizations or both"),
             ({"statistics": "mass_flux", "relative_error": 0.1, "max_realizations": 5},
              "target.max_realizations", ">= min_realizations (10)"),
             ({"statistics": "mass_flux", "relative_error": 0, "max_realizations": 50},
              "target.relative_error", "in (0, 1)"),
             # A bound that no listed statistic reads would be silently ignored.
             ({"statistics": "mass_flux", "relative_error": 0.1, "max_realizations": 50,
               "jam_probability_bound": 1e-3}, "target.jam_probability_bound",
              "applies only to a target on mean_survival or jam_probability"),
             ({"statistics": "mean_survival", "relative_error": 0.1, "max_realizations": 50,
               "bound_confidence": 0.9}, "target.bound_confidence",
              "jam_probability_bound, which is not given")]
    for table, key, message in cases:
        with pytest.raises(adaptive.TargetError) as info:
            parse_target(table)
        assert info.value.key == key and message in str(info.value), (table, str(info.value))
    target = parse_target({"statistics": "empty_time", "relative_error": 0.05,
                           "budget_core_hours": 2})
    assert target.statistics == ("empty_time",) and target.max_realizations is None


def test_grid_with_target_chooses_realizations_and_command_line_overrides_it():
    grid = parse_grid(GRID.format(extra=""))
    assert grid.adaptive and grid.target.relative_error == 0.1
    assert [p.realizations for p in grid.points] == [adaptive.DEFAULT_MIN_REALIZATIONS] * 2
    # The n-th realization of a point is the same task however many were handed out.
    assert grid.tasks({0: 15, 1: 3})[14] == grid.task(0, 14)
    assert grid.task(0, 14).seed == grid.tasks({0: 20})[14].seed
    with pytest.raises(GridError, match="realizations: not allowed with"):
        parse_grid(GRID.format(extra="").replace("seed = 5", "seed = 5\nrealizations = 4"))
    overrides = TargetOverrides({"relative_error": 0.2, "min_jams": 3},
                                {"relative_error": "--target-error", "min_jams": "--min-jams"})
    grid = parse_grid(GRID.format(extra=""), target_overrides=overrides)
    assert grid.target.relative_error == 0.2 and grid.target.min_jams == 3
    with pytest.raises(GridError) as info:
        parse_grid(GRID.format(extra=""), target_overrides=TargetOverrides(
            {"relative_error": 5.0}, {"relative_error": "--target-error"}))
    assert "(from --target-error)" in str(info.value)
    # A grid without [target] becomes adaptive from the command line alone.
    fixed = GRID.split("[target]")[0].replace("seed = 5", "seed = 5\nrealizations = 2")
    assert not parse_grid(fixed).adaptive
    with pytest.raises(GridError, match="realizations: not allowed"):
        parse_grid(fixed, target_overrides=TargetOverrides(
            {"statistics": ["mass_flux"], "relative_error": 0.1, "max_realizations": 20}))


def test_plan_refuses_a_bad_target_option_with_exit_2(tmp_path, capsys):
    from campaign.cli import main

    path = tmp_path / "grid.toml"
    path.write_text(GRID.format(extra=""))
    assert main(["plan", str(path), "--target-error", "2"]) == 2
    err = capsys.readouterr().err
    assert "[target] relative_error (from --target-error): must be in (0, 1)" in err
    assert main(["plan", str(path), "--target-statistics", "mean_survival,flux"]) == 2
    assert "unknown statistic 'flux'" in capsys.readouterr().err
    assert main(["plan", str(path), "--max-realizations", "many"]) == 2
    assert "whole number" in capsys.readouterr().err
    assert main(["plan", str(path), "--budget-core-hours", "3"]) == 0
    out = capsys.readouterr().out
    assert "adaptive target: mean_survival, mass_flux to 10 %" in out
    assert "budget 3 core-hours" in out and "at most" in out


def test_plan_plays_a_jam_target_out_on_the_cost_models_jam_law(monkeypatch, capsys):
    """A recirculating jam campaign: the narrow outlet meets the target on its pilot, the wide
    one stops on the bound, with the realizations those rates need."""
    import kernel.cost
    from campaign.costs import point_estimates
    from campaign.plan import expected_jam_campaign, print_plan

    text = """\
[campaign]
seed = 5
[scene]
n_grains = 150
hopper_width = 0.08
recirculate = true
target_grains = 1000
max_time = 1000.0
[grid]
outlet_width = [0.021, 0.03]
[target]
statistics = ["jam_probability"]
relative_error = 0.2
min_realizations = 2
min_jams = 25
jam_probability_bound = 1e-4
max_realizations = 1000
"""
    monkeypatch.setattr(kernel.cost, "jam_probability",
                        lambda width: 0.01 if width < 0.025 else 1e-6)
    grid = parse_grid(text)
    estimates = point_estimates(grid)
    assert all(e["grains_discharged"] == pytest.approx(1000) for e in estimates.values())
    rows, wall, spent = expected_jam_campaign(grid, estimates, ranks=1)
    narrow, wide = rows
    # 10 jams a realization: 25 jams need 3 realizations.
    assert narrow[4:6] == ["3", "30"] and narrow[-1] == adaptive.TARGET_MET
    # No jam in 1,000 grains a realization: the 95 % bound 3.0/E is below 1e-4 from E = 3e4.
    assert wide[5] == "0" and wide[-1] == adaptive.JAM_BOUND
    assert int(wide[4]) == math.ceil(-math.log(0.05) / 1e-4 / 1000)
    cost = estimates[0]["core_seconds"]
    assert float(narrow[6]) == pytest.approx(3 * cost / 3600, rel=1e-2)
    # One rank runs them all, one after another.
    assert wall == pytest.approx(3 * cost + int(wide[4]) * estimates[1]["core_seconds"])
    assert spent == pytest.approx(wall)
    print_plan(grid, ranks=1)
    assert "expected, if the jams come at the cost model's rate" in capsys.readouterr().out
    # A target on the flux has no prior for its scatter: nothing is played out.
    assert expected_jam_campaign(parse_grid(GRID.format(extra="")), estimates, 1) is None


# --- the formulas -------------------------------------------------------------------------------
def test_relative_errors_against_a_naive_computation():
    flux = [1.0, 1.2, 0.9, 1.1, float("nan")]
    jams = [3, 0, 4, 2, 1]
    empty = [10.0, 12.0, 11.0, float("nan"), float("nan")]
    errors = precision.relative_errors(jams, flux, empty)
    finite = [f for f in flux if f == f]
    naive_flux = statistics.stdev(finite) / math.sqrt(len(finite)) / statistics.mean(finite)
    assert errors["mass_flux"] == pytest.approx(naive_flux)
    assert errors["mean_survival"] == errors["jam_probability"] == pytest.approx(1 / math.sqrt(10))
    assert math.isnan(precision.relative_errors([0, 0], [1.0], [1.0])["mean_survival"])
    # Zero jams over E grains: the one-sided 95 % bound is -ln(0.05)/E.
    assert precision.jam_probability_upper_bound(0, 1000.0) == pytest.approx(-math.log(0.05)
                                                                             / 1000.0)
    assert list(precision.realizations_needed([4, 4], [0.2, 0.05], 0.1)) == [16, 4]


# --- the stop rule --------------------------------------------------------------------------------
def test_stop_needs_the_minimum_realizations_and_jams_or_the_jam_bound():
    target = Target(("mean_survival", "mass_flux"), 0.1, max_realizations=100,
                    min_realizations=4, min_jams=10, jam_probability_bound=1e-3)
    sample = adaptive.Sample([outcome(n_jams=40, flux=1.0 + 0.01 * i) for i in range(3)])
    assert adaptive.stop_check(sample, target) == ""  # precise, but only 3 realizations
    sample.add(outcome(n_jams=40, flux=1.0))
    assert adaptive.stop_check(sample, target) == adaptive.TARGET_MET
    few = adaptive.Sample([outcome(n_jams=0, grains=100) for _ in range(4)])
    assert adaptive.stop_check(few, target) == ""  # U = 3/400 > 1e-3
    quiet = adaptive.Sample([outcome(n_jams=0, grains=1000) for _ in range(4)])
    assert adaptive.stop_check(quiet, target) == adaptive.JAM_BOUND  # U = 3/4000 < 1e-3
    no_bound = Target(("mean_survival",), 0.5, max_realizations=100, min_realizations=4,
                      min_jams=10)
    assert adaptive.stop_check(quiet, no_bound) == ""
    # 1/sqrt(9) < 0.5, but fewer than min_jams jams: not yet.
    assert adaptive.stop_check(adaptive.Sample([outcome(n_jams=3)] * 3 + [outcome(0)]),
                               no_bound) == ""
    # A failed realization counts for the cost, not as a realization with statistics.
    failed = adaptive.Sample([outcome(n_jams=40)] * 3 + [outcome(failed=True)])
    assert failed.size == 3 and adaptive.stop_check(failed, target) == ""


# --- the allocator --------------------------------------------------------------------------------
def flux_target(**kw):
    return Target(("mass_flux",), 0.05, min_realizations=2, **kw)


def test_allocator_picks_the_largest_fall_of_error_per_core_hour():
    allocator = Allocator(flux_target(max_realizations=50), {0: 60.0, 1: 60.0, 2: 60.0},
                          allocated={0: 2, 1: 2, 2: 2})
    noisy, calm = [1.0, 1.4], [1.0, 1.02]
    for r in range(2):
        allocator.record(0, r, outcome(flux=calm[r]))
        allocator.record(1, r, outcome(flux=noisy[r]))
        allocator.record(2, r, outcome(flux=noisy[r], cost=600.0))  # as noisy, 10x the cost
    assert allocator.choose() == 1
    assert allocator.allocate() == (1, 2)
    # Realizations in flight count by the 1/sqrt(r) law: the next goes elsewhere once point 1
    # has enough of them on the way.
    chosen = [allocator.allocate() for _ in range(12)]
    assert chosen[0][0] == 1 and any(p == 2 for p, _ in chosen)
    # Indices of a point are handed out in order.
    ones = [r for p, r in [(1, 2)] + chosen if p == 1]
    assert ones == list(range(2, 2 + len(ones)))


def test_allocator_ties_go_to_the_lower_point_and_the_cap_binds():
    allocator = Allocator(flux_target(max_realizations=3), {0: 1.0, 1: 1.0}, {0: 2, 1: 2})
    for p in (0, 1):
        for r in range(2):
            allocator.record(p, r, outcome(flux=[1.0, 1.5][r], cost=1.0))
    assert allocator.allocate() == (0, 2)
    assert allocator.allocate() == (1, 2)
    assert allocator.allocate() is None  # both at the cap of 3
    assert allocator.reason(0) == adaptive.NOT_STOPPED  # realization 2 still running
    allocator.record(0, 2, outcome(flux=1.2, cost=1.0))
    allocator.record(1, 2, outcome(flux=1.2, cost=1.0))
    assert allocator.reason(0) == adaptive.CAP and allocator.finished()
    with pytest.raises(ValueError, match="never handed out"):
        allocator.record(0, 7, outcome())
    with pytest.raises(ValueError, match="twice"):
        allocator.record(0, 2, outcome())


def test_budget_counts_what_is_running_and_stops_the_rest():
    target = flux_target(budget_core_hours=10 * 100 / 3600)  # ten realizations of 100 s
    allocator = Allocator(target, {0: 100.0, 1: 100.0}, {0: 2, 1: 2})
    for p in (0, 1):
        for r in range(2):
            allocator.record(p, r, outcome(flux=[1.0, 1.5][r], cost=100.0))
    handed = [allocator.allocate() for _ in range(6)]
    assert None not in handed and allocator.allocate() is None  # 4 spent + 6 committed
    assert not allocator.finished()  # the running ones may still come in cheaper
    for p, r in handed:
        allocator.record(p, r, outcome(flux=1.2, cost=100.0))
    assert allocator.finished()
    assert {allocator.reason(p) for p in (0, 1)} == {adaptive.BUDGET}
    assert allocator.spent() == pytest.approx(1000.0)


def test_the_kept_up_choice_is_the_pass_over_every_point():
    """choose() keeps scores and the committed cost point by point (a heap); every choice of
    a long random campaign with a budget must be the one a pass over all points makes."""
    rng = np.random.default_rng(3)
    target = Target(statistics=("mean_survival", "mass_flux"), relative_error=0.05,
                    budget_core_hours=40.0, max_realizations=30, min_realizations=2)
    costs = {p: float(c) for p, c in enumerate(rng.uniform(30, 300, 40))}
    alloc = Allocator(target, costs)
    in_flight = []

    def by_pass():
        committed = sum(s.spent() + s.in_flight * s.cost() for s in alloc.points.values())
        best, best_score = None, -math.inf
        for state in alloc.points.values():
            fits = committed + state.cost() <= target.budget_core_hours * 3600.0
            if alloc.eligible(state) and fits and alloc.score(state) > best_score:
                best, best_score = state.index, alloc.score(state)
        return best

    for step in range(3000):
        if in_flight and (rng.random() < 0.5 or len(in_flight) > 8):
            point, r = in_flight.pop(int(rng.integers(len(in_flight))))
            alloc.record(point, r, outcome(n_jams=int(rng.poisson(3)), flux=rng.normal(1, 0.1),
                                           cost=float(rng.uniform(20, 400))))
            continue
        assert alloc.committed() == pytest.approx(
            sum(s.spent() + s.in_flight * s.cost() for s in alloc.points.values()))
        expected = by_pass()
        chosen = alloc.allocate()
        assert (chosen[0] if chosen else None) == expected, step
        if chosen is None:
            if not in_flight:
                break
        else:
            in_flight.append(chosen)
    assert alloc.finished()


def test_the_stop_is_the_same_whatever_order_the_results_arrive_in():
    """Deterministic given the results: the stop reads prefixes of realization indices."""
    rng = np.random.default_rng(3)
    results = [(p, r, outcome(n_jams=int(rng.poisson(4)), flux=1 + 0.1 * rng.standard_normal(),
                              cost=float(rng.uniform(50, 100))))
               for p in range(3) for r in range(30)]
    target = Target(("mean_survival", "mass_flux"), 0.15, max_realizations=30,
                    min_realizations=5, min_jams=10)
    reasons = []
    for seed in range(4):
        order = list(np.random.default_rng(seed).permutation(len(results)))
        allocator = Allocator(target, {p: 60.0 for p in range(3)}, {p: 30 for p in range(3)})
        for k in order:
            allocator.record(*results[k])
        reasons.append([(allocator.reason(p), allocator.points[p].reason) for p in range(3)])
    assert all(r == reasons[0] for r in reasons)
    assert adaptive.replay(target, {p: 60.0 for p in range(3)}, {p: 30 for p in range(3)},
                           results[::-1]).points[1].reason == reasons[0][1][1]


def synthetic_draw(rates, flux_noise=0.1, seed=0):
    """Outcomes of a known truth: Poisson jams, normal flux, cost growing with the jams."""
    def draw(point, realization):
        rng = np.random.default_rng([seed, point, realization])
        n = int(rng.poisson(rates[point]))
        return outcome(n_jams=n, flux=1 + flux_noise * rng.standard_normal(),
                       cost=100.0 + 20.0 * n)
    return draw


@pytest.mark.parametrize("ranks", [1, 3])
def test_simulated_campaign_meets_the_target_with_any_number_of_ranks(ranks):
    rates = {0: 8.0, 1: 2.0, 2: 0.5}
    target = Target(("jam_probability", "mass_flux"), 0.1, max_realizations=2000,
                    min_realizations=5, min_jams=10)
    allocator = Allocator(target, {p: 100.0 for p in rates})
    pilot = [(p, r) for p in rates for r in range(5)]
    for p in rates:
        allocator.extend(p, 5)
    log = adaptive.simulate(allocator, synthetic_draw(rates), ranks, pilot)
    assert allocator.finished()
    assert all(allocator.reason(p) == adaptive.TARGET_MET for p in rates)
    finished = {(p, r) for _, p, r, _ in log}
    assert len(finished) == len(log)  # none twice
    for p, state in allocator.points.items():
        assert finished >= {(p, r) for r in range(state.allocated)}  # none lost
        assert allocator.errors(p)["jam_probability"] <= 0.1 * 1.2
    # Rare jams need more realizations: roughly in proportion to 1/rate.
    n = [allocator.points[p].allocated for p in rates]
    assert n[0] < n[1] < n[2] and n[2] > 5 * n[0]


# --- the store ------------------------------------------------------------------------------------
def test_added_tasks_survive_a_kill_through_the_history_log(tmp_path):
    from campaign.history import History

    grid = parse_grid(GRID.format(extra=""))
    history = History.from_tasks(grid.tasks())
    path = tmp_path / "history.json"
    history.save(path)
    extra = grid.task(1, 10)
    history.add(extra, 5.0)
    history.start(extra.task_id, 1)
    history.append(path)  # what the manager does before sending the task; then: kill -9
    rows, _ = History.load_rows(path)
    assert rows[extra.task_id]["realization"] == 10 and rows[extra.task_id]["point"] == 1
    assert rows[extra.task_id]["status"] == "running"
    counts = adaptive.handed_out(grid, rows, set())
    assert counts == {0: 10, 1: 11}
    # A task file whose row was lost is found too.
    assert adaptive.handed_out(grid, {}, {grid.task(0, 10).task_id,
                                          grid.task(0, 11).task_id})[0] == 12


def test_a_command_line_target_does_not_outlive_its_run(tmp_path):
    """A grid made adaptive only by options, then given its own realizations and rerun
    without them, is a fixed campaign: the stored target must not reach its gather, status
    and report (it made them fail: [target] with realizations is refused)."""
    from campaign.grid import load_grid
    from campaign.run import RunOptions, prepare
    from campaign.store import Store

    class OneRank:
        size = 1

        @staticmethod
        def library_version():
            return "none"

    path = tmp_path / "grid.toml"
    path.write_text(GRID.split("[target]")[0])
    store = Store(tmp_path / "out")
    overrides = TargetOverrides({"statistics": ["mass_flux"], "relative_error": 0.1,
                                 "max_realizations": 20})
    adaptive_grid = load_grid(path, overrides)
    assert adaptive_grid.adaptive
    prepare(adaptive_grid, store, RunOptions(path, target_overrides=overrides), OneRank())
    assert adaptive.load_campaign_grid(store).adaptive
    path.write_text(GRID.split("[target]")[0].replace("seed = 5", "seed = 5\nrealizations = 2"))
    prepare(load_grid(path), store, RunOptions(path), OneRank())
    assert not (store.root / adaptive.TARGET_FILE).exists()
    assert not adaptive.load_campaign_grid(store).adaptive
