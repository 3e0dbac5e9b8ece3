"""The continuum finite-element reference (scikit-fem on gmsh meshes).

- :mod:`fem_reference.geometry` — the punch scene's region from the case and the DEM's final
  state (gmsh, named boundary parts);
- :mod:`fem_reference.bed` — what the geometry needs of a DEM state, as arrays (the one
  reader of DEM state files here: the package does not import the DEM);
- :mod:`fem_reference.meshing` — gmsh sessions, MSH 4.1 files, loading meshes with named parts;
- :mod:`fem_reference.heat` — the transient heat model C ∂T/∂t = ∇·(K∇T) + h_a(T_a − T) + s
  (P1/P2, coefficient fields, boundary conditions per part, heat flows);
- :mod:`fem_reference.transient` — the θ-scheme and the energy ledger;
- :mod:`fem_reference.resolved` — particle-resolved axisymmetric spheres and chains;
- :mod:`fem_reference.output` — VTU, PVD and XDMF time series, probes;
- :mod:`fem_reference.manufactured` — the manufactured solutions the tests verify with.

See docs/fem.md.
"""

from fem_reference.bed import BedState, bed_state, read_bed_state
from fem_reference.boundary import (
    Adiabatic,
    ImposedFlux,
    ImposedTemperature,
    ImposedTemperatureField,
    Robin,
)
from fem_reference.geometry import PunchMesh, free_surface, punch_geometry
from fem_reference.heat import HeatProblem, SteadyState
from fem_reference.meshing import gmsh_session, load_mesh, write_mesh
from fem_reference.output import (
    Probes,
    PvdSeries,
    XdmfSeries,
    read_pvd,
    write_time_series,
    write_vtu,
)
from fem_reference.resolved import (
    ChainHistory,
    ChainMesh,
    ResolvedChain,
    conductance_correction,
    relaxation_conductance,
    sphere_chain_mesh,
)
from fem_reference.solvers import SolverOptions
from fem_reference.transient import EnergyLedger, TransientSolver

__all__ = [
    "Adiabatic",
    "BedState",
    "ChainHistory",
    "ChainMesh",
    "EnergyLedger",
    "HeatProblem",
    "ImposedFlux",
    "ImposedTemperature",
    "ImposedTemperatureField",
    "Probes",
    "PunchMesh",
    "PvdSeries",
    "ResolvedChain",
    "Robin",
    "SolverOptions",
    "SteadyState",
    "TransientSolver",
    "XdmfSeries",
    "bed_state",
    "conductance_correction",
    "free_surface",
    "gmsh_session",
    "load_mesh",
    "punch_geometry",
    "read_bed_state",
    "read_pvd",
    "relaxation_conductance",
    "sphere_chain_mesh",
    "write_mesh",
    "write_time_series",
    "write_vtu",
]
