"""The compiled run loop: predict, (re)list, forces, correct, observe, for a chunk of steps.

The loop is here; what it calls lives by concept: contact forces in :mod:`kernel.forces`, the
contact law in :mod:`kernel.contacts`, the lists in :mod:`kernel.neighbours`, the shake in
:mod:`kernel.walls`, the jam monitor and field accumulation in :mod:`kernel.monitor`, the
integrators in :mod:`kernel.integrators`.

Two kernels serve every scene, one per integrator (a scene compiles only its own: each copy
of the vectorized corrector costs seconds of LLVM), made by one closure whose only captured
value is that boolean. STYLE.md measured closures recompiling in every process; this one
loads from Numba's on-disk cache, keyed by the boolean's value (measured with Numba 0.68.1,
and tested: ``test_the_run_loop_loads_from_the_numba_cache_in_a_fresh_process``). Friction,
springs, jam monitor, recirculation, shaking and fields are integer flags in ``iprm``, which
load from the cache in milliseconds. Work a scene does not need is skipped and its arrays are
allocated with length 0.

The kernel never raises: it returns a status code (``kernel.layout``), and the Python side turns
finished states into a result and errors into :class:`kernel.realization.KernelError`. Every
"grow a log" request is made at the start of a step, before the state changes, so the caller
can enlarge the array and call again without breaking bit-identity.

What makes it fast (measured one change at a time, BENCHMARKS.md): the grains are corrected,
predicted, checked and counted for the monitor in one loop with no branch, over
struct-of-arrays copies of their derivatives, which LLVM vectorizes; the force loop reads the
kinematics from rows that loop fills four grains a store; it makes flat passes over the pair
list instead of nesting a loop over each grain's partners (whose exits, like the touch test,
the processor mispredicts); indices loaded from lists are unsigned, because Numba guards every
access through a signed index it cannot prove non-negative with a compare-and-add for Python's
negative indexing; the lists are rebuilt on a tighter (and still safe) displacement test than
the usual one; and what would lengthen a contact's chain of dependent operations is taken off
it (the square root and the division of 1/|r| in a vectorized pass, reduced masses once per
rebuild). The contact loop is bound by latency and instruction count, not by memory: a step
of the default scene touches ~2.8 MB, but running its passes in cache-sized blocks gained
nothing (BENCHMARKS.md).
"""

import math

from llvmlite import ir
from numba import njit
from numba.core import types
from numba.extending import intrinsic

from . import layout as L
from .forces import add_contact_forces, new_work, refresh_work, store_kinematics
from .integrators import (gear_grain, gear_predict, load_rows, new_rows, store_rows, verlet_grain,
                          verlet_predict)
from .monitor import (accumulate_fields, censor_final_flow, close_field_window,
                      count_monitor_regions, jam_monitor)
from .neighbours import rebuild
from .walls import wall_motion

PARK_X = 1.0e3
"""Grains that left are parked at (PARK_X + id, 0), 1 m apart, far from everything, so that
stale list entries can never overlap; they are dropped at the next list rebuild."""


@intrinsic
def _float_bits(typingctx, value):
    """The bits of a float64, as an int64."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))
    return types.int64(types.float64), codegen


@intrinsic
def _bits_float(typingctx, bits):
    """The float64 with these bits (an int64)."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())
    return types.float64(types.int64), codegen


@njit(cache=True, inline="always")
def _order_key(value):
    """An int64 that orders as the float64 ``value`` does (−0 just before +0; its own inverse
    on the keys). Integer minima and maxima vectorize; without fast-math, which would also let
    the compiler drop the checks for NaN, floating ones do not."""
    return value ^ ((value >> 63) & 0x7FFFFFFFFFFFFFFF)


