"""The arches of a campaign's jams: statistics per grid point, their distributions against the
outlet width, and a gallery drawn from the snapshots in the task files (kernel.arches).

An arch is the lowest chain of grains in contact from wall to wall across the opening at the
jam's detection; its size is its number of grains, its arch vector runs from its first grain's
centre to its last's (To & Lai, Phys. Rev. E 66, 011308 (2002)). Jams whose task file stored
no snapshot (written by an earlier version) are left out and counted as such.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from . import data
from .figures import _colours

CM = 100.0
GALLERY_POINTS = 6
"""Points (rows) of the gallery at most: the smallest outlets first, where arches are many."""
GALLERY_ARCHES = 4
"""Jams drawn per point: the first ones of its first realizations."""


def has_arches(ds: xr.Dataset) -> bool:
    return "arch_size" in ds and bool(np.isfinite(ds["arch_size"].values).any())


def arch_table(ds: xr.Dataset) -> xr.Dataset:
    """Per grid point: ``n_jams``, ``n_stored`` (jams with a snapshot), ``n_arches`` (an arch
    found in it), mean and standard error of ``arch_size`` (grains), ``arch_span_x`` and
    ``arch_span_y`` (m), and ``rim_feet`` (mean number of the two feet on rim particles)."""
    pts = data.points(ds)
    n = pts.sizes["point"]
    names = ("arch_size", "arch_span_x", "arch_span_y", "arch_rim_feet")
    out = {k: np.zeros(n, np.int64) for k in ("n_jams", "n_stored", "n_arches")}
    for name in names:
        out[name] = np.full(n, np.nan)
        out[name + "_se"] = np.full(n, np.nan)
    for i, point in enumerate(pts["point"].values):
        jams = data.jams_of_tasks(ds, data.tasks_of_point(ds, point))
        size = ds["arch_size"].values[jams].astype(float)
        out["n_jams"][i] = jams.size
        out["n_stored"][i] = np.isfinite(size).sum()
        found = size > 0
        out["n_arches"][i] = found.sum()
        for name in names:
            v = ds[name].values[jams].astype(float)[found]
            if v.size:
                out[name][i] = v.mean()
            if v.size > 1:
                out[name + "_se"][i] = v.std(ddof=1) / math.sqrt(v.size)
    result = xr.Dataset(coords=pts.coords)
    units = {"arch_size": "1", "arch_span_x": "m", "arch_span_y": "m", "arch_rim_feet": "1"}
    for key, value in out.items():
        result[key] = ("point", value, {"units": units.get(key.removesuffix("_se"), "1")})
    return result


def _outlet_groups(ds: xr.Dataset):
    """(outlet width in cm, the jams of its points) for every outlet width, ascending."""
    pts = data.points(ds)
    widths = pts["outlet_width"].values if "outlet_width" in pts else np.zeros(pts.sizes["point"])
    out = []
    for width in np.unique(widths):
        members = pts["point"].values[widths == width]
        tasks = np.concatenate([data.tasks_of_point(ds, p) for p in members])
        out.append((float(width) * CM, data.jams_of_tasks(ds, np.sort(tasks))))
    return out


def distributions(ds: xr.Dataset) -> Figure:
    """Three panels against the outlet width D: the distribution of arch sizes at each D, the
    mean size, and the mean spans of the arch vector (cm), each mean with its standard
    error; all points of one D pooled."""
    groups = _outlet_groups(ds)
    fig = Figure(figsize=(12.0, 4.0), layout="constrained")
    ax_hist, ax_size, ax_span = fig.subplots(1, 3)
    colours = _colours(len(groups))
    widths, size_mean, size_se, span = [], [], [], {"x": ([], []), "y": ([], [])}
    largest = 1
    for (width, jams), colour in zip(groups, colours):
        size = ds["arch_size"].values[jams].astype(float)
        found = size > 0
        if not found.any():
            continue
        n = size[found].astype(int)
        largest = max(largest, int(n.max()))
        counts = np.bincount(n)
        k = np.flatnonzero(counts)
        ax_hist.plot(k, counts[k] / n.size, "o-", color=colour, ms=4,
                     label=f"D = {width:.3g} cm ({n.size})")
        widths.append(width)
        size_mean.append(n.mean())
        size_se.append(n.std(ddof=1) / math.sqrt(n.size) if n.size > 1 else np.nan)
        for axis in ("x", "y"):
            v = ds[f"arch_span_{axis}"].values[jams].astype(float)[found] * CM
            span[axis][0].append(v.mean())
            span[axis][1].append(v.std(ddof=1) / math.sqrt(v.size) if v.size > 1 else np.nan)
    ax_hist.set_xlabel("grains in the arch")
    ax_hist.set_ylabel("fraction of the arches")
    ax_hist.set_xlim(0.5, largest + 0.5)
    ax_hist.xaxis.get_major_locator().set_params(integer=True)
    ax_hist.set_title("Arch size distribution (arches per D)", fontsize=10)
    if widths:
        ax_hist.legend(fontsize=7)
    ax_size.errorbar(widths, size_mean, yerr=size_se, fmt="o-", color="C0", capsize=3)
    ax_size.set_xlabel("outlet width D (cm)")
    ax_size.set_ylabel("mean grains in the arch")
    ax_size.set_title("Arch size (± s.e.)", fontsize=10)
    for axis, style, label in (("x", "o-", "horizontal"), ("y", "s--", "vertical")):
        ax_span.errorbar(widths, span[axis][0], yerr=span[axis][1], fmt=style, capsize=3,
                         label=f"{label} span")
    if widths:
        # The line span = D; at a single outlet a short dash marks it (a line of one point is
        # not drawn).
        reach = (np.array([min(widths) - 0.5, max(widths) + 0.5]) if len(widths) == 1
                 else np.array([min(widths), max(widths)]))
        ax_span.plot(reach, reach, ":", color="0.5", label="span = D")
    ax_span.set_xlabel("outlet width D (cm)")
    ax_span.set_ylabel("arch vector span (cm)")
    ax_span.set_title("Arch vector, first to last grain (± s.e.)", fontsize=10)
    ax_span.legend(fontsize=7)
    for ax in (ax_size, ax_span):
        if len(widths) == 1:  # one outlet: a single column, not a degenerate axis
            ax.set_xlim(widths[0] - 0.5, widths[0] + 0.5)
    for ax in (ax_hist, ax_size, ax_span):
        ax.grid(alpha=0.3)
    return fig


def gallery_items(ds: xr.Dataset, tasks_dir: Path) -> list[tuple[int, list]]:
    """(point index, [(realization, jam index in its task, Jam, Arch), ...]) for up to
    GALLERY_POINTS points, the smallest outlets first, GALLERY_ARCHES jams each, read from the
    task files' snapshots."""
    import h5py

    from kernel.arches import find_arch, jam_snapshot

    pts = data.points(ds)
    order = np.argsort(pts["outlet_width"].values, kind="stable") \
        if "outlet_width" in pts else np.arange(pts.sizes["point"])
    rows = []
    for i in order:
        items = []
        for task in data.tasks_of_point(ds, pts["point"].values[i]):
            n_jams = int(ds["jam_count"].values[task])
            if not n_jams:
                continue
            path = Path(tasks_dir) / f"{ds['task_id'].values[task]}.h5"
            try:
                with h5py.File(path, "r") as h5:
                    group = h5["result/arch_snapshots"]
                    snaps = {k: group[k][()] for k in group}
            except (OSError, KeyError):
                continue  # no file here, or written before snapshots were stored
            for k in range(n_jams):
                if len(items) == GALLERY_ARCHES:
                    break
                if not (snaps["arch_grains"][:, 0] == k).any():
                    continue
                jam = jam_snapshot(snaps, k)
                items.append((int(ds["realization"].values[task]), k, jam, find_arch(jam)))
            if len(items) == GALLERY_ARCHES:
                break
        if items:
            rows.append((int(i), items))
        if len(rows) == GALLERY_POINTS:
            break
    return rows


