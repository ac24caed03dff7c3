"""Exact collisions for free flights: the driver of scenes in which nothing but collisions bends a path.

Without drag, turbulence and gravity every particle flies on a straight line from one collision to the next and has
no events of its own. In a box periodic along every axis (the hard-sphere gas) such a scene needs none of the general
driver's machinery (collisions.py: time blocks, balls around curved paths, own events). This driver keeps the same
physics (contact times by contact.straight_root, as contact.straight_contact_time finds them, impulses from
contact.resolve, the same trajectories and counters) and is chosen for such scenes by Params.collision_scheme =
"auto". A pair touching at the prediction counts as a contact now only where resolve will find it approaching
(contact.contact_slip): the two tests in other orders of summation could disagree at round-off.

Cells with crossings. The box is cut into a periodic grid of cells no narrower than the largest diameter, so two
spheres can touch only while they sit in the same or in adjacent cells (27 around each). A particle's cell changes
when its straight path crosses a cell face: an event, found in closed form. Its cell index is kept unwrapped per axis
and changes by one at each crossing, so membership follows the events, never a rounding of positions.

One slot per particle: its first contact (time, partner, the partner's trajectory version) among the particles it
was predicted against, and its next face crossing. The event queue is a tournament tree over the particles, keyed by
the earlier of the two: the root is the next event, and a particle's new time walks up from its leaf (a binary
heap took 1.6 times as long per update, timed on this queue's pattern of updates).
- A collision changes both paths: each is predicted afresh against the 27 cells around it (one pass over the union of
  the two blocks of cells, which visits fewer cells, ran 3 % slower than two passes).
- A crossing changes no path: the particle is predicted against the 9 cells that just became adjacent only, and
  keeps its first contact with the others.
- A contact whose partner has changed path since (a lapsed slot) makes the particle predicted afresh; its time is
  no later than any contact the particle had with the rest.
Why no contact is missed: for every pair in adjacent cells the earlier of its two slots is no later than its next
contact. A pair is predicted when its path changes or when the two become adjacent, a slot's contact is replaced
only by an earlier one or when it comes due (a fresh prediction then), and a pair in cells further apart cannot
touch before one of the two crosses a face. A pair is predicted on the periodic image nearest at that moment, and
that is the image through which it can touch while its cells stay adjacent only if the box holds at least 4 cells
a side (then adjacent cells are less than half a period apart); a pair that changes image passes through cells
that are not adjacent, and is predicted again when they become so. With 3 cells a side every cell is adjacent to
every other and a pair could change image unseen, so such boxes run on the block driver (MIN_CELLS).
"""

from __future__ import annotations

import math

import numpy as np

from . import ahead
from .collision_log import log_array, new_log, record_collision
from .collisions import C_COLLISIONS, C_PREDICTIONS, C_SKIPPED, C_STALE, COUNTER_NAMES, N_COUNTERS
from .contact import contact_slip, resolve, straight_root, unit_vector
from .jit import kernel
from .layout import COLLISIONS, DIAMETER, P_PERIODS, P_RECORD, STAMP, T0, V0, X0
from .motion import move_to
from .neighbours import minimum_image
from .sampling import take_samples

# The driver's per-particle records, each row in about one cache line (an event reads a handful of particles at
# random, and separate arrays cost a cache line apiece):
#   G (N, 8) float: the path, a copy of the columns of F that the events read (refreshed at every collision)
G_T0, G_X, G_V, G_DIAMETER = 0, 1, 4, 7
#   S (N, 8) float: the slot's times, the partner's trajectory version, and the cell (unwrapped, integer-valued)
S_CONTACT, S_CROSSING, S_STAMP, S_CELL = 0, 1, 2, 3
#   L (N, 8) int32: the cell (wrapped), the slot's partner and face, the cell list's links
L_CELL, L_PARTNER, L_FACE, L_NEXT, L_PREV = 0, 3, 4, 5, 6

MARGIN = 1e-9   # relative: cells are at least (1 + MARGIN) x the largest diameter wide, for the round-off of positions
MIN_CELLS = 4   # cells a side at the least (see the module docstring: periodic images)
CELLS_PER_PARTICLE = 16   # the most cells a particle (10 in the gas bench at 0.05, 2.5 at 0.10: not limited)

