"""Work-precision study: numerical error against wall time, for each integrator and δ.

``campaign converge`` runs this module (also ``python -m bench.work_precision``). For every
integrator and every δ = τ_c/Δt it runs four reference problems and records the error and the
wall time each cost:

- **binary normal collision** (two large grains, e_n = 0.5, no friction): restitution and
  contact duration against the clipped spring-dashpot theory
  (:func:`kernel.theory.normal_collision`);
- **oblique sliding impact** on a flat wall (μ = 0.1, gross sliding): rebound spin and
  tangential speed against the Coulomb impulse J_t = μ (1 + e) m v_n
  (:func:`kernel.theory.sliding_impact`, with e from the normal theory);
- **elastic frictionless packing** (e = 1, μ = 0, gravity on, grains pressed together in a box
  of wall particles): the largest relative drift of the total energy
  (kinetic + rotational + elastic + gravitational) over a fixed simulated time, relative to
  the initial kinetic energy K(0) (the gravitational energy depends on where y = 0 is);
- **small hopper discharge** (several seeds): the steady mass flux and the coarse-grained
  velocity field against the finest-δ Gear run, with the seed-to-seed noise floor of the
  comparison (the error a bias-free run would still show with this many seeds).

Outputs in ``--out``: ``table.csv`` and ``table.md`` (one row per problem, metric, integrator
and δ: error, wall time, observed order), ``work_precision.png`` (error against wall time,
log-log, one line per integrator), ``error_vs_delta.png`` (error against δ, with the fitted
order) and ``summary.json``.

Wall times are measured on one core. The two-grain problems cost mostly the per-step overhead of
the kernel, not contact work, so their wall time is proportional to the number of steps; the
hopper's wall time (settling plus discharge of one realization) is the cost that matters for a
campaign.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from kernel import layout as L
from kernel.scene import GRAVITY, Scene

DEFAULT_DELTAS = (10.0, 20.0, 50.0, 100.0, 200.0)
DEFAULT_INTEGRATORS = ("gear4", "verlet")
HOPPER = dict(n_grains=200, hopper_width=0.08, outlet_width=0.03, wall_angle=45.0,
              max_time=10.0, fields=True)
"""The small hopper of the discharge problem (a few seconds per realization at δ = 50)."""
APPROACH_SPEED = 0.3
"""Relative approach speed of the binary collisions, m/s (a grain falling 4.6 mm)."""
PROBLEMS = {
    "normal_restitution": ("binary normal collision", "restitution"),
    "normal_contact_time": ("binary normal collision", "contact time"),
    "oblique_spin": ("oblique sliding impact", "rebound spin"),
    "oblique_tangential": ("oblique sliding impact", "rebound tangential speed"),
    "energy_drift": ("elastic frictionless packing", "max |E(t) − E(0)| / K(0)"),
    "hopper_mass_flux": ("small hopper discharge", "mass flux"),
    "hopper_velocity": ("small hopper discharge", "velocity field (RMS over cells)"),
}


def _rms(errors) -> float:
    """Root mean square of a problem's errors over its cases."""
    return float(np.sqrt(np.mean(np.square(errors))))


def _timed_steps(system, n_steps: int) -> float:
    start = time.perf_counter()
    system.step(n_steps)
    return time.perf_counter() - start


