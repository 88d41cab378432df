"""Pictures of a jam from its stored snapshot (kernel.arches): the outlet, the arch, the forces.

Grains are disks of their true diameters, light grey; the arch's grains are coloured (the
feet darker), wall particles dark grey and rim particles dark red; each contact is a line
between the centres whose width grows with its normal force, in units of a large grain's
weight. Nothing is re-run: a picture takes the time of reading one task file.
"""

from __future__ import annotations

import math
import textwrap

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.figure import Figure

from kernel.arches import Arch, Jam
from kernel.scene import GRAVITY

CM = 100.0
GRAIN_COLOR = "0.85"
ARCH_COLOR = "#f28e2b"
FOOT_COLOR = "#c8570e"
WALL_COLOR = "0.35"
RIM_COLOR = "#8b1a1a"
FORCE_COLOR = "#1f4e9c"


def draw_jam(ax, jam: Jam, arch: Arch, wall_diameter: float, weight: float,
             outlet_width: float | None = None, legend=False) -> None:
    """Draw ``jam`` on ``ax`` (axes in cm). ``weight``: the force unit of the contact lines'
    widths, N (a large grain's weight); ``wall_diameter`` in m. ``legend``: True on the axes,
    a figure to put it at the figure's top right."""
    colours = np.array([GRAIN_COLOR] * len(jam.xy), dtype=object)
    if arch.size:
        colours[arch.grains] = ARCH_COLOR
        colours[[arch.grains[0], arch.grains[-1]]] = FOOT_COLOR
    if len(jam.wall_xy):
        wall_colours = np.where(jam.wall_rim, RIM_COLOR, WALL_COLOR)
        d = np.full(len(jam.wall_xy), wall_diameter * CM)
        ax.add_collection(EllipseCollection(d, d, 0.0, units="xy", offsets=jam.wall_xy * CM,
                                            offset_transform=ax.transData,
                                            facecolors=wall_colours, edgecolors="none"))
    if len(jam.xy):
        d = jam.diameter * CM
        ax.add_collection(EllipseCollection(d, d, 0.0, units="xy", offsets=jam.xy * CM,
                                            offset_transform=ax.transData,
                                            facecolors=list(colours), edgecolors="0.4",
                                            linewidths=0.4))
    segments, widths = [], []
    for (a, b), fn in zip(jam.pairs, jam.normal_force):
        if fn <= 0.0:
            continue
        end = jam.xy[b] if b >= 0 else jam.wall_xy[-1 - b]
        segments.append([jam.xy[a] * CM, end * CM])
        # Width ∝ √force: a chain ten times the weight stands out without hiding the rest.
        widths.append(0.6 * math.sqrt(fn / weight))
    if segments:
        ax.add_collection(LineCollection(segments, linewidths=np.clip(widths, 0.3, 5.0),
                                         colors=FORCE_COLOR, alpha=0.85, capstyle="round"))
    everything = np.concatenate([jam.xy, jam.wall_xy]) if len(jam.wall_xy) else jam.xy
    if len(everything):
        pad = wall_diameter * CM
        lo, hi = everything.min(axis=0) * CM - pad, everything.max(axis=0) * CM + pad
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    if outlet_width is not None:  # the opening D, from edge to edge of the rim particles
        half = 0.5 * outlet_width * CM
        ax.plot([-half, half], [0.0, 0.0], color="0.5", lw=1.0, ls="--", zorder=0)
    if legend is not None and legend is not False:
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch

        handles = [Patch(color=ARCH_COLOR, label="arch"), Patch(color=FOOT_COLOR, label="feet"),
                   Patch(color=WALL_COLOR, label="wall"), Patch(color=RIM_COLOR, label="rim"),
                   Line2D([], [], color=FORCE_COLOR, lw=0.6 * math.sqrt(10.0),
                          label="contact, 10 weights")]
        target = ax if legend is True else legend  # a figure: the legend beside the text
        kwargs = ({"loc": "upper right"} if legend is True
                  else {"loc": "upper right", "bbox_to_anchor": (0.99, 0.995)})
        target.legend(handles=handles, fontsize=7, framealpha=0.9, **kwargs)


def arch_caption(arch: Arch) -> str:
    if not arch.size:
        return "no arch across the opening in the snapshot"
    feet = {0: "both on wall", 1: "one on rim", 2: "both on rim"}[arch.rim_feet]
    return (f"arch of {arch.size} grains, span {arch.span_x * CM:.2f} × {arch.span_y * CM:.2f} "
            f"cm, feet {feet}")


def jam_picture(jam: Jam, arch: Arch, *, wall_diameter: float, grain_mass: float,
                outlet_width: float, title: str, path, dpi: float = 150.0):
    """Write one jam's picture (PNG or PDF) to ``path``; ``grain_mass`` (kg) sets the force
    unit, its weight."""
    lines = [wrapped for line in title.splitlines() for wrapped in textwrap.wrap(line, 64)]
    lines.append(arch_caption(arch))
    # The panel takes the snapshot's aspect (equal scales), the figure the panel's height.
    everything = np.concatenate([jam.xy, jam.wall_xy]) if len(jam.wall_xy) else jam.xy
    extent = np.ptp(everything, axis=0) + 2 * wall_diameter if len(everything) else (1, 1)
    panel_w = 5.5
    panel_h = panel_w * float(extent[1]) / float(extent[0])
    text_h = max(0.2 + 0.16 * len(lines), 1.05)  # the legend's height at least
    fig = Figure(figsize=(6.4, panel_h + text_h + 0.65))
    FigureCanvasAgg(fig)
    height = fig.get_figheight()
    ax = fig.add_axes((0.1, 0.55 / height, panel_w / 6.4, panel_h / height))
    draw_jam(ax, jam, arch, wall_diameter, grain_mass * GRAVITY, outlet_width, legend=fig)
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("y (cm), outlet at 0")
    fig.text(0.04, 1.0 - 0.12 / height, "\n".join(lines), fontsize=8.5,
             va="top", linespacing=1.3)
    fig.savefig(path, dpi=dpi)
    return fig
