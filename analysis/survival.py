"""Survival times between jams, per grid point: means, exponential fit, Kaplan–Meier, tests.

A survival time is the flowing time between two consecutive jams (or from opening to the first
jam). Each realization also ends with a flowing interval that no jam ended (the hopper emptied,
stalled or hit the time limit): ``final_flow_time``, a right-censored survival time. Dropping it
biases the mean low, most at large outlets where a realization may see only one or two jams.

Estimators (all per grid point, pooling the point's finished realizations):

- the **algebraic mean** of the observed survival times (what Kondic 2014 reports), with its
  standard error s/√n;
- the **maximum-likelihood mean** τ̂ = T/n of an exponential law with the final intervals
  right-censored, T the total flowing time (observed plus censored), n the number of jams.
  Each realization flows for a duration fixed by its discharge, so n is Poisson with mean T/τ
  and the exact (Garwood) interval for the rate, [χ²_{α/2}(2n)/2T, χ²_{1−α/2}(2n+2)/2T],
  inverts to an interval for τ that is valid for any n, including n = 0 (then only a lower
  bound: τ > T/χ²_{1−α/2}(2)·2);
- the **Kaplan–Meier** survival function with its log–log confidence band
  (:func:`scipy.stats.ecdf` on :class:`scipy.stats.CensoredData`) against exp(−t/τ̂);
- **goodness of fit**: a Lilliefors-type Kolmogorov statistic sup|S_KM(t) − exp(−t/τ̂)| whose
  null distribution comes from a parametric bootstrap that refits τ on each resample and
  reproduces the censoring (each realization's jams redrawn as a Poisson process over its own
  flowing duration). :func:`scipy.stats.goodness_of_fit` does the same for uncensored data
  only, hence this small extension;
- **Weibull against exponential**: likelihood-ratio test of shape c = 1 with censoring
  (:func:`scipy.stats.weibull_min.fit` on censored data), 2Δℓ ~ χ²(1);
- the **R²** of a straight line through log S_KM(t), for comparison with published
  log-survival plots (a high R² does not by itself show an exponential law).

A point with fewer than ``min_jams`` jams gets the verdict "too few jams to decide": its
mean has an honest (wide) interval but its distributional tests have no power. Otherwise the
verdict is "not exponential" when either test rejects at α/2 (Bonferroni), so that a truly
exponential point is misjudged at most at the rate α = 1 − confidence.

References
----------
L. Kondic, Granular Matter 16, 235 (2014), Figs. 5–7 (survival-time distributions).
F. Garwood, Biometrika 28, 437 (1936) (exact Poisson interval).
J. D. Kalbfleisch & R. L. Prentice, The Statistical Analysis of Failure Time Data, 2nd ed.
(Wiley 2002), ch. 1–3 (censored exponential and Weibull likelihoods, Kaplan–Meier).
H. W. Lilliefors, J. Am. Stat. Assoc. 64, 387 (1969) (tests with estimated parameters).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import xarray as xr
from scipy import stats

from . import data
from .glm import garwood_interval

MIN_JAMS = 10
"""Default number of jams below which a point's distribution is not judged."""


@dataclass(frozen=True)
class Intervals:
    """The survival intervals of one grid point.

    Attributes
    ----------
    observed : ndarray [n_jams]
        Survival times ended by a jam, s.
    censored : ndarray [n_censored]
        Final flowing intervals (> 0) not ended by a jam, s.
    flow_duration : ndarray [n_realizations]
        Total flowing time of each finished realization, s (observed plus censored).
    """

    observed: np.ndarray
    censored: np.ndarray
    flow_duration: np.ndarray

    @property
    def exposure(self) -> float:
        """Total flowing time T, s."""
        return float(self.observed.sum() + self.censored.sum())


