"""A brute-force reference for the stepped collision detection (Params.collision_detection = "stepped"; test helper,
plain numpy, no numba kernels).

The paper's detection (its section 3) written out slowly, independently of engine/stepped.py and engine/neighbours.py:

    for each step [t_n, t_n + dt), t_n = n dt:
        every particle's detection line: its position and velocity at t_n on its exact trajectory, c = x0 + u_p s
        neighbour pairs from the full minimum-image distance matrix (no cell list), by the rule:
            "kN": each particle's N nearest (the union of the pairs both ways),
            "rX": every pair closer than X times the largest diameter,
            "reach": every pair closer than r_i + r_j + (s_i + s_j) dt, s a particle's speed relative to the mean
                velocity (the pairs that can meet on straight lines within the step)
        pairs closer than sigma at t_n (by more than 1e-9 sigma): contacts an earlier step missed, counted with
            the deepest overlap relative to sigma
        for each neighbour pair: the first time in the step at which the two straight lines come within sigma while
            approaching (the smaller root of |Dx + Du s| = sigma, in the cancellation-free form), queued with the
            particles' own events (eddy changes, drag refreshes) of the step
        events in time order: a contact moves both particles to it on their exact trajectories and applies the impulse
            along their actual line of centres (skipped if they are not approaching there); the two get new detection
            lines from there with their new velocities and are predicted again against their neighbours for the rest
            of the step (not against each other); an own event leaves the detection lines as they are

The trajectories, the eddies, the drag law and the impulse are those of the exact engine's brute-force reference
(tests/engine/brute_force.py, itself written independently of the engine), used here through its public pieces, so
that a difference between this and the engine is a difference of the stepped detection.
"""

from __future__ import annotations

import heapq
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from brute_force import BruteForce  # noqa: E402

OVERLAP = 1e-9            # of sigma: closer than sigma by more than this at a step start is a missed contact


