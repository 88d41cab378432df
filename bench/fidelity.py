"""Sensitivity of the steady discharge to each candidate cause of the gap to Kondic (2014).

Issue 9: the default scene's flux falls faster with the outlet width D than the 2014 paper's
empty times imply (Beverloo k ≈ 1.5 here, ≲ 0.7 there). This harness measures the steady mass
flux of partial discharges (the first seconds after the lid's removal) for a baseline and for
each candidate change, at several D, so that a change that acts on the D-dependence (and not
only on the level) stands out. docs/validation.md, "What moves the flux", has the study.

A candidate is either a set of scene overrides or an edit of the kernel's source (a change of
the contact law that no scene parameter reaches: the unclipped normal force, LAMMPS's Coulomb
cap rule, free-spinning wall particles, ...). Edited kernels run in a child process on a copy of
``kernel/`` with the edit applied (and their own Numba cache); an edit whose anchor text is no
longer in the kernel fails loudly rather than measuring the unedited kernel. Candidates that
change only what happens after opening start from the baseline's settled packing of the same
seed, so that a difference is the candidate's and not the packing's.

    python -m bench.fidelity --candidates base,wall_frictionless --outlet-width 0.027,0.045 \
        --wall-angle 45 --n-grains 4000 --seeds 1,2 --set rim_length=0 --json

Flux estimator: mass of the grains that left in [t_start, t_end] over that window less the
time the flow was stopped within it (each jam's start to the end of its last shake).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench.options import scene_overrides

REPO = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Candidate:
    """One candidate cause: what it changes, as scene overrides and/or kernel source edits."""

    description: str
    overrides: dict = field(default_factory=dict)
    edits: tuple = ()
    """(file under kernel/, exact text, replacement) triples applied to a copy of kernel/."""
    same_packing: bool = True
    """Start from the baseline's settled packing (the change acts only after opening)."""


_WALL_CALL = "ri, r_w, kin[L.K_OMEGA, i], 0.0, mass[i],"


