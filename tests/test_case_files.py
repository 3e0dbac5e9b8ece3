"""The bundled cases: each loads, builds and runs in its smoke size, and checks its headline
number against the analytic answer (DESIGN.md, verification ladder). The lattice cases'
convergence is in tests/test_lattice_convergence.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cases import case_path, list_cases, load_case
from coupling.cli import main
from dem.build import build_scene
from dem.contacts import SPHERE_SPHERE, SPHERE_WALL
from dem.simulation import Simulation

G = 9.81
#: Cases whose smoke run takes more than a few seconds (the punch pressed into the
#: committed bed of 1000 particles, or a 3D deposition): run with -m slow. punch_2d's
#: smoke comparison runs by default in tests/test_compare.py.
# punch_2d_conductive's and packed_bed_3d's smoke runs are tests/test_conductive_case.py's
# and tests/test_lab_bed.py's (their ledgers checked there): slow here, not run twice.
LONG = {"punch_2d", "punch_3d", "punch_2d_conductive", "packed_bed_3d"}


def smoke_case(name: str, *overrides: str):
    path = case_path(name)
    return load_case(path, [*load_case(path).case.smoke, *overrides])


_RUNS: dict[tuple[str, ...], Simulation] = {}


def run_case(name: str, *overrides: str) -> Simulation:
    """The case run in its smoke size (once per module: the analytic checks and the
    every-case test share the runs)."""
    key = (name, *overrides)
    if key not in _RUNS:
        case = smoke_case(name, *overrides)
        simulation = Simulation(case, build_scene(case))
        simulation.run()
        _RUNS[key] = simulation
    return _RUNS[key]


def mechanics(name: str, *overrides: str) -> Simulation:
    """The case run: a listed start without a punch moves for ``run.duration`` (the
    "mechanics" phase of Simulation.run)."""
    case = smoke_case(name, *overrides)
    simulation = Simulation(case, build_scene(case))
    simulation.run()
    assert [phase.name for phase in simulation.phases][:1] == ["mechanics"]
    return simulation


def sphere_capacity(radius: float) -> float:
    """m c_p of a steel sphere [J/K] (the cases' steel: 7800 kg/m³, 460 J/(kg·K))."""
    return 4.0 / 3.0 * math.pi * radius**3 * 7800.0 * 460.0


# ------------------------------------------------------------------ every case
NAMES = [path.stem for path in list_cases()]


@pytest.mark.parametrize(
    "name",
    [pytest.param(n, marks=pytest.mark.slow) if n in LONG else n for n in NAMES],
)
def test_every_bundled_case_loads_builds_and_runs_in_its_smoke_size(name):
    simulation = run_case(name)
    case = simulation.case
    assert case.case.name == name
    if case.heat.enabled and case.heat.duration > 0:
        ledger = simulation.heat.stepper.ledger
        # The ledger closes to round-off (dem.thermal: each term from its own fluxes).
        assert abs(ledger.residual) <= 1e-9 * max(ledger.scale, 1e-30)
        assert np.isfinite(simulation.scene.bodies.temperature).all()


def test_the_gallery_holds_the_cases_of_the_issue():
    expected = {
        "punch_2d", "punch_3d", "punch_2d_radiation", "lattice_2d", "lattice_3d",
        "two_spheres", "chain", "lumped_cooling", "inclined_plane", "column",
        "punch_2d_conductive", "packed_bed_3d",
    }  # fmt: skip
    assert expected <= set(NAMES)


def test_demfem_run_smoke_writes_a_run_directory(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "two_spheres", "--smoke", "--out", str(out)]) == 0
    assert (out / "heat.csv").exists() and (out / "case.toml").exists()


# ------------------------------------------------------------------ analytic checks
def test_two_spheres_relax_with_the_time_constant_of_h_and_the_capacities():
    simulation = run_case("two_spheres")
    case = simulation.case
    c1, c2 = sphere_capacity(2.0e-3), sphere_capacity(1.5e-3)
    h = case.heat.constant_conductance
    tau = 1.0 / (h * (1.0 / c1 + 1.0 / c2))
    start = np.array(case.particles.temperatures)
    mean = (c1 * start[0] + c2 * start[1]) / (c1 + c2)
    for row in simulation.heat_outputs:
        t1, t2 = row["temperature"]
        expected = (start[0] - start[1]) * math.exp(-row["time"] / tau)
        # Crank–Nicolson at Δt = τ/71 after two backward-Euler start-up steps: the start-up's
        # (λΔt)²/2 = 1e-4 each, CN's (t/τ)(λΔt)²/12 < 1e-4; 5e-4 of the initial difference.
        assert t1 - t2 == pytest.approx(expected, abs=5e-4 * (start[0] - start[1]))
        # Heat moves between the two only: Σ C T is kept to round-off.
        assert c1 * t1 + c2 * t2 == pytest.approx((c1 + c2) * mean, rel=1e-12)


def test_chain_reaches_the_linear_steady_state_with_jumps_at_the_walls():
    simulation = run_case("chain")
    case = simulation.case
    h, h_wall = case.heat.constant_conductance, case.heat.wall_conductance
    hot, cold = case.box.hot_temperature, case.box.temperature
    n = case.particles.count
    flow = (hot - cold) / (2.0 / h_wall + (n - 1) / h)
    expected = hot - flow * (1.0 / h_wall + np.arange(n) / h)
    order = np.argsort(simulation.scene.bodies.position[:, 0])
    # Backward Euler's fixed point is the steady state exactly; the slowest mode (τ = 737 s,
    # the smallest eigenvalue of C⁻¹A for this chain) has decayed by (1 + Δt/τ)^−480 ≈ 2e-14.
    np.testing.assert_allclose(simulation.scene.bodies.temperature[order], expected, atol=1e-6)


