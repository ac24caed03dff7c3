"""Kernels shared by both drivers: particle-own events and the statistics pass at a sample time."""

import math

import numba as nb
import numpy as np

from .eddies import new_eddy
from .motion import move_to, set_drag, trajectory_point
from .stats import (NCHUNK, NQ, Q_DX, Q_DY, Q_DY2, Q_DZ, Q_N, Q_U2, Q_UX, Q_UY, Q_UY2, Q_UZ, Q_X2, Q_Y,
                    Q_Y2)


@nb.njit(cache=True, _nrt=False)
def own_event(state, i, t, phys):
    """Particle ``i``'s next own event at time ``t``: an eddy change, or a drag-factor refresh."""
    move_to(state, i, t, phys.ballistic)
    if state.t_eddy[i] <= state.t_refresh[i]:
        ok = new_eddy(state, i, t, phys)
    else:
        set_drag(state, i, phys.drag_mode, phys.nu)
        ok = True
    state.t_refresh[i] = t + phys.refresh
    state.stamp[i] += 1
    return ok


@nb.njit(cache=True)
def own_events_before(state, i, t, phys):
    """Process particle ``i``'s own events strictly before ``t``. False if the turbulence became undefined."""
    while True:
        tn = min(state.t_eddy[i], state.t_refresh[i])
        if not tn < t:
            return True
        if not own_event(state, i, tn, phys):
            return False


@nb.njit(cache=True)
def start_particles(state, phys):
    """First eddy (or mean-flow drag) for every particle at its clock t0. Returns the first bad index or -1."""
    for i in range(state.t0.shape[0]):
        state.t_refresh[i] = state.t0[i] + phys.refresh
        if not new_eddy(state, i, state.t0[i], phys):
            return i
    return -1


