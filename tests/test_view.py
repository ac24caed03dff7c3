"""The PyVista scene (puffviz/view.py), checked on rendered pixels rather than on the code's own bookkeeping.

References: where particles are placed (left or right half of the picture, a camera looking along -z) and what a
colour scale must do (a collided particle is not drawn in the colour of one that has not collided; two species get
two colours), counted on the image; the overlay's numbers are recomputed here from the snapshot (mean height / M,
half the sum of the per-particle counts).
"""

from types import SimpleNamespace

import numpy as np
import pytest

pv = pytest.importorskip("pyvista")

from puffviz.render.frames import check_size, parse_size  # noqa: E402
from puffviz.render.view import PuffView, binary_collisions, nice_step  # noqa: E402

M = 0.0254


def make_snapshot(n=400, y=1.0, spread=0.01, counts=None, species=None, velocity=None, t=0.1, seed=0):
    """A snapshot-like object: a Gaussian puff (spread m) centred at height y (m)."""
    rng = np.random.default_rng(seed)
    pos = rng.normal(scale=spread, size=(n, 3))
    pos[:, 1] += y
    vel = np.zeros((n, 3)) if velocity is None else velocity
    return SimpleNamespace(time=t, position=pos, velocity=vel, angular_velocity=np.zeros((n, 3)),
                           collision_count=np.zeros(n, np.int64) if counts is None else np.asarray(counts),
                           species=np.zeros(n, np.int64) if species is None else np.asarray(species),
                           diameter=np.full(n, 46.5e-6))


def bare_view(**kw):
    """A view with nothing but the particles and the colour bar, looking along -z (x to the right, y up)."""
    opts = dict(title="", grid_mesh=M, stations=(), size=(320, 240), azimuth=0.0, elevation=0.0,
                show_axes=False, show_gauge=False, show_stations=False)
    opts.update(kw)
    return PuffView(**opts)


def particle_pixels(img, rows=(0.15, 0.85), cols=(0.15, 0.8)):
    """Boolean mask of bright pixels (particles) in the central part of the picture, away from text and bar."""
    h, w, _ = img.shape
    r0, r1 = int(rows[0] * h), int(rows[1] * h)
    c0, c1 = int(cols[0] * w), int(cols[1] * w)
    sub = img[r0:r1, c0:c1].astype(float)
    return sub, sub.max(axis=2) > 90        # the background is darker than (50, 56, 70) everywhere


def split_by_x(pos):
    return pos[:, 0] < 0


def test_collided_particles_have_another_colour():
    snap = make_snapshot(n=600)
    left = split_by_x(snap.position)
    snap.collision_count = np.where(left, 0, 3)          # right half collided three times, left half never
    with bare_view() as view:
        img = view.update(snap).screenshot()
    sub, mask = particle_pixels(img)
    half = sub.shape[1] // 2
    lmask, rmask = mask[:, :half - 5], mask[:, half + 5:]
    assert lmask.sum() > 200 and rmask.sum() > 200, "both halves of the puff must be drawn"
    lpix, rpix = sub[:, :half - 5][lmask], sub[:, half + 5:][rmask]
    # not collided: a cool blue-grey (blue above red); collided: a warm colour (red well above blue)
    assert np.median(lpix[:, 2] - lpix[:, 0]) > 15
    assert np.median(rpix[:, 0] - rpix[:, 2]) > 60
    # and the two colours are far apart as RGB
    assert np.linalg.norm(np.median(lpix, axis=0) - np.median(rpix, axis=0)) > 100


