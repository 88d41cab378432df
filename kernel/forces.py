"""Contact forces of a step: the grain–grain and grain–wall loops over the neighbour lists.

The force loop reads a kinematics array (``work[0]``, [N_KIN, n]: position, velocity, spin
and radius, one row each, ``kernel.layout``'s K_ slots) that the run loop's vectorized
correcting loop fills, four grains a store; :func:`refresh_work` fills it afresh after a list
rebuild reordered the grains. (It used to be one row of 8 floats a grain, a cache line each:
as rows the force loop is as fast, and the correcting loop no longer needs a scalar pass to
fill it, BENCHMARKS.md.) The contact law itself is :func:`kernel.contacts.contact_force`.
"""

import math

import numpy as np
from numba import njit

from . import layout as L
from .contacts import contact_force
from .geometry import on_rim


@njit(cache=True, inline="always")
def _record_overlap(overlap, d_min, worst, limit, status):
    """Update the largest overlap over the smaller diameter seen so far, flagging one beyond
    the limit. The division happens only when the record is broken, which is rare."""
    if overlap > worst * d_min:
        worst = overlap / d_min
        if worst > limit:
            status = L.ERR_OVERLAP
    return worst, status


@njit(cache=True, inline="always")
def store_kinematics(x, phi, inv_dt, kin, i):
    """Copy grain i's position (m), velocity (m/s) and angular velocity (rad/s) into its column
    of the kinematics array."""
    kin[L.K_X, i] = x[i, 0, 0]
    kin[L.K_Y, i] = x[i, 0, 1]
    kin[L.K_VX, i] = x[i, 1, 0] * inv_dt
    kin[L.K_VY, i] = x[i, 1, 1] * inv_dt
    kin[L.K_OMEGA, i] = phi[i, 1] * inv_dt


@njit(cache=True, inline="always")
def _spring(xi, k, history):
    """The tangential spring (m) of list entry k; none without history."""
    if history:
        return xi[k, 0], xi[k, 1]
    return 0.0, 0.0


@njit(cache=True, error_model="numpy", **L.INNER)
def refresh_work(grains, pairs, prm, ist, work):
    """Fill the derived arrays the force loop reads (after a rebuild reordered the grains):
    every grain's kinematics, with its radius (m), the row (grain i) of every grain–grain and
    grain–wall list entry and the reduced mass (kg) of every grain–grain entry. The reduced
    mass is a division a touching pair used to repeat at every step; once per rebuild it is the
    same number (the same operands), and the force loop is 1.6 % faster (BENCHMARKS.md)."""
    x, phi, radius, mass, inv_mass, inv_inertia, grain_id, x_build, alive = grains
    pair_start, pair_j, pair_xi, wpair_start, wpair_j, wpair_xi = pairs
    kin, pair_i, wpair_i, pair_mbar = work[0], work[1], work[2], work[5]
    inv_dt = 1.0 / prm[L.P_DT]
    for i in range(ist[L.S_N]):
        store_kinematics(x, phi, inv_dt, kin, i)
        kin[L.K_RADIUS, i] = radius[i]
        for k in range(pair_start[i], pair_start[i + 1]):
            pair_i[k] = i
            pair_mbar[k] = 1.0 / (inv_mass[i] + inv_mass[pair_j[k]])
        for k in range(wpair_start[i], wpair_start[i + 1]):
            wpair_i[k] = i


@njit(cache=True, error_model="numpy", **L.INNER)
def new_work(grains, pairs, prm, ist):
    """Allocate and fill the derived work arrays of one :func:`kernel.engine.advance` call:
    the kinematics, the row of each grain–grain and grain–wall entry, the touching list
    (list entries), the touching pairs' r² (m², then 1/r, 1/m) and the reduced masses. They are
    never saved: a checkpoint holds the state they are computed from."""
    x = grains[0]
    pair_j = pairs[1]
    work = (np.empty((L.N_KIN, x.shape[0])), np.empty(pair_j.shape[0], np.uint32),
            np.empty(pairs[4].shape[0], np.uint32), np.empty(pair_j.shape[0], np.uint32),
            np.empty(pair_j.shape[0]), np.empty(pair_j.shape[0]))
    refresh_work(grains, pairs, prm, ist, work)
    return work