# counters after the general driver's (COUNTER_NAMES)
C_CROSSINGS = N_COUNTERS
FLIGHT_COUNTER_NAMES = COUNTER_NAMES + ("cell_crossings",)


def cell_grid(params, diameters) -> np.ndarray:
    """Cells per axis (3,) of the periodic box for these spheres: as many as fit at (1 + MARGIN) x the largest
    diameter, but no more than about CELLS_PER_PARTICLE a particle in all (a dilute gas would otherwise need a
    cell table far larger than its particles; wider cells are always allowed); the driver needs at least MIN_CELLS
    per axis."""
    d_max = float(np.max(diameters)) * (1.0 + MARGIN)
    periods = np.array([params.lateral_period, params.vertical_period, params.lateral_period], float)
    cells = np.floor(periods / d_max).astype(np.int64)
    most = CELLS_PER_PARTICLE * max(len(diameters), 1)
    if np.prod(cells.astype(float)) > most:
        shrink = (most / np.prod(cells.astype(float))) ** (1.0 / 3.0)
        cells = np.maximum(np.floor(cells * shrink).astype(np.int64), min(MIN_CELLS, int(cells.min())))
    return cells


def cell_tables(nc) -> np.ndarray:
    """tab (3, max(nc) + 2): tab[k, c + 1 + o] is the flat-index term of the cell at offset o (-1, 0, 1) from cell c
    along axis k, wrapped: the flat index of cell (x, y, z) is tab[0, x + 1] + tab[1, y + 1] + tab[2, z + 1]."""
    stride = (nc[1] * nc[2], nc[2], 1)
    tab = np.zeros((3, int(max(nc)) + 2), np.int64)
    for k in range(3):
        for c in range(-1, int(nc[k]) + 1):
            tab[k, c + 1] = (c % nc[k]) * stride[k]
    return tab


# ------------------------------------------------------------------ kernels

@kernel(_nrt=False)
def copy_path(F, G, i):
    """Row i of G from the state table F (after every change of i's path)."""
    G[i, G_T0] = F[i, T0]
    for k in range(3):
        G[i, G_X + k] = F[i, X0 + k]
        G[i, G_V + k] = F[i, V0 + k]
    G[i, G_DIAMETER] = F[i, DIAMETER]


@kernel(_nrt=False)
def flight_contact(F, G, i, j, t, t_end, lateral, vertical):
    """The first contact of the straight paths of i and j after t and before t_end (inf: none): the numbers of
    contact.straight_contact_time for these paths (the same terms in the same order), read from G. A pair touching
    at t is a contact now only if contact.resolve will find it approaching (contact.contact_slip, with the spins of
    F): where the two tests differ at round-off, the pair would be predicted and skipped without end."""
    si = t - G[i, G_T0]
    sj = t - G[j, G_T0]
    dx2 = 0.0
    dxdv = 0.0
    dv2 = 0.0
    d0 = 0.0
    d1 = 0.0
    d2 = 0.0
    for c in range(3):
        d = (G[j, G_X + c] + sj * G[j, G_V + c]) - (G[i, G_X + c] + si * G[i, G_V + c])
        d = minimum_image(d, vertical if c == 1 else lateral)
        dv = G[j, G_V + c] - G[i, G_V + c]
        dx2 += d * d
        dxdv += d * dv
        dv2 += dv * dv
        if c == 0:
            d0 = d
        elif c == 1:
            d1 = d
        else:
            d2 = d
    if not dxdv < 0.0:
        return math.inf
    scale = 0.0
    for c in range(3):
        scale += abs(G[i, G_X + c]) + abs(G[j, G_X + c])
    y = straight_root(dx2, dxdv, dv2, 0.5 * (G[i, G_DIAMETER] + G[j, G_DIAMETER]), scale)
    if y == 0.0:
        # touching: d is the separation that resolve will see once both are moved to t (the same sums)
        n0, n1, n2 = unit_vector(d0, d1, d2)
        _, _, _, gn = contact_slip(F, i, j, n0, n1, n2)
        return t if gn > 0.0 else math.inf
    tc = t + y
    return tc if tc < t_end else math.inf


