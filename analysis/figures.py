"""Figures of the campaign report, drawn from the estimators' xarray results.

Every function returns a :class:`matplotlib.figure.Figure` built without pyplot (no global
state, no display needed) and leaves saving to :func:`save`, which writes PNG and PDF.
Outlet widths are shown in cm, times in s; colours run with the outlet width.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, NullFormatter

from . import data, fields as fields_mod, jamprob
from .flux import beverloo, finite_mean

_CMAP = colormaps["viridis"]


def _plain_125(value, _=None) -> str:
    """A log axis's tick as a plain number ("0.3", not "3×10⁻¹"), only at 1, 2, 3 and 5 times
    a power of ten: within a decade those fit side by side, every minor tick does not."""
    if value <= 0:
        return ""
    mantissa = value / 10 ** np.floor(np.log10(value) + 1e-9)
    return f"{value:g}" if np.isclose(mantissa, [1, 2, 3, 5], rtol=1e-6).any() else ""


_PLAIN = FuncFormatter(_plain_125)


def save(fig: Figure, directory: Path, name: str) -> list[Path]:
    """Write ``<name>.png`` (150 dpi) and ``<name>.pdf``; return both paths."""
    directory.mkdir(parents=True, exist_ok=True)
    paths = [directory / f"{name}.png", directory / f"{name}.pdf"]
    fig.savefig(paths[0], dpi=150, bbox_inches="tight")
    # The layout is settled by the first save; freezing it halves the cost of the second.
    fig.set_layout_engine("none")
    fig.savefig(paths[1], bbox_inches="tight")
    return paths


def _curve_label(pts: xr.Dataset, members) -> str:
    """What a curve's points share: every grid parameter but D and how long each ran (which may
    differ along a curve, :data:`analysis.data.RUN_LENGTH_PARAMETERS`)."""
    names = data.curve_parameters(pts)
    return data.value_label(names, [pts[name].values[members[0]] for name in names])


def _level(ds: xr.Dataset) -> str:
    """The confidence level the intervals of ``ds`` were computed at, as "95 %"."""
    return f"{100 * float(ds.attrs.get('confidence', 0.95)):g} %"


def _colours(n):
    return [_CMAP(x) for x in np.linspace(0.05, 0.85, max(n, 1))]


def _dodge(values_cm, c, n_curves):
    """Shift curve c sideways by a little so that markers of different curves do not hide
    each other (1 % of the plotted range per curve)."""
    span = np.nanmax(values_cm) - np.nanmin(values_cm) if np.size(values_cm) > 1 else 1.0
    return values_cm + (c - (n_curves - 1) / 2) * 0.01 * (span if span > 0 else 1.0)


class PointLayout:
    """Where the grid points of a result go on a plot: what varies goes on the x-axis.

    x is the first independent axis (:func:`analysis.data.grid_axes`: the outlet width when it
    varies, co-varying parameters joined); the further axes make the series (one colour each).
    x is a coordinate when it is one numeric parameter and some series has more than one value
    of it; otherwise (a wall model, a friction law, one point per series) it is categories, one
    tick per value, so that no axis is stretched around a single value.
    """

    def __init__(self, result: xr.Dataset):
        self.axes, self.fixed = data.grid_axes(result)
        n = result.sizes["point"]
        self.x = self.axes[0] if self.axes else None
        rest = self.axes[1:]
        keys = [tuple(a.keys[i] for a in rest) for i in range(n)]
        order = {k: j for j, k in enumerate(dict.fromkeys(keys))}
        self.series = [[i for i in range(n) if keys[i] == k] for k in order]
        self.series_labels = [", ".join(a.value_label(k) for a, k in zip(rest, key))
                              for key in order]
        self.categorical = (self.x is None or not self.x.numeric
                            or all(len(m) == 1 for m in self.series))
        if self.x is not None:
            values = self.x.values
            for members in self.series:
                members.sort(key=lambda i: values.index(self.x.keys[i]))
        # Which series have a point at each category: a series alone at its tick stays on it.
        self._sharing: dict[int, list[int]] = {}
        if self.categorical and self.x is not None:
            for c, members in enumerate(self.series):
                for i in members:
                    self._sharing.setdefault(self.x.values.index(self.x.keys[i]), []).append(c)
        self.along_width = (not self.categorical and self.x.parameters == ("outlet_width",))

    def positions(self, members, c: int = 0) -> np.ndarray:
        """x of the points ``members`` of series ``c`` (categories are dodged per series)."""
        if self.x is None:
            return np.zeros(len(members)) + self._offset(c)
        if self.categorical:
            ticks = [self.x.values.index(self.x.keys[i]) for i in members]
            return np.array([t + self._offset(c, self._sharing[t]) for t in ticks], float)
        return _dodge(np.array([self.x.coordinate(i) for i in members]), c, len(self.series))

    def _offset(self, c, sharing=None):
        """Series c's shift from its tick among the series ``sharing`` it (all by default)."""
        sharing = range(len(self.series)) if sharing is None else sharing
        n = len(sharing)
        return 0.0 if n == 1 else (list(sharing).index(c) - (n - 1) / 2) * min(0.6 / n, 0.15)

    def decorate(self, ax) -> None:
        """x label and, for categories, one tick per value with room around them."""
        if self.x is None:
            ax.set_xticks([0.0], [data.fixed_text(self.fixed) or "all"])
            ax.set_xlim(-0.6, 0.6)
            return
        if self.categorical:
            labels = [self.x.value_label(k) if not self.x.numeric
                      else f"{self.x.coordinate(self.x.keys.index(k)):.3g}"
                      for k in self.x.values]
            long = max(len(t) for t in labels) > 14
            ax.set_xticks(np.arange(len(labels)), [t.replace(", ", "\n") for t in labels]
                          if long else labels, fontsize=8)
            ax.set_xlim(-0.6, len(labels) - 0.4)
        ax.set_xlabel(self.x.axis_label)

    def title_suffix(self) -> str:
        """The parameters that do not vary, for the title."""
        text = data.fixed_text(self.fixed)
        return f" ({text})" if text else ""


