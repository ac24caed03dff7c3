"""Culling hidden points (puffviz.render.occlusion, PuffView(cull_hidden=True)).

Two references that are not the culling code:
- a brute-force depth test over the points' squares (every point paints its side x side pixels, the nearest depth
  of each pixel is kept): with no margins (shift 0, slack 0) the kernel must keep exactly the points that are nearest
  at one of their pixels, ties included;
- the renderer itself: the picture drawn from the culled points must be the picture drawn from all of them, pixel
  for pixel (the margins exist so that the renderer's own rounding of positions and depths cannot make a dropped
  point show), while far fewer points are drawn. Three such cases came from a review that searched for differences:
  a point whose centre lies just outside the viewport (the renderer clips it whole, so it hides nothing), a puff far
  from the origin (the renderer's single precision), and cameras that VTK frames from the drawn bounds.
"""

import numpy as np
import pytest

from puffviz.render.occlusion import merged, visible_points, window_coordinates


def brute_force_visible(x, y, z, side, width, height):
    """The renderer's rule: a point whose centre lies in the viewport paints its square (clipped to the viewport) at
    its depth; one whose centre lies outside paints nothing."""
    nearest = np.full((height, width), np.inf)
    squares = []
    for xi, yi, zi in zip(x, y, z):
        if not (0 <= xi < width and 0 <= yi < height):
            squares.append(([], []))
            continue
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


def test_merged_is_numpys_union():
    """The kept points with the puff's extremes among them: against numpy's union1d (ascending, distinct), for
    extremes before, among, after and equal to the kept ones, repeated, and with nothing kept."""
    rng = np.random.default_rng(3)
    for trial in range(300):
        n = int(rng.integers(0, 40))
        kept = np.sort(rng.choice(60, size=n, replace=False)).astype(np.int64)
        buffer = np.concatenate([kept, rng.integers(0, 60, 7)])    # the kernel's scratch: junk after the count
        extremes = rng.integers(0, 60, 6).astype(np.int64)
        if trial % 5 == 0 and n:
            extremes[:3] = kept[0]                                  # repeats that are kept points too
        got = merged(buffer, n, extremes)
        assert np.array_equal(got, np.union1d(kept, extremes)), (kept, extremes, got)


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
                assert vp.drawn.n_cells < 0.7 * n, vp.drawn.n_cells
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
        assert view.views[0].drawn is view.views[0].mesh and view.views[0].drawn.n_cells == 500


def _pair(**kw):
    from puffviz.render.view import PuffView
    base = dict(title="", grid_mesh=0.0254, stations=(20,), spheres=False)
    base.update(kw)
    return PuffView(cull_hidden=False, **base), PuffView(cull_hidden=True, **base)


def test_a_point_clipped_at_the_edge_hides_nothing():
    """A point whose centre is half a pixel above the top edge: the renderer draws none of it, so the point behind it,
    whose square it would cover, shows (found in review: it was culled)."""
    from puffviz.units import CM

    width, height, side = 200, 120, 5
    full, culled = _pair(size=(width, height), point_size=side, follow=False, show_axes=False, show_gauge=False,
                         stations=())

    def camera(v):
        cam = v.plotter.camera
        cam.SetPosition(0, 50, 10)
        cam.SetFocalPoint(0, 50, 0)
        cam.SetViewUp(0, 1, 0)
        cam.SetViewAngle(30)
        v.views[0].renderer.ResetCameraClippingRange(-5, 5, 45, 55, -5, 5)

    def world(v, wx, wy, wz):
        ren = v.views[0].renderer
        m = ren.GetActiveCamera().GetCompositeProjectionTransformMatrix(ren.GetTiledAspectRatio(), -1, 1)
        matrix = np.array([[m.GetElement(r, c) for c in range(4)] for r in range(4)])
        p = np.linalg.solve(matrix, [2 * wx / width - 1, 2 * wy / height - 1, 2 * wz - 1, 1.0])
        return p[:3] / p[3] / CM

    pictures = []
    with full, culled:
        for v in (full, culled):
            camera(v)
            # in front, centre outside; in front, inside; behind, under both squares
            pos = np.array([world(v, 100.5, height + 0.5, 0.5), world(v, 100.5, height - 3.5, 0.5),
                            world(v, 100.5, height - 0.5, 0.6)])
            snap = _Snap(pos)
            snap.collision_count = np.array([1, 1, 5])
            v.update(snap)
            camera(v)
            pictures.append(v.screenshot())
        assert np.array_equal(pictures[0], pictures[1])
        assert 2 in set(np.asarray(culled.views[0].drawn.verts).reshape(-1, 2)[:, 1])


def test_a_small_puff_far_up_gives_the_same_picture_from_its_first_frame():
    """20,000 particles 4.3 m up (the last station) in a puff 0.5 mm wide: positions of about 430 cm in single
    precision would be rounded to a third of a pixel; the view asks VTK to shift them to the puff first."""
    pos = np.array([0.0, 4.3, 0.0]) + np.random.default_rng(3).normal(0, 0.0005, (20_000, 3))
    full, culled = _pair(size=(480, 270), point_size=3)
    with full, culled:
        for k in range(2):
            pictures = [v.update(_Snap(pos + k * 1e-5)).screenshot() for v in (full, culled)]
            differ = int(np.any(pictures[0] != pictures[1], axis=2).sum())
            assert differ == 0, f"frame {k}: {differ} pixels differ"
        assert culled.views[0].drawn.n_cells < 0.5 * len(pos)


def test_cameras_framed_from_the_bounds_are_the_same():
    """follow=False and VTK's own framing (reset_camera, view_isometric, zoom, and clipping ranges from the props'
    bounds): the drawn vertices' bounds are the whole puff's, so both views get the same camera."""
    pos = np.array([0.0, 0.5, 0.0]) + np.random.default_rng(11).normal(0, 0.004, (20_000, 3))
    full, culled = _pair(size=(480, 270), point_size=3, follow=False, show_axes=False, show_stations=False,
                         show_gauge=False)
    with full, culled:
        for frame in (lambda p: p.reset_camera(), lambda p: p.view_isometric(), lambda p: p.camera.zoom(1.5),
                      lambda p: p.camera.Azimuth(150)):
            pictures = []
            for v in (full, culled):
                v.update(_Snap(pos))
                frame(v.plotter)
                v.views[0].renderer.ResetCameraClippingRange()
                pictures.append(v.screenshot())
            np.testing.assert_allclose(culled.plotter.camera.GetPosition(), full.plotter.camera.GetPosition(),
                                       rtol=1e-12)
            assert np.array_equal(pictures[0], pictures[1])
            assert culled.views[0].drawn.n_cells < 0.5 * len(pos)
