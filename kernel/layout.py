"""Named slots of the small arrays that carry parameters and scalar state into the kernels.

Compiled kernels take a float64 parameter vector ``prm``, an int64 parameter vector ``iprm``,
and scalar state vectors ``fs`` (float64) and ``ist`` (int64); these constants name their slots,
so the Python side and the kernels agree on one table. Keeping scalars in arrays lets a kernel
update them in place and lets a checkpoint save them verbatim.
"""

# --- prm: float parameters (SI) -------------------------------------------------------------
P_DT = 0
P_KN = 1            # normal stiffness, N/m
P_KT = 2            # tangential stiffness, N/m
P_GAMMA_N = 3       # grain-grain normal damping rate, 1/s
P_GAMMA_W = 4       # grain-wall normal damping rate, 1/s
P_MU = 5
P_MU_W = 6
P_GRAVITY = 7       # m/s², acting along −y
P_SKIN = 8          # Verlet skin, m
P_WALL_RADIUS = 9
P_HALF_OUTLET = 10  # D/2, m
P_REGION_DEPTH = 11  # 2 d_l, m
P_CHECK_TIME = 12
P_EXIT_Y = 13
P_X_LO = 14         # grain cell grid origin and extent (m)
P_Y_LO = 15
P_X_HI = 16
P_Y_HI = 17
P_CELL = 18         # grain cell size, m
P_WCELL = 19        # wall cell size, m
P_OVERLAP_LIMIT = 20
P_SHAKE_AMPLITUDE = 21
P_SHAKE_PERIOD = 22
P_SHAKE_DX = 23     # unit direction of the shake
P_SHAKE_DY = 24
P_SAMPLE_INTERVAL = 25
P_FIELD_WINDOW = 26
P_FIELD_CELL = 27
P_FIELD_X_LO = 28
P_FIELD_Y_LO = 29
P_ARCH_HEIGHT = 30  # height of the column over the opening searched for an arch, m
P_SIDE_X = 31       # |x| beyond this (side-wall centre line) is an escape, m
P_TOP_Y = 32        # y above this is an escape, m
P_FALL_SPEED = 33   # a grain in the monitor region counts while it falls faster than this, m/s
P_RIM_X = 34        # |x| of the rim particles' centres, D/2 + r_w, m
P_RIM_LENGTH = 35   # wall particles within this of a rim centre have μ_rim, m
P_MU_RIM = 36
P_INSERT_HALF_WIDTH = 37  # a recirculated grain's centre goes in |x| < this − its radius, m
N_PRM = 38

# --- iprm: integer parameters ----------------------------------------------------------------
I_INTEGRATOR = 0    # 0 gear4, 1 verlet
I_FRICTION = 1      # 1: tangential forces between grains
I_WALL_FRICTION = 2
I_HISTORY = 3       # 1: tangential springs (k_t > 0)
I_JAM = 4           # 1: jam monitoring
I_SHAKING = 5
I_FIELDS = 6
I_MAX_SHAKES = 7
I_NCX = 8           # grain cell grid
I_NCY = 9
I_WNCX = 10         # wall cell grid
I_WNCY = 11
I_FIELD_NX = 12
I_FIELD_NY = 13
I_LID = 14          # 1: lid closed (settling): no exits, no monitor
I_SHAKE_PROFILE = 15  # 0 smooth (A sin²(π s/T)), 1 sine (A sin(2π s/T))
I_SHAKE_STALLS = 16   # 1: a stall (no flow, nothing over the opening) is shaken like a jam
I_RECIRCULATE = 17    # 1: a grain that leaves is put back on the fill's surface
I_TARGET_JAMS = 18    # > 0: the run ends when this many jams have been detected
I_TARGET_EXITS = 19   # > 0: the run ends when this many grains have left
N_IPRM = 20

GEAR4 = 0
VERLET = 1

