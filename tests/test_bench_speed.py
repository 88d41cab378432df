"""The benchmark's bookkeeping: interleaved windows, the median ratio of pairs and its spread,
window sizing, and what is read from a LAMMPS log. No timing is checked (fake runners and a
stored log stand in for the codes), so these tests run without LAMMPS and without compiling."""

from __future__ import annotations

import math

import pytest

from bench import speed
from bench.lammps import parse_log


class FakeRunner:
    """A code whose window returns the next rate of ``rates`` and logs its call in ``calls``."""

    def __init__(self, name, rates, calls):
        self.name, self.rates, self.calls = name, list(rates), calls

    def __call__(self):
        self.calls.append(self.name)
        return {"grain_steps_per_second": self.rates.pop(0), "seconds": 2.0}


def test_interleave_alternates_the_codes_round_by_round():
    calls = []
    out = speed.interleave({"a": FakeRunner("a", [1, 2, 3], calls),
                            "b": FakeRunner("b", [4, 5, 6], calls),
                            "c": FakeRunner("c", [7, 8, 9], calls)}, 3)
    assert calls == ["a", "b", "c"] * 3
    assert [w["grain_steps_per_second"] for w in out["a"]] == [1, 2, 3]
    assert [w["grain_steps_per_second"] for w in out["c"]] == [7, 8, 9]
    with pytest.raises(ValueError, match="rounds"):
        speed.interleave({"a": FakeRunner("a", [], [])}, 0)


def test_median_ratio_of_pairs_and_its_spread():
    calls = []
    # A load burst during the 3rd pair slows both codes: its ratio is still fair; a burst on
    # one side only (pair 5, LAMMPS slowed) is one outlier among five, not the answer.
    ours = [20.0, 22.0, 10.0, 21.0, 20.0]
    lammps = [10.0, 10.0, 5.0, 10.5, 4.0]
    w = speed.interleave({"h": FakeRunner("h", ours, calls),
                          "l": FakeRunner("l", lammps, calls)}, 5)
    assert calls == ["h", "l"] * 5
    r = speed.pair_ratios(w["h"], w["l"])
    ratios = [2.0, 2.2, 2.0, 2.0, 5.0]
    assert [p["ratio"] for p in r["pairs"]] == pytest.approx(ratios)
    assert r["ratio"] == pytest.approx(2.0)  # the median, not the mean (2.64)
    assert r["ratio_min"] == pytest.approx(2.0) and r["ratio_max"] == pytest.approx(5.0)
    assert [(p["a"], p["b"]) for p in r["pairs"]] == list(zip(ours, lammps))


def test_even_number_of_pairs_takes_the_middle_mean():
    w = [{"grain_steps_per_second": v} for v in (1.0, 1.0, 1.0, 1.0)]
    d = [{"grain_steps_per_second": v} for v in (1.0, 0.5, 0.25, 0.2)]
    r = speed.pair_ratios(w, d)
    assert r["ratio"] == pytest.approx(3.0)  # (2 + 4) / 2
    with pytest.raises(ValueError):
        speed.pair_ratios(w, d[:3])


def test_window_is_long_enough_for_the_faster_code():
    # 8000 grains at 2e7 grain-steps/s: 2 s is 5000 steps; 10 % margin.
    steps = speed.window_steps(2e7, 8000, 2.0)
    assert steps == 5500
    assert steps * 8000 / 2e7 >= 2.0
    assert speed.window_steps(1.0, 0, 1.0) >= 1


def test_pairs_below_five_are_refused(capsys):
    with pytest.raises(SystemExit):
        speed.main(["--pairs", "3"])
    assert "--pairs must be >= 5 (a median of fewer interleaved pairs" in capsys.readouterr().err


def test_median_breakdown_over_windows():
    windows = [{"breakdown": {"Pair": {"seconds": 1, "percent": p}, "Neigh":
                              {"seconds": 1, "percent": 100 - p}}} for p in (50, 60, 70)]
    assert speed.median_breakdown(windows) == {"Neigh": 40.0, "Pair": 60.0}


