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
prove non-negative with a compare-and-add for Python's negative indexing; and the lists are
rebuilt on a tighter (and still safe) displacement test than the usual one.
"""

import math

import numpy as np
from numba import njit

from . import layout as L
from .forces import add_contact_forces, new_work, refresh_work
from .integrators import (BLOCK, G_INV_INERTIA, G_INV_MASS, G_PHI, G_X, G_Y, LANES,
                          from_blocks, gear_correct_block, gear_predict_block, new_blocks, slot,
                          to_blocks, verlet_correct_block, verlet_predict_block)
from .monitor import (accumulate_fields, censor_final_flow, close_field_window,
                      count_monitor_regions, jam_monitor)
from .neighbours import rebuild
from .walls import wall_motion

PARK_X = 1.0e3
"""Grains that left are parked at (PARK_X + id, 0), 1 m apart, far from everything, so that
stale list entries can never overlap; they are dropped at the next list rebuild."""


@njit(cache=True, inline="always")
def _grow_box(g, o, x_build, i, lo_x, hi_x, lo_y, hi_y):
    """Extend the bounding box [lo, hi] of the displacements since the list build (m) by grain
    i's (at offset o of the block array). Branches, not min/max: once the first grains (sorted
    bottom up) have set the box they are rarely taken, and predicted."""
    ddx = g[o + G_X * LANES] - x_build[i, 0]
    ddy = g[o + G_Y * LANES] - x_build[i, 1]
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
def _store_kinematics(g, o, inv_dt, kin, i):
    """Copy grain i's position (m), velocity (m/s) and angular velocity (rad/s) from offset o of
    the block array into its row of the compact kinematics array."""
    a = i * L.KIN_ROW
    kin[a + L.K_X] = g[o + G_X * LANES]
    kin[a + L.K_Y] = g[o + G_Y * LANES]
    kin[a + L.K_VX] = g[o + (G_X + 1) * LANES] * inv_dt
    kin[a + L.K_VY] = g[o + (G_Y + 1) * LANES] * inv_dt
    kin[a + L.K_OMEGA] = g[o + G_PHI * LANES] * inv_dt


@njit(cache=True, inline="always")
def _park(g, o, phi, grain_id, i):
    """Park grain i, which left, at (PARK_X + id, 0) with all its derivatives 0."""
    for f in range(G_INV_MASS):
        g[o + f * LANES] = 0.0
    g[o + G_X * LANES] = PARK_X + grain_id[i]
    phi[i, 0] = 0.0


@njit(cache=True, inline="always")
def _correct_grain(g, o, corr, lane, i, force, torque, alive, half_dt2, gravity, inv_dt, gear,
                   predict, c):
    """Correct (and with ``predict`` predict) grain i at offset o of the block array, put its
    corrected position (m), Δt·v (m) and Δt·ω in lane ``lane`` of ``corr`` [5 · LANES], and
    classify it for the checks and the monitor, branch-free so that the loop over a block's
    lanes vectorizes. ``c`` holds the frame and the lines: (disp_x, disp_y, wall_vy, side_x,
    top_y, exit_line, half_outlet, region_depth, fall_speed, arch_height). Returns 0/1 flags:
    bad (non-finite or escaped), leaves (below the exit line), stays (alive and not leaving),
    and the monitor's three tallies for a grain that stays."""
    disp_x, disp_y, wall_vy, side_x, top_y, exit_line, half_outlet, region_depth, fall_speed, \
        arch_height = c
    live = alive[i] != 0
    inv_mass = g[o + G_INV_MASS * LANES]
    ax = force[2 * i] * inv_mass
    ay = force[2 * i + 1] * inv_mass - gravity
    alpha = torque[i] * g[o + G_INV_INERTIA * LANES]
    if gear:
        px, py, sx, sy, spin = gear_correct_block(g, o, ax, ay, alpha, half_dt2, live, predict)
    else:
        px, py, sx, sy, spin = verlet_correct_block(g, o, ax, ay, alpha, half_dt2, live,
                                                    predict)
    corr[lane] = px
    corr[LANES + lane] = py
    corr[2 * LANES + lane] = sx
    corr[3 * LANES + lane] = sy
    corr[4 * LANES + lane] = spin
    finite = math.isfinite(px) & math.isfinite(py) & math.isfinite(spin)
    qx = px - disp_x
    qy = py - disp_y
    escaped = (abs(qx) > side_x) | (qy > top_y)
    bad = live & ((not finite) | escaped)
    leaves = live & (qy < exit_line)
    stays = live & (not leaves)
    region, above, in_hopper = count_monitor_regions(qx, qy, sy * inv_dt - wall_vy, half_outlet,
                                                     region_depth, fall_speed, arch_height, 0, 0,
                                                     0)
    if not stays:
        region = above = in_hopper = 0
    return 1 if bad else 0, 1 if leaves else 0, 1 if stays else 0, region, above, in_hopper