# --- binary collisions ----------------------------------------------------------------------
def normal_collision_error(scene: Scene, speed: float = APPROACH_SPEED, phases: int = 8) -> dict:
    """Head-on collision of two large grains at relative speed ``speed`` (m/s), no gravity,
    no friction. Returns the relative errors of restitution and contact duration against
    :func:`kernel.theory.normal_collision`, the steps and the wall time of one collision (s).

    Where between two steps the grains first touch changes the error by a factor of a few, so
    the errors are root-mean-square over ``phases`` evenly spaced first-touch phases."""
    from kernel.system import System
    from kernel.theory import normal_collision

    scene = scene.replace(friction=0.0, wall_friction=0.0)
    d = scene.large_diameter
    dt = scene.time_step
    mbar = 0.5 * scene.large_mass
    theory = normal_collision(scene.normal_stiffness, scene.normal_damping, mbar, speed)
    e_err, t_err, walls, worst = [], [], [], 0.0
    for k in range(phases):
        gap = 0.2 * scene.small_diameter + (k / phases) * speed * dt
        t_touch = gap / speed
        n_total = int(math.ceil((t_touch + 1.2 * theory.contact_duration) / dt))

        def start():
            return System(scene, [[0.0, 0.0], [d + gap, 0.0]],
                          [[0.5 * speed, 0.0], [-0.5 * speed, 0.0]], [d, d], gravity=0.0)

        # Cost: the whole collision in one kernel call (best of three).
        walls.append(min(_timed_steps(start(), n_total) for _ in range(3)))
        # Contact duration: step by step, the separation interpolated (after the force
        # vanishes the grains fly apart freely, so the gap is linear in time: exact there).
        system = start()
        prev, t_sep = gap, math.nan
        for _ in range(n_total + 10 * int(scene.steps_per_collision)):
            system.step(1)
            p = system.position
            sep = p[1, 0] - p[0, 0] - d
            if system.time > t_touch + dt and sep > 0 >= prev:
                t_sep = system.time - dt * sep / (sep - prev)
                break
            prev = sep
        system.step(2)
        v = system.velocity
        e_err.append((v[1, 0] - v[0, 0]) / speed / theory.restitution - 1.0)
        t_err.append((t_sep - t_touch) / theory.contact_duration - 1.0)
        worst = max(worst, system.max_overlap_fraction)
    return {
        "normal_restitution": _rms(e_err),
        "normal_contact_time": _rms(t_err),
        "steps": n_total, "wall_time": float(np.mean(walls)),
        "restitution_theory": theory.restitution, "max_overlap_fraction": worst,
    }


def oblique_impact_error(scene: Scene, normal_speed: float = APPROACH_SPEED,
                         tangential_speed: float = 0.6, friction: float = 0.1,
                         phases: int = 4) -> dict:
    """A large grain hits a flat wall (one immobile particle of 10 m radius) obliquely and
    slides throughout. Returns the relative errors (RMS over ``phases`` first-touch phases) of
    the rebound spin and tangential speed against :func:`kernel.theory.sliding_impact`, with
    the restitution from the normal theory."""
    from kernel.system import System
    from kernel.theory import normal_collision, sliding_impact

    wall_d = 20.0
    scene = scene.replace(friction=friction, wall_friction=friction, wall_particle_diameter=wall_d)
    d = scene.large_diameter
    theory_n = normal_collision(scene.normal_stiffness, scene.wall_normal_damping,
                                scene.large_mass, normal_speed)
    theory = sliding_impact(normal_speed, tangential_speed, friction, theory_n.restitution,
                            0.5 * d)
    spin_err, vt_err, walls, worst = [], [], [], 0.0
    for k in range(phases):
        gap = 0.001 + (k / phases) * normal_speed * scene.time_step
        n_total = int(math.ceil((gap / normal_speed + 1.2 * theory_n.contact_duration)
                                / scene.time_step))

        def start():
            return System(scene, [[-0.002, 0.5 * d + gap]], [[tangential_speed, -normal_speed]],
                          [d], wall_position=[[0.0, -0.5 * wall_d]], gravity=0.0)

        walls.append(min(_timed_steps(start(), n_total) for _ in range(3)))
        system = start()
        system.step(n_total)
        v, spin = system.velocity[0], system.spin[0]
        spin_err.append(spin / theory["spin"] - 1.0)
        vt_err.append(v[0] / theory["tangential_speed"] - 1.0)
        worst = max(worst, system.max_overlap_fraction)
    return {
        "oblique_spin": _rms(spin_err),
        "oblique_tangential": _rms(vt_err),
        "steps": n_total, "wall_time": float(np.mean(walls)), "max_overlap_fraction": worst,
    }


