"""Four-way coupling: exact hard-sphere collisions, processed in exact time order with the particles' own events.

Order of operations in one block [t0, t1) (a block may span sample times: its events are processed up to each sample
time, the sample is taken, and the block goes on):

1. Evaluate every trajectory at t0 (positions p, velocities v) and bound each path's curvature over the block:
   lag_i >= |x_i(t) - p_i - v_i (t - t0)|.
2. Give each particle a ball that holds it for the whole block in the frame moving with the puff's mean velocity W
   (collisions depend only on relative motion, and the puff as a whole rises at several m/s): centre
   c_i = p_i + (v_i - W) (t1 - t0)/2 (the middle of its straight path), radius r_i = |v_i - W| (t1 - t0)/2 + lag_i.
3. Sort the balls into a cell grid (periodic where the domain is, engine/neighbours.py) and list the candidate pairs:
   |c_j - c_i| <= r_i + r_j + sigma_ij (minimum image). Any pair that can touch in the block is a candidate.
4. Predict the first contact in [t0, t1) of every candidate pair (engine/contact.py: in closed form where the relative
   motion is straight, by a safe root search where it is curved) whose straight relative path comes within sigma
   plus a bound on its curvature: the sum of the two paths' bounds, or where that does not rule the pair out, the
   bound of the relative path itself, far smaller for neighbours that see the same fluid velocity with nearly the
   same slip (coherent eddies). The others cannot touch before one of them changes path, and that event
   re-predicts them. Queue the contacts found and the particles' own events (eddy changes, drag refreshes) before
   t1 in one event queue keyed by time (engine/calendar.py).
5. Pop events in time order; an event is valid only if the trajectory versions (stamps) it was predicted from are
   unchanged. A collision applies the impulse; an own event draws the new eddy or refreshes the drag. Then only the
   particles it touched are re-predicted against their candidates. If a new trajectory could leave its ball (the
   bound is the triangle that holds the rest of the path, :func:`ball_need`), the ball grows and the particle's
   candidates are searched again, so no pair can be missed.

Events at exactly t1 belong to the next block. The length of the next block follows from the work of the last one
(counted, not timed, so that a run does not depend on the machine): longer while blocks find few candidate pairs,
shorter when they find many. A block whose balls were replaced N/4 times ends at once (the next one starts from the
state there): its balls no longer describe the paths.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import ahead
from .calendar import heap_grow, heap_pop, heap_push
from .collision_log import log_array, new_log, record_collision
from .contact import MAX_ITERATIONS, predict_contact, resolve, separate_pressed
from .events import next_refresh, own_event
from .jit import kernel
from .layout import (A, COLLISIONS, DIAMETER, P_BALLISTIC, P_CLOSED_FORM, P_CONTACT_DURATION, P_DRAG_MODE, P_NU,
                     P_PERIODS, P_RECORD, P_REFRESH, STAMP, T0, T_EDDY, T_REFRESH, TAU, V0, X0)
from .motion import move_to, path_weights, set_drag, weights_from_decay
from .neighbours import (build_grid, cell_index, extended, minimum_image, new_grid, scan_far_into, scan_linked, sweep,
                         sweep_rows)
from .sampling import finish_batch, sample_chunks, start_batch, take_samples
from .stats import NCHUNK
from .threads import run_chunks

# particles whose ball exceeds FAST_RESERVE x the mean are "fast": the grid's cells are sized for the others, and
# the fast ones find their partners further out (and among themselves, on a grid of their own)
FAST_RESERVE = 2.0
SWEEP_CHUNKS = 16   # fixed row chunks of the pair sweep (the same pairs in the same order on any number of threads)

# counters
(C_COLLISIONS, C_OWN, C_PREDICTIONS, C_ITERATIONS, C_ROOT_FAILURES, C_REQUERIES, C_BLOCKS, C_SKIPPED, C_PAIRS,
 C_EXCLUDED, C_PRESSED, C_STALE, C_CUT, C_REBUILT) = range(14)
N_COUNTERS = 14
COUNTER_NAMES = ("collisions", "own_events", "predictions", "root_iterations", "root_failures", "reserve_requeries",
                 "blocks", "non_approaching_contacts", "candidate_pairs", "excluded_without_prediction",
                 "pressed_separations", "lapsed_events", "blocks_ended_early", "blocks_built_shorter")
# pressed_separations counts collisions of pairs pressed together that left with the Params.contact_duration speed;
# root_failures counts contact searches that stopped undecided after MAX_ITERATIONS steps and were resumed later;
# lapsed_events counts queued events whose particles had changed path by the time they came up;
# blocks_ended_early (CUT_FRACTION) and blocks_built_shorter (PAIRS_REBUILD) count the blocks' two safeguards

KIND_COLLISION = 0
KIND_OWN = 1
KIND_RECHECK = 2   # a contact search that stopped undecided: resume it at its time
EXCLUDED = -2      # iterations of a candidate pair ruled out without a contact search


class Workspace(NamedTuple):
    """Per-particle arrays of a block, allocated once for the run."""
    p: np.ndarray            # (N, 3) m, positions at the block start
    vel: np.ndarray          # (N, 3) m/s, velocities at the block start
    lag: np.ndarray          # (N,) m, curvature bound of each path over the block
    cen: np.ndarray          # (N, 3) m, ball centres (at the block start, in the frame moving with W)
    reserve: np.ndarray      # (N,) m, ball radii
    extent: np.ndarray       # (N,) m, ball radius plus particle radius
    fast: np.ndarray         # (N,) int64, the fast particles (first n_fast entries)
    version: np.ndarray      # (N,) int64, how often the particle's ball was replaced in this block (0: its first)
    ids: np.ndarray          # (N,) int64, 0 .. N-1 (the main grid's points are the particles)
    mv_head: np.ndarray      # (8N + 64,) int64, replaced balls by cell of the main grid (linked lists, -1 ends)
    mv_used: np.ndarray      # (8N + 64,) int64, the cells of mv_head in use (reset at the next block)
    sums: np.ndarray         # (NCHUNK, 6) per chunk: summed velocity (3), summed radius, largest radius, diameter
    row_lo: np.ndarray       # (SWEEP_CHUNKS + 1,) int64, the sweep's row chunks
    sw_off: np.ndarray       # (SWEEP_CHUNKS + 1,) int64, where each chunk writes its pairs
    sw_cap: np.ndarray       # (SWEEP_CHUNKS,) int64, its room
    sw_count: np.ndarray     # (SWEEP_CHUNKS,) int64, the pairs it found
    nb_start: np.ndarray     # (N + 1,) int64, candidate partners (CSR)
    nb_fill: np.ndarray      # (N,) int64, scratch
    ov_head: np.ndarray      # (N,) int64, partners found during the block (linked lists)
    n_ov: np.ndarray         # (N,) int64
    grid: tuple              # engine.neighbours.Grid over the ball centres
    fast_grid: tuple         # the same over the fast particles


def new_workspace(n) -> Workspace:
    return Workspace(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n), np.zeros((n, 3)), np.zeros(n), np.zeros(n),
                     np.zeros(n, np.int64), np.zeros(n, np.int64), np.arange(n, dtype=np.int64),
                     np.full(8 * n + 64, -1, np.int64), np.zeros(8 * n + 64, np.int64), np.zeros((NCHUNK, 6)),
                     np.zeros(SWEEP_CHUNKS + 1, np.int64), np.zeros(SWEEP_CHUNKS + 1, np.int64),
                     np.zeros(SWEEP_CHUNKS, np.int64), np.zeros(SWEEP_CHUNKS, np.int64),
                     np.zeros(n + 1, np.int64), np.zeros(n, np.int64),
                     np.full(n, -1, np.int64), np.zeros(n, np.int64), new_grid(n), new_grid(n))


class Block(NamedTuple):
    """One collision block in progress: what steps 1-4 built, and the event queue that step 5 consumes."""
    pi: np.ndarray           # scratch pair lists
    pj: np.ndarray
    nb_list: np.ndarray      # candidate partners (CSR data, see Workspace.nb_start)
    ov_next: np.ndarray      # partners found during the block (linked lists, see Workspace.ov_head)
    ov_val: np.ndarray
    mv_next: np.ndarray      # replaced balls: next slot in the cell's list
    mv_item: np.ndarray      # replaced balls: the particle
    mv_ver: np.ndarray       # replaced balls: the particle's version when it was entered
    big: np.ndarray          # replaced balls too large for the grid's cells: slot list (item, version) pairs
    sw_i: np.ndarray         # the sweep's pairs, chunk by chunk
    sw_j: np.ndarray
    tc: np.ndarray           # first contact time of each candidate pair
    its: np.ndarray          # its search's iterations (EXCLUDED: ruled out without a search)
    ht: np.ndarray           # event queue: times
    hd: np.ndarray           # event queue: kind, a, b, stamp a, stamp b
    scal: np.ndarray         # t0, t1, d_max, r_cell, frame velocity W (3), largest reserve so far, largest fast one
    ints: np.ndarray         # queue size, overflow size, replaced-ball slots, fast count, cells of mv_head in use,
                             # large replaced balls, candidate pairs


def new_block() -> Block:
    return Block(np.zeros(1024, np.int64), np.zeros(1024, np.int64), np.zeros(1024, np.int64),
                 np.zeros(256, np.int64), np.zeros(256, np.int64), np.zeros(256, np.int64), np.zeros(256, np.int64),
                 np.zeros(256, np.int64), np.zeros(256, np.int64), np.zeros(1024, np.int64),
                 np.zeros(1024, np.int64), np.zeros(1024), np.zeros(1024, np.int64), np.zeros(1024),
                 np.zeros((1024, 5), np.int64), np.zeros(9), np.zeros(7, np.int64))


# ---------------------------------------------------------------------------- path bounds
@kernel()
def _lag_factor(span, tau):
    """An upper bound of span - tau (1 - e^(-span/tau)) (>= 0): how far a path relaxing with time constant tau falls
    behind its initial velocity over span, per unit of slip. Below span/tau = 0.5 the series x²/2 - x³/6 + x⁴/24
    (an upper bound: the next term is negative) in units of tau, one exponential fewer per particle and block."""
    x = span / tau
    if x < 0.5:
        return tau * (x * x * (0.5 - x * (1.0 / 6.0 - x * (1.0 / 24.0))))
    return max(span + tau * math.expm1(-x), 0.0)


@kernel(_nrt=False)
def _path_lag(F, i, h, ballistic):
    """Upper bound of |x_i(t + u) - x_i(t) - v_i(t) u| for 0 <= u <= h, particle i re-based at t (the curvature of its
    path: ballistic |acc| h²/2; relaxation |a - v| (h - tau (1 - e^(-h/tau))))."""
    curv2 = 0.0
    for c in range(3):
        ac = F[i, A + c]
        curv2 += ac * ac if ballistic else (ac - F[i, V0 + c]) ** 2
    if ballistic:
        return 0.5 * math.sqrt(curv2) * h * h
    return math.sqrt(curv2) * _lag_factor(h, F[i, TAU])


@kernel(_nrt=False)
def ball_need(F, cen, i, t, t0, t1, w0, w1, w2, ballistic):
    """The radius that particle i's ball (centre cen[i] at t0, moving with W) needs to hold its current path
    (re-based at t) until t1. With D = x(t) - c(t), V = v(t) - W and C = a - v(t) (ballistic: the acceleration), the
    path relative to the centre is D + V u + C L(u) for 0 <= u <= h = t1 - t, with L(u) = u - tau (1 - e^(-u/tau))
    (ballistic u²/2) convex and L(0) = 0, so 0 <= L(u) <= (u/h) L(h): at each u the point lies between D + V u and
    D + (V + C L(h)/h) u, and the whole path lies in the triangle D, D + V h, D + V h + C L(h). Its largest distance
    from the centre is at a corner. (A path that only changed its drag or its eddy then keeps its ball, unless the
    new curvature carries it out; the sum |D + V h| + |C| L(h) would not.)"""
    h = t1 - t
    dt0 = t - t0
    lag = 0.5 * h * h if ballistic else _lag_factor(h, F[i, TAU])
    d2 = 0.0
    e2 = 0.0
    f2 = 0.0
    for c in range(3):
        w = w0 if c == 0 else (w1 if c == 1 else w2)
        d = F[i, X0 + c] - cen[i, c] - w * dt0      # x0 is at time t (re-based)
        e = d + (F[i, V0 + c] - w) * h
        curv = F[i, A + c] if ballistic else F[i, A + c] - F[i, V0 + c]
        f = e + curv * lag
        d2 += d * d
        e2 += e * e
        f2 += f * f
    return math.sqrt(max(d2, max(e2, f2)))


@kernel(_nrt=False)
def paths_and_balls(c_lo, c_hi, F, P, t, span, w0, w1, w2, p, vel, lag, cen, reserve, extent, sums):
    """Steps 1-2 for the particles of chunks c_lo .. c_hi - 1 (NCHUNK fixed chunks): every trajectory at the block
    start t into p, vel (N, 3) and its curvature bound over span into lag; the ball in the frame moving with
    W = (w0, w1, w2): centre cen, radius reserve, radius plus particle radius extent. sums[c]: the chunk's summed
    velocity (3), summed radius, largest radius, largest diameter. Releases the GIL (chunks on several threads).

    Any W gives balls that hold the paths; the puff's mean velocity (the last block's) makes them small. The positions
    here only bound (the contacts are found on the trajectories themselves), so e^(-s/tau) is taken as exp, not
    expm1: its round-off in 1 - e^(-s/tau) is ~1e-16 absolute, far inside the balls' 2 % margin."""
    n = F.shape[0]
    ballistic = P[P_BALLISTIC] != 0.0
    half = 0.5 * span
    for ch in range(c_lo, c_hi):
        u0 = 0.0
        u1 = 0.0
        u2 = 0.0
        r_sum = 0.0
        r_max = 0.0
        d_max = 0.0
        for i in range(ch * n // NCHUNK, (ch + 1) * n // NCHUNK):
            s_i = t - F[i, T0]
            ti = F[i, TAU]
            if ballistic:
                wa, wb, wc, wd = path_weights(s_i, ti, ballistic)
            else:
                wa, wb, wc, wd = weights_from_decay(s_i, ti, 1.0 - math.exp(-s_i / ti))
            curv2 = 0.0
            d2 = 0.0
            for c in range(3):
                ac = F[i, A + c]
                v0 = F[i, V0 + c]
                x = F[i, X0 + c] + wa * ac + wb * v0
                v = wc * ac + wd * v0
                p[i, c] = x
                vel[i, c] = v
                curv2 += ac * ac if ballistic else (ac - v) ** 2
                dv = v - (w0 if c == 0 else (w1 if c == 1 else w2))
                cen[i, c] = x + dv * half
                d2 += dv * dv
            if ballistic:
                lag_i = 0.5 * math.sqrt(curv2) * span * span
            else:
                # x - x(t) - v(t) s = (a - v(t)) (s - tau (1 - e^(-s/tau))), monotone in s
                lag_i = math.sqrt(curv2) * _lag_factor(span, ti)
            lag[i] = lag_i
            # a hair wider than the bound: round-off of the centre cannot put the path outside
            d_i = F[i, DIAMETER]
            r = 1.02 * (math.sqrt(d2) * half + lag_i) + 1e-12 * d_i
            reserve[i] = r
            extent[i] = r + 0.5 * d_i
            u0 += vel[i, 0]
            u1 += vel[i, 1]
            u2 += vel[i, 2]
            r_sum += r
            r_max = max(r_max, r)
            d_max = max(d_max, d_i)
        sums[ch, 0] = u0
        sums[ch, 1] = u1
        sums[ch, 2] = u2
        sums[ch, 3] = r_sum
        sums[ch, 4] = r_max
        sums[ch, 5] = d_max


@kernel(_nrt=False)
def mean_velocity(F, P, t):
    """The particles' mean velocity at time t (3 floats): the frame of the first block's balls."""
    n = F.shape[0]
    ballistic = P[P_BALLISTIC] != 0.0
    u0 = 0.0
    u1 = 0.0
    u2 = 0.0
    for i in range(n):
        _, _, wc, wd = path_weights(t - F[i, T0], F[i, TAU], ballistic)
        u0 += wc * F[i, A] + wd * F[i, V0]
        u1 += wc * F[i, A + 1] + wd * F[i, V0 + 1]
        u2 += wc * F[i, A + 2] + wd * F[i, V0 + 2]
    return u0 / n, u1 / n, u2 / n


# ---------------------------------------------------------------------------- the block
@kernel()
def _grow_pairs(pi, pj, n):
    return extended(pi, n, 2 * n + 1024), extended(pj, n, 2 * n + 1024)


@kernel()
def _cells_near(cell_xyz, ncell, periods, i, j):
    """Whether particles i and j sit in the same or adjacent cells (those pairs the stencil pass checks)."""
    for c in range(3):
        dd = abs(cell_xyz[i, c] - cell_xyz[j, c])
        if periods[c] > 0.0:
            dd = min(dd, ncell[c] - dd)
        if dd > 1:
            return False
    return True


@kernel(_nrt=False)
def _neighbours_contain(nb_start, nb_list, ov_head, ov_next, ov_val, i, j):
    for q in range(nb_start[i], nb_start[i + 1]):
        if nb_list[q] == j:
            return True
    q = ov_head[i]
    while q >= 0:
        if ov_val[q] == j:
            return True
        q = ov_next[q]
    return False


@kernel()
def _ov_add(ov_head, ov_next, ov_val, ov_n, i, j):
    if ov_n == ov_next.shape[0]:
        ov_next = extended(ov_next, ov_n, 2 * ov_n + 256)
        ov_val = extended(ov_val, ov_n, 2 * ov_n + 256)
    ov_val[ov_n] = j
    ov_next[ov_n] = ov_head[i]
    ov_head[i] = ov_n
    return ov_next, ov_val, ov_n + 1


@kernel(_nrt=False)
def _queue_contact(tc, its, i, j, t1, I, counters, ht, hd, hn):
    """Count a contact search of pair (i, j) and queue its result: the collision if before t1, or a re-check where
    the search stopped undecided (its < 0). Returns the queue size (capacity: caller)."""
    counters[C_PREDICTIONS] += 1
    if its < 0:
        counters[C_ROOT_FAILURES] += 1
        counters[C_ITERATIONS] += MAX_ITERATIONS
        return heap_push(ht, hd, hn, tc, np.int64(KIND_RECHECK), i, j, I[i, STAMP], I[j, STAMP])
    counters[C_ITERATIONS] += its
    if tc < t1:
        hn = heap_push(ht, hd, hn, tc, np.int64(KIND_COLLISION), i, j, I[i, STAMP], I[j, STAMP])
    return hn


@kernel(_nrt=False)
def _predict_into(F, I, P, i, j, t, t1, counters, ht, hd, hn):
    """Predict pair (i, j) in [t, t1) and queue a contact found. Returns the queue size (capacity: caller)."""
    tc, its = predict_contact(F, i, j, t, t1, P[P_BALLISTIC] != 0.0, P[P_PERIODS], P[P_PERIODS + 1],
                              P[P_CLOSED_FORM] != 0.0)
    return _queue_contact(tc, its, i, j, t1, I, counters, ht, hd, hn)


@kernel(_nrt=False)
def relative_lag(F, vel, i, j, span, ballistic):
    """An upper bound, over 0 <= s <= span, of how far the relative path x_j - x_i departs from its straight line
    Dx(t0) + Dv(t0) s. Each path departs by C L(s; tau) with C = a - v(t0) and L(s; tau) = s - tau (1 - e^(-s/tau))
    (>= 0, rising in s); so the pair departs by (C_j - C_i) L_j + C_i (L_j - L_i), and since |dL/dtau| =
    1 - (1 + x) e^(-x) <= min(1, x²/2) with x = s/tau, |L_j - L_i| <= |tau_j - tau_i| min(1, (span/tau_min)²/2).
    Ballistic: |a_j - a_i| span²/2. Small where the two see the same fluid velocity with nearly the same slip
    (coherent eddies), where the sum of the two paths' own bounds is not."""
    dc2 = 0.0
    ci2 = 0.0
    cj2 = 0.0
    for c in range(3):
        ci = F[i, A + c] - (0.0 if ballistic else vel[i, c])
        cj = F[j, A + c] - (0.0 if ballistic else vel[j, c])
        dc2 += (cj - ci) ** 2
        ci2 += ci * ci
        cj2 += cj * cj
    if ballistic:
        return 0.5 * math.sqrt(dc2) * span * span
    ti = F[i, TAU]
    tj = F[j, TAU]
    x = span / min(ti, tj)
    dl = abs(tj - ti) * min(1.0, 0.5 * x * x)
    dc = math.sqrt(dc2)
    return min(dc * _lag_factor(span, tj) + math.sqrt(ci2) * dl, dc * _lag_factor(span, ti) + math.sqrt(cj2) * dl)


@kernel(_nrt=False)
def _excluded(F, p, vel, lag, i, j, periods, span, sigma, ballistic):
    """Whether pair (i, j) cannot touch in the block: its straight relative path Dx(t0) + Dv(t0) s stays further than
    sigma plus a bound on its departure from that line over 0 <= s <= span: lag_i + lag_j (each path's own), or where
    that does not rule the pair out, the tighter bound of the relative path (:func:`relative_lag`)."""
    d2 = 0.0
    dv2 = 0.0
    ddv = 0.0
    for c in range(3):
        d = p[j, c] - p[i, c]
        if periods[c] > 0.0:
            d -= periods[c] * math.floor(d / periods[c] + 0.5)
        d2 += d * d
        dv = vel[j, c] - vel[i, c]
        dv2 += dv * dv
        ddv += d * dv
    # closest approach at s* = -Dx.Dv/|Dv|² clipped to [0, span]
    s = 0.0
    if ddv < 0.0 and dv2 > 0.0:
        s = min(-ddv / dv2, span)
    closest2 = d2 + 2.0 * ddv * s + dv2 * s * s
    reach = 1.02 * (lag[i] + lag[j]) + sigma
    if closest2 > 1.0000001 * reach * reach:
        return True
    reach = 1.02 * relative_lag(F, vel, i, j, span, ballistic) + sigma
    return closest2 > 1.0000001 * reach * reach


@kernel()
def block_grid(F, P, g, cen, extent, sums, row_lo, sw_off, sw_cap, sw_i, sw_j, scal, t0, t1, w0, w1, w2, counters):
    """After :func:`paths_and_balls`: the block's sizes from the chunks' sums, the main grid ``g`` over the balls
    (Workspace.cen, .extent), and the sweep's row chunks (Workspace.row_lo, .sw_off, .sw_cap) with room for their
    pairs in sw_i, sw_j (Block's). Returns (ok, sw_i, sw_j), grown if need be; not ok: the block is too long for
    the periodic box (build a shorter one).

    The arrays come one by one, not as the Workspace and Block: a kernel called with those NamedTuples (some 60
    arrays) costs about 0.6 s more to compile, and returning a Block 0.3 s more."""
    n = F.shape[0]
    periods = P[P_PERIODS:P_PERIODS + 3]
    r_sum = 0.0
    r_max = 0.0
    d_max = 0.0
    for ch in range(NCHUNK):
        r_sum += sums[ch, 3]
        r_max = max(r_max, sums[ch, 4])
        d_max = max(d_max, sums[ch, 5])
    for c in range(3):
        if periods[c] > 0.0 and d_max + 2.0 * r_max > 0.45 * periods[c]:
            return False, sw_i, sw_j
    counters[C_BLOCKS] += 1
    r_cell = min(r_max, FAST_RESERVE * r_sum / n)
    # the grid: cells at least d_max + 2 r_cell wide
    build_grid(g, cen, extent, d_max + 2.0 * r_cell, periods)
    # the half-stencil sweep in chunks of (x, y) rows holding about equal numbers of particles, each into its own part
    # of one buffer (about 6 pairs a particle; a chunk that needs more is swept again by block_pairs)
    n2 = g.ncell[2]
    n_rows = g.ncell[0] * g.ncell[1]
    row_lo[0] = 0
    r = 0
    for c in range(1, SWEEP_CHUNKS):
        goal = (n * c) // SWEEP_CHUNKS
        while r < n_rows and g.cell_start[r * n2] < goal:
            r += 1
        row_lo[c] = r
    row_lo[SWEEP_CHUNKS] = n_rows
    total = 0
    for c in range(SWEEP_CHUNKS):
        sw_off[c] = total
        cap = 6 * (g.cell_start[row_lo[c + 1] * n2] - g.cell_start[row_lo[c] * n2]) + 256
        sw_cap[c] = cap
        total += cap
    sw_off[SWEEP_CHUNKS] = total
    if sw_i.shape[0] < total:
        sw_i = np.empty(2 * total, np.int64)
        sw_j = np.empty(2 * total, np.int64)
    scal[0] = t0
    scal[1] = t1
    scal[2] = d_max
    scal[3] = r_cell
    scal[4] = w0
    scal[5] = w1
    scal[6] = w2
    scal[7] = r_max
    return True, sw_i, sw_j


@kernel(_nrt=False)
def sweep_chunks(c_lo, c_hi, sp, sr, cell_start, cell_items, ncell, per, one, periods, row_lo, off, cap, out_i,
                 out_j, counts):
    """The pair sweep of row chunks c_lo .. c_hi - 1 (see block_grid), each into out_i/out_j[off[c]:off[c] + cap[c]];
    counts[c]: its pairs (above cap[c]: sweep it again with more room). Releases the GIL."""
    for c in range(c_lo, c_hi):
        counts[c] = sweep_rows(row_lo[c], row_lo[c + 1], sp, sr, cell_start, cell_items, ncell, per, one, periods,
                               out_i, out_j, off[c], cap[c])


@kernel()
def block_pairs(F, P, g, fg, sw_count, sw_cap, sw_off, row_lo, sw_i, sw_j, version, reserve, fast, cen, extent, ids,
                nb_start, nb_fill, ov_head, n_ov, pi, pj, nb_list, tc, its, scal, ints, counters):
    """After :func:`sweep_chunks`: the candidate pairs in chunk order (a chunk that ran out of room is swept again),
    the fast particles' partners, and the candidate lists of every particle. Returns the block's arrays that may have
    grown: (pi, pj, nb_list, tc, its). (Plain arrays, not the Workspace and Block: numba compiled it 0.9 s longer
    for those.)"""
    n = F.shape[0]
    periods = P[P_PERIODS:P_PERIODS + 3]
    diameter = F[:, DIAMETER]
    d_max = scal[2]
    r_cell = scal[3]
    # counters passed on to other kernels start as np.int64(0), not 0: from a literal 0, numba compiles each kernel
    # they reach twice (for the literal, then for int64; sweep_rows and scan_far_into took 4 s more that way)
    n_pairs = np.int64(0)
    for c in range(SWEEP_CHUNKS):
        n_pairs += sw_count[c]
    if pi.shape[0] < n_pairs + n + 1024:
        pi = np.empty(2 * (n_pairs + n) + 1024, np.int64)
        pj = np.empty(2 * (n_pairs + n) + 1024, np.int64)
    m = np.int64(0)
    for c in range(SWEEP_CHUNKS):
        count = sw_count[c]
        if count <= sw_cap[c]:
            for q in range(sw_off[c], sw_off[c] + count):
                pi[m] = sw_i[q]
                pj[m] = sw_j[q]
                m += 1
        else:
            # a chunk denser than its room: sweep it again straight into the pair lists (which have room for it)
            sweep_rows(row_lo[c], row_lo[c + 1], g.sp, g.sr, g.cell_start, g.cell_items, g.ncell, g.per,
                       g.one, g.periods, pi, pj, m, count)
            m += count
    # fast particles: slow partners further than one cell away from the main grid, fast partners from their own grid
    n_fast = 0
    for i in range(n):
        version[i] = 0
        if reserve[i] > r_cell:
            fast[n_fast] = i
            n_fast += 1
    for f in range(n_fast):
        i = fast[f]
        pi, pj, n_pairs = scan_far_into(diameter, cen, reserve, r_cell, periods, g.ncell, g.inv, g.lo,
                                        g.cell_xyz, g.cell_start, g.cell_items, ids, version, i,
                                        d_max + reserve[i] + r_cell, np.bool_(True), pi, pj, n_pairs)
    # fast pairs: a grid of their own (cells wide enough for the largest ball); pairs in adjacent cells of the main
    # grid were found by the stencil pass already
    r_fast = 0.0
    if n_fast > 0:
        fp = np.empty((n_fast, 3))
        fe = np.empty(n_fast)
        fe_max = 0.0
        for f in range(n_fast):
            i = fast[f]
            for c in range(3):
                fp[f, c] = cen[i, c]
            fe[f] = extent[i]
            fe_max = max(fe_max, extent[i])
            r_fast = max(r_fast, reserve[i])
        build_grid(fg, fp, fe, 2.0 * fe_max, periods)
        cap = 4 * n_fast + 1024
        while True:
            qi = np.empty(cap, np.int64)
            qj = np.empty(cap, np.int64)
            nq = sweep(fg, qi, qj, cap)
            if nq <= cap:
                break
            cap = nq
        for q in range(nq):
            i = fast[qi[q]]
            j = fast[qj[q]]
            if _cells_near(g.cell_xyz, g.ncell, periods, i, j):
                continue
            if n_pairs == pi.shape[0]:
                pi, pj = _grow_pairs(pi, pj, n_pairs)
            pi[n_pairs] = i
            pj[n_pairs] = j
            n_pairs += 1
    counters[C_PAIRS] += n_pairs
    # candidate lists (CSR, both directions) plus an overflow list for partners found later in the block
    for i in range(n + 1):
        nb_start[i] = 0
    for q in range(n_pairs):
        nb_start[pi[q] + 1] += 1
        nb_start[pj[q] + 1] += 1
    for i in range(n):
        nb_start[i + 1] += nb_start[i]
        nb_fill[i] = nb_start[i]
        ov_head[i] = -1
        n_ov[i] = 0
    if nb_list.shape[0] < 2 * n_pairs:
        nb_list = np.empty(2 * n_pairs + 1024, np.int64)
    for q in range(n_pairs):
        a = pi[q]
        b = pj[q]
        nb_list[nb_fill[a]] = b
        nb_fill[a] += 1
        nb_list[nb_fill[b]] = a
        nb_fill[b] += 1
    if tc.shape[0] < n_pairs:
        tc = np.empty(2 * n_pairs + 1024)
        its = np.empty(2 * n_pairs + 1024, np.int64)
    scal[8] = r_fast
    ints[3] = n_fast
    ints[6] = n_pairs
    return pi, pj, nb_list, tc, its


@kernel(_nrt=False)
def predict_chunks(c_lo, c_hi, F, P, pi, pj, n_pairs, p, vel, lag, t0, t1, tc, its):
    """Step 4 for the candidate pairs of chunks c_lo .. c_hi - 1 (NCHUNK fixed chunks of the pair list): the first
    contact in [t0, t1) of each pair whose straight relative path comes within sigma plus the curvature bounds
    (tc, its as contact_time's; its = EXCLUDED where ruled out without a search). Releases the GIL."""
    ballistic = P[P_BALLISTIC] != 0.0
    periods = P[P_PERIODS:P_PERIODS + 3]
    closed_form = P[P_CLOSED_FORM] != 0.0
    span = t1 - t0
    for c in range(c_lo, c_hi):
        for q in range(c * n_pairs // NCHUNK, (c + 1) * n_pairs // NCHUNK):
            i = pi[q]
            j = pj[q]
            sigma = 0.5 * (F[i, DIAMETER] + F[j, DIAMETER])
            if _excluded(F, p, vel, lag, i, j, periods, span, sigma, ballistic):
                tc[q] = math.inf
                its[q] = EXCLUDED
                continue
            tc[q], its[q] = predict_contact(F, i, j, t0, t1, ballistic, periods[0], periods[1], closed_form)


@kernel()
def block_queue(F, I, pi, pj, tc, its, ht, hd, scal, ints, mv_head, mv_used, counters):
    """After :func:`predict_chunks`: the first contacts (tc, its of the candidate pairs pi, pj) and the particles'
    own events before the block's end in the event queue ht, hd, in pair order (the same queue on any number of
    threads); the replaced balls of the last block leave Workspace.mv_head. Returns the queue (ht, hd), grown if
    need be (the arrays come one by one for the compile time, see :func:`block_grid`)."""
    n = F.shape[0]
    t1 = scal[1]
    n_pairs = ints[6]
    need = 2 * n_pairs + n + 1024
    if ht.shape[0] < need:
        ht = np.empty(need)
        hd = np.empty((need, 5), np.int64)
    hn = np.int64(0)
    for q in range(n_pairs):
        if its[q] == EXCLUDED:
            counters[C_EXCLUDED] += 1
        else:
            hn = _queue_contact(tc[q], its[q], pi[q], pj[q], t1, I, counters, ht, hd, hn)
    for i in range(n):
        t_own = min(F[i, T_EDDY], F[i, T_REFRESH])
        if t_own < t1:
            hn = heap_push(ht, hd, hn, t_own, np.int64(KIND_OWN), i, np.int64(-1), I[i, STAMP], np.int64(0))
    # the replaced balls of the last block leave the cells they were entered in
    for q in range(ints[4]):
        mv_head[mv_used[q]] = -1
    ints[0] = hn
    ints[1] = 0
    ints[2] = 0
    ints[4] = 0
    ints[5] = 0
    return ht, hd


@kernel()
def run_block(F, I, key, P, times, moments, station_y, station_k, uref, r11, collisions, vbuf, mbuf, rbuf, bad,
              lag0, decay, g, fg, cen, reserve, extent, version, ids, fast, mv_head, mv_used, nb_start, ov_head,
              n_ov, pi, pj, nb_list, ov_next, ov_val, mv_next, mv_item, mv_ver, big, ht, hd, scal, ints, counters,
              log_t, log_i, log_j, n_log, k, k_stop, t_end, dt):
    """Step 5 of a block, with the samples that fall in it: pop and apply its events in time order up to
    min(t_end, the block's end); each sample k < k_stop at t_k = k dt is taken when every event before t_k is
    processed (a sample whose time exceeds the stop by round-off only, 3 * 0.1 > 0.3, is taken there). The block can
    be continued later from where it stopped, so where the caller stops does not matter.

    Takes the arrays it uses of the observations (times .. collisions), the sample buffers (vbuf .. decay), the
    Workspace (g .. n_ov) and the Block (pi .. ints), not those NamedTuples: numba compiled it about 1 s longer for
    them (stand-alone kernels: 0.9 s for the Workspace and a Block as arguments, 1.2 s also returning a Block, 0.14 s
    for plain arrays). Returns (the Block's arrays that may have grown: pi, pj, ov_next, ov_val, mv_next, mv_item,
    mv_ver, big, ht, hd; the log arrays, log length, next sample index, time reached, status); status <= -3: particle
    -3 - status met undefined turbulence; status 1: the block ended early, at the time reached, because its balls
    had been replaced more than CUT_FRACTION x N times (its end, scal[1], is then that time).
    """
    ballistic = P[P_BALLISTIC] != 0.0
    periods = P[P_PERIODS:P_PERIODS + 3]
    drag_mode = int(P[P_DRAG_MODE])
    nu = P[P_NU]
    diameter = F[:, DIAMETER]
    t0 = scal[0]
    t1 = scal[1]
    d_max = scal[2]
    r_cell = scal[3]
    w0 = scal[4]
    w1 = scal[5]
    w2 = scal[6]
    r_fast = scal[8]
    hn = ints[0]
    ov_n = ints[1]
    n_slots = ints[2]
    n_fast = ints[3]
    n_used = ints[4]
    n_big = ints[5]
    e_cell = r_cell + 0.5 * d_max     # the largest ball extent the grid's cells are sized for
    cut_after = max(CUT_MIN, int(CUT_FRACTION * F.shape[0]))
    status = 0
    touched = np.empty(2, np.int64)
    t_limit = min(t_end, t1)
    # the statistics pass on this thread (between events, the other threads would wait longer than the pass takes)
    c_lo = np.int64(0)
    c_hi = np.int64(NCHUNK)
    one = np.int64(1)
    no_own_events = np.bool_(False)
    n_lag = r11.shape[1]
    while True:
        t_stop = t_limit
        if k < k_stop:
            t_stop = min(t_stop, k * dt)
        if not (hn > 0 and ht[0] < t_stop):
            # every event before t_stop is processed: take the sample there, or stop
            if k < k_stop and k * dt <= t_stop + 1e-12 * abs(t_stop):
                start_batch(station_k, lag0, k)
                sample_chunks(c_lo, c_hi, F, I, key, P, uref, vbuf, mbuf, rbuf, bad, lag0,
                              decay, n_lag, k, one, dt, no_own_events)
                finish_batch(I, times, moments, station_y, station_k, uref, r11, vbuf,
                             mbuf, rbuf, bad, lag0, k, one, dt)
                collisions[k] = counters[C_COLLISIONS]
                k += 1
                continue
            break
        t = ht[0]
        kind = hd[0, 0]
        a = hd[0, 1]
        b = hd[0, 2]
        sa = hd[0, 3]
        sb = hd[0, 4]
        hn = heap_pop(ht, hd, hn)
        if I[a, STAMP] != sa:
            counters[C_STALE] += 1
            continue
        if kind == KIND_RECHECK:
            if I[b, STAMP] == sb:
                if hn + 1 > ht.shape[0]:
                    ht, hd = heap_grow(ht, hd)
                hn = _predict_into(F, I, P, a, b, t, t1, counters, ht, hd, hn)
            continue
        if kind == KIND_OWN:
            if not own_event(F, I, key, a, t, P):
                status = -3 - a
                break
            counters[C_OWN] += 1
            touched[0] = a
            n_touched = 1
        else:
            if I[b, STAMP] != sb:
                counters[C_STALE] += 1
                continue
            move_to(F, a, t, ballistic)
            move_to(F, b, t, ballistic)
            gn = resolve(F, a, b, P)
            if not gn > 0.0:
                counters[C_SKIPPED] += 1
                continue
            counters[C_COLLISIONS] += 1
            I[a, COLLISIONS] += 1
            I[b, COLLISIONS] += 1
            set_drag(F, a, drag_mode, nu)
            set_drag(F, b, drag_mode, nu)
            if separate_pressed(F, a, b, P[P_CONTACT_DURATION], ballistic, periods[0], periods[1]):
                counters[C_PRESSED] += 1
                set_drag(F, a, drag_mode, nu)
                set_drag(F, b, drag_mode, nu)
            for q in (a, b):
                F[q, T_REFRESH] = next_refresh(F, q, t, P)
                I[q, STAMP] += 1
            if P[P_RECORD] != 0.0:
                log_t, log_i, log_j, n_log = record_collision(log_t, log_i, log_j, n_log, t, a, b)
            touched[0] = a
            touched[1] = b
            n_touched = 2
        # a new trajectory may travel further than the ball the candidates were found with
        for q in range(n_touched):
            i = touched[q]
            need = ball_need(F, cen, i, t, t0, t1, w0, w1, w2, ballistic)
            if need > reserve[i]:
                counters[C_REQUERIES] += 1
                # a new ball for the rest of the block, around the middle of the straight part of the new path (as
                # at the block's start); the old one no longer holds the particle and leaves every grid
                h = t1 - t
                dt0 = t - t0
                v2 = 0.0
                for c in range(3):
                    w = w0 if c == 0 else (w1 if c == 1 else w2)
                    vc = F[i, V0 + c] - w
                    cen[i, c] = F[i, X0 + c] - w * dt0 + 0.5 * h * vc
                    v2 += vc * vc
                reserve[i] = 1.02 * (0.5 * h * math.sqrt(v2) + _path_lag(F, i, h, ballistic)) + 1e-12 * F[i, DIAMETER]
                extent[i] = reserve[i] + 0.5 * F[i, DIAMETER]
                version[i] += 1
                if extent[i] <= e_cell:
                    # in the cells of the main grid, as a linked list entry
                    if n_slots == mv_next.shape[0]:
                        mv_next = extended(mv_next, n_slots, 2 * n_slots + 256)
                        mv_item = extended(mv_item, n_slots, 2 * n_slots + 256)
                        mv_ver = extended(mv_ver, n_slots, 2 * n_slots + 256)
                    cell = cell_index(cen[i, 0], cen[i, 1], cen[i, 2], g.ncell, g.inv, g.lo, periods)
                    if mv_head[cell] < 0:
                        mv_used[n_used] = cell
                        n_used += 1
                    mv_next[n_slots] = mv_head[cell]
                    mv_item[n_slots] = i
                    mv_ver[n_slots] = version[i]
                    mv_head[cell] = n_slots
                    n_slots += 1
                else:
                    # too large for the cells: a short list that every search checks
                    if 2 * n_big + 2 > big.shape[0]:
                        big = extended(big, 2 * n_big, 4 * n_big + 256)
                    big[2 * n_big] = i
                    big[2 * n_big + 1] = version[i]
                    n_big += 1
                # partners: unchanged balls of the grid's size (main grid), unchanged fast ones (their own grid),
                # replaced ones (their lists); at most N - 1 in all, and pi, pj hold N
                reach = d_max + reserve[i] + r_cell
                m = np.int64(0)
                pi, pj, m = scan_far_into(diameter, cen, reserve, r_cell, periods, g.ncell, g.inv, g.lo,
                                          g.cell_xyz, g.cell_start, g.cell_items, ids, version, i, reach,
                                          np.bool_(False), pi, pj, m)
                if n_fast > 0:
                    pi, pj, m = scan_far_into(diameter, cen, reserve, math.inf, periods, fg.ncell, fg.inv,
                                              fg.lo, fg.cell_xyz, fg.cell_start, fg.cell_items, fast, version,
                                              i, d_max + reserve[i] + r_fast, np.bool_(False), pi, pj, m)
                m = scan_linked(diameter, cen, reserve, periods, g.ncell, g.inv, g.lo, mv_head, mv_next, mv_item,
                                mv_ver, version, i, reach, pi, pj, m)
                for q2 in range(n_big):
                    j = big[2 * q2]
                    if j == i or big[2 * q2 + 1] != version[j]:
                        continue
                    cut = 0.5 * (F[i, DIAMETER] + F[j, DIAMETER]) + reserve[i] + reserve[j]
                    d2 = 0.0
                    for c in range(3):
                        d = minimum_image(cen[j, c] - cen[i, c], periods[c])
                        d2 += d * d
                    if d2 <= cut * cut:
                        pi[m] = i
                        pj[m] = j
                        m += 1
                for q2 in range(m):
                    j = pj[q2]
                    if not _neighbours_contain(nb_start, nb_list, ov_head, ov_next, ov_val, i, j):
                        ov_next, ov_val, ov_n = _ov_add(ov_head, ov_next, ov_val, ov_n, i, j)
                        ov_next, ov_val, ov_n = _ov_add(ov_head, ov_next, ov_val, ov_n, j, i)
                        n_ov[i] += 1
                        n_ov[j] += 1
        for q in range(n_touched):
            i = touched[q]
            other = touched[0] if q == 1 else -1
            # capacity for every partner of i plus its own event
            need_cap = hn + (nb_start[i + 1] - nb_start[i]) + n_ov[i] + 1
            while need_cap > ht.shape[0]:
                ht, hd = heap_grow(ht, hd)
            # the candidates from the block's start (CSR), then those found since (linked list): one call site
            r = nb_start[i]
            r_end = nb_start[i + 1]
            ov = ov_head[i]
            while True:
                if r < r_end:
                    j = nb_list[r]
                    r += 1
                elif ov >= 0:
                    j = ov_val[ov]
                    ov = ov_next[ov]
                else:
                    break
                if j != other:
                    hn = _predict_into(F, I, P, i, j, t, t1, counters, ht, hd, hn)
            t_own = min(F[i, T_EDDY], F[i, T_REFRESH])
            if t_own < t1:
                hn = heap_push(ht, hd, hn, t_own, np.int64(KIND_OWN), i, np.int64(-1), I[i, STAMP], np.int64(0))
        if n_slots + n_big > cut_after:
            # so many balls replaced that most paths have changed (a whole puff entering new eddies at once): the
            # block ends here, and the next one is built for the new paths (its queue is predicted afresh from
            # the state at t, so ending a block anywhere loses nothing)
            scal[1] = t
            t_limit = t
            status = 1
            counters[C_CUT] += 1
            break
    scal[8] = r_fast
    ints[0] = hn
    ints[1] = ov_n
    ints[2] = n_slots
    ints[4] = n_used
    ints[5] = n_big
    return (pi, pj, ov_next, ov_val, mv_next, mv_item, mv_ver, big, ht, hd, log_t, log_i, log_j, n_log, k, t_limit,
            status)


# a block ends early once its balls were replaced more than CUT_FRACTION x N times (a particle may count more than
# once; at least CUT_MIN): the grown balls would find ever more partners for the rest of the block (coherent eddies,
# where a whole puff changes eddy within a block: the first 50 ms of a coherent hollow-glass puff took 164 s
# without it, 8.6 s with it)
CUT_FRACTION = 0.25
CUT_MIN = 32

# below these sizes the hand-off to other threads costs more than it saves (about 35 us a hand-off here)
PARALLEL_PARTICLES = 8_000
PARALLEL_PAIRS = 20_000

# block length control: lengthen while the blocks find few candidate pairs per particle, shorten when many
PAIRS_LOW = 0.3
PAIRS_HIGH = 0.8
# a block that finds more than PAIRS_REBUILD candidate pairs a particle is built again at half the length (down to
# MIN_SPAN): after a long calm block the next may meet a puff spread over cells of different velocities, and its
# events would each re-predict dozens of partners (that hollow-glass puff: 186 s without it). A lower threshold
# (2) is faster there still (5.1 s) but also rebuilds blocks of independent-eddy scenes, whose runs then differ
# from those without it at round-off; at 4 they are bit for bit the same.
PAIRS_REBUILD = 4.0
MIN_SPAN = 1e-6


class Collider:
    """The Python side of the collision engine: counters, the collision log, the block loop."""

    def __init__(self, sim):
        # only what it needs of the simulation, not the simulation itself: a reference back to it would make a cycle
        # (sim._collider -> collider -> sim), freed only by the cyclic garbage collector's rare full collections,
        # so that a process building simulation after simulation (the app) kept the arrays of old ones for minutes
        n = sim.n_particles
        self.block_cap = float(sim.params.collision_block)   # s, Params.collision_block
        self.workspace = new_workspace(n)
        self.block = new_block()
        self.block_in_progress = False
        self.control = np.array([min(5e-4, sim.params.collision_block)])   # s, the next block's length
        self.frame = None     # the velocity of the frame the next block's balls move with (m/s, 3 floats)
        self.counters = np.zeros(N_COUNTERS, np.int64)
        self.log_t, self.log_i, self.log_j, self.n_log = new_log()
        self.ahead = None       # the event loop compiling in a child process (begin)

    def begin(self, state, phys, obs, sbuf, dt):
        """Before any kernel of the run compiles: on a process's first start, have a child process compile the event
        loop (:func:`run_block`) for this run's argument types while this process compiles the rest
        (engine/ahead.py: begin_run). The arrays' types do not change with their sizes, so these arguments type the
        loop as its first call will."""
        self.ahead = ahead.begin_run("engine.collisions", "run_block",
                                     self.event_loop_args(state, phys, obs, sbuf, 0, 1, 0.0, dt))

    def event_loop_args(self, state, phys, obs, sbuf, k, k_stop, t_end, dt):
        """The arguments of :func:`run_block` for the block in progress (one place for the call and for the
        signature compiled ahead)."""
        ws = self.workspace
        blk = self.block
        return (state.F, state.I, state.key, phys, obs.times, obs.moments, obs.station_y, obs.station_k, obs.uref,
                obs.r11, obs.collisions, sbuf.vbuf, sbuf.mbuf, sbuf.rbuf, sbuf.bad, sbuf.lag0, sbuf.decay, ws.grid,
                ws.fast_grid, ws.cen, ws.reserve, ws.extent, ws.version, ws.ids, ws.fast, ws.mv_head, ws.mv_used,
                ws.nb_start, ws.ov_head, ws.n_ov, blk.pi, blk.pj, blk.nb_list, blk.ov_next, blk.ov_val, blk.mv_next,
                blk.mv_item, blk.mv_ver, blk.big, blk.ht, blk.hd, blk.scal, blk.ints, self.counters, self.log_t,
                self.log_i, self.log_j, self.n_log, k, k_stop, t_end, dt)

    def run(self, state, phys, obs, sbuf, k, k_stop, t, t_end, dt):
        """Advance from t to t_end, taking samples k < k_stop at k dt. Returns (next sample index, bad particle or -1).

        Blocks follow one another from t = 0 with lengths that depend on the simulation alone; a block cut by t_end
        is continued by the next call, so the result does not depend on how often the caller stops. The next block's
        length adapts to the work: longer while blocks find fewer than PAIRS_LOW candidate pairs per particle,
        shorter above PAIRS_HIGH, never above Params.collision_block.
        """
        n = state.F.shape[0]
        cap = self.block_cap
        while True:
            if self.block_in_progress:
                blk = self.block
                if self.ahead is not None:
                    self.ahead.wait()    # the event loop compiled in a child process (a first start: engine/ahead.py)
                    self.ahead = None
                (pi, pj, ov_next, ov_val, mv_next, mv_item, mv_ver, big, ht, hd, self.log_t, self.log_i, self.log_j,
                 self.n_log, k, t, status) = run_block(*self.event_loop_args(state, phys, obs, sbuf, k, k_stop,
                                                                             t_end, dt))
                self.block = blk._replace(pi=pi, pj=pj, ov_next=ov_next, ov_val=ov_val, mv_next=mv_next,
                                          mv_item=mv_item, mv_ver=mv_ver, big=big, ht=ht, hd=hd)
                if status < 0:
                    return k, -3 - status
                if status == 1:
                    self.frame = None    # the next block's balls move with the puff's velocity now
                if t >= self.block.scal[1]:
                    self.block_in_progress = False
                    t = float(self.block.scal[1])
            k = take_samples(state, phys, obs, sbuf, k, k_stop, t, dt, self.counters[C_COLLISIONS])
            if not t < t_end:
                return k, -1
            if self.block_in_progress:
                continue
            span = min(float(self.control[0]), cap)
            while True:
                pairs_before = self.counters[C_PAIRS]
                if self._build(state, phys, t, span):
                    break
                span *= 0.5   # too long for the periodic box (the balls must stay well below a period), or too dense
            per_particle = (self.counters[C_PAIRS] - pairs_before) / n
            if per_particle < PAIRS_LOW:
                self.control[0] = min(span * 1.25, cap)
            elif per_particle > PAIRS_HIGH:
                self.control[0] = span * 0.8
            else:
                self.control[0] = span
            self.block_in_progress = True

    def _build(self, state, phys, t, span):
        """Steps 1-4 of a block [t, t + span), the work split over threads where the puff is large enough to repay
        the hand-offs (the chunks are fixed, so the block is the same either way). False: too long for the box, or
        more than PAIRS_REBUILD candidate pairs a particle (build a shorter one)."""
        F, I = state.F, state.I
        ws = self.workspace
        n = F.shape[0]
        if self.frame is None:
            self.frame = mean_velocity(F, phys, t)
        w0, w1, w2 = self.frame
        threaded = n >= PARALLEL_PARTICLES
        run_chunks(paths_and_balls, NCHUNK, F, phys, t, span, w0, w1, w2, ws.p, ws.vel, ws.lag, ws.cen, ws.reserve,
                   ws.extent, ws.sums, threaded=threaded)
        blk = self.block
        ok, sw_i, sw_j = block_grid(F, phys, ws.grid, ws.cen, ws.extent, ws.sums, ws.row_lo, ws.sw_off, ws.sw_cap,
                                    blk.sw_i, blk.sw_j, blk.scal, t, t + span, w0, w1, w2, self.counters)
        if not ok:
            return False
        blk = blk._replace(sw_i=sw_i, sw_j=sw_j)
        # the frame of the next block's balls: this block's mean velocity
        self.frame = tuple(float(x) for x in ws.sums[:, :3].sum(axis=0) / n)
        g = ws.grid
        run_chunks(sweep_chunks, SWEEP_CHUNKS, g.sp, g.sr, g.cell_start, g.cell_items, g.ncell, g.per, g.one,
                   g.periods, ws.row_lo, ws.sw_off, ws.sw_cap, blk.sw_i, blk.sw_j, ws.sw_count, threaded=threaded)
        pi, pj, nb_list, tc, its = block_pairs(
            F, phys, g, ws.fast_grid, ws.sw_count, ws.sw_cap, ws.sw_off, ws.row_lo, blk.sw_i, blk.sw_j, ws.version,
            ws.reserve, ws.fast, ws.cen, ws.extent, ws.ids, ws.nb_start, ws.nb_fill, ws.ov_head, ws.n_ov, blk.pi,
            blk.pj, blk.nb_list, blk.tc, blk.its, blk.scal, blk.ints, self.counters)
        blk = blk._replace(pi=pi, pj=pj, nb_list=nb_list, tc=tc, its=its)
        if blk.ints[6] > PAIRS_REBUILD * n and span > MIN_SPAN:
            # far too many candidates for one block: undo its counts, build a shorter one
            self.counters[C_BLOCKS] -= 1
            self.counters[C_PAIRS] -= blk.ints[6]
            self.counters[C_REBUILT] += 1
            self.block = blk
            return False
        run_chunks(predict_chunks, NCHUNK, F, phys, blk.pi, blk.pj, blk.ints[6], ws.p, ws.vel, ws.lag, t, t + span,
                   blk.tc, blk.its, threaded=blk.ints[6] >= PARALLEL_PAIRS)
        ht, hd = block_queue(F, I, blk.pi, blk.pj, blk.tc, blk.its, blk.ht, blk.hd, blk.scal, blk.ints, ws.mv_head,
                             ws.mv_used, self.counters)
        self.block = blk._replace(ht=ht, hd=hd)
        return True

    def log(self):
        return log_array(self.log_t, self.log_i, self.log_j, self.n_log)

    def counter_dict(self):
        return {name: int(v) for name, v in zip(COUNTER_NAMES, self.counters)}
