"""The time-step preset study: jam statistics and flux of coarser settings against a reference.

Reads a finished campaign whose grid points differ in ``integrator`` and
``steps_per_collision`` (``examples/preset-study.toml``, ``examples/preset-study-full.toml``)
and compares every point with the reference point (Gear at δ = 50 by default):

- **jams per grain discharged** (:func:`analysis.jamprob.per_point`, Garwood interval) and the
  **mean survival time** (:func:`analysis.survival.fit`: the censored maximum-likelihood mean,
  exact interval), each as a ratio to the reference with its exact conditional interval
  (:func:`rate_ratio`);
- **mass flux** and **empty time** (per-realization values, Welch's t interval on the
  difference of means, as a fraction of the reference mean).

A setting is *indistinguishable at the 10 % level* when every ratio's interval contains 1 (no
difference detected) and, for the verdict to mean something, the interval lies inside
[0.9, 1.1] (a 10 % difference would have been detected: an equivalence test, two one-sided
tests at the same level). Both are reported, since with a few hundred jams the first can hold
while the second cannot.

    python -m bench.preset runs/preset-study [--json OUT.json] [--plot OUT.png]

References
----------
F. Garwood, Biometrika 28, 437 (1936) (exact Poisson interval).
J. Przyborowski & H. Wilenski, Biometrika 31, 313 (1940) (the ratio of two Poisson rates,
conditional on their sum: a binomial proportion).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys

import numpy as np
from scipy import stats

EQUIVALENCE_MARGIN = 0.10
"""The study's question: is a setting within 10 % of the reference?"""


def rate_ratio(count, exposure, count_ref, exposure_ref, confidence: float = 0.95):
    """Ratio of two Poisson rates (count/exposure over count_ref/exposure_ref) with its exact
    conditional interval and two-sided p-value of equal rates.

    Given the total n + n_ref, n is binomial with p = λE/(λE + λ_ref E_ref); the
    Clopper–Pearson interval on p (:func:`scipy.stats.binomtest`) maps to one on the ratio
    ρ = λ/λ_ref = [p/(1 − p)] E_ref/E. Valid for any counts, unlike a normal approximation on
    log ρ.

    Parameters
    ----------
    count, count_ref : int
        Events (jams) of the setting and of the reference.
    exposure, exposure_ref : float
        Their exposures (grains discharged, or seconds of flow), > 0.

    Returns
    -------
    (ratio, low, high, pvalue) : tuple of float
        NaN throughout when either exposure is not positive or there are no events at all.
    """
    count, count_ref = int(count), int(count_ref)
    if not (exposure > 0 and exposure_ref > 0) or count + count_ref == 0:
        return math.nan, math.nan, math.nan, math.nan
    share = exposure / (exposure + exposure_ref)
    test = stats.binomtest(count, count + count_ref, share)
    ci = test.proportion_ci(confidence_level=confidence, method="exact")
    odds = exposure_ref / exposure

    def to_ratio(p):
        return math.inf if p >= 1.0 else p / (1.0 - p) * odds

    ratio = to_ratio(count / (count + count_ref))
    return ratio, to_ratio(ci.low), to_ratio(ci.high), float(test.pvalue)


def mean_ratio(values, values_ref, confidence: float = 0.95):
    """Ratio of the means of two samples of per-realization values (flux, empty time) with a
    Welch t interval on the difference of the means divided by the reference mean: (ratio,
    low, high, pvalue). NaN when either sample has fewer than 2 finite values."""
    a = np.asarray(values, float)
    b = np.asarray(values_ref, float)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if a.size < 2 or b.size < 2:
        return math.nan, math.nan, math.nan, math.nan
    test = stats.ttest_ind(a, b, equal_var=False)
    ci = test.confidence_interval(confidence)
    ref = b.mean()
    return (a.mean() / ref, 1.0 + ci.low / ref, 1.0 + ci.high / ref, float(test.pvalue))


