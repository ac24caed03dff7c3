"""The layout of the engine's arrays: the named columns of the particle table and of the packed constants.

The floats of a particle are one row of ``F`` (N, NF) and its integers one row of ``I`` (N, NI), with the
named columns below; its random-stream key is ``key`` (N,) uint64. Three arrays instead of twenty: every kernel
takes (F, I, key) and the packed constants ``P``, so that a call carries a handful of arguments (numba compiles a
call that carries a tuple of twenty arrays into hundreds of machine-level arguments, and the engine has many calls),
and a particle's data sit together in memory, as the event loop reads them.

Units: SI. Columns of F:
    T0            s, local clock: the time at which X0, V0 hold
    X0, X0+1, +2  m, unwrapped position at T0 (relative to the release centroid: P_ORIGIN_Y)
    V0 ..         m/s, velocity at T0
    A ..          m/s, terminal velocity of the interval (ballistic: the acceleration, m/s²)
    TAU           s, tau_St / f, with f fixed over the interval (ballistic: inf)
    UF ..         m/s, fluid velocity seen (mean flow + eddy fluctuation)
    OMEGA ..      rad/s, angular velocity
    T_EDDY        s, end of the current eddy interaction (inf: none)
    T_REFRESH     s, next drag-factor refresh (inf: none)
    DIAMETER      m;  MASS kg;  TAU_STOKES s, rho_p d² / (18 mu);  SETTLING m/s², g (1 - rho/rho_p)
    X_RELEASE ..  m, release position (the origin of the displacement statistics)
    coherent eddies only (engine/partition.py; unused with independent eddies):
    CELL_LO ..    m, the current cell's lower corner (engine frame; its y at time t is CELL_LO+1 + V t)
    CELL_HI ..    m, its upper corner (likewise; both +-inf along an axis with one cell per period)
    GEN_LO, GEN_HI  m, the heights (engine frame, fixed) between which the cell's generation holds (+-inf: all)
    GEN_END       s, the time at which the cell's generation ends (inf: never, the heights above bound it)
    EXIT          which boundary T_EDDY is the crossing of: 0..5 the cell's faces (2 axis + side), 6 / 7 the
                  generation's lower / upper height, 8 its end time (-1: none)
    ENTRY         the boundary through which the particle entered its cell (a code as EXIT; -1: none)
Columns of I: EDDIES (eddies drawn so far: the random-stream counter), STAMP (trajectory version: bumps at every
event that changes it), COLLISIONS (per particle), SPECIES (index into the run's species); coherent eddies: GEN
(the cell's generation), CELL .. (its lattice indices, unwrapped).
"""

T0 = 0
X0 = 1
V0 = 4
A = 7
TAU = 10
UF = 11
OMEGA = 14
T_EDDY = 17
T_REFRESH = 18
DIAMETER = 19
MASS = 20
TAU_STOKES = 21
SETTLING = 22
X_RELEASE = 23
CELL_LO = 26
CELL_HI = 29
GEN_LO = 32
GEN_HI = 33
GEN_END = 34
EXIT = 35
ENTRY = 36
NF = 37

EDDIES = 0
STAMP = 1
COLLISIONS = 2
SPECIES = 3
GEN = 4
CELL = 5
NI = 8

# the packed constants P (float64), from Params
P_DRAG_MODE = 0       # 0 Schiller-Naumann, 1 Stokes, 2 none
P_BALLISTIC = 1       # 1: no drag
P_NU = 2              # m²/s
P_REFRESH = 3         # s, drag refresh interval (inf: only at eddy changes and collisions)
P_TURBULENCE = 4
P_CROSSING = 5
P_RESTITUTION = 6
P_BETA = 7            # tangential restitution
P_ROTATION = 8
P_INELASTIC = 9       # m/s, inelastic threshold
P_CONTACT_DURATION = 10
P_RECORD = 11
P_CLOSED_FORM = 12    # contact times in closed form where relative motion is straight
P_ORIGIN_Y = 13       # m, height of the engine's frame origin (positions are held relative to the release)
P_PERIODS = 14        # 3 entries: the periods of x, y, z (0: unbounded)
P_FLOW = 17           # the flow constants of engine/flow.py (11 entries)
P_DRAG_TOL = 28       # relative drift of f that triggers a drag refresh (0: refresh only at events)
P_STATIONARY = 29     # 1: the first eddy's remaining life is a uniform fraction of its lifetime
P_EDDY_MODEL = 30     # 0 independent eddies, 1 coherent (the cells of engine/partition.py)
P_PART_KEY = 31       # 2 entries: the partition's 64-bit random key as two exact 32-bit halves (high, low)
P_PHASE = 33          # the partition's generation phase in [0, 1)
P_ORIGIN_X = 34       # m, x of the engine's frame origin (with P_ORIGIN_Y and P_ORIGIN_Z: absolute positions)
P_ORIGIN_Z = 35
NP = 36
