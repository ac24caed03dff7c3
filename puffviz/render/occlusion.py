"""Which of a puff's points can show at least one pixel: the depth test done ahead, on the CPU, so that the renderer
is handed only those.

A large puff drawn as flat points of a whole number of pixels (``PuffView(spheres=False)``) hides most of its
particles behind nearer ones: of 100,000 copper particles at 1024 x 576 pixels, about 15,000 show a pixel. A software
renderer (Mesa's llvmpipe, where there is no GPU) spends its time per point more than per pixel, so drawing only
those points gives the same picture in less time (``puffviz bench --sections app`` measures the frame rate).

Why the picture is the same. An opaque point of side s pixels, drawn without anti-aliasing at window position
(x, y), covers the s x s pixels whose centres (c + 1/2, r + 1/2) lie in [x - s/2, x + s/2) x [y - s/2, y + s/2): the
columns floor(x + 1/2 - s/2) .. that + s - 1, the same rows from y. It has one colour and one depth over that square.
With the depth test, a pixel shows the nearest point covering it, so a point all of whose pixels are covered by
strictly nearer points changes nothing when it is left out. This module finds the others, conservatively:

- the renderer places a point a little differently from this module's double-precision projection: it computes in
  single precision and snaps positions to 1/256 pixel. So a point within ``SHIFT`` pixels of a change of its square
  (a rare case) covers nothing for sure and is tested on every pixel it might cover;
- the nearest depth of every pixel is taken over the other points' squares, and a point is kept if some pixel of
  its square has no point nearer than its own depth minus ``DEPTH_SLACK`` (window depth in [0, 1]; the depth buffer
  holds 24 bits, so a slack of many of its steps keeps every point that a tie or a rounding could let win).

So the culled picture is the same picture: in the tests, pixel for pixel, with margins of 0.01 pixel and 1e-6. (With
0.001 pixel, 3 to 12 of the 590,000 pixels of a 100,000-particle copper frame differed; with none, the tests fail.)

Points behind the camera or outside the depth range are kept (the renderer clips them itself). The renderer clips
a point whole where its centre lies outside the viewport, whatever part of its square lies inside: such a point is
left out and hides nothing, and one within ``SHIFT`` of the edge is kept and hides nothing.

The projection here is in double precision, the renderer's in single precision on coordinates shifted and scaled
to the data's bounds (``PuffView`` asks VTK for that always, not only where VTK guesses it is needed): a puff 4.3 m
up and 0.5 mm wide would otherwise be drawn at positions rounded to a third of a pixel, far beyond ``SHIFT``.

Shaded spheres (``spheres=True``) are not culled this way: a sphere impostor leaves the corners of its square and
varies its depth over it, so a point behind it may show at a corner.
"""

from __future__ import annotations

import math

import numba
import numpy as np

SHIFT = 0.01          # pixels: how far the renderer may place a point from this projection (docstring)
DEPTH_SLACK = 1e-6    # window depth (0 .. 1): far above the 24-bit depth buffer's step of 6e-8


