"""Loose, non-overlapping polydisperse packings, generated in O(N) from a seed.

The particles are laid in rows along x from the floor up, each row filled with the drawn
radii side by side (centre spacing r_a + r_b + a random gap), the rows on a lattice of
spacing s = 2·R_max·(1 + margin) along the other axes (y, then z in 3D; the last axis is
vertical). Each centre is jittered along the lattice axes by at most s/2 − R_i, so two
particles of neighbouring rows stay at least R_a + R_b apart along that axis alone: no
overlap is possible, by construction, whatever the draw. The result is loose (a packing
fraction of roughly 0.5 in 2D), ready for deposition under gravity.

:func:`lattice_geometry` (defined in :mod:`cases.lattice`, where the case loader reads it
without importing the DEM) gives the Bravais lattices of the verification cases (square
and triangular in 2D, simple cubic in 3D) between a hot and a cold wall.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace

import numpy as np

from cases.lattice import LatticeGeometry, lattice_geometry  # re-exported: the builder's
from dem.errors import InputError

__all__ = [
    "LatticeGeometry",
    "core_packing_fraction",
    "lattice_geometry",
    "loose_packing",
    "region_packing_fraction",
    "scaled_friction",
]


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


def core_packing_fraction(
    position: np.ndarray,
    radius: np.ndarray,
    box: np.ndarray,
    margin: float | None = None,
    samples: int = 2**17,
) -> tuple[float, int]:
    """Solid fraction of a bed's core, by counting the points of a quasi-random (Halton,
    unscrambled: deterministic) point set that lie inside a particle (a 2D monolayer's
    discs: the area fraction in the plane of the centres).

    The core is the box less ``margin`` [m] from the side walls and the floor and below
    the bed's top (the highest particle surface) by ``margin`` — the walls order the
    packing within a diameter or two, and the top is ragged. Default margin: two mean
    diameters. A low-discrepancy set, not a regular grid: a grid aligned with an ordered
    packing aliases (+0.6 % on a square lattice at a twentieth of a diameter); the Halton
    set's error falls nearly as 1/samples.

    Returns
    -------
    (fraction, points): the solid fraction [-] and the number of points sampled (NaN and
    0 when the core is empty: a bed shallower than two margins).
    """

    position = np.asarray(position, dtype=np.float64)
    radius = np.asarray(radius, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    if radius.size == 0:
        return float("nan"), 0
    diameter = 2.0 * float(radius.mean())
    margin = 2.0 * diameter if margin is None else margin
    top = float(np.max(position[:, -1] + radius))
    low = np.full(box.shape, margin)
    high = box - margin
    high[-1] = top - margin
    if np.any(high <= low):
        return float("nan"), 0
    return region_packing_fraction(position, radius, low, high, samples), samples


def region_packing_fraction(
    position: np.ndarray,
    radius: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    samples: int = 2**17,
) -> float:
    """Solid fraction of the box [low, high] [m]: the share of an unscrambled Halton point
    set in it that lies inside a particle (:func:`core_packing_fraction`'s sampling, for any
    box: a slab of a bed, the region its probes span). NaN for an empty box."""
    from scipy.spatial import cKDTree
    from scipy.stats import qmc

    position = np.asarray(position, dtype=np.float64)
    radius = np.asarray(radius, dtype=np.float64)
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    if radius.size == 0 or np.any(high <= low):
        return float("nan")
    points = low + (high - low) * qmc.Halton(d=low.size, scramble=False).random(samples)
    k = min(8, radius.size)  # the nearest centres: one of them covers a covered point
    distance, index = cKDTree(position).query(points, k=k)
    distance = distance.reshape(samples, k)
    index = index.reshape(samples, k)
    inside = np.any(distance <= radius[index], axis=1)
    return float(inside.mean())


@contextmanager
def scaled_friction(scene, factor: float) -> Iterator[None]:
    """Within the block, every pair's Coulomb coefficient is ``factor`` times the case's
    (``run.deposition_friction_factor``); the scene's material table is put back after,
    whatever happens. A bed poured with less friction settles denser, and stays as it is
    when the friction comes back (friction only adds to its stability): the standard way
    to a laboratory bed's 0.58–0.64 from a frictional deposition's 0.52–0.54 (3D)."""
    if factor == 1.0:
        yield
        return
    materials = scene.materials
    scene.materials = replace(materials, friction=materials.friction * factor)
    try:
        yield
    finally:
        scene.materials = materials
