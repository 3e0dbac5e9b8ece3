"""Runs of whole cases: deposition, the driven punch, non-convergence and blow-ups reported."""

from __future__ import annotations

import csv
import re

import checkpoint_runs
import numpy as np
import pytest

from cases import CASES_DIR, load_case
from dem.build import build_scene
from dem.errors import RunError
from dem.io.state import read_state
from dem.run import Simulation
from dem.rundir import RunDirectory

FLAGSHIP = CASES_DIR / "punch_2d.toml"
G = 9.81


def small_case(*overrides: str, count: int = 120):
    """The flagship, loose and small, mechanics only (the heat is tested in test_heating.py)."""
    base = ["particles.initial=loose", f"particles.count={count}", "heat.enabled=false"]
    return load_case(FLAGSHIP, [*base, *overrides])


def bed_weight(case) -> float:
    return float(build_scene(case).bodies.mass.sum() * G)


def test_force_driven_punch_at_rest_walls_carry_weight_plus_force():
    # F is a tenth of the bed's weight, well below the bearing capacity (DESIGN.md: 0.3-0.5).
    probe = small_case()
    force = 0.1 * bed_weight(probe)
    case = small_case("punch.drive=force", f"punch.force={force!r}", "mechanics.tolerance=1e-6")
    scene = build_scene(case)
    simulation = Simulation(case, scene)
    phases = simulation.run()
    assert [p.name for p in phases] == ["deposition", "punching"]
    assert all(p.at_rest for p in phases)
    report = simulation.last_report
    weight = scene.bodies.mass.sum() * G
    # At rest the walls carry the bed and the punch's load; the punch is pushed by F and held
    # by the bed. 1e-3 relative: the momentum still changing at rest (KE/m < 1e-7 J/kg).
    assert report.wall_force[-1] == pytest.approx(weight + force, rel=1e-3)
    assert report.punch_force == pytest.approx(force, rel=1e-3)
    assert abs(scene.punch.velocity[-1]) < 1e-3


def test_velocity_driven_punch_reaches_its_depth_and_the_bed_settles(tmp_path):
    case = small_case(count=300)
    scene = build_scene(case)
    run_dir = RunDirectory(tmp_path / "run", case)
    simulation = Simulation(case, scene, run_dir)
    phases = simulation.run()
    run_dir.close()
    punch = scene.punch
    assert phases[-1].at_rest
    # The drive stops the face exactly `indentation` below the surface it was placed over.
    assert punch.face_height == pytest.approx(
        punch.surface_reference - case.punch.indentation, abs=1e-12
    )
    assert simulation.last_report.punch_force > 0
    with open(run_dir.steps_csv, newline="") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == scene.step and rows[-1]["phase"] == "punching"
    assert float(rows[-1]["punch_position"]) == pytest.approx(punch.face_height, abs=1e-12)
    packed = read_state(run_dir.path / "packed.h5")
    assert packed.bodies.count == 300 and packed.step == phases[0].steps


def test_non_convergence_is_counted_and_warned(tmp_path):
    # Three sweeps a step cannot settle a falling bed: the run ends, unconverged steps counted.
    case = small_case("mechanics.max_iterations=3", "run.deposition_time=0.05")
    run_dir = RunDirectory(tmp_path / "run", case)
    simulation = Simulation(case, build_scene(case), run_dir)
    with pytest.raises(RunError, match="not at rest|blow-up"):
        simulation.run()
    run_dir.close()
    summary = simulation.phases[0]
    assert summary.unconverged > 0
    with open(run_dir.steps_csv, newline="") as file:
        converged = [row["converged"] for row in csv.DictReader(file)]
    assert converged.count("0") == summary.unconverged
    assert "stopped at its cap of 3 sweeps" in (run_dir.path / "run.log").read_text()


def test_punch_forced_beyond_the_bearing_capacity_sinks_and_the_run_ends(tmp_path):
    # LMGC90's runs blow up here (DESIGN.md: 16 bed weights). Ours must end either way,
    # at rest or stopped by a blow-up check, never hang; the punch sinks deep into the bed.
    probe = small_case()
    force = 16.0 * bed_weight(probe)
    case = small_case("punch.drive=force", f"punch.force={force!r}", "run.duration=1.0")
    scene = build_scene(case)
    simulation = Simulation(case, scene)
    try:
        simulation.run()
    except RunError as error:
        assert "blow-up in punching" in str(error)
    punch = scene.punch
    # Deeper than the velocity drive's depth: a thin bed of 120 grains (about 10 mm) lets the
    # punch in until the grains jam against the floor.
    assert punch.surface_reference - punch.face_height > case.punch.indentation


