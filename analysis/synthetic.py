"""Synthetic campaign datasets with known truth, following docs/dataset.md exactly.

The estimators in :mod:`analysis` are developed and tested against these. A synthetic
realization is not a simulation; it draws what the kernel would record from simple laws whose
parameters are then known:

- **flux**: the 2D Beverloo law V = C ρ_b √g (D − k d)^{3/2} (ρ_b areal bulk density, d the
  realization's mean diameter), with k depending on the wall angle, times (1 + ε),
  ε ~ N(0, ``flux_noise``²) per realization; grains leave at the constant rate V/m̄;
- **jams**: probability per discharged grain p(D) = exp(α − a x) (``jam_law="exponential"``)
  or exp(α − b x²) (``"gaussian"``) with x = D/d̄, d̄ the nominal mean diameter; at a grid
  point the jams form a Poisson process in *flowing* time with rate λ = p(D)·V_nom/m̄, so
  survival times are exactly exponential with mean τ = 1/λ, and the last flowing interval of
  each realization (ended by emptying) is right-censored. ``hazard_slope`` s ≠ 0 makes the
  rate depend on the grains remaining N, λ(N) = λ (1 + s (N/N₀ − ½)), to test the
  constant-rate test's power;
- each jam lasts the detection delay t_check plus its shakes (geometric, mean 1.25), each of
  duration ``shake_period``;
- some tasks can be ``failed`` or ``pending``; optional coarse-grained fields are smooth
  analytic maps over the hopper.

The truth is stored as JSON in the global attribute ``synthetic_truth`` (see :func:`truth`).
"""

from __future__ import annotations

import itertools
import json
import math
from typing import Mapping, Sequence

import numpy as np
import xarray as xr

from campaign import schema

TIME_STEP = 1.6e-5
"""Δt of the synthetic runs (τ_c/δ of the default scene), s."""

DEFAULT_SCENE = {
    "hopper_width": 0.43,
    "small_diameter": 0.00602,
    "large_diameter": 0.00770,
    "small_fraction": 0.62,
    "thickness": 0.0032,
    "density": 1000.0,
    "restitution": 0.5,
    "friction": 0.8,
    "shake_period": 0.04,
    "sample_interval": 0.05,
}


def default_k(wall_angle: float) -> float:
    """Synthetic Beverloo k(θ) = 1.6 − 0.008 θ/° (an arbitrary smooth truth)."""
    return 1.6 - 0.008 * float(wall_angle)


