"""The grid file: a TOML description of a campaign, validated once into frozen dataclasses.

A grid file has three parts (SI units, angles in degrees)::

    [campaign]                  # how to run: name, output directory, realizations, root seed
    [scene]                     # scene parameters common to every point (kernel.Scene names)
    [grid]                      # axes; the grid is their Cartesian product
    # or several [[grid]] tables: the grid is the union of their products; a [[grid]] table
    # may set its own `realizations = N` (e.g. single runs of a few large outlets)
    [target]                    # optional: an adaptive campaign (campaign.adaptive); the
                                # allocator then chooses the realizations per point

Everything is checked here, before any simulation: unknown keys, wrong types, out-of-range
values (by building every point's :class:`kernel.scene.Scene`), empty axes and duplicate points.
Each problem raises :class:`GridError`, whose message names the key, the line of the grid file
where it was given (when it can be found) and what is allowed. The command turns a
:class:`GridError` into exit status 2 on every rank.

Seeds: a realization's seed is drawn from ``numpy.random.SeedSequence`` fed with the root seed,
a stable hash of the point's own scene parameters (the sorted ``key = value`` pairs given in
``[scene]`` and on the axes) and the realization index. It therefore does not depend on the
order of the points, on the other points of the grid or on the number of ranks: adding grid
points or ranks never changes existing results.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

# Keys of the [campaign] table: name -> (type, default, description). ``None`` default: required.
CAMPAIGN_KEYS: dict[str, tuple[type, Any, str]] = {
    "name": (str, None, "campaign name (default: the grid file's name without .toml)"),
    "output": (str, None, "output directory, created if missing (default: runs/<name>), "
                          "relative to the working directory"),
    "realizations": (int, None, "realizations per grid point, >= 1"),
    "seed": (int, None, "root seed, an integer in [0, 2**63)"),
    "checkpoint_interval": (float, 900.0, "wall-clock seconds between periodic checkpoints of "
                                          "a running realization, > 0"),
    "progress_interval": (float, 30.0, "seconds between progress lines when stdout is not a "
                                       "terminal, > 0"),
    "service_interval": (float, 0.02, "target wall-clock seconds of one kernel chunk on rank "
                                      "0, i.e. how long another rank may wait for an answer, "
                                      "> 0 (other ranks use chunks of at least 0.2 s)"),
}
REQUIRED_CAMPAIGN_KEYS = ("realizations", "seed")
TOP_LEVEL_KEYS = ("campaign", "scene", "grid", "target")
MAX_SEED = 2**63


class GridError(ValueError):
    """A grid file is invalid. ``key`` names the offending key (``table.key``), ``line`` the
    line of the grid file (1-based) when known."""

    def __init__(self, message: str, key: str | None = None, line: int | None = None,
                 path: str | None = None):
        self.key, self.line, self.path = key, line, path
        where = path or "grid file"
        if line is not None:
            where += f":{line}"
        super().__init__(f"{where}: {message}")


@dataclass(frozen=True)
class CampaignSettings:
    """The [campaign] table, validated."""

    name: str
    output: Path
    realizations: int
    seed: int
    checkpoint_interval: float = 900.0
    progress_interval: float = 30.0
    service_interval: float = 0.02


@dataclass(frozen=True)
class Point:
    """One grid point: a unique combination of scene parameters.

    ``params`` are the explicitly given parameters (``[scene]`` plus this point's axis values),
    ``scene`` all parameters of the resolved :class:`~kernel.scene.Scene`, both as sorted
    ``(key, value)`` tuples. ``source`` says where it came from (e.g. ``[[grid]] #2``).
    """

    index: int
    params: tuple[tuple[str, Any], ...]
    scene: tuple[tuple[str, Any], ...]
    axes: tuple[str, ...]
    source: str
    realizations: int
    """Realizations of a fixed grid; of an adaptive one, the minimum every point runs first."""

    @property
    def params_dict(self) -> dict[str, Any]:
        return dict(self.params)

    @property
    def scene_dict(self) -> dict[str, Any]:
        return dict(self.scene)

    def label(self) -> str:
        """``outlet_width=0.027 wall_angle=45`` from the axis values (or "(single point)")."""
        p = self.params_dict
        return " ".join(f"{k}={p[k]:g}" if isinstance(p[k], float) else f"{k}={p[k]}"
                        for k in self.axes) or "(single point)"


@dataclass(frozen=True)
class Task:
    """One realization: a grid point and a realization index, with its derived seed.

    ``task_id`` is a hash of everything that determines the result (the full resolved scene,
    the realization index and the seed), so a finished task is recognised by its parameters,
    not by a file name alone.
    """

    task_id: str
    point: int
    realization: int
    seed: int
    params: tuple[tuple[str, Any], ...]
    scene: tuple[tuple[str, Any], ...]

    @property
    def scene_dict(self) -> dict[str, Any]:
        return dict(self.scene)

    @property
    def params_dict(self) -> dict[str, Any]:
        return dict(self.params)

    def identity(self) -> str:
        """Canonical JSON of what determines the result; stored in the task's files."""
        return task_identity(self.scene_dict, self.realization, self.seed)


@dataclass(frozen=True)
class Grid:
    """A validated grid file."""

    path: Path
    text: str
    settings: CampaignSettings
    scene: tuple[tuple[str, Any], ...]
    points: tuple[Point, ...]
    axes: tuple[str, ...]
    target: Any = None
    """The :class:`campaign.adaptive.Target` of an adaptive campaign, else None."""

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    @property
    def adaptive(self) -> bool:
        return self.target is not None

    def task(self, point: int, realization: int) -> Task:
        """Realization ``realization`` of point ``point``: its seed and id depend on the
        point's parameters and the index only, so it is the same task whenever it is made."""
        p = self.points[point]
        seed = realization_seed(self.settings.seed, p.params_dict, realization)
        identity = task_identity(p.scene_dict, realization, seed)
        task_id = hashlib.sha256(identity.encode()).hexdigest()[:20]
        return Task(task_id, p.index, realization, seed, p.params, p.scene)

    def tasks(self, counts: Mapping[int, int] | None = None) -> list[Task]:
        """Every realization of every point, in grid order (point, then realization):
        ``point.realizations`` per point, or ``counts[point]`` where given (the realizations an
        adaptive campaign has handed out)."""
        return [self.task(point.index, r) for point in self.points
                for r in range((counts or {}).get(point.index, point.realizations))]

    def varying(self) -> tuple[str, ...]:
        """Scene parameters that take more than one value over the grid, in axis order."""
        out = []
        for key in self.axes:
            if len({_canonical(p.scene_dict[key]) for p in self.points}) > 1:
                out.append(key)
        return tuple(out)


# --- seeds --------------------------------------------------------------------------------------
def params_hash_words(params: Mapping[str, Any]) -> list[int]:
    """Four 32-bit words of the SHA-256 of the sorted, canonical ``key = value`` pairs."""
    digest = hashlib.sha256(_canonical(dict(params)).encode()).digest()
    return [int.from_bytes(digest[i:i + 4], "little") for i in range(0, 16, 4)]


def realization_seed(root_seed: int, params: Mapping[str, Any], realization: int) -> int:
    """The seed of one realization: ``SeedSequence([root, *hash(params), realization])``
    reduced to a non-negative int64."""
    sequence = np.random.SeedSequence([int(root_seed), *params_hash_words(params),
                                       int(realization)])
    return int(sequence.generate_state(1, np.uint64)[0] & np.uint64(2**63 - 1))


IDENTITY_EXCLUDED = ("preset",)
"""Scene keys left out of a task's identity (and so of its id): a preset only sets other keys,
which are in it. Task ids, and with them every finished task of a campaign begun before presets
existed, then do not depend on whether a scene's numerics were named or spelt out."""


def identity_scene(scene: Mapping[str, Any]) -> dict[str, Any]:
    """The resolved scene as it enters a task's identity (without :data:`IDENTITY_EXCLUDED`).

    ``rim_angle`` is left out where it builds nothing (no rim, or walls no steeper than it), so
    that the tasks of campaigns begun before the rim could bend keep their ids where their
    walls are the same. ``shake_stalls`` is left out at False, the monitor's behaviour before
    the key existed, for the same reason, and ``jam_check_time`` at 0 (the monitor's default
    t_check)."""
    from kernel.scene import walls_bend_at_rim

    out = {k: v for k, v in scene.items() if k not in IDENTITY_EXCLUDED}
    if "rim_angle" in out and not walls_bend_at_rim(out["rim_length"], out["wall_angle"],
                                                    out["rim_angle"]):
        del out["rim_angle"]
    if not out.get("shake_stalls", True):  # the monitor's behaviour before the key existed
        del out["shake_stalls"]
    if out.get("jam_check_time", 1.0) == 0.0:  # the default t_check, before the key existed
        del out["jam_check_time"]
    return out


def task_identity(scene: Mapping[str, Any], realization: int, seed: int) -> str:
    """Canonical JSON of what determines a task's result (its id is a hash of it): the resolved
    scene without :data:`IDENTITY_EXCLUDED`, the realization index and the seed."""
    return _canonical({"scene": identity_scene(scene), "realization": realization,
                       "seed": seed})


def _canonical(value: Any) -> str:
    return json.dumps(_plain(value), sort_keys=True, separators=(",", ":"))


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    return value


# --- locating keys in the text --------------------------------------------------------------------
_HEADER = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_.\-\"' ]+?)\s*\]\]?\s*(#.*)?$")


class _Locator:
    """Finds the line of ``key`` in table ``[table]`` (or the n-th ``[[table]]``)."""

    def __init__(self, text: str):
        self.lines = text.splitlines()

    def find(self, table: str | None, key: str | None = None, index: int | None = None
             ) -> int | None:
        current, count = None, -1
        header_line = None
        for number, line in enumerate(self.lines, start=1):
            m = _HEADER.match(line)
            if m:
                name = m.group(2).strip()
                if name == table and m.group(1) == "[[":
                    count += 1
                    current = (name, count)
                else:
                    current = (name, None)
                if current == (table, index if m.group(1) == "[[" else None):
                    header_line = number
                continue
            if key is None:
                continue
            in_table = (current is None and table is None) or (
                current is not None and current[0] == table
                and (index is None or current[1] == index))
            if in_table and re.match(rf"^\s*[\"']?{re.escape(key)}[\"']?\s*=", line):
                return number
        return header_line if key is None else None


# --- loading --------------------------------------------------------------------------------------
def load_grid(path: str | Path, target_overrides: Mapping[str, Any] | None = None) -> Grid:
    """Read and validate a grid file; raise :class:`GridError` on the first problem.
    ``target_overrides`` ([target] keys from the command line, see :func:`parse_grid`)."""
    path = Path(path)
    return parse_grid(read_toml_file(path, "grid file"), path, target_overrides)


def read_toml_file(path: Path, kind: str) -> str:
    """The text of a TOML file (a grid or calibration file, ``kind``); GridError when it
    cannot be read or is not text."""
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise GridError(f"cannot read the {kind}: {exc.strerror or exc}", path=str(path))
    try:
        # TOML is UTF-8 by definition; decoding here (not with the locale's encoding) also
        # catches a binary file given by mistake, e.g. campaign.nc instead of grid.toml.
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise GridError(f"not a text file: byte {exc.start} is not UTF-8 text; a {kind} is "
                        "TOML (docs/campaign.md)", path=str(path)) from None


def load_toml(text: str, where: str) -> tuple[dict, "_Locator"]:
    """Parsed TOML and the locator of its keys' lines; GridError with the line when the text
    is not TOML."""
    try:
        return tomllib.loads(text), _Locator(text)
    except tomllib.TOMLDecodeError as exc:
        raise GridError(f"not valid TOML: {exc}", line=_toml_error_line(str(exc)),
                        path=where) from None


def parse_grid(text: str, path: str | Path = "grid.toml",
               target_overrides: Mapping[str, Any] | None = None) -> Grid:
    """Validate grid-file text (see the module docstring); raise :class:`GridError`.

    ``target_overrides`` are [target] keys given on the command line (name -> value, with the
    option's name under ``"origin"`` in ``target_overrides.origin`` if it is a
    :class:`TargetOverrides`): they set or replace the file's, and make the campaign adaptive
    if the file has no [target]."""
    from kernel.scene import Scene, SceneError, did_you_mean

    path = Path(path)
    where = str(path)
    data, locate = load_toml(text, where)

    def error(message, table=None, key=None, index=None):
        line = locate.find(table, key, index)
        if line is None and table is None and key is not None:
            line = locate.find(key)  # a top-level table: its header line
        name = f"{table}.{key}" if table and key else (key or table)
        return GridError(message, key=name, line=line, path=where)

    for key in data:
        if key not in TOP_LEVEL_KEYS:
            raise error(f"unknown table or key '{key}'{did_you_mean(key, TOP_LEVEL_KEYS)}; "
                        f"allowed: [campaign], [scene], [grid] or [[grid]], [target]", key=key)

    # [campaign]
    table = data.get("campaign")
    if table is None:
        raise GridError("missing [campaign] table; it needs at least "
                        "realizations = <int> and seed = <int>", key="campaign", path=where)
    if not isinstance(table, dict):
        raise error("'campaign' must be a table: [campaign]", key="campaign")
    # [target]: parsed first, since it decides whether realizations are given or chosen.
    target = None
    target_table = data.get("target")
    if target_table is not None and not isinstance(target_table, dict):
        raise error("'target' must be a table: [target]", key="target")
    if target_table is not None or target_overrides:
        from campaign.target import TargetError, parse_target

        merged = dict(target_table or {})
        merged.update(target_overrides or {})
        origin = getattr(target_overrides, "origin", {}) or {}
        try:
            target = parse_target(merged, origin)
        except TargetError as exc:
            name = exc.key.split(".", 1)[1]
            line = None if name in origin else locate.find("target", name)
            if line is None and name not in origin:
                line = locate.find("target")
            raise GridError(str(exc), key=exc.key, line=line, path=where) from None
        if "realizations" in table:
            raise error("[campaign] realizations: not allowed with [target]: an adaptive "
                        "campaign chooses the realizations per point; set [target] "
                        "min_realizations (what every point runs first) and "
                        "max_realizations (the cap)", "campaign", "realizations")
        table = dict(table, realizations=target.min_realizations)
    settings = _campaign_settings(table, path, error)

    # [scene]
    base = data.get("scene", {})
    if not isinstance(base, dict):
        raise error("'scene' must be a table: [scene]", key="scene")
    for key in base:
        if key not in Scene.parameter_names():
            raise error(f"[scene] {key}: unknown scene parameter"
                        f"{did_you_mean(key, Scene.parameter_names())}; known: "
                        f"{', '.join(Scene.parameter_names())}", "scene", key)
    try:
        Scene.from_dict(base)
    except SceneError as exc:
        raise error(f"[scene] {exc}", "scene", exc.key) from None

    # [grid] or [[grid]]
    raw = data.get("grid", [{}])
    if isinstance(raw, dict):
        tables, array = [raw], False
    elif isinstance(raw, list) and all(isinstance(t, dict) for t in raw):
        tables, array = raw, True
        if not tables:
            raise error("'grid' is an empty list; use [grid] or [[grid]] tables", key="grid")
    else:
        raise error("'grid' must be a [grid] table or [[grid]] tables of axes "
                    "(key = [values])", key="grid")

    points: list[Point] = []
    seen: dict[str, str] = {}
    axes_order: list[str] = []
    for t_index, axes in enumerate(tables):
        label = f"[[grid]] #{t_index + 1}" if array else "[grid]"
        index = t_index if array else None
        axes = dict(axes)
        if target is not None and "realizations" in axes:
            raise error(f"{label} realizations: not allowed with [target]: an adaptive "
                        "campaign chooses the realizations per point ([target] "
                        "min_realizations and max_realizations)", "grid", "realizations", index)
        realizations = axes.pop("realizations", settings.realizations)
        if isinstance(realizations, bool) or not isinstance(realizations, int) \
                or realizations < 1:
            raise error(f"{label} realizations: must be a whole number >= 1 (this table's "
                        f"realizations per point), got {realizations!r}", "grid",
                        "realizations", index)
        for key, values in axes.items():
            if key not in Scene.parameter_names():
                raise error(f"{label} {key}: unknown scene parameter"
                            f"{did_you_mean(key, Scene.parameter_names())}; known: "
                            f"{', '.join(Scene.parameter_names())}", "grid", key, index)
            if key in base:
                raise error(f"{label} {key}: also set in [scene]; give a parameter either "
                            "in [scene] (fixed) or as an axis, not both", "grid", key, index)
            if not isinstance(values, list):
                raise error(f"{label} {key}: an axis must be a list of values, e.g. "
                            f"{key} = [{values!r}], got {values!r}", "grid", key, index)
            if not values:
                raise error(f"{label} {key}: empty axis; give at least one value",
                            "grid", key, index)
            if key not in axes_order:
                axes_order.append(key)
        names = list(axes)
        for combo in itertools.product(*(axes[k] for k in names)):
            params = dict(base)
            params.update(zip(names, combo))
            try:
                scene = Scene.from_dict(params)
            except SceneError as exc:
                in_axis = exc.key in names
                raise error(f"{label} {exc}" + (f" (point {_show(dict(zip(names, combo)))})"
                                                if in_axis else ""),
                            "grid" if in_axis else "scene", exc.key,
                            index if in_axis else None) from None
            full = scene.to_dict()
            explicit = {k: full[k] for k in params}  # normalised types (e.g. 45 -> 45.0)
            fingerprint = _canonical(full)
            shown = _show(dict(zip(names, combo))) or "(the [scene] point)"
            if fingerprint in seen:
                line = locate.find("grid", names[0], index) if names else None
                raise GridError(f"duplicate point {shown} in {label}: the same scene as "
                                f"{seen[fingerprint]}; every point must be unique",
                                key=f"grid.{names[0]}" if names else "grid", line=line,
                                path=where)
            seen[fingerprint] = f"{shown} in {label}"
            points.append(Point(len(points), tuple(sorted(explicit.items())),
                                tuple(sorted(full.items())), tuple(names), label,
                                realizations))
    return Grid(path, text, settings, tuple(sorted(base.items())), tuple(points),
                tuple(axes_order), target)


class TargetOverrides(dict):
    """[target] keys from the command line (name -> value); ``origin`` maps each to the
    option that gave it, so an error names the option."""

    def __init__(self, values: Mapping[str, Any] = (), origin: Mapping[str, str] = ()):
        super().__init__(values)
        self.origin = dict(origin)


def _campaign_settings(table: dict, path: Path, error) -> CampaignSettings:
    from kernel.scene import did_you_mean

    values: dict[str, Any] = {}
    for key, value in table.items():
        if key not in CAMPAIGN_KEYS:
            allowed = ", ".join(CAMPAIGN_KEYS)
            raise error(f"[campaign] {key}: unknown key{did_you_mean(key, CAMPAIGN_KEYS)}; "
                        f"allowed: {allowed}", "campaign", key)
        kind, _, description = CAMPAIGN_KEYS[key]
        if kind is int and (isinstance(value, bool) or not isinstance(value, int)):
            raise error(f"[campaign] {key}: must be a whole number ({description}), "
                        f"got {value!r}", "campaign", key)
        if kind is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise error(f"[campaign] {key}: must be a number ({description}), "
                            f"got {value!r}", "campaign", key)
            value = float(value)
            if not (math.isfinite(value) and value > 0):
                raise error(f"[campaign] {key}: must be a finite number > 0, got {value!r}",
                            "campaign", key)
        if kind is str and not isinstance(value, str):
            raise error(f"[campaign] {key}: must be a string ({description}), got {value!r}",
                        "campaign", key)
        values[key] = value
    for key in REQUIRED_CAMPAIGN_KEYS:
        if key not in values:
            exc = error(f"[campaign] {key}: missing; {CAMPAIGN_KEYS[key][2]}", "campaign")
            exc.key = f"campaign.{key}"
            raise exc
    if values["realizations"] < 1:
        raise error(f"[campaign] realizations: must be at least 1, got {values['realizations']}",
                    "campaign", "realizations")
    if not 0 <= values["seed"] < MAX_SEED:
        raise error(f"[campaign] seed: must be in [0, 2**63), got {values['seed']}",
                    "campaign", "seed")
    name = values.get("name", path.stem)
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.\-]*", name):
        raise error(f"[campaign] name: must be letters, digits, '_', '.', '-' "
                    f"(starting with a letter or digit), got {name!r}", "campaign", "name")
    output = values.get("output", f"runs/{name}")
    if not output.strip():
        raise error("[campaign] output: must not be empty", "campaign", "output")
    values["name"], values["output"] = name, Path(output)
    fields = {f.name for f in dataclasses.fields(CampaignSettings)}
    return CampaignSettings(**{k: v for k, v in values.items() if k in fields})


def _show(values: Mapping[str, Any]) -> str:
    return ", ".join(f"{k} = {v!r}" for k, v in values.items())


def _toml_error_line(message: str) -> int | None:
    m = re.search(r"line (\d+)", message)
    return int(m.group(1)) if m else None
