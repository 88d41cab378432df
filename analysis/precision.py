"""The precision of the headline statistics of one grid point, from plain per-realization arrays.

The one home of these formulas: :mod:`analysis.convergence` (the report's "how many more
realizations" table and error-against-core-hours figure) and :mod:`campaign.adaptive` (the
scheduler that allocates realizations by them) both call this module. It needs only numpy (and
scipy for the Garwood bound), no dataset, so rank 0's scheduler can use it on running results.

Headline statistics (:data:`STATISTICS`) and their relative standard errors:

- ``mean_survival`` (censored exponential MLE, T/n) and ``jam_probability`` (jams per grain
  discharged): both rest on a Poisson count n of jams over an exposure, relative error 1/√n;
- ``mass_flux`` and ``empty_time``: sample means over realizations, s/(√r · |mean|).

The realizations needed for a target relative error ε follow from the 1/√r law,
r_needed = r (e_r/ε)². Where a point has seen no jam the relative error is undefined; the jam
probability is then bounded above by the one-sided Garwood bound −ln(1 − c)/E at confidence c
over the E grains discharged (≈ 3/E at 95 %), which falls as 1/E.
"""

from __future__ import annotations

import math

import numpy as np

STATISTICS = ("mean_survival", "jam_probability", "mass_flux", "empty_time")
"""The headline statistics of a grid point, in the order of the report's tables."""

JAM_STATISTICS = ("mean_survival", "jam_probability")
"""Statistics whose precision is that of the jam count."""


def relative_errors(n_jams, mass_flux, empty_time) -> dict[str, float]:
    """Relative standard errors of the headline statistics of one point.

    Parameters
    ----------
    n_jams : array_like [r]
        Jams of each finished realization.
    mass_flux : array_like [r]
        Steady mass flux of each realization, kg s⁻¹ (NaN where not measured).
    empty_time : array_like [r]
        Time to empty of each realization, s (NaN where it did not empty).

    Returns
    -------
    dict
        Statistic name -> relative standard error (1); NaN where undefined (no jam; fewer than
        two finite values; a zero mean).
    """
    total = float(np.nansum(np.asarray(n_jams, dtype=float)))
    poisson = 1.0 / math.sqrt(total) if total > 0 else math.nan
    out = {"mean_survival": poisson, "jam_probability": poisson}
    for name, values in (("mass_flux", mass_flux), ("empty_time", empty_time)):
        values = np.asarray(values, dtype=float)
        values = values[np.isfinite(values)]
        if values.size >= 2 and values.mean() != 0:
            out[name] = float(values.std(ddof=1) / math.sqrt(values.size) / abs(values.mean()))
        else:
            out[name] = math.nan
    return out


def realizations_needed(n_realizations, relative_error, target: float):
    """Total realizations for a relative error ``target`` by the 1/√r law, at least the
    ``n_realizations`` already run: ceil(r (e_r/ε)²). NaN where ``relative_error`` is."""
    n = np.asarray(n_realizations, dtype=float)
    with np.errstate(invalid="ignore"):
        needed = np.ceil(n * (np.asarray(relative_error, dtype=float) / target) ** 2)
        return np.maximum(needed, n)  # NaN stays NaN


def jam_probability_upper_bound(n_jams, grains_discharged, confidence: float = 0.95):
    """One-sided upper confidence bound on the jam probability per grain (Garwood).

    Parameters
    ----------
    n_jams : array_like
        Jams observed.
    grains_discharged : array_like
        Grains discharged over the same realizations (the exposure), > 0.
    confidence : float
        One-sided confidence level c; the bound is the upper end of the two-sided Garwood
        interval at level 2c − 1, χ²_c(2n + 2)/2E (= −ln(1 − c)/E for n = 0).

    Returns
    -------
    ndarray or float
        The bound, 1 per grain (inf for no exposure).
    """
    from analysis.glm import garwood_interval

    exposure = np.asarray(grains_discharged, dtype=float)
    _, _, high = garwood_interval(n_jams, np.where(exposure > 0, exposure, np.nan),
                                  2 * confidence - 1)
    high = np.where(exposure > 0, high, np.inf)
    return float(high) if high.ndim == 0 else high


def realization_core_seconds(wall_time, packing_settle_wall_time=math.nan,
                             settle_wall_time=math.nan):
    """Core-seconds one realization cost: its discharge ``wall_time`` plus the settling of its
    packing where that was settled (``packing_settle_wall_time``, even when this task took the
    packing from the cache: the cache moves that cost, it does not remove it), else this task's
    own ``settle_wall_time`` (task files written before the packing's cost was recorded; 0 for
    a cached packing, an undercount). All in s, array_like; NaN counts as 0."""
    wall = np.nan_to_num(np.asarray(wall_time, dtype=float))
    settle = np.asarray(packing_settle_wall_time, dtype=float)
    fallback = np.asarray(settle_wall_time, dtype=float)
    settle = np.nan_to_num(np.where(np.isfinite(settle), settle, fallback))
    total = wall + settle
    return float(total) if total.ndim == 0 else total
