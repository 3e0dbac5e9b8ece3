"""The continuum heat model: assembly, boundary conditions, steady solutions, heat flows.

Solves (DESIGN.md, "The continuum reference"; forms in :mod:`fem_reference.forms`)::

    C ∂T/∂t = ∇·(K ∇T) + h_a (T_a − T) + s

with Lagrange P1 or P2 elements on triangles (2D, or the meridian plane (r, z) of an
axisymmetric body) or tetrahedra (3D), and one boundary condition per named boundary part
(:mod:`fem_reference.boundary`). After assembly the semi-discrete system is::

    M Ṫ + A T = F(t),    A = conduction + convection + Robin,
                         F = h_a T_a + s + Σ_Robin ∫H·T_r(x, t)φ + Σ_flux ∫q(x, t)φ

with imposed temperatures T_D = g(t) eliminated. Time stepping is in
:mod:`fem_reference.transient`.

Heat flows (W, positive into the domain). On an imposed-temperature part the heat flow is
the *discrete reaction*: the residual r = M Ṫ + A T − F at that part's degrees of freedom,
summed — the flux the weak form omitted where the test functions were removed, so that
Σ over every term closes the energy balance to round-off. A degree of freedom shared by
two imposed-temperature parts belongs to the first one in the order the conditions were
given. On Robin, flux and adiabatic parts the heat flow is the boundary integral of the
condition (``robin_heat_flow``, from the part's assembled vector ∫ H φ_i).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from skfem import (
    CellBasis,
    ElementLineP1,
    ElementLineP2,
    ElementTetP1,
    ElementTetP2,
    ElementTriP1,
    ElementTriP2,
    FacetBasis,
    MeshLine1,
    MeshTet1,
    MeshTri1,
)

from cases.errors import InputError
from fem_reference import forms
from fem_reference.boundary import (
    BoundaryCondition,
    ImposedFlux,
    ImposedTemperature,
    Robin,
    check_conditions,
    evaluate,
)
from fem_reference.fields import ScalarField, TensorField, conductivity_at_points, scalar_at_points
from fem_reference.solvers import LinearSolver, SolverOptions

__all__ = ["HeatProblem", "SteadyState"]

_ELEMENTS = {
    (MeshLine1, 1): ElementLineP1,
    (MeshLine1, 2): ElementLineP2,
    (MeshTri1, 1): ElementTriP1,
    (MeshTri1, 2): ElementTriP2,
    (MeshTet1, 1): ElementTetP1,
    (MeshTet1, 2): ElementTetP2,
}

#: Names of the volumetric terms in the heat-flow mappings (boundary parts use their names).
CONVECTION, SOURCE = "convection", "source"


@dataclass
class SteadyState:
    """A steady solution.

    Attributes
    ----------
    temperature : ndarray (n_dofs,)     [K]
    heat_flows : dict name -> float     heat flow into the domain [W] of each boundary part
                                        with a condition, ``"convection"`` and ``"source"``
    residual : float                    Σ heat_flows [W]: 0 up to the solver's error
    """

    temperature: np.ndarray
    heat_flows: dict[str, float]
    residual: float


class HeatProblem:
    """The assembled heat model on a mesh.

    Parameters
    ----------
    mesh : skfem MeshTri1, MeshTet1 (or MeshLine1)
        Coordinates in m; named boundary parts in ``mesh.boundaries`` (see
        :func:`fem_reference.meshing.load_mesh` for gmsh meshes).
    conductivity : tensor field (:mod:`fem_reference.fields`)
        K [W/(m·K)]; in 2D a sheet conductance [W/K]. Symmetric positive semi-definite.
    capacity : scalar field
        C = ρ c_p [J/(m³·K)] (per area in 2D), > 0.
    convection : scalar field
        h_a [W/(m³·K)] (per area in 2D), ≥ 0.
    air_temperature : scalar field
        T_a [K].
    source : scalar field
        s [W/m³] (per area in 2D).
    boundary_conditions : mapping part name -> condition
        Parts left out are adiabatic.
    order : int
        1 (P1) or 2 (P2).
    axisymmetric : bool
        The mesh is the meridian half-plane (r, z), r = x[0] ≥ 0, of a body of revolution:
        every integral carries 2πr (volumes in m³, heat flows in W). The axis needs no
        condition (the weight vanishes there).
    lumped_capacity : bool
        Row-sum lumping of the capacity matrix (P1 only: P2's vertex rows sum to zero).
        Where a step's diffusion length √(KΔt/C) is far below the element size, the
        consistent P1 capacity undershoots next to a suddenly heated boundary (tens of
        kelvin on the punch case); the lumped one keeps the discrete maximum principle
        (with the acute meshes gmsh makes). The stored heat is ∫CT either way.

    Raises
    ------
    InputError
        ``order``, ``mesh``, ``conductivity``, ``capacity``, ``convection``,
        ``air_temperature``, ``source``, ``boundary_conditions[...]`` for bad values.
    """

    def __init__(
        self,
        mesh,
        conductivity: TensorField,
        *,
        capacity: ScalarField = 1.0,
        convection: ScalarField = 0.0,
        air_temperature: ScalarField = 0.0,
        source: ScalarField = 0.0,
        boundary_conditions: Mapping[str, BoundaryCondition] | None = None,
        order: int = 1,
        axisymmetric: bool = False,
        lumped_capacity: bool = False,
    ) -> None:
        if order not in (1, 2):
            raise InputError("order", order, "must be 1 (P1) or 2 (P2)")
        if lumped_capacity and order != 1:
            raise InputError(
                "lumped_capacity", lumped_capacity, "needs P1 elements (P2's vertex rows sum to 0)"
            )
        element = _ELEMENTS.get((type(mesh), order))
        if element is None:
            raise InputError(
                "mesh", type(mesh).__name__, "must be a MeshLine1, MeshTri1 or MeshTet1"
            )
        if axisymmetric and (mesh.dim() != 2 or mesh.p[0].min() < -1e-12 * np.ptp(mesh.p[0])):
            raise InputError("mesh", "axisymmetric", "needs a 2D mesh of the half-plane r = x ≥ 0")
        self.mesh = mesh
        self.dim = mesh.dim()
        self.order = order
        self.axisymmetric = axisymmetric
        self.conditions = dict(boundary_conditions or {})
        self.conductivity = conductivity  # as given: the probes' flux samples it
        check_conditions(self.conditions, mesh.boundaries or {})
        self.element = element()
        # Exact for the products of two basis functions (degree 2p) and the weight r.
        self.intorder = 2 * order + (1 if axisymmetric else 0)
        self.basis = CellBasis(mesh, self.element, intorder=self.intorder)
        basis, weight = self.basis, forms.measure_weight(self.basis, axisymmetric)
        self.weight = weight

        conductivity_q = conductivity_at_points(conductivity, basis, "conductivity")
        capacity_q = scalar_at_points(capacity, basis, "capacity", minimum=0.0, strict=True)
        convection_q = scalar_at_points(convection, basis, "convection", minimum=0.0)
        air_q = scalar_at_points(air_temperature, basis, "air_temperature")
        source_q = scalar_at_points(source, basis, "source")

        self.conduction_matrix = forms.conduction.assemble(
            basis, conductivity=conductivity_q, weight=weight
        )
        self.mass = forms.capacity.assemble(basis, capacity=capacity_q, weight=weight)
        n = basis.N
        if lumped_capacity:
            self.mass = sp.diags(self.mass @ np.ones(n))
        self.lumped_capacity = lumped_capacity
        self.convection_matrix = sp.csr_matrix((n, n))
        self.convection_vector = np.zeros(n)  # ∫ h_a φ_i: the convective heat rate is −this·T
        self.air_load = np.zeros(n)
        if np.any(convection_q != 0.0):
            self.convection_matrix = forms.convection.assemble(
                basis, convection=convection_q, weight=weight
            )
            self.convection_vector = forms.source.assemble(
                basis, source=convection_q, weight=weight
            )
            self.air_load = forms.convection_load.assemble(
                basis, convection=convection_q, air_temperature=air_q, weight=weight
            )
        self.source_load = np.zeros(n)
        if np.any(source_q != 0.0):
            self.source_load = forms.source.assemble(basis, source=source_q, weight=weight)
        self.capacity_vector = self.mass @ np.ones(n)  # ∫ C φ_i: stored heat is this·T

        self._assemble_boundaries()
        self.stiffness = sp.csr_matrix(
            self.conduction_matrix + self.convection_matrix + self.robin_matrix
        )
        self.mass = sp.csr_matrix(self.mass)

    # ------------------------------------------------------------------ assembly
    def _assemble_boundaries(self) -> None:
        n = self.basis.N
        self.robin_matrix = sp.csr_matrix((n, n))
        self.facet_bases: dict[str, FacetBasis] = {}
        self._robin_conductance: dict[str, np.ndarray] = {}
        self._robin_vector: dict[str, np.ndarray] = {}  # ∫_part H φ_i
        self._flux_vector: dict[str, np.ndarray] = {}  # ∫_part φ_i
        self._boundary_loads: dict[tuple[str, float], np.ndarray] = {}  # the last time's
        self.dirichlet_parts: dict[str, np.ndarray] = {}
        taken = np.zeros(n, dtype=bool)
        for name, condition in self.conditions.items():
            facets = self.mesh.boundaries[name]
            if isinstance(condition, ImposedTemperature):
                dofs = np.unique(self.basis.get_dofs(facets).all())
                dofs = dofs[~taken[dofs]]  # first part listed wins a shared DOF
                taken[dofs] = True
                self.dirichlet_parts[name] = dofs
                continue
            facet_basis = FacetBasis(self.mesh, self.element, facets=facets, intorder=self.intorder)
            self.facet_bases[name] = facet_basis
            weight = forms.measure_weight(facet_basis, self.axisymmetric)
            if isinstance(condition, Robin):
                conductance = scalar_at_points(
                    condition.conductance,  # f(x) or f(x, t) at t = 0: fields.call_field
                    facet_basis,
                    f"boundary_conditions.{name}.conductance",
                    minimum=0.0,
                )
                self._robin_conductance[name] = conductance
                self.robin_matrix = self.robin_matrix + forms.robin.assemble(
                    facet_basis, conductance=conductance, weight=weight
                )
                self._robin_vector[name] = forms.boundary_load.assemble(
                    facet_basis, density=conductance, weight=weight
                )
            elif isinstance(condition, ImposedFlux):
                self._flux_vector[name] = forms.boundary_load.assemble(
                    facet_basis, density=1.0, weight=weight
                )
        self.dirichlet_dofs = (
            np.concatenate(list(self.dirichlet_parts.values()))
            if self.dirichlet_parts
            else np.zeros(0, dtype=np.int64)
        )
        self.free_dofs = np.flatnonzero(~taken)

    # ------------------------------------------------------------------ evaluation
    @property
    def n_dofs(self) -> int:
        return self.basis.N

    def load(self, time: float) -> np.ndarray:
        """F(t) (n_dofs,) [W]: air, source, Robin reservoirs and imposed fluxes at ``time``."""
        load = self.air_load + self.source_load
        for name in (*self._robin_vector, *self._flux_vector):
            load = load + self.boundary_load(name, time)
        return load

    def boundary_load(self, name: str, time: float) -> np.ndarray:
        """The load vector (n_dofs,) [W] of a Robin or flux part at ``time``: ∫ H T_r φ_i or
        ∫ q φ_i. A number — or a function returning one value, uniform in space — scales
        the part's assembled vector; a function varying in space is evaluated at the facet
        quadrature points and assembled (kept for the last time asked: a step asks for it
        twice, for F and for the heat flows)."""
        condition = self.conditions[name]
        robin = isinstance(condition, Robin)
        value = condition.temperature if robin else condition.flux
        vector = self._robin_vector[name] if robin else self._flux_vector[name]
        field = f"boundary_conditions.{name}.{'temperature' if robin else 'flux'}"
        if not callable(value):
            return evaluate(value, np.zeros((1,)), time, field)[()] * vector
        key = (name, float(time))
        if key not in self._boundary_loads:
            facet_basis = self.facet_bases[name]
            points = facet_basis.global_coordinates().get(0)  # (d, n_facets, n_points)
            density = evaluate(value, points, time, field)
            if density.size and not any(density.strides):  # f returned one value: uniform
                return float(density.flat[0]) * vector
            if robin:
                density = self._robin_conductance[name] * density
            stale = [k for k in self._boundary_loads if k[0] == name]
            for k in stale:
                del self._boundary_loads[k]
            self._boundary_loads[key] = forms.boundary_load.assemble(
                facet_basis,
                density=density,
                weight=forms.measure_weight(facet_basis, self.axisymmetric),
            )
        return self._boundary_loads[key]

    def dirichlet_values(self, time: float) -> np.ndarray:
        """Imposed temperatures at ``time`` [K], in the order of ``dirichlet_dofs``."""
        values = []
        for name, dofs in self.dirichlet_parts.items():
            values.append(
                evaluate(
                    self.conditions[name].value,
                    self.basis.doflocs[:, dofs],
                    time,
                    f"boundary_conditions.{name}.temperature",
                )
            )
        return np.concatenate(values) if values else np.zeros(0)

    def heat_rates(
        self, temperature: np.ndarray, time: float, reaction: np.ndarray | None = None
    ) -> dict[str, float]:
        """Heat flow into the domain [W] of every term, for the field ``temperature``.

        Parameters
        ----------
        temperature : (n_dofs,) [K]
        time : float [s] (reservoir temperatures and fluxes that depend on time)
        reaction : (n_dofs,) [W], optional
            The discrete residual M Ṫ + A T − F; only its values at imposed-temperature
            DOFs are used. Omitted, the steady residual A T − F is taken (a steady state).

        Returns
        -------
        dict
            One entry per boundary part with a condition (adiabatic parts give 0), plus
            ``"convection"`` (∫ h_a (T_a − T)) and ``"source"`` (∫ s).
        """
        if reaction is None and self.dirichlet_parts:
            reaction = self.stiffness @ temperature - self.load(time)
        rates: dict[str, float] = {}
        for name, condition in self.conditions.items():
            if name in self.dirichlet_parts:
                rates[name] = float(reaction[self.dirichlet_parts[name]].sum())
            elif isinstance(condition, Robin):
                rates[name] = self.robin_heat_flow(name, temperature, time)
            elif isinstance(condition, ImposedFlux):
                rates[name] = float(self.boundary_load(name, time).sum())
            else:
                rates[name] = 0.0
        rates[CONVECTION] = float(self.air_load.sum() - self.convection_vector @ temperature)
        rates[SOURCE] = float(self.source_load.sum())
        return rates

    def robin_heat_flow(self, name: str, temperature: np.ndarray, time: float) -> float:
        """∫_part H (T_r − T) [W] on the Robin part ``name``: with r_i = ∫_part H φ_i (the
        part's assembled vector, the same quadrature) and l_i = ∫_part H T_r φ_i (its load),
        Σ l_i − r·T (Σ φ_i = 1) — exact for a field
        of the element space, without the facet interpolation a Functional redoes at every
        call (measured on a 27 000-dof P1 strip: 9.2 ms a call before, 0.014 ms now, against
        an 8 ms step)."""
        vector = self._robin_vector[name]
        return float(self.boundary_load(name, time).sum() - vector @ temperature)

    def stored_heat(self, temperature: np.ndarray) -> float:
        """∫ C T [J] of the field (in 2D, of the sheet: C is per unit area)."""
        return float(self.capacity_vector @ temperature)

    def subdomain_vector(self, subdomain: str | None = None) -> np.ndarray:
        """∫_sub φ_i [m³] (n_dofs,): T̄ = this·T / this.sum() is the volume mean over
        the named subdomain (the whole mesh for None)."""
        if subdomain is None:
            basis = self.basis
        else:
            subdomains = {
                k: v for k, v in (self.mesh.subdomains or {}).items() if not k.startswith("gmsh:")
            }
            if subdomain not in subdomains:
                raise InputError(
                    "subdomain",
                    subdomain,
                    f"the mesh has no such subdomain (it has {sorted(subdomains)})",
                )
            basis = CellBasis(
                self.mesh, self.element, intorder=self.intorder, elements=subdomains[subdomain]
            )
        return forms.source.assemble(
            basis, source=1.0, weight=forms.measure_weight(basis, self.axisymmetric)
        )

    def mean_temperature(self, temperature: np.ndarray, subdomain: str | None = None) -> float:
        """Volume mean T̄ = ∫_sub T dV / ∫_sub dV [K]."""
        vector = self.subdomain_vector(subdomain)
        return float(vector @ temperature / vector.sum())

    # ------------------------------------------------------------------ steady state
    def solve_steady(self, solver: SolverOptions | None = None, time: float = 0.0) -> SteadyState:
        """The steady solution A T = F(t) with T_D = g(t), and its heat flows.

        Raises
        ------
        InputError
            ``boundary_conditions`` when nothing fixes the temperature level (no imposed
            temperature, Robin part or convection): the steady problem is singular.
        """
        if not self.dirichlet_parts and not self._robin_vector and not self.convection_vector.any():
            raise InputError(
                "boundary_conditions",
                sorted(self.conditions),
                "a steady solution needs an imposed temperature, a Robin part or convection",
            )
        temperature = np.zeros(self.n_dofs)
        temperature[self.dirichlet_dofs] = self.dirichlet_values(time)
        load = self.load(time)
        free = self.free_dofs
        matrix = self.stiffness[free][:, free]
        rhs = load[free] - self.stiffness[free] @ temperature
        linear = LinearSolver(matrix, solver or SolverOptions(), self.dim, repeated=False)
        temperature[free] = linear.solve(rhs)
        rates = self.heat_rates(temperature, time)
        return SteadyState(temperature, rates, float(sum(rates.values())))