def test_a_blow_up_stops_the_run_and_writes_the_last_good_state(tmp_path):
    probe = small_case()
    force = 16.0 * bed_weight(probe)
    settled = small_case("run.duration=0")
    deposition = RunDirectory(tmp_path / "deposition", settled)
    Simulation(settled, build_scene(settled), deposition).run()
    deposition.close()
    # From the settled bed, the forced punch reaches a few cm/s within a few steps: a cap of
    # 2 cm/s trips for sure (and only the punching can trip it).
    case = small_case(
        "particles.initial=packed", f"particles.packed_state='{deposition.path / 'packed.h5'}'",
        "punch.drive=force", f"punch.force={force!r}", "mechanics.max_speed=0.02",
    )  # fmt: skip
    run_dir = RunDirectory(tmp_path / "run", case)
    simulation = Simulation(case, build_scene(case), run_dir)
    with pytest.raises(
        RunError, match="blow-up in punching at step .* faster than mechanics.max_speed"
    ) as caught:
        simulation.run()
    run_dir.close()
    last_good = read_state(run_dir.path / "state" / "last_good.h5")
    assert f"(step {last_good.step})" in str(caught.value)
    assert f"at step {last_good.step + 1}" in str(caught.value)
    assert np.isfinite(last_good.bodies.position).all()


def test_deposition_is_reproducible_from_the_seed():
    # Deterministic mode (DESIGN.md): the same seed and build give bitwise the same bed.
    def deposit():
        case = small_case("run.duration=0", "run.deterministic=true")
        simulation = Simulation(case, build_scene(case))
        simulation.run()
        return simulation.scene

    first, second = deposit(), deposit()
    assert first.step == second.step > 0
    assert np.array_equal(first.bodies.position, second.bodies.position)
    assert np.array_equal(first.candidates.impulse, second.candidates.impulse)
    other = small_case("run.duration=0", "case.seed=7")
    assert not np.array_equal(
        build_scene(other).bodies.radius, build_scene(small_case()).bodies.radius
    )


def test_progress_lines_give_the_estimated_time_to_go(tmp_path, monkeypatch):
    # A progress line at every step: the deposition and punching may stop early at rest, so
    # their estimate is an upper bound ("≤"); the frozen heating runs its full duration.
    # The bar measures its rate over 2 ms here, not 0.25 s: on an idle machine the whole
    # deposition took less than 0.25 s and no line had a rate (a flaky failure).
    import dem.progress

    monkeypatch.setattr(dem.progress, "_SAMPLE", 0.002)
    case = checkpoint_runs.small_case("run.progress_interval=1e-6")
    run_dir = RunDirectory(tmp_path / "run", case)
    Simulation(case, build_scene(case), run_dir).run()
    run_dir.close()
    lines = (run_dir.path / "run.log").read_text().splitlines()
    deposition = [line for line in lines if " deposition: t = " in line]
    heating = [line for line in lines if " heating (frozen): t = " in line]
    # "ETA --" until the bar has measured its rate (dem.progress._SAMPLE of steps).
    assert deposition and all("; ETA " in line for line in deposition)
    assert all("; ETA ≤" in line for line in deposition if not line.endswith("; ETA --"))
    assert heating and all("; ETA " in line and "≤" not in line for line in heating)
    # The steps/s are the bar's stepping rate (the compilation left out): none before it is
    # measured (the first line: one update, no sample yet), a number after (the smoke's
    # deposition takes hundreds of steps, far more than 2 ms).
    rates = [re.search(r"step \d+, (\S+) steps/s", line).group(1) for line in deposition]
    assert rates[0] == "--" and rates[-1] != "--" and float(rates[-1]) > 0


COLUMN = CASES_DIR / "column.toml"


class _Recorder:
    """An observer keeping each step's phase, candidate keys and normal forces [N], and the
    force the network was frozen under."""

    def __init__(self) -> None:
        self.steps: list[tuple[str, bytes, np.ndarray]] = []
        self.frozen: np.ndarray | None = None

    def on_step(self, simulation, report, phase) -> None:
        table = simulation.scene.candidates
        force = table.impulse[:, 0] / simulation.parameters.dt
        self.steps.append((phase, table.keys().tobytes(), force.copy()))

    def on_freeze(self, simulation, network) -> None:
        self.frozen = simulation.heat.frozen_force.copy()
        self.keys = simulation.scene.candidates.keys().tobytes()


def test_a_listed_start_at_rest_is_judged_at_rest_and_freezes():
    # Issue 13: the column's five spheres rest on the floor from the start; its mechanics
    # runs run.duration = 0.05 s, 50 steps (its listed start has no deposition). Judged at
    # rest, the heating is frozen, not fully coupled at 1 ms steps.
    case = load_case(COLUMN, ["heat.enabled=true", "heat.duration=2", "heat.output_interval=1"])
    recorder = _Recorder()
    simulation = Simulation(case, build_scene(case), observers=[recorder])
    phases = simulation.run()
    assert [p.name for p in phases] == ["mechanics", "heating (frozen)"]
    assert phases[0].steps == 50 and phases[0].at_rest  # the full duration, then judged
    assert recorder.frozen is not None
    assert len(simulation.heat_outputs) == 3  # t = 0, 1, 2 s