def compare(ds, reference=("gear4", 50.0), confidence: float = 0.95) -> list[dict]:
    """Every grid point's statistics and their ratios to the reference point.

    Parameters
    ----------
    ds : xarray.Dataset
        Campaign dataset (docs/dataset.md) whose points differ in ``integrator`` and/or
        ``steps_per_collision``.
    reference : (str, float)
        The reference point's integrator and δ.

    Returns
    -------
    list of dict
        One row per point: ``integrator``, ``steps_per_collision``, ``realizations`` (finished),
        ``failed``,
        ``jams``, ``grains_discharged``, ``jam_probability`` (+ ``_low``/``_high``),
        ``mean_survival`` (s, + ``_low``/``_high``), ``mean_survival_algebraic`` (s, + ``_se``),
        ``weibull_shape`` (+ ``_low``/``_high``, profile likelihood), ``mass_flux`` (kg/s, + ``_low``/``_high``),
        ``empty_time`` (s, mean of the emptied realizations), and for each of
        ``jam_probability``, ``mean_survival``, ``mass_flux``, ``empty_time`` a
        ``*_ratio`` with ``*_ratio_low``/``_high`` and ``*_pvalue`` against the reference.
    """
    from analysis import data, flux, jamprob, survival

    from campaign.schema import status_names
    from kernel.scene import Scene

    pts = data.points(ds)
    failed = status_names(ds["status"].values) == "failed"
    # A key neither on an axis nor in [scene] has the Scene's default.
    defaults = {f.name: f.default for f in dataclasses.fields(Scene)} | data.scene_defaults(ds)
    jp = jamprob.per_point(ds, confidence)
    sv = survival.fit(ds, confidence, n_resamples=99)
    fx = flux.per_point(ds, confidence)
    rows = []
    for i, point in enumerate(pts["point"].values):
        scene = data.scene_of_point(ds, pts, i)
        tasks = data.tasks_of_point(ds, point)
        empty = ds["empty_time"].values[tasks].astype(float)
        rows.append({
            "integrator": str(scene.get("integrator", defaults["integrator"])),
            "steps_per_collision": float(scene.get("steps_per_collision",
                                                   defaults["steps_per_collision"])),
            "realizations": int(pts["n_finished"].values[i]),
            "failed": int((failed & (ds["point"].values == point)).sum()),
            "jams": int(jp["n_jams"].values[i]),
            "grains_discharged": float(jp["grains_discharged"].values[i]),
            "jam_probability": float(jp["jam_probability"].values[i]),
            "jam_probability_low": float(jp["jam_probability_low"].values[i]),
            "jam_probability_high": float(jp["jam_probability_high"].values[i]),
            "exposure_time": float(sv["exposure_time"].values[i]),
            "mean_survival": float(sv["mean_survival"].values[i]),
            "mean_survival_low": float(sv["mean_survival_low"].values[i]),
            "mean_survival_high": float(sv["mean_survival_high"].values[i]),
            "mean_survival_algebraic": float(sv["mean_survival_algebraic"].values[i]),
            "mean_survival_algebraic_se": float(sv["mean_survival_algebraic_se"].values[i]),
            "weibull_shape": float(sv["weibull_shape"].values[i]),
            "weibull_shape_low": float(sv["weibull_shape_low"].values[i]),
            "weibull_shape_high": float(sv["weibull_shape_high"].values[i]),
            "mass_flux": float(fx["mass_flux"].values[i]),
            "mass_flux_low": float(fx["mass_flux_low"].values[i]),
            "mass_flux_high": float(fx["mass_flux_high"].values[i]),
            "empty_time": float(np.nanmean(empty)) if np.isfinite(empty).any() else math.nan,
            "_flux": ds["mass_flux"].values[tasks].astype(float),
            "_empty": empty,
        })
    ref = [r for r in rows if (r["integrator"], r["steps_per_collision"]) == tuple(reference)]
    if not ref:
        raise ValueError(f"no grid point with integrator {reference[0]!r} and "
                         f"steps_per_collision {reference[1]:g} (the reference)")
    ref = ref[0]
    for r in rows:
        r["jam_probability_ratio"], r["jam_probability_ratio_low"], \
            r["jam_probability_ratio_high"], r["jam_probability_pvalue"] = rate_ratio(
                r["jams"], r["grains_discharged"], ref["jams"], ref["grains_discharged"],
                confidence)
        # τ = T/n: the ratio of mean survival times is the inverse of the ratio of jam rates
        # per second of flow, so its interval is the inverted rate-ratio interval.
        rho, low, high, p = rate_ratio(r["jams"], r["exposure_time"], ref["jams"],
                                       ref["exposure_time"], confidence)
        r["mean_survival_ratio"], r["mean_survival_ratio_low"], \
            r["mean_survival_ratio_high"], r["mean_survival_pvalue"] = (
                1.0 / rho if rho else math.inf, 1.0 / high if high else math.inf,
                1.0 / low if low else math.inf, p)
        for name, key in (("mass_flux", "_flux"), ("empty_time", "_empty")):
            (r[f"{name}_ratio"], r[f"{name}_ratio_low"], r[f"{name}_ratio_high"],
             r[f"{name}_pvalue"]) = mean_ratio(r[key], ref[key], confidence)
    for r in rows:
        del r["_flux"], r["_empty"]
    rows.sort(key=lambda r: (r["integrator"], r["steps_per_collision"]))
    return rows