def test_colour_at_projected_particle_positions():
    """A few well separated particles: the pixel where each one is projected has its count's colour family."""
    pos = np.array([[-0.02, 1.0, 0.0], [-0.01, 1.0, 0.0], [0.01, 1.0, 0.0], [0.02, 1.0, 0.0],
                    [0.0, 1.02, 0.0], [0.0, 0.98, 0.0]])
    counts = np.array([0, 5, 0, 5, 0, 5])
    snap = SimpleNamespace(time=0.0, position=pos, velocity=np.zeros_like(pos), collision_count=counts,
                           species=np.zeros(6, np.int64))
    with bare_view(size=(320, 240), point_size=12) as view:
        img = view.update(snap).screenshot()
        px = view.project(pos)
    for (c, r), k in zip(px, counts):
        patch = img[int(round(r)) - 1:int(round(r)) + 2, int(round(c)) - 1:int(round(c)) + 2].reshape(-1, 3).astype(int)
        rgb = patch[np.argmax(patch.sum(axis=1))]
        if k == 0:
            assert rgb[2] > rgb[0], (k, rgb)
        else:
            assert rgb[0] > rgb[2] + 40, (k, rgb)


def test_species_and_speed_colouring():
    snap = make_snapshot(n=600)
    left = split_by_x(snap.position)
    snap.species = np.where(left, 1, 0)                  # left: hollow glass (blue), right: copper (orange)
    with bare_view(color_by="species", species_names=["copper", "hollow glass"]) as view:
        img = view.update(snap).screenshot()
        sub, mask = particle_pixels(img)
        half = sub.shape[1] // 2
        lpix, rpix = sub[:, :half - 5][mask[:, :half - 5]], sub[:, half + 5:][mask[:, half + 5:]]
        assert np.median(lpix[:, 2] - lpix[:, 0]) > 40        # blue
        assert np.median(rpix[:, 0] - rpix[:, 2]) > 60        # orange
        # the same view switches to speed at once: fast (right) particles bright yellow-green, slow ones dark blue
        vel = np.zeros((600, 3))
        vel[~left, 0] = np.where(np.arange((~left).sum()) % 2, 0.5, -0.5)   # mean 0: right |u| 0.5, left 0
        snap.velocity = vel + np.array([0.0, 6.0, 0.0])     # the mean upward flow is taken away...
        snap.species = np.zeros(600, np.int64)                # ...(speed is relative to the particle's species)
        view.set_color_by("speed")
        img = view.update(snap).screenshot()
    sub, mask = particle_pixels(img)
    rpix = sub[:, half + 5:][mask[:, half + 5:]]
    lall = sub[:, :half - 5].reshape(-1, 3)
    lpix = lall[lall.sum(axis=1) > 150]                    # slow particles are dark: a lower threshold
    assert len(rpix) > 200 and len(lpix) > 200
    # viridis: the top of the scale is bright yellow-green, the bottom dark blue-violet
    assert np.median(rpix[:, 1]) > 150 and np.median(rpix[:, 1]) > np.median(lpix[:, 1]) + 60
    assert np.median(lpix[:, 2]) > np.median(lpix[:, 1])


def test_species_colours_are_the_projects_and_the_bar_is_pyvistas():
    """The colour bar is the one pyvista's add_scalar_bar made (the plotter lists it), and its lookup table gives
    each species the project's colour (puffviz.palette: copper is the same orange in the figures and the app)."""
    from puffviz.palette import SPECIES_COLORS, rgb
    with bare_view(color_by="species", species_names=["copper", "hollow glass"]) as view:
        view.update(make_snapshot(n=50)).render()
        assert view.scalar_bar in list(view.plotter.scalar_bars.values())
        lut = view.scalar_bar.GetLookupTable()
        for index, name in enumerate(["copper", "hollow glass"]):
            drawn = np.array(lut.GetTableValue(index)[:3])
            np.testing.assert_allclose(drawn, rgb(SPECIES_COLORS[name]), atol=1.5 / 255)
        # switched to speed, the bar draws the whole continuous scale with numbers, not the two species' colours:
        # count the distinct colours in the bar's strip of the picture
        view.set_color_by("speed")
        img = view.update(make_snapshot(n=50, velocity=np.random.default_rng(1).normal(size=(50, 3)))).screenshot()
        assert view.scalar_bar.GetDrawTickLabels() and not view.scalar_bar.GetDrawAnnotations()
        x0, y0 = view.scalar_bar.GetPositionCoordinate().GetComputedDisplayValue(view.views[0].renderer)
        width = int(view.scalar_bar.GetWidth() * 320 * view.scalar_bar.GetBarRatio())
        strip = img[::-1][y0 + 5:y0 + int(0.6 * 240), x0 + 1:x0 + max(2, width - 1)][::-1]
        colours = {tuple(c) for c in strip.reshape(-1, 3)}
        assert len(colours) > 20, len(colours)


