"""What the run loop observes: the jam monitor (MODEL.md, "Jams and shakes") and the
coarse-grained fields (MODEL.md, "What is measured").

Per step the correcting pass calls :func:`count_monitor_regions` for every grain and the
fields pass :func:`accumulate_fields` for each live one (both inlined into their loops), then
the run loop calls :func:`jam_monitor` once, and :func:`close_field_window` at the end of each
field window.
"""

import math

from numba import njit

from . import layout as L


@njit(cache=True, inline="always")
def count_monitor_regions(qx, qy, vy, half_outlet, region_depth, fall_speed, arch_height,
                          region_count, above_count, in_hopper, counted):
    """Count a grain at (qx, qy) (hopper frame, m) falling at vertical velocity vy (hopper
    frame, m/s) into the monitor's tallies, if ``counted``: the grains falling through the
    region of depth ``region_depth`` just below the outlet, faster than ``fall_speed`` (m/s);
    the column over the opening up to ``arch_height`` (where an arch would stand); and the
    grains still in the hopper (y ≥ 0).

    Only falling grains are flow: the region starts at the rims' centre line, so a keystone
    wedged in the opening with its centre just below that line sits in the region, at rest,
    for as long as the jam lasts (docs/model.md, "Jams and shakes").

    Masks, not branches, so that the run loop's correcting pass, which calls this for every
    grain (``counted`` false for those that left), stays one vectorized loop."""
    over_opening = counted & (abs(qx) < half_outlet)
    region_count += over_opening & (qy < 0.0) & (qy > -region_depth) & (vy < -fall_speed)
    above_count += over_opening & (qy >= 0.0) & (qy < arch_height)
    in_hopper += counted & (qy >= 0.0)
    return region_count, above_count, in_hopper


@njit(cache=True, inline="always")
def accumulate_fields(field_acc, qx, qy, vx, vy, load_over_weight, fx_lo, fy_lo, fcell_inv,
                      fnx, fny):
    """Add a grain at (qx, qy) (hopper frame, m) with velocity (vx, vy) (m/s) and normal load in
    units of its weight to its field cell of the current window (outside the grid: nothing)."""
    cx = int(math.floor((qx - fx_lo) * fcell_inv))
    cy = int(math.floor((qy - fy_lo) * fcell_inv))
    if 0 <= cx < fnx and 0 <= cy < fny:
        c = cy * fnx + cx
        field_acc[c, 0] += 1.0
        field_acc[c, 1] += math.sqrt(vx * vx + vy * vy)
        field_acc[c, 2] += vx
        field_acc[c, 3] += vy
        field_acc[c, 4] += load_over_weight


@njit(cache=True, error_model="numpy", **L.ENTRY)
def censor_final_flow(fs, monitor, t):
    """Record the censored final flowing interval of a run that ends (empties or hits its time
    limit) while flowing: the flow is known to have lasted until a grain last fell through the
    region below the outlet (it may have been empty since, with a jam forming), or until t (s)
    without the monitor. The one home of this rule, for the kernel and the Python driver."""
    end = fs[L.F_LAST_OCCUPIED] if monitor else t
    fs[L.F_FINAL_FLOW] = max(end, fs[L.F_FLOW_START]) - fs[L.F_FLOW_START]


@njit(cache=True, error_model="numpy", **L.INNER)
def close_field_window(field_acc, field_stats):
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


@njit(cache=True, error_model="numpy", **L.ENTRY)
def jam_monitor(t, region_count, above_count, in_hopper, grains_logged, prm, iprm, fs, ist,
                jam_f, jam_i, shake_log):
    """The jam monitor's state machine (MODEL.md, "Jams and shakes"). Returns a status.

    ``grains_logged`` goes into a jam's log entry: the grains left in a discharge, the grains
    discharged so far in a recirculating run."""
    if region_count > 0:
        fs[L.F_LAST_OCCUPIED] = t
    phase = ist[L.S_PHASE]
    check_time = prm[L.P_CHECK_TIME]
    if phase == L.FLOWING:
        if t - fs[L.F_LAST_OCCUPIED] >= check_time:
            jam_start = fs[L.F_LAST_OCCUPIED]
            if above_count == 0 and iprm[L.I_SHAKE_STALLS] == 0:
                # Nothing rests over the opening: no arch holds the flow back, the grains left
                # cannot reach the outlet (e.g. the remnants on a flat floor). With
                # shake_stalls the stall is shaken like a jam instead, as the paper's monitor,
                # which sees only the empty region, would.
                fs[L.F_FINAL_FLOW] = jam_start - fs[L.F_FLOW_START]
                return L.STALLED
            k = ist[L.S_N_JAMS]
            jam_f[k, 0] = jam_start
            jam_f[k, 1] = t
            jam_f[k, 2] = jam_start - fs[L.F_FLOW_START]
            jam_i[k, 0] = 0
            jam_i[k, 1] = grains_logged
            ist[L.S_N_JAMS] = k + 1
            fs[L.F_FINAL_FLOW] = 0.0
            if 0 < iprm[L.I_TARGET_JAMS] <= k + 1:
                return L.JAM_TARGET
            if iprm[L.I_SHAKING] == 0:
                return L.JAMMED
            # The jam's shake count is written as each shake starts, so that it is right
            # also when the hopper empties during the shakes.
            jam_i[k, 0] = 1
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
            ist[L.S_PHASE] = L.FLOWING
            fs[L.F_FLOW_START] = fs[L.F_CHECK_START]
            # The grain that just passed the outlet is the flow, even while it is still slower
            # than the monitor's fall speed: without this the jam clock would run from before
            # the jam. (When every grain below the outlet counted, it was counted this step.)
            fs[L.F_LAST_OCCUPIED] = t
        elif t - fs[L.F_CHECK_START] >= check_time:
            if ist[L.S_SHAKES_THIS] >= iprm[L.I_MAX_SHAKES]:
                # A shaken stall that the shakes did not end: still nothing over the opening.
                return L.STALLED if above_count == 0 else L.UNJAMMABLE
            ist[L.S_SHAKES_THIS] += 1
            jam_i[k, 0] = ist[L.S_SHAKES_THIS]
            ist[L.S_PHASE] = L.SHAKING
            fs[L.F_SHAKE_START] = t
            shake_log[ist[L.S_N_SHAKES]] = t
            ist[L.S_N_SHAKES] += 1
    return L.RUNNING