def survival_curves(ds: xr.Dataset, surv: xr.Dataset, members, km_of) -> Figure:
    """Kaplan–Meier survival (log scale) with band and fitted exponential, one curve's points.

    ``km_of(point)`` returns :func:`analysis.survival.kaplan_meier` of a point.
    """
    pts = surv
    fig = Figure(figsize=(7.5, 5))
    ax = fig.add_subplot()
    drawn = 0
    for colour, i in zip(_colours(len(members)), members):
        km = km_of(int(pts["point"].values[i]))
        if km.sizes["time"] == 0:
            continue
        t = km["time"].values
        # Step function starting at S(0) = 1.
        ts = np.concatenate([[0.0], t])
        ss = np.concatenate([[1.0], km["survival"].values])
        jams = int(surv["n_jams"].values[i])
        label = (f"D = {100 * float(pts['outlet_width'].values[i]):.3g} cm "
                 f"({jams} jam{'' if jams == 1 else 's'})")
        positive = ss > 0
        ax.step(ts[positive], ss[positive], where="post", color=colour, label=label)
        low, high = km["survival_low"].values, km["survival_high"].values
        ok = np.isfinite(low) & np.isfinite(high) & (low > 0)
        if ok.any():
            ax.fill_between(t[ok], low[ok], high[ok], step="post", color=colour, alpha=0.18,
                            linewidth=0)
        tau = float(surv["mean_survival"].values[i])
        grid = np.linspace(0, t.max(), 100)
        ax.plot(grid, np.exp(-grid / tau), "--", color=colour, linewidth=1)
        drawn += 1
    ax.set_yscale("log")
    ax.set_xlabel("survival time t (s)")
    ax.set_ylabel("fraction of survival times > t")
    ax.set_title("Survival-time distribution, " + _curve_label(pts, members)
                 + f"\nsteps: Kaplan–Meier (band: {_level(surv)}); dashed: exp(−t/τ̂), censored MLE",
                 fontsize=10)
    if drawn:
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no jams", transform=ax.transAxes, ha="center")
    ax.grid(alpha=0.3, which="both")
    return fig


def mean_survival(surv: xr.Dataset) -> Figure:
    """Mean survival time against what varies over the grid (:class:`PointLayout`): censored
    MLE with its interval, lower bounds where no jam was seen, and the algebraic mean."""
    fig = Figure(figsize=(7.5, 5))
    ax = fig.add_subplot()
    layout = PointLayout(surv)
    style = "o" if layout.categorical else "o-"
    for c, (colour, members) in enumerate(zip(_colours(len(layout.series)), layout.series)):
        x = layout.positions(members, c)
        tau = surv["mean_survival"].values[members]
        low = surv["mean_survival_low"].values[members]
        high = surv["mean_survival_high"].values[members]
        label = layout.series_labels[c]
        prefix = f"{label}: " if label else ""
        finite = np.isfinite(tau)
        if finite.any():
            top = np.where(np.isfinite(high), high, np.nan)
            ax.errorbar(x[finite], tau[finite],
                        yerr=[tau[finite] - low[finite],
                              np.nan_to_num(top[finite] - tau[finite])],
                        fmt=style, color=colour, capsize=3, label=f"{prefix}ML (censored)")
        bound = ~finite & np.isfinite(low)
        if bound.any():
            ax.plot(x[bound], low[bound], "^", color=colour, markersize=9,
                    label=f"{prefix}no jams, lower bound")
        algebraic = surv["mean_survival_algebraic"].values[members]
        if np.isfinite(algebraic).any():
            ax.plot(x, algebraic, "s" if layout.categorical else "s:", color=colour, alpha=0.6,
                    label=f"{prefix}algebraic mean")
    ax.set_yscale("log")
    layout.decorate(ax)
    ax.set_ylabel("mean survival time τ (s)")
    ax.set_title(f"Mean survival time (bars: exact {_level(surv)} interval)"
                 + layout.title_suffix(), fontsize=10)
    _legend(ax, fontsize=7)
    ax.grid(alpha=0.3, which="both")
    return fig