@njit(cache=True, error_model="numpy", **L.INNER)
def _box_from_keys(key_lo_x, key_hi_x, key_lo_y, key_hi_y):
    """The box (m) from the order keys of its bounds."""
    return (_bits_float(_order_key(key_lo_x)), _bits_float(_order_key(key_hi_x)),
            _bits_float(_order_key(key_lo_y)), _bits_float(_order_key(key_hi_y)))


INF_KEY = 0x7FF0000000000000
"""The order key of +inf (−INF_KEY − 1 is −inf's): the bounds of an empty box."""


@njit(cache=True, inline="always")
def _grow_box(lin, x_build, i, lo_x, hi_x, lo_y, hi_y):
    """Extend the bounding box [lo, hi] of the displacements since the list build (m) by grain
    i's. Branches, not min/max: once the first grains (sorted bottom up) have set the box they
    are rarely taken, and predicted."""
    ddx = lin[0, i] - x_build[i, 0]
    ddy = lin[1, i] - x_build[i, 1]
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
def _store_row_kinematics(rows, inv_dt, kin, i):
    """Copy grain i's position (m), velocity (m/s) and angular velocity (rad/s) from its
    (predicted) rows into its column of the kinematics array."""
    lin, ang = rows[0], rows[1]
    kin[L.K_X, i] = lin[0, i]
    kin[L.K_Y, i] = lin[1, i]
    kin[L.K_VX, i] = lin[2, i] * inv_dt
    kin[L.K_VY, i] = lin[3, i] * inv_dt
    kin[L.K_OMEGA, i] = ang[0, i] * inv_dt


@njit(cache=True, error_model="numpy", **L.INNER)
def _kinematics_and_box(rows, kin, x_build, alive, n, inv_dt):
    """Kinematics rows of the live grains, just predicted, and the box of their displacements
    since the list build (lo_x, hi_x, lo_y, hi_y)."""
    lo_x = math.inf
    hi_x = -math.inf
    lo_y = math.inf
    hi_y = -math.inf
    for i in range(n):
        if alive[i]:
            _store_row_kinematics(rows, inv_dt, kin, i)
            lo_x, hi_x, lo_y, hi_y = _grow_box(rows[0], x_build, i, lo_x, hi_x, lo_y, hi_y)
    return lo_x, hi_x, lo_y, hi_y


