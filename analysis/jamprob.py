"""Jam probability per discharged grain against outlet width: Poisson GLM with exposure.

At each grid point the jams n over all finished realizations and the grains discharged E give
the jam probability per grain p = n/E, with an exact (Garwood) interval that stays meaningful
when n = 0 (then p < −ln(α/2)/E or so, an upper bound only).

Against the outlet width, in units of the mean grain diameter (x = D/d), two laws are fitted
per curve (one wall angle, and one value of every other grid axis) as Poisson GLMs with
log(E) as offset, one observation per realization:

- ``exponential``: p = exp(α − a x) (Kondic 2014; Janda et al. 2008 for silos);
- ``gaussian``:    p = exp(α − b x²) (a faster fall, one reading of a "critical" size).

They have the same number of parameters, so AIC compares them directly (ΔAIC); each is also
tested by a likelihood ratio against the model that contains both, log p = α + β₁x + β₂x²
(χ²(1)), which says whether the data reject it. Over-dispersion between realizations is
measured by the Pearson dispersion and, when > 1, widens the covariance (quasi-Poisson).

The outlet width at which one jam per hopper-full is expected, N₀ p(D*) = 1 (N₀ the grains of
a realization), is given with a Fieller-type interval: the set of D whose predicted
log N₀p(D) is within z standard errors of 0. It can be unbounded when the slope is not
clearly non-zero; the report then says so.

References
----------
L. Kondic, Granular Matter 16, 235 (2014), Fig. 8 (jam probability against D).
A. Janda, I. Zuriguel, A. Garcimartín, L. A. Pugnaloni, D. Maza, EPL 84, 44002 (2008).
E. C. Fieller, J. R. Stat. Soc. B 16, 175 (1954).
"""

from __future__ import annotations

import numpy as np
import xarray as xr
from scipy import stats

from . import data
from .flux import finite_mean
from .glm import garwood_interval, poisson_fit

LAWS = {"exponential": 1, "gaussian": 2}
"""Jam laws and the power of x = D/d in their exponent."""

KONDIC_2014_45 = {"outlet_width": (0.027, 0.029, 0.031, 0.033, 0.035),
                  "jams": (261, 124, 48, 26, 8), "realizations": 40, "grains": 8750}
"""Kondic (2014), Table 3 at θ = 45°: jamming events in 40 discharges of 8,750 grains per
outlet width (m); none was found above 3.5 cm (../shared/PAPER.md)."""


def published_points(confidence: float = 0.95) -> dict[str, np.ndarray]:
    """The paper's θ = 45° jam probabilities per grain (:data:`KONDIC_2014_45`) with exact
    intervals, each discharge counted as its 8,750 grains."""
    k = KONDIC_2014_45
    exposure = np.full(len(k["jams"]), float(k["realizations"] * k["grains"]))
    p, low, high = garwood_interval(np.array(k["jams"], float), exposure, confidence)
    return {"outlet_width": np.array(k["outlet_width"]), "jam_probability": p, "low": low,
            "high": high}


MIN_JAMS = 10
"""Fewer jams than this on a curve: the laws are fitted but not judged."""


def per_point(ds: xr.Dataset, confidence: float = 0.95) -> xr.Dataset:
    """Jams, grains discharged and jam probability per grain at every grid point.

    Returns
    -------
    xarray.Dataset
        On ``point``: ``n_jams``, ``grains_discharged``, ``jam_probability`` and its
        ``_low``/``_high`` Garwood bounds (1 per grain), ``jams_per_hopper`` (expected jams
        while discharging one realization's grains, N₀ p).
    """
    pts = data.points(ds)
    finished = data.finished_mask(ds).values
    point_of_task = ds["point"].values.astype(int)
    n_jams = np.zeros(pts.sizes["point"])
    exposure = np.zeros(pts.sizes["point"])
    hopper = np.full(pts.sizes["point"], np.nan)
    for i, point in enumerate(pts["point"].values):
        tasks = finished & (point_of_task == point)
        n_jams[i] = ds["n_jams"].values[tasks].sum()
        exposure[i] = _grains_exited(ds)[tasks].sum()
        if tasks.any():
            hopper[i] = np.median(ds["n_grains"].values[tasks])
    rate, low, high = garwood_interval(n_jams, np.where(exposure > 0, exposure, np.nan),
                                       confidence)
    out = xr.Dataset(coords=pts.coords)
    out["n_realizations"] = ("point", pts["n_finished"].values, {"units": "1"})
    out["n_jams"] = ("point", n_jams, {"units": "1", "long_name": "jams"})
    for name, values, long_name in (
            ("grains_discharged", exposure, "grains discharged"),
            ("jam_probability", rate, "jams per grain discharged"),
            ("jam_probability_low", low, "lower bound (Garwood)"),
            ("jam_probability_high", high, "upper bound (Garwood)")):
        out[name] = ("point", values, {"units": "1", "long_name": long_name})
    out["jams_per_hopper"] = ("point", rate * hopper,
                              {"units": "1", "long_name": "expected jams per hopper-full N0 p"})
    out.attrs["confidence"] = confidence
    return out


