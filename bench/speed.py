"""Kernel benchmark: grain-steps per second on one core, during dense discharge.

``campaign bench`` runs this module. It settles the default scene (cached), opens the outlet,
lets the discharge develop for ``--warmup`` simulated seconds and saves that state. Every timed
window starts from the saved state, and windows are interleaved, round after round, so that a
burst of load on a shared machine lands on one round rather than on one side; each window is
at least ``--min-window`` wall seconds (2 by default), and there are at least 5 rounds
(``--pairs``). Figures are medians over the rounds, with their min–max.

With ``--lammps`` the saved state (grain positions, velocities, spins and diameters, wall
particles) also goes to LAMMPS (``bench.lammps``) at the same Δt and contact parameters, in
LAMMPS's best set-up for it: fixed boundaries (the hopper bounds the box), its best skin and the
faster of its plain and OPENMP (one thread) styles from a short interleaved scan, timed by its
own loop timer; the windows alternate hopperflow, LAMMPS, hopperflow, ... and the ratio is the
median of the per-pair ratios, with its min–max and LAMMPS's task breakdown. ``--json`` prints
one JSON object on the last line (``ratio``, ``ratio_min``, ``ratio_max``, ``pairs``).

Other modes: ``--sizes 1000,10000,100000`` (cost per grain-step against N, from a fixed stage of
the fill's fall, sizes timed round-robin), ``--features`` (what friction, springs, damping,
fields and the jam monitor each cost, variants timed round-robin with the baseline; a variant's
cost is the median of its per-round ratios to the baseline), ``--compile`` (Numba compile time,
cold and from the on-disk cache, in fresh processes).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from bench.options import at_least
from kernel import layout as L
from kernel.realization import Realization
from kernel.scene import Scene

BENCH_SCENE = dict(n_grains=8750, hopper_width=0.43, outlet_width=0.045, wall_angle=60.0,
                   restitution=0.5, friction=0.8, wall_restitution=0.5, wall_friction=0.8,
                   steps_per_collision=50.0, rim_length=0.0)
"""The benchmark's scene: the default's grains, walls and contact law, without the calibrated
rim (issue 9), whose own friction would make LAMMPS use its slower ``granular`` style (one set
of coefficients is what lets it use gran/hooke/history and its OPENMP version); the rim is a
dozen of the hopper's ~300 wall particles and a branch on the few wall contacts, so the cost of
a step is that of the default scene."""


def copy_state(st):
    return type(st)({k: np.array(v, copy=True) for k, v in st.items()})


MIN_PAIRS = 5
"""Fewest interleaved pairs (rounds) a median ratio is reported from."""
SKIN_SCAN = (0.03, 0.05, 0.1, 0.15, 0.25, 0.4)
"""LAMMPS skins tried, in units of the small grain diameter d_s (ours is 0.25 d_s)."""


def time_kernel(run: Realization, steps: int, repeats: int = 1) -> dict:
    """Time ``steps`` steps from the current state of ``run`` (``run.state`` itself is left as it
    was: every repeat starts from a copy of it; best of ``repeats``). Returns
    grain_steps_per_second and details."""
    from kernel.engine import advance

    base = copy_state(run.state)
    best = math.inf
    grain_steps = 0
    rebuilds = 0
    for _ in range(repeats):
        st = copy_state(base)
        start = st["ist"][L.S_STEP]
        g0 = st["ist"][L.S_GRAIN_STEPS]
        r0 = st["ist"][L.S_REBUILDS]
        t0 = time.perf_counter()
        status = advance(*st.tuples(), start + steps)
        while status == L.JAM_SEEN:  # a pause at a jam's detection, to read its arch: go on
            status = advance(*st.tuples(), start + steps)
        elapsed = time.perf_counter() - t0
        if status not in (L.CHUNK_DONE,) and status not in L.FINISHED:
            raise RuntimeError(f"benchmark run stopped with status {status}")
        if elapsed < best:
            best = elapsed
            grain_steps = int(st["ist"][L.S_GRAIN_STEPS] - g0)
            rebuilds = int(st["ist"][L.S_REBUILDS] - r0)
    return {"grain_steps_per_second": grain_steps / best, "seconds": best, "steps": steps,
            "grain_steps": grain_steps, "rebuilds": rebuilds,
            "grains": grain_steps / steps}


# --- interleaving --------------------------------------------------------------------------------

def interleave(runners: dict, rounds: int) -> dict[str, list[dict]]:
    """Call each runner once per round, in the given order, round after round (A B A B … for
    two), and return each runner's results in round order.

    A runner is a callable with no arguments returning a dict with grain_steps_per_second; it
    must start from the same saved state at every call, so that every round times the same
    physics and a burst of load on this shared machine lands on one round, not on one code."""
    if rounds < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds}")
    results = {name: [] for name in runners}
    for _ in range(rounds):
        for name, runner in runners.items():
            results[name].append(runner())
    return results


def spread(values) -> dict[str, float]:
    """Median, min and max of ``values``."""
    v = np.asarray(list(values), dtype=float)
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max())}


def pair_ratios(numerator: list[dict], denominator: list[dict]) -> dict:
    """Ratios of the grain-step rates of two interleaved runners, round by round: the median
    and its min–max, and each pair's two rates."""
    if len(numerator) != len(denominator) or not numerator:
        raise ValueError("need the same, non-zero number of windows on both sides")
    pairs = [{"a": float(a["grain_steps_per_second"]), "b": float(b["grain_steps_per_second"]),
              "ratio": float(a["grain_steps_per_second"] / b["grain_steps_per_second"])}
             for a, b in zip(numerator, denominator)]
    s = spread(p["ratio"] for p in pairs)
    return {"ratio": s["median"], "ratio_min": s["min"], "ratio_max": s["max"], "pairs": pairs}


