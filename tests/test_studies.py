"""The shipped studies (cases/studies/) and their study functions, in small sizes.

The full studies are run by the commands in docs/studies.md, not here.
"""

from __future__ import annotations

import csv
import math
import tomllib

import numpy as np
import pytest
from scipy.linalg import expm

from cases import CASES_DIR
from coupling.studies import _lumped_history, biot_point, lumped_chain, zbs_conductivity
from coupling.sweep import load_study, read_table, run_sweep

STUDIES = sorted((CASES_DIR / "studies").glob("*.toml"))


def test_every_shipped_study_loads_with_its_points():
    assert {p.stem for p in STUDIES} >= {"biot", "conductance_law", "resolution", "packed_bed"}
    for path in STUDIES:
        study = load_study(path)  # every point's case overrides validated
        raw = tomllib.loads(path.read_text())
        # [parameters] combine as a product, or zipped (combine = "zip"): one factor; a
        # [zip] table is one more factor of its common length (coupling/sweep.py).
        lengths = [len(v) for v in raw["parameters"].values()]
        combine = raw["study"].get("combine", "product")
        expected = math.prod(lengths) if combine == "product" else lengths[0]
        if "zip" in raw:
            expected *= len(next(iter(raw["zip"].values())))
        assert len(study.points) == expected, path.name


def test_studies_from_random_packings_run_an_ensemble_of_seeds():
    for name in ("conductance_law", "resolution", "packed_bed"):
        study = load_study(CASES_DIR / "studies" / f"{name}.toml")
        seeds = {p.settings["case.seed"] for p in study.points}
        assert len(seeds) >= 3, name
        assert study.points[0].settings.get("particles.initial", "loose") == "loose"


def test_the_lumped_chain_solution_is_the_matrix_exponential():
    # Three spheres between a hot and a cold wall with air: the eigen-solution against
    # scipy's expm of the augmented (affine) system, an independent route.
    rate, loads = lumped_chain(capacity=0.05, contact=1e-3, wall=2e-3, air=1e-4, count=3)
    ends, t_air, initial = np.array([393.15, 293.15]), 293.15, np.full(3, 293.15)
    times = np.array([0.0, 3.0, 30.0, 300.0])
    history = _lumped_history(rate, loads, ends, 1e-4 / 0.05, t_air, initial, times)
    affine = np.zeros((4, 4))
    affine[:3, :3] = -rate
    affine[:3, 3] = loads @ ends + 1e-4 / 0.05 * t_air
    for t, row in zip(times, history, strict=True):
        exact = expm(affine * t) @ np.append(initial, 1.0)
        # Both exact: round-off of an eigendecomposition of a 3×3 (measured ~1e-13 K).
        np.testing.assert_allclose(row, exact[:3], rtol=0, atol=1e-9)


def test_zbs_reduces_to_the_fluid_when_solid_and_fluid_conduct_alike():
    # κ = 1: k_c/λ_f = (1 − B)/N = 1 exactly, so k = λ_f for any porosity.
    for porosity in (0.3, 0.4, 0.5):
        assert zbs_conductivity(porosity, 0.5, 0.5) == pytest.approx(0.5, rel=1e-12)
    # φ = 1: the solid path is the solid itself, in parallel with the fluid's share.
    k = zbs_conductivity(0.4, 45.0, 0.026, flattening=1.0)
    root = math.sqrt(0.6)
    assert k == pytest.approx(0.026 * (1 - root) + root * 45.0, rel=1e-12)
    # Steel in air at ε = 0.4: about ten times the air (VDI Heat Atlas D6.3, Fig. 3 reads
    # k/λ_f ≈ 10–15 at κ ≈ 10³, ε = 0.4).
    assert 8 < zbs_conductivity(0.4, 45.0, 0.026) / 0.026 < 20


