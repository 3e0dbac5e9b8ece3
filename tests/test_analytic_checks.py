"""The verification cases print their analytic check (issue 17, item 5: "`demfem run
two_spheres` does not print its analytic check"): coupling.api.analytic_check against
the laws written in the cases' own comments, and in the `demfem run` summary."""

from __future__ import annotations

import re

import numpy as np
import pytest

from coupling import api
from coupling.cli import main

#: Largest relative deviation allowed per case, with its origin.
TOLERANCES = {
    # Crank–Nicolson at Δt = τ/70 (the case's comment: "the scheme's error ~1e-4 of the
    # difference"); 9e-6 of ΔT0 measured.
    "two_spheres": 1e-4,
    # Backward Euler's fixed point is the steady state exactly; after 33 time constants
    # the transient is e^-33 ≈ 5e-15 of the span (the case's comment); 7e-16 measured.
    "chain": 1e-9,
    # Crank–Nicolson at Δt = τ/186; 5e-6 of T0 − T_a measured.
    "lumped_cooling": 1e-4,
    # Constant acceleration: Moreau–Jean's velocity is exact up to the contact solver's
    # tolerance (1e-10, the case's mechanics.tolerance); 7e-16 measured.
    "inclined_plane": 1e-8,
    # Forces exact to the solver's tolerance 1e-10 relative; 2.3e-10 of the weight measured.
    "column": 1e-8,
}


def relative_deviation(line: str) -> float:
    match = re.search(r"deviation \S+ \S+ \((\S+) of ", line)
    assert match, line
    return float(match.group(1))


@pytest.fixture(scope="module")
def runs():
    return {name: api.run(api.load_case(name)) for name in TOLERANCES}


@pytest.mark.parametrize("name", sorted(TOLERANCES))
def test_each_verification_case_meets_its_law(runs, name):
    line = runs[name].analytic_check()
    assert line.startswith("analytic check: ") and "none" not in line
    assert relative_deviation(line) < TOLERANCES[name], line


def test_the_exact_values_are_those_the_cases_state(runs):
    # The time constants and the acceleration the cases' comments give (τ ≈ 35.7 s,
    # τ ≈ 186 s, a = g (sin 30° − 0.3 cos 30°)), computed here by hand.
    capacity = [4 / 3 * np.pi * r**3 * 7800.0 * 460.0 for r in (2e-3, 1.5e-3)]  # J/K
    tau = 1.0 / (1e-3 * (1 / capacity[0] + 1 / capacity[1]))
    assert f"τ = {tau:.4g} s" in runs["two_spheres"].analytic_check()
    assert tau == pytest.approx(35.7, abs=0.05)
    assert "τ = 185.8 s" in runs["lumped_cooling"].analytic_check()
    a = 9.81 * (np.sin(np.radians(30)) - 0.3 * np.cos(np.radians(30)))
    assert f"a = {a:.5g} m/s²" in runs["inclined_plane"].analytic_check()


def test_the_check_measures_the_run_not_itself(runs):
    # The exact value depends on the case alone: a run whose result is 0.5 K (or 1 mm/s)
    # off shows a deviation of exactly that much more.
    two = runs["two_spheres"]
    before = float(re.search(r"deviation (\S+) K", two.analytic_check()).group(1))
    last = two.simulation.heat_outputs[-1]
    saved = last["temperature"].copy()
    try:
        last["temperature"] = saved + np.array([0.5, 0.0])
        after = float(re.search(r"deviation (\S+) K", two.analytic_check()).group(1))
    finally:
        last["temperature"] = saved
    assert after - before == pytest.approx(0.5, abs=1e-3)  # the line's 3 significant digits

    slide = runs["inclined_plane"]
    velocity = slide.simulation.scene.bodies.velocity
    velocity[0, 0] += 1e-3
    try:
        shifted = float(re.search(r"deviation (\S+) m/s", slide.analytic_check()).group(1))
    finally:
        velocity[0, 0] -= 1e-3
    assert shifted == pytest.approx(1e-3, abs=1e-6)  # 3 significant digits


def test_overrides_that_leave_the_laws_assumptions_say_so():
    case = api.load_case("two_spheres", {"heat.convection_coefficient": 10.0})
    line = api.analytic_check(case, None)  # refused before the run is looked at
    assert line.startswith("analytic check: none (") and "no air" in line
    assert api.analytic_check(api.load_case("lattice_2d", smoke=True), None) is None


def test_demfem_run_prints_the_check_in_its_summary(tmp_path, capsys):
    assert main(["run", "two_spheres", "--out", str(tmp_path / "run")]) == 0
    out = capsys.readouterr().out
    line = next(row.strip() for row in out.splitlines() if "analytic check" in row)
    assert line.startswith("analytic check: T1 − T2 = ")
    assert relative_deviation(line) < TOLERANCES["two_spheres"]