@kernel(_nrt=False)
def next_crossing(G, S, width, i, t):
    """(time, face) of particle i's next cell-face crossing after t: face = 2 axis + 1 upwards, 2 axis downwards
    (-1 at rest). The faces of its cell S[i, S_CELL:] (unwrapped integers) of widths ``width`` (3,)."""
    best = math.inf
    face = -1
    h0 = t - G[i, G_T0]
    for k in range(3):
        v = G[i, G_V + k]
        if v == 0.0:
            continue
        x = G[i, G_X + k] + v * h0
        if v > 0.0:
            h = ((S[i, S_CELL + k] + 1.0) * width[k] - x) / v
            up = 1
        else:
            h = (S[i, S_CELL + k] * width[k] - x) / v
            up = 0
        if h < 0.0:
            h = 0.0
        if t + h < best:
            best = t + h
            face = 2 * k + up
    return best, face


@kernel(_nrt=False)
def flat_cell(L, tab, i):
    """The flat index of particle i's cell."""
    return tab[0, L[i, L_CELL] + 1] + tab[1, L[i, L_CELL + 1] + 1] + tab[2, L[i, L_CELL + 2] + 1]


@kernel(_nrt=False)
def predict_cells(F, G, L, P, tab, head, i, t, exclude, best, bj, x0, x1, y0, y1, z0, z1, counters):
    """The first contact of i after t among the particles of the cells at offsets x0 .. x1, y0 .. y1, z0 .. z1 from
    its own, earlier than ``best`` (with partner bj: kept if none is earlier); ``exclude`` is left out. Returns
    (time, partner)."""
    lateral = P[P_PERIODS]
    vertical = P[P_PERIODS + 1]
    cx = L[i, L_CELL] + 1
    cy = L[i, L_CELL + 1] + 1
    cz = L[i, L_CELL + 2] + 1
    for ox in range(x0, x1 + 1):
        fx = tab[0, cx + ox]
        for oy in range(y0, y1 + 1):
            fxy = fx + tab[1, cy + oy]
            for oz in range(z0, z1 + 1):
                m = head[fxy + tab[2, cz + oz]]
                while m >= 0:
                    if m != i and m != exclude:
                        counters[C_PREDICTIONS] += 1
                        tc = flight_contact(F, G, i, m, t, best, lateral, vertical)
                        if tc < best:
                            best = tc
                            bj = m
                    m = L[m, L_NEXT]
    return best, bj


@kernel(_nrt=False)
def set_contact(S, L, I, i, tc, partner):
    """Particle i's slot holds the contact at tc with ``partner`` (-1: none) and the partner's trajectory version."""
    S[i, S_CONTACT] = tc
    L[i, L_PARTNER] = partner
    S[i, S_STAMP] = I[partner, STAMP] if partner >= 0 else -1.0


@kernel(_nrt=False)
def set_crossing(G, S, L, width, i, t):
    """Particle i's slot holds its next face crossing after t."""
    S[i, S_CROSSING], L[i, L_FACE] = next_crossing(G, S, width, i, t)


@kernel(_nrt=False)
def fill_slot(F, G, S, L, I, P, tab, width, head, i, t, exclude, counters):
    """Particle i's slot afresh from time t: its first contact with the particles of the 27 cells around it
    (``exclude`` left out: the partner of the collision just processed) and its next crossing."""
    set_crossing(G, S, L, width, i, t)
    tc, partner = predict_cells(F, G, L, P, tab, head, i, t, exclude, math.inf, -1, -1, 1, -1, 1, -1, 1, counters)
    set_contact(S, L, I, i, tc, partner)


@kernel(_nrt=False)
def queue_set(tk, tw, i, key):
    """Set particle i's time in the event queue: a tournament tree over the particles (leaves size + i of tk (2 size,)
    times and tw winners; every inner node holds the earlier of its two children, the left one on a tie, so the root
    tk[1], tw[1] is the next event). Walks up from the leaf until a node is unchanged."""
    size = tk.shape[0] >> 1
    node = size + i
    tk[node] = key
    node >>= 1
    while node >= 1:
        left = 2 * node
        if tk[left] <= tk[left + 1]:
            k = tk[left]
            w = tw[left]
        else:
            k = tk[left + 1]
            w = tw[left + 1]
        if k == tk[node] and w == tw[node]:
            break
        tk[node] = k
        tw[node] = w
        node >>= 1