# --- elastic frictionless packing -------------------------------------------------------------
def packing_start(scene: Scene, seed: int = 5, side: float = 0.08):
    """Grains of the scene's two sizes on a lattice of pitch d_l (the large ones pressed a
    little into each other by gravity once they settle) in a closed square box of wall
    particles, with random velocities of 0.2 m/s: positions [n, 2] (m), velocities [n, 2]
    (m/s), diameters [n] (m), wall particles [k, 2] (m)."""
    rng = np.random.default_rng(seed)
    d_l = scene.large_diameter
    w = scene.wall_particle_diameter
    edge = np.arange(-0.5 * side, 0.5 * side + 1e-9, w)
    walls = np.vstack([np.column_stack([edge, np.full_like(edge, y)])
                       for y in (-0.5 * side, 0.5 * side)]
                      + [np.column_stack([np.full_like(edge, x), edge])
                         for x in (-0.5 * side, 0.5 * side)])
    inner = 0.5 * side - 0.5 * w - 0.5 * d_l
    grid = np.arange(-inner, inner + 1e-9, d_l)
    pos = np.array([(a, b) for b in grid[: int(0.75 * len(grid))] for a in grid])
    vel = rng.normal(0.0, 0.2, size=pos.shape)
    diam = np.where(rng.random(len(pos)) < scene.small_fraction, scene.small_diameter, d_l)
    return pos, vel, diam, walls


def total_energy(system) -> float:
    """Kinetic (with spin) + elastic + gravitational energy of a System, J."""
    st = system.state
    m = st["mass"][system.order()]
    gravity = float(st["prm"][L.P_GRAVITY])
    return (system.kinetic_energy() + system.potential_energy()
            + float((m * gravity * system.position[:, 1]).sum()))


def energy_drift_error(scene: Scene, duration: float = 0.2, samples: int = 40) -> dict:
    """Largest |E(t) − E(0)|/K(0) of an elastic (e = 1), frictionless packing under gravity
    over ``duration`` simulated seconds, sampled ``samples`` times; wall time of the stepping
    (s)."""
    from kernel.system import System

    scene = scene.replace(restitution=1.0, wall_restitution=1.0, friction=0.0,
                          wall_friction=0.0, rim_friction=0.0)
    pos, vel, diam, walls = packing_start(scene)
    system = System(scene, pos, vel, diam, wall_position=walls, gravity=GRAVITY)
    e0 = total_energy(system)
    # Relative to the energy that can move (kinetic at the start): the gravitational energy
    # of the packing depends on where y = 0 is and must not dilute the error.
    scale = system.kinetic_energy()
    chunk = max(1, int(round(duration / samples / scene.time_step)))
    worst = 0.0
    for _ in range(samples):
        system.step(chunk)
        worst = max(worst, abs(total_energy(system) - e0) / scale)
    # Cost: the same steps in one call from the same start, best of three (the machine is
    # shared; the fastest repeat is the least disturbed).
    wall = min(_timed_steps(System(scene, pos, vel, diam, wall_position=walls, gravity=GRAVITY),
                            chunk * samples) for _ in range(3))
    return {"energy_drift": worst, "steps": chunk * samples, "wall_time": wall,
            "max_overlap_fraction": system.max_overlap_fraction, "n_grains": len(pos)}


# --- hopper discharge -------------------------------------------------------------------------
def hopper_run(scene: Scene, seed: int) -> dict:
    """One realization of the small hopper, settled afresh (no packing cache, so that the
    settling is timed). Returns mass flux (kg/s), the speed field [ny, nx] (m/s), its window
    counts, the wall time of settling plus discharge (s), status and the max overlap."""
    from kernel.realization import KernelError, Realization

    run = Realization(scene, seed, packing_cache=False)
    # Timed here: a run that fails while settling does not record its settling wall time.
    start = time.perf_counter()
    try:
        r = run.run(1.0)
    except KernelError as error:  # an unstable δ is a result of the study, not a crash
        return {"mass_flux": math.nan, "speed": None, "windows": None,
                "wall_time": time.perf_counter() - start,
                "status": f"KernelError({error.cause})", "max_overlap_fraction": math.nan,
                "n_steps": 0, "n_jams": 0}
    return {"mass_flux": r.mass_flux, "speed": r.fields["speed_mean"],
            "windows": r.fields["window_count"], "wall_time": time.perf_counter() - start,
            "status": r.status, "max_overlap_fraction": r.max_overlap_fraction,
            "n_steps": r.n_steps, "n_jams": r.n_jams}


