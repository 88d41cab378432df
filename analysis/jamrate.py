"""Jam rate against elapsed time and against grains remaining: is it constant?

If jamming is a Poisson process, jams arrive at a constant rate per second of *flow*
whatever the time since opening and however much material is left. Both axes are binned per
grid point, and in each bin the jams n_b are counted against the flowing time spent there
E_b (s), so that jammed and shaking periods, and realizations that already emptied, do not
count as exposure:

- **elapsed time** t since opening: flowing intervals are [0, first jam), [restart, next jam),
  …, reconstructed from the jam log (``data.jammed_intervals``) and intersected with each bin;
- **grains remaining** N: the N(t) samples (``grains_remaining``) at flowing instants, each
  worth one ``sample_time`` step; a jam falls in the bin of its ``jam_grains_remaining``.

Bin edges are chosen so that every bin has the same exposure (they do not look at the jams),
so under a constant rate each bin expects the same count. Two likelihood-ratio tests of a
constant rate (Poisson, exposure as offset):

- **any change**: piecewise-constant rate against one rate, G = 2 Σ n_b ln(n_b/(λ̂E_b)),
  χ²(B − 1);
- **trend**: log-linear rate λ(u) = λ₀ e^{β u} against one rate, χ²(1), with u the bin's
  exposure-weighted centre — more powerful against a steady drift, and β gives its size
  (``trend`` = relative change of the rate per unit of the axis).

The verdict calls the rate "changing" when either test rejects at α/2 (Bonferroni).

References
----------
D. R. Cox & P. A. W. Lewis, The Statistical Analysis of Series of Events (Methuen 1966), ch. 3.
"""

from __future__ import annotations

import numpy as np
import xarray as xr
from scipy import stats

from . import data
from .glm import garwood_interval, poisson_fit, rate_ratio

AXES = {
    "time": ("s", "elapsed time since opening"),
    "grains": ("1", "grains remaining N"),
}


