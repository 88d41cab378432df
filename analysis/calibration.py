"""What a calibration found, and its report page: the space left, the best point, the waves.

Written by ``campaign calibrate`` into ``<output>/calibration/``:

- ``summary.json``: the waves (space left, realizations, core-hours), why it stopped, the best
  point with each observation's predicted value and 95 % interval beside the observed one;
- ``nroy_samples.csv``: points of the space not ruled out, in parameter units, with their
  deciding implausibility (the surviving space, to plot or to start another study from);
- ``calibrated-scene.toml``: the best point as a ``[scene]`` snippet for a grid file;
- ``report.html`` with ``implausibility.png`` (every pair of parameters: the least
  implausibility over the other parameters, and the runs), ``predicted.png`` (emulated against
  simulated statistics of every observation, the observed value marked) and ``waves.png``
  (the space left and the core-hours, wave by wave).
"""

from __future__ import annotations

import csv
import html
import itertools
import json
import math
from pathlib import Path

import numpy as np

from analysis import history_matching as hmx
from analysis.page import json_value


def summarise(cal, state, stop_reason: str) -> dict:
    """The calibration's result (see the module docstring); also writes the files."""
    hm = state.hm
    out = cal.output / "calibration"
    out.mkdir(parents=True, exist_ok=True)
    fractions = hmx.nroy_fractions(hm, cal.waves.candidates) if hm.waves else [1.0]
    pool, _ = (hm.nroy_sample(n=cal.waves.candidates, salt=0) if hm.waves
               else (np.zeros((0, 0)), 1.0))
    summary = {"format": "hopperflow-calibration-1", "name": cal.settings.name,
               "stop_reason": stop_reason, "waves": len(hm.waves),
               "nroy_fractions": fractions[1:] or [1.0], "core_hours": state.core_seconds / 3600,
               "parameters": [{"name": p.name, "low": p.low, "high": p.high, "scale": p.scale}
                              for p in cal.parameters],
               "wave_rows": state.wave_rows, "cutoff": cal.cutoff,
               "implausibility": "max" if cal.order == 1 else "second"}
    for row, f in zip(state.wave_rows, fractions[1:]):
        row["nroy_fraction"] = f
    if hm.waves:
        # An observation no design point measured has no emulator and rules nothing out: say
        # so, or a calibration that ignored it would read as one that fitted it.
        summary["unmeasured"] = [o.name for o, em in
                                 zip(cal.observations, hm.waves[-1].emulators) if em is None]
        runs = state.runs()
        candidates = pool if len(pool) else np.vstack([hm.candidates(cal.waves.candidates),
                                                       runs.u])
        best = candidates[hm.best(candidates)]
        values = hm.from_unit(best)[0]
        wave = hm.waves[-1]
        imp = wave.implausibility(best[None, :])[0]
        predicted = []
        for o, em, i in zip(cal.observations, wave.emulators, imp):
            if em is None:
                predicted.append({"name": o.name, "value": math.nan, "low": math.nan,
                                  "high": math.nan, "observed": o.value, "units": o.units,
                                  "implausibility": math.nan})
                continue
            mu, var = em.predict(best[None, :])
            sd = math.sqrt(var[0])
            predicted.append({"name": o.name, "statistic": o.statistic,
                              "convention": o.convention,
                              "value": float(hmx.from_scale(mu[0], o.transform)),
                              "low": float(hmx.from_scale(mu[0] - 1.96 * sd, o.transform)),
                              "high": float(hmx.from_scale(mu[0] + 1.96 * sd, o.transform)),
                              "observed": o.value, "observed_se": math.sqrt(o.variance),
                              "units": o.units, "implausibility": float(i)})
        summary["best"] = {"parameters": {p.name: float(v) for p, v in
                                          zip(cal.parameters, values)},
                           "implausibility": float(wave.measure(best[None, :])[0]),
                           "in_nroy": bool(hm.plausible(best[None, :])[0]),
                           "predicted": predicted}
        if len(pool):
            x = hm.from_unit(pool)
            summary["nroy_ranges"] = {p.name: [float(x[:, i].min()), float(x[:, i].max())]
                                      for i, p in enumerate(cal.parameters)}
        _write_samples(out / "nroy_samples.csv", cal, hm, pool)
        (out / "calibrated-scene.toml").write_text(scene_snippet(cal, summary))
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=json_value) + "\n")
    return summary


def _unit(units: str) -> str:
    """A unit to print after a value: none for a pure number."""
    return "" if units in ("1", "") else units


def _waves(n: int) -> str:
    return f"{n} wave" if n == 1 else f"{n} waves"