def window_steps(rate: float, grains: float, min_window: float) -> int:
    """Steps that take at least ``min_window`` s at ``rate`` grain-steps/s (10 % margin)."""
    return max(1, math.ceil(1.1 * min_window * rate / max(grains, 1.0)))


def _calibrate(run: Realization, min_window: float) -> int:
    """Steps of our kernel's window from a short probe of this state."""
    probe = time_kernel(run, 200)
    return window_steps(probe["grain_steps_per_second"], probe["grains"], min_window)


def dense_discharge(scene: Scene, seed: int, warmup: float) -> Realization:
    """A realization of ``scene`` settled (from the cache when possible) and discharging for
    ``warmup`` simulated seconds."""
    run = Realization(scene, seed)
    run.settle()
    run.advance(warmup)
    return run


# --- LAMMPS at its best ----------------------------------------------------------------------------

def lammps_inputs(run: Realization) -> dict:
    """The keyword arguments of :func:`bench.lammps.run_lammps` that put the state of ``run``
    (grains, wall particles, physics) into LAMMPS, with fixed boundaries: the hopper's walls
    hold every grain sideways and the discharge does not lift any above the walls' top, so the
    box is known in advance and LAMMPS never re-sizes or re-bins it (ylo is the exit line)."""
    from kernel.geometry import rim_mask

    from .lammps import lammps_parameters

    st = run.state
    scene = run.scene
    n = int(st["ist"][L.S_N])
    alive = st["alive"][:n].astype(bool)
    dt = scene.time_step
    pos = st["x"][:n, 0][alive].copy()
    walls = st["wall_base"].copy()
    allpos = np.vstack([pos, walls])
    margin = 2.0 * max(scene.large_diameter, scene.wall_particle_diameter)
    top = max(float(st["wall_top"]), float(allpos[:, 1].max())) + 10.0 * scene.large_diameter
    box = (float(allpos[:, 0].min()) - margin, float(allpos[:, 0].max()) + margin,
           -scene.exit_depth, top)
    return dict(
        grain_position=pos,
        grain_velocity=(st["x"][:n, 1][alive] / dt).copy(),
        grain_angular_velocity=(st["phi"][:n, 1][alive] / dt).copy(),
        grain_diameter=(2 * st["radius"][:n][alive]).copy(),
        wall_position=walls, wall_diameter=scene.wall_particle_diameter,
        rim=rim_mask(walls, scene),
        **lammps_parameters(scene), exit_y=-scene.exit_depth, clip_normal=True, box=box)


def lammps_window(inputs: dict, steps: int, warmup_steps: int, skin: float,
                  accelerator: str) -> dict:
    """One LAMMPS window: a fresh instance from the saved state ``inputs``, ``warmup_steps``
    untimed (the springs of standing contacts build up), then ``steps`` timed by LAMMPS's own
    loop timer."""
    from .lammps import run_lammps

    return run_lammps(**inputs, n_steps=steps, warmup_steps=warmup_steps, skin=skin,
                      accelerator=accelerator, repeats=1)


