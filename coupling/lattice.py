"""DEM against FEM on a Bravais lattice between a hot and a cold wall (DESIGN.md, the
verification ladder; cases ``lattice_2d`` and ``lattice_3d``).

A lattice of touching equal spheres under the ``constant`` law, with no gravity and no
convection, is a finite-difference scheme of the continuum

    C ∂T/∂t = ∇·(K ∇T)   on the slab [0, L] × section,  T = T_hot at x = 0, T_cold at x = L,
    T = T_cold at t = 0, the other walls adiabatic,

so the DEM temperatures at the centres differ from the continuum's by O(d²) (plus the FEM's
own error, made negligible here: P2 on h = L/128 along the flow unless the case sets ``compare.mesh_size``).
:func:`compare_lattice` runs the DEM heat-only run of the case (:class:`dem.simulation.Simulation`),
derives K and C from its frozen state with :func:`coupling.homogenise.homogenise`, runs the
FEM of the slab with both ends imposed, and compares θ = (T − T_cold)/(T_hot − T_cold) at the
particle centres at every DEM heat output, with the metrics of
:func:`coupling.compare._metrics` (relative L2, relative L∞, mean absolute).

**K and C from the DEM state.** The homogenisation cells are two column pitches wide
(2d for the square and simple cubic lattices, 2a = √3·d for the triangular one, see
:func:`lattice_width`): every
cell then holds exactly two columns of sites and two gaps of contacts along x, so the sums
over a band of cells are exact lattice sums, with no incommensurability error of O(d/L).
Over the interior band (the cells holding no wall half-cell, all cells across the section)

    D = K_xx / C = Σ_band H l_x² / Σ_band m c_p,

exact for the lattice (the triangular lattice's mirror sites on the bottom and top walls
carry half capacity, :meth:`dem.packing.LatticeGeometry.capacity_weights`, and its
mirror-symmetric sample has the infinite lattice's D), and the FEM takes
C = Σ_band m c_p / (band length × sample section) and K = D·C, isotropic (the slab's
solution is one-dimensional: only K_xx enters). The
walls are perfectly conducting in both models: a lattice case's H_w is 2K·d^(dim−2), for
which :func:`coupling.homogenise.boundary_conductance` gives 1/h_w = 0.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from cases.loader import Case
from coupling.compare import ComparisonResult, _metrics
from coupling.homogenise import boundary_conductance, homogenise
from dem.build import build_scene
from dem.errors import InputError
from dem.packing import LatticeGeometry, lattice_geometry
from dem.rundir import RunDirectory
from dem.simulation import Simulation

__all__ = ["compare_lattice", "lattice_continuum", "lattice_width"]

#: FEM elements along the slab when the case leaves ``compare.mesh_size`` at 0.
ELEMENTS_ALONG = 128


def lattice_width(geometry: LatticeGeometry) -> float:
    """Side of the homogenisation cells commensurate with the lattice [m]: two column
    pitches, shrunk by 1/(32·max(sites)) so that no cell face falls on a contact midpoint
    (the square and cubic lattices have them at multiples of d, where the faces would be:
    round-off would assign them to either cell). The faces move back by at most pitch/32
    over the sample, less than the distance to the nearest site (d/2 square and cubic,
    0.42·a triangular): cell i holds the sites of columns 2i, 2i + 1 and the contacts whose
    midpoint lies from column 2i − 1's to column 2i + 1's."""
    return 2.0 * geometry.pitch * (1.0 - 1.0 / (32.0 * max(geometry.sites)))


def lattice_continuum(scene, conductance: np.ndarray, geometry: LatticeGeometry) -> dict:
    """K_xx, C and D = K_xx/C of a lattice state from its homogenised fields (module docstring).

    Parameters
    ----------
    scene : the lattice's scene (candidate table of touching pairs and walls)
    conductance : (n_candidates,) conductance of each row [W/K]
    geometry : the lattice (:func:`dem.packing.lattice_geometry`)

    Returns
    -------
    dict with ``conductivity`` K_xx [W/K in 2D, W/(m·K) in 3D], ``capacity`` C
    [J/(K·m²) in 2D, J/(K·m³) in 3D], ``diffusivity`` D [m²/s], ``width`` (cells) [m],
    ``band_cells`` (interior cells along x) and ``fields`` (the ContinuumFields).
    """
    width = lattice_width(geometry)
    fields = homogenise(scene, conductance, np.zeros(scene.bodies.count), width)
    columns = geometry.sites[0]
    # Cell i holds columns 2i, 2i+1 and the gaps (2i−1, 2i), (2i, 2i+1): interior when
    # 1 ≤ i and 2i + 1 ≤ columns − 1.
    band = np.arange(1, (columns - 2) // 2 + 1)
    if band.size == 0:
        raise InputError("lattice.columns", columns, "must be >= 4 for an interior cell")
    volume = width**scene.dim
    link_sum = float(fields.conductivity[band][..., 0, 0].sum()) * volume  # Σ H l_x² [W·m²/K]
    heat_capacity = float(fields.capacity[band].sum()) * volume  # Σ m c_p [J/K]
    section = geometry.section
    # The band holds 2 columns a cell: its length along x is 2 pitches a cell.
    capacity = heat_capacity / (band.size * 2.0 * geometry.pitch * section)
    diffusivity = link_sum / heat_capacity
    return {
        "conductivity": diffusivity * capacity,
        "capacity": capacity,
        "diffusivity": diffusivity,
        "width": width,
        "band_cells": int(band.size),
        "fields": fields,
    }


def compare_lattice(case: Case, run_dir: RunDirectory | None = None) -> ComparisonResult:
    """Run the DEM and the FEM of a lattice case and compare them (module docstring).

    Parameters
    ----------
    case : a case with ``particles.initial = "lattice"``, heat on, no punch
    run_dir : where the DEM writes, and ``metrics.json`` (None: nothing written)

    Raises
    ------
    InputError
        a case that is not a lattice case, or has no hot wall.
    """
    import skfem

    from fem_reference import HeatProblem, ImposedTemperature, Probes, TransientSolver

    if case.particles.initial != "lattice" or case.punch is not None or not case.heat.enabled:
        raise InputError(
            "particles.initial", case.particles.initial,
            "compare_lattice needs a lattice case ('lattice'), heat on and no punch",
        )  # fmt: skip
    if not case.box.hot_walls:
        raise InputError("box.hot_walls", [], "a lattice comparison needs a hot wall")
    across = {"left", "right"}
    sides = {"bottom", "top"} if case.dim == 2 else {"front", "back", "bottom", "top"}
    if not sides <= set(case.box.adiabatic) or across & set(case.box.adiabatic):
        raise InputError(
            "box.adiabatic", list(case.box.adiabatic),
            f"a lattice comparison (the slab's solution along x) needs {', '.join(sorted(sides))}"
            " adiabatic and left, right conducting",
        )  # fmt: skip
    timings: dict[str, float] = {}
    started = time.perf_counter()
    scene = build_scene(case)
    simulation = Simulation(case, scene, run_dir)
    frozen: dict = {}
    original_freeze = simulation.heat.freeze

    def capture(normal_force):  # the network the continuum is derived from
        network = original_freeze(normal_force)
        frozen["conductance"] = network.conductance.copy()
        return network

    simulation.heat.freeze = capture
    simulation.run()
    timings["dem"] = time.perf_counter() - started
    if "conductance" not in frozen:
        raise RuntimeError("the DEM run never froze its network: nothing to compare from")

    started = time.perf_counter()
    lattice = case.lattice
    geometry = lattice_geometry(lattice.kind, lattice.columns, lattice.rows, scene.box)
    continuum = lattice_continuum(scene, frozen["conductance"], geometry)
    boundaries = {}
    for name in ("left", "right"):
        robin = boundary_conductance(scene, frozen["conductance"], name, continuum["conductivity"])
        boundaries[name] = {"perfect": robin.perfect, "coefficient": robin.coefficient,
                            "contacts": robin.contact_sum}  # fmt: skip

    box = scene.box
    length = float(box[0])
    mesh_size = case.compare.mesh_size or length / ELEMENTS_ALONG
    along = np.linspace(0.0, length, max(2, int(np.ceil(length / mesh_size))) + 1)
    # The slab's walls across the flow are adiabatic and K, C uniform: its solution is the
    # solution along x alone, so the slab is meshed along x (a line mesh; the same field
    # in 2D and 3D, and no elements stretched L/128 by the section).
    mesh = skfem.MeshLine(along).with_boundaries(
        {"left": lambda x: np.isclose(x[0], 0.0), "right": lambda x: np.isclose(x[0], length)}
    )
    temperature = dict(zip(scene.walls.names, scene.walls.temperature.tolist(), strict=True))
    conditions = {
        name: ImposedTemperature(temperature[name])
        for name in ("left", "right")
        if name not in case.box.adiabatic
    }
    problem = HeatProblem(
        mesh, continuum["conductivity"], capacity=continuum["capacity"],
        boundary_conditions=conditions, order=case.compare.element_order,
    )  # fmt: skip
    crank_nicolson = case.heat.integrator == "crank_nicolson"
    # The DEM's own scheme and start-up (backward-Euler steps before Crank–Nicolson), so both
    # share the time discretisation.
    startup = simulation.heat.stepper.parameters.startup_steps if crank_nicolson else 0
    solver = TransientSolver(
        problem, case.heat.dt, theta=0.5 if crank_nicolson else 1.0,
        initial=case.particles.temperature, startup_steps=startup,
    )  # fmt: skip
    probes = Probes(problem, scene.bodies.position[:, :1])
    cold = case.particles.temperature
    span = case.box.hot_temperature - cold
    outputs = simulation.heat_outputs
    start_time = outputs[0]["time"]
    times, dem_theta, fem_theta = [], [], []
    for row in outputs:
        target = row["time"] - start_time
        while solver.time < target - 1e-9:
            solver.step()
        times.append(target)
        dem_theta.append((row["temperature"] - cold) / span)
        fem_theta.append((probes(solver.temperature) - cold) / span)
    timings["fem"] = time.perf_counter() - started
    dem_theta, fem_theta = np.array(dem_theta), np.array(fem_theta)

    metrics = _metrics(dem_theta, fem_theta, times)
    metrics["max_absolute"] = float(np.abs(fem_theta[-1] - dem_theta[-1]).max())
    metrics["lattice"] = {
        "kind": lattice.kind,
        "columns": lattice.columns,
        "sites": list(geometry.sites),
        "spacing": geometry.spacing,
        "conductivity": continuum["conductivity"],
        "capacity": continuum["capacity"],
        "diffusivity": continuum["diffusivity"],
        "case_conductivity": lattice.conductivity,
        "case_capacity": lattice.capacity,
        "dimensionless_time": float(times[-1] * continuum["diffusivity"] / length**2),
    }
    metrics["boundaries"] = boundaries
    metrics["parameters"] = {
        "mesh_size": float(along[1] - along[0]),
        "element_order": case.compare.element_order,
        "width": continuum["width"],
        "elements": int(mesh.t.shape[1]),
    }
    metrics["timings"] = timings
    if run_dir is not None:
        (Path(run_dir.path) / "metrics.json").write_text(
            json.dumps(metrics, indent=2, default=float) + "\n"
        )
    return ComparisonResult(np.array(times), dem_theta, fem_theta, metrics, timings)
