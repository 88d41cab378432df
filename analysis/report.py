"""The campaign report: ``<output>/report/`` with figures, tables, fit parameters and a page.

``campaign report <output>`` calls :func:`write_report`; ``python -m analysis.report <output>``
does the same. The report reads ``<output>/campaign.nc`` and writes

- figures as PNG and PDF (a picture of the packing just after opening per wall angle,
  survival curves, mean survival, jam probability, jam rate against time and grains
  remaining, flux with the Beverloo fit, k(θ), N(t) per outlet width, error against
  core-hours, coarse-grained fields of two wall angles on shared scales when recorded);
- tables as CSV and Markdown: per realization, per grid point, and by grid axis, like the
  tables of Kondic (2014);
- ``fits.json``: every fitted parameter with its uncertainty (NaN written as null, infinite
  bounds as the strings "inf"/"-inf");
- ``index.html``: all of it, with a short text saying what the data do and do not support.

It works on a partly finished campaign: failed and pending tasks are counted and listed, and
every estimator uses the finished realizations only.

It works on any grid, not only (D, θ): parameters that change together over the grid (one
``[[grid]]`` table per wall model, say) are one axis (:func:`analysis.data.grid_axes`);
figures put whatever varies on the x-axis, as categories when it is not one number; tables by
axis are one per independent axis combination; a table of results by material and wall
parameters appears when those vary.

References
----------
L. Kondic, "Simulations of two dimensional hopper flow", Granular Matter 16, 235 (2014).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import uuid
from pathlib import Path

import numpy as np
import xarray as xr

from campaign.store import Store

from . import (arches, convergence, data, fields, figures, flux, jamprob, jamrate, survival,
               tables)
from .page import Page, json_value
from .report_options import add_report_options, report_options
from .report_text import (ARCH_METHOD, CONVERGENCE_METHOD, FLUX_METHOD, JAMPROB_METHOD,
                          RATE_METHOD, SURVIVAL_METHOD, allocation_text, convergence_text, flux_text,
                          jamprob_text, rate_text, shake_effect_text, status_text, survival_text,
                          target_text)

REPORT_DIR = "report"

DEFAULT_TARGET = 0.05
"""The realization plan's target relative error when the dataset states none."""


