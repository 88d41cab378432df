"""Recirculating hoppers against discharges (issue 24, items 1, 2 and 5): jams per grain
discharged, mass flux, and core-seconds per observed jam, point by point, from finished
campaigns.

    python -m bench.recirculation runs/recirculation-check runs/recirculation-fill \\
        --against runs/fidelity [runs/discharge-wide ...] [--pool] [--split S] [--json]

Every recirculating point (``recirculate = true``) of the campaigns is compared with the
discharges' point at the same outlet width and wall angle (a campaign may hold both kinds:
its recirculating points are taken from the campaigns, its discharges from ``--against``).
With ``--pool`` the points of one kind at one outlet width, wall angle and fill, from several
campaigns, are pooled into one (jams, grains and costs summed, the flux the mean over all
their realizations; the survival tests, which need the intervals themselves, are left out);
without it two discharge points at one width are refused, not one of them silently taken:

- jams per grain discharged, the exact conditional rate-ratio interval and test
  (:func:`analysis.glm.rate_ratio`; exposures in grains discharged);
- mass flux, the ratio of the means over realizations with a 95 % interval from their standard
  errors (on the log scale);
- whether its survival times are exponential (bootstrap goodness of fit) and stationary (the
  jam rate's log-linear trend against elapsed flowing time), as the report tests them;
- cost per observed jam: the grain-steps of its realizations (discharge and settling; what a
  core-second buys does not enter) over the jams they saw, against the discharge's, and the
  core-seconds (wall time of one rank each) as measured, load and all; and the grain-steps
  per grain discharged, which prices a jam where the discharges saw too few to count (the
  cost per jam is the cost per grain over the jam probability per grain);
- with ``--split S``: a recirculating point's jams per grain before and after S seconds since
  its opening, the later rate against the earlier and each against the discharges (exact
  rate-ratio tests): whether the outlet forgets the settled packing it started from.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np


def _open(path: str):
    from analysis import data

    p = Path(path)
    return data.open_campaign(p / "campaign.nc" if p.is_dir() else p)


BAND_EDGES = (6000, 4000, 2000, 1000, 0)
"""Grains left in the hopper that bound the bands a discharge's jams are counted in (below its
fill): where in a discharge the jams fall, against a recirculating hopper's one fill."""


def fill_bands(ds, tasks: np.ndarray, n_grains: int) -> dict:
    """A discharge point's jams by the grains still in the hopper when each began: per band of
    grains left (``BAND_EDGES`` below the fill), the jams and the grains discharged in it,
    summed over the realizations (each passes through the bands from its fill to what it left
    at its end)."""
    from analysis import data

    edges = [n_grains] + [e for e in BAND_EDGES if e < n_grains]
    left_at_end = n_grains - ds["grains_exited"].values[tasks]
    remaining = ds["jam_grains_remaining"].values[data.jams_of_tasks(ds, tasks)]
    jams, grains = [], []
    for hi, lo in zip(edges[:-1], edges[1:]):
        jams.append(int(((remaining <= hi) & (remaining > lo)).sum()))
        grains.append(float(np.clip(hi - np.maximum(lo, left_at_end), 0, None).sum()))
    return {"edges": edges, "jams": jams, "grains": grains}


