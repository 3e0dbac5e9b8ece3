"""Helpers of the checkpoint and interrupt tests: a small whole run, stopped and resumed.

The case is the flagship made small: 40 loose particles in a 20 mm wide box, deposited,
punched 1 mm deep by an 8 mm punch, then heated (Crank–Nicolson, so that the start-up
count is part of what a restart must keep) — about a second a run on the shared machine.
"""

from __future__ import annotations

import atexit
import csv
import functools
import re
import shutil
import tempfile
import xml.etree.ElementTree as ElementTree
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from cases import CASES_DIR, load_case
from dem.build import build_scene
from dem.run import LOG_COLUMNS, Simulation
from dem.rundir import RunDirectory

SMALL = [
    "particles.initial=loose",
    "particles.count=40",
    "box.size=[0.02, 0.05]",
    "punch.width=0.008",
    "punch.height=0.005",
    "punch.indentation=1e-3",
    "run.deterministic=true",
    "heat.integrator=crank_nicolson",
    "heat.duration=5",
    "heat.output_interval=1",
    "output.every=50",
]
#: The same, heated fully coupled (the NSCD steps go on) for 30 mechanical steps.
COUPLED = [*SMALL, "heat.freeze=false", "heat.duration=0.03", "heat.output_interval=0.01"]


def small_case(*overrides: str):
    return load_case(CASES_DIR / "punch_2d.toml", [*SMALL, *overrides])


def run_straight(case, path: Path) -> Simulation:
    run_dir = RunDirectory(path, case)
    simulation = Simulation(case, build_scene(case), run_dir)
    simulation.run()
    run_dir.close()
    return simulation


@functools.cache
def straight(*overrides: str) -> Simulation:
    """The uninterrupted run of ``small_case(*overrides)``, once per test session (read only)."""
    root = Path(tempfile.mkdtemp(prefix="demfem-straight-"))
    atexit.register(shutil.rmtree, root, ignore_errors=True)
    return run_straight(small_case(*overrides), root / "run")


def start_run(case, path: Path) -> Simulation:
    return Simulation(case, build_scene(case), RunDirectory(path, case))


def at_clean_points(function) -> SimpleNamespace:
    """An observer calling ``function(simulation)`` at every clean point."""
    return SimpleNamespace(on_clean_point=function)


def stop_at(phase: str | None, steps: int, stage: str | None = None) -> SimpleNamespace:
    """An observer raising KeyboardInterrupt at the clean point ``steps`` steps into
    ``phase`` (or, with ``phase`` None, on entering ``stage``)."""

    def hook(simulation: Simulation) -> None:
        at_stage, loop, done = simulation.where
        if (phase is not None and loop == phase and done == steps) or (
            phase is None and at_stage == stage and loop is None
        ):
            raise KeyboardInterrupt

    return at_clean_points(hook)


def resume_to_end(path: Path) -> Simulation:
    simulation = Simulation.resume(path)
    simulation.run()
    simulation.run_dir.close()
    return simulation


def assert_same_run(a: Simulation, b: Simulation) -> None:
    """Bitwise the same end: scene, contacts, heat, ledger, summaries, every output file."""
    sa, sb = a.scene, b.scene
    assert (sa.step, sa.time) == (sb.step, sb.time)
    for name in ("position", "velocity", "spin", "temperature"):
        assert np.array_equal(getattr(sa.bodies, name), getattr(sb.bodies, name)), name
    for name in ("kind", "candidate", "antagonist", "gap", "impulse", "status"):
        assert np.array_equal(getattr(sa.candidates, name), getattr(sb.candidates, name)), name
    if sa.punch is not None:
        assert np.array_equal(sa.punch.centre, sb.punch.centre)
        assert np.array_equal(sa.punch.velocity, sb.punch.velocity)
    if a.heat is not None:
        assert a.heat.stepper.ledger == b.heat.stepper.ledger  # every term, exactly
        assert (a.heat.stepper.time, a.heat.stepper.steps) == (
            b.heat.stepper.time,
            b.heat.stepper.steps,
        )
        assert len(a.heat_outputs) == len(b.heat_outputs)
        for x, y in zip(a.heat_outputs, b.heat_outputs, strict=True):
            assert np.array_equal(x["temperature"], y["temperature"])
            assert {k: v for k, v in x.items() if k != "temperature"} == {
                k: v for k, v in y.items() if k != "temperature"
            }
    keys = ("name", "steps", "simulated_time", "sweeps", "unconverged", "at_rest", "contacts")
    assert [[getattr(p, k) for k in keys] for p in a.phases] == [
        [getattr(p, k) for k in keys] for p in b.phases
    ]
    ra, rb = a.run_dir.path, b.run_dir.path
    files_a = sorted(str(p.relative_to(ra)) for p in ra.rglob("*") if _compared(p))
    files_b = sorted(str(p.relative_to(rb)) for p in rb.rglob("*") if _compared(p))
    assert files_a == files_b
    for name in files_a:
        if name.endswith((".csv", ".pvd", ".vtu")):  # text, and no clock in them
            assert (ra / name).read_bytes() == (rb / name).read_bytes(), name


def _compared(path: Path) -> bool:
    # The log, the checkpoint and the versions differ by design (clock, where it stopped).
    return path.is_file() and path.name not in ("run.log", "checkpoint.h5", "interrupted.h5")


def assert_consistent(path: Path, step: int) -> None:
    """A run directory as an interruption must leave it: each PVD lists exactly the VTU
    files present, every CSV row is complete and steps.csv has one row per step taken."""
    vtk = path / "vtk"
    for series in ("particles", "contacts"):
        listed = [
            node.attrib["file"]
            for node in ElementTree.parse(vtk / f"{series}.pvd").getroot().iter("DataSet")
        ]
        present = sorted(p.name for p in vtk.glob(f"{series}_*.vtu"))
        assert listed == present, series
    assert not list(path.rglob(".*.tmp")), "a temporary file was left"
    with open(path / "steps.csv", newline="") as file:
        rows = list(csv.reader(file))
    assert tuple(rows[0]) == LOG_COLUMNS
    assert all(len(row) == len(LOG_COLUMNS) for row in rows[1:])
    assert len(rows) - 1 == step and int(rows[-1][0]) == step
    heat_csv = path / "heat.csv"
    if heat_csv.exists():
        with open(heat_csv, newline="") as file:
            rows = list(csv.reader(file))
        assert all(len(row) == len(rows[0]) for row in rows[1:])
        assert (path / "heat.csv").read_bytes().endswith(b"\n")


def frame_numbers(path: Path) -> list[int]:
    return sorted(
        int(re.search(r"(\d+)", p.name).group(1)) for p in path.glob("vtk/particles_*.vtu")
    )
