"""The scene: every parameter of one hopper realization, validated once.

A :class:`Scene` is a frozen dataclass in SI units (angles in degrees). Its field names are the
names grid files use. Construction validates every value and raises :class:`SceneError`, which
names the offending key, the value given and what is allowed, before any expensive work starts.

Derived quantities (masses, spring constants, damping rates, the time step, the Hertz collision
time) are properties, computed from the fields; nothing derived is stored.

References
----------
L. Kondic, "Simulations of two dimensional hopper flow", Granular Matter 16, 235 (2014).
L. Kondic, "Dynamics of spherical particles on a surface", Phys. Rev. E 60, 751 (1999).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

import numpy as np
from scipy import special

GRAVITY = 9.81
"""Gravitational acceleration g, m/s²."""

MONITOR_FALL_SPEED_FRACTION = 0.1
"""The jam monitor counts a grain in its region only while it falls faster than this many
√(g d_l) (:attr:`Scene.monitor_fall_speed`)."""


def disk_mass(density, thickness, diameter):
    """Mass m = ρ h π d²/4 (kg) of a disk of density ρ (kg/m³), thickness h (m) and diameter d
    (m; a float or an array). The one home of the formula: :meth:`Scene.grain_mass` and every
    other mass in the code (state arrays, the LAMMPS set-up) come from it."""
    return density * thickness * math.pi * diameter**2 / 4.0


def disk_inverse_inertia(mass, diameter):
    """1/I (1/(kg m²)) of a solid disk of mass m (kg) and diameter d (m): I = m d²/8. The one
    home of the formula, for the hopper's grains and for hand-placed systems alike."""
    return 8.0 / (mass * diameter**2)


def damping_rate(restitution, contact_time):
    """Normal damping rate γ_n = −2 ln(e)/τ_c (1/s) of the linear spring-dashpot that gives
    restitution e over a contact of duration τ_c (s) (MODEL.md, "Time scales")."""
    return -2.0 * math.log(restitution) / contact_time

FRICTION_MODELS = ("static", "kinetic")
INTEGRATORS = ("gear4", "verlet")
SHAKE_DIRECTIONS = ("vertical", "horizontal")
SHAKE_PROFILES = ("smooth", "sine")

# A time step is accepted when, for every kind of contact in the scene, ω Δt and γ Δt stay
# below these limits (ω the fastest normal or tangential contact frequency, γ the strongest
# normal damping rate, both per binary contact; the tangential dashpot is left out because the
# Coulomb cap bounds the force it can exert). They lie well inside the binary
# stability bounds (ω Δt = 2 for undamped Verlet) because a grain in a packing has several
# contacts at once, and they were calibrated on hopper packings (docs/numerics.md): with the
# default materials Gear failed at δ = 20 for one seed in six (γΔt = 0.10) and at δ = 10, Verlet
# never settled at δ = 10 or 13 (ωΔt = 0.48) but did at δ = 20 (0.31), nor at e = 0.05 below
# δ = 40 (γΔt = 0.15); Gear at e = 0.05, δ = 50 (γΔt = 0.18) and
# Verlet at e = 1e-3, δ = 50 (γΔt = 0.41) were unstable; Gear ran a size ratio of 4 from δ ≈ 40
# (ωΔt = 0.49) and e = 1e-4 at δ = 200 (γΔt = 0.09). Gear's ω limit was first set just below
# the δ = 20 failure (ωΔt = 0.31); at its δ = 21 (0.296) settling turned out to hang on
# round-off (2 of 8 seeds never settled after a change of summation order), while δ = 22-28
# settled every seed in 0.5 s, so it became 0.28 (δ ≥ 23). That was 300-grain packings: at
# δ = 23 (ω Δt = 0.271), 4 of 8 500-grain and 0 of 8 2,000-grain packings settled; at δ = 26
# (0.240) all of those but 0 of 4 of the default 8,750 grains; at δ = 30 (0.208) every size
# (bench.settle, docs/numerics.md "Settling across packing sizes"). So it is 0.21 (δ ≥ 30 for
# the default materials).
STABILITY_LIMITS = {"gear4": (0.21, 0.1), "verlet": (0.32, 0.15)}
"""Integrator → (largest ω Δt, largest γ Δt)."""


