"""The progress bar: its estimate, what it draws, and log lines beside it on a terminal."""

from __future__ import annotations

import io
import logging
import os
import re
import shlex
import shutil
import subprocess
import sys
import time

import pytest
from rich.console import Console

import dem.progress
from dem.progress import Progress, format_seconds, progress_logging_handler


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def screen(raw: str) -> list[str]:
    """What a terminal shows after ``raw``: characters overwrite in place, ``\\r`` returns,
    ``\\n`` goes down, ESC[2K erases the line, ESC[nA goes up; other sequences (colours,
    cursor visibility) change nothing on the screen."""
    lines, row, col, i = [""], 0, 0, 0
    while i < len(raw):
        if raw[i] == "\x1b":
            match = re.match(r"\x1b\[\??(\d*)([A-Za-z])", raw[i:])
            count, code = match.group(1), match.group(2)
            if code == "K":
                lines[row] = "" if count == "2" else lines[row][:col]
            elif code == "A":
                row -= int(count or 1)
            i += len(match.group(0))
            continue
        if raw[i] == "\r":
            col = 0
        elif raw[i] == "\n":
            row, col = row + 1, 0
            if row == len(lines):
                lines.append("")
        else:
            line = lines[row].ljust(col)
            lines[row] = line[:col] + raw[i] + line[col + 1 :]
            col += 1
        i += 1
    return [line for line in lines if line]


@pytest.fixture(autouse=True)
def interactive_environment(monkeypatch):
    """The environment of a person at a terminal, whatever runs the tests: a CI runner sets
    ``CI`` (the bars then draw nothing, by design) and may set ``TERM=dumb``; either made
    the terminal tests here see an empty screen in the project's own CI run."""
    monkeypatch.delenv("CI", raising=False)
    monkeypatch.setenv("TERM", "xterm-256color")


@pytest.fixture
def terminal(monkeypatch):
    """The shared console drawing on a fake terminal of 120 columns."""
    stream = Terminal()
    shared = Console(file=stream, force_terminal=True, width=120, markup=False,
                     highlight=False, emoji=False)  # fmt: skip
    monkeypatch.setattr(dem.progress, "_CONSOLE", shared)
    return stream


def logger_to_console(name: str) -> logging.Logger:
    logger = logging.getLogger(name)
    logger.handlers.clear()
    logger.addHandler(progress_logging_handler())
    logger.setLevel(logging.INFO)
    logger.propagate = False
    return logger


def test_log_lines_on_a_terminal_keep_their_own_lines_above_the_bar(terminal):
    # The recording: "…ETA ≤1 h 21 minpunching: t = 0.238 s, …" — a log line
    # written over the bar. Here every message is a whole line of the screen, in order, and
    # the bar's last state is the line after them.
    log = logger_to_console("test.progress.terminal")
    with Progress("punching", 2.0, "s", may_stop_early=True) as bar:
        for k in range(1, 6):
            bar.update(0.4 * k)
            log.info("punching: t = %.3f s, step %d", 0.4 * k, 400 * k)
            time.sleep(0.21)  # past the redraw interval: the bar is drawn between messages
    log.info("punching: at rest")
    shown = screen(terminal.getvalue())
    messages = [f"punching: t = {0.4 * k:.3f} s, step {400 * k}" for k in range(1, 6)]
    assert shown[:5] == messages
    assert shown[5].startswith("punching  [############] 100%  2/2 s")
    assert shown[6:] == ["punching: at rest"]


def test_nothing_but_plain_lines_off_a_terminal(monkeypatch):
    pipe = io.StringIO()  # not a TTY: a log file, a pipe, CI
    monkeypatch.setattr(dem.progress, "_CONSOLE", Console(file=pipe, markup=False,
                        highlight=False, emoji=False))  # fmt: skip
    log = logger_to_console("test.progress.pipe")
    with Progress("heating", 4, "s") as bar:
        for k in range(1, 5):
            bar.update(k)
        log.info("heating: t = 4 s [K] %s", "x" * 150)  # no wrapping, no markup
    assert pipe.getvalue() == "heating: t = 4 s [K] " + "x" * 150 + "\n"


def test_the_eta_counts_the_stepping_rate_not_the_compilation():
    # The first two steps compile (0.5 s each here; a minute with an empty numba cache),
    # then 10 ms steps. The estimate for the 40 steps left is their stepping time, ~0.4 s,
    # not elapsed × 40/30 ≥ 1.7 s (the "≤12 h 35 min for a 30 s run").
    progress = Progress("loop", 70, "steps", stream=io.StringIO())
    time.sleep(0.5)
    progress.update(1)
    time.sleep(0.5)
    progress.update(2)
    for k in range(3, 31):
        time.sleep(0.01)
        progress.update(k)
    eta = progress.eta()
    # sleep() waits at least its time: ≥ 40·10 ms; < 1.2 s unless the 10 ms sleeps take
    # 30 ms on average (a machine stalled far beyond its usual load).
    assert 0.4 <= eta < 1.2