@njit(cache=True, inline="always")
def _finish_block(g, base, corr, first, count, n_bad, n_leave, fuse, fields, t, inv_dt,
                  gravity, grains, exit_time, kin, normal_load, field_acc, c, fc, box):
    """The scalar part of the corrector for the block of ``count`` grains from grain
    ``first`` (at offset ``base``), while its data are in the L1 cache: the checks in grain
    order when the vectorized pass flagged one (the first bad grain decides the status, as if
    the grains were checked one by one), the grains that left, the fields, the kinematics
    rows and the displacement box. Returns the status and the box."""
    x, phi, radius, mass, inv_mass, inv_inertia, grain_id, x_build, alive = grains
    disp_x, disp_y, wall_vy, side_x, top_y, exit_line, half_outlet, region_depth, fall_speed, \
        arch_height = c
    fx_lo, fy_lo, fcell_inv, fnx, fny = fc
    lo_x, hi_x, lo_y, hi_y = box
    for lane in range(count):
        i = first + lane
        if not alive[i]:
            continue
        o = base + lane
        px = corr[lane]
        py = corr[LANES + lane]
        if n_bad > 0:
            if not (math.isfinite(px) and math.isfinite(py)
                    and math.isfinite(corr[4 * LANES + lane])):
                return L.ERR_NONFINITE, (lo_x, hi_x, lo_y, hi_y)
            if abs(px - disp_x) > side_x or py - disp_y > top_y:
                return L.ERR_ESCAPE, (lo_x, hi_x, lo_y, hi_y)
        if n_leave > 0 and py - disp_y < exit_line:
            exit_time[grain_id[i]] = t
            alive[i] = 0
            _park(g, o, phi, grain_id, i)
            _store_kinematics(g, o, inv_dt, kin, i)
            continue
        if fields:
            accumulate_fields(field_acc, px - disp_x, py - disp_y, corr[2 * LANES + lane] * inv_dt,
                              corr[3 * LANES + lane] * inv_dt,
                              normal_load[i] / (mass[i] * gravity), fx_lo, fy_lo, fcell_inv, fnx,
                              fny)
        if fuse:
            _store_kinematics(g, o, inv_dt, kin, i)
            lo_x, hi_x, lo_y, hi_y = _grow_box(g, o, x_build, i, lo_x, hi_x, lo_y, hi_y)
    return L.RUNNING, (lo_x, hi_x, lo_y, hi_y)


@njit(cache=True, inline="always")
def _correct_all(g, corr, n, force, torque, half_dt2, gravity, inv_dt, gear, predict, fuse,
                 fields, t, grains, exit_time, kin, normal_load, field_acc, c, fc):
    """Correct every grain, block by block: the vectorized pass over a block's lanes
    (:func:`_correct_grain`), then :func:`_finish_block` on the same block. Returns the status,
    the grains that stay, the monitor's tallies and the displacement box of the predicted
    grains (m)."""
    alive = grains[8]
    n_stay = 0
    region = 0
    above = 0
    in_hopper = 0
    box = (math.inf, -math.inf, math.inf, -math.inf)
    n_blocks = (n + LANES - 1) // LANES
    for b in range(n_blocks):
        base = b * BLOCK
        first = b * LANES
        n_bad = 0
        n_leave = 0
        if first + LANES <= n:
            count = LANES
            for lane in range(LANES):
                f0, f1, f2, f3, f4, f5 = _correct_grain(g, base + lane, corr, lane, first + lane,
                                                        force, torque, alive, half_dt2, gravity,
                                                        inv_dt, gear, predict, c)
                n_bad += f0
                n_leave += f1
                n_stay += f2
                region += f3
                above += f4
                in_hopper += f5
        else:
            count = n - first
            for lane in range(count):
                f0, f1, f2, f3, f4, f5 = _correct_grain(g, base + lane, corr, lane, first + lane,
                                                        force, torque, alive, half_dt2, gravity,
                                                        inv_dt, gear, predict, c)
                n_bad += f0
                n_leave += f1
                n_stay += f2
                region += f3
                above += f4
                in_hopper += f5
        if fuse or fields or n_bad > 0 or n_leave > 0:
            status, box = _finish_block(g, base, corr, first, count, n_bad, n_leave, fuse, fields,
                                        t, inv_dt, gravity, grains, exit_time, kin, normal_load,
                                        field_acc, c, fc, box)
            if status != L.RUNNING:
                return status, n_stay, region, above, in_hopper, box
    return L.RUNNING, n_stay, region, above, in_hopper, box


@njit(cache=True, error_model="numpy")
def advance(grains, pairs, walls, scratch, logs, field_arrays, prm, iprm, fs, ist, step_stop):
    """Run steps until ``ist[S_STEP] == step_stop`` or the run ends. Returns a status code.

    The steps integrate on a block copy of the grains' derivatives (``kernel.integrators``,
    LANES grains a block, each derivative of a block's grains contiguous), made here and
    copied back before returning, so that the corrector's loop vectorizes; the state keeps
    its ``x`` [n, 5, 2] and ``phi`` [n, 5]."""
    x, phi, radius, mass, inv_mass, inv_inertia, grain_id, x_build, alive = grains
    g = new_blocks(x.shape[0])
    to_blocks(g, x, phi, inv_mass, inv_inertia, ist[L.S_N])
    status = _steps(g, grains, pairs, walls, scratch, logs, field_arrays, prm, iprm, fs, ist,
                    step_stop)
    from_blocks(g, x, phi, ist[L.S_N])
    return status


