"""Does a packing settle at a given integrator and δ? Settling only, across packing sizes
(issue 25, item 4: Gear's smallest accepted δ = 23 failed 9 of 16 500-grain packings).

    python -m bench.settle --sizes 300,500,2000 --deltas 23,26,30 --seeds 8 [--json]
    python -m bench.settle --sizes 8750 --deltas 20 --integrator verlet --seeds 8

Each (size, δ, seed) settles a fresh packing (no cache) of the default materials in the
hopper of that size (docs/numerics.md, "Settling across packing sizes": 300 and 500 grains in
8 cm, 2,000 in 20 cm, 8,750 in the default 43 cm, θ = 45°) and reports whether it settled,
failed with an overlap, or stopped still jittering, with the settling time and the wall time.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

HOPPERS = {300: (0.08, 0.03), 500: (0.08, 0.016), 2000: (0.20, 0.03), 8750: (0.43, 0.045)}
"""Packing size → (hopper width, outlet width), m: the scenes of docs/numerics.md (300, 500)
and of the campaigns (8,750); 2,000 between them."""


def settle_one(n_grains: int, integrator: str, delta: float, seed: int) -> dict:
    from kernel import KernelError, Realization, Scene, SceneError

    width, outlet = HOPPERS.get(n_grains, (0.43, 0.045))
    try:
        scene = Scene(n_grains=n_grains, hopper_width=width, outlet_width=outlet,
                      wall_angle=45.0, integrator=integrator, steps_per_collision=delta)
    except SceneError as exc:
        return {"n_grains": n_grains, "integrator": integrator, "delta": delta, "seed": seed,
                "outcome": f"refused ({exc.key})", "settle_time": 0.0, "wall_time": 0.0}
    run = Realization(scene, seed, packing_cache=False)
    start = time.perf_counter()
    try:
        run.settle()
        outcome = "settled"
    except KernelError as exc:
        outcome = exc.cause
    return {"n_grains": n_grains, "integrator": integrator, "delta": delta, "seed": seed,
            "outcome": outcome, "settle_time": run.settle_time,
            "wall_time": time.perf_counter() - start}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.settle", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", default="300,500,2000", help="packing sizes (grains)")
    p.add_argument("--deltas", default="23,26,30", help="steps per collision δ")
    p.add_argument("--integrator", default="gear4", choices=("gear4", "verlet"))
    p.add_argument("--seeds", type=int, default=8, help="packings per (size, δ)")
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = p.parse_args(argv)
    try:
        sizes = [int(v) for v in args.sizes.split(",")]
        deltas = [float(v) for v in args.deltas.split(",")]
    except ValueError as exc:
        p.error(f"--sizes/--deltas: {exc}")
    if args.seeds < 1:
        p.error(f"--seeds: must be >= 1, got {args.seeds}")
    rows = []
    for n in sizes:
        for delta in deltas:
            batch = [settle_one(n, args.integrator, delta, seed) for seed in range(1, args.seeds + 1)]
            rows += batch
            ok = [r for r in batch if r["outcome"] == "settled"]
            causes = sorted({r["outcome"] for r in batch} - {"settled"})
            mean_t = sum(r["settle_time"] for r in ok) / len(ok) if ok else float("nan")
            print(f"{n:6d} grains, {args.integrator} δ = {delta:g}: {len(ok)}/{len(batch)} "
                  f"settled (mean {mean_t:.2f} s simulated)"
                  + (f"; failed: {', '.join(causes)}" if causes else "")
                  + f"; {sum(r['wall_time'] for r in batch):.0f} s wall", flush=True)
    if args.json:
        json.dump(rows, sys.stdout, indent=1)
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
