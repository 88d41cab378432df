"""The outlet at a jam: what is stored when the monitor detects one, and the arch found in it.

At each detection the run pauses (kernel status JAM_SEEN, the grains corrected) and
:func:`outlet_snapshot` keeps the grains and wall particles within ``SNAPSHOT_REACH`` of the
outlet's centre: positions, diameters, every touching pair among them with its normal force.
A few kilobytes a jam, nothing without one; the task file holds them, so an arch is drawn and
measured without re-running the realization.

:func:`find_arch` reads the arch off a snapshot: the chain of grains in contact that spans the
opening from the left wall to the right, the lowest one (the boundary of the blocked grains
that faces the empty outlet). It walks that boundary as the face of the planar contact network:
from the lowest grain touching the left wall, at each grain the next is the first contact
counter-clockwise from the one it came by, which keeps the empty outlet on the walker's right;
dead ends (a grain hanging below the arch on one contact) are walked into and out of, and
dropped. The arch vector runs from its first grain to its last (To & Lai, Phys. Rev. E 66,
011308 (2002)): its horizontal and vertical spans are what the dataset keeps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import layout as L
from .geometry import rim_mask

# Grains and wall particles whose centres lie within D/2 + SNAPSHOT_REACH · d_l of the outlet's
# centre are kept. An arch at the paper's outlets (D ≤ 5 cm, ≤ 6.5 d_l) rises about D/2 over
# the opening; three large diameters more hold it, its feet and the grains it carries.
SNAPSHOT_REACH = 3.0

# Snapshot arrays, one row per grain, wall particle or touching pair, all jams of a run
# stacked; column 0 is the jam's index in the run's jam log.
GRAIN_COLUMNS = ("jam", "x", "y", "diameter")         # m
WALL_COLUMNS = ("jam", "x", "y", "rim")               # m; rim: 1 for a rim particle
PAIR_COLUMNS = ("jam", "a", "b")                      # a grain; b >= 0 a grain, -1 - w wall w


def empty_snapshots() -> dict[str, np.ndarray]:
    """The snapshot arrays of a run with no jam yet (kept in the run's state)."""
    return {"arch_grains": np.zeros((0, len(GRAIN_COLUMNS))),
            "arch_walls": np.zeros((0, len(WALL_COLUMNS))),
            "arch_pairs": np.zeros((0, len(PAIR_COLUMNS)), np.int64),
            "arch_force": np.zeros(0)}


def outlet_snapshot(st, scene, jam: int) -> dict[str, np.ndarray]:
    """The outlet's grains, wall particles and contacts (with their normal forces, N) in the
    run state ``st`` now, labelled as jam ``jam``: rows to append to the snapshot arrays."""
    n = int(st["ist"][L.S_N])
    alive = st["alive"][:n].astype(bool)
    pos = st["x"][:n, 0][alive]
    vel = st["x"][:n, 1][alive] / scene.time_step
    radius = st["radius"][:n][alive]
    mass = st["mass"][:n][alive]
    reach = 0.5 * scene.outlet_width + SNAPSHOT_REACH * scene.large_diameter
    near = np.hypot(pos[:, 0], pos[:, 1]) < reach
    pos, vel, radius, mass = pos[near], vel[near], radius[near], mass[near]

    fs, prm = st["fs"], st["prm"]
    walls = st["wall_base"] + np.array([fs[L.F_DISP_X], fs[L.F_DISP_Y]])
    wall_vel = np.array([fs[L.F_WVEL_X], fs[L.F_WVEL_Y]])
    r_w = 0.5 * scene.wall_particle_diameter
    wall_near = np.hypot(walls[:, 0], walls[:, 1]) < reach + r_w
    rim = rim_mask(st["wall_base"][wall_near], scene).astype(float)
    walls = walls[wall_near]

    kn = prm[L.P_KN]
    pairs, forces = [], []
    # Grain-grain: the normal law of kernel.contacts.contact_force (spring and dashpot,
    # clipped at zero), from the same positions and velocities.
    if len(pos) > 1:
        d = pos[:, None, :] - pos[None, :, :]
        dist = np.hypot(d[..., 0], d[..., 1])
        overlap = radius[:, None] + radius[None, :] - dist
        a, b = np.nonzero(np.triu(overlap > 0.0, k=1))
        nrm = d[a, b] / dist[a, b, None]
        vn = ((vel[a] - vel[b]) * nrm).sum(axis=1)
        mbar = mass[a] * mass[b] / (mass[a] + mass[b])
        fn = np.maximum(kn * overlap[a, b] - prm[L.P_GAMMA_N] * mbar * vn, 0.0)
        pairs += [np.column_stack([a, b])]
        forces += [fn]
    if len(pos) and len(walls):
        d = pos[:, None, :] - walls[None, :, :]
        dist = np.hypot(d[..., 0], d[..., 1])
        overlap = radius[:, None] + r_w - dist
        a, w = np.nonzero(overlap > 0.0)
        nrm = d[a, w] / dist[a, w, None]
        vn = ((vel[a] - wall_vel) * nrm).sum(axis=1)
        fn = np.maximum(kn * overlap[a, w] - prm[L.P_GAMMA_W] * mass[a] * vn, 0.0)
        pairs += [np.column_stack([a, -1 - w])]
        forces += [fn]
    pair_rows = np.concatenate(pairs) if pairs else np.zeros((0, 2), np.int64)
    fn = np.concatenate(forces) if forces else np.zeros(0)
    return {"arch_grains": np.column_stack([np.full(len(pos), jam), pos, 2.0 * radius]),
            "arch_walls": np.column_stack([np.full(len(walls), jam), walls, rim]),
            "arch_pairs": np.column_stack([np.full(len(pair_rows), jam),
                                           pair_rows]).astype(np.int64),
            "arch_force": fn}


def append_snapshot(st, rows: dict[str, np.ndarray]) -> None:
    for key, value in rows.items():
        st[key] = np.concatenate([st[key], value.reshape(-1, *st[key].shape[1:])])


@dataclass(frozen=True)
class Jam:
    """One jam's snapshot: grains ``xy`` [n, 2] (m), ``diameter`` [n] (m), wall particles
    ``wall_xy`` [m, 2] (m) with ``wall_rim`` [m] (bool), touching ``pairs`` [k, 2] (second
    column -1 - w for wall particle w) and their ``normal_force`` [k] (N)."""

    xy: np.ndarray
    diameter: np.ndarray
    wall_xy: np.ndarray
    wall_rim: np.ndarray
    pairs: np.ndarray
    normal_force: np.ndarray


def jam_snapshot(snapshots: dict[str, np.ndarray], jam: int) -> Jam:
    """Jam ``jam`` (its index in the run's jam log) out of a run's snapshot arrays."""
    g = snapshots["arch_grains"]
    w = snapshots["arch_walls"]
    p = snapshots["arch_pairs"]
    gi = g[:, 0] == jam
    wi = w[:, 0] == jam
    pi = p[:, 0] == jam
    return Jam(xy=g[gi, 1:3], diameter=g[gi, 3], wall_xy=w[wi, 1:3], wall_rim=w[wi, 3] > 0.5,
               pairs=p[pi, 1:3], normal_force=snapshots["arch_force"][pi])


@dataclass(frozen=True)
class Arch:
    """The arch of a jam. ``grains``: indices into the snapshot's grains, left foot first;
    ``span_x``, ``span_y``: the arch vector's horizontal and (absolute) vertical extent, m;
    ``rim_feet``: how many of its two feet rest on rim particles."""

    grains: np.ndarray
    span_x: float
    span_y: float
    rim_feet: int

    @property
    def size(self) -> int:
        return len(self.grains)


NO_ARCH = Arch(np.zeros(0, np.int64), math.nan, math.nan, -1)


def find_arch(jam: Jam) -> Arch:
    """The lowest chain of touching grains from the left wall (x < 0) to the right; NO_ARCH
    when the snapshot holds none (an arch wider than the snapshot, or no contact across)."""
    n = len(jam.xy)
    if n == 0:
        return NO_ARCH
    neighbours: list[list[int]] = [[] for _ in range(n)]
    left_foot: dict[int, int] = {}
    right_foot: dict[int, int] = {}
    for (a, b), fn in zip(jam.pairs, jam.normal_force):
        if fn <= 0.0:
            continue  # overlapping but not pressing: no load is carried
        if b >= 0:
            neighbours[a].append(b)
            neighbours[b].append(a)
        else:
            w = -1 - b
            foot = left_foot if jam.wall_xy[w, 0] < 0.0 else right_foot
            # The lowest wall particle a grain touches is where its foot rests.
            if a not in foot or jam.wall_xy[w, 1] < jam.wall_xy[foot[a], 1]:
                foot[a] = w
    across = _spanning(neighbours, left_foot, right_foot)
    if not across:
        return NO_ARCH
    start = min((a for a in left_foot if a in across), key=lambda a: jam.xy[a, 1])
    path = _walk_boundary(jam.xy, neighbours, across, start, jam.wall_xy[left_foot[start]],
                          right_foot)
    if path is None:
        return NO_ARCH
    first, last = jam.xy[path[0]], jam.xy[path[-1]]
    rim_feet = int(jam.wall_rim[left_foot[path[0]]]) + int(jam.wall_rim[right_foot[path[-1]]])
    return Arch(np.array(path, np.int64), float(abs(last[0] - first[0])),
                float(abs(last[1] - first[1])), rim_feet)


def _spanning(neighbours, left_foot, right_foot) -> set[int]:
    """Grains in a contact cluster that touches both walls."""
    seen: set[int] = set()
    across: set[int] = set()
    for root in left_foot:
        if root in seen:
            continue
        cluster, stack = {root}, [root]
        while stack:
            for b in neighbours[stack.pop()]:
                if b not in cluster:
                    cluster.add(b)
                    stack.append(b)
        seen |= cluster
        if any(a in right_foot for a in cluster):
            across |= cluster
    return across


def _walk_boundary(xy, neighbours, across, start, wall_point, right_foot):
    """Grain indices from ``start`` to the first grain touching the right wall along the
    cluster's lower boundary, dead ends dropped; None if the walk does not arrive."""
    path = [start]
    came_from = np.asarray(wall_point, float)
    here = start
    for _ in range(4 * sum(len(nb) for nb in neighbours) + 4):
        if here in right_foot:
            return path
        back = came_from - xy[here]
        back_angle = math.atan2(back[1], back[0])
        best, best_turn = -1, math.inf
        for b in neighbours[here]:
            if b not in across:
                continue
            d = xy[b] - xy[here]
            # Counter-clockwise angle from the way back to b, in (0, 2π]: the smallest keeps
            # the empty outlet on the right. Going back (2π) only from a dead end.
            turn = (math.atan2(d[1], d[0]) - back_angle) % (2.0 * math.pi)
            if turn <= 1e-12:
                turn = 2.0 * math.pi
            if turn < best_turn:
                best, best_turn = b, turn
        if best < 0:
            return None
        came_from = xy[here]
        here = best
        if here in path:
            del path[path.index(here) + 1:]  # out of a dead end: the detour is no arch
        else:
            path.append(here)
    return None


def arch_statistics(snapshots: dict[str, np.ndarray], n_jams: int) -> dict[str, np.ndarray]:
    """Per jam of a run: ``arch_size`` (grains; 0 where the snapshot holds no arch across the
    opening, -1 where no snapshot was stored), ``arch_span_x``, ``arch_span_y`` (m; NaN without
    an arch), ``arch_rim_feet`` (feet on rim particles, 0 to 2; -1 without an arch)."""
    out = {"arch_size": np.full(n_jams, -1, np.int64), "arch_span_x": np.full(n_jams, math.nan),
           "arch_span_y": np.full(n_jams, math.nan),
           "arch_rim_feet": np.full(n_jams, -1, np.int64)}
    stored = set(np.unique(snapshots["arch_grains"][:, 0]).astype(int).tolist())
    for k in range(n_jams):
        if k not in stored:
            continue
        arch = find_arch(jam_snapshot(snapshots, k))
        out["arch_size"][k] = arch.size
        out["arch_span_x"][k] = arch.span_x
        out["arch_span_y"][k] = arch.span_y
        out["arch_rim_feet"][k] = arch.rim_feet
    return out