def make_campaign(
    outlet_widths: Sequence[float] = (0.030, 0.035, 0.040, 0.045),
    wall_angles: Sequence[float] = (30.0, 60.0),
    n_realizations: int = 6,
    *,
    n_grains: int = 2000,
    extra_axes: Mapping[str, Sequence[float]] | None = None,
    joint_axes: Mapping[str, Sequence] | None = None,
    jam_law: str = "exponential",
    jam_intercept: float = 2.7,
    jam_coefficient: float = 1.8,
    jam_critical: float = 8.0,
    hazard_slope: float = 0.0,
    beverloo_C: float = 0.6,
    beverloo_k=default_k,
    flux_noise: float = 0.03,
    packing_fraction: float = 0.82,
    n_failed: int = 0,
    n_pending: int = 0,
    fields: bool = False,
    field_cells: tuple[int, int] = (10, 16),
    max_time: float = 200.0,
    seed: int = 0,
) -> xr.Dataset:
    """Build a synthetic campaign dataset (docs/dataset.md) with known truth.

    Parameters
    ----------
    outlet_widths : sequence of float
        Outlet widths D of the grid, m.
    wall_angles : sequence of float
        Wall angles θ of the grid, degrees.
    n_realizations : int
        Realizations per grid point.
    n_grains : int
        Grains per realization N₀.
    extra_axes : mapping, optional
        Further grid axes, e.g. ``{"restitution": [0.3, 0.5]}``; they do not change the truth.
    joint_axes : mapping, optional
        Parameters that change together, as with one ``[[grid]]`` table per wall model:
        ``{"wall_friction": [0.8, 0.2], "wall_particle_spacing": [1.0, 0.5]}`` is one axis of
        two points (the i-th values go together); they do not change the truth.
    jam_law : {"exponential", "gaussian", "critical"}
        p(D) = exp(α − a D/d̄) or exp(α − b (D/d̄)²), per discharged grain; "critical":
        p = exp(α) (x_c − D/d̄)^γ below x_c = ``jam_critical``, 0 above (a divergence of the
        mean number of grains between jams at D_c = x_c d̄).
    jam_intercept, jam_coefficient : float
        α and a (or b, or γ).
    jam_critical : float
        x_c of the "critical" law, in mean diameters.
    hazard_slope : float
        s in λ(N) = λ (1 + s (N/N₀ − ½)); 0 gives a constant jam rate. |s| < 2.
    beverloo_C : float
        Beverloo constant C (dimensionless).
    beverloo_k : callable or mapping
        k as a function of θ (degrees), or a mapping θ → k.
    flux_noise : float
        Relative standard deviation of a realization's flux about the Beverloo law.
    packing_fraction : float
        Mean area fraction φ of the settled packing; ρ_b = ρ h φ.
    n_failed, n_pending : int
        Tasks (chosen at random) reported as ``failed`` or ``pending``.
    fields : bool
        Add coarse-grained fields for the finished tasks.
    field_cells : (int, int)
        (ny, nx) cells of the fields.
    max_time : float
        A realization whose run would exceed this simulated time ends as ``time_limit``, s.
    seed : int
        Seed of the random generator.

    Returns
    -------
    xarray.Dataset
        A campaign dataset; ``truth(ds)`` gives the parameters it was drawn from.
    """
    if jam_law not in ("exponential", "gaussian", "critical"):
        raise ValueError(f"jam_law must be 'exponential', 'gaussian' or 'critical', got "
                         f"{jam_law!r}")
    if abs(hazard_slope) >= 2:
        raise ValueError(f"hazard_slope must be in (-2, 2), got {hazard_slope!r}")
    # Here, not at the top: importing analysis loads no kernel.
    from kernel.scene import GRAVITY, Scene

    rng = np.random.default_rng(seed)
    scene = dict(DEFAULT_SCENE, n_grains=n_grains, max_time=max_time)
    k_of = beverloo_k if callable(beverloo_k) else (lambda th: float(beverloo_k[th]))

    d_s, d_l, f_s = scene["small_diameter"], scene["large_diameter"], scene["small_fraction"]
    # The grains are the kernel's: their masses and the jam-detection delay come from Scene.
    grains = Scene(**{k: scene[k] for k in ("small_diameter", "large_diameter",
                                             "small_fraction", "thickness", "density")})
    d_nominal = f_s * d_s + (1 - f_s) * d_l
    mass_s, mass_l = grains.small_mass, grains.large_mass
    m_grain = f_s * mass_s + (1 - f_s) * mass_l
    rho_b_nominal = scene["density"] * scene["thickness"] * packing_fraction
    check_time = grains.check_time

    axes = {"outlet_width": list(outlet_widths), "wall_angle": list(wall_angles)}
    for name, values in (extra_axes or {}).items():
        axes[name] = list(values)
        scene.pop(name, None)
    factors = [[(v,) for v in values] for values in axes.values()]
    joint = {name: list(values) for name, values in (joint_axes or {}).items()}
    if joint:
        lengths = {len(v) for v in joint.values()}
        if len(lengths) != 1:
            raise ValueError(f"joint_axes must all have the same number of values, got "
                             f"{ {n: len(v) for n, v in joint.items()} }")
        clash = set(joint) & set(axes)
        if clash:
            raise ValueError(f"joint_axes {sorted(clash)} are also separate axes")
        factors.append(list(zip(*joint.values())))
        for name, values in joint.items():
            axes[name] = values
            scene.pop(name, None)
    combos = [sum(parts, ()) for parts in itertools.product(*factors)]
    n_points = len(combos)
    n_tasks = n_points * n_realizations

    def jam_probability(D):
        x = D / d_nominal
        if jam_law == "critical":
            return math.exp(jam_intercept) * max(jam_critical - x, 0.0) ** jam_coefficient
        power = 1 if jam_law == "exponential" else 2
        return math.exp(jam_intercept - jam_coefficient * x**power)

    def beverloo(D, theta, rho_b, d):
        gap = max(D - k_of(theta) * d, 0.0)
        return beverloo_C * rho_b * math.sqrt(GRAVITY) * gap**1.5

    status_of = np.array(["empty"] * n_tasks, dtype=object)
    bad = rng.choice(n_tasks, size=n_failed + n_pending, replace=False)
    status_of[bad[:n_failed]] = "failed"
    status_of[bad[n_failed:]] = "pending"

    per_task = {k: [] for k in (
        "status", "error", "n_grains", "empty_time", "end_time", "shaking_time", "n_jams",
        "final_flow_time", "mass_flux", "bulk_density", "packing_fraction", "mean_diameter",
        "grain_mass", "wall_time", "settle_wall_time", "packing_settle_wall_time",
        "settle_time", "settle_grain_steps", "packing_from_cache", "grain_steps_per_second",
        "max_overlap_fraction", "n_steps", "rank", "grains_exited", "task_id",
        "final_flow_censored", "grain_steps", "time_step", "hertz_collision_time")}
    coords = {name: [] for name in axes}
    coords.update(realization=[], seed=[], point=[])
    jam_rows, shake_rows, trajectories = [], [], []
    truth_points = []

    for p, combo in enumerate(combos):
        params = dict(zip(axes, combo))
        D, theta = params["outlet_width"], params["wall_angle"]
        flux_nominal = beverloo(D, theta, rho_b_nominal, d_nominal)
        rate_nominal = flux_nominal / m_grain               # grains per second
        hazard = jam_probability(D) * rate_nominal          # jams per flowing second
        truth_points.append({
            **params, "point": p, "mean_survival_time": 1.0 / hazard if hazard > 0 else math.inf,
            "jam_probability": jam_probability(D), "mass_flux": flux_nominal,
            "beverloo_k": k_of(theta)})
        for r in range(n_realizations):
            t = p * n_realizations + r
            for name, value in params.items():
                coords[name].append(value)
            coords["realization"].append(r)
            coords["seed"].append(int(rng.integers(0, 2**62)))
            coords["point"].append(p)
            status = status_of[t]
            n_large = rng.binomial(n_grains, 1 - f_s)
            d_mean = (n_large * d_l + (n_grains - n_large) * d_s) / n_grains
            phi = packing_fraction * (1 + 0.005 * rng.standard_normal())
            rho_b = scene["density"] * scene["thickness"] * phi
            total_mass = n_large * mass_l + (n_grains - n_large) * mass_s
            per_task["task_id"].append(f"p{p:04d}-r{r:04d}-{coords['seed'][-1] % 16**8:08x}")
            if status != "empty":
                _append_unfinished(per_task, status, n_grains, r)
                trajectories.append(None)
                continue
            flux = beverloo(D, theta, rho_b, d_mean) * (1 + flux_noise * rng.standard_normal())
            rate = flux / (total_mass / n_grains)
            flow_needed = n_grains / rate                   # flowing time to empty
            survival, remaining = _draw_jams(rng, hazard, hazard_slope, flow_needed, n_grains)
            ended = "empty"
            flowing_total = flow_needed
            shakes = rng.geometric(0.8, size=survival.size)
            durations = check_time + shakes * scene["shake_period"]
            end_time = flow_needed + durations.sum()
            if end_time > max_time:
                # Keep the jams that began before max_time; the run stops flowing there.
                starts = np.cumsum(survival) + np.concatenate([[0.0], np.cumsum(durations)[:-1]])
                keep = starts + durations <= max_time
                keep = np.cumprod(keep).astype(bool)
                survival, remaining = survival[keep], remaining[keep]
                shakes, durations = shakes[keep], durations[keep]
                flowing_total = max_time - durations.sum()
                end_time = max_time
                ended = "time_limit"
            final_flow = flowing_total - survival.sum()
            jam_time = np.cumsum(survival) + np.concatenate([[0.0], np.cumsum(durations)[:-1]])
            for j in range(survival.size):
                jam_rows.append((t, jam_time[j], jam_time[j] + check_time, survival[j],
                                 shakes[j], remaining[j]))
                for s in range(shakes[j]):
                    shake_rows.append((t, jam_time[j] + check_time + s * scene["shake_period"]))
            exited = n_grains if ended == "empty" else int(min(n_grains, rate * flowing_total))
            trajectories.append((jam_time, durations, rate, end_time))
            n_steps = int(end_time / TIME_STEP)
            speed = 2.0e6 * (1 + 0.05 * rng.standard_normal())
            row = {
                "status": ended, "error": "", "n_grains": n_grains,
                "empty_time": flow_needed if ended == "empty" else math.nan,
                "end_time": end_time, "shaking_time": float(shakes.sum() * scene["shake_period"]),
                "n_jams": int(survival.size), "final_flow_time": float(final_flow),
                "mass_flux": flux, "bulk_density": rho_b, "packing_fraction": phi,
                "mean_diameter": d_mean, "grain_mass": total_mass,
                "wall_time": n_steps * 0.6 * n_grains / speed,
                "settle_wall_time": (settle_wall := float(rng.choice([0.0, 30.0]))),
                "packing_settle_wall_time": 30.0, "settle_time": 1.2,
                "settle_grain_steps": int(1.2 / TIME_STEP * n_grains),
                "packing_from_cache": int(settle_wall == 0.0),
                "grain_steps_per_second": speed, "max_overlap_fraction": 0.02,
                "n_steps": n_steps, "rank": 1 + r % 2, "grains_exited": exited,
                "final_flow_censored": int(final_flow > 0),
                "grain_steps": int(n_steps * 0.6 * n_grains), "time_step": TIME_STEP,
                "hertz_collision_time": 8.0e-4,
            }
            for key, value in row.items():
                per_task[key].append(value)

    ds = _assemble(per_task, coords, axes, jam_rows, shake_rows, trajectories, scene,
                   n_grains, fields, field_cells, _provenance(scene, axes, seed))
    ds.attrs["synthetic_truth"] = json.dumps({
        "jam_law": jam_law, "jam_intercept": jam_intercept, "jam_coefficient": jam_coefficient,
        "jam_critical": jam_critical,
        "jam_diameter": d_nominal, "hazard_slope": hazard_slope, "beverloo_C": beverloo_C,
        "flux_noise": flux_noise, "points": truth_points,
    })
    return ds


