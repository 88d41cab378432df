"""``campaign calibrate FILE.toml``: fit scene parameters to measured statistics, in waves.

A calibration file is a grid file whose axes are replaced by a box of parameters and a list of
observations (docs/calibration.md)::

    [campaign]      name, output, seed, realizations (replicates of each new design point)
    [scene]         scene parameters common to every run
    [parameters.wall_friction]          one table per calibrated scene parameter
    low = 0.2
    high = 1.0
    scale = "linear"                    # or "log"
    [[observation]]                     # one per measured statistic
    outlet_width = 0.027                # the scene point it was measured at (as in [[grid]])
    statistic = "jams_per_realization"  # STATISTICS
    uncertainty = "poisson"             # or standard_error = <number>
    count = 261
    realizations = 40
    discrepancy = 0.1                   # optional model discrepancy, a fraction of the value
    [calibration]                       # optional: CALIBRATION_KEYS

Each wave (analysis.history_matching) is an ordinary campaign in ``<output>/wave-NN/``: a
generated grid file with one ``[[grid]]`` table per design point and observation scene point,
its own root seed (so that replicates of a point in a later wave are new realizations), run by
:func:`campaign.run.run_campaign` on every rank. A wave therefore has the campaign's store,
resume after kill -9, progress and cost estimate; a killed calibration resumes the wave it was
in, and finished waves are read back, never rerun. Rank 0 plans each wave from the datasets
of the earlier ones (deterministically: the same files give the same next wave), writes its
``wave.json`` (which run is which design point) and then its ``grid.toml``; a wave whose grid
file exists is never planned again.

Statistics (:data:`STATISTICS`), estimated per design point from its finished realizations at
one observation's scene point (all waves pooled) together with the variance of the estimate:

- ``empty_time``, ``mass_flux``: means over realizations, variance s²/r; emulated on a log
  scale;
- ``jams_per_realization``: mean jam count, variance max(s², mean)/r (a Poisson floor);
  ``jam_probability``: jams per grain discharged; ``jam_rate``: jams per second of flow (the
  cheap proxy of a short run, ``max_time`` at the observation's point), Poisson variance;
  all three emulated on a square-root scale, on which a Poisson count's variance is 1/(4E);
- ``mean_survival``: the algebraic mean of the survival times in a stated ``convention``
  (:data:`CONVENTIONS`), variance s²/n over the n intervals; log scale.
"""

from __future__ import annotations

import json
import math
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from analysis import history_matching as hmx
from campaign.grid import (CampaignSettings, GridError, _campaign_settings, load_toml,
                           read_toml_file)

STATISTICS = {
    "empty_time": ("log", "s", "mean time to empty the hopper"),
    "mass_flux": ("log", "kg s-1", "mean steady mass flux"),
    "jams_per_realization": ("sqrt", "1", "mean number of jams per realization"),
    "jam_probability": ("sqrt", "1", "jams per grain discharged"),
    "jam_rate": ("sqrt", "s-1", "jams per second of flow (works on short runs)"),
    "mean_survival": ("log", "s", "algebraic mean survival time, in a stated convention"),
}
"""Statistic -> (emulation scale, units, description)."""

CONVENTIONS = {
    "jams": "between jams, the final interval (to the end of the run) left out",
    "jams_with_final": "between jams, the final interval included",
    "shakes": "between shakes (a repeated shake ends an interval too), final left out",
    "shakes_with_final": "between shakes, the final interval included",
}

TOP_KEYS = ("campaign", "scene", "parameters", "observation", "calibration")
PARAMETER_KEYS = ("low", "high", "scale")
OBSERVATION_KEYS = ("name", "statistic", "convention", "value", "standard_error", "uncertainty",
                    "count", "realizations", "exposure", "discrepancy")
CALIBRATION_KEYS: dict[str, tuple[type, Any, str]] = {
    "design_points": (int, 12, "new design points per wave, >= 3"),
    "max_waves": (int, 4, "most waves, >= 1"),
    "cutoff": (float, 3.0, "implausibility above which a point is ruled out, > 0"),
    "implausibility": (str, "max", "which implausibility over the observations decides: "
                                   "'max' or 'second' (the second largest)"),
    "stop_shrinkage": (float, 0.8, "stop when a wave keeps more than this fraction of the "
                                   "previous wave's space, in (0, 1]"),
    "replicate_fraction": (float, 0.25, "share of a later wave's realizations spent on more "
                                        "replicates of earlier points, in [0, 1)"),
    "budget_core_hours": (float, None, "core-hours the whole calibration may spend, > 0"),
    "candidates": (int, 16384, "Sobol' points on which the space left is measured, "
                               "256 ... 1048576"),
}


@dataclass(frozen=True)
class Observation:
    """One measured statistic at one scene point."""

    name: str
    statistic: str
    point: tuple[tuple[str, Any], ...]
    value: float
    variance: float
    convention: str | None = None
    discrepancy: float = 0.0
    floor_variance: float = 0.0
    """Least variance on the emulation scale (that of a Poisson count of zero)."""

    @property
    def transform(self) -> str:
        return STATISTICS[self.statistic][0]

    @property
    def units(self) -> str:
        return STATISTICS[self.statistic][1]

    def target(self) -> hmx.Target:
        return hmx.Target.of(self.name, self.value, self.variance, self.transform,
                             self.discrepancy, self.floor_variance)


