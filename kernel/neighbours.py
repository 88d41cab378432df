"""O(N) neighbour search: a cell grid, Verlet lists with a skin, and tangential-spring transfer.

Every rebuild also sorts the grains by cell (so that neighbours sit close in memory) and drops
grains that have left the system. Pair lists are CSR: the pairs of grain i are entries
``start[i]:start[i+1]``; grain–grain pairs hold j > i. The tangential springs of pairs that were
in contact are carried over to the new lists by grain identity, so a rebuild never changes the
forces.
"""

import math

import numpy as np
from numba import njit

from . import layout as L


@njit(cache=True, error_model="numpy", **L.ENTRY)
def bin_walls(wall_base, prm, iprm, wall_cell_start, wall_order):
    """Sort the wall particles (hopper frame, [n_wall, 2], m) into the wall cell grid."""
    ncx = iprm[L.I_WNCX]
    ncy = iprm[L.I_WNCY]
    inv = 1.0 / prm[L.P_WCELL]
    n_wall = wall_base.shape[0]
    cell = np.empty(n_wall, np.int64)
    wall_cell_start[:] = 0
    for w in range(n_wall):
        cx = min(max(int((wall_base[w, 0] - prm[L.P_X_LO]) * inv), 0), ncx - 1)
        cy = min(max(int((wall_base[w, 1] - prm[L.P_Y_LO]) * inv), 0), ncy - 1)
        cell[w] = cy * ncx + cx
        wall_cell_start[cell[w] + 1] += 1
    for c in range(ncx * ncy):
        wall_cell_start[c + 1] += wall_cell_start[c]
    fill = wall_cell_start[:-1].copy()
    for w in range(n_wall):
        wall_order[fill[cell[w]]] = w
        fill[cell[w]] += 1


@njit(cache=True, error_model="numpy", **L.INNER)
def _permute_rows(rows, perm, n):
    """Rows 0..n−1 of ``rows`` (a contiguous [rows, values] array: callers pass every grain
    array as one, so that two types, not four, are compiled) become its rows perm[0..n−1]:
    one copy of the old rows, then a plain loop; fancy indexing of a multidimensional array
    took a quarter of a rebuild."""
    old = rows[: perm.shape[0]].copy()
    width = rows.shape[1]
    for r in range(n):
        source = perm[r]
        for c in range(width):
            rows[r, c] = old[source, c]


@njit(cache=True, error_model="numpy", **L.INNER)
def _find(start, partner, row, target):
    for k in range(start[row], start[row + 1]):
        if partner[k] == target:
            return k
    return -1


@njit(cache=True, inline="always")
def _cell_of(x, y, x_lo, y_lo, inv_cell, ncx, ncy):
    """Cell (cx, cy) of the grain cell grid holding (x, y) (m), clamped to the grid."""
    cx = min(max(int((x - x_lo) * inv_cell), 0), ncx - 1)
    cy = min(max(int((y - y_lo) * inv_cell), 0), ncy - 1)
    return cx, cy


@njit(cache=True, error_model="numpy", **L.INNER)
def _sort_by_cell(x, alive, n_old, x_lo, y_lo, inv_cell, ncx, ncy):
    """Counting sort of the live grains by cell. Returns ``cell_start`` [n_cells + 1] (CSR of
    the sorted grains), ``perm`` (old row of each new row), ``new_of_old`` (new row of each old
    row, −1 for grains that left) and the number of live grains."""
    n_cells = ncx * ncy
    cell = np.empty(n_old, np.int64)
    count = np.zeros(n_cells + 1, np.int64)
    for i in range(n_old):
        if alive[i]:
            cx, cy = _cell_of(x[i, 0, 0], x[i, 0, 1], x_lo, y_lo, inv_cell, ncx, ncy)
            cell[i] = cy * ncx + cx
            count[cell[i] + 1] += 1
    for c in range(n_cells):
        count[c + 1] += count[c]
    cell_start = count.copy()
    fill = count[:-1].copy()
    perm = np.empty(n_old, np.int64)
    new_of_old = np.full(n_old, -1, np.int64)
    for i in range(n_old):
        if alive[i]:
            k = fill[cell[i]]
            perm[k] = i
            new_of_old[i] = k
            fill[cell[i]] += 1
    return cell_start, perm, new_of_old, cell_start[n_cells]