def lammps_best(inputs: dict, small_diameter: float, scan_steps: int, warmup_steps: int,
                skins=None, rounds: int = 3) -> dict:
    """LAMMPS's own best set-up on this state: each skin of ``skins`` (units of d_s; default
    :data:`SKIN_SCAN`) timed in ``rounds`` interleaved rounds with the plain styles; then plain
    against the OPENMP pair style (one thread) at the best skin, interleaved the same way. A
    setting's rate is the median of its windows (the best single window would pick whichever
    setting a lull in the machine's load happened to favour); the ratio itself comes from the
    interleaved pairs that follow."""
    skins = SKIN_SCAN if skins is None else tuple(skins)
    scan = interleave({s: (lambda s=s: lammps_window(inputs, scan_steps, warmup_steps,
                                                      s * small_diameter, "none"))
                       for s in skins}, rounds)
    skin_rows = [{"skin_over_small_diameter": s, "skin": s * small_diameter,
                  "grain_steps_per_second": spread(r["grain_steps_per_second"]
                                                   for r in rs)["median"],
                  "grain_steps_per_second_all": [r["grain_steps_per_second"] for r in rs],
                  "neighbor_list_builds": rs[0]["neighbor_list_builds"],
                  "neighbors_per_atom": rs[0]["neighbors_per_atom"]}
                 for s, rs in scan.items()]
    best = max(skin_rows, key=lambda r: r["grain_steps_per_second"])
    from .lammps import ACCELERATORS, choose_pair_style

    pair_style = choose_pair_style("auto", **{k: inputs[k] for k in (
        "normal_damping", "wall_normal_damping", "friction", "wall_friction")},
        rim_friction=(inputs["rim_friction"] if np.any(inputs.get("rim", False))
                      else None))
    # OPENMP has only gran/hooke/history/omp (no granular/omp).
    tried = ACCELERATORS if pair_style == "gran/hooke/history" else ("none",)
    styles = interleave({a: (lambda a=a: lammps_window(inputs, scan_steps, warmup_steps,
                                                        best["skin"], a))
                         for a in tried}, rounds)
    style_rates = {a: spread(r["grain_steps_per_second"] for r in rs)["median"]
                   for a, rs in styles.items()}
    accelerator = max(style_rates, key=style_rates.get)
    # A best skin at an end of the scan may not be LAMMPS's best: say so.
    edge = best["skin_over_small_diameter"] in (min(skins), max(skins))
    return {"skin": best["skin"], "skin_over_small_diameter": best["skin_over_small_diameter"],
            "skin_at_scan_edge": edge, "accelerator": accelerator, "skin_scan": skin_rows,
            "styles_grain_steps_per_second": style_rates, "scan_steps": scan_steps,
            "scan_rounds": rounds}


def median_breakdown(windows: list[dict]) -> dict[str, float]:
    """Median share (%) of each LAMMPS task section over ``windows``."""
    sections = {k for w in windows for k in w.get("breakdown", {})}
    return {k: float(np.median([w["breakdown"][k]["percent"] for w in windows
                                if k in w.get("breakdown", {})])) for k in sorted(sections)}


