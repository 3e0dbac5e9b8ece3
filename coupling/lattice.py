"""DEM against FEM on a Bravais lattice between a hot and a cold wall (DESIGN.md, the
verification ladder; cases ``lattice_2d`` and ``lattice_3d``).

A lattice of touching equal spheres under the ``constant`` law, with no gravity and no
convection, is a finite-difference scheme of the continuum

    C ∂T/∂t = ∇·(K ∇T)   on the slab [0, L] × section,  T = T_hot at x = 0, T_cold at x = L,
    T = T_cold at t = 0, the other walls adiabatic,

so the DEM temperatures at the centres differ from the continuum's by O(d²) (plus the FEM's
own error, made negligible here: P2 on h = L/128 along the flow unless the case sets ``compare.mesh_size``).
:func:`compare_lattice` runs the DEM heat-only run of the case
(:func:`coupling.pipeline.run_dem`), derives K and C from its frozen network with
:func:`coupling.homogenise.homogenise`, runs the FEM of the slab with both ends imposed
(:func:`coupling.pipeline.march`, the march every comparison shares), and compares
θ = (T − T_cold)/(T_hot − T_cold) at the particle centres at every DEM heat output
(:func:`coupling.metrics.centre_errors`: relative L2, relative L∞, mean absolute).

**The verdict** (:func:`coupling.verdict.verdict`) needs the convergence the lattice is
there to show: the same case is also compared at coarser lattices — the columns halved, then
halved again, each at least :data:`MIN_COLUMNS` — with K and C held fixed (``[lattice]``),
and the fitted orders of the relative L2 and of the largest |Δθ| over those levels
(``lattice.order``) are checked against ``compare.min_order``, beside the largest |Δθ|
against ``compare.max_absolute`` and the case's relative L2, L∞ and mean |Δθ| tolerances.
A lattice has no regime to report: the whole slab heats.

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

import copy
import dataclasses
import time
from pathlib import Path

import numpy as np

from cases.loader import Case, parse_case
from cases.schema import SECTIONS
from coupling.compare import ComparisonResult, scene_facts
from coupling.homogenise import boundary_conductance, homogenise
from coupling.metrics import centre_errors, fitted_order, units_table, write_metrics
from coupling.pipeline import march, run_dem
from coupling.verdict import verdict
from dem.errors import InputError
from dem.packing import LatticeGeometry, lattice_geometry
from dem.rundir import RunDirectory

__all__ = ["MIN_COLUMNS", "compare_lattice", "lattice_continuum", "lattice_width", "refined"]

#: FEM elements along the slab when the case leaves ``compare.mesh_size`` at 0.
ELEMENTS_ALONG = 128
#: The coarsest lattice of the order fit (``lattice_continuum`` needs an interior cell).
MIN_COLUMNS = 4
#: Refinement levels of the order fit, the case's own the finest.
ORDER_LEVELS = 3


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


def refined(case: Case, columns: int) -> Case:
    """The same lattice case with ``lattice.columns = columns``: its resolved tables with the
    keys derived from the lattice (particle count and radii, H and H_w, the lengths
    proportional to R) dropped so that the loader derives them again, K and C kept."""
    tables = copy.deepcopy(case.resolved)
    tables["lattice"]["columns"] = int(columns)
    for section, (spec, _, _) in SECTIONS.items():
        for f in dataclasses.fields(spec):
            if f.metadata.get("derived") and section in tables:
                tables[section].pop(f.name, None)
    tables["heat"].pop("constant_conductance", None)  # set by lattice.conductivity
    import tomli_w

    return parse_case(tomli_w.dumps(tables), source=case.source, name=case.case.name)


def compare_lattice(
    case: Case, run_dir: RunDirectory | None = None, *, order_levels: int = ORDER_LEVELS
) -> ComparisonResult:
    """Run the DEM and the FEM of a lattice case, compare them, and give the verdict
    (module docstring).

    Parameters
    ----------
    case : a case with ``particles.initial = "lattice"``, heat on, no punch
    run_dir : where the DEM writes, and ``metrics.json`` (None: nothing written)
    order_levels : lattices in the order fit, the case's own the finest (1: no fit, the
        order checks then fail as not computable)

    Raises
    ------
    InputError
        a case that is not a lattice case, or has no hot wall.
    """
    _check_lattice_case(case)
    run = _lattice_run(case, run_dir)
    levels = [case.lattice.columns]
    errors = [(run["metrics"]["final"]["relative_l2"], run["metrics"]["max_absolute"])]
    started = time.perf_counter()
    columns = case.lattice.columns // 2
    while len(levels) < order_levels and columns >= MIN_COLUMNS:
        coarse = _lattice_run(refined(case, columns), None)["metrics"]
        levels.insert(0, columns)
        errors.insert(0, (coarse["final"]["relative_l2"], coarse["max_absolute"]))
        columns //= 2
    metrics = run["metrics"]
    metrics["timings"]["order_levels"] = time.perf_counter() - started
    l2, largest = zip(*errors, strict=True) if errors else ((), ())
    metrics["lattice"]["levels"] = {"columns": levels, "relative_l2": list(l2),
                                    "max_absolute": list(largest)}  # fmt: skip
    metrics["lattice"]["order"] = {
        "relative_l2": fitted_order(levels, l2),
        "max_absolute": fitted_order(levels, largest),
    }
    metrics["verdict"] = verdict(metrics, case)
    metrics["units"] = units_table(case.dim)
    metrics["run_id"] = getattr(run_dir, "run_id", None)
    if run_dir is not None:
        write_metrics(Path(run_dir.path) / "metrics.json", metrics)
    return ComparisonResult(run["times"], run["dem_theta"], run["fem_theta"], metrics,
                            metrics["timings"])  # fmt: skip


def _check_lattice_case(case: Case) -> None:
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


def _lattice_run(case: Case, run_dir: RunDirectory | None) -> dict:
    """One lattice: the DEM, the continuum of its frozen network, the FEM, the metrics."""
    import skfem

    from fem_reference import HeatProblem, ImposedTemperature

    dem = run_dem(case, run_dir)
    simulation, frozen = dem.simulation, dem.frozen
    timings = dict(dem.timings)
    started = time.perf_counter()
    scene = frozen.scene
    lattice = case.lattice
    geometry = lattice_geometry(lattice.kind, lattice.columns, lattice.rows, scene.box)
    continuum = lattice_continuum(scene, frozen.conductance, geometry)
    boundaries = {}
    for name in ("left", "right"):
        robin = boundary_conductance(scene, frozen.conductance, name, continuum["conductivity"])
        boundaries[name] = {"kind": "uniform", "perfect": robin.perfect,
                            "coefficient": robin.coefficient, "contacts": robin.contact_sum}  # fmt: skip

    length = float(scene.box[0])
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
    marched = march(
        problem, simulation, initial=case.particles.temperature,
        centres=scene.bodies.position[:, :1], cold=case.particles.temperature,
        hot=case.box.hot_temperature,
    )  # fmt: skip
    timings["fem"] = time.perf_counter() - started
    times, dem_theta, fem_theta = marched.times, marched.dem_theta, marched.fem_theta

    metrics = centre_errors(dem_theta, fem_theta, marched.run_times)  # the run's clock
    metrics["times"] = [float(t) for t in marched.run_times]
    metrics["heating_start"] = float(marched.heating_start)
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
    # Held particles, or no heat beyond the hot wall's first column: nothing to compare.
    metrics["scene"] = scene_facts(simulation, frozen, dem_theta[-1])
    metrics["parameters"] = {
        "mesh_size": float(along[1] - along[0]),
        "element_order": case.compare.element_order,
        "width": continuum["width"],
        "elements": int(mesh.t.shape[1]),
        "dt": case.heat.dt,
        "integrator": case.heat.integrator,
    }
    metrics["timings"] = timings
    return {"metrics": metrics, "times": times, "dem_theta": dem_theta, "fem_theta": fem_theta}