@njit(cache=True, inline="always")
def _correct_and_survey(rows, scratch, inv_mass, inv_inertia, alive, x_build, kin, n, gravity,
                        half_dt2, survey_constants, gear, predict):
    """Correct every grain with its force and torque (zeroed after) and, when ``predict``,
    predict it for the next step, storing its corrected state in ``rows[2]``; and tally the
    live grains' corrected states on the way: how many are not finite or out of the box, how
    many fell through the exit line (and the first and last of their rows, for
    :func:`_park_exits`), how many stay, how many of those are in the hopper (y ≥ 0), and the
    monitor's counts (:func:`kernel.monitor.count_monitor_regions`). When predicting, it also
    fills every grain's kinematics and returns the order keys (:func:`_order_key`) of the
    bounds of the staying grains' displacements since the list build (lo_x, hi_x, lo_y, hi_y).

    One loop over all grains with no branch, which LLVM vectorizes four grains an instruction.
    The grains that left are corrected too, without gravity: with no force on them they keep
    their parked rows bit for bit, and so their parked kinematics; they are masked out of the
    tallies. The forces are read through a flat view and zeroed after the loop: through
    force[i, d], whose row stride is known only at run time, LLVM vectorizes for a stride of
    one float, and the check of that fails at run time and sends every step down the scalar
    loop; zeroed in the loop, the two stores of a row are merged into a call to memset, which
    stops the vectorizer. Each grain's arithmetic is a scalar loop's, operation for operation
    (no fast-math), so the results are the same bits."""
    corrected = rows[2]
    force, torque = scratch[0], scratch[1]
    (disp_x, disp_y, inv_dt, wall_vy, half_outlet, region_depth, fall_speed, arch_height,
     exit_line, side_x, top_y) = survey_constants
    per_axis = force.reshape(-1)
    built = x_build.reshape(-1)
    lin = rows[0]
    lo_x = INF_KEY
    hi_x = -INF_KEY - 1
    lo_y = INF_KEY
    hi_y = -INF_KEY - 1
    faults = 0
    exits = 0
    first_exit = n
    last_exit = -1
    staying = 0
    in_hopper = 0
    region_count = 0
    above_count = 0
    for i in range(n):
        live = alive[i] != 0
        ax = per_axis[2 * i] * inv_mass[i]
        ay = per_axis[2 * i + 1] * inv_mass[i] - (gravity if live else 0.0)
        alpha = torque[i] * inv_inertia[i]
        if gear:
            px, py, sx, sy, spin = gear_grain(rows, i, ax, ay, alpha, half_dt2, predict)
        else:
            px, py, sx, sy, spin = verlet_grain(rows, i, ax, ay, alpha, half_dt2, predict)
        corrected[L.C_X, i] = px
        corrected[L.C_Y, i] = py
        corrected[L.C_VX, i] = sx
        corrected[L.C_VY, i] = sy
        corrected[L.C_SPIN, i] = spin

        qx = px - disp_x
        qy = py - disp_y
        # NaN fails every comparison, so a non-finite coordinate fails one of these.
        sound = (abs(qx) <= side_x) & (qy <= top_y) & (qy > -math.inf) & (abs(spin) < math.inf)
        faults += live & ~sound
        exiting = live & (qy < exit_line)
        exits += exiting
        first_exit = min(first_exit, i if exiting else n)
        last_exit = max(last_exit, i if exiting else -1)
        stays = live & ~exiting
        staying += stays
        region_count, above_count, in_hopper = count_monitor_regions(
            qx, qy, sy * inv_dt - wall_vy, half_outlet, region_depth, fall_speed, arch_height,
            region_count, above_count, in_hopper, stays)
        if predict:
            _store_row_kinematics(rows, inv_dt, kin, i)
            key_x = _order_key(_float_bits(lin[0, i] - built[2 * i]))
            key_y = _order_key(_float_bits(lin[1, i] - built[2 * i + 1]))
            lo_x = min(lo_x, key_x if stays else INF_KEY)
            hi_x = max(hi_x, key_x if stays else -INF_KEY - 1)
            lo_y = min(lo_y, key_y if stays else INF_KEY)
            hi_y = max(hi_y, key_y if stays else -INF_KEY - 1)
    force[:n] = 0.0
    torque[:n] = 0.0
    return (faults, exits, first_exit, last_exit, staying, in_hopper, region_count,
            above_count, lo_x, hi_x, lo_y, hi_y)


@njit(cache=True, error_model="numpy", **L.INNER)
def _gear_fused(rows, scratch, inv_mass, inv_inertia, alive, x_build, kin, n, gravity, half_dt2,
                survey_constants):
    """:func:`_correct_and_survey` for Gear, predicting the next step."""
    return _correct_and_survey(rows, scratch, inv_mass, inv_inertia, alive, x_build, kin, n,
                               gravity, half_dt2, survey_constants, True, True)


@njit(cache=True, error_model="numpy", **L.INNER)
def _gear_last(rows, scratch, inv_mass, inv_inertia, alive, x_build, kin, n, gravity, half_dt2,
               survey_constants):
    """:func:`_correct_and_survey` for Gear, without predicting."""
    return _correct_and_survey(rows, scratch, inv_mass, inv_inertia, alive, x_build, kin, n,
                               gravity, half_dt2, survey_constants, True, False)


@njit(cache=True, error_model="numpy", **L.INNER)
def _verlet_fused(rows, scratch, inv_mass, inv_inertia, alive, x_build, kin, n, gravity, half_dt2,
                  survey_constants):
    """:func:`_correct_and_survey` for velocity Verlet, predicting the next step."""
    return _correct_and_survey(rows, scratch, inv_mass, inv_inertia, alive, x_build, kin, n,
                               gravity, half_dt2, survey_constants, False, True)


