"""Hopper geometry: wall particles, the removable lid, the initial lattice, the outline.

Coordinates (m): x horizontal with the outlet centred at x = 0; y vertical with the centres of
the outlet's rim particles at y = 0. The right inclined wall's particle centres lie on the line
through (D/2 + r_w, 0) at angle θ, so the horizontal clear gap between the two rim particles is
exactly D; the side walls' centres lie at x = ±(W/2 + r_w), so the clear width is W (MODEL.md:
W and D are measured between wall-particle surfaces).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .scene import Scene

LATTICE_PITCH = 1.1
"""Pitch of the initial square lattice, in large diameters: grains start apart, not touching."""
LATTICE_JITTER = 0.04
"""Random displacement of each lattice site (uniform, ± this many large diameters)."""
WALL_MARGIN = 6.0
"""Side walls rise this many large diameters above the top of the initial fill."""


@dataclass(frozen=True)
class Hopper:
    """The walls of one scene. Arrays are in m.

    Attributes
    ----------
    wall_position : [n_wall, 2] centres of the immobile wall particles, lid included.
    is_lid : [n_wall] bool, the particles of the removable lid across the outlet.
    incline_top : height of the top of the inclined walls (centre line), m.
    wall_top : height of the top of the side walls, m.
    """

    wall_position: np.ndarray
    is_lid: np.ndarray
    incline_top: float
    wall_top: float


def _row(start, end, spacing: float) -> np.ndarray:
    """Particle centres from start to end inclusive, evenly spaced at no more than spacing."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    length = float(np.hypot(*(end - start)))
    n = max(1, math.ceil(length / spacing - 1e-9)) + 1
    s = np.linspace(0.0, 1.0, n)[:, None]
    return start + s * (end - start)


@njit(cache=True, inline="always")
def on_rim(x, y, rim_x, rim_length, wall_radius):
    """Whether the wall particle centred at (x, y) (m) belongs to the outlet's rim: within
    ``rim_length`` of a rim particle's centre (±rim_x, 0), rim_x = D/2 + r_w, and not inside
    the opening (the lid's particles lie at |x| <= rim_x − spacing and are never rim). No rim
    when rim_length = 0."""
    bx = abs(x) - rim_x
    # The rim row's last particle lies at rim_length exactly: a quarter of a wall radius more
    # keeps it rim whatever the round-off, and no wall particle is that close behind it.
    reach = rim_length + 0.25 * wall_radius if rim_length > 0.0 else 0.0
    return bx > -1e-3 * wall_radius and bx * bx + y * y < reach * reach


def rim_mask(wall_position: np.ndarray, scene: Scene) -> np.ndarray:
    """[n_wall] bool: which wall particles are rim (:func:`on_rim`, the kernel's own rule)."""
    r_w = 0.5 * scene.wall_particle_diameter
    rim_x = 0.5 * scene.outlet_width + r_w
    return np.array([on_rim.py_func(x, y, rim_x, scene.rim_length, r_w)
                     for x, y in np.asarray(wall_position, dtype=float).reshape(-1, 2)],
                    dtype=bool)


def _direction(angle: float) -> np.ndarray:
    """Unit vector up a wall inclined at ``angle`` degrees, on the right side."""
    a = math.radians(angle)
    return np.array([math.cos(a), math.sin(a)])


def _bend(scene: Scene) -> np.ndarray:
    """Where a bent rim ends, from the rim particle's centre (m): rim_length along rim_angle,
    or less where the side wall comes first (a straight rim is cut at the incline's top
    likewise)."""
    u = _direction(scene.rim_angle)
    run = 0.5 * (scene.hopper_width - scene.outlet_width)
    return min(scene.rim_length, run / u[0]) * u


def incline_top(scene: Scene) -> float:
    """Height of the inclined walls' top (centre line), m: where they meet the side walls."""
    theta = math.radians(scene.wall_angle)
    half_run = 0.5 * (scene.hopper_width - scene.outlet_width)
    if scene.rim_bends:
        rim_x, rim_y = _bend(scene)
        return rim_y + (half_run - rim_x) * math.tan(theta)
    return half_run * math.tan(theta)


