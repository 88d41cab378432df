"""What a finished realization measured, computed from its state and logs (plain numpy).

Mass flux over the steady part of the discharge, the intervals jams and shakes stopped the
flow, the settled packing fraction, and the coarse-grained field maps.
"""

from __future__ import annotations

import math

import numpy as np

from . import layout as L
from . import state as S
from .scene import Scene


def field_maps(st: S.State) -> dict:
    """The coarse-grained fields of a finished run with fields on: cell edges (m), the number
    of windows each cell saw, and the mean and standard deviation over windows of the speed,
    v_x, v_y (m/s) and the pressure (normal load in units of the grain's weight); NaN in cells
    no window saw."""
    nx, ny = int(st["iprm"][L.I_FIELD_NX]), int(st["iprm"][L.I_FIELD_NY])
    cell = st["prm"][L.P_FIELD_CELL]
    x0, y0 = st["prm"][L.P_FIELD_X_LO], st["prm"][L.P_FIELD_Y_LO]
    stats = st["field_stats"].reshape(ny, nx, 9)
    windows = stats[..., 0]
    out = {"x_edges": x0 + cell * np.arange(nx + 1), "y_edges": y0 + cell * np.arange(ny + 1),
           "window_count": windows.astype(np.int64)}
    with np.errstate(invalid="ignore", divide="ignore"):
        for q, name in enumerate(("speed", "vx", "vy", "pressure")):
            mean = stats[..., 1 + q] / windows
            var = stats[..., 5 + q] / windows - mean**2
            out[f"{name}_mean"] = np.where(windows > 0, mean, np.nan)
            out[f"{name}_std"] = np.where(windows > 0, np.sqrt(np.maximum(var, 0.0)), np.nan)
    return out


def blocked_intervals(jam_time, shakes, shake_start, shake_period, end_time,
                      ended_in_jam=False):
    """[k, 2] intervals during which the flow was stopped: from each jam's start to the end of
    the last shake it took, or to the end of the run for the last jam when the run ended
    before its flow started again (``ended_in_jam``; a jam with no shake is always so)."""
    out = []
    s = 0
    last = len(jam_time) - 1
    for k, (start, n_shakes) in enumerate(zip(jam_time, shakes)):
        n_shakes = int(n_shakes)
        if n_shakes == 0 or s + n_shakes > len(shake_start) or (ended_in_jam and k == last):
            out.append((start, end_time))
            break
        s += n_shakes
        out.append((start, min(shake_start[s - 1] + shake_period, end_time)))
    return np.array(out).reshape(-1, 2)


def steady_mass_flux(exit_time, mass, blocked) -> float:
    """Mass flux (kg/s) between the 10 % and 90 % exit quantiles, over the flowing time of that
    interval (the time the flow was stopped by jams and shakes taken out). NaN with < 20 exits.
    """
    done = np.isfinite(exit_time)
    if done.sum() < 20:
        return math.nan
    order = np.argsort(exit_time[done])
    times = exit_time[done][order]
    masses = mass[done][order]
    k10 = int(0.1 * len(times))
    k90 = int(0.9 * len(times))
    t10, t90 = times[k10], times[k90]
    lost = 0.0
    for a, b in blocked:
        lost += max(0.0, min(b, t90) - max(a, t10))
    span = t90 - t10 - lost
    if span <= 0:
        return math.nan
    return float(masses[k10 + 1: k90 + 1].sum() / span)


def packing_fraction(st: S.State, scene: Scene) -> float:
    """Area fraction of the settled packing, counted by grain centres in a bulk box: two large
    diameters clear of the side walls, from two large diameters above the top of the inclined
    walls (or the outlet, if the fill does not reach above them) to four below the top of the
    fill. NaN when the fill is too shallow for such a box."""
    n = st["ist"][L.S_N]
    pos = st["x"][:n, 0]
    radius = st["radius"][:n]
    d_l = scene.large_diameter
    half = 0.5 * scene.hopper_width - 2 * d_l
    top = np.quantile(pos[:, 1], 0.98) - 4 * d_l
    bottom = float(st["incline_top"]) + 2 * d_l
    if top - bottom < 2 * d_l:
        bottom = 2 * d_l
        half = 0.5 * scene.outlet_width
    if top - bottom < 2 * d_l or half <= d_l:
        return math.nan
    inside = (np.abs(pos[:, 0]) < half) & (pos[:, 1] > bottom) & (pos[:, 1] < top)
    return float(np.sum(np.pi * radius[inside] ** 2) / (2 * half * (top - bottom)))
