"""Transient verification of the FEM heat model: time order, Robin slab, energy ledger."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.optimize import brentq
from skfem import MeshTri

from fem_reference.boundary import Adiabatic, ImposedFlux, ImposedTemperature, Robin
from fem_reference.heat import HeatProblem
from fem_reference.solvers import SolverOptions
from fem_reference.transient import TransientSolver


def strip(length: float, width: float, nx: int, ny: int):
    return MeshTri.init_tensor(
        np.linspace(0.0, length, nx + 1), np.linspace(0.0, width, ny + 1)
    ).with_defaults()


# ---------------------------------------------------------------- order in Δt
def modal_solution(problem, initial, time):
    """T(t) = Σ_k e^{−μ_k t} (φ_kᵀ M T₀) φ_k of the semi-discrete system (dense, exact)."""
    free = problem.free_dofs
    stiffness = problem.stiffness[free][:, free].toarray()
    mass = problem.mass[free][:, free].toarray()
    rates, modes = sla.eigh(stiffness, mass)  # M-orthonormal modes
    return modes @ (np.exp(-rates * time) * (modes.T @ mass @ initial[free])), mass


@pytest.mark.parametrize(("theta", "expected"), [(1.0, 1.0), (0.5, 2.0)])
@pytest.mark.parametrize("order", [1, 2])
def test_time_order_against_the_discrete_modal_solution(theta, expected, order):
    # Anisotropic K, zero temperature on two sides: the discrete solution is the sum of
    # decaying modes, so the error at t_end is the θ-scheme's alone.
    problem = HeatProblem(
        strip(1.0, 1.0, 8, 8),
        np.array([[2.0, 0.5], [0.5, 1.0]]),
        capacity=1.5,
        boundary_conditions={"left": ImposedTemperature(0.0), "right": ImposedTemperature(0.0)},
        order=order,
    )

    def initial(x):
        return np.sin(np.pi * x[0]) * (1.0 + x[1])

    t_end = 0.1  # about two decay times of the slowest mode (μ₁ ≈ 20/1.5 s⁻¹)
    exact, mass = modal_solution(problem, initial(problem.basis.doflocs), t_end)
    errors = []
    for steps in (10, 20, 40, 80):
        solver = TransientSolver(problem, t_end / steps, theta=theta, initial=initial)
        solver.run(steps)
        difference = solver.temperature[problem.free_dofs] - exact
        errors.append(np.sqrt(difference @ mass @ difference))
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    # The pairwise rates reach the scheme's order to within 0.05 by Δt = t_end/40 (the
    # largest μΔt of the smooth data's dominant modes falls below 1 there); a wrong θ-weight
    # of the load or of the explicit part gives order 1 for Crank–Nicolson.
    assert rates[-1] == pytest.approx(expected, abs=0.05)


# ---------------------------------------------------------------- Robin slab
def test_steady_robin_matches_the_linear_1d_solution():
    # T(0) = T₀, −K T'(L) = H (T(L) − T_r): T = T₀ + (T_r − T₀)·H x/(K + H L), linear, which
    # P1 represents exactly: the discrete solution is exact up to round-off.
    conductivity, conductance, length, width = 2.0, 5.0, 1.0, 0.2
    cold, hot = 10.0, 280.0
    problem = HeatProblem(
        strip(length, width, 10, 2),
        conductivity,
        boundary_conditions={
            "left": ImposedTemperature(hot),
            "right": Robin(conductance, cold),
            "top": Adiabatic(),
        },
    )
    steady = problem.solve_steady()
    x = problem.basis.doflocs[0]
    exact = hot + (cold - hot) * conductance * x / (conductivity + conductance * length)
    np.testing.assert_allclose(steady.temperature, exact, rtol=0, atol=1e-10 * hot)
    end = hot + (cold - hot) * conductance * length / (conductivity + conductance * length)
    flow = conductance * (cold - end) * width
    # The Robin part's heat flow (boundary integral) and the reaction on the imposed part
    # (discrete residual) are the analytic K·ΔT/(L + K/H) per unit width, opposite signs.
    assert steady.heat_flows["right"] == pytest.approx(flow, rel=1e-10)
    assert steady.heat_flows["left"] == pytest.approx(-flow, rel=1e-10)
    assert steady.heat_flows["top"] == 0.0


def slab_series(x, time, length, diffusivity, biot, terms=60):
    """(T − T_r)/(T_i − T_r) of a slab, adiabatic at 0, Robin at L (Carslaw & Jaeger §3.11):
    Σ C_n cos(β_n x) e^{−β_n² α t}, β_n L tan(β_n L) = Bi, C_n = 4 sin β_nL/(2β_nL + sin 2β_nL)."""
    total = np.zeros_like(x)
    for n in range(terms):
        root = brentq(
            lambda b: b * np.tan(b) - biot, n * np.pi + 1e-12, n * np.pi + np.pi / 2 - 1e-12
        )
        beta = root / length
        weight = 4 * np.sin(root) / (2 * root + np.sin(2 * root))
        total += weight * np.cos(beta * x) * np.exp(-(beta**2) * diffusivity * time)
    return total


def test_transient_robin_slab_against_the_series_solution():
    conductivity, capacity, conductance, length = 2.0, 3.0, 5.0, 1.0
    initial, reservoir = 400.0, 300.0
    problem = HeatProblem(
        strip(length, 0.1, 40, 1),
        conductivity,
        capacity=capacity,
        boundary_conditions={"right": Robin(conductance, reservoir)},
        order=2,
    )
    diffusivity = conductivity / capacity
    t_end = 0.2 * length**2 / diffusivity  # Fourier number 0.2: 60 terms converge to 1e-12
    solver = TransientSolver(problem, t_end / 200, theta=0.5, initial=initial, startup_steps=2)
    solver.run(200)
    x = problem.basis.doflocs[0]
    exact = reservoir + (initial - reservoir) * slab_series(x, t_end, length, diffusivity, 2.5)
    # P2 with h = L/40 and Crank–Nicolson at Fo/200: both errors ~1e-5 of the 100 K span
    # (the start-up's first-order steps cost ~Δt²·2: still below); 1e-4 leaves a margin.
    assert np.max(np.abs(solver.temperature - exact)) < 1e-4 * (initial - reservoir)
    # The heat the Robin part took is the drop of the stored heat (no other term): round-off.
    ledger = solver.ledger
    assert ledger.terms["right"] == pytest.approx(ledger.stored, rel=1e-10)


# ---------------------------------------------------------------- energy ledger
def ledger_problem(order: int) -> HeatProblem:
    """Every kind of term at once: a time-dependent imposed temperature, Robin with a
    drifting reservoir, a time-dependent flux, an adiabatic part, convection with air,
    a source, and fields varying in space."""

    def conductivity(x):
        one = np.ones_like(x[0])
        return np.array([[1.0 + x[0], 0.3 * one], [0.3 * one, 2.0 + x[1]]])

    return HeatProblem(
        strip(2.0, 1.0, 20, 10),
        conductivity,
        capacity=lambda x: 1.0 + x[0] * x[1],
        convection=0.5,
        air_temperature=300.0,
        source=lambda x: 100.0 * x[0],
        boundary_conditions={
            "left": ImposedTemperature(lambda x, t: 300.0 + 100.0 * np.sin(t)),
            "right": Robin(5.0, lambda x, t: 350.0 + t),
            "top": ImposedFlux(lambda x, t: 20.0 * np.cos(t)),
            "bottom": Adiabatic(),
        },
        order=order,
    )


@pytest.mark.parametrize("theta", [1.0, 0.5])
@pytest.mark.parametrize("order", [1, 2])
def test_energy_ledger_closes_to_round_off_with_the_direct_solver(theta, order):
    problem = ledger_problem(order)
    solver = TransientSolver(problem, 0.01, theta=theta, initial=300.0,
                             solver=SolverOptions(method="direct"))  # fmt: skip
    solver.run(100)
    ledger = solver.ledger
    # Round-off: the bound is Σ Δt·√n·ε·‖S‖∞·‖T‖ (a backward-stable solve's residual);
    # development runs close 10–20 times inside it, at ~1e-12 of the ledger's scale.
    assert abs(ledger.residual) <= ledger.bound
    assert abs(ledger.residual) <= 1e-10 * ledger.scale
    # heat_in, heat_out and terms are sums of the same step contributions: round-off.
    assert ledger.heat_in - ledger.heat_out == pytest.approx(sum(ledger.terms.values()), rel=1e-12)
    # Each term from its own flux: the imposed flux and the source are known in closed form.
    # ∫ q over the top (length 2) with the θ-rule over the steps, and ∫ s = 100·∫x = 200,
    # to round-off.
    times = np.arange(101) * 0.01
    flux = 20.0 * np.cos(times)
    expected_flux = 2.0 * 0.01 * np.sum(theta * flux[1:] + (1 - theta) * flux[:-1])
    assert ledger.terms["top"] == pytest.approx(expected_flux, rel=1e-12)
    assert ledger.terms["source"] == pytest.approx(200.0 * 1.0, rel=1e-12)
    assert ledger.terms["bottom"] == 0.0


@pytest.mark.parametrize("tolerance", [1e-6, 1e-10])
def test_energy_ledger_closes_within_the_cg_bound(tolerance):
    problem = ledger_problem(2)
    solver = TransientSolver(problem, 0.01, theta=0.5, initial=300.0,
                             solver=SolverOptions(method="cg", tolerance=tolerance))  # fmt: skip
    solver.run(100)
    ledger = solver.ledger
    # CG stops at ‖r‖ ≤ tol·‖b‖, so |residual| ≤ Σ Δt·√n·tol·‖b‖ = bound (transient.py).
    assert abs(ledger.residual) <= ledger.bound
    # The bound is a real one: it scales with the tolerance, and the run agrees with the
    # direct solution to the same relative size.
    assert ledger.bound <= 1e3 * tolerance * ledger.scale
    reference = TransientSolver(problem, 0.01, theta=0.5, initial=300.0,
                                solver=SolverOptions(method="direct"))  # fmt: skip
    reference.run(100)
    # CG's error in T is at most κ(S)·tol·‖T‖ a step (κ ≈ 10² for M/Δt + A here), damped, not
    # amplified, by the later steps: 1e4·tol of the 400 K scale.
    assert np.max(np.abs(solver.temperature - reference.temperature)) < 1e4 * tolerance * 400.0


def test_reaction_heat_flow_of_a_steady_conduction_equals_the_flux_through_the_other_end():
    # A time-dependent Dirichlet run that has settled: reaction (left) = −reaction (right).
    problem = HeatProblem(
        strip(1.0, 0.5, 16, 8),
        3.0,
        capacity=1.0,
        boundary_conditions={"left": ImposedTemperature(lambda x, t: 500.0),
                             "right": ImposedTemperature(300.0)},
        order=2,
    )  # fmt: skip
    solver = TransientSolver(problem, 0.05, theta=1.0, initial=300.0)
    solver.run(400)  # 20 s: the slowest mode (μ = 3π²) has decayed by e^{−590}
    # Steady: K·ΔT/L·width = 3·200·0.5 = 300 W in on the left, out on the right; the
    # reaction is the discrete flux, exact for the linear profile P2 represents.
    assert solver.rates["left"] == pytest.approx(300.0, rel=1e-9)
    assert solver.rates["right"] == pytest.approx(-300.0, rel=1e-9)


# ---------------------------------------------------------------- lumped capacity
def test_lumped_capacity_keeps_the_maximum_principle_where_the_consistent_one_undershoots():
    # A strip at 0 K whose left end is suddenly held at 1 K, with a step whose diffusion
    # length √(KΔt/C) = 0.01 is a tenth of the element size: the consistent P1 capacity
    # sends the first interior nodes below 0 (the classical Δt > h²C/(6K) lower bound of
    # the backward-Euler maximum principle), the lumped one keeps every node in [0, 1].
    mesh = strip(1.0, 0.1, 10, 1)
    conditions = {"left": ImposedTemperature(1.0)}
    lowest = {}
    for lumped in (False, True):
        problem = HeatProblem(mesh, 1.0, capacity=1.0, boundary_conditions=conditions,
                              lumped_capacity=lumped)  # fmt: skip
        solver = TransientSolver(problem, 1e-4, theta=1.0, initial=np.zeros(problem.n_dofs))
        solver.step()
        lowest[lumped] = solver.temperature.min()
        assert solver.temperature.max() <= 1.0 + 1e-12
        # The stored heat is ∫CT either way: the capacity vectors are the same row sums.
        assert np.isclose(problem.capacity_vector.sum(), 0.1)
    assert lowest[False] < -1e-3  # measured −0.0072: the undershoot is real
    assert lowest[True] >= -1e-12  # round-off


def test_lumped_capacity_is_refused_for_p2():
    from dem.errors import InputError

    with pytest.raises(InputError, match="lumped_capacity"):
        HeatProblem(strip(1.0, 0.1, 4, 1), 1.0, order=2, lumped_capacity=True)


def test_robin_heat_flow_from_the_assembled_vector_equals_the_functional():
    # The part's vector r_i = ∫ H φ_i gives ∫ H (T_r − T) as T_r Σ r − r·T; the Functional
    # on the facet basis (the naive twin) integrates the same quadrature: round-off apart.
    from fem_reference import forms

    mesh = strip(1.0, 0.3, 12, 4)
    for order in (1, 2):
        problem = HeatProblem(mesh, 2.0, order=order,
                              boundary_conditions={"right": Robin(lambda x: 1.0 + x[1], 3.0)})  # fmt: skip
        temperature = np.random.default_rng(order).normal(size=problem.n_dofs)
        basis = problem.facet_bases["right"]
        naive = forms.robin_heat_flow.assemble(
            basis, conductance=problem._robin_conductance["right"], reservoir=3.0,
            temperature=basis.interpolate(temperature), weight=forms.measure_weight(basis, False),
        )  # fmt: skip
        assert problem.robin_heat_flow("right", temperature, 0.0) == pytest.approx(naive, rel=1e-12)
