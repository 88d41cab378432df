"""Friction against analytic results: a disk on an incline rolls or slips, a block holds or
slides, and free fall (no contacts) is exact."""

import math

import numpy as np
import pytest

from kernel import Scene
from kernel.scene import GRAVITY
from kernel.system import System
from kernel.theory import incline_acceleration

D_L = Scene().large_diameter
WALL_D = 20.0
"""The incline is one immobile wall particle of 10 m radius: over the few millimetres a grain
travels in a test its surface turns by less than 0.05°, so it is flat for the test, and a single
contact has none of the bumps a row of small particles would add."""


def _incline(angle_deg):
    """The wall particle's centre and the incline's downhill and outward unit vectors, for a
    grain touching it at the origin."""
    th = math.radians(angle_deg)
    along = np.array([math.cos(th), -math.sin(th)])
    normal = np.array([math.sin(th), math.cos(th)])
    return [-(0.5 * WALL_D) * normal], along, normal


def _slide(angle_deg, friction, rolling, integrator="gear4", settle=0.03, measure=0.08,
           model="static", **scene_extra):
    wall, along, normal = _incline(angle_deg)
    scene_extra.setdefault("rim_length", 0.0)  # the incline is a wall particle, not rim
    scene = Scene(**{"friction": friction, "wall_friction": friction, "integrator": integrator,
                     "wall_particle_diameter": WALL_D, "friction_model": model, **scene_extra})
    # Start resting on the surface with the static overlap. With a rim, the wall particle is
    # put where the outlet's right rim particle sits, (D/2 + r_w, 0).
    origin = np.array([0.5 * (scene.outlet_width + WALL_D), 0.0]) - wall[0] \
        if scene.rim_length > 0 else np.zeros(2)
    wall = [wall[0] + origin]
    sink = scene.grain_mass(D_L) * GRAVITY * math.cos(math.radians(angle_deg)) / (
        scene.normal_stiffness)
    start = origin + (0.5 * D_L - sink) * normal
    system = System(scene, [start], [[0.0, 0.0]], [D_L], wall_position=wall,
                    lock_rotation=not rolling)
    dt = scene.time_step
    system.step(int(settle / dt))
    times, distance = [], []
    every = 10
    for _ in range(int(measure / dt / every)):
        system.step(every)
        times.append(system.time)
        distance.append(float(system.position[0] @ along))
    t = np.array(times) - times[0]
    s = np.array(distance) - distance[0]
    accel = 2 * np.polyfit(t, s, 2)[0]
    return accel, s[-1], system


@pytest.mark.parametrize("integrator", ["gear4", "verlet"])
def test_disk_rolls_without_slipping_below_3mu(integrator):
    """tan θ = 0.36 ≤ 3μ = 1.5: a = (2/3) g sin θ within 1 %, and v = ω r (no slip)."""
    accel, _, system = _slide(20.0, 0.5, rolling=True, integrator=integrator)
    assert accel == pytest.approx(incline_acceleration(20.0, 0.5, rolling=True), rel=0.01)
    v = system.velocity[0]
    speed = math.hypot(*v)
    assert abs(speed - abs(system.spin[0]) * 0.5 * D_L) < 0.01 * speed


@pytest.mark.parametrize("integrator", ["gear4", "verlet"])
def test_disk_slips_beyond_3mu(integrator):
    """tan θ = 2.75 > 3μ = 0.6: a = g (sin θ − μ cos θ) within 1 %."""
    accel, _, _ = _slide(70.0, 0.2, rolling=True, integrator=integrator)
    assert accel == pytest.approx(incline_acceleration(70.0, 0.2, rolling=True), rel=0.01)


def test_block_holds_below_coulomb_threshold():
    """Rotation locked, tan θ = 0.36 < μ = 0.5: the static spring holds the block; it creeps
    less than 1 µm in 0.08 s (free sliding would cover 4 mm)."""
    _, travelled, _ = _slide(20.0, 0.5, rolling=False)
    assert abs(travelled) < 1e-6


def test_block_slides_above_coulomb_threshold():
    """Rotation locked, tan θ = 0.70 > μ = 0.5: a = g (sin θ − μ cos θ) within 1 %."""
    accel, _, _ = _slide(35.0, 0.5, rolling=False)
    assert accel == pytest.approx(incline_acceleration(35.0, 0.5, rolling=False), rel=0.01)


def test_block_slides_on_the_rim_with_the_rim_friction():
    """The rim particle has μ_rim, not μ_w: rotation locked, tan θ = 0.70, μ_w = 0.8 would
    hold the block, μ_rim = 0.3 lets it slide at g (sin θ − 0.3 cos θ) within 1 %."""
    accel, _, _ = _slide(35.0, 0.8, rolling=False, rim_length=0.01, rim_friction=0.3)
    assert accel == pytest.approx(incline_acceleration(35.0, 0.3, rolling=False), rel=0.01)


def test_frictionless_rim_with_frictional_walls():
    """μ_rim = 0 on the rim while μ_w = 0.8 elsewhere: the block slides freely, g sin θ."""
    accel, _, _ = _slide(20.0, 0.8, rolling=False, rim_length=0.01, rim_friction=0.0)
    assert accel == pytest.approx(incline_acceleration(20.0, 0.0, rolling=False), rel=0.01)


def test_kinetic_model_cannot_hold_a_block():
    """k_t = 0: no static friction, the block creeps down even below tan θ = μ."""
    _, travelled, _ = _slide(20.0, 0.5, rolling=False, model="kinetic")
    assert travelled > 1e-5


@pytest.mark.parametrize("integrator", ["gear4", "verlet"])
def test_free_fall_is_exact(integrator):
    """No contacts: y(t) = y0 + v0 t − g t²/2 to round-off (both integrators are exact for
    constant acceleration)."""
    scene = Scene(integrator=integrator)
    system = System(scene, [[0.0, 0.0]], [[0.1, 0.5]], [D_L])
    n = 5000
    system.step(n)
    t = n * scene.time_step
    assert system.position[0, 1] == pytest.approx(0.5 * t - 0.5 * GRAVITY * t * t, abs=1e-9)
    assert system.position[0, 0] == pytest.approx(0.1 * t, abs=1e-12)
    assert system.velocity[0, 1] == pytest.approx(0.5 - GRAVITY * t, abs=1e-9)
