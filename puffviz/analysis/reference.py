"""Reference data that is not the engine: the Snyder & Lumley (1971) hollow-glass lateral dispersion points.

The points ship as ``puffviz/data/reference/snyder_lumley_hollow_glass_dispersion.csv``. The file's ``#`` header
is its provenance: a third party's digitization of S&L's figure, accuracy about 2-3 % of full scale, and a time
origin that was not recorded with the points. This module is the one reader of that file:

- :func:`hollow_glass_dispersion` gives the points in SI units with that header text (what the calibration fits);
- :func:`sl_points` gives them with the time origin that the flow calibration chose (what the figures and the app
  draw): the points count time, and displacement, from when the puff passes a station y/M between 20 and 60.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .. import data
from ..units import CM2, MS

HOLLOW_GLASS_FILE = "snyder_lumley_hollow_glass_dispersion.csv"
REFERENCE_SPECIES = "hollow glass"
LABEL = "Snyder & Lumley (1971), hollow glass"


class ReferenceCurve(NamedTuple):
    """A measured curve in SI units, with the provenance header of its file.

    time (P,) s, since the (unrecorded) time origin of the points; x2 (P,) m², mean-square lateral displacement;
    header: the file's comment lines, without the leading '# '; source: the file's name.
    """
    time: np.ndarray
    x2: np.ndarray
    header: str
    source: str


class ReferencePoints(NamedTuple):
    """The measured <X²>(t) with the station they count from.

    t (s) since the data's time origin, x2 (m²). origin_y_over_m: the station y/M from which the data's time (and
    displacement) is counted; None means the release. origin_note says where that choice comes from.
    """
    t: np.ndarray
    x2: np.ndarray
    origin_y_over_m: float | None = None
    origin_note: str = ""
    label: str = LABEL


def hollow_glass_dispersion(path=None) -> ReferenceCurve:
    """The S&L hollow-glass <X²>(t) points: t in s (file: ms), <X²> in m² (file: cm²), and the file's header.

    ``path``: another file of the same layout (default: the shipped one). ValueError naming the file and the row
    for a file that is not two positive, increasing columns t_ms, x2_cm2.
    """
    if path is None:
        item = data.resource(data.REFERENCE, HOLLOW_GLASS_FILE)
        text, source = item.read_text(encoding="utf-8"), item.name
    else:
        text, source = Path(path).read_text(encoding="utf-8"), Path(path).name
    header, body = [], []
    for line in text.splitlines():
        if line.startswith("#"):
            header.append(line[2:] if line[1:2] == " " else line[1:])
        elif line.strip():
            body.append(line)
    reader = csv.DictReader(body)
    if reader.fieldnames is None or not {"t_ms", "x2_cm2"} <= set(reader.fieldnames):
        raise ValueError(f"{source}: expected the columns t_ms and x2_cm2, found {reader.fieldnames}")
    rows = []
    for i, row in enumerate(reader):
        try:
            rows.append((float(row["t_ms"]), float(row["x2_cm2"])))
        except (TypeError, ValueError):
            raise ValueError(f"{source}: data row {i + 1} is not two numbers: {row}") from None
    if not rows:
        raise ValueError(f"{source}: no data rows")
    values = np.array(rows)
    if not np.all(np.isfinite(values)) or np.any(values <= 0) or np.any(np.diff(values[:, 0]) <= 0):
        raise ValueError(f"{source}: times and values must be finite and positive, times increasing")
    t = values[:, 0] / MS
    x2 = values[:, 1] / CM2
    for a in (t, x2):
        a.setflags(write=False)
    return ReferenceCurve(time=t, x2=x2, header="\n".join(header), source=source)


def calibration_time_origin(record=None) -> tuple:
    """(y/M or None, note): the time origin of the S&L points that the flow calibration chose.

    ``record``: a calibration record (a dict, as ``puffviz calibrate`` writes it); default: the shipped one. A
    record without a usable ``time_origin_y_over_m`` (a y/M from 0 to 200) gives (None, why): count from the release.
    """
    if record is None:
        item = data.resource(data.CALIBRATION)
        if not item.is_file():
            return None, "no flow calibration record ships with this installation"
        try:
            record = json.loads(item.read_text(encoding="utf-8"))
        except ValueError:
            return None, f"the shipped {item.name} is not valid JSON"
    value = record.get("time_origin_y_over_m") if isinstance(record, dict) else None
    if value is None:
        return None, "the flow calibration records none"
    if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and 0 <= value <= 200:
        return float(value), "chosen by the flow calibration"
    return None, f"the flow calibration's time_origin_y_over_m = {value!r} is not a y/M value"


def sl_points(origin_y_over_m="calibration", record=None) -> ReferencePoints:
    """The S&L hollow-glass points with their time origin.

    ``origin_y_over_m``: "calibration" (the flow calibration's choice, from ``record`` or the shipped record), None
    (time since release) or a y/M.
    """
    curve = hollow_glass_dispersion()
    if origin_y_over_m == "calibration":
        origin, note = calibration_time_origin(record)
    elif origin_y_over_m is None:
        origin, note = None, "the caller chose the release"
    else:
        origin, note = float(origin_y_over_m), "chosen by the caller"
    return ReferencePoints(t=np.asarray(curve.time), x2=np.asarray(curve.x2), origin_y_over_m=origin,
                           origin_note=note)
