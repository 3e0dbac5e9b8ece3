"""Loose, non-overlapping polydisperse packings, generated in O(N) from a seed.

The particles are laid in rows along x from the floor up, each row filled with the drawn
radii side by side (centre spacing r_a + r_b + a random gap), the rows on a lattice of
spacing s = 2·R_max·(1 + margin) along the other axes (y, then z in 3D; the last axis is
vertical). Each centre is jittered along the lattice axes by at most s/2 − R_i, so two
particles of neighbouring rows stay at least R_a + R_b apart along that axis alone: no
overlap is possible, by construction, whatever the draw. The result is loose (a packing
fraction of roughly 0.5 in 2D), ready for deposition under gravity.

:func:`lattice_geometry` gives the Bravais lattices of the verification cases (square and
triangular in 2D, simple cubic in 3D) between a hot and a cold wall.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dem.errors import InputError

__all__ = ["LatticeGeometry", "lattice_geometry", "loose_packing"]


def loose_packing(
    count: int,
    radius_min: float,
    radius_max: float,
    box: np.ndarray,
    seed: int,
    margin: float = 0.05,
) -> tuple[np.ndarray, np.ndarray]:
    """Centres and radii of a loose packing filling the box from the floor.

    Parameters
    ----------
    count : number of particles N
    radius_min, radius_max : radii are uniform in [radius_min, radius_max] [m]
    box : (dim,) box extent [m]; the box is [0, box]
    seed : seed of ``numpy.random.default_rng``; the same seed gives the same packing
    margin : lattice spacing beyond 2·R_max, and largest extra gap in a row, as a
        fraction of 2·R_max [-]

    Returns
    -------
    position : (N, dim) [m]
    radius : (N,) [m]

    Raises
    ------
    InputError
        when the particles do not fit in the box (``particles.count``), or a row is
        narrower than one particle (``box.size``).
    """
    box = np.asarray(box, dtype=np.float64)
    dim = box.shape[0]
    rng = np.random.default_rng(seed)
    radius = rng.uniform(radius_min, radius_max, size=count)
    gap = rng.uniform(0.0, margin * 2.0 * radius_max, size=count)
    jitter = rng.uniform(-1.0, 1.0, size=(count, dim - 1))

    spacing = 2.0 * radius_max * (1.0 + margin)
    # Rows are indexed by their lattice cell along the axes 1..dim-1 (y, then z).
    cells_per_axis = np.floor(box[1:] / spacing).astype(np.int64)
    if box[0] < 2.0 * radius_max or np.any(cells_per_axis < 1):
        raise InputError(
            "box.size", box.tolist(), f"too small for one particle of radius {radius_max} m"
        )
    rows_available = int(np.prod(cells_per_axis))

    def cell_centre(row: int) -> np.ndarray:
        lattice_index = np.unravel_index(row, cells_per_axis[::-1])[::-1]
        return (np.asarray(lattice_index) + 0.5) * spacing

    position = np.empty((count, dim))
    row, x, previous_radius = 0, 0.0, 0.0
    centre = cell_centre(row)
    for k in range(count):
        r = radius[k]
        x_next = x + previous_radius + r + gap[k] if k > 0 else r + 0.5 * gap[k]
        if x_next + r > box[0]:
            row += 1
            if row >= rows_available:
                raise InputError(
                    "particles.count",
                    count,
                    f"more particles than fit in the box: only {k} of radius up to {radius_max} m"
                    f" fit in a loose packing of box.size = {box.tolist()}",
                )
            centre = cell_centre(row)
            x_next = r + 0.5 * gap[k]
        position[k, 0] = x_next
        position[k, 1:] = centre + jitter[k] * (0.5 * spacing - r)
        x, previous_radius = x_next, r
    return position, radius


@dataclass(frozen=True)
class LatticeGeometry:
    """A Bravais lattice of touching equal spheres between the box's left and right walls.

    Heat is meant to flow along x: the first and last sites along x touch the left and
    right walls. Square (2D) and simple cubic (3D): sites at d/2 + k d along every axis.
    Triangular (2D): columns along y at x = d/2 + k a, a = (√3/2) d; the even columns hold
    ``rows`` sites at y = d/2 + j d, the odd ones ``rows`` + 1 at y = j d, so that the lines
    y = 0 and y = rows·d are mirror lines of the lattice: the odd columns' end sites sit on
    them (centred on the bottom wall, half the sphere beyond it, and on the top wall when the
    box is rows·d high) and stand for half a site (:meth:`capacity_weights`). Every site
    has its six neighbours at distance d, or their mirror images; every site of the first
    and last column touches its wall.

    Attributes
    ----------
    kind : "square", "triangular" or "cubic"
    spacing : d, the distance between neighbouring centres [m]; radius d/2
    sites : sites per axis (columns along x, rows along y [and z]; the triangular lattice's
        odd columns hold rows + 1)
    pitch : distance between neighbouring columns along x [m] (d, or a = √3/2·d)
    cell : the lattice's volume per site [m² in 2D, m³ in 3D]: d², √3/2·d², d³
    """

    kind: str
    spacing: float
    sites: tuple[int, ...]
    pitch: float
    cell: float

    @property
    def count(self) -> int:
        if self.kind == "triangular":  # the odd columns hold one site more
            return int(np.prod(self.sites)) + self.sites[0] // 2
        return int(np.prod(self.sites))

    @property
    def radius(self) -> float:
        return 0.5 * self.spacing

    @property
    def section(self) -> float:
        """The sample's extent across the flow [m in 2D, m² in 3D]: rows·d per axis (the
        triangular lattice's between its mirror lines)."""
        return float(np.prod([n * self.spacing for n in self.sites[1:]]))

    def conductances(self, conductivity: float) -> tuple[float, float]:
        """(H, H_w) [W/K] giving the lattice the affine conductivity ``conductivity``
        (DESIGN.md: K = (1/V) Σ H l⊗l, i.e. K = H (square, 2D sheet), √3·H (triangular),
        H/d (cubic)) and walls of conductance H_w = 2K·d^(dim−2): the half cell between a
        wall and the first centres, d/2 of continuum, so the wall is perfectly conducting
        (1/h_w = A_w/ΣH_w − δ/K = 0)."""
        d = self.spacing
        if self.kind == "square":
            return conductivity, 2.0 * conductivity
        if self.kind == "triangular":
            return conductivity / np.sqrt(3.0), 2.0 * conductivity
        return conductivity * d, 2.0 * conductivity * d

    def capacity_weights(self) -> np.ndarray:
        """(count,) fraction of the lattice cell's capacity each site carries, in the order
        of :meth:`positions`: 1, except the triangular lattice's sites on its mirror lines
        (the odd columns' end sites, at y = 0 and y = rows·d), which carry ½: they
        have half their neighbours, and stand for half a site of the lattice folded about
        the line. Every site then has the infinite lattice's ratio of conductance along x
        to capacity, and the sample's affine K_xx = Σ H l_x² / (L × rows·d) is √3·H
        exactly, so the slab's solution T(x, t) satisfies every site's equation to O(d²).
        (Free edges with whole sites instead lack neighbours along the flow and lag: an
        O(d) error spreading from the edges over the diffusion length, docs/validation.md.)"""
        weights = np.ones(self.count)
        if self.kind == "triangular":
            columns, rows = self.sites
            start = 0
            for k in range(columns):
                size = rows + (k % 2)
                if k % 2:
                    weights[[start, start + size - 1]] = 0.5
                start += size
        return weights

    def positions(self) -> np.ndarray:
        """(count, dim) centres [m], ordered column by column along x, then y (then z)."""
        d = self.spacing
        if self.kind == "triangular":
            columns, rows = self.sites
            x = 0.5 * d + self.pitch * np.arange(columns)
            points = [
                [x[k], (0.5 * d + d * j) if k % 2 == 0 else d * j]
                for k in range(columns)
                for j in range(rows + (k % 2))
            ]
            return np.array(points, dtype=np.float64)
        axes = [0.5 * d + d * np.arange(n) for n in self.sites]
        grid = np.meshgrid(*axes, indexing="ij")
        return np.stack([g.ravel() for g in grid], axis=1)


