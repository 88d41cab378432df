"""The schema of ``campaign.nc``, declared once: every variable with its dimensions, dtype,
units and long name, the task statuses, the field quantities, and :func:`assemble`, the one
function that turns per-task arrays into the dataset.

Both producers of campaign datasets go through :func:`assemble`: the campaign's gather
(:mod:`campaign.dataset`, from the task files) and the synthetic campaigns the analysis is
tested on (:mod:`analysis.synthetic`, from known laws). So the two cannot drift apart, and a
test compares their full headers. docs/dataset.md describes the same schema for readers; a
test checks it against :data:`VARIABLES`.

Conventions (CF-1.10, and what xarray needs to decode them):

- ``status`` is an integer flag variable (``flag_values``, ``flag_meanings``); decode it with
  :func:`status_names`.
- Integers that can be missing (``n_jams`` … of tasks that have not finished, N(t) of those
  tasks) carry ``_FillValue = -1``: xarray reads them as floats with NaN there, so
  ``ds.n_jams.sum()`` counts only what was measured. In memory, :func:`assemble` builds them
  that way too (float64, NaN where missing) with the integer dtype in their encoding.
- Floats that can be missing have ``_FillValue = NaN``; coordinates have none.
- String variables have no ``units``.

This module imports neither the kernel nor MPI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

STATUSES = ("empty", "unjammable", "stalled", "jammed", "time_limit", "jam_target",
            "grain_target", "failed", "pending")
"""Every task status, in the order of their flag values 0 … 8 (``status`` variable)."""

FINISHED_STATUSES = STATUSES[:7]
"""Statuses of a realization that ran to its end: the kernel's final statuses (the others are
``failed``, the task raised, and ``pending``, not run or not finished yet)."""

STATUS_FLAG_VALUES = np.arange(len(STATUSES), dtype=np.int8)

STOP_REASONS = ("fixed_design", "target_met", "jam_bound", "cap", "budget", "not_stopped")
"""Why a task's grid point has the realizations it has, in the order of the ``stop_reason``
flag values 0 … 5: a fixed grid (every realization the grid file asks for); an adaptive
campaign's target met; the upper bound of the jam probability below [target]
jam_probability_bound; the cap max_realizations; the budget spent; not stopped (the adaptive
run was interrupted). See campaign.adaptive."""

STOP_REASON_FLAG_VALUES = np.arange(len(STOP_REASONS), dtype=np.int8)

TARGET_ATTRIBUTES = ("target_statistics", "target_relative_error", "target_min_realizations",
                     "target_min_jams", "target_max_realizations", "target_budget_core_hours",
                     "target_jam_probability_bound", "target_bound_confidence")
"""Global attributes of an adaptive campaign's dataset: its [target] (unset keys absent)."""

MISSING_INTEGER = -1
"""``_FillValue`` of the integer variables that can be missing (no count is negative)."""

FIELD_QUANTITIES = {
    "speed": ("m s-1", "grain speed"),
    "vx": ("m s-1", "horizontal velocity"),
    "vy": ("m s-1", "vertical velocity"),
    "pressure": ("1", "normal force on a grain in units of its weight"),
}
"""Coarse-grained field quantities: name -> (units, long name)."""

BOUNDS_DIM = "nv"
"""Dimension of the two cell edges of a ``bounds`` variable (the name the CF examples use)."""


@dataclass(frozen=True)
class Variable:
    """One variable of the dataset.

    ``dtype`` is the dtype in the file ("str" for strings). ``units`` is None for strings and
    the status flags. ``missing`` marks an integer that can be missing (``_FillValue`` −1,
    float64 with NaN in memory). ``coordinate`` puts it in ``ds.coords``. ``per_task_dims``
    are the dimensions used instead of ``dims`` when the field cells differ between tasks.
    """

    dims: tuple[str, ...]
    dtype: str
    units: str | None
    long_name: str
    missing: bool = False
    coordinate: bool = False
    attrs: Mapping[str, Any] = field(default_factory=dict)
    per_task_dims: tuple[str, ...] | None = None


