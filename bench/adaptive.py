"""Adaptive campaigns on synthetic truth: ``python -m bench.adaptive {coverage,ratio}``.

Both commands draw realizations from :func:`analysis.synthetic.make_campaign` (known laws:
Poisson jams in flowing time, Beverloo flux with 3 % noise; each realization's cost is its
synthetic wall time plus the settling of its packing) and let the real allocator
(:class:`campaign.adaptive.Allocator`, the scheduler's) choose them on simulated ranks
(:func:`campaign.adaptive.simulate`). A point's n-th realization is the n-th of the synthetic
dataset, as a seed is a function of (parameters, index) in a campaign; so a sequential and a
fixed design of the same replicate share their realizations.

``coverage`` — honest statistics under sequential stopping. For each headline statistic on
its own (a target on that statistic only), each design stops each point by the campaign's rule,
and at the stopping point the report's estimate and 95 % interval are computed from all the
realizations run: the Garwood interval of the jam probability (:func:`analysis.glm
.garwood_interval`) and of the mean survival time (:func:`analysis.survival
.exponential_mean`), the Student t interval of the mean flux (:func:`analysis.flux
.mean_interval`), the same on the mean empty time (the report gives its
standard error only). Designs: ``naive`` (stop as soon as the error looks small:
min_realizations = 2, min_jams = 1), ``default`` (campaign.adaptive's defaults), ``min30``
(min_realizations = 30) and, for each, a ``fixed`` design with as many realizations per point
as the sequential one used on average.
Printed per statistic and design: mean realizations per point, relative bias of the estimate
(%, with its Monte Carlo standard error) and coverage of the interval (%, ± its binomial
standard error). Truths: the mean survival time 1/λ and the jam probability p(D) are the
laws' own; the flux is the Beverloo law at the nominal packing (the realizations' mean to
10⁻⁶); the empty time, which no formula gives, is the mean of 4,000 independent realizations
per point.

``ratio`` — the benchmark: a Table-3-like grid (five outlet widths whose jam probabilities
span 100×, two wall angles), every point to a 10 % relative error on all four statistics.
Core-hours until every point has met it, adaptive (the allocator on ``--ranks`` simulated
ranks, realizations still running when the last point stops included) against the best
uniform design: the smallest realizations per point at which every point meets the target,
found in hindsight on the same realizations (an oracle no uniform campaign has, so the ratio
is a lower bound on the saving). Printed per replicate, then the median ratio.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from analysis import precision
from campaign import adaptive
from campaign.adaptive import Allocator, Outcome, Target

COVERAGE_GRID = {"outlet_widths": (0.028, 0.032, 0.036), "wall_angles": (60.0,)}
RATIO_GRID = {"outlet_widths": (0.028, 0.032, 0.036, 0.040, 0.045),
              "wall_angles": (30.0, 60.0)}
COVERAGE_ERRORS = {"mean_survival": 0.1, "jam_probability": 0.1, "mass_flux": 0.01,
                   "empty_time": 0.01}
"""Target per statistic in the coverage study: tight enough that the stop is sequential (the
jam statistics need ~100 jams, 7-56 realizations; the flux and the empty time, 3 % noise, ~9)."""
DESIGNS = {"naive": {"min_realizations": 2, "min_jams": 1},
           "default": {"min_realizations": adaptive.DEFAULT_MIN_REALIZATIONS,
                       "min_jams": adaptive.DEFAULT_MIN_JAMS},
           "min30": {"min_realizations": 30, "min_jams": adaptive.DEFAULT_MIN_JAMS}}


def outcomes(ds) -> dict[int, list[Outcome]]:
    """Each point's realizations of a synthetic dataset, in index order, as the allocator sees
    them (the fields :func:`campaign.adaptive.outcome_from_result` takes from a task file)."""
    n_task = ds.sizes["task"]
    survival = np.bincount(ds["jam_task"].values, weights=ds["survival_time"].values,
                           minlength=n_task)
    flow = survival + np.nan_to_num(ds["final_flow_time"].values)
    cost = precision.realization_core_seconds(ds["wall_time"].values,
                                              ds["packing_settle_wall_time"].values,
                                              ds["settle_wall_time"].values)
    out: dict[int, list[Outcome]] = {}
    order = np.lexsort((ds["realization"].values, ds["point"].values))
    for k in order:
        out.setdefault(int(ds["point"].values[k]), []).append(Outcome(
            n_jams=int(ds["n_jams"].values[k]),
            grains_discharged=int(ds["grains_exited"].values[k]), flow_time=float(flow[k]),
            mass_flux=float(ds["mass_flux"].values[k]),
            empty_time=float(ds["empty_time"].values[k]), core_seconds=float(cost[k])))
    return out


def run_adaptive(target: Target, draws: dict[int, list[Outcome]], ranks: int) -> Allocator:
    """An adaptive campaign of ``draws`` to ``target`` on ``ranks`` simulated ranks."""
    estimate = {p: float(np.mean([o.core_seconds for o in v[:3]])) for p, v in draws.items()}
    allocator = Allocator(target, estimate)
    pilot = [(p, r) for p in draws for r in range(target.min_realizations)]
    for p in draws:
        allocator.extend(p, target.min_realizations)

    def draw(point, realization):
        if realization >= len(draws[point]):
            raise RuntimeError(f"point {point} needs more than {len(draws[point])} synthetic "
                               "realizations: raise --cap")
        return draws[point][realization]

    adaptive.simulate(allocator, draw, ranks, pilot)
    return allocator


def interval(statistic: str, sample: list[Outcome]) -> tuple[float, float, float]:
    """(estimate, low, high) of ``statistic`` from these realizations, as the report has them."""
    from analysis.flux import mean_interval
    from analysis.glm import garwood_interval
    from analysis.survival import exponential_mean

    n_jams = sum(o.n_jams for o in sample)
    if statistic == "mean_survival":
        return tuple(float(v) for v in exponential_mean(n_jams,
                                                        sum(o.flow_time for o in sample)))
    if statistic == "jam_probability":
        return tuple(float(v) for v in garwood_interval(
            n_jams, sum(o.grains_discharged for o in sample)))
    # The flux and the empty time: a mean over realizations, with the same t interval.
    values = np.array([getattr(o, statistic) for o in sample], dtype=float)
    values = values[np.isfinite(values)]
    _, low, high = mean_interval(values, 0.95)
    return float(values.mean()), low, high


def truths(seed: int, n_realizations: int = 4000) -> dict[str, dict[int, float]]:
    """The true value of each statistic at each point of :data:`COVERAGE_GRID` (the empty
    time's from ``n_realizations`` independent realizations per point)."""
    from analysis import synthetic

    big = synthetic.make_campaign(**COVERAGE_GRID, n_realizations=n_realizations, seed=seed)
    truth = synthetic.truth(big)["points"]
    empty = big["empty_time"].values.reshape(len(truth), -1)
    return {"mean_survival": {p["point"]: p["mean_survival_time"] for p in truth},
            "jam_probability": {p["point"]: p["jam_probability"] for p in truth},
            "mass_flux": {p["point"]: p["mass_flux"] for p in truth},
            "empty_time": {p["point"]: float(np.nanmean(empty[p["point"]])) for p in truth}}


def coverage(replicates: int, cap: int, ranks: int, seed: int,
             truth_realizations: int = 4000) -> dict:
    """The coverage study (module docstring); returns the rows it prints."""
    from analysis import synthetic

    truth = truths(seed + 10**6, truth_realizations)
    data = []  # per replicate: draws
    stopped: dict[tuple[str, str], list[dict[int, int]]] = {}
    for rep in range(replicates):
        draws = outcomes(synthetic.make_campaign(**COVERAGE_GRID, n_realizations=cap,
                                                 seed=seed + rep))
        data.append(draws)
        for statistic, eps in COVERAGE_ERRORS.items():
            for design, mins in DESIGNS.items():
                target = Target((statistic,), eps, max_realizations=cap, **mins)
                allocator = run_adaptive(target, draws, ranks)
                capped = [p for p in draws if allocator.reason(p) == adaptive.CAP]
                if capped:
                    raise RuntimeError(f"points {capped} reached the cap of {cap}: raise --cap")
                stopped.setdefault((statistic, design), []).append(
                    {p: s.allocated for p, s in allocator.points.items()})
    rows = []
    for (statistic, design), runs in stopped.items():
        mean_n = {p: float(np.mean([run[p] for run in runs])) for p in runs[0]}
        for kind in ("sequential", "fixed"):
            errors, covered, sizes = [], [], []
            for rep, draws in enumerate(data):
                for p in draws:
                    n = runs[rep][p] if kind == "sequential" else int(round(mean_n[p]))
                    est, low, high = interval(statistic, draws[p][:n])
                    true = truth[statistic][p]
                    errors.append(est / true - 1)
                    covered.append(low <= true <= high)
                    sizes.append(n)
            errors, covered = np.array(errors), np.array(covered, dtype=float)
            rows.append({"statistic": statistic, "design": f"{design} {kind}",
                         "target": COVERAGE_ERRORS[statistic],
                         "realizations": float(np.mean(sizes)),
                         "bias_percent": 100 * float(errors.mean()),
                         "bias_se_percent": 100 * float(errors.std(ddof=1)
                                                        / math.sqrt(errors.size)),
                         "coverage_percent": 100 * float(covered.mean()),
                         "coverage_se_percent": 100 * float(math.sqrt(
                             covered.mean() * (1 - covered.mean()) / covered.size)),
                         "intervals": int(covered.size)})
    return {"replicates": replicates, "cap": cap, "ranks": ranks, "seed": seed, "rows": rows}


def best_uniform(target: Target, draws: dict[int, list[Outcome]]) -> int:
    """Smallest realizations per point at which every point meets ``target`` (in hindsight):
    the largest, over points, of the first prefix length that meets it."""
    worst = 0
    for p, sample in draws.items():
        grown = adaptive.Sample()
        for r, outcome in enumerate(sample, start=1):
            grown.add(outcome)
            if adaptive.stop_check(grown, target):
                worst = max(worst, r)
                break
        else:
            raise RuntimeError(f"point {p} does not meet the target within {len(sample)} "
                               "realizations: raise --cap")
    return worst


def ratio(replicates: int, cap: int, ranks: int, seed: int, relative_error: float) -> dict:
    """The benchmark (module docstring); returns what it prints."""
    from analysis import synthetic

    target = Target(precision.STATISTICS, relative_error, max_realizations=cap)
    rows = []
    for rep in range(replicates):
        ds = synthetic.make_campaign(**RATIO_GRID, n_realizations=cap, seed=seed + rep)
        draws = outcomes(ds)
        allocator = run_adaptive(target, draws, ranks)
        reasons = {allocator.reason(p) for p in draws}
        if reasons != {adaptive.TARGET_MET}:
            raise RuntimeError(f"replicate {rep}: points stopped for {reasons}: raise --cap")
        adaptive_hours = allocator.spent() / 3600.0
        r_uniform = best_uniform(target, draws)
        uniform_hours = sum(o.core_seconds for v in draws.values() for o in v[:r_uniform]) / 3600
        per_point = {p: s.allocated for p, s in allocator.points.items()}
        rows.append({"replicate": rep, "adaptive_core_hours": adaptive_hours,
                     "uniform_realizations": r_uniform, "uniform_core_hours": uniform_hours,
                     "ratio": uniform_hours / adaptive_hours,
                     "adaptive_realizations": per_point})
        if rep == 0:
            truth = synthetic.truth(ds)["points"]
            rows[-1]["jam_probability"] = {p["point"]: p["jam_probability"] for p in truth}
    ratios = [r["ratio"] for r in rows]
    return {"replicates": replicates, "ranks": ranks, "seed": seed, "cap": cap,
            "relative_error": relative_error, "rows": rows,
            "median_ratio": float(np.median(ratios)), "min_ratio": float(min(ratios)),
            "max_ratio": float(max(ratios))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.adaptive", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("command", choices=("coverage", "ratio"))
    p.add_argument("--replicates", type=int, default=None,
                   help="synthetic campaigns (default: 400 for coverage, 5 for ratio)")
    p.add_argument("--cap", type=int, default=None,
                   help="synthetic realizations drawn per point (default: 300 for coverage, "
                        "2500 for ratio)")
    p.add_argument("--ranks", type=int, default=2, help="simulated ranks (default 2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--relative-error", type=float, default=0.1,
                   help="ratio: the target on every statistic (default 0.1)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    ns = p.parse_args(argv)
    for name in ("replicates", "cap", "ranks"):
        value = getattr(ns, name)
        if value is not None and value < 1:
            p.error(f"--{name} must be at least 1, got {value}")
    if not 0 < ns.relative_error < 1:
        p.error(f"--relative-error must be in (0, 1), got {ns.relative_error}")
    t0 = time.perf_counter()
    if ns.command == "coverage":
        result = coverage(ns.replicates or 400, ns.cap or 300, ns.ranks, ns.seed)
    else:
        result = ratio(ns.replicates or 5, ns.cap or 2500, ns.ranks, ns.seed, ns.relative_error)
    result["seconds"] = time.perf_counter() - t0
    if ns.json:
        json.dump(result, sys.stdout, indent=1)
        print()
        return 0
    if ns.command == "coverage":
        print(f"coverage of 95 % intervals at the stopping point: {result['replicates']} "
              f"synthetic campaigns of {len(COVERAGE_GRID['outlet_widths'])} points, "
              f"{result['ranks']} simulated ranks, seed {result['seed']}")
        print(f"{'statistic':16} {'target':>6} {'design':20} {'real./pt':>8} "
              f"{'bias %':>14} {'coverage %':>14}")
        for r in result["rows"]:
            print(f"{r['statistic']:16} {100 * r['target']:5.3g}% {r['design']:20} "
                  f"{r['realizations']:8.1f} {r['bias_percent']:+7.2f} ± {r['bias_se_percent']:.2f}"
                  f" {r['coverage_percent']:7.1f} ± {r['coverage_se_percent']:.1f}")
    else:
        print(f"core-hours until every point meets {100 * result['relative_error']:g} % on "
              f"{', '.join(precision.STATISTICS)}: {len(RATIO_GRID['outlet_widths'])} outlet "
              f"widths x {len(RATIO_GRID['wall_angles'])} wall angles, "
              f"{result['ranks']} simulated ranks")
        first = result["rows"][0]
        if "jam_probability" in first:
            probabilities = list(first["jam_probability"].values())
            print(f"jam probabilities span {max(probabilities) / min(probabilities):.0f}x")
        for r in result["rows"]:
            print(f"replicate {r['replicate']}: adaptive {r['adaptive_core_hours']:.1f} "
                  f"core-h (realizations per point {list(r['adaptive_realizations'].values())}); "
                  f"best uniform {r['uniform_realizations']} per point, "
                  f"{r['uniform_core_hours']:.1f} core-h; ratio {r['ratio']:.2f}")
        print(f"ratio uniform/adaptive: median {result['median_ratio']:.2f} (range "
              f"{result['min_ratio']:.2f}-{result['max_ratio']:.2f})")
    print(f"({result['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
