"""The verdict and the metrics it reads (coupling/verdict.py, coupling/metrics.py): three
outcomes, the regime thresholds, one verdict for every consumer, exit codes, the heated-zone
metrics against hand computations, metrics.json without NaN."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.sparse as sp

from cases import CASES_DIR, load_case
from coupling.cli import EXIT_OUTSIDE, EXIT_REGRESSION, exit_code, summary_table
from coupling.metrics import (
    centre_errors,
    contact_biot,
    fitted_order,
    nodal_errors,
    penetration_length,
    theta,
    write_metrics,
)
from coupling.regression import BaselineCheck
from coupling.verdict import check_lines, verdict

FLAGSHIP = CASES_DIR / "punch_2d.toml"


def punch_metrics(heated_l2=0.1, punch=0.05, penetration=12.0, heated=200, centres_l2=0.9):
    """The part of a punch comparison's metrics the verdict and the summary read."""
    row = {"time": 120.0, "relative_l2": centres_l2, "relative_linf": 0.5, "mean_absolute": 0.01}
    regime_row = {"time": 120.0, "penetration_dem_diameters": penetration,
                  "penetration_fem_diameters": penetration, "heated_particles": heated,
                  "width_over_penetration": None if penetration is None else 4.0 / penetration}  # fmt: skip
    return {
        "final": row,
        "per_time": [row],
        "coarse_grained": {
            "final": {**row, "relative_l2": 0.3},
            "heated": {"final": {**row, "relative_l2": heated_l2}},
        },  # fmt: skip
        "punch_heat": {
            "dem": 100.0,
            "fem": 100.0 * (1 + (punch or 0)),
            "relative_difference": punch,
        },
        "regime": {
            "final": regime_row,
            "per_time": [regime_row],
            "penetration_estimate_diameters": None,
            "width_diameters": 4.0,
            "contact_biot": 5e-3,
        },  # fmt: skip
    }


@pytest.fixture(scope="module")
def case():
    return load_case(FLAGSHIP, ["compare.relative_l2=0.5"])


def test_three_outcomes_and_the_lines_that_name_number_and_threshold(case):
    assert verdict(punch_metrics(), case)["outcome"] == "pass"
    failed = verdict(punch_metrics(heated_l2=0.7), case)
    assert (
        failed["outcome"] == "fail"
        and "heated-zone coarse-grained relative L2 0.7" in failed["summary"]
    )
    thin = verdict(punch_metrics(penetration=1.4), case)
    assert thin["outcome"] == "outside" and not thin["regime"]["inside"]
    # The line names the number and the threshold (the default 8 diameters, the regime study's).
    assert (
        "ℓ/d = 1.4" in thin["summary"]
        and "compare.min_penetration_diameters = 8" in thin["summary"]
    )
    few = verdict(punch_metrics(heated=3), case)
    assert few["outcome"] == "outside"
    assert (
        "3 particles" in few["regime"]["reason"]
        and "compare.min_heated_particles = 100" in few["regime"]["reason"]
    )
    # Outside wins over a check that fails: the checks decide nothing there, and say so.
    both = verdict(punch_metrics(penetration=1.4, heated_l2=3.0), case)
    assert both["outcome"] == "outside" and "decide nothing" in both["summary"]
    # θ above 0.1 all down the axis: the heat went beyond the bed, deep enough.
    assert verdict(punch_metrics(penetration=None), case)["outcome"] == "pass"
    # A metric that could not be computed (no heat anywhere) cannot pass.
    assert verdict(punch_metrics(punch=None), case)["outcome"] == "fail"


def test_the_verdict_layout_the_report_reads(case):
    result = verdict(punch_metrics(), case)
    assert set(result) >= {"outcome", "summary", "checks", "regime"}
    assert [c["metric"] for c in result["checks"]] == [
        "coarse_grained.heated.final.relative_l2", "punch_heat.relative_difference"]  # fmt: skip
    for check in result["checks"]:
        assert set(check) >= {"metric", "value", "tolerance", "unit", "passed", "origin"}
    regime = result["regime"]
    assert set(regime) >= {
        "penetration_dem_diameters", "penetration_fem_diameters", "penetration_estimate_diameters",
        "width_diameters", "width_over_penetration", "heated_particles", "contact_biot",
        "thresholds", "inside", "reason"}  # fmt: skip
    assert regime["thresholds"] == {"min_penetration_diameters": 8.0, "min_heated_particles": 100}
    assert "regime study" in regime["meaning"]
    # Where each tolerance comes from: an override, or the default's stated origin.
    origins = {c["metric"]: c["origin"] for c in result["checks"]}
    assert "an override" in origins["coarse_grained.heated.final.relative_l2"]
    assert "regime study" in origins["punch_heat.relative_difference"]


