"""The candidate table ("see table"): contact candidates with their local frames and impulses.

One row per candidate pair, in a deterministic order: sorted by (kind, candidate,
antagonist) after every rebuild. Conventions (DESIGN.md, Mechanics):

* ``candidate`` is a particle i; ``antagonist`` is a particle j > i (kind
  :data:`SPHERE_SPHERE`), a wall index (kind :data:`SPHERE_WALL`) or 0 (kind
  :data:`SPHERE_PUNCH`).
* ``normal`` points from the antagonist to the candidate; ``gap`` is the signed distance
  between the surfaces along it (negative when they overlap).
* ``point`` is the contact point, midway across the gap on the line of centres (for an
  obstacle: the sphere's surface point facing it, shifted by half the gap).
* ``impulse`` holds the local impulse of the antagonist on the candidate over the step,
  normal component first: (r_n, r_t) in 2D, (r_n, r_t1, r_t2) in 3D [N·s]. The tangent
  basis belongs to the mechanics, which builds it from the normal.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# The kinds and statuses are defined once, beside the kernels that compare against them.
from dem._kernels.codes import (
    KIND_NAMES,
    SPHERE_PUNCH,
    SPHERE_SPHERE,
    SPHERE_WALL,
    STATUS_NAMES,
    STATUS_NO_CONTACT,
    STATUS_SLIP,
    STATUS_STICK,
)

__all__ = [
    "KIND_NAMES",
    "SPHERE_PUNCH",
    "SPHERE_SPHERE",
    "SPHERE_WALL",
    "STATUS_NAMES",
    "STATUS_NO_CONTACT",
    "STATUS_SLIP",
    "STATUS_STICK",
    "CandidateTable",
]


#: The array fields of a :class:`CandidateTable`, in their declaration order.
_ARRAY_FIELDS = ("kind", "candidate", "antagonist", "gap", "normal", "point", "impulse", "status")


def _empty(shape: tuple[int, ...], dtype: type) -> np.ndarray:
    return np.zeros(shape, dtype=dtype)


@dataclass
class CandidateTable:
    """Contact candidates as a struct of arrays; the first ``count`` rows are valid.

    Attributes
    ----------
    kind : int64 (n,)           SPHERE_SPHERE, SPHERE_WALL or SPHERE_PUNCH
    candidate : int64 (n,)      particle index i
    antagonist : int64 (n,)     particle j (> i), wall index, or 0 for the punch
    gap : float64 (n,)          [m]
    normal : float64 (n, dim)   unit, from antagonist to candidate
    point : float64 (n, dim)    contact point [m]
    impulse : float64 (n, dim)  local impulse, normal first [N·s]
    status : int8 (n,)          STATUS_NO_CONTACT, STATUS_STICK or STATUS_SLIP
    """

    dim: int
    kind: np.ndarray = field(default=None)  # type: ignore[assignment]
    candidate: np.ndarray = field(default=None)  # type: ignore[assignment]
    antagonist: np.ndarray = field(default=None)  # type: ignore[assignment]
    gap: np.ndarray = field(default=None)  # type: ignore[assignment]
    normal: np.ndarray = field(default=None)  # type: ignore[assignment]
    point: np.ndarray = field(default=None)  # type: ignore[assignment]
    impulse: np.ndarray = field(default=None)  # type: ignore[assignment]
    status: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        n = 0 if self.kind is None else self.kind.shape[0]
        defaults = {
            "kind": ((n,), np.int64),
            "candidate": ((n,), np.int64),
            "antagonist": ((n,), np.int64),
            "gap": ((n,), np.float64),
            "normal": ((n, self.dim), np.float64),
            "point": ((n, self.dim), np.float64),
            "impulse": ((n, self.dim), np.float64),
            "status": ((n,), np.int8),
        }
        for name, (shape, dtype) in defaults.items():
            if getattr(self, name) is None:
                setattr(self, name, _empty(shape, dtype))

    def copy(self) -> CandidateTable:
        """A deep copy (every array copied)."""
        return CandidateTable(
            self.dim, **{name: getattr(self, name).copy() for name in _ARRAY_FIELDS}
        )

    @property
    def count(self) -> int:
        """Number of candidates."""
        return self.kind.shape[0]

    def keys(self) -> np.ndarray:
        """(n, 3) int64 rows (kind, candidate, antagonist): the sort key and identity."""
        return np.stack([self.kind, self.candidate, self.antagonist], axis=1)

    def of_kind(self, kind: int) -> np.ndarray:
        """Boolean mask of the candidates of one kind."""
        return self.kind == kind

    def active(self, alert_distance: float) -> np.ndarray:
        """Boolean mask of candidates whose gap is within the alert distance."""
        return self.gap <= alert_distance
