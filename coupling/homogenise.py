"""From a DEM state to continuum heat parameters (DESIGN.md, The continuum reference).

On a coarse-graining grid of square (cubic) cells of side ``width``, each cell of volume V
(an area in 2D) gets

    K   = (1/V) Σ_c H_c l_c ⊗ l_c      over the particle contacts c whose midpoint is in it
    C   = (1/V) Σ_i m_i c_p,i           over the particles whose centre is in it
    h_a = (1/V) Σ_i H_v 4π R_i²         (the particles' exchange with the air)
    φ   = 1 − (1/V) Σ_i v_i             porosity, v_i = π R_i² in 2D (the monolayer's
                                        disks), 4/3 π R_i³ in 3D

with l_c the branch vector between the two centres. In 2D, V is an area: K is a sheet
conductance [W/K], C [J/(K·m²)] and h_a [W/(K·m²)]; in 3D K is a conductivity
[W/(m·K)], C [J/(K·m³)], h_a [W/(K·m³)]. This affine K is exact for Bravais lattices with
uniform conductances (a square lattice of spacing d and conductance H gives K = H·I, a
triangular one K = √3·H·I, as sheet conductances) and an upper bound for disordered
packings, whose true conductivity :func:`virtual_conductivity` measures (the experiment,
and K scaled to it per axis or measured per point, are in :mod:`coupling.virtual`).

Boundary coefficients: :func:`boundary_conductance` spreads a part's ΣH uniformly over it
(kept for comparison); :func:`coupling.boundary_field.boundary_field` puts each contact's
conductance where it sits, smoothed with this module's kernel.

Binning is the coarse-graining rule: ``width`` is the parameter whose effect is to be
reported (cells of a few particle diameters smooth the fields; cells of one diameter
resolve the force chains and are noisy). Cells cut by the packing's edge hold fewer
particles than their area and underestimate all four fields there.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# The virtual experiment lives in coupling.virtual; its entry point stays importable here.
from coupling.virtual import virtual_conductivity
from dem.contacts import SPHERE_PUNCH, SPHERE_SPHERE, SPHERE_WALL
from dem.errors import InputError
from dem.scene import Scene

__all__ = [
    "BoundaryConductance",
    "ContinuumFields",
    "boundary_conductance",
    "KernelFields",
    "coarse_grain",
    "homogenise",
    "kernel_homogenise",
    "virtual_conductivity",
]


@dataclass(frozen=True)
class ContinuumFields:
    """Continuum parameters per grid cell (cell index (ix, iy[, iz]), origin at 0).

    Attributes
    ----------
    width : cell side [m]
    shape : cells per axis
    conductivity : (*shape, d, d) K, sheet conductance in 2D [W/K], conductivity in 3D [W/(m·K)]
    capacity : (*shape,) C [J/(K·m²)] in 2D, [J/(K·m³)] in 3D
    air_exchange : (*shape,) h_a [W/(K·m²)] in 2D, [W/(K·m³)] in 3D
    porosity : (*shape,) φ [-]
    particles : (*shape,) number of particles whose centre is in the cell
    """

    width: float
    shape: tuple[int, ...]
    conductivity: np.ndarray
    capacity: np.ndarray
    air_exchange: np.ndarray
    porosity: np.ndarray
    particles: np.ndarray

    def cell_of(self, points: np.ndarray) -> tuple[np.ndarray, ...]:
        """Index arrays of the cells holding ``points`` (k, d), clamped to the grid."""
        index = np.floor(np.asarray(points) / self.width).astype(np.int64)
        index = np.clip(index, 0, np.array(self.shape) - 1)
        return tuple(index.T)


def homogenise(
    scene: Scene, conductance: np.ndarray, air_conductance: np.ndarray, width: float
) -> ContinuumFields:
    """Coarse-grain a DEM state onto a grid of cells of side ``width`` [m] covering the box.

    Parameters
    ----------
    scene : the DEM state (particles and their candidate table)
    conductance : (n_candidates,) contact conductance of each row [W/K]
    air_conductance : (N,) H_v 4πR_i² of each particle [W/K]
    width : cell side [m], > 0
    """
    if not (np.isfinite(width) and width > 0):
        raise InputError("compare.width", width, "must be a positive length [m]")
    dim = scene.dim
    shape = tuple(int(max(1, np.ceil(extent / width - 1e-9))) for extent in scene.box)
    if np.prod(shape) > 10**7:
        raise InputError("compare.width", width, f"gives {int(np.prod(shape))} cells, too many")
    volume = width**dim
    bodies = scene.bodies
    index = _cells(bodies.position, width, shape)

    def per_cell(values: np.ndarray, where: np.ndarray) -> np.ndarray:
        return np.bincount(where, weights=values, minlength=int(np.prod(shape))).reshape(shape)

    flat = np.ravel_multi_index(index, shape)
    capacity = per_cell(bodies.heat_capacity, flat) / volume
    air = per_cell(air_conductance, flat) / volume
    solid = np.pi * bodies.radius**2 if dim == 2 else 4.0 / 3.0 * np.pi * bodies.radius**3
    porosity = 1.0 - per_cell(solid, flat) / volume
    particles = np.bincount(flat, minlength=int(np.prod(shape))).reshape(shape)

    table = scene.candidates
    pairs = table.kind == SPHERE_SPHERE
    i, j = table.candidate[pairs], table.antagonist[pairs]
    branch = bodies.position[i] - bodies.position[j]
    middle = 0.5 * (bodies.position[i] + bodies.position[j])
    where = np.ravel_multi_index(_cells(middle, width, shape), shape)
    conductivity = np.zeros((*shape, dim, dim))
    h = conductance[pairs]
    for a in range(dim):
        for b in range(dim):
            conductivity[..., a, b] = per_cell(h * branch[:, a] * branch[:, b], where) / volume
    return ContinuumFields(width, shape, conductivity, capacity, air, porosity, particles)


@dataclass(frozen=True)
class KernelFields:
    """Continuum parameters at points (e.g. the FEM elements' centroids), :func:`kernel_homogenise`.

    Attributes
    ----------
    width : coarse-graining width [m] (σ = width/√12)
    conductivity : (M, d, d) K [W/K in 2D, W/(m·K) in 3D]
    capacity : (M,) C [J/(K·m²) in 2D, J/(K·m³) in 3D]
    air_exchange : (M,) h_a [W/(K·m²) in 2D, W/(K·m³) in 3D]
    coverage : (M,) Z, the kernel's weight inside the domain (1 deep inside, ½ at a flat edge)
    """

    width: float
    conductivity: np.ndarray
    capacity: np.ndarray
    air_exchange: np.ndarray
    coverage: np.ndarray


def kernel_homogenise(
    scene: Scene,
    conductance: np.ndarray,
    air_conductance: np.ndarray,
    at: np.ndarray,
    inside: Callable[[np.ndarray], np.ndarray],
    width: float,
) -> KernelFields:
    """The fields of :func:`homogenise` with a smooth kernel instead of grid cells:

        K(x)   = Σ_c H_c l_c ⊗ l_c k(x − x_c) / Z(x)     (x_c the contact's midpoint)
        C(x)   = Σ_i m_i c_p,i k(x − x_i) / Z(x)
        h_a(x) = Σ_i H_v,i 4πR_i² k(x − x_i) / Z(x)
        Z(x)   = ∫_Ω k(x − y) dy

    with k the Gaussian of unit integral and σ = width/√12 (a grid cell's second moment),
    cut off at 4σ. Deep inside the packing Z = 1 − e⁻⁸ (the cut-off, which the sums share)
    and K is the grid's affine K smoothed; next to an edge of the domain Ω (the punch face,
    the walls, the free surface) the kernel reaches outside, where there are no contacts
    and no particles, and dividing by Z — the kernel's weight inside — keeps the fields at
    their bulk values instead of the half that a cell cut by the edge gets. On a Bravais
    lattice the sums are uniform to the cut-off's jump: measured 7·10⁻⁵ relative at the
    default width of four diameters (2·10⁻³ with a 3σ cut-off, hence 4σ).

    Z is integrated on a regular grid of spacing σ/3 over the box, keeping the points for
    which ``inside`` (points (n, d) → bool (n,)) is true.

    Parameters
    ----------
    scene, conductance, air_conductance : as :func:`homogenise`
    at : (M, d) where the fields are wanted [m]
    inside : the domain Ω's indicator
    width : coarse-graining width [m], > 0
    """
    from scipy.spatial import cKDTree

    if not (np.isfinite(width) and width > 0):
        raise InputError("compare.width", width, "must be a positive length [m]")
    dim = scene.dim
    sigma = width / np.sqrt(12.0)
    cutoff = 4.0 * sigma
    norm = (2.0 * np.pi * sigma**2) ** (-dim / 2)
    at = np.asarray(at, dtype=np.float64)
    targets = cKDTree(at)

    def smooth(points: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Σ_j values_j k(x − points_j) at every target x; values (n, ...)."""
        out = np.zeros((len(at), *values.shape[1:]))
        if len(points) == 0:
            return out
        near = targets.sparse_distance_matrix(cKDTree(points), cutoff, output_type="coo_matrix")
        kernel = norm * np.exp(-0.5 * (near.data / sigma) ** 2)
        np.add.at(out, near.row, kernel.reshape(-1, *([1] * (values.ndim - 1))) * values[near.col])
        return out

    spacing = sigma / 3.0
    axes = [np.arange(0.5 * spacing, extent, spacing) for extent in scene.box]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, dim)
    grid = grid[inside(grid)]
    coverage = smooth(grid, np.full(len(grid), spacing**dim))
    if not np.all(coverage > 0):
        raise InputError("compare.width", width, "is too small for the domain's quadrature")

    bodies = scene.bodies
    table = scene.candidates
    pairs = table.kind == SPHERE_SPHERE
    i, j = table.candidate[pairs], table.antagonist[pairs]
    branch = bodies.position[i] - bodies.position[j]
    middle = 0.5 * (bodies.position[i] + bodies.position[j])
    tensors = conductance[pairs, None, None] * branch[:, :, None] * branch[:, None, :]
    conductivity = smooth(middle, tensors) / coverage[:, None, None]
    capacity = smooth(bodies.position, bodies.heat_capacity) / coverage
    air = smooth(bodies.position, air_conductance) / coverage
    return KernelFields(width, conductivity, capacity, air, coverage)


def coarse_grain(
    points: np.ndarray,
    values: np.ndarray,
    weights: np.ndarray,
    at: np.ndarray,
    width: float,
) -> np.ndarray:
    """A particle field averaged onto points (e.g. the FEM nodes):

        f(x) = Σ_i w_i k(|x − x_i|) f_i / Σ_i w_i k(|x − x_i|),   k(r) = exp(−r²/(2σ²)),

    with σ = width/√12, the standard deviation of a grid cell of side ``width`` along each
    axis, so that the field is smoothed as much as the homogenised K, C and h_a are, and k
    cut off at 3σ. With ``weights`` the heat capacities m_i c_p,i, f is the temperature of
    the heat held near x. A point with no particle within 3σ (beyond the packing's edge)
    takes its nearest particle's value.

    Parameters
    ----------
    points : (N, d) particle centres [m]
    values : (N,) the field at the particles
    weights : (N,) weights w_i > 0
    at : (M, d) where to evaluate [m]
    width : coarse-graining width [m], > 0
    """
    from scipy.spatial import cKDTree

    if not (np.isfinite(width) and width > 0):
        raise InputError("compare.width", width, "must be a positive length [m]")
    sigma = width / np.sqrt(12.0)
    particles = cKDTree(points)
    near = cKDTree(at).sparse_distance_matrix(particles, 3.0 * sigma, output_type="coo_matrix")
    kernel = weights[near.col] * np.exp(-0.5 * (near.data / sigma) ** 2)
    total = np.bincount(near.row, weights=kernel, minlength=len(at))
    weighted = np.bincount(near.row, weights=kernel * values[near.col], minlength=len(at))
    result = np.empty(len(at))
    covered = total > 0
    result[covered] = weighted[covered] / total[covered]
    if not covered.all():
        result[~covered] = values[particles.query(at[~covered])[1]]
    return result


def _cells(points: np.ndarray, width: float, shape: tuple[int, ...]) -> tuple[np.ndarray, ...]:
    index = np.floor(points / width).astype(np.int64)
    return tuple(np.clip(index, 0, np.array(shape) - 1).T)


@dataclass(frozen=True)
class BoundaryConductance:
    """The Robin coefficient of one wall or the punch (DESIGN.md).

    Attributes
    ----------
    name : the wall's name or "punch"
    contact_sum : Σ H_w over its contacts [W/K]
    area : A_w, the patch the contacts cover [m in 2D, m² in 3D]
    offset : δ, mean distance from the wall to the touching centres [m]
    coefficient : h_w [W/(K·m) in 2D, W/(K·m²) in 3D]; inf when the wall is taken as
        perfectly conducting (1/h_w ≤ 0, or no normal conductivity to correct with)
    perfect : True when the correction fails and an imposed temperature is used instead
    """

    name: str
    contact_sum: float
    area: float
    offset: float
    coefficient: float
    perfect: bool


def boundary_conductance(
    scene: Scene,
    conductance: np.ndarray,
    name: str,
    normal_conductivity: float,
    area: float | None = None,
) -> BoundaryConductance:
    """h_w of a wall (by name) or of the punch ("punch") from its particle contacts:

        1/h_w = A_w / Σ H_w − δ / K_nn

    the contacts' resistance per area, less the half cell between the wall and the first
    centres that the continuum (of normal conductivity K_nn) already models. Where that is
    ≤ 0 the wall is taken as perfectly conducting (``perfect``), as DESIGN.md says.
    A_w is ``area`` when given — the measure of the boundary the Robin condition acts on,
    so that h_w over it conducts what the contacts do — and otherwise the extent of the
    contact points along the wall plus one mean diameter (2D), or the area of their
    bounding rectangle so extended (3D).
    """
    table = scene.candidates
    if name == "punch":
        rows = (table.kind == SPHERE_PUNCH) & (conductance > 0)
    else:
        if name not in scene.walls.names:
            raise InputError(
                "wall", name, f"no such wall; the walls are {', '.join(scene.walls.names)}"
            )
        wall = scene.walls.names.index(name)
        rows = (table.kind == SPHERE_WALL) & (table.antagonist == wall) & (conductance > 0)
    total = float(conductance[rows].sum())
    if total == 0.0:
        return BoundaryConductance(name, 0.0, 0.0, 0.0, 0.0, False)
    particles = table.candidate[rows]
    centres = scene.bodies.position[particles]
    points = table.point[rows]
    offset = float(np.mean(np.linalg.norm(centres - points, axis=1)))
    diameter = 2.0 * float(scene.bodies.radius.mean())
    normal = np.abs(table.normal[rows].mean(axis=0))
    axes = [a for a in range(scene.dim) if a != int(np.argmax(normal))]
    if area is None:
        area = 1.0
        for a in axes:
            area *= float(np.ptp(points[:, a])) + diameter
    inverse = area / total - (offset / normal_conductivity if normal_conductivity > 0 else np.inf)
    if not inverse > 0:
        return BoundaryConductance(name, total, area, offset, np.inf, True)
    return BoundaryConductance(name, total, area, offset, 1.0 / inverse, False)