def _task(dtype, units, long_name, **kw) -> Variable:
    return Variable(("task",), dtype, units, long_name, **kw)


def _field_variables() -> dict[str, Variable]:
    out = {
        "field_x": Variable(("fx",), "f8", "m", "x of the coarse-graining cell centres",
                            coordinate=True, attrs={"bounds": "field_x_bounds", "axis": "X"},
                            per_task_dims=("task", "fx")),
        "field_y": Variable(("fy",), "f8", "m", "y of the coarse-graining cell centres",
                            coordinate=True, attrs={"bounds": "field_y_bounds", "axis": "Y"},
                            per_task_dims=("task", "fy")),
        # CF 7.1: a boundary variable inherits its parent's units and long name; it has none.
        "field_x_bounds": Variable(("fx", BOUNDS_DIM), "f8", None, "",
                                   per_task_dims=("task", "fx", BOUNDS_DIM)),
        "field_y_bounds": Variable(("fy", BOUNDS_DIM), "f8", None, "",
                                   per_task_dims=("task", "fy", BOUNDS_DIM)),
        "field_windows": Variable(("task", "fy", "fx"), "i8", "1",
                                  "number of averaging windows in which the cell held a grain"),
    }
    for q, (units, name) in FIELD_QUANTITIES.items():
        out[f"{q}_mean"] = Variable(("task", "fy", "fx"), "f8", units,
                                    f"{name}, mean over time windows of the window averages")
        out[f"{q}_std"] = Variable(("task", "fy", "fx"), "f8", units,
                                   f"{name}, standard deviation of the window averages")
    return out


