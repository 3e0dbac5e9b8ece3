"""Nothing wrong passes silently (issue 14): each of its findings, refused or reported.

Every test here failed before the issue's work (the finding's number in its name's
comment) and passes now: bad packed states, absurd values and sizes are refused before the
run directory exists, with one line naming the file or key; non-finite numbers stop the
run as a RunError at their step; a scene with no physics says so; write failures are one
line and the checkpoint stays resumable; SIGTERM stops a run like Ctrl-C.
"""

from __future__ import annotations

import errno
import os
import shutil
import signal
from pathlib import Path

import checkpoint_runs
import h5py
import numpy as np
import pytest
from checkpoint_runs import assert_same_run, at_clean_points, small_case, start_run

import dem.run.simulation
from cases import CASES_DIR, load_case, parse_case
from cases.budget import check_count
from cases.errors import InputError, RunError
from coupling.cli import main
from dem.io.state import read_state
from dem.run import Simulation, guards
from dem.run.interrupt import EXIT_CODES, StopRequest

FLAGSHIP = CASES_DIR / "punch_2d.toml"
PACKED = CASES_DIR / "punch_2d_packed.h5"


def run_cli(argv, capsys) -> tuple[int, str]:
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


# ---------------------------------------------------------------- finding 1: packed states
@pytest.mark.parametrize(
    "dataset, entry, value, named",
    [
        ("scene/time", (), np.nan, "/scene/time = nan: must be finite"),
        ("scene/step", (), -5, "/scene/step = -5: must be >= 0"),
        ("candidates/candidate", 4, 1000000, "/candidates/candidate[4] = 1000000"),
        ("bodies/temperature", 7, np.inf, "/bodies/temperature[7] = inf"),
        ("candidates/antagonist", 0, -1, "/candidates/antagonist[0] = -1"),
    ],
)
def test_a_bad_packed_state_is_refused_before_the_run_directory(
    tmp_path, capsys, dataset, entry, value, named
):
    # Before: time NaN ran to exit 0 ("simulated nan s"), step -5 wrote state_-00005.h5,
    # candidate 1000000 failed mid-run naming neither the file nor the key.
    bad = tmp_path / "bad.h5"
    shutil.copy(PACKED, bad)
    with h5py.File(bad, "r+") as file:
        file[dataset][entry] = value
    out = tmp_path / "run"
    code, err = run_cli(
        ["run", FLAGSHIP, "--out", out, "--set", f"particles.packed_state={bad}"], capsys
    )
    assert code == 3 and f"{bad}:{named}" in err and "Traceback" not in err
    assert not out.exists()  # refused before the run directory


def test_a_checkpoint_with_an_unsorted_table_is_refused(tmp_path):
    bad = tmp_path / "unsorted.h5"
    shutil.copy(PACKED, bad)
    with h5py.File(bad, "r+") as file:
        for name in ("kind", "candidate", "antagonist"):  # the first two rows swapped
            column = file[f"candidates/{name}"][()]
            file[f"candidates/{name}"][:2] = column[[1, 0]]
    read_state(bad)  # a plain reader takes it (the table's order is a run's concern)
    with pytest.raises(InputError, match="strictly increasing"):
        read_state(bad, ordered=True)


def test_a_directory_as_the_packed_state_is_named_a_directory(tmp_path, capsys):
    # Finding 10: it was "no such file".
    code, err = run_cli(["case", FLAGSHIP, "--set", f"particles.packed_state={tmp_path}"], capsys)
    # `demfem case` builds the scene as `demfem run` does (both refuse the same inputs)
    assert code == 3 and "is a directory, not a state file" in err
    code, err = run_cli(
        ["run", FLAGSHIP, "--out", tmp_path / "r", "--set", f"particles.packed_state={tmp_path}"],
        capsys,
    )
    assert code == 3 and "is a directory, not a state file" in err