def walls_bend_at_rim(rim_length: float, wall_angle: float, rim_angle: float) -> bool:
    """Whether a scene's walls bend at the rim (:attr:`Scene.rim_bends`), from its parameters
    alone: a rim exists and the wall is steeper than the rim's angle."""
    return rim_length > 0.0 and wall_angle > rim_angle


PRESETS: dict[str, dict[str, Any]] = {
    "none": {},
    "fast": {"integrator": "verlet", "steps_per_collision": 20.0},
}
"""Named numerical settings (:attr:`Scene.preset`): preset → the scene keys it sets.

"fast" is velocity Verlet at δ = 20, 2.5 times fewer steps than the default Gear at δ = 50,
validated on jam statistics (jams per grain, mean survival time) at a jamming outlet and on the
flux and empty time of the default scene (docs/numerics.md, "Jam statistics against the time
step"). Its cost in collision accuracy: a binary restitution error of 1.9 % (0.8 % at δ = 50),
rebound spin 0.6 % (0.24 %), contact duration 8e-4 (4e-5 with Gear at δ = 50)."""


class SceneError(ValueError):
    """A scene parameter is invalid. ``key`` names the parameter."""

    def __init__(self, key: str, message: str):
        self.key = key
        super().__init__(f"scene parameter '{key}': {message}")


