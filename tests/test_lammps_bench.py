"""The LAMMPS benchmark runs, and its LAMMPS set-up is our model's physics.

The speed ratio kernel/LAMMPS is only fair if LAMMPS integrates the same system. These tests
check the LAMMPS set-up of bench.lammps against closed-form results of our contact model
(docs/model.md): the normal restitution of grain-grain and grain-wall collisions (reduced mass
m/2 and m: the frozen wall particles must count as infinitely heavy), a sticking oblique impact
on a wall particle (k_t, γ_t = γ_n/2 on the reduced mass, disk inertia I = m d²/8), and the
weight a pile puts on the wall (disk masses ρ h π d²/4 and gravity).

Skipped when the ``lammps`` module (the ``bench`` extra) cannot be loaded.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

lammps_bench = pytest.importorskip("bench.lammps")
try:
    lammps_bench.import_lammps()
except ImportError as err:  # module missing or its libmpi not found: say why
    pytest.skip(f"LAMMPS unavailable: {err}", allow_module_level=True)

from kernel.scene import GRAVITY, Scene  # noqa: E402

SCENE = Scene()
D = SCENE.large_diameter
M = SCENE.large_mass
KN = SCENE.normal_stiffness
GAMMA = SCENE.normal_damping
TAU = SCENE.collision_time


def params(scene: Scene = SCENE, **changes) -> dict:
    p = lammps_bench.lammps_parameters(scene)
    p.update(changes)
    return p


def analytic_restitution(k: float, gamma: float, mbar: float) -> float:
    """e of F = −k x − γ m̄ v, contact ending when the overlap does: e = exp(−γ π/(2ω)),
    ω = √(k/m̄ − γ²/4)."""
    omega = math.sqrt(k / mbar - gamma**2 / 4.0)
    return math.exp(-gamma * math.pi / (2.0 * omega))


def contact_duration(k: float, gamma: float, mbar: float) -> float:
    return math.pi / math.sqrt(k / mbar - gamma**2 / 4.0)


def run_state(n_steps, *args, **kwargs):
    lmp, info = lammps_bench.setup_lammps(*args, **kwargs)
    try:
        lmp.command(f"run {int(n_steps)} post no")
        return lammps_bench.grain_state(lmp), info
    finally:
        lmp.close()


# Fine time step for the collision checks: Δt = τ_c/500. At the scene's Δt = τ_c/50 LAMMPS's
# velocity Verlet misses the analytic e by ≈ 1 % (contact start/end fall between steps); at
# τ_c/500 by ≈ 0.15 %. The tolerance of 0.5 % still separates every set-up error checked for
# (e.g. a wall reduced mass of m/2 instead of m changes e by 38 %).
FINE_DT = TAU / 500.0
E_TOL = 5e-3


@pytest.mark.parametrize("style", ["gran/hooke/history", "granular"])
def test_head_on_grain_collision_matches_analytic_restitution(style):
    v0 = 0.5
    gap = 1e-6
    state, info = run_state(
        int(2 * TAU / FINE_DT),
        [[-D / 2 - gap, 0.0], [D / 2 + gap, 0.0]], [[v0, 0.0], [-v0, 0.0]], [D, D],
        np.zeros((0, 2)), D, pair_style=style, **params(time_step=FINE_DT, gravity=0.0))
    assert info["pair_style"] == style
    e = analytic_restitution(KN, GAMMA, M / 2.0)
    assert e == pytest.approx(0.4913, abs=1e-4)  # e_n = 0.5 with τ_c the undamped half period
    v = state["velocity"]
    assert v[1, 0] == pytest.approx(-v[0, 0], rel=1e-12)        # momentum conserved
    assert -v[0, 0] / v0 == pytest.approx(e, rel=E_TOL)
    assert np.abs(v[:, 1]).max() < 1e-12
    assert np.abs(state["angular_velocity"]).max() < 1e-9


@pytest.mark.parametrize("style,wall_restitution", [("gran/hooke/history", 0.5),
                                                    ("granular", 0.5), ("granular", 0.8)])
def test_grain_on_wall_particle_uses_grain_mass_and_wall_damping(style, wall_restitution):
    scene = SCENE.replace(wall_restitution=wall_restitution)
    v0 = 0.5
    state, info = run_state(
        int(2 * TAU / FINE_DT), [[0.0, D + 1e-6]], [[0.0, -v0]], [D], [[0.0, 0.0]], D,
        pair_style=style, **params(scene, time_step=FINE_DT, gravity=0.0))
    # Grain-wall reduced mass is the grain's mass (MODEL.md), the wall's own γ_n.
    e = analytic_restitution(KN, scene.wall_normal_damping, M)
    assert state["velocity"][0, 1] / v0 == pytest.approx(e, rel=E_TOL)
    # ... which is far, on the scale of the tolerance, from what a wrong reduced mass (m/2) or
    # the grains' damping would give, so either mistake would fail.
    assert abs(e - analytic_restitution(KN, scene.wall_normal_damping, M / 2.0)) > 10 * E_TOL * e
    if wall_restitution != SCENE.restitution:
        assert abs(e - analytic_restitution(KN, GAMMA, M)) > 10 * E_TOL * e


def test_auto_pair_style_follows_wall_coefficients():
    choose = lammps_bench.choose_pair_style
    same = dict(normal_damping=1.0, wall_normal_damping=1.0, friction=0.8, wall_friction=0.8)
    assert choose("auto", **same) == "gran/hooke/history"
    assert choose("auto", **{**same, "wall_friction": 0.5}) == "granular"
    assert choose("auto", **{**same, "wall_normal_damping": 2.0}) == "granular"
    with pytest.raises(ValueError, match="granular"):
        choose("gran/hooke/history", **{**same, "wall_friction": 0.5})
    with pytest.raises(ValueError):
        choose("hertz", **same)


def sticking_impact(u0: float, v0: float, kt: float, gamma: float, m: float, r: float):
    """Closed form of a grain hitting an immobile wall particle head-on (normal along y) with
    tangential speed u0 and no spin, when friction never saturates.

    Slip at the contact ξ̇ = v_x + ω r obeys m_t ξ̈ = −k_t ξ − (γ/2) m ξ̇ for the contact
    duration of the normal motion, with m_t = 1/(1/m + r²/I) = m/3 for a disk (I = m r²/2).
    Returns (v_x, ω) after the contact."""
    from scipy.linalg import expm

    m_t = m / 3.0
    t_c = contact_duration(KN, gamma, m)
    a = np.array([[0.0, 1.0], [-kt / m_t, -(gamma / 2.0) * m / m_t]])
    xi, u = expm(a * t_c) @ np.array([0.0, u0])
    du = u - u0
    # The tangential impulse J = m_t Δu changes v_x by J/m and ω r by J r²/I = 2J/m.
    return u0 + du / 3.0, 2.0 * du / (3.0 * r), t_c


@pytest.mark.parametrize("style", ["gran/hooke/history", "granular"])
def test_sticking_oblique_impact_checks_tangential_spring_and_disk_inertia(style):
    # Slow impact: the normal force tilts as the grain moves on during the contact, by an angle
    # ~ u0 t_c/d, which the closed form ignores; with these speeds that is a 0.3 % effect on v_x.
    u0, v0 = 0.005, 0.05
    r = D / 2.0
    scene = SCENE.replace(friction=1e4, wall_friction=1e4)  # never slides: pure spring-dashpot
    state, _ = run_state(
        int(2 * TAU / FINE_DT), [[0.0, D + 1e-7]], [[u0, -v0]], [D], [[0.0, 0.0]], D,
        pair_style=style, **params(scene, time_step=FINE_DT, gravity=0.0))
    vx, omega, _ = sticking_impact(u0, v0, scene.tangential_stiffness, GAMMA, M, r)
    # The tangential motion changes v_x by a good fraction, so the check means something:
    assert abs(vx - u0) > 0.2 * u0
    assert state["velocity"][0, 0] == pytest.approx(vx, rel=1e-2)
    assert state["angular_velocity"][0] == pytest.approx(omega, rel=5e-3)
    # A sphere's inertia (2/5 m r²) would give a clearly different outcome (7 % in v_x).
    assert abs(vx - _sphere_vx(u0, GAMMA, r, scene)) > 5e-2 * abs(vx)


def test_rim_particles_take_the_rim_friction():
    """The same oblique impact on a rim particle (atom type 3) with μ_rim = 0 leaves v_x and
    the spin untouched, while μ_w = 10⁴ on the wall particle beside it would change v_x by
    a third (the test above): the rim's friction is its own."""
    u0, v0 = 0.005, 0.05
    scene = SCENE.replace(friction=1e4, wall_friction=1e4, rim_friction=0.0, rim_length=0.01)
    walls = [[0.0, 0.0], [10 * D, 0.0]]
    state, info = run_state(
        int(2 * TAU / FINE_DT), [[0.0, D + 1e-7]], [[u0, -v0]], [D], walls, D,
        rim=[True, False], **params(scene, time_step=FINE_DT, gravity=0.0))
    assert info["pair_style"] == "granular"
    assert any(c.startswith("pair_coeff 1 3 ") and c.split()[10] == "0.0"
               for c in info["commands"]), info["commands"]
    assert state["velocity"][0, 0] == pytest.approx(u0, rel=1e-2)  # the tilt of F_n: 0.3 %
    assert abs(state["angular_velocity"][0]) < 1e-9


