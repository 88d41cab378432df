"""The estimated cost of each grid point's realization (``kernel.estimate_cost``), by which
the scheduler orders its queue, the allocator weighs its choices and ``campaign plan`` prices
a campaign. Its own module so that the dataset, the plan and the run read it without
importing each other (docs/ARCHITECTURE.md, "Layers").
"""

from __future__ import annotations

from campaign.grid import Grid


class CostEstimateError(RuntimeError):
    """``kernel.estimate_cost`` failed for a point whose scene had been validated: a bug, which
    must not turn into a cost of 0 and a silently reordered schedule."""


def point_estimates(grid: Grid, rate: float | None = None) -> dict[int, dict[str, float]]:
    """``kernel.estimate_cost`` of one realization of each point (grain-steps, simulated
    seconds, core-seconds); ``rate`` overrides the kernel's grain-steps per second.

    Raises
    ------
    CostEstimateError
        Naming the point, when the estimate fails.
    """
    from kernel import Scene, estimate_cost

    kwargs = {"grain_steps_per_second": rate} if rate else {}
    out = {}
    for point in grid.points:
        try:
            out[point.index] = estimate_cost(Scene.from_dict(point.scene_dict), **kwargs)
        except Exception as exc:
            raise CostEstimateError(
                f"kernel.estimate_cost failed for point {point.index} ({point.label()}): "
                f"{type(exc).__name__}: {exc}") from exc
    return out


def point_costs(grid: Grid, rate: float | None = None) -> dict[int, float]:
    """Estimated core-seconds of one realization of each point (see :func:`point_estimates`),
    by which the queue is ordered longest first."""
    return {index: float(est["core_seconds"])
            for index, est in point_estimates(grid, rate).items()}
