"""Mass flux: steady discharge rate per grid point and the 2D Beverloo law per curve.

**Steady-state rule.** Each task's ``mass_flux`` is computed by the kernel from its grains'
exit times: the mass that left between the 10 % and 90 % exit quantiles, divided by that
interval less the shaking time within it (docs/ARCHITECTURE.md, ``RunResult.mass_flux``). The
first and last 10 % of the discharge (the start-up transient and the emptying of the last
layers) are therefore excluded, and so are shakes. It is NaN for a task with fewer than 20
exits; such tasks are left out here.

**Per point** the flux is the mean over finished realizations; its standard error and
interval come from a bootstrap over realizations (resampling whole tasks, since the
realization is the independent unit), percentile interval.

**Beverloo law** (2D): V = C ρ_b √g (D − k d)^{3/2}, fitted per curve (one wall angle and one
value of every other grid axis) by weighted least squares on the point means
(:func:`scipy.optimize.curve_fit`, weights from the bootstrap errors). ρ_b is the measured
areal bulk density of the settled packings (``bulk_density``, kg m⁻²) and d the measured mean
diameter (``mean_diameter``), both averaged over the point's realizations, so the fit uses what
the packings were, not what was assumed. When the reduced χ² exceeds 1 the covariance is
scaled by it (Birge ratio): the law then misses the data by more than their noise and the
error bars say so. A free-exponent fit V = A (D − k d)^β tests the 3/2 power.

References
----------
W. A. Beverloo, H. A. Leniger, J. van de Velde, Chem. Eng. Sci. 15, 260 (1961).
L. Kondic, Granular Matter 16, 235 (2014), Fig. 10 (flux against D, k(θ)).
B. Efron & R. Tibshirani, An Introduction to the Bootstrap (Chapman & Hall 1993), ch. 6, 13.
"""

from __future__ import annotations

import numpy as np
import xarray as xr
from scipy import optimize, stats

from . import data
from .data import GRAVITY

MIN_POINTS = 3
"""A Beverloo fit (two parameters) needs at least this many outlet widths."""


def per_point(ds: xr.Dataset, confidence: float = 0.95, n_resamples: int = 999,
              seed: int = 0) -> xr.Dataset:
    """Mean mass flux per grid point with a realization-level bootstrap.

    Returns
    -------
    xarray.Dataset
        On ``point``: ``mass_flux`` (kg s⁻¹), ``mass_flux_se``, ``mass_flux_low``,
        ``mass_flux_high`` (percentile bootstrap), ``n_flux`` (realizations with a flux),
        ``bulk_density`` (kg m⁻²) and ``mean_diameter`` (m), the point means of the
        measured packings.
    """
    pts = data.points(ds)
    rng = np.random.default_rng(seed)
    alpha = 1 - confidence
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
        out["bulk_density"][i] = np.nanmean(ds["bulk_density"].values[tasks][good])
        out["mean_diameter"][i] = np.nanmean(ds["mean_diameter"].values[tasks][good])
        if flux.size >= 2:
            means = rng.choice(flux, size=(n_resamples, flux.size)).mean(axis=1)
            out["mass_flux_se"][i] = means.std(ddof=1)
            out["mass_flux_low"][i], out["mass_flux_high"][i] = np.quantile(
                means, [alpha / 2, 1 - alpha / 2])
    result = xr.Dataset(coords=pts.coords)
    meta = {"mass_flux": ("kg s-1", "mean steady mass flux"),
            "mass_flux_se": ("kg s-1", "bootstrap standard error over realizations"),
            "mass_flux_low": ("kg s-1", "bootstrap percentile lower bound"),
            "mass_flux_high": ("kg s-1", "bootstrap percentile upper bound"),
            "bulk_density": ("kg m-2", "measured areal bulk density"),
            "mean_diameter": ("m", "measured mean grain diameter")}
    for name, values in out.items():
        units, long_name = meta[name]
        result[name] = ("point", values, {"units": units, "long_name": long_name})
    result["n_flux"] = ("point", counts, {"units": "1", "long_name": "realizations with a flux"})
    result.attrs.update(confidence=confidence, n_resamples=n_resamples,
                        rule="kernel mass_flux: exits between the 10% and 90% quantiles, "
                             "shaking time excluded")
    return result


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
    gap = np.clip(np.asarray(outlet_width) - k * np.asarray(diameter), 0.0, None)
    return C * np.asarray(bulk_density) * np.sqrt(GRAVITY) * gap**1.5