@dataclass(frozen=True)
class Scene:
    """One hopper realization's parameters (SI units, angles in degrees).

    Defaults are the base case of Kondic (2014): 8,750 bidisperse disks in a 43 cm hopper with
    60° walls and a 4.5 cm outlet, e = 0.5, μ = 0.8, static friction, Gear integration at
    δ = τ_c/Δt = 50.
    """

    # --- geometry -------------------------------------------------------------------------
    n_grains: int = 8750
    """Number of grains N."""
    hopper_width: float = 0.43
    """Clear width W between the surfaces of the two side walls, m."""
    outlet_width: float = 0.045
    """Clear width D of the outlet between the surfaces of its rim particles, m."""
    wall_angle: float = 60.0
    """Angle θ of the inclined walls to the horizontal, degrees (0 = flat-bottomed silo)."""
    wall_particle_diameter: float = 0.0077
    """Diameter of the immobile particles that make the walls, m. With the spacing it sets the
    wall roughness."""
    wall_particle_spacing: float = 1.0
    """Centre-to-centre distance of neighbouring wall particles, in wall-particle diameters."""
    exit_depth: float = 0.03
    """Grains whose centre falls this far below the outlet leave the system, m. Must exceed the
    jam-monitor region (2 d_l)."""

    # --- grains -----------------------------------------------------------------------------
    small_diameter: float = 0.00602
    """Diameter d_s of the small grains, m."""
    large_diameter: float = 0.00770
    """Diameter d_l of the large grains, m."""
    small_fraction: float = 0.62
    """Probability that a grain is small (number fraction)."""
    thickness: float = 0.0032
    """Disk thickness h, m (mass m = ρ h π d²/4)."""
    density: float = 1000.0
    """Grain density ρ, kg/m³."""

    # --- material ---------------------------------------------------------------------------
    youngs_modulus: float = 4.8e6
    """Young's modulus Y, Pa. Used for the Hertz collision time that is reported."""
    poisson_ratio: float = 0.5
    """Poisson ratio σ."""
    collision_time: float = 8.0e-4
    """Collision time τ_c of the linear model for two large grains, s; sets k_n = π² m_l/(2τ_c²).
    0 means: use the Hertz collision time from Y and σ (:attr:`hertz_collision_time`, which is
    reported either way), so that Y sets the stiffness."""
    restitution: float = 0.5
    """Normal restitution e_n between grains, in (0, 1]."""
    friction: float = 0.8
    """Static friction coefficient μ between grains (≥ 0)."""
    wall_restitution: float = 0.5
    """Normal restitution e_w between a grain and a wall particle, in (0, 1]."""
    wall_friction: float = 0.8
    """Friction coefficient μ_w between a grain and a wall particle (≥ 0)."""
    rim_length: float = 0.024
    """Length of the outlet's edge, m: the wall particles whose centres lie within this
    distance of a rim particle's centre (the rim particle itself included) form the rim and
    touch grains with :attr:`rim_friction` instead of μ_w. 0: no rim, every wall particle has
    μ_w."""
    rim_friction: float = 0.1
    """Friction coefficient between a grain and a rim particle (≥ 0); see :attr:`rim_length`.
    The default 0.1 is a calibration on the paper's Tables 3 and 4 together: the clogging of
    Table 3 at the smallest outlets, at the price of a 2.7 cm hopper that empties ~15 % slower
    than Table 4 (docs/model.md, docs/validation.md, "Flux and clogging together")."""
    rim_particle_spacing: float = 0.5
    """Centre-to-centre distance of the rim's particles along the inclined wall, in wall-particle
    diameters (a smaller one makes the outlet's edge smoother than the wall)."""
    rim_angle: float = 52.5
    """Inclination of the rim to the horizontal, degrees, in (0, 90]. A wall steeper than this
    bends to it over the rim's length (the outlet's edge is chamfered at ``rim_angle``; the
    wall above the bend keeps θ); a wall no steeper runs straight to the outlet. The default
    is a calibration on the paper's Table 2 (θ = 60°) that leaves every θ ≤ 52.5° scene, Table
    4's included, as it was (docs/model.md; 47.5° with the frictionless rim of issue 9). 90:
    the rim follows the wall at every θ."""
    friction_model: str = "static"
    """"static": Cundall–Strack spring, k_t = tangential_stiffness_ratio · k_n;
    "kinetic": viscous friction only, k_t = 0 (no tangential history)."""
    tangential_stiffness_ratio: float = 0.8
    """k_t/k_n of the static friction model."""

    # --- numerics ---------------------------------------------------------------------------
    preset: str = "none"
    """A named numerical setting from :data:`PRESETS`: "fast" sets integrator = "verlet" and
    steps_per_collision = 20 (docs/numerics.md, "Jam statistics against the time step");
    "none" leaves them to the keys below. Giving one of the preset's keys another value than
    the preset's is an error."""
    integrator: str = "gear4"
    """"gear4": Gear predictor–corrector storing derivatives up to the 4th (5 values);
    "verlet": velocity Verlet."""
    steps_per_collision: float = 50.0
    """δ = τ_c/Δt."""
    check_time_step: bool = True
    """Refuse a Δt beyond the stability limits (STABILITY_LIMITS). Turn off only to study
    what happens beyond them (convergence studies); the kernel still stops unstable runs."""
    overlap_limit: float = 0.2
    """A run stops as unstable when an overlap exceeds this fraction of the smaller diameter."""
    neighbour_skin: float = 0.25
    """Verlet-list skin, in small-grain diameters."""

    # --- procedure ----------------------------------------------------------------------------
    max_time: float = 200.0
    """Simulated time after opening at which a run stops with status "time_limit", s."""
    recirculate: bool = False
    """False: a discharge, the hopper empties. True: a grain that leaves is put back at the top
    of the fill, at rest, at a random free place on its surface, so the fill and the outlet
    are stationary; the run ends at ``target_jams``, ``target_grains`` or ``max_time``, the
    first reached (docs/model.md, "Recirculating hopper")."""
    target_jams: int = 0
    """End the run (status "jam_target") at the detection of this many jams; 0: no target."""
    target_grains: int = 0
    """End the run (status "grain_target") when this many grains have left (each exit of a
    recirculated grain counts); 0: no target."""
    settle_speed: float = 0.005
    """The packing counts as settled once no grain moves faster than this, m/s."""
    max_settle_time: float = 10.0
    """Settling that has not met settle_speed after this long is an error, s."""
    jam_detection: bool = True
    """Monitor the region below the outlet for jams."""
    jam_check_time: float = 0.0
    """How long no grain may fall through the monitor region before the flow counts as jammed
    (and after a shake, how long the monitor waits for the flow to restart), s; 0: t_check =
    2 √(d_l/g), the time a grain dropped from rest at the outlet takes to cross the region
    (:attr:`check_time`; docs/model.md, "Jams and shakes"). The paper gives no value, only "an
    error of the order of 0.1 s" in its survival times."""
    shaking: bool = True
    """Shake the hopper to unjam; without it the first jam ends the run ("jammed")."""
    shake_amplitude: float = 0.005
    """Amplitude A of one shake of the walls, m (the peak displacement of the smooth profile;
    5 mm: with T = 0.04 s the same peak wall speed 0.39 m/s and acceleration 6.3 g as the
    former 2.5 mm sine shake, reached from rest; docs/model.md, "Shaking")."""
    shake_period: float = 0.04
    """Period (and duration) of one shake, s."""
    shake_direction: str = "vertical"
    """Direction of the shake: "vertical" or "horizontal"."""
    shake_profile: str = "smooth"
    """Wall displacement during one shake of period T and amplitude A: "smooth" is
    A sin²(π s/T), whose velocity starts and ends at zero, so the walls never jump from rest
    (docs/model.md, "Shaking"); "sine" is A sin(2π s/T), which starts and ends at the peak
    speed 2πA/T (the profile before issue 9, kept for comparison)."""
    max_shakes: int = 20
    """Shakes tried on one jam before the run ends with status "unjammable"."""
    shake_stalls: bool = False
    """What the monitor does with a stall: no grain through the region below the outlet for
    t_check and none resting over the opening (the last grains lie on the walls, out of the
    outlet's reach; the remnants on a flat floor). False: the run ends "stalled", no jam is
    logged (a stall is no arch, so not a clog). True: it is logged and shaken like a jam, as
    the paper's monitor, which sees only the empty region, would; if max_shakes do not start
    the flow again and still nothing rests over the opening, the run ends "stalled"
    (docs/model.md, "Jams and shakes")."""
    sample_interval: float = 0.01
    """Interval at which the number of grains in the hopper, N(t), is sampled, s."""
    fields: bool = False
    """Accumulate coarse-grained velocity and pressure fields."""
    field_window: float = 0.01
    """Time window of the coarse-graining, s."""
    field_cell_size: float = 0.0
    """Side of the square coarse-graining cells, m; 0 means 2 d_l."""

    def __post_init__(self) -> None:
        _apply_preset(self)
        _validate(self)

    # --- construction ---------------------------------------------------------------------
    @classmethod
    def parameter_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "Scene":
        """Build a scene from a mapping (e.g. a grid file's [scene] table), refusing unknown
        keys and values of the wrong type with a :class:`SceneError` naming the key."""
        known = {f.name: f for f in fields(cls)}
        kwargs = {}
        for key, value in values.items():
            if key not in known:
                raise SceneError(key, f"unknown parameter{did_you_mean(key, known)}; known: "
                                      f"{', '.join(known)}")
            kwargs[key] = _coerce(key, known[key].type, value)
        # Here every given key is known, so a preset key given at its default value (which
        # __post_init__ cannot tell from one not given) is refused too.
        _refuse_preset_conflicts(kwargs.get("preset", "none"), kwargs)
        return cls(**kwargs)

    def replace(self, **changes: Any) -> "Scene":
        # The preset's keys are set on self already, so a change of one is a conflict even
        # when its new value is the default.
        _refuse_preset_conflicts(changes.get("preset", self.preset), changes)
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    # --- derived quantities -----------------------------------------------------------------
    def grain_mass(self, diameter: float) -> float:
        """Mass m = ρ h π d²/4 of a disk of the given diameter (m; a float or an array), kg."""
        return disk_mass(self.density, self.thickness, diameter)

    @property
    def rim_bends(self) -> bool:
        """Whether the walls bend at the rim: a rim exists and the wall is steeper than
        :attr:`rim_angle`."""
        return walls_bend_at_rim(self.rim_length, self.wall_angle, self.rim_angle)

    @property
    def large_mass(self) -> float:
        return self.grain_mass(self.large_diameter)

    @property
    def small_mass(self) -> float:
        return self.grain_mass(self.small_diameter)

    @property
    def contact_time(self) -> float:
        """τ_c in use, s: collision_time, or the Hertz time when collision_time is 0."""
        return self.collision_time if self.collision_time > 0 else self.hertz_collision_time

    @property
    def normal_stiffness(self) -> float:
        """k_n = π² m_l/(2 τ_c²), N/m: τ_c is the undamped half period of two large grains."""
        return math.pi**2 * self.large_mass / (2.0 * self.contact_time**2)

    @property
    def tangential_stiffness(self) -> float:
        """k_t, N/m: tangential_stiffness_ratio · k_n (static model), 0 (kinetic model)."""
        if self.friction_model == "kinetic":
            return 0.0
        return self.tangential_stiffness_ratio * self.normal_stiffness

    @property
    def normal_damping(self) -> float:
        """γ_n = −2 ln(e_n)/τ_c between grains, 1/s."""
        return damping_rate(self.restitution, self.contact_time)

    @property
    def wall_normal_damping(self) -> float:
        """γ_n = −2 ln(e_w)/τ_c between a grain and a wall particle, 1/s."""
        return damping_rate(self.wall_restitution, self.contact_time)

    @property
    def time_step(self) -> float:
        """Δt = τ_c/δ, s."""
        return self.contact_time / self.steps_per_collision

    @property
    def check_time(self) -> float:
        """t_check: no grain falling through the monitor region for this long is a jam, s;
        ``jam_check_time`` if set, else 2 √(d_l/g)."""
        if self.jam_check_time > 0.0:
            return self.jam_check_time
        return 2.0 * math.sqrt(self.large_diameter / GRAVITY)

    @property
    def monitor_fall_speed(self) -> float:
        """A grain in the monitor region counts as flow only while it falls faster than this,
        m/s: 0.1 √(g d_l) = g t_check/20 at the default t_check, the speed a grain dropped from
        rest has after t_check/20 (having fallen d_l/200). A grain wedged in the opening with its
        centre below the rims' centre line is in the region but at rest, and is no flow; a grain
        creeping down slower than this would take more than 10 t_check to cross the region
        (docs/model.md, "Jams and shakes")."""
        return MONITOR_FALL_SPEED_FRACTION * math.sqrt(GRAVITY * self.large_diameter)

    @property
    def effective_field_cell_size(self) -> float:
        return self.field_cell_size if self.field_cell_size > 0 else 2.0 * self.large_diameter

    @property
    def hertz_collision_time(self) -> float:
        """Hertzian collision time of two large grains, s (MODEL.md; Kondic 1999), β = 1/2:

        t_col = I(β) (1 + β/2)^{1/(2+β)} [m/(E d^{1−β})]^{1/(2+β)} v_0^{−β/(2+β)},
        E = Y/[3(1 − σ²)], v_0 = √(2 g d_l), I(β) = 2 ∫₀¹ (1 − u^{2+β})^{−1/2} du,
        with m the mass of a large grain.
        """
        beta = 0.5
        p = 2.0 + beta
        integral = 2.0 * special.beta(1.0 / p, 0.5) / p
        e_eff = self.youngs_modulus / (3.0 * (1.0 - self.poisson_ratio**2))
        v0 = math.sqrt(2.0 * GRAVITY * self.large_diameter)
        m = self.large_mass
        return (
            integral
            * (1.0 + beta / 2.0) ** (1.0 / p)
            * (m / (e_eff * self.large_diameter ** (1.0 - beta))) ** (1.0 / p)
            * v0 ** (-beta / p)
        )

    def contact_kinds(self) -> dict[str, dict[str, float]]:
        """For each kind of contact, its reduced mass (kg), normal and tangential angular
        frequencies (rad/s) and damping rates (1/s). Used for the time-step safety check and
        the analytic collision results.

        The tangential frequency uses the effective tangential mass of two disks, for which a
        contact-point impulse J changes the slip velocity by J(3/m_i + 3/m_j) (I = m d²/8).
        """
        kinds = {}
        ms, ml = self.small_mass, self.large_mass
        pairs = {
            "large-large": (ml, ml, False),
            "large-small": (ml, ms, False),
            "small-small": (ms, ms, False),
            "large-wall": (ml, None, True),
            "small-wall": (ms, None, True),
        }
        kn, kt = self.normal_stiffness, self.tangential_stiffness
        for name, (mi, mj, wall) in pairs.items():
            mbar = mi if wall else mi * mj / (mi + mj)
            m_tangential = mi / 3.0 if wall else 1.0 / (3.0 / mi + 3.0 / mj)
            gamma = self.wall_normal_damping if wall else self.normal_damping
            mu = self.wall_friction if wall else self.friction
            omega_t = math.sqrt(kt / m_tangential) if (kt > 0 and mu > 0) else 0.0
            kinds[name] = {
                "reduced_mass": mbar,
                "omega_normal": math.sqrt(kn / mbar),
                "omega_tangential": omega_t,
                "damping_normal": gamma,
            }
        return kinds

    def max_stable_time_step(self) -> float:
        """Largest accepted Δt, s: ω Δt and γ Δt within :data:`STABILITY_LIMITS` of the
        scene's integrator for every contact kind."""
        omega_limit, gamma_limit = STABILITY_LIMITS[self.integrator]
        bounds = []
        for kind in self.contact_kinds().values():
            for omega in (kind["omega_normal"], kind["omega_tangential"]):
                if omega > 0:
                    bounds.append(omega_limit / omega)
            if kind["damping_normal"] > 0:
                bounds.append(gamma_limit / kind["damping_normal"])
        return min(bounds)

    def summary(self) -> dict[str, float]:
        """Derived numbers worth reporting with a run."""
        return {
            "normal_stiffness": self.normal_stiffness,
            "tangential_stiffness": self.tangential_stiffness,
            "normal_damping": self.normal_damping,
            "wall_normal_damping": self.wall_normal_damping,
            "time_step": self.time_step,
            "max_stable_time_step": self.max_stable_time_step(),
            "check_time": self.check_time,
            "collision_time": self.contact_time,
            "hertz_collision_time": self.hertz_collision_time,
        }


