"""Progress of long work, for a person at a terminal: one line on stderr, redrawn in place.

Nothing is written when stderr is not a terminal (a pipe, a file, a test harness), so output
that is parsed or logged stays clean. The line names the work (``fuse``, ``decode``, ``reading
dive.mcap``), a bar and percentage when the fraction done is known, and a detail of the real
work (samples fused, frames decoded). :meth:`Progress.close` erases it, so what a command
prints afterwards starts on a clean line.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

BAR_WIDTH = 24
CLEAR = "\r\033[K"  # carriage return, erase to the end of the line


class Progress:
    """One redrawn progress line on ``stream`` (default ``sys.stderr``) while it is a terminal.

    label : what is being done. min_interval_s : least time between redraws (s), so updating
    per sample costs nothing. Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, label: str, *, stream=None, min_interval_s: float = 0.2):
        self.stream = stream or sys.stderr
        self.active = bool(getattr(self.stream, "isatty", lambda: False)())
        self.label = label
        self.min_interval_s = min_interval_s
        self._last = -float("inf")
        self._drawn = False

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def update(self, fraction: float | None = None, detail: str = "", *, force: bool = False) -> None:
        """Redraw with ``fraction`` done (0–1; None: not measurable, no bar) and ``detail``;
        at most every ``min_interval_s`` unless ``force``."""
        if not self.active:
            return
        now = time.monotonic()
        if not force and now - self._last < self.min_interval_s:
            return
        self._last = now
        line = self.label
        if fraction is not None:
            fraction = min(max(float(fraction), 0.0), 1.0)
            line += f" [{'#' * int(BAR_WIDTH * fraction):<{BAR_WIDTH}}] {100.0 * fraction:5.1f} %"
        if detail:
            line += f"  {detail}"
        self.stream.write(CLEAR + line)
        self.stream.flush()
        self._drawn = True

    def phase(self, label: str, detail: str = "", fraction: float | None = None) -> None:
        """Start the next stage of the work, named ``label``, drawn at once — with its bar at
        ``fraction`` if it has one (a stage whose first redraw may come after it has ended)."""
        self.label = label
        self.update(fraction, detail, force=True)

    def close(self) -> None:
        """Erase the line (if one was drawn)."""
        if self._drawn:
            self.stream.write(CLEAR)
            self.stream.flush()
            self._drawn = False


@contextmanager
def working(label: str, detail: str = "") -> Iterator[Progress]:
    """A progress line naming a stage whose fraction is not measured (a solver), for the block's length."""
    with Progress(label) as bar:
        bar.phase(label, detail)
        yield bar


def read_log(path, **options):
    """:func:`acq.log.arrays.load_log_arrays` of ``path`` with a progress line of the raw messages read."""
    from acq.log.arrays import load_log_arrays

    with Progress(f"reading {path}") as bar:
        return load_log_arrays(path, progress=bar.update, **options)
