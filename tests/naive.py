"""Slow, obviously correct references for the fast kernels (STYLE.md: naive vs fast)."""

import numpy as np

from kernel import layout as L
from kernel.contacts import contact_force


def naive_forces(st):
    """Forces [n, 2] and torques [n] on the grains of state ``st`` by testing every grain–grain
    and grain–wall pair (O(N²)), with the springs the kernel's lists hold. Rows in the state's
    current order."""
    prm, iprm, fs, ist = st["prm"], st["iprm"], st["fs"], st["ist"]
    n = int(ist[L.S_N])
    dt = prm[L.P_DT]
    history = iprm[L.I_HISTORY] == 1
    springs = {}
    if history:
        for i in range(n):
            for k in range(st["pair_start"][i], st["pair_start"][i + 1]):
                springs[(i, int(st["pair_j"][k]))] = st["pair_xi"][k].copy()
            for k in range(st["wpair_start"][i], st["wpair_start"][i + 1]):
                springs[(i, -1 - int(st["wpair_j"][k]))] = st["wpair_xi"][k].copy()
    x, phi, radius, inv_mass = st["x"], st["phi"], st["radius"], st["inv_mass"]
    alive = st["alive"]
    force = np.zeros((n, 2))
    torque = np.zeros(n)
    disp = np.array([fs[L.F_DISP_X], fs[L.F_DISP_Y]])
    wvel = np.array([fs[L.F_WVEL_X], fs[L.F_WVEL_Y]])
    r_w = prm[L.P_WALL_RADIUS]
    n_contacts = 0
    for i in range(n):
        if not alive[i]:
            continue
        for j in range(i + 1, n):
            if not alive[j]:
                continue
            d = x[i, 0] - x[j, 0]
            r2 = float(d @ d)
            if r2 >= (radius[i] + radius[j]) ** 2:
                continue
            n_contacts += 1
            xi = springs.get((i, j), np.zeros(2))
            dv = (x[i, 1] - x[j, 1]) / dt
            fx, fy, ncf, *_ = contact_force(
                d[0], d[1], r2, dv[0], dv[1], radius[i], radius[j], phi[i, 1] / dt,
                phi[j, 1] / dt, 1.0 / (inv_mass[i] + inv_mass[j]), prm[L.P_KN], prm[L.P_KT],
                prm[L.P_GAMMA_N], prm[L.P_MU], xi[0], xi[1], dt, iprm[L.I_FRICTION] == 1,
                history, prm[L.P_GAMMA_N] > 0)
            force[i] += (fx, fy)
            force[j] -= (fx, fy)
            torque[i] -= radius[i] * ncf
            torque[j] -= radius[j] * ncf
        for w in range(len(st["wall_base"])):
            d = x[i, 0] - (st["wall_base"][w] + disp)
            r2 = float(d @ d)
            if r2 >= (radius[i] + r_w) ** 2:
                continue
            n_contacts += 1
            xi = springs.get((i, -1 - w), np.zeros(2))
            dv = x[i, 1] / dt - wvel
            fx, fy, ncf, *_ = contact_force(
                d[0], d[1], r2, dv[0], dv[1], radius[i], r_w, phi[i, 1] / dt, 0.0,
                1.0 / inv_mass[i], prm[L.P_KN], prm[L.P_KT], prm[L.P_GAMMA_W], prm[L.P_MU_W],
                xi[0], xi[1], dt, iprm[L.I_WALL_FRICTION] == 1, history, prm[L.P_GAMMA_W] > 0)
            force[i] += (fx, fy)
            torque[i] -= radius[i] * ncf
    return force, torque, n_contacts
