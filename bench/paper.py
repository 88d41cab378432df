"""Full discharges of the default scene against the published empty times of Kondic (2014).

Each row of the paper's Table 2 (θ = 60°, D = 4.5 cm, walls e_w = 0.8, μ_w = 0.5, the grains'
e and μ varied; single realizations) and Table 4 (θ = 45°, grains and walls e = 0.5, μ = 0.8,
D = 2.7–4.5 cm; means of 40 realizations up to 3.5 cm, single ones above) is run from a settled
packing to the last exit, with jams detected and shaken as in a campaign, for the seeds asked.
The empty time (shaking excluded) is compared with the published one, row by row, as the mean
over seeds with its standard deviation; the steady mass flux (10–90 % exit quantiles) is given
too. docs/validation.md, "Comparison with Kondic (2014)", has the figures.

    python -m bench.paper --table 4 --seeds 1,2,3 --jobs 2 --json
    python -m bench.paper --table 2 --seeds 1 --set wall_particle_diameter=0.0077

Realizations run in ``--jobs`` worker processes (one core each); every one is independent.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import textwrap
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from analysis.glm import rate_ratio
from bench.options import scene_overrides

TABLE_2 = [
    # (grain restitution, grain friction) -> published empty time (s); θ = 60°, D = 4.5 cm
    ({"restitution": 0.5, "friction": 0.5}, 12.16),
    ({"restitution": 0.5, "friction": 0.6}, 12.54),
    ({"restitution": 0.5, "friction": 0.7}, 13.07),
    ({"restitution": 0.5, "friction": 0.8}, 13.23),
    ({"restitution": 0.8, "friction": 0.5}, 12.17),
    ({"restitution": 0.8, "friction": 0.6}, 12.46),
    ({"restitution": 0.8, "friction": 0.7}, 12.95),
    ({"restitution": 0.8, "friction": 0.8}, 13.22),
]
TABLE_2_SCENE = {"wall_angle": 60.0, "outlet_width": 0.045, "wall_restitution": 0.8,
                 "wall_friction": 0.5}

TABLE_4 = [
    # outlet width (m) -> published mean empty time (s), realizations averaged in the paper
    ({"outlet_width": 0.027}, 34.45, 40),
    ({"outlet_width": 0.029}, 30.44, 40),
    ({"outlet_width": 0.031}, 27.83, 40),
    ({"outlet_width": 0.033}, 25.25, 40),
    ({"outlet_width": 0.035}, 22.82, 40),
    ({"outlet_width": 0.041}, 17.27, 1),
    ({"outlet_width": 0.043}, 15.76, 1),
    ({"outlet_width": 0.045}, 14.52, 1),
]
TABLE_3 = {
    # outlet width (m) -> (published mean survival time (s, the algebraic mean), jamming
    # events in the paper's 40 realizations); θ = 45°, grains and walls e = 0.5, μ = 0.8
    0.027: (4.50, 261),
    0.029: (6.45, 124),
    0.031: (8.00, 48),
    0.033: (10.89, 26),
    0.035: (12.53, 8),
}
TABLE_3_REALIZATIONS = 40

TABLE_4_SCENE = {"wall_angle": 45.0, "restitution": 0.5, "friction": 0.8,
                 "wall_restitution": 0.5, "wall_friction": 0.8}


def _title(table: int, seeds: list[int], overrides: list[str]) -> str:
    scene = ("θ = 60°, D = 4.5 cm, walls e_w = 0.8, μ_w = 0.5" if table == 2
             else "θ = 45°, e = e_w = 0.5, μ = μ_w = 0.8")
    extra = f"; {', '.join(overrides)}" if overrides else ""
    return f"Table {table}: {scene}; N = 8,750; seeds {','.join(map(str, seeds))}{extra}"


def rows_of(table: int) -> list[dict]:
    """The paper's rows as {label, overrides, published, paper_realizations}."""
    if table == 2:
        return [{"label": f"e = {o['restitution']:g}, μ = {o['friction']:g}",
                 "overrides": {**TABLE_2_SCENE, **o}, "published": t, "paper_realizations": 1}
                for o, t in TABLE_2]
    if table == 4:
        return [{"label": f"D = {o['outlet_width'] * 100:.1f} cm",
                 "overrides": {**TABLE_4_SCENE, **o}, "published": t, "paper_realizations": n,
                 "paper_outlet_width": o["outlet_width"]}
                for o, t, n in TABLE_4]
    raise ValueError(f"--table: the paper's tables here are 2 and 4, got {table!r}")