def intervals(ds: xr.Dataset, point: int) -> Intervals:
    """Observed and censored survival intervals of the finished tasks of one grid point.

    Parameters
    ----------
    ds : xarray.Dataset
        Campaign dataset (docs/dataset.md).
    point : int
        Value of the ``point`` coordinate.
    """
    tasks = data.tasks_of_point(ds, point)
    jams = data.jams_of_tasks(ds, tasks)
    observed = ds["survival_time"].values[jams].astype(float) if jams.size else np.zeros(0)
    final = ds["final_flow_time"].values[tasks].astype(float)
    final = np.where(np.isfinite(final), final, 0.0)
    # docs/dataset.md: the final interval is censored when final_flow_censored is 1 (older
    # datasets without that flag: when it is > 0, which is what the flag records).
    if "final_flow_censored" in ds:
        censored = ds["final_flow_censored"].values[tasks] == 1  # NaN (missing) is not 1
    else:
        censored = final > 0
    jam_task = ds["jam_task"].values[jams].astype(int) if jams.size else np.zeros(0, int)
    duration = np.array([observed[jam_task == k].sum() for k in tasks]) + final
    return Intervals(observed=observed, censored=final[censored & (final > 0)],
                     flow_duration=duration)


CONVENTIONS = {
    "mean_survival_algebraic": "between jams, final interval left out",
    "mean_survival_with_final": "between jams, final interval (to the end) included",
    "mean_survival_shakes": "between shakes, final interval left out",
    "mean_survival_shakes_with_final": "between shakes, final interval included",
}
"""The algebraic means of survival time a comparison with a paper may mean, by variable of
:func:`fit`. Kondic (2014) says "the time between two consecutive jams/shakes" without saying
whether a repeated shake of one jam starts a new interval or whether the last interval (to the
empty hopper) counts (../shared/PAPER.md). Between jams: the flowing time from the restart to
the jam's start. Between shakes: the time from the end of one shake (or the opening) to the
start of the next, so every shake ends an interval (a repeat one of about t_check) and the
monitor's detection lag is in each; ``shake_interval`` in the dataset."""


def shake_intervals_of(ds: xr.Dataset, point: int) -> np.ndarray:
    """The survival intervals of one point counted between shakes (``shake_interval`` of its
    finished tasks' shakes), s; empty for a dataset gathered before they were recorded."""
    if "shake_interval" not in ds:
        return np.zeros(0)
    tasks = data.tasks_of_point(ds, point)
    mine = np.isin(ds["shake_task"].values, tasks)
    return ds["shake_interval"].values[mine].astype(float)


def convention_means(ds: xr.Dataset, point: int) -> dict[str, float]:
    """The algebraic mean survival time of one point in each of :data:`CONVENTIONS`, s (NaN
    where there is no interval), with ``n_shakes``."""
    iv = intervals(ds, point)
    shaken = shake_intervals_of(ds, point)

    def mean(values):
        return float(np.mean(values)) if len(values) else np.nan

    return {"mean_survival_algebraic": mean(iv.observed),
            "mean_survival_with_final": mean(np.concatenate([iv.observed, iv.censored])),
            "mean_survival_shakes": mean(shaken),
            "mean_survival_shakes_with_final": mean(np.concatenate([shaken, iv.censored])),
            "n_shakes": float(shaken.size) if "shake_interval" in ds else np.nan}


def exponential_mean(n_jams: int, exposure: float, confidence: float = 0.95):
    """Maximum-likelihood mean survival time of an exponential law and its exact interval.

    Parameters
    ----------
    n_jams : int
        Number of observed (uncensored) survival times n.
    exposure : float
        Total flowing time T, observed plus censored, s.
    confidence : float
        Two-sided confidence level.

    Returns
    -------
    (tau, low, high) : tuple of float
        τ̂ = T/n (inf when n = 0) and the Garwood interval for τ, s.
    """
    if exposure <= 0:
        return np.nan, np.nan, np.nan
    tau = exposure / n_jams if n_jams > 0 else np.inf
    # τ = 1/rate: the interval on τ is the Garwood interval on the jam rate, inverted.
    _, rate_low, rate_high = (float(v) for v in garwood_interval(n_jams, exposure, confidence))
    high = 1.0 / rate_low if rate_low > 0 else np.inf
    return tau, 1.0 / rate_high, high