# ---------------------------------------------------------------- findings 2, 8, 10: values
@pytest.mark.parametrize(
    "override, named",
    [
        ("materials.steel.density=1e300", "materials.steel.density = 1e+300"),  # finding 2
        ("materials.steel.conductivity=1e200", "materials.steel.conductivity = 1e+200"),  # 8
        ("mechanics.dt=1e-300", "mechanics.dt = 1e-300"),  # 10: was "detector.skin = inf"
        ("materials.steel.density=1e-300", "materials.steel.density = 1e-300"),  # 10
        ("box.size=[0.12, 1e60]", "box.size[1] = 1e+60"),
    ],
)
def test_absurd_magnitudes_are_refused_by_name(capsys, override, named):
    code, err = run_cli(["case", FLAGSHIP, "--set", override], capsys)
    assert code == 3 and named in err and "magnitude" in err
    assert "RuntimeWarning" not in err


def test_a_step_that_never_ends_is_refused():
    with pytest.raises(InputError, match="mechanics.dt = 1e-40: makes 3e.40 steps"):
        load_case(FLAGSHIP, ["mechanics.dt=1e-40"])


# ---------------------------------------------------------------- finding 6: sizes
@pytest.mark.parametrize(
    "case, overrides, named",
    [
        ("punch_3d.toml", ["particles.count=1000000000", "particles.initial=loose"],
         "particles.count = 1000000000: 1e+09 particles need about 3.73 TiB"),
        ("lattice_2d.toml", ["lattice.columns=200000"], "lattice.columns = 200000: 4e+10"),
    ],
)  # fmt: skip
def test_sizes_beyond_the_memory_are_refused_before_allocating(case, overrides, named):
    with pytest.raises(InputError) as error:
        load_case(CASES_DIR / case, overrides)
    assert str(error.value).startswith(named) and "available" in str(error.value)


def test_a_grid_of_a_billion_points_is_refused():
    with pytest.raises(
        InputError, match=r"grid = 1000000000.0: 1e\+09 grid points need about 93.1 GiB"
    ):
        check_count("grid", 1e9, 1e9, 100, "grid points", available=2**30)
    check_count("grid", 10, 10, 100, "grid points", available=2**30)  # fits: nothing said


# ---------------------------------------------------------------- finding 7: types
@pytest.mark.parametrize(
    "overrides, named",
    [
        (["contact_laws.pair=[1]"], "contact_laws.pair[0] = 1: must be a table"),
        (['contact_laws.pair=["steel"]'], "contact_laws.pair[0] = 'steel': must be a table"),
        (["case.smoke=[1, 2]"], "case.smoke[0] = 1: must be an override"),
        (['case.smoke=["heat.duration"]'], "case.smoke[0] = 'heat.duration': must be an override"),
    ],
)
def test_wrong_types_are_one_line(overrides, named):
    with pytest.raises(InputError) as error:
        load_case(FLAGSHIP, overrides)
    assert str(error.value).startswith(named)


def test_a_case_file_with_bad_smoke_is_named_with_smoke(tmp_path, capsys):
    text = FLAGSHIP.read_text().replace(
        'smoke = ["heat.duration=20", "heat.output_interval=5"]', "smoke = [1, 2]"
    )
    (tmp_path / "punch_2d_packed.h5").symlink_to(PACKED)
    (tmp_path / "c.toml").write_text(text)
    code, err = run_cli(["case", tmp_path / "c.toml", "--smoke"], capsys)
    assert code == 3 and "case.smoke[0] = 1" in err  # was an AttributeError traceback


@pytest.mark.parametrize(
    "mesh_size, width, named",
    [(-1.0, None, "--mesh-size = -1.0"), (float("nan"), None, "--mesh-size = nan"),
     (None, -1.0, "--width = -1.0"), (None, 1e300, "--width = 1e+300")],
)  # fmt: skip
def test_compare_options_are_refused_before_the_dem_runs(mesh_size, width, named):
    from cases.loader import validate_compare_options

    with pytest.raises(InputError) as error:
        validate_compare_options(mesh_size, width)
    assert str(error.value).startswith(named)
    validate_compare_options(0.006, None)  # a length: accepted
    validate_compare_options()


