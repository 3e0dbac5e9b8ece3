"""The bundled case where the continuum holds (cases/punch_2d_conductive.toml; issue 12,
item 5; docs/validation.md, "Regime study").

The flagship's bed and punch with the gas-gap law and no convection: heat reaches far
enough (ℓ/d ≈ 10 at the smoke's 1200 s, 13 at the case's 2000 s) for a continuum to
represent it. The regime study (cases/studies/regime.toml) measured this setting on three
beds; the case's tolerances are that spread's, not one run's (the case file says how).
The smoke runs by default (39 s wall, 14 s CPU on the loaded machine: the punching of the
committed bed is most of it); the full case is slow (25-40 s wall, 15 s CPU).
"""

from __future__ import annotations

import pytest

from cases import case_path, load_case
from coupling.cli import main
from coupling.compare import compare
from dem.rundir import RunDirectory

CASE = case_path("punch_2d_conductive")


def _study_setting(case) -> None:
    """The case is the study's setting (its tolerances come from that setting's beds)."""
    assert case.heat.conductance == "hertz+gas_gap"
    assert case.heat.convection == "constant" and case.heat.convection_coefficient == 0.0
    assert case.punch.drive == "velocity"
    assert case.compare.conductivity == "affine" and case.compare.boundary == "contacts"
    assert case.particles.initial == "packed"


def test_the_case_is_the_studys_setting_with_tolerances_inside_the_agreement_target():
    full = load_case(CASE)
    smoke = load_case(CASE, full.case.smoke)
    for case in (full, smoke):
        _study_setting(case)
        # The study's agreement target (issue 12): heated-zone coarse-grained L2 under 0.2
        # and the punch heat within 10 %; the spread over beds is inside it, so the case's
        # tolerances, set from that spread, must be too (or it would not be a case where
        # the continuum holds).
        assert case.compare.relative_l2 <= 0.2
        assert case.compare.punch_heat <= 0.1
    assert smoke.heat.duration < full.heat.duration


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    base = load_case(CASE)
    case = load_case(CASE, [*base.case.smoke, "output.vtu=false"])
    run_dir = RunDirectory(tmp_path_factory.mktemp("conductive") / "run", case)
    try:
        result = compare(case, run_dir)
    finally:
        run_dir.close()
    return case, result


def test_the_smoke_comparison_passes_inside_the_continuums_range(smoke):
    case, result = smoke
    metrics = result.metrics
    verdict = metrics["verdict"]
    assert verdict["regime"]["inside"], verdict["regime"]["reason"]
    assert verdict["outcome"] == "pass", verdict["summary"]
    # Both ledgers close (each term from its own fluxes): the comparison compares heat
    # that is accounted for, whatever the verdict.
    fem = metrics["ledgers"]["fem"]
    assert abs(fem["residual"]) < 1e-8 * fem["terms"]["punch"]
    assert abs(metrics["ledgers"]["dem"]["residual"]) < 1e-8 * metrics["punch_heat"]["dem"]
    # The heat went deep: the penetration length of both models is beyond the threshold
    # the verdict uses, and they agree on it to a diameter (the study: 0.0-0.3 d apart).
    final = metrics["regime"]["final"]
    dem, fem_l = final["penetration_dem_diameters"], final["penetration_fem_diameters"]
    assert dem >= case.compare.min_penetration_diameters
    assert abs(dem - fem_l) <= 1.0


@pytest.mark.slow
def test_the_full_case_passes_on_the_command_line(tmp_path, capsys):
    # --strict: exit 0 only for a pass (5 fail, 6 outside: README's exit-code table).
    code = main(["compare", "punch_2d_conductive", "--strict", "--set", "output.vtu=false",
                 "--out", str(tmp_path / "run")])  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0, out
    assert "verdict: PASS" in out
