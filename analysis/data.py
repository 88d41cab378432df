"""Reading a campaign dataset (docs/dataset.md): tasks, grid points and the ragged jam log.

Every estimator in :mod:`analysis` starts from the same few questions about a dataset: which
tasks have finished, which grid point each belongs to, what the scene parameters of a point are,
and which jams belong to which task. They are answered here once, so that the estimators agree
on them.

Grid points are described by an ``xarray.Dataset`` on the dimension ``point`` whose
coordinates are the scene parameters that vary over the grid (``outlet_width``, ``wall_angle``
and any others, under their scene names). Every estimator returns results on that dimension.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import xarray as xr

from campaign.schema import FINISHED_STATUSES, status_names

#: Coordinates on ``task`` that identify a realization rather than a scene parameter.
_NON_SCENE_COORDS = ("task", "realization", "seed", "point")

def open_campaign(path: str | Path) -> xr.Dataset:
    """Open ``<output>/campaign.nc`` (or a path to the file itself) fully into memory.

    Loading into memory closes the file at once, so a campaign that is still running can
    rewrite it.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "campaign.nc"
    if not path.exists():
        raise FileNotFoundError(f"no campaign dataset at {path} (run `campaign gather` first)")
    with xr.open_dataset(path) as ds:
        return ds.load()


def finished_mask(ds: xr.Dataset) -> xr.DataArray:
    """Boolean [task]: the task ran to its end (not ``failed``, not ``pending``)."""
    names = status_names(ds["status"])
    return xr.DataArray(np.isin(names, FINISHED_STATUSES), dims=ds["status"].dims,
                        coords=ds["status"].coords)


def status_counts(ds: xr.Dataset) -> dict[str, int]:
    """Number of tasks in each status, e.g. ``{"empty": 40, "failed": 1, "pending": 3}``."""
    values, counts = np.unique(status_names(ds["status"]), return_counts=True)
    return {str(v): int(c) for v, c in zip(values, counts)}


def grid_parameters(ds: xr.Dataset) -> list[str]:
    """Names of the scene parameters that are coordinates on ``task`` (vary over the grid), and
    of the tagged scene variables (``n_grains``) when they vary.

    ``outlet_width`` and ``wall_angle`` come first (always present), the others follow in the
    dataset's order.
    """
    names = [
        str(name) for name, coord in ds.coords.items()
        if coord.dims == ("task",) and name not in _NON_SCENE_COORDS
    ]
    # A scene parameter that is also a result variable (n_grains) stays a variable, tagged
    # with its name; when it varies it is a grid axis like the coordinates.
    names += [str(name) for name, var in ds.data_vars.items()
              if var.dims == ("task",) and var.attrs.get("scene_parameter") == name
              and np.unique(var.values).size > 1]
    first = [n for n in ("outlet_width", "wall_angle") if n in names]
    return first + [n for n in names if n not in first]


def points(ds: xr.Dataset) -> xr.Dataset:
    """The grid points: a Dataset on ``point`` with the grid parameters as coordinates.

    Also carries ``n_tasks`` (realizations in the grid) and ``n_finished`` (finished ones), so
    that every table can say how much of a point has run.
    """
    names = grid_parameters(ds)
    per_task = xr.Dataset({**{name: ds[name].variable for name in names},
                           "n_tasks": ("task", np.ones(ds.sizes["task"], np.int64)),
                           "n_finished": ("task", finished_mask(ds).values)})
    by_point = per_task.groupby(xr.DataArray(ds["point"].values.astype(np.int64), dims="task",
                                             name="point"))
    first = by_point.first(skipna=False)  # a grid parameter has one value per point
    counts = by_point.sum()
    coords = {"point": first["point"].values}
    coords.update({name: ("point", first[name].values, dict(ds[name].attrs)) for name in names})
    return xr.Dataset(
        {
            "n_tasks": ("point", counts["n_tasks"].values,
                        {"units": "1", "long_name": "realizations in the grid"}),
            "n_finished": ("point", counts["n_finished"].values,
                           {"units": "1", "long_name": "finished realizations"}),
        },
        coords=coords,
    )


def grid_parameters_of_points(pts: xr.Dataset) -> list[str]:
    """Names of the grid parameters carried by a result on ``point``."""
    return [str(n) for n in pts.coords if n != "point" and pts[n].dims == ("point",)]