VARIABLES: dict[str, Variable] = {
    # coordinates on task
    "task": _task("i8", "1", "task index (one per realization, grid order)", coordinate=True),
    "point": _task("i8", "1", "index of the grid point (unique combination of scene "
                              "parameters)", coordinate=True),
    "realization": _task("i8", "1", "realization index within its grid point",
                         coordinate=True),
    "seed": _task("i8", "1", "random seed of the realization (derived from the root seed)",
                  coordinate=True),
    # per task
    "task_id": _task("str", None, "stable identifier of the task (hash of its scene, index "
                                  "and seed)"),
    "status": _task("i1", None, "outcome of the task",
                    attrs={"flag_values": STATUS_FLAG_VALUES,
                           "flag_meanings": " ".join(STATUSES)}),
    "error": _task("str", None, "failure message of a failed task, else empty"),
    "stop_reason": _task("i1", None, "why the task's grid point stopped getting realizations",
                         attrs={"flag_values": STOP_REASON_FLAG_VALUES,
                                "flag_meanings": " ".join(STOP_REASONS)}),
    "n_grains": _task("i8", "1", "number of grains"),
    "empty_time": _task("f8", "s", "time to empty the hopper, shaking time excluded"),
    "end_time": _task("f8", "s", "simulated time at the end of the run"),
    "shaking_time": _task("f8", "s", "total shaking time"),
    "n_jams": _task("i8", "1", "number of jams", missing=True),
    "final_flow_time": _task("f8", "s", "last flowing interval, not ended by a jam "
                                        "(right-censored survival time)"),
    "final_flow_censored": _task("i8", "1", "1 if final_flow_time is a censored survival "
                                            "interval (the run ended flowing), else 0",
                                 missing=True),
    "mass_flux": _task("f8", "kg s-1", "steady discharge rate between the 10 % and 90 % exit "
                                       "quantiles"),
    "bulk_density": _task("f8", "kg m-2", "areal bulk density of the settled packing"),
    "packing_fraction": _task("f8", "1", "area fraction of the settled packing"),
    "mean_diameter": _task("f8", "m", "mean grain diameter"),
    "grain_mass": _task("f8", "kg", "total mass of the grains"),
    "grains_exited": _task("i8", "1", "grains that left the hopper (every exit of a "
                           "recirculated grain counts)", missing=True),
    "wall_time": _task("f8", "s", "wall-clock time of the discharge"),
    "settle_wall_time": _task("f8", "s", "wall-clock time of settling (0 if the packing was "
                                         "cached)"),
    "packing_settle_wall_time": _task("f8", "s", "wall-clock time the settling of the packing "
                                                 "took where it was settled (this task or the "
                                                 "one that cached it)"),
    "settle_time": _task("f8", "s", "simulated settling time of the packing"),
    "settle_grain_steps": _task("i8", "1", "sum over the settling of grains times time steps, "
                                           "also when the packing came from the cache",
                                missing=True),
    "packing_from_cache": _task("i8", "1", "1 if the settled packing came from the cache, "
                                           "else 0", missing=True),
    "grain_steps_per_second": _task("f8", "s-1", "kernel speed: grains times time steps per "
                                                 "wall second"),
    "max_overlap_fraction": _task("f8", "1", "largest overlap in units of the smaller "
                                             "diameter"),
    "n_steps": _task("i8", "1", "time steps of the discharge", missing=True),
    "grain_steps": _task("i8", "1", "sum over the discharge of grains times time steps",
                         missing=True),
    "time_step": _task("f8", "s", "integration time step"),
    "hertz_collision_time": _task("f8", "s", "Hertzian collision time of two large grains"),
    "rank": _task("i8", "1", "MPI rank that ran the task", missing=True),
    "jam_count": _task("i8", "1", "number of jams of the task stored contiguously on the jam "
                                  "dimension", attrs={"sample_dimension": "jam"}),
    "shake_count": _task("i8", "1", "number of shakes of the task stored contiguously on the "
                                    "shake dimension", attrs={"sample_dimension": "shake"}),
    # jam
    "jam_task": Variable(("jam",), "i8", "1", "index on task of the jam's task"),
    "jam_time": Variable(("jam",), "f8", "s", "time the jam began (last grain fell through "
                                              "the monitor region)"),
    "detection_time": Variable(("jam",), "f8", "s", "time the jam was detected"),
    "survival_time": Variable(("jam",), "f8", "s", "flowing time from the previous unjam (or "
                                                   "opening) to the jam"),
    "shakes": Variable(("jam",), "i8", "1", "shakes the jam took, counted as each starts (so "
                                            "also those of a last jam during whose shakes the "
                                            "hopper emptied; max_shakes for the last jam of an "
                                            "unjammable run)"),
    "jam_grains_remaining": Variable(("jam",), "i8", "1", "grains in the system when the jam "
                                                          "began"),
    "jam_grains_discharged": Variable(("jam",), "i8", "1", "grains discharged since opening "
                                      "when the jam was detected (every exit of a recirculated "
                                      "grain counts)"),
    "arch_size": Variable(("jam",), "i8", "1", "grains of the jam's arch, the lowest chain of "
                          "grains in contact from wall to wall across the opening (0: the "
                          "stored snapshot holds none)", missing=True),
    "arch_span_x": Variable(("jam",), "f8", "m", "horizontal span of the arch vector, its first "
                            "grain's centre to its last's"),
    "arch_span_y": Variable(("jam",), "f8", "m", "vertical span (absolute) of the arch vector"),
    "arch_rim_feet": Variable(("jam",), "i8", "1", "feet of the arch resting on rim particles "
                              "(0, 1 or 2)", missing=True),
    # shake
    "shake_task": Variable(("shake",), "i8", "1", "index on task of the shake's task"),
    "shake_start": Variable(("shake",), "f8", "s", "start time of the shake"),
    "shake_interval": Variable(("shake",), "f8", "s", "time from the end of the previous "
                               "shake (or the opening) to this shake's start, shaking "
                               "excluded: the survival time counted between shakes, the "
                               "monitor's detection lag included"),
    "shake_repeat": Variable(("shake",), "i8", "1", "1 if the shake repeats one of the same "
                             "jam (the flow had not started again), 0 if it is the jam's "
                             "first"),
    # N(t)
    "sample_time": Variable(("sample_time",), "f8", "s", "time since the outlet opened",
                            coordinate=True, attrs={"axis": "T"}),
    "grains_remaining": Variable(("task", "sample_time"), "i4", "1",
                                 "grains in the system, N(t); the last value carried past "
                                 "the end of a run", missing=True),
    # fields (present only when some task recorded them)
    **_field_variables(),
}