CANDIDATES = {
    "base": Candidate("the scene as given (the study of docs/validation.md passes "
                      "--set rim_length=0: the walls before the calibration, d_l particles "
                      "touching, no rim of their own)"),
    "unclipped_normal": Candidate(
        "normal force not clipped at zero (F_n may pull while the overlap closes, as in the "
        "2014 paper's F_n = k x − γ m̄ v_n); Coulomb cap μ|F_n|",
        edits=(("contacts.py", "        if fn < 0.0:\n            fn = 0.0\n", ""),
               ("contacts.py", "cap = mu * fn", "cap = mu * abs(fn)"))),
    "lammps_cap": Candidate(
        "when the Coulomb cap binds, the spring is reset so that −k_t ξ − γ_t m̄ v_t equals the "
        "capped force (LAMMPS's rule) instead of being shortened to |F_t|/k_t",
        edits=(("contacts.py", """            if history:
                spring = kt * math.sqrt(xi_x * xi_x + xi_y * xi_y)
                if spring > cap:
                    shrink = cap / spring
                    xi_x *= shrink
                    xi_y *= shrink""", """            if history:
                xi_x = -(ftx + gamma_t * vtx) / kt
                xi_y = -(fty + gamma_t * vty) / kt"""),)),
    "no_tangential_damping": Candidate(
        "γ_t = 0 (no tangential dashpot)",
        edits=(("contacts.py", "gamma_t = 0.5 * gamma_n * mbar", "gamma_t = 0.0 * gamma_n * mbar"),)),
    "wall_half_mass": Candidate(
        "grain–wall reduced mass m/2 instead of m (a large grain then rebounds from a wall with "
        "the grain–grain restitution)",
        edits=(("forces.py", _WALL_CALL,
                "ri, r_w, kin[L.K_OMEGA, i], 0.0, 0.5 * mass[i],"),)),
    "wall_kinetic_friction": Candidate(
        "no tangential spring on grain–wall contacts (viscous friction capped at μ_w F_n)",
        edits=(("forces.py",
                "            kn, kt, gamma_w, mu_c, sx, sy, dt, wall_friction, history, wall_damped)",
                "            kn, 0.0, gamma_w, mu_c, 0.0, 0.0, dt, wall_friction, False, "
                "wall_damped)"),)),
    "spinning_walls": Candidate(
        "wall particles fixed in place but free to spin (disks of the wall diameter, the "
        "grains' density and thickness), so friction spins them up instead of holding grains",
        edits=(("forces.py", _WALL_CALL, "ri, r_w, kin[L.K_OMEGA, i], wall_base[w, 2], mass[i],"),
               ("forces.py", """        torque[i] -= ri * ncf
        if fields:
            normal_load[i] += fn
        worst, status = _record_overlap(overlap, 2.0 * min(ri, r_w), worst, limit, status)
    fs[L.F_MAX_OVERLAP] = worst
    return status""", """        torque[i] -= ri * ncf
        wall_base[w, 3] -= r_w * ncf
        if fields:
            normal_load[i] += fn
        worst, status = _record_overlap(overlap, 2.0 * min(ri, r_w), worst, limit, status)
    inv_iw = 1.0 / (1000.0 * 0.0032 * math.pi * (2 * r_w) ** 4 / 32.0)
    for w in range(wall_base.shape[0]):
        wall_base[w, 2] += wall_base[w, 3] * dt * inv_iw
        wall_base[w, 3] = 0.0
    fs[L.F_MAX_OVERLAP] = worst
    return status"""),
               ("forces.py", "import numpy as np\n", "import math\n\nimport numpy as np\n"),
               ("state.py", """    st["wall_base"] = st["wall_base"][keep].copy()""",
                """    kept = st["wall_base"][keep][:, :2]
    st["wall_base"] = np.ascontiguousarray(np.hstack([kept, np.zeros((len(kept), 2))]))"""))),
    "rim_frictionless": Candidate(
        "μ = 0 on the two rim particles only, μ_w elsewhere",
        overrides={"rim_length": 1e-4, "rim_friction": 0.0, "rim_particle_spacing": 1.0}),
    "outlet_frictionless": Candidate(
        "μ = 0 on the wall particles within 1.6 cm of a rim centre (3 a side), μ_w elsewhere",
        overrides={"rim_length": 0.016, "rim_friction": 0.0, "rim_particle_spacing": 1.0}),
    "frictionless_but_outlet": Candidate(
        "μ_w = 0 except on the wall particles within 1.6 cm of a rim centre (μ = 0.8 there)",
        overrides={"wall_friction": 0.0, "rim_length": 0.016, "rim_friction": 0.8,
                   "rim_particle_spacing": 1.0}),
    "default_rim": Candidate(
        "the calibrated rim of commit a46939a: 2.4 cm of frictionless, half-spaced wall "
        "particles at each edge, steep walls bent to 47.5° (new packing)",
        overrides={"rim_length": 0.024, "rim_friction": 0.0, "rim_particle_spacing": 0.5,
                   "rim_angle": 47.5}, same_packing=False),
    "rim_friction_0.4": Candidate(
        "the calibrated rim's geometry with μ = 0.4 on it (new packing)",
        overrides={"rim_length": 0.024, "rim_friction": 0.4, "rim_particle_spacing": 0.5,
                   "rim_angle": 47.5}, same_packing=False),
    "shake_half": Candidate("shake amplitude halved (2.5 mm)",
                            overrides={"shake_amplitude": 0.0025}),
    "shake_double": Candidate("shake amplitude doubled (1 cm)",
                              overrides={"shake_amplitude": 0.01}),
    "wall_frictionless": Candidate("μ_w = 0", overrides={"wall_friction": 0.0}),
    "wall_friction_0.4": Candidate("μ_w = 0.4", overrides={"wall_friction": 0.4}),
    "wall_restitution_0.9": Candidate("e_w = 0.9", overrides={"wall_restitution": 0.9}),
    "grain_friction_0.5": Candidate("μ = 0.5 between grains", overrides={"friction": 0.5}),
    "tangential_stiffness_0.4": Candidate("k_t/k_n = 0.4",
                                          overrides={"tangential_stiffness_ratio": 0.4}),
    "thin_walls": Candidate(
        "wall particles of 3 mm at half-diameter spacing (a smoother wall; new packing)",
        overrides={"wall_particle_diameter": 0.003, "wall_particle_spacing": 0.5},
        same_packing=False),
    "small_walls": Candidate(
        "wall particles of d_s at half-diameter spacing (new packing)",
        overrides={"wall_particle_diameter": 0.00602, "wall_particle_spacing": 0.5},
        same_packing=False),
}