def _points(ds, split: float | None = None) -> list[dict]:
    """Per grid point: scene, jams, grains, flux (mean, s.e.), cost, survival tests; with
    ``split`` (s) a recirculating point's jams and grains before and after that time since
    the opening (:func:`split_counts`)."""
    from analysis import data, flux, jamrate, survival

    pts = data.points(ds)
    fl = flux.per_point(ds)
    surv = survival.fit(ds, n_resamples=499, seed=1)
    rate = jamrate.fit(ds, axis="time")
    kinds = data.recirculating(ds, pts)
    out = []
    for i, point in enumerate(pts["point"].values):
        tasks = data.tasks_of_point(ds, point)
        if not tasks.size:
            continue
        scene = data.scene_of_point(ds, pts, i)
        recirculating = bool(kinds[i])
        jams = int(ds["n_jams"].values[tasks].sum())
        grains = float(ds["grains_exited"].values[tasks].sum())
        core_s = float(np.nansum(ds["wall_time"].values[tasks])
                       + np.nansum(ds["settle_wall_time"].values[tasks]))
        steps = float(np.nansum(ds["grain_steps"].values[tasks])
                      + np.nansum(ds["settle_grain_steps"].values[tasks]))
        flowing = float(np.nansum(ds["end_time"].values[tasks])
                        - np.nansum(ds["shaking_time"].values[tasks]))
        out.append({
            "point": int(point), "outlet_width": float(scene["outlet_width"]),
            "wall_angle": float(scene["wall_angle"]),
            "n_grains": int(np.median(ds["n_grains"].values[tasks])),
            "recirculating": recirculating, "realizations": int(tasks.size),
            "n_jams": jams, "grains_discharged": grains,
            "jams_per_grain": jams / grains if grains else math.nan,
            "mass_flux": float(fl["mass_flux"].values[i]),
            "mass_flux_se": float(fl["mass_flux_se"].values[i]),
            "mass_flux_values": [float(v) for v in ds["mass_flux"].values[tasks]
                                 if np.isfinite(v)],
            "core_seconds": core_s, "simulated_seconds": flowing,
            "core_seconds_per_jam": core_s / jams if jams else math.inf,
            "core_seconds_per_grain": core_s / grains if grains else math.nan,
            "grain_steps": steps,
            "grain_steps_per_jam": steps / jams if jams else math.inf,
            "grain_steps_per_grain": steps / grains if grains else math.nan,
            "exponential_p": float(surv["gof_pvalue"].values[i]),
            "trend_per_s": float(rate["trend"].values[i]),
            "trend_p": float(rate["pvalue_trend"].values[i]),
            "bands": None if recirculating else fill_bands(
                ds, tasks, int(np.median(ds["n_grains"].values[tasks]))),
            "split": split_counts(ds, tasks, split) if recirculating and split else None,
        })
    return out


def split_counts(ds, tasks: np.ndarray, split: float) -> dict:
    """Jams and grains discharged before and after ``split`` seconds since the opening, over
    the realizations ``tasks`` of a recirculating point. A recirculating hopper's flux is
    steady, so a realization's grains before the split are its grains discharged times the
    share of its run before it (its shaking, a few hundredths of a second a jam, counted as
    flow)."""
    from analysis import data

    jams, grains = [0, 0], [0.0, 0.0]
    for k in tasks:
        end = float(ds["end_time"].values[k])
        times = ds["jam_time"].values[data.jams_of_tasks(ds, np.array([k]))]
        before = int((times < split).sum())
        jams[0] += before
        jams[1] += times.size - before
        share = min(split, end) / end if end > 0 else 0.0
        grains[0] += share * float(ds["grains_exited"].values[k])
        grains[1] += (1 - share) * float(ds["grains_exited"].values[k])
    return {"seconds": split, "jams": jams, "grains": grains}


SUMMED = ("realizations", "n_jams", "grains_discharged", "core_seconds", "simulated_seconds",
          "grain_steps")


def pool(points: list[dict]) -> list[dict]:
    """The points of one kind at one (outlet width, wall angle, fill), from several campaigns,
    pooled into one each: counts and costs summed, the mass flux the mean over all their
    realizations with its standard error over them. Survival tests need the intervals
    themselves and are left out (NaN)."""
    groups: dict[tuple, list[dict]] = {}
    for pt in points:
        key = (round(pt["outlet_width"], 6), round(pt["wall_angle"], 6), pt["n_grains"],
               pt["recirculating"])
        groups.setdefault(key, []).append(pt)
    out = []
    for members in groups.values():
        if len(members) == 1:
            out.append(members[0])
            continue
        row = dict(members[0])
        for name in SUMMED:
            row[name] = sum(m[name] for m in members)
        # The flux over every realization of the pool (a member of one realization has no
        # standard error of its own, and would leave the pool without one).
        values = np.concatenate([m["mass_flux_values"] for m in members])
        row["mass_flux_values"] = list(values)
        row["mass_flux"] = float(values.mean()) if values.size else math.nan
        row["mass_flux_se"] = (float(values.std(ddof=1) / math.sqrt(values.size))
                               if values.size >= 2 else math.nan)
        jams, grains, core, steps = (row["n_jams"], row["grains_discharged"],
                                     row["core_seconds"], row["grain_steps"])
        if row.get("split") is not None and all(m.get("split") for m in members):
            row["split"] = {"seconds": row["split"]["seconds"],
                            "jams": list(np.sum([m["split"]["jams"] for m in members], 0)),
                            "grains": list(np.sum([m["split"]["grains"] for m in members], 0))}
        if row["bands"] is not None and all(m["bands"]["edges"] == row["bands"]["edges"]
                                            for m in members):
            row["bands"] = {"edges": row["bands"]["edges"],
                            "jams": list(np.sum([m["bands"]["jams"] for m in members], 0)),
                            "grains": list(np.sum([m["bands"]["grains"] for m in members], 0))}
        row.update({
            "point": -1, "pooled": len(members),
            "jams_per_grain": jams / grains if grains else math.nan,
            "core_seconds_per_jam": core / jams if jams else math.inf,
            "core_seconds_per_grain": core / grains if grains else math.nan,
            "grain_steps_per_jam": steps / jams if jams else math.inf,
            "grain_steps_per_grain": steps / grains if grains else math.nan,
            "exponential_p": math.nan, "trend_per_s": math.nan, "trend_p": math.nan})
        out.append(row)
    return out