def tasks_of_point(ds: xr.Dataset, point: int, finished_only: bool = True) -> np.ndarray:
    """Indices on ``task`` of the tasks of one grid point (finished ones by default)."""
    mask = ds["point"].values.astype(int) == int(point)
    if finished_only:
        mask &= finished_mask(ds).values
    return np.flatnonzero(mask)


def jams_of_tasks(ds: xr.Dataset, tasks: np.ndarray) -> np.ndarray:
    """Indices on ``jam`` of the jams of the given tasks (indices on ``task``).

    Uses the contiguous ragged layout (task k's jams are the ``jam_count[k]`` after those of
    tasks < k), which makes one task's jams a slice; falls back to matching ``jam_task``.
    """
    if "jam_task" not in ds or ds.sizes.get("jam", 0) == 0:
        return np.zeros(0, dtype=int)
    tasks = np.atleast_1d(np.asarray(tasks, dtype=int))
    if "jam_count" in ds:
        counts = ds["jam_count"].values.astype(int)
        if counts.sum() == ds.sizes["jam"]:
            ends = np.cumsum(counts)
            starts = ends - counts
            if tasks.size == 1:
                return np.arange(starts[tasks[0]], ends[tasks[0]])
            return np.concatenate([np.arange(starts[k], ends[k]) for k in tasks]) \
                if tasks.size else np.zeros(0, dtype=int)
    return np.flatnonzero(np.isin(ds["jam_task"].values.astype(int), tasks))


def jammed_intervals(ds: xr.Dataset, task: int) -> np.ndarray:
    """[n_jams, 2] simulated-time intervals (s) during which a task was not flowing.

    A jam begins at ``jam_time``; the next flowing interval begins at the next jam's
    ``jam_time − survival_time`` or, for the last jam, at ``end_time − final_flow_time``.
    Between the two lie the detection delay and the shakes. An unjammable or jammed run's last
    jam lasts to the end of the run.
    """
    jams = jams_of_tasks(ds, np.array([task]))
    if jams.size == 0:
        return np.zeros((0, 2))
    jam_time = ds["jam_time"].values[jams]
    survival = ds["survival_time"].values[jams]
    order = np.argsort(jam_time)
    jam_time, survival = jam_time[order], survival[order]
    end_time = float(ds["end_time"].values[task])
    final_flow = float(ds["final_flow_time"].values[task])
    restart = np.empty_like(jam_time)
    restart[:-1] = jam_time[1:] - survival[1:]
    restart[-1] = end_time - final_flow if final_flow > 0 else end_time
    return np.column_stack([jam_time, np.maximum(restart, jam_time)])


def scene_defaults(ds: xr.Dataset) -> dict:
    """The scene parameters common to all tasks (global attribute ``scene_defaults``)."""
    text = ds.attrs.get("scene_defaults", "{}")
    try:
        return dict(json.loads(text)) if isinstance(text, str) else {}
    except json.JSONDecodeError:
        return {}


def scene_of_point(ds: xr.Dataset, pts: xr.Dataset, point_index: int) -> dict:
    """Scene parameters of one grid point: the defaults updated with the point's coordinates.

    ``point_index`` is a position on ``pts.point``; values are plain Python numbers.
    """
    scene = scene_defaults(ds)
    for name in grid_parameters(ds):
        value = pts[name].values[point_index]
        scene[name] = value.item() if hasattr(value, "item") else value
    return scene


def recirculating(ds: xr.Dataset, pts: xr.Dataset) -> np.ndarray:
    """On ``pts.point``: whether each grid point is a recirculating hopper (docs/model.md,
    "Recirculating hopper"), whose N stays at its fill, rather than a discharge."""
    return np.array([bool(scene_of_point(ds, pts, i).get("recirculate", False))
                     for i in range(pts.sizes["point"])], bool)


RUN_LENGTH_PARAMETERS = ("max_time", "target_jams", "target_grains")
"""Scene parameters that say how long a realization runs, not what it simulates. In a
recirculating hopper the jams per grain, the flux and the survival times of points that
differ only in them are measurements of one stationary outlet (a stop by the clock or by a
count does not depend on what comes after it), so they lie on one curve, and such a parameter
is never joined with D into one axis. A discharge cut short measures only its early part:
its points are put on one curve too, so compare discharges of one length there. Tables
still show them."""