def test_eta_before_a_second_update_scales_the_elapsed_time():
    progress = Progress("loop", 10.0, "s", stream=io.StringIO())
    assert progress.eta() is None and progress.eta_text() == "ETA --"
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

    stream = Terminal()
    progress = Progress("deposit", 4, "s", may_stop_early=True, stream=stream)
    progress.update(1)
    progress.update(4)
    progress.close()
    shown = screen(stream.getvalue())
    assert len(shown) == 1 and shown[0].startswith("deposit")
    assert "100%" in shown[0] and "4/4 s" in shown[0] and "ETA ≤" in shown[0]
    assert stream.getvalue().endswith("\n\x1b[?25h")  # the line ended, the cursor back


def test_format_seconds():
    assert format_seconds(42.2) == "42 s"
    assert format_seconds(185) == "3 min 05 s"
    assert format_seconds(3720) == "1 h 02 min"


def test_the_text_shows_no_estimate_before_the_stepping_rate_is_measured():
    # After the first update only, the fallback would count the compile time: a recording
    # with an empty numba cache showed "0.001/2 s  elapsed 1 min 43 s  ETA ≤57 h 36 min".
    progress = Progress("punching", 2.0, "s", may_stop_early=True, stream=io.StringIO())
    time.sleep(0.3)  # the compilation
    progress.update(0.001)
    assert progress.eta() is not None and progress.eta_text() == "ETA --"
    progress.update(0.002)
    assert progress.eta_text() == "ETA --"  # the rate needs 0.25 s of steps after that
    time.sleep(0.3)
    progress.update(0.5)
    # 0.498 s in 0.3 s: 1.5 s left take ~0.9 s — not the 3 s the compile would add.
    assert progress.eta_text().startswith("ETA ≤") and progress.eta() < 2.0
    progress.update(2.0)
    assert progress.eta_text() == "ETA ≤0 s"


@pytest.mark.parametrize("variable, value", [("CI", "true"), ("TERM", "dumb")])
def test_a_ci_runner_or_a_dumb_terminal_gets_no_bar(monkeypatch, variable, value):
    # A CI log is read afterwards, not watched: redrawn bars would fill it with escape codes.
    monkeypatch.setenv(variable, value)
    stream = Terminal()
    with Progress("heating", 4, "s", stream=stream) as bar:
        bar.update(2)
        bar.update(4)
    assert stream.getvalue() == ""


def test_the_stepping_rate_leaves_the_compilation_out(monkeypatch):
    # The run log's "N steps/s" (dem.run.simulation.advance) takes the bar's stepping rate:
    # on a clock of our own, a first step that compiles for 100 s, then steps of 10 ms.
    # The stepping rate is 100 steps/s; the whole-elapsed rate would say about 1.
    now = [0.0]
    monkeypatch.setattr(dem.progress.time, "perf_counter", lambda: now[0])
    progress = Progress("loop", 1000, "steps", stream=io.StringIO())
    assert progress.stepping_rate() is None  # nothing done
    now[0] = 100.0
    progress.update(1)
    assert progress.stepping_rate() is None  # one update: nothing measured yet
    assert progress.rate() == pytest.approx(0.01)  # the fallback counts the compile
    for k in range(2, 102):
        now[0] += 0.01
        progress.update(k)
    # Exact on this clock: samples every 0.25 s of 1-step updates 10 ms apart; the latter
    # half of the measured window holds whole steps only, so the rate is 100 to round-off.
    assert progress.stepping_rate() == pytest.approx(100.0, rel=1e-9)