# An excerpt of a real LAMMPS 2025.7.22 log (bench.lammps.run_lammps on a 400-grain pile): an
# untimed warm-up run ("post no": no breakdown) and the timed run.
LOG = """\
run 50 post no
Generated 0 of 1 mixed pair_coeff terms from geometric mixing rule
Per MPI rank memory allocation (min/avg/max) = 9.961 | 9.961 | 9.961 Mbytes
   Step          Temp          E_pair         E_mol          TotEng         Press          Volume
         0   0              0              0              0              0.24184961     0.041866001
        50   2.6180946e+16  0              0              0.00016916672  0.026150446    0.041866001
Loop time of 0.000513558 on 1 procs for 50 steps with 469 atoms

run 300
Generated 0 of 1 mixed pair_coeff terms from geometric mixing rule
Per MPI rank memory allocation (min/avg/max) = 9.961 | 9.961 | 9.961 Mbytes
   Step          Temp          E_pair         E_mol          TotEng         Press          Volume
        50   2.6180946e+16  0              0              0.00016916672  0.02584394     0.041866001
       350   2.6092016e+16  0              0              0.0001685921   0.0090219661   0.041866001
Loop time of 0.0108162 on 1 procs for 300 steps with 469 atoms

29.0% CPU use with 1 MPI tasks x 1 OpenMP threads

MPI task timing breakdown:
Section |  min time  |  avg time  |  max time  |%varavg| %total
---------------------------------------------------------------
Pair    | 0.00072537 | 0.00072537 | 0.00072537 |   0.0 |  6.71
Neigh   | 8.0993e-05 | 8.0993e-05 | 8.0993e-05 |   0.0 |  0.75
Comm    | 3.1197e-05 | 3.1197e-05 | 3.1197e-05 |   0.0 |  0.29
Output  | 1.4944e-05 | 1.4944e-05 | 1.4944e-05 |   0.0 |  0.14
Modify  | 0.0096638  | 0.0096638  | 0.0096638  |   0.0 | 89.35
Other   |            | 0.0002999  |            |       |  2.77

Nlocal:            469 ave         469 max         469 min
Histogram: 1 0 0 0 0 0 0 0 0 0
Nghost:              0 ave           0 max           0 min
Histogram: 1 0 0 0 0 0 0 0 0 0
Neighs:            531 ave         531 max         531 min
Histogram: 1 0 0 0 0 0 0 0 0 0

Total # of neighbors = 531
Ave neighs/atom = 1.1321962
Neighbor list builds = 3
Dangerous builds = 0
log none
"""


def test_log_parsing_reads_the_last_run():
    stats = parse_log(LOG)
    assert stats["lammps_loop_seconds"] == 0.0108162  # the timed run, not the warm-up
    assert stats["loop_steps"] == 300 and stats["loop_atoms"] == 469
    assert stats["neighbor_list_builds"] == 3 and stats["dangerous_builds"] == 0
    assert stats["neighbors_per_atom"] == 1.1321962
    b = stats["breakdown"]
    assert list(b) == ["Pair", "Neigh", "Comm", "Output", "Modify", "Other"]
    assert b["Pair"] == {"seconds": 0.00072537, "percent": 6.71}
    assert b["Modify"]["percent"] == 89.35
    assert b["Other"] == {"seconds": 0.0002999, "percent": 2.77}  # no min/max columns
    assert sum(v["percent"] for v in b.values()) == pytest.approx(100.0, abs=0.05)


def test_log_parsing_of_a_run_without_breakdown_or_loop():
    warmup_only = LOG.split("run 300")[0]
    stats = parse_log(warmup_only)
    assert stats["lammps_loop_seconds"] == 0.000513558 and stats["loop_steps"] == 50
    assert stats["breakdown"] == {}
    assert math.isnan(stats["neighbor_list_builds"])  # not printed after "post no"
    empty = parse_log("LAMMPS (22 Jul 2025)\n")
    assert math.isnan(empty["lammps_loop_seconds"]) and empty["breakdown"] == {}


def test_lammps_best_picks_by_median_not_by_a_lucky_window(monkeypatch):
    """Skin 0.25 d_s is steadily fastest; skin 0.1 d_s once hit a lull in the load. The scan
    picks 0.25, then the faster style at that skin, and reports both styles."""
    calls = []
    lucky = {"done": False}

    def fake_window(inputs, steps, warmup_steps, skin, accelerator):
        calls.append((round(skin / 0.006, 3), accelerator))
        rate = {0.1: 3.0, 0.25: 4.0}.get(round(skin / 0.006, 3), 2.0)
        if round(skin / 0.006, 3) == 0.1 and not lucky["done"]:
            lucky["done"] = True
            rate = 9.0
        if accelerator == "omp":
            rate *= 1.1
        return {"grain_steps_per_second": rate * 1e6, "neighbor_list_builds": 1.0,
                "neighbors_per_atom": 2.0}

    monkeypatch.setattr(speed, "lammps_window", fake_window)
    same = dict(normal_damping=1.0, wall_normal_damping=1.0, friction=0.8, wall_friction=0.8)
    best = speed.lammps_best(same, 0.006, 100, 10, skins=(0.1, 0.25, 0.4))
    assert best["skin_over_small_diameter"] == 0.25 and not best["skin_at_scan_edge"]
    assert best["accelerator"] == "omp"
    assert best["styles_grain_steps_per_second"] == pytest.approx({"none": 4e6, "omp": 4.4e6})
    # Three interleaved rounds of the skins, then of the styles at the chosen skin.
    assert calls[:9] == [(0.1, "none"), (0.25, "none"), (0.4, "none")] * 3
    assert calls[9:] == [(0.25, "none"), (0.25, "omp")] * 3
    # Walls with their own damping need the granular style, which has no OPENMP version.
    calls.clear()
    best = speed.lammps_best({**same, "wall_normal_damping": 2.0}, 0.006, 100, 10,
                             skins=(0.1, 0.25))
    assert best["accelerator"] == "none" and all(a == "none" for _, a in calls)
    assert best["skin_at_scan_edge"]
