"""The progress bar: its estimate and what it draws."""

from __future__ import annotations

import io
import time

from dem.progress import Progress, format_seconds


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_eta_scales_the_elapsed_time_by_the_fraction_left():
    progress = Progress("loop", 10.0, "s", stream=io.StringIO())
    assert progress.eta() is None
    time.sleep(0.05)
    progress.update(2.5)
    elapsed = progress.elapsed
    # A quarter done after `elapsed`: three quarters left take 3·elapsed, up to the wall
    # time between the two clock readings (well under 50 ms here).
    assert abs(progress.eta() - 3 * elapsed) < 0.05
    progress.update(10.0)
    assert progress.eta() == 0.0


def test_draws_on_a_terminal_only_and_marks_an_upper_bound():
    quiet = io.StringIO()
    progress = Progress("loop", 4, "steps", stream=quiet)
    progress.update(4)
    progress.close()
    assert quiet.getvalue() == ""

    terminal = Terminal()
    progress = Progress("deposit", 4, "s", may_stop_early=True, stream=terminal)
    progress.update(1)
    progress.update(4)
    progress.close()
    text = terminal.getvalue()
    assert text.startswith("\rdeposit") and text.endswith("\n")
    assert "100%" in text and "4/4 s" in text and "ETA ≤" in text


def test_format_seconds():
    assert format_seconds(42.2) == "42 s"
    assert format_seconds(185) == "3 min 05 s"
    assert format_seconds(3720) == "1 h 02 min"