@njit(cache=True, error_model="numpy", **L.INNER)
def _verlet_last(rows, scratch, inv_mass, inv_inertia, alive, x_build, kin, n, gravity, half_dt2,
                 survey_constants):
    """:func:`_correct_and_survey` for velocity Verlet, without predicting."""
    return _correct_and_survey(rows, scratch, inv_mass, inv_inertia, alive, x_build, kin, n,
                               gravity, half_dt2, survey_constants, False, False)


@njit(cache=True, error_model="numpy", **L.INNER)
def _first_fault(alive, corrected, n, survey_constants):
    """The error of the first live grain (in row order) whose corrected state is not finite
    (ERR_NONFINITE) or has left the box (ERR_ESCAPE); RUNNING if none."""
    disp_x, disp_y = survey_constants[0], survey_constants[1]
    side_x, top_y = survey_constants[9], survey_constants[10]
    for i in range(n):
        if not alive[i]:
            continue
        px = corrected[L.C_X, i]
        py = corrected[L.C_Y, i]
        if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(corrected[L.C_SPIN, i])):
            return L.ERR_NONFINITE
        if abs(px - disp_x) > side_x or py - disp_y > top_y:
            return L.ERR_ESCAPE
    return L.RUNNING


@njit(cache=True, error_model="numpy", **L.INNER)
def _park_exits(grains, rows, exit_time, kin, first, last, t, exit_y, disp_y, inv_dt, fs, ist):
    """Park the live grains among rows first..last that fell through the exit line (their
    derivatives, their rows and their kinematics), recording their exit time t (s)."""
    corrected = rows[2]
    x, phi, radius, mass, inv_mass, inv_inertia, grain_id, x_build, alive = grains
    for i in range(first, last + 1):
        if alive[i] and corrected[L.C_Y, i] - disp_y < exit_y:
            exit_time[grain_id[i]] = t
            ist[L.S_N_EXITS] += 1
            fs[L.F_EXIT_MASS] += mass[i]
            alive[i] = 0
            for k in range(5):
                x[i, k, 0] = 0.0
                x[i, k, 1] = 0.0
                phi[i, k] = 0.0
            x[i, 0, 0] = PARK_X + grain_id[i]
            store_kinematics(x, phi, inv_dt, kin, i)
            rows[0][:, i] = 0.0
            rows[1][:, i] = 0.0
            rows[0][0, i] = x[i, 0, 0]


@njit(cache=True, inline="always")
def _next_uniform(ist):
    """The next number in (0, 1) of the insertion places' generator (MINSTD, Park & Miller
    1988), its state in ist[S_RNG]: deterministic, so a recirculating run is reproducible and
    continues bit-identically from a checkpoint."""
    ist[L.S_RNG] = (ist[L.S_RNG] * 48271) % 2147483647
    return ist[L.S_RNG] / 2147483647.0


@njit(cache=True, **L.INNER)
def _landing_height(x_c, r, i, rows, radius, alive, n, wall_base, r_w, disp_x, disp_y):
    """Where a grain of radius r dropped at hopper-frame x_c would first touch a grain (other
    than i) or a wall particle: (hopper-frame height of its centre then (m), the row of the
    grain it would touch, −1 for a wall particle)."""
    corrected = rows[2]
    top = -math.inf
    under = -1
    for j in range(n):
        if alive[j] and j != i:
            dx = corrected[L.C_X, j] - disp_x - x_c
            reach = r + radius[j]
            if abs(dx) < reach:
                h = corrected[L.C_Y, j] - disp_y + math.sqrt(reach * reach - dx * dx)
                if h > top:
                    top = h
                    under = j
    for w in range(wall_base.shape[0]):
        dx = wall_base[w, 0] - x_c
        reach = r + r_w
        if abs(dx) < reach:
            h = wall_base[w, 1] + math.sqrt(reach * reach - dx * dx)
            if h > top:
                top = h
                under = -1
    return top, under