FIELD_VARIABLES = tuple(_field_variables())
"""Names of the variables present only when some task recorded fields."""

SCENE_PARAMETERS: dict[str, tuple[str | None, str]] = {
    "n_grains": ("1", "number of grains"),
    "hopper_width": ("m", "clear width of the hopper"),
    "outlet_width": ("m", "clear width of the outlet"),
    "wall_angle": ("degree", "angle of the inclined walls to the horizontal"),
    "wall_particle_diameter": ("m", "diameter of the wall particles"),
    "wall_particle_spacing": ("1", "centre distance of wall particles in wall-particle "
                                   "diameters"),
    "exit_depth": ("m", "depth below the outlet at which grains leave"),
    "small_diameter": ("m", "diameter of the small grains"),
    "large_diameter": ("m", "diameter of the large grains"),
    "small_fraction": ("1", "number fraction of small grains"),
    "thickness": ("m", "disk thickness"),
    "density": ("kg m-3", "grain density"),
    "youngs_modulus": ("Pa", "Young's modulus"),
    "poisson_ratio": ("1", "Poisson ratio"),
    "collision_time": ("s", "collision time of two large grains"),
    "restitution": ("1", "normal restitution between grains"),
    "friction": ("1", "friction coefficient between grains"),
    "wall_restitution": ("1", "normal restitution between grains and walls"),
    "wall_friction": ("1", "friction coefficient between grains and walls"),
    "rim_length": ("m", "length of the outlet's edge (rim) from each rim particle's centre"),
    "rim_angle": ("degree", "inclination of the rim; steeper walls bend to it at the outlet"),
    "rim_friction": ("1", "friction coefficient between grains and the rim's particles"),
    "rim_particle_spacing": ("1", "centre distance of the rim's particles in wall-particle "
                                  "diameters"),
    "friction_model": (None, "friction model (static or kinetic)"),
    "tangential_stiffness_ratio": ("1", "tangential to normal stiffness of the static "
                                        "friction model"),
    "preset": (None, "named numerical setting (none or fast; kernel.scene.PRESETS)"),
    "integrator": (None, "time integrator (gear4 or verlet)"),
    "steps_per_collision": ("1", "time steps per collision time"),
    "check_time_step": ("1", "time step checked against the stability limits (1) or not (0)"),
    "overlap_limit": ("1", "overlap, in units of the smaller diameter, that stops a run as "
                           "unstable"),
    "neighbour_skin": ("1", "Verlet-list skin in small-grain diameters"),
    "max_time": ("s", "simulated time limit"),
    "recirculate": ("1", "1 if grains that leave are put back on the fill (a stationary hopper)"),
    "target_jams": ("1", "jams at which a run ends (0: no target)"),
    "target_grains": ("1", "grains discharged at which a run ends (0: no target)"),
    "settle_speed": ("m s-1", "speed below which the packing counts as settled"),
    "max_settle_time": ("s", "longest allowed settling"),
    "jam_detection": ("1", "jams monitored (1) or not (0)"),
    "jam_check_time": ("s", "time without a falling grain in the monitor region that counts as "
                            "a jam (0: 2 sqrt(d_l/g))"),
    "shaking": ("1", "hopper shaken to unjam (1) or not (0)"),
    "shake_amplitude": ("m", "shake amplitude"),
    "shake_period": ("s", "shake period"),
    "shake_direction": (None, "direction of the shake (vertical or horizontal)"),
    "shake_profile": (None, "wall displacement profile of one shake (smooth or sine)"),
    "max_shakes": ("1", "shakes tried on one jam before the run counts as unjammable"),
    "shake_stalls": ("1", "1 if a stall (no flow, nothing over the opening) is shaken like a "
                          "jam, 0 if it ends the run"),
    "sample_interval": ("s", "N(t) sample interval"),
    "fields": ("1", "coarse-grained fields recorded (1) or not (0)"),
    "field_window": ("s", "coarse-graining time window"),
    "field_cell_size": ("m", "coarse-graining cell size"),
}
"""Scene parameters (kernel.scene.Scene fields) as coordinates on ``task``: name ->
(units or None for strings, long name)."""

