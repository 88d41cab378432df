"""The full state of one realization as named numpy arrays, and its HDF5 form.

Everything the compiled kernels read or write lives in one :class:`State` (a dict of arrays), so
that a checkpoint is the state written verbatim and a run continued from it is bit-identical.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np

from . import layout as L
from .geometry import build_hopper, initial_grains
from .scene import GRAVITY, Scene, damping_rate, disk_inverse_inertia

PAIRS_PER_GRAIN = 8
"""Capacity of the grain–grain list per grain. A dense 2D packing with a skin of d_s/4 has
fewer than 4 listed partners per grain (each pair listed once); a list that overflows means
grains have collapsed into each other, which the kernel reports as an unstable state."""
WALL_PAIRS_PER_GRAIN = 4
GRID_MARGIN = 4.0
"""Empty cells (in large diameters) kept around the walls and below the exit line."""
SETTLE_RESTITUTION = 0.5
"""Settling uses e = min(e_n, SETTLE_RESTITUTION) (and the same for walls), so that scenes
with little or no dissipation (e → 1) still come to rest; the discharge uses the scene's e."""

GRAIN_KEYS = ("x", "phi", "radius", "mass", "inv_mass", "inv_inertia", "grain_id", "x_build",
              "alive")
PAIR_KEYS = ("pair_start", "pair_j", "pair_xi", "wpair_start", "wpair_j", "wpair_xi")
WALL_KEYS = ("wall_base", "wall_cell_start", "wall_order")
SCRATCH_KEYS = ("force", "torque", "normal_load")
LOG_KEYS = ("jam_f", "jam_i", "shake_log", "samples", "exit_time")
FIELD_KEYS = ("field_acc", "field_stats")


class State(dict):
    """Arrays of one realization (see :func:`new_state` for their shapes and units)."""

    def tuples(self):
        """The argument groups the compiled kernels take.

        The kernels index the scalar vectors without bounds checks, so vectors of another
        version's length (a state saved before a slot was added, loaded without
        :meth:`kernel.Realization.load_checkpoint`'s conversion) are refused here rather than
        read or written past their end."""
        for key, size in (("prm", L.N_PRM), ("iprm", L.N_IPRM), ("fs", L.N_FS),
                          ("ist", L.N_IST)):
            if self[key].shape != (size,):
                raise ValueError(f"state vector {key!r} has {self[key].shape[0]} slots, this "
                                 f"version's kernels take {size}: a state of another version")
        return (tuple(self[k] for k in GRAIN_KEYS), tuple(self[k] for k in PAIR_KEYS),
                tuple(self[k] for k in WALL_KEYS), tuple(self[k] for k in SCRATCH_KEYS),
                tuple(self[k] for k in LOG_KEYS), tuple(self[k] for k in FIELD_KEYS),
                self["prm"], self["iprm"], self["fs"], self["ist"])