def run_one(overrides: dict, seed: int, cache: str) -> dict:
    """One full discharge (settled or cached packing, lid removed, run to the end)."""
    from kernel import KernelError, Realization, Scene

    scene = Scene.from_dict(overrides)
    try:
        res = Realization(scene, seed, packing_cache=cache).run(chunk=5.0)
    except KernelError as exc:  # one lost run, reported, not the whole table
        return {"seed": seed, "status": f"failed ({exc.cause})", "error": str(exc),
                "empty_time": math.nan, "mass_flux": math.nan, "n_jams": 0, "shakes": 0,
                "survival_time": [], "shake_interval": [], "final_flow_time": 0.0,
                "flowing_time": 0.0,
                "shaking_time": math.nan, "total_mass": math.nan,
                "packing_fraction": math.nan, "wall_time": math.nan}
    from campaign.schema import shake_intervals

    mass = scene.grain_mass(res.grain_diameter)
    between_shakes, _ = shake_intervals(res.shake_start, res.shakes, scene.shake_period)
    final = float(res.final_flow_time)
    return {"seed": seed, "status": res.status, "empty_time": float(res.empty_time),
            "mass_flux": float(res.mass_flux),
            "n_jams": int(res.n_jams), "shakes": int(len(res.shake_start)),
            "shaking_time": float(res.shaking_time),
            "survival_time": [float(v) for v in res.survival_time],
            "shake_interval": [float(v) for v in between_shakes],
            "final_flow_time": final,
            "flowing_time": float(np.sum(res.survival_time) + final),
            "total_mass": float(mass.sum()), "packing_fraction": float(res.packing_fraction),
            "wall_time": float(res.wall_time + res.settle_wall_time)}


def jam_statistics(runs: list[dict], outlet_width: float) -> dict:
    """Jam counts and mean survival times of a row's runs in each counting convention, against
    Table 3 where it has the row's D: jams per realization with its exact Poisson (Garwood)
    95 % interval, the exact conditional test of equal rates per realization against the
    paper's count in its 40 realizations, and jams per second of flow."""
    from scipy import stats

    ok = [r for r in runs if "error" not in r]
    n = len(ok)
    jams = sum(r["n_jams"] for r in ok)
    shakes = sum(r["shakes"] for r in ok)
    flowing = sum(r["flowing_time"] for r in ok)
    between_jams = [t for r in ok for t in r["survival_time"]]
    between_shakes = [t for r in ok for t in r["shake_interval"]]
    finals = [r["final_flow_time"] for r in ok if r["final_flow_time"] > 0]

    def mean(values):
        return float(np.mean(values)) if values else math.nan

    low, high = ((stats.chi2.ppf(0.025, 2 * jams) / 2 if jams else 0.0),
                 stats.chi2.ppf(0.975, 2 * jams + 2) / 2)
    out = {"realizations": n, "jams": jams, "shakes": shakes, "flowing_time": flowing,
           "jams_per_realization": jams / n if n else math.nan,
           "jams_per_realization_low": low / n if n else math.nan,
           "jams_per_realization_high": high / n if n else math.nan,
           "shakes_per_realization": shakes / n if n else math.nan,
           "jams_per_second": jams / flowing if flowing > 0 else math.nan,
           "mean_survival_algebraic": mean(between_jams),
           "mean_survival_with_final": mean(between_jams + finals),
           "mean_survival_shakes": mean(between_shakes),
           "mean_survival_shakes_with_final": mean(between_shakes + finals)}
    published = TABLE_3.get(round(outlet_width, 4)) if math.isfinite(outlet_width) else None
    if published is not None and n:
        survival, count = published
        out["published_mean_survival"] = survival
        out["published_jams_per_realization"] = count / TABLE_3_REALIZATIONS
        for key in ("jams", "shakes"):
            # Equal rates per realization, the realizations as exposure.
            (out[f"{key}_rate_ratio"], out[f"{key}_rate_ratio_low"],
             out[f"{key}_rate_ratio_high"], out[f"{key}_rate_pvalue"]) = rate_ratio(
                out[key], n, count, TABLE_3_REALIZATIONS)
    # Does a shake change the rate? Before each run's first jam against after its shakes.
    before = sum(r["survival_time"][0] if r["n_jams"] else r["final_flow_time"] for r in ok)
    after = flowing - before
    jammed = sum(1 for r in ok if r["n_jams"])
    out.update(jams_before_first=jammed, flowing_before_first=before,
               jams_after_shakes=jams - jammed, flowing_after_shakes=after)
    if before > 0 and after > 0:
        (out["after_shakes_rate_ratio"], out["after_shakes_rate_ratio_low"],
         out["after_shakes_rate_ratio_high"], out["after_shakes_pvalue"]) = rate_ratio(
            jams - jammed, after, jammed, before)
    return out


