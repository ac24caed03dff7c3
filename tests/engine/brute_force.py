"""A plain brute-force reference for the collision engine (test helper; pure numpy/scipy, no numba kernels).

This is the paper's algorithm written out slowly and independently of engine/collisions.py and engine/contact.py:

    repeat:
        window [T, T_w) with T_w = min(earliest eddy change, t_end, T + a short cap)
        for EVERY pair (i < j, minimum periodic image): the first time in the window at which the pair comes into
            contact while approaching (|x_j(t) - x_i(t)| = r_i + r_j)
        if the earliest such contact is before T_w: move the pair there, apply the rough-sphere impulse
        else if T_w is an eddy change: draw the new eddy of that particle
        T = that time

Trajectories (the engine's exact solution, engine/motion.py) between a particle's events, with s = t - t_base:

    drag on:   x(s) = x0 + a s + (v0 - a) tau (1 - exp(-s/tau)),  v(s) = a + (v0 - a) exp(-s/tau),
               a = u_f - g (1 - rho/rho_p) tau y_hat,  tau = rho_p d² / (18 mu f),  f = 1 + 0.15 Re^0.687 (or 1)
    ballistic: x(s) = x0 + v0 s + acc s²/2,  acc = -g (1 - rho/rho_p) y_hat

Each particle keeps its own base (t_base, x0, v0) that is re-based only at that particle's own events: this is the
same trajectory as re-basing everything at every global event, with less round-off.

Root finding (written here, not taken from the engine): over the window, for each pair the overlap function
F(t) = |Dx(t)|² - sigma² has |F''| <= K = 2 (Vb² + Xb Ab), with Vb, Ab bounds on the relative velocity and
acceleration over the window and Xb a bound on |Dx| (derived below from the closed forms). Pairs with
|Dx(T)| - sigma > Vb (T_w - T) cannot touch and are dropped. The others are sampled densely; a sub-interval
[t_k, t_k+1] with F > 0 at both ends is root free when the quadratic lower bounds from both ends,
F(t_k + s) >= F_k + F'_k s - K s²/2 and F(t_k+1 - u) >= F_k+1 - F'_k+1 u - K u²/2, stay positive over the whole
sub-interval. Sub-intervals that are not proven root free are sampled again, recursively; a sign change is refined
with scipy's brentq (relative tolerance ~1e-15) and then checked for an earlier root in the same way.

Touching pairs at the start of a window (F within 1e-11 sigma² of zero, e.g. the pair that has just collided):
approaching (F' < 0) collide at once; receding ones cannot collide before F' can turn negative, i.e. not before
F'/K, and the search starts there. A pair still touching then (a persistent contact, e.g. after a collision with
e = 0) raises BruteForceError: the reference is meant for cases whose answer is unique.

Inputs borrowed from the engine (data, not algorithm): the counter-based random
stream (engine.rng.particle_key / eddy_normals / eddy_phase) and the flow's local variances and T_I (engine.flow.turbulence_at),
so that the reference sees the same fluid velocities. The eddy rules (u' = sqrt(var) z, lifetime min(T_I, t_cross),
t_cross from the slip at the eddy's start with the new tau, f re-evaluated at every eddy change and every
collision and, with the error-bound refresh, whenever it has drifted by drag_tolerance, found here by sampling the
trajectory; the stationary first eddy's uniform phase), the drag law and the impulse are written here again.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from engine.flow import flow_tuple, turbulence_at
from engine.rng import (cell_normals, eddy_normals, eddy_phase, generation_offsets, particle_key, partition_key,
                        partition_phase)

SAMPLES = 24              # sample points per (sub-)window
MAX_DEPTH = 40            # recursion depth of the sampling (each level divides the interval by SAMPLES)
TOUCH = 1e-11             # |F| <= TOUCH sigma² counts as touching at the start of a window


class BruteForceError(RuntimeError):
    """The reference met a state it does not define (e.g. a deep overlap)."""


class BruteForce:
    """All particles of a run, advanced by the plain algorithm above. Same inputs as Simulation.from_arrays."""

    def __init__(self, params, positions, velocities, diameters, densities, seed=0, cap_fraction=0.25):
        p = params
        self.cap_fraction = float(cap_fraction)
        self.params = p
        x = np.array(positions, float)
        n = x.shape[0]
        self.n = n
        self.ballistic = p.drag == "none"
        self.schiller = p.drag == "schiller-naumann"
        self.turbulence = bool(p.turbulence)
        self.mu = p.fluid_density * p.fluid_kinematic_viscosity
        self.nu = p.fluid_kinematic_viscosity
        d = np.array(diameters, float)
        rho_p = np.array(densities, float)
        self.diameter = d
        self.radius = 0.5 * d
        self.mass = rho_p * math.pi * d ** 3 / 6.0
        self.inertia = 0.4 * self.mass * self.radius ** 2
        self.tau_stokes = rho_p * d * d / (18.0 * self.mu)
        self.g_eff = p.gravity * (1.0 - p.fluid_density / rho_p)
        self.e = float(p.restitution)
        self.beta = float(p.tangential_restitution)
        self.rotation = bool(p.rotation) and self.beta != -1.0
        self.threshold = float(p.inelastic_threshold)
        self.contact_duration = float(p.contact_duration)
        self.pressed = 0
        self.period = np.array([p.lateral_period or 0.0, p.vertical_period or 0.0, p.lateral_period or 0.0])
        self.flow = flow_tuple(p)
        self.mean_flow = float(p.mean_flow)
        # per-particle trajectory bases
        self.t_base = np.zeros(n)
        # positions are kept relative to the initial centroid (an exact translation; the flow depends on the height
        # only through turbulence_at, which is given the absolute y): at y/M = 20 (y ~ 0.5 m) absolute coordinates
        # would limit the reference's contact times to ~1e-16 m / |Dv|, i.e. ~1e-10 relative for early collisions
        self.origin = x.mean(axis=0)
        self.x0 = x - self.origin
        self.v0 = np.array(velocities, float).copy()
        self.omega = np.zeros((n, 3))
        self.acc = np.zeros((n, 3))       # drag on: terminal velocity a; ballistic: acceleration
        self.tau = np.full(n, math.inf)
        self.uf = np.zeros((n, 3))
        self.t_eddy = np.full(n, math.inf)
        self.t_refresh = np.full(n, math.inf)
        self.refresh_tol = float(p.drag_tolerance) if (p.drag_refresh == "error-bound" and self.schiller) else 0.0
        self.refresh_interval = float(p.drag_refresh_interval or math.inf)
        self.refreshes = 0
        self.n_eddy = np.zeros(n, np.int64)
        self.exit_kind = [None] * n
        self.keys = [np.uint64(particle_key(np.uint64(seed), np.uint64(i))) for i in range(n)]
        self.collision_count = np.zeros(n, np.int64)
        self.log = []                     # (t, i, j)
        self.skipped = 0
        self.t = 0.0
        self.coherent = p.eddy_model == "coherent" and self.turbulence
        self.t_stop = None                # the horizon of the coherent eddies' exit search (set by run)
        if self.coherent:
            self.partition = Partition(p, seed)
            self.cell = [None] * n        # (generation, unwrapped indices) of each particle's cell
        self.iu, self.ju = np.triu_indices(n, 1)
        self.sigma_pair = self.radius[self.iu] + self.radius[self.ju]
        for i in range(n):
            self._new_eddy(i, 0.0, first=True)

    # ------------------------------------------------------------------ single-particle physics
    def _set_drag(self, i):
        """f from the slip at the particle's base; tau and the terminal velocity (or ballistic acceleration)."""
        if self.ballistic:
            self.tau[i] = math.inf
            self.acc[i] = (0.0, -self.g_eff[i], 0.0)
            return
        slip = float(np.sqrt(np.sum((self.uf[i] - self.v0[i]) ** 2)))
        f = 1.0 + 0.15 * (slip * self.diameter[i] / self.nu) ** 0.687 if self.schiller else 1.0
        tau = self.tau_stokes[i] / f
        self.tau[i] = tau
        self.acc[i] = self.uf[i] - np.array([0.0, self.g_eff[i] * tau, 0.0])

    def _new_eddy(self, i, t, first=False):
        """Particle i (based at t) meets a new eddy at t. The first eddy of a stationary start keeps a uniform fraction
        of its lifetime (Params.eddy_start; the fraction is the engine's random stream, a shared input)."""
        if not self.turbulence:
            self.uf[i] = (0.0, self.mean_flow, 0.0)
            self._set_drag(i)
            self.t_eddy[i] = math.inf
            self._schedule_refresh(i, t)
            return
        if self.coherent:
            self._enter_cell(i, t, first)
            return
        var_lat, var_str, k, eps, t_i = turbulence_at(self.flow, self.x0[i, 1] + self.origin[1])
        if not (t_i > 0.0 and var_lat >= 0.0):
            raise BruteForceError(f"turbulence undefined at particle {i}")
        z0, z1, z2 = eddy_normals(self.keys[i], self.n_eddy[i])
        self.n_eddy[i] += 1
        self.uf[i] = (math.sqrt(var_lat) * z0, self.mean_flow + math.sqrt(var_str) * z1, math.sqrt(var_lat) * z2)
        self._set_drag(i)
        life = t_i
        if self.params.eddy_crossing:
            length = math.sqrt(2.0 * k / 3.0) * t_i
            reach = self.tau[i] * float(np.sqrt(np.sum((self.uf[i] - self.v0[i]) ** 2)))
            if length < reach:
                life = min(life, -self.tau[i] * math.log1p(-length / reach))
        if first and self.params.eddy_start == "stationary":
            life *= float(eddy_phase(self.keys[i]))
        self.t_eddy[i] = t + life
        self._schedule_refresh(i, t)

    def _enter_cell(self, i, t, first):
        """Coherent eddies: particle i (based at t) takes the cell holding its centre now: found afresh from its
        position (it is a radius beyond the boundary it crossed), the generation from the time at a generation's
        end (the floor of t / T + phi is ambiguous exactly there)."""
        x = self.x0[i] + self.origin
        part = self.partition
        if first or self.exit_kind[i] != "end":
            g = part.generation(x[1], t)
        else:
            g = self.cell[i][0] + 1
        idx = part.cell(g, x, t)
        self.cell[i] = (g, idx)
        self.uf[i] = part.velocity(g, idx)
        self.n_eddy[i] += 1
        self._set_drag(i)
        self._schedule_refresh(i, t)

    def _schedule_exit(self, i, t):
        """Coherent eddies: the first time after t at which particle i's centre is one radius beyond a face of its
        cell (the box moves with the mean flow), beyond one of its layer's heights, or the generation's end: every
        boundary's signed distance sampled densely over the horizon, the first sign change refined with brentq."""
        if self.t_stop is None:
            self.t_eddy[i] = math.inf
            return
        g, idx = self.cell[i]
        lo, hi, ys, ts = self.partition.bounds(g, idx)
        counts = self.partition.scales(g)[3]
        lo = lo - self.origin
        hi = hi - self.origin
        ys = np.array(ys) - self.origin[1]
        h = self.radius[i]
        V = self.mean_flow
        end = min(ts[1], self.t_stop + 1e-9)
        if not end > t:
            self.t_eddy[i], self.exit_kind[i] = ts[1], "end"
            return

        def dist(tt):
            x, _ = self.at(np.full(tt.shape, i), tt)
            shift = np.zeros(tt.shape + (3,))
            shift[..., 1] = V * tt
            cols = [x - (lo + shift) + h, (hi + shift) - x + h]
            out = np.concatenate(cols, axis=-1)
            # an axis with one cell per period: beyond its faces lies the same cell (no eddy change)
            for c in range(3):
                if counts[c] == 1:
                    out[..., c] = np.inf
                    out[..., 3 + c] = np.inf
            lay = np.stack([x[..., 1] - ys[0] + h, ys[1] - x[..., 1] + h], axis=-1)
            return np.concatenate([out, np.where(np.isfinite(lay), lay, np.inf)], axis=-1)

        span = end - t
        tt = t + np.unique(np.concatenate([np.linspace(0.0, span, 4001), span * np.geomspace(1e-12, 1.0, 400)]))
        dd = dist(tt)
        first = math.inf
        for b in range(dd.shape[1]):
            neg = np.nonzero(dd[:, b] <= 0.0)[0]
            if not len(neg):
                continue
            k = int(neg[0])
            if k == 0:
                raise BruteForceError(f"particle {i} is outside its cell at t = {t!r}")
            fb = lambda u, b=b: float(dist(np.array([u]))[0, b])
            r = brentq(fb, tt[k - 1], tt[k], xtol=1e-18, rtol=1e-15, maxiter=500)
            first = min(first, r)
        if first < ts[1]:
            self.t_eddy[i], self.exit_kind[i] = first, "boundary"
        else:
            self.t_eddy[i], self.exit_kind[i] = ts[1], "end"

    def _drift(self, i, s):
        """Relative drift f(slip after time s along i's trajectory) / f in use - 1 (s an array, i based)."""
        x, v = self.at(np.full(len(s), i), self.t_base[i] + s)
        slip = np.sqrt(np.sum((self.uf[i] - v) ** 2, axis=1))
        f = 1.0 + 0.15 * (slip * self.diameter[i] / self.nu) ** 0.687
        return f / (self.tau_stokes[i] / self.tau[i]) - 1.0

    def _schedule_refresh(self, i, t):
        """Params.drag_refresh = "error-bound": the first time after t (particle i based at t, drag just set) at which
        f at its slip has drifted by drag_tolerance from the f in use, found by dense sampling of the trajectory and
        brentq (written here, not the engine's closed form); or t + drag_refresh_interval if earlier."""
        t_next = t + self.refresh_interval
        if self.refresh_tol > 0.0 and not self.ballistic:
            tau = self.tau[i]
            s = np.concatenate([[0.0], tau * np.geomspace(1e-9, 60.0, 2400)])
            drift = np.abs(self._drift(i, s)) - self.refresh_tol
            over = np.nonzero(drift >= 0.0)[0]
            if len(over):
                k = int(over[0])
                g = lambda u: abs(float(self._drift(i, np.array([u]))[0])) - self.refresh_tol
                root = brentq(g, s[k - 1], s[k], xtol=1e-15 * max(s[k], 1e-300), rtol=1e-15, maxiter=500)
                t_next = min(t_next, t + root)
        self.t_refresh[i] = t_next
        if self.coherent:
            self._schedule_exit(i, t)

    def _refresh(self, i, t):
        """Particle i (based at t): its drag factor from its slip now."""
        self._set_drag(i)
        self._schedule_refresh(i, t)
        self.refreshes += 1

    def at(self, idx, t):
        """Positions and velocities of particles ``idx`` at times ``t`` (broadcast: idx (...), t (...))."""
        idx = np.asarray(idx)
        t = np.asarray(t, float)
        s = (t - self.t_base[idx])[..., None]
        x0 = self.x0[idx]
        v0 = self.v0[idx]
        a = self.acc[idx]
        if self.ballistic:
            return x0 + v0 * s + 0.5 * a * s * s, v0 + a * s
        tau = self.tau[idx][..., None]
        return x0 + a * s + (v0 - a) * tau * (-np.expm1(-s / tau)), a + (v0 - a) * np.exp(-s / tau)

    def _rebase(self, i, t):
        x, v = self.at(np.array([i]), np.array([t]))
        self.x0[i] = x[0]
        self.v0[i] = v[0]
        self.t_base[i] = t

    def _image(self, d):
        out = d.copy()
        for c in range(3):
            if self.period[c] > 0.0:
                out[..., c] -= self.period[c] * np.round(out[..., c] / self.period[c])
        return out

    # ------------------------------------------------------------------ the impulse (engine/contact.py's law)
    def _collide(self, i, j, t):
        self._rebase(i, t)
        self._rebase(j, t)
        d = self._image(self.x0[j] - self.x0[i])
        nvec = d / np.linalg.norm(d)
        ri, rj = self.radius[i], self.radius[j]
        mi, mj = self.mass[i], self.mass[j]
        g = (self.v0[i] - self.v0[j]) + np.cross(ri * self.omega[i] + rj * self.omega[j], nvec)
        gn = float(g @ nvec)
        if not gn > 0.0:
            self.skipped += 1
            return False
        e = self.e if gn > self.threshold else 1.0
        mstar = mi * mj / (mi + mj)
        gt = g - gn * nvec
        jimp = -(1.0 + e) * mstar * gn * nvec
        if self.rotation:
            jimp = jimp - (1.0 + self.beta) * (2.0 / 7.0) * mstar * gt
        self.v0[i] += jimp / mi
        self.v0[j] -= jimp / mj
        # leave receding in the stored numbers: a separation speed below a few ulps of the velocities is raised to it
        floor = 64.0 * np.finfo(float).eps * float(np.sum(np.abs(self.v0[[i, j]])) + np.sum(np.abs(self.acc[[i, j]])))
        after = float((self.v0[i] - self.v0[j]) @ nvec)
        if after > -floor:
            self.v0[i] -= (after + floor) * mstar / mi * nvec
            self.v0[j] += (after + floor) * mstar / mj * nvec
        if self.rotation:
            nxj = np.cross(nvec, jimp)
            self.omega[i] += ri * nxj / self.inertia[i]
            self.omega[j] += rj * nxj / self.inertia[j]
        self._set_drag(i)
        self._set_drag(j)
        self._separate_if_pressed(i, j, nvec)
        self._schedule_refresh(i, t)
        self._schedule_refresh(j, t)
        self.collision_count[i] += 1
        self.collision_count[j] += 1
        self.log.append((t, min(i, j), max(i, j)))
        return True

    def _separate_if_pressed(self, i, j, nvec):
        """Params.contact_duration: a pair that its accelerations press together leaves with a normal separation speed
        of at least A t_c / 2, A the relative normal acceleration towards each other at zero relative normal velocity
        (both particles moved to their centre-of-mass normal velocity before the drag is evaluated)."""
        if not self.contact_duration > 0.0:
            return
        mi, mj = self.mass[i], self.mass[j]
        mstar = mi * mj / (mi + mj)
        approach = float((self.v0[i] - self.v0[j]) @ nvec)
        if self.ballistic:
            press = float((self.acc[i] - self.acc[j]) @ nvec)
        else:
            vi = self.v0[i] - mstar / mi * approach * nvec
            vj = self.v0[j] + mstar / mj * approach * nvec
            press = float(((self.acc[i] - vi) / self.tau[i] - (self.acc[j] - vj) / self.tau[j]) @ nvec)
        wanted = 0.5 * press * self.contact_duration
        if press > 0.0 and -approach < wanted:
            self.v0[i] -= mstar / mi * (wanted + approach) * nvec
            self.v0[j] += mstar / mj * (wanted + approach) * nvec
            self._set_drag(i)
            self._set_drag(j)
            self.pressed += 1

    # ------------------------------------------------------------------ contact search
    def _bounds(self, pi, pj, T, S):
        """Per pair: relative speed bound Vb and relative acceleration bound Ab over [T, T + S]."""
        xi, vi = self.at(pi, np.full(len(pi), T))
        xj, vj = self.at(pj, np.full(len(pj), T))
        if self.ballistic:
            da = np.linalg.norm(self.acc[pj] - self.acc[pi], axis=1)
            vb = np.linalg.norm(vj - vi, axis=1) + da * S
            ab = da
        else:
            # v(s) = a + b exp(-s/tau), b = v(T) - a: |Dv| <= |Da| + |b_i| + |b_j|, |dDv/dt| <= |b_i|/tau_i + |b_j|/tau_j
            bi = np.linalg.norm(vi - self.acc[pi], axis=1)
            bj = np.linalg.norm(vj - self.acc[pj], axis=1)
            vb = np.linalg.norm(self.acc[pj] - self.acc[pi], axis=1) + bi + bj
            ab = bi / self.tau[pi] + bj / self.tau[pj]
        return xi, xj, vb, ab

    def _pair_f(self, i, j, shift, t):
        """F(t) = |Dx|² - sigma² and F'(t) for one pair (fixed image shift) at times t (array)."""
        xi, vi = self.at(np.full(t.shape, i), t)
        xj, vj = self.at(np.full(t.shape, j), t)
        d = xj - xi - shift
        sig = self.radius[i] + self.radius[j]
        return np.sum(d * d, axis=-1) - sig * sig, 2.0 * np.sum(d * (vj - vi), axis=-1)

    @staticmethod
    def _root_free(fa, fpa, fb, fpb, h, k):
        """True where F > 0 on the whole sub-interval is proven by the two quadratic lower bounds."""
        with np.errstate(divide="ignore", invalid="ignore"):
            kk = np.maximum(k, 1e-300)
            sf = np.where(fa > 0, (fpa + np.sqrt(fpa * fpa + 2.0 * kk * np.maximum(fa, 0))) / kk, 0.0)
            sb = np.where(fb > 0, (-fpb + np.sqrt(fpb * fpb + 2.0 * kk * np.maximum(fb, 0))) / kk, 0.0)
        return (fa > 0) & (fb > 0) & (sf + sb > h)

    def _first_root(self, i, j, shift, ta, tb, k, depth=0):
        """First root of F in (ta, tb] given F(ta) > 0; None if F > 0 throughout (as far as can be proven)."""
        t = np.linspace(ta, tb, SAMPLES + 1)
        f, fp = self._pair_f(i, j, shift, t)
        for q in range(SAMPLES):
            h = t[q + 1] - t[q]
            if f[q] <= 0.0:
                return t[q]
            if f[q + 1] <= 0.0:
                # a sign change: brentq gives a root r; it is the first if [t_q, r) is root free
                if f[q + 1] == 0.0:
                    r = t[q + 1]
                else:
                    r = brentq(lambda s: self._pair_f(i, j, shift, np.array([s]))[0][0], t[q], t[q + 1],
                               xtol=1e-22, rtol=1e-15, maxiter=500)
                fr, fpr = self._pair_f(i, j, shift, np.array([r]))
                sf = (fp[q] + math.sqrt(fp[q] ** 2 + 2.0 * k * f[q])) / k if k > 0 else (
                    math.inf if fp[q] >= 0 else f[q] / -fp[q])
                sb = (-fpr[0] + math.sqrt(fpr[0] ** 2 + 2.0 * k * max(fr[0], 0.0))) / k if k > 0 else math.inf
                if sf + sb >= r - t[q] or depth >= MAX_DEPTH or h <= 1e-15 * abs(t[q + 1]):
                    return r
                return self._first_root(i, j, shift, t[q], t[q + 1], k, depth + 1)
            if not self._root_free(f[q], fp[q], f[q + 1], fp[q + 1], h, k):
                if depth >= MAX_DEPTH or h <= 1e-15 * abs(t[q + 1]):
                    continue          # F > 0 at both ends of an interval of round-off size: a graze, not a contact
                r = self._first_root(i, j, shift, t[q], t[q + 1], k, depth + 1)
                if r is not None:
                    return r
        return None

    def earliest_contact(self, T, t_w):
        """(time, i, j) of the earliest approaching contact in [T, t_w), or None."""
        iu, ju = self.iu, self.ju
        if len(iu) == 0:
            return None
        S = t_w - T
        xi, xj, vb, ab = self._bounds(iu, ju, T, S)
        d = xj - xi
        dimg = self._image(d)
        dist = np.linalg.norm(dimg, axis=1)
        sig_all = self.sigma_pair
        cand = np.nonzero(dist - sig_all <= vb * S * (1.0 + 1e-9) + 1e-12 * sig_all)[0]
        if len(cand) == 0:
            return None
        pi, pj = iu[cand], ju[cand]
        shift = (d - dimg)[cand]
        sig = sig_all[cand]
        k = 2.0 * (vb[cand] ** 2 + (dist[cand] + vb[cand] * S) * ab[cand])
        # F and F' of every candidate at T
        vi_T = self.at(pi, np.full(len(pi), T))
        vj_T = self.at(pj, np.full(len(pj), T))
        dT = vj_T[0] - vi_T[0] - shift
        f0 = np.sum(dT * dT, axis=1) - sig * sig
        fp0 = 2.0 * np.sum(dT * (vj_T[1] - vi_T[1]), axis=1)
        touching = f0 <= TOUCH * sig * sig
        best = None
        now = np.nonzero(touching & (fp0 < 0.0))[0]
        if len(now):
            q = now[np.lexsort((pj[now], pi[now]))[0]]
            return (T, int(pi[q]), int(pj[q]))
        # receding (or resting) touching pairs: F' cannot turn negative before F'/K
        with np.errstate(divide="ignore", invalid="ignore"):
            t_start = np.where(touching, T + np.where(k > 0, fp0 / k, np.inf), T)
        live = t_start < t_w
        # sample every live candidate over [t_start, t_w]; only pairs whose samples do not prove F > 0 go on
        lin = np.linspace(0.0, 1.0, SAMPLES + 1)
        ts = t_start[:, None] + (t_w - t_start)[:, None] * lin[None, :]
        ts = np.where(live[:, None], ts, T)
        xa, va = self.at(np.broadcast_to(pi[:, None], ts.shape), ts)
        xb, vbb = self.at(np.broadcast_to(pj[:, None], ts.shape), ts)
        dd = xb - xa - shift[:, None, :]
        f = np.sum(dd * dd, axis=-1) - (sig * sig)[:, None]
        fp = 2.0 * np.sum(dd * (vbb - va), axis=-1)
        h = (t_w - t_start)[:, None] / SAMPLES
        free = self._root_free(f[:, :-1], fp[:, :-1], f[:, 1:], fp[:, 1:], h, k[:, None])
        suspicious = np.nonzero(live & ~np.all(free, axis=1))[0]
        for q in suspicious:
            i, j = int(pi[q]), int(pj[q])
            if not f[q, 0] > 0.0:
                raise BruteForceError(f"pair ({i}, {j}) at t = {T!r}: touching or overlapping (F = {f0[q]!r}) and "
                                      f"not receding enough to separate (F' = {fp0[q]!r}): a persistent contact, "
                                      "whose motion the reference does not define")
            if best is not None and t_start[q] >= best[0]:
                continue
            r = self._first_root(i, j, shift[q], float(t_start[q]), t_w, float(k[q]))
            if r is not None and r < t_w and (best is None or r < best[0]):
                best = (r, i, j)
        return best

    # ------------------------------------------------------------------ the loop
    def _cap(self, T):
        """A window length over which no pair can move (relative to each other) by more than cap_fraction (default a
        quarter) of the smallest sigma. Changing it changes every sampling point, not the answer."""
        _, _, vb, _ = self._bounds(self.iu, self.ju, T, 0.0)
        vmax = float(vb.max()) if len(vb) else 0.0
        if self.ballistic:
            da = float(np.linalg.norm(self.acc[self.ju] - self.acc[self.iu], axis=1).max()) if len(vb) else 0.0
        else:
            da = 0.0
        smin = float(self.diameter.min())
        cap = math.inf
        if vmax > 0:
            cap = self.cap_fraction * smin / vmax
        if da > 0:
            cap = min(cap, math.sqrt(2.0 * self.cap_fraction * smin / da))
        return cap

    def run(self, t_end, max_events=10 ** 7):
        """Advance to t_end (events at exactly t_end are left for later). Returns self."""
        T = self.t
        if self.coherent:
            self.t_stop = float(t_end)
            for i in range(self.n):
                self._schedule_exit(i, T)
        events = 0
        while True:
            te = float(min(self.t_eddy.min(), self.t_refresh.min()))
            t_w = min(te, t_end, T + self._cap(T))
            hit = self.earliest_contact(T, t_w)
            if hit is not None and hit[0] < t_w:
                tc, i, j = hit
                self._collide(i, j, tc)
                T = tc
            elif t_w == te and te < t_end:
                for i in np.nonzero((self.t_eddy == te) | (self.t_refresh == te))[0]:
                    self._rebase(int(i), te)
                    if self.t_eddy[i] <= self.t_refresh[i]:
                        self._new_eddy(int(i), te)     # an eddy change sets the drag too
                    else:
                        self._refresh(int(i), te)
                T = te
            elif t_w >= t_end:
                break
            else:
                T = t_w
            events += 1
            if events > max_events:
                raise BruteForceError("too many events")
        self.t = t_end
        return self

    # ------------------------------------------------------------------ observing
    def state(self):
        """Positions (unwrapped), velocities, angular velocities at the current time."""
        x, v = self.at(np.arange(self.n), np.full(self.n, self.t))
        x = x + self.origin
        return x, v, self.omega.copy()

    def log_array(self):
        out = np.zeros(len(self.log), dtype=[("time", "f8"), ("i", "i8"), ("j", "i8")])
        for q, row in enumerate(self.log):
            out[q] = row
        return out