@nb.njit(parallel=True, cache=True)
def advance_all(state, phys, t):
    """Own events of every particle strictly before ``t`` (independent particles). Returns a bad index or -1."""
    n = state.t0.shape[0]
    bad = np.full(NCHUNK, -1, np.int64)
    for c in nb.prange(NCHUNK):
        for i in range(c * n // NCHUNK, (c + 1) * n // NCHUNK):
            if not own_events_before(state, i, t, phys):
                bad[c] = i
                break
    return bad.max()


@nb.njit(parallel=True, cache=True)
def sample_pass(state, phys, obs, k, t):
    """The sample pass below on every numba thread."""
    _sample_pass(state, phys, obs, k, t)


@nb.njit(cache=True)
def sample_pass_serial(state, phys, obs, k, t):
    """The same on the calling thread: for small puffs, where waking the other threads costs more than it saves."""
    _sample_pass(state, phys, obs, k, t)


@nb.njit(cache=True, inline="always")
def _sample_pass(state, phys, obs, k, t):
    """Sample ``k`` at time ``t`` of particles whose events before t are all processed (the collision driver):
    moments per species and R11 sums of the stations already started; then stations whose height the puff's mean
    has reached start.
    """
    n = state.t0.shape[0]
    n_species = obs.moments.shape[1]
    n_st = obs.station_k.shape[0]
    n_lag = obs.r11.shape[1]
    buf = np.zeros((NCHUNK, n_species, NQ))
    rbuf = np.zeros((NCHUNK, n_st, n_species))
    lags = np.full(n_st, -1, np.int64)
    uref = obs.uref
    for st in range(n_st):
        if obs.station_k[st] >= 0 and k - obs.station_k[st] < n_lag:
            lags[st] = k - obs.station_k[st]
    t0 = state.t0
    x0 = state.x0
    v0 = state.v0
    a = state.a
    tau = state.tau
    species = state.species
    x_release = state.x_release
    ballistic = phys.ballistic
    oy = phys.origin_y
    any_lag = False
    for st in range(n_st):
        any_lag = any_lag or lags[st] >= 0
    for c in nb.prange(NCHUNK):
        mom = buf[c]
        for i in range(c * n // NCHUNK, (c + 1) * n // NCHUNK):
            # the trajectory at t (engine/motion.py), written out here: this loop runs N times per sample and a
            # call per particle would cost more than the arithmetic
            s = t - t0[i]
            if ballistic:
                vx = v0[i, 0] + a[i, 0] * s
                vy = v0[i, 1] + a[i, 1] * s
                vz = v0[i, 2] + a[i, 2] * s
                x = x0[i, 0] + v0[i, 0] * s + 0.5 * a[i, 0] * s * s
                y = x0[i, 1] + v0[i, 1] * s + 0.5 * a[i, 1] * s * s
                z = x0[i, 2] + v0[i, 2] * s + 0.5 * a[i, 2] * s * s
            else:
                ti = tau[i]
                em1 = -math.expm1(-s / ti)
                decay = 1.0 - em1
                bx = v0[i, 0] - a[i, 0]
                by = v0[i, 1] - a[i, 1]
                bz = v0[i, 2] - a[i, 2]
                x = x0[i, 0] + a[i, 0] * s + bx * ti * em1
                y = x0[i, 1] + a[i, 1] * s + by * ti * em1
                z = x0[i, 2] + a[i, 2] * s + bz * ti * em1
                vx = a[i, 0] + bx * decay
                vy = a[i, 1] + by * decay
                vz = a[i, 2] + bz * decay
            sp = species[i]
            dx = x - x_release[i, 0]
            dy = y - x_release[i, 1]
            dz = z - x_release[i, 2]
            mom[sp, Q_N] += 1.0
            ya = y + oy     # the height (the state is relative to the release: Physics.origin_y)
            mom[sp, Q_Y] += ya
            mom[sp, Q_Y2] += ya * ya
            mom[sp, Q_X2] += dx * dx + dz * dz
            mom[sp, Q_UX] += vx
            mom[sp, Q_UZ] += vz
            mom[sp, Q_U2] += vx * vx + vz * vz
            mom[sp, Q_UY] += vy
            mom[sp, Q_UY2] += vy * vy
            mom[sp, Q_DX] += dx
            mom[sp, Q_DZ] += dz
            mom[sp, Q_DY] += dy
            mom[sp, Q_DY2] += dy * dy
            if any_lag:
                for st in range(n_st):
                    if lags[st] >= 0:
                        rbuf[c, st, sp] += vx * uref[st, i, 0] + vz * uref[st, i, 1]
    obs.times[k] = t
    obs.moments[k] = buf.sum(axis=0)
    for st in range(n_st):
        if lags[st] >= 0:
            obs.r11[st, lags[st]] = rbuf[:, st].sum(axis=0)
    # stations reached by the puff's mean height (all species together)
    total = 0.0
    height = 0.0
    for s in range(n_species):
        total += obs.moments[k, s, 0]
        height += obs.moments[k, s, 1]
    mean_height = height / total
    for st in range(n_st):
        if obs.station_k[st] < 0 and mean_height >= obs.station_y[st]:
            obs.station_k[st] = k
            start_station(state, phys, obs, st, t)


@nb.njit(parallel=True, cache=True)
def start_station(state, phys, obs, st, t):
    """Keep every particle's lateral velocity at t_s = ``t`` for station ``st``; lag 0 of its R11 sums."""
    n = state.t0.shape[0]
    n_species = obs.moments.shape[1]
    rbuf = np.zeros((NCHUNK, n_species))
    uref = obs.uref[st]  # hoisted: writes through a tuple attribute inside prange do not persist
    t0 = state.t0
    x0 = state.x0
    v0 = state.v0
    a = state.a
    tau = state.tau
    ballistic = phys.ballistic
    for c in nb.prange(NCHUNK):
        x = np.empty(3)
        v = np.empty(3)
        for i in range(c * n // NCHUNK, (c + 1) * n // NCHUNK):
            trajectory_point(t0, x0, v0, a, tau, i, t, ballistic, x, v)
            uref[i, 0] = v[0]
            uref[i, 1] = v[2]
            rbuf[c, state.species[i]] += v[0] * v[0] + v[2] * v[2]
    obs.r11[st, 0] = rbuf.sum(axis=0)


BATCH = 16  # samples per parallel region for independent particles


@nb.njit(parallel=True, cache=True)
def sample_batch(state, phys, obs, k0, nb_, dt_sample, vbuf):
    """Samples k0 .. k0 + nb_ - 1 of independent particles in ONE parallel region, particle by particle.

    Each particle walks its own events through the batch's sample times; moments go to per-chunk, per-sample sums;
    R11 sums of stations started before the batch are added as they go; every particle's lateral velocity at each
    sample of the batch is kept in vbuf (N, BATCH, 2) for stations that start inside the batch (finished serially
    by the caller). One region per batch instead of one per sample: parallel regions cost more than a sample.
    Returns a bad particle index or -1.
    """
    n = state.t0.shape[0]
    n_species = obs.moments.shape[1]
    n_st = obs.station_k.shape[0]
    n_lag = obs.r11.shape[1]
    buf = np.zeros((NCHUNK, nb_, n_species, NQ))
    rbuf = np.zeros((NCHUNK, nb_, n_st, n_species))
    bad = np.full(NCHUNK, -1, np.int64)
    uref = obs.uref
    t0 = state.t0
    x0 = state.x0
    v0 = state.v0
    a = state.a
    tau = state.tau
    species = state.species
    x_release = state.x_release
    t_eddy = state.t_eddy
    t_refresh = state.t_refresh
    ballistic = phys.ballistic
    oy = phys.origin_y
    lag0 = np.full(n_st, -1, np.int64)      # lag of sample k0 for stations started before the batch
    for st in range(n_st):
        if obs.station_k[st] >= 0:
            lag0[st] = k0 - obs.station_k[st]
    for c in nb.prange(NCHUNK):
        for i in range(c * n // NCHUNK, (c + 1) * n // NCHUNK):
            sp = species[i]
            for b in range(nb_):
                t = (k0 + b) * dt_sample
                if min(t_eddy[i], t_refresh[i]) < t:
                    if not own_events_before(state, i, t, phys):
                        bad[c] = i
                # the trajectory at t (engine/motion.py), written out: this runs N x samples times
                s = t - t0[i]
                if ballistic:
                    vx = v0[i, 0] + a[i, 0] * s
                    vy = v0[i, 1] + a[i, 1] * s
                    vz = v0[i, 2] + a[i, 2] * s
                    x = x0[i, 0] + v0[i, 0] * s + 0.5 * a[i, 0] * s * s
                    y = x0[i, 1] + v0[i, 1] * s + 0.5 * a[i, 1] * s * s
                    z = x0[i, 2] + v0[i, 2] * s + 0.5 * a[i, 2] * s * s
                else:
                    ti = tau[i]
                    em1 = -math.expm1(-s / ti)
                    decay = 1.0 - em1
                    bx = v0[i, 0] - a[i, 0]
                    by = v0[i, 1] - a[i, 1]
                    bz = v0[i, 2] - a[i, 2]
                    x = x0[i, 0] + a[i, 0] * s + bx * ti * em1
                    y = x0[i, 1] + a[i, 1] * s + by * ti * em1
                    z = x0[i, 2] + a[i, 2] * s + bz * ti * em1
                    vx = a[i, 0] + bx * decay
                    vy = a[i, 1] + by * decay
                    vz = a[i, 2] + bz * decay
                dx = x - x_release[i, 0]
                dy = y - x_release[i, 1]
                dz = z - x_release[i, 2]
                mom = buf[c, b, sp]
                mom[Q_N] += 1.0
                ya = y + oy
                mom[Q_Y] += ya
                mom[Q_Y2] += ya * ya
                mom[Q_X2] += dx * dx + dz * dz
                mom[Q_UX] += vx
                mom[Q_UZ] += vz
                mom[Q_U2] += vx * vx + vz * vz
                mom[Q_UY] += vy
                mom[Q_UY2] += vy * vy
                mom[Q_DX] += dx
                mom[Q_DZ] += dz
                mom[Q_DY] += dy
                mom[Q_DY2] += dy * dy
                vbuf[i, b, 0] = vx
                vbuf[i, b, 1] = vz
                for st in range(n_st):
                    if lag0[st] >= 0 and lag0[st] + b < n_lag:
                        rbuf[c, b, st, sp] += vx * uref[st, i, 0] + vz * uref[st, i, 1]
    for b in range(nb_):
        kk = k0 + b
        obs.times[kk] = kk * dt_sample
        obs.moments[kk] = buf[:, b].sum(axis=0)
        for st in range(n_st):
            if lag0[st] >= 0 and lag0[st] + b < n_lag:
                obs.r11[st, lag0[st] + b] = rbuf[:, b, st].sum(axis=0)
    return bad.max()


@nb.njit(cache=True)
def _stations_in_batch(state, obs, k0, nb_, vbuf):
    """Stations whose height the puff's mean reaches at a sample of the batch: keep u(t_s), add the batch's lags."""
    n = state.t0.shape[0]
    n_species = obs.moments.shape[1]
    n_st = obs.station_k.shape[0]
    n_lag = obs.r11.shape[1]
    for b in range(nb_):
        kk = k0 + b
        total = 0.0
        height = 0.0
        for s in range(n_species):
            total += obs.moments[kk, s, 0]
            height += obs.moments[kk, s, 1]
        mean_height = height / total
        for st in range(n_st):
            if obs.station_k[st] < 0 and mean_height >= obs.station_y[st]:
                obs.station_k[st] = kk
                for i in range(n):
                    obs.uref[st, i, 0] = vbuf[i, b, 0]
                    obs.uref[st, i, 1] = vbuf[i, b, 1]
                for b2 in range(b, nb_):
                    if b2 - b >= n_lag:
                        break
                    acc = np.zeros(n_species)
                    for i in range(n):
                        acc[state.species[i]] += (vbuf[i, b2, 0] * obs.uref[st, i, 0]
                                                  + vbuf[i, b2, 1] * obs.uref[st, i, 1])
                    obs.r11[st, b2 - b] = acc


@nb.njit(cache=True)
def run_independent(state, phys, obs, k, k_stop, t_end, dt_sample):
    """Advance independent particles to ``t_end``, taking samples k < k_stop at k * dt_sample, BATCH at a time.

    The caller sets k_stop to include a sample whose time exceeds t_end by round-off only (3 * 0.1 > 0.3).
    Returns (next sample index, bad particle index or -1).
    """
    n = state.t0.shape[0]
    vbuf = np.empty((n, BATCH, 2))
    while k < k_stop:
        nb_ = min(BATCH, k_stop - k)
        bad = sample_batch(state, phys, obs, k, nb_, dt_sample, vbuf)
        if bad >= 0:
            return k, bad
        _stations_in_batch(state, obs, k, nb_, vbuf)
        k += nb_
    return k, advance_all(state, phys, t_end)
