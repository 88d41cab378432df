"""``campaign plan`` (tasks and estimated cost) and ``campaign status`` (progress per point)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from campaign.grid import Grid, GridError
from campaign.history import DONE, FAILED, PENDING, RUNNING, History
from campaign.store import Store


def _table(rows: list[list[str]], header: list[str]) -> str:
    widths = [max(len(str(r[i])) for r in rows + [header]) for i in range(len(header))]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths))
    out = [line, "  ".join("-" * w for w in widths)]
    out += ["  ".join(str(c).rjust(w) if _numeric(c) else str(c).ljust(w)
                      for c, w in zip(r, widths)) for r in rows]
    return "\n".join(out)


def _numeric(text) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def print_plan(grid: Grid, ranks: int | None = None, tasks: bool = False,
               rate: float | None = None, output: Path | None = None) -> None:
    """Print the grid points, their estimated cost and the total in core-hours. ``rate``
    (grain-steps per second of one core, e.g. from ``campaign bench --json``) overrides the
    kernel's built-in rate. For an adaptive grid, also the target, what it may cost at most,
    and, if its output directory (``output`` or the grid's) holds results, each point's
    current error and estimated core-hours left."""
    from campaign.costs import point_estimates

    s = grid.settings
    estimates = point_estimates(grid, rate)
    costs = {index: float(est["core_seconds"]) for index, est in estimates.items()}
    n_tasks = sum(p.realizations for p in grid.points)
    print(f"campaign {s.name}: {len(grid.points)} grid points, {n_tasks} tasks (realizations); "
          f"root seed {s.seed}; output {s.output}")
    if grid.scene:
        print("scene: " + ", ".join(f"{k} = {v}" for k, v in grid.scene))
    rows = []
    for point in grid.points:
        est = estimates[point.index]
        rows.append([str(point.index), point.label(), point.source, str(point.realizations),
                     f"{est['simulated_time']:.3g}",
                     f"{est['grain_steps']:.3g}",
                     f"{costs[point.index]:.3g}",
                     f"{costs[point.index] * point.realizations / 3600:.3g}"])
    print(_table(rows, ["point", "parameters", "from", "real.", "sim. s/real.",
                        "grain-steps/real.", "core-s/real.", "core-h"]))
    total = sum(costs[p.index] * p.realizations for p in grid.points)
    source = (f"at {rate:.3g} grain-steps/s" if rate else "at the kernel's measured rate")
    print(f"estimated cost: {total / 3600:.3g} core-hours ({total:.3g} core-seconds), from "
          f"kernel.estimate_cost {source} (rough: jams and settling vary; `campaign bench` "
          "measures this machine's rate, pass it with --rate)")
    if ranks:
        longest = max(costs.values(), default=0.0)
        wall = max(total / ranks, longest)
        print(f"on {ranks} ranks: about {wall / 3600:.3g} h wall time "
              f"(at least the longest realization, {longest:.3g} s)")
    if grid.adaptive:
        _print_adaptive_plan(grid, costs, total, output, estimates, ranks)
    if tasks:
        rows = [[t.task_id, str(t.point), str(t.realization), str(t.seed)]
                for t in grid.tasks()]
        print(_table(rows, ["task_id", "point", "realization", "seed"]))


def expected_jam_campaign(grid: Grid, estimates: dict[int, dict[str, float]], ranks: int):
    """An adaptive campaign whose target is on jam statistics only, played out by the allocator
    (:func:`campaign.adaptive.simulate` on ``ranks`` ranks) with every realization bringing the
    jams the cost model's jam law expects (:func:`kernel.cost.jam_probability` times its
    estimated grains discharged; the running total of jams follows the expectation) at its
    estimated cost. Returns (table rows, wall time s, core-seconds), or None for a target on
    other statistics (a flux's scatter has no prior)."""
    from analysis import precision
    from campaign.adaptive import Allocator, Outcome, simulate
    from kernel import Scene
    from kernel.cost import jam_probability

    target = grid.target
    if not all(name in precision.JAM_STATISTICS for name in target.statistics):
        return None
    costs = {i: float(est["core_seconds"]) for i, est in estimates.items()}
    rate, grains = {}, {}
    for point in grid.points:
        scene = Scene.from_dict(point.scene_dict)
        grains[point.index] = float(estimates[point.index]["grains_discharged"])
        rate[point.index] = jam_probability(scene.outlet_width)

    def draw(point: int, realization: int) -> Outcome:
        mean = rate[point] * grains[point]
        jams = math.floor(mean * (realization + 1)) - math.floor(mean * realization)
        return Outcome(n_jams=jams, grains_discharged=int(round(grains[point])),
                       flow_time=float(estimates[point]["discharge_time"]),
                       core_seconds=costs[point])

    allocator = Allocator(target, costs)
    # The pilot in the manager's order: longest first.
    pilot = sorted(((p.index, r) for p in grid.points for r in range(target.min_realizations)),
                   key=lambda task: -costs[task[0]])
    for point in grid.points:
        allocator.extend(point.index, target.min_realizations)
    log = simulate(allocator, draw, max(int(ranks), 1), pilot)
    rows = []
    for point in grid.points:
        state = allocator.points[point.index]
        jams = sum(o.n_jams for o in state.outcomes.values())
        rows.append([str(point.index), point.label(), f"{rate[point.index]:.2g}",
                     f"{grains[point.index]:.3g}", str(state.allocated), str(jams),
                     f"{state.spent() / 3600:.3g}", allocator.reason(point.index) or "-"])
    spent = sum(state.spent() for state in allocator.points.values())
    return rows, max((t for t, *_ in log), default=0.0), spent


def _print_adaptive_plan(grid: Grid, costs: dict[int, float], pilot: float,
                         output: Path | None, estimates: dict[int, dict[str, float]],
                         ranks: int | None) -> None:
    from campaign.adaptive import state_from_store

    target = grid.target
    print(f"adaptive target: {target.describe()}")
    print(f"(the table above is the first {target.min_realizations} realizations per point; "
          "the allocator then chooses the rest)")
    bounds = {}
    if target.max_realizations is not None:
        bounds["the cap"] = sum(costs.values()) * target.max_realizations
    if target.budget_core_hours is not None:
        bounds["the budget"] = target.budget_core_hours * 3600.0
        if pilot > bounds["the budget"]:
            print(f"warning: the first realizations alone are estimated at {pilot / 3600:.3g} "
                  f"core-hours, more than the budget ({target.budget_core_hours:g}); they run "
                  "anyway, and every point then stops on the budget", file=sys.stderr)
    which = min(bounds, key=bounds.get)
    print(f"at most {bounds[which] / 3600:.3g} core-hours (set by {which})")
    expected = expected_jam_campaign(grid, estimates, ranks or 1)
    if expected is not None:
        rows, wall, spent = expected
        total = spent / 3600.0
        print(f"expected, if the jams come at the cost model's rate (kernel.cost.jam_probability,"
              f" θ = 45° as measured; a prior, not a measurement of this grid): "
              f"{total:.3g} core-hours, {wall / 3600:.3g} h on {ranks or 1} rank(s)")
        print(_table(rows, ["point", "parameters", "jams/grain", "grains/real.", "real.",
                            "jams", "core-h", "stops by"]))
    store = Store(output if output is not None else grid.settings.output)
    if store.history_path.exists():
        _, allocator = state_from_store(grid, store, costs)
        _print_adaptive_progress(grid, allocator, store.root)


def _print_adaptive_progress(grid: Grid, allocator, where: Path) -> None:
    from campaign.adaptive import progress_rows

    rows, header = progress_rows(grid, allocator)
    left = sum(r["core_hours_left"] for r in allocator.summary())
    spent = allocator.spent() / 3600.0
    print(f"adaptive progress in {where}: {spent:.3g} core-hours spent, about {left:.3g} "
          f"estimated left (target {100 * allocator.target.relative_error:g} %):")
    print(_table(rows, header))


def _chunk_table(tasks, chunks: dict[str, dict], rows_by_id: dict[str, dict]) -> str:
    """Where each running (or checkpointed) task stood at its last chunk report."""
    import time

    now = time.time()
    rows = []
    for task in tasks:
        c = chunks[task.task_id]
        try:
            state = ("checkpointed" if c.get("checkpointed") else
                     "running" if rows_by_id.get(task.task_id, {}).get("status") == RUNNING
                     else "stopped")
            phase = "settling" if c["phase"] == "settling" else "discharging"
            rows.append([task.task_id, str(task.point), str(task.realization), str(c["rank"]),
                         state, phase, f"{float(c['time']):.3g}", str(int(c["grains_left"])),
                         f"{float(c['grain_steps']):.3g}",
                         f"{max(now - float(c['reported']), 0):.0f} s ago"])
        except (KeyError, TypeError, ValueError):
            continue  # a row of another version: not worth failing the status for
    return ("tasks in hand (their last chunk report; time: simulated s since the outlet opened,"
            " or of settling):\n" + _table(rows, ["task_id", "point", "real.", "rank", "state",
                                                  "phase", "sim. time", "grains left",
                                                  "grain-steps", "reported"]))


def print_status(output: Path, failures: bool = False) -> int:
    store = Store(output)
    if not store.grid_path.exists():
        print(f"campaign status: error: {store.grid_path} not found: is {output} a campaign "
              "output directory?", file=sys.stderr)
        return 2
    try:
        from campaign.adaptive import load_campaign_grid

        grid = load_campaign_grid(store)
    except GridError as exc:
        print(f"campaign status: error: {exc}", file=sys.stderr)
        return 2
    rows_by_id, info = History.load_rows(store.history_path)
    allocator = None
    tasks = grid.tasks()
    if grid.adaptive:
        from campaign.adaptive import state_from_store
        from campaign.costs import CostEstimateError, point_costs

        try:
            tasks, allocator = state_from_store(grid, store, point_costs(grid))
        except CostEstimateError as exc:
            print(f"campaign status: error: {exc}", file=sys.stderr)
            return 2
    per_point: dict[int, dict[str, int]] = {p.index: {DONE: 0, RUNNING: 0, FAILED: 0,
                                                      PENDING: 0, "checkpointed": 0}
                                            for p in grid.points}
    failed = []
    chunks = store.read_progress()  # a handful of rows: one per running or interrupted task
    in_hand = []
    for task in tasks:
        counts = per_point[task.point]
        stored = store.task_identity(task.task_id)
        if stored is not None and stored[0] == task.identity():
            counts[stored[1]] += 1
            if stored[1] == FAILED:
                failed.append(task)
            continue
        if task.task_id in chunks:
            in_hand.append(task)
        row = rows_by_id.get(task.task_id, {})
        counts[RUNNING if row.get("status") == RUNNING else PENDING] += 1
        if store.checkpoint_path(task.task_id).exists():
            counts["checkpointed"] += 1
    rows = []
    for point in grid.points:
        c = per_point[point.index]
        rows.append([str(point.index), point.label(), str(c[DONE]), str(c[RUNNING]),
                     str(c[FAILED]), str(c[PENDING]), str(c["checkpointed"])])
    total = {k: sum(c[k] for c in per_point.values()) for k in (DONE, RUNNING, FAILED, PENDING)}
    sessions = info.get("sessions", [])
    print(f"campaign {grid.settings.name} in {output}: {total[DONE]} done, {total[RUNNING]} "
          f"running, {total[FAILED]} failed, {total[PENDING]} pending of "
          f"{sum(total.values())}")
    if sessions:
        last = sessions[-1]
        state = (f"finished {last['finished']}" if last.get("finished")
                 else "still running, or killed before it could finish")
        print(f"last run: started {last.get('started', '?')} on {last.get('ranks', '?')} "
              f"ranks, {state}")
    print(_table(rows, ["point", "parameters", "done", "running", "failed", "pending",
                        "checkpointed"]))
    if allocator is not None:
        print(f"adaptive target: {grid.target.describe()}")
        _print_adaptive_progress(grid, allocator, output)
    if in_hand:
        print(_chunk_table(in_hand, chunks, rows_by_id))
    if total[RUNNING]:
        print("(running: started by the last run and not finished; if that run is no longer "
              "alive they resume from their checkpoint or start over on the next run)")
    for task in failed:
        meta = store.read_task(task.task_id).meta
        print(f"failed: task {task.task_id} (point {task.point}, realization "
              f"{task.realization}, rank {meta.get('rank')}): {meta.get('error')}")
        if failures:
            print("    " + str(meta.get("traceback", "")).rstrip().replace("\n", "\n    "))
    return 0