def verdict(row: dict, keys=("jam_probability", "mean_survival"),
            margin: float = EQUIVALENCE_MARGIN) -> str:
    """"indistinguishable", "no difference detected, but a 10 % one cannot be excluded" or
    "different" for one row of :func:`compare` over the ratios named in ``keys``."""
    lows = [row[f"{k}_ratio_low"] for k in keys]
    highs = [row[f"{k}_ratio_high"] for k in keys]
    if any(not (math.isfinite(lo) and math.isfinite(hi)) for lo, hi in zip(lows, highs)):
        return "not measured"
    if any(lo > 1.0 or hi < 1.0 for lo, hi in zip(lows, highs)):
        return "different"
    if all(lo >= 1.0 - margin and hi <= 1.0 + margin for lo, hi in zip(lows, highs)):
        return "indistinguishable"
    return f"no difference detected; {100 * margin:.0f} % not excluded"


def _interval(value, low, high, fmt="{:.3g}") -> str:
    if not math.isfinite(value):
        return "–"
    return f"{fmt.format(value)} [{fmt.format(low)}, {fmt.format(high)}]"


def markdown_table(rows: list[dict], full: bool = False) -> str:
    """The study's table in Markdown: the jam columns, or with ``full`` the flux columns."""
    if full:
        head = ("| integrator | δ | realizations | mass flux (kg/s) | ratio | empty time (s) | "
                "ratio |\n|---|---|---|---|---|---|---|")
        lines = [head]
        for r in rows:
            empty = f"{r['empty_time']:.3g}" if math.isfinite(r["empty_time"]) else "–"
            lines.append(
                f"| {r['integrator']} | {r['steps_per_collision']:g} | {r['realizations']} | "
                f"{_interval(r['mass_flux'], r['mass_flux_low'], r['mass_flux_high'], '{:.4g}')} | "
                f"{_interval(r['mass_flux_ratio'], r['mass_flux_ratio_low'], r['mass_flux_ratio_high'], '{:.3f}')} | "
                f"{empty} | "
                f"{_interval(r['empty_time_ratio'], r['empty_time_ratio_low'], r['empty_time_ratio_high'], '{:.3f}')} |")
        return "\n".join(lines)
    head = ("| integrator | δ | realizations | jams | grains discharged | jams per 1,000 grains "
            "| ratio | mean survival (s) | ratio | algebraic mean (s) | Weibull shape | verdict |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        p = 1e3 * np.array([r["jam_probability"], r["jam_probability_low"],
                            r["jam_probability_high"]])
        done = f"{r['realizations']}" + (f" ({r['failed']} failed)" if r["failed"] else "")
        lines.append(
            f"| {r['integrator']} | {r['steps_per_collision']:g} | {done} | "
            f"{r['jams']} | {r['grains_discharged']:.0f} | {_interval(*p)} | "
            f"{_interval(r['jam_probability_ratio'], r['jam_probability_ratio_low'], r['jam_probability_ratio_high'], '{:.3f}')} | "
            f"{_interval(r['mean_survival'], r['mean_survival_low'], r['mean_survival_high'], '{:.3f}')} | "
            f"{_interval(r['mean_survival_ratio'], r['mean_survival_ratio_low'], r['mean_survival_ratio_high'], '{:.3f}')} | "
            f"{r['mean_survival_algebraic']:.3f} ± {r['mean_survival_algebraic_se']:.3f} | "
            f"{_interval(r['weibull_shape'], r['weibull_shape_low'], r['weibull_shape_high'], '{:.2f}')} | "
            f"{verdict(r)} |")
    return "\n".join(lines)