def hopper_errors(runs: dict, reference_key) -> dict:
    """Errors of the seed-mean mass flux and speed field of every (integrator, δ) against the
    reference's, and the noise floor of each comparison.

    ``runs[(integrator, delta)]`` is a list of :func:`hopper_run` results over the same seeds.
    Mass flux: |⟨V⟩ − ⟨V⟩_ref|/⟨V⟩_ref; noise floor √(s²/n + s_ref²/n)/⟨V⟩_ref (s the
    seed-to-seed standard deviation). Velocity: RMS over the cells every run visited of
    ⟨v⟩ − ⟨v⟩_ref, over the RMS of ⟨v⟩_ref; noise floor from the per-cell seed variances
    likewise.
    """
    ref = runs[reference_key]
    ref_flux = np.array([r["mass_flux"] for r in ref])
    ref_speed = np.array([r["speed"] for r in ref])
    out = {}
    for key, all_runs in runs.items():
        group = [r for r in all_runs if r["speed"] is not None]
        statuses = sorted({r["status"] for r in all_runs})
        common = {"wall_time": float(np.mean([r["wall_time"] for r in all_runs])),
                  "statuses": statuses, "is_reference": key == reference_key}
        if len(group) < len(all_runs) or len(group) < 2:
            # A δ at which some realization failed has no error to report: the table shows
            # the failure instead.
            out[key] = {"hopper_mass_flux": math.nan, "hopper_mass_flux_noise": math.nan,
                        "hopper_velocity": math.nan, "hopper_velocity_noise": math.nan,
                        "mass_flux": math.nan, "cells": 0,
                        "max_overlap_fraction": math.nan, **common}
            continue
        flux = np.array([r["mass_flux"] for r in group])
        speed = np.array([r["speed"] for r in group])
        n, n_ref = len(flux), len(ref_flux)
        mean_ref = ref_flux.mean()
        flux_error = abs(flux.mean() - mean_ref) / mean_ref
        flux_noise = math.sqrt(flux.var(ddof=1) / n + ref_flux.var(ddof=1) / n_ref) / mean_ref
        seen = np.isfinite(speed).all(axis=0) & np.isfinite(ref_speed).all(axis=0)
        a, b = speed[:, seen], ref_speed[:, seen]
        norm = math.sqrt(np.mean(b.mean(axis=0) ** 2))
        velocity_error = math.sqrt(np.mean((a.mean(axis=0) - b.mean(axis=0)) ** 2)) / norm
        velocity_noise = math.sqrt(np.mean(a.var(axis=0, ddof=1) / n
                                           + b.var(axis=0, ddof=1) / n_ref)) / norm
        out[key] = {"hopper_mass_flux": flux_error, "hopper_mass_flux_noise": flux_noise,
                    "hopper_velocity": velocity_error, "hopper_velocity_noise": velocity_noise,
                    "mass_flux": float(flux.mean()), "cells": int(seen.sum()),
                    "max_overlap_fraction": float(max(r["max_overlap_fraction"] for r in group)),
                    **common}
    return out


# --- orders and the study ---------------------------------------------------------------------
def observed_order(deltas, errors, floor=None) -> float:
    """Slope p of log(error) against log(Δt) (error ∝ Δt^p = δ^−p), least squares over the
    points whose error is finite, above 1e-13 and above 2 × ``floor`` (the noise floor, one
    per point, or None). NaN with fewer than two such points."""
    d = np.asarray(deltas, float)
    e = np.asarray(errors, float)
    ok = np.isfinite(e) & (e > 1e-13)
    if floor is not None:
        ok &= e > 2.0 * np.asarray(floor, float)
    if ok.sum() < 2:
        return math.nan
    slope = np.polyfit(np.log(1.0 / d[ok]), np.log(e[ok]), 1)[0]
    return float(slope)


def accepted_by_scene(scene: Scene) -> bool:
    """Whether the scene's δ is within the Scene's stability limits (check_time_step on)."""
    from kernel.scene import SceneError

    try:
        scene.replace(check_time_step=True)
    except SceneError:
        return False
    return True