def min_pair_distance_ratio(positions, diameters, lateral_period=None, vertical_period=None):
    """min over all pairs of |x_j - x_i| / (r_i + r_j), minimum periodic images; O(N²) (plain numpy)."""
    x = np.asarray(positions, float)
    d = np.asarray(diameters, float)
    n = len(d)
    per = np.array([lateral_period or 0.0, vertical_period or 0.0, lateral_period or 0.0])
    best = math.inf
    for i in range(n - 1):
        dx = x[i + 1:] - x[i]
        for c in range(3):
            if per[c] > 0:
                dx[:, c] -= per[c] * np.round(dx[:, c] / per[c])
        r = np.sqrt(np.sum(dx * dx, axis=1)) / (0.5 * (d[i] + d[i + 1:]))
        best = min(best, float(r.min()))
    return best


def energy(mass, inertia, v, omega):
    """Kinetic plus rotational energy (J)."""
    return 0.5 * float(np.sum(mass * np.sum(v * v, axis=1))) + 0.5 * float(np.sum(inertia * np.sum(omega ** 2, axis=1)))


# ---------------------------------------------------------------------------- coherent eddies: the partition
class Partition:
    """The coherent eddies' partition (Params.eddy_model = "coherent"), written out again from its definition:

    homogeneous turbulence: generation g = floor(t / T + phi) over times [(g - phi) T, (g + 1 - phi) T);
    decaying turbulence: g = floor(ln(y/M - xi0) / ln(1 + C/n) + phi), the layer of heights
        M (xi0 + (1 + C/n)^(g - phi)) .. M (xi0 + (1 + C/n)^(g + 1 - phi)), with the turbulence of its lower height;
    cell side L = (2k/3)^(1/2) T_I of the generation, or W / max(1, round(W / L)) on an axis of period W;
    cell index floor((x - u L) / L) per axis, y taken in the frame moving with the mean flow (y - V t), u the
    generation's offsets; velocity (sqrt(var_lat) z0, V + sqrt(var_str) z1, sqrt(var_lat) z2), z the normals of the
    cell (index modulo the cells per period).

    Shared inputs (data, not algorithm): the random stream (engine.rng.partition_key / partition_phase /
    generation_offsets / cell_normals) and the flow's variances and T_I (engine.flow.turbulence_at)."""

    def __init__(self, params, seed):
        self.p = params
        self.flow = flow_tuple(params)
        self.key = np.uint64(partition_key(np.uint64(seed)))
        self.phase = float(partition_phase(self.key)) if params.eddy_start == "stationary" else 0.0
        self.periods = [params.lateral_period or 0.0, params.vertical_period or 0.0, params.lateral_period or 0.0]
        self.homogeneous = params.turbulence_model == "homogeneous"
        self.q = 1.0 + params.eddy_time_constant / params.decay_exponent

    def generation(self, y, t):
        if self.homogeneous:
            return int(math.floor(t / self.p.homogeneous_eddy_lifetime + self.phase))
        s = y / self.p.grid_mesh - self.p.decay_origin
        return int(math.floor(math.log(s) / math.log(self.q) + self.phase))

    def scales(self, g):
        """(var_lat, var_str, sides (3), cells per period (3; 0 open), (y_lo, y_hi), (t_lo, t_hi)) of generation g."""
        if self.homogeneous:
            T = self.p.homogeneous_eddy_lifetime
            y_ref, ys, ts = 0.0, (-math.inf, math.inf), ((g - self.phase) * T, (g + 1 - self.phase) * T)
        else:
            M, xi0 = self.p.grid_mesh, self.p.decay_origin
            ys = (M * (xi0 + self.q ** (g - self.phase)), M * (xi0 + self.q ** (g + 1 - self.phase)))
            y_ref, ts = ys[0], (-math.inf, math.inf)
        var_lat, var_str, k, eps, t_i = turbulence_at(self.flow, y_ref)
        length = math.sqrt(2.0 * k / 3.0) * t_i
        sides, counts = [], []
        for W in self.periods:
            m = max(1, int(round(W / length))) if W > 0 else 0
            sides.append(W / m if m else length)
            counts.append(m)
        return var_lat, var_str, sides, counts, ys, ts

    def cell(self, g, x, t):
        """Unwrapped lattice indices of the cell of generation g holding the absolute point x (3,) at time t."""
        _, _, sides, _, _, _ = self.scales(g)
        u = generation_offsets(self.key, np.int64(g))
        pos = [x[0], x[1] - self.p.mean_flow * t, x[2]]
        return tuple(int(math.floor((pos[c] - u[c] * sides[c]) / sides[c])) for c in range(3))

    def identity(self, g, idx):
        _, _, _, counts, _, _ = self.scales(g)
        return (g,) + tuple(i % m if m else i for i, m in zip(idx, counts))

    def velocity(self, g, idx):
        var_lat, var_str, _, counts, _, _ = self.scales(g)
        ident = self.identity(g, idx)
        z = cell_normals(self.key, np.int64(ident[0]), np.int64(ident[1]), np.int64(ident[2]), np.int64(ident[3]))
        return np.array([math.sqrt(var_lat) * z[0], self.p.mean_flow + math.sqrt(var_str) * z[1],
                         math.sqrt(var_lat) * z[2]])

    def at(self, x, t):
        """(identity, velocity) of the eddy at the absolute point x and time t."""
        g = self.generation(x[1], t)
        idx = self.cell(g, x, t)
        return self.identity(g, idx), self.velocity(g, idx)

    def bounds(self, g, idx):
        """The cell's box: lower and upper corners (absolute, y at t = 0: add V t) and the layer's heights / times."""
        _, _, sides, _, ys, ts = self.scales(g)
        u = generation_offsets(self.key, np.int64(g))
        lo = np.array([(u[c] + idx[c]) * sides[c] for c in range(3)])
        return lo, lo + np.array(sides), ys, ts

    def share_probability(self, r, g=None):
        """The closed form: probability that two points at separation r (3,) at the same time (same generation) lie
        in the same cell, prod_i max(0, 1 - |r_i| / l_i) (minimum image on a periodic axis; 1 on an axis with one
        cell per period)."""
        _, _, sides, counts, _, _ = self.scales(0 if g is None else g)
        p = 1.0
        for c in range(3):
            d = r[c]
            if counts[c]:
                if counts[c] == 1:
                    continue
                d -= self.periods[c] * round(d / self.periods[c])
            p *= max(0.0, 1.0 - abs(d) / sides[c])
        return p