# ---------------------------------------------------------------- finding 4: names
def test_a_case_name_that_is_a_path_writes_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, err = run_cli(["run", FLAGSHIP, "--set", 'case.name="../../escaped"'], capsys)
    assert code == 3 and "case.name" in err
    assert not any(tmp_path.parent.glob("escaped")) and not (tmp_path / "runs").exists()


# ---------------------------------------------------------------- finding 2: non-finite numbers
def test_a_nan_impulse_stops_the_run_at_its_step(monkeypatch, tmp_path):
    real = dem.run.simulation.nscd_step

    def poisoned(scene, detector, parameters):
        report = real(scene, detector, parameters)
        if scene.step == 30 and scene.candidates.count:
            scene.candidates.impulse[0, 0] = np.nan
        return report

    monkeypatch.setattr(dem.run.simulation, "nscd_step", poisoned)
    simulation = start_run(small_case(), tmp_path / "run")
    with pytest.raises(RunError, match=r"at step 30 .*impulse of candidate .* is not finite"):
        simulation.run()
    simulation.run_dir.close()
    assert read_state(tmp_path / "run" / "state" / "last_good.h5").step == 29


def test_the_solver_residual_nan_is_a_blow_up():
    case = small_case()
    from dem.build import build_scene

    scene = build_scene(case)

    class Report:
        residual = float("nan")
        punch_force = 0.0
        min_gap = 0.0

    assert guards.blow_up(scene, Report(), guards.Limits.from_case(case)) == (
        "the solver's residual is NaN"
    )


def test_a_ledger_that_does_not_close_or_is_not_finite_is_named():
    from dem.thermal import EnergyLedger

    closed = EnergyLedger(reservoirs={"punch": 10.0}, stored=10.0 + 1e-9)  # 1e-10 of it
    assert guards.ledger_problem(closed) is None
    leaking = EnergyLedger(reservoirs={"punch": 10.0}, stored=10.001)
    assert "does not close: residual 0.001 J" in guards.ledger_problem(leaking)
    assert "stored term is nan" in guards.ledger_problem(EnergyLedger(stored=float("nan")))
    assert guards.non_finite_temperature(np.array([300.0, np.inf])) == (
        "the temperature of particle 1 is inf"
    )


def test_a_ledger_that_moved_no_heat_closes_to_its_round_off():
    # The frictionless flagship smoke (finding 3): the punch never touches the bed, so the
    # ledger moves only round-off (4e-11 J) while the stored term is a difference of
    # absolute temperatures of a content of 1.67e4 J. Its measured residual, -1.74e-12 J
    # of 1.69e-11 J after 468 steps, was beyond the old floor (1e-12 J + 1e-6 of the
    # scale): exit 4, "the heat ledger does not close", instead of the run and its warnings.
    from dem.thermal import EnergyLedger

    measured = EnergyLedger(reservoirs={"punch": 0.0}, stored=-1.74e-12, moved=1.69e-11)
    assert guards.ledger_problem(measured, content=1.673e4, steps=468) is None
    assert guards.ledger_problem(measured) is not None  # no content: the floor alone
    # A flow counted wrong is still caught: a part in a million of 10 J moved.
    wrong = EnergyLedger(reservoirs={"punch": 10.0}, stored=10.0 + 2e-5, moved=10.0)
    assert "does not close" in guards.ledger_problem(wrong, content=1.673e4, steps=500)
    # The floor is ε per step of the content (the drift measured: 0.035 ε a step).
    floor = guards.LEDGER_FLOOR + np.finfo(float).eps * 1.673e4 * 1001
    near = EnergyLedger(stored=0.99 * floor)
    assert guards.ledger_problem(near, content=1.673e4, steps=1000) is None
    assert guards.ledger_problem(EnergyLedger(stored=1.01 * floor), content=1.673e4, steps=1000)


