"""Bravais lattices of touching equal spheres: the geometry a lattice case declares.

The verification cases put a square or triangular (2D) or simple cubic (3D) lattice
between a hot and a cold wall (``[lattice]``). Its spacing, sites and conductances follow
from the case's keys alone, and the loader needs them to fill derived defaults
(``particles.count``, the radii, the conductances giving ``lattice.conductivity``), so the
geometry lives here, beside the loader, where the case layer can use it without importing
the DEM; :mod:`dem.packing` re-exports it for the scene builder.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cases.errors import InputError

__all__ = ["LatticeGeometry", "lattice_geometry"]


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