def kernel_copy(name: str, work: Path) -> Path:
    """A directory holding a copy of kernel/ with candidate ``name``'s edits (to put first on
    PYTHONPATH)."""
    candidate = CANDIDATES[name]
    root = work / "kernels" / name
    target = root / "kernel"
    if target.exists():
        shutil.rmtree(target)
    shutil.copytree(REPO / "kernel", target, ignore=shutil.ignore_patterns("__pycache__"))
    for name, old, new in candidate.edits:
        path = target / name
        text = path.read_text()
        if old not in text:
            raise RuntimeError(f"candidate edit of kernel/{name} no longer applies: the text "
                               f"{old[:60]!r}... is not in the kernel; update bench/fidelity.py")
        path.write_text(text.replace(old, new, 1))
    return root


def measure_one(overrides: dict, seed: int, t_start: float, t_end: float, cache: str,
                packing_file: str | None) -> dict:
    """Run one partial discharge in this process (whatever kernel is first on the path)."""
    from kernel import KernelError, Realization, Scene
    from kernel.measurements import blocked_intervals

    scene = Scene.from_dict({**overrides, "max_time": t_end})
    run = Realization(scene, seed, packing_cache=cache)
    if packing_file:
        run.packing_file = lambda: Path(packing_file)  # the baseline's packing, same seed
    try:
        res = run.run(chunk=1.0)
    except KernelError as exc:  # e.g. a new wall whose packing will not settle: one row lost
        return failed_row(str(exc))
    mass = scene.grain_mass(res.grain_diameter)
    blocked = blocked_intervals(res.jam_time, res.shakes, res.shake_start, scene.shake_period,
                                res.end_time, res.ended_in_jam)
    lost = sum(max(0.0, min(b, t_end) - max(a, t_start)) for a, b in blocked)
    left = (res.exit_time >= t_start) & (res.exit_time < t_end)
    span = t_end - t_start - lost
    jam_time = np.asarray(res.jam_time, dtype=float)
    shake_start = np.asarray(res.shake_start, dtype=float)
    return {"flux": float(mass[left].sum() / span) if span > 0 else math.nan,
            "exits": int(left.sum()), "jams": int(res.n_jams), "stopped_time": float(lost),
            "jams_in_window": int(((jam_time >= t_start) & (jam_time < t_end)).sum()),
            "shakes_in_window": int(((shake_start >= t_start) & (shake_start < t_end)).sum()),
            "flowing_time": float(max(span, 0.0)),
            "packing_fraction": float(res.packing_fraction), "status": res.status,
            "wall_time": float(res.wall_time + res.settle_wall_time)}


def failed_row(message: str) -> dict:
    """The row of a run that did not finish: no flux, the reason kept."""
    return {"flux": math.nan, "exits": 0, "jams": 0, "stopped_time": 0.0,
            "jams_in_window": 0, "shakes_in_window": 0, "flowing_time": 0.0,
            "packing_fraction": math.nan, "status": "failed", "error": message,
            "wall_time": 0.0}


def baseline_packing(overrides: dict, seed: int, cache: str) -> str:
    """Settle (or find) the baseline's packing with the repository's kernel; its path."""
    from kernel import Realization, Scene
    from kernel.packing import packing_path

    scene = Scene.from_dict(overrides)
    path = packing_path(Path(cache), scene, seed)
    if not path.exists():
        Realization(scene, seed, packing_cache=cache).settle()
    return str(path)


def run(names, widths, angle, n_grains, seeds, t_start, t_end, work: Path, extra: dict,
        log=print) -> list[dict]:
    from kernel import KernelError

    cache = str(work / "packings")
    rows = []
    for name in names:
        cand = CANDIDATES[name]
        env = dict(os.environ)
        if cand.edits:
            root = kernel_copy(name, work)
            env["PYTHONPATH"] = os.pathsep.join([str(root), str(REPO)])
            env["NUMBA_CACHE_DIR"] = str(root / "numba-cache")
        for width in widths:
            base = {**extra, "n_grains": n_grains, "wall_angle": angle, "outlet_width": width}
            for seed in seeds:
                try:
                    packing = baseline_packing(base, seed, cache) if cand.same_packing else None
                except KernelError as exc:
                    packing = None
                    result = failed_row(f"the baseline's packing: {exc}")
                    rows.append(_row(name, width, angle, n_grains, seed, result, log))
                    continue
                spec = {"overrides": {**base, **cand.overrides}, "seed": seed,
                        "t_start": t_start, "t_end": t_end, "cache": cache,
                        "packing_file": packing}
                if cand.edits:
                    out = subprocess.run([sys.executable, "-m", "bench.fidelity", "--one",
                                          json.dumps(spec)], env=env, capture_output=True,
                                         text=True, cwd=str(work))
                    if out.returncode != 0:
                        raise RuntimeError(f"candidate {name} failed:\n{out.stderr[-2000:]}")
                    result = json.loads(out.stdout.strip().splitlines()[-1])
                else:
                    result = measure_one(**spec)
                rows.append(_row(name, width, angle, n_grains, seed, result, log))
    return rows


