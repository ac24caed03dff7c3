"""Culling hidden points (puffviz.render.occlusion, PuffView(cull_hidden=True)).

Two references that are not the culling code:
- a brute-force depth test over the points' squares (every point paints its side x side pixels, the nearest depth
  of each pixel is kept): with no margins (shift 0, slack 0) the kernel must keep exactly the points that are nearest
  at one of their pixels, ties included;
- the renderer itself: the picture drawn from the culled points must be the picture drawn from all of them, pixel
  for pixel (the margins exist so that the renderer's own rounding of positions and depths cannot make a dropped
  point show), while far fewer points are drawn.
"""

import numpy as np
import pytest

from puffviz.render.occlusion import visible_points, window_coordinates


def brute_force_visible(x, y, z, side, width, height):
    nearest = np.full((height, width), np.inf)
    squares = []
    for xi, yi, zi in zip(x, y, z):
        c0 = int(np.floor(xi + 0.5 - side / 2))
        r0 = int(np.floor(yi + 0.5 - side / 2))
        cols = [c for c in range(c0, c0 + side) if 0 <= c < width]
        rows = [r for r in range(r0, r0 + side) if 0 <= r < height]
        squares.append((rows, cols))
        for r in rows:
            for c in cols:
                nearest[r, c] = min(nearest[r, c], zi)
    return np.array([any(nearest[r, c] == zi for r in rows for c in cols) for (rows, cols), zi in zip(squares, z)])


@pytest.mark.parametrize("side", [1, 2, 3, 4])
def test_kernel_keeps_exactly_the_points_nearest_at_one_of_their_pixels(side):
    rng = np.random.default_rng(side)
    width, height, n = 40, 30, 1500
    # a dense blob that runs over the viewport's edges, with depths on a coarse grid so that ties occur
    x = rng.normal(20, 9, n)
    y = rng.normal(15, 7, n)
    z = rng.integers(0, 200, n) / 200.0
    keep = np.empty(n, np.int64)
    m = visible_points(x, y, z, side, width, height, 0.0, 0.0, keep)
    expected = np.flatnonzero(brute_force_visible(x, y, z, side, width, height))
    np.testing.assert_array_equal(keep[:m], expected)
    assert 0.1 * n < m < 0.9 * n        # the case hides some points and shows others


def test_kernel_margins_keep_more_and_never_fewer():
    rng = np.random.default_rng(7)
    width, height, n = 40, 30, 1500
    x, y, z = rng.normal(20, 6, n), rng.normal(15, 5, n), rng.random(n)
    keep = np.empty(n, np.int64)
    exact = set(keep[:visible_points(x, y, z, 3, width, height, 0.0, 0.0, keep)])
    wide = set(keep[:visible_points(x, y, z, 3, width, height, 0.01, 1e-6, keep)])
    assert exact <= wide and len(wide) < n
    # points behind the camera (NaN) or beyond the depth range are kept for the renderer to clip
    z[:5] = np.nan
    z[5:10] = 1.5
    kept = set(keep[:visible_points(x, y, z, 3, width, height, 0.01, 1e-6, keep)])
    assert set(range(10)) <= kept


def test_window_coordinates_are_the_projection():
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(50, 3)).astype(np.float32)
    matrix = rng.normal(size=(4, 4))
    matrix[3] = [0.1, 0.2, 0.05, 5.0]          # w > 0 for these points
    x, y, z = window_coordinates(pts, matrix, 200, 100)
    clip = np.c_[pts.astype(np.float64), np.ones(50)] @ matrix.T
    ndc = clip[:, :3] / clip[:, 3:]
    np.testing.assert_allclose(x, (ndc[:, 0] + 1) * 100, rtol=1e-12)
    np.testing.assert_allclose(y, (ndc[:, 1] + 1) * 50, rtol=1e-12)
    np.testing.assert_allclose(z, (ndc[:, 2] + 1) * 0.5, rtol=1e-12)


class _Snap:
    def __init__(self, pos, t=0.1):
        n = len(pos)
        self.time = t
        self.position = pos
        self.velocity = np.zeros((n, 3))
        self.collision_count = np.arange(n) % 3
        self.species = np.zeros(n, np.int64)


@pytest.mark.parametrize("compare", [False, True])
def test_culled_picture_is_the_full_picture(compare):
    from puffviz.render.view import PuffView

    rng = np.random.default_rng(11)
    n = 30_000
    snaps = [_Snap(np.c_[rng.normal(0, 0.004, n), 0.5 + rng.normal(0, 0.004, n), rng.normal(0, 0.004, n)])
             for _ in range(2 if compare else 1)]
    kw = dict(title="occlusion", grid_mesh=0.0254, stations=(20,), size=(480, 270), spheres=False, compare=compare)
    if compare:
        kw["labels"] = ["left", "right"]
    with PuffView(cull_hidden=False, **kw) as full, PuffView(cull_hidden=True, **kw) as culled:
        for azimuth, zoom in ((35.0, 1.0), (-60.0, 2.5), (170.0, 0.6)):
            pictures = []
            for view in (full, culled):
                view.set_camera(azimuth=azimuth, zoom=zoom)
                view.update(snaps if compare else snaps[0])
                pictures.append(view.screenshot())
            differ = np.any(pictures[0] != pictures[1], axis=2)
            assert differ.sum() == 0, f"azimuth {azimuth}, zoom {zoom}: {differ.sum()} pixels differ"
            for vp in culled.views:
                assert vp.mesh.n_points == n
                assert vp.drawn.n_points < 0.7 * n, vp.drawn.n_points
        # a camera moved without an update is culled for anew at the next render
        for view in (full, culled):
            view.plotter.camera.Azimuth(90.0)
        assert np.array_equal(full.render() or full.read(), culled.render() or culled.read())


def test_spheres_are_not_culled():
    from puffviz.render.view import PuffView

    with PuffView(title="t", grid_mesh=0.0254, size=(160, 120), spheres=True, cull_hidden=True) as view:
        assert not view.cull_hidden
        pos = np.random.default_rng(0).normal(0, 0.004, (500, 3)) + [0, 0.5, 0]
        view.update(_Snap(pos)).screenshot()
        assert view.views[0].drawn is view.views[0].mesh and view.views[0].drawn.n_points == 500