def kaplan_meier(ds: xr.Dataset, point: int, confidence: float = 0.95) -> xr.Dataset:
    """Kaplan–Meier survival function of one point with its confidence band and the fit.

    Returns
    -------
    xarray.Dataset
        On dimension ``time`` (s, the distinct observed survival times): ``survival``
        (S_KM), ``survival_low``, ``survival_high`` (log–log band, NaN where undefined) and
        ``exponential`` (exp(−t/τ̂)). Empty when the point has no jams.
    """
    iv = intervals(ds, point)
    if iv.observed.size == 0:
        empty = np.zeros(0)
        return xr.Dataset({k: ("time", empty) for k in
                           ("survival", "survival_low", "survival_high", "exponential")},
                          coords={"time": empty})
    result = stats.ecdf(stats.CensoredData(uncensored=iv.observed, right=iv.censored))
    sf = result.sf
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            # scipy warns that the log-log band is undefined where S = 1 or 0; NaN says so.
            warnings.simplefilter("ignore", RuntimeWarning)
            band = sf.confidence_interval(confidence, method="log-log")
    # Keep only the jump points at observed jam times (censored times do not move S).
    times = sf.quantiles
    keep = np.isin(times, iv.observed)
    tau, _, _ = exponential_mean(iv.observed.size, iv.exposure)
    t = times[keep]
    return xr.Dataset(
        {
            "survival": ("time", sf.probabilities[keep],
                         {"units": "1", "long_name": "Kaplan–Meier survival function"}),
            "survival_low": ("time", band.low.probabilities[keep], {"units": "1"}),
            "survival_high": ("time", band.high.probabilities[keep], {"units": "1"}),
            "exponential": ("time", np.exp(-t / tau),
                            {"units": "1", "long_name": "fitted exponential exp(-t/tau)"}),
        },
        coords={"time": ("time", t, {"units": "s", "long_name": "survival time"})},
        attrs={"mean_survival": tau, "confidence": confidence},
    )


def ks_distance(times: np.ndarray, events: np.ndarray, tau: float) -> float:
    """sup_t |S_KM(t) − exp(−t/τ)| over the observed range.

    Parameters
    ----------
    times : ndarray [n]
        All intervals, s.
    events : ndarray [n] bool
        True for an observed jam, False for a right-censored interval.
    tau : float
        Mean of the exponential, s.
    """
    # Events before censorings at equal times, the usual Kaplan–Meier convention.
    order = np.lexsort((~events, times))
    t, e = times[order], events[order]
    at_risk = t.size - np.arange(t.size)
    km = np.cumprod(1.0 - e / at_risk)
    km_before = np.concatenate([[1.0], km[:-1]])
    model = np.exp(-t / tau)
    # S_KM is a step function and exp(-t/τ) decreases, so the sup is at a step's ends.
    return float(max(np.max(np.abs(km - model)), np.max(np.abs(km_before - model))))


