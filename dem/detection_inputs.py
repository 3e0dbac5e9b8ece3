"""The contact detector's inputs as its kernels take them, validated.

:class:`dem.detection.Detector` reads the bodies' positions and radii, the walls and the
punch at every update. This module turns them into the flat, contiguous float64 arrays of
``dem._kernels.detection`` and refuses what the kernels cannot take (wrong shapes,
non-finite values, walls whose normals are not unit, a punch of an unknown shape) with an
:class:`~dem.errors.InputError` naming the field. Walls and punch come with byte keys
(:class:`Obstacles`) so that an unchanged geometry is recognised bitwise and neither
validated again nor the cause of a rebuild.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from dem._kernels import detection as kernels
from dem.bodies import Bodies
from dem.errors import InputError
from dem.obstacles import PUNCH_BOX, PUNCH_CYLINDER, Punch, Walls

__all__ = [
    "MAX_WALLS",
    "Obstacles",
    "bodies_arrays",
    "check_finite_positions",
    "check_punch",
    "check_radius",
    "check_walls",
    "non_negative",
    "obstacle_arrays",
    "obstacles_record",
]

#: Walls are tracked as bits of one int64 per particle.
MAX_WALLS = 63


class Obstacles(NamedTuple):
    """Walls and punch as the kernels take them, with byte keys that detect any change."""

    wall_normal: np.ndarray  # (n_walls, dim), unit, inward
    wall_offset: np.ndarray  # (n_walls,) [m]
    punch_shape: int  # PUNCH_BOX, PUNCH_CYLINDER or kernels.NO_PUNCH
    punch_centre: np.ndarray  # (dim,) [m]
    punch_half: np.ndarray  # (dim,) [m]
    walls_key: tuple
    punch_key: tuple

    def kernel_arguments(self) -> tuple:
        return (
            self.wall_normal, self.wall_offset, self.punch_shape, self.punch_centre,
            self.punch_half,
        )  # fmt: skip


def bodies_arrays(dim: int, bodies: Bodies) -> tuple[np.ndarray, np.ndarray]:
    """The bodies' positions (N, dim) [m] and radii (N,) [m], contiguous float64.

    Raises
    ------
    InputError
        when the shapes do not match ``dim`` and each other.
    """
    position = np.ascontiguousarray(bodies.position, dtype=np.float64)
    radius = np.ascontiguousarray(bodies.radius, dtype=np.float64)
    if position.ndim != 2 or position.shape[1] != dim:
        raise InputError("bodies.position", position.shape, f"must have shape (N, {dim})")
    if radius.shape != (position.shape[0],):
        raise InputError("bodies.radius", radius.shape, f"must have shape ({position.shape[0]},)")
    return position, radius


def obstacle_arrays(
    dim: int,
    walls: Walls | None,
    punch: Punch | None,
    reference: Obstacles,
    no_punch: np.ndarray,
) -> Obstacles:
    """Walls and punch as flat arrays, validated unless unchanged since ``reference`` (the
    obstacles of the last rebuild).

    Parameters
    ----------
    dim : 2 or 3
    walls : planes n·x = c with inward unit normals, or None
    punch : the punch, or None
    reference : the obstacles of the last rebuild, whose keys mark what was validated
    no_punch : (dim,) zeros, passed as the centre and half extents when there is no punch

    Raises
    ------
    InputError
        naming the wall or punch field that the kernels cannot take.
    """
    if walls is None:
        wall_normal, wall_offset = reference.wall_normal[:0], reference.wall_offset[:0]
    else:
        wall_normal = np.ascontiguousarray(walls.normal, dtype=np.float64)
        wall_offset = np.ascontiguousarray(walls.offset, dtype=np.float64)
    if punch is None:
        punch_shape, punch_centre, punch_half = kernels.NO_PUNCH, no_punch, no_punch
    else:
        punch_shape = punch.shape
        punch_centre = np.ascontiguousarray(punch.centre, dtype=np.float64)
        punch_half = np.ascontiguousarray(punch.half, dtype=np.float64)
        # Plain Python on dim numbers: cheaper than numpy calls at every step.
        if punch_centre.shape != (dim,) or not all(map(math.isfinite, punch_centre.tolist())):
            raise InputError(
                "punch.centre",
                punch_centre.tolist(),
                f"must be {dim} finite coordinates [m]",
            )
    obstacles = obstacles_record(wall_normal, wall_offset, punch_shape, punch_centre, punch_half)
    if obstacles.walls_key != reference.walls_key:
        check_walls(dim, wall_normal, wall_offset)
    if obstacles.punch_key != reference.punch_key and punch_shape != kernels.NO_PUNCH:
        check_punch(dim, punch_shape, punch_half)
    return obstacles


def check_walls(dim: int, normal: np.ndarray, offset: np.ndarray) -> None:
    """Refuse walls the kernels cannot take: shapes, more than :data:`MAX_WALLS`, a normal
    that is not a finite unit vector, an offset that is not finite [m]."""
    if offset.ndim != 1:
        raise InputError("walls.offset", offset.shape, "must have shape (n_walls,)")
    n_walls = offset.shape[0]
    if normal.shape != (n_walls, dim):
        raise InputError("walls.normal", normal.shape, f"must have shape ({n_walls}, {dim})")
    if n_walls > MAX_WALLS:
        raise InputError("walls.count", n_walls, f"at most {MAX_WALLS} walls")
    length = np.sqrt(np.sum(normal * normal, axis=1))
    # Unit to 1e-9: looser would bias every wall gap; tighter rejects rounded input.
    bad = np.flatnonzero(~(np.isfinite(offset) & (np.abs(length - 1.0) <= 1e-9)))
    if bad.size:
        k = int(bad[0])
        raise InputError(f"walls.normal[{k}]", normal[k].tolist(), "must be a finite unit vector")


def check_punch(dim: int, shape: int, half: np.ndarray) -> None:
    """Refuse a punch the kernels cannot take: an unknown shape, a cylinder in 2D, half
    extents that are not finite and > 0 [m]."""
    if shape not in (PUNCH_BOX, PUNCH_CYLINDER):
        raise InputError("punch.shape", shape, "must be PUNCH_BOX or PUNCH_CYLINDER")
    if shape == PUNCH_CYLINDER and dim != 3:
        raise InputError("punch.shape", shape, "a cylinder punch exists in 3D only")
    if half.shape != (dim,) or not all(math.isfinite(h) and h > 0.0 for h in half.tolist()):
        raise InputError("punch.half", half.tolist(), f"must be {dim} finite half extents > 0 [m]")


def check_radius(radius: np.ndarray, max_radius: float | None) -> float:
    """The radius [m] the cells are sized for: ``max_radius``, or the largest of ``radius``
    when that is None.

    Raises
    ------
    InputError
        for a radius that is not finite and > 0, or one above ``max_radius``.
    """
    bad = np.flatnonzero(~(np.isfinite(radius) & (radius > 0.0)))
    if bad.size:
        raise InputError(
            f"bodies.radius[{bad[0]}]", float(radius[bad[0]]), "must be finite and > 0 [m]"
        )
    largest = float(radius.max()) if radius.size else 0.0
    if max_radius is None:
        return largest
    if largest > max_radius:
        k = int(np.argmax(radius))
        raise InputError(
            f"bodies.radius[{k}]", largest, f"exceeds detector.max_radius = {max_radius} m"
        )
    return max_radius


def non_negative(field: str, value: float) -> float:
    """``value`` as a float, refused unless finite and ≥ 0 (a length [m])."""
    value = float(value)
    if not (math.isfinite(value) and value >= 0.0):
        raise InputError(field, value, "must be finite and ≥ 0 [m]")
    return value


def obstacles_record(
    wall_normal, wall_offset, punch_shape, punch_centre, punch_half, copy=False
) -> Obstacles:
    """The :class:`Obstacles` of these arrays (copied with ``copy``), with their keys."""
    if copy:
        wall_normal, wall_offset = wall_normal.copy(), wall_offset.copy()
        punch_centre, punch_half = punch_centre.copy(), punch_half.copy()
    # Exact bytes (and shapes) of the geometry: a cheap, bitwise change detector.
    walls_key = (wall_normal.shape, wall_normal.tobytes(), wall_offset.shape, wall_offset.tobytes())
    punch_key = (int(punch_shape), punch_half.shape, punch_half.tobytes())
    return Obstacles(
        wall_normal, wall_offset, int(punch_shape), punch_centre, punch_half, walls_key, punch_key
    )


def check_finite_positions(position: np.ndarray) -> None:
    """Refuse a position that is not finite, naming the first such particle."""
    bad = np.flatnonzero(~np.all(np.isfinite(position), axis=1))
    if bad.size:
        raise InputError(
            f"bodies.position[{bad[0]}]", position[bad[0]].tolist(), "must be finite [m]"
        )
