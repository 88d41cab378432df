"""The compiled run loop: predict, (re)list, forces, correct, observe, for a chunk of steps.

One module-level kernel serves every scene: the integrator, friction, springs, jam monitor,
shaking and fields are integer flags in ``iprm`` (STYLE.md: flags load from the cache in
milliseconds where closures or jitted-function arguments recompiled in every process). Work a
scene does not need is skipped and its arrays are allocated with length 0.

The kernel never raises: it returns a status code (``kernel.layout``), and the Python side turns
finished states into a result and errors into :class:`kernel.realization.KernelError`. Every
"grow a log" request is made at the start of a step, before the state changes, so the caller
can enlarge the array and call again without breaking bit-identity.

What makes it fast (measured one change at a time, BENCHMARKS.md): the force loop reads a
compact, flat kinematics array (one cache line a grain, offsets by shifts) that the corrector
fills as it goes; it makes flat passes over the pair list instead of nesting a loop over each
grain's partners (whose exits, like the touch test, the processor mispredicts); indices loaded
from lists are unsigned, because Numba guards every access through a signed index it cannot
prove non-negative with a compare-and-add for Python's negative indexing; and the lists are
rebuilt on a tighter (and still safe) displacement test than the usual one.
"""

import math

import numpy as np
from numba import njit

from . import layout as L
from .contacts import contact_force
from .integrators import (gear_correct, gear_correct_predict, gear_predict, verlet_correct,
                          verlet_predict)
from .neighbours import rebuild

PARK_X = 1.0e3
"""Grains that left are parked at (PARK_X + id, 0), 1 m apart, far from everything, so that
stale list entries can never overlap; they are dropped at the next list rebuild."""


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
def _store_kinematics(x, phi, inv_dt, kin, i):
    """Copy grain i's position (m), velocity (m/s) and angular velocity (rad/s) into its row of
    the compact kinematics array."""
    a = i * L.KIN_ROW
    kin[a + L.K_X] = x[i, 0, 0]
    kin[a + L.K_Y] = x[i, 0, 1]
    kin[a + L.K_VX] = x[i, 1, 0] * inv_dt
    kin[a + L.K_VY] = x[i, 1, 1] * inv_dt
    kin[a + L.K_OMEGA] = phi[i, 1] * inv_dt


@njit(cache=True, inline="always")
def _spring(xi, k, history):
    """The tangential spring (m) of list entry k; none without history."""
    if history:
        return xi[k, 0], xi[k, 1]
    return 0.0, 0.0


@njit(cache=True, inline="always")
def _grow_box(x, x_build, i, lo_x, hi_x, lo_y, hi_y):
    """Extend the bounding box [lo, hi] of the displacements since the list build (m) by grain
    i's. Branches, not min/max: once the first grains (sorted bottom up) have set the box they
    are rarely taken, and predicted."""
    ddx = x[i, 0, 0] - x_build[i, 0]
    ddy = x[i, 0, 1] - x_build[i, 1]
    if ddx < lo_x:
        lo_x = ddx
    if ddx > hi_x:
        hi_x = ddx
    if ddy < lo_y:
        lo_y = ddy
    if ddy > hi_y:
        hi_y = ddy
    return lo_x, hi_x, lo_y, hi_y


@njit(cache=True, error_model="numpy")
def _refresh_work(grains, pairs, prm, ist, work):
    """Fill the derived arrays the force loop reads (after a rebuild reordered the grains):
    every grain's kinematics row, with its radius (m) and inverse mass (1/kg), and the row
    (grain i) of every grain–grain and grain–wall list entry."""
    x, phi, radius, mass, inv_mass, inv_inertia, grain_id, x_build, alive = grains
    pair_start, pair_j, pair_xi, wpair_start, wpair_j, wpair_xi = pairs
    kin, pair_i, wpair_i, touching = work
    inv_dt = 1.0 / prm[L.P_DT]
    for i in range(ist[L.S_N]):
        _store_kinematics(x, phi, inv_dt, kin, i)
        kin[i * L.KIN_ROW + L.K_RADIUS] = radius[i]
        kin[i * L.KIN_ROW + L.K_INV_MASS] = inv_mass[i]
        for k in range(pair_start[i], pair_start[i + 1]):
            pair_i[k] = i
        for k in range(wpair_start[i], wpair_start[i + 1]):
            wpair_i[k] = i