def truth(ds: xr.Dataset) -> dict:
    """The parameters a synthetic dataset was drawn from (attribute ``synthetic_truth``)."""
    return json.loads(ds.attrs["synthetic_truth"])


def _draw_jams(rng, hazard, slope, flow_needed, n_grains):
    """Survival times of one realization: a Poisson process in flowing time on [0, flow_needed).

    With a slope the rate is λ (1 + s (N/N₀ − ½)) with N = N₀ (1 − t/flow_needed), drawn by
    thinning a process of rate λ (1 + |s|/2).
    """
    if hazard <= 0:
        return np.zeros(0), np.zeros(0, dtype=int)
    bound = hazard * (1 + abs(slope) / 2)
    times, t = [], 0.0
    while True:
        t += rng.exponential(1 / bound)
        if t >= flow_needed:
            break
        left = 1 - t / flow_needed
        if rng.random() * bound <= hazard * (1 + slope * (left - 0.5)):
            times.append(t)
    times = np.array(times)
    survival = np.diff(np.concatenate([[0.0], times]))
    remaining = np.round(n_grains * (1 - times / flow_needed)).astype(int)
    return survival, remaining


def _append_unfinished(per_task, status, n_grains, r):
    nan = math.nan
    row = {
        "status": status,
        "error": "KernelError: overlap exceeded overlap_limit (synthetic failure)"
        if status == "failed" else "",
        "n_grains": n_grains, "empty_time": nan, "end_time": nan, "shaking_time": nan,
        "n_jams": nan, "final_flow_time": nan, "mass_flux": nan, "bulk_density": nan,
        "packing_fraction": nan, "mean_diameter": nan, "grain_mass": nan,
        "wall_time": 12.0 if status == "failed" else nan, "settle_wall_time": nan,
        "packing_settle_wall_time": nan, "settle_time": nan, "settle_grain_steps": nan,
        "packing_from_cache": nan,
        "grain_steps_per_second": nan, "max_overlap_fraction": nan, "n_steps": nan,
        "rank": 1 + r % 2 if status == "failed" else nan, "grains_exited": nan,
        "final_flow_censored": nan, "grain_steps": nan, "time_step": nan,
        "hertz_collision_time": nan,
    }
    for key, value in row.items():
        per_task[key].append(value)