def plot(rows: list[dict], path, reference=("gear4", 50.0)) -> None:
    """Jams per 1,000 grains and mean survival time against δ, one line per integrator; the
    grey band is the reference's value ± 10 %, and a point with failed realizations says how
    many of its realizations finished."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), constrained_layout=True)
    offsets = {"gear4": -0.6, "verlet": 0.6}  # δ-offsets so the error bars do not overlap
    for integrator, marker in (("gear4", "o"), ("verlet", "s")):
        sel = [r for r in rows if r["integrator"] == integrator]
        if not sel:
            continue
        delta = np.array([r["steps_per_collision"] for r in sel]) + offsets[integrator]
        for ax, key, scale in ((axes[0], "jam_probability", 1e3), (axes[1], "mean_survival", 1)):
            y = scale * np.array([r[key] for r in sel])
            lo = scale * np.array([r[f"{key}_low"] for r in sel])
            hi = scale * np.array([r[f"{key}_high"] for r in sel])
            ax.errorbar(delta, y, yerr=[y - lo, hi - y], marker=marker, capsize=3,
                        label={"gear4": "Gear (4th order)", "verlet": "velocity Verlet"}[
                            integrator])
            for r, x, value in zip(sel, delta, y):
                if r["failed"]:
                    done = r["realizations"]
                    ax.annotate(f"{done} of {done + r['failed']}\nsettled", (x, value),
                                xytext=(6, 0), textcoords="offset points", fontsize=7,
                                va="center", ha="left")
    ref = [r for r in rows if (r["integrator"], r["steps_per_collision"]) == tuple(reference)]
    for ax, key, scale in ((axes[0], "jam_probability", 1e3), (axes[1], "mean_survival", 1)):
        if ref:
            value = scale * ref[0][key]
            ax.axhspan(value * (1 - EQUIVALENCE_MARGIN), value * (1 + EQUIVALENCE_MARGIN),
                       color="0.85", zorder=0,
                       label=f"{reference[0]} δ = {reference[1]:g} ± 10 %")
    axes[0].set_ylabel("jams per 1,000 grains discharged")
    axes[1].set_ylabel("mean survival time (s)")
    for ax in axes:
        ax.set_xlabel("δ = τ_c / Δt (steps per collision)")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best")
    fig.suptitle("Jam statistics against the time step (95 % intervals)", fontsize=10)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.preset", description=__doc__.split("\n")[0])
    p.add_argument("output", help="campaign output directory (or its campaign.nc)")
    p.add_argument("--reference", default="gear4:50",
                   help="reference point as INTEGRATOR:DELTA (default gear4:50)")
    p.add_argument("--confidence", type=float, default=0.95)
    p.add_argument("--full", action="store_true", help="print the flux table instead")
    p.add_argument("--json", help="write the rows as JSON here")
    p.add_argument("--plot", help="write the jam figure (PNG) here")
    args = p.parse_args(argv)
    if not 0 < args.confidence < 1:
        p.error(f"--confidence must be in (0, 1), got {args.confidence}")
    try:
        integrator, delta = args.reference.split(":")
        reference = (integrator, float(delta))
    except ValueError:
        p.error(f"--reference must be INTEGRATOR:DELTA (e.g. gear4:50), got {args.reference!r}")
    from analysis.data import open_campaign

    try:
        ds = open_campaign(args.output)
        rows = compare(ds, reference, args.confidence)
    except (FileNotFoundError, ValueError) as exc:
        print(f"bench.preset: error: {exc}", file=sys.stderr)
        return 2
    print(markdown_table(rows, full=args.full))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1, allow_nan=True)
    if args.plot:
        plot(rows, args.plot, reference)
    return 0


if __name__ == "__main__":
    sys.exit(main())
