"""DEM against FEM on one punch case (DESIGN.md, The comparison layer).

:func:`compare` runs the DEM of a punch case (:func:`coupling.pipeline.run_dem`: the punch
pressed in, the bed at rest, the mechanics frozen, the heating), and from the DEM's state
at the moment the mechanics froze (seen through the simulation's ``on_freeze`` observer
hook) derives the continuum model — never fitted to the answer:

* the geometry: :func:`fem_reference.punch_geometry` from the case and that state;
* K, C and h_a per element: the kernel-homogenised fields at the element's centroid
  (:func:`coupling.homogenise.kernel_homogenise`, width ``compare.width``, normalised by the
  kernel's weight inside the domain so that they keep their bulk values up to the punch
  face and the walls, where grid cells cut by the edge halve them), from the frozen
  network's conductances. With ``compare.conductivity = "virtual"`` that K field is scaled,
  axis by axis, by the DEM's own effective conductivity over the affine one, measured on
  the frozen network (:func:`coupling.virtual.virtual_conductivity_field`): one ratio per
  axis for the whole bed — the experiment measures a sample, not a coarse-graining cell —
  applied to the kernel K of every element, whose spatial pattern it keeps;
* the punch and the walls: Robin conditions over the mesh's boundary part, with
  ``compare.boundary = "uniform"`` the coefficient of
  :func:`coupling.homogenise.boundary_conductance` (A_w the part's measure, so the condition
  conducts what the part's contacts do; an imposed temperature where the half-cell
  correction fails), with ``"contacts"`` a coefficient field along the part where its
  contacts sit (:func:`coupling.boundary_field.boundary_field`); the reservoirs at the DEM's
  own schedules — the punch's ``punch.temperature_ramp`` included — on the DEM's clock;
  walls without a conducting contact, and the free surface, adiabatic;
* radiation, when the case has it on: the network's linearised radiative conductances at
  the freeze (:mod:`dem.radiation`) are added to the contact conductances before
  homogenising, so that they enter K and the punch's and walls' Robin coefficients;
* the initial field: the DEM temperatures at the freeze, each node taking the temperature
  of the nearest particle;
* P1 elements with the capacity lumped (:class:`fem_reference.HeatProblem`'s
  ``lumped_capacity``: the step's diffusion length is far below the element size here,
  where the consistent capacity undershoots by tens of kelvin), or P2 with the consistent
  one (``compare.element_order = 2``).

The FEM runs over the DEM's heating window with the same step and scheme
(:func:`coupling.pipeline.march`). At every DEM heat output both fields are compared through
θ = (T − T_0)/(T_punch − T_0) (:func:`coupling.metrics.theta`), in two ways, each over the
whole domain and over the heated zone (θ > 0.01 in either model):

* **at the particle centres** (``per_time``, ``final``, ``heated``): the FEM sampled at each
  centre against the particle's θ. This asks the continuum for the particle-by-particle
  field, force chains included, which it cannot give where heat has reached only a few
  diameters;
* **on the mesh** (``coarse_grained``): the DEM θ coarse-grained onto the FEM nodes
  (:func:`coupling.homogenise.coarse_grain`, the same width as K and C) against the FEM
  nodal θ, the L2 norms taken with the mass matrix. This asks what a continuum can be asked
  for.

Also reported, per output time and final: the scale-separation numbers (``regime``: ℓ/d of
both models, √(K/h_a)/d, w/d, w/ℓ, the heated count, the contact Biot number), θ histories at
the DEM's probe particles and of its region probes (``regions``: a slab's mean, the FEM's
over the same centres), the punch's heat flow and the heat it delivered in both models,
both ledgers, radiation against convection at the punch temperature, and the verdict
(:func:`coupling.verdict.verdict`: pass, fail, or outside the continuum's range).

Written to the run directory: ``metrics.json`` (:func:`coupling.metrics.write_metrics`) and
``fem/final.vtu`` (the FEM mesh with the nodal ``temperature`` [K], ``theta``,
``dem_theta`` — the coarse-grained DEM — and ``error`` = theta − dem_theta).
"""

