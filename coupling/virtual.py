"""The DEM's own effective conductivity: a virtual conductivity experiment on the frozen
contact network (DESIGN.md, The continuum reference; issue 18).

:func:`virtual_experiment` imposes 1 K at one end of the sample and 0 K at the other
along ``axis``, solves the steady network equations (no convection), and divides the heat
flow per cross-section by the temperature gradient fitted in the sample's interior:

    K_DEM = (Q / S) / (−dT/dx)

a sheet conductance [W/K] in 2D (S a length), a conductivity [W/(m·K)] in 3D. The affine
K = (1/V) Σ H l⊗l of :mod:`coupling.homogenise` is exact on a Bravais lattice and an upper
bound on a disordered network; their ratio is what :func:`virtual_conductivity_field`
applies to the kernel K of the continuum.

What the experiment does with a scene that is not a conductivity sample:

* **the punch** conducts nothing (adiabatic): it is a reservoir at its own temperature in
  the heating run, not part of a conductivity measurement (``punch = "adiabatic"``, or
  ``"absent"`` for a scene without one); the walls across the flow are adiabatic too;
* **the drive**: the two walls normal to ``axis`` at 1 K and 0 K when both have
  conducting contacts (``drive = "walls"``, the interior then the box's fraction
  ``interior``); otherwise — a bed under a free surface, whose top wall touches nothing —
  the particles within one mean diameter of the lowest and of the highest centre along
  ``axis`` (strictly) are held at 1 K and 0 K (``drive = "layers"``, the interior the fraction of the
  span between the centres of the two ends);
* **rattlers**: only the particles of the network component that joins both ends conduct
  anything; the others (particles with no conducting contact, and clusters touching one
  end or none) are removed from the system — it would be singular otherwise — and from the
  gradient's fit, and counted (``removed``, of which ``isolated`` have no conducting
  contact at all).

Measured on the flagship bed at the freeze (the held velocity punch): K_DEM/K_affine = 0.93
across and 0.91 down under the Hertz law (3 particles removed across), 0.92 and 0.90 with
``hertz+gas_gap``; with the ``constant`` law at its default tolerance (1247 of 2371 near
pairs conduct, 56 particles isolated, 90 removed across) 0.59 and 0.40 — a network near
its percolation threshold, where the affine bound is far off. On ``punch_3d`` (Hertz)
0.94, 0.95 across and 0.92 down.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import spsolve

from dem.contacts import SPHERE_SPHERE, SPHERE_WALL
from dem.errors import InputError, RunError
from dem.scene import Scene

__all__ = [
    "VirtualConductivity",
    "VirtualField",
    "virtual_conductivity",
    "virtual_conductivity_field",
    "virtual_conductivity_local",
    "virtual_experiment",
]


@dataclass(frozen=True)
class VirtualConductivity:
    """The result of :func:`virtual_experiment` (module docstring).

    Attributes
    ----------
    conductivity : K_DEM along ``axis`` [W/K in 2D, W/(m·K) in 3D]
    affine : the affine (1/V) Σ H l_a² over the same interior slab and section, each
        contact weighted by the share of its extent along the axis inside the slab [same unit]
    axis : 0 (x), 1 (y), 2 (z)
    flow : heat flow from the hot end [W] under the 1 K difference
    gradient : fitted dT/dx in the interior [K/m] (negative)
    section : cross-section S [m in 2D, m² in 3D]
    drive : "walls" or "layers"
    punch : "adiabatic" or "absent"
    removed : particles left out of the system (not in the component joining both ends)
    isolated : of those, the particles with no conducting contact
    fitted : particles in the interior fit
    dim : 2 or 3
    temperature : (N,) the steady temperatures [K] (NaN for the removed particles)
    """

    conductivity: float
    affine: float
    axis: int
    flow: float
    gradient: float
    section: float
    drive: str
    punch: str
    removed: int
    isolated: int
    fitted: int
    dim: int
    temperature: np.ndarray = field(repr=False, default=None)  # type: ignore[assignment]

    @property
    def ratio(self) -> float:
        """K_DEM / K_affine [-]."""
        return self.conductivity / self.affine if self.affine > 0 else float("nan")

    def summary(self) -> dict:
        """JSON-able account (units: ``unit``)."""
        return {
            "conductivity": self.conductivity,
            "affine": self.affine,
            "ratio": self.ratio,
            "axis": self.axis,
            "unit": "W/K" if self.dim == 2 else "W/(m·K)",
            "flow": self.flow,
            "gradient": self.gradient,
            "section": self.section,
            "drive": self.drive,
            "punch": self.punch,
            "removed": self.removed,
            "isolated": self.isolated,
            "fitted": self.fitted,
        }


def virtual_experiment(
    scene: Scene,
    conductance: np.ndarray,
    axis: int = 0,
    interior: tuple[float, float] = (0.25, 0.75),
    window: tuple[float, float] | None = None,
) -> VirtualConductivity:
    """The packing's effective conductivity along ``axis`` from its own contact network
    (module docstring).

    Parameters
    ----------
    scene : the DEM state (its candidate table defines the network)
    conductance : (n_candidates,) the rows' conductances [W/K]
    axis : the direction of the imposed gradient
    interior : the fraction of the span between the two ends where the gradient is fitted
    window : (low, high) [m] along ``axis``: the experiment on the slab of particles whose
        centres lie there alone (its end layers held, the rest of the packing and the walls
        left out, counted in ``removed``) — a layer of a bed whose conductivity varies with
        depth; None: the whole packing

    Raises
    ------
    InputError
        ``axis`` out of range, a ``window`` that is not (low, high) with low < high.
    RunError
        no conducting path joins the two ends, or too few particles to fit a gradient.
    """
    dim = scene.dim
    if axis not in range(dim):
        raise InputError("axis", axis, f"must be 0..{dim - 1}")
    table, bodies = scene.candidates, scene.bodies
    n = bodies.count
    conductance = np.asarray(conductance, dtype=np.float64)
    x = bodies.position[:, axis]
    diameter = 2.0 * float(bodies.radius.mean())
    inside = np.ones(n, dtype=bool)
    if window is not None:
        low_end, high_end = (float(v) for v in window)
        if not low_end < high_end:
            raise InputError("window", list(window), "must be (low, high) with low < high")
        inside = (x >= low_end) & (x <= high_end)
        if np.count_nonzero(inside) < 2:
            raise RunError(f"virtual conductivity: fewer than 2 particles in the window {window}")
        # Only the pairs within the slab conduct; the walls are not the slab's ends.
        sphere = table.kind == SPHERE_SPHERE
        both_in = inside[table.candidate] & inside[np.where(sphere, table.antagonist, 0)]
        conductance = np.where(sphere & both_in, conductance, 0.0)
    pairs = (table.kind == SPHERE_SPHERE) & (conductance > 0)
    i, j, h = table.candidate[pairs], table.antagonist[pairs], conductance[pairs]
    low, high = 2 * axis, 2 * axis + 1  # dem.obstacles.box_walls: the low then the high wall
    walls = table.kind == SPHERE_WALL
    wall_rows = [walls & (table.antagonist == w) & (conductance > 0) for w in (low, high)]
    if all(rows.any() for rows in wall_rows):
        drive = "walls"
        start, end = 0.0, float(scene.box[axis])
        hot_rows, cold_rows = wall_rows
        held = np.zeros(n, dtype=bool)
        value = np.zeros(n)
    else:
        drive = "layers"
        start, end = float(x[inside].min()), float(x[inside].max())
        hot_rows = cold_rows = np.zeros(table.count, dtype=bool)
        hot_layer = inside & (x < start + diameter)
        cold_layer = inside & (x > end - diameter)
        held = hot_layer | cold_layer
        value = np.where(hot_layer, 1.0, 0.0)
    # The network's components, with two extra nodes for the hot and the cold end.
    hot_node, cold_node = n, n + 1
    hot_members = np.concatenate([table.candidate[hot_rows], np.flatnonzero(held & (value == 1.0))])
    cold_members = np.concatenate(
        [table.candidate[cold_rows], np.flatnonzero(held & (value == 0.0))]
    )
    graph = sparse.coo_matrix(
        (
            np.ones(i.size + hot_members.size + cold_members.size),
            (
                np.concatenate([i, hot_members, cold_members]),
                np.concatenate(
                    [j, np.full(hot_members.size, hot_node), np.full(cold_members.size, cold_node)]
                ),
            ),
        ),
        shape=(n + 2, n + 2),
    )
    _, label = connected_components(graph, directed=False)
    if label[hot_node] != label[cold_node]:
        raise RunError(
            f"virtual conductivity along axis {axis}: no conducting path joins the two ends"
        )
    keep = label[:n] == label[hot_node]
    degree = np.bincount(np.concatenate([i, j]), minlength=n)
    degree += np.bincount(table.candidate[walls & (conductance > 0)], minlength=n)
    isolated = int(np.sum(degree == 0))
    free = keep & ~held
    # A T = b over the free particles of the percolating component.
    index = np.full(n, -1)
    index[free] = np.arange(int(free.sum()))
    diagonal = np.zeros(n)
    np.add.at(diagonal, i, h)
    np.add.at(diagonal, j, h)
    b = np.zeros(n)
    for rows, temperature in ((hot_rows, 1.0), (cold_rows, 0.0)):
        np.add.at(diagonal, table.candidate[rows], conductance[rows])
        np.add.at(b, table.candidate[rows], conductance[rows] * temperature)
    # Held neighbours enter the right-hand side; free–free pairs the matrix.
    np.add.at(b, i, np.where(held[j], h * value[j], 0.0))
    np.add.at(b, j, np.where(held[i], h * value[i], 0.0))
    both = free[i] & free[j]
    m = int(free.sum())
    matrix = sparse.coo_matrix(
        (
            np.concatenate([-h[both], -h[both], diagonal[free]]),
            (
                np.concatenate([index[i[both]], index[j[both]], np.arange(m)]),
                np.concatenate([index[j[both]], index[i[both]], np.arange(m)]),
            ),
        ),
        shape=(m, m),
    ).tocsc()
    temperature = value.copy()
    temperature[free] = spsolve(matrix, b[free]) if m else np.zeros(0)
    if drive == "walls":
        flow = float(np.sum(conductance[hot_rows] * (1.0 - temperature[table.candidate[hot_rows]])))
    else:
        hot = held & (value == 1.0)
        across_ij = hot[i] & ~hot[j]
        across_ji = hot[j] & ~hot[i]
        flow = float(
            np.sum(h[across_ij] * (1.0 - temperature[j[across_ij]]))
            + np.sum(h[across_ji] * (1.0 - temperature[i[across_ji]]))
        )
    span = end - start
    lo, hi = start + interior[0] * span, start + interior[1] * span
    fit = keep & ~held & (x > lo) & (x < hi)
    if fit.sum() < 2:
        raise RunError(f"virtual conductivity along axis {axis}: fewer than 2 particles to fit")
    slope = float(np.polyfit(x[fit], temperature[fit], 1)[0])
    # The sample's cross-section: its extent across the flow (the packing may not fill the box).
    section = float(
        np.prod([np.ptp(bodies.position[:, a]) + diameter for a in range(dim) if a != axis])
    )
    # The affine K_aa over the same slab, each contact weighted by the share of its
    # branch's extent along the axis inside the slab: the affine estimate of the heat
    # crossing the slab's planes, exact on a lattice whatever the slab's alignment (a
    # count of midpoints in the slab is off by up to one pitch in the slab's thickness).
    near, far = np.minimum(x[i], x[j]), np.maximum(x[i], x[j])
    inside = np.clip(np.minimum(far, hi) - np.maximum(near, lo), 0.0, None)
    length = far - near
    share = np.divide(inside, length, out=np.zeros_like(inside), where=length > 0)
    affine = float(np.sum(h * length**2 * share) / (section * (hi - lo)))
    result = VirtualConductivity(
        conductivity=flow / section / -slope,
        affine=affine,
        axis=axis,
        flow=flow,
        gradient=slope,
        section=section,
        drive=drive,
        punch="absent" if scene.punch is None else "adiabatic",
        removed=int(n - keep.sum()),
        isolated=isolated,
        fitted=int(fit.sum()),
        dim=dim,
        temperature=np.where(keep, temperature, np.nan),
    )
    return result


def virtual_conductivity(
    scene: Scene,
    conductance: np.ndarray,
    axis: int = 0,
    interior: tuple[float, float] = (0.25, 0.75),
) -> float:
    """K_DEM along ``axis`` [W/K in 2D, W/(m·K) in 3D]: :func:`virtual_experiment`'s
    ``conductivity`` (see it for the punch, the drive and the rattlers)."""
    return virtual_experiment(scene, conductance, axis, interior).conductivity


@dataclass(frozen=True)
class VirtualField:
    """The continuum's K scaled to the DEM's own conductivity (:func:`virtual_conductivity_field`).

    Attributes
    ----------
    conductivity : (M, d, d) S K S, S = diag(√ratio) [the unit of the K given]
    ratio : (d,) K_DEM/K_affine along each axis [-]
    experiments : the d :class:`VirtualConductivity` results, one per axis
    """

    conductivity: np.ndarray
    ratio: np.ndarray
    experiments: tuple[VirtualConductivity, ...]

    def summary(self) -> dict:
        return {
            "ratio": self.ratio.tolist(),
            "experiments": [e.summary() for e in self.experiments],
        }


def virtual_conductivity_field(
    scene: Scene,
    conductance: np.ndarray,
    conductivity: np.ndarray,
    interior: tuple[float, float] = (0.25, 0.75),
) -> VirtualField:
    """The kernel (affine) K of the continuum scaled, axis by axis, by the ratio of the
    DEM's own conductivity to the affine one measured on the same network:

        K_v(x) = S K(x) S,   S = diag(√ρ_a),   ρ_a = K_DEM,a / K_affine,a

    with K_DEM,a from :func:`virtual_experiment` along each axis a and K_affine,a the
    affine (1/V) Σ H l_a² over the same interior slab. S K S keeps K symmetric positive
    semi-definite and scales K_aa by exactly ρ_a; the spatial pattern of K (the chains,
    the layers) stays the kernel's. A ratio of 1 on a Bravais lattice.

    Parameters
    ----------
    scene : the DEM state at the freeze
    conductance : (n_candidates,) the rows' conductances [W/K] (those K was built from)
    conductivity : (M, d, d) the continuum's K, e.g. ``kernel_homogenise(...).conductivity``
        per element [W/K in 2D, W/(m·K) in 3D]
    interior : passed to :func:`virtual_experiment`

    Returns
    -------
    VirtualField
    """
    conductivity = np.asarray(conductivity, dtype=np.float64)
    dim = scene.dim
    if conductivity.ndim != 3 or conductivity.shape[1:] != (dim, dim):
        raise InputError(
            "conductivity", f"array of shape {conductivity.shape}", f"expected (M, {dim}, {dim})"
        )
    experiments = tuple(virtual_experiment(scene, conductance, a, interior) for a in range(dim))
    ratio = np.array([e.ratio for e in experiments])
    if not np.all(np.isfinite(ratio) & (ratio > 0)):
        raise RunError(f"virtual conductivity: ratios {ratio.tolist()} are not all positive")
    scale = np.sqrt(ratio)
    scaled = conductivity * scale[None, :, None] * scale[None, None, :]
    return VirtualField(scaled, ratio, experiments)


def virtual_conductivity_local(
    scene: Scene,
    conductance: np.ndarray,
    at: np.ndarray,
    coverage: np.ndarray,
    width: float,
    interior: tuple[float, float] = (0.25, 0.75),
) -> np.ndarray:
    """K of the DEM's own network at points, from its response to imposed gradients.

    The d experiments of :func:`virtual_experiment` (one per axis) give steady
    temperatures T^(e); at each point x their heat-flux densities and temperature
    gradients, coarse-grained with the kernel of
    :func:`coupling.homogenise.kernel_homogenise` (the Gaussian of σ = w/√12),

        q^(e)(x) = Σ_c Q_c^(e) l_c k(x − x_c) / Z(x),   Q_c = H_c (T_i − T_j), l_c = x_j − x_i
        g^(e)(x) = the slope of T^(e) fitted by weighted least squares over the particles,
                   weights k(x − x_i)

    give K(x) = −[q^(1) … q^(d)] [g^(1) … g^(d)]⁻¹, symmetrised and with negative
    eigenvalues set to 0. On a Bravais lattice the profiles are linear and K(x) is the
    kernel's affine K; on a disordered network it is what the network conducts under a
    gradient, contact by contact, where the affine K assumes every contact follows the
    mean gradient.

    Parameters
    ----------
    scene, conductance : as :func:`virtual_experiment`
    at : (M, d) where K is wanted [m] (e.g. the FEM elements' centroids)
    coverage : (M,) Z(x), the kernel's weight inside the domain
        (``kernel_homogenise(...).coverage`` at the same points)
    width : coarse-graining width w [m]

    Returns
    -------
    (M, d, d) K [W/K in 2D, W/(m·K) in 3D]; NaN where the fit is singular (fewer than d + 1
    particles in reach, or gradients that do not span the plane/space): the caller keeps
    its affine K there.
    """
    from scipy.spatial import cKDTree

    at = np.asarray(at, dtype=np.float64)
    dim = scene.dim
    sigma = width / np.sqrt(12.0)
    cutoff = 4.0 * sigma
    norm = (2.0 * np.pi * sigma**2) ** (-dim / 2)
    experiments = [virtual_experiment(scene, conductance, a, interior) for a in range(dim)]
    table, position = scene.candidates, scene.bodies.position
    pairs = (table.kind == SPHERE_SPHERE) & (conductance > 0)
    i, j, h = table.candidate[pairs], table.antagonist[pairs], conductance[pairs]
    branch = position[j] - position[i]
    middle = 0.5 * (position[i] + position[j])
    targets = cKDTree(at)
    near_c = targets.sparse_distance_matrix(cKDTree(middle), cutoff, output_type="coo_matrix")
    kernel_c = norm * np.exp(-0.5 * (near_c.data / sigma) ** 2)
    near_p = targets.sparse_distance_matrix(cKDTree(position), cutoff, output_type="coo_matrix")
    weight_p = np.exp(-0.5 * (near_p.data / sigma) ** 2)
    offset = position[near_p.col] - at[near_p.row]  # (nnz, d)
    flux = np.zeros((len(at), dim, dim))  # [:, :, e] = q^(e)
    gradient = np.zeros((len(at), dim, dim))  # [:, :, e] = g^(e)
    for e, experiment in enumerate(experiments):
        temperature = experiment.temperature
        flow = h * (temperature[i] - temperature[j])
        flow = np.where(np.isfinite(flow), flow, 0.0)  # pairs inside removed clusters
        np.add.at(
            flux[:, :, e], near_c.row, (kernel_c * flow[near_c.col])[:, None] * branch[near_c.col]
        )
        values = temperature[near_p.col]
        known = np.isfinite(values)
        w = np.where(known, weight_p, 0.0)
        # Weighted least squares for T ≈ a + g·(x_i − x): normal equations per target.
        basis = np.concatenate([np.ones((len(w), 1)), offset], axis=1)  # (nnz, d + 1)
        normal = np.zeros((len(at), dim + 1, dim + 1))
        right = np.zeros((len(at), dim + 1))
        np.add.at(normal, near_p.row, w[:, None, None] * basis[:, :, None] * basis[:, None, :])
        np.add.at(right, near_p.row, (w * np.where(known, values, 0.0))[:, None] * basis)
        solvable = np.linalg.cond(normal) < 1e10
        solution = np.full((len(at), dim + 1), np.nan)
        solution[solvable] = np.linalg.solve(normal[solvable], right[solvable][..., None])[..., 0]
        gradient[:, :, e] = solution[:, 1:]
    flux /= np.where(coverage > 0, coverage, np.nan)[:, None, None]
    result = np.full((len(at), dim, dim), np.nan)
    good = np.isfinite(gradient).all(axis=(1, 2)) & (np.abs(np.linalg.det(gradient)) > 0)
    good &= np.linalg.cond(np.where(good[:, None, None], gradient, np.eye(dim))) < 1e6
    k = -flux[good] @ np.linalg.inv(gradient[good])
    k = 0.5 * (k + np.swapaxes(k, 1, 2))
    values, vectors = np.linalg.eigh(k)
    k = vectors @ (np.clip(values, 0.0, None)[..., None] * np.swapaxes(vectors, 1, 2))
    result[good] = k
    return result
