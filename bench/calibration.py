"""History matching (campaign calibrate) on a synthetic truth: coverage, shrinkage, and the
cost against a uniform grid search.

The simulator is a cheap stochastic function with the noise of the real estimators, no DEM.
Two parameters, a "friction" a ∈ [0.1, 1] (linear) and a "width" b ∈ [0.5, 2] (log), and three
statistics per realization, as a discharge gives them:

- jams: a Poisson count with mean λ(a, b) = 6 exp(1.5 (a − 0.55)) / b²;
- mass flux: Gaussian, mean 0.03 (1 + 0.8 (b − 1) − 0.3 a) kg/s, 3 % scatter per realization;
- survival: the realization's λ-many intervals, exponential with mean τ(a, b) = 2 √b e^(−a/2) s,
  averaged algebraically (a realization without a jam gives none).

A trial draws a truth uniformly in the box, "observes" it as a paper would (40 realizations:
the jam count as `poisson`, flux and survival means with their standard errors), runs the
waves of :mod:`analysis.history_matching` exactly as `campaign calibrate` does (the same
:func:`~analysis.history_matching.plan_wave`, estimates and transforms), and records whether
the truth is still in the space not ruled out, how much space is left, the error of the best
point and the realizations spent.

Precision is how well a method finds the space the observations allow: the share of the box
it misclassifies against the *true* NROY space (the exact statistics within the cutoff of the
observed values, no emulator, no simulator noise), on 4,096 Sobol' points. The grid search it
is compared with runs the same replicates at every node of a uniform n × n grid and judges
each node by the same implausibility with its direct estimate (its noise included) in place
of an emulator; a point of the box takes its nearest node's verdict. Its cost at the same
precision is that of the smallest grid that misclassifies no more of the box than history
matching does.

    python -m bench.calibration --trials 200 --json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from analysis import history_matching as hmx

PARAMETERS = [hmx.Parameter("friction", 0.1, 1.0, "linear"),
              hmx.Parameter("width", 0.5, 2.0, "log")]
OBSERVED_REALIZATIONS = 40


def jam_mean(a, b):
    return 6.0 * np.exp(1.5 * (a - 0.55)) / b**2


def flux_mean(a, b):
    return 0.03 * (1.0 + 0.8 * (b - 1.0) - 0.3 * a)


def survival_mean(a, b):
    return 2.0 * np.sqrt(b) * np.exp(-0.5 * a)


STATISTICS = (("jams_per_realization", "sqrt"), ("mass_flux", "log"),
              ("mean_survival", "log"))


def simulate(x: np.ndarray, realizations: int, rng: np.random.Generator) -> dict:
    """Per-realization records at parameter values x = (a, b)."""
    a, b = float(x[0]), float(x[1])
    jams = rng.poisson(jam_mean(a, b), size=realizations)
    flux = flux_mean(a, b) * (1.0 + 0.03 * rng.normal(size=realizations))
    tau = survival_mean(a, b)
    intervals = [rng.exponential(tau, size=n) for n in jams]
    return {"jams": jams, "flux": flux, "intervals": intervals}


def merge(records: list[dict]) -> dict:
    return {"jams": np.concatenate([r["jams"] for r in records]),
            "flux": np.concatenate([r["flux"] for r in records]),
            "intervals": sum((r["intervals"] for r in records), [])}


def estimates(record: dict) -> tuple[np.ndarray, np.ndarray]:
    """(values, variances) of the three statistics on the emulation scale, as
    campaign.calibrate computes them from a dataset (campaign.calibrate.estimate)."""
    from campaign.calibrate import estimate_counts, estimate_mean

    out = [estimate_counts(record["jams"]),
           estimate_mean(record["flux"]),
           estimate_mean(np.concatenate(record["intervals"]) if record["intervals"]
                         else np.zeros(0))]
    values, variances, units = [], [], []
    for (value, var, floor, n), (_, transform) in zip(out, STATISTICS):
        v, s = hmx.to_scale(value, var, transform, floor)
        values.append(float(v))
        variances.append(float(s))
        units.append(float(n))
    return np.array(values), np.array(variances), np.array(units)


def observe(truth: np.ndarray, rng: np.random.Generator) -> list[hmx.Target]:
    """The published statistics of the truth: 40 realizations."""
    rec = simulate(truth, OBSERVED_REALIZATIONS, rng)
    n = OBSERVED_REALIZATIONS
    count = int(rec["jams"].sum())
    flux = rec["flux"]
    iv = np.concatenate(rec["intervals"]) if rec["intervals"] else np.zeros(0)
    targets = [hmx.Target.of("jams_per_realization", count / n, count / n**2, "sqrt",
                             floor_variance=1.0 / (4 * n)),
               hmx.Target.of("mass_flux", flux.mean(), flux.var(ddof=1) / n, "log")]
    if iv.size >= 2:
        targets.append(hmx.Target.of("mean_survival", iv.mean(), iv.var(ddof=1) / iv.size,
                                     "log"))
    else:  # a truth that hardly jams publishes no survival time: leave it out
        targets.append(hmx.Target("mean_survival", "log", math.nan, math.inf))
    return targets


def exact(u: np.ndarray) -> np.ndarray:
    """[m, 3] the statistics' true means on the emulation scale at unit-cube points."""
    x = np.column_stack([p.from_unit(u[:, i]) for i, p in enumerate(PARAMETERS)])
    a, b = x[:, 0], x[:, 1]
    return np.column_stack([np.sqrt(jam_mean(a, b)), np.log(flux_mean(a, b)),
                            np.log(survival_mean(a, b))])


