"""Analytic results the kernel is validated against.

Linear spring-dashpot with the force clipped at zero (the kernel's contact-end rule, see
:mod:`kernel.contacts`): for a head-on collision with relative approach speed v₀ the overlap
obeys ẍ = −ω₀² x − γ ẋ (ω₀² = k_n/m̄, γ the damping rate) while the force k x + m̄ γ ẋ is
positive. The force reaches zero at t_f (when ẍ = 0, before the overlap closes); from then on the
grains separate freely at the rebound speed ẋ(t_f), and the overlap closes at
t_c = t_f + x(t_f)/|ẋ(t_f)|.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class NormalCollision:
    restitution: float
    """Rebound speed over approach speed."""
    force_duration: float
    """Time from first touch until the force vanishes, s."""
    contact_duration: float
    """Time from first touch until the overlap closes, s."""
    max_overlap: float
    """Largest overlap, m."""


def normal_collision(stiffness: float, damping: float, reduced_mass: float,
                     approach_speed: float) -> NormalCollision:
    """Head-on collision of the clipped linear spring-dashpot.

    Parameters
    ----------
    stiffness : k_n, N/m.  damping : γ_n, 1/s (force −γ_n m̄ v_n).  reduced_mass : m̄, kg.
    approach_speed : v₀ > 0, m/s.
    """
    w0 = math.sqrt(stiffness / reduced_mass)
    eta = 0.5 * damping
    v0 = approach_speed
    if eta == 0.0:
        t_f = math.pi / w0
        return NormalCollision(1.0, t_f, t_f, v0 / w0)
    if eta < w0:
        w = math.sqrt(w0 * w0 - eta * eta)
        # ẍ ∝ e^{−ηt}[(η² − ω²) sin ωt − 2ηω cos ωt] vanishes at tan ωt = 2ηω/(η² − ω²).
        t_f = (math.pi - math.atan2(2 * eta * w, w * w - eta * eta)) / w

        def x(t):
            return v0 / w * math.exp(-eta * t) * math.sin(w * t)

        def v(t):
            return v0 * math.exp(-eta * t) * (math.cos(w * t) - eta / w * math.sin(w * t))

        t_max = math.atan2(w, eta) / w
    else:
        s = math.sqrt(eta * eta - w0 * w0)
        # x = v₀/(2s)(e^{(s−η)t} − e^{−(s+η)t}); ẍ = 0 where e^{2st} = ((η+s)/(η−s))².
        if s == eta:
            raise ValueError("zero stiffness")
        t_f = math.log((eta + s) / (eta - s)) / s if eta > s else math.inf

        def x(t):
            if s == 0:
                return v0 * t * math.exp(-eta * t)
            return v0 / (2 * s) * (math.exp((s - eta) * t) - math.exp(-(s + eta) * t))

        def v(t):
            if s == 0:
                return v0 * math.exp(-eta * t) * (1 - eta * t)
            return v0 / (2 * s) * ((s - eta) * math.exp((s - eta) * t)
                                   + (s + eta) * math.exp(-(s + eta) * t))

        if s == 0:
            t_max = 1 / eta
        else:
            t_max = math.log((s + eta) / (eta - s)) / (2 * s)
    x_f = x(t_f)
    v_f = v(t_f)
    rebound = -v_f
    t_c = t_f + x_f / rebound if rebound > 0 else math.inf
    return NormalCollision(rebound / v0, t_f, t_c, x(t_max))


def sliding_impact(normal_speed: float, tangential_speed: float, friction: float,
                   restitution: float, radius: float) -> dict:
    """Oblique impact of a disk (I = m r²/2) on a fixed particle when the contact slides
    throughout: the tangential impulse is μ times the normal one, J_t = μ (1 + e) m̄ v_n.

    Returns the tangential velocity of the centre after impact (m/s) and the spin (rad/s;
    positive counter-clockwise for a disk hitting a surface below it while moving in +x), and
    whether gross sliding holds (the contact-point slip never reverses: 3 μ (1 + e) v_n < v_t
    for a disk on an immobile wall).
    """
    dv = friction * (1 + restitution) * normal_speed
    return {"tangential_speed": tangential_speed - dv,
            "spin": -2.0 * dv / radius,
            "sliding_throughout": 3.0 * dv < tangential_speed}


def incline_acceleration(angle_deg: float, friction: float, rolling: bool = True) -> float:
    """Acceleration along an incline of a disk (rolling) or of a block (rotation locked), m/s².

    A disk rolls without slipping while tan θ ≤ 3μ, with a = (2/3) g sin θ; beyond it slides
    with a = g (sin θ − μ cos θ). A block holds while tan θ ≤ μ.
    """
    from .scene import GRAVITY

    th = math.radians(angle_deg)
    if rolling and math.tan(th) <= 3 * friction:
        return 2.0 / 3.0 * GRAVITY * math.sin(th)
    if not rolling and math.tan(th) <= friction:
        return 0.0
    return GRAVITY * (math.sin(th) - friction * math.cos(th))
