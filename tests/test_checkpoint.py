"""Checkpoint and restart: a run stopped at any clean point and resumed ends bitwise where the
same run taken straight through ends (DESIGN.md, Deterministic mode; issue 8, item 3).

The reference is the uninterrupted run itself, in the same process (same build, one
thread): any part of the state a checkpoint forgot — a detector reference, the
Crank–Nicolson start-up count, the rest counter, the force average of the frozen network,
the heat-output clock — changes a later step and shows as a difference here.
"""

from __future__ import annotations

import io
import time

import checkpoint_runs
import numpy as np
import pytest
from checkpoint_runs import COUPLED, assert_same_run, small_case, start_run, stop_at

from dem.errors import InputError
from dem.io.checkpoint import read_checkpoint
from dem.io.state import write_state
from dem.progress import Progress
from dem.run import Simulation


@pytest.fixture
def straight():
    return checkpoint_runs.straight()


@pytest.fixture
def straight_coupled():
    return checkpoint_runs.straight(*COUPLED)


def stop_and_resume(case, path, *stops):
    """Run, stopping at each of ``stops`` ((phase, steps, stage) hooks) and resuming."""
    simulation = start_run(case, path)
    for phase, steps, stage in stops:
        simulation.add_observer(stop_at(phase, steps, stage))
        with pytest.raises(KeyboardInterrupt):
            simulation.run()
        simulation.run_dir.close()
        assert simulation.where[1:] == ((phase, steps) if phase else (None, 0))
        simulation = Simulation.resume(path)
    simulation.run()
    simulation.run_dir.close()
    return simulation


@pytest.mark.parametrize(
    "phase, steps, stage",
    [
        pytest.param("deposition", 50, None, marks=pytest.mark.slow),  # the bed still falling
        # 5 steps before the bed is found at rest: 15 calm steps counted of the 20 needed.
        ("deposition", -5, None),
        ("punching", 1, None),  # one heat step done: the Crank–Nicolson start-up half done
        pytest.param("punching", 120, None, marks=pytest.mark.slow),  # the punch pressing
        # 5 steps before the freeze: 15 of the 20 force vectors the frozen network averages.
        ("punching", -5, None),
        (None, 0, "heating"),  # between the stages: the heat outputs not started
        ("heating (frozen)", 3, None),  # 1.5 s into the frozen heating, between two outputs
    ],
)
def test_stopped_and_resumed_run_equals_the_straight_run(straight, tmp_path, phase, steps, stage):
    if steps < 0:  # counted from the end of the phase in the straight run
        steps += next(p.steps for p in straight.phases if p.name == phase)
    resumed = stop_and_resume(small_case(), tmp_path / "run", (phase, steps, stage))
    assert_same_run(straight, resumed)


@pytest.mark.slow
def test_stopped_twice_in_one_phase(straight, tmp_path):
    resumed = stop_and_resume(
        small_case(), tmp_path / "run", ("punching", 60, None), ("punching", 150, None)
    )
    assert_same_run(straight, resumed)


@pytest.mark.slow
def test_stopped_during_the_coupled_heating(straight_coupled, tmp_path):
    assert [p.name for p in straight_coupled.phases][-1] == "heating"
    resumed = stop_and_resume(small_case(*COUPLED), tmp_path / "run", ("heating", 12, None))
    assert_same_run(straight_coupled, resumed)


@pytest.mark.slow
def test_stopped_with_radiation_between_two_linearisations(tmp_path):
    # Radiation re-linearised every 2 frozen steps: the lagged network and its age carry over.
    overrides = ("heat.radiation=true", "heat.radiation_interval=2")
    reference = checkpoint_runs.straight(*overrides)
    resumed = stop_and_resume(
        small_case(*overrides), tmp_path / "run", ("heating (frozen)", 3, None)
    )
    assert_same_run(reference, resumed)