def gallery(ds: xr.Dataset, rows, wall_diameter: float, weight: float) -> Figure:
    """A row of jams per point (:func:`gallery_items`), each panel its outlet and arch drawn
    as ``campaign show --jam`` draws it; ``weight`` (N) is the force unit of the contacts."""
    from view.jam import draw_jam

    pts = data.points(ds)
    n_cols = max(len(items) for _, items in rows)
    fig = Figure(figsize=(2.9 * n_cols, 2.55 * len(rows)), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(rows), n_cols, squeeze=False))
    for r, (i, items) in enumerate(rows):
        width = float(pts["outlet_width"].values[i]) if "outlet_width" in pts else None
        for c in range(n_cols):
            ax = axes[r, c]
            if c >= len(items):
                ax.set_axis_off()
                continue
            realization, k, jam, arch = items[c]
            draw_jam(ax, jam, arch, wall_diameter, weight, width)
            caption = (f"{arch.size} grains, {arch.span_x * CM:.2f} × {arch.span_y * CM:.2f} cm"
                       if arch.size else "no arch found")
            ax.set_title(f"r{realization} jam {k}: {caption}", fontsize=8)
            ax.tick_params(labelsize=7)
            if c == 0:
                ax.set_ylabel(f"{data.describe_point(pts, i)}\ny (cm)", fontsize=8)
            if r == len(rows) - 1:
                ax.set_xlabel("x (cm)", fontsize=8)
    return fig
