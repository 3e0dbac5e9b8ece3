"""What a laboratory case needs of the heat model (issue 15): convection off, a gas of its
own, probes anywhere, held particles, a delayed wall step."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from cases import CASES_DIR, load_case
from dem.air import air_properties
from dem.build import build_scene
from dem.errors import InputError
from dem.heating import HeatModel
from dem.io.state import read_state
from dem.run import Simulation
from dem.rundir import RunDirectory

CHAIN = CASES_DIR / "chain.toml"
R = 2.0e-3  # the chain case's radius [m]


def chain(*overrides: str, count: int = 5):
    """The bundled chain case with ``count`` touching spheres (its box stretched to fit)."""
    positions = [[R + 2 * R * k, 0.005] for k in range(count)]
    base = [f"particles.positions={positions}", f"box.size=[{2 * R * count}, 0.01]"]
    return load_case(CHAIN, [*base, *overrides])


def frozen_model(case):
    scene = build_scene(case)
    model = HeatModel(case, scene)
    model.freeze(np.zeros(scene.candidates.count))
    return scene, model


# ---------------------------------------------------------------------- convection
def test_convection_none_puts_no_air_term_in_the_ledger():
    case = chain("heat.convection=none", "air.temperature_celsius=500", "heat.duration=2000")
    simulation = Simulation(case, build_scene(case))
    simulation.run()
    heat = simulation.heat
    assert np.all(heat.network.air_conductance == 0.0)
    # Air at 500 °C would heat the bed through any air term; there is none, exactly.
    assert heat.stepper.ledger.air == 0.0
    assert all(row["air"] == 0.0 for row in simulation.heat_outputs)
    assert heat.stepper.ledger.reservoirs["left"] > 0  # the hot wall did heat the chain
    assert "convection none" in heat.describe() and not heat.warnings


def test_convection_beside_gas_gap_conduction_is_warned_of():
    messages = []
    case = chain("heat.conductance=gas_gap", "heat.convection=ozisik")
    model = HeatModel(
        case, build_scene(case), lambda message, *args: messages.append(message % args)
    )
    assert len(model.warnings) == 1 and "counted twice" in model.warnings[0]
    assert any("counted twice" in m for m in messages) and "WARNING" in model.describe()
    quiet = HeatModel(chain("heat.conductance=gas_gap", "heat.convection=none"), build_scene(case))
    assert not quiet.warnings and "WARNING" not in quiet.describe()


# ---------------------------------------------------------------------- gas
def test_air_conductivity_scales_the_gas_law_by_its_ratio_and_leaves_convection():
    common = ["heat.conductance=gas_gap", "heat.convection=ozisik", "box.adiabatic=[]"]
    table = air_properties(chain().air.temperature).conductivity
    _, default = frozen_model(chain(*common))
    _, measured = frozen_model(chain(*common, f"air.conductivity={3.5 * table!r}"))
    h0, h1 = default.network.conductance, measured.network.conductance
    assert np.count_nonzero(h0) >= 4 + 2  # the chain's pairs and its two wall contacts
    # The gas-gap law is linear in λ_g: one multiplication, so a few ulps.
    np.testing.assert_allclose(h1[h0 > 0] / h0[h0 > 0], 3.5, rtol=1e-13)
    assert np.all(h1[h0 == 0] == 0)
    # The convection reservoir is still air at air.temperature: the same G_i bit for bit.
    np.testing.assert_array_equal(measured.air_conductance, default.air_conductance)


# ---------------------------------------------------------------------- probes
def test_a_region_probe_is_the_mean_of_its_particles_in_the_state_files(tmp_path):
    probes = (
        '[{name = "middle", low = [0.003, 0.0], high = [0.015, 0.01]},'
        ' {name = "third", point = [0.0101, 0.0049]}]'
    )
    case = chain(f"heat.probes={probes}", "heat.duration=3000", "output.vtu=false")
    run_dir = RunDirectory(tmp_path / "run", case)
    simulation = Simulation(case, build_scene(case), run_dir)
    simulation.run()
    run_dir.close()
    assert simulation.heat.regions["middle"].tolist() == [1, 2, 3]  # centres 6, 10, 14 mm
    assert simulation.heat.probes["third"] == 2
    with open(run_dir.path / "heat.csv", newline="") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 1 + 3  # heat.output_interval = 1000 s over 3000 s
    for k, row in enumerate(rows):
        temperature = read_state(run_dir.path / "state" / f"heat_{k:04d}.h5").bodies.temperature
        # heat.csv writes floats with repr: the mean of the state's temperatures, exactly.
        assert float(row["T_middle"]) == pytest.approx(temperature[1:4].mean(), rel=1e-15)
        assert float(row["T_third"]) == temperature[2]
    assert float(rows[-1]["T_middle"]) > float(rows[0]["T_middle"])  # it did heat


def test_a_probe_of_the_wrong_dimension_is_an_input_error():
    case = chain('heat.probes=[{name = "p", point = [0.0, 0.0, 0.0]}]')
    with pytest.raises(InputError, match=r"heat.probes\[0\].point"):
        HeatModel(case, build_scene(case))
    with pytest.raises(InputError, match="heat.probes"):
        chain('heat.probes=[{name = "p", centre = [0.0, 0.0]}]')


# ---------------------------------------------------------------------- held particles
def modal_chain(count: int, hot: float, cold: float, initial: float, h: float, c: float, t):
    """Exact temperatures of the free interior of a chain of ``count`` spheres whose two
    ends are held at ``hot`` and ``cold`` [K], every pair of conductance ``h`` [W/K], every
    sphere of capacity ``c`` [J/K], all free ones at ``initial`` at t = 0: the steady linear
    profile plus the sine modes of the Dirichlet path Laplacian, decaying at
    λ_k = (2h/c)(1 − cos(kπ/(count−1)))."""
    n = count - 1
    index = np.arange(1, n)
    steady = hot + (cold - hot) * index / n
    result = steady.copy()
    for k in range(1, n):
        shape = np.sin(k * np.pi * index / n)
        amplitude = 2.0 / n * np.sum((initial - steady) * shape)
        rate = 2.0 * h / c * (1.0 - np.cos(k * np.pi / n))
        result = result + amplitude * np.exp(-rate * t) * shape
    return result


def test_a_chain_held_at_both_ends_matches_the_exact_modal_solution():
    hot, cold = 1000.0, 20.0
    case = chain(
        "heat.held_particles=[0, 9]", f"heat.held_temperatures_celsius=[{hot}, {cold}]",
        "heat.convection=none", "heat.wall_conductance=0.0", "heat.integrator=crank_nicolson",
        count=10,
    )  # fmt: skip
    scene, model = frozen_model(case)
    t = scene.bodies.temperature
    assert t[0] == hot + 273.15 and t[9] == cold + 273.15  # set from the start
    h = case.heat.constant_conductance
    c = float(scene.bodies.heat_capacity[0])
    dt, steps = 0.1, 2000  # 200 s: about 1.6 time constants of the slowest mode (c/h ≈ 15 s)
    worst = 0.0
    for k in range(1, steps + 1):
        model.advance(dt)
        if k % 200 == 0:
            exact = modal_chain(10, hot + 273.15, cold + 273.15, 293.15, h, c, k * dt)
            worst = max(worst, float(np.max(np.abs(t[1:9] - exact))))
    # Crank–Nicolson's phase error on the fastest mode (λΔt ≈ 0.026) is below 1e-4 of the
    # 980 K span (z²/12e of its amplitude), and two backward-Euler start-up steps add less.
    assert worst < 1e-4 * (hot - cold)
    assert t[0] == hot + 273.15 and t[9] == cold + 273.15  # held, bit for bit
    ledger = model.stepper.ledger
    # Every joule came from the held spheres (no wall conducts, no air): their heat,
    # summed from the contact fluxes, is what the free spheres store.
    assert ledger.reservoirs["held"] == pytest.approx(ledger.stored, rel=1e-10)
    assert ledger.stored > 0 and abs(ledger.residual) < 1e-10 * ledger.scale
    assert all(value == 0.0 for name, value in ledger.reservoirs.items() if name != "held")


def test_held_particles_are_checked():
    case = chain("heat.held_particles=[7]")
    with pytest.raises(InputError, match="heat.held_particles"):
        HeatModel(case, build_scene(case))
    with pytest.raises(InputError, match="heat.held_temperatures_celsius"):
        case = chain("heat.held_particles=[0, 1, 2]", "heat.held_temperatures_celsius=[1, 2]")
        HeatModel(case, build_scene(case))


# ---------------------------------------------------------------------- the hot wall's step
def test_the_hot_walls_step_at_hot_from():
    case = chain("box.hot_from=2000", "heat.duration=4000", "heat.output_interval=1000")
    simulation = Simulation(case, build_scene(case))
    simulation.run()
    rows = simulation.heat_outputs
    cold = case.box.temperature
    walls, _ = simulation.heat.stepper.reservoir_temperatures(1999.0)
    assert walls[0] == cold
    walls, _ = simulation.heat.stepper.reservoir_temperatures(2000.0)
    assert walls[0] == case.box.hot_temperature
    # Nothing enters before the step (the whole chain at the cold walls' temperature) …
    assert [row["reservoir_left"] for row in rows[:2]] == [0.0, 0.0]
    np.testing.assert_allclose(rows[1]["temperature"], cold, rtol=1e-14)  # the solve's round-off
    # … and it does from the backward-Euler step ending at 2000 s (its end's reservoirs).
    assert 0 < rows[2]["reservoir_left"] < rows[-1]["reservoir_left"]
    assert rows[-1]["temperature"][0] > cold


def test_state_every_writes_every_nth_heat_output_and_every_row(tmp_path):
    case = chain("heat.duration=4000", "output.state_every=2")
    run_dir = RunDirectory(tmp_path / "run", case)
    Simulation(case, build_scene(case), run_dir).run()
    run_dir.close()
    with open(run_dir.path / "heat.csv", newline="") as file:
        assert len(list(csv.DictReader(file))) == 5  # 0, 1000, …, 4000 s
    names = sorted(path.name for path in (run_dir.path / "state").glob("heat_*.h5"))
    assert names == ["heat_0000.h5", "heat_0002.h5", "heat_0004.h5"]


# ---------------------------------------------------------------------- the erfc fit
def test_the_semi_infinite_fit_recovers_a_known_diffusivity_and_offset():
    from scipy.special import erfc

    from dem.conductance import fit_semi_infinite

    alpha, offset = 2.0e-6, 3.0e-3  # m²/s, m
    depth = np.array([0.01, 0.03, 0.06])
    time = np.linspace(0.0, 3600.0, 361)
    with np.errstate(divide="ignore"):
        theta = erfc((depth + offset) / (2.0 * np.sqrt(alpha * time[:, None])))
    fit = fit_semi_infinite(depth, time, np.nan_to_num(theta))
    # Exact data: the optimiser's own tolerance (1e-12 steps) leaves ~1e-8 of a relative error.
    assert fit.diffusivity == pytest.approx(alpha, rel=1e-6)
    assert fit.offset == pytest.approx(offset, rel=1e-5)
    assert fit.rms < 1e-8


def test_a_long_chain_held_at_one_end_diffuses_with_alpha_h_d2_over_c():
    # Sphere 0 held 30 K above 59 others: a discrete semi-infinite rod of diffusivity
    # α = H d²/C (d the spacing); probes 5, 10 and 15 spheres down.
    count = 60
    case = chain(
        "heat.held_particles=[0]", "heat.held_temperatures_celsius=[50.0]",
        "heat.convection=none", "heat.wall_conductance=0.0", "box.hot_walls=[]",
        "heat.integrator=crank_nicolson", count=count,
    )  # fmt: skip
    from dem.conductance import fit_semi_infinite

    scene, model = frozen_model(case)
    t = scene.bodies.temperature
    probes = np.array([5, 10, 15])
    dt, times, history = 1.0, [], []
    for k in range(1, 3001):
        model.advance(dt)
        if k % 50 == 0:
            times.append(k * dt)
            history.append((t[probes] - 293.15) / 30.0)
    assert t[-1] - 293.15 < 1e-6  # the front never reached the far end: semi-infinite
    d = 2.0 * R
    fit = fit_semi_infinite(probes * d, np.array(times), np.array(history), fit_offset=False)
    c = float(scene.bodies.heat_capacity[1])
    expected = case.heat.constant_conductance * d**2 / c
    # The lattice's discreteness: at 5–15 spacings the discrete solution differs from erfc
    # by O((d/x)²) ≈ 1 %, measured 0.27 %; 3 % bounds it.
    assert fit.diffusivity == pytest.approx(expected, rel=0.03)


def test_a_held_region_holds_its_particles_from_the_start_of_heating():
    case = chain(
        "heat.held_region=[[0.0, 0.0], [0.005, 0.01]]", "heat.held_region_temperature_celsius=300",
        "heat.convection=none", "heat.wall_conductance=0.0", "heat.duration=3000",
    )  # fmt: skip
    simulation = Simulation(case, build_scene(case))
    simulation.run()
    t = simulation.scene.bodies.temperature
    assert t[0] == 300.0 + 273.15 and t[1] > t[2] > 293.15  # sphere 0 (x = 2 mm) is held
    ledger = simulation.heat.stepper.ledger
    # The jump to 300 °C is imposed, not heat: the stored heat is what the held sphere gave.
    assert (
        ledger.reservoirs["held"] == pytest.approx(ledger.stored, rel=1e-10) and ledger.stored > 0
    )
    rows = simulation.heat_outputs
    assert rows[0]["reservoir_held"] == 0.0 and rows[-1]["reservoir_held"] > 0
