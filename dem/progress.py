"""A progress bar with an estimated time to go, for the long loops of a run.

On a terminal it is one live line on standard error, drawn with ``rich``::

    punching  [#####.......]  41%  0.82/2 s  elapsed 7 s  ETA 10 s

and log lines printed while it is shown go *above* it: the log's console handler
(:func:`progress_logging_handler`) writes through the same console as the bar
(:func:`console`), which ends the bar's line, prints the message and draws the bar again
below it. Output to ``sys.stderr``, and to ``sys.stdout`` when that is a terminal too,
while a bar is shown (a ``print``) is routed the same way. So no line overwrites another.

Elsewhere (a log file, a pipe, CI, a Dask worker) it draws nothing: the run's log already
gets a progress line every ``run.progress_interval`` seconds, and :meth:`Progress.eta`
gives those lines the same estimate.

**The estimate** is the time left at the loop's *stepping rate*: the progress made over
the latter half of the wall time since the loop's second update, divided by that time.
The first steps of a loop are where numba compiles (seconds to minutes with an empty
cache; a loop's first step compiles the step, its second what only a second step runs),
and a rate that counted them would promise hours for a minute's run; the half-window
also follows a step cost that drifts (the punch meeting more contacts). Before there is
such a rate :meth:`Progress.eta` uses the whole elapsed time,
``elapsed · (total − done) / (done − start)``, and the bar and the log lines show
``ETA --``.
The estimate is honest for loops of steady cost (the heating, the FEM march) and an upper
bound for a phase that may stop early (a bed coming to rest before its time limit), which
the bar says by prefixing ``≤``. Where such a phase has an expected end (a punch driven to
its depth at a known speed, then held until the bed is at rest), the bar and the estimate
run to it, with the limit as the bound beside it::

    punching  [######......]  50%  0.16/0.32 s (≤2 s)  elapsed 3 s  ETA 3 s (≤37 s)

On the flagship the phase ends at rest at 0.335 s of its 2 s limit: an estimate to the
limit was 2.5 to 3.9 times the time the phase still took after its first 10 % of steps
(two recordings, docs/report.md), the bar ending at 17 %.
"""

from __future__ import annotations

import atexit
import logging
import os
import sys
import time
from collections import deque
from typing import TextIO

from rich.console import Console
from rich.errors import LiveError
from rich.live import Live
from rich.text import Text

__all__ = ["BarSlot", "Progress", "console", "format_seconds", "progress_logging_handler"]

_WIDTH = 12  # characters of the bar (the whole line fits in 80 columns)
_REDRAW = 0.2  # s between two redraws requested by update()
_SAMPLE = 0.25  # s between two samples of the rate
_REFRESH_PER_SECOND = 2  # the live line's own redraws (the elapsed time moves in a long step)

_CONSOLE: Console | None = None


def console() -> Console:
    """The console of standard error that the bars and the log handler share.

    One per process, like the terminal it stands for: a log line and a bar can only be
    kept apart by the one object that draws both. It follows ``sys.stderr`` at each write
    (pytest's capture, a redirection). No markup, highlighting or emoji: messages are
    printed as they are.
    """
    global _CONSOLE  # noqa: PLW0603 (one terminal: module docstring)
    if _CONSOLE is None:
        _CONSOLE = Console(stderr=True, markup=False, highlight=False, emoji=False)
    return _CONSOLE


def _is_terminal(stream) -> bool:
    return bool(getattr(stream, "isatty", lambda: False)())


def _interactive(target: Console) -> bool:
    return target.is_terminal and not target.is_dumb_terminal and not os.environ.get("CI")


