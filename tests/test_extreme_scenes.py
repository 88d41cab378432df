"""Stiff and extreme scenes: each either runs and gives physical results, or stops quickly with
a clear status or error. None hangs, none writes NaN where a number was measured, none carries on
unstable. docs/numerics.md tabulates what each case does. Cases that were kernel gaps when this
suite was written (docs/numerics.md, "Kernel gaps") are kept as regression tests; gaps still
open are strict xfails naming the gap.
"""

import math

import h5py
import numpy as np
import pytest

from kernel import KernelError, Realization, Scene, SceneError, estimate_cost
from kernel import layout as L
from kernel.state import new_state
from kernel.system import System
from kernel.theory import normal_collision

SMALL = dict(n_grains=150, hopper_width=0.08, outlet_width=0.025, wall_angle=45.0,
             max_time=5.0)
D_L = Scene().large_diameter

# Result fields that are NaN by definition in some runs (docs/ARCHITECTURE.md): mass_flux with
# fewer than 20 exits, empty_time of a run that did not empty, packing_fraction and bulk_density
# when the fill is too shallow for the bulk box. Every other float must be finite.
MAY_BE_NAN = {"mass_flux", "empty_time", "packing_fraction", "bulk_density"}


def _run(seed=1, **changes):
    return Realization(Scene(**{**SMALL, **changes}), seed, packing_cache=False).run(1.0)


def assert_sound(r, scene=None):
    """A finished result: a known status, finite numbers where numbers were measured, N(t)
    non-increasing, exit times inside the run, overlaps below the limit."""
    assert r.status in ("empty", "unjammable", "stalled", "jammed", "time_limit")
    for name, value in r.to_dict().items():
        if isinstance(value, float) and name not in MAY_BE_NAN:
            assert math.isfinite(value), name
    for name in ("jam_time", "survival_time", "shake_start", "grain_diameter", "sample_time"):
        assert np.isfinite(getattr(r, name)).all(), name
    exited = np.isfinite(r.exit_time)
    assert (r.exit_time[exited] <= r.end_time + 1e-12).all()
    assert (np.diff(r.grains_remaining) <= 0).all()
    assert 0 < r.max_overlap_fraction < (scene.overlap_limit if scene else 0.2)
    if exited.sum() >= 20:
        assert r.mass_flux > 0
    if r.status == "empty":
        assert exited.all() and math.isfinite(r.empty_time)


# --- Young's modulus -----------------------------------------------------------------------
def test_youngs_modulus_sets_time_step_and_cost():
    """collision_time = 0: τ_c is the Hertz time, ∝ Y^(−2/5), so Δt and the cost of the default
    scene scale as Y^(∓2/5) from 1e5 to 1e10 Pa (the cost is reported before anything runs)."""
    moduli = np.array([1e5, 1e6, 1e7, 1e8, 1e9, 1e10])
    scenes = [Scene(collision_time=0.0, youngs_modulus=y) for y in moduli]
    dt = np.array([s.time_step for s in scenes])
    cost = np.array([estimate_cost(s)["core_seconds"] for s in scenes])
    assert np.polyfit(np.log(moduli), np.log(dt), 1)[0] == pytest.approx(-0.4, abs=1e-9)
    assert np.polyfit(np.log(moduli), np.log(cost), 1)[0] == pytest.approx(0.4, abs=0.01)
    assert dt[-1] == pytest.approx(8.39e-7, rel=0.01)


def test_the_cost_model_prices_the_wall_angle_by_its_measured_flux():
    """A shallow hopper discharges more slowly and costs more (kernel.cost.FLUX_BY_ANGLE,
    measured at 15-60°): the discharge part of the cost scales as 1/flux_factor(θ), linear
    between the measured angles and held beyond them."""
    from kernel.cost import FLUX_BY_ANGLE, flux_factor

    assert [flux_factor(a) for a, _ in FLUX_BY_ANGLE] == [f for _, f in FLUX_BY_ANGLE]
    assert flux_factor(37.5) == pytest.approx(0.95)
    assert flux_factor(5.0) == flux_factor(15.0) and flux_factor(80.0) == flux_factor(60.0)
    base = Scene(n_grains=2000)
    settle = estimate_cost(base.replace(n_grains=2000, recirculate=True, target_grains=1))
    flow = {a: estimate_cost(base.replace(wall_angle=a))["grain_steps"] - settle["grain_steps"]
            for a in (15.0, 30.0, 45.0, 60.0)}
    for a in flow:
        assert flow[a] * flux_factor(a) == pytest.approx(flow[45.0], rel=0.02)
    assert flow[15.0] > flow[30.0] > flow[45.0] > flow[60.0]