def test_a_tolerance_the_case_file_sets_is_the_case_files_even_at_the_default_value():
    # punch_2d_conductive's [compare] sets punch_heat = 0.1, the default's value, from the
    # regime study's spread over beds: its origin is the case's section, not the default's.
    conductive = load_case(CASES_DIR / "punch_2d_conductive.toml")
    result = verdict(punch_metrics(), conductive)
    origins = {c["metric"]: c["origin"] for c in result["checks"]}
    assert conductive.compare.punch_heat == 0.1
    assert "the case's [compare] section" in origins["punch_heat.relative_difference"]


def test_one_set_of_metrics_gives_one_verdict_to_every_consumer(case, tmp_path):
    # The example: centres 0.9, heated zone on the mesh 0.1, tolerance 0.5. The
    # verdict checks the heated zone: pass — and so says every consumer of these metrics.
    metrics = punch_metrics(heated_l2=0.1, centres_l2=0.9)
    metrics["verdict"] = verdict(metrics, case)
    assert metrics["verdict"]["outcome"] == "pass"
    written = tmp_path / "metrics.json"
    write_metrics(written, metrics)
    stored = json.loads(written.read_text())
    assert verdict(stored, case)["outcome"] == stored["verdict"]["outcome"] == "pass"
    text = summary_table(stored)
    assert "verdict: PASS" in text and "FAIL" not in text
    assert exit_code(stored["verdict"]["outcome"], strict=True) == 0
    from cases import write_case
    from coupling import report

    write_case(case, tmp_path / "case.toml")
    run = report.RunData(tmp_path, {"case": {"name": "punch_2d"}, "punch": {}}, stored, {}, [])
    shown = report.run_verdict(run)  # what the report displays: the verdict the run wrote
    assert shown["outcome"] == "pass" and not shown["recomputed"]
    assert shown["checks"] == stored["verdict"]["checks"]
    # A run without a verdict: the report recomputes it with the same function, and says so.
    del run.metrics["verdict"]
    recomputed = report.run_verdict(run)
    assert recomputed["outcome"] == "pass" and recomputed["recomputed"]
    # And the other way round: the centres fail, the heated zone passes → still one answer.
    failing = punch_metrics(heated_l2=0.9, centres_l2=0.1)
    failing["verdict"] = verdict(failing, case)
    assert failing["verdict"]["outcome"] == "fail"
    assert "verdict: FAIL" in summary_table(failing)
    assert exit_code("fail", strict=True) == EXIT_REGRESSION


def test_exit_codes_of_each_outcome_and_of_a_baseline():
    held = [BaselineCheck("punch_heat.dem", 1.0, 1.0, 1e-4)]
    moved = [BaselineCheck("punch_heat.dem", 1.05, 1.0, 1e-4)]
    assert [exit_code(o, False) for o in ("pass", "fail", "outside")] == [0, 0, 0]
    assert [exit_code(o, True) for o in ("pass", "fail", "outside")] == [
        0,
        EXIT_REGRESSION,
        EXIT_OUTSIDE,
    ]
    assert EXIT_OUTSIDE not in (0, EXIT_REGRESSION, 3, 4)
    # A baseline that does not hold decides, whatever the verdict or --strict.
    for outcome in ("pass", "fail", "outside"):
        for strict in (False, True):
            assert exit_code(outcome, strict, moved) == EXIT_REGRESSION
    assert exit_code("outside", True, held) == EXIT_OUTSIDE
    assert exit_code("pass", False, held) == 0


def test_lattice_checks_are_orders_from_below_and_differences_from_above():
    case = load_case(CASES_DIR / "lattice_2d.toml")
    metrics = {
        "final": {"relative_l2": 0.01, "relative_linf": 0.01, "mean_absolute": 0.001},
        "max_absolute": 0.006,
        "lattice": {"order": {"relative_l2": 2.1, "max_absolute": 2.0}},
    }
    good = verdict(metrics, case)
    assert good["outcome"] == "pass" and good["regime"] is None
    bounds = {c["metric"]: c["bound"] for c in good["checks"]}
    assert bounds["lattice.order.relative_l2"] == "lower" and bounds["max_absolute"] == "upper"
    metrics["lattice"]["order"]["max_absolute"] = 1.2  # first order: a lattice bug
    bad = verdict(metrics, case)
    assert bad["outcome"] == "fail" and "fitted order, max |Δθ| 1.2 not ≥ 1.7" in bad["summary"]
    metrics["lattice"]["order"]["max_absolute"] = None  # one level only: no order to check
    assert verdict(metrics, case)["outcome"] == "fail"


