"""Figures: they are drawn from loaded statistics, in the paper's units, and the PNGs are not blank."""

import numpy as np
import pytest
from matplotlib.image import imread

from puffviz.analysis.figures import OriginCurve, fig_dispersion, fig_r11, save_figure, style_for
from puffviz.analysis.reference import ReferencePoints, calibration_time_origin, sl_points
from puffviz.analysis.results import from_simulation, load_results, save_results
from puffviz.palette import REFERENCE_COLOR, SPECIES_COLORS
from puffviz.scenes import load_scene
from puffviz.units import CM2, MS


def _run(name, particles=200):
    scene = load_scene(name).with_changes(particles=particles, collisions=False)
    sim = scene.build()
    sim.advance(scene.end_time())
    return from_simulation(sim, scene, wall_time=0.0)


@pytest.fixture(scope="module")
def runs():
    return {"hollow-glass": _run("hollow-glass"), "copper": _run("copper")}


def _assert_not_blank(path):
    image = imread(path)
    assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 200
    rgb = image[..., :3]
    ink = np.mean(np.any(rgb < 0.9, axis=-1))  # share of pixels that are not (nearly) white
    assert 0.01 < ink < 0.6, ink
    colour = np.mean(np.ptp(rgb, axis=-1) > 0.2)  # coloured curves, not only black text and axes
    assert colour > 0.001, colour


def test_fig1_png_not_blank_and_in_paper_units(runs, tmp_path):
    points = ReferencePoints(t=np.array([0.05, 0.1, 0.2]), x2=np.array([1e-5, 3e-5, 6e-5]))
    fig = fig_dispersion(runs, sl_points=points, title="test")
    ax_x, ax_u = fig.axes[:2]
    # the heaviest first, as in the paper's caption; <X²> in cm² against t in ms
    hg = runs["hollow-glass"].statistics
    lines = {line.get_label(): line for line in ax_x.get_lines()}
    np.testing.assert_allclose(lines["Hollow glass"].get_xdata(), hg.time * MS)
    np.testing.assert_allclose(lines["Hollow glass"].get_ydata(), hg.lateral_dispersion[:, 0] * CM2)
    assert lines["Copper"].get_linestyle() == ":" and lines["Hollow glass"].get_linestyle() == "-"
    u_lines = {line.get_label(): line for line in ax_u.get_lines()}
    np.testing.assert_allclose(u_lines["Hollow glass"].get_ydata(), hg.lateral_velocity_variance[:, 0] * CM2)
    # points with no time origin: plotted at their own times, and the caption says so
    np.testing.assert_allclose(lines[points.label].get_xdata(), points.t * MS)
    assert "time since release" in fig.puffviz_caption
    _assert_not_blank(save_figure(fig, tmp_path / "fig1.png"))


def test_points_shifted_to_the_calibrated_time_origin(runs):
    points = ReferencePoints(t=np.array([0.05, 0.1]), x2=np.array([1e-5, 3e-5]), origin_y_over_m=41.0,
                             origin_note="test")
    fig = fig_dispersion(runs, sl_points=points)
    line = [l for l in fig.axes[0].get_lines() if l.get_label() == points.label][0]
    # the hollow-glass puff passes y/M = 41 at about (41 - 20) M / (V - v_t), v_t = 1.65 cm/s
    t_pass = (41 - 20) * 0.0254 / (6.55 - 0.0165)
    np.testing.assert_allclose(line.get_xdata(), (points.t + t_pass) * MS, rtol=2e-3)
    assert "y/M = 41" in fig.puffviz_caption
    # with the model counted from the same origin next to them
    curve = OriginCurve(t0=0.08, tau=np.array([0.0, 0.1]), x2=np.array([0.0, 2e-5]), origin_y_over_m=41.0)
    fig = fig_dispersion(runs, sl_points=points, from_origin=curve)
    line = [l for l in fig.axes[0].get_lines() if "counted from y/M = 41" in l.get_label()][0]
    np.testing.assert_allclose(line.get_xdata(), [80.0, 180.0])
    np.testing.assert_allclose(line.get_ydata(), [0.0, 0.2])
    assert "counted the same way" in fig.puffviz_caption


