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
Columns of I: EDDIES (eddies drawn so far: the random-stream counter), STAMP (trajectory version: bumps at every
event that changes it), COLLISIONS (per particle), SPECIES (index into the run's species).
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
NF = 26

EDDIES = 0
STAMP = 1
COLLISIONS = 2
SPECIES = 3
NI = 4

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
NP = 30