def build_hopper(scene: Scene, fill_top: float) -> Hopper:
    """Wall particles of the hopper whose side walls hold a fill reaching ``fill_top`` (m)."""
    r_w = 0.5 * scene.wall_particle_diameter
    spacing = scene.wall_particle_spacing * scene.wall_particle_diameter
    half_outlet = 0.5 * scene.outlet_width
    x_side = 0.5 * scene.hopper_width + r_w
    y_incline = incline_top(scene)
    wall_top = fill_top + WALL_MARGIN * scene.large_diameter

    rim = np.array([half_outlet + r_w, 0.0])
    top = np.array([x_side, y_incline])
    rim_spacing = scene.rim_particle_spacing * scene.wall_particle_diameter
    if scene.rim_bends:
        # The outlet's edge chamfered: the rim row at rim_angle, then the wall at θ.
        junction = rim + _bend(scene)
        right_incline = _row(rim, junction, rim_spacing)
        if junction[0] < top[0] - 1e-12:
            right_incline = np.vstack([right_incline, _row(junction, top, spacing)[1:]])
    else:
        incline_length = float(np.hypot(*(top - rim)))
        rim_end = min(scene.rim_length, incline_length)
        if rim_end > 0.0 and scene.rim_particle_spacing != scene.wall_particle_spacing:
            # The rim, the outlet's edge, is its own row: its own spacing, then the wall's.
            junction = rim + (top - rim) * (rim_end / incline_length)
            right_incline = _row(rim, junction, rim_spacing)
            if rim_end < incline_length:
                right_incline = np.vstack([right_incline, _row(junction, top, spacing)[1:]])
        else:
            right_incline = _row(rim, top, spacing)
    right_side = _row((x_side, y_incline), (x_side, wall_top), spacing)[1:]
    right = np.vstack([right_incline, right_side])
    left = right * np.array([-1.0, 1.0])
    lid = _row((-half_outlet - r_w, 0.0), (half_outlet + r_w, 0.0), spacing)[1:-1]
    position = np.vstack([right, left, lid])
    is_lid = np.zeros(len(position), dtype=bool)
    is_lid[len(right) + len(left):] = True
    return Hopper(position, is_lid, y_incline, wall_top)


def lattice_sites(scene: Scene, n_sites: int) -> np.ndarray:
    """The first ``n_sites`` sites of a square lattice filling the hopper from the bottom up:
    every site's disk of diameter d_l stays clear of the walls and the lid. [n_sites, 2], m."""
    pitch = LATTICE_PITCH * scene.large_diameter
    clearance = 0.5 * scene.wall_particle_diameter + 0.5 * pitch
    theta = math.radians(scene.wall_angle)
    half_outlet = 0.5 * scene.outlet_width
    r_w = 0.5 * scene.wall_particle_diameter
    inward = np.array([-math.sin(theta), math.cos(theta)])
    corner = np.array([half_outlet + r_w, 0.0])
    x_max = 0.5 * scene.hopper_width - 0.5 * pitch
    n_columns = int(math.floor(2 * x_max / pitch)) + 1
    if n_columns < 1:
        raise ValueError("hopper_width is narrower than one lattice pitch")
    xs = (np.arange(n_columns) - 0.5 * (n_columns - 1)) * pitch
    sites = []
    y = clearance
    count = 0
    while count < n_sites:
        p = np.column_stack([np.abs(xs), np.full_like(xs, y)])
        clear_of_incline = (p - corner) @ inward >= clearance
        row = np.column_stack([xs[clear_of_incline], np.full(clear_of_incline.sum(), y)])
        sites.append(row)
        count += len(row)
        y += pitch
    return np.vstack(sites)[:n_sites]


def initial_grains(scene: Scene, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Grain centres [n, 2] (m) and diameters [n] (m) of the initial lattice, drawn with rng."""
    n = scene.n_grains
    sites = lattice_sites(scene, n)
    diameter = np.where(rng.random(n) < scene.small_fraction,
                        scene.small_diameter, scene.large_diameter)
    jitter = LATTICE_JITTER * scene.large_diameter
    position = sites + rng.uniform(-jitter, jitter, size=sites.shape)
    return position, diameter


def hopper_outline(scene: Scene, height: float | None = None) -> list[np.ndarray]:
    """The wall surfaces the grains touch, as two polylines [k, 2] (m), for drawing.

    Each runs from the top of a side wall down the inclined wall (and its rim, where the rim
    bends) to the outlet rim (the inner edge of the rim particle). ``height`` is the top of the
    side walls drawn (default: the incline top plus a quarter of the hopper width).
    """
    r_w = 0.5 * scene.wall_particle_diameter
    theta = math.radians(scene.wall_angle)
    half_w = 0.5 * scene.hopper_width
    half_d = 0.5 * scene.outlet_width
    along = np.array([math.cos(theta), math.sin(theta)])
    inward = np.array([-math.sin(theta), math.cos(theta)])
    rim_centre = np.array([half_d + r_w, 0.0])
    if scene.rim_bends:  # the surface from the outlet up to where the wall takes the angle θ
        u = _direction(scene.rim_angle)
        junction = rim_centre + _bend(scene)
        # the bend's surface point: where the two offset lines cross
        a, b = rim_centre + r_w * np.array([-u[1], u[0]]), junction + r_w * inward
        if junction[0] < half_w + r_w - 1e-12:
            s_cross = np.linalg.solve(np.column_stack([u, -along]), b - a)[0]
            lower = [a + s_cross * u, a]
            surface_start = b
        else:  # the rim reaches the side wall: no wall at θ is left
            lower, surface_start, along = [a], a, u
    else:
        surface_start = rim_centre + r_w * inward
        lower = [surface_start]
    s_side = (half_w - surface_start[0]) / along[0]
    corner = surface_start + s_side * along
    top = height if height is not None else corner[1] + 0.25 * scene.hopper_width
    right = np.array([[half_w, max(top, corner[1])], corner, *lower, [half_d, 0.0]])
    left = right * np.array([-1.0, 1.0])
    return [right, left]