def write_report(output_dir, *, confidence: float = 0.95, target: float | None = None,
                 n_resamples: int = 499, seed: int = 0, max_field_maps: int = 4,
                 snapshots: bool = True, packing_cache=None) -> Path:
    """Write the report of the campaign in ``output_dir`` and return the report directory.

    Parameters
    ----------
    output_dir : str or Path
        Campaign output directory holding ``campaign.nc``.
    confidence : float
        Level of every interval and the significance 1 − confidence of every test.
    target : float, optional
        Relative standard error the realization plan aims at (default: an adaptive
        campaign's own, attribute ``target_relative_error``, else 0.05).
    n_resamples : int
        Bootstrap resamples of the survival goodness of fit.
    seed : int
        Seed of the bootstrap resampling, so that a report is reproducible.
    max_field_maps : int
        Points whose fields are drawn at most, in pairs side by side (two wall angles at the
        smallest and the largest outlet); the averaged fields of every point go to
        ``fields.nc`` regardless.
    snapshots : bool
        Draw the packing just after opening of one realization per wall angle (settled
        again when it is not in the packing cache: seconds for a few hundred grains, minutes
        for thousands).
    packing_cache : path, optional
        Where the campaign cached its packings (default: the kernel's default cache).

    Returns
    -------
    pathlib.Path
        ``<output_dir>/report``.
    """
    output_dir = Path(output_dir)
    ds = data.open_campaign(output_dir)
    final = output_dir / REPORT_DIR
    # Build next to the old report and swap at the end: a reader never sees a half-written
    # report, and figures of points that are gone do not linger from an earlier run.
    # mkdir (not mkdtemp, which is private to the user) so the report gets the umask's mode.
    staging = output_dir / f".report-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    staging.mkdir()
    try:
        build_report(ds, staging, confidence=confidence, target=target,
                     n_resamples=n_resamples, seed=seed, max_field_maps=max_field_maps,
                     snapshots=snapshots, packing_cache=packing_cache,
                     tasks_dir=Store(output_dir).tasks_dir)
        if final.exists():
            old = final.with_name(f".report-old-{os.getpid()}")
            final.rename(old)
            staging.rename(final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            staging.rename(final)
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
    return final


def build_report(ds: xr.Dataset, report_dir, *, confidence: float = 0.95,
                 target: float | None = None, n_resamples: int = 499, seed: int = 0,
                 max_field_maps: int = 4, snapshots: bool = True, packing_cache=None,
                 tasks_dir=None) -> Path:
    """Write the report of an in-memory campaign dataset into ``report_dir``; ``tasks_dir``
    (the campaign's task files) is where the arch gallery reads the jams' snapshots."""
    if target is None:
        target = float(ds.attrs.get("target_relative_error", DEFAULT_TARGET))
    report_dir = Path(report_dir)
    report_dir.mkdir(parents=True, exist_ok=True)
    page = Page(ds)
    pts = data.points(ds)
    counts = data.status_counts(ds)
    n_finished = int(data.finished_mask(ds).values.sum())
    fits: dict = {"campaign": _campaign_info(ds, counts), "confidence": confidence}

    page.section("Campaign", status_text(ds, counts, pts))
    page.summary_here()
    page.table(report_dir, "tasks_per_point",
               tables.flat(pts, ["n_tasks", "n_finished"]), "Realizations per grid point")
    if n_finished == 0:
        page.add_summary("No realization has finished yet: there is nothing to analyse.")
        return page.write(report_dir, fits)
    axes, _ = data.grid_axes(pts)
    results: dict[str, xr.Dataset] = {}

    # --- pictures of the packing -----------------------------------------------------------
    if snapshots:
        with page.guard(report_dir, "snapshots"):
            _snapshots(ds, pts, page, report_dir, packing_cache)

    # --- survival -----------------------------------------------------------------------
    with page.guard(report_dir, "survival times"):
        surv = survival.fit(ds, confidence=confidence, n_resamples=n_resamples, seed=seed)
        fits["survival"] = _records(surv)
        page.add_summary(survival_text(surv, confidence))
        page.section("Survival times", SURVIVAL_METHOD)
        page.table(report_dir, "survival", tables.flat(surv, [
            "n_realizations", "n_jams", "jams_per_realization", "mean_survival_algebraic",
            "mean_survival_algebraic_se", "mean_survival", "mean_survival_low",
            "mean_survival_high", "gof_pvalue", "weibull_shape", "weibull_shape_low",
            "weibull_shape_high", "weibull_pvalue",
            "r2_log_survival", "dispersion_pvalue", "verdict"]),
            "Survival statistics per grid point (times in s; dispersion_pvalue: common jam rate "
            "across realizations)")
        page.table(report_dir, "survival_conventions", tables.flat(surv, [
            "n_realizations", "n_jams", "jams_per_realization", "n_shakes",
            "shakes_per_realization", "mean_survival_algebraic", "mean_survival_with_final",
            "mean_survival_shakes", "mean_survival_shakes_with_final"]),
            "The counting conventions side by side (times in s). A paper's \"time between two "
            "consecutive jams/shakes\" may count each repeated shake of one jam as an event of "
            "its own (\"shakes\") or not (\"jams\"), and may or may not count the last "
            "interval, to the end of the run (\"with final\"); between shakes, each interval "
            "also holds the monitor's detection lag (up to t_check). A comparison with "
            "published numbers should say which column it uses.")
        results["survival"] = surv
        for suffix, frame, caption in tables.by_axes(surv, [
                ("mean_survival", None, "ML mean survival time τ̂ (s), censored exponential"),
                ("mean_survival_algebraic", "mean_survival_algebraic_se",
                 "algebraic mean survival time (s), as in Kondic (2014)"),
                ("n_jams", None, "number of jams (all finished realizations)"),
                ("jams_per_realization", None, "jams per realization")], axes):
            if suffix.startswith("by_"):            # one axis: one table of every result
                suffix, caption = f"survival_{suffix}", f"Survival statistics {caption}"
            page.table(report_dir, suffix, frame, caption, index=True)
        page.table(report_dir, "realizations", tables.per_realization(ds),
                   "Per realization, as in Kondic (2014), Table 1: jams, survival times (the "
                   "flowing intervals that ended in a jam), the final flowing interval "
                   "(right-censored), shaking time and time to empty (s)")
        page.figure(report_dir, "mean_survival", figures.mean_survival(surv),
                    "Mean survival time by grid point. The algebraic mean drops the censored "
                    "final intervals and is biased low where realizations see few jams.")
        km_cache: dict[int, xr.Dataset] = {}

        def km_of(point):
            if point not in km_cache:
                km_cache[point] = survival.kaplan_meier(ds, point, confidence)
            return km_cache[point]

        for c, members in enumerate(data.group_points(pts)):
            if np.nansum(surv["n_jams"].values[members]) == 0:
                continue
            page.figure(report_dir, f"survival_curve{c}",
                        figures.survival_curves(ds, surv, members, km_of),
                        "Survival functions (log scale): a straight line is an exponential law.")

    # --- jam rate against time and grains --------------------------------------------------
    with page.guard(report_dir, "jam rate"):
        page.section("Jam rate against elapsed time and grains remaining", RATE_METHOD)
        rate_texts = []
        fits["jam_rate"] = {}
        for axis in ("time", "grains"):
            rate = jamrate.fit(ds, axis, confidence=confidence)
            fits["jam_rate"][axis] = _records(rate.drop_dims("bin"))
            rate_texts.append(rate_text(rate, axis, confidence))
            page.table(report_dir, f"jam_rate_{axis}", tables.flat(rate, [
                "constant_rate", "pvalue_any", "trend", "trend_se", "pvalue_trend", "verdict"]),
                "Constant-rate tests against "
                f"{'elapsed time' if axis == 'time' else 'grains remaining'}"
                f" (trend: d ln(rate)/d{'t, s⁻¹' if axis == 'time' else 'N'})")
            page.figure(report_dir, f"jam_rate_{axis}", figures.jam_rate(rate),
                        "Jams per second of flow in bins of equal flowing time.")
        effect = jamrate.shake_effect(ds, confidence)
        fits["jam_rate"]["shake_effect"] = _records(effect)
        rate_texts.append(shake_effect_text(effect))
        page.table(report_dir, "jam_rate_shakes", tables.flat(effect, [
            "jams_before", "exposure_before", "rate_before", "jams_after", "exposure_after",
            "rate_after", "rate_ratio", "rate_ratio_low", "rate_ratio_high", "pvalue"]),
            "Jams per second of flow before each realization's first jam and after its shakes "
            "(ratio after/before, exact conditional interval and test of equal rates)")
        page.add_summary(" ".join(rate_texts))

    # --- jam probability ---------------------------------------------------------------------
    with page.guard(report_dir, "jam probability"):
        prob_points = jamprob.per_point(ds, confidence)
        prob_fit = jamprob.fit(ds, confidence)
        results["jam_probability"] = prob_points
        fits["jam_probability"] = {"points": _records(prob_points),
                                   "curves": _records_2d(prob_fit),
                                   "diameter": prob_fit.attrs["diameter"]}
        page.add_summary(jamprob_text(prob_points, prob_fit))
        page.section("Jam probability against outlet width", JAMPROB_METHOD)
        page.table(report_dir, "jam_probability", tables.flat(prob_points, [
            "n_realizations", "n_jams", "grains_discharged", "jam_probability",
            "jam_probability_low", "jam_probability_high", "jams_per_hopper"]),
            "Jam probability per grain discharged (exact "
            f"{100 * prob_points.attrs['confidence']:g} % bounds)")
        page.table(report_dir, "jam_probability_fits", _jamprob_frame(prob_fit),
                   "Poisson GLM fits, x = D/d: exponential p = exp(α − a x), gaussian "
                   "p = exp(α − b x²); D* where one jam per hopper-full is expected")
        critical = jamprob.critical_fit(ds, confidence, prob_fit)
        fits["jam_probability"]["critical"] = _records(critical, dim="curve")
        page.table(report_dir, "jam_probability_critical", _curve_frame(critical, [
            "critical_width", "critical_width_low", "critical_width_high", "exponent",
            "log_amplitude", "delta_aic_smooth", "verdict"]),
            "A critical outlet width? p = A (D_c − D)^γ (the mean grains between jams diverge at "
            "D_c), D_c profiled (m; interval from the profile likelihood), ΔAIC against the "
            "better smooth law (< 0 favours a finite D_c)")
        page.figure(report_dir, "jam_probability", figures.jam_probability(prob_points, prob_fit,
                                                                           critical),
                    "Jams per grain discharged; triangles are upper bounds at points without jams.")

    # --- arches ---------------------------------------------------------------------------
    if arches.has_arches(ds):
        with page.guard(report_dir, "arches"):
            _arches(ds, page, report_dir, tasks_dir, fits)

    # --- flux -----------------------------------------------------------------------------
    with page.guard(report_dir, "mass flux"):
        flux_points = flux.per_point(ds, confidence)
        flux_fit = flux.fit(ds, flux_points, confidence)
        results["mass_flux"] = flux_points
        fits["mass_flux"] = {"points": _records(flux_points), "beverloo": _records(
            flux_fit.drop_vars("curve_points"), dim="curve"), "rule": flux_points.attrs["rule"]}
        page.add_summary(flux_text(flux_fit))
        page.section("Mass flux and the Beverloo law", FLUX_METHOD)
        page.table(report_dir, "mass_flux", tables.flat(flux_points, [
            "n_flux", "mass_flux", "mass_flux_se", "mass_flux_low", "mass_flux_high",
            "bulk_density", "mean_diameter"]),
            "Mass flux per point (kg s⁻¹; s.e. and Student t interval over realizations), measured ρ_b (kg m⁻²) and d (m)")
        page.table(report_dir, "beverloo", _curve_frame(flux_fit, [
            "n_widths", "n_observations", "C", "C_low", "C_high", "k", "k_low", "k_high",
            "cov_Ck", "lack_of_fit_pvalue", "relative_scatter", "exponent", "exponent_se",
            "verdict"]), "2D Beverloo fits per curve (intervals: Student t, realizations as "
            "observations)")
        page.figure(report_dir, "mass_flux", figures.flux_beverloo(flux_points, flux_fit),
                    "Steady mass flux: exits between the 10 % and 90 % quantiles, shaking "
                    "excluded.")
        if np.isfinite(flux_fit["k"].values).any():
            page.figure(report_dir, "beverloo_k", figures.beverloo_k(flux_fit),
                        "Beverloo k and C against wall angle.")

    # --- empty time and other axes ----------------------------------------------------------
    with page.guard(report_dir, "empty time"):
        empty = tables.empty_time(ds)
        fits["empty_time"] = _records(empty)
        page.section("Empty time", "Time to empty the hopper, shaking time excluded, over the "
                     "realizations that emptied.")
        page.table(report_dir, "empty_time", tables.flat(empty), "Empty time per grid point (s)")
        results["empty_time"] = empty
        for suffix, frame, caption in tables.by_axes(
                empty, [("empty_time", "empty_time_se", "mean empty time ± s.e. (s)")], axes):
            if suffix.startswith("by_"):
                suffix, caption = f"empty_time_{suffix}", f"Empty time {caption}"
            page.table(report_dir, suffix, frame, caption, index=True)
        page.figure(report_dir, "grains_remaining", figures.grains_remaining(ds),
                    "Grains in the hopper against time (Kondic (2014), Fig. 5): one panel per "
                    "outlet width, one colour and line style per wall angle (or other axis).")

    # --- by material -------------------------------------------------------------------------
    if any(a.is_material for a in axes) and results:
        with page.guard(report_dir, "results by material"):
            page.section("Results by material and wall parameters",
                         "The headline results of each grid point, ordered by the material and "
                         "wall parameters that vary (as Kondic (2014), Table 2).")
            page.table(report_dir, "by_material", tables.by_material(
                _material_columns(results), axes),
                "Results by material and wall parameters (τ̂: ML mean survival time, s; "
                "p: jams per grain discharged; V: mass flux ± s.e., g s⁻¹; empty time ± s.e., "
                "s)")

    # --- fields --------------------------------------------------------------------------
    with page.guard(report_dir, "fields"):
        avg = fields.average(ds)
        if avg is None:
            page.section("Fields", "This campaign recorded no coarse-grained fields "
                         "(scene parameter fields = false).")
        else:
            avg.to_netcdf(report_dir / "fields.nc")
            pairs = _field_pairs(avg, max_field_maps)
            with_fields = int((avg["n_field_realizations"].values > 0).sum())
            if pairs:
                page.section("Fields", "Mean and fluctuation of the coarse-grained fields, "
                             "pooled over realizations with the time windows as weights, at "
                             "two grid points side by side on shared colour scales (Kondic "
                             f"(2014), Figs. 6–9); {2 * len(pairs)} of {with_fields} points "
                             "with fields are drawn, all are in fields.nc.")
                for a, b in pairs:
                    outlines = [fields.hopper_outline(data.scene_of_point(ds, pts, i))
                                for i in (a, b)]
                    ids = "_".join(str(int(pts["point"].values[i])) for i in (a, b))
                    for q, (_, label) in fields.QUANTITIES.items():
                        page.figure(report_dir, f"fields_{q}_points{ids}",
                                    figures.field_comparison(avg, (a, b), outlines, q),
                                    f"{label}: {data.describe_point(pts, a)} (left) and "
                                    f"{data.describe_point(pts, b)} (right).")
            else:
                shown = _field_points(avg, max_field_maps)
                page.section("Fields", "Mean and fluctuation of the coarse-grained fields, "
                             "pooled over realizations with the time windows as weights "
                             f"({len(shown)} of {with_fields} points with fields drawn; all "
                             "are in fields.nc).")
                for i in shown:
                    outline = fields.hopper_outline(data.scene_of_point(ds, pts, i))
                    page.figure(report_dir, f"fields_point{int(pts['point'].values[i])}",
                                figures.field_maps(avg, i, outline), data.describe_point(pts, i))

    # --- convergence -------------------------------------------------------------------------
    with page.guard(report_dir, "error against run time"):
        plan = convergence.plan(ds, target)
        hist = convergence.history(ds)
        fits["convergence"] = _records_2d(plan, dims=("point", "statistic"))
        page.add_summary(convergence_text(plan, target))
        page.section("Error against run time", CONVERGENCE_METHOD)
        if "target_statistics" in ds.attrs:
            allocation = _allocation_frame(ds, plan)
            page.add_summary(allocation_text(ds, allocation))
            page.table(report_dir, "allocation", allocation,
                       "Adaptive campaign: realizations the allocator gave each point, why it "
                       f"stopped, and its errors against the target ({target_text(ds)})")
        page.table(report_dir, "convergence", _plan_frame(plan),
                   f"Relative standard errors and realizations needed for {100 * target:g} %")
        page.figure(report_dir, "convergence", figures.convergence(hist, target),
                    "Relative standard error of each headline statistic against core-hours.")
    return page.write(report_dir, fits)


def _field_points(avg, limit):
    """Positions of the points whose fields are drawn: each curve's smallest and largest D."""
    chosen = []
    for members in data.group_points(avg):
        members = [i for i in members if avg["n_field_realizations"].values[i] > 0]
        for i in (members[:1] + members[-1:]) if members else []:
            if i not in chosen:
                chosen.append(i)
    return chosen[:limit]


def _field_pairs(avg, limit):
    """Pairs of positions on ``point`` to draw side by side: the extreme wall angles (or, when
    the wall angle does not vary, the extreme values of the first other axis) at the same
    values of every other axis; at most ``limit // 2`` pairs (at least one), the smallest and
    largest outlet first."""
    axes, _ = data.grid_axes(avg)
    if not axes:
        return []
    compare = (next((a for a in axes if a.parameters == ("wall_angle",)), None)
               or next((a for a in axes if a.parameters != ("outlet_width",)), None)
               or axes[0])
    rest = [a for a in axes if a is not compare]
    groups: dict[tuple, list[int]] = {}
    for i in range(avg.sizes["point"]):
        if avg["n_field_realizations"].values[i] > 0:
            groups.setdefault(tuple(a.keys[i] for a in rest), []).append(i)
    pairs = []
    for members in groups.values():
        if len(members) > 1:
            members.sort(key=lambda i: compare.values.index(compare.keys[i]))
            pairs.append((members[0], members[-1]))
    width = next((a for a in rest if a.parameters == ("outlet_width",)), None)
    if width is not None:
        pairs.sort(key=lambda p: width.values.index(width.keys[p[0]]))
    limit = max(1, limit // 2)
    if len(pairs) > limit:
        pairs = pairs[:1] + pairs[-1:] if limit >= 2 else pairs[:1]
    return pairs


def _material_columns(results):
    columns = []
    if "survival" in results:
        columns += [(results["survival"], "n_realizations", None, "realizations"),
                    (results["survival"], "n_jams", None, "jams"),
                    (results["survival"], "mean_survival", None, "τ̂ (s)")]
    if "jam_probability" in results:
        columns.append((results["jam_probability"], "jam_probability", None, "p per grain"))
    if "mass_flux" in results:
        flux_g = results["mass_flux"][["mass_flux", "mass_flux_se"]] * 1e3
        columns.append((flux_g, "mass_flux", "mass_flux_se", "V (g s⁻¹)"))
    if "empty_time" in results:
        columns.append((results["empty_time"], "empty_time", "empty_time_se", "empty time (s)"))
    return columns


#: Pictures of packings drawn at most (one per wall angle or per value of the first axis).
MAX_SNAPSHOTS = 4


def _arches(ds, page, report_dir, tasks_dir, fits) -> None:
    """The arches section: statistics per point, their distributions against D, a gallery."""
    from kernel.scene import GRAVITY, Scene

    table = arches.arch_table(ds)
    fits["arches"] = _records(table)
    page.section("Arches at the jams", ARCH_METHOD)
    frame = tables.flat(table, ["n_jams", "n_arches", "arch_size", "arch_size_se"])
    for name in ("arch_span_x", "arch_span_x_se", "arch_span_y", "arch_span_y_se"):
        frame[f"{name.replace('arch_', '')} (cm)"] = table[name].values * 100.0
    frame["feet on rim"] = table["arch_rim_feet"].values
    page.table(report_dir, "arches", frame, "Arches per grid point: jams, arches found, mean "
               "grains in the arch and mean spans of its arch vector (cm), ± s.e.; feet on rim: "
               "mean number of the two feet resting on rim particles")
    page.figure(report_dir, "arch_statistics", arches.distributions(ds),
                "Arch sizes and spans against the outlet width, all points of one D pooled.")
    if tasks_dir is None:
        return
    rows = arches.gallery_items(ds, tasks_dir)
    if not rows:
        return
    pts = data.points(ds)
    known = set(Scene.parameter_names())
    scene = Scene.from_dict({k: v for k, v in data.scene_of_point(ds, pts, rows[0][0]).items()
                             if k in known})
    weight = scene.grain_mass(scene.large_diameter) * GRAVITY
    page.figure(report_dir, "arch_gallery",
                arches.gallery(ds, rows, scene.wall_particle_diameter, weight),
                "The first jams of each point (smallest outlets first), as stored at their "
                "detection: the arch orange (its feet darker), wall particles dark grey, rim "
                "particles dark red, contacts as lines of width growing with the normal force. "
                "`campaign show OUTPUT --jam K` draws any jam of the dataset alone.")


def _snapshots(ds, pts, page, report_dir, packing_cache) -> None:
    """One representative realization per wall angle (per value of the first other axis when
    the wall angle does not vary), at the median outlet width, drawn just after opening on a
    common force scale. Representative: the finished realization with the median end time."""
    from kernel.scene import Scene

    from view import snapshot as draw_packing
    from view.draw import default_limits
    from view.frames import frame_at

    axes, _ = data.grid_axes(pts)
    width = next((a for a in axes if a.parameters == ("outlet_width",)), None)
    compare = (next((a for a in axes if a.parameters == ("wall_angle",)), None)
               or next((a for a in axes if a is not width), None))
    chosen = []
    for key in (compare.values if compare else [()])[:MAX_SNAPSHOTS]:
        members = [i for i in range(pts.sizes["point"])
                   if (compare is None or compare.keys[i] == key)
                   and pts["n_finished"].values[i] > 0]
        if not members:
            continue
        if width is not None:
            members.sort(key=lambda i: width.values.index(width.keys[i]))
        chosen.append(members[(len(members) - 1) // 2])
    known = set(Scene.parameter_names())
    drawn = []
    for i in chosen:
        tasks = data.tasks_of_point(ds, pts["point"].values[i])
        ends = ds["end_time"].values[tasks]
        task = tasks[np.argsort(ends, kind="stable")[(tasks.size - 1) // 2]]
        scene = Scene.from_dict({k: v for k, v in data.scene_of_point(ds, pts, i).items()
                                 if k in known})
        seed = int(ds["seed"].values[task])
        drawn.append((i, task, scene, seed,
                      default_limits(scene, frame_at(scene, seed, 0.0, packing_cache), "force")))
    if not drawn:
        return
    # One force scale for every picture, so that they compare.
    limits = (min(d[4][0] for d in drawn), max(d[4][1] for d in drawn))
    per = ("wall angle" if compare is None or compare.parameters == ("wall_angle",)
           else f"value of {compare.axis_label}")
    page.section("The packing just after opening",
                 f"One realization per {per} (the finished one with the median end time, at "
                 "the median outlet width), drawn to scale at t = 0+ from its settled packing: "
                 "grains coloured by the normal force they carry in units of their weight, on a "
                 "common logarithmic scale, as in Kondic (2014), Fig. 1; light grey: no load.")
    page.row_start()
    for i, task, scene, seed, _ in drawn:
        fig = draw_packing(scene, seed, 0.0, color="force", limits=limits,
                           packing_cache=packing_cache)
        page.figure(report_dir, f"snapshot_point{int(pts['point'].values[i])}", fig,
                    f"{data.describe_point(pts, i)}: realization "
                    f"{int(ds['realization'].values[task])} (seed {seed}) at t = 0+.")
    page.row_end()


# --- text ------------------------------------------------------------------------------------


# --- tables -------------------------------------------------------------------------------

def _jamprob_frame(fit):
    import pandas as pd

    rows = []
    for c in range(fit.sizes["curve"]):
        for law in fit["law"].values:
            f = fit.sel(law=law).isel(curve=c)
            row = {n: data.plain(fit[n].values[c]) for n in fit.coords
                   if n not in ("curve", "law") and fit[n].dims == ("curve",)}
            row.update({"law": str(law), "jams": float(fit["n_jams"].values[c]),
                        "α": float(f["intercept"]), "α s.e.": float(f["intercept_se"]),
                        "a or b": float(f["coefficient"]),
                        "a or b s.e.": float(f["coefficient_se"]),
                        "ΔAIC": float(f["delta_aic"]), "LR p vs quadratic": float(f["lr_pvalue"]),
                        "dispersion": float(f["dispersion"]),
                        "D* (cm)": 100 * float(f["critical_width"]),
                        "D* low (cm)": 100 * float(f["critical_width_low"]),
                        "D* high (cm)": 100 * float(f["critical_width_high"]),
                        "verdict": str(fit["verdict"].values[c])})
            rows.append(row)
    return pd.DataFrame(rows)


def _curve_frame(fit, variables):
    import pandas as pd

    frame = pd.DataFrame({"curve": fit["curve"].values})
    for n in fit.coords:
        if n != "curve" and fit[n].dims == ("curve",):
            frame[tables.LABELS.get(str(n), str(n))] = fit[n].values
    for v in variables:
        frame[v] = fit[v].values
    return frame


def _allocation_frame(ds, plan):
    """Per point of an adaptive campaign: realizations, stop reason, core-hours, the errors of
    the target statistics."""
    from campaign.schema import STOP_REASONS, status_names

    frame = tables.flat(plan, ["n_realizations", "core_hours"])
    reasons = status_names(ds["stop_reason"], STOP_REASONS)
    point_of_task = ds["point"].values
    frame["stop"] = [str(reasons[point_of_task == p][0]).replace("_", " ")
                     for p in plan["point"].values]
    for s in str(ds.attrs["target_statistics"]).split():
        frame[f"{s} rel. error"] = plan["relative_error"].sel(statistic=s).values
    return frame


def _plan_frame(plan):
    frame = tables.flat(plan, ["n_realizations", "core_hours"])
    for s in plan["statistic"].values:
        frame[f"{s} rel. error"] = plan["relative_error"].sel(statistic=s).values
        frame[f"{s} realizations needed"] = plan["realizations_needed"].sel(statistic=s).values
        frame[f"{s} more core-hours"] = plan["more_core_hours"].sel(statistic=s).values
    return frame


# --- JSON -------------------------------------------------------------------------------------


def _records(result: xr.Dataset, dim: str = "point") -> list[dict]:
    names = [n for n in list(result.coords) + list(result.data_vars)
             if result[n].dims == (dim,)]
    return [{str(n): json_value(result[n].values[i]) for n in names}
            for i in range(result.sizes[dim])]


def _records_2d(result: xr.Dataset, dims=("curve", "law")) -> list[dict]:
    outer, inner = dims
    out = []
    for i in range(result.sizes[outer]):
        record = {str(n): json_value(result[n].values[i]) for n in result.coords
                  if result[n].dims == (outer,)}
        record.update({str(n): json_value(result[n].values[i]) for n in result.data_vars
                       if result[n].dims == (outer,)})
        for j, key in enumerate(result[inner].values):
            record[str(key)] = {str(n): json_value(result[n].values[i, j])
                                for n in result.data_vars if result[n].dims == dims}
        out.append(record)
    return out


def _campaign_info(ds, counts):
    keys = ("campaign_name", "hopperflow_version", "git_commit", "started", "finished",
            "root_seed", "host", "grid_sha256")
    return {"status_counts": counts,
            **{k: json_value(ds.attrs[k]) for k in keys if k in ds.attrs}}


# --- the page -----------------------------------------------------------------------------------


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m analysis.report",
                                     description="Write <output>/report/ from <output>/campaign.nc")
    parser.add_argument("output", help="campaign output directory")
    add_report_options(parser)
    args = parser.parse_args(argv)
    try:
        path = write_report(args.output, **report_options(args))
    except FileNotFoundError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(path / "index.html")
    return 0


if __name__ == "__main__":
    sys.exit(main())