def new_queue(n) -> tuple[np.ndarray, np.ndarray]:
    """An empty event queue for n particles (:func:`queue_set`): every time inf."""
    size = 1
    while size < max(n, 1):
        size *= 2
    tk = np.full(2 * size, math.inf)
    tw = np.zeros(2 * size, np.int64)
    tw[size:] = np.arange(size)
    for node in range(size - 1, 0, -1):
        tw[node] = tw[2 * node]
    return tk, tw


@kernel(_nrt=False)
def requeue(S, tk, tw, i):
    """Particle i's time in the queue: the earlier of its slot's contact and crossing."""
    queue_set(tk, tw, i, min(S[i, S_CONTACT], S[i, S_CROSSING]))


@kernel(_nrt=False)
def link(L, tab, head, i):
    """Put particle i at the head of its cell's list."""
    c = flat_cell(L, tab, i)
    L[i, L_PREV] = -1
    L[i, L_NEXT] = head[c]
    if head[c] >= 0:
        L[head[c], L_PREV] = i
    head[c] = i


@kernel(_nrt=False)
def cross(S, L, nc, tab, head, i, face):
    """Particle i crosses a face (as in :func:`next_crossing`): it leaves its cell's list for the next cell's."""
    nx = L[i, L_NEXT]
    pv = L[i, L_PREV]
    if pv >= 0:
        L[pv, L_NEXT] = nx
    else:
        head[flat_cell(L, tab, i)] = nx
    if nx >= 0:
        L[nx, L_PREV] = pv
    k = face >> 1
    step = 1 if face & 1 else -1
    S[i, S_CELL + k] += step
    c = L[i, L_CELL + k] + step
    if c == nc[k]:
        c = 0
    elif c < 0:
        c = nc[k] - 1
    L[i, L_CELL + k] = c
    link(L, tab, head, i)


@kernel()
def start_flights(F, G, S, L, I, P, nc, tab, width, head, tk, tw, t, counters):
    """Cells, slots and event queue for every particle from the state at time t."""
    n = F.shape[0]
    for c in range(head.shape[0]):
        head[c] = -1
    # linked in reverse, so that every cell lists its particles in increasing order
    for i in range(n - 1, -1, -1):
        copy_path(F, G, i)
        h = t - G[i, G_T0]
        for k in range(3):
            cell = math.floor((G[i, G_X + k] + G[i, G_V + k] * h) / width[k])
            S[i, S_CELL + k] = cell
            L[i, L_CELL + k] = int(cell) % nc[k]
        link(L, tab, head, i)
    for i in range(n):
        fill_slot(F, G, S, L, I, P, tab, width, head, i, t, -1, counters)
        requeue(S, tk, tw, i)


