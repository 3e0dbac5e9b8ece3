"""Rigid obstacles: the box walls (planes) and the punch (a driven rigid body).

Geometry is kept as flat float64 arrays so detection kernels take it directly.

Walls
    Plane ``k`` is the set n_k·x = c_k with n_k the unit normal pointing *into* the box, so
    a particle of centre x and radius R has the gap g = n_k·x − c_k − R.

Punch
    Axis-aligned, its axis along the vertical (last) coordinate. ``shape``:
    :data:`PUNCH_BOX` (a rectangle in 2D, a box in 3D) with half extents ``half[k]``, or
    :data:`PUNCH_CYLINDER` (3D only) with radius ``half[0]`` and half height ``half[-1]``.
    The closest point of the punch to a sphere centre covers faces, edges and corners alike.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

__all__ = [
    "DRIVE_FORCE",
    "DRIVE_VELOCITY",
    "PUNCH_BOX",
    "PUNCH_CYLINDER",
    "Punch",
    "PunchDrive",
    "Walls",
    "box_walls",
]

PUNCH_BOX = 0
PUNCH_CYLINDER = 1
DRIVE_VELOCITY = 0
DRIVE_FORCE = 1

_WALL_NAMES = {
    2: ("left", "right", "bottom", "top"),
    3: ("left", "right", "front", "back", "bottom", "top"),
}


@dataclass
class Walls:
    """Planar walls, inward normals.

    Attributes
    ----------
    names : tuple of str
    normal : ndarray, shape (n_walls, dim)     unit inward normal [-]
    offset : ndarray, shape (n_walls,)         c in n·x = c [m]
    material : ndarray of int64, shape (n_walls,)
    temperature : ndarray, shape (n_walls,)    imposed temperature [K]
    """

    names: tuple[str, ...]
    normal: np.ndarray
    offset: np.ndarray
    material: np.ndarray
    temperature: np.ndarray

    @property
    def count(self) -> int:
        return len(self.names)

    def copy(self) -> Walls:
        """A deep copy (every array copied)."""
        return replace(
            self,
            normal=self.normal.copy(),
            offset=self.offset.copy(),
            material=self.material.copy(),
            temperature=self.temperature.copy(),
        )


def box_walls(extent: np.ndarray, material: int, temperature: float) -> Walls:
    """The 2·dim walls of the box [0, extent[0]] × … × [0, extent[dim−1]].

    Parameters
    ----------
    extent : (dim,) box size [m]
    material : material id of every wall
    temperature : imposed temperature of every wall [K]
    """
    extent = np.asarray(extent, dtype=np.float64)
    dim = extent.shape[0]
    normal = np.zeros((2 * dim, dim))
    offset = np.zeros(2 * dim)
    for axis in range(dim):
        normal[2 * axis, axis] = 1.0  # low wall: n = +e_axis, plane x_axis = 0
        normal[2 * axis + 1, axis] = -1.0  # high wall: n = −e_axis, plane −x_axis = −L
        offset[2 * axis + 1] = -extent[axis]
    return Walls(
        names=_WALL_NAMES[dim],
        normal=normal,
        offset=offset,
        material=np.full(2 * dim, material, dtype=np.int64),
        temperature=np.full(2 * dim, temperature, dtype=np.float64),
    )


@dataclass(frozen=True)
class PunchDrive:
    """How the punch is driven (applied by the mechanics).

    Attributes
    ----------
    mode : int
        :data:`DRIVE_VELOCITY` (descend at ``speed`` until the face is ``depth`` below the
        bed's initial surface, then hold) or :data:`DRIVE_FORCE` (a constant downward
        ``force``, the punch free to move vertically).
    speed : float   descent speed [m/s], > 0
    depth : float   target depth of the face below the bed's initial surface [m]
    force : float   downward force [N] (in 2D, on the monolayer's punch)
    """

    mode: int
    speed: float
    depth: float
    force: float


@dataclass
class Punch:
    """The punch: a rigid, axis-aligned body at imposed temperature.

    Attributes
    ----------
    shape : int                   PUNCH_BOX or PUNCH_CYLINDER
    centre : ndarray, (dim,)      [m]
    half : ndarray, (dim,)        half extents (box) or (radius, …, half height) [m]
    velocity : ndarray, (dim,)    [m/s]
    material : int
    temperature : float           [K]
    mass : float                  [kg] (used by the force drive)
    drive : PunchDrive
    surface_reference : float
        Height of the bed's surface when the punch was placed [m]; the velocity drive's
        target depth is measured from it.
    """

    shape: int
    centre: np.ndarray
    half: np.ndarray
    velocity: np.ndarray
    material: int
    temperature: float
    mass: float
    drive: PunchDrive
    surface_reference: float

    def copy(self) -> Punch:
        """A deep copy (every array copied; the drive is immutable and shared)."""
        return replace(
            self, centre=self.centre.copy(), half=self.half.copy(), velocity=self.velocity.copy()
        )

    @property
    def face_height(self) -> float:
        """Height of the punch's lower face [m]."""
        return float(self.centre[-1] - self.half[-1])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box (low corner, high corner) [m]."""
        extent = self.half.copy()
        if self.shape == PUNCH_CYLINDER:
            extent[:-1] = self.half[0]  # the radius, whatever the other horizontal entries hold
        return self.centre - extent, self.centre + extent

    def closest_point(self, x: np.ndarray) -> np.ndarray:
        """Closest point of the punch to each row of ``x`` (N, dim); reference, not a kernel."""
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        low, high = self.bounds()
        q = np.clip(x, low, high)
        if self.shape == PUNCH_CYLINDER:
            radial = x[:, :-1] - self.centre[:-1]
            rho = np.linalg.norm(radial, axis=1)
            scale = np.minimum(1.0, self.half[0] / np.maximum(rho, 1e-300))
            q[:, :-1] = self.centre[:-1] + radial * scale[:, None]
        return q