@njit(cache=True, error_model="numpy")
def _new_work(grains, pairs, prm, ist):
    """Allocate and fill the derived work arrays of one :func:`advance` call. They are never
    saved: a checkpoint holds the state they are computed from."""
    x = grains[0]
    pair_j = pairs[1]
    work = (np.empty(x.shape[0] * L.KIN_ROW), np.empty(pair_j.shape[0], np.uint32),
            np.empty(pairs[4].shape[0], np.uint32), np.empty((pair_j.shape[0], 3), np.uint32))
    _refresh_work(grains, pairs, prm, ist, work)
    return work


@njit(cache=True, inline="always")
def _touching_pairs(kin, touching, n_touching, pair_xi, force, torque, normal_load, kn, kt,
                    gamma_n, mu, dt, limit, worst, status, friction, history, damped, fields):
    """Forces of the touching grain–grain pairs (the second pass of :func:`_forces`)."""
    for q in range(n_touching):
        k = touching[q, 0]
        i = touching[q, 1]
        j = touching[q, 2]
        a = i * L.KIN_ROW
        b = j * L.KIN_ROW
        dx = kin[a + L.K_X] - kin[b + L.K_X]
        dy = kin[a + L.K_Y] - kin[b + L.K_Y]
        ri = kin[a + L.K_RADIUS]
        rj = kin[b + L.K_RADIUS]
        sx, sy = _spring(pair_xi, k, history)
        fx, fy, ncf, fn, overlap, sx, sy = contact_force(
            dx, dy, dx * dx + dy * dy, kin[a + L.K_VX] - kin[b + L.K_VX],
            kin[a + L.K_VY] - kin[b + L.K_VY], ri, rj, kin[a + L.K_OMEGA], kin[b + L.K_OMEGA],
            1.0 / (kin[a + L.K_INV_MASS] + kin[b + L.K_INV_MASS]),
            kn, kt, gamma_n, mu, sx, sy, dt, friction, history, damped)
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


@njit(cache=True, error_model="numpy", fastmath={"contract", "arcp", "nsz"})
def _forces(grains, pairs, walls, scratch, work, prm, iprm, fs, ist):
    """Add the contact forces and torques on every grain, from the kinematics rows in
    ``work``, to ``force`` and ``torque`` (zero on entry: the corrector zeroes each grain's
    after reading it). Returns RUNNING or ERR_OVERLAP.

    Two flat passes over the pair list rather than a loop over grains with a loop over their
    partners: the first picks out the pairs that touch (branch-free, and forgets the springs of
    those that do not), the second computes only those. Both the partner-loop exits and the
    touch test (a third of the listed pairs do not touch) were branches the processor could not
    predict; without them a step of the default scene took 55 instead of 67 ns a grain.
    """
    mass = grains[3]
    _, pair_j, pair_xi, _, wpair_j, wpair_xi = pairs
    wall_base = walls[0]
    force, torque, normal_load = scratch
    kin, pair_i, wpair_i, touching = work
    n = ist[L.S_N]
    dt = prm[L.P_DT]
    kn = prm[L.P_KN]
    kt = prm[L.P_KT]
    gamma_n = prm[L.P_GAMMA_N]
    gamma_w = prm[L.P_GAMMA_W]
    mu = prm[L.P_MU]
    mu_w = prm[L.P_MU_W]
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
        a = i * L.KIN_ROW
        b = j * L.KIN_ROW
        dx = kin[a + L.K_X] - kin[b + L.K_X]
        dy = kin[a + L.K_Y] - kin[b + L.K_Y]
        reach = kin[a + L.K_RADIUS] + kin[b + L.K_RADIUS]
        touches = dx * dx + dy * dy < reach * reach
        touching[n_touching, 0] = k
        touching[n_touching, 1] = i
        touching[n_touching, 2] = j
        n_touching += touches
        if history:
            keep = 1.0 if touches else 0.0
            pair_xi[k, 0] *= keep
            pair_xi[k, 1] *= keep

    if friction and history and damped and not fields:
        # The usual scene (static friction, e < 1, no fields) gets a copy of the loop with these
        # flags as constants, which the compiler folds away: 3 % of a step.
        worst, status = _touching_pairs(kin, touching, n_touching, pair_xi, force, torque,
                                        normal_load, kn, kt, gamma_n, mu, dt, limit, worst,
                                        status, True, True, True, False)
    else:
        worst, status = _touching_pairs(kin, touching, n_touching, pair_xi, force, torque,
                                        normal_load, kn, kt, gamma_n, mu, dt, limit, worst,
                                        status, friction, history, damped, fields)

    # Few grains touch a wall: one pass, with the branch.
    for k in range(ist[L.S_N_WPAIRS]):
        i = wpair_i[k]
        w = wpair_j[k]
        a = i * L.KIN_ROW
        ri = kin[a + L.K_RADIUS]
        dx = kin[a + L.K_X] - (wall_base[w, 0] + disp_x)
        dy = kin[a + L.K_Y] - (wall_base[w, 1] + disp_y)
        reach = ri + r_w
        r2 = dx * dx + dy * dy
        if r2 >= reach * reach:
            if history:
                wpair_xi[k, 0] = 0.0
                wpair_xi[k, 1] = 0.0
            continue
        sx, sy = _spring(wpair_xi, k, history)
        fx, fy, ncf, fn, overlap, sx, sy = contact_force(
            dx, dy, r2, kin[a + L.K_VX] - wvx, kin[a + L.K_VY] - wvy,
            ri, r_w, kin[a + L.K_OMEGA], 0.0, mass[i],
            kn, kt, gamma_w, mu_w, sx, sy, dt, wall_friction, history, wall_damped)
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