def fit(ds: xr.Dataset, axis: str = "time", n_bins: int = 5, confidence: float = 0.95,
        min_jams: int = 10) -> xr.Dataset:
    """Binned jam rate per grid point and tests of a constant rate.

    Parameters
    ----------
    ds : xarray.Dataset
        Campaign dataset.
    axis : {"time", "grains"}
        Elapsed time since opening, or grains remaining.
    n_bins : int
        Bins per point (equal exposure); fewer are used when a point has fewer than
        5 jams per bin on average, down to 2.
    confidence : float
        Level of the rate intervals (Garwood).
    min_jams : int
        Points with fewer jams are reported but not judged.

    Returns
    -------
    xarray.Dataset
        On (``point``, ``bin``): ``bin_low``, ``bin_high``, ``bin_centre`` (axis units),
        ``n_jams``, ``exposure`` (s of flow), ``rate`` (s⁻¹) with ``rate_low``/``_high``
        (NaN for unused bins); on ``point``: ``constant_rate``, ``lr_any``, ``pvalue_any``,
        ``trend``, ``trend_se``, ``pvalue_trend`` and ``verdict``.
    """
    if axis not in AXES:
        raise ValueError(f"axis must be one of {list(AXES)}, got {axis!r}")
    pts = data.points(ds)
    n_points = pts.sizes["point"]
    grid = {k: np.full((n_points, n_bins), np.nan) for k in (
        "bin_low", "bin_high", "bin_centre", "n_jams", "exposure", "rate", "rate_low",
        "rate_high")}
    per = {k: np.full(n_points, np.nan) for k in (
        "constant_rate", "lr_any", "pvalue_any", "trend", "trend_se", "pvalue_trend")}
    verdicts = []
    for i, point in enumerate(pts["point"].values):
        tasks = data.tasks_of_point(ds, point)
        if tasks.size == 0:
            verdicts.append("no finished realizations")
            continue
        values, weights, jam_values = _exposure_samples(ds, tasks, axis)
        n_total = jam_values.size
        if weights.sum() <= 0:
            verdicts.append("no flowing time recorded")
            continue
        per["constant_rate"][i] = n_total / weights.sum()
        if np.ptp(values) == 0:
            # A recirculating hopper holds its N: nothing to bin along it.
            verdicts.append(f"{AXES[axis][1]} does not change (a recirculating hopper?)")
            continue
        bins = int(np.clip(n_total // 5, 2, n_bins))
        edges = _equal_exposure_edges(values, weights, bins, axis)
        counts = np.histogram(jam_values, edges)[0].astype(float)
        exposure = np.histogram(values, edges, weights=weights)[0]
        centre = (np.histogram(values, edges, weights=weights * values)[0]
                  / np.where(exposure > 0, exposure, np.nan))
        rate, low, high = garwood_interval(counts, np.where(exposure > 0, exposure, np.nan),
                                           confidence)
        for name, v in (("bin_low", edges[:-1]), ("bin_high", edges[1:]), ("bin_centre", centre),
                        ("n_jams", counts), ("exposure", exposure), ("rate", rate),
                        ("rate_low", low), ("rate_high", high)):
            grid[name][i, :bins] = v
        if n_total == 0:
            verdicts.append("no jams: the rate is only bounded above")
            continue
        used = exposure > 0
        lam = n_total / exposure[used].sum()
        # Constant rate against one rate per bin: the likelihood-ratio (G) test of the counts
        # against their expectation λE under the constant rate, B − 1 degrees of freedom.
        test = stats.power_divergence(counts[used], lam * exposure[used],
                                      lambda_="log-likelihood")
        per["lr_any"][i], per["pvalue_any"][i] = test.statistic, test.pvalue
        trend = poisson_fit(counts[used], exposure[used],
                            np.column_stack([np.ones(used.sum()), centre[used]]),
                            scale_overdispersion=False)
        if trend.converged:
            flat_loglik = (counts[used] @ np.log(lam * exposure[used])
                           - n_total - _log_factorial(counts[used]))
            lr = max(2 * (trend.loglik - flat_loglik), 0.0)
            per["trend"][i], per["trend_se"][i] = trend.params[1], trend.stderr[1]
            per["pvalue_trend"][i] = stats.chi2.sf(lr, 1)
        verdicts.append(_verdict(n_total, min_jams, per["pvalue_any"][i],
                                 per["pvalue_trend"][i], per["trend"][i], axis,
                                 1 - confidence))
    units, long_name = AXES[axis]
    out = xr.Dataset(coords={**pts.coords, "bin": np.arange(n_bins)})
    for name, values in grid.items():
        u = {"n_jams": "1", "exposure": "s", "rate": "s-1", "rate_low": "s-1",
             "rate_high": "s-1"}.get(name, units)
        out[name] = (("point", "bin"), values, {"units": u})
    meta = {"constant_rate": ("s-1", "jams per second of flow"),
            "lr_any": ("1", "LR statistic, piecewise-constant vs constant rate"),
            "pvalue_any": ("1", "chi2(B-1) p-value"),
            "trend": (f"1/({units})" if units != "1" else "1", "d ln(rate)/d(axis)"),
            "trend_se": (f"1/({units})" if units != "1" else "1", "standard error of trend"),
            "pvalue_trend": ("1", "chi2(1) p-value of the trend")}
    for name, values in per.items():
        u, ln = meta[name]
        out[name] = ("point", values, {"units": u, "long_name": ln})
    out["verdict"] = ("point", np.array(verdicts, dtype=object))
    out.attrs.update(axis=axis, axis_units=units, axis_long_name=long_name,
                     confidence=confidence, min_jams=min_jams)
    return out


def shake_effect(ds: xr.Dataset, confidence: float = 0.95) -> xr.Dataset:
    """Does a shake change the jam rate after it? Per grid point, the jams per second of flow
    before a realization's first jam against those after its shakes.

    Before: each realization's first flowing interval, from opening to its first jam (to its
    end when it never jams), and the jams that end one (one per realization that jams). After:
    every later flowing interval and jam. Rates per second of flow need no care for censoring
    (an interval cut by the hopper's emptying is exposure without a jam); the two rates are
    compared by the exact conditional test of :func:`analysis.glm.rate_ratio`. The later
    intervals also lie later in the discharge, so read it beside the elapsed-time trend of
    :func:`fit`.

    Returns
    -------
    xarray.Dataset
        On ``point``: ``jams_before``, ``exposure_before`` (s), ``rate_before`` (s⁻¹),
        ``jams_after``, ``exposure_after``, ``rate_after``, ``rate_ratio`` (after/before) with
        ``rate_ratio_low``/``_high`` and ``pvalue`` (equal rates).
    """
    pts = data.points(ds)
    names = ("jams_before", "exposure_before", "rate_before", "jams_after", "exposure_after",
             "rate_after", "rate_ratio", "rate_ratio_low", "rate_ratio_high", "pvalue")
    out = {k: np.full(pts.sizes["point"], np.nan) for k in names}
    for i, point in enumerate(pts["point"].values):
        n = {"before": 0, "after": 0}
        exposure = {"before": 0.0, "after": 0.0}
        for k in data.tasks_of_point(ds, point):
            jammed = data.jammed_intervals(ds, k)
            end = float(ds["end_time"].values[k])
            starts = np.concatenate([[0.0], jammed[:, 1]])
            stops = np.concatenate([jammed[:, 0], [end]])
            flowing = np.maximum(stops - starts, 0.0)
            exposure["before"] += flowing[0]
            exposure["after"] += flowing[1:].sum()
            n["before"] += int(len(jammed) > 0)
            n["after"] += max(len(jammed) - 1, 0)
        for side in ("before", "after"):
            out[f"jams_{side}"][i] = n[side]
            out[f"exposure_{side}"][i] = exposure[side]
            if exposure[side] > 0:
                out[f"rate_{side}"][i] = n[side] / exposure[side]
        if exposure["before"] > 0 and exposure["after"] > 0:
            (out["rate_ratio"][i], out["rate_ratio_low"][i], out["rate_ratio_high"][i],
             out["pvalue"][i]) = rate_ratio(n["after"], exposure["after"], n["before"],
                                            exposure["before"], confidence)
    units = {"exposure_before": "s", "exposure_after": "s", "rate_before": "s-1",
             "rate_after": "s-1"}
    result = xr.Dataset(coords=pts.coords)
    for name, values in out.items():
        result[name] = ("point", values, {"units": units.get(name, "1")})
    result.attrs.update(confidence=confidence)
    return result


def _exposure_samples(ds, tasks, axis):
    """(values, weights, jam_values): exposure as weighted samples of the axis, and the jams.

    For ``time`` the samples are fine sub-intervals of each flowing interval (exact
    intersection with bins to within the sub-interval, 1/200 of the run); for ``grains``,
    the N(t) samples at flowing instants, weighted by the sampling step.
    """
    values, weights, jam_values = [], [], []
    sample_time = ds["sample_time"].values if "sample_time" in ds else np.zeros(0)
    for k in tasks:
        jammed = data.jammed_intervals(ds, k)
        end = float(ds["end_time"].values[k])
        jams = data.jams_of_tasks(ds, np.array([k]))
        if axis == "time":
            starts = np.concatenate([[0.0], jammed[:, 1]])
            stops = np.concatenate([jammed[:, 0], [end]])
            step = end / 200 if end > 0 else 1.0
            for a, b in zip(starts, stops):
                if b <= a:
                    continue
                m = max(int(np.ceil((b - a) / step)), 1)
                edges = np.linspace(a, b, m + 1)
                values.append(0.5 * (edges[1:] + edges[:-1]))
                weights.append(np.diff(edges))
            jam_values.append(ds["jam_time"].values[jams])
        else:
            if sample_time.size < 2:
                continue
            dt = np.diff(sample_time, append=sample_time[-1] + (sample_time[-1] - sample_time[-2]))
            n_left = ds["grains_remaining"].values[k].astype(float)
            # Samples inside [jam, restart) intervals, by a difference array (O(samples)).
            marks = np.zeros(sample_time.size + 1)
            np.add.at(marks, np.searchsorted(sample_time, jammed[:, 0], "left"), 1)
            np.add.at(marks, np.searchsorted(sample_time, jammed[:, 1], "left"), -1)
            inside = np.cumsum(marks[:-1]) > 0
            flowing = (sample_time < end) & (n_left > 0) & ~inside
            values.append(n_left[flowing])
            weights.append(dt[flowing])
            jam_values.append(ds["jam_grains_remaining"].values[jams].astype(float))
    cat = lambda parts: np.concatenate(parts) if parts else np.zeros(0)  # noqa: E731
    return cat(values), cat(weights), cat(jam_values)


def _equal_exposure_edges(values, weights, bins, axis):
    order = np.argsort(values)
    v, w = values[order], weights[order]
    cumulative = np.cumsum(w) / w.sum()
    inner = np.interp(np.arange(1, bins) / bins, cumulative, v)
    span = v[-1] - v[0]
    # Widen the outer edges so that jams at the extremes (e.g. N at a jam) fall inside: by half
    # a grain on the grains axis, by 1 % of the span (one N(t) sample at most) on the time axis.
    if axis == "grains":
        pad = 0.5
    else:
        pad = 0.01 * span if span > 0 else 1e-9
    return np.concatenate([[v[0] - pad], inner, [v[-1] + pad]])


def _log_factorial(n):
    from scipy import special

    return special.gammaln(np.asarray(n) + 1).sum()


def _verdict(n, min_jams, p_any, p_trend, trend, axis, alpha):
    what = "elapsed time" if axis == "time" else "grains remaining"
    if n < min_jams:
        return f"too few jams to decide ({int(n)} < {min_jams})"
    # Two tests of one hypothesis: each at α/2 (Bonferroni) keeps the verdict's size at α.
    if (np.isfinite(p_trend) and p_trend < alpha / 2) or (np.isfinite(p_any) and p_any < alpha / 2):
        direction = ""
        if np.isfinite(trend):
            direction = " (rate rises with " if trend > 0 else " (rate falls with "
            direction += what + ")"
        return (f"rate changes with {what}{direction}: p = {p_any:.2g} (any), "
                f"{p_trend:.2g} (trend)")
    return f"consistent with a constant rate: p = {p_any:.2g} (any), {p_trend:.2g} (trend)"