class _ConsoleHandler(logging.Handler):
    """A logging handler that prints through :func:`console` (above a shown bar)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            message = self.format(record)
            console().print(message, markup=False, highlight=False, emoji=False, soft_wrap=True)
        except Exception:  # noqa: BLE001 (logging's own contract: report, do not raise)
            self.handleError(record)


def progress_logging_handler(level: int = logging.NOTSET) -> logging.Handler:
    """A console log handler that keeps to its own lines beside a progress bar.

    Use it where a ``logging.StreamHandler(sys.stderr)`` would go (same stream, the same
    formatter API); on a terminal a message printed while a bar is shown ends the bar's
    line and the bar is drawn again below it. Off a terminal it writes plain lines.
    """
    handler = _ConsoleHandler(level)
    handler.setFormatter(logging.Formatter("%(message)s"))
    return handler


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
    stream : where to draw; None for the shared console of standard error
        (:func:`console`). Nothing is drawn unless it is a terminal.
    start : the value of ``done`` when the bar starts (a loop resumed from a checkpoint):
        the rate is measured from there, never from 0
    expected : the value of ``done`` the loop is expected to end at, before ``total`` (a
        phase that may stop early: the end of a punch's drive plus the steps of the rest
        test); the bar's fraction and the estimate run to it, ``total`` shown as the
        bound beside (``ETA 3 s (≤37 s)``); once ``done`` passes it, the estimate is to
        ``total``, an upper bound. None (or a value outside (start, total)): to ``total``
    await_remeasure : the steps before :meth:`remeasure` do not foretell the rest (a
        punch's approach: a few sweeps a step, against a hundred times more once it bears
        on the bed, whose rate read a quarter of the time left): the ETA is ``--`` until
        :meth:`remeasure` is called and the rate after it measured

    Use as a context manager (``with Progress("FEM", 120.0, "s") as bar: bar.update(t)``),
    or call :meth:`close` at the end.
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
        expected: float | None = None,
        await_remeasure: bool = False,
    ) -> None:
        self.label = label
        self.total = float(total)
        self.unit = unit
        self.may_stop_early = may_stop_early
        if stream is None:
            self._console = console()
        else:
            terminal = bool(getattr(stream, "isatty", lambda: False)())
            self._console = Console(
                file=stream, force_terminal=terminal, markup=False, highlight=False, emoji=False
            )
        self.interactive = _interactive(self._console)
        self.started = time.perf_counter()
        self.start = float(start)
        self.done = self.start
        inside = expected is not None and self.start < float(expected) < self.total
        self.expected = float(expected) if inside else None
        self._awaiting = await_remeasure
        self._updates = 0
        self._samples: deque[tuple[float, float]] = deque()  # (wall time, done)
        self._first_sample = 0.0
        self._drawn = 0.0
        self._live: Live | None = None
        if self.interactive:
            # Shown at once, its elapsed time ticking (the live line's own redraws): a
            # loop's first step may compile for a minute (an empty numba cache: 48 s on
            # the flagship), which a bar drawn at the first update left a silent terminal.
            self._open_live()

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.started

    def rate(self) -> float | None:
        """The stepping rate [unit/s] (module docstring); None before anything is done."""
        if self.done <= self.start:
            return None
        now = time.perf_counter()
        samples = self._samples
        if self._measured(now):
            horizon = now - 0.5 * (now - self._first_sample)
            while len(samples) > 1 and samples[1][0] <= horizon:
                samples.popleft()  # the horizon only moves forward: older samples are done
            then, before = samples[0]
            if self.done > before and now > then:
                return (self.done - before) / (now - then)
        elapsed = now - self.started
        return (self.done - self.start) / elapsed if elapsed > 0 else None

    def stepping_rate(self) -> float | None:
        """The stepping rate [unit/s] once it is measured (samples after the first update
        over at least a quarter second of wall time, module docstring), else None: never
        the whole-elapsed fallback of :meth:`rate`, which counts the compilation."""
        if not self._measured(time.perf_counter()):
            return None
        return self.rate()

    def _measured(self, now: float) -> bool:
        """Whether the stepping rate after the first update is measured (samples over at
        least _SAMPLE s of wall time)."""
        if self._awaiting:
            return False
        return bool(self._samples) and now - self._first_sample >= _SAMPLE

    def _before_expected(self) -> bool:
        return self.expected is not None and self.done < self.expected

    def eta(self) -> float | None:
        """Estimated wall time to go [s], to ``expected`` while before it, else to
        ``total``; None before anything is done."""
        return self._eta_to(self.expected if self._before_expected() else self.total)

    def _eta_to(self, target: float) -> float | None:
        if self.total <= 0:
            return None
        left = max(target - self.done, 0.0)
        if left == 0.0 and self.done > self.start:
            return 0.0
        rate = self.rate()
        return None if not rate else left / rate

    def eta_text(self) -> str:
        """``ETA 42 s`` (``ETA ≤42 s`` for a loop that may stop early); ``ETA --`` until the
        stepping rate is measured: the whole-elapsed fallback of :meth:`eta` counts the
        compilation of the first steps, and shown beside them it read "≤57 h 36 min" for
        a loop of a minute."""
        measured = self._measured(time.perf_counter()) or self.done >= self.total
        eta = self.eta() if measured else None
        if eta is None:
            return "ETA --"
        if self._before_expected():
            return f"ETA {format_seconds(eta)} (≤{format_seconds(self._eta_to(self.total))})"
        return f"ETA {'≤' if self.may_stop_early else ''}{format_seconds(eta)}"

    def remeasure(self) -> None:
        """Forget the stepping rate measured so far: the steps from here on cost otherwise
        (a punch that starts bearing on the bed: its approach took a few sweeps a step, the
        indentation a hundred times more). Until the new rate is measured the ETA is
        ``--``, not an estimate from the cheap steps (a fifth of the actual time)."""
        self._samples.clear()
        self._updates = 1  # the next update takes the first sample of the new rate
        self._awaiting = False

    def update(self, done: float) -> None:
        """Record progress (``done`` in ``unit``) and redraw at most every 0.2 s."""
        self.done = float(done)
        now = time.perf_counter()
        if self.done > self.start:
            self._updates += 1
            samples = self._samples
            # From the second update on (the first steps compile), one sample per _SAMPLE s.
            if self._updates >= 2 and (not samples or now - samples[-1][0] >= _SAMPLE):
                if not samples:
                    self._first_sample = now
                samples.append((now, self.done))
        if not self.interactive:
            return
        if now - self._drawn >= _REDRAW or self.done >= self.total:
            self._drawn = now
            if self._live is None:
                self._open_live()
            if self._live is not None:
                self._live.refresh()

    def _open_live(self) -> None:
        live = Live(
            get_renderable=lambda: Text(self.line(), no_wrap=True, overflow="ellipsis"),
            console=self._console,
            auto_refresh=True,
            refresh_per_second=_REFRESH_PER_SECOND,
            transient=False,
            # print() to a terminal goes above the bar; stdout redirected to a file stays
            # in that file (routing it through the bar's console would send it to stderr).
            redirect_stdout=_is_terminal(sys.stdout),
            redirect_stderr=True,
        )
        try:
            live.start()
        except LiveError:  # another bar is shown on this console: this one stays quiet
            self.interactive = False
            return
        self._live = live
        # A loop that dies by an exception nobody catches leaves its bar shown: stop it at
        # exit, or the user's terminal keeps the cursor rich hid.
        atexit.register(self.close)

    def line(self) -> str:
        """The bar as text (with ``expected``: its fraction of that, the limit beside)."""
        end = self.expected if self.expected is not None else self.total
        fraction = min(max(self.done / end, 0.0), 1.0) if end > 0 else 1.0
        filled = int(round(fraction * _WIDTH))
        unit = f" {self.unit}" if self.unit else ""
        bound = f" (≤{self.total:.4g}{unit})" if self.expected is not None else ""
        return (
            f"{self.label:<9} [{'#' * filled}{'.' * (_WIDTH - filled)}] {100 * fraction:3.0f}%  "
            f"{self.done:.4g}/{end:.4g}{unit}{bound}  "
            f"elapsed {format_seconds(self.elapsed)}  {self.eta_text()}"
        )

    def close(self) -> None:
        """End the bar: its last state stays on its own line (on a terminal)."""
        if self._live is not None:
            live, self._live = self._live, None
            atexit.unregister(self.close)
            live.refresh()
            live.stop()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class BarSlot:
    """Where a run shows its one progress bar: opening a bar closes the one before, so two
    loops' bars never compete for the line (a run's loops follow each other)."""

    def __init__(self) -> None:
        self.bar: Progress | None = None

    def open(
        self,
        label: str,
        total: float,
        unit: str = "",
        *,
        may_stop_early: bool = False,
        start: float = 0.0,
        expected: float | None = None,
        await_remeasure: bool = False,
    ) -> Progress:
        """Close the bar shown, if any, and show a new :class:`Progress` (same arguments)."""
        self.close()
        self.bar = Progress(
            label,
            total,
            unit,
            may_stop_early=may_stop_early,
            start=start,
            expected=expected,
            await_remeasure=await_remeasure,
        )
        return self.bar

    def close(self) -> None:
        """Close the bar shown, if any."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None
