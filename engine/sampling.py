"""The statistics pass: moments of every trajectory at the sample times, summed over fixed chunks of the particles.

A pass covers a batch of consecutive samples k0 .. k0 + nb - 1 (t_k = k * sample_interval): each of NCHUNK fixed chunks of the particles walks through the batch's sample times, processes its particles' own
events before each (without collisions; with collisions the event loop has done that already) and adds their
moments (engine/stats.py) to its own sums; R11 sums of the stations started before the batch are added as it goes,
and every particle's lateral velocity at each sample is kept, so that a station which the puff's mean height
reaches inside the batch can be started afterwards from those. The chunks' sums are added in chunk order, so the
statistics do not depend on the number of threads.
"""

import math
from typing import NamedTuple

import numba as nb
import numpy as np

from .events import own_events_before
from .motion import path_weights, weights_from_decay
from .stats import NCHUNK, NQ, Q_DX, Q_DY, Q_DY2, Q_DZ, Q_N, Q_U2, Q_UX, Q_UY, Q_UY2, Q_UZ, Q_X2, Q_Y, Q_Y2

BATCH = 16          # samples per parallel region without collisions (one region per batch, not per sample)


class Observations(NamedTuple):
    """What the statistics pass accumulates (SI units)."""
    times: np.ndarray        # (K,) s
    moments: np.ndarray      # (K, S, NQ) sums over particles (engine/stats.py)
    collisions: np.ndarray   # (K,) int64, total collisions up to t_k
    station_y: np.ndarray    # (n_st,) m
    station_k: np.ndarray    # (n_st,) int64, sample index of t_s, -1 until reached
    uref: np.ndarray         # (n_st, N, 2) m/s, lateral velocities at t_s
    r11: np.ndarray          # (n_st, L, S), sums of u(t_s + l dt) . u(t_s)


class SampleBuffers(NamedTuple):
    """Scratch of the pass, allocated once per simulation."""
    vbuf: np.ndarray         # (BATCH, N, 2) lateral velocities at each sample of the batch
    mbuf: np.ndarray         # (NCHUNK, BATCH, S, NQ) moments per chunk
    rbuf: np.ndarray         # (NCHUNK, BATCH, n_st, S) R11 sums per chunk
    bad: np.ndarray          # (NCHUNK,) int64, a particle whose turbulence became undefined, or -1
    lag0: np.ndarray         # (n_st,) int64, lag of the batch's first sample for stations started before it
    decay: np.ndarray        # (N,) e^(-(t_k - t0)/tau) at the last sample, carried from sample to sample
    decay_step: np.ndarray   # (N,) e^(-dt/tau): the factor from one sample to the next on the same trajectory
    decay_t0: np.ndarray     # (N,) the trajectory (t0, tau) that decay belongs to; NaN: none yet
    decay_tau: np.ndarray    # (N,)


def sample_buffers(n, n_species, n_stations) -> SampleBuffers:
    return SampleBuffers(np.zeros((BATCH, n, 2)), np.zeros((NCHUNK, BATCH, n_species, NQ)),
                         np.zeros((NCHUNK, BATCH, max(n_stations, 1), n_species)), np.full(NCHUNK, -1, np.int64),
                         np.full(max(n_stations, 1), -1, np.int64), np.zeros(n), np.zeros(n), np.full(n, np.nan),
                         np.full(n, np.nan))


