"""Time integrators on scaled derivatives: a grain's correction, and predictions of all grains.

Positions are stored as scaled Taylor derivatives ``x[i, k] = Δt^k/k! · d^k r/dt^k`` for
k = 0..4 ([n, 5, 2]); rotations likewise (``phi[i, k]``, [n, 5]). Both integrators use the
same storage, so velocities are always ``x[i, 1]/Δt`` and accelerations ``2 x[i, 2]/Δt²``.
The rotation angle itself (``phi[i, 0]``) is not integrated and stays 0: nothing about a disk
depends on it (LAMMPS's nve/sphere does not track it either), and skipping it is 1-2 % of a
step; the angular velocity and its derivatives are integrated as usual.

The run loop integrates struct-of-arrays copies of these derivatives (``rows``: row 2k + d of
``lin`` is ``x[:, k, d]``, row k − 1 of ``ang`` is ``phi[:, k]``; :func:`new_rows`,
:func:`store_rows`), so that its loop over the grains does the same arithmetic on consecutive
elements of a few rows, which LLVM vectorizes four grains an instruction
(:func:`kernel.engine._correct_and_survey` calls :func:`gear_grain` or :func:`verlet_grain` for
every grain; ``kernel/__init__.py`` lets LLVM emit the run-time overlap checks that takes).
Every grain is processed, the ones that left too: with no force and no gravity on them their
parked copies stay as they are, and they are not stored back. A grain's arithmetic is the
scalar one, operation for operation (no fast-math), so the results are the same bits as a
loop over grains.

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

from . import layout as L

GEAR_C0 = 19.0 / 90.0
GEAR_C1 = 3.0 / 4.0
GEAR_C3 = 1.0 / 2.0
GEAR_C4 = 1.0 / 12.0


@njit(cache=True, error_model="numpy", **L.ENTRY)
def new_rows(x, phi, n):
    """Struct-of-arrays copies ``(lin [10, cap], ang [4, cap], corrected [5, cap])`` of the
    derivatives of grains 0..n−1 (``corrected`` is filled by the run loop's correcting loop)."""
    cap = x.shape[0]
    rows = (np.empty((10, cap)), np.empty((4, cap)), np.empty((L.N_CORRECTED, cap)))
    load_rows(x, phi, rows, n)
    return rows


@njit(cache=True, error_model="numpy", **L.INNER)
def load_rows(x, phi, rows, n):
    """Copy the derivatives of grains 0..n−1 into ``rows``."""
    lin, ang = rows[0], rows[1]
    for i in range(n):
        for k in range(5):
            lin[2 * k, i] = x[i, k, 0]
            lin[2 * k + 1, i] = x[i, k, 1]
        for k in range(4):
            ang[k, i] = phi[i, k + 1]


@njit(cache=True, error_model="numpy", **L.ENTRY)
def store_rows(rows, alive, x, phi, n):
    """Copy the derivatives of the live grains among 0..n−1 back from ``rows``."""
    lin, ang = rows[0], rows[1]
    for i in range(n):
        if alive[i]:
            for k in range(5):
                x[i, k, 0] = lin[2 * k, i]
                x[i, k, 1] = lin[2 * k + 1, i]
            for k in range(4):
                phi[i, k + 1] = ang[k, i]


@njit(cache=True, inline="always")
def _taylor_axis(lin, d, i):
    x0, x1, x2, x3, x4 = lin[d, i], lin[2 + d, i], lin[4 + d, i], lin[6 + d, i], lin[8 + d, i]
    lin[d, i] = x0 + x1 + x2 + x3 + x4
    lin[2 + d, i] = x1 + 2.0 * x2 + 3.0 * x3 + 4.0 * x4
    lin[4 + d, i] = x2 + 3.0 * x3 + 6.0 * x4
    lin[6 + d, i] = x3 + 4.0 * x4


@njit(cache=True, error_model="numpy", **L.INNER)
def gear_predict(rows, n):
    """Taylor-predict every grain one step ahead (Pascal's triangle on scaled derivatives)."""
    lin, ang = rows[0], rows[1]
    for i in range(n):
        _taylor_axis(lin, 0, i)
        _taylor_axis(lin, 1, i)
        p1, p2, p3, p4 = ang[0, i], ang[1, i], ang[2, i], ang[3, i]
        ang[0, i] = p1 + 2.0 * p2 + 3.0 * p3 + 4.0 * p4
        ang[1, i] = p2 + 3.0 * p3 + 6.0 * p4
        ang[2, i] = p3 + 4.0 * p4


@njit(cache=True, inline="always")
def _gear_axis(lin, d, i, acceleration, half_dt2, predict):
    """Correct grain i along axis d with its acceleration (m/s²) and, when ``predict``, predict
    it for the next step. Returns the corrected position (m) and Δt·v (m)."""
    c = acceleration * half_dt2 - lin[4 + d, i]
    y0 = lin[d, i] + GEAR_C0 * c
    y1 = lin[2 + d, i] + GEAR_C1 * c
    y2 = lin[4 + d, i] + c
    y3 = lin[6 + d, i] + GEAR_C3 * c
    y4 = lin[8 + d, i] + GEAR_C4 * c
    if predict:
        lin[d, i] = y0 + y1 + y2 + y3 + y4
        lin[2 + d, i] = y1 + 2.0 * y2 + 3.0 * y3 + 4.0 * y4
        lin[4 + d, i] = y2 + 3.0 * y3 + 6.0 * y4
        lin[6 + d, i] = y3 + 4.0 * y4
    else:
        lin[d, i] = y0
        lin[2 + d, i] = y1
        lin[4 + d, i] = y2
        lin[6 + d, i] = y3
    lin[8 + d, i] = y4
    return y0, y1


@njit(cache=True, inline="always")
def gear_grain(rows, i, ax, ay, alpha, half_dt2, predict):
    """Correct grain i with the accelerations (m/s², rad/s²) found at its predicted state and,
    when ``predict``, predict it for the next step (the corrected values held in registers).
    Returns the corrected position (m), Δt·v (m) and Δt·ω."""
    lin, ang = rows[0], rows[1]
    px, sx = _gear_axis(lin, 0, i, ax, half_dt2, predict)
    py, sy = _gear_axis(lin, 1, i, ay, half_dt2, predict)
    c = alpha * half_dt2 - ang[1, i]
    p1 = ang[0, i] + GEAR_C1 * c
    p2 = ang[1, i] + c
    p3 = ang[2, i] + GEAR_C3 * c
    p4 = ang[3, i] + GEAR_C4 * c
    if predict:
        ang[0, i] = p1 + 2.0 * p2 + 3.0 * p3 + 4.0 * p4
        ang[1, i] = p2 + 3.0 * p3 + 6.0 * p4
        ang[2, i] = p3 + 4.0 * p4
    else:
        ang[0, i] = p1
        ang[1, i] = p2
        ang[2, i] = p3
    ang[3, i] = p4
    return px, py, sx, sy, p1


@njit(cache=True, inline="always")
def _verlet_predict_grain(lin, ang, i):
    lin[2, i] += lin[4, i]
    lin[0, i] += lin[2, i]
    lin[2, i] += 2.0 * lin[4, i] - lin[6, i]
    lin[3, i] += lin[5, i]
    lin[1, i] += lin[3, i]
    lin[3, i] += 2.0 * lin[5, i] - lin[7, i]
    ang[0, i] += ang[1, i]
    ang[0, i] += 2.0 * ang[1, i] - ang[2, i]


@njit(cache=True, error_model="numpy", **L.INNER)
def verlet_predict(rows, n):
    """Half kick with the old acceleration and drift; then x1 is set provisionally to
    Δt·[v(t) + Δt(3a(t) − a(t − Δt))/2], the velocity the damping and friction forces see.
    Slot 3 keeps Δt²/2 · a(t − Δt)."""
    lin, ang = rows[0], rows[1]
    for i in range(n):
        _verlet_predict_grain(lin, ang, i)


@njit(cache=True, inline="always")
def verlet_grain(rows, i, ax, ay, alpha, half_dt2, predict):
    """Undo grain i's provisional velocity and apply the second half kick with the new
    accelerations (m/s², rad/s²); when ``predict``, then :func:`verlet_predict` it. Returns
    the corrected position (m), Δt·v (m) and Δt·ω."""
    lin, ang = rows[0], rows[1]
    new_x = ax * half_dt2
    new_y = ay * half_dt2
    new_phi = alpha * half_dt2
    lin[2, i] += lin[6, i] - 2.0 * lin[4, i] + new_x
    lin[3, i] += lin[7, i] - 2.0 * lin[5, i] + new_y
    ang[0, i] += ang[2, i] - 2.0 * ang[1, i] + new_phi
    lin[6, i] = lin[4, i]
    lin[7, i] = lin[5, i]
    ang[2, i] = ang[1, i]
    lin[4, i] = new_x
    lin[5, i] = new_y
    ang[1, i] = new_phi
    corrected = (lin[0, i], lin[1, i], lin[2, i], lin[3, i], ang[0, i])
    if predict:
        _verlet_predict_grain(lin, ang, i)
    return corrected
