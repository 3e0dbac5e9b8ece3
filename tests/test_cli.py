"""The demfem command line: help, list, run, and one-line errors for every kind of bad input."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import meshio
import numpy as np
import pytest

from cases import CASES_DIR, load_case
from coupling.cli import main
from dem.active_set import FINISHER_GRAVITY, FINISHER_OVERLAP
from dem.build import build_scene
from dem.errors import EXIT_INPUT_ERROR
from dem.io.state import read_state, write_state

FLAGSHIP = str(CASES_DIR / "punch_2d.toml")
# A thin bed of 60 particles jams under an indenting rigid punch: the smoke run only touches it.
SMALL = ["--repack", "--set", "particles.count=60", "--set", "punch.indentation=0.0"]


def demfem_script() -> str:
    """The installed console script (the package must be installed, as the README does)."""
    beside = Path(sys.executable).with_name("demfem")
    script = str(beside) if beside.exists() else shutil.which("demfem")
    assert script, "the demfem console script is not installed: run ./tasks.sh setup"
    return script


def packed_state(tmp_path: Path, move) -> Path:
    """A state file of the small flagship scene, with ``move(bodies)`` applied, and a case using it."""
    scene = build_scene(load_case(FLAGSHIP, ["particles.initial=loose", "particles.count=60"]))
    move(scene.bodies)
    write_state(tmp_path / "packed.h5", scene)
    case = tmp_path / "packed.toml"
    text = Path(FLAGSHIP).read_text()
    assert 'packed_state = "punch_2d_packed.h5"' in text and "count = 1000" in text
    text = text.replace('packed_state = "punch_2d_packed.h5"', 'packed_state = "packed.h5"')
    case.write_text(text.replace("count = 1000", "count = 60"))
    return case


def overlap(bodies) -> None:
    bodies.position[5] = bodies.position[6] + [0.5 * bodies.radius[6], 0.0]


def outside(bodies) -> None:
    bodies.position[3, 0] = -0.01


BAD_INPUT = [
    # (arguments after `demfem run`, text the message must hold)
    ([FLAGSHIP, "--set", "particles.radius_min=-1e-3"], "particles.radius_min = -0.001"),
    ([FLAGSHIP, "--set", "particles.radius_min=3e-3"], "particles.radius_min = 0.003"),
    ([FLAGSHIP, "--set", "materials.steel.density=0"], "materials.steel.density = 0"),
    ([FLAGSHIP, "--set", "materials.steel.young_modulus=-2"], "materials.steel.young_modulus = -2"),
    ([FLAGSHIP, "--set", "mechanics.dt=0"], "mechanics.dt = 0"),
    ([FLAGSHIP, "--set", "contact_laws.friction=-0.1"], "contact_laws.friction = -0.1"),
    ([FLAGSHIP, "--repack", "--set", "particles.count=5000"], "particles.count = 5000"),
    ([FLAGSHIP, "--set", "particles.count=500"], "holds 1000 particles"),
    ([FLAGSHIP, "--set", "punch.height=0.2"], "does not fit"),
    ([FLAGSHIP, "--set", "mechanics.dt=nan"], "mechanics.dt = nan"),
    ([FLAGSHIP, "--set", "box.size=[inf, 0.15]"], "box.size = [inf, 0.15]"),
    ([FLAGSHIP, "--set", "particles.colour=3"], "particles.colour = 3: unknown key"),
    ([FLAGSHIP, "--set", 'particles.count="many"'], "particles.count = 'many'"),
    ([FLAGSHIP, "--set", "particles.count"], "--set = 'particles.count'"),
    (["no/such/case.toml"], "no/such/case.toml"),
    (["overlap"], "overlaps particle 6"),
    (["outside"], "particles.position[3]"),
    (["garbage"], "not valid TOML"),
]


@pytest.mark.parametrize(("arguments", "expected"), BAD_INPUT, ids=[b[1][:40] for b in BAD_INPUT])
def test_bad_input_gives_one_line_and_the_input_exit_code(arguments, expected, tmp_path, capsys):
    if arguments == ["overlap"]:
        arguments = [str(packed_state(tmp_path, overlap))]
    elif arguments == ["outside"]:
        arguments = [str(packed_state(tmp_path, outside))]
    elif arguments == ["garbage"]:
        garbage = tmp_path / "garbage.toml"
        garbage.write_bytes(b"[case\n\x00\x01")
        arguments = [str(garbage)]
    code = main(["run", *arguments, "--out", str(tmp_path / "run")])
    captured = capsys.readouterr()
    assert code == EXIT_INPUT_ERROR
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("demfem: error: "), captured.err
    assert expected in lines[0], lines[0]


def test_a_non_empty_run_directory_is_not_overwritten_without_force(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    assert main(["run", FLAGSHIP, *SMALL, "--out", str(out)]) == EXIT_INPUT_ERROR
    assert "--force" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "precious"


def test_installed_script_help_list_and_a_small_run(tmp_path):
    script = demfem_script()
    help_text = subprocess.run(
        [script, "--help"], capture_output=True, text=True, check=True
    ).stdout
    assert "run" in help_text and "list" in help_text
    listing = subprocess.run([script, "list"], capture_output=True, text=True, check=True).stdout
    assert "punch_2d" in listing and "punch_3d" in listing

    out = tmp_path / "run"
    done = subprocess.run(
        [script, "run", "cases/punch_2d.toml", *SMALL, "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=tmp_path,  # the bundled case is found from anywhere, as an installed package must
    )
    assert done.returncode == 0, done.stderr
    expected = ["particles.initial=loose", "particles.count=60", "punch.indentation=0.0"]
    assert load_case(out / "case.toml") == load_case(FLAGSHIP, expected)
    versions = json.loads((out / "versions.json").read_text())
    assert versions["numpy"] == np.__version__
    scene = read_state(out / "state" / "state_000000.h5")
    assert scene.bodies.count == 60 and scene.punch is not None
    particles = meshio.read(out / "vtk" / "particles_000000.vtu")
    np.testing.assert_array_equal(particles.point_data["radius"], scene.bodies.radius)
    assert (out / "vtk" / "particles.pvd").exists() and (out / "steps.csv").exists()
    log = (out / "run.log").read_text()
    assert "stages: deposition on" in log and "punching: " in log and "at rest" in log
    # The punch held on the thin bed: its arrival squeezes a chain between the punch and
    # the floor. Before the finisher's law gate (dem/active_set.py, step 8) the stress it
    # left there swamped the stopping rule, and the overlaps grew to 60 % of max_overlap
    # (6.0e-5 m); with it the deepest is 8.1e-6 m (Gauss–Seidel alone: 2.2e-6 m). The gate
    # keeps the violation ε within the larger of two limits, so the overlap it sustains,
    # ε·Δt/β, within the larger of FINISHER_OVERLAP × max_overlap and
    # FINISHER_GRAVITY·g·Δt²/β (1.96e-5 m here): so must the run's deepest overlap.
    steps = np.genfromtxt(out / "steps.csv", delimiter=",", names=True, dtype=None)
    case = load_case(out / "case.toml")
    mechanics = case.mechanics
    sustained = max(
        FINISHER_OVERLAP * mechanics.max_overlap * case.particles.radius_min,
        FINISHER_GRAVITY * mechanics.gravity * mechanics.dt**2 / mechanics.overlap_correction,
    )
    assert steps["min_gap"].min() > -sustained


def test_installed_script_reports_bad_input_without_traceback(tmp_path):
    done = subprocess.run(
        [
            demfem_script(),
            "run",
            FLAGSHIP,
            "--set",
            "mechanics.dt=-1",
            "--out",
            str(tmp_path / "r"),
        ],
        capture_output=True,
        text=True,
    )
    assert done.returncode == EXIT_INPUT_ERROR
    assert "Traceback" not in done.stderr and "mechanics.dt = -1" in done.stderr


def _foreground_sigint() -> None:
    """SIGINT as a terminal's foreground job has it, in the child (preexec_fn): a shell's
    background job (and nohup, some CI runners) starts with SIGINT ignored, and a parent
    may have it blocked; a child inherits both (docs/stress.md, the flaky Ctrl-C tests)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])