@pytest.mark.slow
def test_the_frictionless_flagship_runs_and_says_it_has_no_physics(tmp_path, capsys):
    # Finding 3 at the command line (about 1 min wall, 20 s CPU): before issue 14 exit 0
    # and silent; then exit 4 on a ledger "not closing" to round-off (above); now exit 0
    # with both warnings in run.log and in the summary. Gauss–Seidel alone, the finding's
    # trajectory: with the finisher the punch touches the slumping bed before it relaxes
    # away, so it delivers heat (test_compare's frictionless test says the same).
    out = tmp_path / "run"
    code = main(["run", "punch_2d", "--smoke", "--out", str(out),
                 "--set", "contact_laws.friction=0", "--set", "output.vtu=false",
                 "--set", "mechanics.finisher=none"])  # fmt: skip
    captured = capsys.readouterr()
    assert code == 0, captured.err
    log = (out / "run.log").read_text()
    for warning in ("the punch carries no force", "the punch delivered no heat"):
        assert warning in log and warning in captured.out


def test_a_temperature_gone_nan_stops_the_heating(monkeypatch, tmp_path):
    simulation = start_run(small_case(), tmp_path / "run")
    real = simulation.__class__._heat_step

    def poisoned(self, dt, normal_force, snapshot=None):
        if self.where[1:] == ("heating (frozen)", 2):
            self.heat.advance = lambda *a, **k: self.scene.bodies.temperature.__setitem__(3, np.nan)
        return real(self, dt, normal_force, snapshot)

    monkeypatch.setattr(simulation.__class__, "_heat_step", poisoned)
    with pytest.raises(RunError, match="heat: the temperature of particle 3 is nan"):
        simulation.run()
    simulation.run_dir.close()
    last = read_state(tmp_path / "run" / "state" / "last_good.h5")
    assert np.isfinite(last.bodies.temperature).all()


# ---------------------------------------------------------------- finding 3: no physics
def test_a_punch_that_never_reaches_the_bed_is_warned(tmp_path):
    # Before: friction = 0 let the bed slump away, the punch carried 0 N, exit 0, silent.
    # Here the punch stops 0.5 mm short (1 mm clearance, 50 ms at 10 mm/s).
    case = small_case("run.duration=0.05", "heat.duration=1")
    simulation = start_run(case, tmp_path / "run")
    simulation.run()
    simulation.run_dir.close()
    assert any("the punch carries no force" in line for line in simulation.idle)
    assert "the punch carries no force" in (tmp_path / "run" / "run.log").read_text()
    assert "never touched the bed" in simulation.idle[0]


def test_a_punch_the_bed_relaxed_away_from_is_not_said_never_to_touch_it():
    # The small run's punch bears on the bed during its drive (the ledger's punch term is
    # > 0 J), but the 40 grains relax from under the held punch by its end: the warning
    # said "it does not touch the bed", the last step's force being all it looked at. The
    # run is Gauss–Seidel's alone (mechanics.finisher = "none"): the grains relax away in
    # its trajectory; in the finisher's they stay under the punch (the warning's logic is
    # what is tested, on a trajectory that needs it).
    straight = checkpoint_runs.straight("mechanics.finisher=none")
    assert straight.progress.punch_peak_force > 0.0
    assert straight.heat.stepper.ledger.reservoirs["punch"] > 0.0
    assert (
        len(straight.idle) == 1 and "the bed relaxed away from the held punch" in straight.idle[0]
    )
    assert "never" not in straight.idle[0]


