"""The engine on small hoppers: neighbour search against O(N²), conservation, determinism,
checkpoints, and every way a run can end."""

import math
import platform
import re

import numpy as np
import pytest
from numba import njit

from kernel import KernelError, Realization, Scene, SceneError
from kernel import layout as L
from bench.speed import copy_state
from kernel import engine
from kernel.engine import advance
from kernel.forces import compute_forces
from kernel.system import System
from naive import naive_forces

SMALL = dict(n_grains=150, hopper_width=0.08, outlet_width=0.025, wall_angle=45.0,
             max_time=20.0, rim_length=0.0)
"""A small hopper whose walls are all alike (no rim of their own): the naive reference forces
use μ_w for every wall particle, and its 2.1 cm variant jams within a few seconds (the
default frictionless rim makes jams there rare)."""


def _flowing(scene, seed=3, t=0.05):
    """A realization ``t`` s after opening: early enough that the packing is dense in every
    trajectory (a jam and its shake, which can come from 0.15 s on, throw the grains apart)."""
    run = Realization(scene, seed)
    while run.phase == "settling":
        run.advance(1.0)
    run.advance(t)
    return run


@pytest.mark.parametrize("model", ["static", "kinetic"])
def test_cell_list_forces_equal_naive_all_pairs(model):
    """Mid-discharge, with springs loaded: the listed forces equal an O(N²) search's to
    round-off, and every overlapping pair is in the lists."""
    run = _flowing(Scene(**SMALL, friction_model=model))
    st = run.state
    reference = copy_state(st)
    expected_force, expected_torque, n_contacts = naive_forces(reference)
    g, p, w, sc, _, _, prm, iprm, fs, ist = st.tuples()
    compute_forces(g, p, w, sc, prm, iprm, fs, ist)
    n = int(ist[L.S_N])
    scale = np.abs(expected_force).max()
    assert n_contacts > n // 2  # plenty of contacts to compare
    np.testing.assert_allclose(st["force"][:n], expected_force, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(st["torque"][:n], expected_torque, rtol=0,
                               atol=1e-12 * scale * 0.01)


@pytest.mark.parametrize("walls", ["still", "shaken"])
def test_lists_rebuilt_when_needed_give_the_forces_of_lists_rebuilt_every_step(walls):
    """The rebuild test (the displacement box's diagonal, the walls' displacement counted in,
    against the skin) never lets a contact go unlisted: 400 steps of discharge in one call (the
    fused corrector-predictor path production runs) with lists rebuilt only when it says so
    follow the trajectory of lists rebuilt every step to round-off (a missed contact would show
    at the micrometre level), while rebuilding several times less often. "shaken" starts a
    shake, so the walls move by more than the skin during the 400 steps (a shake of 12 ms, so
    that the smooth profile's displacement reaches its amplitude within them)."""
    shake = {"shake_period": 0.012} if walls == "shaken" else {}
    run = _flowing(Scene(**SMALL, **shake))
    st = run.state
    if walls == "shaken":
        st["ist"][L.S_PHASE] = L.SHAKING
        st["fs"][L.F_SHAKE_START] = st["ist"][L.S_STEP] * run.scene.time_step
    lazy, eager = copy_state(st), copy_state(st)
    start = int(lazy["ist"][L.S_STEP])
    r0 = int(lazy["ist"][L.S_REBUILDS])
    advance(*lazy.tuples(), start + 400)
    for step in range(start + 1, start + 401):
        eager["ist"][L.S_NEED_REBUILD] = 1
        advance(*eager.tuples(), step)
    assert int(lazy["ist"][L.S_STEP]) == int(eager["ist"][L.S_STEP]) == start + 400
    lazy_rebuilds = int(lazy["ist"][L.S_REBUILDS]) - r0
    assert int(eager["ist"][L.S_REBUILDS]) - r0 == 400
    assert 2 <= lazy_rebuilds <= 100
    if walls == "shaken":
        wall_travel = abs(lazy["fs"][L.F_DISP_Y])
        assert wall_travel > run.scene.neighbour_skin * run.scene.small_diameter

    def by_id(st):
        n = int(st["ist"][L.S_N])
        alive = st["alive"][:n].astype(bool)
        ids = st["grain_id"][:n][alive]
        return dict(zip(ids.tolist(), st["x"][:n, 0][alive]))

    a, b = by_id(lazy), by_id(eager)
    assert a.keys() == b.keys()
    drift = max(np.abs(a[k] - b[k]).max() for k in a)
    assert drift < 1e-9


def test_a_shaken_wall_is_listed_before_it_reaches_a_grain_at_rest():
    """The walls' displacement is part of the rebuild test: a grain at rest, a skin and a half
    from a wall particle (not listed), with no gravity; the wall is shaken horizontally
    (2.5 mm, more than the gap) and must strike it. The grain moves, as in a run whose lists
    are rebuilt every step; leaving the walls' displacement out of the test misses the contact.
    """
    scene = Scene(friction=0.0, wall_friction=0.0, shake_direction="horizontal")
    skin = scene.neighbour_skin * scene.small_diameter
    gap = 1.5 * skin
    r_w = 0.5 * scene.wall_particle_diameter
    d = scene.large_diameter
    runs = []
    for eager in (False, True):
        system = System(scene, [[r_w + 0.5 * d + gap, 0.0]], [0.0, 0.0], d,
                        wall_position=[[0.0, 0.0]], gravity=0.0)
        st = system.state
        st["iprm"][L.I_LID] = 0          # walls move only without the lid ...
        st["prm"][L.P_EXIT_Y] = -np.inf  # ... and nothing leaves
        st["ist"][L.S_PHASE] = L.SHAKING
        st["fs"][L.F_SHAKE_START] = 0.0
        steps = int(0.5 * scene.shake_period / scene.time_step)
        if eager:
            for step in range(1, steps + 1):
                st["ist"][L.S_NEED_REBUILD] = 1
                advance(*st.tuples(), step)
        else:
            advance(*st.tuples(), steps)
        runs.append(st["x"][0, 1, 0] / scene.time_step)
    lazy_vx, eager_vx = runs
    assert eager_vx > 0.01  # the wall struck the grain (m/s)
    assert lazy_vx == pytest.approx(eager_vx, rel=1e-9)


def test_elastic_frictionless_gas_conserves_energy():
    """e = 1, μ = 0: 64 grains bouncing in a closed box of wall particles without gravity.
    Over 0.4 s (~1,900 collisions) kinetic plus elastic energy stays within 0.1 % of its start
    for both integrators (measured: 4.6e-4 Verlet, 2.8e-4 Gear)."""
    rng = np.random.default_rng(5)
    d_l = Scene().large_diameter
    side = 0.12
    edge = np.arange(-0.5 * side, 0.5 * side + 1e-9, d_l)
    walls = np.vstack([np.column_stack([edge, np.full_like(edge, y)]) for y in (-0.5 * side,
                                                                            0.5 * side)]
                      + [np.column_stack([np.full_like(edge, x), edge]) for x in (-0.5 * side,
                                                                              0.5 * side)])
    grid = np.linspace(-0.4 * side, 0.4 * side, 8)
    pos = np.array([(a, b) for a in grid for b in grid])
    vel = rng.normal(0, 0.3, size=pos.shape)
    diam = np.where(rng.random(len(pos)) < 0.62, Scene().small_diameter, d_l)
    drifts = {}
    for integrator in ("verlet", "gear4"):
        scene = Scene(restitution=1.0, wall_restitution=1.0, friction=0.0, wall_friction=0.0,
                      integrator=integrator)
        system = System(scene, pos, vel, diam, wall_position=walls, gravity=0.0)
        e0 = system.kinetic_energy() + system.potential_energy()
        history = []
        for _ in range(20):
            system.step(int(0.02 / scene.time_step))
            energy = system.kinetic_energy() + system.potential_energy()
            history.append(energy / e0 - 1)
        drifts[integrator] = np.abs(history).max()
    assert drifts["verlet"] < 1e-3, drifts
    assert drifts["gear4"] < 1e-3, drifts


def test_repeat_is_bit_identical_and_seeds_differ(tmp_path):
    scene = Scene(**SMALL)
    a = Realization(scene, 11, packing_cache=tmp_path).run(0.5)
    b = Realization(scene, 11, packing_cache=tmp_path).run(0.5)  # packing from the cache
    c = Realization(scene, 11, packing_cache=False).run(0.5)  # settled afresh
    d = Realization(scene, 12, packing_cache=tmp_path).run(0.5)
    for other in (b, c):
        np.testing.assert_array_equal(a.exit_time, other.exit_time)
        np.testing.assert_array_equal(a.jam_time, other.jam_time)
        np.testing.assert_array_equal(a.grains_remaining, other.grains_remaining)
        assert a.status == other.status and a.end_time == other.end_time
    assert not np.array_equal(a.grain_diameter, d.grain_diameter)
    # The settling's cost is the packing's, wherever it was settled: recorded with it in the
    # cache and carried by every run that uses it.
    assert not a.packing_from_cache and b.packing_from_cache and not c.packing_from_cache
    assert a.settle_grain_steps == b.settle_grain_steps == c.settle_grain_steps
    steps = round(a.settle_time / scene.time_step)
    assert a.settle_grain_steps == steps * scene.n_grains  # nothing leaves while settling
    assert a.settle_time == b.settle_time > 0
    assert a.settle_wall_time > 0 and b.settle_wall_time == 0.0
    assert b.packing_settle_wall_time == a.packing_settle_wall_time == a.settle_wall_time
    assert c.packing_settle_wall_time == c.settle_wall_time > 0


def test_the_run_loop_loads_from_the_numba_cache_in_a_fresh_process():
    """STYLE.md measured kernels built as closures recompiling in every process. The run loop
    is a closure over one boolean, which Numba caches keyed by its value: a fresh process must
    load it from the on-disk cache, not compile it again (seconds on every worker's start)."""
    import subprocess
    import sys

    Realization(Scene(**SMALL), 1, packing_cache=False).advance(0.001)  # cached by now
    probe = ("from kernel import Realization, Scene, engine;"
             f"Realization(Scene(**{SMALL!r}), 1, packing_cache=False).advance(0.001);"
             "s = engine._steps_gear.stats;"
             "print(sum(s.cache_hits.values()), sum(s.cache_misses.values()))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True).stdout.split()
    assert (int(out[0]), int(out[1])) == (1, 0), out


# A value other than the default's for each parameter that acts only after the opening (the
# restitutions above the settling's own 0.5, which is what settling uses).
AFTER_OPENING = {"max_time": 3.0, "jam_detection": False, "shaking": False, "shake_period": 0.08,
                 "shake_direction": "horizontal", "shake_profile": "sine", "max_shakes": 3,
                 "shake_stalls": True, "sample_interval": 0.02, "fields": True,
                 "field_window": 0.02, "field_cell_size": 0.02, "restitution": 0.8,
                 "wall_restitution": 0.8, "recirculate": True, "target_jams": 2,
                 "target_grains": 100, "jam_check_time": 0.1}


def test_what_acts_after_the_opening_leaves_the_packing_alone():
    """The packing cache reuses one settled packing for every scene that differs only in
    kernel.packing.POST_OPENING: settled afresh, each of those scenes must give the same bits
    (a parameter wrongly listed would hand out packings its scene would not have settled)."""
    from kernel.packing import POST_OPENING, packing_key

    assert set(AFTER_OPENING) == POST_OPENING  # a new entry needs its check here
    base = Scene(**SMALL)

    def settled(scene):
        run = Realization(scene, 4, packing_cache=False)
        run.settle()
        return {k: run.state[k].copy() for k in ("x", "phi", "radius", "grain_id")}

    reference = settled(base)
    for name, value in AFTER_OPENING.items():
        scene = base.replace(**{name: value})
        assert packing_key(scene, 4) == packing_key(base, 4), name
        for key, array in settled(scene).items():
            np.testing.assert_array_equal(array, reference[key], err_msg=f"{name}: {key}")
    # And one that does change the packing changes the key.
    assert packing_key(base.replace(shake_amplitude=0.01), 4) != packing_key(base, 4)


def test_checkpoint_continues_bit_identically(tmp_path):
    scene = Scene(**SMALL)
    straight = Realization(scene, 21, packing_cache=False)
    straight_result = straight.run(0.37)
    run = Realization(scene, 21, packing_cache=False)
    run.advance(0.05)  # a checkpoint while settling
    run.save_checkpoint(tmp_path / "a.h5")
    run = Realization.load_checkpoint(tmp_path / "a.h5")
    while run.phase == "settling":
        run.advance(1.0)
    run.advance(0.41)  # and one while flowing
    run.save_checkpoint(tmp_path / "b.h5")
    del run
    resumed = Realization.load_checkpoint(tmp_path / "b.h5").run(0.23)
    for field in ("exit_time", "jam_time", "detection_time", "survival_time", "shakes",
                  "grains_remaining", "shake_start"):
        np.testing.assert_array_equal(getattr(straight_result, field), getattr(resumed, field))
    assert resumed.status == straight_result.status
    assert resumed.final_flow_time == straight_result.final_flow_time
    assert resumed.grain_steps == straight_result.grain_steps
    assert resumed.settle_grain_steps == straight_result.settle_grain_steps > 0
    assert resumed.settle_time == straight_result.settle_time


@pytest.fixture(scope="module")
def jamming_run():
    scene = Scene(**{**SMALL, "outlet_width": 0.021})
    return scene, Realization(scene, 4).run(0.5)


def test_the_jam_check_time_is_the_monitors_wait():
    """jam_check_time sets how long the region stays without a falling grain before a jam is
    detected (the default t_check = 2 sqrt(d_l/g) = 0.056 s here)."""
    scene = Scene(**{**SMALL, "outlet_width": 0.021, "jam_check_time": 0.1, "shaking": False})
    assert scene.check_time == 0.1 != Scene(**SMALL).check_time
    r = Realization(scene, 4).run(0.5)
    assert r.status == "jammed" and r.n_jams == 1
    assert r.detection_time[0] - r.jam_time[0] == pytest.approx(0.1, abs=2 * scene.time_step)


def test_small_hopper_jams_resumes_after_shakes_and_empties(jamming_run):
    scene, r = jamming_run
    assert r.status == "empty"
    assert r.n_jams >= 1
    assert (r.shakes >= 1).all()
    assert len(r.shake_start) == r.shakes.sum()
    assert (r.survival_time > 0).all()
    np.testing.assert_allclose(r.detection_time - r.jam_time, scene.check_time,
                               atol=2 * scene.time_step)
    assert np.isfinite(r.exit_time).all()
    assert r.empty_time == pytest.approx(r.end_time - r.shaking_time)
    assert r.shaking_time == pytest.approx(len(r.shake_start) * scene.shake_period,
                                           abs=len(r.shake_start) * 2 * scene.time_step)
    # N(t) starts full, never grows, ends empty.
    assert r.grains_remaining[0] == scene.n_grains
    assert (np.diff(r.grains_remaining) <= 0).all()
    assert 0.6 < r.packing_fraction < 0.9
    assert r.mass_flux > 0 and r.max_overlap_fraction < 0.05
    # The jams interrupt the flow: flowing time = survival times + censored last interval.
    flowing = r.survival_time.sum() + r.final_flow_time
    assert flowing < r.end_time - r.shaking_time


def test_flat_silo_stalls_with_remnants():
    """θ = 0 leaves grains on the floor at their angle of repose: status "stalled"."""
    r = Realization(Scene(**{**SMALL, "wall_angle": 0.0, "outlet_width": 0.03}), 2).run(0.5)
    assert r.status == "stalled"
    assert 0 < r.grains_remaining[-1] < 150
    assert r.final_flow_time > 0


def test_outlet_narrower_than_a_grain_is_unjammable():
    r = Realization(Scene(**{**SMALL, "outlet_width": 0.005, "max_shakes": 3}), 2).run(0.5)
    assert r.status == "unjammable"
    assert r.n_jams == 1 and r.shakes[0] == 3
    assert np.isnan(r.empty_time) and r.final_flow_time == 0.0


def test_without_shaking_the_first_jam_ends_the_run(jamming_run):
    scene, shaken = jamming_run
    r = Realization(scene.replace(shaking=False), 4).run(0.5)
    assert r.status == "jammed" and r.n_jams == 1
    assert r.jam_time[0] == shaken.jam_time[0]


def test_time_limit_censors_the_last_interval():
    r = Realization(Scene(**{**SMALL, "max_time": 0.2}), 2).run(0.5)
    assert r.status == "time_limit"
    assert r.end_time == pytest.approx(0.2)
    if r.n_jams == 0:
        assert r.final_flow_time == pytest.approx(0.2)


def test_settling_stall_rule():
    from kernel.realization import SETTLE_STALL_CHECKS as W, settling_stalled

    falling = list(0.1 * 0.95 ** np.arange(3 * W))
    assert not settling_stalled(falling)  # new lows all the time
    assert not settling_stalled(falling[:W])  # too short to judge
    # A burst of rearrangement (speeds up for a while) followed by a new low is progress.
    burst = falling[:W] + [0.05] * (W - 1) + [0.8 * min(falling[:W])]
    assert not settling_stalled(burst)
    # Jitter at a floor: no new low (by 10 %) over a whole window.
    floor = min(falling[:W])
    jitter = falling[:W] + list(floor * (1.0 + 0.5 * np.abs(np.sin(np.arange(W)))))
    assert settling_stalled(jitter)
    assert settling_stalled(jitter[:-1] + [0.95 * floor])  # 5 % lower is not progress
    assert not settling_stalled(jitter[:-1] + [0.85 * floor])


def test_stalled_settling_stops_early_with_the_cause_and_fix(monkeypatch):
    import kernel.realization as R

    # A jitter the physics would take seconds to show: the rule fires at its first check.
    monkeypatch.setattr(R, "settling_stalled", lambda speeds: len(speeds) > R.SETTLE_STALL_CHECKS)
    run = Realization(Scene(**SMALL, settle_speed=1e-12), 2, packing_cache=False)
    with pytest.raises(KernelError) as info:
        run.settle()
    assert info.value.cause == "settling"
    text = str(info.value)
    assert "jitters instead of coming to rest" in text and "settle_speed = 1e-12" in text
    assert "fix:" in text and "steps_per_collision" in text and "outlet_width=0.025" in text
    # Stopped well before max_settle_time, its cost so far counted.
    assert run.settle_time < 2.0 < run.scene.max_settle_time
    assert run.settle_grain_steps == round(run.settle_time / run.scene.time_step) * 150
    assert run.settle_wall_time > 0


def test_unstable_overlap_raises_a_clear_error():
    run = Realization(Scene(**{**SMALL, "overlap_limit": 1e-4}), 2, packing_cache=False)
    with pytest.raises(KernelError) as info:
        run.run(0.5)
    assert info.value.cause == "overlap"
    assert "outlet_width=0.025" in str(info.value) and "fix:" in str(info.value)


def test_fields_are_accumulated_only_when_asked(jamming_run):
    scene, plain = jamming_run
    assert plain.fields is None
    r = Realization(scene.replace(fields=True, max_time=0.4), 4).run(0.5)
    f = r.fields
    ny, nx = f["speed_mean"].shape
    assert len(f["x_edges"]) == nx + 1 and len(f["y_edges"]) == ny + 1
    seen = f["window_count"] > 0
    assert seen.sum() > 10
    assert np.isfinite(f["speed_mean"][seen]).all() and np.isnan(f["speed_mean"][~seen]).all()
    assert (f["speed_mean"][seen] >= 0).all() and (f["pressure_mean"][seen] >= 0).all()
    # Grains accelerate towards the outlet: the fastest cell is near it, below y = 3 cm.
    iy, ix = np.unravel_index(np.nanargmax(f["speed_mean"]), f["speed_mean"].shape)
    assert f["y_edges"][iy] < 0.03 and abs(f["x_edges"][ix]) < 0.03
    # Deep in the packing the grains carry more than their own weight.
    assert np.nanmax(f["pressure_mean"]) > 1.0


@pytest.mark.parametrize("key,value,allowed", [
    ("restitution", 0.0, "(0, 1]"), ("restitution", 1.5, "(0, 1]"), ("friction", -0.1, ">= 0"),
    ("outlet_width", 0.0, "> 0"), ("wall_angle", 90.0, "[0, 90)"), ("n_grains", 0, "at least 1"),
    ("steps_per_collision", 3.0, "steps_per_collision ≥"), ("integrator", "rk4", "'gear4'"),
    ("friction_model", "sticky", "'static'"), ("rim_friction", -0.5, ">= 0"),
    ("rim_length", -0.01, ">= 0"), ("rim_particle_spacing", 0.0, "> 0"),
    ("rim_angle", 0.0, "(0, 90]"), ("rim_angle", 91.0, "(0, 90]"),
])
def test_invalid_scene_is_refused_naming_the_key(key, value, allowed):
    with pytest.raises(SceneError) as info:
        Scene(**{key: value})
    assert info.value.key == key and key in str(info.value) and allowed in str(info.value)


def test_unknown_and_mistyped_keys_are_refused():
    with pytest.raises(SceneError, match="did you mean 'outlet_width'"):
        Scene.from_dict({"outlet_widht": 0.03})
    with pytest.raises(SceneError, match="'n_grains': must be a whole number"):
        Scene.from_dict({"n_grains": 10.5})
    with pytest.raises(SceneError, match="'fields': must be true or false"):
        Scene.from_dict({"fields": "yes"})


def test_hertz_collision_time_is_reported():
    # The MODEL's formula with the large grain's mass gives 8.9e-4 s; the published 8.0e-4 s
    # is the default collision_time.
    assert Scene().hertz_collision_time == pytest.approx(8.91e-4, rel=0.01)
    assert Scene().collision_time == 8.0e-4


@pytest.mark.parametrize("profile", ["smooth", "sine"])
def test_shake_profile_displacement_and_velocity(profile):
    """One shake of period T and amplitude A: the smooth profile is A sin²(π s/T), at rest and
    in place at both ends (velocity A (π/T) sin(2π s/T)); the sine profile A sin(2π s/T)
    starts and ends at its peak speed 2πA/T, the kick the smooth one removes."""
    from kernel.walls import wall_motion

    scene = Scene(shake_profile=profile)
    st = System(scene, [[0.0, 0.1]], [0.0, 0.0], scene.large_diameter,
                wall_position=[[0.0, 0.0]]).state
    prm, iprm, fs, ist = st["prm"], st["iprm"], st["fs"], st["ist"]
    iprm[L.I_LID] = 0
    ist[L.S_PHASE] = L.SHAKING
    fs[L.F_SHAKE_START] = 0.0
    a, period = scene.shake_amplitude, scene.shake_period
    for s in (0.0, 0.25 * period, 0.5 * period, 0.75 * period, period):
        wall_motion(prm, iprm, fs, ist, s)
        if profile == "smooth":
            disp = a * math.sin(math.pi * s / period) ** 2
            vel = a * math.pi / period * math.sin(2 * math.pi * s / period)
        else:
            disp = a * math.sin(2 * math.pi * s / period)
            vel = 2 * math.pi * a / period * math.cos(2 * math.pi * s / period)
        assert fs[L.F_DISP_Y] == pytest.approx(disp, abs=1e-15)
        assert fs[L.F_WVEL_Y] == pytest.approx(vel, abs=1e-12)
        assert fs[L.F_DISP_X] == 0.0 and fs[L.F_WVEL_X] == 0.0
    wall_motion(prm, iprm, fs, ist, 0.0)
    start_speed = abs(fs[L.F_WVEL_Y])
    assert (start_speed == 0.0) if profile == "smooth" else \
        start_speed == pytest.approx(2 * math.pi * a / period)


def test_unknown_shake_profile_is_refused_naming_the_key():
    with pytest.raises(SceneError, match="shake_profile"):
        Scene(shake_profile="square")


@pytest.mark.parametrize("angle", [0.0, 45.0, 60.0])
def test_rim_is_its_own_row_at_the_outlet_edge(angle):
    """The rim: the wall particles within rim_length of each rim centre, at the rim's own
    spacing, on the wall side (never the lid); outside it the wall is as without a rim."""
    from kernel.geometry import build_hopper, rim_mask

    plain = Scene(wall_angle=angle, outlet_width=0.027, hopper_width=0.12, rim_length=0.0)
    scene = plain.replace(rim_length=0.024, rim_friction=0.0, rim_particle_spacing=0.5)
    hopper = build_hopper(scene, 0.1)
    rim = rim_mask(hopper.wall_position, scene)
    assert not (rim & hopper.is_lid).any()
    right = hopper.wall_position[rim & (hopper.wall_position[:, 0] > 0)]
    rim_x = 0.5 * scene.outlet_width + 0.5 * scene.wall_particle_diameter
    reach = np.hypot(right[:, 0] - rim_x, right[:, 1])
    gaps = np.diff(np.sort(reach))
    assert reach.min() == 0.0 and reach.max() == pytest.approx(0.024)
    assert gaps.max() <= 0.5 * scene.wall_particle_diameter + 1e-12
    assert rim.sum() == 2 * len(right)
    # Beyond the rim the inclined wall goes on at the wall's own spacing.
    theta = np.radians(angle)
    along = hopper.wall_position @ np.array([np.cos(theta), np.sin(theta)])
    on_incline = (~rim & ~hopper.is_lid & (hopper.wall_position[:, 0] > 0)
                  & (hopper.wall_position[:, 1] <= hopper.incline_top + 1e-12))
    steps = np.diff(np.sort(along[on_incline]))
    spacing = scene.wall_particle_spacing * scene.wall_particle_diameter
    assert len(steps) >= 2 and steps.max() <= spacing + 1e-12 and steps.min() > 0.6 * spacing
    plain_hopper = build_hopper(plain, 0.1)
    assert rim_mask(plain_hopper.wall_position, plain).sum() == 0


def test_a_wall_steeper_than_the_rim_angle_bends_to_it_over_the_rim():
    """θ = 60°, rim_angle = 45°: the rim row runs from the rim particle at 45° for rim_length,
    the wall goes on at 60° from the bend to the side wall; the grains' lattice, the outline
    drawn and the rim rule all follow."""
    from kernel.geometry import build_hopper, hopper_outline, incline_top, lattice_sites, rim_mask

    scene = Scene(wall_angle=60.0, outlet_width=0.027, hopper_width=0.12, rim_length=0.024,
                  rim_angle=45.0)
    assert scene.rim_bends
    hopper = build_hopper(scene, 0.1)
    r_w = 0.5 * scene.wall_particle_diameter
    rim_centre = np.array([0.5 * scene.outlet_width + r_w, 0.0])
    rim = rim_mask(hopper.wall_position, scene)
    right = hopper.wall_position[(hopper.wall_position[:, 0] > 0) & ~hopper.is_lid]
    rim_right = hopper.wall_position[rim & (hopper.wall_position[:, 0] > 0)]
    offset = rim_right - rim_centre
    # on the 45° line through the rim particle, from it to rim_length, at the rim's spacing
    np.testing.assert_allclose(offset[:, 1], offset[:, 0], atol=1e-15)
    reach = np.sort(np.hypot(*offset.T))
    assert reach[0] == 0.0 and reach[-1] == pytest.approx(0.024, rel=1e-12)
    assert np.diff(reach).max() <= 0.5 * scene.wall_particle_diameter + 1e-12
    bend = rim_centre + 0.024 * np.array([math.cos(math.pi / 4), math.sin(math.pi / 4)])
    incline = right[~rim_mask(right, scene) & (right[:, 1] <= hopper.incline_top + 1e-12)]
    # the wall above the bend: on the 60° line through the bend, up to the incline's top
    normal = np.array([-math.sin(math.radians(60)), math.cos(math.radians(60))])
    np.testing.assert_allclose((incline - bend) @ normal, 0.0, atol=1e-14)
    assert incline[:, 1].max() == pytest.approx(incline_top(scene), rel=1e-12)
    assert incline[:, 0].max() == pytest.approx(0.5 * scene.hopper_width + r_w, rel=1e-12)
    # the initial lattice keeps clear of every wall particle
    sites = lattice_sites(scene, 300)
    gap = np.hypot(*(sites[:, None, :] - hopper.wall_position[None, :, :]).transpose(2, 0, 1))
    assert gap.min() >= 0.5 * (scene.large_diameter + scene.wall_particle_diameter)
    # the outline drawn runs at one wall radius from every rim and incline particle's centre
    # (its last segment, a chord of the rim particle to the clear opening's edge, aside), and
    # r_w / cos(7.5°) from the particle at the 15° bend
    outline = hopper_outline(scene)[0][:-1]
    for centre in np.vstack([rim_right, incline[incline[:, 1] < 0.06]]):
        distance = min(_segment_distance(centre, a, b) for a, b in zip(outline[:-1], outline[1:]))
        expected = r_w / math.cos(math.radians(7.5)) if np.allclose(centre, bend) else r_w
        assert distance == pytest.approx(expected, abs=1e-12)


def _segment_distance(p, a, b):
    t = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    return float(np.hypot(*(a + t * (b - a) - p)))


@pytest.mark.parametrize("angle,rim_length", [(30.0, 0.024), (45.0, 0.024), (60.0, 0.0)])
def test_walls_no_steeper_than_the_rim_angle_are_built_as_before(angle, rim_length):
    """Where nothing bends (θ ≤ rim_angle, or no rim) the walls are bit for bit those of a rim
    that follows the wall (rim_angle = 90), and the rim angle stays out of task identities."""
    from campaign.grid import task_identity
    from kernel.geometry import build_hopper, hopper_outline

    scene = Scene(wall_angle=angle, rim_length=rim_length, rim_angle=45.0)
    straight = scene.replace(rim_angle=90.0)
    assert not scene.rim_bends
    np.testing.assert_array_equal(build_hopper(scene, 0.5).wall_position,
                                  build_hopper(straight, 0.5).wall_position)
    np.testing.assert_array_equal(hopper_outline(scene)[0], hopper_outline(straight)[0])
    assert task_identity(scene.to_dict(), 0, 1) == task_identity(straight.to_dict(), 0, 1)
    bent = Scene(wall_angle=60.0, rim_angle=45.0)
    assert task_identity(bent.to_dict(), 0, 1) != task_identity(
        bent.replace(rim_angle=90.0).to_dict(), 0, 1)


def test_a_checkpoint_from_before_the_rim_could_bend_loads_with_a_straight_rim(tmp_path):
    import json

    import h5py

    scene = Scene(**{**SMALL, "wall_angle": 60.0, "rim_length": 0.01, "n_grains": 40})
    run = Realization(scene.replace(rim_angle=90.0), 5, packing_cache=False)
    run.advance(0.01)
    run.save_checkpoint(tmp_path / "old.h5")
    with h5py.File(tmp_path / "old.h5", "r+") as f:
        saved = json.loads(f.attrs["scene"])
        del saved["rim_angle"]
        f.attrs["scene"] = json.dumps(saved)
    loaded = Realization.load_checkpoint(tmp_path / "old.h5")
    assert loaded.scene.rim_angle == 90.0 and not loaded.scene.rim_bends


@pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64"),
                    reason="reads x86 assembly")
def test_the_correcting_loop_compiles_to_packed_arithmetic():
    """The loop that corrects, predicts and surveys every grain is vectorized by LLVM only while
    it has no branch, no call and few enough rows (kernel.engine._correct_and_survey), and a
    change that breaks one of those doubles its cost without changing a result. Compiled
    afresh (the cached copy cannot be inspected), its assembly must hold packed double
    arithmetic (``mulpd``), which scalar code (``mulsd``) never has."""
    fresh = njit(error_model="numpy")(engine._gear_fused.py_func)
    n = 16
    rows = (np.zeros((10, n)), np.zeros((4, n)), np.zeros((L.N_CORRECTED, n)))
    scratch = (np.zeros((n, 2)), np.zeros(n), np.zeros(n))
    survey = (0.0, 0.0, 1.0e5, 0.0, 0.01, 0.01, 0.1, 1.0, -0.05, 1.0, 1.0)
    tallies = fresh(rows, scratch, np.ones(n), np.ones(n), np.ones(n, np.uint8), np.zeros((n, 2)),
                    np.zeros((L.N_KIN, n)), n, 9.81, 1.0e-10, survey)
    assert tallies[4] == n  # every grain stays
    assembly = "\n".join(fresh.inspect_asm().values())
    assert re.search(r"\bv?mulpd\b", assembly), "the correcting loop is no longer vectorized"
