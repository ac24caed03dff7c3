"""A small text progress bar for long commands: elapsed time and an estimate of the time left, on stderr.

On a terminal the bar is redrawn in place (at most ten times a second); elsewhere (a log file, a pipe, a test) it
stays quiet and writes one final line only. No dependencies beyond the standard library::

    with Progress(total=end_time, label="copper") as bar:
        while t < end_time:
            ...
            bar.update(t)          # absolute progress, in the units of ``total``
"""

from __future__ import annotations

import sys
import time


def format_duration(seconds: float) -> str:
    """'0.42 s', '12.3 s', '4 min 05 s', '1 h 02 min'."""
    if seconds != seconds or seconds == float("inf"):  # NaN or inf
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


class Progress:
    """Progress of a task with a known ``total`` (any unit: simulated seconds, runs, particles).

    ``update(done)`` sets the absolute progress, ``advance(step)`` adds to it. Used as a context manager, the final
    line is written on exit (also when the task fails, then marked as stopped). ``stream`` defaults to stderr;
    ``live`` forces (True) or suppresses (False) the in-place redraw, which by default happens only on a terminal.
    """

    def __init__(self, total: float, label: str = "", stream=None, width: int = 30, live: bool | None = None,
                 min_interval: float = 0.1):
        if not total > 0:
            raise ValueError(f"Progress: total must be > 0, got {total!r}")
        self.total = float(total)
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self.width = int(width)
        if live is None:
            isatty = getattr(self.stream, "isatty", None)
            live = bool(isatty and isatty())
        self.live = live
        self.min_interval = min_interval
        self.done = 0.0
        self.start = time.perf_counter()
        self._last_draw = -1.0
        self._closed = False
        self._drawn_width = 0

    # ------------------------------------------------------------------ updating
    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    @property
    def fraction(self) -> float:
        return min(1.0, max(0.0, self.done / self.total))

    def remaining(self) -> float:
        """Estimated seconds left (from the mean rate so far); NaN before any progress."""
        f = self.fraction
        if f <= 0.0:
            return float("nan")
        return self.elapsed * (1.0 - f) / f

    def update(self, done: float) -> None:
        self.done = float(done)
        if self.live:
            now = time.perf_counter()
            if now - self._last_draw >= self.min_interval or self.fraction >= 1.0:
                self._last_draw = now
                self._write("\r" + self.line(), final=False)

    def advance(self, step: float = 1.0) -> None:
        self.update(self.done + step)

    def line(self) -> str:
        """The bar as text, e.g. 'copper [##########..........]  50%  1.20 s elapsed, ~1.20 s left'."""
        f = self.fraction
        filled = int(round(f * self.width))
        bar = "#" * filled + "." * (self.width - filled)
        head = f"{self.label} " if self.label else ""
        left = self.remaining()
        tail = f"~{format_duration(left)} left" if f < 1.0 else "done"
        return f"{head}[{bar}] {100 * f:3.0f}%  {format_duration(self.elapsed)} elapsed, {tail}"

    def close(self, ok: bool = True) -> None:
        """Write the final line (once)."""
        if self._closed:
            return
        self._closed = True
        head = f"{self.label}: " if self.label else ""
        if ok:
            text = f"{head}done in {format_duration(self.elapsed)}"
        else:
            text = f"{head}stopped at {100 * self.fraction:.0f}% after {format_duration(self.elapsed)}"
        self._write(("\r" if self.live else "") + text, final=True)

    def _write(self, text: str, final: bool) -> None:
        # pad over a longer previous line when redrawing in place
        visible = len(text.lstrip("\r"))
        pad = " " * max(0, self._drawn_width - visible) if self.live else ""
        self._drawn_width = 0 if final else visible
        self.stream.write(text + pad + ("\n" if final else ""))
        self.stream.flush()

    # ------------------------------------------------------------------ context manager
    def __enter__(self) -> "Progress":
        self.start = time.perf_counter()
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        self.close(ok=exc_type is None)
        return False