def test_fclib_command_prints_one_row_per_file(capsys):
    data = Path(__file__).parent / "data" / "fclib"
    files = [data / "fc2d_FrictionContactProblem00071.hdf5", data / "Capsules-i100-889.hdf5"]
    assert main(["fclib", *map(str, files), "--tol", "1e-4"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 + len(files)
    for file, line in zip(files, lines[2:], strict=True):
        assert line.startswith(file.stem) and line.rstrip().endswith("yes")
        assert float(line.split()[5]) <= 1e-4  # the error column reached the tolerance


def test_ctrl_c_exits_130_with_a_consistent_directory_and_the_run_resumes(tmp_path):
    # A real SIGINT to a `demfem run` child: it stops at the next clean point with exit code
    # 130, says so in its log, and `--resume` finishes the run (dem/simulation.py; the
    # bitwise equality with a straight run is tests/test_checkpoint.py's).
    import time

    out = tmp_path / "run"
    command = [demfem_script(), "run", FLAGSHIP, "--smoke", "--out", str(out),
               "--set", "output.vtu=false", "--set", "run.progress_interval=0.5"]  # fmt: skip
    child = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        preexec_fn=_foreground_sigint,
    )  # fmt: skip
    log = out / "run.log"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and child.poll() is None:
        if log.exists() and "punching:" in log.read_text():
            break  # the first progress line of the punching: the run is mid-loop
        time.sleep(0.2)
    assert child.poll() is None, "the run ended before it could be interrupted"
    child.send_signal(signal.SIGINT)
    _, err = child.communicate(timeout=120)
    assert child.returncode == 130, err.decode()
    text = log.read_text()
    assert "interrupted at t =" in text and "--resume" in text
    assert (out / "state" / "checkpoint.h5").exists() and (
        out / "state" / "interrupted.h5"
    ).exists()
    resumed = subprocess.run(
        [demfem_script(), "run", str(out / "case.toml"), "--resume", str(out)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr
    assert "heating (frozen)" in resumed.stdout  # the summary table of the finished run


def test_version_option(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.startswith("demfem ")


def test_compare_lattice_prints_a_passing_verdict_and_strict_exits_0(tmp_path, capsys):
    # The one case where the continuum must match: the fitted order over the smoke's 8
    # columns and their half, and max |Δθ|, against the case's tolerances (item 6).
    out = tmp_path / "lattice"
    assert main(["compare", "lattice_2d", "--smoke", "--strict", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "verdict: PASS" in printed and "fitted order, max |Δθ|" in printed
    assert "no scale-separation threshold applies" in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["verdict"]["outcome"] == "pass" and metrics["verdict"]["regime"] is None
    assert metrics["lattice"]["levels"]["columns"] == [4, 8]
    # θ differences fall as O(d²): the order checked is at least the tolerance, 1.7.
    assert metrics["lattice"]["order"]["max_absolute"] >= 1.7


def test_demfem_list_and_the_command_line_module_do_not_load_the_dem_run():
    # coupling/cli.py imported dem.run.guards (for WriteError) at module level, so that
    # `demfem list` loaded the whole DEM and numba (issue 17). A fresh interpreter: this
    # test process has imported dem.run already.
    probe = (
        "import contextlib, io, sys\n"
        "import coupling.cli\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    code = coupling.cli.main(['list'])\n"
        "print(code, 'dem.run' in sys.modules, 'numba' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["0", "False", "False"], done.stdout


def test_a_write_error_has_one_home_and_its_own_exit_code():
    # WriteError and exit code 7 live at the bottom layer (cases/errors.py), so the
    # command line knows them without importing the DEM; dem.run.guards re-exports them.
    from cases import errors
    from coupling import cli
    from dem.run import guards

    assert guards.WriteError is errors.WriteError is cli.WriteError
    assert guards.EXIT_WRITE_FAILED == cli.EXIT_WRITE_FAILED == 7
    assert issubclass(errors.WriteError, errors.RunError)


@pytest.mark.parametrize(
    "arguments",
    [
        ["--set", "particles.count=200"],  # the README's example: the bed holds 1000
        ["--set", "particles.packed_state=."],  # a folder as the packed state
        ["--set", "punch.height=0.2"],
    ],
)
def test_demfem_case_refuses_what_demfem_run_refuses_in_the_same_line(arguments, tmp_path, capsys):
    # `demfem case punch_2d --set particles.count=200` printed the case (exit 0) and
    # `demfem run` refused it (exit 3): the packed state's count is checked when the scene
    # is built, which case now does too.
    assert main(["run", FLAGSHIP, *arguments, "--out", str(tmp_path / "run")]) == EXIT_INPUT_ERROR
    refused = capsys.readouterr().err
    assert not (tmp_path / "run").exists()
    assert main(["case", FLAGSHIP, *arguments]) == EXIT_INPUT_ERROR
    captured = capsys.readouterr()
    assert captured.err == refused and captured.err.count("\n") == 1 and captured.out == ""


def test_demfem_case_repack_takes_a_loose_start_as_run_does(capsys):
    assert main(["case", FLAGSHIP, "--repack", "--set", "particles.count=200"]) == 0
    import tomllib

    printed = tomllib.loads(capsys.readouterr().out)
    assert printed["particles"]["initial"] == "loose" and printed["particles"]["count"] == 200


def test_demfem_case_says_what_a_zero_means_and_stays_valid_toml(capsys):
    import tomllib

    assert main(["case", FLAGSHIP]) == 0
    text = capsys.readouterr().out
    # 0 means "automatic" for these: the meaning from the schema's documentation.
    assert "mesh_size = 0.0  # 0: two mean particle diameters\n" in text
    assert "width = 0.0  # 0: four mean particle diameters\n" in text
    # A key that is 0 and means 0 gets no comment.
    assert "restitution = 0.0\n" in text
    # The comments change no value: the printed case is the resolved case.
    assert tomllib.loads(text) == json.loads(json.dumps(load_case(FLAGSHIP).resolved))


def test_the_radiation_ratio_of_a_run_without_radiation_says_what_it_is():
    # Issue 17 item 6: "radiation / convection … 5.11" printed in a run with radiation off.
    # The ratio is kept (DESIGN.md: every run reports it) and says it is heat neither
    # model carries, and how to turn it on.
    from coupling.cli import summary_table

    final = {"relative_l2": 0.7, "relative_linf": 0.6, "mean_absolute": 0.001}
    off = summary_table({"final": final, "radiation_over_convection": 5.11, "radiation": False})
    line = next(row for row in off.splitlines() if "radiation / convection" in row)
    assert "5.11" in line and "radiation is off in this run" in line
    assert "neither model carries" in line and "heat.radiation = true" in line
    on = summary_table({"final": final, "radiation_over_convection": 5.11, "radiation": True})
    line = next(row for row in on.splitlines() if "radiation / convection" in row)
    assert line.strip() == "radiation / convection at the punch temperature: 5.11"