def parameters(scene: Scene, hopper, lid_closed: bool) -> tuple[np.ndarray, np.ndarray]:
    """The kernels' parameter vectors ``(prm, iprm)`` (slots in :mod:`kernel.layout`) for
    ``scene`` in a hopper whose walls reach ``hopper.wall_top`` (m); while ``lid_closed``
    (settling) with the settling restitution and no monitor or fields."""
    prm = np.zeros(L.N_PRM)
    iprm = np.zeros(L.N_IPRM, np.int64)
    d_l = scene.large_diameter
    r_w = 0.5 * scene.wall_particle_diameter
    skin = scene.neighbour_skin * scene.small_diameter
    margin = GRID_MARGIN * d_l + scene.shake_amplitude
    x_hi = 0.5 * scene.hopper_width + scene.wall_particle_diameter + margin
    y_lo = -scene.exit_depth - margin
    y_hi = hopper.wall_top + margin
    cell = d_l + skin
    wcell = 0.5 * d_l + r_w + skin
    prm[L.P_DT] = scene.time_step
    prm[L.P_KN] = scene.normal_stiffness
    prm[L.P_KT] = scene.tangential_stiffness
    e_n, e_w = scene.restitution, scene.wall_restitution
    if lid_closed:
        e_n, e_w = min(e_n, SETTLE_RESTITUTION), min(e_w, SETTLE_RESTITUTION)
    prm[L.P_GAMMA_N] = damping_rate(e_n, scene.contact_time)
    prm[L.P_GAMMA_W] = damping_rate(e_w, scene.contact_time)
    prm[L.P_MU] = scene.friction
    prm[L.P_MU_W] = scene.wall_friction
    prm[L.P_RIM_X] = 0.5 * scene.outlet_width + r_w
    prm[L.P_RIM_LENGTH] = scene.rim_length
    prm[L.P_MU_RIM] = scene.rim_friction
    prm[L.P_GRAVITY] = GRAVITY
    prm[L.P_SKIN] = skin
    prm[L.P_WALL_RADIUS] = r_w
    prm[L.P_HALF_OUTLET] = 0.5 * scene.outlet_width
    prm[L.P_REGION_DEPTH] = 2.0 * d_l
    prm[L.P_CHECK_TIME] = scene.check_time
    prm[L.P_FALL_SPEED] = scene.monitor_fall_speed
    prm[L.P_EXIT_Y] = -scene.exit_depth
    prm[L.P_X_LO], prm[L.P_X_HI] = -x_hi, x_hi
    prm[L.P_Y_LO], prm[L.P_Y_HI] = y_lo, y_hi
    prm[L.P_CELL] = cell
    prm[L.P_WCELL] = wcell
    prm[L.P_OVERLAP_LIMIT] = scene.overlap_limit
    prm[L.P_SHAKE_AMPLITUDE] = scene.shake_amplitude
    prm[L.P_SHAKE_PERIOD] = scene.shake_period
    vertical = scene.shake_direction == "vertical"
    prm[L.P_SHAKE_DX], prm[L.P_SHAKE_DY] = (0.0, 1.0) if vertical else (1.0, 0.0)
    prm[L.P_SAMPLE_INTERVAL] = scene.sample_interval
    prm[L.P_FIELD_WINDOW] = scene.field_window
    fcell = scene.effective_field_cell_size
    prm[L.P_FIELD_CELL] = fcell
    prm[L.P_FIELD_X_LO] = -0.5 * scene.hopper_width
    prm[L.P_FIELD_Y_LO] = -2.0 * d_l
    # A jam with no grain anywhere in the column over the opening is no arch: the grains left
    # cannot reach the outlet (stalled). An arch spans the opening, so crosses that column.
    prm[L.P_ARCH_HEIGHT] = hopper.wall_top + 2.0 * d_l
    prm[L.P_SIDE_X] = 0.5 * scene.hopper_width + r_w
    prm[L.P_TOP_Y] = hopper.wall_top + 2.0 * d_l

    iprm[L.I_INTEGRATOR] = L.GEAR4 if scene.integrator == "gear4" else L.VERLET
    iprm[L.I_FRICTION] = int(scene.friction > 0)
    wall_friction = scene.wall_friction > 0 or (scene.rim_length > 0 and scene.rim_friction > 0)
    iprm[L.I_WALL_FRICTION] = int(wall_friction)
    iprm[L.I_HISTORY] = int(scene.tangential_stiffness > 0
                            and (scene.friction > 0 or wall_friction))
    # Nothing is monitored or accumulated while the lid is closed (settling).
    iprm[L.I_JAM] = int(scene.jam_detection and not lid_closed)
    iprm[L.I_SHAKING] = int(scene.shaking)
    iprm[L.I_SHAKE_PROFILE] = 0 if scene.shake_profile == "smooth" else 1
    iprm[L.I_FIELDS] = int(scene.fields and not lid_closed)
    iprm[L.I_MAX_SHAKES] = scene.max_shakes
    iprm[L.I_SHAKE_STALLS] = int(scene.shake_stalls)
    iprm[L.I_NCX] = math.ceil(2 * x_hi / cell)
    iprm[L.I_NCY] = math.ceil((y_hi - y_lo) / cell)
    iprm[L.I_WNCX] = math.ceil(2 * x_hi / wcell)
    iprm[L.I_WNCY] = math.ceil((y_hi - y_lo) / wcell)
    iprm[L.I_FIELD_NX] = math.ceil(scene.hopper_width / fcell) if scene.fields else 0
    iprm[L.I_FIELD_NY] = (math.ceil((hopper.wall_top - prm[L.P_FIELD_Y_LO]) / fcell)
                          if scene.fields else 0)
    iprm[L.I_LID] = int(lid_closed)
    prm[L.P_INSERT_HALF_WIDTH] = 0.5 * scene.hopper_width
    iprm[L.I_RECIRCULATE] = int(scene.recirculate)
    iprm[L.I_TARGET_JAMS] = scene.target_jams
    iprm[L.I_TARGET_EXITS] = scene.target_grains
    return prm, iprm