def lattice_geometry(kind: str, columns: int, rows: int, box: np.ndarray) -> LatticeGeometry:
    """The lattice of ``kind`` with ``columns`` sites wall to wall along x in ``box``.

    Parameters
    ----------
    kind : "square" or "triangular" (2D box), "cubic" (3D box)
    columns : sites along x (≥ 2); the spacing d is L/columns (square, cubic) or
        L/(1 + (columns − 1)·√3/2) (triangular), L = box[0]
    rows : sites along y (and z); 0 for as many as fit in the box
    box : (dim,) box extent [m]

    Raises
    ------
    InputError
        a kind that does not match the box's dimension (``lattice.kind``), or a box too
        low for one row or for ``rows`` rows (``lattice.rows``).
    """
    box = np.asarray(box, dtype=np.float64)
    dim = box.shape[0]
    if (kind == "cubic") != (dim == 3):
        raise InputError(
            "lattice.kind", kind, f"does not fit case.dim = {dim} (square, triangular: 2; cubic: 3)"
        )
    if kind == "triangular":
        pitch = np.sqrt(3.0) / 2.0
        spacing = box[0] / (1.0 + (columns - 1) * pitch)
        pitch *= spacing
        # Between the mirror lines y = 0 and y = m·d.
        fit = [int(np.floor(box[1] / spacing + 1e-9))]
        cell = np.sqrt(3.0) / 2.0 * spacing**2
    else:
        spacing = box[0] / columns
        pitch = spacing
        fit = [int(np.floor(extent / spacing + 1e-9)) for extent in box[1:]]
        cell = spacing**dim
    if rows > 0:
        if any(rows > f for f in fit):
            raise InputError(
                "lattice.rows", rows,
                f"more rows than fit: at most {min(fit)} of spacing {spacing:.4g} m"
                f" in box.size = {box.tolist()}",
            )  # fmt: skip
        fit = [rows] * len(fit)
    if min(fit) < 1:
        raise InputError(
            "box.size", box.tolist(), f"too low for one row of the {kind} lattice of spacing {spacing:.4g} m"
        )  # fmt: skip
    return LatticeGeometry(kind, float(spacing), (columns, *fit), float(pitch), float(cell))
