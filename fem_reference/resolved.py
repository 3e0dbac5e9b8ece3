"""Particle-resolved conduction: spheres touching through flat Hertz contact patches.

Axisymmetric models in the meridian half-plane (r, z), r ≥ 0, of N equal spheres of radius
R centred on the axis, each pair touching through a flat circular patch of radius a (the
Hertz contact radius): sphere i is the ball of radius R truncated by the patch planes,
which lie d = √(R² − a²) from its centre, so neighbouring centres are 2d apart. Optional
end patches of radius a_w (a sphere pressed on a wall) carry imposed temperatures; without
them the chain's ends are free poles. The solids conduct (K = λ), may lose heat by
convection h on their curved surfaces (Robin), and the patches are perfect (continuity of
T and flux: the two truncated balls share the patch as an interior part of one mesh).

These models test the DEM's two assumptions (DESIGN.md, Heat):

- H_c = 2λa, the conductance of two half-spaces joined through a disc of radius a, valid as
  a/R → 0: :func:`relaxation_conductance` gives the resolved H_eff = Q/(T̄₁ − T̄₂), T̄ the
  *volume mean* temperatures, in the quasi-steady relaxation of two isolated spheres (the
  slowest mode of the generalised eigenproblem A φ = μ M φ, where Q/(T̄₁ − T̄₂) is the
  same at every instant: H_eff = μ·E₁/(T̄₁ − T̄₂), E₁ = ∫_{sphere 1} C φ). Its leading
  correction, derived in docs/validation.md, is :func:`conductance_correction`.
- one temperature per particle (Biot ≪ 1): :class:`ResolvedChain` runs the transient of
  the resolved chain and reports each sphere's volume-mean temperature and each contact's
  heat flow, to be set against a lumped chain.

Named parts of the mesh (1-based, spheres numbered up the axis): subdomains ``sphere_i``;
boundaries ``surface_i`` (sphere i's curved surface), ``contact_i`` (the patch between
spheres i and i+1, interior), ``end_low`` / ``end_high`` (the end patches) and ``axis``
(r = 0, no condition needed: the 2πr weight vanishes). The mesh is refined to
``rim_size`` at every patch rim, where the temperature gradient is singular (r^(−1/2), a
mixed-condition edge), the size growing linearly as ``rim_size + growth·dist`` up to
``max_size``. The default rim size is a/1000, not the a/20 first asked for: H_eff's error
is first order in the rim size (a/20: 0.3–0.5 %; a/1000: under 0.02 %), and the graded
mesh grows only like ln(1/rim_size) (docs/fem.md).
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse.linalg as spla

from cases.errors import InputError
from fem_reference.boundary import ImposedTemperature, Robin
from fem_reference.heat import HeatProblem
from fem_reference.meshing import check_element_count, gmsh_session, load_mesh, write_mesh
from fem_reference.transient import TransientSolver

__all__ = [
    "ChainHistory",
    "ChainMesh",
    "ResolvedChain",
    "conductance_correction",
    "relaxation_conductance",
    "sphere_chain_mesh",
]


@dataclass
class ChainMesh:
    """A meshed chain of spheres (module docstring).

    Attributes
    ----------
    mesh : skfem.MeshTri1            meridian (r, z) [m]
    count : int                      N spheres
    radius : float                   R [m]
    contact_radius : float           a [m]
    end_contact_radius : float|None  a_w [m], None for free ends
    centres : ndarray (N,)           z of the sphere centres [m]
    """

    mesh: object
    count: int
    radius: float
    contact_radius: float
    end_contact_radius: float | None
    centres: np.ndarray

    @property
    def spheres(self) -> list[str]:
        return [f"sphere_{i + 1}" for i in range(self.count)]


def sphere_chain_mesh(
    count: int,
    radius: float,
    contact_radius: float,
    *,
    end_contact_radius: float | None = None,
    rim_size: float | None = None,
    growth: float = 0.2,
    max_size: float | None = None,
    path: str | Path | None = None,
) -> ChainMesh:
    """Mesh N spheres on the axis touching through flat patches (module docstring).

    Parameters
    ----------
    count : int                     N ≥ 1 (N = 1 needs end patches)
    radius : float                  R [m]
    contact_radius : float          a [m], 0 < a < R
    end_contact_radius : float      a_w [m] of the end patches; None: free poles
    rim_size : float                element size at the patch rims [m]; default a/1000
    growth : float                  size increase per unit distance from the nearest rim, > 0
    max_size : float                largest element size [m]; default R/8
    path : path                     where to write the MSH 4.1 file (default: temporary)

    Raises
    ------
    InputError
        for a count, radius, contact radius or size out of range, or a mesh too large
        for the memory.
    """
    if int(count) != count or count < 1 or (count == 1 and end_contact_radius is None):
        raise InputError("count", count, "needs ≥ 2 spheres, or 1 with end patches")
    if not (math.isfinite(radius) and radius > 0):
        raise InputError("radius", radius, "must be a positive length in m")
    for name, value in (
        ("contact_radius", contact_radius),
        ("end_contact_radius", end_contact_radius),
    ):
        if value is not None and not (math.isfinite(value) and 0 < value <= 0.5 * radius):
            raise InputError(name, value, f"must be in (0, R/2 = {0.5 * radius}] m")
    # The a/20 resolves the patch but leaves 0.3–0.5 % in H_eff: the error is
    # first order in the size of the elements touching the rim (the r^(-1/2) singularity),
    # and the linear grading makes a finer rim cheap (elements grow like ln(1/rim_size)).
    rim_size = contact_radius / 1000 if rim_size is None else rim_size
    max_size = radius / 8 if max_size is None else max_size
    if not (math.isfinite(rim_size) and 0 < rim_size <= max_size):
        raise InputError("rim_size", rim_size, f"must be in (0, max_size = {max_size}] m")
    if not (math.isfinite(growth) and growth > 0):
        raise InputError("growth", growth, "must be positive")
    # Elements of a mesh graded as h = h_rim + g·ρ around each rim: ∫ 2πρ dρ / (0.433 h²)
    # ≈ (2π / 0.433 g²)·ln(h_max / h_rim) per rim, plus the bulk at h_max.
    rims = 2 * (count - 1) + (2 if end_contact_radius is not None else 0)
    graded = rims * 2 * math.pi / (0.433 * growth**2) * math.log(max_size / rim_size + 1)
    bulk = count * 0.5 * math.pi * radius**2 / (0.433 * max_size**2)
    field, value = ("growth", growth) if graded > bulk else ("max_size", max_size)
    check_element_count(graded + bulk, 2, field, value)

    unit = float(radius)
    a, a_w = (
        contact_radius / unit,
        None if end_contact_radius is None else end_contact_radius / unit,
    )
    gap = math.sqrt(1.0 - a * a)
    centres = 2.0 * gap * np.arange(count)
    with tempfile.TemporaryDirectory() as folder:
        target = Path(path) if path is not None else Path(folder) / "chain.msh"
        with gmsh_session("chain") as gmsh:
            rim_points = _build_chain(gmsh, centres, a, a_w, gap)
            _rim_size_field(gmsh, rim_points, rim_size / unit, growth, max_size / unit)
            gmsh.model.mesh.generate(2)
            write_mesh(gmsh, target, scale=unit)
        mesh = load_mesh(target)
    return ChainMesh(mesh, int(count), float(radius), float(contact_radius),
                     end_contact_radius, centres * unit)  # fmt: skip


def _build_chain(gmsh, centres, a, a_w, gap) -> list[int]:
    """Points, arcs and patch lines of the chain (R = 1), with the physical groups.

    Each sphere's meridian is a loop, counter-clockwise: up the lower patch (or from the
    lower pole), the arc to the equator and on to the upper rim (two arcs: the geo kernel's
    arcs must stay below π), back along the upper patch to the axis, down the axis.
    Neighbours share their patch line, so the mesh is conforming across each contact.
    """
    geo = gmsh.model.geo
    count = len(centres)
    wall_gap = None if a_w is None else math.sqrt(1.0 - a_w * a_w)
    rims, groups = [], {"axis": []}
    shared = None  # (axis point, rim point, line) of the patch below the current sphere
    for i, centre in enumerate(centres):
        centre_point = geo.addPoint(0.0, centre, 0.0)
        equator = geo.addPoint(1.0, centre, 0.0)
        if i == 0:
            if a_w is None:
                bottom = geo.addPoint(0.0, centre - 1.0, 0.0)
                low_rim, low_line = bottom, None
            else:
                bottom = geo.addPoint(0.0, centre - wall_gap, 0.0)
                low_rim = geo.addPoint(a_w, centre - wall_gap, 0.0)
                low_line = geo.addLine(bottom, low_rim)
                groups["end_low"] = [low_line]
                rims.append(low_rim)
        else:
            bottom, low_rim, low_line = shared
        if i < count - 1:
            top = geo.addPoint(0.0, centre + gap, 0.0)
            high_rim = geo.addPoint(a, centre + gap, 0.0)
            high_line = geo.addLine(top, high_rim)
            groups[f"contact_{i + 1}"] = [high_line]
            rims.append(high_rim)
            shared = (top, high_rim, high_line)
        elif a_w is not None:
            top = geo.addPoint(0.0, centre + wall_gap, 0.0)
            high_rim = geo.addPoint(a_w, centre + wall_gap, 0.0)
            high_line = geo.addLine(top, high_rim)
            groups["end_high"] = [high_line]
            rims.append(high_rim)
        else:
            top = geo.addPoint(0.0, centre + 1.0, 0.0)
            high_rim, high_line = top, None
        lower_arc = geo.addCircleArc(low_rim, centre_point, equator)
        upper_arc = geo.addCircleArc(equator, centre_point, high_rim)
        axis = geo.addLine(top, bottom)
        loop = ([low_line] if low_line is not None else []) + [lower_arc, upper_arc]
        loop += ([-high_line] if high_line is not None else []) + [axis]
        surface = geo.addPlaneSurface([geo.addCurveLoop(loop)])
        groups[f"surface_{i + 1}"] = [lower_arc, upper_arc]
        groups["axis"].append(axis)
        groups.setdefault("spheres", []).append(surface)
    geo.synchronize()
    for i, surface in enumerate(groups.pop("spheres")):
        gmsh.model.addPhysicalGroup(2, [surface], name=f"sphere_{i + 1}")
    for name, curves in groups.items():
        gmsh.model.addPhysicalGroup(1, curves, name=name)
    return rims


def _rim_size_field(gmsh, rims: list[int], rim_size: float, growth: float, max_size: float) -> None:
    field = gmsh.model.mesh.field
    gmsh.option.setNumber("Mesh.MeshSizeMax", max_size)
    gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
    gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
    distance = field.add("Distance")
    field.setNumbers(distance, "PointsList", rims)
    size = field.add("MathEval")
    field.setString(size, "F", f"min({max_size!r}, {rim_size!r} + {growth!r} * F{distance})")
    field.setAsBackgroundMesh(size)


def conductance_correction(ratio: float | np.ndarray) -> float | np.ndarray:
    """Leading-order correction of the relaxation conductance of two equal spheres.

    H_eff / (2λa) − 1 ≈ −(ε/π)·(ln(1/(2ε)) − 4/5), ε = a/R (docs/validation.md: the
    Legendre-series solution of a sphere fed through a small isothermal cap, with the
    volume-mean temperature, and the flat patch's shift of the isothermal surface).
    """
    ratio = np.asarray(ratio, dtype=np.float64)
    return -(ratio / np.pi) * (np.log(1.0 / (2.0 * ratio)) - 0.8)


def relaxation_conductance(
    chain: ChainMesh, conductivity: float, capacity: float, order: int = 2
) -> float:
    """H_eff = Q/(T̄₁ − T̄₂) [W/K] of two isolated spheres in quasi-steady relaxation.

    Parameters
    ----------
    chain : ChainMesh       two spheres, free ends
    conductivity : float    λ [W/(m·K)]
    capacity : float        ρ c_p [J/(m³·K)] (H_eff does not depend on it; the mode does)
    order : int             element order
    """
    if chain.count != 2 or chain.end_contact_radius is not None:
        raise InputError("chain", chain.count, "the relaxation conductance needs two free spheres")
    problem = HeatProblem(
        chain.mesh, conductivity, capacity=capacity, order=order, axisymmetric=True
    )
    volumes = [problem.subdomain_vector(name) for name in chain.spheres]
    # The lumped estimate μ ≈ 2·2λa/C_sphere puts the shift between the constant mode (0)
    # and the relaxation mode; the next mode (a sphere's own) is ~10³ times faster.
    estimate = 4 * conductivity * chain.contact_radius / (capacity * volumes[0].sum())
    values, vectors = spla.eigsh(
        problem.stiffness.tocsc(), k=2, M=problem.mass.tocsc(), sigma=-0.5 * estimate, which="LM"
    )
    mode = vectors[:, int(np.argmax(values))]
    rate = float(values.max())
    heat = capacity * float(volumes[0] @ mode)  # E₁ = ∫_{sphere 1} C φ (uniform C)
    difference = float(volumes[0] @ mode / volumes[0].sum() - volumes[1] @ mode / volumes[1].sum())
    return rate * heat / difference


@dataclass
class ChainHistory:
    """Outputs of a resolved chain run.

    Attributes
    ----------
    time : ndarray (n_t,)                   [s], the start included
    mean_temperature : ndarray (n_t, N)     volume mean of each sphere [K]
    contact_heat_flow : ndarray (n_t, N−1)  heat flow from sphere i to i+1 over the step
                                            ending at each time (NaN at the start) [W]
    """

    time: np.ndarray
    mean_temperature: np.ndarray
    contact_heat_flow: np.ndarray

    def conductance(self) -> np.ndarray:
        """Q/(T̄₁ − T̄₂) of the first contact at each time [W/K] (step-average of the
        difference), the resolved H_eff in a relaxation run."""
        difference = self.mean_temperature[:, 0] - self.mean_temperature[:, 1]
        average = 0.5 * (difference[1:] + difference[:-1])
        return np.concatenate([[np.nan], self.contact_heat_flow[1:, 0] / average])


class ResolvedChain:
    """The transient heat model of a meshed chain.

    Parameters
    ----------
    chain : ChainMesh
    conductivity : float              λ [W/(m·K)]
    capacity : float                  ρ c_p [J/(m³·K)]
    convection : float                h on the curved surfaces [W/(m²·K)], ≥ 0 (0: adiabatic)
    air_temperature : float           T_a [K] of the convection
    end_temperatures : (low, high)    imposed on the end patches [K] (numbers or functions
                                      of time); needs end patches
    order : int                       1 or 2
    """

    def __init__(
        self,
        chain: ChainMesh,
        conductivity: float,
        capacity: float,
        *,
        convection: float = 0.0,
        air_temperature: float = 293.15,
        end_temperatures: tuple | None = None,
        order: int = 2,
    ) -> None:
        conditions = {}
        if convection:
            for i in range(chain.count):
                conditions[f"surface_{i + 1}"] = Robin(convection, air_temperature)
        if end_temperatures is not None:
            if chain.end_contact_radius is None:
                raise InputError(
                    "end_temperatures", end_temperatures, "the chain has no end patches"
                )
            conditions["end_low"] = ImposedTemperature(end_temperatures[0])
            conditions["end_high"] = ImposedTemperature(end_temperatures[1])
        self.chain = chain
        self.capacity = capacity
        self.problem = HeatProblem(chain.mesh, conductivity, capacity=capacity, order=order,
                                   axisymmetric=True, boundary_conditions=conditions)  # fmt: skip
        self.volumes = np.array([self.problem.subdomain_vector(s) for s in chain.spheres])

    def initial_field(self, temperatures) -> np.ndarray:
        """Nodal field uniform in each sphere (N,) [K] (the mean of two on a shared patch)."""
        temperatures = np.broadcast_to(
            np.asarray(temperatures, dtype=np.float64), (self.chain.count,)
        )
        total, weight = np.zeros(self.problem.n_dofs), np.zeros(self.problem.n_dofs)
        for name, value in zip(self.chain.spheres, temperatures, strict=True):
            dofs = self.problem.basis.get_dofs(elements=self.chain.mesh.subdomains[name]).all()
            total[dofs] += value
            weight[dofs] += 1.0
        return total / weight

    def means(self, temperature: np.ndarray) -> np.ndarray:
        """Volume-mean temperature of each sphere (N,) [K]."""
        return self.volumes @ temperature / self.volumes.sum(axis=1)

    def run(self, initial, dt: float, steps: int, *, theta: float = 0.5,
            startup_steps: int = 4, every: int = 1) -> ChainHistory:  # fmt: skip
        """Advance from sphere temperatures ``initial`` (N,) [K] for ``steps`` steps of ``dt``.

        Contact heat flows come from each sphere's energy balance, summed up the chain:
        Q_{k→k+1} = Σ_{i≤k} (−ΔE_i/Δt + surface_i) + end_low, with E_i = ∫_{sphere i} C T
        and the surface and end terms the step's heat flows into the domain.
        """
        solver = TransientSolver(self.problem, dt, theta=theta, initial=self.initial_field(initial),
                                 startup_steps=startup_steps)  # fmt: skip
        energies = self.capacity * self.volumes  # uniform C: E_i = C·∫_i T
        times, means, flows = (
            [solver.time],
            [self.means(solver.temperature)],
            [np.full(self.chain.count - 1, np.nan)],
        )
        previous = energies @ solver.temperature

        def observe(current: TransientSolver) -> None:
            nonlocal previous
            energy = energies @ current.temperature
            balance = -(energy - previous) / dt
            for i in range(self.chain.count):
                balance[i] += current.rates.get(f"surface_{i + 1}", 0.0)
            balance[0] += current.rates.get("end_low", 0.0)
            previous = energy
            if current.steps % every == 0:
                times.append(current.time)
                means.append(self.means(current.temperature))
                flows.append(np.cumsum(balance)[:-1])

        solver.run(steps, observer=observe, every=1)
        return ChainHistory(np.array(times), np.array(means), np.array(flows))