def test_lumped_cooling_decays_exponentially_with_h_of_the_correlation():
    simulation = run_case("lumped_cooling")
    case = simulation.case
    radius = case.particles.radius_max
    # Still air: Nu = 2, h = Nu λ_air / D with λ_air(20 °C) = 25.7 mW/(m·K) (Incropera,
    # Table A.4, interpolated between 250 K and 300 K).
    h = 2.0 * 0.0257 / (2.0 * radius)
    tau = sphere_capacity(radius) / (h * 4.0 * math.pi * radius**2)
    times = np.array([row["time"] for row in simulation.heat_outputs])
    excess = np.array([row["temperature"][0] for row in simulation.heat_outputs])
    excess -= case.air.temperature
    slope, intercept = np.polyfit(times, np.log(excess), 1)
    # Exponential: log-linear to the scheme's error — the two backward-Euler start-up steps'
    # (Δt/τ)²/2 each, 3e-5 in all (2.0e-5 measured); Crank–Nicolson's far below.
    assert np.abs(np.log(excess) - (intercept + slope * times)).max() < 5e-5
    # The rate against the textbook h: 2 % covers the table's interpolation and the air
    # property fit of dem.air.
    assert -1.0 / slope == pytest.approx(tau, rel=2e-2)


def test_inclined_plane_slides_at_the_coulomb_rate_above_tan_alpha_equal_mu():
    simulation = mechanics("inclined_plane")
    case = simulation.case
    alpha = math.radians(case.mechanics.incline_degrees)
    mu = case.contact_laws.friction
    assert math.tan(alpha) > mu and not case.particles.rotation
    bodies = simulation.scene.bodies
    # Constant acceleration: the discrete velocity is exact up to the solver's 1e-10.
    assert bodies.velocity[0, 0] / simulation.scene.time == pytest.approx(
        G * (math.sin(alpha) - mu * math.cos(alpha)), rel=1e-8
    )
    assert abs(bodies.velocity[0, 1]) <= 1e-9 * abs(bodies.velocity[0, 0])  # on the plane
    assert abs(bodies.spin[0, 0]) < 1e-20  # locked: the friction's torque turns it by ~1e-28


def test_inclined_plane_sticks_below_tan_alpha_equal_mu():
    simulation = mechanics("inclined_plane", "mechanics.incline_degrees=16.0")
    assert math.tan(math.radians(16.0)) < simulation.case.contact_laws.friction
    # Friction holds it: no velocity beyond the solver's tolerance (1e-10 of g·Δt).
    assert np.abs(simulation.scene.bodies.velocity).max() < 1e-10 * G * 1e-3


def test_inclined_plane_rolls_without_slipping_when_free_to_turn():
    simulation = mechanics(
        "inclined_plane", "particles.rotation=true", "mechanics.incline_degrees=20.0"
    )
    alpha = math.radians(20.0)
    assert math.tan(alpha) < 3.5 * simulation.case.contact_laws.friction
    bodies = simulation.scene.bodies
    # A free sphere does not stick (that needs its rotation locked): it rolls,
    # a = 5/7 g sin α, with v = ω R (solver tolerance 1e-10).
    assert bodies.velocity[0, 0] / simulation.scene.time == pytest.approx(
        5.0 / 7.0 * G * math.sin(alpha), rel=1e-8
    )
    assert abs(bodies.spin[0, 0]) * bodies.radius[0] == pytest.approx(
        bodies.velocity[0, 0], rel=1e-8
    )


def test_column_contacts_carry_the_weight_above():
    simulation = mechanics("column")
    scene = simulation.scene
    weight = scene.bodies.mass * G
    order = np.argsort(scene.bodies.position[:, 1])
    table = scene.candidates
    force = table.impulse[:, 0] / simulation.case.mechanics.dt
    for below, above in zip(order[:-1], order[1:], strict=True):
        rows = np.flatnonzero(
            (table.kind == SPHERE_SPHERE)
            & (np.minimum(table.candidate, table.antagonist) == min(below, above))
            & (np.maximum(table.candidate, table.antagonist) == max(below, above))
        )
        assert rows.size == 1
        higher = scene.bodies.position[:, 1] > scene.bodies.position[below, 1]
        # At rest the contact carries every sphere above it (solver tolerance 1e-10).
        assert force[rows[0]] == pytest.approx(weight[higher].sum(), rel=1e-8)
    floor = (table.kind == SPHERE_WALL) & (force > 0)
    assert force[floor].sum() == pytest.approx(weight.sum(), rel=1e-8)


def test_radiation_variant_heats_the_bed_by_radiation_alone_when_the_punch_only_touches():
    simulation = run_case("punch_2d_radiation")
    ledger = simulation.heat.stepper.ledger
    # The smoke punch touches the bed unloaded: the Hertz law conducts nothing (an
    # unloaded contact), so every joule from the punch came by radiation.
    assert ledger.reservoirs["punch"] == 0.0
    assert ledger.radiated > 0.0 and ledger.stored > 0.0