def scene(**given) -> dict:
    """metrics["scene"] of a scene where heat reached the bed (coupling.compare.scene_facts)."""
    facts = {"held_particles": 0, "held_temperatures": [], "heating": ["punch"],
             "boundary_particles": 10, "heated_beyond_boundary": 150, "heat_delivered": 80.0,
             "idle": []}  # fmt: skip
    return facts | given


def test_held_particles_and_scenes_without_physics_are_not_compared(case):
    metrics = punch_metrics()  # every check passes, inside the range
    assert verdict(metrics, case)["comparable"] and verdict(metrics, case)["not_compared"] is None
    metrics["scene"] = scene()
    assert verdict(metrics, case)["outcome"] == "pass"  # heat went in: comparable
    # Held particles: never a pass, whatever the checks say; the reason names them.
    metrics["scene"] = scene(held_particles=3, held_temperatures=[373.15, 573.15])
    held = verdict(metrics, case)
    assert held["outcome"] == "outside" and not held["passed"] and held["comparable"] is False
    assert held["not_compared"] == (
        "not compared: held particles (3 held at 100 °C, 300 °C: heat.held_particles, "
        "heat.held_region) are reservoirs inside the bed at imposed temperatures, which the "
        "continuum has no counterpart for"
    )
    assert held["summary"].startswith("NOT COMPARED — held particles (3 held")
    assert "checks (pass as they stand) decide nothing" in held["summary"]
    assert "nothing to be compared" in held["meaning"]
    # The regime's numbers stand; its meaning line (the console prints it) says why not.
    assert held["regime"]["inside"] and held["regime"]["meaning"].startswith("not compared")
    assert exit_code(held["outcome"], strict=True) == EXIT_OUTSIDE
    assert "decides nothing: not comparable" in check_lines(held)[0]
    # No heat in, with the run's own warning as the why.
    warning = "heating: the punch delivered no heat (0 J over the heating)"
    metrics["scene"] = scene(heat_delivered=0.0, heated_beyond_boundary=0, idle=[warning])
    empty = verdict(metrics, case)
    assert empty["outcome"] == "outside" and empty["comparable"] is False
    assert empty["not_compared"] == (
        "nothing could be compared: the punch gave the bed no heat over the window (0 J in "
        f"the DEM); {warning}"
    )
    assert empty["summary"].startswith("NOTHING COULD BE COMPARED — the punch gave")
    # Heat in, but none beyond the grains touching the punch: a field one grain deep.
    metrics["scene"] = scene(heated_beyond_boundary=0, boundary_particles=7)
    thin = verdict(metrics, case)
    assert (
        thin["outcome"] == "outside"
        and "beyond the 7 particles touching the punch" in (thin["not_compared"])
    )
    # One particle heated beyond them is something to compare (the regime then decides).
    metrics["scene"] = scene(heated_beyond_boundary=1)
    assert verdict(metrics, case)["comparable"]
    # Held particles come first; a lattice's metrics are read the same way.
    metrics["scene"] = scene(held_particles=1, held_temperatures=[293.15], heat_delivered=0.0)
    assert verdict(metrics, case)["not_compared"].startswith("not compared: held particles")
    lattice = load_case(CASES_DIR / "lattice_2d.toml")
    lattice_metrics = {
        "final": {"relative_l2": 0.01, "relative_linf": 0.01, "mean_absolute": 0.001},
        "max_absolute": 0.006, "lattice": {"order": {"relative_l2": 2.1, "max_absolute": 2.0}},
        "scene": scene(heating=["left"], held_particles=2, held_temperatures=[293.15]),
    }  # fmt: skip
    assert verdict(lattice_metrics, lattice)["outcome"] == "outside"


# ---------------------------------------------------------------- the metrics themselves
def test_centre_errors_against_hand_sums_and_the_heated_zone():
    rng = np.random.default_rng(7)
    hot = rng.random((2, 30)) * 0.5 + 0.05  # θ in [0.05, 0.55]: all in the heated zone
    fem_hot = hot + rng.normal(0, 0.02, hot.shape)
    cold = np.zeros((2, 70))  # a bed that stays cold in both models
    dem, fem = np.hstack([hot, cold]), np.hstack([fem_hot, cold])
    fem[0, -1] = np.nan  # a centre outside the mesh: left out
    result = centre_errors(dem, fem, [0.0, 5.0])
    e = fem_hot[1] - hot[1]
    heated = result["heated"]["final"]
    assert heated["particles"] == 30
    assert heated["relative_l2"] == pytest.approx(
        np.sqrt(np.sum(e**2) / np.sum(hot[1] ** 2)), rel=1e-12
    )
    assert heated["mean_absolute"] == pytest.approx(np.mean(np.abs(e)), rel=1e-12)
    whole = result["final"]
    assert result["particles_compared"] == 99
    # The whole domain's L2 is the same sums (zeros add nothing), its mean |Δθ| is diluted
    # by the 69 cold particles: the trivially small metric the verdict does not check.
    assert whole["relative_l2"] == pytest.approx(heated["relative_l2"], rel=1e-12)
    assert whole["mean_absolute"] == pytest.approx(np.sum(np.abs(e)) / 99, rel=1e-12)