def fit(ds: xr.Dataset, confidence: float = 0.95, min_jams: int = MIN_JAMS) -> xr.Dataset:
    """Fit both jam laws per curve and compare them.

    Parameters
    ----------
    ds : xarray.Dataset
        Campaign dataset (docs/dataset.md).
    confidence : float
        Level of the intervals.
    min_jams : int
        Curves with fewer jams are fitted but get the verdict "too few jams to decide".

    Returns
    -------
    xarray.Dataset
        On ``curve`` (coordinates: the grid parameters other than ``outlet_width``) and
        ``law`` (``exponential``, ``gaussian``): ``intercept`` α, ``coefficient`` (a or b,
        per diameter or per diameter²) with ``_se``, their covariance ``cov_ab``, ``aic``,
        ``delta_aic`` (law's AIC minus the best), ``lr_vs_full`` and ``lr_pvalue`` (against
        α + β₁x + β₂x²; χ²(1), or F(1, n − 3) on lr/φ when that model's counts are
        over-dispersed, φ > 1), ``dispersion``, ``critical_width`` D* (m) with ``_low``/``_high``
        and ``critical_width_diameters`` (D*/d); per curve ``n_jams``, ``hopper_grains``,
        ``preferred_law`` and ``verdict``. Attribute ``diameter`` is the d used (m).
    """
    pts = data.points(ds)
    finished = data.finished_mask(ds).values
    diameter = finite_mean(ds["mean_diameter"].values[finished])
    groups = data.group_points(pts, along="outlet_width")
    point_of_task = ds["point"].values.astype(int)
    exited = _grains_exited(ds)
    z = stats.norm.ppf(0.5 + confidence / 2)
    n_curves, n_laws = len(groups), len(LAWS)
    shape = (n_curves, n_laws)
    res = {k: np.full(shape, np.nan) for k in (
        "intercept", "intercept_se", "coefficient", "coefficient_se", "cov_ab", "aic",
        "delta_aic", "lr_vs_full", "lr_pvalue", "dispersion", "critical_width",
        "critical_width_low", "critical_width_high")}
    curve_jams = np.zeros(n_curves)
    hopper = np.full(n_curves, np.nan)
    preferred, verdicts = [], []
    for c, members in enumerate(groups):
        tasks = finished & np.isin(point_of_task, pts["point"].values[members])
        counts = ds["n_jams"].values[tasks].astype(float)
        exposure = exited[tasks].astype(float)
        x = ds["outlet_width"].values[tasks] / diameter
        curve_jams[c] = counts.sum()
        hopper[c] = np.median(ds["n_grains"].values[tasks]) if tasks.any() else np.nan
        n_widths = np.unique(x[exposure > 0]).size
        # With jams at a single width the likelihood rises for ever as the fall-off steepens:
        # the maximum is at infinity, so there is no fit to report, only bounds.
        jam_widths = np.unique(x[counts > 0]).size
        if curve_jams[c] == 0 or n_widths < 2 or jam_widths < 2:
            preferred.append("")
            if curve_jams[c] == 0:
                verdicts.append("no jams on this curve: no law can be fitted")
            elif n_widths < 2:
                verdicts.append("fewer than two outlet widths finished: no fit")
            else:
                verdicts.append("jams at a single outlet width only: how fast the jam "
                                "probability falls with D is not determined (see the per-point "
                                "upper bounds)")
            continue
        full = poisson_fit(counts, exposure, np.column_stack([np.ones_like(x), x, x**2])) \
            if n_widths >= 3 else None
        fits = {}
        for l, (law, power) in enumerate(LAWS.items()):
            f = poisson_fit(counts, exposure, np.column_stack([np.ones_like(x), x**power]))
            fits[law] = f
            if not f.converged:
                continue
            res["intercept"][c, l], res["coefficient"][c, l] = f.params[0], -f.params[1]
            res["intercept_se"][c, l], res["coefficient_se"][c, l] = f.stderr
            res["cov_ab"][c, l] = -f.cov[0, 1]
            res["aic"][c, l] = f.aic
            res["dispersion"][c, l] = f.dispersion
            if full is not None and full.converged:
                lr = max(2 * (full.loglik - f.loglik), 0.0)
                res["lr_vs_full"][c, l] = lr
                # Over-dispersed counts (Pearson dispersion φ > 1 in the larger model): the
                # quasi-likelihood F test, lr/φ against F(1, n − 3); otherwise χ²(1).
                phi, dof_full = full.dispersion, counts.size - 3
                if np.isfinite(phi) and phi > 1 and dof_full > 0:
                    res["lr_pvalue"][c, l] = stats.f.sf(lr / phi, 1, dof_full)
                else:
                    res["lr_pvalue"][c, l] = stats.chi2.sf(lr, 1)
            d_star, low, high = _critical_width(f, power, np.log(hopper[c]), z)
            res["critical_width"][c, l] = d_star * diameter
            res["critical_width_low"][c, l] = low * diameter
            res["critical_width_high"][c, l] = high * diameter
        aic = res["aic"][c]
        if np.all(np.isnan(aic)):
            preferred.append("")
            verdicts.append("the fits did not converge (the jams may all be at one width)")
            continue
        best = int(np.nanargmin(aic))
        res["delta_aic"][c] = aic - aic[best]
        preferred.append(list(LAWS)[best])
        verdicts.append(_verdict(curve_jams[c], min_jams, res["delta_aic"][c],
                                 res["lr_pvalue"][c], 1 - confidence))

    out = xr.Dataset(coords={"curve": np.arange(n_curves), "law": list(LAWS),
                             **data.curve_coordinates(pts, groups)})
    units = {"intercept": "1", "intercept_se": "1", "coefficient": "1", "coefficient_se": "1",
             "cov_ab": "1", "aic": "1", "delta_aic": "1", "lr_vs_full": "1", "lr_pvalue": "1",
             "dispersion": "1", "critical_width": "m", "critical_width_low": "m",
             "critical_width_high": "m"}
    for name, values in res.items():
        out[name] = (("curve", "law"), values, {"units": units[name]})
    out["critical_width_diameters"] = (("curve", "law"), res["critical_width"] / diameter,
                                       {"units": "1", "long_name": "D*/d"})
    out["n_jams"] = ("curve", curve_jams, {"units": "1"})
    out["hopper_grains"] = ("curve", hopper,
                            {"units": "1", "long_name": "grains per realization N0"})
    out["preferred_law"] = ("curve", np.array(preferred, dtype=object))
    out["verdict"] = ("curve", np.array(verdicts, dtype=object))
    out["curve_points"] = (("curve", "member"), data.pad_groups(groups),
                           {"long_name": "positions on point of the curve's grid points (-1 pad)"})
    out.attrs.update(diameter=diameter, confidence=confidence, min_jams=min_jams)
    return out


