"""The heat over whole runs: the frozen fast path against the fully coupled run, the ledger,
the maximum principle, outputs and failures."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from cases import CASES_DIR, load_case
from dem.build import build_scene
from dem.errors import RunError
from dem.run import Simulation
from dem.rundir import RunDirectory

FLAGSHIP = CASES_DIR / "punch_2d.toml"


def heated(*overrides: str, count: int = 150):
    base = ["particles.initial=loose", f"particles.count={count}", "run.rest_steps=10"]
    return load_case(FLAGSHIP, [*base, *overrides])


def run(case, run_dir=None):
    simulation = Simulation(case, build_scene(case), run_dir)
    simulation.run()
    return simulation


def test_frozen_fast_path_matches_the_fully_coupled_run():
    # The same settled, punched bed; then 1 s of heating at Δt = 1 ms with backward Euler and
    # the Hertz law, frozen (heat alone over the network of the averaged forces) and coupled
    # (NSCD steps go on, the network rebuilt from each step's forces).
    common = ["heat.duration=1.0", "heat.dt=1e-3", "heat.conductance=hertz"]
    frozen = run(heated(*common, "heat.freeze=true"))
    coupled = run(heated(*common, "heat.freeze=false"))
    assert [p.name for p in frozen.phases][-1] == "heating (frozen)"
    assert [p.name for p in coupled.phases][-1] == "heating"
    span = frozen.case.punch.temperature - frozen.case.particles.temperature
    theta_frozen = (frozen.scene.bodies.temperature - frozen.case.particles.temperature) / span
    theta_coupled = (coupled.scene.bodies.temperature - coupled.case.particles.temperature) / span
    assert theta_frozen.max() > 1e-3  # the heat did enter, or the comparison proves nothing
    # The bound: max |Δθ| ≤ 1e-3 on a packing already at rest.
    assert np.max(np.abs(theta_frozen - theta_coupled)) <= 1e-3


@pytest.mark.parametrize("integrator", ["explicit", "backward_euler", "crank_nicolson"])
def test_ledger_closes_and_temperatures_stay_in_bounds_over_a_run(integrator, tmp_path):
    case = heated(f"heat.integrator={integrator}", "heat.duration=20", "heat.dt=0.5",
                  "heat.conductance=hertz+gas_gap")  # fmt: skip
    run_dir = RunDirectory(tmp_path / "run", case)
    simulation = run(case, run_dir)
    run_dir.close()
    ledger = simulation.heat.stepper.ledger
    # Each term from its own fluxes: the residual is round-off (1e-10 of the largest term).
    assert ledger.reservoirs["punch"] > 0 and ledger.air < 0
    assert abs(ledger.residual) < 1e-10 * ledger.scale
    # Discrete maximum principle: nothing beyond the range of the initial, imposed and air
    # temperatures (explicit within its sub-stepped limit, backward Euler at any step;
    # Crank–Nicolson is not guaranteed, but this step is within its range here).
    t = simulation.scene.bodies.temperature
    assert t.min() >= case.particles.temperature - 1e-9 and t.max() <= case.punch.temperature + 1e-9
    with open(run_dir.path / "heat.csv", newline="") as file:
        rows = list(csv.DictReader(file))
    # A row at the start of heating and every heat.output_interval (5 s) over 20 s.
    assert len(rows) == 1 + 4
    assert float(rows[-1]["reservoir_punch"]) == pytest.approx(
        ledger.reservoirs["punch"], rel=1e-12
    )
    assert {"T_axis_1d", "T_axis_10d", "T_beside", "punch_heat_flow"} <= set(rows[0])


def test_a_non_finite_temperature_stops_the_run_with_the_last_good_state(tmp_path, monkeypatch):
    case = heated("heat.duration=5", "heat.dt=0.5")
    run_dir = RunDirectory(tmp_path / "run", case)
    simulation = Simulation(case, build_scene(case), run_dir)
    original = simulation.heat.advance
    calls = {"n": 0}

    def failing(dt, normal_force=None):
        calls["n"] += 1
        if calls["n"] == 3:
            simulation.scene.bodies.temperature[4] = np.nan
            raise FloatingPointError("the temperature of particle 4 is not finite")
        original(dt, normal_force)

    monkeypatch.setattr(simulation.heat, "advance", failing)
    simulation.heat.place_probes()
    with pytest.raises(RunError, match="particle 4 is not finite"):
        simulation.heat_frozen(5.0)
    run_dir.close()
    assert (run_dir.path / "state" / "last_good.h5").exists()
    assert np.isfinite(simulation.scene.bodies.temperature).all()


def test_a_purely_mechanical_run_does_no_thermal_work():
    simulation = run(heated("heat.enabled=false", "run.duration=0"))
    assert simulation.heat is None
    assert np.all(simulation.scene.bodies.temperature == simulation.case.particles.temperature)


def test_radiation_on_closes_the_ledger_and_adds_heat():
    # Radiation at 1000 °C adds a term of its own to the ledger (DESIGN.md: an optional model).
    common = ["heat.duration=10", "heat.dt=0.5", "heat.radiation_interval=4"]
    off = run(heated(*common))
    on = run(heated(*common, "heat.radiation=true"))
    ledger = on.heat.stepper.ledger
    assert ledger.radiated > 0  # the hot punch radiates into the bed
    assert abs(ledger.residual) < 1e-10 * ledger.scale
    assert ledger.stored > off.heat.stepper.ledger.stored


@pytest.mark.parametrize("integrator", ["backward_euler", "crank_nicolson"])
def test_steps_with_the_mechanics_are_explicit_within_the_positivity_limit(integrator):
    # With the mechanics running the network is new at every step: within half the explicit
    # limit the step is explicit (no factorisation), beyond it the case's own integrator;
    # a frozen network (no forces given) always keeps the case's integrator.
    from dem.heating import HeatModel

    case = load_case(FLAGSHIP, [f"heat.integrator={integrator}"])
    scene = build_scene(case)
    heat = HeatModel(case, scene)
    forces = np.full(scene.candidates.count, 1.0)
    heat.build_network(forces)
    limit = heat.network.explicit_limit()
    assert heat._coupled_integrator(0.4 * limit, forces) == "explicit"
    assert heat._coupled_integrator(0.6 * limit, forces) is None
    assert heat._coupled_integrator(0.4 * limit, None) is None
    # The step it takes is the explicit scheme's: the same temperatures as that step alone.
    before = scene.bodies.temperature.copy()
    scene.bodies.temperature[:] = np.linspace(290.0, 1200.0, scene.bodies.count)
    start = scene.bodies.temperature.copy()
    heat.advance(1e-3, forces)
    coupled = scene.bodies.temperature.copy()
    scene.bodies.temperature[:] = start
    heat.stepper.step(heat.build_network(forces), 1e-3, "explicit")
    np.testing.assert_array_equal(coupled, scene.bodies.temperature)
    scene.bodies.temperature[:] = before