def bench_default(args) -> dict:
    scene = Scene(**BENCH_SCENE, integrator=args.integrator)
    t0 = time.perf_counter()
    run = dense_discharge(scene, args.seed, args.warmup)
    prep = time.perf_counter() - t0
    steps = args.steps or _calibrate(run, args.min_window)
    out = {"scene": "default (8750 grains, W 43 cm, D 4.5 cm, 60°, e 0.5, μ 0.8, δ 50)",
           "integrator": scene.integrator, "grains_in_system": run.n_grains_left,
           "time_since_opening": run.time, "preparation_seconds": prep,
           "min_window_seconds": args.min_window, "pairs_requested": args.pairs}
    if not args.lammps:
        windows = interleave({"hopperflow": lambda: time_kernel(run, steps)}, args.pairs)
        ours = windows["hopperflow"]
        out["hopperflow"] = _summary(ours, steps)
        return out
    inputs = lammps_inputs(run)
    best = lammps_best(inputs, scene.small_diameter, args.lammps_scan_steps,
                       args.lammps_warmup_steps)
    if not args.steps:
        # Both windows at least min_window long: size them for the faster code.
        fastest = max(best["styles_grain_steps_per_second"].values())
        steps = max(steps, window_steps(fastest, run.n_grains_left, args.min_window))
    windows = interleave({
        "hopperflow": lambda: time_kernel(run, steps),
        "lammps": lambda: lammps_window(inputs, steps, args.lammps_warmup_steps, best["skin"],
                                        best["accelerator"])}, args.pairs)
    ours, theirs = windows["hopperflow"], windows["lammps"]
    ratios = pair_ratios(ours, theirs)
    out["hopperflow"] = _summary(ours, steps)
    lm = _summary(theirs, steps)
    lm.update({"best": best, "breakdown_percent": median_breakdown(theirs),
               "boundary": theirs[0]["boundary"], "pair_style": theirs[0]["pair_style"],
               "accelerator": best["accelerator"], "skin": best["skin"],
               "warmup_steps": args.lammps_warmup_steps,
               "lammps_version": theirs[0]["lammps_version"],
               "timing": "LAMMPS's own loop time (its log), set-up and warm-up excluded"})
    out["lammps"] = lm
    out["ratio"], out["ratio_min"], out["ratio_max"] = (ratios["ratio"], ratios["ratio_min"],
                                                        ratios["ratio_max"])
    out["pairs"] = [{"hopperflow": p["a"], "lammps": p["b"], "ratio": p["ratio"]}
                    for p in ratios["pairs"]]
    return out


def _summary(windows: list[dict], steps: int) -> dict:
    """Median rate of a runner's windows, its min–max, and the windows themselves."""
    s = spread(w["grain_steps_per_second"] for w in windows)
    return {"grain_steps_per_second": s["median"], "grain_steps_per_second_min": s["min"],
            "grain_steps_per_second_max": s["max"], "steps": steps,
            "seconds_median": float(np.median([w["seconds"] for w in windows])),
            "windows": windows}


def bench_sizes(args) -> dict:
    """Cost per grain-step against N: hoppers whose width grows as √N (constant aspect),
    timed after 0.15 s of the fill's fall from the lattice (dense at the bottom, falling on
    top), the same stage for every N, so no N pays for settling. The sizes are timed
    round-robin, ``pairs`` rounds, each window from the size's saved state; a row's figures
    are medians over the rounds, its cost relative to the first size the median of the
    per-round ratios."""
    runs = {}
    for n in args.sizes:
        width = 0.43 * math.sqrt(n / 8750)
        scene = Scene(**{**BENCH_SCENE, "n_grains": n, "hopper_width": width,
                         "outlet_width": min(0.045, 0.3 * width)}, integrator=args.integrator)
        run = Realization(scene, args.seed, packing_cache=False)
        run.advance(0.15)
        runs[n] = (run, width, args.steps or _calibrate(run, args.min_window))
    windows = interleave({n: (lambda r=r: time_kernel(r[0], r[2])) for n, r in runs.items()},
                         args.pairs)
    first = windows[args.sizes[0]]
    rows = []
    for n, ws in windows.items():
        summary = _summary(ws, runs[n][2])
        ns = spread(1e9 / w["grain_steps_per_second"] for w in ws)
        rel = pair_ratios(first, ws)  # cost of n relative to the first size, per round
        rows.append({"n_grains": n, "hopper_width": runs[n][1], **summary,
                     "ns_per_grain_step": ns["median"], "ns_per_grain_step_min": ns["min"],
                     "ns_per_grain_step_max": ns["max"],
                     "relative_cost": rel["ratio"], "relative_cost_min": rel["ratio_min"],
                     "relative_cost_max": rel["ratio_max"]})
    return {"sizes": rows, "pairs_requested": args.pairs, "min_window_seconds": args.min_window}


FEATURES = {
    "baseline (static friction, e 0.5, monitor on, fields off)": {},
    "fields on": {"iprm": {L.I_FIELDS: 1}},
    "jam monitor off": {"iprm": {L.I_JAM: 0}},
    "kinetic friction (k_t = 0, no springs)": {"iprm": {L.I_HISTORY: 0}, "prm": {L.P_KT: 0.0}},
    "frictionless (μ = 0)": {"iprm": {L.I_FRICTION: 0, L.I_WALL_FRICTION: 0, L.I_HISTORY: 0}},
    "no damping (e = 1)": {"prm": {L.P_GAMMA_N: 0.0, L.P_GAMMA_W: 0.0}},
    "velocity Verlet": {"iprm": {L.I_INTEGRATOR: L.VERLET}},
}