def curve_parameters(pts: xr.Dataset, along: str = "outlet_width") -> list[str]:
    """The grid parameters that tell one curve against ``along`` from another: all but
    ``along`` and the :data:`RUN_LENGTH_PARAMETERS`."""
    return [n for n in grid_parameters_of_points(pts)
            if n != along and n not in RUN_LENGTH_PARAMETERS]


def group_points(pts: xr.Dataset, along: str = "outlet_width") -> list[np.ndarray]:
    """Positions on ``point`` grouped by every grid parameter except ``along`` and the
    :data:`RUN_LENGTH_PARAMETERS`.

    For a fit against outlet width (jam probability, Beverloo) each group is one curve: one
    wall angle (and one restitution, friction, ... when those vary too). Within a group the
    positions are sorted by ``along``.
    """
    others = curve_parameters(pts, along)
    positions = np.arange(pts.sizes["point"])
    if not others:
        groups = [positions]
    else:
        # xarray leaves out a NaN label (grid values never are NaN; say so if one is) and orders
        # the groups by value, where the curves keep the grid's order (of their first point).
        blank = [n for n in others if pts[n].dtype.kind == "f" and np.isnan(pts[n].values).any()]
        if blank:
            raise ValueError(f"cannot group points: grid parameter(s) {', '.join(blank)} "
                             "have NaN values")
        groups = sorted((positions[members] for members in pts.groupby(others).groups.values()),
                        key=lambda members: members[0])
    return [members[np.argsort(pts[along].values[members])] for members in groups]


def curve_coordinates(pts: xr.Dataset, groups, along: str = "outlet_width") -> dict:
    """Coordinates on ``curve`` of the curves ``groups`` (from :func:`group_points`): every grid
    parameter but ``along`` and the run-length ones, with the value of the curve's first point
    (equal on the curve)."""
    first = np.array([g[0] for g in groups])
    return {name: ("curve", pts[name].values[first], dict(pts[name].attrs))
            for name in curve_parameters(pts, along)}


def describe_point(pts: xr.Dataset, i: int) -> str:
    """Human-readable label of one grid point, e.g. ``"D = 3 cm, θ = 60°, restitution = 0.5"``."""
    names = [name for name in pts.coords if name != "point" and pts[name].dims == ("point",)]
    return value_label(names, [pts[name].values[i] for name in names])


def point_label_dict(pts: xr.Dataset, i: int) -> dict:
    """Grid coordinates of one point as a JSON-ready dict."""
    out = {"point": int(pts["point"].values[i])}
    for name in pts.coords:
        if name != "point" and pts[name].dims == ("point",):
            out[str(name)] = plain(pts[name].values[i])
    return out


def _hashable(value):
    """A grid value as a dictionary key: a plain Python scalar, NaN as the string "nan"."""
    value = plain(value)
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    return value


def plain(value):
    if isinstance(value, np.generic):
        return value.item()
    return value


def _fmt(value) -> str:
    value = plain(value)
    if isinstance(value, float):
        return f"{value:.3g}"
    return str(value)


def pad_groups(groups) -> np.ndarray:
    """Index lists of unequal length as one [n_groups, longest] int array padded with −1
    (the ``curve_points`` variables of the fits)."""
    width = max(len(g) for g in groups) if groups else 0
    out = np.full((len(groups), width), -1, dtype=np.int64)
    for i, g in enumerate(groups):
        out[i, :len(g)] = g
    return out


# --- axes of a grid ---------------------------------------------------------------------------

#: Scene parameters of the grains' and walls' material and of the wall's make-up: the
#: parameters of Kondic (2014), Tables 1–2, for which the report gives a table of results.
MATERIAL_PARAMETERS = (
    "restitution", "friction", "wall_restitution", "wall_friction", "friction_model",
    "wall_particle_diameter", "wall_particle_spacing", "tangential_stiffness_ratio",
    "youngs_modulus", "poisson_ratio", "collision_time", "density")

_SYMBOLS = {"outlet_width": "D", "wall_angle": "θ", "restitution": "e", "friction": "μ",
            "wall_restitution": "e_w", "wall_friction": "μ_w"}


