"""The [target] table of an adaptive campaign: its keys, their checks and the validated
:class:`Target`.

Configuration, read by the grid file's parser (campaign.grid) and by the allocator
(campaign.adaptive); kept apart from both so that neither imports the other to validate a
file (docs/ARCHITECTURE.md, "Layers").
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

from analysis import precision

DEFAULT_MIN_REALIZATIONS = 10
"""Realizations every point gets before it may stop. Measured (bench.adaptive coverage,
docs/adaptive.md): stopping as soon as the flux's error looks small (from 2 realizations)
covers the truth with its 95 % interval 67 % of the time; from 10, as often as a fixed design
of the same size."""
DEFAULT_MIN_JAMS = 10
"""Jams a point needs before its jam statistics count as precise: below ~10 the 1/√n error
is a poor guide (the Garwood intervals themselves are exact at any count)."""

# Keys of the [target] table: name -> (kind, default, description). Default None: optional
# (or required, see REQUIRED_TARGET_KEYS).
TARGET_KEYS: dict[str, tuple[str, Any, str]] = {
    "statistics": ("statistics", None, "statistic or list of statistics to bring to the target: "
                   + ", ".join(precision.STATISTICS)),
    "relative_error": ("fraction", None, "relative standard error wanted, 0 < ε < 1 (0.1 for "
                       "10 %)"),
    "budget_core_hours": ("positive", None, "core-hours the whole campaign may spend, > 0"),
    "max_realizations": ("count", None, "cap on realizations per point, >= min_realizations"),
    "jam_probability_bound": ("fraction", None, "X, 0 < X < 1: a point also stops when the "
                              "upper bound of its jam probability per grain is below X (for "
                              "points that hardly jam)"),
    "bound_confidence": ("fraction", 0.95, "one-sided confidence of that upper bound, "
                         "0 < c < 1"),
    "min_realizations": ("count", DEFAULT_MIN_REALIZATIONS, "realizations every point runs "
                         "before it may stop, >= 2"),
    "min_jams": ("count", DEFAULT_MIN_JAMS, "jams a point needs before its jam statistics "
                 "count as precise, >= 1"),
}
REQUIRED_TARGET_KEYS = ("statistics", "relative_error")

CLI_TARGET_OPTIONS = {
    "--target-statistics": "statistics", "--target-error": "relative_error",
    "--budget-core-hours": "budget_core_hours", "--max-realizations": "max_realizations",
    "--jam-probability-bound": "jam_probability_bound",
    "--min-realizations": "min_realizations", "--min-jams": "min_jams",
}
"""Command-line options of ``campaign GRID.toml`` that set (or override) [target] keys."""


class TargetError(ValueError):
    """A [target] value is invalid; ``key`` names it (``target.<name>``)."""

    def __init__(self, message: str, key: str):
        self.key = key
        super().__init__(message)


@dataclass(frozen=True)
class Target:
    """The [target] table, validated (see :data:`TARGET_KEYS`)."""

    statistics: tuple[str, ...]
    relative_error: float
    budget_core_hours: float | None = None
    max_realizations: int | None = None
    jam_probability_bound: float | None = None
    bound_confidence: float = 0.95
    min_realizations: int = DEFAULT_MIN_REALIZATIONS
    min_jams: int = DEFAULT_MIN_JAMS

    def to_dict(self) -> dict[str, Any]:
        """Plain values (lists for tuples), without the unset ones: a [target] table."""
        return {k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(self).items() if v is not None}

    def describe(self) -> str:
        """One line for people: ``mean_survival, mass_flux to 10 % (min 10 realizations, ...)``."""
        least = f"at least {self.min_realizations} realizations"
        if any(s in precision.JAM_STATISTICS for s in self.statistics):
            least += f" and {self.min_jams} jams"
        parts = [f"{', '.join(self.statistics)} to {100 * self.relative_error:g} % relative "
                 f"error", least]
        if self.jam_probability_bound is not None:
            parts.append(f"or the {100 * self.bound_confidence:g} % upper bound of the jam "
                         f"probability below {self.jam_probability_bound:g} per grain")
        if self.max_realizations is not None:
            parts.append(f"at most {self.max_realizations} realizations per point")
        if self.budget_core_hours is not None:
            parts.append(f"budget {self.budget_core_hours:g} core-hours")
        return "; ".join(parts)


def parse_target(table: Mapping[str, Any], origin: Mapping[str, str] | None = None) -> Target:
    """Validate a [target] table; raise :class:`TargetError` naming the key and what is
    allowed. ``origin`` maps keys to where they came from (a command-line option), for the
    message."""
    from kernel.scene import did_you_mean

    origin = origin or {}

    def fail(key: str, message: str) -> TargetError:
        where = f" (from {origin[key]})" if key in origin else ""
        return TargetError(f"[target] {key}{where}: {message}", f"target.{key}")

    values: dict[str, Any] = {}
    for key, value in table.items():
        if key not in TARGET_KEYS:
            raise TargetError(f"[target] {key}: unknown key{did_you_mean(key, TARGET_KEYS)}; "
                              f"allowed: {', '.join(TARGET_KEYS)}", f"target.{key}")
        kind, _, description = TARGET_KEYS[key]
        if kind == "statistics":
            names = [value] if isinstance(value, str) else value
            if not isinstance(names, list) or not names or not all(
                    isinstance(n, str) for n in names):
                raise fail(key, f"must be a statistic or a non-empty list of them ({description}"
                                f"), got {value!r}")
            for name in names:
                if name not in precision.STATISTICS:
                    raise fail(key, f"unknown statistic {name!r}"
                                    f"{did_you_mean(name, precision.STATISTICS)}; allowed: "
                                    f"{', '.join(precision.STATISTICS)}")
            if len(set(names)) != len(names):
                raise fail(key, f"lists a statistic twice: {names!r}")
            value = tuple(names)
        elif kind == "count":
            if isinstance(value, bool) or not isinstance(value, int):
                raise fail(key, f"must be a whole number ({description}), got {value!r}")
        else:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise fail(key, f"must be a number ({description}), got {value!r}")
            value = float(value)
            bad = (not math.isfinite(value) or value <= 0
                   or (kind == "fraction" and value >= 1))
            if bad:
                raise fail(key, f"must be {'in (0, 1)' if kind == 'fraction' else '> 0'} "
                                f"({description}), got {value!r}")
        values[key] = value
    for key in REQUIRED_TARGET_KEYS:
        if key not in values:
            raise TargetError(f"[target] {key}: missing; {TARGET_KEYS[key][2]}",
                              f"target.{key}")
    target = Target(**values)
    if target.min_realizations < 2:
        raise fail("min_realizations", f"must be at least 2 (a standard error needs two "
                                       f"realizations), got {target.min_realizations}")
    if target.min_jams < 1:
        raise fail("min_jams", f"must be at least 1, got {target.min_jams}")
    if target.budget_core_hours is None and target.max_realizations is None:
        raise TargetError("[target]: give budget_core_hours, max_realizations or both, so that "
                          "every point stops even where the target cannot be reached",
                          "target.budget_core_hours")
    if (target.jam_probability_bound is not None
            and not any(s in precision.JAM_STATISTICS for s in target.statistics)):
        raise fail("jam_probability_bound", "applies only to a target on mean_survival or "
                                            "jam_probability, which statistics does not list")
    if "bound_confidence" in values and target.jam_probability_bound is None:
        raise fail("bound_confidence", "is the confidence of jam_probability_bound, which is "
                                       "not given")
    if target.max_realizations is not None and target.max_realizations < target.min_realizations:
        raise fail("max_realizations", f"must be >= min_realizations "
                                       f"({target.min_realizations}), got "
                                       f"{target.max_realizations}")
    return target