@numba.njit(cache=True, nogil=True)
def visible_points(x, y, z, side, width, height, shift, depth_slack, keep):
    """Indices (into ``keep``, their count returned) of the points that may show a pixel (module docstring).

    x, y: window coordinates of the points in pixels (x right, y up, from the viewport's corner); z: window depth
    (0 near, 1 far; NaN: not projected); side: the points' side in pixels (a whole number).

    A point's square starts at its anchor (floor(x + 1/2 - side/2), the same in y). Points within ``shift`` of a
    change of anchor, and points not projected or outside the depth range, are kept and hide nothing; the others
    cover their square for sure. Then, over the anchors' bounding box: the nearest depth of each anchor (one write a
    point), the nearest depth of each pixel (a side-wide minimum over the anchors that cover it), and for each
    anchor the farthest of those over its square (a side-wide maximum over the viewport's pixels), so that a point
    needs one look: it is kept if that farthest depth is no nearer than its own depth minus ``depth_slack``."""
    n = x.shape[0]
    half = 0.5 - 0.5 * side
    ax = np.empty(n, np.int64)
    ay = np.empty(n, np.int64)
    regular = np.zeros(n, np.bool_)
    x_lo = width
    x_hi = -side
    y_lo = height
    y_hi = -side
    for i in range(n):
        zi = z[i]
        if not (zi >= 0.0 and zi <= 1.0):
            continue
        if not (shift <= x[i] <= width - shift and shift <= y[i] <= height - shift):
            continue      # its centre is outside the viewport, or may be: the renderer may clip it whole
        u = x[i] + half
        v = y[i] + half
        a = math.floor(u)
        b = math.floor(v)
        if u - a < shift or u - a > 1.0 - shift or v - b < shift or v - b > 1.0 - shift:
            continue
        a = int(a)
        b = int(b)
        ax[i] = a
        ay[i] = b
        regular[i] = True
        x_lo = min(x_lo, a)
        x_hi = max(x_hi, a)
        y_lo = min(y_lo, b)
        y_hi = max(y_hi, b)
    m = 0
    # anchors a in [x_lo, x_hi] and pixels p in [x_lo, x_hi + side - 1], stored at a - x_lo + pad (pad = side - 1
    # on both sides, so that the side-wide windows need no bounds), and in y alike
    pad = side - 1
    nx = max(x_hi - x_lo + 1, 0) + 2 * pad
    ny = max(y_hi - y_lo + 1, 0) + 2 * pad
    x_lo -= pad
    y_lo -= pad
    anchor = np.full((ny, nx), np.inf, np.float32)
    pixel = np.full((ny, nx), np.inf, np.float32)
    if nx > 2 * pad:
        for i in range(n):
            if regular[i]:
                r = ay[i] - y_lo
                c = ax[i] - x_lo
                if z[i] < anchor[r, c]:
                    anchor[r, c] = z[i]
        # nearest depth of each pixel: the minimum over the anchors q in [p - side + 1, p], along x then along y
        rows = np.full((ny, nx), np.inf, np.float32)
        for r in range(ny):
            for c in range(pad, nx):
                best = anchor[r, c]
                for k in range(1, side):
                    best = min(best, anchor[r, c - k])
                rows[r, c] = best
        for r in range(pad, ny):
            for c in range(nx):
                best = rows[r, c]
                for k in range(1, side):
                    best = min(best, rows[r - k, c])
                pixel[r, c] = best
        # pixels outside the viewport show nothing
        for r in range(ny):
            if not 0 <= r + y_lo < height:
                pixel[r, :] = -np.inf
        for c in range(nx):
            if not 0 <= c + x_lo < width:
                pixel[:, c] = -np.inf
        # the farthest nearest depth over each anchor's square: the maximum over p in [a, a + side - 1]
        for r in range(ny):
            for c in range(nx - pad):
                best = pixel[r, c]
                for k in range(1, side):
                    best = max(best, pixel[r, c + k])
                rows[r, c] = best
        for r in range(ny - pad):
            for c in range(nx):
                best = rows[r, c]
                for k in range(1, side):
                    best = max(best, rows[r + k, c])
                anchor[r, c] = best
    for i in range(n):
        zi = z[i]
        z32 = np.float32(zi)       # as the depth tables hold it
        if regular[i]:
            shows = anchor[ay[i] - y_lo, ax[i] - x_lo] >= z32 - depth_slack
        elif not (zi >= 0.0 and zi <= 1.0):
            shows = True
        elif x[i] < -shift or x[i] > width + shift or y[i] < -shift or y[i] > height + shift:
            shows = False     # its centre is outside the viewport: the renderer clips it whole
        else:
            # near a change of anchor: every pixel of the squares it may cover, within the viewport
            u = x[i] + half
            v = y[i] + half
            c0 = max(int(math.floor(u - shift)), 0)
            c1 = min(int(math.floor(u + shift)) + side - 1, width - 1)
            r0 = max(int(math.floor(v - shift)), 0)
            r1 = min(int(math.floor(v + shift)) + side - 1, height - 1)
            shows = False
            for r in range(r0, r1 + 1):
                for c in range(c0, c1 + 1):
                    rr = r - y_lo
                    cc = c - x_lo
                    if rr < 0 or rr >= ny or cc < 0 or cc >= nx or pixel[rr, cc] >= z32 - depth_slack:
                        shows = True
        if shows:
            keep[m] = i
            m += 1
    return m