def did_you_mean(word: str, known) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``known`` to a misspelt ``word``, or ``""``
    when none is close; the one spelling hint of the scene, the grid file and the command."""
    import difflib

    match = difflib.get_close_matches(word, list(known), n=1)
    return f" (did you mean '{match[0]}'?)" if match else ""


def _coerce(key: str, annotation: Any, value: Any) -> Any:
    kind = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", "")
    if kind == "bool":
        if not isinstance(value, (bool, np.bool_)):
            raise SceneError(key, f"must be true or false, got {value!r}")
        return bool(value)
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise SceneError(key, f"must be a whole number, got {value!r}")
        return int(value)
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise SceneError(key, f"must be a number, got {value!r}")
        return float(value)
    if kind == "str":
        if not isinstance(value, str):
            raise SceneError(key, f"must be a string, got {value!r}")
        return value
    return value


def _preset_conflict(preset: str, key: str, given: Any, value: Any) -> None:
    raise SceneError(key, f"{given!r} contradicts preset = {preset!r}, which sets {key} = "
                          f"{value!r}; drop {key} or set preset = \"none\"")


def _refuse_preset_conflicts(preset: Any, given: dict[str, Any]) -> None:
    """A preset key among the explicitly ``given`` ones with another value than the preset's."""
    for key, value in PRESETS.get(preset, {}).items() if isinstance(preset, str) else ():
        if key in given and given[key] != value:
            _preset_conflict(preset, key, given[key], value)