ALWAYS_COORDINATES = ("outlet_width", "wall_angle")
"""Scene parameters that are coordinates on ``task`` even when they do not vary."""

RUN_DEPENDENT = ("wall_time", "settle_wall_time", "packing_settle_wall_time",
                 "grain_steps_per_second", "rank", "packing_from_cache")
"""Variables that depend on the machine and the run (timings, rank), not on the physics: they
are the only ones that differ between two runs of the same grid (and the attributes
``started``, ``finished``, ``gathered``, ``host``, ``command_line``, ``history``...)."""

GLOBAL_ATTRIBUTES = {
    "Conventions": "CF-1.10",
    "references": ("L. Kondic, Simulations of two dimensional hopper flow, Granular Matter "
                   "16, 235-242 (2014), doi:10.1007/s10035-013-0473-z"),
}
"""Global attributes every campaign dataset carries, whoever produced it."""

PROVENANCE_ATTRIBUTES = (
    "title", "source", "history", "campaign_name", "hopperflow_version", "git_commit",
    "numba_version", "numpy_version", "mpi4py_version", "mpi_library", "host", "command_line",
    "ranks", "grid_file", "grid_sha256", "root_seed", "started", "finished", "gathered",
    "sessions", "scene_defaults", "grid_axes", "varying_parameters")
"""Global attributes a producer must give :func:`assemble` (docs/dataset.md); more are
allowed (the synthetic campaigns add ``synthetic_truth``)."""

TASK_INPUTS = tuple(name for name, v in VARIABLES.items()
                    if v.dims == ("task",) and name not in ("task", "jam_count",
                                                            "shake_count"))
"""Per-task variables :func:`assemble` needs (``task``, ``jam_count`` and ``shake_count`` it
derives)."""
JAM_INPUTS = tuple(name for name, v in VARIABLES.items() if v.dims == ("jam",))
SHAKE_INPUTS = tuple(name for name, v in VARIABLES.items() if v.dims == ("shake",))
FIELD_INPUTS = ("x_edges", "y_edges", "field_windows") + tuple(
    f"{q}_{s}" for q in FIELD_QUANTITIES for s in ("mean", "std"))


def shake_intervals(shake_start, shakes, shake_period):
    """The survival intervals of one realization counted between shakes, the paper's "time
    between two consecutive jams/shakes": for each shake, the time from the end of the shake
    before it (or the opening) to its start, s, shaking excluded; and whether the shake
    repeats one of the same jam (the flow had not started again).

    Parameters
    ----------
    shake_start : ndarray [n_shakes]
        Start time of each shake, s, in order.
    shakes : ndarray [n_jams]
        Shakes each jam took, in order (their sum is n_shakes).
    shake_period : float
        Duration of one shake, s.

    Returns
    -------
    (interval, repeat) : ndarray [n_shakes] float, ndarray [n_shakes] bool
        The interval ended by each shake includes the monitor's detection lag (the jam's
        survival time plus up to t_check for a jam's first shake; about t_check for a repeat).
    """
    shake_start = np.asarray(shake_start, dtype=float)
    ends = np.concatenate(([0.0], shake_start[:-1] + shake_period))
    repeat = np.ones(shake_start.size, dtype=bool)
    first = np.cumsum(np.concatenate(([0], np.asarray(shakes, dtype=np.int64))))[:-1]
    repeat[first[first < shake_start.size]] = False
    return shake_start - ends, repeat


