"""A progress bar with an estimated time to go, for the long loops of a run.

On a terminal it redraws one line on standard error::

    punching   [########............]  41%  0.82/2 s  elapsed 7 s  ETA 10 s

Elsewhere (a log file, CI, a Dask worker) it draws nothing: the run's log already gets a
progress line every ``run.progress_interval`` seconds, and :meth:`Progress.eta` gives those
lines the same estimate. The estimate is the elapsed wall time scaled by the fraction
left, ``elapsed · (total − done) / done``: honest for loops of steady cost (the heating,
the FEM march), an upper bound for a phase that may stop early (a bed coming to rest
before its time limit), which the bar says by prefixing ``≤``.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["Progress", "format_seconds"]

_WIDTH = 20  # characters of the bar
_REDRAW = 0.2  # s between two redraws on a terminal


def format_seconds(seconds: float) -> str:
    """``42 s``, ``3 min 05 s``, ``1 h 02 min``."""
    seconds = max(0.0, seconds)
    if seconds < 60:
        return f"{seconds:.0f} s"
    if seconds < 3600:
        return f"{int(seconds // 60)} min {int(seconds % 60):02d} s"
    return f"{int(seconds // 3600)} h {int(seconds % 3600 // 60):02d} min"


class Progress:
    """Progress of one loop towards ``total`` (in ``unit``: steps, s of simulated time…).

    Parameters
    ----------
    label : what the loop is (``"heating"``)
    total : the value of ``done`` at the end, > 0
    unit : the unit of ``done`` and ``total``, shown after them
    may_stop_early : the loop may end before ``total`` (the ETA is then an upper bound)
    stream : where to draw; None for standard error. Nothing is drawn unless it is a terminal.
    start : the value of ``done`` when the bar starts (a loop resumed from a checkpoint):
        the rate is measured from there, ``elapsed · (total − done) / (done − start)``
    """

    def __init__(
        self,
        label: str,
        total: float,
        unit: str = "",
        *,
        may_stop_early: bool = False,
        stream: TextIO | None = None,
        start: float = 0.0,
    ) -> None:
        self.label = label
        self.total = float(total)
        self.unit = unit
        self.may_stop_early = may_stop_early
        self.stream = stream if stream is not None else sys.stderr
        self.interactive = bool(getattr(self.stream, "isatty", lambda: False)())
        self.started = time.perf_counter()
        self.start = float(start)
        self.done = self.start
        self._drawn = 0.0

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.started

    def eta(self) -> float | None:
        """Estimated wall time to go [s]; None before anything is done."""
        if self.done <= self.start or self.total <= 0:
            return None
        return self.elapsed * max(self.total - self.done, 0.0) / (self.done - self.start)

    def eta_text(self) -> str:
        eta = self.eta()
        if eta is None:
            return "ETA --"
        return f"ETA {'≤' if self.may_stop_early else ''}{format_seconds(eta)}"

    def update(self, done: float) -> None:
        """Record progress (``done`` in ``unit``) and redraw at most every 0.2 s."""
        self.done = float(done)
        if not self.interactive:
            return
        now = time.perf_counter()
        if now - self._drawn >= _REDRAW or self.done >= self.total:
            self._drawn = now
            self.stream.write("\r" + self.line())
            self.stream.flush()

    def line(self) -> str:
        """The bar as text (without the carriage return)."""
        fraction = min(max(self.done / self.total, 0.0), 1.0) if self.total > 0 else 1.0
        filled = int(round(fraction * _WIDTH))
        return (
            f"{self.label:<10} [{'#' * filled}{'.' * (_WIDTH - filled)}] {100 * fraction:3.0f}%  "
            f"{self.done:.4g}/{self.total:.4g}{(' ' + self.unit) if self.unit else ''}  "
            f"elapsed {format_seconds(self.elapsed)}  {self.eta_text()}"
        )

    def close(self) -> None:
        """End the bar's line (on a terminal)."""
        if self.interactive and self._drawn:
            self.stream.write("\r" + self.line() + "\n")
            self.stream.flush()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
