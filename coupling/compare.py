"""DEM against FEM on one case (DESIGN.md, The comparison layer).

:func:`compare` runs the DEM of a punch case (:class:`dem.simulation.Simulation`: the punch
pressed in, the bed at rest, the mechanics frozen, the heating), and from the DEM's state
at the moment the mechanics froze derives the continuum model — never fitted to the
answer:

* the geometry: :func:`fem_reference.punch_geometry` from the case and that state;
* K, C and h_a per element: the kernel-homogenised fields at the element's centroid
  (:func:`coupling.homogenise.kernel_homogenise`, width ``compare.width``, normalised by the
  kernel's weight inside the domain so that they keep their bulk values up to the punch
  face and the walls, where grid cells cut by the edge halve them), from the frozen
  network's conductances;
* the punch and the walls: Robin conditions with the coefficients of
  :func:`coupling.homogenise.boundary_conductance` over the mesh's boundary part (A_w its
  measure, so the condition conducts what the part's contacts do; an imposed temperature
  where the half-cell correction fails), the reservoirs at their temperatures; walls
  without a conducting contact, and the free surface, adiabatic;
* radiation, when the case has it on: the network's linearised radiative conductances at
  the freeze (:mod:`dem.radiation`) are added to the contact conductances before
  homogenising, so that they enter K and the punch's and walls' Robin coefficients;
* the initial field: the DEM temperatures at the freeze, each node taking the temperature
  of the nearest particle;
* P1 elements with the capacity lumped (:class:`fem_reference.HeatProblem`'s
  ``lumped_capacity``: the step's diffusion length is far below the element size here,
  where the consistent capacity undershoots by tens of kelvin), or P2 with the consistent
  one (``compare.element_order = 2``).

The FEM runs over the DEM's heating window with the same step and scheme (backward Euler
or Crank–Nicolson). At every DEM heat output both fields are compared through the
temperature rise θ = (T − T_0)/(T_punch − T_0), in two ways:

* **at the particle centres** (``per_time``, ``final``): the FEM sampled at each centre
  against the particle's θ — relative L2 ‖θ_F − θ_D‖₂/‖θ_D‖₂, relative L∞ and mean |Δθ|.
  This asks the continuum for the particle-by-particle field, force chains included,
  which it cannot give where heat has reached only a few diameters;
* **on the mesh** (``coarse_grained``): the DEM θ coarse-grained onto the FEM nodes
  (:func:`coupling.homogenise.coarse_grain`, the same width as K and C) against the FEM
  nodal θ, the L2 norms taken with the lumped nodal areas (volumes). This asks what a
  continuum can be asked for.

Also reported: θ histories at the DEM's probe particles, the punch's heat flow and the heat
it delivered over the window in both models, both ledgers (final and per output), the
penetration length of heat in mean particle diameters (the depth below the punch face at
which θ on the axis falls to 0.1 at the end, DESIGN.md) beside √(K/h_a), radiation against
convection at the punch temperature, and the verdict: each metric against the tolerance the
case's ``[compare]`` section sets.

Written to the run directory: ``metrics.json`` and ``fem/final.vtu`` (the FEM mesh with the
nodal ``temperature`` [K], ``theta``, ``dem_theta`` — the coarse-grained DEM — and
``error`` = theta − dem_theta).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from cases.loader import Case
from coupling.homogenise import (
    boundary_conductance,
    coarse_grain,
    homogenise,
    kernel_homogenise,
)
from dem.build import build_scene
from dem.errors import InputError, RunError
from dem.progress import Progress
from dem.rundir import RunDirectory
from dem.simulation import Simulation

__all__ = [
    "ComparisonResult",
    "DemRun",
    "compare",
    "penetration_length",
    "run_dem",
    "verdict",
    "write_metrics",
]

STEFAN_BOLTZMANN = 5.670374419e-8  # W/(m²·K⁴)
#: The DEM ledger columns kept per output (heat.csv has them all).
_DEM_LEDGER = ("stored", "air", "radiated", "residual")


@dataclass
class ComparisonResult:
    """Both models at the common output times, and the metrics (also in ``metrics.json``).

    ``times`` are heating times [s] from the freeze; ``dem_theta`` and ``fem_theta`` are
    (n_times, N) θ at the particle centres (NaN for a centre outside the mesh);
    ``fem_nodes`` (n_dofs, d) are the FEM nodes and ``fem_nodal_theta``/``dem_nodal_theta``
    (n_times, n_dofs) the FEM θ and the coarse-grained DEM θ there.
    """

    times: np.ndarray
    dem_theta: np.ndarray
    fem_theta: np.ndarray
    metrics: dict
    timings: dict = field(default_factory=dict)
    fem_nodes: np.ndarray | None = None
    fem_nodal_theta: np.ndarray | None = None
    dem_nodal_theta: np.ndarray | None = None


def compare(
    case: Case,
    run_dir: RunDirectory | None = None,
    *,
    mesh_size: float | None = None,
    width: float | None = None,
    element_order: int | None = None,
    dem: DemRun | None = None,
) -> ComparisonResult:
    """Run the DEM and the FEM of a case and compare them (module docstring).

    A case without a punch (the Bravais lattices between a hot and a cold wall) goes to
    :func:`coupling.lattice.compare_lattice`.

    Parameters
    ----------
    case : a case with heat on and ``heat.freeze`` (the comparison window starts when the
        mechanics freezes)
    run_dir : where both models write (None: nothing written)
    mesh_size, width, element_order : override ``compare.mesh_size`` (FEM element size
        [m]; 0 → two mean diameters), ``compare.width`` (coarse-graining cell [m]; 0 → four
        mean diameters) and ``compare.element_order``
    dem : a finished DEM run of this case (:func:`run_dem`), to compare it again with other
        FEM settings without running it again (studies of the mesh and the width)
    """
    if case.punch is None:
        from coupling.lattice import compare_lattice

        return compare_lattice(case, run_dir)
    settings = case.compare
    mesh_size = mesh_size if mesh_size is not None else settings.mesh_size
    width = width if width is not None else settings.width
    order = element_order if element_order is not None else settings.element_order
    info = run_dir.logger.info if run_dir is not None else (lambda *args: None)

    dem = dem if dem is not None else run_dem(case, run_dir)
    simulation, frozen = dem.simulation, dem.frozen
    timings: dict[str, float] = dict(dem.timings)
    state = frozen["scene"]
    diameter = 2.0 * float(state.bodies.radius.mean())
    mesh_size = mesh_size or 2.0 * diameter
    width = width or 4.0 * diameter

    started = time.perf_counter()
    problem, fields, boundaries = _continuum_model(
        case, state, frozen["conductance"], simulation.heat.air_conductance, mesh_size, width, order
    )
    info(
        "FEM: P%d, %d elements, %d nodes (element size %.3g m), coarse-graining width %.3g m; "
        "boundaries: %s",
        order, problem.mesh.t.shape[1], problem.n_dofs, mesh_size, width,
        ", ".join(f"{name} {_describe(b)}" for name, b in boundaries.items()
                  if b["contacts"] > 0) or "none conduct",
    )  # fmt: skip
    timings["fem_setup"] = time.perf_counter() - started
    started = time.perf_counter()
    march = _march(case, simulation, frozen, state, problem, width)
    timings["fem_march"] = time.perf_counter() - started

    metrics = _assemble_metrics(case, simulation, state, problem, fields, march, diameter)
    metrics["boundaries"] = boundaries
    metrics["parameters"] = {
        "mesh_size": mesh_size,
        "width": width,
        "element_order": order,
        "elements": int(problem.mesh.t.shape[1]),
        "nodes": int(problem.n_dofs),
        "dt": case.heat.dt,
        "integrator": case.heat.integrator,
        "seed": case.case.seed,
    }
    metrics["verdict"] = verdict(metrics, case)
    metrics["timings"] = timings
    result = ComparisonResult(
        np.array(march["times"]), march["dem_theta"], march["fem_theta"], metrics, timings,
        problem.basis.doflocs.T.copy(), march["fem_nodal"], march["dem_nodal"],
    )  # fmt: skip
    if run_dir is not None:
        _write(run_dir, case, problem, march, metrics)
    return result


# ------------------------------------------------------------------ the two models
@dataclass
class DemRun:
    """A finished DEM run: the simulation (its heat outputs, its heat model), the state at
    the freeze (``frozen``: ``scene``, ``temperature`` [K], ``conductance`` [W/K]) and the
    wall times of its phases [s]."""

    simulation: Simulation
    frozen: dict
    timings: dict


def run_dem(case: Case, run_dir: RunDirectory | None = None) -> DemRun:
    """The DEM run, keeping the state at the freeze (the continuum model's source)."""
    timings: dict[str, float] = {}
    started = time.perf_counter()
    scene = build_scene(case)
    simulation = Simulation(case, scene, run_dir)
    if simulation.heat is None:
        raise RuntimeError("heat.enabled = false: there is no temperature field to compare")
    frozen: dict = {}
    original_freeze = simulation.heat.freeze

    def capture(normal_force):
        network = original_freeze(normal_force)
        frozen["temperature"] = scene.bodies.temperature.copy()
        # Radiation, when on, is part of the network the continuum is derived from: its
        # linearised conductances (at the temperatures of the freeze) add to the rows'.
        frozen["conductance"] = network.conductance + network.radiation
        frozen["scene"] = simulation._snapshot()
        return network

    simulation.heat.freeze = capture
    simulation.run()
    timings["dem"] = time.perf_counter() - started
    for phase in simulation.phases:
        timings[f"dem_{phase.name.split()[0]}"] = phase.wall_time
    if "scene" not in frozen:
        raise RunError(
            "the DEM run never froze its mechanics (heat.freeze = false, or the bed not at "
            "rest within run.duration): the comparison window starts at the freeze"
        )
    return DemRun(simulation, frozen, timings)


def _continuum_model(case, state, conductance, air_conductance, mesh_size, width, order):
    """The FEM heat problem derived from the frozen DEM state (module docstring)."""
    # The FEM stack (gmsh, scikit-fem) is imported when a comparison runs, not with coupling.
    from fem_reference import HeatProblem, ImposedTemperature, Robin, punch_geometry
    from fem_reference.output import locate

    grid = homogenise(state, conductance, air_conductance, width)
    try:
        mesh = punch_geometry(case, state, mesh_size=mesh_size).mesh
    except InputError as error:
        if error.field != "punch":
            raise
        raise RunError(
            f"the DEM state at the freeze has no continuum geometry: {error}. The punch went "
            "down as driven but the bed gave way under its face (it rests on grains beside "
            "it); a deeper punch.indentation, a slower punch.speed or another bed may avoid it"
        ) from None
    centroids = mesh.p[:, mesh.t].mean(axis=1).T
    fields = kernel_homogenise(
        state, conductance, air_conductance, centroids, lambda x: locate(mesh, x) >= 0, width
    )
    conductivity, capacity, air = _filled(fields, centroids)
    normal = float(np.mean(conductivity[:, -1, -1]))
    conditions, boundaries = {}, {}
    for name in ("punch", *state.walls.names):
        if name not in mesh.boundaries:
            continue
        robin = boundary_conductance(state, conductance, name, normal, _measure(mesh, name))
        reservoir = case.punch.temperature if name == "punch" else case.box.temperature
        boundaries[name] = {
            "coefficient": robin.coefficient,
            "perfect": robin.perfect,
            "contacts": robin.contact_sum,
        }
        if robin.contact_sum == 0.0:
            continue  # no contact conducts: adiabatic
        conditions[name] = (
            ImposedTemperature(reservoir) if robin.perfect else Robin(robin.coefficient, reservoir)
        )
    problem = HeatProblem(
        mesh, conductivity, capacity=capacity, convection=air,
        air_temperature=case.air.temperature, boundary_conditions=conditions, order=order,
        lumped_capacity=order == 1,
    )  # fmt: skip
    return problem, grid, boundaries


def _measure(mesh, name: str) -> float:
    """Length (2D) or area (3D) of a named boundary part of a simplex mesh."""
    corners = mesh.p[:, mesh.facets[:, mesh.boundaries[name]]]  # (d, d, n_facets)
    edges = corners[:, 1:] - corners[:, :1]
    if mesh.dim() == 2:
        return float(np.linalg.norm(edges[:, 0], axis=0).sum())
    return float(0.5 * np.linalg.norm(np.cross(edges[:, 0].T, edges[:, 1].T), axis=1).sum())


def _filled(fields, centroids: np.ndarray):
    """K, C, h_a per element; an element with no particle within the kernel's reach
    (C = 0: rare, a corner of the free surface) takes its nearest element's values."""
    conductivity, capacity, air = fields.conductivity, fields.capacity, fields.air_exchange
    empty = capacity <= 0
    if empty.any():
        nearest = np.flatnonzero(~empty)[cKDTree(centroids[~empty]).query(centroids[empty])[1]]
        conductivity, capacity, air = conductivity.copy(), capacity.copy(), air.copy()
        conductivity[empty], capacity[empty], air[empty] = (
            conductivity[nearest], capacity[nearest], air[nearest]
        )
    return conductivity, capacity, air


def _march(case, simulation, frozen, state, problem, width) -> dict:
    """The FEM over the DEM's heating window, both fields recorded at each DEM output."""
    from fem_reference import Probes, TransientSolver

    nodes = problem.basis.doflocs.T
    positions = state.bodies.position
    nearest = cKDTree(positions).query(nodes)[1]
    theta_scheme = 0.5 if case.heat.integrator == "crank_nicolson" else 1.0
    solver = TransientSolver(problem, case.heat.dt, theta=theta_scheme,
                             initial=frozen["temperature"][nearest],
                             startup_steps=2 if theta_scheme == 0.5 else 0)  # fmt: skip
    centres = Probes(problem, positions, allow_outside=True)
    probe_names = list(simulation.heat.probes)
    probe_points = positions[[simulation.heat.probes[name] for name in probe_names]]
    probes = Probes(problem, probe_points, allow_outside=True) if probe_names else None
    outputs = simulation.heat_outputs
    start_time = outputs[0]["time"]
    t0 = case.particles.temperature
    span = case.punch.temperature - t0
    capacity = state.bodies.heat_capacity
    record: dict = {key: [] for key in (
        "times", "dem_theta", "fem_theta", "fem_nodal", "dem_nodal", "fem_probes", "fem_flow",
        "fem_stored", "fem_residual", "fem_terms")}  # fmt: skip
    window = outputs[-1]["time"] - start_time
    with Progress("FEM", window, "s") as progress:
        for row in outputs:
            target = row["time"] - start_time
            while solver.time < target - 1e-9:
                solver.step()
                progress.update(solver.time)
            dem = (row["temperature"] - t0) / span
            fem_nodal = (solver.temperature - t0) / span
            record["times"].append(target)
            record["dem_theta"].append(dem)
            record["fem_theta"].append((centres(solver.temperature) - t0) / span)
            record["fem_nodal"].append(fem_nodal)
            record["dem_nodal"].append(coarse_grain(positions, dem, capacity, nodes, width))
            if probes is not None:
                record["fem_probes"].append((probes(solver.temperature) - t0) / span)
            record["fem_flow"].append(float(solver.rates.get("punch", np.nan)) if solver.rates else np.nan)
            record["fem_stored"].append(solver.ledger.stored)
            record["fem_residual"].append(solver.ledger.residual)
            record["fem_terms"].append({k: float(v) for k, v in solver.ledger.terms.items()})
    for key in ("dem_theta", "fem_theta", "fem_nodal", "dem_nodal"):
        record[key] = np.array(record[key])
    record.update(solver=solver, outputs=outputs, probe_names=probe_names,
                  probe_points=probe_points, span=span, t0=t0)  # fmt: skip
    return record


# ------------------------------------------------------------------ metrics
def _assemble_metrics(case, simulation, state, problem, fields, march, diameter) -> dict:
    times, outputs = march["times"], march["outputs"]
    metrics = _metrics(march["dem_theta"], march["fem_theta"], times)
    metrics["coarse_grained"] = _nodal_metrics(
        march["dem_nodal"], march["fem_nodal"], _unit_mass(problem), times
    )
    metrics["times"] = list(times)
    names = march["probe_names"]
    metrics["probes"] = {
        "names": names,
        "particles": [int(simulation.heat.probes[n]) for n in names],
        "positions": march["probe_points"].tolist(),
        "dem_theta": [[(row[f"T_{n}"] - march["t0"]) / march["span"] for n in names] for row in outputs],
        "fem_theta": [list(map(float, values)) for values in march["fem_probes"]],
    }  # fmt: skip
    metrics["punch_heat_flow"] = {
        "dem": [row["punch_heat_flow"] for row in outputs],
        "fem": march["fem_flow"],
    }
    dem_heat = outputs[-1]["reservoir_punch"] - outputs[0]["reservoir_punch"]
    if case.heat.radiation:
        # What the reservoirs radiated into the bed: the punch's, and the walls' (at the
        # bed's initial temperature, a small negative share).
        dem_heat += outputs[-1]["radiated"] - outputs[0]["radiated"]
    fem_heat = march["fem_terms"][-1].get("punch", 0.0)
    metrics["punch_heat"] = {
        "dem": dem_heat,
        "fem": fem_heat,
        "relative_difference": abs(fem_heat - dem_heat) / abs(dem_heat) if dem_heat else None,
    }
    solver = march["solver"]
    reservoirs = [k for k in outputs[-1] if k.startswith("reservoir_")]
    metrics["ledgers"] = {
        "dem": {k: outputs[-1][k] for k in (*_DEM_LEDGER, *reservoirs)},
        "fem": {"stored": solver.ledger.stored, "residual": solver.ledger.residual,
                "bound": solver.ledger.bound,
                "terms": {k: float(v) for k, v in solver.ledger.terms.items()}},
    }  # fmt: skip
    metrics["ledger_history"] = {
        "dem": {k: [row[k] for row in outputs] for k in (*_DEM_LEDGER, *reservoirs)},
        "fem": {
            "stored": march["fem_stored"],
            "residual": march["fem_residual"],
            "terms": {k: [terms.get(k, 0.0) for terms in march["fem_terms"]]
                      for k in march["fem_terms"][-1]},
        },
    }  # fmt: skip
    occupied = fields.particles > 0
    k_mean = float(np.mean(fields.conductivity[occupied][:, 0, 0]))
    h_mean = float(np.mean(fields.air_exchange[occupied]))
    metrics["penetration"] = {
        "dem_diameters": penetration_length(state, march["dem_theta"][-1], diameter),
        "fem_diameters": penetration_length(state, march["fem_theta"][-1], diameter),
        "continuum_estimate_diameters": float(np.sqrt(k_mean / h_mean) / diameter)
        if h_mean > 0
        else None,
        "mean_diameter": diameter,
    }
    punch_t, air_t = case.punch.temperature, case.air.temperature
    emissivity = state.materials.materials[state.punch.material].emissivity
    h_radiation = emissivity * STEFAN_BOLTZMANN * (punch_t**2 + air_t**2) * (punch_t + air_t)
    h_convection = float(
        np.mean(simulation.heat.air_conductance / (4 * np.pi * state.bodies.radius**2))
    )
    metrics["radiation_over_convection"] = h_radiation / h_convection if h_convection > 0 else None
    return metrics


def _metrics(dem: np.ndarray, fem: np.ndarray, times: list[float]) -> dict:
    """Relative L2, relative L∞ and mean absolute error of θ at the particle centres, at
    each output time (centres outside the mesh, rare, are left out)."""
    inside = np.isfinite(fem).all(axis=0)
    rows = [_errors(t, dem[k, inside], fem[k, inside]) for k, t in enumerate(times)]
    return {"per_time": rows, "final": rows[-1], "particles_compared": int(inside.sum())}


def _nodal_metrics(dem: np.ndarray, fem: np.ndarray, mass, times) -> dict:
    """The same on the mesh: L2 norms of the finite-element functions, ‖e‖² = eᵀ M e with
    M = ∫ φ_i φ_j; the mean |Δθ| weighted by the nodes' shares Σ_j |M_ij| of the area."""
    share = np.asarray(abs(mass).sum(axis=1)).ravel()
    rows = []
    for k, t in enumerate(times):
        d, e = dem[k], fem[k] - dem[k]
        norm = float(np.sqrt(d @ (mass @ d)))
        rows.append({
            "time": float(t),
            "relative_l2": float(np.sqrt(max(e @ (mass @ e), 0.0)) / norm) if norm > 0 else None,
            "relative_linf": float(np.abs(e).max() / np.abs(d).max()) if norm > 0 else None,
            "mean_absolute": float(share @ np.abs(e) / share.sum()),
        })  # fmt: skip
    return {"per_time": rows, "final": rows[-1]}


def _errors(t: float, dem: np.ndarray, fem: np.ndarray) -> dict:
    norm = float(np.linalg.norm(dem))
    difference = fem - dem
    return {
        "time": float(t),
        "relative_l2": float(np.linalg.norm(difference) / norm) if norm > 0 else None,
        "relative_linf": float(np.abs(difference).max() / np.abs(dem).max()) if norm > 0 else None,
        "mean_absolute": float(np.abs(difference).mean()),
    }


def _unit_mass(problem):
    """M = ∫ φ_i φ_j over the mesh (the L2 inner product of nodal vectors)."""
    from skfem import BilinearForm

    @BilinearForm
    def mass(u, v, w):
        return u * v

    return mass.assemble(problem.basis).tocsr()


#: The verdict's checks: (name, where in the metrics, case tolerance key, what it says).
_CHECKS = (
    ("coarse-grained relative L2", ("coarse_grained", "final", "relative_l2"), "relative_l2",
     "‖θ_FEM − θ_DEM‖₂/‖θ_DEM‖₂ on the mesh at the end, DEM coarse-grained"),
    ("coarse-grained relative L∞", ("coarse_grained", "final", "relative_linf"), "relative_linf",
     "max |θ_FEM − θ_DEM| / max |θ_DEM| on the mesh at the end, DEM coarse-grained"),
    ("mean |Δθ| at the centres", ("final", "mean_absolute"), "mean_absolute",
     "mean over the particles of |θ_FEM − θ_DEM| at the end"),
    ("punch heat", ("punch_heat", "relative_difference"), "punch_heat",
     "|Q_FEM − Q_DEM| / Q_DEM, heat delivered by the punch over the window"),
)  # fmt: skip


def verdict(metrics: dict, case: Case) -> dict:
    """Each metric of :data:`_CHECKS` against the tolerance of the case's ``[compare]``
    section: ``{"passed": all passed, "checks": [{name, value, tolerance, passed, meaning}]}``.
    A metric that could not be computed (None: no heat reached anything) fails."""
    from coupling.regression import metric_value

    checks = []
    for name, path, key, meaning in _CHECKS:
        value = metric_value(metrics, ".".join(path))
        tolerance = getattr(case.compare, key)
        passed = value is not None and value <= tolerance
        checks.append({"name": name, "metric": ".".join(path), "value": value,
                       "tolerance": tolerance, "key": f"compare.{key}", "passed": bool(passed),
                       "meaning": meaning})  # fmt: skip
    return {"passed": all(c["passed"] for c in checks), "checks": checks}


def penetration_length(scene, theta: np.ndarray, diameter: float) -> float | None:
    """Depth below the punch face, in mean diameters, at which θ on the axis falls to 0.1:
    the particles within one diameter of the punch's axis, in order of depth, the first
    whose θ is below 0.1 (None if none is)."""
    punch = scene.punch
    radial = np.linalg.norm(scene.bodies.position[:, :-1] - punch.centre[:-1], axis=1)
    axis = np.flatnonzero(radial < diameter)
    depth = punch.face_height - scene.bodies.position[axis, -1]
    order = np.argsort(depth)
    below = np.flatnonzero(theta[axis][order] < 0.1)
    if below.size == 0:
        return None
    return float(depth[order][below[0]] / diameter)


# ------------------------------------------------------------------ helpers and output
def _describe(boundary: dict) -> str:
    return "imposed T" if boundary["perfect"] else f"h = {boundary['coefficient']:.3g}"


def _write(run_dir: RunDirectory, case: Case, problem, march: dict, metrics: dict) -> None:
    from fem_reference import write_vtu

    path = Path(run_dir.path)
    theta, dem = march["fem_nodal"][-1], march["dem_nodal"][-1]
    write_vtu(path / "fem" / "final.vtu", problem, {
        "temperature": march["solver"].temperature, "theta": theta, "dem_theta": dem,
        "error": theta - dem,
    })  # fmt: skip
    write_metrics(path / "metrics.json", metrics)


def write_metrics(path: Path, metrics: dict) -> None:
    """``metrics.json``: plain JSON (see :func:`_plain`)."""
    Path(path).write_text(json.dumps(_plain(metrics), indent=2, allow_nan=False) + "\n")


def _plain(value):
    """The metrics as plain JSON: numpy scalars and arrays converted, NaN and ±inf as null
    (an infinite boundary coefficient is the perfect-conductor fallback, flagged beside)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    return value
