"""Binary collisions against the analytic clipped linear spring-dashpot (kernel.theory)."""

import math

import numpy as np
import pytest

from kernel import Scene
from kernel.system import System
from kernel.theory import normal_collision, sliding_impact

BASE = Scene()
D_L, D_S = BASE.large_diameter, BASE.small_diameter
WALL_D = BASE.wall_particle_diameter


def _collide(scene, d1, d2, speed, wall=False):
    """Head-on approach at relative speed ``speed``; returns (restitution, contact duration),
    the duration from the analytic first touch to the interpolated separation."""
    gap = 0.2 * D_S
    if wall:
        pos = [[0.0, 0.5 * (d1 + WALL_D) + gap]]
        vel = [[0.0, -speed]]
        system = System(scene, pos, vel, [d1], wall_position=[[0.0, 0.0]], gravity=0.0)
    else:
        pos = [[0.0, 0.0], [0.5 * (d1 + d2) + gap, 0.0]]
        vel = [[0.5 * speed, 0.0], [-0.5 * speed, 0.0]]
        system = System(scene, pos, vel, [d1, d2], gravity=0.0)
    reach = 0.5 * (d1 + (WALL_D if wall else d2))
    t_touch = gap / speed
    dt = scene.time_step
    prev_gap, t = gap, 0.0
    for _ in range(100000):
        system.step(1)
        t = system.time
        p = system.position
        sep = (p[0, 1] if wall else p[1, 0] - p[0, 0]) - reach
        if t > t_touch + dt and sep > 0 and prev_gap <= 0:
            t_sep = t - dt * sep / (sep - prev_gap)
            break
        prev_gap = sep
    system.step(5)
    v = system.velocity
    rebound = v[0, 1] if wall else v[1, 0] - v[0, 0]
    return rebound / speed, t_sep - t_touch


KINDS = {
    "large-large": (D_L, D_L, False),
    "large-small": (D_L, D_S, False),
    "small-small": (D_S, D_S, False),
    "large-wall": (D_L, None, True),
    "small-wall": (D_S, None, True),
}


@pytest.mark.parametrize("integrator", ["gear4", "verlet"])
@pytest.mark.parametrize("kind", list(KINDS))
@pytest.mark.parametrize("restitution", [0.5, 0.9])
def test_normal_collision_matches_theory(integrator, kind, restitution):
    """Restitution and contact duration within 1 % of theory at δ = 50."""
    scene = Scene(integrator=integrator, restitution=restitution, wall_restitution=restitution,
                  friction=0.0, wall_friction=0.0)
    d1, d2, wall = KINDS[kind]
    speed = 0.3
    e, duration = _collide(scene, d1, d2, speed, wall)
    m1 = scene.grain_mass(d1)
    mbar = m1 if wall else m1 * scene.grain_mass(d2) / (m1 + scene.grain_mass(d2))
    gamma = scene.wall_normal_damping if wall else scene.normal_damping
    expected = normal_collision(scene.normal_stiffness, gamma, mbar, speed)
    assert e == pytest.approx(expected.restitution, rel=0.01)
    assert duration == pytest.approx(expected.contact_duration, rel=0.01)


def test_clipped_force_changes_restitution_as_theory_says():
    """The clip matters: the clipped rebound is faster than the unclipped exp(−γ t_c/2)."""
    scene = Scene()
    mbar = scene.large_mass / 2
    clipped = normal_collision(scene.normal_stiffness, scene.normal_damping, mbar, 0.3)
    w0 = math.sqrt(scene.normal_stiffness / mbar)
    eta = scene.normal_damping / 2
    unclipped = math.exp(-eta * math.pi / math.sqrt(w0**2 - eta**2))
    assert clipped.restitution > unclipped + 0.02
    e, _ = _collide(scene.replace(friction=0.0), D_L, D_L, 0.3)
    assert abs(e - clipped.restitution) < abs(e - unclipped)


