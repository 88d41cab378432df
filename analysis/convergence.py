"""Error against run time: standard errors of the headline statistics against core-hours.

For each grid point the finished realizations are taken in the order of their index
(``realization``, the order a campaign adds them) and, after each one, the relative standard
error of every headline statistic is recomputed from the realizations so far and set against
the core-hours spent on them (discharge ``wall_time`` plus the settling of the task's packing,
``packing_settle_wall_time``, even when the packing came from the cache: the cache moves that
cost, it does not remove it; a packing shared by several grid points is counted in each, as
the cost of that point's result on its own; ``settle_wall_time`` for tasks without it), one core
per task. This shows whether more realizations are worth their cost and how many are still needed.

The headline statistics, their relative standard errors, the 1/√r law behind "realizations
needed" and the cost of a realization are those of :mod:`analysis.precision` (their one home,
shared with the adaptive scheduler, :mod:`campaign.adaptive`).
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from . import data, precision

STATISTICS = precision.STATISTICS


def _relative_errors(ds: xr.Dataset, tasks: np.ndarray) -> dict[str, float]:
    return precision.relative_errors(ds["n_jams"].values[tasks], ds["mass_flux"].values[tasks],
                                     ds["empty_time"].values[tasks])


def _ordered_tasks(ds, point):
    tasks = data.tasks_of_point(ds, point)
    return tasks[np.argsort(ds["realization"].values[tasks], kind="stable")]


def _cost_hours(ds, tasks):
    def column(name):
        return ds[name].values[tasks] if name in ds else np.full(len(tasks), np.nan)

    return precision.realization_core_seconds(
        column("wall_time"), column("packing_settle_wall_time"),
        column("settle_wall_time")) / 3600.0


def history(ds: xr.Dataset) -> xr.Dataset:
    """Relative standard error of each statistic against core-hours, realization by realization.

    Returns
    -------
    xarray.Dataset
        On (``point``, ``statistic``, ``n_realizations``): ``relative_error`` (1); on
        (``point``, ``n_realizations``): ``core_hours`` (h, cumulative). NaN past a point's
        finished realizations.
    """
    pts = data.points(ds)
    r_max = int(max(pts["n_finished"].values.max(), 1)) if pts.sizes["point"] else 1
    rel = np.full((pts.sizes["point"], len(STATISTICS), r_max), np.nan)
    hours = np.full((pts.sizes["point"], r_max), np.nan)
    for i, point in enumerate(pts["point"].values):
        tasks = _ordered_tasks(ds, point)
        cost = np.cumsum(_cost_hours(ds, tasks))
        for r in range(1, tasks.size + 1):
            errors = _relative_errors(ds, tasks[:r])
            rel[i, :, r - 1] = [errors[s] for s in STATISTICS]
            hours[i, r - 1] = cost[r - 1]
    out = xr.Dataset(coords={**pts.coords, "statistic": list(STATISTICS),
                             "n_realizations": np.arange(1, r_max + 1)})
    out["relative_error"] = (("point", "statistic", "n_realizations"), rel,
                             {"units": "1", "long_name": "relative standard error"})
    out["core_hours"] = (("point", "n_realizations"), hours,
                         {"units": "h", "long_name": "core-hours spent"})
    return out


def plan(ds: xr.Dataset, target: float = 0.05) -> xr.Dataset:
    """Current relative errors and the realizations still needed for a target relative error.

    Parameters
    ----------
    ds : xarray.Dataset
        Campaign dataset.
    target : float
        Target relative standard error ε (e.g. 0.05 for 5 %).

    Returns
    -------
    xarray.Dataset
        On (``point``, ``statistic``): ``relative_error``, ``realizations_needed`` (total,
        ≥ current), ``more_realizations``, ``more_core_hours`` (h); on ``point``:
        ``n_realizations``, ``core_hours``, ``core_hours_per_realization``. NaN where the
        error is not yet defined (no jams, or a single realization).
    """
    pts = data.points(ds)
    n_points = pts.sizes["point"]
    rel = np.full((n_points, len(STATISTICS)), np.nan)
    n_real = np.zeros(n_points)
    spent = np.zeros(n_points)
    for i, point in enumerate(pts["point"].values):
        tasks = _ordered_tasks(ds, point)
        n_real[i] = tasks.size
        spent[i] = _cost_hours(ds, tasks).sum()
        if tasks.size:
            errors = _relative_errors(ds, tasks)
            rel[i] = [errors[s] for s in STATISTICS]
    with np.errstate(invalid="ignore", divide="ignore"):
        per_real = np.where(n_real > 0, spent / n_real, np.nan)
        needed = precision.realizations_needed(n_real[:, None], rel, target)
        more = needed - n_real[:, None]
        more_hours = more * per_real[:, None]
    out = xr.Dataset(coords={**pts.coords, "statistic": list(STATISTICS)})
    out["relative_error"] = (("point", "statistic"), rel, {"units": "1"})
    out["realizations_needed"] = (("point", "statistic"), needed, {"units": "1"})
    out["more_realizations"] = (("point", "statistic"), more, {"units": "1"})
    out["more_core_hours"] = (("point", "statistic"), more_hours, {"units": "h"})
    out["n_realizations"] = ("point", n_real, {"units": "1"})
    out["core_hours"] = ("point", spent, {"units": "h"})
    out["core_hours_per_realization"] = ("point", per_real, {"units": "h"})
    out.attrs["target"] = target
    return out