def true_nroy(u: np.ndarray, targets: list[hmx.Target], usable: list[int],
              cutoff: float = 3.0) -> np.ndarray:
    """The space the observations alone rule in: the exact statistics within the cutoff of
    the observed values (no emulator, no simulator noise)."""
    f = exact(u)[:, usable]
    z = np.array([targets[j].z for j in usable])
    sd = np.sqrt([targets[j].observation_variance for j in usable])
    return np.max(np.abs(f - z) / sd, axis=1) <= cutoff


CHECK_POINTS = 4096
"""Sobol' points on which each method's space left is compared with the true one."""


def history_match(truth: np.ndarray, seed: int, settings: hmx.Settings) -> dict:
    """One trial of the waves; the truth's fate and the cost."""
    targets = observe(truth, np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 1)
    usable = [j for j, t in enumerate(targets) if math.isfinite(t.z)]
    check = qmc_points(seed)
    truth_set = true_nroy(check, targets, usable)
    targets = [targets[j] for j in usable]
    hm = hmx.HistoryMatch(PARAMETERS, seed=seed)
    records: list[dict] = []
    u_runs = np.zeros((0, 2))
    spent = 0
    runs = None
    stop = None
    while True:
        plan = hmx.plan_wave(hm, runs, settings, spent, expected_cost=1.0)
        if plan.stop:
            stop = plan.stop
            break
        for i, extra in enumerate(plan.replicates):
            if extra:
                x = hm.from_unit(u_runs[i])[0]
                records[i] = merge([records[i], simulate(x, int(extra), rng)])
                spent += int(extra)
        for u in plan.new_points:
            x = hm.from_unit(u)[0]
            records.append(simulate(x, settings.realizations, rng))
            spent += settings.realizations
        u_runs = np.vstack([u_runs, plan.new_points])
        est = [estimates(r) for r in records]
        values = np.array([e[0][usable] for e in est])
        variances = np.array([e[1][usable] for e in est])
        units = np.array([e[2][usable] for e in est])
        runs = hmx.Runs(u_runs, np.array([len(r["jams"]) for r in records]), values,
                        variances, np.ones(len(records)), units)
        hm.fit_wave(targets, u_runs, values, variances, restarts=1, units=units)
    u_truth = hm.to_unit(truth[None, :])
    pool, _ = hm.nroy_sample(salt=0)
    best = pool[hm.best(pool)] if len(pool) else u_runs[hm.best(u_runs)]
    fractions = hmx.nroy_fractions(hm, settings.candidates)
    kept = hm.plausible(check)
    return {"truth_survives": bool(hm.plausible(u_truth)[0]), "fraction": fractions[-1],
            "true_fraction": float(truth_set.mean()),
            "nroy_error": float(np.mean(kept != truth_set)),
            "true_kept": float(kept[truth_set].mean()) if truth_set.any() else math.nan,
            "fractions": fractions, "waves": len(hm.waves), "stop": stop,
            "realizations": spent, "best_error": float(np.linalg.norm(best - u_truth[0])),
            "best_unit": best.tolist(), "truth_unit": u_truth[0].tolist()}


def grid_search(truth: np.ndarray, seed: int, nodes: int, realizations: int) -> dict:
    """A uniform nodes × nodes grid, the same replicates everywhere, judged directly."""
    targets = observe(truth, np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 2)
    usable = [j for j, t in enumerate(targets) if math.isfinite(t.z)]
    axis = (np.arange(nodes) + 0.5) / nodes
    u = np.array([(p, q) for p in axis for q in axis])
    hm = hmx.HistoryMatch(PARAMETERS, seed=seed)
    worst = np.zeros(len(u))
    for k, uk in enumerate(u):
        v, s, _ = estimates(simulate(hm.from_unit(uk)[0], realizations, rng))
        imp = [abs(v[j] - targets[j].z) / math.sqrt(s[j] + targets[j].observation_variance)
               if math.isfinite(v[j]) and math.isfinite(s[j]) else 0.0 for j in usable]
        worst[k] = max(imp)
    best = u[int(np.argmin(worst))]
    check = qmc_points(seed)
    cell = np.minimum((check * nodes).astype(int), nodes - 1)
    kept = worst[cell[:, 0] * nodes + cell[:, 1]] <= 3.0  # each point judged by its node
    truth_set = true_nroy(check, targets, usable)
    return {"best_error": float(np.linalg.norm(best - hm.to_unit(truth[None, :])[0])),
            "nroy_error": float(np.mean(kept != truth_set)),
            "realizations": len(u) * realizations}