@pytest.mark.parametrize("youngs_modulus", [3e5, 1e6, 1e8])
def test_soft_to_stiff_grains_discharge(youngs_modulus):
    scene = Scene(**SMALL, collision_time=0.0, youngs_modulus=youngs_modulus)
    r = Realization(scene, 1, packing_cache=False).run(1.0)
    assert_sound(r, scene)
    assert r.status == "empty"
    assert r.time_step == pytest.approx(scene.time_step)


def test_very_stiff_grains_run_at_their_small_time_step():
    """Y = 1e10 Pa: Δt = 0.84 µs, 19× the default's steps; 0.05 s of discharge is finite and
    physical (overlaps shrink with stiffness)."""
    scene = Scene(**{**SMALL, "max_time": 0.05}, collision_time=0.0, youngs_modulus=1e10)
    r = Realization(scene, 1, packing_cache=False).run(1.0)
    assert_sound(r, scene)
    assert r.status == "time_limit" and r.n_steps == round(0.05 / scene.time_step)
    assert r.max_overlap_fraction < 0.005


def test_too_soft_grains_stop_with_an_overlap_error_naming_the_limit():
    """Y = 1e5 Pa: grains falling onto the floor overlap by v/ω ≈ 0.2 d_s, a physical overlap
    beyond overlap_limit; the run stops at once during settling with cause "overlap" and a
    message naming the scene and overlap_limit. With overlap_limit = 0.5 it runs."""
    with pytest.raises(KernelError) as info:
        _run(collision_time=0.0, youngs_modulus=1e5)
    assert info.value.cause == "overlap"
    assert "settling" in str(info.value) and "overlap_limit" in str(info.value)
    scene = Scene(**SMALL, collision_time=0.0, youngs_modulus=1e5, overlap_limit=0.5)
    r = Realization(scene, 1, packing_cache=False).run(1.0)
    assert_sound(r, scene)
    assert r.status == "empty" and r.max_overlap_fraction > 0.2


# --- restitution --------------------------------------------------------------------------------
def test_elastic_grains_discharge():
    r = _run(restitution=1.0, wall_restitution=1.0)
    assert_sound(r)
    assert r.status == "empty"


@pytest.mark.parametrize("integrator", ["gear4", "verlet"])
@pytest.mark.parametrize("wall", [False, True])
def test_strongly_damped_collision_matches_theory_at_fine_step(integrator, wall):
    """e = 1e-4 (overdamped: γ/2 ≈ 3 ω₀): the clipped theory's tiny rebound (0.025 grain–grain,
    0.013 grain–wall) within 3 % at δ = 200."""
    scene = Scene(integrator=integrator, restitution=1e-4, wall_restitution=1e-4, friction=0.0,
                  wall_friction=0.0, steps_per_collision=200.0)
    e = _binary_restitution(scene, wall)
    m = scene.large_mass
    theory = normal_collision(scene.normal_stiffness, scene.normal_damping, m if wall else m / 2,
                              0.3)
    assert e == pytest.approx(theory.restitution, rel=0.03)


def _binary_restitution(scene, wall, speed=0.3, gap=0.001):
    if wall:
        system = System(scene, [[0.0, D_L + gap]], [[0.0, -speed]], [D_L],
                        wall_position=[[0.0, 0.0]], gravity=0.0)
    else:
        system = System(scene, [[0.0, 0.0], [D_L + gap, 0.0]],
                        [[0.5 * speed, 0.0], [-0.5 * speed, 0.0]], [D_L, D_L], gravity=0.0)
    system.step(int(0.02 / scene.time_step))
    v = system.velocity
    return (v[0, 1] if wall else v[1, 0] - v[0, 0]) / speed