@pytest.mark.skipif(shutil.which("script") is None, reason="needs util-linux's script")
def test_a_recorded_run_in_a_real_terminal_keeps_every_log_line_whole(tmp_path):
    # The issue's own check: `script` records a run in a pseudo-terminal (rich then draws
    # its bar), the recording is replayed through screen(), and every line of run.log is
    # a whole line of the screen, in order; every other line is a bar's last state.
    out, record = tmp_path / "run", tmp_path / "typescript"
    # A log line at nearly every one of the 240 heat steps, whatever the machine's speed
    # (the lines come from run.progress_interval only), while the bar is shown.
    command = (
        f"{shlex.quote(sys.executable)} -m coupling.cli run chain --out {shlex.quote(str(out))} "
        "--set run.progress_interval=0.001 --set heat.duration=12000"
    )
    environment = {**os.environ, "TERM": "xterm-256color", "COLUMNS": "120", "LINES": "40"}
    environment.pop("CI", None)
    subprocess.run(["script", "-q", "-e", "-c", command, str(record)], env=environment,
                   stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, check=True,
                   timeout=300)  # fmt: skip
    raw = record.read_text(encoding="utf-8", errors="replace")
    if raw.startswith("Script started"):
        raw = raw.split("\n", 1)[1]
    raw = raw.split("\nScript done", 1)[0]
    assert "\x1b[?25l" in raw  # a bar was drawn (rich hides the cursor while it is shown)
    shown = screen(raw.replace("\r\n", "\n"))
    messages = [line.split(" INFO ", 1)[1] for line in
                (out / "run.log").read_text(encoding="utf-8").splitlines()]  # fmt: skip
    assert sum("heating (frozen): t = " in m for m in messages) >= 3
    bar = re.compile(r"^heating\s+\[[#.]{12}\]\s+\d+%  \S+/\S+ s  elapsed .+  ETA (--|\d.*)$")
    logged = [line for line in shown if not bar.match(line)]
    # The run log's lines, then the summary the command prints after it.
    assert logged[: len(messages)] == messages
    assert any(line.strip().startswith("analytic check: steady state") for line in logged)
    assert len(shown) - len(logged) >= 1  # the bar's last state kept its own line


def test_an_expected_end_before_the_limit_is_what_the_bar_and_the_eta_run_to(monkeypatch):
    # The flagship's punching: a 2 s limit, a drive that ends (with the rest test) at
    # 0.32 s. On a clock of our own the loop steps 0.01 s of simulated time per 0.1 s of
    # wall time, so after 0.16 s done, 0.16 s are left to the expected end (1.6 s of wall
    # time) and 1.84 s to the limit (18.4 s): exact to round-off on this clock.
    now = [0.0]
    monkeypatch.setattr(dem.progress.time, "perf_counter", lambda: now[0])
    bar = Progress("punching", 2.0, "s", may_stop_early=True, stream=io.StringIO(),
                   expected=0.32)  # fmt: skip
    for k in range(1, 17):
        now[0] += 0.1
        bar.update(0.01 * k)
    assert bar.eta() == pytest.approx(1.6, rel=1e-9)
    assert bar.eta_text() == "ETA 2 s (≤18 s)"
    assert "[######......]  50%  0.16/0.32 s (≤2 s)" in bar.line()
    # Past the expected end (the bed not yet at rest) the estimate is to the limit again,
    # an upper bound; the bar stays full.
    for k in range(17, 35):
        now[0] += 0.1
        bar.update(0.01 * k)
    assert bar.eta() == pytest.approx((2.0 - 0.34) / 0.1, rel=1e-9)
    assert bar.eta_text() == "ETA ≤17 s"
    assert "[############] 100%  0.34/0.32 s (≤2 s)" in bar.line()
    # An expected end outside (start, total) is no expected end.
    assert Progress("loop", 2.0, "s", stream=io.StringIO(), expected=2.0).expected is None


def test_the_bar_is_shown_before_the_first_step_ends(monkeypatch):
    # With an empty numba cache the flagship's first punching step compiles for 48 s: the
    # bar drawn at its first update left the terminal silent all that time. Now it is shown
    # when the loop starts, at 0 % with no estimate, its elapsed time ticking.
    stream = Terminal()
    bar = Progress("punching", 2.0, "s", may_stop_early=True, stream=stream)
    time.sleep(1.2)  # the live line redraws itself twice a second
    shown = screen(stream.getvalue())
    bar.close()
    assert len(shown) == 1
    # elapsed 0 or 1 s: which redraw came last depends on the machine's load.
    assert re.match(r"punching  \[\.{12}\]   0%  0/2 s  elapsed [01] s  ETA --$", shown[0])


def test_remeasure_forgets_the_cheap_steps_rate(monkeypatch):
    # The punch's approach: cheap steps; then it bears on the bed and each step costs
    # more. After remeasure() the ETA is '--' until the new rate is measured, then it is
    # the new rate's, not a mix with the approach's (which read a fifth of the actual time).
    monkeypatch.setattr(dem.progress, "_SAMPLE", 0.05)
    progress = Progress("punching", 100, "steps", stream=io.StringIO(), await_remeasure=True)
    for k in range(1, 41):  # 40 steps of 2 ms: the approach, whose rate foretells nothing
        time.sleep(0.002)
        progress.update(k)
        assert progress.eta_text() == "ETA --"  # however long it has been measured
    progress.remeasure()
    assert progress.eta_text() == "ETA --"
    for k in range(41, 61):  # 20 steps of 10 ms
        time.sleep(0.01)
        progress.update(k)
    # 40 steps left at ≥ 10 ms each: at least 0.4 s (sleep waits at least its time), from
    # the 10 ms steps alone (the 2 ms steps' rate would say about 0.08 s).
    assert progress.eta() >= 0.4