def _apply_preset(s: Scene) -> None:
    """Give the preset's keys their values (the dataclass is frozen, hence object.__setattr__);
    a key already set to another value than its default or the preset's is a conflict."""
    if not isinstance(s.preset, str) or s.preset not in PRESETS:
        raise SceneError("preset", f"must be one of {', '.join(map(repr, PRESETS))}, "
                                   f"got {s.preset!r}")
    defaults = {f.name: f.default for f in fields(s)}
    for key, value in PRESETS[s.preset].items():
        current = getattr(s, key)
        if current == value:
            continue
        if current != defaults[key]:
            _preset_conflict(s.preset, key, current, value)
        object.__setattr__(s, key, value)


def _require(ok: bool, key: str, message: str) -> None:
    if not ok:
        raise SceneError(key, message)


def _validate(s: Scene) -> None:
    for f in fields(s):
        value = getattr(s, f.name)
        if f.type in ("float", float):
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
                raise SceneError(f.name, f"must be a number, got {value!r}")
            _require(math.isfinite(value), f.name, f"must be finite, got {value!r}")
        elif f.type in ("int", int):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise SceneError(f.name, f"must be a whole number, got {value!r}")
        elif f.type in ("bool", bool):
            _require(isinstance(value, (bool, np.bool_)), f.name,
                     f"must be true or false, got {value!r}")

    _require(s.n_grains >= 1, "n_grains", f"must be at least 1, got {s.n_grains}")
    _require(s.n_grains <= 2_000_000, "n_grains", f"must be at most 2,000,000, got {s.n_grains}")
    for key in ("hopper_width", "outlet_width", "wall_particle_diameter", "small_diameter",
                "large_diameter", "thickness", "density", "youngs_modulus",
                "steps_per_collision", "max_time", "shake_period", "sample_interval",
                "field_window", "settle_speed", "max_settle_time", "exit_depth",
                "neighbour_skin", "overlap_limit", "wall_particle_spacing",
                "rim_particle_spacing"):
        value = getattr(s, key)
        _require(value > 0, key, f"must be > 0, got {value!r}")
    _require(0.0 <= s.wall_angle < 90.0, "wall_angle",
             f"must be in [0, 90) degrees, got {s.wall_angle!r}")
    _require(s.outlet_width < s.hopper_width, "outlet_width",
             f"must be smaller than hopper_width = {s.hopper_width} m, got {s.outlet_width!r}")
    _require(s.collision_time >= 0.0, "collision_time",
             f"must be > 0, or 0 for the Hertz time from youngs_modulus, got {s.collision_time!r}")
    _require(s.small_diameter <= s.large_diameter, "small_diameter",
             f"must not exceed large_diameter = {s.large_diameter} m, got {s.small_diameter!r}")
    _require(s.large_diameter <= 4.0 * s.small_diameter + 1e-15, "large_diameter",
             "size ratio d_l/d_s must be at most 4 "
             f"(got {s.large_diameter / s.small_diameter:.3g})")
    _require(0.0 <= s.small_fraction <= 1.0, "small_fraction",
             f"must be in [0, 1], got {s.small_fraction!r}")
    _require(0.0 < s.restitution <= 1.0, "restitution",
             f"must be in (0, 1], got {s.restitution!r}")
    _require(0.0 < s.wall_restitution <= 1.0, "wall_restitution",
             f"must be in (0, 1], got {s.wall_restitution!r}")
    _require(s.friction >= 0.0, "friction", f"must be >= 0, got {s.friction!r}")
    _require(s.wall_friction >= 0.0, "wall_friction", f"must be >= 0, got {s.wall_friction!r}")
    _require(s.rim_friction >= 0.0, "rim_friction", f"must be >= 0, got {s.rim_friction!r}")
    _require(s.rim_length >= 0.0, "rim_length",
             f"must be >= 0 m (0: no rim of its own), got {s.rim_length!r}")
    _require(0.0 < s.rim_angle <= 90.0, "rim_angle",
             f"must be in (0, 90] degrees (90: the rim follows the wall), got {s.rim_angle!r}")
    _require(0.0 <= s.poisson_ratio < 1.0, "poisson_ratio",
             f"must be in [0, 1), got {s.poisson_ratio!r}")
    _require(s.tangential_stiffness_ratio > 0.0, "tangential_stiffness_ratio",
             f"must be > 0 (use friction_model = \"kinetic\" for k_t = 0), "
             f"got {s.tangential_stiffness_ratio!r}")
    _require(s.friction_model in FRICTION_MODELS, "friction_model",
             f"must be one of {', '.join(map(repr, FRICTION_MODELS))}, got {s.friction_model!r}")
    _require(s.integrator in INTEGRATORS, "integrator",
             f"must be one of {', '.join(map(repr, INTEGRATORS))}, got {s.integrator!r}")
    _require(s.shake_direction in SHAKE_DIRECTIONS, "shake_direction",
             f"must be one of {', '.join(map(repr, SHAKE_DIRECTIONS))}, "
             f"got {s.shake_direction!r}")
    _require(s.shake_profile in SHAKE_PROFILES, "shake_profile",
             f"must be one of {', '.join(map(repr, SHAKE_PROFILES))}, got {s.shake_profile!r}")
    _require(s.shake_amplitude >= 0.0, "shake_amplitude",
             f"must be >= 0, got {s.shake_amplitude!r}")
    _require(s.jam_check_time >= 0.0, "jam_check_time",
             f"must be >= 0 (0: 2 sqrt(d_l/g)), got {s.jam_check_time!r}")
    _require(s.max_shakes >= 1, "max_shakes", f"must be at least 1, got {s.max_shakes!r}")
    for key in ("target_jams", "target_grains"):
        _require(0 <= getattr(s, key) < 2**62, key,
                 f"must be >= 0 (0: no target), got {getattr(s, key)!r}")
    _require(s.target_jams == 0 or s.jam_detection, "target_jams",
             f"= {s.target_jams} needs jam_detection = true (no jam is seen without it)")
    _require(s.recirculate or s.target_grains <= s.n_grains, "target_grains",
             f"= {s.target_grains} exceeds the n_grains = {s.n_grains} a discharge has; set "
             "recirculate = true to discharge more")
    _require(s.neighbour_skin <= 1.0, "neighbour_skin",
             f"must be at most 1 small diameter (the neighbour lists hold 8 partners per grain), "
             f"got {s.neighbour_skin!r}")
    _require(s.overlap_limit < 1.0, "overlap_limit",
             f"must be < 1 (a fraction of the smaller diameter), got {s.overlap_limit!r}")
    _require(s.field_cell_size >= 0.0, "field_cell_size",
             f"must be >= 0 (0 means 2 large diameters), got {s.field_cell_size!r}")
    _require(s.exit_depth > 2.0 * s.large_diameter, "exit_depth",
             f"must exceed the jam-monitor depth 2 d_l = {2 * s.large_diameter:.4g} m, "
             f"got {s.exit_depth!r}")
    _require(s.field_window >= s.time_step, "field_window",
             f"must be at least one time step ({s.time_step:.3g} s), got {s.field_window!r}")
    dt_max = s.max_stable_time_step()
    if s.check_time_step and s.time_step > dt_max:
        delta_min = s.contact_time / dt_max
        raise SceneError(
            "steps_per_collision",
            f"δ = {s.steps_per_collision:g} gives Δt = {s.time_step:.3g} s, unsafe for the "
            f"stiffest, lightest or most damped contact in this scene with {s.integrator} "
            f"(safe Δt ≤ {dt_max:.3g} s); use steps_per_collision ≥ {math.ceil(delta_min)}",
        )
