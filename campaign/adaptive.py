"""Adaptive campaigns: realizations allocated by the statistics they feed, until a target.

A grid file with a ``[target]`` table (:data:`TARGET_KEYS`) names the statistics wanted
(:data:`analysis.precision.STATISTICS`), their relative standard error ε, a budget in
core-hours and/or a cap on realizations per point, and optionally a bound X on the jam
probability per grain for points that hardly jam. Every point first gets ``min_realizations``
(the pilot, in the queue like a fixed grid's tasks); from then on the rank-0 scheduler asks
:class:`Allocator` which realization to run next whenever a rank is free (no rounds, no
barrier), and the allocator answers from the results it has seen.

The choice. For each point the *error ratio* ρ is the largest, over the target statistics, of
(relative error)/ε, from :func:`analysis.precision.relative_errors` on its finished
realizations; a statistic not defined yet (no jam, fewer than two fluxes) counts as a relative
error of 1, a jam count below ``min_jams`` as √(min_jams/n). Realizations already handed out but
not finished are counted in by the 1/√r law: ρ' = ρ √(r_finished / r_allocated). One more
realization would bring it to ρ √(r_finished / (r_allocated + 1)); the point with the largest
fall per expected core-second (its mean measured cost per realization, the kernel's estimate
before it has one) gets the next realization. Ties go to the lower point index. A point whose
jam statistics have a bound X and no jam yet also counts ρ_X = U/X, U the one-sided upper bound
of its jam probability (:func:`analysis.precision.jam_probability_upper_bound`), which falls as
1/r; its ρ is the smaller of the two ways to stop.

The stop. A point stops for good, with a reason (:data:`REASONS`), when the realizations
0 … k−1, all finished, meet the target for some k ≥ ``min_realizations``: each target
statistic's relative error is at most ε (for the jam statistics: with at least ``min_jams``
jams), or, for the jam statistics, the upper bound U is below X (``jam_bound``). Checking
prefixes in index order, not results in arrival order, makes the stop a function of the set
of finished realizations alone: the same whichever rank finished first, and the same after a
kill and a resume. It also stops at the ``max_realizations`` cap (``cap``), and every point
not stopped stops when the budget cannot pay for another realization (``budget``): the
budget counts the core-seconds measured of finished (and failed) realizations plus the
expected cost of those handed out, so a run never commits more than it has.

Seeds are those of any campaign, a function of (parameters, realization index)
(:func:`campaign.grid.realization_seed`): the n-th realization of a point is the same
realization whichever order it was chosen in. Realization indices of a point are handed out
in order 0, 1, 2, …

This module is plain Python (numpy, and :mod:`analysis.precision` for the formulas): no MPI, no
kernel, so every rule above is unit-tested without running a simulation.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from analysis import precision
from campaign import schema
# The [target] table lives in campaign.target (the grid parser reads it without the
# allocator); its names stay importable from here, where the allocator uses them.
from campaign.target import (CLI_TARGET_OPTIONS, DEFAULT_MIN_JAMS,  # noqa: F401
                             DEFAULT_MIN_REALIZATIONS, REQUIRED_TARGET_KEYS, TARGET_KEYS, Target,
                             TargetError, parse_target)

REASONS = schema.STOP_REASONS
"""Why a point stopped (declared with the dataset's ``stop_reason`` flags)."""
FIXED, TARGET_MET, JAM_BOUND, CAP, BUDGET, NOT_STOPPED = REASONS

# --- what the allocator sees of a realization ---------------------------------------------------
@dataclass(frozen=True)
class Outcome:
    """The summary of one finished realization that the allocator uses.

    ``n_jams`` jams over ``grains_discharged`` grains and ``flow_time`` s of flow (observed
    plus censored survival time); ``mass_flux`` (kg s⁻¹) and ``empty_time`` (s), NaN where not
    measured; ``core_seconds`` its cost (:func:`analysis.precision.realization_core_seconds`).
    A ``failed`` realization has only its cost.
    """

    n_jams: int = 0
    grains_discharged: int = 0
    flow_time: float = 0.0
    mass_flux: float = math.nan
    empty_time: float = math.nan
    core_seconds: float = 0.0
    failed: bool = False

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def outcome_from_result(result: Mapping[str, Any]) -> Outcome:
    """The :class:`Outcome` of a kernel result (``Realization.result().to_dict()``, as in its
    task file): the worker's, sent with its report, and the resume's, read from the file, are
    this one function of the same values."""
    def number(key):
        try:
            return float(result.get(key))
        except (TypeError, ValueError):
            return math.nan

    exit_time = np.asarray(result.get("exit_time", []), dtype=float)
    return outcome(
        n_jams=np.atleast_1d(np.asarray(result.get("jam_time", []), dtype=float)).size,
        grains_discharged=(int(result["grains_discharged"]) if "grains_discharged" in result
                           else int(np.isfinite(exit_time).sum())),
        survival_time=result.get("survival_time", []),
        final_flow_time=number("final_flow_time"), mass_flux=number("mass_flux"),
        empty_time=number("empty_time"), wall_time=number("wall_time"),
        packing_settle_wall_time=number("packing_settle_wall_time"),
        settle_wall_time=number("settle_wall_time"))


def outcome(*, n_jams, grains_discharged, survival_time, final_flow_time, mass_flux,
            empty_time, wall_time, packing_settle_wall_time, settle_wall_time) -> Outcome:
    """The :class:`Outcome` of a finished realization from the values its result records
    (times in s, mass flux in kg/s): the flowing time is the survival times plus the final
    flowing interval."""
    survival = np.atleast_1d(np.asarray(survival_time, dtype=float))
    final = float(final_flow_time)
    return Outcome(
        n_jams=int(n_jams), grains_discharged=int(grains_discharged),
        flow_time=float(survival.sum() + (final if math.isfinite(final) else 0.0)),
        mass_flux=float(mass_flux), empty_time=float(empty_time),
        core_seconds=precision.realization_core_seconds(
            float(wall_time), float(packing_settle_wall_time), float(settle_wall_time)))


def failed_outcome(compute_time: float) -> Outcome:
    """A failed realization: no statistics, its ``compute_time`` (s) spent."""
    value = float(compute_time) if compute_time and math.isfinite(float(compute_time)) else 0.0
    return Outcome(core_seconds=value, failed=True)


# --- the pure rules -------------------------------------------------------------------------------
class Sample:
    """The realizations of one point seen so far, kept as the arrays the estimators take
    (appending is O(1); the errors are recomputed only after a change)."""

    def __init__(self, outcomes: Sequence[Outcome] = ()):
        self.n_jams: list[float] = []
        self.mass_flux: list[float] = []
        self.empty_time: list[float] = []
        self.grains = 0.0
        self.failed = 0
        self._errors: dict[str, float] | None = None
        for outcome in outcomes:
            self.add(outcome)

    def add(self, outcome: Outcome) -> None:
        self._errors = None
        if outcome.failed:
            self.failed += 1
            return
        self.n_jams.append(float(outcome.n_jams))
        self.mass_flux.append(outcome.mass_flux)
        self.empty_time.append(outcome.empty_time)
        self.grains += outcome.grains_discharged

    @property
    def size(self) -> int:
        """Realizations with statistics (failed ones excluded)."""
        return len(self.n_jams)

    @property
    def total_jams(self) -> float:
        return float(sum(self.n_jams))

    def errors(self) -> dict[str, float]:
        """:func:`analysis.precision.relative_errors` of these realizations."""
        if self._errors is None:
            self._errors = precision.relative_errors(self.n_jams, self.mass_flux,
                                                     self.empty_time)
        return self._errors


def jam_bound_ratio(sample: Sample, target: Target) -> float:
    """U/X: the upper bound of the jam probability over the bound X (inf without a bound or
    before any grain was discharged)."""
    if target.jam_probability_bound is None or sample.grains <= 0:
        return math.inf
    upper = precision.jam_probability_upper_bound(sample.total_jams, sample.grains,
                                                  target.bound_confidence)
    return float(upper) / target.jam_probability_bound


def stop_check(sample: Sample, target: Target) -> str:
    """Whether these realizations (a point's prefix 0 … k−1) meet the target: ``target_met``,
    ``jam_bound`` or "" (not yet). Failed realizations carry no statistic."""
    if sample.size < target.min_realizations:
        return ""
    errors, eps = sample.errors(), target.relative_error
    by_bound = False
    for name in target.statistics:
        if name in precision.JAM_STATISTICS:
            if sample.total_jams >= target.min_jams and errors[name] <= eps:
                continue
            if jam_bound_ratio(sample, target) <= 1.0:
                by_bound = True
                continue
            return ""
        if not errors[name] <= eps:  # NaN: not measurable yet
            return ""
    return JAM_BOUND if by_bound else TARGET_MET


def error_ratio(sample: Sample, target: Target) -> tuple[float, str]:
    """(ρ, law): how far a point's finished realizations are from the target (≤ 1: there) and
    how ρ falls with realizations, ``"sqrt"`` (1/√r, relative errors) or ``"linear"`` (1/r,
    the jam-probability bound). See the module docstring."""
    errors, eps = sample.errors(), target.relative_error
    worst, law = 0.0, "sqrt"
    for name in target.statistics:
        if name in precision.JAM_STATISTICS:
            count = max(sample.total_jams, 1.0)  # no jam yet: at least as far as one jam is
            ratio, how = max(1.0 / math.sqrt(count) / eps,
                             math.sqrt(target.min_jams / count)), "sqrt"
            bound = jam_bound_ratio(sample, target)
            if bound < ratio:  # whichever way of stopping is nearer
                ratio, how = bound, "linear"
        else:
            error = errors[name]
            ratio, how = (error if math.isfinite(error) else 1.0) / eps, "sqrt"
        if ratio > worst:
            worst, law = ratio, how
    return worst, law


def gain(ratio: float, law: str, finished: int, allocated: int) -> float:
    """Expected fall of ρ from one more realization, with ``allocated`` (≥ ``finished``)
    already handed out: ρ (f(r_f/r_a) − f(r_f/(r_a + 1))), f = √ or identity by ``law``."""
    power = 0.5 if law == "sqrt" else 1.0
    allocated = max(allocated, 1)
    if finished <= 0:  # nothing measured yet: as if ρ were that of the realizations in flight
        return ratio * (1.0 - (allocated / (allocated + 1)) ** power)
    return ratio * ((finished / allocated) ** power - (finished / (allocated + 1)) ** power)


# --- the allocator --------------------------------------------------------------------------------
@dataclass
class PointState:
    """What the allocator knows of one point: its finished realizations by index, how many
    have been handed out (indices 0 … allocated−1), the prefix already checked, and why it
    stopped ("" while it has not)."""

    index: int
    estimated_cost: float
    """Kernel's estimate of a realization, core-seconds (used until one is measured)."""
    outcomes: dict[int, Outcome] = dataclasses.field(default_factory=dict)
    allocated: int = 0
    prefix: int = 0
    reason: str = ""
    sample: Sample = dataclasses.field(default_factory=Sample)
    """Every finished realization (what the choice reads)."""
    prefix_sample: Sample = dataclasses.field(default_factory=Sample)
    """Realizations 0 … prefix−1 (what the stop reads)."""
    _spent: float = 0.0

    @property
    def finished(self) -> int:
        return len(self.outcomes)

    @property
    def in_flight(self) -> int:
        return self.allocated - self.finished

    def cost(self) -> float:
        """Expected core-seconds of its next realization: the mean measured, else estimated."""
        if self.outcomes:
            return self._spent / len(self.outcomes)
        return self.estimated_cost

    def spent(self) -> float:
        return self._spent


class Allocator:
    """Chooses the next realization of an adaptive campaign from the results seen so far.

    Parameters
    ----------
    target : Target
    estimated_costs : mapping
        Point index -> kernel-estimated core-seconds of one of its realizations.
    allocated : mapping, optional
        Point index -> realizations already handed out (the pilot, a resumed run's tasks).
    """

    def __init__(self, target: Target, estimated_costs: Mapping[int, float],
                 allocated: Mapping[int, int] | None = None):
        self.target = target
        self.points = {p: PointState(p, float(c), allocated=int((allocated or {}).get(p, 0)))
                       for p, c in sorted(estimated_costs.items())}
        # A point's score and its part of the committed cost change only when that point
        # changes (a realization handed out or recorded), so both are kept up to date point by
        # point: a choice is then a heap lookup, not a pass over every point (a 10⁴-point
        # campaign must not stall rank 0; bench.allocator, BENCHMARKS.md).
        self._heap: list[tuple[float, int, int]] = []
        """(−score, point, version) of the eligible points; stale versions are skipped."""
        self._version = dict.fromkeys(self.points, 0)
        self._part = dict.fromkeys(self.points, 0.0)
        self._committed = 0.0
        for state in self.points.values():
            self._refresh(state)

    def _refresh(self, state: PointState) -> None:
        """``state`` changed: its committed cost and its place in the choice."""
        part = state.spent() + state.in_flight * state.cost()
        self._committed += part - self._part[state.index]
        self._part[state.index] = part
        self._version[state.index] += 1
        if self.eligible(state):
            score = self.score(state)
            if score > -math.inf:  # never chosen otherwise (NaN included), as before
                heapq.heappush(self._heap, (-score, state.index, self._version[state.index]))
        if len(self._heap) > 4 * len(self.points) + 64:  # mostly stale: keep the live ones
            self._heap = [e for e in self._heap if e[2] == self._version[e[1]]]
            heapq.heapify(self._heap)

    # --- results ------------------------------------------------------------------------------
    def record(self, point: int, realization: int, outcome: Outcome) -> None:
        """A realization finished (or failed); re-check the point's stop on its prefix."""
        state = self.points[point]
        if realization >= state.allocated:
            raise ValueError(f"point {point}: realization {realization} was never handed out "
                             f"({state.allocated} were)")
        if realization in state.outcomes:
            raise ValueError(f"point {point}: realization {realization} recorded twice")
        state.outcomes[realization] = outcome
        state.sample.add(outcome)
        state._spent += outcome.core_seconds
        while state.prefix in state.outcomes:
            state.prefix_sample.add(state.outcomes[state.prefix])
            state.prefix += 1
            if not state.reason:
                state.reason = stop_check(state.prefix_sample, self.target)
        self._refresh(state)

    # --- budget -------------------------------------------------------------------------------
    def spent(self) -> float:
        """Core-seconds measured of the finished and failed realizations."""
        return sum(s.spent() for s in self.points.values())

    def committed(self) -> float:
        """Spent plus the expected cost of the realizations handed out and not finished."""
        return self._committed

    def _affordable(self, state: PointState, committed: float | None = None) -> bool:
        budget = self.target.budget_core_hours
        if budget is None:
            return True
        committed = self.committed() if committed is None else committed
        left = budget * 3600.0 - (committed + state.cost())
        if abs(left) <= 1e-9 * budget * 3600.0:  # at the edge: the exact sum decides
            committed = math.fsum(self._part.values())
            left = budget * 3600.0 - (committed + state.cost())
        return left >= 0.0

    # --- the choice -----------------------------------------------------------------------------
    def eligible(self, state: PointState) -> bool:
        cap = self.target.max_realizations
        return not state.reason and (cap is None or state.allocated < cap)

    def score(self, state: PointState) -> float:
        """Expected fall of the point's error ratio per expected core-second."""
        ratio, law = error_ratio(state.sample, self.target)
        return gain(ratio, law, state.finished, state.allocated) / max(state.cost(), 1e-9)

    def choose(self) -> int | None:
        """The point to give the next realization to, or None (all stopped, capped or over
        budget). Deterministic: the highest score, ties to the lower index."""
        heap, committed, passed, best = self._heap, self.committed(), [], None
        while heap:
            _, point, version = heap[0]
            if version != self._version[point]:
                heapq.heappop(heap)  # the point changed since: a newer entry stands for it
                continue
            if not self._affordable(self.points[point], committed):
                passed.append(heapq.heappop(heap))  # a cheaper point may still fit
                continue
            best = point
            break
        for entry in passed:
            heapq.heappush(heap, entry)
        return best

    def allocate(self) -> tuple[int, int] | None:
        """Hand out the next realization: (point, realization index), or None."""
        point = self.choose()
        if point is None:
            return None
        state = self.points[point]
        state.allocated += 1
        self._refresh(state)
        return point, state.allocated - 1

    def extend(self, point: int, allocated: int) -> None:
        """Realizations 0 … allocated−1 of ``point`` exist (queued by the caller)."""
        state = self.points[point]
        state.allocated = max(state.allocated, int(allocated))
        self._refresh(state)

    # --- where things stand -------------------------------------------------------------------
    def reason(self, point: int) -> str:
        """Why ``point`` stopped (:data:`REASONS`), ``not_stopped`` while it may get more or
        has realizations in flight."""
        state = self.points[point]
        if state.reason:
            return state.reason
        if state.in_flight:
            return NOT_STOPPED
        cap = self.target.max_realizations
        if cap is not None and state.allocated >= cap:
            return CAP
        if not self._affordable(state):
            return BUDGET
        return NOT_STOPPED

    def finished(self) -> bool:
        """Nothing in flight and no realization left to hand out."""
        return (all(s.in_flight == 0 for s in self.points.values())
                and all(self.reason(p) != NOT_STOPPED for p in self.points))

    def errors(self, point: int) -> dict[str, float]:
        """Current relative errors of the target statistics at ``point`` (NaN: undefined)."""
        errors = self.points[point].sample.errors()
        return {s: errors[s] for s in self.target.statistics}

    def core_hours_left(self, point: int) -> float:
        """Estimated core-hours until ``point`` meets its target (0 once it stopped), by the
        1/√r law (1/r for the jam bound), within the cap."""
        state = self.points[point]
        if self.reason(point) != NOT_STOPPED:
            return 0.0
        ratio, law = error_ratio(state.sample, self.target)
        r = max(state.finished, 1)
        needed = max(r * (ratio ** 2 if law == "sqrt" else ratio), self.target.min_realizations)
        if self.target.max_realizations is not None:
            needed = min(needed, self.target.max_realizations)
        more = max(math.ceil(needed) - state.finished, 0)
        return more * state.cost() / 3600.0

    def summary(self) -> list[dict[str, Any]]:
        """One row per point: realizations finished and handed out, current errors, reason,
        core-hours spent and estimated left."""
        return [{"point": p, "finished": s.finished, "allocated": s.allocated,
                 "errors": self.errors(p), "reason": self.reason(p),
                 "core_hours": s.spent() / 3600.0, "core_hours_left": self.core_hours_left(p)}
                for p, s in self.points.items()]


def replay(target: Target, estimated_costs: Mapping[int, float],
           allocated: Mapping[int, int],
           finished: Sequence[tuple[int, int, Outcome]]) -> Allocator:
    """The allocator's state from a store: realizations handed out per point and the finished
    ones as (point, realization, outcome), in any order (the stop rule reads prefixes)."""
    allocator = Allocator(target, estimated_costs, allocated)
    for point, realization, outcome in sorted(finished, key=lambda row: (row[0], row[1])):
        allocator.record(point, realization, outcome)
    return allocator


def simulate(allocator: Allocator, draw: Callable[[int, int], Outcome], ranks: int,
             queue: Sequence[tuple[int, int]] = ()) -> list[tuple[float, int, int, Outcome]]:
    """Run an adaptive campaign on ``ranks`` simulated cores without MPI: each free rank takes
    the next queued (point, realization), else asks the allocator; a realization takes its
    ``core_seconds`` of wall time. ``draw(point, realization)`` gives the outcome (e.g. from a
    synthetic truth). Returns (finish time s, point, realization, outcome) in finishing order.
    This is the manager's loop with the clock simulated (for bench.adaptive and the tests)."""
    pending = list(queue)
    running: list[tuple[float, int, int, int, Outcome]] = []  # (finish, seq, point, r, outcome)
    log, clock, seq = [], 0.0, 0

    def start(now: float) -> bool:
        nonlocal seq
        if pending:
            point, r = pending.pop(0)
        else:
            chosen = allocator.allocate()
            if chosen is None:
                return False
            point, r = chosen
        outcome = draw(point, r)
        heapq.heappush(running, (now + max(outcome.core_seconds, 0.0), seq, point, r, outcome))
        seq += 1
        return True

    for _ in range(ranks):
        if not start(clock):
            break
    while running:
        clock, _, point, r, outcome = heapq.heappop(running)
        allocator.record(point, r, outcome)
        log.append((clock, point, r, outcome))
        while len(running) < ranks and start(clock):
            pass
    return log


# --- the store ------------------------------------------------------------------------------------
TARGET_FILE = "target.json"
"""In the output directory: the [target] keys the command line set for the last run (absent
when it set none), so that gather, status and the report read the target that was in effect."""


def write_target(store, overrides: Mapping[str, Any] | None) -> None:
    """Record the command line's [target] keys beside the stored grid file (or remove an old
    record when there are none)."""
    import contextlib
    import json

    from campaign.store import atomic_write_text

    path = store.root / TARGET_FILE
    if overrides:
        origin = getattr(overrides, "origin", {})
        atomic_write_text(path, json.dumps({"values": dict(overrides), "origin": origin},
                                           sort_keys=True))
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def load_campaign_grid(store):
    """The grid of a campaign output directory: its ``grid.toml`` with the command line's
    [target] keys (:data:`TARGET_FILE`) on top. Raises GridError / FileNotFoundError."""
    import json

    from campaign.grid import TargetOverrides, load_grid

    path = store.root / TARGET_FILE
    overrides = None
    if path.exists():
        record = json.loads(path.read_text())
        overrides = TargetOverrides(record.get("values", {}), record.get("origin", {}))
    return load_grid(store.grid_path, overrides)


def handed_out(grid, rows: Mapping[str, Mapping[str, Any]], files: set[str]) -> dict[int, int]:
    """Realizations handed out per point of an adaptive campaign, from a previous run's history
    rows (``History.load_rows``: the manager makes a new task's row durable before sending it)
    and the task and checkpoint files present (``files``, ids): at least the pilot, then up to
    the highest index known, since indices are handed out in order."""
    counts = {p.index: p.realizations for p in grid.points}
    for row in rows.values():
        point, realization = row.get("point"), row.get("realization")
        if (isinstance(point, int) and point in counts and isinstance(realization, int)
                and realization >= counts[point]
                and grid.task(point, realization).task_id == row.get("task_id")):
            counts[point] = realization + 1
    for point in counts:  # belt and braces: a file whose row was lost
        while grid.task(point, counts[point]).task_id in files:
            counts[point] += 1
    return counts


def stored_outcomes(grid, store, history, costs: Mapping[int, float]) -> Allocator:
    """The allocator of a resumed adaptive campaign: the tasks of ``history`` (prepared from
    the store) handed out, their finished and failed ones read from their task files."""
    from campaign.history import DONE, FAILED

    allocated: dict[int, int] = {}
    finished = []
    for record in history:
        allocated[record.point] = max(allocated.get(record.point, 0), record.realization + 1)
        if record.status == DONE:
            tf = store.read_task(record.task_id)
            finished.append((record.point, record.realization, outcome_from_result(tf.result)))
        elif record.status == FAILED:
            meta = store.read_task(record.task_id).meta
            finished.append((record.point, record.realization,
                             failed_outcome(meta.get("compute_time", 0.0))))
    return replay(grid.target, costs, allocated, finished)


def state_from_store(grid, store, costs: Mapping[int, float]):
    """(tasks, allocator) of an adaptive campaign's output directory as it stands, read from
    its history and task files (for ``campaign status`` and ``campaign plan``)."""
    from campaign.history import History

    rows, _ = History.load_rows(store.history_path)
    with_file, with_checkpoint = store.existing()
    tasks = grid.tasks(handed_out(grid, rows, with_file | with_checkpoint))
    allocated: dict[int, int] = {}
    finished = []
    for task in tasks:
        allocated[task.point] = max(allocated.get(task.point, 0), task.realization + 1)
        if task.task_id not in with_file:
            continue
        tf = store.load_task(task.task_id)
        if tf is None or tf.meta.get("identity") != task.identity():
            continue
        if tf.meta.get("outcome") == "done" and tf.result is not None:
            finished.append((task.point, task.realization, outcome_from_result(tf.result)))
        else:
            finished.append((task.point, task.realization,
                             failed_outcome(tf.meta.get("compute_time", 0.0))))
    return tasks, replay(grid.target, costs, allocated, finished)


def progress_rows(grid, allocator: Allocator) -> tuple[list[list[str]], list[str]]:
    """The table of ``campaign status`` and ``campaign plan``: per point the realizations
    finished/handed out, the current relative error of each target statistic (against ε),
    why it stopped, core-hours spent and estimated left."""
    target = allocator.target
    header = ["point", "parameters", "finished", "handed out"] + [
        f"{s} err." for s in target.statistics] + ["stop", "core-h", "core-h left"]
    rows = []
    for row, point in zip(allocator.summary(), grid.points):
        errors = [("—" if not math.isfinite(e) else f"{100 * e:.3g} %")
                  for e in row["errors"].values()]
        rows.append([str(point.index), point.label(), str(row["finished"]),
                     str(row["allocated"]), *errors, row["reason"].replace("_", " "),
                     f"{row['core_hours']:.3g}", f"{row['core_hours_left']:.3g}"])
    return rows, header