# --- fs: float scalar state --------------------------------------------------------------------
F_LAST_OCCUPIED = 0   # last time a grain fell through the monitor region, s
F_FLOW_START = 1      # start of the current flowing interval, s
F_SHAKE_START = 2
F_CHECK_START = 3
F_SHAKING_TIME = 4
F_NEXT_SAMPLE = 5
F_NEXT_WINDOW = 6
F_MAX_OVERLAP = 7     # largest overlap / smaller diameter seen
F_DISP_X = 8          # current shake displacement of the walls, m
F_DISP_Y = 9
F_WVEL_X = 10         # current wall velocity, m/s
F_WVEL_Y = 11
F_DISP_BUILD_X = 12   # wall displacement at the last neighbour build
F_DISP_BUILD_Y = 13
F_FINAL_FLOW = 14     # censored final flowing interval, s
F_END_TIME = 15
F_EXIT_MASS = 16      # mass of the grains that left since opening (recirculated ones again), kg
N_FS = 17

# --- ist: integer scalar state -----------------------------------------------------------------
S_STEP = 0          # steps since the phase began (time = step · Δt)
S_N = 1             # grains held in the arrays (alive ones first after a rebuild)
S_N_ALIVE = 2
S_STATUS = 3
S_PHASE = 4         # monitor phase
S_N_JAMS = 5
S_N_SHAKES = 6      # shakes logged
S_SHAKES_THIS = 7   # shakes spent on the current jam
S_N_SAMPLES = 8
S_N_PAIRS = 9
S_N_WPAIRS = 10
S_REBUILDS = 11
S_GRAIN_STEPS = 12
S_NEED_REBUILD = 13
S_HOPPER_AT_CHECK = 14  # grains in the hopper when the post-shake check began (less those
                        # put back by then, when recirculating)
S_N_EXITS = 15      # grains that left since opening (each exit of a recirculated grain counts)
S_RNG = 16          # state of the insertion places' generator (MINSTD), in [1, 2^31 − 2]
N_IST = 17

# monitor phases
FLOWING = 0
SHAKING = 1
CHECKING = 2

# statuses returned by the kernels
RUNNING = 0
CHUNK_DONE = 1
EMPTY = 2
UNJAMMABLE = 3
STALLED = 4
JAMMED = 5
TIME_LIMIT = 6
JAM_TARGET = 7      # the scene's target_jams reached (at the last one's detection)
EXIT_TARGET = 8     # the scene's target_grains reached
JAM_SEEN = 9        # a jam was detected this step (the run goes on: the caller reads the arch)
ERR_NONFINITE = 10
ERR_OVERLAP = 11
ERR_ESCAPE = 12
ERR_PAIR_OVERFLOW = 13
ERR_LOG_OVERFLOW = 14

FINISHED = {EMPTY: "empty", UNJAMMABLE: "unjammable", STALLED: "stalled", JAMMED: "jammed",
            TIME_LIMIT: "time_limit", JAM_TARGET: "jam_target", EXIT_TARGET: "grain_target"}
ERRORS = {ERR_NONFINITE: "non-finite", ERR_OVERLAP: "overlap", ERR_ESCAPE: "escape",
          ERR_PAIR_OVERFLOW: "buffer-overflow", ERR_LOG_OVERFLOW: "log-overflow"}

# Rows of the kinematics work array the force passes read (kernel.forces), [N_KIN, n]: the run
# loop's vectorized correcting loop writes a row of four grains with one store.
K_X = 0       # position, m
K_Y = 1
K_VX = 2      # velocity, m/s
K_VY = 3
K_OMEGA = 4   # angular velocity, rad/s
K_RADIUS = 5  # m
N_KIN = 6

# Rows of the corrected-state work array the run loop's correcting loop fills
# (kernel.engine._correct_and_survey) and its fault, exit and fields passes read: the state at
# the step's time, before the prediction of the next step.
C_X = 0       # position, m
C_Y = 1
C_VX = 2      # scaled velocity Δt·v, m
C_VY = 3
C_SPIN = 4    # Δt·ω
N_CORRECTED = 5

INNER = {"no_cpython_wrapper": True, "no_cfunc_wrapper": True}
"""Numba options of a kernel only other kernels call: Numba then skips the Python and C entry
points it would otherwise generate, optimize and cache for every compiled function (for
arguments that are tuples of arrays, a good part of the function's compile time;
BENCHMARKS.md, "Numba compile time"). Calling such a kernel from Python fails."""

ENTRY = {"no_cfunc_wrapper": True}
"""Numba options of a kernel Python calls: its Python entry point, but not the C one (a C
callback or a first-class function value, which nothing here uses)."""
