"""The DEM-against-FEM comparison of the punch case, end to end in smoke size; the FEM's
punch reservoir on the DEM's schedule (a ramp). The baseline checks: tests/test_regression.py;
the verdict: tests/test_verdict.py."""

from __future__ import annotations

import json
from types import SimpleNamespace

import meshio
import numpy as np
import pytest

from cases import CASES_DIR, load_case
from coupling.compare import compare
from coupling.verdict import verdict

FLAGSHIP = CASES_DIR / "punch_2d.toml"


@pytest.fixture(scope="module")
def smoke(smoke_comparison):
    return smoke_comparison  # tests/conftest.py: the committed bed, 20 s of heating


def test_comparison_runs_end_to_end_with_sane_metrics(smoke):
    case, result, _ = smoke
    assert result.times.tolist() == [0.0, 5.0, 10.0, 15.0, 20.0]
    for theta in (
        result.dem_theta,
        result.fem_theta,
        result.fem_nodal_theta,
        result.dem_nodal_theta,
    ):
        finite = theta[np.isfinite(theta)]
        # θ is a normalised rise: within [0, 1] up to the schemes' small undershoots (the
        # anisotropic K of a disordered packing does not keep P1's M-matrix property).
        assert finite.min() >= -0.01 and finite.max() <= 1.01
    metrics = result.metrics
    for block in (metrics["final"], metrics["coarse_grained"]["final"]):
        assert all(np.isfinite(block[k]) for k in ("relative_l2", "relative_linf", "mean_absolute"))
    # At the centres the continuum is within the DEM's own magnitude (issue 6: relative
    # errors below 1; measured 0.94 and 0.72). L∞ is one of the 1–3 particles above
    # θ = 0.1 in this smoke size, and moves with any change of the contact solve: over
    # mechanics.tolerance 1e-4, 5e-5, 2e-5, 1e-5, 5e-6, 2e-6 it was 0.62–1.03 with
    # Gauss–Seidel alone and 0.53–1.17 with the finisher (means 0.85 and 0.85; L2
    # 0.79–0.94 and 0.61–0.91; 17 December 2026, docs/performance.md): below 1.5.
    assert metrics["final"]["relative_l2"] < 1 and metrics["final"]["relative_linf"] < 1.5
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
    text = (path / "metrics.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    metrics = json.loads(text)
    assert metrics["final"] == pytest.approx(result.metrics["final"])
    assert metrics["units"]["punch_heat.dem"] == "J" and metrics["units"]["times"] == "s"
    assert "run_id" in metrics
    vtu = meshio.read(path / "fem" / "final.vtu")
    data = vtu.point_data
    assert np.allclose(data["error"], data["theta"] - data["dem_theta"])
    assert np.allclose(data["theta"], result.fem_nodal_theta[-1])
    stored = metrics["verdict"]
    for check in stored["checks"]:
        assert check["passed"] == (
            check["value"] is not None and check["value"] <= check["tolerance"]
        )
    # One verdict: what the comparison wrote is what verdict() gives from the written metrics.
    again = verdict(metrics, case)
    assert again["outcome"] == stored["outcome"] and again["checks"] == stored["checks"]
    # The smoke flagship (20 s of still-air heating) heats a few particles: outside the range.
    assert stored["outcome"] == "outside" and not stored["regime"]["inside"]
    assert stored["regime"]["heated_particles"] < case.compare.min_heated_particles


def test_heated_zone_and_regime_numbers_at_every_output(smoke):
    case, result, _ = smoke
    metrics = result.metrics
    n = len(result.times)
    for block in (metrics["heated"], metrics["coarse_grained"]["heated"], metrics["regime"]):
        assert len(block["per_time"]) == n and block["final"] == block["per_time"][-1]
    # The heated zone holds the particles with θ > 0.01 in either model, the count of the
    # regime those above 0.1 in the DEM: both read again from the fields here.
    final = result.dem_theta[-1], result.fem_theta[-1]
    inside = np.isfinite(final[1])
    zone = ((final[0] > 0.01) | (final[1] > 0.01)) & inside
    assert metrics["heated"]["final"]["particles"] == int(zone.sum())
    assert 0 < zone.sum() < 0.2 * case.particles.count  # the flagship's thin hot zone
    regime = metrics["regime"]
    assert regime["final"]["heated_particles"] == int(np.count_nonzero(final[0] > 0.1))
    d = metrics["penetration"]["mean_diameter"]
    assert regime["width_diameters"] == pytest.approx(metrics["parameters"]["width"] / d)
    ell = regime["final"]["penetration_dem_diameters"]
    assert regime["final"]["width_over_penetration"] == pytest.approx(
        regime["width_diameters"] / ell
    )
    # Hertz contacts of 1.5 mm steel under grain loads: Bi = H/(λπR) ~ 10⁻³ ≪ 1 (DESIGN.md).
    assert 0 < regime["contact_biot"] < 0.05
    heat = metrics["punch_heat"]["per_time"]
    # metrics.json on the run's clock; the in-memory result from the window's start.
    assert [row["time"] for row in heat] == metrics["times"]
    since = np.array(metrics["times"]) - metrics["heating_start"]
    np.testing.assert_allclose(since, result.times, rtol=0, atol=1e-9)
    assert heat[-1]["dem"] == metrics["punch_heat"]["dem"] and heat[0]["dem"] == 0.0


def _ramp_simulation(schedule, start, times, count=3):
    """A finished 'run' as march reads it: the case's step and scheme, the heat outputs on
    the DEM's clock from ``start`` [s], the heat stepper's schedules."""
    from dem.thermal import TemperatureSchedule

    heat = SimpleNamespace(
        stepper=SimpleNamespace(
            parameters=SimpleNamespace(startup_steps=2),
            punch_schedule=schedule,
            wall_schedules=[TemperatureSchedule(293.15, 293.15)],
        )
    )
    case = SimpleNamespace(heat=SimpleNamespace(integrator="backward_euler", dt=0.5))
    outputs = [{"time": start + t, "temperature": np.full(count, 293.15)} for t in times]
    return SimpleNamespace(case=case, heat=heat, heat_outputs=outputs,
                           scene=SimpleNamespace(walls=SimpleNamespace(names=["left"])))  # fmt: skip


def test_the_fem_punch_follows_the_dem_temperature_ramp():
    # The FEM's punch reservoir is the DEM's schedule, on the DEM's clock: a 1D slab whose
    # left end is the punch held at its reservoir temperature; the heating window starts
    # 3 s after the start of heating (the punching), inside a 10 s ramp from 20 to 1000 °C.
    import skfem

    from coupling.compare import _reservoir
    from coupling.pipeline import march
    from dem.thermal import TemperatureSchedule
    from fem_reference import HeatProblem, ImposedTemperature, Robin

    schedule = TemperatureSchedule(293.15, 1273.15, 10.0)
    start, times = 3.0, [0.0, 2.0, 4.0, 6.0, 10.0]
    simulation = _ramp_simulation(schedule, start, times)
    reservoir = _reservoir(simulation, "punch")
    # Ramping: a function of the DEM's clock (f(x, t) for the FEM), not its final value.
    assert reservoir(np.zeros((1, 1)), start) == schedule(start)
    mesh = skfem.MeshLine(np.linspace(0.0, 0.01, 21)).with_boundaries(
        {"punch": lambda x: np.isclose(x[0], 0.0)}
    )
    problem = HeatProblem(mesh, 1.0, capacity=1e3,
                          boundary_conditions={"punch": ImposedTemperature(reservoir)})  # fmt: skip
    centres = np.array([[0.0], [0.005], [0.01]])
    marched = march(problem, simulation, initial=293.15, centres=centres, cold=293.15, hot=1273.15)
    assert marched.times.tolist() == times
    # θ of the punch end at each output is the ramp's at the DEM's time start + t.
    expected = [(schedule(start + t) - 293.15) / 980.0 for t in times]
    np.testing.assert_allclose(marched.fem_theta[:, 0], expected, rtol=0, atol=1e-12)
    assert expected[0] == pytest.approx(0.3) and expected[-1] == pytest.approx(1.0)
    # A Robin punch on the same schedule takes less heat early in the ramp than one held at
    # its final temperature from the start (the fixed-temperature behaviour before the fix).
    robin = {"punch": Robin(10.0, reservoir)}
    held = {"punch": Robin(10.0, 1273.15)}
    ramped, fixed = (
        march(HeatProblem(mesh, 1.0, capacity=1e3, boundary_conditions=bc), simulation,
              initial=293.15, centres=centres, cold=293.15, hot=1273.15).fem_terms
        for bc in (robin, held)
    )  # fmt: skip
    assert 0 < ramped[1]["punch"] < 0.8 * fixed[1]["punch"]
    # Past the ramp the schedule is the constant: a step gives the number, not a function.
    assert (
        _reservoir(_ramp_simulation(TemperatureSchedule(293.15, 1273.15), 0, [0]), "punch")
        == 1273.15
    )


def test_boundaries_as_the_contacts_sit_by_default(smoke):
    case, result, _ = smoke
    assert case.compare.boundary == "contacts"
    for name, part in result.metrics["boundaries"].items():
        assert part["kind"] == "contacts", name
        if part["contacts"] > 0:
            # The field before the half-cell correction carries exactly the contacts' ΣH
            # (coupling/boundary_field.py: facet constants, integrated exactly).
            assert part["raw_integral"] == pytest.approx(part["contacts"], rel=1e-12)


@pytest.mark.slow
def test_the_continuum_options_on_one_dem_run():
    # compare.conductivity = "virtual" scales K by the DEM's own conductivity over the
    # affine one (below 1 on a disordered bed: the affine K is an upper bound, DESIGN.md;
    # issue 18 measured 8–10 % below on this bed); compare.boundary = "uniform" the former
    # coefficients, each part's ΣH spread evenly.
    from cases import load_case
    from coupling.compare import compare, run_dem

    overrides = [*load_case(FLAGSHIP).case.smoke, "output.vtu=false"]
    dem = run_dem(load_case(FLAGSHIP, overrides))
    results = {}
    for extra in (["compare.conductivity=affine"], ["compare.conductivity=virtual"],
                  ["compare.boundary=uniform"]):  # fmt: skip
        metrics = compare(load_case(FLAGSHIP, [*overrides, *extra]), dem=dem).metrics
        ledger = metrics["ledgers"]["fem"]
        assert abs(ledger["residual"]) < 1e-8 * ledger["terms"]["punch"]
        results[extra[0]] = metrics
    ratio = results["compare.conductivity=virtual"]["conductivity"]["ratio"]
    assert all(0.5 < r < 1.0 for r in ratio)
    assert results["compare.conductivity=affine"]["conductivity"] == {"mode": "affine"}
    uniform = results["compare.boundary=uniform"]["boundaries"]
    assert {part["kind"] for part in uniform.values()} == {"uniform"}
    # Both modes carry the same ΣH per part (the contacts' conductances, counted once).
    contacts = results["compare.conductivity=affine"]["boundaries"]
    for name, part in uniform.items():
        assert part["contact_sum"] == pytest.approx(contacts[name]["contact_sum"], rel=1e-12)


def test_a_punch_with_a_heat_capacity_cools_by_its_heat_in_the_fem_as_in_the_dem():
    # punch.capacity: the punch is one body of m·c_p in both models (dem.thermal,
    # coupling.pipeline.CoolingPunch), its temperature falling by the heat it gave over
    # m·c_p. The FEM's identity is exact to round-off (each step's heat is the ledger's punch
    # term); both models start from the DEM's punch temperature at the freeze.
    case = load_case(
        FLAGSHIP, ["heat.duration=20", "heat.output_interval=5", "punch.capacity=true"]
    )
    metrics = compare(case).metrics
    body = metrics["punch_body"]
    given = body["fem_heat_given"]
    assert given > 0.0  # the punch heated the bed: the check measures something
    expected = body["fem_initial_temperature"] - given / body["capacity"]
    assert abs(body["fem_final_temperature"] - expected) <= 1e-9 * body["fem_initial_temperature"]
    assert body["fem_final_temperature"] < body["fem_initial_temperature"]
    # The FEM ledger's punch term is the punch heat the comparison reports.
    assert abs(given - metrics["punch_heat"]["fem"]) <= 1e-9 * abs(given)
    # The DEM's punch cooled too, by its own delivered heat (tests/test_lab_lid.py: exact).
    assert body["dem_final_temperature"] < body["fem_initial_temperature"]


def test_the_fem_time_series_is_on_the_particles_clock(tmp_path):
    # fem/fem.pvd: one VTU a DEM heat output, its times those of vtk/particles.pvd's frames
    # at the heat outputs (the scene's clock), T = T_0 + θ (T_hot − T_0) in every file.
    from coupling.compare import compare
    from dem.rundir import RunDirectory
    from fem_reference.output import read_pvd

    case = load_case(FLAGSHIP, ["heat.duration=10", "heat.output_interval=5"])
    run_dir = RunDirectory(tmp_path / "run", case)
    result = compare(case, run_dir)
    run_dir.close()
    fem = read_pvd(tmp_path / "run" / "fem" / "fem.pvd")
    particles = read_pvd(tmp_path / "run" / "vtk" / "particles.pvd")
    assert len(fem) == len(result.times) == 3
    frame_times = np.array([t for t, _ in particles])
    for (time, file), theta in zip(fem, result.fem_nodal_theta, strict=True):
        # the particles' frame at this output: the same time to the frames' rounding
        assert np.min(np.abs(frame_times - time)) <= 1e-9 * max(1.0, time)
        grid = meshio.read(file)
        assert np.allclose(grid.point_data["theta"], theta, atol=1e-12)
        t0, hot = case.particles.temperature, case.punch.temperature
        assert np.allclose(grid.point_data["temperature"], t0 + theta * (hot - t0), atol=1e-9)


def test_a_frictionless_bed_that_slumps_from_the_punch_says_nothing_could_be_compared(
    tmp_path, capsys
):
    # Issue 14 finding 3: the frictionless bed slumps away and the punch never touches it.
    # The continuum has no geometry (the punch is not pressed in); the comparison says that
    # nothing could be compared and gives the run's own reason, not "the bed gave way".
    # Gauss–Seidel alone, the finding's trajectory: with the finisher the punch touches the
    # slumping bed and the run's reason is the other one, "the bed relaxed away from the
    # held punch" (tested on its own in test_robust).
    from coupling.cli import main

    args = ["compare", "punch_2d", "--smoke", "--set", "contact_laws.friction=0",
            "--set", "mechanics.finisher=none"]  # fmt: skip
    assert main([*args, "--out", str(tmp_path / "cmp")]) == 4
    # stderr holds the run's log lines too (the command's console handler); the error is
    # its last line, one line.
    last = capsys.readouterr().err.splitlines()[-1]
    assert last.startswith("demfem: run failed: nothing could be compared")
    assert "never touched the bed" in last and "gave way" not in last
