"""Robin coefficients that sit where the contacts sit (issue 18; DESIGN.md, The continuum
reference).

:func:`coupling.homogenise.boundary_conductance` spreads the conductance ΣH of a wall's (or
the punch's) contacts uniformly over the whole boundary part. Where few contacts conduct —
three under the held punch with the Hertz law — the continuum then heats a layer where the
DEM heats a plume under three points. :func:`boundary_field` instead spreads each contact's
conductance along the part with the coarse-graining kernel and keeps it:

    h_raw(x) = Σ_c H_c k_c(x),    k_c(x) = k(x − x_c) / Σ_f ∫_f k(y − x_c) dA(y)

with x_c the contact point, k the Gaussian of σ = w/√12 (the kernel of
:func:`coupling.homogenise.kernel_homogenise`) cut off at 4σ, and the sum over the part's
facets f. The field is **constant on each facet**: its value there is the facet mean of
h_raw,

    h_raw,f = Σ_c H_c ∫_f k(y − x_c) dA / (|f| Σ_f' ∫_f' k(y − x_c) dA),

so that ∫_part h_raw dA = Σ_f h_raw,f |f| = Σ_c H_c exactly (to round-off) under *any*
quadrature the FEM assembles the Robin terms with (P1's, P2's): a facet constant is
integrated exactly by every rule. The facet integrals of k are taken with a Gauss rule of
degree 8 on the facet (far finer than the kernel: facets of 0.5–2 d against σ ≈ 1.15 d at
the default width of 4 d). A contact whose kernel reaches no facet of the part within its
cut-off (a part far thinner than the kernel's reach) puts its H on the nearest facet.

**The half-cell correction, pointwise.** The continuum models the half cell between the
wall and the first centres itself, so the Robin resistance is the contacts' less that
(DESIGN.md): per facet

    1/h_f = 1/h_raw,f − δ_f / K_nn,f,

δ_f the mean wall–centre distance of the contacts weighted by their share H_c k_c on the
facet, and K_nn,f = n·K̄·n with K̄ the bulk's mean K (or, ``local_normal``, the K of the
element beside the facet). It is defined where
r_f = h_raw,f δ_f / K_nn,f < 1. Its amplification h_f/h_raw,f = 1/(1 − r_f) is capped at
``max_amplification`` (10 by default: r_f ≥ 0.9 gives h_f = 10 h_raw,f ≥ 9 K_nn/δ_f, a
Robin resistance a ninth of the half cell's, which the FEM sees as nearly imposed) — the
facets so capped (where the correction is undefined, r_f ≥ 1, or nearly so) are reported,
as a fraction of the part's measure and of its ΣH. Where the correction fails on every
facet that conducts, the part is flagged ``perfect`` and the caller imposes the reservoir's
temperature over the whole part, the fallback of :func:`boundary_conductance`.

The identity ∫_part h dA = ΣH holds for the raw field. The correction raises the
coefficients on purpose (by the continuum's half-cell resistance it removes);
:meth:`BoundaryField.summary` reports ∫h / ΣH after it.

**Measured** (the flagship bed, convection off, coarse-grained relative L2 and punch heat
FEM/DEM, elements of 2 d): with the Hertz law and the held punch at ℓ/d ≈ 13 (three
contacts conduct), the uniform coefficient gives 0.35 and 1.16, this field 0.16 and 1.08
(0.14 and 1.05 with elements of d/2); with ``hertz+gas_gap`` at 1000 s 0.21/1.01 → 0.12/1.00.
The bulk K̄ is the default because the K of the element beside the face is the kernel's
average over the lightly loaded grains there, not the chains' the heat takes: with it r
reaches 1.3 under the three contacts, the capped correction multiplies their ΣH by 5 and
the punch heat is 1.16 again. Dropping the correction (``half_cell=False``) gives 0.15 and
0.98 for Hertz but 0.87 of the punch heat for the gas gap, whose many contacts make a
layer the correction is right for.

Units: h is per area [W/(K·m²)] in 3D and per length [W/(K·m)] in 2D (where K is a sheet
conductance [W/K]), as :class:`fem_reference.Robin` takes it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from dem.contacts import SPHERE_PUNCH, SPHERE_WALL
from dem.errors import InputError
from dem.scene import Scene

__all__ = ["BoundaryField", "boundary_field", "part_rows"]

#: The kernel's cut-off in σ (as kernel_homogenise): the normalisation per contact makes
#: the truncation conserve H_c exactly.
CUTOFF = 4.0
#: Degree of the Gauss rule on each facet for ∫_f k.
QUADRATURE_DEGREE = 8


@dataclass
class BoundaryField:
    """A Robin coefficient constant on each facet of one boundary part (module docstring).

    Attributes
    ----------
    name : the part ("punch" or a wall's name)
    dim : 2 or 3
    facets : (n_facets,) the part's facet indices in the mesh (``mesh.boundaries[name]``)
    measure : (n_facets,) |f|, facet lengths (2D) or areas (3D) [m or m²]
    raw : (n_facets,) h_raw,f, the contacts' conductance spread [W/(K·m) 2D, W/(K·m²) 3D]
    coefficient : (n_facets,) h_f after the half-cell correction (= raw without it)
    capped : (n_facets,) bool, facets where the correction's amplification was capped
        (r_f ≥ 1 − 1/max_amplification; undefined where r_f ≥ 1)
    ratio : (n_facets,) r_f = h_raw,f δ_f / K_nn,f (0 where nothing conducts)
    contact_sum : Σ H_c of the part's conducting contacts [W/K]
    contact_count : number of those contacts
    perfect : True when the correction fails (r_f ≥ 1) on every facet that conducts:
        the caller imposes the reservoir's temperature over the part
    half_cell : whether the correction was applied
    max_amplification : the cap on h_f / h_raw,f
    unreached : contacts whose kernel reached no facet (their H put on the nearest one)
    """

    name: str
    dim: int
    facets: np.ndarray
    measure: np.ndarray
    raw: np.ndarray
    coefficient: np.ndarray
    capped: np.ndarray
    ratio: np.ndarray
    contact_sum: float
    contact_count: int
    perfect: bool
    half_cell: bool
    max_amplification: float
    unreached: int
    _corners: np.ndarray = field(repr=False, default=None)  # (n_facets, d, d) vertices
    _tree: cKDTree | None = field(repr=False, default=None)

    @property
    def unit(self) -> str:
        return "W/(K·m)" if self.dim == 2 else "W/(K·m²)"

    @property
    def mean_coefficient(self) -> float:
        """∫_part h dA / |part| [W/(K·m) 2D, W/(K·m²) 3D]."""
        return float(self.coefficient @ self.measure / self.measure.sum())

    def integral(self, raw: bool = False) -> float:
        """∫_part h dA [W/K] (``raw``: before the half-cell correction, = ΣH exactly)."""
        return float((self.raw if raw else self.coefficient) @ self.measure)

    def __call__(self, x: np.ndarray, t: float = 0.0) -> np.ndarray:
        """h at points x (d, ...) on the part [W/(K·m) 2D, W/(K·m²) 3D], same trailing
        shape: the coefficient of the facet each point lies on. ``t`` [s] is accepted and
        ignored (the field is frozen), so that both f(x) and f(x, t) callers can use it.

        Raises
        ------
        ValueError
            a point farther from every facet of the part than 10⁻⁶ of a facet's size.
        """
        x = np.asarray(x, dtype=np.float64)
        if x.shape[0] != self.dim:
            raise ValueError(f"points must have shape ({self.dim}, ...), got {x.shape}")
        points = x.reshape(self.dim, -1).T
        return self.coefficient[self.locate(points)].reshape(x.shape[1:])

    def locate(self, points: np.ndarray) -> np.ndarray:
        """Index (into ``facets``) of the facet each point (n, d) lies on."""
        if self._tree is None:
            self._tree = cKDTree(self._corners.mean(axis=1))
        k = min(12, len(self.facets))
        _, near = self._tree.query(points, k=k)
        near = near.reshape(len(points), k)
        score = _distance_to_facets(points, self._corners[near])  # (n, k)
        best = np.argmin(score, axis=1)
        chosen = near[np.arange(len(points)), best]
        size = np.sqrt(self.measure) if self.dim == 3 else self.measure
        off = score[np.arange(len(points)), best] > 1e-6 * size[chosen]
        if np.any(off):
            raise ValueError(
                f"{int(off.sum())} of {len(points)} points are not on boundary part {self.name!r}"
            )
        return chosen

    def summary(self) -> dict:
        """A JSON-able account for ``metrics["boundaries"][name]`` (units in the keys'
        ``unit``; ``contacts`` is ΣH [W/K], as :func:`boundary_conductance`'s callers have
        it; the capped fractions say where the pointwise correction failed)."""
        conducting = self.raw > 0
        total_raw = float(self.raw @ self.measure)
        return {
            "boundary": "contacts",
            "coefficient": self.mean_coefficient,
            "coefficient_mean": self.mean_coefficient,
            "coefficient_min": float(self.coefficient.min()),
            "coefficient_max": float(self.coefficient.max()),
            "unit": self.unit,
            "perfect": bool(self.perfect),
            "contacts": self.contact_sum,
            "contact_sum": self.contact_sum,
            "contact_count": self.contact_count,
            "facets": int(len(self.facets)),
            "conducting_fraction": float(self.measure[conducting].sum() / self.measure.sum()),
            "raw_integral": total_raw,
            "corrected_integral": self.integral(),
            "half_cell": {
                "applied": self.half_cell,
                "amplification": self.integral() / total_raw if total_raw > 0 else None,
                "max_amplification": self.max_amplification,
                "max_ratio": float(self.ratio.max()) if self.ratio.size else 0.0,
                "capped_fraction_of_measure": float(
                    self.measure[self.capped].sum() / self.measure.sum()
                ),
                "capped_fraction_of_heat": float(
                    (self.raw * self.measure)[self.capped].sum() / total_raw
                )
                if total_raw > 0
                else 0.0,
                "undefined_fraction_of_measure": float(
                    self.measure[self.ratio >= 1.0].sum() / self.measure.sum()
                ),
            },
            "unreached_contacts": self.unreached,
        }


def part_rows(scene: Scene, conductance: np.ndarray, name: str) -> np.ndarray:
    """Boolean mask of the candidate rows of the part ``name`` ("punch" or a wall) that
    conduct (H > 0)."""
    table = scene.candidates
    if name == "punch":
        return (table.kind == SPHERE_PUNCH) & (conductance > 0)
    if name not in scene.walls.names:
        raise InputError(
            "wall", name, f"no such wall; the walls are {', '.join(scene.walls.names)}"
        )
    wall = scene.walls.names.index(name)
    return (table.kind == SPHERE_WALL) & (table.antagonist == wall) & (conductance > 0)


def boundary_field(
    state: Scene,
    conductance: np.ndarray,
    name: str,
    mesh,
    normal_conductivity: float | np.ndarray,
    width: float,
    *,
    half_cell: bool = True,
    max_amplification: float = 10.0,
    local_normal: bool = False,
) -> BoundaryField:
    """The Robin coefficient of the part ``name`` as its contacts sit (module docstring).

    Parameters
    ----------
    state : the DEM scene at the freeze (its candidate table, positions, contact points)
    conductance : (n_candidates,) the rows' conductances [W/K]
    name : "punch" or a wall's name; ``mesh.boundaries[name]`` are the part's facets
    mesh : the scikit-fem simplex mesh (MeshTri1 or MeshTet1)
    normal_conductivity : the continuum's K [W/K in 2D, W/(m·K) in 3D]: a number (K_nn
        on every facet), an array (n_elements,) of K_nn per element (each facet takes its
        element's), or an array (n_elements, d, d) of K per element, of which n·K̄·n is
        taken with the part's facet normals n and K̄ the area- (volume-) weighted mean of
        K over the mesh — the bulk's — or, with ``local_normal``, n·K·n of the element
        beside each facet
    width : the coarse-graining width w [m] (σ = w/√12)
    half_cell : apply the half-cell correction (False: h = h_raw, for comparison)
    max_amplification : the cap on h/h_raw where the correction is undefined or nearly so
    local_normal : with a tensor K, correct with the K of the element beside each facet
        instead of the bulk's (measured worse on the flagship: module docstring)

    Returns
    -------
    BoundaryField ; a part no contact conducts gives h = 0 (adiabatic), contact_sum 0.
    """
    if not (np.isfinite(width) and width > 0):
        raise InputError("compare.width", width, "must be a positive length [m]")
    if not max_amplification >= 1.0:
        raise InputError("max_amplification", max_amplification, "must be ≥ 1")
    if mesh.boundaries is None or name not in mesh.boundaries:
        raise InputError("boundary", name, "the mesh has no boundary part of that name")
    dim = mesh.dim()
    facets = np.asarray(mesh.boundaries[name])
    corners = np.moveaxis(mesh.p[:, mesh.facets[:, facets]], 2, 0)  # (n_f, d coord, d vertex)
    corners = np.swapaxes(corners, 1, 2)  # (n_f, vertex, coord)
    measure, normal = _facet_geometry(corners)
    rows = part_rows(state, conductance, name)
    table = state.candidates
    h = conductance[rows]
    points = table.point[rows]
    offsets = np.linalg.norm(state.bodies.position[table.candidate[rows]] - points, axis=1)
    result = BoundaryField(
        name, dim, facets, measure, np.zeros(len(facets)), np.zeros(len(facets)),
        np.zeros(len(facets), dtype=bool), np.zeros(len(facets)), float(h.sum()), int(h.size),
        False, half_cell, float(max_amplification), 0, corners,
    )  # fmt: skip
    if h.size == 0:
        return result
    share, unreached = facet_shares(points, corners, width)  # (n_c, n_f), rows sum to 1
    spread = share * h[:, None]  # the heat conductance of contact c put on facet f [W/K]
    on_facet = spread.sum(axis=0)
    result.raw = on_facet / measure
    result.unreached = unreached
    if not half_cell:
        result.coefficient = result.raw.copy()
        return result
    delta = np.full(len(facets), float(np.average(offsets, weights=h)))
    conducting = on_facet > 0
    delta[conducting] = (spread[:, conducting] * offsets[:, None]).sum(axis=0) / on_facet[
        conducting
    ]
    k_nn = _normal_conductivity(normal_conductivity, mesh, facets, normal, local_normal)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(conducting, result.raw * delta / np.where(k_nn > 0, k_nn, 0.0), 0.0)
    ratio = np.where(conducting & ~(k_nn > 0), np.inf, ratio)
    limit = 1.0 - 1.0 / max_amplification
    capped = conducting & (ratio >= limit)
    result.ratio = ratio
    result.capped = capped
    result.coefficient = result.raw / np.maximum(1.0 - np.minimum(ratio, limit), 1e-300)
    result.perfect = bool(np.all(ratio[conducting] >= 1.0))
    return result


def facet_shares(points: np.ndarray, corners: np.ndarray, width: float) -> tuple[np.ndarray, int]:
    """Share of each contact's kernel on each facet: S[c, f] = ∫_f k(y − x_c) dA /
    Σ_f' ∫_f' k(y − x_c) dA, each row summing to 1 (a contact out of reach of every facet
    all on its nearest facet, counted in the second return value).

    Parameters
    ----------
    points : (n_c, d) contact points [m]
    corners : (n_f, d, d) facet vertices (facet, vertex, coordinate) [m]
    width : coarse-graining width [m]
    """
    sigma = width / np.sqrt(12.0)
    quad, weight = _facet_quadrature(corners)  # (n_f, q, d), (n_f, q)
    n_f, n_q, dim = quad.shape
    flat = quad.reshape(-1, dim)
    near = cKDTree(points).sparse_distance_matrix(
        cKDTree(flat), CUTOFF * sigma, output_type="coo_matrix"
    )
    kernel = np.exp(-0.5 * (near.data / sigma) ** 2) * weight.reshape(-1)[near.col]
    share = np.zeros((len(points), n_f))
    np.add.at(share, (near.row, near.col // n_q), kernel)
    total = share.sum(axis=1)
    missed = np.flatnonzero(total <= 0)
    if missed.size:
        centres = corners.mean(axis=1)
        share[missed, cKDTree(centres).query(points[missed])[1]] = 1.0
        total[missed] = 1.0
    return share / total[:, None], int(missed.size)


# ------------------------------------------------------------------ facet geometry
def _facet_geometry(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Measure (n_f,) and unit normal (n_f, d) of segments (2D) or triangles (3D)."""
    edge = corners[:, 1] - corners[:, 0]
    if corners.shape[2] == 2:
        measure = np.linalg.norm(edge, axis=1)
        normal = np.stack([edge[:, 1], -edge[:, 0]], axis=1)
    else:
        normal = np.cross(edge, corners[:, 2] - corners[:, 0])
        measure = 0.5 * np.linalg.norm(normal, axis=1)
    return measure, normal / np.linalg.norm(normal, axis=1, keepdims=True)


def _facet_quadrature(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gauss points (n_f, q, d) and weights (n_f, q) [m or m²] of degree
    :data:`QUADRATURE_DEGREE` on each facet (skfem's reference rules)."""
    from skfem.quadrature import get_quadrature
    from skfem.refdom import RefLine, RefTri

    dim = corners.shape[2]
    reference, weights = get_quadrature(RefLine if dim == 2 else RefTri, QUADRATURE_DEGREE)
    # x = v0 + Σ_k ξ_k (v_k − v0) over the reference simplex (measure 1/(d−1)!).
    edges = corners[:, 1:] - corners[:, :1]  # (n_f, d−1, d)
    quad = corners[:, None, 0] + np.einsum("kq,fkd->fqd", reference, edges)
    measure, _ = _facet_geometry(corners)
    scale = measure / (1.0 if dim == 2 else 0.5)  # the reference facet's measure
    return quad, weights[None, :] * scale[:, None]


def _distance_to_facets(points: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Distance-like score (0 on the facet) from points (n, d) to facets (n, k, d, d)."""
    x = points[:, None, :]
    origin = corners[:, :, 0]
    if points.shape[1] == 2:
        edge = corners[:, :, 1] - origin
        s = np.clip(np.sum((x - origin) * edge, axis=2) / np.sum(edge * edge, axis=2), 0, 1)
        return np.linalg.norm(x - origin - s[..., None] * edge, axis=2)
    e1, e2 = corners[:, :, 1] - origin, corners[:, :, 2] - origin
    v = x - origin
    a11, a12, a22 = (e1 * e1).sum(2), (e1 * e2).sum(2), (e2 * e2).sum(2)
    b1, b2 = (e1 * v).sum(2), (e2 * v).sum(2)
    det = a11 * a22 - a12 * a12
    l1 = (a22 * b1 - a12 * b2) / det
    l2 = (a11 * b2 - a12 * b1) / det
    l0 = 1.0 - l1 - l2
    normal = np.cross(e1, e2)
    normal /= np.linalg.norm(normal, axis=2, keepdims=True)
    size = np.sqrt(np.linalg.norm(np.cross(e1, e2), axis=2))
    outside = np.maximum(0, -l0) + np.maximum(0, -l1) + np.maximum(0, -l2)
    return np.abs((v * normal).sum(2)) + outside * size


def _normal_conductivity(
    value, mesh, facets: np.ndarray, normal: np.ndarray, local: bool
) -> np.ndarray:
    """K_nn at each facet (n_f,) from a number, (n_elements,) or (n_elements, d, d)."""
    dim = mesh.dim()
    if np.ndim(value) == 0:
        return np.full(len(facets), float(value))
    value = np.asarray(value, dtype=np.float64)
    n_elements = mesh.t.shape[1]
    element = mesh.f2t[0, facets]
    if value.shape == (n_elements,):
        return value[element]
    if value.shape == (n_elements, dim, dim):
        if local:
            return np.einsum("fa,fab,fb->f", normal, value[element], normal)
        bulk = np.einsum("e,eab->ab", _element_measure(mesh), value) / _element_measure(mesh).sum()
        return np.einsum("fa,ab,fb->f", normal, bulk, normal)
    raise InputError(
        "normal_conductivity",
        f"array of shape {value.shape}",
        f"expected a number, ({n_elements},) or ({n_elements}, {dim}, {dim})",
    )


def _element_measure(mesh) -> np.ndarray:
    """Areas (2D) or volumes (3D) of the mesh's simplices."""
    corners = mesh.p[:, mesh.t]  # (d, d + 1, n_elements)
    edges = np.moveaxis(corners[:, 1:] - corners[:, :1], 2, 0)  # (n_e, d, d + 1 − 1)
    factorial = 2.0 if mesh.dim() == 2 else 6.0
    return np.abs(np.linalg.det(edges)) / factorial