@nb.njit(cache=True, _nrt=False)
def _chunk(c, state, phys, obs, buf, k0, nb_, dt, own_events):
    """One chunk of the batch (see the module docstring). Writes buf.mbuf[c], buf.rbuf[c], buf.bad[c]."""
    n = state.t0.shape[0]
    lo = c * n // NCHUNK
    hi = (c + 1) * n // NCHUNK
    n_species = obs.moments.shape[1]
    n_st = obs.station_k.shape[0]
    n_lag = obs.r11.shape[1]
    mbuf = buf.mbuf
    rbuf = buf.rbuf
    vbuf = buf.vbuf
    lag0 = buf.lag0
    decay = buf.decay
    decay_step = buf.decay_step
    decay_t0 = buf.decay_t0
    decay_tau = buf.decay_tau
    t0 = state.t0
    x0 = state.x0
    v0 = state.v0
    a = state.a
    tau = state.tau
    species = state.species
    xr = state.x_release
    uref = obs.uref
    ballistic = phys.ballistic
    oy = phys.origin_y
    buf.bad[c] = -1
    for b in range(nb_):
        for sp in range(n_species):
            for q in range(NQ):
                mbuf[c, b, sp, q] = 0.0
            for st in range(n_st):
                rbuf[c, b, st, sp] = 0.0
    for b in range(nb_):
        t = (k0 + b) * dt
        # single species: the sums in registers (most scenes); several: through the chunk's buffer
        s_n = 0.0
        s_y = 0.0
        s_y2 = 0.0
        s_x2 = 0.0
        s_ux = 0.0
        s_uz = 0.0
        s_u2 = 0.0
        s_uy = 0.0
        s_uy2 = 0.0
        s_dx = 0.0
        s_dz = 0.0
        s_dy = 0.0
        s_dy2 = 0.0
        any_lag = False
        for st in range(n_st):
            if lag0[st] >= 0 and lag0[st] + b < n_lag:
                any_lag = True
        for i in range(lo, hi):
            if own_events and min(state.t_eddy[i], state.t_refresh[i]) < t:
                if not own_events_before(state, i, t, phys):
                    buf.bad[c] = i
                    return
            s_i = t - t0[i]
            if ballistic:
                wa, wb, wc, wd = path_weights(s_i, tau[i], ballistic)
            else:
                # e^(-s/tau) carried from the previous sample while the trajectory is the same (a multiplication
                # instead of an exponential: the statistics need no more than its ~1e-15 relative accuracy)
                ti = tau[i]
                if decay_t0[i] == t0[i] and decay_tau[i] == ti:
                    e = decay[i] * decay_step[i]
                else:
                    e = math.exp(-s_i / ti)
                    decay_step[i] = math.exp(-dt / ti)
                    decay_t0[i] = t0[i]
                    decay_tau[i] = ti
                decay[i] = e
                wa, wb, wc, wd = weights_from_decay(s_i, ti, 1.0 - e)
            x = x0[i, 0] + wa * a[i, 0] + wb * v0[i, 0]
            y = x0[i, 1] + wa * a[i, 1] + wb * v0[i, 1]
            z = x0[i, 2] + wa * a[i, 2] + wb * v0[i, 2]
            vx = wc * a[i, 0] + wd * v0[i, 0]
            vy = wc * a[i, 1] + wd * v0[i, 1]
            vz = wc * a[i, 2] + wd * v0[i, 2]
            dx = x - xr[i, 0]
            dy = y - xr[i, 1]
            dz = z - xr[i, 2]
            ya = y + oy     # the height (positions are held relative to the release: Physics.origin_y)
            vbuf[b, i, 0] = vx
            vbuf[b, i, 1] = vz
            if n_species == 1:
                s_n += 1.0
                s_y += ya
                s_y2 += ya * ya
                s_x2 += dx * dx + dz * dz
                s_ux += vx
                s_uz += vz
                s_u2 += vx * vx + vz * vz
                s_uy += vy
                s_uy2 += vy * vy
                s_dx += dx
                s_dz += dz
                s_dy += dy
                s_dy2 += dy * dy
                sp = 0
            else:
                sp = species[i]
                m = mbuf[c, b, sp]
                m[Q_N] += 1.0
                m[Q_Y] += ya
                m[Q_Y2] += ya * ya
                m[Q_X2] += dx * dx + dz * dz
                m[Q_UX] += vx
                m[Q_UZ] += vz
                m[Q_U2] += vx * vx + vz * vz
                m[Q_UY] += vy
                m[Q_UY2] += vy * vy
                m[Q_DX] += dx
                m[Q_DZ] += dz
                m[Q_DY] += dy
                m[Q_DY2] += dy * dy
            if any_lag:
                for st in range(n_st):
                    if lag0[st] >= 0 and lag0[st] + b < n_lag:
                        rbuf[c, b, st, sp] += vx * uref[st, i, 0] + vz * uref[st, i, 1]
        if n_species == 1:
            m = mbuf[c, b, 0]
            m[Q_N] = s_n
            m[Q_Y] = s_y
            m[Q_Y2] = s_y2
            m[Q_X2] = s_x2
            m[Q_UX] = s_ux
            m[Q_UZ] = s_uz
            m[Q_U2] = s_u2
            m[Q_UY] = s_uy
            m[Q_UY2] = s_uy2
            m[Q_DX] = s_dx
            m[Q_DZ] = s_dz
            m[Q_DY] = s_dy
            m[Q_DY2] = s_dy2