class SteppedReference:
    """All particles of a run with stepped detection; same inputs as Simulation.from_arrays. Params give the step
    (collision_step) and the rule (collision_neighbours)."""

    def __init__(self, params, positions, velocities, diameters, densities, seed=0):
        self.params = params
        self.bf = BruteForce(params, positions, velocities, diameters, densities, seed=seed)
        self.n = self.bf.n
        self.dt = float(params.collision_step)
        self.rule = str(params.collision_neighbours)
        self.t = 0.0
        self.step_index = 0
        self.missed = 0
        self.deepest = 0.0
        self.log = []
        self.skipped = 0
        self.candidate_pairs = 0
        # the step in progress
        self._queue = None
        self._step_end = 0.0

    # ------------------------------------------------------------------ one step's detection
    def _separations(self, x):
        """Minimum-image separations x_j - x_i (N, N, 3) and distances (N, N)."""
        d = self.bf._image(x[None, :, :] - x[:, None, :])
        return d, np.sqrt(np.sum(d * d, axis=-1))

    def _separations_of(self, x, pi, pj):
        return self.bf._image(x[pj] - x[pi])

    def _neighbour_pairs(self, dist, u):
        n = self.n
        d_max = float(self.bf.diameter.max())
        iu, ju = np.triu_indices(n, 1)
        if self.rule == "reach":
            speed = np.sqrt(np.sum((u - u.mean(axis=0)) ** 2, axis=1))
            reach = self.bf.radius * (1.0 + 1e-9) + speed * self.dt
            keep = dist[iu, ju] <= reach[iu] + reach[ju]
            return set(zip(iu[keep].tolist(), ju[keep].tolist()))
        if self.rule.startswith("r"):
            radius = float(self.rule[1:]) * d_max
            keep = dist[iu, ju] <= radius
            return set(zip(iu[keep].tolist(), ju[keep].tolist()))
        k = min(int(self.rule[1:]), n - 1)
        masked = dist + np.diag(np.full(n, np.inf))
        nearest = np.argsort(masked, axis=1, kind="stable")[:, :k]
        return {(min(i, int(j)), max(i, int(j))) for i in range(n) for j in nearest[i]}

    def _contact(self, i, j, t):
        """The first time in [t, step end) at which the detection lines of i and j come within sigma while approaching;
        None if none."""
        xi = self.xb[i] + self.ub[i] * (t - self.tb[i])
        xj = self.xb[j] + self.ub[j] * (t - self.tb[j])
        dx = self.bf._image(xj - xi)
        du = self.ub[j] - self.ub[i]
        sigma = self.bf.radius[i] + self.bf.radius[j]
        b = float(dx @ du)
        if not b < 0.0:
            return None
        c = float(dx @ dx) - sigma * sigma
        if c <= 0.0:
            return t
        disc = b * b - float(du @ du) * c
        if disc < 0.0:
            return None
        tc = t + c / (math.sqrt(disc) - b)
        return tc if tc < self._step_end else None

    def _push_contact(self, i, j, t):
        tc = self._contact(i, j, t)
        if tc is not None:
            heapq.heappush(self._queue, (tc, 0, i, j, self.version[i], self.version[j]))

    def _push_own(self, i):
        t_own = float(min(self.bf.t_eddy[i], self.bf.t_refresh[i]))
        if t_own < self._step_end:
            heapq.heappush(self._queue, (t_own, 1, i, -1, self.own_version[i], 0))

    def _start_step(self):
        bf = self.bf
        t0 = self.step_index * self.dt
        self._step_end = (self.step_index + 1) * self.dt
        self.step_index += 1
        idx = np.arange(self.n)
        x, u = bf.at(idx, np.full(self.n, t0))
        self.xb, self.ub, self.tb = x.copy(), u.copy(), np.full(self.n, t0)
        _, dist = self._separations(x)
        sigma = bf.radius[:, None] + bf.radius[None, :]
        iu, ju = np.triu_indices(self.n, 1)
        depth = (sigma[iu, ju] - dist[iu, ju]) / sigma[iu, ju]
        over = depth > OVERLAP
        self.missed += int(over.sum())
        if over.any():
            self.deepest = max(self.deepest, float(depth[over].max()))
        pairs = self._neighbour_pairs(dist, u)
        self.candidate_pairs += len(pairs)
        self.neighbours = [set() for _ in range(self.n)]
        for i, j in pairs:
            self.neighbours[i].add(j)
            self.neighbours[j].add(i)
        self.version = np.zeros(self.n, np.int64)       # detection lines: bump at collisions
        self.own_version = np.zeros(self.n, np.int64)   # own-event schedule: bumps at own events and collisions
        self._queue = []
        if pairs:
            # the same closed form as _contact, for all the step's pairs at once
            pi, pj = np.array(sorted(pairs)).T
            dx = self._separations_of(x, pi, pj)
            du = u[pj] - u[pi]
            sig = bf.radius[pi] + bf.radius[pj]
            b = np.sum(dx * du, axis=1)
            c = np.sum(dx * dx, axis=1) - sig * sig
            disc = b * b - np.sum(du * du, axis=1) * c
            with np.errstate(divide="ignore", invalid="ignore"):
                tc = np.where(c <= 0.0, t0, t0 + c / (np.sqrt(np.maximum(disc, 0.0)) - b))
            hit = (b < 0.0) & ((c <= 0.0) | (disc >= 0.0)) & (tc < self._step_end)
            for q in np.nonzero(hit)[0]:
                heapq.heappush(self._queue, (float(tc[q]), 0, int(pi[q]), int(pj[q]), 0, 0))
        for i in range(self.n):
            self._push_own(i)

    # ------------------------------------------------------------------ the loop
    def run(self, t_end):
        """Advance to t_end (events at t_end and later are left for later). Returns self."""
        bf = self.bf
        while True:
            if self._queue is None or not self._queue:
                # nothing left in the step in progress: the next step, if it starts before t_end
                if self._queue is not None and self._step_end >= t_end:
                    break
                self._start_step()
                continue
            t, kind, i, j, vi, vj = self._queue[0]
            if t >= t_end:
                break
            heapq.heappop(self._queue)
            if kind == 1:
                if self.own_version[i] != vi:
                    continue
                bf._rebase(i, t)
                if bf.t_eddy[i] <= bf.t_refresh[i]:
                    bf._new_eddy(i, t)
                else:
                    bf._refresh(i, t)
                self.own_version[i] += 1
                self._push_own(i)
                continue
            if self.version[i] != vi or self.version[j] != vj:
                continue
            if not bf._collide(i, j, t):
                self.skipped += 1
                continue
            self.log.append((t, min(i, j), max(i, j)))
            for q in (i, j):
                self.version[q] += 1
                self.own_version[q] += 1
                self.xb[q] = bf.x0[q]
                self.ub[q] = bf.v0[q]
                self.tb[q] = t
            for q, other in ((i, j), (j, i)):
                for r in sorted(self.neighbours[q]):
                    if r != other:
                        self._push_contact(min(q, r), max(q, r), t)
                self._push_own(q)
        self.t = t_end
        return self

    def log_array(self):
        out = np.zeros(len(self.log), dtype=[("time", "f8"), ("i", "i8"), ("j", "i8")])
        for q, row in enumerate(self.log):
            out[q] = row
        return out