CRITICAL_GRID = np.geomspace(1e-3, 1e3, 241)
"""Distances x_c − x_max (mean diameters) from the widest outlet that jammed at which the
critical law's profile likelihood is evaluated: from a hair beyond it to a thousand diameters,
where (x_c − x)^γ is an exponential in x to within the data's reach."""


def critical_fit(ds: xr.Dataset, confidence: float = 0.95,
                 laws: xr.Dataset | None = None) -> xr.Dataset:
    """A divergence at a finite outlet width, fitted per curve against the two smooth laws.

    The critical law: the mean number of grains between jams ⟨s⟩ = 1/p diverges as
    (D_c − D)^−γ (as Zuriguel et al. 2005 proposed for silos), so p = A (x_c − x)^γ below
    x_c = D_c/d and no jam above it. For a fixed x_c it is a Poisson GLM in log(x_c − x) (the
    realizations at x ≥ x_c have no jams, or x_c is impossible); x_c is profiled over
    :data:`CRITICAL_GRID` beyond the widest outlet that jammed. As x_c → ∞ with γ/x_c fixed the
    law becomes the exponential, so a profile that keeps rising to the end of the grid says the
    data want no finite D_c: only a lower bound is reported. Three parameters against two: AIC
    compares it with the exponential and gaussian laws of :func:`fit` (``laws``, computed if
    not given).

    Returns
    -------
    xarray.Dataset
        On ``curve``: ``critical_width`` D_c (m) with ``critical_width_low``/``_high`` (the
        profile-likelihood interval at ``confidence``; high = inf when unbounded),
        ``exponent`` γ, ``log_amplitude`` log A, ``loglik``, ``aic``, ``delta_aic`` (against
        the best of all three laws), ``delta_aic_smooth`` (this AIC minus the better smooth
        law's: < 0 favours a finite D_c) and ``verdict``.
    """
    if laws is None:
        laws = fit(ds, confidence)
    pts = data.points(ds)
    finished = data.finished_mask(ds).values
    diameter = laws.attrs["diameter"]
    groups = data.group_points(pts, along="outlet_width")
    point_of_task = ds["point"].values.astype(int)
    exited = _grains_exited(ds)
    cut = stats.chi2.ppf(confidence, 1) / 2
    names = ("critical_width", "critical_width_low", "critical_width_high", "exponent",
             "log_amplitude", "loglik", "aic", "delta_aic", "delta_aic_smooth")
    res = {k: np.full(len(groups), np.nan) for k in names}
    verdicts = []
    for c, members in enumerate(groups):
        tasks = finished & np.isin(point_of_task, pts["point"].values[members])
        counts = ds["n_jams"].values[tasks].astype(float)
        exposure = exited[tasks].astype(float)
        x = ds["outlet_width"].values[tasks] / diameter
        keep = exposure > 0
        counts, exposure, x = counts[keep], exposure[keep], x[keep]
        if np.unique(x[counts > 0]).size < 2:
            verdicts.append("jams at fewer than two outlet widths: no critical fit")
            continue
        widest = x[counts > 0].max()
        profile = np.full(CRITICAL_GRID.size, -np.inf)
        params = np.full((CRITICAL_GRID.size, 2), np.nan)
        for g, gap in enumerate(CRITICAL_GRID):
            x_c = widest + gap
            below = x < x_c
            f = poisson_fit(counts[below], exposure[below],
                            np.column_stack([np.ones(below.sum()), np.log(x_c - x[below])]),
                            scale_overdispersion=False)
            if f.converged and f.params[1] > 0:
                profile[g], params[g] = f.loglik, f.params
        if not np.isfinite(profile).any():
            verdicts.append("the critical law did not converge")
            continue
        best = int(np.argmax(profile))
        inside = np.flatnonzero(profile >= profile[best] - cut)
        x_c = widest + CRITICAL_GRID[best]
        res["critical_width"][c] = x_c * diameter
        res["critical_width_low"][c] = (widest + CRITICAL_GRID[inside[0]]) * diameter
        unbounded = inside[-1] == CRITICAL_GRID.size - 1
        res["critical_width_high"][c] = (np.inf if unbounded
                                         else (widest + CRITICAL_GRID[inside[-1]]) * diameter)
        res["log_amplitude"][c], res["exponent"][c] = params[best]
        res["loglik"][c] = profile[best]
        res["aic"][c] = -2 * profile[best] + 2 * 3
        smooth = laws["aic"].values[c]
        if np.isfinite(smooth).any():
            res["delta_aic_smooth"][c] = res["aic"][c] - np.nanmin(smooth)
            res["delta_aic"][c] = res["aic"][c] - min(np.nanmin(smooth), res["aic"][c])
        verdicts.append(_critical_verdict(res, c, unbounded, best == CRITICAL_GRID.size - 1,
                                          confidence))
    out = xr.Dataset(coords={"curve": np.arange(len(groups)),
                             **data.curve_coordinates(pts, groups)})
    units = {"critical_width": "m", "critical_width_low": "m", "critical_width_high": "m"}
    for name, values in res.items():
        out[name] = ("curve", values, {"units": units.get(name, "1")})
    out["verdict"] = ("curve", np.array(verdicts, dtype=object))
    out.attrs.update(diameter=diameter, confidence=confidence)
    return out


