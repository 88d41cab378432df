"""Time integrators on scaled derivatives, per grain.

Positions are stored as scaled Taylor derivatives ``x[i, k] = Δt^k/k! · d^k r/dt^k`` for
k = 0..4 ([n, 5, 2]); rotations likewise (``phi[i, k]``, [n, 5]). Both integrators use the
same storage, so velocities are always ``x[i, 1]/Δt`` and accelerations ``2 x[i, 2]/Δt²``.
The rotation angle itself (``phi[i, 0]``) is not integrated and stays 0: nothing about a disk
depends on it (LAMMPS's nve/sphere does not track it either), and skipping it is 1-2 % of a
step; the angular velocity and its derivatives are integrated as usual.

- "gear4": Gear predictor–corrector for second-order equations with derivatives up to the 4th
  (five values). Corrector coefficients (19/90, 3/4, 1, 1/2, 1/12), the set Gear recommends
  when forces depend on velocity (Allen & Tildesley, Computer Simulation of Liquids, App. E;
  19/120 replaces 19/90 for velocity-independent forces). Slots 3 and 4 are only used here.
- "verlet": velocity Verlet. Positions are exactly Verlet's; the velocity-dependent (damping
  and friction) forces see the second-order estimate v(t) + Δt(3a(t) − a(t − Δt))/2 of
  v(t + Δt) rather than the half-step velocity, whose lag costs about 1.3 % in restitution at
  e = 0.5, δ = 50 (tests/test_kernel_collisions.py).
"""

import numpy as np
from numba import njit

GEAR_C0 = 19.0 / 90.0
GEAR_C1 = 3.0 / 4.0
GEAR_C3 = 1.0 / 2.0
GEAR_C4 = 1.0 / 12.0


@njit(cache=True, inline="always")
def gear_predict(x, phi, i):
    """Taylor-predict grain i one step ahead (Pascal's triangle on scaled derivatives)."""
    for d in range(2):
        x0, x1, x2, x3, x4 = x[i, 0, d], x[i, 1, d], x[i, 2, d], x[i, 3, d], x[i, 4, d]
        x[i, 0, d] = x0 + x1 + x2 + x3 + x4
        x[i, 1, d] = x1 + 2.0 * x2 + 3.0 * x3 + 4.0 * x4
        x[i, 2, d] = x2 + 3.0 * x3 + 6.0 * x4
        x[i, 3, d] = x3 + 4.0 * x4
    p1, p2, p3, p4 = phi[i, 1], phi[i, 2], phi[i, 3], phi[i, 4]
    phi[i, 1] = p1 + 2.0 * p2 + 3.0 * p3 + 4.0 * p4
    phi[i, 2] = p2 + 3.0 * p3 + 6.0 * p4
    phi[i, 3] = p3 + 4.0 * p4


@njit(cache=True, inline="always")
def gear_correct(x, phi, i, ax, ay, alpha, half_dt2):
    """Correct grain i with the accelerations found at the predicted state (m/s², rad/s²)."""
    for d in range(2):
        c = (ax if d == 0 else ay) * half_dt2 - x[i, 2, d]
        x[i, 0, d] += GEAR_C0 * c
        x[i, 1, d] += GEAR_C1 * c
        x[i, 2, d] += c
        x[i, 3, d] += GEAR_C3 * c
        x[i, 4, d] += GEAR_C4 * c
    c = alpha * half_dt2 - phi[i, 2]
    phi[i, 1] += GEAR_C1 * c
    phi[i, 2] += c
    phi[i, 3] += GEAR_C3 * c
    phi[i, 4] += GEAR_C4 * c