@pytest.mark.parametrize("integrator,delta", [("gear4", 200.0), ("verlet", 130.0)])
def test_strongly_damped_hopper_runs_at_fine_step(integrator, delta):
    scene = Scene(**SMALL, restitution=1e-4, wall_restitution=1e-4, integrator=integrator,
                  steps_per_collision=delta)
    r = Realization(scene, 1, packing_cache=False).run(1.0)
    assert_sound(r, scene)
    assert r.status == "empty"


# Regression tests for numerics gap 1 (docs/numerics.md): the Scene used to accept δ at which
# strongly damped or default packings were inaccurate or unstable. Since d603098 the limits are
# per integrator and calibrated on packings; each case below is now refused or runs.
@pytest.mark.parametrize("integrator,restitution", [("gear4", 1e-4), ("gear4", 0.05),
                                                    ("verlet", 1e-3)])
def test_strong_damping_at_default_step_is_refused(integrator, restitution):
    """At δ = 50 these hoppers never settled or overlapped; now the Scene refuses them."""
    with pytest.raises(SceneError) as info:
        Scene(**SMALL, restitution=restitution, wall_restitution=restitution,
              integrator=integrator)
    assert info.value.key == "steps_per_collision"


def _smallest_accepted(**changes):
    scene = Scene(**changes, check_time_step=False)
    delta = float(math.ceil(scene.contact_time / scene.max_stable_time_step()))
    return scene.replace(steps_per_collision=delta, check_time_step=True)


@pytest.mark.parametrize("integrator", ["gear4", "verlet"])
def test_smallest_accepted_step_resolves_strong_damping(integrator):
    """e = 1e-4: at the smallest accepted δ the binary rebound is within 5 % of the theory's
    0.025 (at the old minimum, δ = 28, it was 0.72 with Gear and 0.20 with Verlet)."""
    scene = _smallest_accepted(restitution=1e-4, wall_restitution=1e-4, friction=0.0,
                               wall_friction=0.0, integrator=integrator)
    theory = normal_collision(scene.normal_stiffness, scene.normal_damping,
                              scene.large_mass / 2, 0.3)
    assert _binary_restitution(scene, False) == pytest.approx(theory.restitution, rel=0.05)


@pytest.mark.parametrize("integrator,delta", [("gear4", 10.0), ("verlet", 10.0),
                                              ("gear4", 20.0)])
def test_default_materials_unstable_steps_are_refused(integrator, delta):
    """A 300-grain packing overlapped (Gear, δ = 10) or never settled (Verlet δ = 10, Gear
    δ = 20: grains jittering at 2-34 cm/s after 10 s); these δ are now refused."""
    from bench.work_precision import HOPPER

    with pytest.raises(SceneError):
        Scene(**{**HOPPER, "n_grains": 300}, integrator=integrator, steps_per_collision=delta)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_default_materials_settle_at_gears_smallest_accepted_step(seed):
    """Gear at δ = 30 (its minimum for the default materials since 500- to 8,750-grain
    packings failed to settle at 23 and 26, docs/numerics.md "Settling across packing sizes";
    δ = 21 sat on the edge for 300 grains, gap 1)."""
    from bench.work_precision import HOPPER

    scene = _smallest_accepted(**{**HOPPER, "n_grains": 300, "fields": False},
                               integrator="gear4")
    assert_sound(Realization(scene, seed, packing_cache=False).run(1.0), scene)


# Regression for numerics gap 1 with Verlet (docs/numerics.md): at the smallest δ the Scene
# accepted with the first Verlet limits (ωΔt ≤ 0.5, γΔt ≤ 0.2: δ = 13 for the default
# materials, 30 at e = 0.05) the packing never settled; the limits are now 0.32 and 0.15.
@pytest.mark.parametrize("case", ["default materials, 300 grains", "e = 0.05, 150 grains"])
def test_verlet_settles_at_its_smallest_accepted_step(case):
    from bench.work_precision import HOPPER

    if case.startswith("default"):
        base = {**HOPPER, "n_grains": 300, "fields": False}
    else:
        base = {**SMALL, "restitution": 0.05, "wall_restitution": 0.05}
    scene = _smallest_accepted(**base, integrator="verlet", max_settle_time=2.0)
    assert_sound(Realization(scene, 1, packing_cache=False).run(1.0), scene)