@numba.njit(cache=True, nogil=True)
def window_coordinates(points, matrix, width, height):
    """Window x, y (pixels from the viewport's lower left corner) and depth (0 .. 1; NaN behind the camera) of
    ``points`` (N, 3) under the 4 x 4 world-to-clip ``matrix`` (VTK's composite projection, depth range -1 .. 1), for
    a viewport of width x height pixels. A viewport starts at a whole pixel of the window, so these give the same
    squares as window coordinates."""
    n = points.shape[0]
    x = np.empty(n)
    y = np.empty(n)
    z = np.empty(n)
    for i in range(n):
        p0 = np.float64(points[i, 0])
        p1 = np.float64(points[i, 1])
        p2 = np.float64(points[i, 2])
        w = matrix[3, 0] * p0 + matrix[3, 1] * p1 + matrix[3, 2] * p2 + matrix[3, 3]
        if not w > 0.0:
            x[i] = np.nan
            y[i] = np.nan
            z[i] = np.nan
            continue
        inv = 1.0 / w
        x[i] = ((matrix[0, 0] * p0 + matrix[0, 1] * p1 + matrix[0, 2] * p2 + matrix[0, 3]) * inv + 1.0) * (0.5 * width)
        y[i] = ((matrix[1, 0] * p0 + matrix[1, 1] * p1 + matrix[1, 2] * p2 + matrix[1, 3]) * inv + 1.0) * (0.5 * height)
        z[i] = ((matrix[2, 0] * p0 + matrix[2, 1] * p1 + matrix[2, 2] * p2 + matrix[2, 3]) * inv + 1.0) * 0.5
    return x, y, z


@numba.njit(cache=True, nogil=True)
def merged(sorted_indices, count, extra):
    """The first ``count`` of ``sorted_indices`` (ascending, distinct) with the indices of ``extra`` (a few, in any
    order, repeats allowed) among them: ascending and distinct, as numpy's union1d gives them, in one pass."""
    extra = np.sort(extra)
    out = np.empty(count + extra.shape[0], np.int64)
    m = 0
    k = 0
    for q in range(count):
        v = sorted_indices[q]
        while k < extra.shape[0] and extra[k] <= v:
            if extra[k] < v and (m == 0 or out[m - 1] != extra[k]):
                out[m] = extra[k]
                m += 1
            k += 1
        out[m] = v
        m += 1
    while k < extra.shape[0]:
        if m == 0 or out[m - 1] != extra[k]:
            out[m] = extra[k]
            m += 1
        k += 1
    return out[:m]


class Occlusion:
    """The scratch of :func:`visible_points` for one viewport, kept between frames."""

    def __init__(self):
        self._keep = np.empty(0, np.int64)

    def visible(self, points, matrix, size, side) -> np.ndarray:
        """Indices of ``points`` (N, 3) that may show a pixel in a viewport of ``size`` pixels under ``matrix``
        (see :func:`window_coordinates`), for points of ``side`` pixels; ascending, so the drawing order is kept.

        The points at the puff's extremes along each axis are kept too, shown or not (a hidden point drawn changes
        no pixel): the bounds of what is drawn, which VTK's camera resets and clipping ranges read, are then the
        whole puff's."""
        width, height = int(size[0]), int(size[1])
        points = np.asarray(points)
        n = len(points)
        if n == 0:
            return np.zeros(0, np.int64)
        if self._keep.shape[0] < n:
            self._keep = np.empty(n, np.int64)
        x, y, z = window_coordinates(points, np.asarray(matrix, dtype=np.float64), width, height)
        m = visible_points(x, y, z, int(side), width, height, SHIFT, DEPTH_SLACK, self._keep)
        extremes = np.concatenate([np.argmin(points, axis=0), np.argmax(points, axis=0)])
        return merged(self._keep, m, extremes.astype(np.int64))


def warm() -> None:
    """Compile (or load from numba's cache) the kernels, on one point: a first start does this in the background
    (puffviz/app/warmup.py), so that the first large puff's picture does not wait for it."""
    Occlusion().visible(np.zeros((1, 3), np.float32), np.eye(4), (8, 8), 3)