@njit(cache=True, inline="always")
def _touching_pairs(kin, touching, pair_i, pair_j, inv_distance, pair_mbar, n_touching, pair_xi,
                    force, torque, normal_load, kn, kt, gamma_n, mu, dt, limit, worst, status,
                    friction, history, damped, fields):
    """Forces of the touching grain–grain pairs (the last pass of :func:`add_contact_forces`):
    ``touching[q]`` is the list entry of touching pair q and ``inv_distance[q]`` its 1/|r_i − r_j|
    (1/m); ``pair_mbar`` holds the reduced mass (kg) of every list entry."""
    for q in range(n_touching):
        k = touching[q]
        i = pair_i[k]
        j = pair_j[k]
        dx = kin[L.K_X, i] - kin[L.K_X, j]
        dy = kin[L.K_Y, i] - kin[L.K_Y, j]
        ri = kin[L.K_RADIUS, i]
        rj = kin[L.K_RADIUS, j]
        sx, sy = _spring(pair_xi, k, history)
        fx, fy, ncf, fn, overlap, sx, sy = contact_force(
            dx, dy, dx * dx + dy * dy, inv_distance[q], kin[L.K_VX, i] - kin[L.K_VX, j],
            kin[L.K_VY, i] - kin[L.K_VY, j], ri, rj, kin[L.K_OMEGA, i], kin[L.K_OMEGA, j],
            pair_mbar[k], kn, kt, gamma_n, mu, sx, sy, dt, friction, history, damped)
        if history:
            pair_xi[k, 0], pair_xi[k, 1] = sx, sy
        force[i, 0] += fx
        force[i, 1] += fy
        force[j, 0] -= fx
        force[j, 1] -= fy
        torque[i] -= ri * ncf
        torque[j] -= rj * ncf
        if fields:
            normal_load[i] += fn
            normal_load[j] += fn
        worst, status = _record_overlap(overlap, 2.0 * min(ri, rj), worst, limit, status)

    return worst, status