def test_periodic_checkpoints_change_nothing(straight, tmp_path):
    # A checkpoint every 0.2 s of wall time (a run takes over 1 s): the run must not notice.
    simulation = start_run(small_case(), tmp_path / "run")
    simulation.checkpoint_every = 0.2
    simulation.run()
    simulation.run_dir.close()
    assert simulation.checkpoints >= 3  # the first, at least one periodic, the last
    assert_same_run(straight, simulation)


@pytest.mark.slow
def test_a_checkpoint_at_every_step_changes_nothing(straight, tmp_path):
    simulation = start_run(small_case(), tmp_path / "run")
    simulation.checkpoint_every = 1e-12
    simulation.run()
    simulation.run_dir.close()
    assert simulation.checkpoints >= sum(p.steps for p in simulation.phases)
    assert_same_run(straight, simulation)


def test_the_checkpoint_holds_where_the_run_is(tmp_path):
    simulation = start_run(small_case(), tmp_path / "run")
    simulation.add_observer(stop_at("punching", 30, None))
    with pytest.raises(KeyboardInterrupt):
        simulation.run()
    simulation.run_dir.close()
    checkpoint = read_checkpoint(tmp_path / "run" / "state" / "checkpoint.h5")
    # One entry per part of the run (dem.run.checkpoint), plain values in the JSON meta.
    meta = checkpoint.meta
    assert set(meta) == {"run", "messages", "detector", "forces", "heat", "heat_outputs", "outputs"}
    run = meta["run"]
    assert run["stage"] == "punching" and run["loop"]["name"] == "punching"
    assert run["loop"]["done"] == 30
    assert [p["name"] for p in run["phases"]] == ["deposition", "punching"]
    assert meta["heat"]["stepper"]["steps"] == 30  # one heat step per punching step
    # The arrays as datasets: the contact set of the loop's last step, the forces kept.
    assert checkpoint.arrays["run"]["loop"]["previous_set"].dtype == np.int64
    assert meta["forces"]["count"] == 20  # heat.freeze_average_steps, full after 30 steps
    assert checkpoint.scene.step == simulation.scene.step
    assert np.array_equal(checkpoint.scene.bodies.position, simulation.scene.bodies.position)


def test_a_finished_run_resumes_to_nothing(straight, tmp_path):
    resumed = Simulation.resume(straight.run_dir.path)
    resumed.run()
    resumed.run_dir.close()
    assert resumed.scene.step == straight.scene.step
    assert "the run is complete" in (straight.run_dir.path / "run.log").read_text()


def test_resume_refuses_another_case_and_a_missing_checkpoint(straight, tmp_path):
    other = small_case("heat.duration=6")
    with pytest.raises(InputError, match=r"heat.duration = 5.0 there, 6.0 now"):
        Simulation.resume(straight.run_dir.path, other)
    # The progress interval changes no result: allowed.
    Simulation.resume(straight.run_dir.path, small_case("run.progress_interval=1")).run_dir.close()
    with pytest.raises(InputError, match="not a run directory"):
        Simulation.resume(tmp_path)
    (tmp_path / "case.toml").write_text((straight.run_dir.path / "case.toml").read_text())
    with pytest.raises(InputError, match="no checkpoint"):
        Simulation.resume(tmp_path)


def test_a_plain_state_file_is_not_a_checkpoint(straight, tmp_path):
    write_state(tmp_path / "plain.h5", straight.scene)
    with pytest.raises(InputError, match="not a checkpoint"):
        read_checkpoint(tmp_path / "plain.h5")


def test_progress_of_a_resumed_loop_counts_its_rate_from_the_restart():
    # Resumed at 6 of 10 s: after 1 s more of progress, 3 s are left at the rate of this
    # process, not the 4/7 of its elapsed time an estimate from 0 would give.
    progress = Progress("heating", 10.0, "s", stream=io.StringIO(), start=6.0)
    assert progress.eta() is None
    time.sleep(0.05)
    progress.update(7.0)
    # 1 %: the two clock readings (eta's and elapsed's) are microseconds apart in 50 ms.
    assert progress.eta() == pytest.approx(3.0 * progress.elapsed, rel=0.01)
