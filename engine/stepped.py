"""Stepped collision detection: the paper's method (its section 3), an option beside the exact engine.

Params.collision_detection = "stepped". Time is cut into fixed steps of Params.collision_step. At the start t_n of
each step:

1. every particle's position and velocity at t_n come from its exact trajectory (the motion stays exact: only the
   detection is stepped);
2. each particle's neighbours come from a cell list refreshed every step, by the rule Params.collision_neighbours:
   its k nearest ("k6": k = 6), or every particle within a radius ("r1.1": 1.1 times the largest diameter; "reach":
   sigma + (|u_i - w| + |u_j - w|) dt, with w the puff's mean velocity, so that every pair that could meet on
   straight lines within the step is a neighbour, and no more: a bound from the fastest particle for every pair would
   make a step of a few ms hold millions of pairs);
3. for every neighbour pair, the contact time within the step on straight lines with the velocities at the step
   start (the paper's eq. 3, c = x0 + u_p t): the smaller root of |Dx + Du h| = sigma while approaching;
4. pairs that overlap at t_n are contacts a step missed: counted ("missed_overlaps", and the deepest overlap relative
   to sigma), never resolved silently; one that is approaching collides at t_n and is counted as a collision too.
   Overlaps are seen at step starts only: a pair that a rule leaves out (k nearest, a short radius), passes through
   within one step and has separated by the next start is missed without a count ("reach" leaves none out).

Then the events of the step, the detected contacts and the particles' own events (eddy changes, drag refreshes), are
processed in time order from one queue: the earliest detected contact is resolved first (both particles moved to
it on their exact trajectories, the impulse along their actual line of centres; a pair found receding there is
skipped and counted), and the two particles' pairs are predicted again for the rest of the step, on straight lines
from the collision with their new velocities (their neighbours keep the straight lines of the step start). A
particle's own event (an eddy change, a drag refresh) leaves its detection line as it is, so its predicted contacts
stay valid: they are versioned by a stamp that only collisions bump.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .calendar import heap_grow, heap_pop, heap_push
from .collision_log import log_array, new_log, record_collision
from .contact import resolve, separate_pressed
from .events import next_refresh, own_event
from .jit import kernel
from .layout import (A, COLLISIONS, DIAMETER, P_BALLISTIC, P_CONTACT_DURATION, P_DRAG_MODE, P_NU, P_PERIODS,
                     P_RECORD, STAMP, T0, T_EDDY, T_REFRESH, TAU, V0, X0)
from .motion import move_to, path_weights, set_drag
from .neighbours import k_nearest, minimum_image, new_grid_nb, pairs_in_grid
from .params import parse_neighbour_rule
from .sampling import finish_batch, sample_chunks, start_batch
from .stats import NCHUNK

# counters
(S_COLLISIONS, S_OWN, S_PREDICTIONS, S_STEPS, S_PAIRS, S_MISSED, S_SKIPPED, S_PRESSED, S_STALE) = range(9)
N_STEP_COUNTERS = 9
STEP_COUNTER_NAMES = ("collisions", "own_events", "predictions", "steps", "candidate_pairs", "missed_overlaps",
                      "non_approaching_contacts", "pressed_separations", "lapsed_events")

KIND_COLLISION = 0
KIND_OWN = 1

OVERLAP_TOLERANCE = 1e-9   # of sigma: closer than this counts as touching, not as an overlap a step missed


@kernel(_nrt=False)
def _straight_contact(xb, ub, tb, i, j, t, t_end, sigma, periods):
    """First time in [t, t_end) at which the straight lines x_b + u_b (s - t_b) of i and j come within sigma while
    approaching; inf if none (the quadratic root, in the stable form)."""
    dx2 = 0.0
    dxdu = 0.0
    du2 = 0.0
    for c in range(3):
        d = (xb[j, c] + ub[j, c] * (t - tb[j])) - (xb[i, c] + ub[i, c] * (t - tb[i]))
        d = minimum_image(d, periods[c])
        du = ub[j, c] - ub[i, c]
        dx2 += d * d
        dxdu += d * du
        du2 += du * du
    if not dxdu < 0.0:
        return math.inf
    f = dx2 - sigma * sigma
    if f <= 0.0:
        return t
    disc = dxdu * dxdu - du2 * f
    if disc < 0.0:
        return math.inf
    h = f / (math.sqrt(disc) - dxdu)
    if not t + h < t_end:
        return math.inf
    return t + h


@kernel()
def step_pairs(F, P, t, dt, kind, value, xb, ub, tb, counters):
    """Steps 1, 2 and 4 of a step starting at t: the detection lines (xb, ub at tb = t) of every particle, the
    neighbour pairs by the rule (kind "k": value nearest; "r": within value d_max; "reach": sigma + (s_i + s_j) dt,
    s the speed relative to the puff's mean), and
    the overlaps a step missed. Returns (pi, pj, n_pairs, deepest overlap / sigma)."""
    n = F.shape[0]
    periods = P[P_PERIODS:P_PERIODS + 3]
    ballistic = P[P_BALLISTIC] != 0.0
    w = np.zeros(3)
    d_max = 0.0
    for i in range(n):
        wa, wb, wc, wd = path_weights(t - F[i, T0], F[i, TAU], ballistic)
        for c in range(3):
            a = F[i, A + c]
            v0 = F[i, V0 + c]
            xb[i, c] = F[i, X0 + c] + wa * a + wb * v0
            ub[i, c] = wc * a + wd * v0
            w[c] += ub[i, c]
        tb[i] = t
        d_max = max(d_max, F[i, DIAMETER])
    for c in range(3):
        w[c] /= n
    if kind == 1:
        # the k nearest of each particle, made symmetric (a pair checked once)
        k = int(value)
        nbr, _ = k_nearest(xb, min(k, n - 1), periods, 2.0 * d_max)
        m = 0
        pi = np.empty(n * k, np.int64)
        pj = np.empty(n * k, np.int64)
        for i in range(n):
            for q in range(nbr.shape[1]):
                j = nbr[i, q]
                if j < 0:
                    continue
                # keep (i, j) once: from the smaller index, or from j if i is not among j's nearest
                if i < j:
                    pi[m] = i
                    pj[m] = j
                    m += 1
                else:
                    mutual = False
                    for r in range(nbr.shape[1]):
                        if nbr[j, r] == i:
                            mutual = True
                    if not mutual:
                        pi[m] = j
                        pj[m] = i
                        m += 1
    elif kind == 2:
        pi, pj = pairs_in_grid(new_grid_nb(n), xb, np.full(n, 0.5 * value * d_max), periods)
        m = pi.shape[0]
    else:
        # reach: i and j can meet on their straight lines within the step only if |x_j - x_i| <= r_i + r_j +
        # (|u_i - w| + |u_j - w|) dt, whatever the reference velocity w (the puff's mean velocity here): each particle
        # reaches its own radius plus its own speed relative to the puff times the step (the 1e-9 keeps a pair that
        # meets at the step's very end)
        ext = np.empty(n)
        for i in range(n):
            v2 = 0.0
            for c in range(3):
                v2 += (ub[i, c] - w[c]) ** 2
            ext[i] = 0.5 * F[i, DIAMETER] * (1.0 + 1e-9) + math.sqrt(v2) * dt
        pi, pj = pairs_in_grid(new_grid_nb(n), xb, ext, periods)
        m = pi.shape[0]
    counters[S_PAIRS] += m
    # overlaps at the step start: contacts that an earlier step missed (every pair within sigma, whatever the rule;
    # a radius rule's pairs hold them all, as its radius is at least the largest diameter)
    deepest = 0.0
    if kind == 1:
        oi, oj = pairs_in_grid(new_grid_nb(n), xb, 0.5 * F[:, DIAMETER], periods)
    else:
        oi = pi[:m]
        oj = pj[:m]
    for q in range(oi.shape[0]):
        i = oi[q]
        j = oj[q]
        sigma = 0.5 * (F[i, DIAMETER] + F[j, DIAMETER])
        d2 = 0.0
        for c in range(3):
            d = minimum_image(xb[j, c] - xb[i, c], periods[c])
            d2 += d * d
        depth = (sigma - math.sqrt(d2)) / sigma
        if depth > OVERLAP_TOLERANCE:
            counters[S_MISSED] += 1
            deepest = max(deepest, depth)
    return pi, pj, m, deepest


class StepQueue(NamedTuple):
    """The event queue of a step and the neighbour lists it re-predicts from."""
    ht: np.ndarray
    hd: np.ndarray
    nb_start: np.ndarray     # (N + 1,) neighbour lists (CSR)
    nb_list: np.ndarray
    ints: np.ndarray         # queue size


@kernel()
def step_queue(F, I, P, pi, pj, m, xb, ub, tb, cstamp, t, t_end, q_old, counters):
    """Step 3: the detected contacts of the neighbour pairs and the particles' own events before t_end, queued; the
    neighbour lists for re-prediction. Returns the StepQueue."""
    n = F.shape[0]
    periods = P[P_PERIODS:P_PERIODS + 3]
    nb_start = q_old.nb_start
    for i in range(n + 1):
        nb_start[i] = 0
    for q in range(m):
        nb_start[pi[q] + 1] += 1
        nb_start[pj[q] + 1] += 1
    for i in range(n):
        nb_start[i + 1] += nb_start[i]
    nb_list = q_old.nb_list
    if nb_list.shape[0] < 2 * m:
        nb_list = np.empty(2 * m + 1024, np.int64)
    fill = nb_start[:-1].copy()
    for q in range(m):
        a = pi[q]
        b = pj[q]
        nb_list[fill[a]] = b
        fill[a] += 1
        nb_list[fill[b]] = a
        fill[b] += 1
    ht = q_old.ht
    hd = q_old.hd
    if ht.shape[0] < m + n + 1024:
        ht = np.empty(2 * (m + n) + 1024)
        hd = np.empty((ht.shape[0], 5), np.int64)
    hn = np.int64(0)
    for q in range(m):
        i = pi[q]
        j = pj[q]
        sigma = 0.5 * (F[i, DIAMETER] + F[j, DIAMETER])
        tc = _straight_contact(xb, ub, tb, i, j, t, t_end, sigma, periods)
        counters[S_PREDICTIONS] += 1
        if tc < t_end:
            hn = heap_push(ht, hd, hn, tc, np.int64(KIND_COLLISION), i, j, cstamp[i], cstamp[j])
    for i in range(n):
        t_own = min(F[i, T_EDDY], F[i, T_REFRESH])
        if t_own < t_end:
            hn = heap_push(ht, hd, hn, t_own, np.int64(KIND_OWN), i, np.int64(-1), I[i, STAMP], np.int64(0))
    ints = q_old.ints
    ints[0] = hn
    return StepQueue(ht, hd, nb_start, nb_list, ints)


@kernel()
def run_step(F, I, key, P, obs, sbuf, sq, xb, ub, tb, cstamp, counters, log_t, log_i, log_j, n_log, k, k_stop,
             t_stop_step, t_end, dt):
    """The events of the step up to min(t_end, the step's end) in time order, with the samples that fall in it (as
    the exact engine's run_block). Returns (StepQueue, log arrays, log length, next sample, time reached, status)."""
    ht = sq.ht
    hd = sq.hd
    hn = sq.ints[0]
    ballistic = P[P_BALLISTIC] != 0.0
    periods = P[P_PERIODS:P_PERIODS + 3]
    drag_mode = int(P[P_DRAG_MODE])
    nu = P[P_NU]
    status = 0
    t_limit = min(t_end, t_stop_step)
    n_lag = obs.r11.shape[1]
    c_lo = np.int64(0)
    c_hi = np.int64(NCHUNK)
    one = np.int64(1)
    no_own_events = np.bool_(False)
    while True:
        t_stop = t_limit
        if k < k_stop:
            t_stop = min(t_stop, k * dt)
        if not (hn > 0 and ht[0] < t_stop):
            if k < k_stop and k * dt <= t_stop + 1e-12 * abs(t_stop):
                start_batch(obs.station_k, sbuf.lag0, k)
                sample_chunks(c_lo, c_hi, F, I, key, P, obs.uref, sbuf.vbuf, sbuf.mbuf, sbuf.rbuf, sbuf.bad, sbuf.lag0,
                              sbuf.decay, n_lag, k, one, dt, no_own_events)
                finish_batch(I, obs.times, obs.moments, obs.station_y, obs.station_k, obs.uref, obs.r11, sbuf.vbuf,
                             sbuf.mbuf, sbuf.rbuf, sbuf.bad, sbuf.lag0, k, one, dt)
                obs.collisions[k] = counters[S_COLLISIONS]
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
        if kind == KIND_OWN:
            lapsed = I[a, STAMP] != sa
        else:
            lapsed = cstamp[a] != sa or cstamp[b] != sb
        if lapsed:
            counters[S_STALE] += 1
            continue
        if kind == KIND_OWN:
            if not own_event(F, I, key, a, t, P):
                status = -3 - a
                break
            counters[S_OWN] += 1
            # the detection line is the step start's: an eddy change does not move it
            t_own = min(F[a, T_EDDY], F[a, T_REFRESH])
            if t_own < t_stop_step:
                if hn + 1 > ht.shape[0]:
                    ht, hd = heap_grow(ht, hd)
                hn = heap_push(ht, hd, hn, t_own, np.int64(KIND_OWN), a, np.int64(-1), I[a, STAMP], np.int64(0))
            continue
        move_to(F, a, t, ballistic)
        move_to(F, b, t, ballistic)
        gn = resolve(F, a, b, P)
        if not gn > 0.0:
            counters[S_SKIPPED] += 1
            continue
        counters[S_COLLISIONS] += 1
        I[a, COLLISIONS] += 1
        I[b, COLLISIONS] += 1
        set_drag(F, a, drag_mode, nu)
        set_drag(F, b, drag_mode, nu)
        if separate_pressed(F, a, b, P[P_CONTACT_DURATION], ballistic, periods[0], periods[1]):
            counters[S_PRESSED] += 1
            set_drag(F, a, drag_mode, nu)
            set_drag(F, b, drag_mode, nu)
        for q in (a, b):
            F[q, T_REFRESH] = next_refresh(F, q, t, P)
            I[q, STAMP] += 1
            cstamp[q] += 1
            # the new detection line: from the collision, with the new velocity
            for c in range(3):
                xb[q, c] = F[q, X0 + c]
                ub[q, c] = F[q, V0 + c]
            tb[q] = t
        if P[P_RECORD] != 0.0:
            log_t, log_i, log_j, n_log = record_collision(log_t, log_i, log_j, n_log, t, a, b)
        # the two particles against their neighbours for the rest of the step, and their own next events
        for q in (a, b):
            other = b if q == a else a
            need = hn + (sq.nb_start[q + 1] - sq.nb_start[q]) + 1
            while need > ht.shape[0]:
                ht, hd = heap_grow(ht, hd)
            for r in range(sq.nb_start[q], sq.nb_start[q + 1]):
                j = sq.nb_list[r]
                if j == other:
                    continue
                sigma = 0.5 * (F[q, DIAMETER] + F[j, DIAMETER])
                tc = _straight_contact(xb, ub, tb, q, j, t, t_stop_step, sigma, periods)
                counters[S_PREDICTIONS] += 1
                if tc < t_stop_step:
                    hn = heap_push(ht, hd, hn, tc, np.int64(KIND_COLLISION), q, j, cstamp[q], cstamp[j])
            t_own = min(F[q, T_EDDY], F[q, T_REFRESH])
            if t_own < t_stop_step:
                hn = heap_push(ht, hd, hn, t_own, np.int64(KIND_OWN), q, np.int64(-1), I[q, STAMP], np.int64(0))
    ints = sq.ints
    ints[0] = hn
    return StepQueue(ht, hd, sq.nb_start, sq.nb_list, ints), log_t, log_i, log_j, n_log, k, t_limit, status


class SteppedCollider:
    """The Python side of stepped detection (same interface as engine.collisions.Collider)."""

    def __init__(self, sim):
        # no reference back to the simulation (see engine.collisions.Collider: it would make a reference cycle)
        n = sim.n_particles
        p = sim.params
        self.step = float(p.collision_step)
        kind, value = parse_neighbour_rule(p.collision_neighbours)
        self.rule = ({"k": 1, "r": 2, "reach": 3}[kind], value)
        self.xb = np.zeros((n, 3))
        self.ub = np.zeros((n, 3))
        self.tb = np.zeros(n)
        self.cstamp = np.zeros(n, np.int64)   # detection-line version: bumps at collisions only
        self.queue = StepQueue(np.zeros(1024), np.zeros((1024, 5), np.int64), np.zeros(n + 1, np.int64),
                               np.zeros(1024, np.int64), np.zeros(1, np.int64))
        self.step_end = 0.0      # the end of the step in progress (no step yet: 0)
        self.in_step = False
        self.n_steps = 0
        self.deepest_overlap = 0.0
        self.counters = np.zeros(N_STEP_COUNTERS, np.int64)
        self.log_t, self.log_i, self.log_j, self.n_log = new_log()

    def run(self, state, phys, obs, sbuf, k, k_stop, t, t_end, dt):
        """Advance from t to t_end, taking samples k < k_stop at k dt; steps at n * collision_step. Returns (next
        sample index, bad particle or -1)."""
        from .sampling import finish_args, sample_args
        F, I, key = state.F, state.I, state.key
        while True:
            if self.in_step:
                (self.queue, self.log_t, self.log_i, self.log_j, self.n_log, k, t,
                 status) = run_step(F, I, key, phys, obs, sbuf, self.queue, self.xb, self.ub, self.tb, self.cstamp,
                                    self.counters, self.log_t, self.log_i, self.log_j, self.n_log, k, k_stop,
                                    self.step_end, t_end, dt)
                if status < 0:
                    return k, -3 - status
                if t >= self.step_end:
                    self.in_step = False
                    t = self.step_end
            if k < k_stop and k * dt <= t + 1e-12 * abs(t):
                while k < k_stop and k * dt <= t + 1e-12 * abs(t):
                    start_batch(obs.station_k, sbuf.lag0, k)
                    sample_chunks(0, NCHUNK, *sample_args(state, phys, obs, sbuf), k, 1, dt, False)
                    finish_batch(*finish_args(state, obs, sbuf), k, 1, dt)
                    obs.collisions[k] = self.counters[S_COLLISIONS]
                    k += 1
            if not t < t_end:
                return k, -1
            if self.in_step:
                continue
            # the next step: from n dt_c to (n + 1) dt_c (the steps' grid does not depend on the caller)
            t0 = self.n_steps * self.step
            t1 = (self.n_steps + 1) * self.step
            self.n_steps += 1
            self.counters[S_STEPS] += 1
            pi, pj, m, deepest = step_pairs(F, phys, t0, self.step, self.rule[0], self.rule[1], self.xb, self.ub,
                                            self.tb, self.counters)
            self.deepest_overlap = max(self.deepest_overlap, float(deepest))
            self.queue = step_queue(F, I, phys, pi, pj, m, self.xb, self.ub, self.tb, self.cstamp, t0, t1,
                                    self.queue, self.counters)
            self.step_end = t1
            self.in_step = True

    def log(self):
        return log_array(self.log_t, self.log_i, self.log_j, self.n_log)

    def counter_dict(self):
        out = {name: int(v) for name, v in zip(STEP_COUNTER_NAMES, self.counters)}
        out["deepest_overlap"] = self.deepest_overlap
        return out