@nb.njit(cache=True, nogil=True, _nrt=False)
def sample_chunks(c_lo, c_hi, state, phys, obs, buf, k0, nb_, dt, own_events):
    """Chunks c_lo .. c_hi - 1 of the batch of samples k0 .. k0 + nb_ - 1 at t_k = k dt (see the module docstring);
    ``own_events``: process each particle's own events before each sample (independent particles). Releases the GIL:
    several threads may take disjoint chunk ranges. Call :func:`finish_batch` afterwards."""
    for c in range(c_lo, c_hi):
        _chunk(c, state, phys, obs, buf, k0, nb_, dt, own_events)


@nb.njit(cache=True, _nrt=False)
def start_batch(obs, buf, k0):
    """Before :func:`sample_chunks`: the lag of the batch's first sample for each station started before it."""
    for st in range(obs.station_k.shape[0]):
        buf.lag0[st] = k0 - obs.station_k[st] if obs.station_k[st] >= 0 else -1


@nb.njit(cache=True, _nrt=False)
def finish_batch(state, obs, buf, k0, nb_, dt):
    """After every chunk of the batch: the chunks' sums in chunk order (the same statistics on any number of threads),
    then stations reached inside the batch. Returns a particle whose turbulence became undefined, or -1."""
    n_species = obs.moments.shape[1]
    n_st = obs.station_k.shape[0]
    n_lag = obs.r11.shape[1]
    for c in range(NCHUNK):
        if buf.bad[c] >= 0:
            return buf.bad[c]
    for b in range(nb_):
        k = k0 + b
        obs.times[k] = k * dt
        for sp in range(n_species):
            for q in range(NQ):
                acc = 0.0
                for c in range(NCHUNK):
                    acc += buf.mbuf[c, b, sp, q]
                obs.moments[k, sp, q] = acc
        for st in range(n_st):
            lag = buf.lag0[st] + b
            if buf.lag0[st] >= 0 and lag < n_lag:
                for sp in range(n_species):
                    acc = 0.0
                    for c in range(NCHUNK):
                        acc += buf.rbuf[c, b, st, sp]
                    obs.r11[st, lag, sp] = acc
        _start_stations(state, obs, buf, k0, nb_, b)
    return -1


@nb.njit(cache=True, _nrt=False)
def _start_stations(state, obs, buf, k0, nb_, b):
    """Stations whose height the puff's mean (all species) reaches at sample k0 + b: keep every particle's lateral
    velocity there as u(t_s) and add the batch's lags from it."""
    n = state.t0.shape[0]
    n_species = obs.moments.shape[1]
    n_st = obs.station_k.shape[0]
    n_lag = obs.r11.shape[1]
    k = k0 + b
    total = 0.0
    height = 0.0
    for sp in range(n_species):
        total += obs.moments[k, sp, Q_N]
        height += obs.moments[k, sp, Q_Y]
    mean_height = height / total
    for st in range(n_st):
        if obs.station_k[st] >= 0 or mean_height < obs.station_y[st]:
            continue
        obs.station_k[st] = k
        for i in range(n):
            obs.uref[st, i, 0] = buf.vbuf[b, i, 0]
            obs.uref[st, i, 1] = buf.vbuf[b, i, 1]
        for b2 in range(b, min(nb_, b + n_lag)):
            for sp in range(n_species):
                obs.r11[st, b2 - b, sp] = 0.0
            for i in range(n):
                obs.r11[st, b2 - b, state.species[i]] += (buf.vbuf[b2, i, 0] * obs.uref[st, i, 0]
                                                          + buf.vbuf[b2, i, 1] * obs.uref[st, i, 1])


@nb.njit(cache=True)
def evaluate_all(state, phys, t):
    """Positions and velocities (N, 3) of every particle at time ``t`` (for snapshots)."""
    n = state.t0.shape[0]
    x = np.empty((n, 3))
    v = np.empty((n, 3))
    for i in range(n):
        wa, wb, wc, wd = path_weights(t - state.t0[i], state.tau[i], phys.ballistic)
        for c in range(3):
            a = state.a[i, c]
            v0 = state.v0[i, c]
            x[i, c] = state.x0[i, c] + wa * a + wb * v0
            v[i, c] = wc * a + wd * v0
    return x, v