def test_the_frozen_network_averages_the_last_steps_of_the_deposition():
    # Issue 13: after a deposition (heat on, no punch) the network is frozen under the
    # forces averaged over the last heat.freeze_average_steps steps of the deposition, the
    # last mechanical phase; they used to be recorded only in heated mechanics, so the
    # network took the last step's impulses. The expected mean is the observer's own,
    # over the steps with the freeze's candidate keys (the same np.mean: exact).
    steps = 10
    case = load_case(
        COLUMN,
        [
            "particles.initial=loose", "particles.positions=[]", "particles.radii=[]",
            "particles.count=24", "particles.radius_min=1e-3",
            "particles.radius_max=1.2e-3", "run.deposit=true", "run.deposition_time=1.0",
            "heat.enabled=true", "heat.duration=1", f"heat.freeze_average_steps={steps}",
        ],
    )  # fmt: skip
    recorder = _Recorder()
    simulation = Simulation(case, build_scene(case), observers=[recorder])
    phases = simulation.run()
    assert [p.name for p in phases] == ["deposition", "heating (frozen)"] and phases[0].at_rest
    last = [force for phase, keys, force in recorder.steps[-steps:] if keys == recorder.keys]
    assert all(phase == "deposition" for phase, _, _ in recorder.steps)
    assert len(last) >= 2  # an average of several steps, not one
    assert np.array_equal(recorder.frozen, np.mean(last, axis=0))
    assert not np.array_equal(recorder.frozen, recorder.steps[-1][2])  # not the last step's


def test_the_step_log_counts_what_its_columns_name(smoke_comparison):
    # steps.csv's contact counts (issue 16), read back against the state file of the same
    # step: every row of the candidate table, those the solver took (a subset), those
    # carrying a normal impulse (a subset of the solved: an unsolved candidate carries none).
    path = smoke_comparison[2]
    with open(path / "steps.csv", newline="") as file:
        rows = {int(row["step"]): row for row in csv.DictReader(file)}
    checked = 0
    for state_file in sorted((path / "state").glob("state_*.h5")):
        scene = read_state(state_file)
        row = rows.get(scene.step)
        if row is None or float(row["time"]) != scene.time:  # the first frame; the final one
            continue
        table = scene.candidates
        assert int(row["candidates"]) == table.count
        assert int(row["loaded_contacts"]) == int(np.count_nonzero(table.impulse[:, 0] > 0))
        assert table.count >= int(row["solved_candidates"]) >= int(row["loaded_contacts"]) > 0
        checked += 1
    assert checked >= 3  # steps 300, 400, 500 (output.every = 100)


def test_the_sweep_options_of_the_case_reach_the_solver(monkeypatch):
    # mechanics.sweep_order / symmetric_sweep / relaxation / parallel_sweep (issue 16): what
    # nscd_step is called with in the run's loop, recorded by a spy around the real step.
    import dem.run.simulation as run_module

    seen = []

    def spy(scene, detector, parameters):
        seen.append(parameters)
        return real(scene, detector, parameters)

    real = run_module.nscd_step
    monkeypatch.setattr(run_module, "nscd_step", spy)
    options = {"sweep_order": "upward", "symmetric": True, "relaxation": 1.3, "parallel": True}
    for overrides, expected in (
        ((), {"sweep_order": "table", "symmetric": False, "relaxation": 1.0, "parallel": False}),
        (("mechanics.sweep_order=upward", "mechanics.symmetric_sweep=true",
          "mechanics.relaxation=1.3", "mechanics.parallel_sweep=true"), options),
    ):  # fmt: skip
        case = small_case(*overrides, count=40)
        simulation = Simulation(case, build_scene(case))
        seen.clear()
        simulation.advance("probe", drive_punch=False, limit=2 * case.mechanics.dt)
        assert len(seen) == 2
        for parameters in seen:
            assert {name: getattr(parameters, name) for name in expected} == expected


def test_the_punching_bar_expects_the_drive_and_the_rest_test_not_the_phase_limit():
    # The flagship's punching stops at rest at about 0.335 s of its 2 s limit: a bar that
    # counts to the limit ended at 17 % with an ETA 2.5-3.9 times too long (verify17). Its
    # expected end is the drive's travel, clearance + indentation at punch.speed, then the
    # rest test's steps — from the case's own numbers here.
    from dem.run import guards

    case = load_case(FLAGSHIP)
    scene = build_scene(case)
    punch = case.punch
    travel = (punch.clearance + punch.indentation) / punch.speed  # 3 mm at 10 mm/s: 0.3 s
    rest = case.run.rest_steps * case.mechanics.dt
    assert guards.drive_end(scene, rest) == pytest.approx(travel + rest, rel=1e-9)
    scene.punch.centre[-1] -= punch.clearance + punch.indentation  # at the target depth
    assert guards.drive_end(scene, rest) == pytest.approx(rest, abs=1e-12)
    forced = build_scene(load_case(FLAGSHIP, ["punch.drive=force", "punch.force=1.0"]))
    assert guards.drive_end(forced, rest) is None  # a force drive: nothing to foresee
