"""The report's words: what each estimator's results say, one function per section, and the
methods paragraphs (analysis.report puts them on the page)."""

from __future__ import annotations

import numpy as np

from . import data

SURVIVAL_METHOD = (
    "Survival times pooled over each point's finished realizations. τ̂ is the maximum-likelihood "
    "mean of an exponential law with each realization's final flowing interval right-censored, "
    "with an exact (Poisson/χ²) interval; the algebraic mean drops those intervals. Goodness of "
    "fit: Kolmogorov distance between Kaplan–Meier and exp(−t/τ̂), parametric bootstrap with "
    "refitting and the same censoring; Weibull against exponential by likelihood ratio. Points "
    "with fewer than 10 jams are not judged.")

RATE_METHOD = (
    "Jams per second of flow in bins of equal flowing time (jammed and shaking periods are not "
    "exposure). Constant rate tested against a piecewise-constant rate (χ², B − 1 d.o.f.) and "
    "against a log-linear trend (χ², 1 d.o.f.). Whether a shake changes the rate: jams per "
    "second of flow before each realization's first jam against after its shakes, the exact "
    "conditional rate-ratio test.")

ARCH_METHOD = (
    "At each jam's detection the run keeps the grains within D/2 + 3 d_l of the outlet's centre "
    "with their contacts and normal forces (the task file's snapshot). The arch is the lowest "
    "chain of grains in contact, pressing, from the left wall to the right across the opening "
    "(the lower boundary of the contact network, dead ends dropped); its size is its number of "
    "grains; its arch vector runs from its first grain's centre to its last's (To & Lai, Phys. "
    "Rev. E 66, 011308 (2002)); a foot is on the rim when the wall particle it rests on is one "
    "of the outlet's rim particles. Means over the arches found, ± standard error.")

JAMPROB_METHOD = (
    "Jams per grain discharged, exact intervals; zero-jam points give upper bounds. Poisson GLM "
    "with the grains discharged as exposure, one observation per realization, x = D/d: "
    "exponential exp(α − a x) and gaussian exp(α − b x²) compared by AIC and each tested "
    "against the model with both terms. D*: outlet width with one expected jam per hopper-full, "
    "Fieller-type interval.")

FLUX_METHOD = (
    "Steady flux: the kernel's rule, mass leaving between the 10 % and 90 % exit quantiles over "
    "that interval less shaking time. Point errors over realizations: s/√r, Student-t interval (r − 1 d.o.f.). Beverloo "
    "V = C ρ_b √g (D − k d)^{3/2} fitted per curve with each realization's measured ρ_b and d, "
    "constant relative scatter estimated from the residuals, Student-t intervals.")

CONVERGENCE_METHOD = (
    "Relative standard error of each headline statistic after each realization, against the "
    "core-hours spent (discharge plus settling wall time); realizations needed from the 1/√r "
    "law.")

def status_text(ds, counts, pts) -> str:
    total = int(sum(counts.values()))
    finished = sum(v for k, v in counts.items() if k in data.FINISHED_STATUSES)
    parts = [f"{finished} of {total} realizations have finished "
             f"({', '.join(f'{v} {k}' for k, v in sorted(counts.items()))}) over "
             f"{pts.sizes['point']} grid points."]
    if counts.get("failed"):
        errors = ds["error"].values[data.status_names(ds["status"]) == "failed"].astype(str)
        unique, n = np.unique(errors, return_counts=True)
        listed = "; ".join(f"{c}× “{e or 'no message'}”" for e, c in zip(unique, n))
        parts.append(f"Failed tasks: {listed}. Failed and pending tasks are left out of every "
                     "statistic; if failures depend on the physics (e.g. small outlets), the "
                     "statistics of those points are biased.")
    if counts.get("pending"):
        parts.append(f"{counts['pending']} tasks are pending: the numbers will change.")
    singles = int((pts["n_finished"].values == 1).sum())
    if singles:
        parts.append(f"{singles} grid points have a single finished realization: no "
                     "realization-level error is defined there.")
    return " ".join(parts)

