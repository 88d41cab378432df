"""The cost model of one realization, for planning and longest-first scheduling."""

from __future__ import annotations

import math

from .scene import GRAVITY, Scene

MEASURED_RATE = 2.9e7
"""Kernel speed on one core of the development machines (default scene, Gear, dense discharge),
grain-steps/s, used for cost estimates: the quiet-machine median of ``campaign bench --lammps``
at the vectorized-corrector kernel (2.97 × 10⁷; 2.92, 2.97 and 3.08 in three runs,
BENCHMARKS.md), rounded down; a loaded machine runs slower."""

BEVERLOO_C = 1.12
BEVERLOO_K = 0.96
"""Discharge rate N/T = C (φ/a_d) √g (D − k d)^{3/2} (a_d the mean grain's area, φ = 0.82):
fitted to the default scene's full discharges at θ = 45° (Table 4, docs/validation.md: 35.75 s at
D = 2.7 cm, 13.95 s at 4.5 cm; the 60° hopper empties about 16 % faster). Rough by design: it
ranks tasks and plans core-hours, jams and the wall angle aside."""

SETTLE_PER_FALL = 4.3
SETTLE_OFFSET = -0.6
"""Settling time ≈ SETTLE_PER_FALL × t_f + SETTLE_OFFSET (s), t_f the free fall of the fill."""


def estimate_cost(scene: Scene, grain_steps_per_second: float = MEASURED_RATE) -> dict[str, float]:
    """Rough cost of one realization, for planning and longest-first scheduling.

    Settling is taken as 4.3 t_f − 0.6 s (at least t_f + 0.1 s, the shortest settle the
    driver allows), t_f the free-fall time of the initial lattice's height, at all N grains: a
    fit to measured settles from 300 to 8,750 grains (docs/numerics.md; the earlier 2 t_f + 0.3 s
    overestimated small packings by 60 % and underestimated the default one by 30 %). It is
    counted for every realization, also those whose packing will come from the cache: the
    recorded cost of a cached packing is its settling's (``packing_settle_wall_time``). The
    discharge as N over a 2D Beverloo rate with C = BEVERLOO_C, k = BEVERLOO_K (grains at area
    fraction 0.82), capped at max_time, at N/2 grains on average. Returns grain_steps, simulated_time (s) and core_seconds at the given rate.
    """
    d = (scene.small_fraction * scene.small_diameter
         + (1 - scene.small_fraction) * scene.large_diameter)
    pitch = 1.1 * scene.large_diameter
    lattice_height = scene.n_grains * pitch**2 / scene.hopper_width
    fall = math.sqrt(2 * lattice_height / GRAVITY)
    settle = max(SETTLE_PER_FALL * fall + SETTLE_OFFSET, fall + 0.1)
    opening = max(scene.outlet_width - BEVERLOO_K * d, 0.2 * d)
    grains_per_second = BEVERLOO_C * (0.82 / (math.pi * d**2 / 4)) * math.sqrt(GRAVITY) * opening**1.5
    discharge = min(scene.n_grains / grains_per_second, scene.max_time)
    grain_steps = (settle * scene.n_grains + discharge * 0.5 * scene.n_grains) / scene.time_step
    return {"grain_steps": grain_steps, "simulated_time": settle + discharge,
            "core_seconds": grain_steps / grain_steps_per_second}