def test_nodal_errors_with_a_diagonal_mass_are_weighted_sums():
    rng = np.random.default_rng(3)
    weights = rng.random(40) + 0.5
    mass = sp.diags(weights).tocsr()
    dem = np.where(np.arange(40) < 15, rng.random(40), 0.0)[None, :]
    fem = dem + np.where(np.arange(40) < 20, 0.01, 0.0)  # nodes 15–19: θ_FEM 0.01 only
    result = nodal_errors(dem, fem, mass, [1.0])
    zone = (dem[0] > 0.01) | (fem[0] > 0.01)
    e = (fem - dem)[0]
    heated = result["heated"]["final"]
    assert heated["nodes"] == int(zone.sum()) and heated["area"] == pytest.approx(
        weights[zone].sum()
    )
    expected = np.sqrt(
        np.sum(weights[zone] * e[zone] ** 2) / np.sum(weights[zone] * dem[0, zone] ** 2)
    )
    assert heated["relative_l2"] == pytest.approx(expected, rel=1e-12)
    assert result["final"]["mean_absolute"] == pytest.approx(
        weights @ np.abs(e) / weights.sum(), rel=1e-12
    )


def test_theta_and_the_fitted_order():
    assert theta(293.15, 293.15, 1273.15) == 0.0 and theta(1273.15, 293.15, 1273.15) == 1.0
    levels = [4, 8, 16]
    assert fitted_order(levels, [3.0 / n**2 for n in levels]) == pytest.approx(2.0, abs=1e-12)
    assert fitted_order([8], [0.1]) is None


def test_penetration_length_on_the_axis():
    d = 3e-3
    # Five particles down the axis at depths 0.5 d … 4.5 d, two off the axis (always hot).
    depth = np.array([0.5, 1.5, 2.5, 3.5, 4.5, 0.5, 1.5]) * d
    x = np.array([0, 0, 0, 0, 0, 3 * d, -3 * d], dtype=float)
    face = 0.08
    scene = SimpleNamespace(
        bodies=SimpleNamespace(position=np.column_stack([x, face - depth])),
        punch=SimpleNamespace(centre=np.array([0.0, face + 0.01]), face_height=face),
    )
    field = np.array([0.9, 0.4, 0.12, 0.05, 0.0, 1.0, 1.0])
    assert penetration_length(scene, field, d) == pytest.approx(3.5)
    assert penetration_length(scene, np.full(7, 0.5), d) is None  # beyond the bed
    field[3] = np.nan  # outside the mesh: skipped, the next below 0.1 counts
    assert penetration_length(scene, field, d) == pytest.approx(4.5)


def test_contact_biot_of_a_lattice_is_h_over_lambda_pi_r():
    from dem.build import build_scene
    from dem.heating import HeatModel

    case = load_case(CASES_DIR / "lattice_2d.toml", ["lattice.columns=6"])
    scene = build_scene(case)
    network = HeatModel(case, scene).build_network(np.zeros(scene.candidates.count))
    biot = contact_biot(scene, network.conductance)
    radius = float(scene.bodies.radius[0])
    # Pairs conduct H = K = 1e-3 W/K, the walls H_w = 2K (lattice_2d.toml): the largest
    # Bi is a wall row's, 2K/(λπR), with λ = 45 W/(m·K) (steel).
    assert biot["max"] == pytest.approx(2e-3 / (45.0 * math.pi * radius), rel=1e-12)
    assert biot["rows"] == int(np.count_nonzero(network.conductance > 0))


def test_metrics_json_has_no_nan_and_units(tmp_path):
    path = tmp_path / "m" / "metrics.json"
    write_metrics(path, {"a": float("nan"), "b": [np.float64(np.inf), 1], "c": np.int64(3),
                         "d": np.bool_(True), "units": {"a": "W"}})  # fmt: skip
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [None, 1], "c": 3, "d": True, "units": {"a": "W"}}