def sample_times(interval: float, latest: float) -> np.ndarray:
    """The common N(t) axis: 0, Δ, 2Δ, … up to the latest sample of any task, s (the gather's
    and the synthetic campaigns').

    ``interval`` is Δ, the finest sample interval of the campaign, s; ``latest`` the time of
    the latest sample, s (negative for no sample: an empty axis).
    """
    if latest < 0:
        return np.zeros(0)
    # Rounded to 1e-12 s so that a time written in decimal selects its sample:
    # 50 * 0.01 is 0.5000000000000001, and .sel(sample_time=0.5) would miss it.
    return np.round(np.arange(int(round(latest / interval)) + 1) * interval, 12)


def status_codes(names, meanings=STATUSES, what: str = "task status") -> np.ndarray:
    """Flag values (int8) of status names (or of other ``meanings``, e.g.
    :data:`STOP_REASONS`); an unknown name is an error."""
    names = np.asarray(names, dtype=object)
    lookup = {s: i for i, s in enumerate(meanings)}
    unknown = sorted({str(s) for s in names.ravel() if s not in lookup})
    if unknown:
        raise ValueError(f"unknown {what} {', '.join(map(repr, unknown))}: allowed are "
                         f"{', '.join(meanings)}")
    return np.array([lookup[s] for s in names.ravel()], dtype=np.int8).reshape(names.shape)


def status_names(status, meanings=STATUSES) -> np.ndarray:
    """Status names (str array) of a ``status`` variable (DataArray or flag values); with
    ``meanings`` = :data:`STOP_REASONS`, of ``stop_reason``."""
    values = np.asarray(getattr(status, "values", status))
    if values.dtype.kind in "OUS":
        return values.astype(str)
    meanings = np.array(meanings)
    attrs = getattr(status, "attrs", {})
    if "flag_meanings" in attrs:
        meanings = np.array(str(attrs["flag_meanings"]).split())
        flags = np.asarray(attrs["flag_values"])
        lookup = np.full(int(flags.max()) + 1, "", dtype=object)
        lookup[flags] = meanings
        return lookup[values.astype(int)].astype(str)
    return meanings[values.astype(int)]