def predict_critical(params: xr.Dataset, curve: int, outlet_width) -> np.ndarray:
    """Jam probability per grain of the fitted critical law at outlet widths D (m)."""
    d = params.attrs["diameter"]
    x = np.asarray(outlet_width, dtype=float) / d
    fitted = params.isel(curve=curve)
    gap = np.maximum(float(fitted["critical_width"]) / d - x, 0.0)
    with np.errstate(divide="ignore"):
        return np.exp(float(fitted["log_amplitude"])) * gap ** float(fitted["exponent"])


def _critical_verdict(res, c, unbounded, at_end, confidence):
    level = f"{100 * confidence:g} %"
    low = 100 * res["critical_width_low"][c]
    gap = res["delta_aic_smooth"][c]
    if at_end or unbounded:
        text = (f"no finite critical width is needed: the data allow D_c → ∞ (the exponential "
                f"limit); D_c > {low:.2f} cm ({level})")
    else:
        text = (f"D_c = {100 * res['critical_width'][c]:.2f} cm ({low:.2f}–"
                f"{100 * res['critical_width_high'][c]:.2f} cm, {level})")
    if np.isfinite(gap):
        text += (f"; ΔAIC = {gap:+.1f} against the better smooth law"
                 + (" (favours the divergence)" if gap < -2 else
                    " (disfavours it)" if gap > 2 else " (not distinguished)"))
    return text


