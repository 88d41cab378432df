"""Wall motion: the rigid shake of the whole hopper that unjams it (MODEL.md, "Jams and shakes").

One shake lasts one period T along the shake direction. The default ("smooth") displacement is
a(s) = A sin²(π s/T) = A (1 − cos 2πs/T)/2: the walls start and end at rest, in place, and their
velocity A (π/T) sin(2πs/T) starts and ends at zero, so no grain in contact with a wall is
kicked at the start or the end of a shake. The "sine" profile a(s) = A sin(2πs/T) (the profile
before issue 9) starts and ends at the peak speed 2πA/T: an impulsive kick at both ends."""

import math

from numba import njit

from . import layout as L


@njit(cache=True, error_model="numpy", **L.ENTRY)
def wall_motion(prm, iprm, fs, ist, t):
    """Set the walls' shake displacement (m) and velocity (m/s) at time t."""
    if ist[L.S_PHASE] == L.SHAKING and iprm[L.I_LID] == 0:
        period = prm[L.P_SHAKE_PERIOD]
        w = 2.0 * math.pi / period
        s = t - fs[L.F_SHAKE_START]
        amplitude = prm[L.P_SHAKE_AMPLITUDE]
        if iprm[L.I_SHAKE_PROFILE] == 0:
            a = 0.5 * amplitude * (1.0 - math.cos(w * s))
            v = 0.5 * amplitude * w * math.sin(w * s)
        else:
            a = amplitude * math.sin(w * s)
            v = amplitude * w * math.cos(w * s)
        fs[L.F_DISP_X] = a * prm[L.P_SHAKE_DX]
        fs[L.F_DISP_Y] = a * prm[L.P_SHAKE_DY]
        fs[L.F_WVEL_X] = v * prm[L.P_SHAKE_DX]
        fs[L.F_WVEL_Y] = v * prm[L.P_SHAKE_DY]
    else:
        fs[L.F_DISP_X] = 0.0
        fs[L.F_DISP_Y] = 0.0
        fs[L.F_WVEL_X] = 0.0
        fs[L.F_WVEL_Y] = 0.0
