"""The statistics pass: moments of every trajectory at the sample times, summed over fixed chunks of the particles.

A pass covers a batch of consecutive samples k0 .. k0 + nb - 1 (t_k = k * sample_interval): each of NCHUNK fixed
chunks of the particles walks through the batch's sample times, processes its particles' own events before each
(without collisions; with collisions the event loop has done that already) and adds their moments (engine/stats.py)
to its own sums; R11 sums of the stations started before the batch are added as it goes, and every particle's
lateral velocity at each sample is kept, so that a station which the puff's mean height reaches inside the batch can
be started afterwards from those. The chunks' sums are added in chunk order, so the statistics do not depend on the
number of threads.
"""

import math
from typing import NamedTuple

import numpy as np

from .events import own_events_before
from .jit import kernel
from .layout import (A, COLLISIONS, DIAMETER, OMEGA, P_BALLISTIC, P_ORIGIN_Y, SPECIES, T0, T_EDDY, T_REFRESH,
                     TAU, UF, V0, X0, X_RELEASE)
from .motion import path_weights, weights_from_decay
from .stats import NCHUNK, NQ, Q_DX, Q_DY, Q_DY2, Q_DZ, Q_N, Q_U2, Q_UX, Q_UY, Q_UY2, Q_UZ, Q_X2, Q_Y, Q_Y2

BATCH = 16          # samples per threaded pass without collisions (one hand-off per batch, not per sample)

# columns of SampleBuffers.decay: e^(-(t_k - t0)/tau) at the last sample, carried from sample to sample while the
# trajectory (t0, tau) stays the same (a multiplication instead of an exponential: the statistics need no more than
# its ~1e-15 relative accuracy), the factor e^(-dt/tau) from one sample to the next, and the (t0, tau) it belongs to
D_DECAY, D_STEP, D_T0, D_TAU = range(4)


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
    decay: np.ndarray        # (N, 4) the carried decay factors (columns D_*)


def sample_buffers(n, n_species, n_stations) -> SampleBuffers:
    decay = np.zeros((n, 4))
    decay[:, D_T0] = np.nan
    return SampleBuffers(np.zeros((BATCH, n, 2)), np.zeros((NCHUNK, BATCH, n_species, NQ)),
                         np.zeros((NCHUNK, BATCH, max(n_stations, 1), n_species)), np.full(NCHUNK, -1, np.int64),
                         np.full(max(n_stations, 1), -1, np.int64), decay)