def run_study(deltas=DEFAULT_DELTAS, integrators=DEFAULT_INTEGRATORS, seeds=(1, 2, 3),
              hopper: dict | None = None, log=print) -> list[dict]:
    """Run every problem at every (integrator, δ); return the table rows (see :func:`main`)."""
    # The study goes beyond the Scene's stability limits on purpose (check_time_step off):
    # where they lie is one of its results. The table marks the δ a Scene would refuse.
    base = Scene(check_time_step=False)
    rows = []
    hopper_scene = Scene(**{**(HOPPER if hopper is None else hopper), "check_time_step": False})
    hopper_runs = {}
    accepted = {}
    for integrator in integrators:
        for delta in deltas:
            scene = base.replace(integrator=integrator, steps_per_collision=float(delta))
            accepted[(integrator, float(delta))] = accepted_by_scene(scene)
            t0 = time.perf_counter()
            results = [normal_collision_error(scene), oblique_impact_error(scene),
                       energy_drift_error(scene)]
            for res in results:
                for metric in PROBLEMS:
                    if metric in res:
                        rows.append({"metric": metric, "integrator": integrator,
                                     "delta": float(delta), "error": res[metric],
                                     "noise": math.nan, "wall_time": res["wall_time"],
                                     "steps": res["steps"],
                                     "max_overlap_fraction": res["max_overlap_fraction"]})
            if seeds:
                hs = hopper_scene.replace(integrator=integrator, steps_per_collision=float(delta))
                hopper_runs[(integrator, float(delta))] = [hopper_run(hs, s) for s in seeds]
            log(f"converge: {integrator} δ = {delta:g} done in {time.perf_counter() - t0:.1f} s")
    if seeds:
        ref_key = ("gear4" if "gear4" in integrators else integrators[0], float(max(deltas)))
        for (integrator, delta), h in hopper_errors(hopper_runs, ref_key).items():
            for metric in ("hopper_mass_flux", "hopper_velocity"):
                rows.append({"metric": metric, "integrator": integrator, "delta": delta,
                             "error": math.nan if h["is_reference"] else h[metric],
                             "noise": h[metric + "_noise"], "wall_time": h["wall_time"],
                             "steps": int(np.mean([r["n_steps"] for r in
                                                   hopper_runs[(integrator, delta)]])),
                             "max_overlap_fraction": h["max_overlap_fraction"],
                             "mass_flux": h["mass_flux"], "statuses": "/".join(h["statuses"]),
                             "n_steps_note": "mean over seeds",
                             "reference": h["is_reference"]})
    for r in rows:
        r["accepted"] = accepted[(r["integrator"], r["delta"])]
    for metric in PROBLEMS:
        for integrator in integrators:
            sel = [r for r in rows if r["metric"] == metric and r["integrator"] == integrator]
            if not sel:
                continue
            noise = [r["noise"] if np.isfinite(r["noise"]) else 0.0 for r in sel]
            order = observed_order([r["delta"] for r in sel], [r["error"] for r in sel], noise)
            for r in sel:
                r["order"] = order
    return rows


# --- output -----------------------------------------------------------------------------------
COLUMNS = ("metric", "integrator", "delta", "accepted", "error", "noise", "wall_time", "steps",
           "order", "max_overlap_fraction")


