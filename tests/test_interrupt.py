"""Ctrl-C: an interrupted run leaves its directory consistent, says so, and resumes to the
end of the uninterrupted run (issue 6, item 7; issue 8, item 3).

Real SIGINTs are raised in the test process (pytest runs tests in the main thread, where
the run installs its handler): the first asks the run to stop after its step, a second one
stops it at once, inside a step.
"""

from __future__ import annotations

import signal

import checkpoint_runs
import numpy as np
import pytest
from checkpoint_runs import (
    assert_consistent,
    assert_same_run,
    at_clean_points,
    small_case,
    start_run,
)

import dem.run.simulation
from dem.io.checkpoint import read_checkpoint
from dem.io.state import read_state
from dem.run import Simulation


@pytest.fixture(autouse=True)
def ctrl_c_as_a_terminal_has_it():
    # A suite started in the background of a non-interactive shell (nohup, `&`, some CI
    # runners) inherits SIGINT ignored, and the run then rightly leaves it alone
    # (dem.run.interrupt); one started from a thread that blocks SIGINT inherits it
    # *blocked*, and a raised SIGINT then waits undelivered: both made these tests fail as
    # "DID NOT RAISE" (the second reproduced by starting pytest from a parent with SIGINT
    # in its mask). These tests are about a process whose Ctrl-C works, so they give it
    # Python's default handler and an unblocked SIGINT, and put back what was there.
    previous = signal.getsignal(signal.SIGINT)
    if previous is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    blocked = signal.SIGINT in signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])
    yield
    if blocked:
        signal.pthread_sigmask(signal.SIG_BLOCK, [signal.SIGINT])
    signal.signal(signal.SIGINT, previous)


def signal_at(monkeypatch, step: int, count: int):
    """Make ``count`` SIGINTs arrive just before the NSCD step that ends at ``step``."""
    real = dem.run.simulation.nscd_step

    def step_with_signals(scene, detector, parameters):
        if scene.step + 1 == step:
            for _ in range(count):
                signal.raise_signal(signal.SIGINT)
        return real(scene, detector, parameters)

    monkeypatch.setattr(dem.run.simulation, "nscd_step", step_with_signals)


def test_ctrl_c_stops_after_the_step_and_leaves_the_directory_consistent(monkeypatch, tmp_path):
    path = tmp_path / "run"
    simulation = start_run(small_case(), path)
    stop = 190  # in the punching (the deposition takes about 100 steps)
    signal_at(monkeypatch, stop, count=1)
    with pytest.raises(KeyboardInterrupt):
        simulation.run()
    simulation.run_dir.close()
    # The step the signal arrived in was finished, and the run stopped right after it.
    assert simulation.scene.step == stop and simulation.where[1] == "punching"
    assert simulation.stopped_by == signal.SIGINT  # which signal: the exit code's choice
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handler put back
    assert_consistent(path, stop)
    interrupted = read_state(path / "state" / "interrupted.h5")
    assert interrupted.step == stop
    assert np.array_equal(interrupted.bodies.temperature, simulation.scene.bodies.temperature)
    assert read_checkpoint(path / "state" / "checkpoint.h5").scene.step == stop
    log = (path / "run.log").read_text()
    assert f"interrupted at t = {simulation.scene.time:.6g} s, step {stop}" in log
    assert f"resume with demfem run {path / 'case.toml'} --resume {path}" in log

    monkeypatch.undo()
    resumed = Simulation.resume(path)
    resumed.run()
    resumed.run_dir.close()
    assert not (path / "state" / "interrupted.h5").exists()  # the stop is undone
    assert_same_run(checkpoint_runs.straight(), resumed)


def test_a_second_ctrl_c_stops_inside_the_step_and_the_last_checkpoint_is_kept(
    monkeypatch, tmp_path
):
    path = tmp_path / "run"
    simulation = start_run(small_case(), path)

    def checkpoint_at_150(sim):  # the last checkpoint before the stop
        if sim.scene.step == 150:
            sim.write_checkpoint()

    simulation.add_observer(at_clean_points(checkpoint_at_150))
    signal_at(monkeypatch, 181, count=2)  # the second raises at once, before step 181
    with pytest.raises(KeyboardInterrupt):
        simulation.run()
    simulation.run_dir.close()
    assert simulation.scene.step == 180
    # Rows, frames and states up to step 180 were written, complete; the state of record is
    # the checkpoint of step 150, which a resume continues from (cutting the rest back).
    assert_consistent(path, 180)
    assert read_state(path / "state" / "interrupted.h5").step == 150
    assert "interrupted inside a step" in (path / "run.log").read_text()

    monkeypatch.undo()
    resumed = Simulation.resume(path)
    resumed.run()
    resumed.run_dir.close()
    assert_same_run(checkpoint_runs.straight(), resumed)


def test_a_blocked_sigint_is_said(tmp_path):
    # The run installs its handler but says the signal cannot reach it (run.log).
    signal.pthread_sigmask(signal.SIG_BLOCK, [signal.SIGINT])
    try:
        simulation = start_run(small_case("heat.enabled=false", "run.duration=0.001"), tmp_path)
        simulation.run()
        simulation.run_dir.close()
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])
    assert "SIGINT is blocked in this process" in (tmp_path / "run.log").read_text()


@pytest.mark.slow
def test_ctrl_c_in_the_frozen_heating(monkeypatch, tmp_path):
    # The frozen heating has no NSCD step: the stop request is honoured between heat steps.
    # What this run itself did is recorded, so that a failure says which precondition
    # failed rather than "DID NOT RAISE": SIGINT a plain process's and unblocked (the
    # fixture), this run's frozen heating reached at its step 4, the handler the run
    # installed in place when the signal was raised, the stop then requested.
    handler = signal.getsignal(signal.SIGINT)
    assert handler is signal.default_int_handler or handler is signal.SIG_DFL, (
        f"an earlier test left SIGINT handled by {handler!r}"
    )
    assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, [])
    path = tmp_path / "run"
    simulation = start_run(small_case(), path)
    seen = {"frozen steps": [], "handler": None, "requested": None}

    def interrupt(sim):
        at = sim.where[1:]
        if at[0] == "heating (frozen)":
            seen["frozen steps"].append(at[1])
        if at == ("heating (frozen)", 4):
            seen["handler"] = signal.getsignal(signal.SIGINT)
            signal.raise_signal(signal.SIGINT)  # handled before it returns (main thread)
            seen["requested"] = sim._stop.requested

    simulation.add_observer(at_clean_points(interrupt))
    try:
        simulation.run()
        stopped = False
    except KeyboardInterrupt:
        stopped = True
    simulation.run_dir.close()
    assert 4 in seen["frozen steps"], f"the frozen heating's step 4 was not reached: {seen}"
    assert seen["handler"] == simulation._stop._request, f"not the run's handler: {seen}"
    assert seen["requested"] and stopped, f"the signal did not reach the run: {seen}"
    assert simulation.where[1:] == ("heating (frozen)", 4)
    assert_consistent(path, simulation.scene.step)
    resumed = Simulation.resume(path)
    resumed.run()
    resumed.run_dir.close()
    assert_same_run(checkpoint_runs.straight(), resumed)