@njit(cache=True, error_model="numpy", fastmath={"contract", "arcp", "nsz"}, **L.INNER)
def add_contact_forces(grains, pairs, walls, scratch, work, prm, iprm, fs, ist):
    """Add the contact forces and torques on every grain, from the kinematics in
    ``work``, to ``force`` and ``torque`` (zero on entry: the correcting loop zeroes them after
    reading them). Returns RUNNING or ERR_OVERLAP.

    Flat passes over the pair list rather than a loop over grains with a loop over their
    partners: the first picks out the pairs that touch (branch-free, and forgets the springs of
    those that do not), the second finds their 1/|r| (vectorized), the third computes only
    those pairs. Both the partner-loop exits and the touch test (a third of the listed pairs do
    not touch) were branches the processor could not predict; without them a step of the
    default scene took 55 instead of 67 ns a grain.
    """
    mass = grains[3]
    _, pair_j, pair_xi, _, wpair_j, wpair_xi = pairs
    wall_base = walls[0]
    force, torque, normal_load = scratch
    kin, pair_i, wpair_i, touching, inv_distance, pair_mbar = work
    n = ist[L.S_N]
    dt = prm[L.P_DT]
    kn = prm[L.P_KN]
    kt = prm[L.P_KT]
    gamma_n = prm[L.P_GAMMA_N]
    gamma_w = prm[L.P_GAMMA_W]
    mu = prm[L.P_MU]
    mu_w = prm[L.P_MU_W]
    mu_rim = prm[L.P_MU_RIM]
    rim_x = prm[L.P_RIM_X]
    rim_length = prm[L.P_RIM_LENGTH]
    r_w = prm[L.P_WALL_RADIUS]
    limit = prm[L.P_OVERLAP_LIMIT]
    friction = iprm[L.I_FRICTION] == 1
    wall_friction = iprm[L.I_WALL_FRICTION] == 1
    history = iprm[L.I_HISTORY] == 1
    fields = iprm[L.I_FIELDS] == 1
    damped = gamma_n > 0.0
    wall_damped = gamma_w > 0.0
    disp_x = fs[L.F_DISP_X]
    disp_y = fs[L.F_DISP_Y]
    wvx = fs[L.F_WVEL_X]
    wvy = fs[L.F_WVEL_Y]
    worst = fs[L.F_MAX_OVERLAP]
    status = L.RUNNING

    if fields:
        normal_load[:n] = 0.0

    n_touching = 0
    for k in range(ist[L.S_N_PAIRS]):
        i = pair_i[k]
        j = pair_j[k]
        dx = kin[L.K_X, i] - kin[L.K_X, j]
        dy = kin[L.K_Y, i] - kin[L.K_Y, j]
        reach = kin[L.K_RADIUS, i] + kin[L.K_RADIUS, j]
        r2 = dx * dx + dy * dy
        touches = r2 < reach * reach
        touching[n_touching] = k
        inv_distance[n_touching] = r2
        n_touching += touches
        if history:
            keep = 1.0 if touches else 0.0
            pair_xi[k, 0] *= keep
            pair_xi[k, 1] *= keep

    # 1/|r_i − r_j| of the touching pairs in a pass of its own. The square root and the division
    # were the head of a contact's chain of dependent operations, about 30 of its cycles; here
    # they run four at a time (the loop vectorizes) and off that chain: 6 % of a step.
    for q in range(n_touching):
        inv_distance[q] = 1.0 / math.sqrt(inv_distance[q])

    if friction and history and damped and not fields:
        # The usual scene (static friction, e < 1, no fields) gets a copy of the loop with these
        # flags as constants, which the compiler folds away: 3 % of a step.
        worst, status = _touching_pairs(kin, touching, pair_i, pair_j, inv_distance, pair_mbar,
                                        n_touching, pair_xi, force, torque, normal_load, kn, kt,
                                        gamma_n, mu, dt, limit, worst, status, True, True, True,
                                        False)
    else:
        worst, status = _touching_pairs(kin, touching, pair_i, pair_j, inv_distance, pair_mbar,
                                        n_touching, pair_xi, force, torque, normal_load, kn, kt,
                                        gamma_n, mu, dt, limit, worst, status, friction, history,
                                        damped, fields)

    # Few grains touch a wall: one pass, with the branch.
    for k in range(ist[L.S_N_WPAIRS]):
        i = wpair_i[k]
        w = wpair_j[k]
        ri = kin[L.K_RADIUS, i]
        dx = kin[L.K_X, i] - (wall_base[w, 0] + disp_x)
        dy = kin[L.K_Y, i] - (wall_base[w, 1] + disp_y)
        reach = ri + r_w
        r2 = dx * dx + dy * dy
        if r2 >= reach * reach:
            if history:
                wpair_xi[k, 0] = 0.0
                wpair_xi[k, 1] = 0.0
            continue
        sx, sy = _spring(wpair_xi, k, history)
        # The outlet's edge has its own friction (MODEL.md leaves the rim open; docs/model.md).
        rim = on_rim(wall_base[w, 0], wall_base[w, 1], rim_x, rim_length, r_w)
        mu_c = mu_rim if rim else mu_w
        fx, fy, ncf, fn, overlap, sx, sy = contact_force(
            dx, dy, r2, 1.0 / math.sqrt(r2), kin[L.K_VX, i] - wvx, kin[L.K_VY, i] - wvy,
            ri, r_w, kin[L.K_OMEGA, i], 0.0, mass[i],
            kn, kt, gamma_w, mu_c, sx, sy, dt, wall_friction, history, wall_damped)
        if history:
            wpair_xi[k, 0], wpair_xi[k, 1] = sx, sy
        force[i, 0] += fx
        force[i, 1] += fy
        torque[i] -= ri * ncf
        if fields:
            normal_load[i] += fn
        worst, status = _record_overlap(overlap, 2.0 * min(ri, r_w), worst, limit, status)
    fs[L.F_MAX_OVERLAP] = worst
    return status


@njit(cache=True, error_model="numpy", **L.ENTRY)
def compute_forces(grains, pairs, walls, scratch, prm, iprm, fs, ist):
    """Contact forces and torques on every grain at the current state, through the current
    lists, into ``scratch`` (for validation and tests; :func:`kernel.engine.advance` keeps its
    work arrays between steps). The springs and the overlap record are left as they were: a
    step would advance them, a look at the forces does not. Returns RUNNING or ERR_OVERLAP."""
    work = new_work(grains, pairs, prm, ist)
    pair_start, pair_j, pair_xi, wpair_start, wpair_j, wpair_xi = pairs
    springs_kept = (pair_start, pair_j, pair_xi.copy(), wpair_start, wpair_j, wpair_xi.copy())
    worst = fs[L.F_MAX_OVERLAP]
    scratch[0][:] = 0.0
    scratch[1][:] = 0.0
    status = add_contact_forces(grains, springs_kept, walls, scratch, work, prm, iprm, fs, ist)
    fs[L.F_MAX_OVERLAP] = worst
    return status