@njit(cache=True, error_model="numpy")
def _steps(g, grains, pairs, walls, scratch, logs, field_arrays, prm, iprm, fs, ist, step_stop):
    """The steps of :func:`advance`, on the block array ``g`` (the grains' derivatives; ``x``
    and ``phi`` are brought up to date only around a list rebuild, which reorders them)."""
    x, phi, radius, mass, inv_mass, inv_inertia, grain_id, x_build, alive = grains
    force, torque, normal_load = scratch
    jam_f, jam_i, shake_log, samples, exit_time = logs
    field_acc, field_stats = field_arrays
    # Flat views: a 2D index multiplies by a row length Numba reads at run time, which the
    # vectorizer cannot turn into an interleaved load.
    force_flat = force.reshape(force.size)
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
    # While the lid is closed nothing leaves: an exit line no grain is below.
    exit_line = -math.inf if lid else exit_y
    side_x = prm[L.P_SIDE_X]
    top_y = prm[L.P_TOP_Y]
    fcell_inv = 1.0 / prm[L.P_FIELD_CELL]
    fx_lo = prm[L.P_FIELD_X_LO]
    fy_lo = prm[L.P_FIELD_Y_LO]
    fnx = iprm[L.I_FIELD_NX]
    fny = iprm[L.I_FIELD_NY]
    field_grid = (fx_lo, fy_lo, fcell_inv, fnx, fny)
    corr = np.empty(5 * LANES)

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
                    o = slot(i)
                    if gear:
                        gear_predict_block(g, o)
                    else:
                        verlet_predict_block(g, o)
                    _store_kinematics(g, o, inv_dt, kin, i)
                    lo_x, hi_x, lo_y, hi_y = _grow_box(g, o, x_build, i, lo_x, hi_x, lo_y, hi_y)
        predicted = False
        wall_dx = fs[L.F_DISP_X] - fs[L.F_DISP_BUILD_X]
        wall_dy = fs[L.F_DISP_Y] - fs[L.F_DISP_BUILD_Y]
        box_x = max(hi_x, wall_dx) - min(lo_x, wall_dx)
        box_y = max(hi_y, wall_dy) - min(lo_y, wall_dy)
        if ist[L.S_NEED_REBUILD] == 1 or box_x * box_x + box_y * box_y > skin2:
            # The rebuild sorts and lists from the state's arrays and reorders them.
            from_blocks(g, x, phi, n)
            status = rebuild(grains, pairs, walls, prm, iprm, fs, ist)
            n = ist[L.S_N]
            to_blocks(g, x, phi, inv_mass, inv_inertia, n)
            if status != L.RUNNING:
                return status
            refresh_work(grains, pairs, prm, ist, work)

        status = add_contact_forces(grains, pairs, walls, scratch, work, prm, iprm, fs, ist)
        if status != L.RUNNING:
            return status

        # Correct this step and, when fusing, predict the next: per block of grains, a
        # vectorized pass that also classifies them, then a scalar pass for what cannot be
        # vectorized (the kinematics rows, the displacement box, the fields, the grains that
        # left).
        lines = (fs[L.F_DISP_X], fs[L.F_DISP_Y], fs[L.F_WVEL_Y], side_x, top_y, exit_line,
                 half_outlet, region_depth, fall_speed, arch_height)
        if gear and fuse:
            status, n_alive, region_count, above_count, in_hopper, box = _correct_all(
                g, corr, n, force_flat, torque, half_dt2, gravity, inv_dt, True, True, True,
                fields, t, grains, exit_time, kin, normal_load, field_acc, lines, field_grid)
        elif gear:
            status, n_alive, region_count, above_count, in_hopper, box = _correct_all(
                g, corr, n, force_flat, torque, half_dt2, gravity, inv_dt, True, False, False,
                fields, t, grains, exit_time, kin, normal_load, field_acc, lines, field_grid)
        elif fuse:
            status, n_alive, region_count, above_count, in_hopper, box = _correct_all(
                g, corr, n, force_flat, torque, half_dt2, gravity, inv_dt, False, True, True,
                fields, t, grains, exit_time, kin, normal_load, field_acc, lines, field_grid)
        else:
            status, n_alive, region_count, above_count, in_hopper, box = _correct_all(
                g, corr, n, force_flat, torque, half_dt2, gravity, inv_dt, False, False, False,
                fields, t, grains, exit_time, kin, normal_load, field_acc, lines, field_grid)
        force[:n] = 0.0
        torque[:n] = 0.0
        if status != L.RUNNING:
            return status
        next_lo_x, next_hi_x, next_lo_y, next_hi_y = box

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