# --- friction -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def friction_runs():
    return {name: _run(**kw) for name, kw in {
        "frictionless": dict(friction=0.0, wall_friction=0.0),
        "mu10": dict(friction=10.0, wall_friction=10.0),
        "kinetic": dict(friction_model="kinetic"),
    }.items()}


@pytest.mark.parametrize("name", ["frictionless", "mu10", "kinetic"])
def test_friction_extremes_discharge(friction_runs, name):
    r = friction_runs[name]
    assert_sound(r)
    assert r.status == "empty"


def test_frictionless_grains_flow_faster_than_very_rough_ones(friction_runs):
    assert friction_runs["frictionless"].mass_flux > 1.2 * friction_runs["mu10"].mass_flux
    assert friction_runs["frictionless"].n_jams == 0


# --- size ratio ---------------------------------------------------------------------------------
RATIO4 = dict(small_diameter=D_L / 4)


def test_size_ratio_four_needs_a_smaller_step_and_says_so():
    """d_l/d_s = 4: the lightest grains are 16× lighter and their contacts 4× faster; a δ
    accepted at the default ratio is refused here, naming steps_per_collision and the minimum,
    which is accepted. A ratio above 4 is refused."""
    delta_min = _smallest_accepted(**RATIO4).steps_per_collision
    assert delta_min > _smallest_accepted().steps_per_collision * 2
    Scene(steps_per_collision=delta_min - 5)
    with pytest.raises(SceneError) as info:
        Scene(**RATIO4, steps_per_collision=delta_min - 5)
    assert info.value.key == "steps_per_collision" and f"≥ {delta_min:g}" in str(info.value)
    with pytest.raises(SceneError):
        Scene(**RATIO4, large_diameter=D_L * 1.01)


@pytest.mark.parametrize("integrator", ["gear4", "verlet"])
def test_size_ratio_four_hopper_runs_at_the_smallest_accepted_step(integrator):
    """Gear used to overlap at δ = 20, the old minimum (regression test for gap 1)."""
    scene = _smallest_accepted(**SMALL, **RATIO4, integrator=integrator)
    r = Realization(scene, 1, packing_cache=False).run(1.0)
    assert_sound(r, scene)


def test_stalled_means_nothing_is_left_above_the_opening():
    """Regression test for numerics gap 2, fixed in 3ca9104: a size-ratio-4 packing that jammed
    under an arch 2 cm above the outlet, higher than the old 2 d_l search height, was reported
    "stalled" (never shaken) with 118 grains above the opening. That one realization (δ = 50,
    2.5 cm) depended on round-off and no longer jams. Which seeds of this 1.8 cm outlet jam
    depends on round-off too (measured: 0-3 jams a seed), so the test takes four: every run
    ends stalled only with nothing left over the opening, and the jams among them are shaken
    (at least one in four seeds)."""
    scene = _smallest_accepted(**{**SMALL, "outlet_width": 0.018}, **RATIO4)
    jams = 0
    for seed in range(1, 5):
        run = Realization(scene, seed, packing_cache=False)
        r = run.run(1.0)
        assert_sound(r, scene)
        jams += r.n_jams
        assert (r.shakes >= 1).all()  # every jam was shaken, none taken for a stall
        if r.status == "stalled":
            st = run.state
            n = int(st["ist"][L.S_N])
            alive = st["alive"][:n].astype(bool)
            pos = st["x"][:n, 0][alive]
            above = (np.abs(pos[:, 0]) < 0.5 * scene.outlet_width) & (pos[:, 1] > 0)
            assert above.sum() == 0, f"seed {seed}: {above.sum()} grains above the opening"
    assert jams >= 1


# --- geometry -----------------------------------------------------------------------------------
def test_flat_bottom_never_empties_and_says_stalled():
    r = _run(wall_angle=0.0, outlet_width=0.03)
    assert_sound(r)
    assert r.status == "stalled" and 0 < r.grains_remaining[-1] < 150