def _assemble(per_task, coords, axes, jam_rows, shake_rows, trajectories, scene, n_grains,
              fields, field_cells, provenance):
    """The dataset through :func:`campaign.schema.assemble`, as the campaign's gather builds
    it."""
    n_tasks = len(per_task["status"])
    task = {name: per_task[name] for name in per_task}
    for name in ("realization", "seed", "point"):
        task[name] = np.array(coords[name], dtype=np.int64)
    task["stop_reason"] = np.full(n_tasks, "fixed_design", dtype=object)  # a fixed design
    jams = np.array(jam_rows, dtype=float).reshape(-1, 6)
    jam = {"jam_task": jams[:, 0].astype(np.int64), "jam_time": jams[:, 1],
           "detection_time": jams[:, 2], "survival_time": jams[:, 3],
           "shakes": jams[:, 4].astype(np.int64),
           "jam_grains_remaining": jams[:, 5].astype(np.int64)}
    # Discharges: the grains gone are the ones discharged.
    owner_grains = np.asarray(per_task["n_grains"], dtype=float)[jam["jam_task"]]
    jam["jam_grains_discharged"] = (owner_grains - jams[:, 5]).astype(np.int64)
    # No grain is simulated, so no arch: the statistics are missing, as for a task file that
    # stored no snapshot.
    for name in ("arch_size", "arch_span_x", "arch_span_y", "arch_rim_feet"):
        jam[name] = np.full(len(jams), np.nan)
    shakes = np.array(shake_rows, dtype=float).reshape(-1, 2)
    shake = {"shake_task": shakes[:, 0].astype(np.int64), "shake_start": shakes[:, 1]}
    # Counted between shakes as the gather counts them, task by task.
    shake["shake_interval"] = np.zeros(shake["shake_start"].size)
    shake["shake_repeat"] = np.zeros(shake["shake_start"].size, dtype=np.int64)
    jam_task = jam["jam_task"]
    for k in np.unique(shake["shake_task"]):
        mine = shake["shake_task"] == k
        interval, repeat = schema.shake_intervals(shake["shake_start"][mine],
                                           jam["shakes"][jam_task == k], scene["shake_period"])
        shake["shake_interval"][mine] = interval
        shake["shake_repeat"][mine] = repeat

    # N(t) sampled as the kernel samples it (every sample_interval up to the end of the run),
    # on the gather's common axis; carried forward past a task's end, missing for unfinished.
    dt = scene["sample_interval"]
    ends = [tr[3] for tr in trajectories if tr is not None]
    latest = math.floor(max(ends) / dt + 1e-9) * dt if ends else -1.0
    sample_time = schema.sample_times(dt, latest)
    remaining = np.full((n_tasks, sample_time.size), np.nan)
    for k, tr in enumerate(trajectories):
        if tr is None:
            continue
        jam_time, durations, rate, end_time = tr
        t = np.minimum(sample_time, end_time)
        jammed = np.zeros_like(t)
        for start, length in zip(jam_time, durations):
            jammed += np.clip(t - start, 0.0, length)
        remaining[k] = np.clip(np.round(n_grains - rate * (t - jammed)), 0, n_grains)
        if per_task["status"][k] == "empty":
            remaining[k, sample_time >= end_time] = 0

    field_inputs = (_fields(per_task, coords, scene, field_cells) if fields else None)
    return schema.assemble(task, jam, shake, sample_time, remaining,
                           scene={name: coords[name] for name in axes}, attrs=provenance,
                           fields=field_inputs,
                           scene_parameters=[n for n, v in axes.items() if len(v) > 1])