@njit(cache=True, error_model="numpy")
def compute_forces(grains, pairs, walls, scratch, prm, iprm, fs, ist):
    """Contact forces and torques on every grain at the current state, through the current
    lists, into ``scratch`` (for validation and tests; :func:`advance` keeps its work arrays
    between steps). The springs and the overlap record are left as they were: a step would
    advance them, a look at the forces does not. Returns RUNNING or ERR_OVERLAP."""
    work = _new_work(grains, pairs, prm, ist)
    pair_start, pair_j, pair_xi, wpair_start, wpair_j, wpair_xi = pairs
    springs_kept = (pair_start, pair_j, pair_xi.copy(), wpair_start, wpair_j, wpair_xi.copy())
    worst = fs[L.F_MAX_OVERLAP]
    scratch[0][:] = 0.0
    scratch[1][:] = 0.0
    status = _forces(grains, springs_kept, walls, scratch, work, prm, iprm, fs, ist)
    fs[L.F_MAX_OVERLAP] = worst
    return status


@njit(cache=True, inline="always")
def _wall_motion(prm, iprm, fs, ist, t):
    """Set the walls' shake displacement (m) and velocity (m/s) at time t."""
    if ist[L.S_PHASE] == L.SHAKING and iprm[L.I_LID] == 0:
        period = prm[L.P_SHAKE_PERIOD]
        w = 2.0 * math.pi / period
        s = t - fs[L.F_SHAKE_START]
        a = prm[L.P_SHAKE_AMPLITUDE] * math.sin(w * s)
        v = prm[L.P_SHAKE_AMPLITUDE] * w * math.cos(w * s)
        fs[L.F_DISP_X] = a * prm[L.P_SHAKE_DX]
        fs[L.F_DISP_Y] = a * prm[L.P_SHAKE_DY]
        fs[L.F_WVEL_X] = v * prm[L.P_SHAKE_DX]
        fs[L.F_WVEL_Y] = v * prm[L.P_SHAKE_DY]
    else:
        fs[L.F_DISP_X] = 0.0
        fs[L.F_DISP_Y] = 0.0
        fs[L.F_WVEL_X] = 0.0
        fs[L.F_WVEL_Y] = 0.0


@njit(cache=True, error_model="numpy")
def _close_field_window(field_acc, field_stats):
    """Fold one window's cell averages into the running mean and variance sums."""
    for c in range(field_acc.shape[0]):
        count = field_acc[c, 0]
        if count > 0:
            field_stats[c, 0] += 1.0
            for q in range(4):
                m = field_acc[c, 1 + q] / count
                field_stats[c, 1 + q] += m
                field_stats[c, 5 + q] += m * m
        for q in range(5):
            field_acc[c, q] = 0.0