def survival_text(surv, confidence) -> str:
    n = surv.sizes["point"]
    min_jams = surv.attrs["min_jams"]
    verdicts = surv["verdict"].values.astype(str)
    judged = [i for i in range(n) if surv["n_jams"].values[i] >= min_jams]
    exp_ok = [i for i in judged if verdicts[i].startswith("consistent")]
    few = [i for i in range(n) if 0 < surv["n_jams"].values[i] < min_jams]
    none = [i for i in range(n) if surv["n_jams"].values[i] == 0
            and surv["n_realizations"].values[i] > 0]
    if judged:
        text = [f"{len(judged)} of {n} points have at least {min_jams} jams; at "
                f"{len(exp_ok)} of them the survival times are consistent with an exponential "
                f"law (a Poisson process) at the {100 * (1 - confidence):g} % level."]
    else:
        text = [f"No point has {min_jams} jams yet: whether survival times are exponential "
                "cannot be judged anywhere."]
    rejected = [i for i in judged if i not in exp_ok]
    if rejected:
        text.append("Not exponential: " + "; ".join(
            f"{data.describe_point(surv, i)} ({verdicts[i][len('not exponential: '):]})"
            for i in rejected) + ".")
    if few:
        text.append("Too few jams to decide: " + "; ".join(
            f"{data.describe_point(surv, i)} ({int(surv['n_jams'].values[i])})" for i in few)
                    + ". Their means are given with exact but wide intervals.")
    if none:
        text.append("No jams at " + "; ".join(data.describe_point(surv, i) for i in none)
                    + ": only a lower bound on the mean survival time.")
    ratio = surv["mean_survival_algebraic"].values / surv["mean_survival"].values
    biased = [i for i in range(n) if np.isfinite(ratio[i])
              and surv["mean_survival_algebraic"].values[i] < surv["mean_survival_low"].values[i]]
    if biased:
        plural = "s" if len(biased) > 1 else ""
        text.append(f"At {len(biased)} point{plural} the algebraic mean (as in Kondic (2014)) "
                    "lies below "
                    "the interval of the censored estimate: dropping each realization's final "
                    "uncensored interval biases it low.")
    if len(judged) > 1:
        text.append(f"With {len(judged)} points judged, up to about "
                    f"{(1 - confidence) * len(judged):.1f} would be called not exponential by "
                    "chance alone even if all were.")
    return " ".join(text)

def rate_text(rate, axis, confidence) -> str:
    what = "elapsed time" if axis == "time" else "grains remaining"
    p = np.fmin(rate["pvalue_trend"].values, rate["pvalue_any"].values)
    judged = np.isfinite(p) & (np.nansum(rate["n_jams"].values, axis=1)
                               >= rate.attrs["min_jams"])
    rejected = [i for i in range(rate.sizes["point"]) if judged[i]
                and str(rate["verdict"].values[i]).startswith("rate changes")]
    if not judged.any():
        return f"Against {what}: no point has enough jams to test a constant rate."
    text = (f"Against {what}: {int(judged.sum())} points have enough jams to test a constant "
            f"rate; it is rejected at {len(rejected)} of them")
    if rejected:
        text += " (" + "; ".join(data.describe_point(rate, i) for i in rejected) + ")"
    return text + "."

def shake_effect_text(effect) -> str:
    """One sentence on the points whose rate after shakes differs from the rate before."""
    p = effect["pvalue"].values
    tested = np.isfinite(p) & (effect["jams_before"].values + effect["jams_after"].values >= 10)
    if not tested.any():
        return "Before and after shakes: no point has enough jams to compare the rates."
    differ = [i for i in np.flatnonzero(tested) if p[i] < 0.05]
    text = (f"After shakes against before the first jam: the rate differs (p < 0.05) at "
            f"{len(differ)} of {int(tested.sum())} points with 10 jams or more")
    if differ:
        text += " (" + "; ".join(f"{data.describe_point(effect, i)}: ×"
                                 f"{effect['rate_ratio'].values[i]:.2g}" for i in differ) + ")"
    return text + "."