@kernel(_nrt=False)
def sample_chunks(c_lo, c_hi, F, I, key, P, uref, vbuf, mbuf, rbuf, bad, lag0, decay, n_lag, k0, nb_, dt,
                  own_events):
    """Chunks c_lo .. c_hi - 1 of the batch of samples k0 .. k0 + nb_ - 1 at t_k = k dt (see the module docstring):
    writes mbuf[c], rbuf[c] (R11 sums of the stations with lag0 >= 0), vbuf and bad[c]. ``own_events``: process each
    particle's own events before each sample (independent particles). Releases the GIL: several threads may take
    disjoint chunk ranges. Call :func:`finish_batch` afterwards."""
    n = F.shape[0]
    n_species = mbuf.shape[2]
    nq = mbuf.shape[3]     # NQ, read from the buffer: a loop of constant length is unrolled (compile time)
    n_st = lag0.shape[0]
    ballistic = P[P_BALLISTIC] != 0.0
    oy = P[P_ORIGIN_Y]
    for c in range(c_lo, c_hi):
        lo = c * n // NCHUNK
        hi = (c + 1) * n // NCHUNK
        bad[c] = -1
        for b in range(nb_):
            for sp in range(n_species):
                for q in range(nq):
                    mbuf[c, b, sp, q] = 0.0
                for st in range(n_st):
                    rbuf[c, b, st, sp] = 0.0
        for b in range(nb_):
            t = (k0 + b) * dt
            any_lag = False
            for st in range(n_st):
                if lag0[st] >= 0 and lag0[st] + b < n_lag:
                    any_lag = True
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
            for i in range(lo, hi):
                if own_events and min(F[i, T_EDDY], F[i, T_REFRESH]) < t:
                    if not own_events_before(F, I, key, i, t, P):
                        bad[c] = i
                        return
                s_i = t - F[i, T0]
                ti = F[i, TAU]
                if ballistic:
                    wa, wb, wc, wd = path_weights(s_i, ti, ballistic)
                else:
                    if decay[i, D_T0] == F[i, T0] and decay[i, D_TAU] == ti:
                        e = decay[i, D_DECAY] * decay[i, D_STEP]
                    else:
                        e = math.exp(-s_i / ti)
                        decay[i, D_STEP] = math.exp(-dt / ti)
                        decay[i, D_T0] = F[i, T0]
                        decay[i, D_TAU] = ti
                    decay[i, D_DECAY] = e
                    wa, wb, wc, wd = weights_from_decay(s_i, ti, 1.0 - e)
                x = F[i, X0] + wa * F[i, A] + wb * F[i, V0]
                y = F[i, X0 + 1] + wa * F[i, A + 1] + wb * F[i, V0 + 1]
                z = F[i, X0 + 2] + wa * F[i, A + 2] + wb * F[i, V0 + 2]
                vx = wc * F[i, A] + wd * F[i, V0]
                vy = wc * F[i, A + 1] + wd * F[i, V0 + 1]
                vz = wc * F[i, A + 2] + wd * F[i, V0 + 2]
                dx = x - F[i, X_RELEASE]
                dy = y - F[i, X_RELEASE + 1]
                dz = z - F[i, X_RELEASE + 2]
                ya = y + oy     # the height (positions are held relative to the release: P_ORIGIN_Y)
                vbuf[b, i, 0] = vx
                vbuf[b, i, 1] = vz
                if n_species == 1:
                    sp = 0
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
                else:
                    sp = I[i, SPECIES]
                    mbuf[c, b, sp, Q_N] += 1.0
                    mbuf[c, b, sp, Q_Y] += ya
                    mbuf[c, b, sp, Q_Y2] += ya * ya
                    mbuf[c, b, sp, Q_X2] += dx * dx + dz * dz
                    mbuf[c, b, sp, Q_UX] += vx
                    mbuf[c, b, sp, Q_UZ] += vz
                    mbuf[c, b, sp, Q_U2] += vx * vx + vz * vz
                    mbuf[c, b, sp, Q_UY] += vy
                    mbuf[c, b, sp, Q_UY2] += vy * vy
                    mbuf[c, b, sp, Q_DX] += dx
                    mbuf[c, b, sp, Q_DZ] += dz
                    mbuf[c, b, sp, Q_DY] += dy
                    mbuf[c, b, sp, Q_DY2] += dy * dy
                if any_lag:
                    for st in range(n_st):
                        if lag0[st] >= 0 and lag0[st] + b < n_lag:
                            rbuf[c, b, st, sp] += vx * uref[st, i, 0] + vz * uref[st, i, 1]
            if n_species == 1:
                mbuf[c, b, 0, Q_N] = s_n
                mbuf[c, b, 0, Q_Y] = s_y
                mbuf[c, b, 0, Q_Y2] = s_y2
                mbuf[c, b, 0, Q_X2] = s_x2
                mbuf[c, b, 0, Q_UX] = s_ux
                mbuf[c, b, 0, Q_UZ] = s_uz
                mbuf[c, b, 0, Q_U2] = s_u2
                mbuf[c, b, 0, Q_UY] = s_uy
                mbuf[c, b, 0, Q_UY2] = s_uy2
                mbuf[c, b, 0, Q_DX] = s_dx
                mbuf[c, b, 0, Q_DZ] = s_dz
                mbuf[c, b, 0, Q_DY] = s_dy
                mbuf[c, b, 0, Q_DY2] = s_dy2


@kernel(_nrt=False)
def start_batch(station_k, lag0, k0):
    """Before :func:`sample_chunks`: the lag of the batch's first sample for each station started before it."""
    for st in range(station_k.shape[0]):
        lag0[st] = k0 - station_k[st] if station_k[st] >= 0 else -1