def goodness_of_fit(iv: Intervals, n_resamples: int = 499, rng=None):
    """Lilliefors-type test of the exponential law with censoring (parametric bootstrap).

    Each resample redraws every realization's jams as a Poisson process of rate 1/τ̂ over
    that realization's flowing duration, so the number of jams and the censoring are
    reproduced as they arise; τ is refitted on each resample, so the test accounts for the
    estimated parameter. Without censored intervals this is the Lilliefors test of an
    exponential law, done by :func:`scipy.stats.goodness_of_fit` (statistic "ks").

    Returns
    -------
    (statistic, pvalue) : tuple of float
        The Kolmogorov distance and the bootstrap p-value (r + 1)/(B + 1). NaN with no jams.
    """
    rng = np.random.default_rng(rng)
    n = iv.observed.size
    if n == 0:
        return np.nan, np.nan
    if iv.censored.size == 0:
        # No censoring (e.g. every run ended at a jam, shaking off): the survival times are a
        # plain exponential sample and scipy's Monte Carlo test does exactly this job.
        result = stats.goodness_of_fit(stats.expon, iv.observed, known_params={"loc": 0.0},
                                       statistic="ks", n_mc_samples=n_resamples, rng=rng)
        return float(result.statistic), float(result.pvalue)
    tau = iv.exposure / n
    times = np.concatenate([iv.observed, iv.censored])
    events = np.concatenate([np.ones(n, bool), np.zeros(iv.censored.size, bool)])
    observed_stat = ks_distance(times, events, tau)
    duration = iv.flow_duration[iv.flow_duration > 0]
    exceed = 0
    for _ in range(n_resamples):
        counts = rng.poisson(duration / tau)
        owner = np.repeat(np.arange(duration.size), counts)
        jam_at = rng.random(owner.size) * duration[owner]
        order = np.lexsort((jam_at, owner))
        owner, jam_at = owner[order], jam_at[order]
        first = np.ones(owner.size, bool)
        first[1:] = owner[1:] != owner[:-1]
        previous = np.where(first, 0.0, np.concatenate([[0.0], jam_at[:-1]]))
        gaps = jam_at - previous
        last = np.zeros(duration.size)
        np.maximum.at(last, owner, jam_at)
        tail = duration - last
        sim_times = np.concatenate([gaps, tail[tail > 0]])
        sim_events = np.concatenate([np.ones(gaps.size, bool), np.zeros((tail > 0).sum(), bool)])
        if gaps.size == 0:
            exceed += 1   # a resample without jams is at least as far from any fit
            continue
        sim_tau = duration.sum() / gaps.size
        exceed += ks_distance(sim_times, sim_events, sim_tau) >= observed_stat
    return observed_stat, (exceed + 1) / (n_resamples + 1)


def _positive(iv: Intervals) -> Intervals:
    """The intervals with zero-length survival times moved to half the smallest positive one.

    A survival time of 0 (a jam that re-formed at once after a shake) has log t = −∞ and no
    Weibull likelihood; it is only known to be shorter than the time resolution, so for the
    Weibull fit alone it is placed at half the shortest positive interval observed.
    """
    zero = iv.observed <= 0
    if not zero.any():
        return iv
    positive = np.concatenate([iv.observed[~zero], iv.censored[iv.censored > 0]])
    floor = positive.min() / 2 if positive.size else 1.0
    observed = np.where(zero, floor, iv.observed)
    return Intervals(observed=observed, censored=iv.censored, flow_duration=iv.flow_duration)


def weibull_test(iv: Intervals):
    """Likelihood-ratio test of Weibull (shape c free) against exponential (c = 1).

    Both likelihoods treat the final intervals as right-censored.

    Returns
    -------
    (shape, scale, lr, pvalue) : tuple of float
        Weibull shape c (1 for an exponential law; < 1 means the jam rate falls with the time
        since the last jam), scale (s), the statistic 2(ℓ_W − ℓ_E) and its χ²(1) p-value.
    """
    n = iv.observed.size
    if n < 2:
        return np.nan, np.nan, np.nan, np.nan
    iv = _positive(iv)
    censored_data = stats.CensoredData(uncensored=iv.observed, right=iv.censored)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        try:
            shape, _, scale = stats.weibull_min.fit(censored_data, floc=0)
        except (ValueError, RuntimeError, stats.FitError):
            # e.g. all intervals equal: no Weibull maximum; the test is undefined, not failed.
            return np.nan, np.nan, np.nan, np.nan
    loglik_w = (stats.weibull_min.logpdf(iv.observed, shape, scale=scale).sum()
                + stats.weibull_min.logsf(iv.censored, shape, scale=scale).sum())
    # The exponential likelihood on the same (shifted) intervals, so that the two compare.
    shifted = iv.exposure
    tau = shifted / n
    loglik_e = -n * np.log(tau) - shifted / tau
    lr = max(2.0 * (loglik_w - loglik_e), 0.0)
    return float(shape), float(scale), float(lr), float(stats.chi2.sf(lr, 1))