INSERT_TRIES = 16
"""Places drawn for a recirculated grain before it is put on whatever is under the last one."""
AIRBORNE_TIME = 0.05
"""A grain put back less than this long ago (s) may still be in the air: a place on top of it
is not on the surface, and is drawn again. Without this, grains put back onto grains still
falling onto the fill stacked into a column that rose out of a narrow hopper."""


@njit(cache=True, **L.INNER)
def _recirculate(grains, rows, exit_time, kin, first, last, t, exit_y, walls, prm, fs, ist):
    """Put the live grains among rows first..last that fell through the exit line back on the
    fill (a call, not inlined: it runs only when grains leave a recirculating hopper, and the
    run loop compiles faster without its loops): at rest, at a random x across the hopper,
    just above the highest grain or wall particle under it, provided that is no grain put back
    moments ago (a free place on the surface), recording their exit time t (s). The lists are
    rebuilt before the next force pass (the grains moved across the hopper)."""
    corrected = rows[2]
    x, phi, radius, mass, inv_mass, inv_inertia, grain_id, x_build, alive = grains
    wall_base = walls[0]
    disp_x = fs[L.F_DISP_X]
    disp_y = fs[L.F_DISP_Y]
    half_width = prm[L.P_INSERT_HALF_WIDTH]
    r_w = prm[L.P_WALL_RADIUS]
    n = ist[L.S_N]
    for i in range(first, last + 1):
        if alive[i] and corrected[L.C_Y, i] - disp_y < exit_y:
            ist[L.S_N_EXITS] += 1
            fs[L.F_EXIT_MASS] += mass[i]
            r = radius[i]
            x_c = 0.0
            top = 0.0
            for attempt in range(INSERT_TRIES):
                x_c = (2.0 * _next_uniform(ist) - 1.0) * (half_width - r)
                top, under = _landing_height(x_c, r, i, rows, radius, alive, n, wall_base, r_w,
                                             disp_x, disp_y)
                # (A grain never put back has a NaN exit time: it is part of the fill.)
                if under < 0 or not t - exit_time[grain_id[under]] < AIRBORNE_TIME:
                    break
            exit_time[grain_id[i]] = t
            # A hair above the surface (1 % of the radius): no overlap, a negligible drop.
            px, py = x_c + disp_x, top + 0.01 * r + disp_y
            for k in range(5):
                x[i, k, 0] = 0.0
                x[i, k, 1] = 0.0
                phi[i, k] = 0.0
            x[i, 0, 0] = px
            x[i, 0, 1] = py
            rows[0][:, i] = 0.0
            rows[1][:, i] = 0.0
            rows[0][0, i] = px
            rows[0][1, i] = py
            corrected[:, i] = 0.0
            corrected[L.C_X, i] = px
            corrected[L.C_Y, i] = py
            store_kinematics(x, phi, 1.0 / prm[L.P_DT], kin, i)
            ist[L.S_NEED_REBUILD] = 1


@njit(cache=True, error_model="numpy", **L.INNER)
def _fields(grains, rows, normal_load, field_acc, n, step_constants):
    """Add every live grain, in row order, to its field cell of the current window."""
    mass, alive = grains[3], grains[8]
    corrected = rows[2]
    inv_dt, gravity, disp_x, disp_y, fcell_inv, fx_lo, fy_lo, fnx, fny = step_constants
    for i in range(n):
        if alive[i]:
            accumulate_fields(field_acc, corrected[L.C_X, i] - disp_x,
                              corrected[L.C_Y, i] - disp_y, corrected[L.C_VX, i] * inv_dt,
                              corrected[L.C_VY, i] * inv_dt,
                              normal_load[i] / (mass[i] * gravity), fx_lo, fy_lo, fcell_inv,
                              fnx, fny)