@njit(cache=True, error_model="numpy", **L.INNER)
def _reorder_grains(grains, perm, n, n_old):
    """Move the live grains to their sorted rows 0..n−1 and mark the rest as gone."""
    x, phi, radius, mass, inv_mass, inv_inertia, grain_id, x_build, alive = grains
    for values in (x.reshape(x.shape[0], -1), phi, radius.reshape(-1, 1),
                   mass.reshape(-1, 1), inv_mass.reshape(-1, 1), inv_inertia.reshape(-1, 1)):
        _permute_rows(values, perm, n)
    _permute_rows(grain_id.reshape(-1, 1), perm, n)
    alive[:n] = 1
    alive[n:n_old] = 0


@njit(cache=True, error_model="numpy", **L.INNER)
def _list_grain_pairs(x, radius, n, cell_start, pair_start, pair_j, skin, x_lo, y_lo, inv_cell,
                      ncx, ncy):
    """Grain–grain pairs within r_i + r_j + skin, j > i, into the CSR list. Returns the number
    of pairs, or −1 when the list is full.

    The grains are sorted by cell, so the partners after i are in its own cell (after i), the
    next cell in the row and the three cells of the row above: two runs of consecutive cells,
    so two contiguous index ranges. Entries are appended branch-free (written, then kept or
    not): whether a candidate is in reach is a coin toss the processor cannot predict."""
    cap = pair_j.shape[0]
    n_pairs = 0
    for i in range(n):
        pair_start[i] = n_pairs
        xi = x[i, 0, 0]
        yi = x[i, 0, 1]
        ri = radius[i] + skin
        cx, cy = _cell_of(xi, yi, x_lo, y_lo, inv_cell, ncx, ncy)
        c = cy * ncx + cx
        last = c + 1 if cx < ncx - 1 else c           # own row: cells c .. last
        lo_above = c + ncx - 1 if cx > 0 else c + ncx  # row above: lo_above .. last + ncx
        for run in range(2 if cy < ncy - 1 else 1):
            lo = i + 1 if run == 0 else cell_start[lo_above]
            hi = cell_start[last + 1] if run == 0 else cell_start[last + ncx + 1]
            for j in range(lo, hi):
                dx = xi - x[j, 0, 0]
                dy = yi - x[j, 0, 1]
                reach = ri + radius[j]
                if n_pairs >= cap:
                    return -1
                pair_j[n_pairs] = j
                n_pairs += dx * dx + dy * dy < reach * reach
    pair_start[n] = n_pairs
    return n_pairs


@njit(cache=True, error_model="numpy", **L.INNER)
def _list_wall_pairs(x, radius, n, walls, wpair_start, wpair_j, skin, r_w, disp_x, disp_y,
                     x_lo, y_lo, inv_wcell, wncx, wncy):
    """Grain–wall pairs within r_i + r_w + skin, into the CSR list, searched in the hopper frame
    (the walls move rigidly when shaken, by (disp_x, disp_y)). Returns the number of pairs, or
    −1 when the list is full."""
    wall_base, wall_cell_start, wall_order = walls
    wcap = wpair_j.shape[0]
    n_wpairs = 0
    for i in range(n):
        wpair_start[i] = n_wpairs
        qx = x[i, 0, 0] - disp_x
        qy = x[i, 0, 1] - disp_y
        reach = radius[i] + r_w + skin
        cx = int(math.floor((qx - x_lo) * inv_wcell))
        cy = int(math.floor((qy - y_lo) * inv_wcell))
        for oy in range(-1, 2):
            ny_ = cy + oy
            if ny_ < 0 or ny_ >= wncy:
                continue
            for ox in range(-1, 2):
                nx_ = cx + ox
                if nx_ < 0 or nx_ >= wncx:
                    continue
                c = ny_ * wncx + nx_
                for k in range(wall_cell_start[c], wall_cell_start[c + 1]):
                    w = wall_order[k]
                    dx = qx - wall_base[w, 0]
                    dy = qy - wall_base[w, 1]
                    if dx * dx + dy * dy < reach * reach:
                        if n_wpairs >= wcap:
                            return -1
                        wpair_j[n_wpairs] = w
                        n_wpairs += 1
    wpair_start[n] = n_wpairs
    return n_wpairs