# ---------------------------------------------------------------- finding 5: write failures
def test_a_full_disk_mid_run_is_one_line_and_the_run_resumes(monkeypatch, tmp_path):
    path = tmp_path / "run"
    simulation = start_run(small_case(), path)
    frames = simulation.frames
    real = frames.write

    def full(scene, *args, **kwargs):
        if scene.step >= 150:
            raise OSError(errno.ENOSPC, "No space left on device", str(path / "vtk" / "x.vtu"))
        return real(scene, *args, **kwargs)

    monkeypatch.setattr(frames, "write", full)
    simulation.add_observer(at_clean_points(
        lambda sim: sim.write_checkpoint() if sim.scene.step == 120 else None
    ))  # fmt: skip
    with pytest.raises(guards.WriteError) as error:
        simulation.run()
    simulation.run_dir.close()
    assert "No space left on device" in str(error.value) and "x.vtu" in str(error.value)
    assert isinstance(error.value, RunError) and "\n" not in str(error.value)
    stale = path / "state" / ".heat_0001.h5.999.abcd.tmp"  # a killed writer's leftover
    stale.write_bytes(b"partial")
    monkeypatch.undo()
    resumed = Simulation.resume(path)
    assert not stale.exists()  # removed at resume
    resumed.run()
    resumed.run_dir.close()
    assert_same_run(checkpoint_runs.straight(), resumed)


def _read_only_mid_punching(path, make_read_only):
    """The small run into ``path``; at 40 steps into the punching a checkpoint, then
    ``make_read_only()`` (state/ and vtk/ refuse writes from then on). Returns the error
    and [(make_read_only()'s result, the step it was called at)]."""
    simulation = start_run(small_case(), path)
    armed = []

    def arm(sim):
        if sim.where[1:] == ("punching", 40) and not armed:
            sim.write_checkpoint()
            armed.append((make_read_only(), sim.scene.step))

    simulation.add_observer(at_clean_points(arm))
    with pytest.raises(guards.WriteError) as error:
        simulation.run()
    simulation.run_dir.close()
    return error.value, armed


def _resumes_to_the_straight_run(path):
    resumed = Simulation.resume(path)
    resumed.run()
    resumed.run_dir.close()
    assert_same_run(checkpoint_runs.straight(), resumed)


def test_a_read_only_state_directory_mid_run_is_one_line_and_resumes(monkeypatch, tmp_path):
    # The read-only fault of docs/stress.md. As root a chmod does not bind (the run went
    # on), so this twin makes HDF5's open fail as a read-only disk makes it fail
    # (OSError EROFS on the atomic writer's temporary, raised by h5py.File), and everything
    # after it is the real path: dem.io.state.write_state's InputError, the run's
    # guards.write_failure, the last checkpoint kept. Its kernel-enforced sibling (a
    # read-only bind mount, which binds root too) is the next test.
    import dem.io.state as state

    path = tmp_path / "run"
    real = state.h5py.File

    def refuse(name, mode="r", *args, **kwargs):
        if mode == "w" and Path(name).parent == path / "state":
            raise OSError(errno.EROFS, "Read-only file system", str(name))
        return real(name, mode, *args, **kwargs)

    error, armed = _read_only_mid_punching(
        path, lambda: monkeypatch.setattr(state.h5py, "File", refuse)
    )
    # One line naming the file the run was writing (not its temporary) and the cause: the
    # next state after the fault, at the next multiple of output.every = 50.
    written = (armed[0][1] // 50 + 1) * 50
    assert "\n" not in str(error) and "(Read-only file system)" in str(error)
    assert f"cannot write {path / 'state' / f'state_{written:06d}.h5'} " in str(error)
    monkeypatch.undo()
    assert not list((path / "state").glob(".*.tmp"))
    _resumes_to_the_straight_run(path)


def _bind_read_only(folder: Path) -> bool:
    # mount --bind then remount,bind,ro: EROFS for root too; needs CAP_SYS_ADMIN.
    import subprocess

    for command in (
        ["mount", "--bind", folder, folder],
        ["mount", "-o", "remount,bind,ro", folder],
    ):
        if subprocess.run(command, capture_output=True).returncode != 0:
            subprocess.run(["umount", folder], capture_output=True)
            return False
    return True


@pytest.mark.slow
@pytest.mark.skipif(
    not (hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("mount")),
    reason="a read-only bind mount needs root (CAP_SYS_ADMIN)",
)
def test_a_really_read_only_state_directory_mid_run(tmp_path):
    import subprocess

    path = tmp_path / "run"
    mounted = []

    def read_only():
        for folder in (path / "state", path / "vtk"):
            if not _bind_read_only(folder):
                return False
            mounted.append(folder)
        return True

    try:
        error, armed = _read_only_mid_punching(path, read_only)
    except BaseException:
        if not mounted:  # the mount was refused (no CAP_SYS_ADMIN): the twin above stands
            pytest.skip("mount --bind refused here")
        raise
    finally:
        for folder in reversed(mounted):
            subprocess.run(["umount", folder], check=True)
    assert [made for made, _ in armed] == [True]
    written = (armed[0][1] // 50 + 1) * 50  # the next state after the fault (output.every)
    assert (
        f"cannot write {path / 'state' / f'state_{written:06d}.h5'} (Read-only file system)"
        in str(error)
    )
    _resumes_to_the_straight_run(path)


def test_a_state_file_the_disk_has_no_room_for_is_refused(monkeypatch, tmp_path):
    from collections import namedtuple

    import dem.io.state as state

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(state.shutil, "disk_usage", lambda p: usage(1, 1, 1000))
    with pytest.raises(InputError, match="No space left on device") as error:
        state.write_state(tmp_path / "s.h5", read_state(PACKED))
    assert isinstance(error.value.__cause__, OSError)
    assert guards.write_failure(error.value) is not None
    assert not list(tmp_path.iterdir())  # nothing started


# ---------------------------------------------------------------- finding 11: signals
@pytest.fixture
def sigterm_unblocked():
    # A process inherits its signal mask: SIGTERM blocked by whatever started the suite
    # would leave the raised signal pending (tests/test_interrupt.py's fixture, for SIGINT).
    blocked = signal.SIGTERM in signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGTERM])
    yield
    if blocked:
        signal.pthread_sigmask(signal.SIG_BLOCK, [signal.SIGTERM])