def test_update_changes_arrays_in_place_and_follows_the_puff():
    with PuffView(title="test", grid_mesh=M, stations=(41, 73, 171), size=(320, 240), until_y_over_m=171) as view:
        view.update(make_snapshot(y=20 * M))
        mesh, actor = view.views[0].mesh, view.views[0].actor
        n_props = view.views[0].renderer.GetViewProps().GetNumberOfItems()
        centres = []
        for k, y_over_m in enumerate((40.0, 90.0, 160.0)):
            snap = make_snapshot(y=y_over_m * M, t=0.1 * (k + 1), seed=k)
            img = view.update(snap).screenshot()
            assert view.views[0].mesh is mesh and view.views[0].actor is actor
            assert view.views[0].renderer.GetViewProps().GetNumberOfItems() == n_props
            np.testing.assert_allclose(mesh.points, snap.position * 100, rtol=1e-6, atol=1e-4)
            c, r = view.project([snap.position.mean(axis=0)])[0]
            centres.append((c / 320, r / 240))
            sub, mask = particle_pixels(img, rows=(0.3, 0.7), cols=(0.3, 0.7))
            assert mask.sum() > 100, f"the puff at y/M = {y_over_m} must be in the middle of the picture"
        # the camera keeps the puff centred wherever it is
        assert np.allclose(centres, [(0.5, 0.5)] * 3, atol=0.03), centres
        # a new particle count (the app's reset) needs no rebuild either
        view.update(make_snapshot(n=50, y=30 * M))
        assert view.views[0].mesh is mesh and mesh.n_points == 50


def test_overlay_numbers_come_from_the_snapshot():
    snap = make_snapshot(n=300, y=55 * M, t=0.1234)
    snap.collision_count = np.arange(300) % 4                # sum 450 -> 225 binary collisions
    with PuffView(title="Copper", grid_mesh=M, stations=(41, 73, 171), size=(320, 240)) as view:
        view.update(snap)
        info = view.views[0].texts["info"].GetInput()
    y_over_m = snap.position[:, 1].mean() / M
    assert f"t = {123.4:5.1f} ms" in info
    assert f"y/M = {y_over_m:5.1f}" in info
    assert "collisions: 225" in info
    assert binary_collisions(snap) == 225


def test_compare_shows_two_different_viewports():
    a = make_snapshot(n=500)
    b = make_snapshot(n=500, seed=1)
    b.collision_count = np.full(500, 2)
    with PuffView(title="Compare", grid_mesh=M, stations=(41, 73, 171), size=(480, 240), compare=True) as view:
        img = view.update([a, b]).screenshot()
        with pytest.raises(ValueError, match="2 viewport"):
            view.update(a)
    left, right = img[:, :240], img[:, 240:]
    for half in (left, right):
        sub, mask = particle_pixels(half, cols=(0.2, 0.7))
        assert mask.sum() > 100
    lsub, lmask = particle_pixels(left, cols=(0.2, 0.7))
    rsub, rmask = particle_pixels(right, cols=(0.2, 0.7))
    lcol, rcol = np.median(lsub[lmask], axis=0), np.median(rsub[rmask], axis=0)
    assert lcol[2] > lcol[0] and rcol[0] > rcol[2] + 60, (lcol, rcol)