@kernel()
def run_flights(F, G, S, L, I, P, nc, tab, width, head, tk, tw, counters, log_t, log_i, log_j, n_log, t_stop):
    """Process every event before t_stop in time order. Returns the log arrays (new ones where they grew) and the
    log's length."""
    record = P[P_RECORD] != 0.0
    while tk[1] < t_stop:
        i = tw[1]
        t = tk[1]
        if S[i, S_CROSSING] < S[i, S_CONTACT]:
            # a face crossing: predict against the slab of cells that just became adjacent
            face = L[i, L_FACE]
            counters[C_CROSSINGS] += 1
            cross(S, L, nc, tab, head, i, face)
            k = face >> 1
            o = 1 if face & 1 else -1
            x0, x1 = (o, o) if k == 0 else (-1, 1)
            y0, y1 = (o, o) if k == 1 else (-1, 1)
            z0, z1 = (o, o) if k == 2 else (-1, 1)
            tc, partner = predict_cells(F, G, L, P, tab, head, i, t, -1, S[i, S_CONTACT], L[i, L_PARTNER], x0, x1,
                                        y0, y1, z0, z1, counters)
            if tc < S[i, S_CONTACT]:
                set_contact(S, L, I, i, tc, partner)
            set_crossing(G, S, L, width, i, t)
            requeue(S, tk, tw, i)
            continue
        j = np.int64(L[i, L_PARTNER])
        if I[j, STAMP] != S[i, S_STAMP]:
            counters[C_STALE] += 1
            fill_slot(F, G, S, L, I, P, tab, width, head, i, t, -1, counters)
            requeue(S, tk, tw, i)
            continue
        move_to(F, i, t, True)
        move_to(F, j, t, True)
        gn = resolve(F, i, j, P)
        copy_path(F, G, i)
        copy_path(F, G, j)
        if not gn > 0.0:
            counters[C_SKIPPED] += 1
            fill_slot(F, G, S, L, I, P, tab, width, head, i, t, j, counters)
            requeue(S, tk, tw, i)
            continue
        counters[C_COLLISIONS] += 1
        I[i, COLLISIONS] += 1
        I[j, COLLISIONS] += 1
        I[i, STAMP] += 1
        I[j, STAMP] += 1
        if record:
            log_t, log_i, log_j, n_log = record_collision(log_t, log_i, log_j, n_log, t, i, j)
        fill_slot(F, G, S, L, I, P, tab, width, head, i, t, j, counters)
        requeue(S, tk, tw, i)
        fill_slot(F, G, S, L, I, P, tab, width, head, j, t, i, counters)
        requeue(S, tk, tw, j)
    return log_t, log_i, log_j, n_log


# ------------------------------------------------------------------ the Python side

class FlightCollider:
    """The free-flight driver's Python side: its arrays, counters and collision log (the interface of
    collisions.Collider)."""

    def __init__(self, sim, cells):
        n = sim.n_particles
        p = sim.params
        self.nc = np.asarray(cells, np.int64)
        self.tab = cell_tables(self.nc)
        self.width = np.array([p.lateral_period, p.vertical_period, p.lateral_period], float) / self.nc
        self.G = np.zeros((n, 8))
        self.S = np.zeros((n, 8))
        self.L = np.full((n, 8), -1, np.int32)
        self.head = np.full(int(np.prod(self.nc)), -1, np.int32)
        self.tk, self.tw = new_queue(n)
        self.counters = np.zeros(len(FLIGHT_COUNTER_NAMES), np.int64)
        self.log_t, self.log_i, self.log_j, self.n_log = new_log()
        self.started = False
        self.ahead = None

    def _tables(self):
        return (self.G, self.S, self.L)

    def _grid_and_queue(self):
        return (self.nc, self.tab, self.width, self.head, self.tk, self.tw)

    def event_loop_args(self, state, phys, t_stop):
        """The arguments of :func:`run_flights` (one place for the call and for the signature compiled ahead)."""
        return (state.F, *self._tables(), state.I, phys, *self._grid_and_queue(), self.counters, self.log_t,
                self.log_i, self.log_j, self.n_log, t_stop)

    def begin(self, state, phys, obs, sbuf, dt):
        """On a process's first start, compile the event loop in a child process meanwhile (engine/ahead.py)."""
        self.ahead = ahead.begin_run("engine.flights", "run_flights", self.event_loop_args(state, phys, 0.0))

    def run(self, state, phys, obs, sbuf, k, k_stop, t, t_end, dt):
        """Advance from t to t_end, taking samples k < k_stop at k dt (each once every event before it is done).
        Returns (next sample index, -1)."""
        if not self.started:
            start_flights(state.F, *self._tables(), state.I, phys, *self._grid_and_queue(), t, self.counters)
            self.started = True
        while True:
            k = take_samples(state, phys, obs, sbuf, k, k_stop, t, dt, self.counters[C_COLLISIONS])
            if not t < t_end:
                return k, -1
            t_stop = min(t_end, k * dt) if k < k_stop else t_end
            if self.ahead is not None:
                self.ahead.wait()
                self.ahead = None
            self.log_t, self.log_i, self.log_j, self.n_log = run_flights(*self.event_loop_args(state, phys, t_stop))
            t = t_stop

    def log(self):
        return log_array(self.log_t, self.log_i, self.log_j, self.n_log)

    def counter_dict(self):
        return {name: int(v) for name, v in zip(FLIGHT_COUNTER_NAMES, self.counters)}