@njit(cache=True, error_model="numpy")
def _monitor(t, region_count, above_count, in_hopper, n_alive, prm, iprm, fs, ist, jam_f, jam_i,
             shake_log):
    """The jam monitor's state machine (MODEL.md, "Jams and shakes"). Returns a status."""
    if region_count > 0:
        fs[L.F_LAST_OCCUPIED] = t
    phase = ist[L.S_PHASE]
    check_time = prm[L.P_CHECK_TIME]
    if phase == L.FLOWING:
        if t - fs[L.F_LAST_OCCUPIED] >= check_time:
            jam_start = fs[L.F_LAST_OCCUPIED]
            if above_count == 0:
                # Nothing rests over the opening: no arch holds the flow back, the grains left
                # cannot reach the outlet (e.g. the remnants on a flat floor).
                fs[L.F_FINAL_FLOW] = jam_start - fs[L.F_FLOW_START]
                return L.STALLED
            k = ist[L.S_N_JAMS]
            jam_f[k, 0] = jam_start
            jam_f[k, 1] = t
            jam_f[k, 2] = jam_start - fs[L.F_FLOW_START]
            jam_i[k, 0] = 0
            jam_i[k, 1] = n_alive
            ist[L.S_N_JAMS] = k + 1
            fs[L.F_FINAL_FLOW] = 0.0
            if iprm[L.I_SHAKING] == 0:
                return L.JAMMED
            ist[L.S_PHASE] = L.SHAKING
            ist[L.S_SHAKES_THIS] = 1
            fs[L.F_SHAKE_START] = t
            shake_log[ist[L.S_N_SHAKES]] = t
            ist[L.S_N_SHAKES] += 1
    elif phase == L.SHAKING:
        if t - fs[L.F_SHAKE_START] >= prm[L.P_SHAKE_PERIOD] - 0.5 * prm[L.P_DT]:
            fs[L.F_SHAKING_TIME] += t - fs[L.F_SHAKE_START]
            ist[L.S_PHASE] = L.CHECKING
            fs[L.F_CHECK_START] = t
            ist[L.S_HOPPER_AT_CHECK] = in_hopper
    else:  # CHECKING: did the shake restart the flow?
        # Restarted means a grain passed the outlet after the shake; grains the shake shook
        # loose may still be falling through the region below it and do not count.
        k = ist[L.S_N_JAMS] - 1
        if in_hopper < ist[L.S_HOPPER_AT_CHECK]:
            jam_i[k, 0] = ist[L.S_SHAKES_THIS]
            ist[L.S_PHASE] = L.FLOWING
            fs[L.F_FLOW_START] = fs[L.F_CHECK_START]
        elif t - fs[L.F_CHECK_START] >= check_time:
            if ist[L.S_SHAKES_THIS] >= iprm[L.I_MAX_SHAKES]:
                jam_i[k, 0] = ist[L.S_SHAKES_THIS]
                return L.UNJAMMABLE
            ist[L.S_SHAKES_THIS] += 1
            ist[L.S_PHASE] = L.SHAKING
            fs[L.F_SHAKE_START] = t
            shake_log[ist[L.S_N_SHAKES]] = t
            ist[L.S_N_SHAKES] += 1
    return L.RUNNING