def fit(ds: xr.Dataset, flux: xr.Dataset | None = None, confidence: float = 0.95) -> xr.Dataset:
    """Fit the 2D Beverloo law per curve (one wall angle, one value of each other axis).

    Parameters
    ----------
    ds : xarray.Dataset
        Campaign dataset.
    flux : xarray.Dataset, optional
        Output of :func:`per_point` (computed if not given).
    confidence : float
        Level of the intervals on C and k (normal approximation).

    Returns
    -------
    xarray.Dataset
        On ``curve``: ``C``, ``k``, their standard errors, ``cov_Ck``, ``chi2_reduced``,
        ``n_widths``, ``exponent`` and ``exponent_se`` (free-power fit) and ``verdict``;
        coordinates are the grid parameters other than ``outlet_width``.
    """
    if flux is None:
        flux = per_point(ds, confidence)
    pts = data.points(ds)
    groups = data.group_points(pts, along="outlet_width")
    n = len(groups)
    res = {k: np.full(n, np.nan) for k in ("C", "C_se", "k", "k_se", "cov_Ck", "chi2_reduced",
                                            "fit_pvalue", "exponent", "exponent_se")}
    n_widths = np.zeros(n, dtype=int)
    verdicts = []
    for c, members in enumerate(groups):
        V = flux["mass_flux"].values[members]
        se = flux["mass_flux_se"].values[members]
        D = pts["outlet_width"].values[members]
        rho = flux["bulk_density"].values[members]
        d = flux["mean_diameter"].values[members]
        good = np.isfinite(V) & np.isfinite(rho) & np.isfinite(d) & (V > 0)
        n_widths[c] = good.sum()
        if good.sum() < MIN_POINTS:
            verdicts.append(f"{good.sum()} outlet widths with a flux: at least {MIN_POINTS} "
                            "are needed to fit C and k")
            continue
        V, se, D, rho, d = V[good], se[good], D[good], rho[good], d[good]
        weighted = bool(np.all(np.isfinite(se) & (se > 0)))
        sigma = se if weighted else None
        scale = rho * np.sqrt(GRAVITY)
        d_bar = d.mean()
        # Start from the linear fit of V^{2/3} against D: V^{2/3} = (C ρ√g)^{2/3} (D − k d).
        slope, intercept = np.polyfit(D, (V / scale) ** (2 / 3), 1)
        p0 = [max(slope, 1e-3) ** 1.5, max(-intercept / slope / d_bar, 0.0) if slope > 0 else 1.0]
        model = lambda _, C, k: beverloo(D, C, k, rho, d)  # noqa: E731
        try:
            popt, pcov = optimize.curve_fit(model, D, V, p0=p0, sigma=sigma,
                                            absolute_sigma=weighted, maxfev=10000)
        except (RuntimeError, ValueError) as err:
            verdicts.append(f"Beverloo fit failed: {err}")
            continue
        residual = (V - model(D, *popt)) / (se if weighted else 1.0)
        dof = V.size - 2
        chi2_red = float((residual**2).sum() / dof) if dof > 0 else np.nan
        if weighted and dof > 0:
            res["fit_pvalue"][c] = stats.chi2.sf(chi2_red * dof, dof)
            if chi2_red > 1:
                pcov = pcov * chi2_red
        res["C"][c], res["k"][c] = popt
        res["C_se"][c], res["k_se"][c] = np.sqrt(np.diag(pcov))
        res["cov_Ck"][c] = pcov[0, 1]
        res["chi2_reduced"][c] = chi2_red
        if V.size >= 4:
            power = lambda _, A, k, beta: A * scale * np.clip(D - k * d, 1e-12, None) ** beta  # noqa: E731
            try:
                qopt, qcov = optimize.curve_fit(power, D, V, p0=[popt[0], popt[1], 1.5],
                                                sigma=sigma, absolute_sigma=weighted,
                                                maxfev=20000)
                qres = (V - power(D, *qopt)) / (se if weighted else 1.0)
                q_red = float((qres**2).sum() / (V.size - 3)) if V.size > 3 else np.nan
                if weighted and q_red > 1:
                    qcov = qcov * q_red
                res["exponent"][c], res["exponent_se"][c] = qopt[2], np.sqrt(qcov[2, 2])
            except (RuntimeError, ValueError):
                pass
        verdicts.append(_verdict(res, c, weighted, 1 - confidence))
    first = np.array([g[0] for g in groups])
    coords = {"curve": np.arange(n)}
    for name in pts.coords:
        if name not in ("point", "outlet_width") and pts[name].dims == ("point",):
            coords[name] = ("curve", pts[name].values[first], dict(pts[name].attrs))
    out = xr.Dataset(coords=coords)
    meta = {"C": ("1", "Beverloo C"), "C_se": ("1", "standard error of C"),
            "k": ("1", "Beverloo k"), "k_se": ("1", "standard error of k"),
            "cov_Ck": ("1", "covariance of C and k"),
            "chi2_reduced": ("1", "reduced chi-square of the weighted fit"),
            "fit_pvalue": ("1", "chi-square p-value of the Beverloo law"),
            "exponent": ("1", "power beta of a free-exponent fit (3/2 for Beverloo)"),
            "exponent_se": ("1", "standard error of beta")}
    for name, values in res.items():
        units, long_name = meta[name]
        out[name] = ("curve", values, {"units": units, "long_name": long_name})
    out["n_widths"] = ("curve", n_widths, {"units": "1"})
    out["verdict"] = ("curve", np.array(verdicts, dtype=object))
    out["curve_points"] = (("curve", "member"), _pad(groups))
    out.attrs.update(confidence=confidence)
    return out


def _verdict(res, c, weighted, alpha):
    z = stats.norm.ppf(1 - alpha / 2)
    text = (f"C = {res['C'][c]:.3g} ± {z * res['C_se'][c]:.2g}, "
            f"k = {res['k'][c]:.3g} ± {z * res['k_se'][c]:.2g}")
    if not weighted:
        text += " (unweighted: some points have a single realization)"
    p = res["fit_pvalue"][c]
    if np.isfinite(p) and p < alpha:
        text += f"; the law misses the points beyond their errors (p = {p:.2g}), errors scaled"
    beta, beta_se = res["exponent"][c], res["exponent_se"][c]
    if np.isfinite(beta) and np.isfinite(beta_se):
        off = abs(beta - 1.5) / beta_se if beta_se > 0 else np.inf
        text += (f"; free power β = {beta:.2f} ± {z * beta_se:.2f}"
                 + (" (differs from 3/2)" if off > z else " (consistent with 3/2)"))
    return text


def _pad(groups):
    width = max(len(g) for g in groups) if groups else 0
    out = np.full((len(groups), width), -1, dtype=np.int64)
    for i, g in enumerate(groups):
        out[i, :len(g)] = g
    return out