def _write_samples(path: Path, cal, hm, pool) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([p.name for p in cal.parameters] + ["implausibility"])
        if len(pool):
            x = hm.from_unit(pool)
            for row, m in zip(x, hm.measure(pool)):
                w.writerow([f"{v:.6g}" for v in row] + [f"{m:.3f}"])


def scene_snippet(cal, summary: dict) -> str:
    """The best point as [scene] lines, with where it came from."""
    best = summary["best"]
    lines = [f"# calibrated by `campaign calibrate {cal.path}` ({_waves(summary['waves'])}, "
             f"{summary['core_hours']:.2f} core-hours, stopped: {summary['stop_reason']})",
             f"# best point, implausibility {best['implausibility']:.2f}; the space not ruled "
             "out spans:"]
    for name, (lo, hi) in summary.get("nroy_ranges", {}).items():
        lines.append(f"#   {name}: {lo:.4g} … {hi:.4g}")
    lines.append("[scene]")
    lines += [f"{name} = {value:.4g}" for name, value in best["parameters"].items()]
    return "\n".join(lines) + "\n"


# --- the report ---------------------------------------------------------------------------------
def write_calibration_report(cal, state, summary: dict) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    out = cal.output / "calibration"
    out.mkdir(parents=True, exist_ok=True)
    images = []
    if state.hm.waves:
        images.append(("Implausibility over every pair of parameters", plot_implausibility(
            cal, state, summary, out / "implausibility.png")))
        images.append(("Predicted against simulated, for every observation", plot_predicted(
            cal, state, summary, out / "predicted.png")))
    images.append(("The waves", plot_waves(summary, out / "waves.png")))
    page = out / "report.html"
    page.write_text(_html(cal, summary, images))
    return page


def _axis_label(p) -> str:
    """``wall friction``, ``outlet width (m)``: the parameter with its units."""
    from campaign.schema import SCENE_PARAMETERS

    units = SCENE_PARAMETERS.get(p.name, (None, ""))[0]
    name = p.name.replace("_", " ")
    return name if units in (None, "1") else f"{name} ({units})"


def plot_implausibility(cal, state, summary, path: Path) -> str:
    """One panel per pair of parameters: the least implausibility over the other parameters
    (white: ruled out everywhere along them), the cutoff's contour, the runs by wave and the
    best point. With one parameter: the implausibility along it."""
    import matplotlib.pyplot as plt

    hm = state.hm
    params = cal.parameters
    u = hm.candidates(max(cal.waves.candidates, 8192), salt=5)
    measure = hm.measure(u)
    runs = state.runs()
    best = np.array([params[i].to_unit(v) for i, v in
                     enumerate(summary["best"]["parameters"].values())])
    cap = 2 * cal.cutoff
    wave_of = _wave_of_runs(state)
    colours = plt.cm.viridis(np.linspace(0, 0.9, max(len(state.wave_rows), 1)))
    d = len(params)
    if d == 1:
        fig, ax = plt.subplots(figsize=(6, 3.6))
        order = np.argsort(u[:, 0])
        x = params[0].from_unit(u[order, 0])
        ax.plot(x, np.minimum(measure[order], cap), lw=1.2)
        ax.axhline(cal.cutoff, color="k", ls="--", lw=0.8, label=f"cutoff {cal.cutoff:g}")
        ax.set_xlabel(_axis_label(params[0]))
        ax.set_ylabel("implausibility (capped)")
        if params[0].scale == "log":
            ax.set_xscale("log")
        ax.legend(frameon=False)
    else:
        pairs = list(itertools.combinations(range(d), 2))
        cols = min(3, len(pairs))
        rows = math.ceil(len(pairs) / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(4.3 * cols + 0.8, 3.8 * rows),
                                 squeeze=False)
        bins = 28
        image = None
        for ax, (i, j) in zip(axes.flat, pairs):
            grid = np.full((bins, bins), np.inf)
            bi = np.minimum((u[:, i] * bins).astype(int), bins - 1)
            bj = np.minimum((u[:, j] * bins).astype(int), bins - 1)
            np.minimum.at(grid, (bj, bi), measure)
            xe = params[i].from_unit(np.linspace(0, 1, bins + 1))
            ye = params[j].from_unit(np.linspace(0, 1, bins + 1))
            image = ax.pcolormesh(xe, ye, np.minimum(grid, cap), cmap="magma_r", vmin=0,
                                  vmax=cap, shading="flat")
            xc = params[i].from_unit((np.arange(bins) + 0.5) / bins)
            yc = params[j].from_unit((np.arange(bins) + 0.5) / bins)
            ax.contour(xc, yc, np.minimum(grid, cap), levels=[cal.cutoff], colors="w",
                       linewidths=1.2)
            for k, c in enumerate(colours):
                mine = wave_of == k
                ax.scatter(params[i].from_unit(runs.u[mine, i]),
                           params[j].from_unit(runs.u[mine, j]), s=14, color=c,
                           edgecolor="k", linewidth=0.4, label=f"wave {k + 1} runs")
            ax.plot(params[i].from_unit(best[i]), params[j].from_unit(best[j]), marker="*",
                    ms=14, color="#00e5ff", mec="k", ls="", label="best point")
            ax.set_xlabel(_axis_label(params[i]))
            ax.set_ylabel(_axis_label(params[j]))
            if params[i].scale == "log":
                ax.set_xscale("log")
            if params[j].scale == "log":
                ax.set_yscale("log")
        for ax in axes.flat[len(pairs):]:
            ax.axis("off")
        axes.flat[0].legend(fontsize=7, loc="best", framealpha=0.8)
        cbar = fig.colorbar(image, ax=axes, shrink=0.85)
        cbar.set_label(f"least implausibility (capped at {cap:g}; white line: cutoff "
                       f"{cal.cutoff:g})")
    fig.suptitle(f"{cal.settings.name}: implausibility after {_waves(len(hm.waves))}",
                 fontsize=11)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path.name