def runs_from_campaign(path: str | Path) -> dict[float, list[dict]]:
    """The finished realizations of a campaign (its directory or campaign.nc) at θ = 45°, per
    outlet width (m, rounded to 0.1 mm), as :func:`run_one` would have returned them: a
    campaign run with ``mpirun`` compares with Tables 3 and 4 like the runs of this harness.
    Only the paper's discharges count: points of a recirculating hopper, or of another fill
    than its 8,750 grains, are left out."""
    from analysis import data

    path = Path(path)
    ds = data.open_campaign(path / "campaign.nc" if path.is_dir() else path)
    angle = ds["wall_angle"].values if "wall_angle" in ds else np.full(ds.sizes["task"], np.nan)
    finished = data.finished_mask(ds).values
    pts = data.points(ds)
    discharge = np.zeros(ds.sizes["task"], bool)
    for i, (point, recirculating) in enumerate(zip(pts["point"].values,
                                                   data.recirculating(ds, pts))):
        if not recirculating and int(data.scene_of_point(ds, pts, i).get("n_grains", 8750)) \
                == 8750:
            discharge[data.tasks_of_point(ds, point, finished_only=False)] = True
    status = data.status_names(ds["status"])
    out: dict[float, list[dict]] = {}
    for k in np.flatnonzero(finished & discharge & np.isclose(angle, 45.0)):
        jams = data.jams_of_tasks(ds, np.array([k]))
        shakes = (np.flatnonzero(ds["shake_task"].values == k) if "shake_task" in ds
                  else np.zeros(0, int))
        survival = [float(v) for v in ds["survival_time"].values[jams]]
        final = float(np.nan_to_num(ds["final_flow_time"].values[k]))
        run = {"seed": int(ds["seed"].values[k]), "status": str(status[k]),
               "empty_time": float(ds["empty_time"].values[k]),
               "mass_flux": float(ds["mass_flux"].values[k]),
               "n_jams": len(jams), "shakes": int(shakes.size),
               "shaking_time": float(ds["shaking_time"].values[k]),
               "survival_time": survival,
               "shake_interval": [float(v) for v in ds["shake_interval"].values[shakes]],
               "final_flow_time": final, "flowing_time": float(sum(survival) + final)}
        out.setdefault(round(float(ds["outlet_width"].values[k]), 4), []).append(run)
    return out