@dataclass(frozen=True)
class Calibration:
    """A validated calibration file."""

    path: Path
    text: str
    settings: CampaignSettings
    scene: dict[str, Any]
    parameters: tuple[hmx.Parameter, ...]
    observations: tuple[Observation, ...]
    waves: hmx.Settings
    cutoff: float = 3.0
    order: int = 1

    @property
    def scene_points(self) -> list[tuple[tuple[str, Any], ...]]:
        """The distinct scene points of the observations, in order of first mention."""
        return list(dict.fromkeys(o.point for o in self.observations))

    @property
    def output(self) -> Path:
        return self.settings.output


def is_calibration(path: Path) -> bool:
    """Whether a TOML file is a calibration file (it has [parameters]) rather than a grid."""
    try:
        return "parameters" in tomllib.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False


def load_calibration(path: str | Path, output: Path | None = None) -> Calibration:
    """Read and validate a calibration file; raise :class:`~campaign.grid.GridError` naming the
    key and line of the first problem."""
    path = Path(path)
    return parse_calibration(read_toml_file(path, "calibration file"), path, output)


def parse_calibration(text: str, path: str | Path = "calibration.toml",
                      output: Path | None = None) -> Calibration:
    from kernel.scene import Scene, SceneError, did_you_mean

    path = Path(path)
    where = str(path)
    data, locate = load_toml(text, where)

    def error(message, table=None, key=None, index=None):
        line = locate.find(table, key, index)
        if line is None:
            line = locate.find(table, None, index) if table else locate.find(key)
        name = f"{table}.{key}" if table and key else (key or table)
        return GridError(message, key=name, line=line, path=where)

    for key in data:
        if key not in TOP_KEYS:
            raise error(f"unknown table or key '{key}'{did_you_mean(key, TOP_KEYS)}; allowed: "
                        "[campaign], [scene], [parameters.NAME], [[observation]], "
                        "[calibration]", key=key)
    campaign = data.get("campaign")
    if not isinstance(campaign, dict):
        raise GridError("missing [campaign] table; it needs realizations = <int> (replicates "
                        "of each design point) and seed = <int>", key="campaign", path=where)
    settings = _campaign_settings(campaign, path, error)
    if output is not None:
        settings = CampaignSettings(**{**settings.__dict__, "output": Path(output)})

    base = data.get("scene", {})
    if not isinstance(base, dict):
        raise error("'scene' must be a table: [scene]", key="scene")
    names = Scene.parameter_names()
    for key in base:
        if key not in names:
            raise error(f"[scene] {key}: unknown scene parameter{did_you_mean(key, names)}",
                        "scene", key)
    try:
        Scene.from_dict(base)
    except SceneError as exc:
        raise error(f"[scene] {exc}", "scene", exc.key) from None

    # [parameters.NAME]
    raw = data.get("parameters")
    if not isinstance(raw, dict) or not raw:
        raise error("[parameters] needs at least one table [parameters.NAME] with low, high "
                    "(and scale = 'linear' or 'log'), NAME a scene parameter", key="parameters")
    defaults = Scene().to_dict()
    parameters = []
    for name, spec in raw.items():
        table = f"parameters.{name}"
        if name not in names:
            raise error(f"[{table}]: unknown scene parameter{did_you_mean(name, names)}",
                        table)
        if isinstance(defaults[name], bool) or not isinstance(defaults[name], float):
            raise error(f"[{table}]: {name} is not a real-valued scene parameter; only those "
                        "can be calibrated", table)
        if name in base:
            raise error(f"[{table}]: {name} is also set in [scene]; a calibrated parameter "
                        "comes from the box", table)
        if not isinstance(spec, dict):
            raise error(f"[{table}] must be a table with low, high and scale", table)
        for key in spec:
            if key not in PARAMETER_KEYS:
                raise error(f"[{table}] {key}: unknown key{did_you_mean(key, PARAMETER_KEYS)};"
                            f" allowed: {', '.join(PARAMETER_KEYS)}", table, key)
        for key in ("low", "high"):
            v = spec.get(key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise error(f"[{table}] {key}: must be a finite number, got {v!r}", table,
                            key if key in spec else None)
        low, high = float(spec["low"]), float(spec["high"])
        if not low < high:
            raise error(f"[{table}] high: must be above low ({low:g}), got {high:g}", table,
                        "high")
        scale = spec.get("scale", "linear")
        if scale not in hmx.SCALES:
            raise error(f"[{table}] scale: must be 'linear' or 'log', got {scale!r}", table,
                        "scale")
        if scale == "log" and low <= 0:
            raise error(f"[{table}] low: a log scale needs low > 0, got {low:g}", table, "low")
        parameters.append(hmx.Parameter(name, low, high, scale))

    # [[observation]]
    raw = data.get("observation")
    if not isinstance(raw, list) or not raw or not all(isinstance(t, dict) for t in raw):
        raise error("needs at least one [[observation]] table (a scene point, a statistic, "
                    "its value and uncertainty)", key="observation")
    observations = []
    calibrated = {p.name for p in parameters}
    for index, table in enumerate(raw):
        observations.append(_observation(table, index, base, calibrated, names, error))
    labels = [o.name for o in observations]
    for o in observations:
        if labels.count(o.name) > 1:
            raise error(f"[[observation]] name: {o.name!r} is used twice; names must be unique",
                        "observation", "name")

    # [calibration]
    raw = data.get("calibration", {})
    if not isinstance(raw, dict):
        raise error("'calibration' must be a table: [calibration]", key="calibration")
    values = {}
    for key, value in raw.items():
        if key not in CALIBRATION_KEYS:
            raise error(f"[calibration] {key}: unknown key{did_you_mean(key, CALIBRATION_KEYS)};"
                        f" allowed: {', '.join(CALIBRATION_KEYS)}", "calibration", key)
        kind, _, description = CALIBRATION_KEYS[key]
        ok = (isinstance(value, str) if kind is str else
              not isinstance(value, bool) and isinstance(value, int) if kind is int else
              not isinstance(value, bool) and isinstance(value, (int, float)))
        if not ok:
            raise error(f"[calibration] {key}: {description}; got {value!r}", "calibration",
                        key)
        values[key] = float(value) if kind is float else value
    get = {k: values.get(k, d) for k, (_, d, _) in CALIBRATION_KEYS.items()}
    checks = {"design_points": get["design_points"] >= 3, "max_waves": get["max_waves"] >= 1,
              "cutoff": get["cutoff"] > 0, "implausibility": get["implausibility"] in
              ("max", "second"), "stop_shrinkage": 0 < get["stop_shrinkage"] <= 1,
              "replicate_fraction": 0 <= get["replicate_fraction"] < 1,
              "budget_core_hours": get["budget_core_hours"] is None
              or get["budget_core_hours"] > 0, "candidates": 256 <= get["candidates"] <= 2**20}
    for key, ok in checks.items():
        if not ok:
            raise error(f"[calibration] {key}: {CALIBRATION_KEYS[key][2]}; got "
                        f"{get[key]!r}", "calibration", key)
    if get["implausibility"] == "second" and len(observations) < 2:
        raise error("[calibration] implausibility: 'second' needs at least two observations",
                    "calibration", "implausibility")
    if settings.realizations < 2 and any(STATISTICS[o.statistic][0] == "log"
                                         for o in observations):
        raise error("[campaign] realizations: a mean statistic needs at least 2 replicates "
                    "per design point (its variance is estimated from them)", "campaign",
                    "realizations")
    waves = hmx.Settings(design_points=get["design_points"],
                         realizations=settings.realizations, max_waves=get["max_waves"],
                         stop_shrinkage=get["stop_shrinkage"],
                         replicate_fraction=get["replicate_fraction"],
                         budget_core_hours=get["budget_core_hours"],
                         candidates=get["candidates"])
    cal = Calibration(path, text, settings, dict(base), tuple(parameters), tuple(observations),
                      waves, get["cutoff"], 2 if get["implausibility"] == "second" else 1)
    _check_box(cal, error)
    _check_points(cal, error)
    return cal


def _check_points(cal: Calibration, error) -> None:
    """Before any run: two observations at one scene written two ways (they would make one
    wave grid point twice), and statistics their scene cannot measure (an emulator of nothing
    would rule nothing out, or everything)."""
    from campaign.grid import identity_scene
    from kernel.scene import Scene

    centre = {p.name: float(p.from_unit(0.5)) for p in cal.parameters}
    seen: dict[str, tuple] = {}
    for point in cal.scene_points:
        scene = Scene.from_dict({**cal.scene, **dict(point), **centre})
        key = json.dumps(identity_scene(scene.to_dict()), sort_keys=True, default=str)
        index = next(i for i, o in enumerate(cal.observations) if o.point == point)
        if key in seen:
            first = next(o.name for o in cal.observations if o.point == seen[key])
            raise error(f"[[observation]] {cal.observations[index].name!r} is at the same "
                        f"scene as {first!r}, written differently; write its keys the same "
                        "way", "observation", None, index)
        seen[key] = point
        for j, o in enumerate(cal.observations):
            if o.point != point:
                continue
            jams = o.statistic in ("jams_per_realization", "jam_probability", "jam_rate") \
                or o.statistic == "mean_survival"
            if jams and not scene.jam_detection:
                raise error(f"[[observation]] {o.name!r} statistic: {o.statistic} needs jams, "
                            "and jam_detection is off at its scene", "observation",
                            "statistic", j)
            if (o.convention or "").startswith("shakes") and not scene.shaking:
                raise error(f"[[observation]] {o.name!r} convention: {o.convention} counts "
                            "shakes, and shaking is off at its scene", "observation",
                            "convention", j)


def _observation(table, index, base, calibrated, names, error) -> Observation:
    from kernel.scene import did_you_mean

    label = f"[[observation]] #{index + 1}"

    def fail(message, key=None):
        return error(f"{label} {key + ': ' if key else ''}{message}", "observation", key, index)

    point = {}
    for key, value in table.items():
        if key in OBSERVATION_KEYS:
            continue
        if key not in names:
            raise fail(f"unknown key{did_you_mean(key, OBSERVATION_KEYS + tuple(names))}; "
                       f"allowed: {', '.join(OBSERVATION_KEYS)} and scene parameters (the "
                       "point the statistic was measured at)", key)
        if key in calibrated:
            raise fail("is a calibrated parameter ([parameters]); an observation's point may "
                       "not fix it", key)
        if key in base:
            raise fail("also set in [scene]; give it either there or here", key)
        if isinstance(value, list):
            raise fail(f"one value per observation, not a list (got {value!r}); give one "
                       "[[observation]] per point", key)
        point[key] = value
    statistic = table.get("statistic")
    if not isinstance(statistic, str) or statistic not in STATISTICS:
        raise fail(f"must be one of {', '.join(STATISTICS)}, got {statistic!r}", "statistic")
    convention = table.get("convention")
    if statistic == "mean_survival":
        if not isinstance(convention, str) or convention not in CONVENTIONS:
            raise fail(f"mean_survival needs convention = one of {', '.join(CONVENTIONS)} "
                       f"(how survival times are counted), got {convention!r}", "convention")
    elif convention is not None:
        raise fail(f"only mean_survival has a convention, not {statistic}", "convention")
    transform = STATISTICS[statistic][0]
    uncertainty = table.get("uncertainty")
    floor = 0.0
    if uncertainty is not None:
        if not isinstance(uncertainty, str) or uncertainty != "poisson":
            raise fail(f"must be 'poisson' (or give standard_error instead), got "
                       f"{uncertainty!r}", "uncertainty")
        if transform != "sqrt":
            raise fail(f"'poisson' is for counts (jams_per_realization, jam_probability, "
                       f"jam_rate); give {statistic} a standard_error", "uncertainty")
        if "standard_error" in table:
            raise fail("give either uncertainty = 'poisson' or standard_error, not both",
                       "standard_error")
        count = table.get("count")
        if isinstance(count, bool) or not isinstance(count, int) or count < 0:
            raise fail(f"a whole number >= 0 (the events observed) is needed with 'poisson', "
                       f"got {count!r}", "count")
        divisor_key = "exposure" if statistic == "jam_rate" else "realizations"
        if statistic == "jam_probability":
            divisor_key = "exposure"
        divisor = table.get(divisor_key)
        what = {"realizations": "the realizations the count was observed over",
                "exposure": "seconds of flow (jam_rate) or grains discharged "
                            "(jam_probability) the count was observed over"}[divisor_key]
        if isinstance(divisor, bool) or not isinstance(divisor, (int, float)) or divisor <= 0:
            raise fail(f"must be > 0 with 'poisson' ({what}), got {divisor!r}", divisor_key)
        value = count / divisor
        given = table.get("value", value)
        if isinstance(given, bool) or not isinstance(given, (int, float)):
            raise fail(f"must be a number (count/{divisor_key}), got {given!r}", "value")
        if not math.isclose(float(given), value, rel_tol=1e-3):
            raise fail(f"{table['value']!r} disagrees with count/{divisor_key} = {value:.6g}; "
                       "give one or the other", "value")
        variance = max(count, 0) / divisor**2
        floor = 1.0 / (4.0 * divisor)
    else:
        se = table.get("standard_error")
        if isinstance(se, bool) or not isinstance(se, (int, float)) or not se > 0:
            raise fail(f"needs standard_error = <number > 0> (in {STATISTICS[statistic][1]}) "
                       f"or uncertainty = 'poisson' with count and realizations; got "
                       f"{se!r}", "standard_error")
        value = table.get("value")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise fail(f"must be a number (the observed {statistic}), got {value!r}", "value")
        value, variance = float(value), float(se) ** 2
    if transform == "log" and not value > 0:
        raise fail(f"{statistic} must be > 0, got {value!r}", "value")
    if transform == "sqrt" and value < 0:
        raise fail(f"{statistic} must be >= 0, got {value!r}", "value")
    discrepancy = table.get("discrepancy", 0.0)
    if isinstance(discrepancy, bool) or not isinstance(discrepancy, (int, float)) \
            or not 0 <= discrepancy < 10:
        raise fail(f"a relative standard deviation >= 0 (0.1: 10 % of the value), got "
                   f"{discrepancy!r}", "discrepancy")
    name = table.get("name")
    if name is None:
        where = " ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                         for k, v in sorted(point.items()))
        name = f"{statistic}{'/' + convention if convention else ''} at {where or 'scene'}"
    elif not isinstance(name, str) or not name.strip():
        raise fail(f"must be a non-empty string, got {name!r}", "name")
    return Observation(name, statistic, tuple(sorted(point.items())), float(value),
                       float(variance), convention, float(discrepancy), floor)


def _check_box(cal: Calibration, error) -> None:
    """Every observation's scene must be valid at the box's corners and centre, checked before
    any run (the kernel's own ranges: a friction below 0, a width above the hopper)."""
    import itertools

    from kernel.scene import Scene, SceneError

    d = len(cal.parameters)
    corners = list(itertools.product(*[(0.0, 1.0)] * d))
    if len(corners) > 64:  # too many: every pair's four corners, the others at the centre
        corners = [tuple([0.0] * d), tuple([1.0] * d)]
        for i, j in itertools.combinations(range(d), 2):
            for a, b in itertools.product((0.0, 1.0), repeat=2):
                u = [0.5] * d
                u[i], u[j] = a, b
                corners.append(tuple(u))
    corners.append(tuple([0.5] * d))
    for index, o in enumerate(cal.observations):
        for u in corners:
            values = {p.name: float(p.from_unit(c)) for p, c in zip(cal.parameters, u)}
            try:
                Scene.from_dict({**cal.scene, **dict(o.point), **values})
            except SceneError as exc:
                at = ", ".join(f"{k} = {v:g}" for k, v in values.items())
                table = f"parameters.{exc.key}" if exc.key in values else "observation"
                raise error(f"{exc} (at {at}, for observation {o.name!r}); narrow the box or "
                            "change the point", table, None if exc.key in values else exc.key,
                            None if exc.key in values else index) from None


# --- estimates ------------------------------------------------------------------------------------
def estimate_mean(values):
    """Sample mean of per-realization (or per-interval) values and the variance of that mean,
    s²/n; NaN with fewer than two finite values. Returns (value, variance, floor = 0, units =
    n), the units being what the variance is pooled over (analysis.history_matching)."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if values.size < 2:
        return math.nan, math.nan, 0.0, 0
    return float(values.mean()), float(values.var(ddof=1) / values.size), 0.0, values.size


def estimate_counts(counts):
    """Mean count per realization and its variance: the rate of :func:`estimate_rate` with one
    unit of exposure per realization, i.e. the larger of the Poisson mean/r and the sample
    variance over the realizations s²/r (overdispersion); floor on the square-root scale
    1/(4r), what a zero count still says; units r."""
    counts = np.atleast_1d(np.asarray(counts, dtype=float))
    return estimate_rate(counts, np.ones(counts.size))


def estimate_rate(count, exposure):
    """A rate count/exposure and its variance; floor 1/(4 exposure); units: the exposure.

    Scalars (totals): the Poisson variance count/exposure². Arrays (one count and exposure per
    realization): the larger of that and the ratio estimator's n/(n−1) Σ(c_i − R e_i)²/E²,
    so that jams that come in clusters (a jam, a shake, another jam) widen the variance as
    they do for jams per realization."""
    counts = np.atleast_1d(np.asarray(count, dtype=float))
    exposures = np.atleast_1d(np.asarray(exposure, dtype=float))
    ok = np.isfinite(counts) & np.isfinite(exposures)
    counts, exposures = counts[ok], exposures[ok]
    total, e = float(counts.sum()), float(exposures.sum())
    if not e > 0:
        return math.nan, math.nan, 0.0, 0
    rate = total / e
    variance = total / e**2
    n = counts.size
    if n >= 2:
        spread = n / (n - 1) * float(np.sum((counts - rate * exposures) ** 2)) / e**2
        variance = max(variance, spread)
    return rate, variance, 1.0 / (4.0 * e), e


@dataclass
class Records:
    """Per-realization results of one design point at one scene point, pooled over waves."""

    n_jams: list = field(default_factory=list)
    flowing_time: list = field(default_factory=list)
    grains_exited: list = field(default_factory=list)
    empty_time: list = field(default_factory=list)
    mass_flux: list = field(default_factory=list)
    intervals: dict = field(default_factory=lambda: {c: [] for c in CONVENTIONS})

    def add_point(self, ds, point: int) -> None:
        """The finished tasks of grid point ``point`` of a wave's dataset."""
        from analysis import data, survival

        tasks = data.tasks_of_point(ds, point)
        if tasks.size == 0:
            return
        iv = survival.intervals(ds, point)
        shaken = survival.shake_intervals_of(ds, point)
        self.n_jams += ds["n_jams"].values[tasks].astype(float).tolist()
        self.flowing_time += iv.flow_duration.astype(float).tolist()
        self.grains_exited += ds["grains_exited"].values[tasks].astype(float).tolist()
        self.empty_time += ds["empty_time"].values[tasks].astype(float).tolist()
        self.mass_flux += ds["mass_flux"].values[tasks].astype(float).tolist()
        self.intervals["jams"] += iv.observed.tolist()
        self.intervals["jams_with_final"] += iv.observed.tolist() + iv.censored.tolist()
        self.intervals["shakes"] += shaken.tolist()
        self.intervals["shakes_with_final"] += shaken.tolist() + iv.censored.tolist()

    @property
    def realizations(self) -> int:
        return len(self.n_jams)

    def estimate(self, o: Observation) -> tuple[float, float, float, float]:
        """(value, variance, floor, units) of the observation's statistic, natural scale."""
        r = self.realizations
        if r == 0:
            return math.nan, math.nan, 0.0, 0
        jams = np.asarray(self.n_jams, float)
        if o.statistic == "empty_time":
            times = np.asarray(self.empty_time, float)
            if not np.isfinite(times).all():
                # Some runs did not empty (stopped jammed, or at max_time): the mean of the
                # others would be biased short. Not measured here.
                return math.nan, math.nan, 0.0, 0
            return estimate_mean(times)
        if o.statistic == "mass_flux":
            return estimate_mean(self.mass_flux)
        if o.statistic == "jams_per_realization":
            return estimate_counts(jams)
        if o.statistic == "jam_rate":
            return estimate_rate(jams, np.asarray(self.flowing_time, float))
        if o.statistic == "jam_probability":
            return estimate_rate(jams, np.asarray(self.grains_exited, float))
        return estimate_mean(self.intervals[o.convention])


# --- waves on disk ----------------------------------------------------------------------------
def wave_dir(cal: Calibration, k: int) -> Path:
    return cal.output / f"wave-{k + 1:02d}"


def wave_seed(cal: Calibration, k: int) -> int:
    """Root seed of wave k: a later wave's replicates of a point are new realizations."""
    return int(np.random.SeedSequence([cal.settings.seed, k]).generate_state(1, np.uint64)[0]
               % (2**63))


def toml_value(v: Any) -> str:
    """One value as TOML (for the generated grid files)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return json.dumps(str(v))


def wave_grid_text(cal: Calibration, k: int, entries: list[dict]) -> str:
    """The generated grid file of wave k: one [[grid]] table per (entry, scene point)."""
    s = cal.settings
    lines = [f"# wave {k + 1} of the calibration {cal.path} (generated; do not edit)",
             "[campaign]", f"name = {json.dumps(f'{s.name}-wave-{k + 1:02d}')}",
             f"seed = {wave_seed(cal, k)}", f"realizations = {s.realizations}",
             f"checkpoint_interval = {s.checkpoint_interval!r}",
             f"progress_interval = {s.progress_interval!r}",
             f"service_interval = {s.service_interval!r}", ""]
    if cal.scene:
        lines.append("[scene]")
        lines += [f"{key} = {toml_value(v)}" for key, v in sorted(cal.scene.items())]
        lines.append("")
    for entry in entries:
        for point in cal.scene_points:
            lines.append("[[grid]]")
            lines.append(f"realizations = {int(entry['realizations'])}")
            values = {**entry["parameters"], **dict(point)}
            lines += [f"{key} = [{toml_value(v)}]" for key, v in values.items()]
            lines.append("")
    return "\n".join(lines)


def write_wave(cal: Calibration, k: int, hm: hmx.HistoryMatch, plan: hmx.Plan,
               runs: hmx.Runs | None) -> Path:
    """wave.json (which run each [[grid]] table is) and then grid.toml, atomically."""
    from campaign.store import atomic_write_text

    entries = []
    n_old = 0 if runs is None else len(runs.u)
    for i, extra in enumerate(plan.replicates):
        if extra > 0:
            entries.append({"run": i, "u": runs.u[i].tolist(), "realizations": int(extra)})
    for j, u in enumerate(plan.new_points):
        entries.append({"run": n_old + j, "u": [float(v) for v in u],
                        "realizations": cal.settings.realizations})
    for e in entries:
        values = hm.from_unit(np.asarray(e["u"]))[0]
        e["parameters"] = {p.name: float(v) for p, v in zip(cal.parameters, values)}
    where = wave_dir(cal, k)
    where.mkdir(parents=True, exist_ok=True)
    atomic_write_text(where / "wave.json", json.dumps(
        {"format": "hopperflow-wave-1", "wave": k + 1, "entries": entries,
         "scene_points": [dict(p) for p in cal.scene_points]}, indent=1) + "\n")
    atomic_write_text(where / "grid.toml", wave_grid_text(cal, k, entries))
    return where


def wave_finished(where: Path) -> bool:
    """Whether a wave's campaign ran to its end (some realizations may have failed) and its
    dataset is written."""
    from campaign.store import Store, read_status

    store = Store(where)
    status = read_status(store.status_path) or {}
    return status.get("state") in ("complete", "failures") and store.dataset_path.exists()


@dataclass
class State:
    """Everything rank 0 knows: the waves read back, the runs' records and estimates."""

    cal: Calibration
    hm: hmx.HistoryMatch
    records: list[list[Records]] = field(default_factory=list)
    """[run][scene point]"""
    u: list = field(default_factory=list)
    cost: list = field(default_factory=list)
    """[run] the kernel's estimated core-seconds of one replicate (every scene point). Not the
    measured wall time: the next wave must follow from the files alone (a rerun of the same
    calibration plans the same waves), and a shared machine's timings depend on its load."""
    core_seconds: float = 0.0
    wave_rows: list[dict] = field(default_factory=list)

    def add_wave(self, where: Path) -> None:
        from analysis.data import open_campaign

        info = json.loads((where / "wave.json").read_text())
        ds = open_campaign(where)
        n_points = len(self.cal.scene_points)
        spent = float(np.nansum(ds["wall_time"].values + ds["settle_wall_time"].values))
        self.core_seconds += spent
        before = len(self.records)
        for t, entry in enumerate(info["entries"]):
            run = entry["run"]
            while len(self.records) <= run:
                self.records.append([Records() for _ in range(n_points)])
                self.u.append(None)
                self.cost.append(None)
            if self.u[run] is None:
                self.u[run] = entry["u"]
                self.cost[run] = expected_replicate_cost(self.cal, at=entry["parameters"])
            for s in range(n_points):
                self.records[run][s].add_point(ds, t * n_points + s)
        new = sum(1 for e in info["entries"] if e["run"] >= before)
        self.wave_rows.append({"wave": info["wave"], "design_points": new,
                               "replicated_points": len(info["entries"]) - new,
                               "realizations": int(ds.sizes["task"]),
                               "core_hours": spent / 3600.0})

    def runs(self) -> hmx.Runs:
        cal = self.cal
        point_of = [cal.scene_points.index(o.point) for o in cal.observations]
        values = np.full((len(self.records), len(cal.observations)), np.nan)
        variances = np.full_like(values, np.nan)
        units = np.zeros_like(values)
        for i, recs in enumerate(self.records):
            for j, o in enumerate(cal.observations):
                value, var, floor, n = recs[point_of[j]].estimate(o)
                if math.isfinite(value) and math.isfinite(var):
                    values[i, j], variances[i, j] = hmx.to_scale(value, var, o.transform, floor)
                    units[i, j] = n
        reps = np.array([min(r.realizations for r in recs) for recs in self.records])
        return hmx.Runs(np.array(self.u, float), reps, values, variances,
                        np.array(self.cost, float), units)


def targets(cal: Calibration) -> list[hmx.Target]:
    return [o.target() for o in cal.observations]


def expected_replicate_cost(cal: Calibration, rate: float | None = None,
                            at: dict[str, float] | None = None) -> float:
    """Core-seconds of one replicate of a design point (every scene point of the
    observations), from the kernel's estimate; at the box's centre unless ``at`` gives the
    parameters."""
    from kernel import Scene, estimate_cost

    kwargs = {"grain_steps_per_second": rate} if rate else {}
    values = at if at is not None else {p.name: float(p.from_unit(0.5)) for p in cal.parameters}
    values = {k: float(v) for k, v in values.items()}
    return float(sum(estimate_cost(Scene.from_dict({**cal.scene, **dict(point), **values}),
                                   **kwargs)["core_seconds"] for point in cal.scene_points))


def next_action(cal: Calibration, state: State | None = None) -> tuple[str, Any, State]:
    """Rank 0's decision: ("run", wave directory) or ("stop", reason).

    Reads back the finished waves (fitting each one's emulators as it goes), resumes a wave
    whose campaign did not finish, and otherwise plans the next one."""
    if state is None:
        state = State(cal, hmx.HistoryMatch(list(cal.parameters), cal.cutoff, cal.order,
                                            cal.settings.seed))
    k = len(state.wave_rows)
    while True:
        where = wave_dir(cal, k)
        if not (where / "grid.toml").exists():
            break
        if not wave_finished(where):
            return "run", where, state
        state.add_wave(where)
        runs = state.runs()
        state.hm.fit_wave(targets(cal), runs.u, runs.values, runs.variances,
                          units=runs.units)
        k += 1
    runs = state.runs() if state.records else None
    cost = (float(np.mean(runs.cost)) if runs is not None and runs.cost.size
            else expected_replicate_cost(cal))
    plan = hmx.plan_wave(state.hm, runs, cal.waves, state.core_seconds, cost)
    if plan.stop:
        return "stop", plan.stop, state
    return "run", write_wave(cal, k, state.hm, plan, runs), state


# --- the command ------------------------------------------------------------------------------
def calibrate(path: Path, output: Path | None = None, fresh: bool = False,
              deadline: float | None = None, packing_cache: str | None = None,
              report: bool = True, argv: tuple[str, ...] | None = None) -> int:
    """Run (or resume) a calibration on every rank; 0 when it stopped by its rules, 2 for a
    bad file, 3 when interrupted (rerun to resume)."""
    import shutil

    from campaign.comm import MPIUnavailable, world
    from campaign.run import EXIT_USAGE, RunOptions, run_campaign

    try:
        comm = world()
    except MPIUnavailable as exc:
        print(f"campaign calibrate: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    cal, problem = None, None
    try:
        cal = load_calibration(path, output)
        problem = None if fresh else _changed_since(cal)
    except GridError as exc:
        problem = str(exc)
    problems = comm.allgather(problem)
    if any(problems):
        if comm.rank == 0:
            print(f"campaign calibrate: error: {next(p for p in problems if p)}",
                  file=sys.stderr)
        return EXIT_USAGE
    state = None
    if comm.rank == 0:
        if fresh and cal.output.exists():
            for old in cal.output.glob("wave-*"):
                shutil.rmtree(old, ignore_errors=True)
            shutil.rmtree(cal.output / "calibration", ignore_errors=True)
        cal.output.mkdir(parents=True, exist_ok=True)
        (cal.output / "calibration.toml").write_text(cal.text)
        print(f"campaign calibrate {cal.settings.name}: {len(cal.parameters)} parameters "
              f"({', '.join(p.name for p in cal.parameters)}), {len(cal.observations)} "
              f"observations at {len(cal.scene_points)} scene points; output {cal.output}")
        print(cost_lines(cal, comm.size))
        sys.stdout.flush()
    cache = packing_cache or str(cal.output / "packings")
    code = 0
    while True:
        action = None
        if comm.rank == 0:
            try:
                kind, what, state = next_action(cal, state)
                action = (kind, str(what))
            except Exception as exc:  # a broken wave file: say so, stop every rank
                import traceback

                traceback.print_exc()
                action = ("error", f"{type(exc).__name__}: {exc}")
        kind, what = comm.bcast(action)
        if kind == "error":
            if comm.rank == 0:
                print(f"campaign calibrate: error: {what}", file=sys.stderr)
            return 1
        if kind == "stop":
            break
        if comm.rank == 0:
            print(f"campaign calibrate: wave {Path(what).name[5:]} in {what}")
            sys.stdout.flush()
        code = run_campaign(RunOptions(grid_path=Path(what) / "grid.toml", output=Path(what),
                                       report=False, packing_cache=cache, deadline=deadline,
                                       argv=argv))
        if code not in (0, 1):
            if comm.rank == 0:
                print(f"campaign calibrate: the wave in {what} did not finish (exit {code}); "
                      "rerun the same command to resume it", file=sys.stderr)
            return code
    if comm.rank == 0:
        from analysis.calibration import summarise, write_calibration_report

        summary = summarise(cal, state, what)
        print(summary_text(summary))
        if report:
            page = write_calibration_report(cal, state, summary)
            print(f"campaign calibrate: report written to {page}")
    return code


def _changed_since(cal: Calibration) -> str | None:
    """Why the calibration in ``cal.output`` cannot be resumed with this file, or None: the
    finished waves' runs are read by the file's parameters and scene points, so a file whose
    content changed would pin them on the wrong design points."""
    stored = cal.output / "calibration.toml"
    if not stored.exists():
        return None
    try:
        same = tomllib.loads(stored.read_text()) == tomllib.loads(cal.text)
    except (OSError, tomllib.TOMLDecodeError):
        same = False
    if same:
        return None
    return (f"{cal.path}: differs from the file the calibration in {cal.output} was started "
            f"with ({stored}); its waves would be read wrongly. Rerun with --fresh to start "
            "over, or give another --output")


def cost_lines(cal: Calibration, ranks: int = 1, rate: float | None = None) -> str:
    """The cost estimate before anything runs: the first wave, and the most all waves take."""
    per = expected_replicate_cost(cal, rate)
    w = cal.waves
    first = per * w.design_points * w.realizations
    most = first * w.max_waves
    if w.budget_core_hours is not None:
        most = min(most, w.budget_core_hours * 3600.0)
    return (f"cost estimate (kernel's rate, box centre): {per:.3g} core-s per design point "
            f"and replicate; wave 1 {first / 3600:.2f} core-hours "
            f"({first / 3600 / ranks:.2f} h on {ranks} rank{'s' if ranks > 1 else ''}); at "
            f"most {most / 3600:.2f} core-hours for {w.max_waves} waves"
            + (f" (budget {w.budget_core_hours:g})" if w.budget_core_hours else ""))


def summary_text(summary: dict) -> str:
    waves = summary["waves"]
    lines = [f"calibration: stopped after {waves} wave{'s' if waves != 1 else ''}: "
             f"{summary['stop_reason']} ({hmx.STOP_REASONS.get(summary['stop_reason'], '')})",
             "space left (fraction of the box) wave by wave: "
             + ", ".join(f"{100 * f:.3g} %" for f in summary["nroy_fractions"]),
             f"core-hours spent: {summary['core_hours']:.3f}"]
    if summary.get("unmeasured"):
        lines.append("warning: no design point measured " + ", ".join(summary["unmeasured"])
                     + "; these observations ruled nothing out")
    best = summary.get("best")
    if best:
        lines.append("best point: " + ", ".join(f"{k} = {v:.4g}"
                                                for k, v in best["parameters"].items())
                     + f" (implausibility {best['implausibility']:.2f})")
        for p in best["predicted"]:
            unit = "" if p["units"] == "1" else f" {p['units']}"
            lines.append(f"  {p['name']}: predicted {p['value']:.4g} "
                         f"[{p['low']:.4g}, {p['high']:.4g}]{unit} (95 %), observed "
                         f"{p['observed']:.4g}")
    return "\n".join(lines)