def _wave_of_runs(state) -> np.ndarray:
    """The wave in which each run (design point) was first made."""
    out = np.zeros(len(state.records), int)
    first = 0
    for k, row in enumerate(state.wave_rows):
        out[first:first + row["design_points"]] = k
        first += row["design_points"]
    return out


def plot_predicted(cal, state, summary, path: Path) -> str:
    """For every observation: the last wave's emulator at each run against the run's own
    estimate (with its 95 % interval), on the statistic's scale, the observed value (and its
    3σ band) on both axes."""
    import matplotlib.pyplot as plt

    hm = state.hm
    runs = state.runs()
    wave = hm.waves[-1]
    n = len(cal.observations)
    cols = min(3, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.8 * rows), squeeze=False)
    for j, (ax, o, em) in enumerate(zip(axes.flat, cal.observations, wave.emulators)):
        ok = np.isfinite(runs.values[:, j])
        if em is None or not ok.any():
            ax.text(0.5, 0.5, "no run measured it", ha="center", transform=ax.transAxes)
            ax.set_title(o.name, fontsize=9)
            continue
        mu, var = em.predict(runs.u[ok])
        y = runs.values[ok, j]
        sd = np.sqrt(runs.variances[ok, j])
        sim = hmx.from_scale(y, o.transform)
        err = [sim - hmx.from_scale(y - 1.96 * sd, o.transform),
               hmx.from_scale(y + 1.96 * sd, o.transform) - sim]
        pred = hmx.from_scale(mu, o.transform)
        inside = hm.plausible(runs.u[ok])
        ax.errorbar(sim, pred, xerr=np.maximum(err, 0), fmt="none", ecolor="0.7", lw=0.8)
        ax.scatter(sim[~inside], pred[~inside], s=14, color="0.55", label="ruled out")
        ax.scatter(sim[inside], pred[inside], s=18, color="#1f77b4", label="not ruled out")
        t = o.target()
        band = 3 * math.sqrt(t.observation_variance + t.discrepancy_variance)
        lo, hi = hmx.from_scale(t.z - band, o.transform), hmx.from_scale(t.z + band, o.transform)
        ax.axvspan(lo, hi, color="#ff7f0e", alpha=0.15, lw=0)
        ax.axhspan(lo, hi, color="#ff7f0e", alpha=0.15, lw=0)
        ax.axvline(o.value, color="#ff7f0e", lw=1.2, label="observed (±3σ)")
        ax.axhline(o.value, color="#ff7f0e", lw=1.2)
        both = np.concatenate([sim, pred, [o.value]])
        span = [float(np.nanmin(both)), float(np.nanmax(both))]
        pad = 0.05 * (span[1] - span[0] or abs(span[0]) or 1.0)
        ax.plot([span[0] - pad, span[1] + pad], [span[0] - pad, span[1] + pad], color="k",
                lw=0.6, ls=":")
        ax.set_xlim(span[0] - pad, span[1] + pad)
        ax.set_ylim(span[0] - pad, span[1] + pad)
        unit = f" ({o.units})" if o.units not in ("1", "") else ""
        ax.set_xlabel(f"simulated{unit}")
        ax.set_ylabel(f"emulated{unit}")
        ax.set_title(o.name, fontsize=9)
        if j == 0:
            ax.legend(fontsize=7, frameon=False, loc="upper left")
    for ax in axes.flat[n:]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path.name


