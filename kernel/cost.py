"""The cost model of one realization, for planning and longest-first scheduling."""

from __future__ import annotations

import math

import numpy as np

from .scene import GRAVITY, Scene

MEASURED_RATE = 2.9e7
"""Kernel speed on one core of the development machines (default scene, Gear, dense discharge),
grain-steps/s, used for cost estimates: the quiet-machine median of ``campaign bench --lammps``
at the vectorized-corrector kernel (2.97 × 10⁷; 2.92, 2.97 and 3.08 in three runs,
BENCHMARKS.md), rounded down; a loaded machine runs slower."""

BEVERLOO_C = 1.14
BEVERLOO_K = 1.20
"""Discharge rate N/T = C (φ/a_d) √g (D − k d)^{3/2} (a_d the mean grain's area, φ = 0.82):
fitted to the default scene's full discharges at θ = 45° (Table 4, docs/validation.md: 39.78 s
at D = 2.7 cm, the mean of 17, and 14.65 s at 4.5 cm, with issue 22's rim); other wall angles
through FLUX_BY_ANGLE. Rough by design: it ranks tasks and plans core-hours, jams aside."""

FLUX_BY_ANGLE = ((15.0, 0.84), (30.0, 0.90), (45.0, 1.0), (60.0, 1.13))
"""(wall angle θ in degrees, discharge rate over the rate at 45°): measured on 2,000-grain
discharges at D = 4.1 and 5 cm (examples/flux-angle.toml; the two outlets agree within 1.5 %:
0.846/0.839, 0.895/0.904, 1/1, 1.141/1.112; BENCHMARKS.md, "Cost model against the wall
angle"). Linear between the angles, held at the ends beyond them: below 15° the flux falls
towards the θ = 0 hopper's never-emptying, which max_time caps; above 60° it is not measured."""

JAM_PROBABILITY_2P7CM = 5.3e-4
JAM_PROBABILITY_DECAY = 595.0
"""Jams per grain discharged ≈ JAM_PROBABILITY_2P7CM · exp(−JAM_PROBABILITY_DECAY (D − 2.7 cm))
(D in m), for pricing a run that ends at a number of jams: the exponential law fitted to the
default scene's 1,000-grain recirculating hopper at θ = 45° from 2.7 to 3.9 cm
(examples/critical-outlet-small.toml: p = exp(8.52 − 3.96 D/d), d = 0.666 cm; 54 jams in
3.1 × 10⁶ grains; docs/validation.md, "The jam probability beyond the paper's outlets"), where
target_jams is used. Kondic's Table 3 falls about 0.7 times as fast (427 per m): its
discharges' wide outlets jam 3–10 times more per grain than a stationary outlet. A rough prior, wall angle and
material aside."""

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
    fraction 0.82) times :func:`flux_factor` of the wall angle, capped at max_time, at N/2 grains
    on average. A recirculating run (or one
    with a target) lasts until its first target: target_grains over the same rate, or
    target_jams over :func:`jam_probability`, capped at max_time, at all N grains throughout
    when recirculating. Returns grain_steps, simulated_time (s), core_seconds at the given
    rate, grains_discharged (what an adaptive plan's jam law is applied to) and discharge_time
    (s, the flowing part).
    """
    d = (scene.small_fraction * scene.small_diameter
         + (1 - scene.small_fraction) * scene.large_diameter)
    pitch = 1.1 * scene.large_diameter
    lattice_height = scene.n_grains * pitch**2 / scene.hopper_width
    fall = math.sqrt(2 * lattice_height / GRAVITY)
    settle = max(SETTLE_PER_FALL * fall + SETTLE_OFFSET, fall + 0.1)
    opening = max(scene.outlet_width - BEVERLOO_K * d, 0.2 * d)
    grains_per_second = (BEVERLOO_C * (0.82 / (math.pi * d**2 / 4)) * math.sqrt(GRAVITY)
                         * opening**1.5 * flux_factor(scene.wall_angle))
    # A run lasts until its first target: a discharge's grains are at most its fill.
    grains = scene.target_grains or (math.inf if scene.recirculate else scene.n_grains)
    if scene.target_jams:
        grains = min(grains, scene.target_jams / jam_probability(scene.outlet_width))
    discharge = min(grains / grains_per_second, scene.max_time)
    # Recirculating, the fill stays full; a discharge's averages N/2 when it runs to the end.
    mean_grains = (scene.n_grains if scene.recirculate
                   else scene.n_grains - 0.5 * min(grains, scene.n_grains))
    grain_steps = (settle * scene.n_grains + discharge * mean_grains) / scene.time_step
    return {"grain_steps": grain_steps, "simulated_time": settle + discharge,
            "core_seconds": grain_steps / grain_steps_per_second,
            "grains_discharged": min(grains, discharge * grains_per_second),
            "discharge_time": discharge}


def flux_factor(wall_angle: float) -> float:
    """The discharge rate at wall angle θ (degrees) over the rate at 45° (FLUX_BY_ANGLE; np.interp
    holds the end values beyond the measured angles)."""
    angles, factors = zip(*FLUX_BY_ANGLE)
    return float(np.interp(wall_angle, angles, factors))


def jam_probability(outlet_width: float) -> float:
    """Rough jams per grain discharged at outlet width D (m), for pricing (see
    JAM_PROBABILITY_2P7CM)."""
    return JAM_PROBABILITY_2P7CM * math.exp(-JAM_PROBABILITY_DECAY * (outlet_width - 0.027))
