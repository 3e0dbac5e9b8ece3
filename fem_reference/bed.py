"""What the continuum geometry needs of a DEM state, as plain arrays: the one reader.

The FEM reference does not import the DEM (numba, the contact solver): it reads a DEM
state file itself — the few datasets of docs/state-format.md it needs, with h5py — or
takes the same arrays from any object shaped like a ``dem.scene.Scene`` (duck-typed:
``box``, ``bodies.position``, ``bodies.radius``, ``walls.names/normal/offset``,
``punch.shape/centre/half``). Everything else of the state (velocities, materials,
contacts) stays with the DEM.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cases.errors import InputError

__all__ = ["PUNCH_BOX", "PUNCH_CYLINDER", "BedPunch", "BedState", "bed_state", "read_bed_state"]

#: Punch shape codes of the state file (docs/state-format.md, ``/punch/shape``).
PUNCH_BOX, PUNCH_CYLINDER = 0, 1
_FORMAT, _VERSION = "demfem-state", 1


@dataclass(frozen=True)
class BedPunch:
    """The punch: ``shape`` (:data:`PUNCH_BOX` or :data:`PUNCH_CYLINDER`), ``centre``
    (dim,) [m], ``half`` (dim,) [m] half extents (a cylinder: radius, …, half height)."""

    shape: int
    centre: np.ndarray
    half: np.ndarray

    @property
    def face_height(self) -> float:
        """Height of the punch's lower face [m]."""
        return float(self.centre[-1] - self.half[-1])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners of the punch's bounding box (dim,) [m]."""
        half = self.half.copy()
        if self.shape == PUNCH_CYLINDER:
            half[:-1] = self.half[0]
        return self.centre - half, self.centre + half

    def footprint(self, horizontal: np.ndarray) -> np.ndarray:
        """Which horizontal positions (n, dim−1) [m] lie inside the footprint."""
        offset = horizontal - self.centre[:-1]
        if self.shape == PUNCH_CYLINDER:
            return np.linalg.norm(offset, axis=1) < self.half[0]
        return np.all(np.abs(offset) < self.half[:-1], axis=1)


@dataclass(frozen=True)
class BedState:
    """A DEM state as the geometry sees it.

    Attributes
    ----------
    box : (dim,) [m]                the box [0, box[0]] × … × [0, box[dim−1]]
    position : (N, dim) [m]         particle centres
    radius : (N,) [m]
    wall_names : tuple of str       the walls, planes n·x = c with n pointing into the box
    wall_normal : (W, dim)
    wall_offset : (W,) [m]
    punch : BedPunch or None
    """

    box: np.ndarray
    position: np.ndarray
    radius: np.ndarray
    wall_names: tuple[str, ...]
    wall_normal: np.ndarray
    wall_offset: np.ndarray
    punch: BedPunch | None

    @property
    def dim(self) -> int:
        return int(self.box.shape[0])


def bed_state(state) -> BedState:
    """A :class:`BedState` from a ``BedState`` or a scene-like object (module docstring).

    A path is refused: read the file with :func:`read_bed_state`.

    Raises
    ------
    InputError
        ``state`` when it is a path or lacks what the geometry needs.
    """
    if isinstance(state, BedState):
        return state
    if isinstance(state, str | Path):
        raise InputError(
            "state", str(state), "pass a scene or a BedState; read a state file with read_bed_state"
        )
    try:
        punch = state.punch
        return BedState(
            box=np.asarray(state.box, dtype=np.float64),
            position=np.asarray(state.bodies.position, dtype=np.float64),
            radius=np.asarray(state.bodies.radius, dtype=np.float64),
            wall_names=tuple(state.walls.names),
            wall_normal=np.asarray(state.walls.normal, dtype=np.float64),
            wall_offset=np.asarray(state.walls.offset, dtype=np.float64),
            punch=None
            if punch is None
            else BedPunch(
                int(punch.shape),
                np.asarray(punch.centre, dtype=np.float64),
                np.asarray(punch.half, dtype=np.float64),
            ),
        )
    except AttributeError as error:
        raise InputError("state", type(state).__name__, f"is not a DEM scene ({error})") from None


def read_bed_state(path: str | Path) -> BedState:
    """Read what the geometry needs from a DEM state file (docs/state-format.md).

    Raises
    ------
    InputError
        ``state`` when the file is missing, not a ``demfem-state`` file, or of another
        version.
    """
    import h5py  # noqa: PLC0415 (h5py on demand)

    path = Path(path)
    if not path.is_file():
        raise InputError("state", str(path), "no such file")
    try:
        with h5py.File(path, "r") as file:
            if file.attrs.get("format") != _FORMAT:
                raise InputError("state", str(path), f"not a {_FORMAT} file")
            if int(file.attrs.get("version", -1)) != _VERSION:
                raise InputError(
                    "state", str(path), f"version {file.attrs.get('version')}, expected {_VERSION}"
                )
            punch = None
            if "punch" in file:
                punch = BedPunch(
                    int(file["punch/shape"][()]),
                    np.array(file["punch/centre"], dtype=np.float64),
                    np.array(file["punch/half"], dtype=np.float64),
                )
            names = [n.decode() if isinstance(n, bytes) else str(n) for n in file["walls/names"]]
            return BedState(
                box=np.array(file["scene/box"], dtype=np.float64),
                position=np.array(file["bodies/position"], dtype=np.float64),
                radius=np.array(file["bodies/radius"], dtype=np.float64),
                wall_names=tuple(names),
                wall_normal=np.array(file["walls/normal"], dtype=np.float64),
                wall_offset=np.array(file["walls/offset"], dtype=np.float64),
                punch=punch,
            )
    except (OSError, KeyError) as error:
        raise InputError("state", str(path), f"not a readable DEM state ({error})") from None
