"""Reference data that is not the engine: the Snyder & Lumley (1971) hollow-glass lateral dispersion points.

The points live in ``assets/reference/snyder_lumley_hollow_glass_dispersion.csv``, a verbatim copy (header and
points) of ``../shared/reference/`` with one line added that says where it was copied from. The file's ``#`` header
is its provenance: a third party's digitization of S&L's figure, accuracy about 2-3 % of full scale, and a time
origin that was not recorded with the points (DESIGN.md section 1). :func:`hollow_glass_dispersion` returns the
points in SI units and keeps that header text with them.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .paths import REFERENCE

HOLLOW_GLASS_DISPERSION = REFERENCE / "snyder_lumley_hollow_glass_dispersion.csv"


class ReferenceCurve(NamedTuple):
    """A measured curve in SI units, with the provenance header of its file.

    time (P,) s, since the (unrecorded) time origin of the points; x2 (P,) m², mean-square lateral displacement;
    header: the file's comment lines, without the leading '# '; path: the file it came from.
    """
    time: np.ndarray
    x2: np.ndarray
    header: str
    path: Path


def hollow_glass_dispersion(path=HOLLOW_GLASS_DISPERSION) -> ReferenceCurve:
    """The S&L hollow-glass <X²>(t) points: t in s (file: ms), <X²> in m² (file: cm²), and the file's header."""
    path = Path(path)
    header, rows = [], []
    with path.open(newline="") as fh:
        lines = fh.read().splitlines()
    body = []
    for line in lines:
        if line.startswith("#"):
            header.append(line[1:].lstrip() if line[1:2] == " " else line[1:])
        elif line.strip():
            body.append(line)
    reader = csv.DictReader(body)
    if reader.fieldnames is None or not {"t_ms", "x2_cm2"} <= set(reader.fieldnames):
        raise ValueError(f"{path.name}: expected the columns t_ms and x2_cm2, found {reader.fieldnames}")
    for i, row in enumerate(reader):
        try:
            rows.append((float(row["t_ms"]), float(row["x2_cm2"])))
        except (TypeError, ValueError):
            raise ValueError(f"{path.name}: data row {i + 1} is not two numbers: {row}") from None
    if not rows:
        raise ValueError(f"{path.name}: no data rows")
    data = np.array(rows)
    if not np.all(np.isfinite(data)) or np.any(data <= 0) or np.any(np.diff(data[:, 0]) <= 0):
        raise ValueError(f"{path.name}: times and values must be finite and positive, times increasing")
    t = data[:, 0] * 1e-3    # ms -> s
    x2 = data[:, 1] * 1e-4   # cm² -> m²
    for a in (t, x2):
        a.setflags(write=False)
    return ReferenceCurve(time=t, x2=x2, header="\n".join(header), path=path)
