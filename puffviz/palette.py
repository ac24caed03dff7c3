"""The colours and line styles of puffviz, shared by the 3-D view, the app's plots and the figures.

A species has one colour everywhere (copper is the same orange in a movie, on the app's plots and in Fig. 2). The
colours are mid-tones, legible both on the view's dark background and on the plots' white one. The figures keep the
paper's line styles and markers per species: Copper dotted and x, Glass dashed and o, Corn pollen dash-dot and +,
Hollow glass solid and *.
"""

from __future__ import annotations

SPECIES_COLORS = {"copper": "#c8641e", "glass": "#3a9d5d", "corn pollen": "#9b5fb8", "hollow glass": "#3b86d1"}
OTHER_SPECIES_COLORS = ("#c9a227", "#d1495b", "#1f9e9e", "#8c8c8c", "#8fbf3f")
STATION_COLORS = ("#1b9e77", "#e6791d", "#8f7fe0", "#e7298a", "#66a61e")    # one per station, in order
REFERENCE_COLOR = "#000000"      # measured points (Snyder & Lumley) on the white plots

# the paper's line style and marker of each of its four particles (matplotlib names), then others in turn
PAPER_STYLES = {"copper": (":", "x"), "glass": ("--", "o"), "corn pollen": ("-.", "+"), "hollow glass": ("-", "*")}
OTHER_STYLES = (((0, (5, 1, 1, 1, 1, 1)), "s"), ((0, (1, 3)), "^"), ((0, (7, 2)), "v"), ((0, (3, 1, 1, 1)), "D"))
# the runs of compare mode on the app's plots (Bokeh dash names)
RUN_DASH = {"without collisions": "dashed", "with collisions": "solid"}

# the app's page
APP_HEADER = "#1f2733"
APP_ACCENT = "#3b86d1"

# the 3-D view (a dark stage)
VIEW_BACKGROUND = "#161a24"          # solid: a gradient costs ~15 % of a 1280x720 frame on a software renderer
VIEW_BACKGROUND_TOP = "#2a3040"      # with gradient=True
VIEW_BACKGROUND_BOTTOM = "#0c0e14"
VIEW_TEXT = "#f2f2f2"
VIEW_DIM_TEXT = "#b8bfcc"
VIEW_LABEL = "#ffd166"               # the viewport's label (without / with collisions)
VIEW_BORDER = "#555c6b"
NO_COLLISION_COLOR = "#86a5cc"       # particles that have not collided yet: a cool, light blue-grey
COLLISION_COLORMAP = "plasma"        # 1 .. max collisions, from yellow to magenta
SPEED_COLORMAP = "viridis"


def species_color(name: str, index: int = 0) -> str:
    """The colour of a species by name (the paper's four), else the ``index``-th of the others."""
    return SPECIES_COLORS.get(name.lower(), OTHER_SPECIES_COLORS[index % len(OTHER_SPECIES_COLORS)])


def station_color(index: int) -> str:
    return STATION_COLORS[index % len(STATION_COLORS)]


def paper_style(name: str, index: int = 0) -> dict:
    """matplotlib keywords (color, linestyle, marker) of a species in the paper's figures."""
    linestyle, marker = PAPER_STYLES.get(name.lower(), OTHER_STYLES[index % len(OTHER_STYLES)])
    return {"color": species_color(name, index), "linestyle": linestyle, "marker": marker}


def rgb(color: str) -> tuple:
    """'#rrggbb' -> (r, g, b) floats in [0, 1] (what VTK takes)."""
    color = color.lstrip("#")
    return tuple(int(color[i:i + 2], 16) / 255.0 for i in (0, 2, 4))