def new_state(scene: Scene, seed: int) -> State:
    """The unsettled initial state: grains on the lattice at rest, lid closed.

    Shapes: ``x`` [n, 5, 2] (scaled position derivatives, m), ``phi`` [n, 5] (rad),
    ``radius``/``mass`` [n] (m, kg), pair lists CSR (see :mod:`kernel.neighbours`),
    ``wall_base`` [n_wall, 2] (m), ``exit_time`` [n] (s, NaN until a grain leaves).
    """
    rng = np.random.default_rng(seed)
    position, diameter = initial_grains(scene, rng)
    fill_top = float(position[:, 1].max()) + scene.large_diameter
    hopper = build_hopper(scene, fill_top)
    prm, iprm = parameters(scene, hopper, lid_closed=True)
    n = scene.n_grains
    history = iprm[L.I_HISTORY] == 1
    st = State()
    x = np.zeros((n, 5, 2))
    x[:, 0] = position
    # The lattice grains start apart, so their acceleration at t = 0 is gravity alone; seeding
    # it (slot 3 holds the previous acceleration for Verlet) keeps the first step exact.
    x[:, 2, 1] = -0.5 * GRAVITY * scene.time_step**2
    if scene.integrator == "verlet":
        x[:, 3, 1] = x[:, 2, 1]
    st["x"] = x
    st["phi"] = np.zeros((n, 5))
    st["radius"] = 0.5 * diameter
    mass = scene.grain_mass(diameter)
    st["mass"] = mass
    st["inv_mass"] = 1.0 / mass
    st["inv_inertia"] = disk_inverse_inertia(mass, diameter)
    st["grain_id"] = np.arange(n, dtype=np.int64)
    st["x_build"] = position.copy()
    st["alive"] = np.ones(n, np.uint8)
    st["grain_diameter"] = diameter
    cap = PAIRS_PER_GRAIN * n + 64
    wcap = WALL_PAIRS_PER_GRAIN * n + 64
    st["pair_start"] = np.zeros(n + 1, np.int64)
    st["pair_j"] = np.zeros(cap, np.uint32)
    st["pair_xi"] = np.zeros((cap if history else 0, 2))
    st["wpair_start"] = np.zeros(n + 1, np.int64)
    st["wpair_j"] = np.zeros(wcap, np.uint32)
    st["wpair_xi"] = np.zeros((wcap if history else 0, 2))
    st["wall_base"] = hopper.wall_position.copy()
    st["is_lid"] = hopper.is_lid.copy()
    st["wall_cell_start"] = np.zeros(iprm[L.I_WNCX] * iprm[L.I_WNCY] + 1, np.int64)
    st["wall_order"] = np.zeros(len(hopper.wall_position), np.int64)
    st["force"] = np.zeros((n, 2))
    st["torque"] = np.zeros(n)
    st["normal_load"] = np.zeros(n if scene.fields else 0)
    st["jam_f"] = np.zeros((16, 3))
    st["jam_i"] = np.zeros((16, 2), np.int64)
    st["shake_log"] = np.zeros(16)
    st["samples"] = np.zeros(int(min(scene.max_time, 60.0) / scene.sample_interval) + 2,
                             np.int64)
    st["exit_time"] = np.full(n, np.nan)
    n_field_cells = iprm[L.I_FIELD_NX] * iprm[L.I_FIELD_NY]
    st["field_acc"] = np.zeros((n_field_cells, 5))
    st["field_stats"] = np.zeros((n_field_cells, 9))
    st["prm"] = prm
    st["iprm"] = iprm
    st["fs"] = np.zeros(L.N_FS)
    ist = np.zeros(L.N_IST, np.int64)
    ist[L.S_N] = n
    ist[L.S_N_ALIVE] = n
    ist[L.S_NEED_REBUILD] = 1
    st["ist"] = ist
    st["wall_top"] = np.array(hopper.wall_top)
    st["incline_top"] = np.array(hopper.incline_top)
    return st


