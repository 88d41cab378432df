"""bench.adaptive: the harness behind the coverage figures and the adaptive/uniform ratio."""

from __future__ import annotations

import pytest

from bench import adaptive as bench
from campaign.adaptive import Outcome, Target


def test_best_uniform_is_the_largest_first_prefix_meeting_the_target():
    target = Target(("mean_survival",), 0.5, max_realizations=100, min_realizations=2,
                    min_jams=4)
    # 1/sqrt(n) <= 0.5 needs 4 jams: point 0 has them after 2 realizations, point 1 after 4.
    draws = {0: [Outcome(n_jams=2, grains_discharged=10, core_seconds=1.0)] * 6,
             1: [Outcome(n_jams=1, grains_discharged=10, core_seconds=1.0)] * 6}
    assert bench.best_uniform(target, draws) == 4
    with pytest.raises(RuntimeError, match="raise --cap"):
        bench.best_uniform(target, {0: draws[1][:3]})


def test_coverage_harness_runs_every_design_on_the_real_allocator():
    result = bench.coverage(replicates=1, cap=300, ranks=2, seed=1, truth_realizations=50)
    rows = {(r["statistic"], r["design"]): r for r in result["rows"]}
    assert len(rows) == 4 * len(bench.DESIGNS) * 2
    for (statistic, design), row in rows.items():
        assert 0 <= row["coverage_percent"] <= 100
        assert row["intervals"] == len(bench.COVERAGE_GRID["outlet_widths"])
        minimum = bench.DESIGNS[design.split()[0]]["min_realizations"]
        assert row["realizations"] >= minimum - 0.5
    # The fixed design has the sequential one's mean size per point.
    assert rows[("empty_time", "min30 fixed")]["realizations"] == pytest.approx(
        rows[("empty_time", "min30 sequential")]["realizations"], abs=0.5)


def test_cli_refuses_bad_numbers(capsys):
    with pytest.raises(SystemExit) as info:
        bench.main(["ratio", "--relative-error", "2"])
    assert info.value.code == 2 and "--relative-error" in capsys.readouterr().err