def test_steep_walls_discharge():
    r = _run(wall_angle=85.0)
    assert_sound(r)
    assert r.status == "empty"


def test_outlet_narrower_than_a_grain_is_unjammable():
    r = _run(outlet_width=0.005, max_shakes=3)
    assert_sound(r)
    assert r.status == "unjammable" and np.isnan(r.exit_time).all() and np.isnan(r.mass_flux)


def test_outlet_wider_than_half_the_hopper_discharges_faster():
    wide, base = _run(outlet_width=0.045), _run()
    assert_sound(wide)
    assert wide.status == "empty" and wide.n_jams == 0
    assert wide.mass_flux > 1.5 * base.mass_flux


# --- grain counts ---------------------------------------------------------------------------------
def test_one_grain_falls_out():
    r = _run(n_grains=1)
    assert_sound(r)
    assert r.status == "empty" and np.isfinite(r.exit_time).all()
    assert np.isnan(r.mass_flux)  # documented: fewer than 20 exits


def test_hundred_thousand_grains_are_placed_and_costed():
    """N = 100,000 in the default hopper: a 17 m column, placed clear of each other and of the
    walls in a fraction of a second; the cost estimate (~3e4 core-seconds) is reported before
    anything runs. The full run is far beyond a test (see the slow test)."""
    from scipy.spatial import cKDTree

    scene = Scene(n_grains=100_000)
    cost = estimate_cost(scene)
    assert 1e4 < cost["core_seconds"] < 1e7
    st = new_state(scene, 1)
    pos, d = st["x"][:, 0], st["grain_diameter"]
    assert np.isfinite(pos).all()
    assert (np.abs(pos[:, 0]) + 0.5 * d <= 0.5 * scene.hopper_width).all()
    assert (pos[:, 1] > 0).all()
    assert len(cKDTree(pos).query_pairs(scene.large_diameter)) == 0  # lattice pitch 1.1 d_l


@pytest.mark.slow
def test_hundred_thousand_grains_settle_stably_for_a_while():
    """0.1 s of settling of 100,000 grains (~6e8 grain-steps, minutes on one core): finite,
    no error, grains falling."""
    run = Realization(Scene(n_grains=100_000), 1, packing_cache=False)
    run.advance(0.1)
    st = run.state
    assert np.isfinite(st["x"][:, 0]).all()
    assert run.phase == "settling" and st["fs"][L.F_MAX_OVERLAP] < 0.2


# --- time step ------------------------------------------------------------------------------------
@pytest.mark.parametrize("changes", [{}, RATIO4, dict(restitution=1e-4, wall_restitution=1e-4),
                                     dict(collision_time=0.0, youngs_modulus=1e10)])
def test_unsafe_step_is_refused_with_the_minimum_that_is_accepted(changes):
    scene = Scene(**changes, check_time_step=False)
    delta_min = scene.contact_time / scene.max_stable_time_step()
    with pytest.raises(SceneError) as info:
        Scene(**changes, steps_per_collision=0.9 * delta_min)
    assert info.value.key == "steps_per_collision"
    suggested = math.ceil(delta_min)
    assert f"steps_per_collision ≥ {suggested}" in str(info.value)
    Scene(**changes, steps_per_collision=float(suggested))
    # Beyond the limit on purpose (convergence studies): accepted with check_time_step off.
    Scene(**changes, steps_per_collision=0.9 * delta_min, check_time_step=False)


# --- initial overlaps and misplaced grains ----------------------------------------------------
@pytest.mark.parametrize("integrator", ["gear4", "verlet"])
def test_initial_overlap_below_the_limit_pushes_grains_apart_elastically(integrator):
    """Two grains overlapping by 15 % of a diameter (e = 1, μ = 0): they fly apart with the
    stored energy ½ k x² as kinetic energy (within 1 %), finite throughout."""
    scene = Scene(integrator=integrator, restitution=1.0, friction=0.0)
    overlap = 0.15 * D_L
    system = System(scene, [[0.0, 0.0], [D_L - overlap, 0.0]], [[0.0, 0.0]], [D_L, D_L],
                    gravity=0.0)
    stored = system.potential_energy()
    assert stored == pytest.approx(0.5 * scene.normal_stiffness * overlap**2)
    system.step(int(0.005 / scene.time_step))
    assert np.isfinite(system.position).all()
    assert system.potential_energy() == 0.0
    assert system.kinetic_energy() == pytest.approx(stored, rel=0.01)