def test_fig2_style_compare_and_log_scale(runs, tmp_path):
    fig = fig_dispersion(runs, compare=runs, yscale="log")
    assert fig.axes[0].get_yscale() == "log"
    markers = {line.get_marker() for line in fig.axes[0].get_lines() if line.get_linestyle() == "None"}
    assert markers == {style_for("copper")["marker"], style_for("hollow glass")["marker"]}
    assert "symbols" in fig.puffviz_caption
    _assert_not_blank(save_figure(fig, tmp_path / "fig2.png"))
    with pytest.raises(ValueError, match="yscale"):
        fig_dispersion(runs, yscale="cubic")


def test_r11_figure_from_saved_results(runs, tmp_path):
    folder = save_results(runs["copper"], tmp_path / "copper")
    loaded = load_results(folder)
    fig = fig_r11(loaded, compare=loaded)
    assert len(fig.axes) == 3
    assert [ax.get_title().split(",")[0] for ax in fig.axes] == ["y/M = 41", "y/M = 73", "y/M = 171"]
    first = fig.axes[0].get_lines()[0]
    np.testing.assert_allclose(first.get_ydata(), loaded.statistics.r11[0, :, 0], equal_nan=True)
    assert first.get_ydata()[0] == pytest.approx(1.0)
    _assert_not_blank(save_figure(fig, tmp_path / "r11.png"))


def test_species_names_with_spaces_round_trip(runs, tmp_path):
    loaded = load_results(save_results(runs["hollow-glass"], tmp_path / "hg"))
    assert loaded.species_names == ["hollow glass"]
    assert (tmp_path / "hg" / "dispersion.csv").read_text().splitlines()[0].split(",")[1] == "X2_m2_hollow_glass"


def test_shipped_reference_points_load():
    points = sl_points(origin_y_over_m=None)
    assert len(points.t) >= 5 and np.all(np.diff(points.t) > 0)
    assert points.t[0] == pytest.approx(25.429975e-3) and points.x2[0] == pytest.approx(0.131579e-4)
    assert points.origin_y_over_m is None


@pytest.mark.parametrize("record, expected", [
    ({}, None),
    ({"constants": {"decay_origin": 5.0, "decay_exponent": 1.2}}, None),   # xi0 is not the data's time origin
    ({"time_origin_y_over_m": 35.0}, 35.0),
    ({"time_origin_y_over_m": "release"}, None),
    ({"time_origin_y_over_m": 500.0}, None),
])
def test_calibration_time_origin_is_read_from_the_record(record, expected):
    origin, note = calibration_time_origin(record)
    assert origin == expected and note


def test_the_shipped_record_places_the_points_after_the_release():
    """The shipped calibration counts the points from a station between y/M = 20 and 60 (its fitted y_ref)."""
    origin, note = calibration_time_origin()
    assert 20.0 < origin <= 60.0 and "calibration" in note
    assert sl_points().origin_y_over_m == origin


def test_copper_has_one_colour_in_the_figures(runs):
    """The figures draw a species in the project's colour for it, the same as the 3-D view and the app."""
    fig = fig_dispersion(runs)
    lines = {l.get_label(): l for l in fig.axes[0].get_lines()}
    assert lines["Copper"].get_color() == SPECIES_COLORS["copper"]
    assert lines["Hollow glass"].get_color() == SPECIES_COLORS["hollow glass"]


def test_r11_figure_draws_the_closed_form_per_station(runs, tmp_path):
    from puffviz.analysis.theory import r11_at_station
    copper = runs["copper"]
    scene = load_scene("copper")
    theory = [r11_at_station(scene, y) for y in copper.statistics.station_y_over_m]
    theory[1] = None  # a station without a curve is simply left without one
    fig = fig_r11(copper, compare=copper, theory=theory, title="Fig. 4 test")
    for i, ax in enumerate(fig.axes):
        solid = [l for l in ax.get_lines() if l.get_label() == "closed form, without collisions"]
        if i == 1:
            assert solid == []
            continue
        assert len(solid) == 1 and solid[0].get_linestyle() == "-" and solid[0].get_color() == REFERENCE_COLOR
        np.testing.assert_allclose(solid[0].get_xdata(), theory[i][0] * MS)
        np.testing.assert_allclose(solid[0].get_ydata(), theory[i][1])
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "closed form, without collisions" in labels
    _assert_not_blank(save_figure(fig, tmp_path / "fig4.png"))
