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