def _fields(per_task, coords, scene, field_cells):
    """Smooth analytic fields: flow converging on the outlet, pressure growing with depth."""
    ny, nx = field_cells
    width = scene["hopper_width"]
    height = 0.5 * width
    x_edges = np.arange(nx + 1) / nx * width - width / 2
    y_edges = np.arange(ny + 1) / ny * height
    x, y = 0.5 * (x_edges[1:] + x_edges[:-1]), 0.5 * (y_edges[1:] + y_edges[:-1])
    X, Y = np.meshgrid(x, y)
    status = np.asarray(per_task["status"], dtype=object)
    n_tasks = status.size
    out = {"x_edges": x_edges, "y_edges": y_edges,
           "field_windows": np.zeros((n_tasks, ny, nx), dtype=np.int64)}
    for q in schema.FIELD_QUANTITIES:
        out[f"{q}_mean"] = np.full((n_tasks, ny, nx), np.nan)
        out[f"{q}_std"] = np.full((n_tasks, ny, nx), np.nan)
    for k in np.flatnonzero(np.isin(status, schema.FINISHED_STATUSES)):
        D = float(coords["outlet_width"][k])
        theta = math.radians(float(coords["wall_angle"][k]))
        inside = Y >= (np.abs(X) - D / 2) * math.tan(theta) - 1e-12
        r = np.hypot(X, Y) + D / 2
        speed = 0.3 * (D / r) ** 1.0
        out["speed_mean"][k] = np.where(inside, speed, np.nan)
        out["vx_mean"][k] = np.where(inside, -speed * X / r, np.nan)
        out["vy_mean"][k] = np.where(inside, -speed * Y / r, np.nan)
        out["pressure_mean"][k] = np.where(inside, 2.0 + 40.0 * (height - Y) / height, np.nan)
        for q in schema.FIELD_QUANTITIES:
            out[f"{q}_std"][k] = 0.3 * np.abs(out[f"{q}_mean"][k]) + 0.01
        out["field_windows"][k] = np.where(inside, int(per_task["end_time"][k] / 0.01), 0)
    return out


def _provenance(scene, axes, seed):
    """The provenance attributes of docs/dataset.md, saying the dataset is synthetic."""
    command = "analysis.synthetic.make_campaign"
    session = {"host": "synthetic", "command_line": command, "ranks": 0,
               "started": "2026-01-01T00:00:00Z", "finished": "2026-01-01T01:00:00Z"}
    return {
        "title": "hopperflow synthetic campaign",
        "source": "analysis.synthetic: draws from known laws (Beverloo flux, Poisson jams), "
                  "not a simulation",
        "history": f"{session['started']}: {command}",
        "campaign_name": "synthetic", "hopperflow_version": "synthetic", "git_commit": "",
        "numba_version": "", "numpy_version": np.__version__, "mpi4py_version": "",
        "mpi_library": "", "host": "synthetic", "command_line": command, "ranks": 0,
        "grid_file": "", "grid_sha256": "", "root_seed": np.int64(seed),
        "started": session["started"], "finished": session["finished"],
        "gathered": session["finished"], "sessions": json.dumps([session]),
        "scene_defaults": json.dumps(scene, sort_keys=True),
        "grid_axes": json.dumps(list(axes)),
        "varying_parameters": json.dumps([n for n, v in axes.items() if len(v) > 1]),
    }