def weibull_shape_interval(iv: Intervals, confidence: float = 0.95):
    """Profile-likelihood interval for the Weibull shape c, with censoring.

    For a given c the scale maximizes the likelihood in closed form, λ^c = Σ t^c / n (sum over
    all intervals, observed and censored), which leaves the profile
    ℓ_p(c) = n ln c − n ln(Σ t^c / n) + (c − 1) Σ_obs ln t − n. The interval is
    {c : 2[ℓ_p(ĉ) − ℓ_p(c)] ≤ χ²₁(confidence)} (Wilks).

    Returns
    -------
    (low, high) : tuple of float
        NaN with fewer than two observed intervals.
    """
    from scipy import optimize

    n = iv.observed.size
    if n < 2:
        return np.nan, np.nan
    iv = _positive(iv)
    times = np.concatenate([iv.observed, iv.censored])
    log_obs = np.log(iv.observed).sum()
    # Work with s = t/max(t) so that s^c neither overflows nor underflows; in these units
    # ℓ_p changes only by the constant −n ln(max t), which cancels in the likelihood ratio.
    unit = times.max()
    scaled = times / unit
    log_obs_scaled = log_obs - n * np.log(unit)

    def profile(c):
        return n * np.log(c) - n * np.log(np.sum(scaled**c) / n) + (c - 1) * log_obs_scaled - n

    best = optimize.minimize_scalar(lambda lc: -profile(np.exp(lc)), bounds=(-5, 3),
                                    method="bounded")
    c_hat, top = float(np.exp(best.x)), -float(best.fun)
    drop = stats.chi2.ppf(confidence, 1) / 2

    def below(lc):
        return top - profile(np.exp(lc)) - drop

    lc_hat = np.log(c_hat)
    try:
        low = np.exp(optimize.brentq(below, lc_hat - 6, lc_hat)) if below(lc_hat - 6) > 0 \
            else np.nan
        high = np.exp(optimize.brentq(below, lc_hat, lc_hat + 6)) if below(lc_hat + 6) > 0 \
            else np.nan
    except ValueError:
        return np.nan, np.nan
    return float(low), float(high)


def dispersion_test(counts, exposures):
    """Are jam counts over-dispersed between realizations? Pearson χ² test.

    Under a common rate, realization k's count n_k is Poisson with mean n·T_k/T, and
    X² = Σ (n_k − e_k)²/e_k is ≈ χ²(R − 1). A small p-value means realizations differ in
    their jam rate (e.g. through their packings), so the pooled Poisson interval for τ is too
    narrow.

    Parameters
    ----------
    counts : array_like [R]
        Jams of each realization.
    exposures : array_like [R]
        Flowing time of each realization, s.

    Returns
    -------
    (dispersion, pvalue) : tuple of float
        X²/(R − 1) and the p-value; NaN with fewer than two realizations or no jams.
    """
    counts = np.asarray(counts, float)
    exposures = np.asarray(exposures, float)
    keep = exposures > 0
    counts, exposures = counts[keep], exposures[keep]
    if counts.size < 2 or counts.sum() == 0:
        return np.nan, np.nan
    # Pearson's X² of the counts against a common rate, R − 1 degrees of freedom.
    test = stats.chisquare(counts, counts.sum() * exposures / exposures.sum())
    return float(test.statistic) / (counts.size - 1), float(test.pvalue)


def log_survival_r2(ds: xr.Dataset, point: int):
    """R² and slope-derived mean of a straight-line fit to log S_KM(t) against t.

    Returns
    -------
    (r2, tau) : tuple of float
        NaN with fewer than three distinct jam times.
    """
    km = kaplan_meier(ds, point)
    s = km["survival"].values
    keep = s > 0
    if keep.sum() < 3:
        return np.nan, np.nan
    fit = stats.linregress(km["time"].values[keep], np.log(s[keep]))
    return float(fit.rvalue**2), float(-1.0 / fit.slope) if fit.slope < 0 else np.inf


