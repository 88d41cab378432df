"""Mass flux: steady discharge rate per grid point and the 2D Beverloo law per curve.

**Steady-state rule.** Each task's ``mass_flux`` is computed by the kernel from its grains'
exit times: the mass that left between the 10 % and 90 % exit quantiles, divided by that
interval less the shaking time within it (docs/ARCHITECTURE.md, ``RunResult.mass_flux``). The
first and last 10 % of the discharge (the start-up transient and the emptying of the last
layers) are therefore excluded, and so are shakes. It is NaN for a task with fewer than 20
exits; such tasks are left out here.

**Per point** the flux is the mean over finished realizations (the realization is the
independent unit); its standard error is s/√r and its interval Student's t with r − 1 degrees
of freedom. A percentile bootstrap was used before: at the ~10 realizations an adaptive point
stops at it covered the truth in 91–92 % of synthetic campaigns for a nominal 95 %, as it is
too narrow by about √((r−1)/r)·z/t (docs/adaptive.md); the t interval restores 95 %.

**Beverloo law** (2D): V = C ρ_b √g (D − k d)^{3/2}, fitted per curve (one wall angle and one
value of every other grid axis) by least squares over the realizations
(:func:`scipy.optimize.curve_fit`), each with its own measured areal bulk density
(``bulk_density``, kg m⁻², the packing's ρ h φ) and mean diameter (``mean_diameter``), so the
fit uses what the packings were, not what was assumed. A realization's scatter is taken as
proportional to the flux and estimated from the residuals (see :func:`fit`); a lack-of-fit
F test says whether the law misses the point means beyond that scatter, and a free-exponent
fit V = A ρ_b √g (D − k d)^β tests the 3/2 power.

References
----------
W. A. Beverloo, H. A. Leniger, J. van de Velde, Chem. Eng. Sci. 15, 260 (1961).
L. Kondic, Granular Matter 16, 235 (2014), Fig. 10 (flux against D, k(θ)).
"""

from __future__ import annotations

import math

import numpy as np
import xarray as xr
from scipy import optimize, stats

from . import data

MIN_POINTS = 3
"""A Beverloo fit (two parameters) needs at least this many outlet widths."""


def per_point(ds: xr.Dataset, confidence: float = 0.95) -> xr.Dataset:
    """Mean mass flux per grid point with its Student t interval over realizations.

    Returns
    -------
    xarray.Dataset
        On ``point``: ``mass_flux`` (kg s⁻¹), ``mass_flux_se``, ``mass_flux_low``,
        ``mass_flux_high`` (Student t), ``n_flux`` (realizations with a flux),
        ``bulk_density`` (kg m⁻²) and ``mean_diameter`` (m), the point means of the
        measured packings.
    """
    pts = data.points(ds)
    n = pts.sizes["point"]
    out = {k: np.full(n, np.nan) for k in ("mass_flux", "mass_flux_se", "mass_flux_low",
                                            "mass_flux_high", "bulk_density", "mean_diameter")}
    counts = np.zeros(n, dtype=int)
    for i, point in enumerate(pts["point"].values):
        tasks = data.tasks_of_point(ds, point)
        flux = ds["mass_flux"].values[tasks].astype(float)
        good = np.isfinite(flux)
        flux = flux[good]
        counts[i] = flux.size
        if flux.size == 0:
            continue
        out["mass_flux"][i] = flux.mean()
        out["bulk_density"][i] = finite_mean(ds["bulk_density"].values[tasks][good])
        out["mean_diameter"][i] = finite_mean(ds["mean_diameter"].values[tasks][good])
        if flux.size >= 2:
            se, low, high = mean_interval(flux, confidence)
            out["mass_flux_se"][i], out["mass_flux_low"][i], out["mass_flux_high"][i] = \
                se, low, high
    result = xr.Dataset(coords=pts.coords)
    meta = {"mass_flux": ("kg s-1", "mean steady mass flux"),
            "mass_flux_se": ("kg s-1", "standard error over realizations, s/sqrt(r)"),
            "mass_flux_low": ("kg s-1", "Student t lower bound"),
            "mass_flux_high": ("kg s-1", "Student t upper bound"),
            "bulk_density": ("kg m-2", "measured areal bulk density"),
            "mean_diameter": ("m", "measured mean grain diameter")}
    for name, values in out.items():
        units, long_name = meta[name]
        result[name] = ("point", values, {"units": units, "long_name": long_name})
    result["n_flux"] = ("point", counts, {"units": "1", "long_name": "realizations with a flux"})
    result.attrs.update(confidence=confidence, interval="Student t, r - 1 degrees of freedom",
                        rule="kernel mass_flux: exits between the 10% and 90% quantiles, "
                             "shaking time excluded")
    return result


def mean_interval(values, confidence: float = 0.95) -> tuple[float, float, float]:
    """Standard error s/√r and Student t interval (r − 1 degrees of freedom) of the mean of
    realizations' fluxes (r ≥ 2 values, kg s⁻¹): (se, low, high). The interval
    :func:`per_point` reports."""
    values = np.asarray(values, dtype=float)
    low, high = stats.ttest_1samp(values, 0.0).confidence_interval(confidence)
    return float(stats.sem(values)), float(low), float(high)


