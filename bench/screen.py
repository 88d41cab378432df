"""A screening campaign: every grid point against a reference point of the same campaign, on the
jam rate, the mass flux and what each jam's shakes did (issue 22, item 2).

    python -m bench.screen runs/shake-study [--reference 0] [--exposure grains] [--json]

Per point (labelled by what differs from the reference; the reference by all its grid
parameters):

- realizations finished and failed (a failed one is left out of every figure and named);
- jams, and the exposure they are counted over: grains discharged (``--exposure grains``, the
  default: a recirculating hopper's jam probability per grain) or seconds of flow
  (``--exposure flow``: end time less shaking time, for discharges);
- the jam rate with its exact (Garwood) 95 % interval, and its ratio to the reference point's
  with the exact conditional interval and the two-sided test of equal rates
  (:func:`analysis.glm.rate_ratio`);
- the mass flux (mean over realizations) and its ratio to the reference's;
- the shakes the jams took (the jams that were shaken: a run that ends at its jam target stops
  before the last jam's shake): mean, the share cleared by one shake, the most, and the runs
  that ended ``unjammable``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

EXPOSURES = ("grains", "flow")


def point_rows(ds, exposure: str = "grains") -> list[dict]:
    """One row per grid point of ``ds`` with its jams, exposure, flux and shakes."""
    from analysis import data, flux
    from analysis.glm import garwood_interval

    if exposure not in EXPOSURES:
        raise ValueError(f"exposure must be one of {', '.join(EXPOSURES)}, got {exposure!r}")
    pts = data.points(ds)
    fl = flux.per_point(ds)
    statuses = data.status_names(ds["status"])
    shakes_all = ds["shakes"].values.astype(int) if "shakes" in ds else np.zeros(0, int)
    rows = []
    for i, point in enumerate(pts["point"].values):
        tasks = data.tasks_of_point(ds, point)
        every = data.tasks_of_point(ds, point, finished_only=False)
        failed = [int(k) for k in every if statuses[k] == "failed"]
        jams = int(ds["n_jams"].values[tasks].sum())
        grains = float(ds["grains_exited"].values[tasks].sum())
        flowing = float(np.nansum(ds["end_time"].values[tasks])
                        - np.nansum(ds["shaking_time"].values[tasks]))
        exposed = grains if exposure == "grains" else flowing
        shakes = shakes_all[data.jams_of_tasks(ds, tasks)] if tasks.size else shakes_all[:0]
        # A run that ends at its jam target stops at that jam's detection, before a shake.
        shakes = shakes[shakes > 0]
        low, high = (garwood_interval(jams, exposed)[1:] if exposed > 0
                     else (math.nan, math.nan))
        rows.append({
            "point": int(point), "label": data.describe_point(pts, i),
            "parameters": data.point_label_dict(pts, i),
            "realizations": int(tasks.size), "failed": len(failed),
            "failed_tasks": failed,
            "statuses": sorted({str(statuses[k]) for k in tasks}),
            "n_jams": jams, "grains_discharged": grains, "flowing_time": flowing,
            "exposure": exposed,
            "rate": jams / exposed if exposed > 0 else math.nan,
            "rate_low": float(low), "rate_high": float(high),
            "mass_flux": float(fl["mass_flux"].values[i]),
            "shakes_mean": float(shakes.mean()) if shakes.size else math.nan,
            "one_shake_share": float((shakes == 1).mean()) if shakes.size else math.nan,
            "shakes_max": int(shakes.max()) if shakes.size else 0,
            "unjammable": int(sum(statuses[k] == "unjammable" for k in tasks)),
        })
    return rows


def compare(rows: list[dict], reference: int) -> list[dict]:
    """Each row with its jam-rate and flux ratios to the row of point ``reference``."""
    from analysis.glm import rate_ratio

    ref = [r for r in rows if r["point"] == reference]
    if not ref:
        raise ValueError(f"--reference {reference}: no such point (points: "
                         f"{', '.join(str(r['point']) for r in rows)})")
    ref = ref[0]
    if not ref["exposure"] > 0:
        raise ValueError(f"--reference {reference}: the point has no finished realization")
    out = []
    for r in rows:
        row = dict(r)
        changed = {k: v for k, v in r["parameters"].items()
                   if k != "point" and v != ref["parameters"].get(k)}
        row["changed"] = changed
        if r["exposure"] > 0 and r["point"] != reference:
            ratio, low, high, p = rate_ratio(r["n_jams"], r["exposure"], ref["n_jams"],
                                             ref["exposure"])
            row["rate_ratio"] = {"ratio": ratio, "low": low, "high": high, "pvalue": p}
            row["flux_ratio"] = r["mass_flux"] / ref["mass_flux"]
        out.append(row)
    return out


def _print(rows: list[dict], reference: int, exposure: str) -> None:
    unit = "per 10^4 grains" if exposure == "grains" else "per s of flow"
    scale = 1e4 if exposure == "grains" else 1.0
    print(f"{'pt':>3} {'real':>4} {'jams':>5} {'rate ' + unit:>26} {'vs reference (95 %)':>20}"
          f" {'p':>6} {'flux g/s':>8} {'vs ref':>6} {'shakes':>6} {'1 shake':>7} {'max':>4}"
          f"  point")
    for r in rows:
        rate = (f"{scale * r['rate']:.3g} ({scale * r['rate_low']:.3g}-"
                f"{scale * r['rate_high']:.3g})") if r["exposure"] > 0 else "-"
        if r["point"] == reference:
            versus, p, fr = "reference", "", ""
        elif "rate_ratio" in r:
            q = r["rate_ratio"]
            versus = f"{q['ratio']:.2f} ({q['low']:.2f}-{q['high']:.2f})"
            p, fr = f"{q['pvalue']:.3f}", f"{r['flux_ratio']:.3f}"
        else:
            versus, p, fr = "-", "", ""
        failed = f"; {r['failed']} failed" if r["failed"] else ""
        label = (r["label"] if r["point"] == reference
                 else ", ".join(f"{k} = {v}" for k, v in r["changed"].items()) or r["label"])
        print(f"{r['point']:3d} {r['realizations']:4d} {r['n_jams']:5d} {rate:>26} {versus:>20}"
              f" {p:>6} {1000 * r['mass_flux']:8.2f} {fr:>6} {r['shakes_mean']:6.2f}"
              f" {100 * r['one_shake_share']:6.0f}% {r['shakes_max']:4d}  {label}{failed}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.screen", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("campaign", help="campaign output directory or its campaign.nc")
    p.add_argument("--reference", type=int, default=0,
                   help="the point every other is compared with (default 0)")
    p.add_argument("--exposure", choices=EXPOSURES, default="grains",
                   help="what the jams are counted over: grains discharged (default) or "
                        "seconds of flow")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = p.parse_args(argv)
    from analysis import data

    try:
        path = Path(args.campaign)
        ds = data.open_campaign(path)
        rows = compare(point_rows(ds, args.exposure), args.reference)
    except (OSError, ValueError, KeyError) as exc:
        p.error(str(exc))
    if args.json:
        json.dump(rows, sys.stdout, indent=1, default=float)
        print()
    else:
        _print(rows, args.reference, args.exposure)
    return 0


if __name__ == "__main__":
    sys.exit(main())
