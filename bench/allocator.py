"""How fast rank 0's adaptive allocator hands out realizations against the number of points.

    python -m bench.allocator [--points 100,1000,10000] [--allocations 2000] [--json]

Each point gets its ``min_realizations`` first (recorded, as after the pilot), then the timed
loop asks for the next realization and records its outcome, as rank 0 does when a rank comes
free: allocations per second, and the time of one, median over the loop. Outcomes are drawn
from a fixed synthetic law (jams Poisson with a mean that falls with the point's index, flux
with 3 % scatter), so every point's errors and score differ and change as it runs. The
target has a budget, which makes every choice check affordability, as a real campaign does.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from campaign.adaptive import Allocator, Target, outcome


def draw(rng: np.random.Generator, point: int, n_points: int):
    jams = int(rng.poisson(8.0 * np.exp(-3.0 * point / n_points)))
    return outcome(n_jams=jams, grains_discharged=8000, survival_time=rng.exponential(3.0, jams),
                   final_flow_time=2.0, mass_flux=0.03 * (1 + 0.03 * rng.normal()),
                   empty_time=30.0, wall_time=float(rng.uniform(200, 400)),
                   packing_settle_wall_time=0.0, settle_wall_time=60.0)


def measure(n_points: int, allocations: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    target = Target(statistics=("mean_survival", "mass_flux"), relative_error=0.01,
                    budget_core_hours=1e9, min_realizations=10)
    allocator = Allocator(target, {p: 300.0 for p in range(n_points)})
    for p in range(n_points):
        allocator.extend(p, target.min_realizations)
        for r in range(target.min_realizations):
            allocator.record(p, r, draw(rng, p, n_points))
    times = []
    t0 = time.perf_counter()
    for _ in range(allocations):
        a = time.perf_counter()
        chosen = allocator.allocate()
        times.append(time.perf_counter() - a)
        if chosen is None:
            break
        allocator.record(*chosen, draw(rng, chosen[0], n_points))
    total = time.perf_counter() - t0
    return {"points": n_points, "allocations": len(times),
            "allocations_per_second": len(times) / total,
            "median_allocation_ms": 1e3 * float(np.median(times)),
            "max_allocation_ms": 1e3 * float(np.max(times))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.allocator",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--points", default="100,1000,10000")
    p.add_argument("--allocations", type=int, default=2000)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    rows = []
    for n in (int(v) for v in args.points.split(",")):
        row = measure(n, args.allocations)
        rows.append(row)
        print(f"{n:>6} points: {row['allocations_per_second']:.0f} allocations/s (with their "
              f"records), one allocation {row['median_allocation_ms']:.3f} ms median, "
              f"{row['max_allocation_ms']:.2f} ms max",
              file=sys.stderr if args.json else sys.stdout)
    if args.json:
        print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