def compare(recirculating: list[dict], discharges: list[dict]) -> list[dict]:
    from analysis.glm import rate_ratio

    rows = []
    for r in recirculating:
        match = [d for d in discharges if math.isclose(d["outlet_width"], r["outlet_width"],
                                                       abs_tol=1e-6)
                 and math.isclose(d["wall_angle"], r["wall_angle"], abs_tol=1e-6)]
        if len(match) > 1:
            raise ValueError(f"--against: {len(match)} discharge campaigns have a point at "
                             f"D = {100 * r['outlet_width']:g} cm, θ = {r['wall_angle']:g}°; "
                             "give one campaign per point, or --pool")
        row = {"recirculating": r, "discharge": match[0] if match else None}
        if match:
            d = match[0]
            ratio, low, high, p = rate_ratio(r["n_jams"], r["grains_discharged"], d["n_jams"],
                                             d["grains_discharged"])
            row["jam_ratio"] = {"ratio": ratio, "low": low, "high": high, "pvalue": p}
            f = r["mass_flux"] / d["mass_flux"]
            s = math.hypot(r["mass_flux_se"] / r["mass_flux"], d["mass_flux_se"] / d["mass_flux"])
            row["flux_ratio"] = {"ratio": f, "low": f * math.exp(-1.96 * s),
                                 "high": f * math.exp(1.96 * s)}
            row["cost_per_jam_ratio"] = d["core_seconds_per_jam"] / r["core_seconds_per_jam"]
            # Grain-steps (settling included) do not depend on the machine or its load.
            row["steps_per_jam_ratio"] = d["grain_steps_per_jam"] / r["grain_steps_per_jam"]
            row["cost_per_grain_ratio"] = (d["core_seconds_per_grain"]
                                           / r["core_seconds_per_grain"])
            # Where the discharges saw too few jams to price one, the cost per jam is the
            # cost per grain over the jam probability: at an equal probability per grain
            # (what the comparison tests where both jam) the two ratios are one.
            row["steps_per_grain_ratio"] = (d["grain_steps_per_grain"]
                                            / r["grain_steps_per_grain"])
        sp = r.get("split")
        if sp is not None:
            (j0, j1), (g0, g1) = sp["jams"], sp["grains"]
            tests = {"late_over_early": rate_ratio(j1, g1, j0, g0)}
            if match:
                tests["early_over_discharges"] = rate_ratio(j0, g0, d["n_jams"],
                                                            d["grains_discharged"])
                tests["late_over_discharges"] = rate_ratio(j1, g1, d["n_jams"],
                                                           d["grains_discharged"])
            row["split"] = {name: dict(zip(("ratio", "low", "high", "pvalue"), v))
                            for name, v in tests.items()}
        rows.append(row)
    return rows