class Axis:
    """One independent direction of a grid: a parameter, or several that co-vary.

    Parameters that change together over the points (each value of one goes with exactly one
    value of the other, as when a ``[[grid]]`` table per wall model sets both the wall
    friction and the wall-particle spacing) are one axis: tabulating or plotting them against
    each other would show the same points twice over.

    Attributes
    ----------
    parameters : tuple of str
        Scene parameter names, in the dataset's order.
    keys : list of tuple
        Per point (position on ``point``), the parameters' values.
    """

    def __init__(self, parameters, keys):
        self.parameters = tuple(parameters)
        self.keys = [tuple(k) for k in keys]

    @property
    def name(self) -> str:
        """``"wall_angle"``, or ``"wall_particle_spacing + wall_friction"`` for a joint axis."""
        return " + ".join(self.parameters)

    @property
    def values(self) -> list[tuple]:
        """The distinct values: sorted when the axis is numeric, else in grid order (the
        order of the ``[[grid]]`` tables, which is the order the user chose)."""
        distinct = list(dict.fromkeys(self.keys))
        return sorted(distinct) if self.numeric else distinct

    @property
    def numeric(self) -> bool:
        """One numeric parameter: it can be a coordinate axis of a plot."""
        return len(self.parameters) == 1 and all(
            isinstance(k[0], (int, float)) and not isinstance(k[0], bool) for k in self.keys)

    def coordinate(self, i: int) -> float:
        """The plotted value of point ``i`` (cm for an outlet width)."""
        value = float(self.keys[i][0])
        return 100 * value if self.parameters == ("outlet_width",) else value

    @property
    def axis_label(self) -> str:
        """Axis label with units, e.g. ``"outlet width D (cm)"``."""
        if self.parameters == ("outlet_width",):
            return "outlet width D (cm)"
        if self.parameters == ("wall_angle",):
            return "wall angle θ (°)"
        return ", ".join(p.replace("_", " ") + (f" {_SYMBOLS[p]}" if p in _SYMBOLS else "")
                         for p in self.parameters)

    def label(self, i: int) -> str:
        """The value of point ``i`` as text, e.g. ``"θ = 60°"``,
        ``"wall_particle_spacing = 0.5, wall_friction = 0.2"``."""
        return value_label(self.parameters, self.keys[i])

    def value_label(self, key) -> str:
        return value_label(self.parameters, key)

    @property
    def is_material(self) -> bool:
        return any(p in MATERIAL_PARAMETERS for p in self.parameters)


def value_label(parameters, key) -> str:
    """``("outlet_width", "wall_angle"), (0.03, 60)`` → ``"D = 3 cm, θ = 60°"``."""
    parts = []
    for name, value in zip(parameters, key):
        if name == "outlet_width":
            parts.append(f"D = {100 * float(value):.3g} cm")
        elif name == "wall_angle":
            parts.append(f"θ = {float(value):.3g}°")
        else:
            parts.append(f"{name} = {_fmt(value)}")
    return ", ".join(parts)


def grid_axes(pts: xr.Dataset) -> tuple[list[Axis], dict]:
    """The independent axes of a result on ``point`` and the parameters that do not vary.

    Returns
    -------
    (axes, fixed)
        ``axes``: the parameters taking more than one value, co-varying ones joined into one
        :class:`Axis`, outlet width first, wall angle next, the others in the dataset's order,
        and those of :data:`RUN_LENGTH_PARAMETERS` alone last (how long a realization ran is
        never the abscissa while what it simulates varies).
        ``fixed``: parameter name → its single value (e.g. D of a grid at one outlet width).
    """
    names = grid_parameters_of_points(pts)
    n = pts.sizes["point"]
    column = {p: [_hashable(pts[p].values[i]) for i in range(n)] for p in names}
    fixed = {p: plain(pts[p].values[0]) for p in names if len(set(column[p])) <= 1}
    varying = [p for p in names if p not in fixed]
    groups: list[list[str]] = []
    for p in varying:
        for group in groups:
            q = group[0]
            if (p in RUN_LENGTH_PARAMETERS) != (q in RUN_LENGTH_PARAMETERS):
                continue  # a [[grid]] table per D with its own max_time keeps D an axis
            joint = len(set(zip(column[p], column[q])))
            if joint == len(set(column[p])) == len(set(column[q])):
                group.append(p)
                break
        else:
            groups.append([p])
    groups.sort(key=lambda g: g[0] in RUN_LENGTH_PARAMETERS)  # stable: the order otherwise
    axes = [Axis(g, list(zip(*(column[p] for p in g)))) for g in groups]
    return axes, fixed


def fixed_text(fixed: dict) -> str:
    """The parameters that do not vary over a grid, as ``"D = 2.7 cm, θ = 60°"``."""
    return value_label(list(fixed), list(fixed.values()))