def wrap_label(text: str, width: int) -> str:
    """Break a "a = 1, b = 2, ..." label into lines of about ``width`` characters at commas."""
    lines, line = [], ""
    for part in text.split(", "):
        if line and len(line) + len(part) + 2 > width:
            lines.append(line + ",")
            line = part
        else:
            line = f"{line}, {part}" if line else part
    return "\n".join(lines + [line])


def _legend(ax, **kwargs) -> None:
    """A legend of what was drawn, or none: an empty legend box says nothing."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(**kwargs)


def jam_probability(points: xr.Dataset, fit: xr.Dataset, critical: xr.Dataset | None = None
                    ) -> Figure:
    """Jams per grain against D with Garwood bars, both fitted laws (and the critical law of
    ``critical`` where it found a finite D_c), the one-per-hopper line, and Kondic's θ = 45°
    points when a curve is at 45°."""
    if not PointLayout(points).along_width:
        return by_category(points, "jam_probability", "jam_probability_low",
                           "jam_probability_high", "jam probability per grain discharged",
                           f"Jam probability (bars: exact {_level(points)}; triangles: upper "
                           "bounds without jams)", zero_bound=True)
    fig = Figure(figsize=(7.5, 5))
    ax = fig.add_subplot()
    groups = data.group_points(points)
    styles = {"exponential": "-", "gaussian": "--"}
    for c, (colour, members) in enumerate(zip(_colours(len(groups)), groups)):
        label = _curve_label(points, members)
        D = points["outlet_width"].values[members]
        p = points["jam_probability"].values[members]
        low = points["jam_probability_low"].values[members]
        high = points["jam_probability_high"].values[members]
        shown = _dodge(100 * D, c, len(groups))
        jams = p > 0
        if jams.any():
            ax.errorbar(shown[jams], p[jams], yerr=[p[jams] - low[jams], high[jams] - p[jams]],
                        fmt="o", color=colour, capsize=3, label=f"{label}")
        zero = (p == 0) & np.isfinite(high)
        if zero.any():
            ax.plot(shown[zero], high[zero], "v", color=colour, markersize=9,
                    label=f"{label}: no jams ({_level(points)} upper bound)")
        grid = np.linspace(D.min(), D.max(), 100)
        for law, style in styles.items():
            if np.isfinite(fit["intercept"].sel(law=law).values[c]):
                ax.plot(100 * grid, jamprob.predict(fit, c, law, grid), style, color=colour,
                        linewidth=1, label=f"{label}: {_law_text(law)}")
        if critical is not None and np.isfinite(critical["critical_width"].values[c]) \
                and np.isfinite(critical["critical_width_high"].values[c]):
            d_c = float(critical["critical_width"].values[c])
            span = np.linspace(D.min(), min(D.max(), d_c), 100)[:-1]
            ax.plot(100 * span, jamprob.predict_critical(critical, c, span), "-.", color=colour,
                    linewidth=1, label=f"{label}: A (D_c − D)^γ, D_c = {100 * d_c:.2f} cm")
        n0 = float(fit["hopper_grains"].values[c])
        if np.isfinite(n0):
            ax.axhline(1 / n0, color="grey", linewidth=0.8, linestyle=":")
    if "wall_angle" in points.coords and np.isclose(points["wall_angle"].values, 45.0).any():
        paper = jamprob.published_points(points.attrs.get("confidence", 0.95))
        ax.errorbar(100 * paper["outlet_width"], paper["jam_probability"],
                    yerr=[paper["jam_probability"] - paper["low"],
                          paper["high"] - paper["jam_probability"]],
                    fmt="s", color="k", mfc="none", capsize=2, markersize=6,
                    label="Kondic (2014), θ = 45°, Table 3")
        published = [paper["jam_probability"]]
    else:
        published = []
    ax.set_yscale("log")
    # Keep the measured range in view: a steep fitted law must not squash the data.
    seen = np.concatenate([points["jam_probability_low"].values,
                           points["jam_probability"].values,
                           points["jam_probability_high"].values, *published])
    seen = seen[np.isfinite(seen) & (seen > 0)]
    if seen.size:
        ax.set_ylim(seen.min() / 3, seen.max() * 3)
    ax.set_xlabel("outlet width D (cm)")
    ax.set_ylabel("jam probability per grain discharged")
    ax.set_title(f"Jam probability (bars: exact {_level(points)}); dotted: one jam per "
                 "hopper-full",
                 fontsize=10)
    # Below the axes: inside, "best" still lands on the upper bounds of wide outlets.
    _legend(ax, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3,
            frameon=False)
    fig.subplots_adjust(bottom=0.3)
    ax.grid(alpha=0.3, which="both")
    return fig


def by_category(result: xr.Dataset, name: str, low: str, high: str, ylabel: str, title: str,
                *, scale: float = 1.0, log: bool = True, zero_bound: bool = False) -> Figure:
    """One variable with its interval against what varies over the grid, for grids where the
    outlet width does not (a fit against D would have a single abscissa).

    ``zero_bound``: points whose value is 0 are drawn as their upper bound (a triangle), for
    counts with no events. ``scale`` multiplies the values (e.g. kg → g).
    """
    fig = Figure(figsize=(7.5, 5))
    ax = fig.add_subplot()
    layout = PointLayout(result)
    for c, (colour, members) in enumerate(zip(_colours(len(layout.series)), layout.series)):
        x = layout.positions(members, c)
        v = scale * result[name].values[members]
        lo = scale * result[low].values[members]
        hi = scale * result[high].values[members]
        label = layout.series_labels[c]
        seen = np.isfinite(v) & ((v > 0) if (zero_bound or log) else True)
        if seen.any():
            ax.errorbar(x[seen], v[seen], yerr=np.nan_to_num([v[seen] - lo[seen],
                                                              hi[seen] - v[seen]]),
                        fmt="o", color=colour, capsize=3, label=label or None)
        bound = (v == 0) & np.isfinite(hi) if zero_bound else np.zeros(len(members), bool)
        if bound.any():
            ax.plot(x[bound], hi[bound], "v", color=colour, markersize=9,
                    label=f"{label + ': ' if label else ''}no jams ({_level(result)} upper "
                          "bound)")
    if log:
        ax.set_yscale("log")
    layout.decorate(ax)
    ax.set_ylabel(ylabel)
    suffix = layout.title_suffix()
    ax.set_title(title + ("\n" + suffix.strip() if len(title + suffix) > 80 else suffix),
                 fontsize=10)
    _legend(ax, fontsize=7)
    ax.grid(alpha=0.3, which="both")
    return fig


def _law_text(law):
    return {"exponential": "exp(α − a D/d)", "gaussian": "exp(α − b (D/d)²)"}[law]


def jam_rate(rate: xr.Dataset, max_panels: int = 12) -> Figure:
    """Binned jam rate per point with Garwood bars and the constant-rate fit."""
    with_jams = [i for i in range(rate.sizes["point"])
                 if np.nansum(rate["n_jams"].values[i]) > 0][:max_panels]
    n = max(len(with_jams), 1)
    cols = min(n, 4)
    rows = int(np.ceil(n / cols))
    # At least as wide as the title needs at one panel; the title wrapped to what it gets.
    width = max(3.3 * cols, 6.0)
    fig = Figure(figsize=(width, 2.8 * rows + 0.8), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    axis, units = rate.attrs["axis"], rate.attrs["axis_units"]
    xlabel = "elapsed time since opening (s)" if axis == "time" else "grains remaining N"
    for ax in axes.flat[len(with_jams):]:
        ax.set_visible(False)
    if not with_jams:
        axes[0, 0].set_visible(True)
        axes[0, 0].text(0.5, 0.5, "no jams at any point", ha="center",
                        transform=axes[0, 0].transAxes)
    grid_axes, fixed = data.grid_axes(rate)
    for ax, i in zip(axes.flat, with_jams):
        used = np.isfinite(rate["rate"].values[i])
        lo, hi = rate["bin_low"].values[i][used], rate["bin_high"].values[i][used]
        r = rate["rate"].values[i][used]
        centre = rate["bin_centre"].values[i][used]
        ax.errorbar(centre, r, xerr=[centre - lo, hi - centre],
                    yerr=[r - rate["rate_low"].values[i][used],
                          rate["rate_high"].values[i][used] - r],
                    fmt="o", capsize=2, color="C0", label="binned rate")
        ax.axhline(float(rate["constant_rate"].values[i]), color="C1", label="constant rate")
        p = rate["pvalue_trend"].values[i]
        # The panel names what varies (wrapped to the panel's width); the suptitle what not.
        name = wrap_label(", ".join(a.label(i) for a in grid_axes) or "all", 42)
        ax.set_title(name + (f"\ntrend p = {p:.2g}" if np.isfinite(p) else "\n(too few jams)"),
                     fontsize=8)
        ax.set_xlabel(xlabel, fontsize=8)
        ax.set_ylabel("jams per second of flow (s⁻¹)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    if with_jams:
        axes.flat[0].legend(fontsize=7)
    fixed_note = data.fixed_text(fixed)
    title = ("Jam rate against " + ("elapsed time" if axis == "time" else "grains remaining")
             + f" (bars: exact {_level(rate)})")
    if fixed_note:  # on the title's line when it fits, else on a line of its own
        one_line = f"{title}; {fixed_note}"
        title = one_line if len(one_line) <= width * 12 else f"{title}\n{fixed_note}"
    fig.suptitle(title, fontsize=10)
    return fig


def flux_beverloo(flux: xr.Dataset, fit: xr.Dataset) -> Figure:
    """Mass flux against D with Student t bars and the Beverloo fit per curve, and residuals."""
    if not PointLayout(flux).along_width:
        return by_category(flux, "mass_flux", "mass_flux_low", "mass_flux_high",
                           "mass flux V (g s⁻¹)",
                           f"Steady mass flux (bars: {_level(flux)} from realization "
                           "Student t); the Beverloo law needs several outlet widths",
                           scale=1e3, log=False)
    fitted = bool(np.isfinite(fit["C"].values).any())
    if fitted:
        fig = Figure(figsize=(7.5, 6.5), layout="constrained")
        ax, res = fig.subplots(2, 1, sharex=True, height_ratios=[3, 1])
    else:
        # No curve could be fitted (fewer than three widths each): no residuals to show.
        fig = Figure(figsize=(7.5, 5), layout="constrained")
        ax = fig.add_subplot()
        res = None
    groups = data.group_points(flux)
    for c, (colour, members) in enumerate(zip(_colours(len(groups)), groups)):
        label = _curve_label(flux, members)
        D = flux["outlet_width"].values[members]
        V = flux["mass_flux"].values[members]
        # The Student t interval at the report's confidence, as computed in analysis.flux.
        bars = np.nan_to_num(np.vstack([V - flux["mass_flux_low"].values[members],
                                        flux["mass_flux_high"].values[members] - V]))
        if np.isfinite(V).any():
            ax.errorbar(100 * D, 1e3 * V, yerr=1e3 * bars, fmt="o", color=colour, capsize=3,
                        label=label or "measured")
        C, k = float(fit["C"].values[c]), float(fit["k"].values[c])
        if np.isfinite(C):
            rho = finite_mean(flux["bulk_density"].values[members])
            d = finite_mean(flux["mean_diameter"].values[members])
            grid = np.linspace(max(k * d, np.nanmin(D) * 0.8), np.nanmax(D) * 1.05, 200)
            ax.plot(100 * grid, 1e3 * beverloo(grid, C, k, rho, d), "-", color=colour,
                    label=(f"{label}: " if label else "") + f"Beverloo C = {C:.3g}, k = {k:.3g}")
            model = beverloo(D, C, k, flux["bulk_density"].values[members],
                             flux["mean_diameter"].values[members])
            res.errorbar(100 * D, (V - model) / model * 100, yerr=100 * bars / model,
                         fmt="o", color=colour, capsize=3)
    if res is None:
        ax.set_xlabel("outlet width D (cm)")
        ax.set_ylabel("mass flux V (g s⁻¹)")
        ax.set_title(f"Steady mass flux (bars: {_level(flux)} over realizations, Student t);\n"
                     "no Beverloo fit: it needs at least three outlet widths per curve",
                     fontsize=10)
        _legend(ax, fontsize=7)
        ax.grid(alpha=0.3)
        return fig
    res.axhline(0, color="grey", linewidth=0.8)
    ax.set_ylabel("mass flux V (g s⁻¹)")
    ax.set_title(r"Mass flux and 2D Beverloo fit $V = C\,\rho_b\sqrt{g}\,(D - k\,d)^{3/2}$" "\n"
                 f"(bars: {_level(flux)} over realizations, Student t; $\\rho_b$, d measured)", fontsize=10)
    _legend(ax, fontsize=7)
    ax.grid(alpha=0.3)
    res.set_xlabel("outlet width D (cm)")
    res.set_ylabel("residual (%)")
    res.grid(alpha=0.3)
    return fig


def beverloo_k(fit: xr.Dataset) -> Figure:
    """k(θ) (and C(θ)) with error bars at the fit's confidence, one series per value of the
    other axes."""
    fig = Figure(figsize=(8, 3.8), layout="constrained")
    ax_k, ax_c = fig.subplots(1, 2)
    others = [n for n in fit.coords if n not in ("curve", "wall_angle")
              and fit[n].dims == ("curve",)]
    keys = [tuple(data.plain(fit[o].values[c]) for o in others) for c in range(fit.sizes["curve"])]
    for colour, key in zip(_colours(len(set(keys))), dict.fromkeys(keys)):
        members = [c for c in range(fit.sizes["curve"]) if keys[c] == key]
        theta = fit["wall_angle"].values[members]
        order = np.argsort(theta)
        label = ", ".join(f"{o} = {v}" for o, v in zip(others, key)) or "fit"
        for ax, name in ((ax_k, "k"), (ax_c, "C")):
            values = fit[name].values[members][order]
            errors = [values - fit[f"{name}_low"].values[members][order],
                      fit[f"{name}_high"].values[members][order] - values]
            ax.errorbar(theta[order], values, yerr=errors, fmt="o-", color=colour, capsize=3,
                        label=label)
    ax_k.set_xlabel("wall angle θ (°)")
    ax_k.set_ylabel("Beverloo k")
    ax_k.set_title(f"k(θ) (bars: {_level(fit)})", fontsize=10)
    ax_c.set_xlabel("wall angle θ (°)")
    ax_c.set_ylabel("Beverloo C")
    ax_c.set_title(f"C(θ) (bars: {_level(fit)})", fontsize=10)
    for ax in (ax_k, ax_c):
        ax.grid(alpha=0.3)
        if others:      # one series per value of the other axes: say which is which
            ax.legend(fontsize=7)
    return fig


_LINE_STYLES = ("-", "--", ":", "-.")


def grains_remaining(ds: xr.Dataset, max_lines: int = 8) -> Figure:
    """N(t) of a few realizations per point, as Kondic (2014), Fig. 5: one panel per outlet
    width (when it varies), one colour and line style per value of the other axes (wall
    angle, wall model, ...), so that the wall angles can be told apart within a panel."""
    pts = data.points(ds)
    axes, fixed = data.grid_axes(pts)
    width_axis = next((a for a in axes if a.parameters == ("outlet_width",)), None)
    others = [a for a in axes if a is not width_axis]
    n = pts.sizes["point"]
    panel_keys = list(width_axis.values) if width_axis else [()]
    series_of = [tuple(a.keys[i] for a in others) for i in range(n)]
    series_keys = list(dict.fromkeys(series_of))
    # Few series: the qualitative palette tells them apart better than a ramp.
    colours = ([f"C{k}" for k in range(len(series_keys))] if len(series_keys) <= 10
               else _colours(len(series_keys)))
    cols = min(len(panel_keys), 3)
    rows = int(np.ceil(len(panel_keys) / cols))
    fig = Figure(figsize=(4.2 * cols + 0.6, 3.3 * rows + 0.9), layout="constrained")
    grid = fig.subplots(rows, cols, squeeze=False, sharey=True)
    for ax in grid.flat[len(panel_keys):]:
        ax.set_visible(False)
    t = ds["sample_time"].values if "sample_time" in ds else np.zeros(0)
    # A recirculating hopper puts every grain back: its N(t) is a flat line at its fill.
    recirculating = set(np.flatnonzero(data.recirculating(ds, pts)))
    drawn: dict[tuple, object] = {}
    for ax, panel in zip(grid.flat, panel_keys):
        members = [i for i in range(n) if i not in recirculating
                   and (width_axis is None or width_axis.keys[i] == panel)]
        if not members:
            ax.text(0.5, 0.5, "recirculating hoppers only:\nN(t) stays at the fill",
                    ha="center", va="center", transform=ax.transAxes, fontsize=8)
        for i in members:
            s_index = series_keys.index(series_of[i])
            colour, style = colours[s_index], _LINE_STYLES[s_index % len(_LINE_STYLES)]
            for k in data.tasks_of_point(ds, pts["point"].values[i])[:max_lines]:
                remaining = ds["grains_remaining"].values[k].astype(float)
                keep = (remaining >= 0) & (t <= float(ds["end_time"].values[k]))
                if not keep.any():
                    continue
                line, = ax.plot(t[keep], remaining[keep], color=colour, linestyle=style,
                                linewidth=0.9, alpha=0.8)
                drawn.setdefault(series_of[i], line)
        if width_axis is not None:
            ax.set_title(width_axis.value_label(panel), fontsize=9)
        ax.set_xlabel("time since opening t (s)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in grid[:, 0]:
        ax.set_ylabel("grains in the hopper N(t)", fontsize=8)
    labelled = [(line, ", ".join(a.value_label(v) for a, v in zip(others, key)))
                for key, line in drawn.items()]
    labelled = [(line, text) for line, text in labelled if text]
    if labelled:
        # As many columns as fit the figure's width (about 13 characters an inch at this
        # size): a legend wider than the panels would widen the saved image around them.
        longest = max(len(text) for _, text in labelled) + 6
        fit = max(1, int(fig.get_figwidth() * 13 / longest))
        fig.legend([line for line, _ in labelled],
                   [wrap_label(text, int(fig.get_figwidth() * 13) - 6) for _, text in labelled],
                   loc="outside lower center", ncols=min(len(labelled), 4, fit), fontsize=8)
    fixed_note = data.fixed_text(fixed)
    notes = ([fixed_note] if fixed_note else []) + (
        ["recirculating hoppers (N held at their fill) not drawn"]
        if recirculating and len(recirculating) < n else [])
    fig.suptitle(f"Discharge curves, up to {max_lines} realizations per point (flat steps: "
                 "jams and shakes)"
                 + (("\n" if cols == 1 or len(notes) > 1 else "; ") + "; ".join(notes)
                    if notes else ""),
                 fontsize=10)
    return fig


def convergence(hist: xr.Dataset, target: float) -> Figure:
    """Relative standard error against core-hours for each headline statistic."""
    stats_ = list(hist["statistic"].values)
    fig = Figure(figsize=(9, 6.5), layout="constrained")
    axes = fig.subplots(2, 2, squeeze=False).flat
    titles = {"mean_survival": "mean survival time", "jam_probability": "jam probability",
              "mass_flux": "mass flux", "empty_time": "empty time"}
    # Colour by outlet width, line style by curve (wall angle and other axes).
    widths = np.unique(hist["outlet_width"].values)
    colour_of = dict(zip(widths, _colours(widths.size)))
    groups = data.group_points(hist)
    style_of = {}
    for g, members in enumerate(groups):
        for i in members:
            style_of[i] = ("-", "--", ":", "-.")[g % 4]
    shown = set()           # points drawn in some panel: only they get legend entries
    for ax, name in zip(axes, stats_):
        drawn = False
        for i in range(hist.sizes["point"]):
            x = hist["core_hours"].values[i]
            y = hist["relative_error"].sel(statistic=name).values[i]
            ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
            if ok.sum() == 0:
                continue
            ax.plot(x[ok], y[ok], marker="o", linestyle=style_of[i],
                    color=colour_of[hist["outlet_width"].values[i]], markersize=3, linewidth=1)
            drawn = True
            shown.add(i)
        if drawn:
            ax.axhline(target, color="grey", linestyle=":")
            ax.set_xscale("log")
            ax.set_yscale("log")
            # Minor-tick labels of a log axis spanning about a decade run into each other; an
            # axis spanning a decade or more has major labels enough.
            low, high = ax.get_xlim()
            if high >= 10 * low:
                ax.xaxis.set_minor_formatter(NullFormatter())
            else:  # plain numbers are short enough to sit side by side ("0.3", not "3×10⁻¹")
                ax.xaxis.set_major_formatter(_PLAIN)
                ax.xaxis.set_minor_formatter(_PLAIN)
        else:
            ax.text(0.5, 0.5, "not yet defined", ha="center", transform=ax.transAxes)
        ax.set_title(titles.get(name, name), fontsize=10)
        ax.set_xlabel("core-hours spent at the point (h)")
        ax.set_ylabel("relative standard error")
        ax.grid(alpha=0.3, which="both")
    fig.suptitle("Error against run time (∝ 1/√core-hours expected)", fontsize=11)
    from matplotlib.lines import Line2D

    shown_widths = {hist["outlet_width"].values[i] for i in shown}
    handles = [Line2D([], [], color=colour_of[w], marker="o", label=f"D = {100 * w:.3g} cm")
               for w in widths if w in shown_widths]
    handles += [Line2D([], [], color="k", linestyle=("-", "--", ":", "-.")[g % 4],
                       label=_curve_label(hist, members) or "all")
                for g, members in enumerate(groups) if shown.intersection(members.tolist())]
    if shown:
        handles.append(Line2D([], [], color="grey", linestyle=":",
                              label=f"target {100 * target:g} %"))
    if handles:
        fig.legend(handles=handles, fontsize=7, loc="outside lower center", ncols=6)
    return fig


def field_maps(avg: xr.Dataset, i: int, outline: list[np.ndarray]) -> Figure:
    """Mean and fluctuation of |v|, v_x, v_y and pressure of one point over the hopper."""
    fig = Figure(figsize=(13, 6.5), layout="constrained")
    axes = fig.subplots(2, 4, squeeze=False)
    x = avg["field_x"].values[i]
    y = avg["field_y"].values[i]
    # Tasks with fewer cells than the widest grid are padded with NaN centres.
    x_ok, y_ok = np.isfinite(x), np.isfinite(y)
    x, y = x[x_ok], y[y_ok]
    for col, (q, (units, label)) in enumerate(fields_mod.QUANTITIES.items()):
        for row, stat in enumerate(("mean", "std")):
            ax = axes[row, col]
            values = avg[f"{q}_{stat}"].values[i][np.ix_(y_ok, x_ok)]
            diverging = q in ("vx", "vy") and stat == "mean"
            if diverging:
                bound = np.nanmax(np.abs(values)) if np.isfinite(values).any() else 1.0
                kwargs = dict(cmap="RdBu_r", vmin=-bound, vmax=bound)
            else:
                kwargs = dict(cmap="viridis")
            mesh = ax.pcolormesh(x, y, values, shading="nearest", **kwargs)
            for line in outline:
                ax.plot(line[:, 0], line[:, 1], color="k", linewidth=1.5)
            unit_text = "mg" if q == "pressure" else "m s⁻¹"
            what = "mean" if stat == "mean" else "fluctuation"
            fig.colorbar(mesh, ax=ax, shrink=0.55, aspect=12, label=f"{label} ({unit_text})")
            ax.set_title(f"{what} of {label}", fontsize=9)
            ax.set_aspect("equal")
            ax.set_xlabel("x (m)", fontsize=8)
            ax.set_ylabel("y (m)", fontsize=8)
            ax.tick_params(labelsize=7)
    n = int(avg["n_field_realizations"].values[i])
    fig.suptitle(f"Coarse-grained fields, {data.describe_point(avg, i)} "
                 f"({n} realizations; fluctuation: s.d. of 1/100 s window averages)",
                 fontsize=10)
    return fig


def field_comparison(avg: xr.Dataset, pair, outlines, quantity: str) -> Figure:
    """One coarse-grained field at two grid points side by side on shared colour scales, as in
    Kondic (2014), Figs. 6–9: mean (top row) and fluctuation (bottom row), one colour bar per
    row, so that a colour means the same number in both panels.

    Parameters
    ----------
    avg : xarray.Dataset
        :func:`analysis.fields.average`.
    pair : (int, int)
        Positions on ``point`` of the two points (e.g. θ = 45° and 60° at one D).
    outlines : (list, list)
        :func:`analysis.fields.hopper_outline` of each point (m).
    quantity : str
        A key of :data:`analysis.fields.QUANTITIES` ("speed", "vx", "vy", "pressure").
    """
    units, label = fields_mod.QUANTITIES[quantity]
    unit_text = "in units of mg" if quantity == "pressure" else "m s⁻¹"
    pair = list(pair)
    grids = []
    for i in pair:
        x, y = avg["field_x"].values[i], avg["field_y"].values[i]
        x_ok, y_ok = np.isfinite(x), np.isfinite(y)
        grids.append((100 * x[x_ok], 100 * y[y_ok], np.ix_(y_ok, x_ok)))
    # The panels share the colour scale, and so the axes: the same cm on both, cropped to the
    # cells some realization visited (the field grid covers the empty space above the fill).
    xs, ys = [], []
    for i, (x, y, cells) in zip(pair, grids):
        seen = np.isfinite(avg[f"{quantity}_mean"].values[i][cells])
        xs.append(x[seen.any(axis=0)])
        ys.append(y[seen.any(axis=1)])
    x_all, y_all = np.concatenate(xs), np.concatenate(ys)
    if x_all.size == 0:
        x_all = np.concatenate([g[0] for g in grids])
        y_all = np.concatenate([g[1] for g in grids])
    walls_x = [100 * line[:, 0] for o in outlines for line in o
               if (100 * line[:, 1] <= y_all.max()).any()]
    x_all = np.concatenate([x_all] + walls_x)
    pad = 0.5 * (np.diff(np.sort(np.unique(x_all)))[:1].sum() or 1.0)
    box = (x_all.min() - pad, x_all.max() + pad, y_all.min() - pad, y_all.max() + pad)
    aspect = (box[3] - box[2]) / (box[1] - box[0])
    panel_w = 3.6
    fig = Figure(figsize=(2 * panel_w + 1.6, 2 * panel_w * min(max(aspect, 0.3), 2.0) + 1.0),
                 layout="constrained")
    axes = fig.subplots(2, 2, squeeze=False, sharex=True, sharey=True)
    titles = [data.describe_point(avg, i) for i in pair]
    for row, stat in enumerate(("mean", "std")):
        values = [avg[f"{quantity}_{stat}"].values[i][g[2]] for i, g in zip(pair, grids)]
        finite = np.concatenate([v[np.isfinite(v)] for v in values])
        if quantity in ("vx", "vy") and stat == "mean":
            bound = float(np.abs(finite).max()) if finite.size else 1.0
            kwargs = dict(cmap="RdBu_r", vmin=-bound, vmax=bound)
        else:
            kwargs = dict(cmap="viridis", vmin=float(finite.min()) if finite.size else 0.0,
                          vmax=float(finite.max()) if finite.size else 1.0)
        for col, (v, (x, y, _), outline) in enumerate(zip(values, grids, outlines)):
            ax = axes[row, col]
            mesh = ax.pcolormesh(x, y, v, shading="nearest", **kwargs)
            for line in outline:
                ax.plot(100 * line[:, 0], 100 * line[:, 1], color="k", linewidth=1.2)
            ax.set_aspect("equal")
            ax.set_xlim(box[0], box[1])
            ax.set_ylim(box[2], box[3])
            ax.set_title(f"{titles[col]}: {'mean' if stat == 'mean' else 'fluctuation'}",
                         fontsize=9)
            ax.tick_params(labelsize=7)
            if row == 1:
                ax.set_xlabel("x (cm)", fontsize=8)
            if col == 0:
                ax.set_ylabel("y (cm)", fontsize=8)
        what = "mean" if stat == "mean" else "fluctuation of"
        fig.colorbar(mesh, ax=axes[row, :], shrink=0.9, aspect=15,
                     label=f"{what} {label} ({unit_text})")
    counts = ", ".join(str(int(avg["n_field_realizations"].values[i])) for i in pair)
    fig.suptitle(f"Coarse-grained {label}, one colour scale per row ({counts} realizations;\n"
                 "fluctuation: s.d. of 1/100 s window averages)", fontsize=10)
    return fig