def _print(rows: list[dict]) -> None:
    head = (f"{'D cm':>5} {'fill':>5} {'real':>4} {'jams':>5} {'p/grain':>9} {'vs discharge (95 %)':>22}"
            f" {'p':>6} {'flux g/s':>8} {'vs discharge':>18} {'exp p':>6} {'trend p':>7}"
            f" {'core-s/jam':>10} {'Gsteps/jam':>10} {'cheaper':>7} {'per grain':>9}")
    print(head)
    for row in rows:
        r, d = row["recirculating"], row["discharge"]
        line = (f"{100 * r['outlet_width']:5.2f} {r['n_grains']:5d} {r['realizations']:4d} "
                f"{r['n_jams']:5d} {r['jams_per_grain']:9.2e} ")
        if d is None:
            print(line + "(no discharge at this D)")
            continue
        j, f = row["jam_ratio"], row["flux_ratio"]
        line += (f"{j['ratio']:6.2f} ({j['low']:.2f}-{j['high']:.2f})".rjust(22)
                 + f" {j['pvalue']:6.3f} {1000 * r['mass_flux']:8.2f} "
                 + (f"{f['ratio']:6.3f} ({f['low']:.3f}-{f['high']:.3f})" if math.isfinite(
                     f["low"]) else f"{f['ratio']:6.3f} (no s.e.)").rjust(18)
                 + f" {r['exponential_p']:6.2f} {r['trend_p']:7.3f}"
                 + f" {r['core_seconds_per_jam']:10.0f} {r['grain_steps_per_jam'] / 1e9:10.3f}"
                 + f" {row['steps_per_jam_ratio']:6.2f}x"
                 + f" {row['steps_per_grain_ratio']:8.2f}x")
        print(line)
        sp, tests = r.get("split"), row.get("split")
        if sp is not None:
            (j0, j1), (g0, g1) = sp["jams"], sp["grains"]
            text = ", ".join(f"{name.replace('_', ' ')} {t['ratio']:.2f} ({t['low']:.2f}-"
                             f"{t['high']:.2f}), p = {t['pvalue']:.3f}"
                             for name, t in tests.items())
            print(f"      before {sp['seconds']:g} s: {j0} jams in {g0:,.0f} grains "
                  f"({1000 * j0 / g0 if g0 else math.nan:.3f} per 1,000); after: {j1} in "
                  f"{g1:,.0f} ({1000 * j1 / g1 if g1 else math.nan:.3f}); {text}")
    seen = {}
    for row in rows:
        d = row["discharge"]
        if d is not None:
            seen[(d["outlet_width"], d["wall_angle"])] = d
    for d in seen.values():
        pooled = f" (pooled from {d['pooled']} campaigns)" if d.get("pooled") else ""
        print(f"discharges at D = {100 * d['outlet_width']:.2f} cm: {d['realizations']} "
              f"realizations of {d['n_grains']} grains{pooled}, {d['n_jams']} jams, "
              f"{d['jams_per_grain']:.2e} per grain, flux {1000 * d['mass_flux']:.2f} ± "
              f"{1000 * d['mass_flux_se']:.2f} g/s, {d['core_seconds_per_jam']:.0f} core-s and "
              f"{d['grain_steps_per_jam'] / 1e9:.3f} x 10^9 grain-steps per jam")
        b = d.get("bands")
        if b:
            print("  jams per 1,000 grains by grains left: " + ", ".join(
                f"{hi}-{lo}: {1000 * j / g:.2f} ({j})" if g else f"{hi}-{lo}: -"
                for hi, lo, j, g in zip(b["edges"][:-1], b["edges"][1:], b["jams"],
                                        b["grains"])))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.recirculation", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("campaigns", nargs="+", help="recirculating campaigns (output directories "
                   "or campaign.nc)")
    p.add_argument("--against", required=True, nargs="+", metavar="DISCHARGES",
                   help="the discharge campaigns to compare with (a point is matched by outlet "
                        "width and wall angle)")
    p.add_argument("--pool", action="store_true",
                   help="pool the points of one kind at one outlet width, wall angle and fill "
                        "across campaigns (without it, two discharge points at one width are "
                        "refused)")
    p.add_argument("--split", type=float, default=None, metavar="SECONDS",
                   help="also count each recirculating point's jams and grains before and "
                        "after this time since the opening, and test the two rates against "
                        "each other and against the discharges")
    p.add_argument("--json", action="store_true", help="print the comparison as JSON")
    args = p.parse_args(argv)
    if args.split is not None and not (math.isfinite(args.split) and args.split > 0):
        p.error(f"--split: {args.split:g} is not a time after the opening; give seconds > 0")
    try:
        against = [(path, _points(_open(path))) for path in args.against]
        given = [(path, _points(_open(path), args.split)) for path in args.campaigns]
    except (OSError, ValueError, KeyError) as exc:
        p.error(str(exc))
    for path, pts in against:
        if all(d["recirculating"] for d in pts):
            p.error(f"--against: {path} has no discharge point; give campaigns of "
                    "discharges (recirculate = false)")
    for path, pts in given:
        if not any(r["recirculating"] for r in pts):
            p.error(f"{path}: no recirculating point (recirculate = true) to compare")
    recirculating = [r for _, pts in given for r in pts if r["recirculating"]]
    discharges = [d for _, pts in against for d in pts if not d["recirculating"]]
    if args.pool:
        recirculating, discharges = pool(recirculating), pool(discharges)
    try:
        rows = compare(recirculating, discharges)
    except ValueError as exc:
        p.error(str(exc))
    if args.json:
        json.dump(rows, sys.stdout, indent=1, default=float)
        print()
    else:
        _print(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