@njit(cache=True, inline="always")
def gear_correct_predict(x, phi, i, ax, ay, alpha, half_dt2):
    """:func:`gear_correct` then :func:`gear_predict` with the corrected values held in
    registers (one load and one store of each derivative instead of two). Returns the
    corrected position (m), the corrected scaled velocity Δt·v (m) and the corrected Δt·ω."""
    px = 0.0
    py = 0.0
    sx = 0.0
    sy = 0.0
    for d in range(2):
        c = (ax if d == 0 else ay) * half_dt2 - x[i, 2, d]
        y0 = x[i, 0, d] + GEAR_C0 * c
        y1 = x[i, 1, d] + GEAR_C1 * c
        y2 = x[i, 2, d] + c
        y3 = x[i, 3, d] + GEAR_C3 * c
        y4 = x[i, 4, d] + GEAR_C4 * c
        x[i, 0, d] = y0 + y1 + y2 + y3 + y4
        x[i, 1, d] = y1 + 2.0 * y2 + 3.0 * y3 + 4.0 * y4
        x[i, 2, d] = y2 + 3.0 * y3 + 6.0 * y4
        x[i, 3, d] = y3 + 4.0 * y4
        x[i, 4, d] = y4
        if d == 0:
            px = y0
            sx = y1
        else:
            py = y0
            sy = y1
    c = alpha * half_dt2 - phi[i, 2]
    p1 = phi[i, 1] + GEAR_C1 * c
    p2 = phi[i, 2] + c
    p3 = phi[i, 3] + GEAR_C3 * c
    p4 = phi[i, 4] + GEAR_C4 * c
    phi[i, 1] = p1 + 2.0 * p2 + 3.0 * p3 + 4.0 * p4
    phi[i, 2] = p2 + 3.0 * p3 + 6.0 * p4
    phi[i, 3] = p3 + 4.0 * p4
    phi[i, 4] = p4
    return px, py, sx, sy, p1


@njit(cache=True, inline="always")
def verlet_predict(x, phi, i):
    """Half kick with the old acceleration and drift; then x1 is set provisionally to
    Δt·[v(t) + Δt(3a(t) − a(t − Δt))/2], the velocity the damping and friction forces see.
    Slot 3 keeps Δt²/2 · a(t − Δt)."""
    for d in range(2):
        x[i, 1, d] += x[i, 2, d]
        x[i, 0, d] += x[i, 1, d]
        x[i, 1, d] += 2.0 * x[i, 2, d] - x[i, 3, d]
    phi[i, 1] += phi[i, 2]
    phi[i, 1] += 2.0 * phi[i, 2] - phi[i, 3]


@njit(cache=True, inline="always")
def verlet_correct(x, phi, i, ax, ay, alpha, half_dt2):
    """Undo the provisional velocity and apply the second half kick with the new
    acceleration."""
    new_x = ax * half_dt2
    new_y = ay * half_dt2
    new_phi = alpha * half_dt2
    x[i, 1, 0] += x[i, 3, 0] - 2.0 * x[i, 2, 0] + new_x
    x[i, 1, 1] += x[i, 3, 1] - 2.0 * x[i, 2, 1] + new_y
    phi[i, 1] += phi[i, 3] - 2.0 * phi[i, 2] + new_phi
    x[i, 3, 0] = x[i, 2, 0]
    x[i, 3, 1] = x[i, 2, 1]
    phi[i, 3] = phi[i, 2]
    x[i, 2, 0] = new_x
    x[i, 2, 1] = new_y
    phi[i, 2] = new_phi


# --- the block layout the run loop integrates on ------------------------------------------------

LANES = 16
"""Grains per block. The corrector's loop over a block's lanes is what LLVM vectorizes; it
treats a loop of fewer than 16 iterations as tiny and then refuses the runtime alias checks that
Numba's arrays need (it cannot know they do not overlap), so 16 is the shortest that works."""
G_X = 0             # x-derivatives x_k at G_X + k, k = 0..4 (scaled, m)
G_Y = 5             # y-derivatives
G_PHI = 10          # rotation derivatives phi_k at G_PHI + k - 1, k = 1..4 (phi_0 stays 0)
G_INV_MASS = 14     # 1/kg
G_INV_INERTIA = 15  # 1/(kg m²)
N_FIELDS = 16
BLOCK = N_FIELDS * LANES
"""Floats a block holds: field f of lane l of block b is ``g[b * BLOCK + f * LANES + l]``, so a
field of the block's 16 grains is one contiguous run (what the vector loads read) and a
block is 2 kB. It holds no more than the state's arrays it stands for: a step's arrays
already overflow the 2 MB L2 cache, and a larger block array made the vectorized corrector
no faster than the scalar one (BENCHMARKS.md)."""


@njit(cache=True, inline="always")
def slot(i):
    """Offset of grain i's field 0 in the block array."""
    return (i >> 4) * BLOCK + (i & (LANES - 1))


