"""The whole-discharge cross-check against LAMMPS (bench.crosscheck).

- Exit times recovered from LAMMPS's chunked runs: bracketed by the chunk boundaries (checked
  on hand-made listings, no LAMMPS needed) and exact for grains in free fall (LAMMPS run).
- The command refuses bad options before any work.
- End to end on a small hopper (slow): both codes discharge the same opened packings and agree
  on flux and empty time within the seed scatter; at an outlet that jams both detect the jam.

The LAMMPS tests are skipped when the ``lammps`` module (the ``bench`` extra) cannot be loaded.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench import crosscheck as cc
from kernel.scene import GRAVITY, Scene


def _lammps_or_skip():
    try:
        cc.import_lammps()
    except ImportError as err:
        pytest.skip(f"LAMMPS unavailable: {err}")


# --- exit-time recovery ---------------------------------------------------------------------

def test_exit_clock_brackets_a_bad_guess_by_the_chunk_boundaries():
    """A grain whose last-seen state predicts a crossing outside the chunk in which it vanished
    gets the bracket's edge; one listed below the line before LAMMPS dropped it gets an exit
    before that listing."""
    clock = cc.ExitClock(3, exit_y=-0.03)
    clock.observe(0.0, [0, 1, 2], [0.0, 0.0, -0.02], [50.0, 0.0, -1.0])
    # grain 0 was "flying up" at 50 m/s (a collision since then brought it down): gone by 0.01
    # grain 2 is listed below the line at 0.01 but only dropped later
    clock.observe(0.01, [1, 2], [-0.0005, -0.031], [-0.1, -1.0])
    assert clock.exit_time[0] == 0.01
    gone = clock.observe(0.02, [1], [-0.002], [-0.2])
    assert gone == 1
    # free fall from y = -0.02, v = -1 m/s reaches -0.03 after 9.6 ms, inside [0, 0.01]
    fall = (-1.0 + math.sqrt(1.0 + 2 * GRAVITY * 0.01)) / GRAVITY
    assert clock.exit_time[2] == pytest.approx(fall, rel=1e-12)
    assert np.isnan(clock.exit_time[1])
    with pytest.raises(ValueError, match="reappeared"):
        clock.observe(0.03, [0, 1], [0.0, 0.0], [0.0, 0.0])


def test_exit_clock_refuses_grains_below_the_line_at_the_start():
    with pytest.raises(ValueError, match="below the exit line"):
        cc.ExitClock(1, exit_y=-0.03).observe(0.0, [0], [-0.04], [0.0])


def test_lammps_exit_times_of_free_falling_grains_match_the_analytic_fall():
    """30 grains side by side (1 cm apart, none touching) fall from rest or with a vertical
    velocity through the exit line; entry into the monitor region every 20 ms keeps it
    occupied more often than t_check, so the run ends empty. Each recovered exit time is within
    one chunk of the analytic fall y0 + v0 t - g t²/2 = exit_y (the guarantee), and in fact
    within 1 µs (free fall is what the recovery assumes; velocity Verlet is exact for it)."""
    _lammps_or_skip()
    scene = Scene(n_grains=30, hopper_width=0.43, outlet_width=0.40, max_time=1.0)
    n = 30
    exit_y = -scene.exit_depth
    rng = np.random.default_rng(3)
    entry = 0.02 * np.arange(n)
    v0 = rng.choice([0.0, 0.3, -0.4], n)
    y0 = 0.5 * GRAVITY * entry**2 - v0 * entry + 0.002  # reaches y = 0.002 at t = entry
    x0 = -0.15 + 0.01 * np.arange(n)
    diameter = np.where(np.arange(n) % 2, scene.small_diameter, scene.large_diameter)
    state = {"position": np.column_stack([x0, y0]),
             "velocity": np.column_stack([np.zeros(n), v0]),
             "angular_velocity": np.zeros(n), "diameter": diameter,
             "wall_position": np.array([[0.0, 2.0]]),  # one wall particle, far above
             "arch_height": 1.0}
    analytic = (v0 + np.sqrt(v0**2 + 2 * GRAVITY * (y0 - exit_y))) / GRAVITY
    chunk = 0.01
    d, info = cc.discharge_lammps(state, scene, chunk=chunk)
    assert d.status == "empty"
    assert np.all(np.abs(d.exit_time - analytic) <= info["chunk"])
    assert np.max(np.abs(d.exit_time - analytic)) < 1e-6
    assert cc.empty_time(d) == pytest.approx(analytic.max(), abs=1e-6)


# --- command line -----------------------------------------------------------------------------

@pytest.mark.parametrize("argv, needle", [
    (["--seeds", "0"], "--seeds"),
    (["--chunk", "0.02"], "--chunk"),
    (["--set", "shaking=true"], "shaking"),
    (["--set", "jam_detection=false"], "jam_detection"),
    (["--set", "outlet_widht=0.03"], "outlet_widht"),
    (["--outlet-width", "0.03,abc"], "--outlet-width"),
    (["--set", "outlet_width=0.03", "--outlet-width", "0.04"], "outlet_width"),
    (["--n-grains", "0"], "n_grains"),
    (["--first-seed", "-1"], "--first-seed"),
    (["--pair-style", "gran/hooke/history", "--set", "wall_friction=0.5"], "granular"),
])
def test_bad_options_exit_2_naming_the_option(argv, needle, capsys):
    assert cc.main(argv) == 2
    assert needle in capsys.readouterr().err


def test_campaign_crosscheck_hands_its_arguments_to_bench_crosscheck(capsys):
    from campaign.cli import main

    assert main(["crosscheck", "--seeds", "0"]) == 2
    assert "--seeds must be at least 1" in capsys.readouterr().err


def test_options_build_one_scene_per_outlet_and_angle():
    a = cc.parser().parse_args(["--outlet-width", "0.03,0.04", "--outlet-width", "0.05",
                                "--wall-angle", "45", "--n-grains", "500", "--max-time", "7",
                                "--set", "wall_friction=0.5", "--set", "integrator=verlet"])
    scenes = cc.build_scenes(a)
    assert [(s.outlet_width, s.wall_angle) for s in scenes] == [(0.03, 45.0), (0.04, 45.0),
                                                                 (0.05, 45.0)]
    s = scenes[0]
    assert (s.n_grains, s.max_time, s.wall_friction, s.integrator) == (500, 7.0, 0.5, "verlet")
    assert s.jam_detection and not s.shaking


def test_relative_difference_propagates_both_standard_errors():
    ours = {"mean": 2.0, "std": 0.2, "n": 4}
    theirs = {"mean": 2.2, "std": 0.4, "n": 4}
    rel = cc.relative_difference(theirs, ours)
    assert rel["value"] == pytest.approx(0.1)
    se = 1.1 * math.sqrt((0.2 / 2.2) ** 2 + (0.1 / 2.0) ** 2)
    assert rel["standard_error"] == pytest.approx(se)


# --- end to end -------------------------------------------------------------------------------

# The small scene of the end-to-end tests, with every parameter that the calibration of issue 9
# may move pinned at the values its seed scatter was measured with (commit 2b493db defaults).
PINNED = dict(wall_particle_diameter=0.0077, wall_particle_spacing=1.0, exit_depth=0.03,
              restitution=0.5, friction=0.8, wall_restitution=0.5, wall_friction=0.8,
              tangential_stiffness_ratio=0.8, collision_time=8.0e-4, steps_per_collision=50.0,
              integrator="gear4", rim_length=0.0)
SMALL = Scene(n_grains=400, hopper_width=0.12, outlet_width=0.045, wall_angle=60.0,
              jam_detection=True, shaking=False, **PINNED)

# Seed scatter of SMALL, measured over seeds 1-10 (each seed one packing run by both codes):
#   python -m bench.crosscheck --n-grains 400 --set hopper_width=0.12 --seeds 10
# steady flux 0.0535 ± 0.0021 kg/s (ours), 0.0533 ± 0.0017 (LAMMPS): s.d. 3.9 % and 3.2 %;
# empty time 0.966 ± 0.025 s and 0.981 ± 0.025 s: s.d. 2.6 % each; N(t) s.d. at most 12 grains.
# Over the 10 seeds LAMMPS/ours − 1 = −0.5 % ± 1.6 % (flux), +1.5 % ± 1.2 % (empty time).
FLUX_SD = {"hopperflow": 0.039, "lammps": 0.032}
EMPTY_SD = {"hopperflow": 0.026, "lammps": 0.026}
GRAINS_SD = 12.0


@pytest.mark.slow
def test_small_hopper_discharges_agree_with_lammps_within_the_seed_scatter():
    """Two seeds of a 400-grain, 12 cm wide hopper (D = 4.5 cm, θ = 60°), each discharged from
    the same opened packing by both codes, agree on flux, empty time and N(t).

    Tolerance: the difference of two 2-seed means has a standard deviation of
    √(σ_ours²/2 + σ_LAMMPS²/2) from the seed scatter measured above (σ = 3.9 % and 3.2 % for the
    flux, 2.6 % for the empty time, 12 grains for N(t)): 3.6 %, 2.6 % and 12 grains; the test
    allows three of them (11 %, 7.8 %, 36 grains), so it fails for a real difference of that size
    and not for chaos. (Seeds 1 and 2 give −3.2 % and +0.3 %.)
    """
    _lammps_or_skip()
    result = cc.crosscheck(SMALL, [1, 2])
    summary = result["summary"]
    for r in result["seeds"]:
        assert r["measures"]["hopperflow"]["status"] == "empty"
        assert r["measures"]["lammps"]["status"] == "empty"
        assert r["lammps"]["pair_style"] == "gran/hooke/history"
    flux_tol = 3 * math.sqrt(sum(sd**2 / 2 for sd in FLUX_SD.values()))      # 11 %
    empty_tol = 3 * math.sqrt(sum(sd**2 / 2 for sd in EMPTY_SD.values()))    # 7.8 %
    flux = summary["mass_flux"]
    assert flux["hopperflow"]["n"] == flux["lammps"]["n"] == 2
    assert abs(flux["relative_difference"]["value"]) < flux_tol
    empty = summary["empty_time"]
    assert empty["hopperflow"]["n"] == empty["lammps"]["n"] == 2
    assert abs(empty["relative_difference"]["value"]) < empty_tol
    grains = summary["grains_left"]
    assert grains["hopperflow"]["mean"][0] == grains["lammps"]["mean"][0] == 400
    assert grains["max_abs_mean_difference"] < 3 * GRAINS_SD
    # The estimator is the realization's own: our side's flux is what the run reported.
    ours = result["seeds"][0]["discharges"]["hopperflow"]
    assert cc.empty_time(ours) == pytest.approx(ours.end_time)


@pytest.mark.slow
def test_both_codes_detect_the_early_jam_of_a_narrow_outlet():
    """At D = 2 cm (2.6 d_l) seeds 2 and 3 of a 300-grain hopper jam within 0.07 s of the
    opening, before the trajectories of the two codes have had time to part: LAMMPS, watched by
    our monitor's rule (no grain below the outlet for t_check), stops at a jam too, with the
    grains left in it, and its jam begins at the same time as ours (measured 0.0585 and 0.0584 s,
    0.0664 and 0.0666 s; allowed: 0.01 s, a sixth of t_check). Whether that first arch forms
    hangs on round-off: with the default 5 mm shake amplitude, which widens the cell grid's
    margin and so changes the order of the force sums, ours misses it in seed 2 and jams at
    0.57 s while LAMMPS still jams at 0.058 s; the scene keeps the 2.5 mm margin of the runs
    quoted (shaking is off on both sides, so the amplitude acts on nothing else)."""
    _lammps_or_skip()
    scene = SMALL.replace(n_grains=300, outlet_width=0.02, max_time=5.0, shake_amplitude=0.0025)
    result = cc.crosscheck(scene, [2, 3])
    for r in result["seeds"]:
        ours, theirs = r["discharges"]["hopperflow"], r["discharges"]["lammps"]
        assert ours.status == theirs.status == "jammed"
        assert theirs.detection_time == pytest.approx(theirs.jam_time + scene.check_time)
        assert theirs.end_time == theirs.detection_time
        assert abs(theirs.jam_time - ours.jam_time) < 0.01
        left = r["measures"]["lammps"]["grains_left_at_end"]
        assert 250 < left < 300
        assert not np.any(theirs.exit_time > theirs.detection_time)