def test_biot_point_lumped_holds_at_small_biot_and_fails_at_one():
    # Coarse steps for speed (steps_per_tau 20, at most 300): the errors are 0.2 % and
    # 7 % measured at the study's resolution (docs/studies.md); the margins are wide.
    cheap = {"steps_per_tau": 20, "max_steps": 300}
    small = biot_point({"contact_ratio": 0.03, "biot": 0.01, **cheap}, None, None)
    large = biot_point({"contact_ratio": 0.03, "biot": 1.0, **cheap}, None, None)
    assert small["error"] < 0.01
    # Bi = 1: the lumped sphere cools at 3Bi·α/R², the resolved one at ζ²α/R² with
    # 1 − ζ cot ζ = Bi, ζ = π/2: 18 % slower; the sphere means part by several %.
    assert large["error"] > 0.03
    assert large["signed_error"] > 0  # the resolved sphere is the warmer one


def test_a_run_study_collects_the_runs_own_outputs(tmp_path):
    study = tmp_path / "laws.toml"
    study.write_text(
        '[study]\nname = "laws"\ncase = "punch_2d"\nsmoke = true\nkind = "run"\n'
        'metrics = ["heat.punch_heat_flow", "heat.reservoir_punch", "theta.axis_1d"]\n'
        '[fixed]\n"output.vtu" = false\n"heat.duration" = 5\n'
        '[parameters]\n"heat.conductance" = ["hertz", "constant"]\n'
    )
    summary = run_sweep(study, tmp_path / "out", workers=1, echo=lambda line: None)
    assert summary.done == 2
    rows = read_table(tmp_path / "out" / "results.csv")
    for row in rows:
        # The run's own heat.csv, read here: the last row is what the sweep reports.
        with open(tmp_path / "out" / "runs" / row["id"] / "heat.csv", newline="") as handle:
            last = list(csv.DictReader(handle))[-1]
        assert float(row["heat.punch_heat_flow"]) == pytest.approx(
            float(last["punch_heat_flow"]), rel=1e-12
        )
        assert float(row["heat.reservoir_punch"]) == pytest.approx(
            float(last["reservoir_punch"]), rel=1e-12
        )
        theta = (float(last["T_axis_1d"]) - 293.15) / (1273.15 - 293.15)
        assert float(row["theta.axis_1d"]) == pytest.approx(theta, rel=1e-9)
    # The two laws give different heat: the parameter reached the run.
    assert rows[0]["heat.punch_heat_flow"] != rows[1]["heat.punch_heat_flow"]


def leaves(table: dict, prefix: str = ""):
    """The dotted paths of a results table's numbers (list entries by index)."""
    for key, value in table.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict):
            yield from leaves(value, f"{path}.")
        elif isinstance(value, list):
            yield from leaves(dict(enumerate(value)), f"{path}.")
        elif isinstance(value, int | float) and not isinstance(value, bool):
            yield path


def test_biot_point_says_the_unit_of_every_number_it_returns():
    # Issue 17: biot_point returned no units table, so the sweep's headers had none.
    from coupling.studies import BIOT_UNITS
    from coupling.sweep import metric_unit

    results = biot_point(
        {"contact_ratio": 0.03, "biot": 0.1, "steps_per_tau": 10, "max_steps": 50}, None, None
    )
    assert results["units"] == BIOT_UNITS
    numbers = list(leaves({k: v for k, v in results.items() if k != "units"}))
    assert "windows.0.dt" in numbers and "timings.total" in numbers
    missing = [p for p in numbers if metric_unit(results, p) is None]
    assert missing == []
    # The units follow from what the numbers are: times, ratios, counts.
    paths = ("tau_fast", "error", "elements", "windows.1.steps")
    assert [metric_unit(results, p) for p in paths] == ["s", "1", "count", "count"]


def test_docs_show_the_header_results_csv_has(tmp_path):
    # docs/studies.md said the columns were "elapsed_s, error"; they are "elapsed [s]" and
    # "failure", with the metrics' units. The header of the biot study's table, written
    # by the sweep's own writer with biot_point's units, must be the one the page shows.
    from coupling.studies import BIOT_UNITS
    from coupling.sweep import write_table

    study = load_study(CASES_DIR / "studies" / "biot.toml")
    first = study.points[0]
    records = {first.id: {"status": "done", "results": {"units": BIOT_UNITS}, "metrics": {}}}
    write_table(study, records, tmp_path / "results.csv")
    header = (tmp_path / "results.csv").read_text().splitlines()[0]
    page = (CASES_DIR.parent / "docs" / "studies.md").read_text()
    assert f"    {header}\n" in page
    assert "elapsed [s]" in header and header.endswith(",failure")
