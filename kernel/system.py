"""Free-standing particle systems for validation: grains and wall particles placed by hand.

A :class:`System` uses the same state layout and the same compiled kernels as a hopper
realization, with the outflow and the jam monitor switched off, so that binary collisions,
sliding and free fall test exactly the code that campaigns run.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from . import layout as L
from . import state as S
from .jitcache import load_kernels
from .scene import GRAVITY, Scene, disk_inverse_inertia


class System:
    """Grains ``position`` [n, 2] (m) with ``velocity`` [n, 2] (m/s), ``spin`` [n] (rad/s) and
    ``diameter`` [n] (m), and immobile wall particles at ``wall_position`` [n_wall, 2] (m),
    with the materials and numerics of ``scene``. ``gravity`` in m/s² along −y."""

    def __init__(self, scene: Scene, position, velocity, diameter, wall_position=None,
                 spin=None, gravity: float = GRAVITY, lock_rotation: bool = False):
        position = np.atleast_2d(np.asarray(position, float))
        n = len(position)
        velocity = np.broadcast_to(np.asarray(velocity, float), (n, 2))
        diameter = np.broadcast_to(np.asarray(diameter, float), (n,))
        wall_position = (np.zeros((0, 2)) if wall_position is None
                         else np.atleast_2d(np.asarray(wall_position, float)))
        spin = np.zeros(n) if spin is None else np.broadcast_to(np.asarray(spin, float), (n,))
        self.scene = scene.replace(n_grains=n)
        dt = scene.time_step
        # The cell grids span the grains' region with a margin; wall particles outside it
        # (e.g. one huge particle standing for a flat wall) are binned into its edge cells,
        # which the wall-cell size (≥ wall radius) keeps within reach.
        lo = position.min(axis=0)
        hi = position.max(axis=0)
        span = hi - lo
        margin = 0.5 * span.max() + 20 * scene.large_diameter
        centre_x = 0.5 * (lo[0] + hi[0])
        walls = SimpleNamespace(wall_position=wall_position,
                                is_lid=np.zeros(len(wall_position), bool),
                                wall_top=hi[1] + margin, incline_top=lo[1])

        st = S.new_state(self.scene, 0)
        prm, iprm = S.parameters(self.scene, walls, lid_closed=False)
        # A box around the particles, generous enough for them to move about in.
        half = 0.5 * span[0] + margin
        prm[L.P_X_LO], prm[L.P_X_HI] = centre_x - half, centre_x + half
        prm[L.P_Y_LO], prm[L.P_Y_HI] = lo[1] - margin, hi[1] + margin
        cell, wcell = prm[L.P_CELL], prm[L.P_WCELL]
        iprm[L.I_NCX] = int(np.ceil(2 * half / cell))
        iprm[L.I_NCY] = int(np.ceil((prm[L.P_Y_HI] - prm[L.P_Y_LO]) / cell))
        iprm[L.I_WNCX] = int(np.ceil(2 * half / wcell))
        iprm[L.I_WNCY] = int(np.ceil((prm[L.P_Y_HI] - prm[L.P_Y_LO]) / wcell))
        prm[L.P_SIDE_X] = np.inf
        prm[L.P_TOP_Y] = np.inf
        prm[L.P_GRAVITY] = gravity
        iprm[L.I_LID] = 1  # no outflow, no monitor, no fields
        iprm[L.I_JAM] = 0
        iprm[L.I_FIELDS] = 0
        st["prm"], st["iprm"] = prm, iprm
        x = np.zeros((n, 5, 2))
        x[:, 0] = position
        x[:, 1] = velocity * dt
        st["x"] = x
        phi = np.zeros((n, 5))
        phi[:, 1] = spin * dt
        st["phi"] = phi
        st["radius"] = 0.5 * diameter.copy()
        mass = scene.grain_mass(diameter)
        st["mass"] = mass
        st["inv_mass"] = 1.0 / mass
        st["inv_inertia"] = np.zeros(n) if lock_rotation else disk_inverse_inertia(mass, diameter)
        st["x_build"] = position.copy()
        st["grain_diameter"] = diameter.copy()
        st["wall_base"] = wall_position.copy()
        st["is_lid"] = walls.is_lid
        st["wall_cell_start"] = np.zeros(iprm[L.I_WNCX] * iprm[L.I_WNCY] + 1, np.int64)
        st["wall_order"] = np.zeros(len(wall_position), np.int64)
        self.state = st
        _, bin_walls = load_kernels()
        bin_walls(st["wall_base"], prm, iprm, st["wall_cell_start"], st["wall_order"])
        self._start_accelerations()
        self.time = 0.0

    def _start_accelerations(self) -> None:
        """Seed the integrators with the accelerations at t = 0 (a start with zero
        acceleration would cost a velocity error of g Δt/2 forever)."""
        st = self.state
        force, _ = self.forces()
        order = self.order()
        half_dt2 = 0.5 * self.scene.time_step**2
        acc = force / st["mass"][order][:, None]
        acc[:, 1] -= st["prm"][L.P_GRAVITY]
        st["x"][order, 2] = acc * half_dt2
        st["x"][order, 3] = 0.0
        if st["iprm"][L.I_INTEGRATOR] == L.VERLET:
            st["x"][order, 3] = acc * half_dt2
        st["fs"][L.F_MAX_OVERLAP] = 0.0
        if st["pair_xi"].shape[0]:
            st["pair_xi"][:] = 0.0
            st["wpair_xi"][:] = 0.0

    def order(self) -> np.ndarray:
        """Rows of the grains by their original index (rebuilds reorder the arrays)."""
        st = self.state
        n = st["ist"][L.S_N]
        order = np.empty(n, np.int64)
        order[st["grain_id"][:n]] = np.arange(n)
        return order

    @property
    def position(self) -> np.ndarray:
        return self.state["x"][self.order(), 0].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.state["x"][self.order(), 1] / self.scene.time_step

    @property
    def spin(self) -> np.ndarray:
        return self.state["phi"][self.order(), 1] / self.scene.time_step

    @property
    def max_overlap_fraction(self) -> float:
        return float(self.state["fs"][L.F_MAX_OVERLAP])

    def kinetic_energy(self) -> float:
        st = self.state
        order = self.order()
        m = st["mass"][order]
        v = self.velocity
        inertia = np.where(st["inv_inertia"][order] > 0, 1.0 / np.where(
            st["inv_inertia"][order] > 0, st["inv_inertia"][order], 1.0), 0.0)
        return float(0.5 * (m * (v**2).sum(axis=1)).sum() + 0.5 * (inertia * self.spin**2).sum())

    def potential_energy(self) -> float:
        """Elastic energy ½ k_n x² stored in the normal springs of all overlaps, J (an O(N²)
        sum, for validation)."""
        pos = self.position
        radius = 0.5 * self.state["grain_diameter"]
        k = self.scene.normal_stiffness
        d = np.sqrt(((pos[:, None, :] - pos[None, :, :]) ** 2).sum(axis=-1))
        overlap = np.triu(radius[:, None] + radius[None, :] - d, 1)
        energy = 0.5 * k * (overlap[overlap > 0] ** 2).sum()
        walls = self.state["wall_base"]
        if len(walls):
            r_w = 0.5 * self.scene.wall_particle_diameter
            dw = np.sqrt(((pos[:, None, :] - walls[None, :, :]) ** 2).sum(axis=-1))
            ow = radius[:, None] + r_w - dw
            energy += 0.5 * k * (ow[ow > 0] ** 2).sum()
        return float(energy)

    def step(self, n_steps: int) -> int:
        """Advance n_steps; return the kernel status (raises on an unstable state)."""
        from .engine import advance

        st = self.state
        target = st["ist"][L.S_STEP] + n_steps
        status = advance(*st.tuples(), target)
        if status in L.ERRORS:
            from .realization import KernelError

            raise KernelError(L.ERRORS[status], f"system unstable: {L.ERRORS[status]}")
        self.time = float(st["ist"][L.S_STEP] * self.scene.time_step)
        return status

    def forces(self) -> tuple[np.ndarray, np.ndarray]:
        """Contact forces [n, 2] (N) and torques [n] (N m) at the current state, by original
        index, computed through a fresh neighbour list."""
        from .forces import compute_forces
        from .neighbours import rebuild

        st = self.state
        g, p, w, sc, _, _, prm, iprm, fs, ist = st.tuples()
        rebuild(g, p, w, prm, iprm, fs, ist)
        compute_forces(g, p, w, sc, prm, iprm, fs, ist)
        order = self.order()
        return st["force"][order].copy(), st["torque"][order].copy()
