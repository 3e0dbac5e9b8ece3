"""Bad input to the FEM heat model: a clear InputError naming the field, table-driven."""

from __future__ import annotations

import numpy as np
import pytest
from skfem import MeshTri

from dem.errors import InputError
from fem_reference.boundary import ImposedTemperature, Robin
from fem_reference.heat import HeatProblem
from fem_reference.solvers import SolverOptions
from fem_reference.transient import TransientSolver

MESH = MeshTri.init_tensor(np.linspace(0, 1, 5), np.linspace(0, 1, 5)).with_defaults()
N_ELEMENTS = MESH.t.shape[1]


def per_element(value, bad):
    array = np.full(N_ELEMENTS, value)
    array[3] = bad
    return array


def problem(**overrides):
    arguments = {"conductivity": 1.0, "boundary_conditions": {"left": ImposedTemperature(1.0)}}
    arguments.update(overrides)
    return HeatProblem(MESH, **arguments)


BAD_PROBLEMS = [
    ({"conductivity": -1.0}, "conductivity", "negative"),
    ({"conductivity": np.array([[1.0, 2.0], [2.0, 1.0]])}, "conductivity", "negative"),
    ({"conductivity": np.array([[1.0, 0.2], [0.1, 1.0]])}, "conductivity", "symmetric"),
    ({"conductivity": per_element(1.0, -0.5)}, "conductivity", "negative"),
    ({"conductivity": lambda x: np.array([[1 + 0 * x[0], x[0]], [-x[0], 1 + 0 * x[0]]])},
     "conductivity", "symmetric"),
    ({"conductivity": np.ones((3, 3))}, "conductivity", "shape"),
    ({"conductivity": float("nan")}, "conductivity", "finite"),
    ({"capacity": 0.0}, "capacity", "> 0"),
    ({"capacity": -3.0}, "capacity", "> 0"),
    ({"capacity": per_element(1.0, 0.0)}, "capacity", "> 0"),
    ({"capacity": lambda x: x[0] - 0.5}, "capacity", "> 0"),
    ({"capacity": np.ones(7)}, "capacity", "shape"),
    ({"convection": -1.0}, "convection", "≥ 0"),
    ({"source": float("inf")}, "source", "finite"),
    ({"order": 3}, "order", "P1"),
    ({"boundary_conditions": {"lid": ImposedTemperature(1.0)}}, "boundary_conditions", "no boundary part"),
    ({"boundary_conditions": {"left": 300.0}}, "boundary_conditions.left", "not a boundary condition"),
    ({"boundary_conditions": {"left": Robin(-2.0, 300.0)}}, "boundary_conditions.left.conductance", "≥ 0"),
    ({"boundary_conditions": {"left": ImposedTemperature(float("nan"))}},
     "boundary_conditions.left.temperature", "finite"),
]  # fmt: skip


@pytest.mark.parametrize(("overrides", "field", "reason"), BAD_PROBLEMS)
def test_bad_problem_input_names_the_field(overrides, field, reason):
    with pytest.raises(InputError, match=reason) as caught:
        problem(**overrides)
    assert caught.value.field == field


BAD_STEPPING = [
    ({"dt": 0.0}, "dt"),
    ({"dt": -1.0}, "dt"),
    ({"dt": float("nan")}, "dt"),
    ({"theta": 0.3}, "theta"),
    ({"initial": np.ones(3)}, "initial"),
    ({"startup_steps": -1}, "startup_steps"),
]


@pytest.mark.parametrize(("overrides", "field"), BAD_STEPPING)
def test_bad_time_stepping_input_names_the_field(overrides, field):
    arguments = {"dt": 0.1, **overrides}
    dt = arguments.pop("dt")
    with pytest.raises(InputError) as caught:
        TransientSolver(problem(), dt, **arguments)
    assert caught.value.field == field


@pytest.mark.parametrize(
    ("options", "field"),
    [({"method": "lu"}, "solver.method"), ({"tolerance": 0.0}, "solver.tolerance"),
     ({"max_iterations": 0}, "solver.max_iterations")],
)  # fmt: skip
def test_bad_solver_options_name_the_field(options, field):
    with pytest.raises(InputError) as caught:
        SolverOptions(**options)
    assert caught.value.field == field


def test_a_steady_problem_without_a_temperature_level_is_refused():
    floating = HeatProblem(MESH, 1.0)
    with pytest.raises(InputError, match="steady solution needs") as caught:
        floating.solve_steady()
    assert caught.value.field == "boundary_conditions"


def test_a_time_function_going_non_finite_names_its_part():
    model = problem(
        boundary_conditions={"left": ImposedTemperature(lambda x, t: 1.0 if t < 0.75 else np.inf)}
    )
    solver = TransientSolver(model, 0.5)
    solver.step()
    with pytest.raises(InputError, match="not finite") as caught:
        solver.step()  # t = 1
    assert caught.value.field == "boundary_conditions.left.temperature"