@njit(cache=True, error_model="numpy")
def new_blocks(capacity):
    """A block array for ``capacity`` grains (zeroed: a lane past the grains is never read)."""
    return np.zeros(((capacity + LANES - 1) // LANES) * BLOCK)


@njit(cache=True, error_model="numpy")
def to_blocks(g, x, phi, inv_mass, inv_inertia, n):
    """Copy grains 0..n−1 of the state (``x`` [n, 5, 2], ``phi`` [n, 5]) into the block array."""
    for i in range(n):
        o = slot(i)
        for k in range(5):
            g[o + (G_X + k) * LANES] = x[i, k, 0]
            g[o + (G_Y + k) * LANES] = x[i, k, 1]
        for k in range(1, 5):
            g[o + (G_PHI + k - 1) * LANES] = phi[i, k]
        g[o + G_INV_MASS * LANES] = inv_mass[i]
        g[o + G_INV_INERTIA * LANES] = inv_inertia[i]


@njit(cache=True, error_model="numpy")
def from_blocks(g, x, phi, n):
    """Copy the derivatives of grains 0..n−1 back into the state."""
    for i in range(n):
        o = slot(i)
        for k in range(5):
            x[i, k, 0] = g[o + (G_X + k) * LANES]
            x[i, k, 1] = g[o + (G_Y + k) * LANES]
        for k in range(1, 5):
            phi[i, k] = g[o + (G_PHI + k - 1) * LANES]


@njit(cache=True, inline="always")
def _gear_axis(g, o, f, c, predict):
    """Gear-correct the five derivatives of one axis at fields f..f+4 of the grain at offset o
    by c (and predict them one step ahead); returns the corrected x_0 and x_1. The operations,
    and their order, are those of the per-grain form this replaced, so the results are the
    same bits."""
    y0 = g[o + f * LANES] + GEAR_C0 * c
    y1 = g[o + (f + 1) * LANES] + GEAR_C1 * c
    y2 = g[o + (f + 2) * LANES] + c
    y3 = g[o + (f + 3) * LANES] + GEAR_C3 * c
    y4 = g[o + (f + 4) * LANES] + GEAR_C4 * c
    if predict:
        g[o + f * LANES] = y0 + y1 + y2 + y3 + y4
        g[o + (f + 1) * LANES] = y1 + 2.0 * y2 + 3.0 * y3 + 4.0 * y4
        g[o + (f + 2) * LANES] = y2 + 3.0 * y3 + 6.0 * y4
        g[o + (f + 3) * LANES] = y3 + 4.0 * y4
    else:
        g[o + f * LANES] = y0
        g[o + (f + 1) * LANES] = y1
        g[o + (f + 2) * LANES] = y2
        g[o + (f + 3) * LANES] = y3
    g[o + (f + 4) * LANES] = y4
    return y0, y1


@njit(cache=True, inline="always")
def gear_correct_block(g, o, ax, ay, alpha, half_dt2, live, predict):
    """Correct the grain at offset o with the accelerations found at the predicted state (m/s²,
    rad/s²), and with ``predict`` predict it one step ahead in the same pass. A grain that is
    not ``live`` (parked, all derivatives 0 but its x_0) gets a correction of exactly 0, which
    leaves it exactly where it is, so the loop needs no branch. Returns the corrected position
    (m), Δt·v (m) and Δt·ω."""
    cx = ax * half_dt2 - g[o + (G_X + 2) * LANES]
    cy = ay * half_dt2 - g[o + (G_Y + 2) * LANES]
    cp = alpha * half_dt2 - g[o + (G_PHI + 1) * LANES]
    cx = cx if live else 0.0
    cy = cy if live else 0.0
    cp = cp if live else 0.0
    px, sx = _gear_axis(g, o, G_X, cx, predict)
    py, sy = _gear_axis(g, o, G_Y, cy, predict)
    p1 = g[o + G_PHI * LANES] + GEAR_C1 * cp
    p2 = g[o + (G_PHI + 1) * LANES] + cp
    p3 = g[o + (G_PHI + 2) * LANES] + GEAR_C3 * cp
    p4 = g[o + (G_PHI + 3) * LANES] + GEAR_C4 * cp
    if predict:
        g[o + G_PHI * LANES] = p1 + 2.0 * p2 + 3.0 * p3 + 4.0 * p4
        g[o + (G_PHI + 1) * LANES] = p2 + 3.0 * p3 + 6.0 * p4
        g[o + (G_PHI + 2) * LANES] = p3 + 4.0 * p4
    else:
        g[o + G_PHI * LANES] = p1
        g[o + (G_PHI + 1) * LANES] = p2
        g[o + (G_PHI + 2) * LANES] = p3
    g[o + (G_PHI + 3) * LANES] = p4
    return px, py, sx, sy, p1


@njit(cache=True, inline="always")
def gear_predict_block(g, o):
    """:func:`gear_predict` on the block layout."""
    for f in (G_X, G_Y):
        x0 = g[o + f * LANES]
        x1 = g[o + (f + 1) * LANES]
        x2 = g[o + (f + 2) * LANES]
        x3 = g[o + (f + 3) * LANES]
        x4 = g[o + (f + 4) * LANES]
        g[o + f * LANES] = x0 + x1 + x2 + x3 + x4
        g[o + (f + 1) * LANES] = x1 + 2.0 * x2 + 3.0 * x3 + 4.0 * x4
        g[o + (f + 2) * LANES] = x2 + 3.0 * x3 + 6.0 * x4
        g[o + (f + 3) * LANES] = x3 + 4.0 * x4
    p1 = g[o + G_PHI * LANES]
    p2 = g[o + (G_PHI + 1) * LANES]
    p3 = g[o + (G_PHI + 2) * LANES]
    p4 = g[o + (G_PHI + 3) * LANES]
    g[o + G_PHI * LANES] = p1 + 2.0 * p2 + 3.0 * p3 + 4.0 * p4
    g[o + (G_PHI + 1) * LANES] = p2 + 3.0 * p3 + 6.0 * p4
    g[o + (G_PHI + 2) * LANES] = p3 + 4.0 * p4


@njit(cache=True, inline="always")
def _verlet_predict_axis(g, o, f):
    x1 = g[o + (f + 1) * LANES] + g[o + (f + 2) * LANES]
    g[o + f * LANES] += x1
    g[o + (f + 1) * LANES] = x1 + (2.0 * g[o + (f + 2) * LANES] - g[o + (f + 3) * LANES])


@njit(cache=True, inline="always")
def verlet_predict_block(g, o):
    """:func:`verlet_predict` on the block layout."""
    _verlet_predict_axis(g, o, G_X)
    _verlet_predict_axis(g, o, G_Y)
    p1 = g[o + G_PHI * LANES] + g[o + (G_PHI + 1) * LANES]
    g[o + G_PHI * LANES] = p1 + (2.0 * g[o + (G_PHI + 1) * LANES] - g[o + (G_PHI + 2) * LANES])


@njit(cache=True, inline="always")
def _verlet_correct_axis(g, o, f, new):
    x2 = g[o + (f + 2) * LANES]
    g[o + (f + 1) * LANES] += g[o + (f + 3) * LANES] - 2.0 * x2 + new
    g[o + (f + 3) * LANES] = x2
    g[o + (f + 2) * LANES] = new


@njit(cache=True, inline="always")
def verlet_correct_block(g, o, ax, ay, alpha, half_dt2, live, predict):
    """:func:`verlet_correct` on the block layout, then with ``predict`` :func:`verlet_predict`;
    a grain that is not ``live`` gets new accelerations of exactly 0 (its derivatives are 0),
    which leaves it parked. Returns the corrected values like :func:`gear_correct_block`."""
    new_x = ax * half_dt2
    new_y = ay * half_dt2
    new_phi = alpha * half_dt2
    new_x = new_x if live else 0.0
    new_y = new_y if live else 0.0
    new_phi = new_phi if live else 0.0
    _verlet_correct_axis(g, o, G_X, new_x)
    _verlet_correct_axis(g, o, G_Y, new_y)
    # The rotation's slots 1..3 sit where an axis's would if its slot 0 were the field before
    # G_PHI; the correction never touches slot 0.
    _verlet_correct_axis(g, o, G_PHI - 1, new_phi)
    px = g[o + G_X * LANES]
    py = g[o + G_Y * LANES]
    sx = g[o + (G_X + 1) * LANES]
    sy = g[o + (G_Y + 1) * LANES]
    spin = g[o + G_PHI * LANES]
    if predict:
        verlet_predict_block(g, o)
    return px, py, sx, sy, spin