def plot_waves(summary: dict, path: Path) -> str:
    import matplotlib.pyplot as plt

    from matplotlib.ticker import FuncFormatter, LogLocator

    rows = summary["wave_rows"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(8.5, 3.4))
    waves = np.arange(1, len(rows) + 1)
    # Wave 0 is the whole box: the curve starts at 100 %.
    percent = 100 * np.maximum([1.0] + [r.get("nroy_fraction", math.nan) for r in rows], 1e-5)
    a.semilogy(np.arange(len(rows) + 1), percent, marker="o")
    a.yaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    a.yaxis.set_minor_locator(LogLocator(base=10, subs="auto"))
    a.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: ""))
    a.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g} %"))
    a.set_ylim(min(percent.min() / 1.5, 50.0), 150.0)
    if rows:
        b.bar(waves, [r["core_hours"] for r in rows], color="#2ca02c")
        for w, r in zip(waves, rows):
            b.text(w, r["core_hours"], f"{r['realizations']}", ha="center", va="bottom",
                   fontsize=8)
        b.set_ylim(0, 1.15 * max(r["core_hours"] for r in rows) or 1.0)
    a.set_xlabel("wave (0: the whole box)")
    a.set_ylabel("space not ruled out (% of the box)")
    b.set_xlabel("wave")
    b.set_ylabel("core-hours (realizations on top)")
    a.set_xticks(np.arange(len(rows) + 1))
    b.set_xticks(waves if rows else [1])
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path.name


def _html(cal, summary: dict, images) -> str:
    e = html.escape
    parts = [f"<!doctype html><meta charset='utf-8'><title>{e(cal.settings.name)}: "
             "calibration</title><style>body{font-family:sans-serif;max-width:1100px;"
             "margin:2em auto}table{border-collapse:collapse}td,th{border:1px solid #ccc;"
             "padding:3px 8px;text-align:right}th{background:#f3f3f3}img{max-width:100%}"
             "pre{background:#f6f6f6;padding:8px}</style>",
             f"<h1>{e(cal.settings.name)}: calibration</h1>",
             f"<p>Stopped after {_waves(summary['waves'])}: <b>{e(summary['stop_reason'])}</b> "
             f"({e(hmx.STOP_REASONS.get(summary['stop_reason'], ''))}). "
             f"{summary['core_hours']:.3f} core-hours. Ruled out: "
             f"{e(summary['implausibility'])} implausibility above {summary['cutoff']:g}.</p>",
             "<h2>Waves</h2><table><tr><th>wave</th><th>new design points</th>"
             "<th>points replicated</th><th>realizations</th><th>core-hours</th>"
             "<th>space left</th></tr>"]
    for r in summary["wave_rows"]:
        parts.append(f"<tr><td>{r['wave']}</td><td>{r['design_points']}</td>"
                     f"<td>{r['replicated_points']}</td><td>{r['realizations']}</td>"
                     f"<td>{r['core_hours']:.3f}</td>"
                     f"<td>{100 * r.get('nroy_fraction', math.nan):.3g} %</td></tr>")
    parts.append("</table>")
    if summary.get("unmeasured"):
        parts.append("<p><b>Not measured by any design point, so ruling nothing out:</b> "
                     + e(", ".join(summary["unmeasured"])) + " (docs/calibration.md, "
                     "Assumptions).</p>")
    best = summary.get("best")
    if best:
        parts.append("<h2>Best point</h2><table><tr><th>observation</th><th>observed</th>"
                     "<th>predicted (95 %)</th><th>implausibility</th></tr>")
        for p in best["predicted"]:
            parts.append(f"<tr><td style='text-align:left'>{e(p['name'])}</td>"
                         f"<td>{p['observed']:.4g} {e(_unit(p['units']))}</td>"
                         f"<td>{p['value']:.4g} [{p['low']:.4g}, {p['high']:.4g}]</td>"
                         f"<td>{p['implausibility']:.2f}</td></tr>")
        parts.append("</table><p>As a grid file's scene (calibrated-scene.toml):</p>"
                     f"<pre>{e(scene_snippet(cal, summary))}</pre>")
        if not best["in_nroy"]:
            parts.append("<p><b>Every point is ruled out</b>: no parameters in the box "
                         "reproduce all observations within their uncertainty; the best "
                         "point is the least implausible one, not a fit.</p>")
    for title, name in images:
        parts.append(f"<h2>{e(title)}</h2><img src='{e(name)}' alt='{e(title)}'>")
    parts.append("<p>Surviving samples: nroy_samples.csv; everything above: summary.json. "
                 "How to read this page: docs/calibration.md.</p>")
    return "\n".join(parts)