def assemble(task: Mapping[str, Any], jam: Mapping[str, Any], shake: Mapping[str, Any],
             sample_time, grains_remaining, scene: Mapping[str, Any],
             attrs: Mapping[str, Any], fields: Mapping[str, Any] | None = None,
             scene_parameters=()):
    """The campaign dataset of docs/dataset.md from plain arrays.

    Parameters
    ----------
    task : mapping
        Every name of :data:`TASK_INPUTS`, each a sequence [n_task] in grid order. ``status``
        holds status names (:data:`STATUSES`), ``stop_reason`` names of
        :data:`STOP_REASONS`; the ``missing`` integers hold NaN where a task
        has no value.
    jam, shake : mapping
        :data:`JAM_INPUTS` and :data:`SHAKE_INPUTS`, each [n_jam] or [n_shake], as contiguous
        ragged arrays: ``jam_task`` (``shake_task``) non-decreasing. ``jam_count`` and
        ``shake_count`` are derived from them.
    sample_time : array [n_sample]
        Common time axis of N(t), s.
    grains_remaining : array [n_task, n_sample]
        N(t); NaN for tasks without it.
    scene : mapping
        Scene parameters that are coordinates on ``task`` (name -> [n_task]), in order;
        ``outlet_width`` and ``wall_angle`` at least. Names must be in
        :data:`SCENE_PARAMETERS`.
    fields : mapping, optional
        :data:`FIELD_INPUTS`: cell edges ``x_edges`` [nx + 1] and ``y_edges`` [ny + 1] shared
        by all tasks, or [n_task, nx + 1] and [n_task, ny + 1] (NaN-padded) when the cells
        differ; ``field_windows`` and ``<q>_mean``/``<q>_std`` [n_task, ny, nx].
    attrs : mapping
        Global attributes: every name of :data:`PROVENANCE_ATTRIBUTES` (and any others),
        added to :data:`GLOBAL_ATTRIBUTES`.
    scene_parameters : sequence of str
        Grid parameters that vary (tagged ``scene_parameter``, as are ``outlet_width`` and
        ``wall_angle``).

    Returns
    -------
    xarray.Dataset
        With every variable's attributes and its netCDF encoding (dtype, ``_FillValue``) set.
    """
    import xarray as xr

    _require(task, TASK_INPUTS, "task")
    _require(jam, JAM_INPUTS, "jam")
    _require(shake, SHAKE_INPUTS, "shake")
    missing_attrs = [a for a in PROVENANCE_ATTRIBUTES if a not in attrs]
    if missing_attrs:
        raise ValueError(f"global attributes missing: {', '.join(missing_attrs)}")
    n_task = len(task["status"])
    for name in TASK_INPUTS:
        if len(task[name]) != n_task:
            raise ValueError(f"task variable {name!r} has {len(task[name])} values, status "
                             f"has {n_task}")
    missing_scene = [n for n in ALWAYS_COORDINATES if n not in scene]
    unknown_scene = [n for n in scene if n not in SCENE_PARAMETERS]
    if missing_scene or unknown_scene:
        raise ValueError(f"scene coordinates: missing {missing_scene}, unknown {unknown_scene}"
                         f" (allowed: {', '.join(SCENE_PARAMETERS)})")

    values: dict[str, tuple[tuple[str, ...], np.ndarray]] = {}
    for name in TASK_INPUTS:
        values[name] = (("task",), task[name])
    values["task"] = (("task",), np.arange(n_task))
    values["status"] = (("task",), status_codes(task["status"]))
    values["stop_reason"] = (("task",), status_codes(task["stop_reason"], STOP_REASONS,
                                                     "stop reason"))
    for group, names, count in ((jam, JAM_INPUTS, "jam_count"),
                                (shake, SHAKE_INPUTS, "shake_count")):
        owner = np.asarray(group[names[0]], dtype=np.int64)
        dim = VARIABLES[names[0]].dims[0]
        if owner.size and (np.any(np.diff(owner) < 0) or owner.min() < 0
                           or owner.max() >= n_task):
            raise ValueError(f"{names[0]} must be non-decreasing task indices in [0, {n_task})"
                             f" (a contiguous ragged array on {dim!r})")
        for name in names:
            if len(group[name]) != owner.size:
                raise ValueError(f"{dim} variable {name!r} has {len(group[name])} values, "
                                 f"{names[0]} has {owner.size}")
            values[name] = ((dim,), group[name])
        values[count] = (("task",), np.bincount(owner, minlength=n_task))
    sample_time = np.asarray(sample_time, dtype=float)
    values["sample_time"] = (("sample_time",), sample_time)
    values["grains_remaining"] = (("task", "sample_time"),
                                  np.asarray(grains_remaining, dtype=float).reshape(
                                      n_task, sample_time.size))
    if fields is not None:
        values.update(_field_values(fields, n_task))

    variables = {name: _variable(name, dims, array) for name, (dims, array) in values.items()}
    tagged = set(scene_parameters) | set(ALWAYS_COORDINATES)
    for name, column in scene.items():
        if name in VARIABLES:
            # A schema variable (n_grains) stays what the schema says; it is tagged only.
            variables[name].attrs["scene_parameter"] = name
            continue
        array = np.asarray(list(column))
        if array.dtype.kind in "US":
            array = array.astype(object)
        units, long_name = SCENE_PARAMETERS[name]
        var = xr.Variable(("task",), array, {"long_name": long_name})
        if units is not None and array.dtype.kind != "O":
            var.attrs["units"] = units
        if name in tagged:
            var.attrs["scene_parameter"] = name
        var.encoding["_FillValue"] = None  # a coordinate has no missing values (CF 5)
        variables[name] = var

    coord_names = (["task", "point", "realization", "seed"]
                   + [n for n in scene if n not in VARIABLES]
                   + [n for n in ("sample_time", "field_x", "field_y") if n in variables])
    coords = {n: variables[n] for n in coord_names}
    data = {n: v for n, v in variables.items() if n not in coords}
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update(GLOBAL_ATTRIBUTES)
    ds.attrs.update(attrs)
    return ds