def curve_name(fit, c) -> str:
    parts = []
    for n in fit.coords:
        if n in ("curve", "law") or fit[n].dims != ("curve",):
            continue
        value = data.plain(fit[n].values[c])
        parts.append(f"θ = {value:g}°" if n == "wall_angle" else f"{n} = {value}")
    return ", ".join(parts)

def jamprob_text(points, fit) -> str:
    text = []
    for c in range(fit.sizes["curve"]):
        label = curve_name(fit, c)
        verdict = str(fit["verdict"].values[c])
        best = str(fit["preferred_law"].values[c])
        line = f"{label or 'All points'}: {verdict}."
        if best:
            d = fit["critical_width"].sel(law=best).values[c]
            lo = fit["critical_width_low"].sel(law=best).values[c]
            hi = fit["critical_width_high"].sel(law=best).values[c]
            n0 = fit["hopper_grains"].values[c]
            if np.isfinite(d):
                if np.isfinite(lo) and np.isfinite(hi):
                    interval = f"[{100 * lo:.3g}, {100 * hi:.3g}] cm"
                else:
                    interval = "(interval unbounded: the data do not pin it down)"
                line += (f" One jam per hopper-full ({int(n0)} grains) is expected at "
                         f"D* = {100 * d:.3g} cm {interval} ({best} law)"
                         + (", an extrapolation beyond the widths run"
                            if d > points["outlet_width"].max() or d < points["outlet_width"].min()
                            else "") + ".")
        text.append(line)
    zero = points["n_jams"].values == 0
    zero &= points["grains_discharged"].values > 0
    if zero.any():
        many = zero.sum() > 1
        text.append(f"{int(zero.sum())} point{'s' if many else ''} had no jam; that bounds "
                    "the jam probability "
                    "from above but does not show a critical width D_c beyond which no jam "
                    "occurs: a law that keeps falling predicts the same zero counts.")
    return " ".join(text)

def flux_text(fit) -> str:
    lines = []
    for c in range(fit.sizes["curve"]):
        label = curve_name(fit, c)
        lines.append(f"{label}: {fit['verdict'].values[c]}.")
    return "Beverloo law: " + " ".join(lines)

def convergence_text(plan, target) -> str:
    more = plan["more_core_hours"].values
    if not np.isfinite(more).any():
        return ("Relative errors are not yet defined (no jams, or single realizations): run "
                "more realizations.")
    worst = np.unravel_index(np.nanargmax(more), more.shape)
    stat = str(plan["statistic"].values[worst[1]])
    undefined = np.isnan(plan["relative_error"].sel(statistic="mean_survival").values)
    undefined &= plan["n_realizations"].values > 0
    note = (f" At {int(undefined.sum())} point{'s' if undefined.sum() > 1 else ''} no jam has "
            "been seen, so the jam statistics' error is not yet defined there; they will need "
            "more still." if undefined.any() else "")
    return (f"For a {100 * target:g} % relative error in every statistic the most expensive "
            f"point is {data.describe_point(plan, worst[0])}, where {stat.replace('_', ' ')} "
            f"needs about {int(plan['more_realizations'].values[worst])} more realizations "
            f"({more[worst]:.3g} core-hours). Statistics driven by jams at large outlets "
            "converge slowest: their error is 1/√(number of jams)." + note)

def target_text(ds) -> str:
    statistics = str(ds.attrs["target_statistics"]).replace(" ", ", ").replace("_", " ")
    return f"{statistics} to {100 * float(ds.attrs['target_relative_error']):g} %"

def allocation_text(ds, frame) -> str:
    counts = frame["stop"].value_counts()
    n = frame["n_realizations"].to_numpy()
    return (f"Adaptive campaign ({target_text(ds)}): realizations per point from "
            f"{int(n.min())} to {int(n.max())}; points stopped: "
            + ", ".join(f"{k}: {v}" for k, v in counts.items()) + ".")
