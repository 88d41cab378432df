"""The compiled run loop: predict, (re)list, forces, correct, observe, for a chunk of steps.

The loop is here; what it calls lives by concept: contact forces in :mod:`kernel.forces`, the
contact law in :mod:`kernel.contacts`, the lists in :mod:`kernel.neighbours`, the shake in
:mod:`kernel.walls`, the jam monitor and field accumulation in :mod:`kernel.monitor`, the
integrators in :mod:`kernel.integrators`.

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
prove non-negative with a compare-and-add for Python's negative indexing; the lists are
rebuilt on a tighter (and still safe) displacement test than the usual one; and what would
lengthen a contact's chain of dependent operations is taken off it (the square root and the
division of 1/|r| in a vectorized pass, reduced masses once per rebuild). The step is bound by
latency and instruction count, not by memory: a step of the default scene touches ~2.8 MB, but
running its passes in cache-sized blocks gained nothing (BENCHMARKS.md).
"""

import math

from numba import njit

from . import layout as L
from .forces import add_contact_forces, new_work, refresh_work, store_kinematics
from .integrators import (gear_correct, gear_correct_predict, gear_predict, verlet_correct,
                          verlet_predict)
from .monitor import (accumulate_fields, censor_final_flow, close_field_window,
                      count_monitor_regions, jam_monitor)
from .neighbours import rebuild
from .walls import wall_motion

PARK_X = 1.0e3
"""Grains that left are parked at (PARK_X + id, 0), 1 m apart, far from everything, so that
stale list entries can never overlap; they are dropped at the next list rebuild."""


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


@njit(cache=True, inline="always")
def _correct(grains, scratch, exit_time, field_acc, kin, n, t, step_constants, fuse, gear, lid,
             monitor, fields):
    """Correct every live grain with its complete force and torque and (when fusing) predict
    it for the next step, parking the grains that fell through the exit line. Returns the
    status (RUNNING, ERR_NONFINITE or ERR_ESCAPE) and the tallies: the monitor's three counts,
    the live grains and the next step's displacement box (lo_x, hi_x, lo_y, hi_y)."""
    x, phi, radius, mass, inv_mass, inv_inertia, grain_id, x_build, alive = grains
    force, torque, normal_load = scratch
    (inv_dt, half_dt2, gravity, disp_x, disp_y, wall_vy, half_outlet, region_depth, fall_speed,
     arch_height, exit_y, side_x, top_y, fcell_inv, fx_lo, fy_lo, fnx, fny) = step_constants
    region_count = 0
    above_count = 0
    in_hopper = 0
    n_alive = 0
    next_lo_x = math.inf
    next_hi_x = -math.inf
    next_lo_y = math.inf
    next_hi_y = -math.inf
    tallies = (0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0)  # returned with an error; never read then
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
            return L.ERR_NONFINITE, tallies
        qx = px - disp_x
        qy = py - disp_y
        if abs(qx) > side_x or qy > top_y:
            return L.ERR_ESCAPE, tallies
        if not lid and qy < exit_y:
            exit_time[grain_id[i]] = t
            alive[i] = 0
            for k in range(5):
                x[i, k, 0] = 0.0
                x[i, k, 1] = 0.0
                phi[i, k] = 0.0
            x[i, 0, 0] = PARK_X + grain_id[i]
            store_kinematics(x, phi, inv_dt, kin, i)
            continue
        n_alive += 1
        if monitor:
            region_count, above_count, in_hopper = count_monitor_regions(
                qx, qy, sy * inv_dt - wall_vy, half_outlet, region_depth, fall_speed,
                arch_height, region_count, above_count, in_hopper)
        if fields:
            accumulate_fields(field_acc, qx, qy, sx * inv_dt, sy * inv_dt,
                              normal_load[i] / (mass[i] * gravity), fx_lo, fy_lo, fcell_inv,
                              fnx, fny)
        if fuse:
            store_kinematics(x, phi, inv_dt, kin, i)
            next_lo_x, next_hi_x, next_lo_y, next_hi_y = _grow_box(
                x, x_build, i, next_lo_x, next_hi_x, next_lo_y, next_hi_y)

    tallies = (region_count, above_count, in_hopper, n_alive, next_lo_x, next_hi_x, next_lo_y,
               next_hi_y)
    return L.RUNNING, tallies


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
    fall_speed = prm[L.P_FALL_SPEED]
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
    work = new_work(grains, pairs, prm, ist)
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
        wall_motion(prm, iprm, fs, ist, t)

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
                    store_kinematics(x, phi, inv_dt, kin, i)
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
            refresh_work(grains, pairs, prm, ist, work)

        status = add_contact_forces(grains, pairs, walls, scratch, work, prm, iprm, fs, ist)
        if status != L.RUNNING:
            return status

        disp_x = fs[L.F_DISP_X]
        disp_y = fs[L.F_DISP_Y]
        wall_vy = fs[L.F_WVEL_Y]
        step_constants = (inv_dt, half_dt2, gravity, disp_x, disp_y, wall_vy, half_outlet,
                          region_depth, fall_speed, arch_height, exit_y, side_x, top_y, fcell_inv,
                          fx_lo, fy_lo, fnx, fny)
        if fuse and monitor and not lid and not fields:
            # The usual steps (fused, monitored, no fields) get copies of the loop with these
            # flags as constants, which the compiler folds away: 1.7 % of a step. One copy per
            # integrator, so that the fast preset (Verlet) gains it too.
            if gear:
                status, tallies = _correct(grains, scratch, exit_time, field_acc, kin, n, t,
                                           step_constants, True, True, False, True, False)
            else:
                status, tallies = _correct(grains, scratch, exit_time, field_acc, kin, n, t,
                                           step_constants, True, False, False, True, False)
        else:
            status, tallies = _correct(grains, scratch, exit_time, field_acc, kin, n, t,
                                       step_constants, fuse, gear, lid, monitor, fields)
        if status != L.RUNNING:
            return status
        (region_count, above_count, in_hopper, n_alive, next_lo_x, next_hi_x, next_lo_y,
         next_hi_y) = tallies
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
            close_field_window(field_acc, field_stats)
            fs[L.F_NEXT_WINDOW] += prm[L.P_FIELD_WINDOW]
        if n_alive == 0:
            if ist[L.S_PHASE] == L.FLOWING:
                censor_final_flow(fs, monitor, t)
            fs[L.F_END_TIME] = t
            return L.EMPTY
        if monitor:
            status = jam_monitor(t, region_count, above_count, in_hopper, n_alive, prm, iprm, fs,
                              ist, jam_f, jam_i, shake_log)
            if status != L.RUNNING:
                fs[L.F_END_TIME] = t
                return status
    return L.CHUNK_DONE
