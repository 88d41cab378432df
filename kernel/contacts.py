"""Contact laws between two disks (MODEL.md, "Contact forces"), as a scalar compiled function.

Normal: linear spring-dashpot F_n = k_n x − γ_n m̄ v_n along n, **clipped at zero**: a contact
never pulls (no cohesion). Near the end of a damped contact the dashpot term would make the force
attractive; with the clip the grains separate freely from the moment the force reaches zero
until the overlap closes. The analytic restitution and contact time for this rule are in
:func:`kernel.theory.normal_collision`.

Tangential (Cundall–Strack): the spring ξ integrates the relative tangential velocity at the
contact point each step, is projected onto the current tangent, ξ' = ξ − n(n·ξ), and gives the
trial force F_t* = −k_t ξ' − γ_t m̄ v_t with γ_t = γ_n/2. The applied force is capped at μ|F_n|
along F_t*; when the cap binds, ξ' is shortened to |F_t|/k_t. With k_t = 0 (kinetic model) only
the capped viscous term acts and no spring is stored.
"""

import math

from numba import njit


@njit(cache=True, inline="always", error_model="numpy", fastmath={"contract", "arcp", "nsz"})
def contact_force(dx, dy, r2, inv_r, dvx, dvy, radius_i, radius_j, omega_i, omega_j, mbar,
                  kn, kt, gamma_n, mu, xi_x, xi_y, dt, friction, history, damped):
    """Force on disk i from disk j, which overlap (|r_i − r_j| < r_i + r_j; the caller checks).

    Parameters
    ----------
    dx, dy : r_i − r_j, m;  r2 = dx² + dy², m²;  inv_r = 1/√r2, 1/m (the caller's: the force
        loop computes it for all touching pairs in a vectorized pass).
    dvx, dvy : v_i − v_j, m/s.
    radius_i, radius_j : m.   omega_i, omega_j : angular velocities, rad/s (counter-clockwise).
    mbar : reduced mass, kg (the grain's own mass against a wall particle).
    kn, kt : N/m.   gamma_n : 1/s.   mu : friction coefficient.
    xi_x, xi_y : tangential spring before this step, m.   dt : time step, s.
    friction, history, damped : whether tangential forces act, whether a spring is kept, and
        whether γ_n > 0 (e < 1); without them that work is skipped.

    Returns
    -------
    (fx, fy, n_cross_ft, fn, overlap, xi_x, xi_y)
        Force (fx, fy) on i (−(fx, fy) on j), n × F_t (the torques are −r_i n × F_t on i and
        −r_j n × F_t on j), the normal force magnitude fn ≥ 0, the overlap x (m) and the updated
        spring. A caller forgets the spring (ξ = 0) when a pair stops overlapping.
    """
    nx = dx * inv_r
    ny = dy * inv_r
    overlap = radius_i + radius_j - r2 * inv_r
    vn = dvx * nx + dvy * ny
    fn = kn * overlap
    if damped:
        fn -= gamma_n * mbar * vn
        if fn < 0.0:
            fn = 0.0
    fx = fn * nx
    fy = fn * ny
    n_cross_ft = 0.0
    if friction:
        # Relative velocity of the contact point: v_i − v_j − (r_i ω_i + r_j ω_j) t, t = z × n;
        # the spin term is tangential, so the tangential part is v − v_n n plus it.
        spin = radius_i * omega_i + radius_j * omega_j
        vtx = dvx - vn * nx + spin * ny
        vty = dvy - vn * ny - spin * nx
        gamma_t = 0.5 * gamma_n * mbar
        if history:
            xi_x += vtx * dt
            xi_y += vty * dt
            xin = xi_x * nx + xi_y * ny
            xi_x -= xin * nx
            xi_y -= xin * ny
            ftx = -kt * xi_x - gamma_t * vtx
            fty = -kt * xi_y - gamma_t * vty
        else:
            ftx = -gamma_t * vtx
            fty = -gamma_t * vty
        ft2 = ftx * ftx + fty * fty
        cap = mu * fn
        if ft2 > cap * cap:
            scale = cap / math.sqrt(ft2)
            ftx *= scale
            fty *= scale
            if history:
                spring = kt * math.sqrt(xi_x * xi_x + xi_y * xi_y)
                if spring > cap:
                    shrink = cap / spring
                    xi_x *= shrink
                    xi_y *= shrink
        fx += ftx
        fy += fty
        n_cross_ft = nx * fty - ny * ftx
    return fx, fy, n_cross_ft, fn, overlap, xi_x, xi_y