def write_table(rows, out: Path) -> None:
    with open(out / "table.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)
    lines = ["δ marked * is beyond the Scene's stability limits (refused unless "
             "check_time_step = false).", "",
             "| problem | quantity | integrator | δ | rel. error | noise floor | wall time (s) "
             "| order p | max overlap / d |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        problem, quantity = PROBLEMS[r["metric"]]
        quantity = quantity.replace("|", "\\|")
        err = "reference" if r.get("reference") else (
            f"{r['error']:.2e}" if np.isfinite(r["error"]) else f"failed: {r.get('statuses')}")
        if r.get("statuses") and "KernelError" in r["statuses"] and np.isfinite(r["error"]):
            err += f" ({r['statuses']})"
        noise = f"{r['noise']:.1e}" if np.isfinite(r["noise"]) else ""
        order = f"{r['order']:.2f}" if np.isfinite(r.get("order", math.nan)) else "–"
        star = "" if r.get("accepted", True) else "*"
        lines.append(f"| {problem} | {quantity} | {r['integrator']} | {r['delta']:g}{star} | "
                     f"{err} | "
                     f"{noise} | {r['wall_time']:.3g} | {order} | "
                     f"{r['max_overlap_fraction']:.2e} |")
    (out / "table.md").write_text("\n".join(lines) + "\n")


STYLE = {"gear4": dict(color="C0", marker="o", ms=9, mfc="none", mew=1.5),
         "verlet": dict(color="C3", marker="s", ms=4)}
"""Gear's open circles stay visible where both integrators give the same error."""


def plot(rows, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    metrics = [m for m in PROBLEMS if any(r["metric"] == m for r in rows)]
    for xname, filename in (("wall_time", "work_precision.png"), ("delta", "error_vs_delta.png")):
        ncol = 4 if len(metrics) > 4 else len(metrics)
        nrow = math.ceil(len(metrics) / ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.7 * nrow), squeeze=False)
        for ax, metric in zip(axes.flat, metrics):
            problem, quantity = PROBLEMS[metric]
            for integrator in STYLE:
                sel = [r for r in rows if r["metric"] == metric and r["integrator"] == integrator
                       and np.isfinite(r["error"]) and r["error"] > 0]
                if not sel:
                    continue
                x = np.array([r[xname] for r in sel])
                y = np.array([r["error"] for r in sel])
                order = sel[0].get("order", math.nan)
                label = integrator + (f" (p = {order:.1f})" if np.isfinite(order) else "")
                ax.plot(x, y, label=label, **STYLE[integrator])
                for r, xi, yi in zip(sel, x, y):
                    star = "" if r.get("accepted", True) else "*"
                    ax.annotate(f"δ={r['delta']:g}{star}", (xi, yi), textcoords="offset points",
                                xytext=(4, 3), fontsize=7, color=STYLE[integrator]["color"])
            noisy = [r for r in rows if r["metric"] == metric and np.isfinite(r["noise"])]
            if noisy:
                for integrator in STYLE:
                    sel = sorted((r for r in noisy if r["integrator"] == integrator),
                                 key=lambda r: r[xname])
                    if sel:
                        ax.fill_between([r[xname] for r in sel], 1e-6,
                                        [r["noise"] for r in sel], alpha=0.15,
                                        color=STYLE[integrator]["color"], lw=0,
                                        label=f"noise floor ({integrator})")
            failed = [r for r in rows if r["metric"] == metric and not np.isfinite(r["error"])
                      and not r.get("reference")]
            if failed:
                text = "failed (KernelError):\n" + "\n".join(
                    f"{i} δ = " + ", ".join(f"{r['delta']:g}" for r in failed
                                            if r["integrator"] == i)
                    for i in STYLE if any(r["integrator"] == i for r in failed))
                ax.text(0.03, 0.03, text, transform=ax.transAxes, fontsize=7, va="bottom",
                        bbox=dict(fc="white", ec="0.6", alpha=0.8))
            if xname == "delta":
                _order_guides(ax, rows, metric)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            if noisy:
                lo = min(min(r["noise"] for r in noisy), min(
                    [r["error"] for r in noisy if np.isfinite(r["error"]) and r["error"] > 0]
                    or [1.0]))
                ax.set_ylim(bottom=0.3 * lo)
            lo, hi = ax.get_ylim()
            if hi / lo > 10:  # a decade or more has labelled major ticks; otherwise keep minors
                ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.set_xlabel("wall time (s)" if xname == "wall_time" else "δ = τ_c/Δt")
            ax.set_ylabel("relative error")
            ax.set_title(f"{problem}:\n{quantity}", fontsize=9)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7)
        for ax in list(axes.flat)[len(metrics):]:
            ax.axis("off")
        what = "wall time per run" if xname == "wall_time" else "steps per collision"
        fig.suptitle(f"hopperflow work-precision: error against {what}"
                     "   (δ* : beyond the Scene's stability limit, run with check_time_step off)",
                     fontsize=11)
        fig.tight_layout()
        fig.savefig(out / filename, dpi=110)
        plt.close(fig)


def _order_guides(ax, rows, metric) -> None:
    """Dashed Δt¹ and Δt² guide lines through the coarsest point of the metric."""
    sel = [r for r in rows if r["metric"] == metric and np.isfinite(r["error"])
           and r["error"] > 0]
    if not sel or any(np.isfinite(r["noise"]) for r in sel):
        return
    first = min(sel, key=lambda r: r["delta"])
    d = np.array(sorted({r["delta"] for r in sel}))
    for p, style in ((1, "--"), (2, ":")):
        ax.plot(d, first["error"] * (d / first["delta"]) ** -p, style, color="0.5", lw=0.8,
                label=f"∝ Δt^{p}")


def best_per_cost(rows, tolerance: float = 0.01) -> dict:
    """For each metric: the cheapest (integrator, δ) whose error is below ``tolerance`` (and,
    for the hopper, whose error is within twice its noise floor)."""
    best = {}
    for metric in PROBLEMS:
        ok = [r for r in rows if r["metric"] == metric and (
            r.get("reference") or (np.isfinite(r["error"]) and (
                r["error"] < tolerance or (np.isfinite(r["noise"])
                                           and r["error"] < 2 * r["noise"]))))]
        if ok:
            r = min(ok, key=lambda r: r["wall_time"])
            best[metric] = {"integrator": r["integrator"], "delta": r["delta"],
                            "error": r["error"], "wall_time": r["wall_time"]}
    return best


def main(argv=None) -> int:
    """``campaign converge``: run the study and write table, figures and summary."""
    p = argparse.ArgumentParser(prog="campaign converge", description=__doc__.split("\n")[0])
    p.add_argument("--out", default="runs/converge", help="output directory (created)")
    p.add_argument("--deltas", default=",".join(f"{d:g}" for d in DEFAULT_DELTAS),
                   help="comma-separated δ = τ_c/Δt values (default %(default)s)")
    p.add_argument("--integrators", default=",".join(DEFAULT_INTEGRATORS))
    p.add_argument("--seeds", type=int, default=3,
                   help="hopper realizations per (integrator, δ), for the noise floor; 0 skips "
                        "the hopper (default %(default)s)")
    p.add_argument("--grains", type=int, default=HOPPER["n_grains"],
                   help="grains in the small hopper (default %(default)s)")
    args = p.parse_args(argv)
    try:
        deltas = tuple(float(d) for d in args.deltas.split(","))
    except ValueError:
        p.error(f"--deltas must be numbers separated by commas, got {args.deltas!r}")
    integrators = tuple(args.integrators.split(","))
    for integ in integrators:
        if integ not in DEFAULT_INTEGRATORS:
            p.error(f"--integrators: unknown {integ!r}; known: {', '.join(DEFAULT_INTEGRATORS)}")
    if args.seeds == 1:
        p.error("--seeds must be 0 (no hopper) or at least 2 (the noise floor needs two)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.time()
    rows = run_study(deltas, integrators, tuple(range(1, args.seeds + 1)),
                     hopper={**HOPPER, "n_grains": args.grains},
                     log=lambda m: print(m, file=sys.stderr, flush=True))
    write_table(rows, out)
    plot(rows, out)
    summary = {"command": " ".join(["campaign converge"] + list(argv if argv is not None
                                                                  else sys.argv[1:])),
               "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
               "elapsed_seconds": time.time() - started, "deltas": deltas,
               "integrators": integrators, "seeds": args.seeds,
               "hopper": {**HOPPER, "n_grains": args.grains},
               "cpu_count": os.cpu_count(),
               "best_below_1_percent": best_per_cost(rows),
               "orders": {f"{m}/{i}": next((r["order"] for r in rows if r["metric"] == m
                                            and r["integrator"] == i), None)
                          for m in PROBLEMS for i in integrators}}
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    print((out / "table.md").read_text())
    print(f"converge: wrote {out}/table.csv, table.md, work_precision.png, error_vs_delta.png, "
          f"summary.json in {summary['elapsed_seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