def bench_features(args) -> dict:
    """The same dense-discharge state run with each feature switched: what each costs. The
    fields variant gets field buffers of the real size. The variants are timed round-robin
    (baseline first in every round), ``pairs`` rounds, each window from the saved state; a
    variant's cost relative to the baseline is the median of its per-round ratios."""
    scene = Scene(**BENCH_SCENE, fields=True)
    run = dense_discharge(scene, args.seed, args.warmup)
    base = copy_state(run.state)
    variants = {}
    for name, change in FEATURES.items():
        st = copy_state(base)
        st["iprm"][L.I_FIELDS] = 0
        for k, v in change.get("iprm", {}).items():
            st["iprm"][k] = v
        for k, v in change.get("prm", {}).items():
            st["prm"][k] = v
        variant = Realization(scene, args.seed, packing_cache=False)
        variant.state = st
        variants[name] = variant
    steps = args.steps or _calibrate(variants[next(iter(FEATURES))], args.min_window)
    windows = interleave({name: (lambda v=v: time_kernel(v, steps))
                          for name, v in variants.items()}, args.pairs)
    baseline = windows[next(iter(FEATURES))]
    rows = []
    for name, ws in windows.items():
        rel = pair_ratios(baseline, ws)
        rows.append({"variant": name, **_summary(ws, steps), "relative_cost": rel["ratio"],
                     "relative_cost_min": rel["ratio_min"],
                     "relative_cost_max": rel["ratio_max"]})
    return {"features": rows, "pairs_requested": args.pairs,
            "min_window_seconds": args.min_window}


_COMPILE_PROBE = (
    "import time; t=time.perf_counter();"
    "from kernel import Scene, Realization;"
    "r=Realization(Scene(n_grains=20, hopper_width=0.05, outlet_width=0.02, max_time=0.01),"
    " 1, packing_cache=False); r.advance(0.001);"
    "print(time.perf_counter()-t)")