def open_outlet(st: State, scene: Scene, seed: int = 0) -> None:
    """Remove the lid, switch to the scene's own restitution and start the clock at t = 0;
    ``seed`` seeds where a recirculating run puts its grains back."""
    keep = ~st["is_lid"]
    new_index = np.cumsum(keep) - 1
    new_index[~keep] = -1
    # Springs of grains resting on the lid are forgotten with it; the rest are renumbered.
    n_wpairs = st["ist"][L.S_N_WPAIRS]
    mapped = new_index[st["wpair_j"][:n_wpairs]]
    if st["wpair_xi"].shape[0]:
        st["wpair_xi"][:n_wpairs][mapped < 0] = 0.0
    st["wpair_j"][:n_wpairs] = np.maximum(mapped, 0)
    st["wall_base"] = st["wall_base"][keep].copy()
    st["is_lid"] = st["is_lid"][keep].copy()
    st["wall_order"] = np.zeros(len(st["wall_base"]), np.int64)
    # The packing may come from the cache, settled by a scene that differs from this one in
    # what acts only after opening (monitor, shaking, fields, restitution): take those from
    # this scene. Grid and geometry depend only on what the packing key covers, so they agree.
    hopper = SimpleNamespace(wall_top=float(st["wall_top"]), incline_top=float(st["incline_top"]))
    prm, iprm = parameters(scene, hopper, lid_closed=False)
    st["prm"], st["iprm"] = prm, iprm
    n_field_cells = iprm[L.I_FIELD_NX] * iprm[L.I_FIELD_NY]
    st["field_acc"] = np.zeros((n_field_cells, 5))
    st["field_stats"] = np.zeros((n_field_cells, 9))
    st["normal_load"] = np.zeros(scene.n_grains if scene.fields else 0)
    ist, fs = st["ist"], st["fs"]
    ist[L.S_STEP] = 0
    ist[L.S_GRAIN_STEPS] = 0
    ist[L.S_REBUILDS] = 0
    ist[L.S_NEED_REBUILD] = 1
    ist[L.S_PHASE] = L.FLOWING
    ist[L.S_N_EXITS] = 0
    fs[L.F_EXIT_MASS] = 0.0
    ist[L.S_RNG] = 1 + (int(seed) * 2654435761 + 12345) % 2147483646
    st["samples"][0] = 0 if scene.recirculate else ist[L.S_N_ALIVE]
    ist[L.S_N_SAMPLES] = 1
    fs[L.F_NEXT_SAMPLE] = scene.sample_interval
    fs[L.F_NEXT_WINDOW] = scene.field_window
    fs[L.F_LAST_OCCUPIED] = 0.0
    fs[L.F_FLOW_START] = 0.0


def grow(st: State, key: str) -> None:
    """Double a log array along its first axis (the kernel asked for room)."""
    a = st[key]
    bigger = np.zeros((2 * a.shape[0],) + a.shape[1:], a.dtype)
    bigger[: a.shape[0]] = a
    st[key] = bigger


def save(st: State, path: str | os.PathLike, attrs: dict) -> None:
    """Write the state and ``attrs`` to HDF5 atomically (temporary name, fsync, rename)."""
    path = Path(path)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with h5py.File(tmp, "w") as f:
        for key, value in st.items():
            f.create_dataset(key, data=value)
        for key, value in attrs.items():
            f.attrs[key] = value
        f.flush()
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def load(path: str | os.PathLike) -> tuple[State, dict]:
    st = State()
    with h5py.File(path, "r") as f:
        for key in f.keys():
            st[key] = f[key][()]
        attrs = {k: f.attrs[k] for k in f.attrs}
    for key in ("wall_top", "incline_top"):
        st[key] = np.array(st[key])
    # Checkpoints written before the lists became unsigned hold int32 partners; one dtype
    # means one compiled specialization of the kernels.
    for key in ("pair_j", "wpair_j"):
        st[key] = st[key].astype(np.uint32, copy=False)
    return st, attrs