def _require(group: Mapping[str, Any], names, what: str) -> None:
    missing = [n for n in names if n not in group]
    unknown = [n for n in group if n not in names]
    if missing or unknown:
        raise ValueError(f"{what} variables: missing {missing}, unknown {unknown} "
                         f"(the schema's are {', '.join(names)})")


def _variable(name: str, dims: tuple[str, ...], array):
    """An xarray Variable with the schema's dtype, attributes and encoding."""
    import xarray as xr

    spec = VARIABLES[name]
    allowed = (spec.dims, spec.per_task_dims)
    if dims not in allowed:
        raise ValueError(f"{name} on {dims}, the schema has {spec.dims}")
    encoding: dict[str, Any] = {}
    if spec.dtype == "str":
        data = np.asarray([str(v) for v in np.asarray(array, dtype=object).ravel()],
                          dtype=object).reshape(np.shape(array))
    elif spec.missing:
        data = np.asarray(array, dtype=float)
        finite = data[np.isfinite(data)]
        if np.any(finite != np.round(finite)) or np.any(finite < 0):
            raise ValueError(f"{name} must hold non-negative integers or NaN (missing)")
        encoding = {"dtype": np.dtype(spec.dtype), "_FillValue": MISSING_INTEGER}
    elif spec.dtype.startswith("i"):
        data = np.asarray(array)
        if data.dtype.kind == "f" and not np.all(np.isfinite(data)):
            raise ValueError(f"{name} has missing values, which the schema does not allow")
        data = data.astype(spec.dtype)
    else:
        data = np.asarray(array, dtype=spec.dtype)
        # Cell centres and edges are NaN-padded when the cells differ between tasks; the
        # other coordinates are never missing and get no _FillValue (CF 5).
        padded = name.startswith(("field_x", "field_y"))
        encoding = {"_FillValue": None if spec.coordinate and not padded else math.nan}
    attrs: dict[str, Any] = {}
    if spec.long_name:
        attrs["long_name"] = spec.long_name
    if spec.units is not None:
        attrs["units"] = spec.units
    # Copies, so that editing one dataset's attributes cannot change the schema.
    attrs.update({k: v.copy() if isinstance(v, np.ndarray) else v for k, v in spec.attrs.items()})
    var = xr.Variable(dims, data, attrs)
    var.encoding.update(encoding)
    return var


def _field_values(fields: Mapping[str, Any], n_task: int) -> dict[str, Any]:
    _require(fields, FIELD_INPUTS, "field")
    x_edges = np.asarray(fields["x_edges"], dtype=float)
    y_edges = np.asarray(fields["y_edges"], dtype=float)
    shared = x_edges.ndim == 1
    out: dict[str, Any] = {}
    for axis, edges, dim in (("x", x_edges, "fx"), ("y", y_edges, "fy")):
        lower, upper = edges[..., :-1], edges[..., 1:]
        lead = (dim,) if shared else ("task", dim)
        out[f"field_{axis}"] = (lead, 0.5 * (lower + upper))
        out[f"field_{axis}_bounds"] = ((*lead, BOUNDS_DIM), np.stack([lower, upper], axis=-1))
    for name in FIELD_INPUTS[2:]:
        out[name] = (("task", "fy", "fx"), fields[name])
    return out