from __future__ import annotations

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
from coupling.metrics import (
    centre_errors,
    contact_biot,
    nodal_errors,
    penetration_length,
    regime_numbers,
    theta,
    units_table,
    write_metrics,
)
from coupling.pipeline import CoolingPunch, DemRun, march, run_dem
from coupling.verdict import verdict
from dem.errors import InputError, RunError
from dem.rundir import RunDirectory

__all__ = [
    "ComparisonResult",
    "DemRun",
    "compare",
    "penetration_length",
    "run_dem",
    "scene_facts",
    "verdict",
    "write_metrics",
]

STEFAN_BOLTZMANN = 5.670374419e-8  # W/(m²·K⁴)
#: The DEM ledger columns kept per output (heat.csv has them all).
_DEM_LEDGER = ("stored", "air", "radiated", "residual")


@dataclass
class ComparisonResult:
    """Both models at the common output times, and the metrics (also in ``metrics.json``).

    ``times`` are heating times [s] from the freeze (in memory; metrics.json's ``times``
    are the run's clock, ``heating_start`` where the window opens); ``dem_theta`` and ``fem_theta`` are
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
    state = frozen.scene
    diameter = 2.0 * float(state.bodies.radius.mean())
    mesh_size = mesh_size or 2.0 * diameter
    width = width or 4.0 * diameter

    started = time.perf_counter()
    model = _continuum_model(case, simulation, frozen, mesh_size, width, order)
    problem = model["problem"]
    info(
        "FEM: P%d, %d elements, %d nodes (element size %.3g m), coarse-graining width %.3g m; "
        "K %s%s; boundaries (%s): %s",
        order, problem.mesh.t.shape[1], problem.n_dofs, mesh_size, width, settings.conductivity,
        " (×" + ", ".join(f"{r:.3g}" for r in model["conductivity"]["ratio"]) + " per axis)"
        if settings.conductivity == "virtual" else "",
        settings.boundary,
        ", ".join(f"{name} {_describe(b)}" for name, b in model["boundaries"].items()
                  if b["contacts"] > 0) or "none conduct",
    )  # fmt: skip
    timings["fem_setup"] = time.perf_counter() - started
    started = time.perf_counter()
    cold, hot = case.particles.temperature, case.punch.temperature
    positions = state.bodies.position
    nodes = problem.basis.doflocs.T
    capacity = state.bodies.heat_capacity
    probe_names = list(simulation.heat.probes)
    probe_points = positions[[simulation.heat.probes[name] for name in probe_names]]
    marched = march(
        problem, simulation,
        initial=frozen.temperature[cKDTree(positions).query(nodes)[1]],
        centres=positions, cold=cold, hot=hot,
        coarse=lambda values: coarse_grain(positions, values, capacity, nodes, width),
        probe_points=probe_points if probe_names else None, bodies=model["bodies"],
    )  # fmt: skip
    timings["fem_march"] = time.perf_counter() - started

    metrics = _assemble_metrics(case, simulation, frozen, model, marched, diameter, width)
    metrics["scene"] = scene_facts(simulation, frozen, marched.dem_theta[-1])
    metrics["probes"]["names"] = probe_names
    metrics["probes"]["particles"] = [int(simulation.heat.probes[n]) for n in probe_names]
    metrics["probes"]["positions"] = probe_points.tolist()
    metrics["regions"] = _regions(case, simulation, marched)
    metrics["boundaries"] = model["boundaries"]
    metrics["conductivity"] = model["conductivity"]
    for body in model["bodies"]:  # a punch with a heat capacity: both models' temperatures
        metrics["punch_body"] = {
            "capacity": body.capacity,
            "fem_initial_temperature": body.initial,
            "fem_final_temperature": body.temperature,
            "fem_heat_given": float(marched.solver.ledger.terms.get("punch", 0.0)),
            "dem_final_temperature": simulation.heat.stepper.punch_temperature,
        }
    metrics["parameters"] = {
        "mesh_size": mesh_size,
        "width": width,
        "element_order": order,
        "elements": int(problem.mesh.t.shape[1]),
        "nodes": int(problem.n_dofs),
        "dt": case.heat.dt,
        "integrator": case.heat.integrator,
        "seed": case.case.seed,
        "conductivity": settings.conductivity,
        "boundary": settings.boundary,
    }
    metrics["verdict"] = verdict(metrics, case)
    metrics["timings"] = timings
    metrics["units"] = units_table(case.dim)
    metrics["run_id"] = getattr(run_dir, "run_id", None)
    result = ComparisonResult(
        marched.times, marched.dem_theta, marched.fem_theta, metrics, timings,
        nodes.copy(), marched.fem_nodal, marched.dem_nodal,
    )  # fmt: skip
    if run_dir is not None:
        _write(run_dir, problem, marched, metrics, cold, hot)
    return result


def _regions(case, simulation, marched) -> dict:
    """θ of the case's region probes (``[[heat.probes]]`` with ``low``/``high``, a
    thermocouple's slab) in both models at every output: the DEM's as heat.csv has it (the
    mean of the region's particles), the FEM's the mean of its θ at the same centres (those
    inside the mesh)."""
    cold, hot = case.particles.temperature, case.punch.temperature
    names = list(simulation.heat.regions)
    fem = []
    for name in names:
        index = simulation.heat.regions[name]
        values = marched.fem_theta[:, index]
        inside = np.isfinite(values)
        # A region whose centres are all outside the mesh has no FEM value (None, not NaN).
        fem.append([float(row[ok].mean()) if ok.any() else None
                    for row, ok in zip(values, inside, strict=True)])  # fmt: skip
    return {
        "names": names,
        "particles": [int(simulation.heat.regions[n].size) for n in names],
        "dem_theta": [
            [float(theta(row[f"T_{n}"], cold, hot)) for n in names]
            for row in simulation.heat_outputs
        ],
        "fem_theta": [list(column) for column in zip(*fem, strict=True)] if names else [],
    }


# ------------------------------------------------------------------ what can be compared
def scene_facts(simulation, frozen, dem_theta: np.ndarray) -> dict:
    """What the verdict needs to tell whether the scene has anything a continuum can be
    compared with (:func:`coupling.verdict.verdict`, ``metrics["scene"]``).

    Parameters
    ----------
    simulation : the finished DEM run
    frozen : its state at the freeze (:class:`coupling.pipeline.FrozenNetwork`)
    dem_theta : (N,) the DEM's θ at the end of the window

    Returns
    -------
    dict with ``held_particles`` (how many particles the heat model holds at imposed
    temperatures: reservoirs inside the bed, which no continuum has), ``held_temperatures``
    (their distinct temperatures [K]), ``heating`` (the reservoirs that heat: the punch and
    the hot walls), ``boundary_particles`` (particles with a conducting row to one of them
    in the frozen network), ``heated_beyond_boundary`` (the other particles with
    θ_DEM > HEATED_ZONE at the end), ``heat_delivered`` (what those reservoirs gave the bed
    over the window in the DEM [J]) and ``idle`` (the run's warnings of a scene with no
    physics, :mod:`dem.run.guards`).
    """
    from coupling.boundary_field import part_rows
    from coupling.metrics import HEATED_ZONE

    state, conductance = frozen.scene, frozen.conductance
    held = simulation.heat.held
    held_mask = np.zeros(state.bodies.count, dtype=bool) if held is None else np.isfinite(held)
    case = simulation.case
    heating = ["punch"] if state.punch is not None else []
    heating += [name for name in case.box.hot_walls if name not in case.box.adiabatic]
    touching = np.zeros(state.bodies.count, dtype=bool)
    for name in heating:
        touching[state.candidates.candidate[part_rows(state, conductance, name)]] = True
    outputs = simulation.heat_outputs
    delivered = sum(
        outputs[-1].get(f"reservoir_{name}", 0.0) - outputs[0].get(f"reservoir_{name}", 0.0)
        for name in heating
    )
    if case.heat.radiation:  # what the reservoirs radiated into the bed (as punch_heat counts)
        delivered += outputs[-1].get("radiated", 0.0) - outputs[0].get("radiated", 0.0)
    beyond = (np.asarray(dem_theta) > HEATED_ZONE) & ~touching & ~held_mask
    return {
        "held_particles": int(held_mask.sum()),
        "held_temperatures": sorted({float(t) for t in held[held_mask]}) if held_mask.any() else [],
        "heating": heating,
        "boundary_particles": int(touching.sum()),
        "heated_beyond_boundary": int(beyond.sum()),
        "heat_delivered": float(delivered),
        "idle": list(getattr(simulation, "idle", [])),
    }


# ------------------------------------------------------------------ the continuum
def _continuum_model(case, simulation, frozen, mesh_size, width, order) -> dict:
    """The FEM heat problem derived from the frozen DEM state (module docstring): a dict
    with ``problem``, ``grid`` (the cell fields, for √(K/h_a)), ``boundaries`` (per part:
    coefficient, perfect, contacts) and ``conductivity`` (mode and, when virtual, the ratio)."""
    # The FEM stack (gmsh, scikit-fem) is imported when a comparison runs, not with coupling.
    from fem_reference import HeatProblem, punch_geometry
    from fem_reference.output import locate

    state, conductance = frozen.scene, frozen.conductance
    air_conductance = simulation.heat.air_conductance
    grid = homogenise(state, conductance, air_conductance, width)
    try:
        mesh = punch_geometry(case, state, mesh_size=mesh_size).mesh
    except InputError as error:
        if error.field != "punch":
            raise
        idle = list(getattr(simulation, "idle", []))
        if idle:  # the run said why already: a punch that never touched, no heat in
            raise RunError(
                "nothing could be compared: the DEM state at the freeze has no continuum "
                f"geometry ({error.reason}), and the run says why: " + "; ".join(idle)
            ) from None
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
    described = {"mode": case.compare.conductivity}
    if case.compare.conductivity == "virtual":
        from coupling.virtual import virtual_conductivity_field

        scaled = virtual_conductivity_field(state, conductance, conductivity)
        conductivity = scaled.conductivity
        described |= scaled.summary()
    # A punch with a heat capacity cools by the heat it gives, in the FEM as in the DEM.
    body = None
    if simulation.heat.punch_capacity is not None and frozen.punch_temperature is not None:
        body = CoolingPunch(frozen.punch_temperature, simulation.heat.punch_capacity)
    conditions, boundaries = _boundaries(
        case, simulation, state, conductance, mesh, conductivity, width, body
    )
    problem = HeatProblem(
        mesh, conductivity, capacity=capacity, convection=air,
        air_temperature=case.air.temperature, boundary_conditions=conditions, order=order,
        lumped_capacity=order == 1,
    )  # fmt: skip
    return {"problem": problem, "grid": grid, "boundaries": boundaries, "conductivity": described,
            "bodies": () if body is None else (body,)}  # fmt: skip


def _reservoir(simulation, name: str):
    """The reservoir temperature of a boundary part [K]: the DEM's own schedule, as the FEM's
    f(x, t) of the DEM's heat clock t while it ramps (the same at every point x), else its
    constant value."""
    stepper = simulation.heat.stepper
    if name == "punch":
        schedule = stepper.punch_schedule
    else:
        schedule = stepper.wall_schedules[simulation.scene.walls.names.index(name)]
    if schedule.ramp_time <= 0:
        return float(schedule.final)
    return _OnTheClock(schedule)


class _OnTheClock:
    """A DEM reservoir schedule T(t) as the FEM boundary's f(x, t) [K]."""

    def __init__(self, schedule) -> None:
        self.schedule = schedule

    def __call__(self, x, t):
        return self.schedule(t)


def _boundaries(case, simulation, state, conductance, mesh, conductivity, width, punch=None):
    """The punch's and walls' conditions: (conditions, metrics per part). ``conductivity``
    (n_elements, d, d) is the continuum's K, whose normal component the half-cell correction
    takes: the mean vertical K_zz for the uniform coefficients (as they always had), n·K̄·n
    with each facet's normal for the field as the contacts sit."""
    from coupling.boundary_field import boundary_field, part_rows
    from fem_reference import ImposedTemperature, Robin

    contacts = case.compare.boundary == "contacts"
    normal = float(np.mean(conductivity[:, -1, -1]))
    conditions, boundaries = {}, {}
    for name in ("punch", *state.walls.names):
        if name not in mesh.boundaries:
            continue
        reservoir = punch if name == "punch" and punch is not None else _reservoir(simulation, name)
        if contacts:
            coefficient = boundary_field(state, conductance, name, mesh, conductivity, width)
            contact_sum, perfect = coefficient.contact_sum, coefficient.perfect
            boundaries[name] = {**coefficient.summary(), "kind": "contacts"}
        else:
            robin = boundary_conductance(state, conductance, name, normal, _measure(mesh, name))
            coefficient, contact_sum, perfect = robin.coefficient, robin.contact_sum, robin.perfect
            boundaries[name] = {"kind": "uniform", "coefficient": coefficient, "perfect": perfect,
                                "contacts": contact_sum, "contact_sum": contact_sum,
                                "contact_count": int(np.count_nonzero(
                                    part_rows(state, conductance, name)))}  # fmt: skip
        if contact_sum == 0.0:
            continue  # no contact conducts: adiabatic
        conditions[name] = (
            ImposedTemperature(reservoir) if perfect else Robin(coefficient, reservoir)
        )
    return conditions, boundaries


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
            conductivity[nearest],
            capacity[nearest],
            air[nearest],
        )
    return conductivity, capacity, air