def summarise(row: dict, runs: list[dict]) -> dict:
    empty = np.array([r["empty_time"] for r in runs])
    flux = np.array([r["mass_flux"] for r in runs])
    finite = empty[np.isfinite(empty)]
    mean = float(finite.mean()) if len(finite) else math.nan
    return {"label": row["label"], "published": row["published"],
            "paper_realizations": row["paper_realizations"],
            "empty_time_mean": mean,
            "empty_time_sd": float(finite.std(ddof=1)) if len(finite) > 1 else math.nan,
            "empty_time_sem": (float(finite.std(ddof=1) / math.sqrt(len(finite)))
                               if len(finite) > 1 else math.nan),
            "difference": mean / row["published"] - 1.0 if len(finite) else math.nan,
            "mass_flux_mean": float(np.nanmean(flux)) if np.isfinite(flux).any() else math.nan,
            "n_jams_mean": float(np.mean([r["n_jams"] for r in runs])),
            "not_emptied": int(len(empty) - len(finite)),
            "failed": int(sum("error" in r for r in runs)),
            # Against the paper's row, also where --set gives the scene another opening.
            "jam_statistics": jam_statistics(runs, row.get("paper_outlet_width", math.nan)),
            "runs": runs}


def plot(table: list[dict], number: int, path: str, title: str) -> None:
    """Published against measured empty time per row: against D for Table 4 (with the Beverloo
    curve through the paper's points as a guide), one bar pair per row for Table 2."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    here = np.array([e["empty_time_mean"] for e in table])
    sd = np.array([e["empty_time_sd"] for e in table])
    sd = np.where(np.isfinite(sd), sd, 0.0)
    paper = np.array([e["published"] for e in table])
    if number == 4:
        width = np.array([float(e["label"].split()[2]) for e in table])
        order = np.argsort(width)
        ax.fill_between(width[order], 0.95 * paper[order], 1.05 * paper[order], color="0.88",
                        label="published ± 5 %")
        ax.plot(width, paper, "o", color="k", mfc="none", ms=7, label="Kondic (2014), Table 4")
        ax.errorbar(width, here, yerr=sd if sd.any() else None, fmt="s", color="#d62728", ms=5,
                    capsize=3,
                    label="hopperflow (mean ± s.d. over seeds)")
        for x, y, e in zip(width, here, table):
            ax.annotate(f"{100 * e['difference']:+.1f} %", (x, y), textcoords="offset points",
                        xytext=(6, 4), fontsize=8, color="#d62728")
        ax.set_xlabel("outlet width D (cm)")
    else:
        x = np.arange(len(table))
        ax.bar(x - 0.2, paper, 0.4, color="0.7", label="Kondic (2014), Table 2")
        ax.bar(x + 0.2, here, 0.4, yerr=sd if sd.any() else None, color="#d62728", capsize=3,
               label="hopperflow")
        for xi, y, e in zip(x, here, table):
            ax.annotate(f"{100 * e['difference']:+.1f} %", (xi + 0.2, y), ha="center",
                        textcoords="offset points", xytext=(0, 3), fontsize=8, color="#d62728")
        ax.set_xticks(x)
        ax.set_xticklabels([e["label"].replace(", ", "\n") for e in table], fontsize=8)
        ax.set_ylim(0.0, 1.25 * max(np.nanmax(paper), np.nanmax(here)))
    ax.set_ylabel("empty time, shaking excluded (s)")
    ax.set_title("\n".join(textwrap.wrap(title, 90)), fontsize=8)
    ax.legend(fontsize=8, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.paper",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--table", type=int, choices=(2, 4), default=4)
    p.add_argument("--rows", default="all",
                   help="comma list of row numbers (1-based, in the paper's order), or 'all'")
    p.add_argument("--seeds", default="1", help="comma list of seeds for every row")
    p.add_argument("--single-seeds", type=int, default=None, metavar="K",
                   help="rows the paper ran once get only the first K of --seeds "
                        "(default: all of them)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="scene override for every row (repeatable; VALUE as in a grid file)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="worker processes (default: one per core)")
    p.add_argument("--cache", default=None,
                   help="packing cache directory (default: a temporary one)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON last")
    p.add_argument("--plot", metavar="FILE.png", help="published against measured empty times")
    p.add_argument("--replot", metavar="FILE.json",
                   help="redraw --plot from a --json output of an earlier run (no runs)")
    p.add_argument("--campaign", metavar="DIR", nargs="+",
                   help="compare finished campaigns' θ = 45° discharges of 8,750 grains with "
                        "Tables 3 and 4 instead of running (the rows whose D they have; the "
                        "realizations of several campaigns at one D are pooled)")
    args = p.parse_args(argv)
    if args.campaign:
        if args.table != 4:
            p.error("--campaign compares with Tables 3 and 4: give --table 4")
        found: dict[float, list[dict]] = {}
        for path in args.campaign:
            try:
                for width, runs in runs_from_campaign(path).items():
                    found.setdefault(width, []).extend(runs)
            except (OSError, ValueError) as exc:
                p.error(f"--campaign: {exc}")
        rows = [r for r in rows_of(4) if round(r["paper_outlet_width"], 4) in found]
        names = ", ".join(args.campaign)
        if not rows:
            p.error(f"--campaign: {names} has no finished θ = 45° discharge of 8,750 grains at "
                    "a width of Table 4")
        table = [summarise(r, found[round(r["paper_outlet_width"], 4)]) for r in rows]
        _print_tables(table, f"Table 4, campaign {names}")
        if args.plot:
            plot(table, 4, args.plot,
                 f"Table 4: campaign {', '.join(Path(c).name for c in args.campaign)}")
        if args.json:
            print(json.dumps({"table": 4, "campaign": args.campaign, "rows": table}))
        return 0
    if args.replot:
        if not args.plot:
            p.error("--replot needs --plot FILE.png")
        saved = json.loads(Path(args.replot).read_text().strip().splitlines()[-1])
        plot(saved["rows"], saved["table"], args.plot, _title(saved["table"], saved["seeds"],
                                                             saved["set"]))
        return 0

    rows = rows_of(args.table)
    if args.rows != "all":
        try:
            picked = [int(v) for v in args.rows.split(",")]
        except ValueError:
            p.error(f"--rows: comma list of integers or 'all', got {args.rows!r}")
        bad = [k for k in picked if not 1 <= k <= len(rows)]
        if bad:
            p.error(f"--rows: table {args.table} has rows 1..{len(rows)}, got {bad}")
        rows = [rows[k - 1] for k in picked]
    try:
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        p.error(f"--seeds: comma list of integers, got {args.seeds!r}")
    if args.jobs < 1:
        p.error(f"--jobs: must be >= 1, got {args.jobs}")
    extra = scene_overrides(args.set, p.prog)
    from kernel import Scene, SceneError

    try:
        for row in rows:
            row["overrides"] = {**row["overrides"], **extra}
            Scene.from_dict(row["overrides"])
    except SceneError as exc:
        p.error(str(exc))
    cache = args.cache or tempfile.mkdtemp(prefix="paper-packings-")

    if args.single_seeds is not None and args.single_seeds < 1:
        p.error(f"--single-seeds: must be >= 1, got {args.single_seeds}")

    def seeds_of(row: dict) -> list[int]:
        if row["paper_realizations"] == 1 and args.single_seeds is not None:
            return seeds[:args.single_seeds]
        return seeds

    tasks = [(k, seed) for k in range(len(rows)) for seed in seeds_of(rows[k])]
    # The longest discharges (narrow outlets) first, so that the pool's last minutes are short.
    tasks.sort(key=lambda t: rows[t[0]]["published"], reverse=True)
    results: dict[int, list[dict]] = {k: [] for k in range(len(rows))}
    started = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = {pool.submit(run_one, rows[k]["overrides"], seed, cache): (k, seed)
                   for k, seed in tasks}
        for done, future in enumerate(as_completed(futures), 1):
            k, seed = futures[future]
            out = future.result()
            results[k].append(out)
            elapsed = time.perf_counter() - started
            eta = elapsed / done * (len(tasks) - done)
            print(f"[{done}/{len(tasks)}, {elapsed / 60:.1f} min, ETA {eta / 60:.1f} min] "
                  f"{rows[k]['label']} seed {seed}: empty {out['empty_time']:.2f} s "
                  f"(paper {rows[k]['published']:.2f}), flux {out['mass_flux']:.4f} kg/s, "
                  f"{out['n_jams']} jams, {out['status']}", file=sys.stderr, flush=True)
            if "error" in out:
                print(f"    {out['error']}", file=sys.stderr, flush=True)

    table = [summarise(rows[k], sorted(results[k], key=lambda r: r["seed"]))
             for k in range(len(rows))]
    _print_tables(table, f"Table {args.table}, seeds {args.seeds}"
                  + (f", {' '.join(args.set)}" if args.set else ""))
    if args.plot:
        plot(table, args.table, args.plot, _title(args.table, seeds, args.set))
    if args.json:
        print(json.dumps({"table": args.table, "seeds": seeds, "set": args.set, "rows": table}))
    return 0


def _print_tables(table: list[dict], heading: str) -> None:
    """Empty times against the paper's, and Table 3's jam statistics where it has the row."""
    print(heading)
    print(f"{'row':22s} {'paper':>8s} {'here':>16s} {'diff':>7s} {'flux kg/s':>10s} {'jams':>5s}")
    for e in table:
        sd = f" ± {e['empty_time_sd']:.2f}" if math.isfinite(e["empty_time_sd"]) else ""
        print(f"{e['label']:22s} {e['published']:8.2f} {e['empty_time_mean']:8.2f}{sd:8s} "
              f"{100 * e['difference']:+6.1f}% {e['mass_flux_mean']:10.4f} {e['n_jams_mean']:5.1f}")
    with_table_3 = [e for e in table if "published_mean_survival" in e["jam_statistics"]]
    if with_table_3:
        print("Table 3 (jams and survival; survival means in s, algebraic: between jams | "
              "with the final interval | between shakes | between shakes with the final)")
        print(f"{'row':12s} {'jams/real. (95 %)':>22s} {'paper':>6s} {'p':>6s} "
              f"{'shakes/real.':>12s} {'p':>6s} {'jams/s':>7s} {'survival here':>27s} "
              f"{'paper':>6s}")
        for e in with_table_3:
            j = e["jam_statistics"]
            means = " ".join(f"{j[k]:6.2f}" for k in (
                "mean_survival_algebraic", "mean_survival_with_final", "mean_survival_shakes",
                "mean_survival_shakes_with_final"))
            print(f"{e['label']:12s} {j['jams_per_realization']:6.2f} "
                  f"({j['jams_per_realization_low']:5.2f}-{j['jams_per_realization_high']:5.2f}) "
                  f"{j['published_jams_per_realization']:6.2f} {j['jams_rate_pvalue']:6.3f} "
                  f"{j['shakes_per_realization']:12.2f} {j['shakes_rate_pvalue']:6.3f} "
                  f"{j['jams_per_second']:7.3f} {means} {j['published_mean_survival']:6.2f}")
            if "after_shakes_rate_ratio" in j:
                print(f"{'':12s} jams/s after shakes against before the first jam: "
                      f"×{j['after_shakes_rate_ratio']:.2f} "
                      f"({j['after_shakes_rate_ratio_low']:.2f}-"
                      f"{j['after_shakes_rate_ratio_high']:.2f}, p = "
                      f"{j['after_shakes_pvalue']:.2f})")


if __name__ == "__main__":
    sys.exit(main())