def _sphere_vx(u0, gamma, r, scene):
    from scipy.linalg import expm

    m = M
    m_t = 1.0 / (1.0 / m + r**2 / (0.4 * m * r**2))
    a = np.array([[0.0, 1.0], [-scene.tangential_stiffness / m_t, -(gamma / 2.0) * m / m_t]])
    _, u = expm(a * contact_duration(KN, gamma, m)) @ np.array([0.0, u0])
    return u0 + m_t * (u - u0) / m


def test_pile_on_wall_row_weighs_its_disk_masses():
    """A settled pile pushes on the frozen wall row with its weight Σ ρ h π d²/4 g."""
    rng = np.random.default_rng(1)
    n = 30
    d = np.where(rng.random(n) < SCENE.small_fraction, SCENE.small_diameter, D)
    spacing = 1.05 * D
    i = np.arange(n)
    pos = np.column_stack([(i % 6 - 2.5) * spacing, D + (i // 6) * spacing])
    wall_x = np.arange(-5 * D, 5 * D + 1e-9, D)
    walls = np.vstack([np.column_stack([wall_x, np.zeros_like(wall_x)]),
                       np.column_stack([np.full(6, wall_x[0]), D * np.arange(1, 7)]),
                       np.column_stack([np.full(6, wall_x[-1]), D * np.arange(1, 7)])])
    lmp, info = lammps_bench.setup_lammps(pos, np.zeros_like(pos), d, walls, D, **params())
    try:
        lmp.command("variable fx equal f_frozen[1]")
        lmp.command("variable fy equal f_frozen[2]")
        lmp.command("run 40000 post no")  # 0.64 s: the pile comes to rest
        state = lammps_bench.grain_state(lmp)
        fx = lmp.extract_variable("fx")
        fy = lmp.extract_variable("fy")
    finally:
        lmp.close()
    weight = np.sum(SCENE.grain_mass(d)) * GRAVITY
    assert state["velocity"].shape == (n, 2)
    assert np.linalg.norm(state["velocity"], axis=1).max() < 1e-5
    # At rest to 1e-5 m/s the residual dynamics is a ~1e-5 fraction of the weight.
    assert -fy == pytest.approx(weight, rel=1e-4)
    assert abs(fx) < 1e-4 * weight


def test_run_lammps_returns_sane_numbers():
    rng = np.random.default_rng(2)
    n = 400
    grains, d, walls = lammps_bench.dense_pile(n, width=0.15, seed=3)
    vel = rng.normal(0.0, 0.05, (n, 2))
    result = lammps_bench.run_lammps(grains, vel, d, walls, SCENE.wall_particle_diameter,
                                     n_steps=200, warmup_steps=50, repeats=2, **params())
    assert result["n_steps"] == 200
    assert result["repeats"] == 2 and len(result["grain_steps_per_second_all"]) == 2
    assert result["grain_steps_per_second"] == max(result["grain_steps_per_second_all"])
    assert result["neighbor_list_builds"] >= 1 and result["dangerous_builds"] == 0
    # The rate is timed by LAMMPS's own loop timer, inside the stopwatch around ``run``.
    assert result["seconds"] == result["lammps_loop_seconds"]
    assert 0.0 < result["lammps_loop_seconds"] <= result["stopwatch_seconds"]
    assert set(result["breakdown"]) >= {"Pair", "Neigh", "Comm", "Modify", "Output", "Other"}
    assert sum(v["percent"] for v in result["breakdown"].values()) == pytest.approx(100, abs=0.1)
    assert result["accelerator"] == "none" and result["boundary"] == "shrink-wrapped"
    assert result["n_grains_start"] == result["n_grains_end"] == n
    assert result["n_grains"] == n
    assert result["pair_style"] == "gran/hooke/history"
    assert result["lammps_version"] >= 20250722
    assert 0.0 < result["seconds"] < 30.0
    rate = result["grain_steps_per_second"]
    assert math.isfinite(rate) and rate > 1e4
    assert rate == pytest.approx(n * 200 / result["seconds"])


def test_exit_y_removes_falling_grains():
    # Two grains in free fall, one starting just above the exit: it leaves, the other stays.
    pos = [[0.0, 0.0015], [0.02, 0.5]]
    result = lammps_bench.run_lammps(pos, [[0.0, -1.0], [0.0, 0.0]], [D, D], np.zeros((0, 2)),
                                     D, n_steps=200, warmup_steps=0, exit_y=0.0, **params())
    assert result["n_grains_start"] == 2
    assert result["n_grains_end"] == 1
    assert result["n_grains"] == 1.5


def test_benchmark_prints_nothing(capfd):
    grains, d, walls = lammps_bench.dense_pile(50, width=0.08)
    lammps_bench.run_lammps(grains, np.zeros_like(grains), d, walls, D, n_steps=20,
                            warmup_steps=5, **params())
    out, _ = capfd.readouterr()
    assert out == ""


def _pile_after(n_steps, **kwargs):
    grains, d, walls = lammps_bench.dense_pile(120, width=0.08, seed=4)
    rng = np.random.default_rng(5)
    state, info = run_state(n_steps, grains, rng.normal(0.0, 0.05, grains.shape), d, walls,
                            SCENE.wall_particle_diameter, exit_y=-0.02, clip_normal=True,
                            **params(), **kwargs)
    return state, info


def test_fixed_box_is_the_same_system_bit_for_bit():
    """The benchmark's fixed boundaries change only LAMMPS's bookkeeping: after 300 steps of
    a falling, colliding pile every grain is where the shrink-wrapped set-up puts it."""
    plain, _ = _pile_after(300)
    fixed, info = _pile_after(300, box=(-0.06, 0.06, -0.02, 0.5))
    assert "boundary f f p" in info["commands"] and info["boundary"] == "fixed"
    assert np.abs(plain["velocity"]).max() > 0.1  # it moved
    np.testing.assert_array_equal(fixed["id"], plain["id"])
    np.testing.assert_array_equal(fixed["position"], plain["position"])
    np.testing.assert_array_equal(fixed["velocity"], plain["velocity"])


def test_omp_pair_style_keeps_disk_inertia():
    """With the OPENMP accelerator the sticking oblique impact still has the closed form of a
    disk (I = m d²/8). "-sf omp" would fail this: its nve/sphere/omp ignores "disc" and gives
    the sphere's v_x (7 % off), which is why only the pair style is swapped."""
    u0, v0 = 0.005, 0.05
    style = "gran/hooke/history"
    scene = SCENE.replace(friction=1e4, wall_friction=1e4)
    state, info = run_state(
        int(2 * TAU / FINE_DT), [[0.0, D + 1e-7]], [[u0, -v0]], [D], [[0.0, 0.0]], D,
        pair_style=style, accelerator="omp",
        **params(scene, time_step=FINE_DT, gravity=0.0))
    assert f"{style}/omp" in " ".join(info["commands"])
    assert "fix integrate grains nve/sphere disc" in info["commands"]
    vx, omega, _ = sticking_impact(u0, v0, scene.tangential_stiffness, GAMMA, M, D / 2.0)
    assert state["velocity"][0, 0] == pytest.approx(vx, rel=1e-2)
    assert state["angular_velocity"][0] == pytest.approx(omega, rel=5e-3)


def test_box_that_does_not_hold_the_grains_is_refused():
    grains, d, walls = lammps_bench.dense_pile(20, width=0.05)
    with pytest.raises(ValueError, match="does not hold"):
        lammps_bench.setup_lammps(grains, np.zeros_like(grains), d, walls, D,
                                  box=(-0.01, 0.01, -0.1, 1.0), **params())
    with pytest.raises(ValueError, match="accelerator"):
        lammps_bench.setup_lammps(grains, np.zeros_like(grains), d, walls, D,
                                  accelerator="gpu", **params())
    with pytest.raises(ValueError, match="no granular/omp"):
        lammps_bench.setup_lammps(grains, np.zeros_like(grains), d, walls, D,
                                  accelerator="omp", pair_style="granular", **params())