def test_sigterm_stops_the_run_like_ctrl_c_and_it_resumes(tmp_path, sigterm_unblocked):
    path = tmp_path / "run"
    simulation = start_run(small_case(), path)
    sent = []

    def terminate(sim):
        if sim.where[1:] == ("punching", 60) and not sent:
            sent.append(True)
            signal.raise_signal(signal.SIGTERM)

    simulation.add_observer(at_clean_points(terminate))
    with pytest.raises(KeyboardInterrupt):
        simulation.run()
    simulation.run_dir.close()
    assert simulation.stopped_by == signal.SIGTERM and EXIT_CODES[signal.SIGTERM] == 143
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # put back
    assert (path / "state" / "interrupted.h5").is_file()
    resumed = Simulation.resume(path)
    resumed.run()
    resumed.run_dir.close()
    assert_same_run(checkpoint_runs.straight(), resumed)


def test_sigint_left_at_sig_dfl_is_taken_over_and_an_ignored_one_is_said(monkeypatch):
    # gmsh.initialize() without interruptible=False leaves SIGINT at SIG_DFL; a process
    # started in the background inherits it ignored (the flaky test_cli Ctrl-C test).
    previous = signal.signal(signal.SIGINT, signal.SIG_DFL)
    try:
        stop = StopRequest()
        stop.install()
        assert signal.getsignal(signal.SIGINT) == stop._request
        stop.uninstall()
        assert signal.getsignal(signal.SIGINT) is signal.SIG_DFL
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        stop = StopRequest()
        stop.install()
        assert stop.left == {signal.SIGINT: "ignored"}
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        stop.uninstall()
    finally:
        signal.signal(signal.SIGINT, previous)


def test_parse_case_keeps_working_for_plain_cases():
    # The new checks refuse nothing the bundled cases hold.
    for path in sorted(CASES_DIR.glob("*.toml")):
        parse_case(path.read_text(), source=path)
    assert Path(PACKED).is_file()