@njit(cache=True, error_model="numpy", **L.INNER)
def _carry_springs(old_start, old_partner, old_xi, new_of_old, n_old, start, partner, xi,
                   n_entries, between_grains):
    """Carry the tangential springs of the old list over to the new one by identity (the one
    transfer, for grain–grain and grain–wall lists). The new entries start at ξ = 0; an old
    spring is copied to the entry of the same pair. For grain–grain lists the partner is
    renumbered too, and ξ, the displacement of i relative to j of the ordered pair (i, j),
    changes sign when the order flips; wall particles keep their numbers."""
    xi[:n_entries] = 0.0
    for i_old in range(n_old):
        a0 = new_of_old[i_old]
        if a0 < 0:
            continue
        for k in range(old_start[i_old], old_start[i_old + 1]):
            if old_xi[k, 0] == 0.0 and old_xi[k, 1] == 0.0:
                continue
            a = a0
            b = np.int64(old_partner[k])
            sign = 1.0
            if between_grains:
                b = new_of_old[b]
                if b < 0:
                    continue
                if a > b:
                    a, b = b, a
                    sign = -1.0
            kk = _find(start, partner, a, b)
            if kk >= 0:
                xi[kk, 0] = sign * old_xi[k, 0]
                xi[kk, 1] = sign * old_xi[k, 1]


@njit(cache=True, error_model="numpy", **L.ENTRY)
def rebuild(grains, pairs, walls, prm, iprm, fs, ist):
    """Compact, sort and re-list. Returns a status (RUNNING, or ERR_PAIR_OVERFLOW).

    Four phases: sort the live grains by cell, reorder them, list the grain–grain and
    grain–wall pairs, and carry the tangential springs over to the new lists."""
    x, phi, radius, mass, inv_mass, inv_inertia, grain_id, x_build, alive = grains
    pair_start, pair_j, pair_xi, wpair_start, wpair_j, wpair_xi = pairs
    n_old = ist[L.S_N]
    ncx = iprm[L.I_NCX]
    ncy = iprm[L.I_NCY]
    inv_cell = 1.0 / prm[L.P_CELL]
    x_lo = prm[L.P_X_LO]
    y_lo = prm[L.P_Y_LO]
    skin = prm[L.P_SKIN]
    history = iprm[L.I_HISTORY] == 1

    cell_start, perm, new_of_old, n = _sort_by_cell(x, alive, n_old, x_lo, y_lo, inv_cell, ncx,
                                                    ncy)

    # Keep the old lists for the spring transfer, then reorder the grains.
    has_springs = history and (iprm[L.I_FRICTION] == 1 or iprm[L.I_WALL_FRICTION] == 1)
    n_keep = ist[L.S_N_PAIRS] if has_springs else 0
    n_wkeep = ist[L.S_N_WPAIRS] if has_springs else 0
    old_start = pair_start[: n_old + 1].copy()
    old_j = pair_j[:n_keep].copy()
    old_xi = pair_xi[:n_keep].copy()
    old_wstart = wpair_start[: n_old + 1].copy()
    old_wj = wpair_j[:n_wkeep].copy()
    old_wxi = wpair_xi[:n_wkeep].copy()
    _reorder_grains(grains, perm, n, n_old)
    ist[L.S_N] = n

    n_pairs = _list_grain_pairs(x, radius, n, cell_start, pair_start, pair_j, skin, x_lo, y_lo,
                                inv_cell, ncx, ncy)
    if n_pairs < 0:
        return L.ERR_PAIR_OVERFLOW
    ist[L.S_N_PAIRS] = n_pairs

    disp_x = fs[L.F_DISP_X]
    disp_y = fs[L.F_DISP_Y]
    n_wpairs = _list_wall_pairs(x, radius, n, walls, wpair_start, wpair_j, skin,
                                prm[L.P_WALL_RADIUS], disp_x, disp_y, x_lo, y_lo,
                                1.0 / prm[L.P_WCELL], iprm[L.I_WNCX], iprm[L.I_WNCY])
    if n_wpairs < 0:
        return L.ERR_PAIR_OVERFLOW
    ist[L.S_N_WPAIRS] = n_wpairs

    if has_springs:
        _carry_springs(old_start, old_j, old_xi, new_of_old, n_old, pair_start, pair_j, pair_xi,
                       n_pairs, True)
        _carry_springs(old_wstart, old_wj, old_wxi, new_of_old, n_old, wpair_start, wpair_j,
                       wpair_xi, n_wpairs, False)

    for i in range(n):
        x_build[i, 0] = x[i, 0, 0]
        x_build[i, 1] = x[i, 0, 1]
    fs[L.F_DISP_BUILD_X] = disp_x
    fs[L.F_DISP_BUILD_Y] = disp_y
    ist[L.S_REBUILDS] += 1
    ist[L.S_NEED_REBUILD] = 0
    return L.RUNNING
