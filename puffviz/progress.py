"""Progress of long commands, with tqdm: a bar, the rate and an estimate of the time left, on stderr.

On a terminal (or in a notebook) the bar is redrawn in place; elsewhere (a log file, a pipe, a test) it is silent,
and the command's own summary line says how long it took. Every command uses the bar from :func:`bar`::

    with bar(total=end_time, label="copper", unit="s") as b:   # total in any unit: simulated s, frames, runs
        ...
        advance_to(b, t)                                         # absolute progress
"""

from __future__ import annotations

import math
import sys

from tqdm.auto import tqdm


def bar(total: float, label: str = "", unit: str = "", stream=None, enabled: bool = True) -> tqdm:
    """A tqdm bar of ``total`` (in ``unit``) on ``stream`` (default stderr); silent off a terminal or if not
    ``enabled``."""
    if not total > 0:
        raise ValueError(f"progress bar: total must be > 0, got {total!r}")
    whole = float(total).is_integer()
    count = "{n:.0f}/{total:.0f}" if whole else "{n:.3g}/{total:.3g}"
    return tqdm(total=total, desc=label or None, file=sys.stderr if stream is None else stream,
                disable=None if enabled else True, leave=True, dynamic_ncols=True, mininterval=0.1,
                bar_format="{l_bar}{bar}| " + count + (f" {unit}" if unit else "") + " [{elapsed}<{remaining}]")


def advance_to(progress: tqdm, done: float) -> None:
    """Set the absolute progress ``done`` (tqdm counts increments)."""
    progress.update(done - progress.n)


def format_duration(seconds: float) -> str:
    """'0.42 s', '12.3 s', '4 min 05 s', '1 h 02 min' ('?' for NaN or infinity)."""
    if not math.isfinite(seconds):
        return "?"
    seconds = max(0.0, float(seconds))
    if seconds < 10:
        return f"{seconds:.2f} s"
    if seconds < 60:
        return f"{seconds:.1f} s"
    if seconds < 3600:
        m, s = divmod(int(round(seconds)), 60)
        return f"{m} min {s:02d} s"
    h, m = divmod(int(round(seconds / 60)), 60)
    return f"{h} h {m:02d} min"
