"""The FEM reference used as a library (issue 17, item 8): a step that cannot go stale,
variable steps in one ledger, boundary data as f(x, t), gradient and flux probes,
load_mesh's errors, the gmsh helpers exported, DEM states read without the DEM."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from skfem import MeshLine1, MeshTet1, MeshTri1

import fem_reference
from dem.errors import InputError
from fem_reference import (
    HeatProblem,
    ImposedFlux,
    ImposedTemperature,
    Probes,
    Robin,
    TransientSolver,
    gmsh_session,
    load_mesh,
    write_mesh,
)

# ---------------------------------------------------------------- the step Δt


def wall(n: int = 40):
    """A 1D steel wall of 0.1 m between two faces held at 0 (T in K above the faces)."""
    mesh = MeshLine1.init_tensor(np.linspace(0.0, 0.1, n + 1)).with_boundaries(
        {"left": lambda x: x[0] < 1e-9, "right": lambda x: x[0] > 0.1 - 1e-9}
    )
    return HeatProblem(
        mesh,
        45.0,
        capacity=7800.0 * 460.0,
        boundary_conditions={"left": ImposedTemperature(0.0), "right": ImposedTemperature(0.0)},
    )


def slowest_mode(problem):
    """The discrete eigenpair A φ = μ M φ (free DOFs) with the smallest μ: under the
    θ-scheme its amplitude is multiplied by (1 − (1−θ)μΔt)/(1 + θμΔt) exactly each step."""
    free = problem.free_dofs
    stiffness = problem.stiffness[free][:, free].toarray()
    mass = problem.mass[free][:, free].toarray()
    values, vectors = scipy.linalg.eigh(stiffness, mass)
    mode = np.zeros(problem.n_dofs)
    mode[free] = vectors[:, 0] / np.abs(vectors[:, 0]).max()
    return values[0], mode


@pytest.mark.parametrize("theta", [1.0, 0.5])
def test_a_changed_dt_takes_its_own_factorisation(theta):
    # The issue's trap: 10 steps of 20 s, then dt = 200 s for 5 steps. Reusing the 20 s
    # matrix made the wall's mid-plane 84 °C where the scheme's own answer is 49 °C.
    problem = wall()
    mu, mode = slowest_mode(problem)
    peak = 100.0 * mode
    solver = TransientSolver(problem, 20.0, theta=theta, initial=peak)
    solver.run(10)
    solver.dt = 200.0
    solver.run(5)
    assert solver.time == pytest.approx(1200.0, rel=1e-15)

    def factor(dt):
        return (1 - (1 - theta) * mu * dt) / (1 + theta * mu * dt)

    exact = peak * factor(20.0) ** 10 * factor(200.0) ** 5
    # The mode is an eigenvector to round-off: each step multiplies it exactly; 15 solves
    # of a 40-unknown tridiagonal system leave ~1e-13 of the peak.
    assert np.max(np.abs(solver.temperature - exact)) < 1e-10 * 100.0
    with pytest.raises(InputError) as caught:
        solver.dt = -1.0
    assert caught.value.field == "dt"


def test_a_schedule_of_steps_runs_in_one_solver_with_one_ledger():
    # Steps of 1, 2, 4, … s, step(dt) and advance(to) together, with time-dependent
    # reservoirs varying in space: the amplitude of the mode and the ledger both close.
    problem = wall()
    mu, mode = slowest_mode(problem)
    solver = TransientSolver(problem, 5.0, initial=mode)
    schedule = [1.0, 2.0, 4.0, 8.0, 16.0]
    for dt in schedule:
        solver.step(dt)
    solver.advance(58.0)  # 31 s → 58 s: five steps of 5 s and one of 2 s
    expected = np.prod([1 / (1 + mu * dt) for dt in [*schedule, 5, 5, 5, 5, 5, 2]])
    assert solver.time == pytest.approx(58.0, rel=1e-15)
    assert solver.steps == 11
    assert np.max(np.abs(solver.temperature - expected * mode)) < 1e-12
    ledger = solver.ledger
    # One ledger over the whole schedule: stored heat equals the faces' reactions to the
    # direct solver's round-off bound, plus the rounding of the sums themselves (a few ulps
    # of the ledger's largest entry; here the bound is ~1e-12 J against entries of ~1e5 J).
    assert abs(ledger.residual) <= ledger.bound + 64 * np.finfo(float).eps * ledger.scale
    assert ledger.stored < 0 and ledger.heat_out > 0
    with pytest.raises(InputError):
        solver.advance(10.0)  # the past


# ---------------------------------------------------------------- f(x, t) everywhere
def plate(n: int = 6):
    mesh = MeshTri1.init_tensor(np.linspace(0, 2.0, 2 * n + 1), np.linspace(0, 1.0, n + 1))
    return mesh.with_boundaries(
        {
            "bottom": lambda x: x[1] < 1e-9,
            "top": lambda x: x[1] > 1 - 1e-9,
            "left": lambda x: x[0] < 1e-9,
            "right": lambda x: x[0] > 2 - 1e-9,
        }
    )


@pytest.mark.parametrize("order", [1, 2])
def test_a_robin_reservoir_varying_in_space_gives_the_exact_linear_field(order):
    # T = a + b·x + c·y on [0, 2] × [0, 1] with K = k: the top is Robin with the reservoir
    # T_r(x) = T(x, 1) + k·c/H (−K∇T·n = H(T − T_r), n = +y), the sides carry the fluxes
    # ∓k·b, the bottom T(x, 0) imposed as f(x, t). The exact field lies in the element
    # space and every load is integrated exactly: the FEM gives it to round-off.
    a, b, c, k, h = 300.0, 12.5, -40.0, 3.0, 7.0
    exact = lambda x: a + b * x[0] + c * x[1]  # noqa: E731
    problem = HeatProblem(
        plate(),
        k,
        order=order,
        boundary_conditions={
            "top": Robin(h, lambda x, t: a + b * x[0] + c + k * c / h),
            "left": ImposedFlux(-k * b),
            "right": ImposedFlux(lambda x, t: k * b + 0 * x[0]),
            "bottom": ImposedTemperature(lambda x, t: a + b * x[0]),
        },
    )
    steady = problem.solve_steady()
    dofs = problem.basis.doflocs
    # The direct solve of a few hundred unknowns of size 300 K: 1e-10 K is ~1e3 ulps.
    assert np.max(np.abs(steady.temperature - exact(dofs))) < 1e-10
    # Heat into the domain through the top: ∫ H (T_r − T) = ∫ k c dx over a width of 2
    # (c < 0: heat leaves upwards). 1e-12: the sum of a few dozen round-off terms.
    assert steady.heat_flows["top"] == pytest.approx(k * c * 2.0, rel=1e-12)
    assert abs(steady.residual) < 1e-9


def test_the_issue_example_of_a_one_argument_reservoir_is_refused_at_once():
    with pytest.raises(InputError) as caught:
        HeatProblem(plate(), 1.0, boundary_conditions={"top": Robin(377, lambda x: 130 + x[1])})
    assert caught.value.field == "boundary_conditions.top.temperature"
    assert "f(x, t)" in str(caught.value)


def test_a_conductance_callable_of_x_only_or_of_x_and_t_is_the_same_field():
    class Conductance:  # a helper's object with __call__(x, t=0.0)
        def __call__(self, x, t=0.0):
            return 1.0 + x[0]

    fields = [lambda x: 1.0 + x[0], Conductance()]
    vectors = [
        HeatProblem(plate(), 1.0, boundary_conditions={"top": Robin(f, 2.0)}).boundary_load(
            "top", 0.0
        )
        for f in fields
    ]
    np.testing.assert_array_equal(vectors[0], vectors[1])
    # ∫_top H T_r = 2 ∫_0^2 (1 + x) dx = 8: the quadrature is exact for this degree.
    assert vectors[0].sum() == pytest.approx(8.0, rel=1e-13)


def test_a_transient_with_space_and_time_varying_boundary_data_closes_its_ledger():
    problem = HeatProblem(
        plate(),
        2.0,
        capacity=lambda x: 1.0 + x[0] * x[1],
        boundary_conditions={
            "left": ImposedTemperature(lambda x, t: 300.0 + 10.0 * np.sin(t) * x[1]),
            "right": Robin(lambda x, t: 1.0 + x[1], lambda x, t: 350.0 + t + 5.0 * x[1]),
            "top": ImposedFlux(lambda x, t: 20.0 * np.cos(t) * x[0]),
        },
    )
    solver = TransientSolver(problem, 0.1, theta=0.5, initial=300.0)
    solver.run(10)
    solver.advance(1.55)
    ledger = solver.ledger
    # The direct solver's round-off bound, plus a few ulps of the entries for the sums.
    assert abs(ledger.residual) <= ledger.bound + 64 * np.finfo(float).eps * ledger.scale
    assert ledger.terms["top"] != 0.0 and ledger.terms["right"] != 0.0


# ---------------------------------------------------------------- gradient and flux
@pytest.mark.parametrize(("dim", "order"), [(2, 1), (2, 2), (3, 1), (3, 2)])
def test_gradient_and_flux_probes_are_exact_for_a_linear_field(dim, order):
    rng = np.random.default_rng(7)
    mesh = (MeshTri1() if dim == 2 else MeshTet1()).refined(2)
    slope = rng.normal(size=dim)
    conductivity = np.diag(np.arange(1.0, dim + 1))
    conductivity[0, 1] = conductivity[1, 0] = 0.3  # anisotropic, symmetric, SPD
    problem = HeatProblem(mesh, conductivity, order=order)
    field = 5.0 + problem.basis.doflocs.T @ slope
    points = rng.uniform(0.05, 0.95, size=(20, dim))
    probes = Probes(problem, points)
    # A linear field is in the P1 and P2 spaces: value, gradient and flux are exact to
    # round-off (1e-12 of O(1) values).
    np.testing.assert_allclose(probes(field), 5.0 + points @ slope, atol=1e-12)
    np.testing.assert_allclose(probes.gradient(field), np.tile(slope, (20, 1)), atol=1e-12)
    np.testing.assert_allclose(
        probes.flux(field), np.tile(-conductivity @ slope, (20, 1)), atol=1e-12
    )


def test_flux_probes_take_the_conductivity_of_the_element_holding_each_point():
    mesh = plate(2)
    centroids = mesh.p[:, mesh.t].mean(axis=1)
    per_element = np.where(centroids[0] < 1.0, 1.0, 4.0)  # two materials, x < 1 and x > 1
    problem = HeatProblem(mesh, per_element)
    field = 3.0 * problem.basis.doflocs[1]  # ∂T/∂y = 3 everywhere
    probes = Probes(problem, [[0.5, 0.5], [1.5, 0.5], [9.0, 9.0]], allow_outside=True)
    flux = probes.flux(field)
    np.testing.assert_allclose(flux[:2], [[0.0, -3.0], [0.0, -12.0]], atol=1e-12)
    assert np.isnan(flux[2]).all()


# ---------------------------------------------------------------- meshes
def test_load_mesh_refuses_a_line_mesh_without_printing(tmp_path, capfd):
    with gmsh_session("wire") as gmsh:
        occ = gmsh.model.occ
        line = occ.addLine(occ.addPoint(0, 0, 0), occ.addPoint(1, 0, 0))
        occ.synchronize()
        gmsh.model.addPhysicalGroup(1, [line], name="wire")
        gmsh.model.mesh.generate(1)
        write_mesh(gmsh, tmp_path / "wire.msh")
    with pytest.raises(InputError, match="no triangles or tetrahedra") as caught:
        load_mesh(tmp_path / "wire.msh")
    assert caught.value.field == "mesh"
    with gmsh_session("plate") as gmsh:
        gmsh.model.occ.addRectangle(0, 0, 0, 1, 0.5)
        gmsh.model.occ.synchronize()
        gmsh.model.addPhysicalGroup(2, [1], name="plate")
        gmsh.model.addPhysicalGroup(1, [1], name="bottom")
        gmsh.model.mesh.generate(2)
        write_mesh(gmsh, tmp_path / "plate.msh", scale=0.1)
    mesh = load_mesh(tmp_path / "plate.msh")
    assert isinstance(mesh, MeshTri1) and set(mesh.boundaries) == {"bottom"}
    assert mesh.p[0].max() == pytest.approx(0.1)  # model units of 0.1 m, the file in metres
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_the_gmsh_helpers_and_the_bed_reader_are_exported():
    for name in ("gmsh_session", "write_mesh", "load_mesh", "read_bed_state", "BedState"):
        assert name in fem_reference.__all__ and hasattr(fem_reference, name)


def test_the_p1_boundary_layer_error_docs_fem_md_quotes():
    # docs/fem.md: on the steady layer T = e^(−x/δ), δ = √(K/h_a), the face's heat flow is
    # 4.1 % too high with one P1 element per δ, 1.0 % with two, 0.26 % with four; P2 0.06 %.
    # The exact flow of the layer on [0, 10δ], adiabatic at the far end: K/δ·tanh(10).
    def flow_error(per_delta: int, order: int) -> float:
        mesh = MeshLine1.init_tensor(np.linspace(0.0, 10.0, 10 * per_delta + 1))
        mesh = mesh.with_boundaries({"face": lambda x: x[0] < 1e-9})
        problem = HeatProblem(
            mesh, 1.0, convection=1.0, order=order,
            boundary_conditions={"face": ImposedTemperature(1.0)},
        )  # fmt: skip
        return problem.solve_steady().heat_flows["face"] / np.tanh(10.0) - 1.0

    errors = [flow_error(n, 1) for n in (1, 2, 4)]
    # The quoted numbers to their last digit (the doc rounds them).
    assert [round(100 * e, 2) for e in errors] == [4.08, 1.04, 0.26]
    assert abs(flow_error(1, 2)) < 1e-3


# ---------------------------------------------------------------- time series
@pytest.mark.parametrize("order", [1, 2])
def test_a_pvd_time_series_reads_back_with_its_times_and_fields(tmp_path, order):
    import meshio

    from fem_reference import PvdSeries, read_pvd, write_time_series

    problem = HeatProblem(plate(2), 1.0, order=order)
    x = problem.basis.doflocs
    times = [0.0, 5.0, 10.000000000000002]  # the DEM's clock, to the last bit
    fields = {
        "T": np.array([300.0 + t * x[0] for t in times]),
        "theta": np.array([t * x[1] for t in times]),
    }
    path = write_time_series(tmp_path / "fem.pvd", problem, times, fields)
    entries = read_pvd(path)
    assert [time for time, _ in entries] == times  # repr round trip: the same floats
    for time, file in entries:
        mesh = meshio.read(file)
        # Linear cells: P1 nodes themselves, P2 on the mesh refined once (exact at the new
        # vertices, so a linear field is exact there).
        points = mesh.points[:, :2].T
        np.testing.assert_allclose(mesh.point_data["T"], 300.0 + time * points[0], atol=1e-9)
        np.testing.assert_allclose(mesh.point_data["theta"], time * points[1], atol=1e-12)
    with pytest.raises(InputError, match="must follow"):
        series = PvdSeries(tmp_path / "again.pvd", problem)
        series.write(1.0, {"T": fields["T"][0]})
        series.write(1.0, {"T": fields["T"][0]})
    assert len(read_pvd(tmp_path / "again.pvd")) == 1  # the first output stays readable


def test_the_fem_reference_imports_nothing_of_the_dem():
    # Issue 13: its errors from the bottom layer (cases.errors), DEM states through its own
    # reader (fem_reference.bed): no import of dem anywhere, deferred imports included.
    import ast
    from pathlib import Path

    package = Path(fem_reference.__file__).parent
    for path in sorted(package.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            else:
                continue
            assert not any(n == "dem" or n.startswith("dem.") for n in names), (path.name, names)


def test_a_function_uniform_in_space_scales_the_assembled_vector_exactly():
    # f(x, t) returning one number (the DEM's reservoir schedule) gives the same load as
    # that number, bit for bit, without a facet assembly per step.
    uniform = HeatProblem(
        plate(), 1.0, boundary_conditions={"top": Robin(3.0, lambda x, t: 5.0 + t)}
    )
    number = HeatProblem(plate(), 1.0, boundary_conditions={"top": Robin(3.0, 7.0)})
    np.testing.assert_array_equal(
        uniform.boundary_load("top", 2.0), number.boundary_load("top", 0.0)
    )


def test_advance_on_a_grid_of_steps_takes_the_one_step_length():
    # Output times k·Δt summed in floating point differ from the solver's clock by an ulp
    # now and then (3 steps in 40 on the run helper's grid): each such "shortened" step
    # would factorise its own matrix and change the round-off. Every step is Δt exactly.
    problem = HeatProblem(plate(), 1.0, boundary_conditions={"left": ImposedTemperature(1.0)})
    solver = TransientSolver(problem, 0.1, theta=1.0, initial=0.0)
    lengths = []
    step = solver.step
    solver.step = lambda dt=None: (lengths.append(dt), step(dt))
    target = 0.0
    for _ in range(40):
        target += 0.1  # the way an output schedule accumulates its times
        solver.advance(target)
    assert set(lengths) == {0.1} and len(lengths) == 40
    assert solver.time == pytest.approx(4.0, abs=1e-12)


def test_the_short_example_of_docs_fem_md_runs_as_written():
    # docs/fem.md's plate example (a Robin reservoir varying along the face, dt changed
    # midway), executed from the page's own text, so the page cannot drift from the API.
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "fem.md").read_text(encoding="utf-8")
    lines = text.split("A short example, a plate heated", 1)[1].splitlines()[1:]
    block = []
    for line in lines:
        if line.startswith("    ") or (not line.strip() and not block):
            block.append(line[4:])
        elif not line.strip():
            block.append("")
        else:
            break
    names = {}
    exec(compile("\n".join(block), "docs/fem.md", "exec"), names)
    solver, probes = names["solver"], names["probes"]
    assert solver.time == pytest.approx(3600.0, rel=1e-12)  # 600 s at 10 s, then 60 s steps
    value = probes(solver.temperature)[0]
    # Between the cold face (293.15 K) and the hottest reservoir (403.15 + 12.5·2 K): the
    # maximum principle of backward Euler's M-matrix steps.
    assert 293.15 < value < 428.15
    flux = probes.flux(solver.temperature)[0]
    assert flux[1] < 0.0  # the heat flows down, from the heated top to the held bottom
    ledger = solver.ledger
    assert abs(ledger.residual) <= ledger.bound  # the direct solver's round-off bound