def _row(name, width, angle, n_grains, seed, result, log) -> dict:
    if result["status"] == "failed":
        log(f"{name:26s} D = {width * 100:.1f} cm seed {seed}: FAILED, {result['error']}")
    else:
        log(f"{name:26s} D = {width * 100:.1f} cm seed {seed}: "
            f"flux {result['flux']:.5f} kg/s ({result['exits']} exits, "
            f"{result['jams']} jams, {result['wall_time']:.0f} s)")
    return {"candidate": name, "outlet_width": width, "wall_angle": angle,
            "n_grains": n_grains, "seed": seed, **result}


def summary(rows: list[dict]) -> list[dict]:
    """Mean flux per (candidate, D) and its change against the baseline's mean, with the
    seed scatter."""
    out = []
    widths = sorted({r["outlet_width"] for r in rows})
    names = list(dict.fromkeys(r["candidate"] for r in rows))
    rows = [r for r in rows if math.isfinite(r["flux"])]  # failed runs have no flux
    base = {w: np.mean([r["flux"] for r in rows if r["candidate"] == "base"
                        and r["outlet_width"] == w] or [math.nan]) for w in widths}
    for name in names:
        entry = {"candidate": name, "description": CANDIDATES[name].description}
        for w in widths:
            mine = [r for r in rows if r["candidate"] == name and r["outlet_width"] == w]
            flux = [r["flux"] for r in mine]
            if mine:
                entry.update(jam_rate(mine, f"{w * 100:.1f}cm"))
            if flux:
                entry[f"flux_{w * 100:.1f}cm"] = float(np.mean(flux))
                entry[f"sd_{w * 100:.1f}cm"] = float(np.std(flux, ddof=1)) if len(flux) > 1 \
                    else math.nan
                entry[f"change_{w * 100:.1f}cm"] = float(np.mean(flux) / base[w] - 1.0)
        if len(widths) >= 2:
            lo, hi = f"flux_{widths[0] * 100:.1f}cm", f"flux_{widths[-1] * 100:.1f}cm"
            if lo in entry and hi in entry:
                entry["flux_ratio"] = entry[hi] / entry[lo]
        out.append(entry)
    return out


def jam_rate(rows: list[dict], tag: str) -> dict:
    """Jams per second of flow over the window, pooled over ``rows`` (seeds), with its exact
    (Garwood) 95 % interval, and shakes per jam: the clogging side of a candidate."""
    from analysis.glm import garwood_interval

    jams = sum(r.get("jams_in_window", 0) for r in rows)
    shakes = sum(r.get("shakes_in_window", 0) for r in rows)
    flowing = sum(r.get("flowing_time", 0.0) for r in rows)
    rate, low, high = (float(v) for v in garwood_interval(jams, flowing)) if flowing > 0 \
        else (math.nan,) * 3
    return {f"jams_{tag}": jams, f"flowing_time_{tag}": flowing, f"jam_rate_{tag}": rate,
            f"jam_rate_low_{tag}": low, f"jam_rate_high_{tag}": high,
            f"shakes_per_jam_{tag}": shakes / jams if jams else math.nan}