def time_probe(env: dict, cwd=None) -> tuple[float, float]:
    """One fresh process running :data:`_COMPILE_PROBE` with environment ``env`` (its Numba
    cache, its ``PYTHONPATH``): the seconds it reports from import to the first step, and the
    CPU seconds (user + system) the process used."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = float(subprocess.check_output([sys.executable, "-c", _COMPILE_PROBE], env=env,
                                         cwd=cwd))
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def bench_compile(args) -> dict:
    """Seconds from import to the first step in a fresh process: with an empty Numba cache
    (compiling) and then with the cache it left (loading); wall time, and the CPU time of the
    process, which a busy machine stretches less."""
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        cold, cold_cpu = time_probe(env)
        warm, warm_cpu = time_probe(env)
    return {"compile": {"cold_seconds": cold, "cached_seconds": warm,
                        "cold_cpu_seconds": cold_cpu, "cached_cpu_seconds": warm_cpu}}


ROBUST_PAIRS = "a median of fewer interleaved pairs is not robust on a shared machine"


def _positive(kind):
    def parse(text: str):
        value = kind(text)
        if value <= 0:
            raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
        return value
    return parse


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="campaign bench", description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=_positive(int), default=None,
                        help="time steps per timed window (default: enough for --min-window "
                             "seconds on the faster code)")
    parser.add_argument("--min-window", type=_positive(float), default=2.0,
                        help="shortest timed window, wall seconds (default 2)")
    parser.add_argument("--pairs", type=at_least(MIN_PAIRS, "--pairs", ROBUST_PAIRS),
                        default=MIN_PAIRS,
                        help=f"interleaved rounds (A B A B ...; default and minimum {MIN_PAIRS})")
    parser.add_argument("--warmup", type=_positive(float), default=0.5,
                        help="simulated seconds of discharge before timing (default 0.5)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--integrator", choices=("gear4", "verlet"), default="gear4")
    parser.add_argument("--lammps", action="store_true",
                        help="also run the same state in LAMMPS (best skin and styles from a "
                             "short scan) and print the median ratio of interleaved pairs")
    parser.add_argument("--lammps-scan-steps", type=_positive(int), default=1000,
                        help="steps of each window of LAMMPS's skin and style scan (default 1000)")
    parser.add_argument("--lammps-warmup-steps", type=int, default=500,
                        help="untimed LAMMPS steps before each window (default 500)")
    parser.add_argument("--sizes", type=lambda s: [int(v) for v in s.split(",")],
                        help="comma-separated grain counts for the cost-per-grain-step scan")
    parser.add_argument("--features", action="store_true", help="cost of each scene feature")
    parser.add_argument("--compile", action="store_true", help="Numba compile and cache times")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    args = parser.parse_args(argv)
    if args.lammps_warmup_steps < 0:
        parser.error(f"--lammps-warmup-steps must be >= 0, got {args.lammps_warmup_steps}")

    if args.sizes:
        out = bench_sizes(args)
        lines = [f"N = {r['n_grains']:>7}: {r['grain_steps_per_second']:.3g} grain-steps/s, "
                 f"{r['ns_per_grain_step']:.1f} ns per grain-step (min–max "
                 f"{r['ns_per_grain_step_min']:.1f}–{r['ns_per_grain_step_max']:.1f}), cost × "
                 f"{r['relative_cost']:.2f} of N = {args.sizes[0]}" for r in out["sizes"]]
    elif args.features:
        out = bench_features(args)
        lines = [f"{r['variant']:<58} {r['grain_steps_per_second']:.3g} grain-steps/s "
                 f"(cost × {r['relative_cost']:.2f}, {r['relative_cost_min']:.2f}–"
                 f"{r['relative_cost_max']:.2f})" for r in out["features"]]
    elif args.compile:
        out = bench_compile(args)
        c = out["compile"]
        lines = [f"first step in a fresh process: {c['cold_seconds']:.1f} s compiling "
                 f"({c['cold_cpu_seconds']:.1f} s CPU), {c['cached_seconds']:.2f} s from the "
                 f"Numba cache ({c['cached_cpu_seconds']:.2f} s CPU)"]
    else:
        out = bench_default(args)
        lines = _default_lines(out)
    for line in lines:
        print(line)
    if args.json:
        print(json.dumps(out, default=float))
    return 0


def _default_lines(out: dict) -> list[str]:
    h = out["hopperflow"]
    lines = [f"{out['scene']}, {out['integrator']}, {out['grains_in_system']} grains in the "
             f"system at t = {out['time_since_opening']:.2f} s",
             f"hopperflow: {h['grain_steps_per_second']:.4g} grain-steps/s median of "
             f"{len(h['windows'])} windows (min–max {h['grain_steps_per_second_min']:.4g}–"
             f"{h['grain_steps_per_second_max']:.4g}; {h['steps']} steps in "
             f"{h['seconds_median']:.2f} s, {h['windows'][0]['rebuilds']} list rebuilds)"]
    if "lammps" not in out:
        return lines
    lm = out["lammps"]
    best = lm["best"]
    scan = ", ".join(f"{r['skin_over_small_diameter']:g} d_s {r['grain_steps_per_second']:.3g}"
                     for r in best["skin_scan"])
    styles = ", ".join(f"{a} {r:.3g}" for a, r in best["styles_grain_steps_per_second"].items())
    lines += [f"LAMMPS skin scan ({best['scan_steps']} steps, grain-steps/s): {scan}; "
              f"best {best['skin_over_small_diameter']:g} d_s"
              + (" (at an end of the scan)" if best["skin_at_scan_edge"] else ""),
              f"LAMMPS styles at that skin: {styles}; using {best['accelerator']}",
              f"LAMMPS:     {lm['grain_steps_per_second']:.4g} grain-steps/s median (min–max "
              f"{lm['grain_steps_per_second_min']:.4g}–{lm['grain_steps_per_second_max']:.4g}; "
              f"{lm['steps']} steps in {lm['seconds_median']:.2f} s of loop time, "
              f"{lm['windows'][0]['neighbor_list_builds']:.0f} list builds, "
              f"{lm['boundary']} boundaries)",
              "LAMMPS task breakdown (median %): " + ", ".join(
                  f"{k} {v:.1f}" for k, v in lm["breakdown_percent"].items()),
              "pairs (hopperflow / LAMMPS grain-steps/s): " + ", ".join(
                  f"{p['hopperflow']:.3g}/{p['lammps']:.3g}" for p in out["pairs"]),
              f"ratio hopperflow/LAMMPS: {out['ratio']:.2f} median of {len(out['pairs'])} "
              f"interleaved pairs (min–max {out['ratio_min']:.2f}–{out['ratio_max']:.2f})"]
    return lines


if __name__ == "__main__":
    raise SystemExit(main())