def _flat_wall(diameter=20.0):
    """A flat wall: one immobile particle of 10 m radius whose top is at y = 0 (over the
    millimetres a grain slides during an impact its surface turns by < 0.01°)."""
    return [[0.0, -0.5 * diameter]], diameter


@pytest.mark.parametrize("integrator", ["gear4", "verlet"])
def test_oblique_sliding_impact_matches_coulomb_impulse(integrator):
    """Gross sliding: tangential velocity loss and spin from J_t = μ J_n within 1 %."""
    walls, wall_d = _flat_wall()
    scene = Scene(integrator=integrator, friction=0.1, wall_friction=0.1,
                  wall_particle_diameter=wall_d)
    vn, vt = 0.3, 0.6
    r = 0.5 * D_L
    start = [[-0.002, 0.5 * D_L + 0.001]]
    system = System(scene, start, [[vt, -vn]], [D_L], wall_position=walls, gravity=0.0)
    system.step(int(0.006 / scene.time_step))
    v = system.velocity[0]
    e = v[1] / vn
    theory = sliding_impact(vn, vt, 0.1, e, r)
    assert theory["sliding_throughout"]
    assert v[0] == pytest.approx(theory["tangential_speed"], rel=0.01)
    assert system.spin[0] == pytest.approx(theory["spin"], rel=0.01)


def _run_through_collision(system, reach_of, max_time=0.05):
    """Step until a contact has formed and ended again (all pairs apart); return whether one
    happened."""
    touched = False
    for _ in range(int(max_time / system.scene.time_step / 10)):
        system.step(10)
        gap = reach_of(system.position)
        if gap < 0:
            touched = True
        elif touched:
            system.step(10)
            return True
    return False


@pytest.mark.parametrize("model", ["static", "kinetic"])
def test_oblique_impacts_never_gain_energy(model):
    """At every incidence angle from 5° to 85° the kinetic energy (with spin) after a complete
    impact is at most that before it, for grain–wall and off-centre grain–grain impacts; each
    case asserts that the impact did happen. Dissipative contacts (e < 1): no gain at all (1e-9
    relative, round-off). Elastic ones (e = 1): the gain stays below 1e-3, the discretisation
    error of an undamped contact resolved by 50 steps."""
    walls, wall_d = _flat_wall()
    r_l, r_s = 0.5 * D_L, 0.5 * D_S
    for angle in np.linspace(5, 85, 9):
        a = math.radians(angle)
        for restitution in (0.5, 1.0):
            slack = 1e-9 if restitution < 1 else 1e-3
            scene = Scene(friction_model=model, friction=0.8, wall_friction=0.8,
                          restitution=restitution, wall_restitution=restitution,
                          wall_particle_diameter=wall_d)
            # Grain–wall: incidence angle a from the wall's normal, starting 0.2 mm above it.
            speed = 0.4
            system = System(scene, [[0.0, r_l + 0.0002]],
                            [[speed * math.sin(a), -speed * math.cos(a)]], [D_L],
                            wall_position=walls, gravity=0.0)
            before = system.kinetic_energy()
            assert _run_through_collision(system, lambda p: p[0, 1] - r_l), (angle, "wall")
            assert system.kinetic_energy() <= before * (1 + slack), (angle, restitution)
            # Grain–grain: a large grain moving up hits a small one at rest with impact
            # parameter b = (r_l + r_s) sin a.
            reach = r_l + r_s
            b = reach * math.sin(a)
            target = [b, math.sqrt(reach**2 - b**2) + 0.0002]
            system = System(scene, [[0.0, 0.0], target], [[0.0, speed], [0.0, 0.0]],
                            [D_L, D_S], gravity=0.0)
            before = system.kinetic_energy()
            hit = _run_through_collision(
                system, lambda p: math.hypot(*(p[1] - p[0])) - reach)
            assert hit, (angle, "grain")
            assert system.kinetic_energy() <= before * (1 + slack), (angle, restitution)
