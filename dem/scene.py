"""The scene: everything a run advances, as plain data.

A :class:`Scene` is built from a case (:func:`dem.build.build_scene`) or read back from a
state file (:mod:`dem.io.state`). It holds the particles, the obstacles, the materials, the
candidate table and the clock; it computes nothing itself.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dem.bodies import Bodies, MaterialTable
from dem.contacts import CandidateTable
from dem.obstacles import Punch, Walls

__all__ = ["Scene"]


@dataclass
class Scene:
    """A DEM scene in SI units.

    Attributes
    ----------
    dim : int                     2 (monolayer of spheres) or 3
    box : ndarray, (dim,)         box extent [m]; the box is [0, box[0]] × … × [0, box[-1]]
    gravity : ndarray, (dim,)     [m/s²], along −e_dim
    bodies : Bodies
    materials : MaterialTable
    walls : Walls
    punch : Punch or None
    candidates : CandidateTable   contact candidates with their impulses
    air_temperature : float       [K]
    time : float                  [s]
    step : int                    number of steps taken
    """

    dim: int
    box: np.ndarray
    gravity: np.ndarray
    bodies: Bodies
    materials: MaterialTable
    walls: Walls
    punch: Punch | None
    air_temperature: float
    candidates: CandidateTable = field(default=None)  # type: ignore[assignment]
    time: float = 0.0
    step: int = 0

    def __post_init__(self) -> None:
        if self.candidates is None:
            self.candidates = CandidateTable(self.dim)

    def copy(self) -> Scene:
        """A deep copy: bodies, walls, punch and candidate table copied array by array (the
        material table is immutable and shared), the same clock. Writing the copy never
        changes this scene; the simulation keeps one of the state before each step as the
        last good state of a blow-up."""
        return Scene(
            dim=self.dim,
            box=self.box.copy(),
            gravity=self.gravity.copy(),
            bodies=self.bodies.copy(),
            materials=self.materials,
            walls=self.walls.copy(),
            punch=None if self.punch is None else self.punch.copy(),
            air_temperature=self.air_temperature,
            candidates=self.candidates.copy(),
            time=self.time,
            step=self.step,
        )

    def bed_top(self) -> float:
        """Height of the highest particle surface [m] (0 for an empty scene)."""
        if self.bodies.count == 0:
            return 0.0
        return float(np.max(self.bodies.position[:, -1] + self.bodies.radius))