# ------------------------------------------------------------------ metrics
def _assemble_metrics(case, simulation, frozen, model, marched, diameter, width) -> dict:
    """Every number of the comparison except the verdict (module docstring)."""
    state, problem, grid = frozen.scene, model["problem"], model["grid"]
    # Every time in metrics.json is on the run's clock, as heat.csv's, the state files' and
    # the PVDs' (docs/state-format.md, One clock); heating_start is where the window opens.
    times, outputs = marched.run_times, simulation.heat_outputs
    cold, hot = case.particles.temperature, case.punch.temperature
    metrics = centre_errors(marched.dem_theta, marched.fem_theta, times)
    metrics["coarse_grained"] = nodal_errors(
        marched.dem_nodal, marched.fem_nodal, _unit_mass(problem), times
    )
    metrics["times"] = [float(t) for t in times]
    metrics["heating_start"] = float(marched.heating_start)
    names = list(simulation.heat.probes)
    metrics["probes"] = {
        "dem_theta": [[float(theta(row[f"T_{n}"], cold, hot)) for n in names] for row in outputs],
        "fem_theta": [] if marched.fem_probes is None else marched.fem_probes.tolist(),
    }
    fem_flow = [rates.get("punch") for rates in marched.fem_rates]
    metrics["punch_heat_flow"] = {
        "dem": [row["punch_heat_flow"] for row in outputs],
        "fem": fem_flow,
    }

    def delivered(k: int) -> float:
        heat = outputs[k]["reservoir_punch"] - outputs[0]["reservoir_punch"]
        if case.heat.radiation:
            # What the reservoirs radiated into the bed: the punch's, and the walls' (at the
            # bed's initial temperature, a small negative share).
            heat += outputs[k]["radiated"] - outputs[0]["radiated"]
        return heat

    per_time = []
    for k, t in enumerate(times):
        dem_heat, fem_heat = delivered(k), marched.fem_terms[k].get("punch", 0.0)
        per_time.append({"time": float(t), "dem": dem_heat, "fem": fem_heat,
                         "relative_difference": abs(fem_heat - dem_heat) / abs(dem_heat)
                         if dem_heat else None})  # fmt: skip
    metrics["punch_heat"] = {**{k: v for k, v in per_time[-1].items() if k != "time"},
                             "per_time": per_time}  # fmt: skip
    solver = marched.solver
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
            "stored": marched.fem_stored,
            "residual": marched.fem_residual,
            "terms": {k: [terms.get(k, 0.0) for terms in marched.fem_terms]
                      for k in marched.fem_terms[-1]},
        },
    }  # fmt: skip
    occupied = grid.particles > 0
    k_mean = float(np.mean(grid.conductivity[occupied][:, 0, 0]))
    if case.compare.conductivity == "virtual":
        k_mean *= model["conductivity"]["ratio"][0]  # K_xx, as the grid's estimate takes
    h_mean = float(np.mean(grid.air_exchange[occupied]))
    # h_a = 0 (no convection): √(K/h_a) is infinite, written as None.
    estimate = float(np.sqrt(k_mean / h_mean) / diameter) if h_mean > 0 else None
    metrics["regime"] = regime_numbers(
        state, marched.dem_theta, marched.fem_theta, times, diameter, width, estimate,
        contact_biot(state, frozen.contact),
    )  # fmt: skip
    final = metrics["regime"]["final"]
    metrics["penetration"] = {
        "dem_diameters": final["penetration_dem_diameters"],
        "fem_diameters": final["penetration_fem_diameters"],
        "continuum_estimate_diameters": estimate,
        "mean_diameter": diameter,
    }
    punch_t, air_t = case.punch.temperature, case.air.temperature
    emissivity = state.materials.materials[state.punch.material].emissivity
    h_radiation = emissivity * STEFAN_BOLTZMANN * (punch_t**2 + air_t**2) * (punch_t + air_t)
    h_convection = float(
        np.mean(simulation.heat.air_conductance / (4 * np.pi * state.bodies.radius**2))
    )
    metrics["radiation_over_convection"] = h_radiation / h_convection if h_convection > 0 else None
    metrics["radiation"] = bool(case.heat.radiation)
    return metrics


