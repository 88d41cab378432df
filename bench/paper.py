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
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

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
TABLE_4_SCENE = {"wall_angle": 45.0, "restitution": 0.5, "friction": 0.8,
                 "wall_restitution": 0.5, "wall_friction": 0.8}


def rows_of(table: int) -> list[dict]:
    """The paper's rows as {label, overrides, published, paper_realizations}."""
    if table == 2:
        return [{"label": f"e = {o['restitution']:g}, μ = {o['friction']:g}",
                 "overrides": {**TABLE_2_SCENE, **o}, "published": t, "paper_realizations": 1}
                for o, t in TABLE_2]
    if table == 4:
        return [{"label": f"D = {o['outlet_width'] * 100:.1f} cm",
                 "overrides": {**TABLE_4_SCENE, **o}, "published": t, "paper_realizations": n}
                for o, t, n in TABLE_4]
    raise ValueError(f"--table: the paper's tables here are 2 and 4, got {table!r}")


def run_one(overrides: dict, seed: int, cache: str) -> dict:
    """One full discharge (settled or cached packing, lid removed, run to the end)."""
    from kernel import Realization, Scene

    scene = Scene.from_dict(overrides)
    res = Realization(scene, seed, packing_cache=cache).run(chunk=5.0)
    mass = scene.grain_mass(res.grain_diameter)
    return {"seed": seed, "status": res.status, "empty_time": float(res.empty_time),
            "mass_flux": float(res.mass_flux),
            "n_jams": int(res.n_jams), "shakes": int(np.sum(res.shakes)),
            "shaking_time": float(res.shaking_time),
            "total_mass": float(mass.sum()), "packing_fraction": float(res.packing_fraction),
            "wall_time": float(res.wall_time + res.settle_wall_time)}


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
            "runs": runs}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.paper",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--table", type=int, choices=(2, 4), default=4)
    p.add_argument("--rows", default="all",
                   help="comma list of row numbers (1-based, in the paper's order), or 'all'")
    p.add_argument("--seeds", default="1", help="comma list of seeds for every row")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="scene override for every row (repeatable; VALUE as in a grid file)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="worker processes (default: one per core)")
    p.add_argument("--cache", default=None,
                   help="packing cache directory (default: a temporary one)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON last")
    args = p.parse_args(argv)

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

    tasks = [(k, seed) for k in range(len(rows)) for seed in seeds]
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

    table = [summarise(rows[k], sorted(results[k], key=lambda r: r["seed"]))
             for k in range(len(rows))]
    print(f"Table {args.table}, seeds {args.seeds}" + (f", {' '.join(args.set)}" if args.set else ""))
    print(f"{'row':22s} {'paper':>8s} {'here':>16s} {'diff':>7s} {'flux kg/s':>10s} {'jams':>5s}")
    for e in table:
        sd = f" ± {e['empty_time_sd']:.2f}" if math.isfinite(e["empty_time_sd"]) else ""
        print(f"{e['label']:22s} {e['published']:8.2f} {e['empty_time_mean']:8.2f}{sd:8s} "
              f"{100 * e['difference']:+6.1f}% {e['mass_flux_mean']:10.4f} {e['n_jams_mean']:5.1f}")
    if args.json:
        print(json.dumps({"table": args.table, "seeds": seeds, "set": args.set, "rows": table}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