def fit(ds: xr.Dataset, confidence: float = 0.95, min_jams: int = MIN_JAMS,
        n_resamples: int = 499, seed: int = 0) -> xr.Dataset:
    """Survival-time statistics of every grid point.

    Parameters
    ----------
    ds : xarray.Dataset
        Campaign dataset (docs/dataset.md); failed and pending tasks are ignored.
    confidence : float
        Level of the intervals.
    min_jams : int
        Points with fewer jams are reported but not judged ("too few jams to decide").
    n_resamples : int
        Bootstrap resamples of the goodness-of-fit test.
    seed : int
        Seed of the bootstrap.

    Returns
    -------
    xarray.Dataset
        On ``point`` (grid parameters as coordinates): ``n_realizations``, ``n_jams``,
        ``exposure_time``, ``mean_survival_algebraic`` (+ ``_se``), ``mean_survival``
        (ML, censored) with ``mean_survival_low``/``_high``, ``jams_per_realization``,
        the algebraic means of the other counting conventions (:data:`CONVENTIONS`:
        ``mean_survival_with_final``, ``mean_survival_shakes``,
        ``mean_survival_shakes_with_final``), ``n_shakes``, ``shakes_per_realization``,
        ``gof_statistic``, ``gof_pvalue``, ``weibull_shape``, ``weibull_scale``,
        ``weibull_lr``, ``weibull_pvalue``, ``weibull_shape_low``/``_high`` (profile
        likelihood), ``r2_log_survival``, ``mean_survival_r2`` (from the
        line's slope), ``dispersion`` and ``dispersion_pvalue`` (:func:`dispersion_test`) and
        ``verdict`` (text).
    """
    pts = data.points(ds)
    rng = np.random.default_rng(seed)
    names = ["n_jams", "exposure_time", "mean_survival_algebraic", "mean_survival_algebraic_se",
             "mean_survival", "mean_survival_low", "mean_survival_high", "jams_per_realization",
             "gof_statistic", "gof_pvalue", "weibull_shape", "weibull_scale", "weibull_lr",
             "weibull_pvalue", "weibull_shape_low", "weibull_shape_high", "r2_log_survival",
             "mean_survival_r2", "dispersion", "dispersion_pvalue", "mean_survival_with_final",
             "mean_survival_shakes", "mean_survival_shakes_with_final", "n_shakes",
             "shakes_per_realization"]
    out = {name: np.full(pts.sizes["point"], np.nan) for name in names}
    verdicts = []
    for i, point in enumerate(pts["point"].values):
        iv = intervals(ds, point)
        n = iv.observed.size
        n_real = int(pts["n_finished"].values[i])
        out["n_jams"][i] = n
        out["exposure_time"][i] = iv.exposure if n_real else np.nan
        if n_real == 0:
            verdicts.append("no finished realizations")
            continue
        out["jams_per_realization"][i] = n / n_real
        means = convention_means(ds, point)
        for name in ("mean_survival_with_final", "mean_survival_shakes",
                     "mean_survival_shakes_with_final", "n_shakes"):
            out[name][i] = means[name]
        out["shakes_per_realization"][i] = means["n_shakes"] / n_real
        if n:
            out["mean_survival_algebraic"][i] = iv.observed.mean()
            if n > 1:
                out["mean_survival_algebraic_se"][i] = iv.observed.std(ddof=1) / np.sqrt(n)
        tau, low, high = exponential_mean(n, iv.exposure, confidence)
        out["mean_survival"][i], out["mean_survival_low"][i], out["mean_survival_high"][i] = (
            tau, low, high)
        if n >= 2:
            out["gof_statistic"][i], out["gof_pvalue"][i] = goodness_of_fit(
                iv, n_resamples, rng)
            (out["weibull_shape"][i], out["weibull_scale"][i], out["weibull_lr"][i],
             out["weibull_pvalue"][i]) = weibull_test(iv)
            out["weibull_shape_low"][i], out["weibull_shape_high"][i] = \
                weibull_shape_interval(iv, confidence)
            out["r2_log_survival"][i], out["mean_survival_r2"][i] = log_survival_r2(ds, point)
        tasks = data.tasks_of_point(ds, point)
        out["dispersion"][i], out["dispersion_pvalue"][i] = dispersion_test(
            ds["n_jams"].values[tasks], iv.flow_duration)
        verdict = _verdict(n, out["gof_pvalue"][i], out["weibull_pvalue"][i],
                           out["weibull_shape"][i], min_jams, 1 - confidence)
        if n >= min_jams and out["dispersion_pvalue"][i] < 1 - confidence:
            verdict += (f"; jam counts vary between realizations more than a common rate "
                        f"allows (p = {out['dispersion_pvalue'][i]:.2g}): the interval on τ is "
                        "too narrow")
        verdicts.append(verdict)
    attrs = {
        "mean_survival_algebraic": ("s", "algebraic mean of observed survival times"),
        "mean_survival_with_final": ("s", "algebraic mean survival, between jams, final "
                                          "intervals included"),
        "mean_survival_shakes": ("s", "algebraic mean survival, between shakes"),
        "mean_survival_shakes_with_final": ("s", "algebraic mean survival, between shakes, "
                                                 "final intervals included"),
        "n_shakes": ("1", "shakes"),
        "shakes_per_realization": ("1", "mean shakes per finished realization"),
        "mean_survival_algebraic_se": ("s", "standard error of the algebraic mean"),
        "mean_survival": ("s", "ML mean survival time, exponential law, final intervals censored"),
        "mean_survival_low": ("s", "lower confidence bound (exact Poisson)"),
        "mean_survival_high": ("s", "upper confidence bound (exact Poisson)"),
        "exposure_time": ("s", "total flowing time"),
        "n_jams": ("1", "jams"),
        "jams_per_realization": ("1", "mean jams per finished realization"),
        "gof_statistic": ("1", "sup |S_KM - exp(-t/tau)|"),
        "gof_pvalue": ("1", "parametric-bootstrap p-value of the exponential law"),
        "weibull_shape": ("1", "Weibull shape c (1 = exponential)"),
        "weibull_scale": ("s", "Weibull scale"),
        "weibull_lr": ("1", "likelihood ratio 2(lW - lE)"),
        "weibull_pvalue": ("1", "chi2(1) p-value of Weibull vs exponential"),
        "weibull_shape_low": ("1", "lower profile-likelihood bound of the Weibull shape"),
        "weibull_shape_high": ("1", "upper profile-likelihood bound of the Weibull shape"),
        "r2_log_survival": ("1", "R^2 of a line through log S_KM(t)"),
        "mean_survival_r2": ("s", "-1/slope of that line"),
        "dispersion": ("1", "Pearson X2/(R-1) of jam counts between realizations"),
        "dispersion_pvalue": ("1", "chi2(R-1) p-value of a common jam rate"),
    }
    result = xr.Dataset(coords=pts.coords)
    result["n_realizations"] = ("point", pts["n_finished"].values,
                                {"units": "1", "long_name": "finished realizations"})
    for name in names:
        units, long_name = attrs[name]
        result[name] = ("point", out[name], {"units": units, "long_name": long_name})
    result["verdict"] = ("point", np.array(verdicts, dtype=object))
    result.attrs.update(confidence=confidence, min_jams=min_jams, n_resamples=n_resamples)
    return result


def _verdict(n, gof_p, weibull_p, shape, min_jams, alpha) -> str:
    if n == 0:
        return "no jams: only a lower bound on the mean survival time"
    if n < min_jams:
        return f"too few jams to decide ({n} < {min_jams})"
    # Two tests judge one law: each at α/2 (Bonferroni), so that an exponential law is called
    # "not exponential" at most at the stated rate α.
    rejected = []
    if gof_p < alpha / 2:
        rejected.append(f"goodness of fit p = {gof_p:.3g}")
    if weibull_p < alpha / 2:
        trend = "falling" if shape < 1 else "rising"
        rejected.append(f"Weibull c = {shape:.2f}, p = {weibull_p:.3g} (jam hazard {trend} "
                        "with time since the last jam)")
    if rejected:
        return "not exponential: " + "; ".join(rejected)
    return f"consistent with exponential (goodness of fit p = {gof_p:.2g})"