@njit(cache=True, error_model="numpy")
def advance(grains, pairs, walls, scratch, logs, field_arrays, prm, iprm, fs, ist, step_stop):
    """Run steps until ``ist[S_STEP] == step_stop`` or the run ends. Returns a status code."""
    x, phi, radius, mass, inv_mass, inv_inertia, grain_id, x_build, alive = grains
    force, torque, normal_load = scratch
    jam_f, jam_i, shake_log, samples, exit_time = logs
    field_acc, field_stats = field_arrays
    dt = prm[L.P_DT]
    inv_dt = 1.0 / dt
    half_dt2 = 0.5 * dt * dt
    gravity = prm[L.P_GRAVITY]
    gear = iprm[L.I_INTEGRATOR] == L.GEAR4
    lid = iprm[L.I_LID] == 1
    monitor = iprm[L.I_JAM] == 1 and not lid
    fields = iprm[L.I_FIELDS] == 1 and not lid
    skin2 = prm[L.P_SKIN] ** 2
    half_outlet = prm[L.P_HALF_OUTLET]
    region_depth = prm[L.P_REGION_DEPTH]
    arch_height = prm[L.P_ARCH_HEIGHT]
    exit_y = prm[L.P_EXIT_Y]
    side_x = prm[L.P_SIDE_X]
    top_y = prm[L.P_TOP_Y]
    fcell_inv = 1.0 / prm[L.P_FIELD_CELL]
    fx_lo = prm[L.P_FIELD_X_LO]
    fy_lo = prm[L.P_FIELD_Y_LO]
    fnx = iprm[L.I_FIELD_NX]
    fny = iprm[L.I_FIELD_NY]

    # The predictor of the next step is fused into the corrector loop of this one (one pass
    # over the grains instead of two); ``predicted`` says the grains are already predicted. A
    # chunk that reaches step_stop ends corrected, so chunking never changes a result; a run
    # that ends (empty, jammed, stalled, unjammable) or fails mid-chunk is left predicted one
    # step ahead, which nothing reads (results come from the logs, not the final positions).
    work = _new_work(grains, pairs, prm, ist)
    kin = work[0]
    force[:] = 0.0
    torque[:] = 0.0
    predicted = False
    # Bounding box [lo, hi] of the grains' displacements since the last list build (m). Two
    # displacements differ by at most its diagonal, so while the diagonal (the walls' own
    # displacement counted in) is below the skin, no pair has closed by a full skin. The usual
    # test, twice the largest displacement, rebuilds half as often again in a discharge: the
    # bulk barely moves while the grains below the outlet fall fast (26 -> 17 rebuilds per
    # 1000 steps of the benchmark).
    lo_x = 0.0
    hi_x = 0.0
    lo_y = 0.0
    hi_y = 0.0
    while ist[L.S_STEP] < step_stop:
        # Room in every log: one entry per step at most, asked for before the state changes.
        # Fusing is allowed only with room for the next step as well.
        free = 3
        if not lid:
            free = min(jam_f.shape[0] - ist[L.S_N_JAMS], shake_log.shape[0] - ist[L.S_N_SHAKES],
                       samples.shape[0] - ist[L.S_N_SAMPLES])
            if free < 1:
                return L.ERR_LOG_OVERFLOW
        fuse = free >= 2 and ist[L.S_STEP] + 1 < step_stop
        t = (ist[L.S_STEP] + 1) * dt
        _wall_motion(prm, iprm, fs, ist, t)

        n = ist[L.S_N]
        if not predicted:
            lo_x = math.inf
            hi_x = -math.inf
            lo_y = math.inf
            hi_y = -math.inf
            for i in range(n):
                if alive[i]:
                    if gear:
                        gear_predict(x, phi, i)
                    else:
                        verlet_predict(x, phi, i)
                    _store_kinematics(x, phi, inv_dt, kin, i)
                    lo_x, hi_x, lo_y, hi_y = _grow_box(x, x_build, i, lo_x, hi_x, lo_y, hi_y)
        predicted = False
        wall_dx = fs[L.F_DISP_X] - fs[L.F_DISP_BUILD_X]
        wall_dy = fs[L.F_DISP_Y] - fs[L.F_DISP_BUILD_Y]
        box_x = max(hi_x, wall_dx) - min(lo_x, wall_dx)
        box_y = max(hi_y, wall_dy) - min(lo_y, wall_dy)
        if ist[L.S_NEED_REBUILD] == 1 or box_x * box_x + box_y * box_y > skin2:
            status = rebuild(grains, pairs, walls, prm, iprm, fs, ist)
            if status != L.RUNNING:
                return status
            n = ist[L.S_N]
            _refresh_work(grains, pairs, prm, ist, work)

        status = _forces(grains, pairs, walls, scratch, work, prm, iprm, fs, ist)
        if status != L.RUNNING:
            return status

        region_count = 0
        above_count = 0
        in_hopper = 0
        n_alive = 0
        next_lo_x = math.inf
        next_hi_x = -math.inf
        next_lo_y = math.inf
        next_hi_y = -math.inf
        disp_x = fs[L.F_DISP_X]
        disp_y = fs[L.F_DISP_Y]
        for i in range(n):
            if not alive[i]:
                continue
            ax = force[i, 0] * inv_mass[i]
            ay = force[i, 1] * inv_mass[i] - gravity
            alpha = torque[i] * inv_inertia[i]
            force[i, 0] = 0.0
            force[i, 1] = 0.0
            torque[i] = 0.0
            # Correct this step and, when fusing, predict the next; (px, py) is the corrected
            # position, (sx, sy) and spin the corrected Δt·v and Δt·ω.
            if fuse and gear:
                # One pass over the derivatives, the corrected values held in registers.
                px, py, sx, sy, spin = gear_correct_predict(x, phi, i, ax, ay, alpha, half_dt2)
            else:
                if gear:
                    gear_correct(x, phi, i, ax, ay, alpha, half_dt2)
                else:
                    verlet_correct(x, phi, i, ax, ay, alpha, half_dt2)
                px, py, sx, sy, spin = x[i, 0, 0], x[i, 0, 1], x[i, 1, 0], x[i, 1, 1], phi[i, 1]
                if fuse:  # Verlet
                    verlet_predict(x, phi, i)
            if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(spin)):
                return L.ERR_NONFINITE
            qx = px - disp_x
            qy = py - disp_y
            if abs(qx) > side_x or qy > top_y:
                return L.ERR_ESCAPE
            if not lid and qy < exit_y:
                exit_time[grain_id[i]] = t
                alive[i] = 0
                for k in range(5):
                    x[i, k, 0] = 0.0
                    x[i, k, 1] = 0.0
                    phi[i, k] = 0.0
                x[i, 0, 0] = PARK_X + grain_id[i]
                _store_kinematics(x, phi, inv_dt, kin, i)
                continue
            n_alive += 1
            if monitor:
                if abs(qx) < half_outlet:
                    if qy < 0.0:
                        if qy > -region_depth:
                            region_count += 1
                    elif qy < arch_height:
                        above_count += 1
                if qy >= 0.0:
                    in_hopper += 1
            if fields:
                cx = int(math.floor((qx - fx_lo) * fcell_inv))
                cy = int(math.floor((qy - fy_lo) * fcell_inv))
                if 0 <= cx < fnx and 0 <= cy < fny:
                    c = cy * fnx + cx
                    vx = sx * inv_dt
                    vy = sy * inv_dt
                    field_acc[c, 0] += 1.0
                    field_acc[c, 1] += math.sqrt(vx * vx + vy * vy)
                    field_acc[c, 2] += vx
                    field_acc[c, 3] += vy
                    field_acc[c, 4] += normal_load[i] / (mass[i] * gravity)
            if fuse:
                _store_kinematics(x, phi, inv_dt, kin, i)
                next_lo_x, next_hi_x, next_lo_y, next_hi_y = _grow_box(
                    x, x_build, i, next_lo_x, next_hi_x, next_lo_y, next_hi_y)

        ist[L.S_STEP] += 1
        ist[L.S_N_ALIVE] = n_alive
        if fuse:
            predicted = True
            lo_x = next_lo_x
            hi_x = next_hi_x
            lo_y = next_lo_y
            hi_y = next_hi_y
        ist[L.S_GRAIN_STEPS] += n_alive
        if lid:
            continue
        if t >= fs[L.F_NEXT_SAMPLE] - 0.5 * dt:
            samples[ist[L.S_N_SAMPLES]] = n_alive
            ist[L.S_N_SAMPLES] += 1
            fs[L.F_NEXT_SAMPLE] += prm[L.P_SAMPLE_INTERVAL]
        if fields and t >= fs[L.F_NEXT_WINDOW] - 0.5 * dt:
            _close_field_window(field_acc, field_stats)
            fs[L.F_NEXT_WINDOW] += prm[L.P_FIELD_WINDOW]
        if n_alive == 0:
            if ist[L.S_PHASE] == L.FLOWING:
                end = fs[L.F_LAST_OCCUPIED] if monitor else t
                fs[L.F_FINAL_FLOW] = max(end, fs[L.F_FLOW_START]) - fs[L.F_FLOW_START]
            fs[L.F_END_TIME] = t
            return L.EMPTY
        if monitor:
            status = _monitor(t, region_count, above_count, in_hopper, n_alive, prm, iprm, fs,
                              ist, jam_f, jam_i, shake_log)
            if status != L.RUNNING:
                fs[L.F_END_TIME] = t
                return status
    return L.CHUNK_DONE