def test_full_scene_renders_overlay_and_markers():
    """With everything on, the picture has text (top left, bottom left), the colour bar (right) and the gauge."""
    snap = make_snapshot(n=500, y=41 * M, t=0.08)
    with PuffView(title="Copper (d = 46.5 µm)", grid_mesh=M, stations=(41, 73, 171), until_y_over_m=171,
                  size=(640, 368)) as view:
        img = view.update(snap).screenshot()
    h, w, _ = img.shape
    bright = img.max(axis=2) > 200
    assert bright[: int(0.1 * h), : int(0.5 * w)].sum() > 200          # title
    assert bright[int(0.9 * h):, : int(0.5 * w)].sum() > 100           # t, y/M, collisions
    bar = img[int(0.3 * h):int(0.8 * h), int(0.86 * w):int(0.97 * w)].astype(int)
    assert (bar[..., 0] - bar[..., 2] > 80).sum() > 100                # the warm part of the colour bar
    gauge = img[int(0.14 * h):int(0.86 * h), : int(0.06 * w)]
    assert (gauge.max(axis=2) > 150).sum() > 50                        # the gauge line, ticks and marker
    # the station y/M = 41 is at the puff's height: its translucent square tints the middle green
    mid = img[int(0.4 * h):int(0.6 * h), int(0.3 * w):int(0.7 * w)].astype(int)
    assert ((mid[..., 1] - mid[..., 0]) > 10).sum() > 200


def test_bad_arguments():
    with pytest.raises(ValueError, match="color_by"):
        PuffView(title="", size=(160, 96), color_by="temperature")
    with pytest.raises(ValueError, match="labels"):
        PuffView(title="", size=(160, 96), compare=True, labels=["only one"])
    with bare_view(size=(160, 96)) as view:
        with pytest.raises(ValueError, match="color_by"):
            view.set_color_by("mass")
        bad = make_snapshot(n=10)
        bad.collision_count = np.zeros(9)
        with pytest.raises(ValueError, match="length"):
            view.update(bad)
    assert parse_size("1280x720") == (1280, 720)
    for text in ("1280", "axb", "12x34x5"):
        with pytest.raises(ValueError):
            parse_size(text)
    with pytest.raises(ValueError, match="positive"):
        check_size((0, 96))
    with pytest.raises(ValueError, match="multiples of 16"):
        check_size((170, 96), multiple=16)
    with pytest.raises(ValueError, match="even"):
        check_size((161, 96), multiple=2)


def test_nice_step():
    """The ruler's tick spacing is a 1, 2 or 5 x 10^k, the smallest such spacing that gives at most ``target``
    intervals (checked against a brute-force list of round numbers)."""
    rounds = sorted(m * 10.0 ** k for k in range(-6, 6) for m in (1, 2, 5))
    for span in (10.0, 1.0, 3.3, 0.03, 0.4817, 123.0):
        for target in (2, 4):
            expected = next(r for r in rounds if span / r <= target * (1 + 1e-9))
            assert nice_step(span, target) == pytest.approx(expected)


def test_centre_and_spread_against_numpy():
    """The camera's centre and spread (weighted sums) against numpy's mean and std, for a narrow puff far from the
    origin, where <x²> - <x>² cancels most: 1e-8 of sigma is far below a pixel of any framing."""
    from puffviz.render.view import centre_and_spread

    rng = np.random.default_rng(5)
    for scale, offset in ((0.01, (0.01, 4.3, -0.02)), (0.002, (0.0, 0.5, 0.0)), (1.0, (0.0, 0.0, 0.0))):
        pos = rng.normal(0, scale, (50_000, 3)) * [1.0, 2.0, 0.5] + offset
        centre, sigma = centre_and_spread(pos)
        np.testing.assert_allclose(centre, pos.mean(axis=0), rtol=0, atol=1e-12 * (1 + np.abs(offset).max()))
        np.testing.assert_allclose(sigma, pos.std(axis=0), rtol=1e-8)
