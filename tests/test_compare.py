"""The DEM-against-FEM comparison of the punch case, end to end in smoke size, and the
regression baseline it is checked against."""

from __future__ import annotations

import json
from pathlib import Path

import meshio
import numpy as np
import pytest

from cases import CASES_DIR
from coupling.cli import EXIT_REGRESSION, main
from dem.errors import EXIT_INPUT_ERROR

FLAGSHIP = CASES_DIR / "punch_2d.toml"
BASELINE = Path(__file__).parent / "data" / "baselines" / "punch_2d_smoke.json"


@pytest.fixture(scope="module")
def smoke(smoke_comparison):
    return smoke_comparison  # tests/conftest.py: the committed bed, 20 s of heating


def test_comparison_runs_end_to_end_with_sane_metrics(smoke):
    case, result, _ = smoke
    assert result.times.tolist() == [0.0, 5.0, 10.0, 15.0, 20.0]
    for theta in (result.dem_theta, result.fem_theta, result.fem_nodal_theta, result.dem_nodal_theta):
        finite = theta[np.isfinite(theta)]
        # θ is a normalised rise: within [0, 1] up to the schemes' small undershoots (the
        # anisotropic K of a disordered packing does not keep P1's M-matrix property).
        assert finite.min() >= -0.01 and finite.max() <= 1.01
    metrics = result.metrics
    for block in (metrics["final"], metrics["coarse_grained"]["final"]):
        assert all(np.isfinite(block[k]) for k in ("relative_l2", "relative_linf", "mean_absolute"))
    # At the centres the continuum is within the DEM's own magnitude (issue 6: relative
    # errors below 1; measured 0.94 and 0.72).
    assert metrics["final"]["relative_l2"] < 1 and metrics["final"]["relative_linf"] < 1
    # Centres outside the mesh are left out: the mesh covers the packing (its free surface
    # runs over the particle tops), so nearly all are compared.
    assert metrics["particles_compared"] > 0.9 * case.particles.count
    # Both models take heat from the punch, and both ledgers close.
    ledgers = metrics["ledgers"]
    assert ledgers["dem"]["reservoir_punch"] > 0 and ledgers["fem"]["terms"]["punch"] > 0
    # Round-off closure with direct solves in both (the DEM's 1e-10 as in test_heating; the
    # FEM's bound is its ledger's own, ~1e-12 of the terms here, so 1e-8 is generous).
    assert abs(ledgers["dem"]["residual"]) < 1e-10 * ledgers["dem"]["reservoir_punch"]
    assert abs(ledgers["fem"]["residual"]) < 1e-8 * ledgers["fem"]["terms"]["punch"]
    # Radiation at 1000 °C against still-air convection: εσ(T_p² + T_a²)(T_p + T_a) ≈ 88
    # W/(m²K) against H_v ≈ 17: several times larger.
    assert metrics["radiation_over_convection"] > 1


def test_probe_histories_and_punch_heat_agree_with_the_fields(smoke):
    _, result, _ = smoke
    metrics = result.metrics
    probes = metrics["probes"]
    dem = np.array(probes["dem_theta"])
    fem = np.array(probes["fem_theta"])
    assert dem.shape == fem.shape == (len(result.times), len(probes["names"]))
    # A probe is a particle: its θ history is that particle's column of the centre fields
    # (the DEM's from heat.csv's T_ columns, the FEM sampled at its centre twice).
    for k, particle in enumerate(probes["particles"]):
        assert np.allclose(result.dem_theta[:, particle], dem[:, k], rtol=0, atol=1e-12)
        assert np.allclose(result.fem_theta[:, particle], fem[:, k], rtol=0, atol=1e-9)
    assert np.array(probes["positions"]).shape == (len(probes["names"]), 2)
    # The heat the punch delivered in each model is what its ledger holds over the window.
    heat = metrics["punch_heat"]
    assert heat["fem"] == pytest.approx(metrics["ledgers"]["fem"]["terms"]["punch"])
    history = metrics["ledger_history"]["dem"]["reservoir_punch"]
    assert heat["dem"] == pytest.approx(history[-1] - history[0])


def test_outputs_written_and_the_verdict_follows_the_case_tolerances(smoke):
    case, result, path = smoke
    metrics = json.loads((path / "metrics.json").read_text())
    assert metrics["final"] == pytest.approx(result.metrics["final"])
    vtu = meshio.read(path / "fem" / "final.vtu")
    data = vtu.point_data
    assert np.allclose(data["error"], data["theta"] - data["dem_theta"])
    assert np.allclose(data["theta"], result.fem_nodal_theta[-1])
    verdict = metrics["verdict"]
    for check in verdict["checks"]:
        assert check["passed"] == (check["value"] is not None and check["value"] <= check["tolerance"])
    assert verdict["passed"] == all(c["passed"] for c in verdict["checks"])


def test_demfem_compare_checks_the_baseline(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["compare", str(FLAGSHIP), "--smoke", "--out", str(out), "--set", "output.vtu=false"]
    assert main([*args, "--baseline", str(BASELINE)]) == 0
    printed = capsys.readouterr().out
    assert "verdict:" in printed and "FAIL " not in printed.split("against the baseline")[1]
    # The same run against a baseline made stricter than it is: the check must fail.
    baseline = json.loads(BASELINE.read_text())
    for entry in baseline["metrics"].values():
        entry["value"] = 0.5 * entry["value"] - 2 * entry["tolerance"]
    strict = tmp_path / "strict.json"
    strict.write_text(json.dumps(baseline))
    code = main([*args, "--force", "--baseline", str(strict)])
    assert code == EXIT_REGRESSION
    assert "FAIL " in capsys.readouterr().out


def test_a_bad_baseline_file_is_refused_before_the_run(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    code = main(["compare", str(FLAGSHIP), "--out", str(tmp_path / "r"), "--baseline", str(bad)])
    assert code == EXIT_INPUT_ERROR
    assert "--baseline" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