def qmc_points(seed: int) -> np.ndarray:
    from scipy.stats import qmc

    return qmc.Sobol(2, scramble=True, seed=seed + 3).random(CHECK_POINTS)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.calibration",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=200)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--design-points", type=int, default=12)
    p.add_argument("--realizations", type=int, default=4)
    p.add_argument("--max-waves", type=int, default=4)
    p.add_argument("--grid-nodes", default="4,8,12,16,24,32",
                   help="grid sizes per axis of the grid search compared with (comma list; "
                        "'' to skip it)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.trials < 1:
        p.error("--trials must be >= 1")
    settings = hmx.Settings(design_points=args.design_points, realizations=args.realizations,
                            max_waves=args.max_waves)
    seeds = np.random.SeedSequence(args.seed).generate_state(args.trials)
    truths = np.random.default_rng(args.seed).random((args.trials, 2))
    t0 = time.perf_counter()
    rows = []
    for k in range(args.trials):
        truth = PARAMETERS and np.array([PARAMETERS[i].from_unit(truths[k, i]) for i in (0, 1)])
        rows.append(history_match(truth, int(seeds[k]), settings))
        if (k + 1) % 20 == 0 or k + 1 == args.trials:
            cover = np.mean([r["truth_survives"] for r in rows])
            print(f"{k + 1}/{args.trials} trials: truth kept in {100 * cover:.1f} %, "
                  f"{time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    cover = float(np.mean([r["truth_survives"] for r in rows]))
    n = len(rows)
    low = float(_binomial_low(sum(r["truth_survives"] for r in rows), n))
    rms = float(np.sqrt(np.mean([r["best_error"] ** 2 for r in rows])))
    err = float(np.mean([r["nroy_error"] for r in rows]))
    spent = float(np.mean([r["realizations"] for r in rows]))
    summary = {"trials": n, "coverage": cover, "coverage_low_95": low,
               "median_fraction_left": float(np.median([r["fraction"] for r in rows])),
               "median_true_fraction": float(np.median([r["true_fraction"] for r in rows])),
               "true_kept": float(np.nanmean([r["true_kept"] for r in rows])),
               "median_waves": float(np.median([r["waves"] for r in rows])),
               "best_error_rms": rms, "nroy_error": err, "realizations_mean": spent,
               "stops": {s: sum(r["stop"] == s for r in rows) for s in hmx.STOP_REASONS}}
    print(f"history matching, {n} trials: the truth survives in {100 * cover:.1f} % "
          f"(one-sided 95 % lower bound {100 * low:.1f} %); median space left "
          f"{100 * summary['median_fraction_left']:.2f} % of the box after "
          f"{summary['median_waves']:.0f} waves (the observations alone allow "
          f"{100 * summary['median_true_fraction']:.2f} %; "
          f"{100 * summary['true_kept']:.1f} % of that kept); misclassified "
          f"{100 * err:.2f} % of the box; best point RMS error {rms:.3f} (unit square); "
          f"{spent:.0f} realizations per calibration")
    grid = []
    for nodes in [int(v) for v in args.grid_nodes.split(",") if v.strip()]:
        out = [grid_search(np.array([PARAMETERS[i].from_unit(truths[k, i]) for i in (0, 1)]),
                           int(seeds[k]), nodes, args.realizations) for k in range(n)]
        entry = {"nodes": nodes, "realizations": nodes * nodes * args.realizations,
                 "nroy_error": float(np.mean([o["nroy_error"] for o in out])),
                 "best_error_rms": float(np.sqrt(np.mean([o["best_error"] ** 2 for o in out])))}
        grid.append(entry)
        print(f"grid search {nodes}×{nodes}: {entry['realizations']} realizations, "
              f"misclassified {100 * entry['nroy_error']:.2f} % of the box, best point RMS "
              f"error {entry['best_error_rms']:.3f}")
    matching = [g for g in grid if g["nroy_error"] <= err]
    if matching:
        g = matching[0]
        summary["grid_equal_precision"] = g
        summary["cost_ratio"] = g["realizations"] / spent
        print(f"same precision (box misclassified): a {g['nodes']}×{g['nodes']} grid, "
              f"{g['realizations']} realizations, {summary['cost_ratio']:.1f}× history "
              f"matching's {spent:.0f}")
    elif grid:
        summary["cost_ratio_at_least"] = grid[-1]["realizations"] / spent
        print(f"no grid tried reached history matching's precision; the largest "
              f"({grid[-1]['nodes']}×{grid[-1]['nodes']}) costs "
              f"{summary['cost_ratio_at_least']:.1f}× as much")
    summary["grid_search"] = grid
    if args.json:
        print(json.dumps({"summary": summary, "trials": rows}))
    return 0


def _binomial_low(k: int, n: int, confidence: float = 0.95) -> float:
    """One-sided Clopper–Pearson lower bound of a proportion k/n."""
    from scipy.stats import beta

    return 0.0 if k == 0 else float(beta.ppf(1 - confidence, k, n - k + 1))


if __name__ == "__main__":
    sys.exit(main())