def advance(grains, pairs, walls, scratch, logs, field_arrays, prm, iprm, fs, ist, step_stop):
    """Run steps until ``ist[S_STEP] == step_stop`` or the run ends. Returns a status code.

    The steps integrate struct-of-arrays copies of the grains' derivatives
    (:mod:`kernel.integrators`), made here and copied back on every return, so that the state
    (and a checkpoint of it) keeps its one layout. The integrator picks the compiled copy: a
    scene compiles only its own integrator's loops (each vectorized corrector costs seconds of
    LLVM; BENCHMARKS.md, "Numba compile time")."""
    x, phi, alive = grains[0], grains[1], grains[8]
    rows = new_rows(x, phi, ist[L.S_N])
    run = _steps_gear if iprm[L.I_INTEGRATOR] == L.GEAR4 else _steps_verlet
    status = run(grains, pairs, walls, scratch, logs, field_arrays, prm, iprm, fs, ist,
                 step_stop, rows)
    store_rows(rows, alive, x, phi, ist[L.S_N])
    return status


def _steps_with(gear: bool):
    """The run loop of :func:`advance`, compiled for one integrator: Gear if ``gear``, a
    constant of the closure, so Numba prunes the other integrator's branches before typing.
    (A closure, not an inlined function with a constant argument: Numba's inline pass, re-run
    over the caller after each inlining, took seconds of every cold compile.)"""

    @njit(cache=True, error_model="numpy", **L.ENTRY)
    def steps(grains, pairs, walls, scratch, logs, field_arrays, prm, iprm, fs, ist, step_stop,
              rows):
        """The steps of :func:`advance`, on the rows ``rows``."""
        x, phi, radius, mass, inv_mass, inv_inertia, grain_id, x_build, alive = grains
        force, torque, normal_load = scratch
        jam_f, jam_i, shake_log, samples, exit_time = logs
        field_acc, field_stats = field_arrays
        dt = prm[L.P_DT]
        inv_dt = 1.0 / dt
        half_dt2 = 0.5 * dt * dt
        gravity = prm[L.P_GRAVITY]
        lid = iprm[L.I_LID] == 1
        monitor = iprm[L.I_JAM] == 1 and not lid
        recirculate = iprm[L.I_RECIRCULATE] == 1 and not lid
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
                free = min(jam_f.shape[0] - ist[L.S_N_JAMS],
                           shake_log.shape[0] - ist[L.S_N_SHAKES],
                           samples.shape[0] - ist[L.S_N_SAMPLES])
                if free < 1:
                    return L.ERR_LOG_OVERFLOW
            t = (ist[L.S_STEP] + 1) * dt
            # A step that may detect a jam is not fused: the run pauses after it (JAM_SEEN) with
            # the grains corrected, where the arch is read (kernel.arches). Detection needs the
            # monitor region empty for check_time before this step's count.
            may_jam = (monitor and ist[L.S_PHASE] == L.FLOWING
                       and t - fs[L.F_LAST_OCCUPIED] >= prm[L.P_CHECK_TIME])
            fuse = free >= 2 and ist[L.S_STEP] + 1 < step_stop and not may_jam
            wall_motion(prm, iprm, fs, ist, t)

            n = ist[L.S_N]
            if not predicted:
                if gear:
                    gear_predict(rows, n)
                else:
                    verlet_predict(rows, n)
                lo_x, hi_x, lo_y, hi_y = _kinematics_and_box(rows, kin, x_build, alive, n, inv_dt)
            predicted = False
            wall_dx = fs[L.F_DISP_X] - fs[L.F_DISP_BUILD_X]
            wall_dy = fs[L.F_DISP_Y] - fs[L.F_DISP_BUILD_Y]
            box_x = max(hi_x, wall_dx) - min(lo_x, wall_dx)
            box_y = max(hi_y, wall_dy) - min(lo_y, wall_dy)
            if ist[L.S_NEED_REBUILD] == 1 or box_x * box_x + box_y * box_y > skin2:
                # The rebuild sorts the grains' own arrays; the rows are copied back and afresh.
                store_rows(rows, alive, x, phi, n)
                status = rebuild(grains, pairs, walls, prm, iprm, fs, ist)
                if status != L.RUNNING:
                    return status
                n = ist[L.S_N]
                load_rows(x, phi, rows, n)
                refresh_work(grains, pairs, prm, ist, work)

            status = add_contact_forces(grains, pairs, walls, scratch, work, prm, iprm, fs, ist)
            if status != L.RUNNING:
                return status

            disp_x = fs[L.F_DISP_X]
            disp_y = fs[L.F_DISP_Y]
            wall_vy = fs[L.F_WVEL_Y]
            survey_constants = (disp_x, disp_y, inv_dt, wall_vy, half_outlet, region_depth,
                                fall_speed, arch_height, -math.inf if lid else exit_y, side_x,
                                top_y)
            step = (rows, scratch, inv_mass, inv_inertia, alive, x_build, kin, n, gravity,
                    half_dt2, survey_constants)
            if gear:
                tallies = _gear_fused(*step) if fuse else _gear_last(*step)
            else:
                tallies = _verlet_fused(*step) if fuse else _verlet_last(*step)
            (faults, exits, first_exit, last_exit, n_alive, in_hopper, region_count, above_count,
             key_lo_x, key_hi_x, key_lo_y, key_hi_y) = tallies
            corrected = rows[2]
            if faults > 0:
                return _first_fault(alive, corrected, n, survey_constants)
            if exits > 0:
                if recirculate:
                    _recirculate(grains, rows, exit_time, kin, first_exit, last_exit, t, exit_y,
                                 walls, prm, fs, ist)
                else:
                    _park_exits(grains, rows, exit_time, kin, first_exit, last_exit, t, exit_y,
                                disp_y, inv_dt, fs, ist)
            if fuse:
                lo_x, hi_x, lo_y, hi_y = _box_from_keys(key_lo_x, key_hi_x, key_lo_y, key_hi_y)
                predicted = True
            if fields:
                _fields(grains, rows, normal_load, field_acc, n, (inv_dt, gravity, disp_x, disp_y,
                        fcell_inv, fx_lo, fy_lo, fnx, fny))
            ist[L.S_STEP] += 1
            ist[L.S_N_ALIVE] = n_alive
            ist[L.S_GRAIN_STEPS] += n_alive
            if lid:
                continue
            if t >= fs[L.F_NEXT_SAMPLE] - 0.5 * dt:
                # Recirculating, N stays put: the sample is the grains discharged so far instead.
                samples[ist[L.S_N_SAMPLES]] = ist[L.S_N_EXITS] if recirculate else n_alive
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
            jams_before = ist[L.S_N_JAMS]
            if monitor:
                # A grain put back on the fill is no grain that stayed: the post-shake check
                # counts the hopper's grains less those put back since opening.
                status = jam_monitor(t, region_count, above_count,
                                     in_hopper - (ist[L.S_N_EXITS] if recirculate else 0),
                                     ist[L.S_N_EXITS] if recirculate else n_alive, prm, iprm, fs,
                                     ist, jam_f, jam_i, shake_log)
                if status != L.RUNNING:
                    fs[L.F_END_TIME] = t
                    return status
            if 0 < iprm[L.I_TARGET_EXITS] <= ist[L.S_N_EXITS]:
                if ist[L.S_PHASE] == L.FLOWING:
                    censor_final_flow(fs, monitor, t)
                else:
                    fs[L.F_FINAL_FLOW] = 0.0
                fs[L.F_END_TIME] = t
                return L.EXIT_TARGET
            if ist[L.S_N_JAMS] > jams_before:
                return L.JAM_SEEN
        return L.CHUNK_DONE

    return steps


_steps_gear = _steps_with(True)
_steps_verlet = _steps_with(False)