def finite_mean(values) -> float:
    """Mean of the finite values, NaN when there are none (a scene too small for its packing
    fraction to be measured has NaN bulk density in every realization)."""
    values = np.asarray(values, float)
    finite = values[np.isfinite(values)]
    return float(finite.mean()) if finite.size else math.nan


def beverloo(outlet_width, C, k, bulk_density, diameter):
    """2D Beverloo flux V = C ρ_b √g (D − k d)^{3/2}, kg s⁻¹ (0 where D ≤ k d).

    Parameters
    ----------
    outlet_width : array_like
        D, m.
    C, k : float
        Dimensionless Beverloo constants.
    bulk_density : array_like
        Areal bulk density ρ_b, kg m⁻².
    diameter : array_like
        Mean grain diameter d, m.
    """
    from kernel.scene import GRAVITY  # here, not at the top: importing analysis loads no kernel

    gap = np.clip(np.asarray(outlet_width) - k * np.asarray(diameter), 0.0, None)
    return C * np.asarray(bulk_density) * np.sqrt(GRAVITY) * gap**1.5


def fit(ds: xr.Dataset, flux: xr.Dataset | None = None, confidence: float = 0.95) -> xr.Dataset:
    """Fit the 2D Beverloo law per curve (one wall angle, one value of each other axis).

    Every finished realization with a flux is one observation, with its own measured ρ_b and
    d. The scatter of a realization's flux is taken as proportional to the flux (constant
    relative error, σ_i = the mean flux of its point), and its size is estimated from the
    residuals, so the covariance is scaled by the residual variance and the intervals use
    Student's t with n − 2 degrees of freedom. (Weighting point means by their own bootstrap
    errors, estimated from a handful of realizations, gave intervals that covered the truth
    only ~90 % of the time in the synthetic tests; this rule covers it at the stated rate.)
    With replicate realizations, a lack-of-fit F test compares the scatter of the point means
    about the law with the scatter of realizations within a point.

    Parameters
    ----------
    ds : xarray.Dataset
        Campaign dataset.
    flux : xarray.Dataset, optional
        Output of :func:`per_point`; unused by the fit, accepted for symmetry with the report.
    confidence : float
        Level of the intervals on C, k and the free exponent.

    Returns
    -------
    xarray.Dataset
        On ``curve``: ``C``, ``k``, their standard errors, ``cov_Ck``, ``C_low``/``C_high``,
        ``k_low``/``k_high`` (t intervals), ``lack_of_fit_pvalue``, ``relative_scatter``
        (residual s.d. of a realization's flux, relative), ``n_widths``, ``n_observations``,
        ``exponent`` and ``exponent_se`` (free-power fit V = A ρ_b √g (D − k d)^β) and
        ``verdict``; coordinates are the grid parameters other than ``outlet_width``.
    """
    from kernel.scene import GRAVITY

    pts = data.points(ds)
    groups = data.group_points(pts, along="outlet_width")
    finished = data.finished_mask(ds).values
    point_of_task = ds["point"].values.astype(int)
    n = len(groups)
    names = ("C", "C_se", "k", "k_se", "cov_Ck", "C_low", "C_high", "k_low", "k_high",
             "lack_of_fit_pvalue", "relative_scatter", "exponent", "exponent_se")
    res = {k: np.full(n, np.nan) for k in names}
    n_widths = np.zeros(n, dtype=int)
    n_obs = np.zeros(n, dtype=int)
    verdicts = []
    for c, members in enumerate(groups):
        tasks = np.flatnonzero(finished & np.isin(point_of_task, pts["point"].values[members]))
        V = ds["mass_flux"].values[tasks].astype(float)
        D = ds["outlet_width"].values[tasks].astype(float)
        rho = ds["bulk_density"].values[tasks].astype(float)
        d = ds["mean_diameter"].values[tasks].astype(float)
        good = np.isfinite(V) & np.isfinite(rho) & np.isfinite(d) & (V > 0)
        V, D, rho, d, owner = V[good], D[good], rho[good], d[good], point_of_task[tasks][good]
        widths = np.unique(D)
        n_widths[c], n_obs[c] = widths.size, V.size
        if widths.size < MIN_POINTS or V.size < 3:
            verdicts.append(f"{widths.size} outlet widths with a flux: at least {MIN_POINTS} "
                            "are needed to fit C and k")
            continue
        point_mean = {p: V[owner == p].mean() for p in np.unique(owner)}
        sigma = np.array([point_mean[p] for p in owner])
        scale = rho * np.sqrt(GRAVITY)
        # Start from the straight line V^{2/3} = (C ρ_b √g)^{2/3} (D − k d).
        slope, intercept = np.polyfit(D, (V / scale) ** (2 / 3), 1)
        k0 = -intercept / slope / d.mean() if slope > 0 else 1.0
        p0 = [max(slope, 1e-3) ** 1.5, float(np.clip(k0, 0.0, D.min() / d.mean()))]

        def model(_, C, k):
            return beverloo(D, C, k, rho, d)

        try:
            popt, pcov = optimize.curve_fit(model, D, V, p0=p0, sigma=sigma,
                                            absolute_sigma=False, maxfev=10000)
        except (RuntimeError, ValueError) as err:
            verdicts.append(f"Beverloo fit failed: {err}")
            continue
        dof = V.size - 2
        t = stats.t.ppf(0.5 + confidence / 2, dof) if dof > 0 else np.nan
        se = np.sqrt(np.diag(pcov))
        res["C"][c], res["k"][c] = popt
        res["C_se"][c], res["k_se"][c] = se
        res["cov_Ck"][c] = pcov[0, 1]
        res["C_low"][c], res["C_high"][c] = popt[0] - t * se[0], popt[0] + t * se[0]
        res["k_low"][c], res["k_high"][c] = popt[1] - t * se[1], popt[1] + t * se[1]
        relative = (V - model(D, *popt)) / sigma
        ss_res = float((relative**2).sum())
        res["relative_scatter"][c] = np.sqrt(ss_res / dof) if dof > 0 else np.nan
        # Lack of fit: the scaled residuals split into their scatter about each point's mean
        # (pure error, from realizations of the same point) and the rest. The model varies
        # within a point (each realization has its own ρ_b and d), so the split is taken on
        # the residuals, not on the raw fluxes, which keeps it exact and both parts ≥ 0.
        pure = sum(float(((relative[owner == p] - relative[owner == p].mean()) ** 2).sum())
                   for p in point_mean)
        dof_pure, dof_lof = V.size - len(point_mean), len(point_mean) - 2
        if dof_pure > 0 and dof_lof > 0 and pure > 0:
            f_stat = ((ss_res - pure) / dof_lof) / (pure / dof_pure)
            res["lack_of_fit_pvalue"][c] = stats.f.sf(f_stat, dof_lof, dof_pure)
        if widths.size >= 4:
            def power(_, A, k, beta):
                return A * scale * np.clip(D - k * d, 1e-12, None) ** beta

            try:
                qopt, qcov = optimize.curve_fit(power, D, V, p0=[popt[0], popt[1], 1.5],
                                                sigma=sigma, absolute_sigma=False,
                                                maxfev=20000)
                res["exponent"][c], res["exponent_se"][c] = qopt[2], np.sqrt(qcov[2, 2])
            except (RuntimeError, ValueError):
                pass
        verdicts.append(_verdict(res, c, V.size - 3, confidence))
    out = xr.Dataset(coords={"curve": np.arange(n), **data.curve_coordinates(pts, groups)})
    meta = {"C": ("1", "Beverloo C"), "C_se": ("1", "standard error of C"),
            "k": ("1", "Beverloo k"), "k_se": ("1", "standard error of k"),
            "cov_Ck": ("1", "covariance of C and k"),
            "C_low": ("1", "lower bound of C (t)"), "C_high": ("1", "upper bound of C (t)"),
            "k_low": ("1", "lower bound of k (t)"), "k_high": ("1", "upper bound of k (t)"),
            "lack_of_fit_pvalue": ("1", "F-test p-value of the law against point means"),
            "relative_scatter": ("1", "residual relative s.d. of a realization's flux"),
            "exponent": ("1", "power beta of a free-exponent fit (3/2 for Beverloo)"),
            "exponent_se": ("1", "standard error of beta")}
    for name, values in res.items():
        units, long_name = meta[name]
        out[name] = ("curve", values, {"units": units, "long_name": long_name})
    out["n_widths"] = ("curve", n_widths, {"units": "1"})
    out["n_observations"] = ("curve", n_obs, {"units": "1", "long_name": "realizations fitted"})
    out["verdict"] = ("curve", np.array(verdicts, dtype=object))
    out["curve_points"] = (("curve", "member"), data.pad_groups(groups))
    out.attrs.update(confidence=confidence)
    return out


def _verdict(res, c, dof_power, confidence):
    alpha = 1 - confidence
    text = (f"C = {res['C'][c]:.3g} [{res['C_low'][c]:.3g}, {res['C_high'][c]:.3g}], "
            f"k = {res['k'][c]:.3g} [{res['k_low'][c]:.3g}, {res['k_high'][c]:.3g}]")
    p = res["lack_of_fit_pvalue"][c]
    if np.isfinite(p) and p < alpha:
        text += (f"; the point means depart from the law beyond the realization scatter "
                 f"(lack of fit p = {p:.2g})")
    beta, beta_se = res["exponent"][c], res["exponent_se"][c]
    if np.isfinite(beta) and np.isfinite(beta_se) and dof_power > 0:
        t = stats.t.ppf(1 - alpha / 2, dof_power)
        off = abs(beta - 1.5) > t * beta_se
        text += (f"; free power β = {beta:.2f} ± {t * beta_se:.2f}"
                 + (" (differs from 3/2)" if off else " (consistent with 3/2)"))
    return text