def _unit_mass(problem):
    """M = ∫ φ_i φ_j over the mesh (the L2 inner product of nodal vectors)."""
    from skfem import BilinearForm

    @BilinearForm
    def mass(u, v, w):
        return u * v

    return mass.assemble(problem.basis).tocsr()


# ------------------------------------------------------------------ output
def _describe(boundary: dict) -> str:
    if boundary["perfect"]:
        return "imposed T"
    mean = " mean" if boundary.get("kind") == "contacts" else ""
    return f"h{mean} = {boundary['coefficient']:.3g} {boundary.get('unit', '')}".rstrip()


def _write(run_dir: RunDirectory, problem, marched, metrics: dict, cold: float, hot: float) -> None:
    """``metrics.json``, ``fem/final.vtu`` and the FEM's time series ``fem/fem.pvd`` (one VTU
    an output: T [K], θ, the coarse-grained DEM θ and their difference), its times the
    run's clock as ``vtk/particles.pvd``'s (``Marched.run_times``), so that ParaView plays
    both models side by side."""
    from fem_reference import write_vtu
    from fem_reference.output import write_time_series

    path = Path(run_dir.path)
    fem, dem = marched.fem_nodal[-1], marched.dem_nodal[-1]
    write_vtu(path / "fem" / "final.vtu", problem, {
        "temperature": marched.solver.temperature, "theta": fem, "dem_theta": dem,
        "error": fem - dem,
    })  # fmt: skip
    write_time_series(path / "fem" / "fem.pvd", problem, marched.run_times, {
        "temperature": cold + marched.fem_nodal * (hot - cold), "theta": marched.fem_nodal,
        "dem_theta": marched.dem_nodal, "error": marched.fem_nodal - marched.dem_nodal,
    })  # fmt: skip
    write_metrics(path / "metrics.json", metrics)