def predict(params: xr.Dataset, curve: int, law: str, outlet_width) -> np.ndarray:
    """Jam probability per grain p(D) of a fitted law at outlet widths D (m)."""
    x = np.asarray(outlet_width) / params.attrs["diameter"]
    fitted = params.sel(law=law).isel(curve=curve)
    return np.exp(float(fitted["intercept"]) - float(fitted["coefficient"]) * x ** LAWS[law])


def _critical_width(f, power, log_hopper, z):
    """x* with α + β v* = −log N₀ (v = x^power) and its Fieller interval, in diameters."""
    alpha, beta = f.params
    var_a, var_b, cov = f.cov[0, 0], f.cov[1, 1], f.cov[0, 1]
    target = alpha + log_hopper
    v_star = -target / beta
    # (target + β v)² ≤ z² (Var α + 2 v Cov + v² Var β), a quadratic inequality in v.
    qa = beta**2 - z**2 * var_b
    qb = 2 * (beta * target - z**2 * cov)
    qc = target**2 - z**2 * var_a
    disc = qb**2 - 4 * qa * qc
    if qa <= 0 or disc < 0:
        low, high = np.nan, np.inf   # unbounded: the slope is not clearly non-zero
    else:
        roots = np.sort([(-qb - np.sqrt(disc)) / (2 * qa), (-qb + np.sqrt(disc)) / (2 * qa)])
        low, high = roots
    to_x = (lambda v: np.sign(v) * np.abs(v) ** (1.0 / power))
    if v_star <= 0 and power == 2:
        return np.nan, np.nan, np.nan
    return float(to_x(v_star)), float(to_x(max(low, 0.0)) if np.isfinite(low) else np.nan), \
        float(to_x(high)) if np.isfinite(high) else np.inf


def _verdict(n_jams, min_jams, delta_aic, lr_p, alpha):
    if n_jams < min_jams:
        return f"too few jams to decide between the laws ({int(n_jams)} < {min_jams})"
    names = list(LAWS)
    best = int(np.nanargmin(np.where(np.isnan(delta_aic), np.inf, delta_aic)))
    other = 1 - best
    gap = delta_aic[other]
    parts = [f"{names[best]} preferred by AIC (ΔAIC = {gap:.1f} for {names[other]})"]
    if np.isfinite(gap) and gap < 2:
        parts = [f"the data do not distinguish the laws (ΔAIC = {gap:.1f} < 2)"]
    rejected = [names[l] for l in range(2) if np.isfinite(lr_p[l]) and lr_p[l] < alpha]
    if rejected:
        parts.append("rejected against the quadratic model: " + ", ".join(rejected))
    return "; ".join(parts)


def _grains_exited(ds: xr.Dataset) -> np.ndarray:
    """Grains discharged per task: ``grains_exited``, or N₀ − last N(t) if it is missing."""
    if "grains_exited" in ds:
        return np.nan_to_num(ds["grains_exited"].values.astype(float))
    remaining = ds["grains_remaining"].values
    last = np.where(remaining[:, -1] >= 0, remaining[:, -1], np.nan)
    return np.nan_to_num(ds["n_grains"].values - last)