@kernel(_nrt=False)
def finish_batch(I, times, moments, station_y, station_k, uref, r11, vbuf, mbuf, rbuf, bad, lag0, k0, nb_, dt):
    """After every chunk of the batch: the chunks' sums in chunk order (the same statistics on any number of threads),
    then the stations that the puff's mean height (all species) reaches inside the batch: every particle's lateral
    velocity there is kept as u(t_s) and the batch's lags are added from it. Returns a particle whose turbulence
    became undefined, or -1."""
    n = I.shape[0]
    n_species = moments.shape[1]
    n_st = station_k.shape[0]
    n_lag = r11.shape[1]
    # NCHUNK and NQ read from the buffers: loops of constant length are unrolled, which took a third of this
    # kernel's compile time
    n_chunk = mbuf.shape[0]
    nq = mbuf.shape[3]
    for c in range(n_chunk):
        if bad[c] >= 0:
            return bad[c]
    for b in range(nb_):
        k = k0 + b
        times[k] = k * dt
        for sp in range(n_species):
            for q in range(nq):
                acc = 0.0
                for c in range(n_chunk):
                    acc += mbuf[c, b, sp, q]
                moments[k, sp, q] = acc
        for st in range(n_st):
            lag = lag0[st] + b
            if lag0[st] >= 0 and lag < n_lag:
                for sp in range(n_species):
                    acc = 0.0
                    for c in range(n_chunk):
                        acc += rbuf[c, b, st, sp]
                    r11[st, lag, sp] = acc
        total = 0.0
        height = 0.0
        for sp in range(n_species):
            total += moments[k, sp, Q_N]
            height += moments[k, sp, Q_Y]
        mean_height = height / total
        for st in range(n_st):
            if station_k[st] >= 0 or mean_height < station_y[st]:
                continue
            station_k[st] = k
            for i in range(n):
                uref[st, i, 0] = vbuf[b, i, 0]
                uref[st, i, 1] = vbuf[b, i, 1]
            for b2 in range(b, min(nb_, b + n_lag)):
                for sp in range(n_species):
                    r11[st, b2 - b, sp] = 0.0
                for i in range(n):
                    r11[st, b2 - b, I[i, SPECIES]] += vbuf[b2, i, 0] * uref[st, i, 0] + vbuf[b2, i, 1] * uref[st, i, 1]
    return -1


def sample_args(state, P, obs, buf):
    """The arguments of :func:`sample_chunks` after (c_lo, c_hi) and before (k0, nb, dt, own_events)."""
    return (state.F, state.I, state.key, P, obs.uref, buf.vbuf, buf.mbuf, buf.rbuf, buf.bad, buf.lag0, buf.decay,
            obs.r11.shape[1])


def finish_args(state, obs, buf):
    """The arguments of :func:`finish_batch` before (k0, nb, dt)."""
    return (state.I, obs.times, obs.moments, obs.station_y, obs.station_k, obs.uref, obs.r11, buf.vbuf, buf.mbuf,
            buf.rbuf, buf.bad, buf.lag0)


def take_samples(state, P, obs, buf, k, k_stop, t, dt, collisions):
    """The samples k, k + 1, .. (below k_stop) due by time t of a run with collisions (t_k = k dt <= t, or above it by
    round-off only), one by one on this thread: the event loop has processed every event before t, own events
    included. ``collisions``: the count so far. Returns the next sample's index."""
    k_due = k
    while k_due < k_stop and k_due * dt <= t + 1e-12 * abs(t):
        k_due += 1
    for kk in range(k, k_due):
        start_batch(obs.station_k, buf.lag0, kk)
        sample_chunks(0, NCHUNK, *sample_args(state, P, obs, buf), kk, 1, dt, False)
        finish_batch(*finish_args(state, obs, buf), kk, 1, dt)
        obs.collisions[kk] = collisions
    return k_due


@kernel()
def evaluate_all(F, I, P, t):
    """Every particle at time ``t``, for snapshots, in one pass over the state's rows (a column of the state table
    read alone costs a pass of its own: at 100,000 particles the copies took 9 ms, the whole snapshot now 3-4):
    positions and velocities (N, 3) on the trajectories, angular velocities (N, 3), collision counts (N,), fluid
    velocities seen (N, 3), diameters (N,) and species (N,)."""
    n = F.shape[0]
    x = np.empty((n, 3))
    v = np.empty((n, 3))
    omega = np.empty((n, 3))
    uf = np.empty((n, 3))
    diameter = np.empty(n)
    count = np.empty(n, I.dtype)
    species = np.empty(n, I.dtype)
    ballistic = P[P_BALLISTIC] != 0.0
    for i in range(n):
        wa, wb, wc, wd = path_weights(t - F[i, T0], F[i, TAU], ballistic)
        for c in range(3):
            a = F[i, A + c]
            v0 = F[i, V0 + c]
            x[i, c] = F[i, X0 + c] + wa * a + wb * v0
            v[i, c] = wc * a + wd * v0
            omega[i, c] = F[i, OMEGA + c]
            uf[i, c] = F[i, UF + c]
        diameter[i] = F[i, DIAMETER]
        count[i] = I[i, COLLISIONS]
        species[i] = I[i, SPECIES]
    return x, v, omega, count, uf, diameter, species