def test_initial_overlap_beyond_the_limit_stops_at_the_first_step():
    system = System(Scene(), [[0.0, 0.0], [0.5 * D_L, 0.0]], [[0.0, 0.0]], [D_L, D_L])
    with pytest.raises(KernelError) as info:
        system.step(1)
    assert info.value.cause == "overlap"


@pytest.fixture(scope="module")
def flowing_checkpoint(tmp_path_factory):
    path = tmp_path_factory.mktemp("extreme") / "flowing.h5"
    run = Realization(Scene(**SMALL), 7, packing_cache=False)
    run.settle()
    run.advance(0.05)
    run.save_checkpoint(path)
    return path


def _edited(checkpoint, tmp_path, edit):
    path = tmp_path / "edited.h5"
    path.write_bytes(checkpoint.read_bytes())
    with h5py.File(path, "r+") as f:
        x = f["x"][()]
        edit(x)
        f["x"][...] = x
    return Realization.load_checkpoint(path)


@pytest.mark.parametrize("where,cause", [
    ("onto a neighbour", "overlap"),
    ("beside the hopper", "escape"),
    ("far outside the grid", "escape"),
    ("at NaN", "non-finite"),
])
def test_grains_put_where_they_cannot_be_stop_the_run_at_once(flowing_checkpoint, tmp_path,
                                                              where, cause):
    """A checkpoint edited by hand: a grain moved onto another (60 % overlap), beside the
    hopper, 50 m away (outside the cell grid), or to NaN stops in the first step, with the cause."""
    def edit(x):
        if where == "onto a neighbour":
            x[1, 0] = x[0, 0] + [0.4 * 0.5 * D_L, 0.0]
        elif where == "beside the hopper":
            x[0, 0] = [0.3, 0.05]
        elif where == "far outside the grid":
            x[0, 0] = [50.0, 50.0]
        else:
            x[0, 0] = [math.nan, 0.05]

    run = _edited(flowing_checkpoint, tmp_path, edit)
    start = run.time
    with pytest.raises(KernelError) as info:
        run.advance(0.01)
    assert info.value.cause == cause
    assert run.time == pytest.approx(start, abs=1e-12)  # the failing step is not counted


def test_a_kernel_error_survives_the_trip_out_of_a_worker_process():
    """bench.paper runs realizations in a process pool: an error that cannot be unpickled
    broke the pool and lost every run in it."""
    import pickle

    err = pickle.loads(pickle.dumps(KernelError("settling", "the packing jitters")))
    assert isinstance(err, KernelError) and err.cause == "settling"
    assert str(err) == "the packing jitters"


def test_a_shake_that_throws_grains_out_says_so():
    """A violent shake (25 g) of a shallow fill throws grains over the side walls, which stand
    only a few diameters above it: the error names the shake and what to change, not the
    outlet or the time step (the default's hint for an escape)."""
    scene = Scene(**{**SMALL, "outlet_width": 0.018, "shake_amplitude": 0.02,
                     "shake_period": 0.04})
    run = Realization(scene, 3, packing_cache=False)
    with pytest.raises(KernelError) as info:
        while not run.finished:
            run.advance(1.0)
    assert info.value.cause == "escape"
    message = str(info.value)
    assert "a shake threw a grain out" in message and "25.2 g" in message
    assert "shake_amplitude = 0.02 m" in message and "steps_per_collision" not in message


def test_an_escape_without_a_shake_keeps_the_generic_hint(flowing_checkpoint, tmp_path):
    run = _edited(flowing_checkpoint, tmp_path, lambda x: x[0, 0].__setitem__(slice(None),
                                                                          [0.3, 0.05]))
    with pytest.raises(KernelError) as info:
        run.advance(0.01)
    assert "wall_particle_spacing" in str(info.value) and "shake" not in str(info.value)