def plot(table: list[dict], path: str, title: str) -> None:
    """Bar chart of each candidate's flux change against the baseline at every D measured."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sorted({k for e in table for k in e if k.startswith("change_")},
                  key=lambda k: float(k.split("_")[1].rstrip("cm")))
    rows = [e for e in table if e["candidate"] != "base"]
    rows.sort(key=lambda e: e.get(keys[0], 0.0))
    fig, ax = plt.subplots(figsize=(7.5, 0.42 * len(rows) + 1.4))
    height = 0.8 / len(keys)
    colours = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728")
    y = np.arange(len(rows))
    for n, key in enumerate(keys):
        width_cm = key.split("_")[1]
        values = [100 * e.get(key, math.nan) for e in rows]
        ax.barh(y + (n - (len(keys) - 1) / 2) * height, values, height=height,
                color=colours[n % len(colours)], label=f"D = {width_cm.rstrip('cm')} cm")
    base = next((e for e in table if e["candidate"] == "base"), None)
    if base is not None:
        spread = [100 * base[k.replace("change_", "sd_")] / base[k.replace("change_", "flux_")]
                  for k in keys if math.isfinite(base.get(k.replace("change_", "sd_"), math.nan))]
        if spread:
            s = max(spread)
            ax.axvspan(-s, s, color="0.85", zorder=0,
                       label=f"baseline seed scatter (±{s:.0f} %)")
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_yticks(y)
    ax.set_yticklabels([e["candidate"].replace("_", " ") for e in rows])
    ax.set_xlabel("steady mass flux against the baseline (%)")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower right", fontsize=8, frameon=False)
    ax.set_ylim(-0.7, len(rows) - 0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v.strip()]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.fidelity", description=__doc__.split("\n\n")[0])
    p.add_argument("--candidates", default="base,wall_frictionless",
                   help="comma list; 'all' for every one; known: " + ", ".join(CANDIDATES))
    p.add_argument("--outlet-width", default="0.027,0.045", help="m, comma list")
    p.add_argument("--wall-angle", type=float, default=45.0, help="degrees")
    p.add_argument("--n-grains", type=int, default=4000)
    p.add_argument("--seeds", default="1,2", help="comma list")
    p.add_argument("--window", default="1,4", help="t_start,t_end of the flux window, s")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="scene override for every candidate (repeatable; VALUE as in a grid file)")
    p.add_argument("--work", default=None, help="directory for packings and kernel copies "
                   "(default: a temporary one)")
    p.add_argument("--json", action="store_true", help="print rows and summary as JSON last")
    p.add_argument("--plot", metavar="FILE.png", help="bar chart of the flux changes")
    p.add_argument("--one", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.one:
        print(json.dumps(measure_one(**json.loads(args.one))))
        return 0
    names = list(CANDIDATES) if args.candidates == "all" else args.candidates.split(",")
    unknown = [n for n in names if n not in CANDIDATES]
    if unknown:
        p.error(f"--candidates: unknown {', '.join(unknown)}; known: {', '.join(CANDIDATES)}")
    if "base" not in names:
        names.insert(0, "base")
    try:
        widths = _floats(args.outlet_width)
        seeds = [int(s) for s in args.seeds.split(",")]
        t_start, t_end = _floats(args.window)
    except ValueError as exc:
        p.error(f"--outlet-width/--seeds/--window: {exc}")
    if not 0 <= t_start < t_end:
        p.error(f"--window: need 0 <= t_start < t_end, got {args.window}")
    extra = scene_overrides(args.set, p.prog)
    from kernel import Scene, SceneError

    try:
        for w in widths:
            Scene.from_dict({**extra, "outlet_width": w, "wall_angle": args.wall_angle,
                             "n_grains": args.n_grains})
    except SceneError as exc:
        p.error(str(exc))
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="fidelity-"))
    work.mkdir(parents=True, exist_ok=True)
    rows = run(names, widths, args.wall_angle, args.n_grains, seeds, t_start, t_end, work, extra,
               log=lambda s: print(s, file=sys.stderr, flush=True))
    table = summary(rows)
    for entry in table:
        cells = [f"{k.split('_', 1)[1]} {v * 100:+.0f} %" for k, v in entry.items()
                 if k.startswith("change_")]
        ratio = entry.get("flux_ratio", math.nan)
        print(f"{entry['candidate']:26s} " + "  ".join(cells) + f"  V(D_max)/V(D_min) {ratio:.2f}")
        for w in widths:
            tag = f"{w * 100:.1f}cm"
            if f"jams_{tag}" in entry:
                print(f"{'':26s} D = {tag}: {entry[f'jams_{tag}']} jams in "
                      f"{entry[f'flowing_time_{tag}']:.1f} s of flow, "
                      f"{entry[f'jam_rate_{tag}']:.3f} jams/s "
                      f"(95 % {entry[f'jam_rate_low_{tag}']:.3f}–{entry[f'jam_rate_high_{tag}']:.3f}), "
                      f"{entry[f'shakes_per_jam_{tag}']:.2f} shakes/jam")
    if args.plot:
        plot(table, args.plot, f"θ = {args.wall_angle:g}°, N = {args.n_grains}, flux over "
             f"t = {t_start:g}–{t_end:g} s after opening, seeds {args.seeds}")
    if args.json:
        print(json.dumps({"rows": rows, "summary": table}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
