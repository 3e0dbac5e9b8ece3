"""The checks a run makes after each step: has it blown up, is the bed at rest.

Each is a function of the scene, the step's :class:`dem.nscd.StepReport` and the case's
limits, with no state of its own; the simulation raises, warns or stops on what they say.

* **Blow-up** (:func:`blow_up`): the first of :data:`STEP_CHECKS` that finds a problem
  names it — a non-finite position or velocity, a particle faster than
  ``mechanics.max_speed``, the punch out of the box or too fast, an overlap deeper than
  ``mechanics.max_overlap`` × R_min. A new check is one more function in that tuple.
* **Rest** (:func:`is_calm`): a step is calm when the kinetic energy per mass (with a
  force-driven punch's) is below ``run.rest_kinetic_energy``, a velocity-driven punch has
  arrived, and at most a fraction ``run.rest_contact_change`` of the loaded contacts
  appeared or disappeared; the bed is at rest after ``run.rest_steps`` calm steps in a row.
* **Early signs**: :func:`sustained_overlap` (the overlap a step's law violation sustains,
  warned about beyond :data:`OVERLAP_WARNING` of the limit) and :func:`needed_skin` (the
  candidate table's skin a step's reach calls for, beyond :data:`REACH_LIMIT`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cases.loader import Case
from dem.contacts import KIND_NAMES
from dem.nscd import StepReport
from dem.obstacles import DRIVE_FORCE, DRIVE_VELOCITY
from dem.scene import Scene

__all__ = [
    "OVERLAP_WARNING",
    "REACH_LIMIT",
    "STEP_CHECKS",
    "Limits",
    "RestCriterion",
    "blow_up",
    "changed_fraction",
    "is_calm",
    "kinetic_energy",
    "loaded_contacts",
    "needed_skin",
    "punch_arrived",
    "sustained_overlap",
]

#: The overlap a step's law violation ε sustains, ε·Δt/β (dem.nscd's penetration bound),
#: is warned about (once) beyond this fraction of mechanics.max_overlap × R_min: the early
#: sign of a blow-up (docs/stress.md).
OVERLAP_WARNING = 0.5
#: The skin is raised when the reach of a step (dem.nscd.StepReport.reach) exceeds this.
REACH_LIMIT = 0.8


@dataclass(frozen=True)
class Limits:
    """What a step may not exceed.

    Attributes
    ----------
    max_speed : particle and punch speed [m/s] (``mechanics.max_speed``)
    max_overlap : overlap [m] (``mechanics.max_overlap`` × ``particles.radius_min``)
    dt : the mechanical step [s]
    overlap_correction : β of the gap-shifted law [-]
    """

    max_speed: float
    max_overlap: float
    dt: float
    overlap_correction: float

    @classmethod
    def from_case(cls, case: Case) -> Limits:
        mechanics = case.mechanics
        return cls(
            max_speed=mechanics.max_speed,
            max_overlap=mechanics.max_overlap * case.particles.radius_min,
            dt=mechanics.dt,
            overlap_correction=mechanics.overlap_correction,
        )


@dataclass(frozen=True)
class RestCriterion:
    """When the bed is at rest (``run.rest_*``): kinetic energy per mass [J/kg], the
    fraction of loaded contacts that may change a step, the calm steps needed in a row."""

    kinetic_energy: float
    contact_change: float
    steps: int

    @classmethod
    def from_case(cls, case: Case) -> RestCriterion:
        run = case.run
        return cls(run.rest_kinetic_energy, run.rest_contact_change, run.rest_steps)


# ---------------------------------------------------------------------- blow-up
def _non_finite(scene: Scene, report: StepReport, limits: Limits) -> str | None:
    bodies = scene.bodies
    bad = np.flatnonzero(
        ~np.isfinite(bodies.velocity).all(axis=1) | ~np.isfinite(bodies.position).all(axis=1)
    )
    return f"particle {bad[0]} has a non-finite position or velocity" if bad.size else None


def _too_fast(scene: Scene, report: StepReport, limits: Limits) -> str | None:
    speed = np.sqrt(np.sum(scene.bodies.velocity**2, axis=1))
    if not speed.size:
        return None
    fastest = int(np.argmax(speed))
    if speed[fastest] > limits.max_speed:
        return (
            f"particle {fastest} moves at {speed[fastest]:.3g} m/s, faster than "
            f"mechanics.max_speed = {limits.max_speed} m/s"
        )
    return None


def _punch_left(scene: Scene, report: StepReport, limits: Limits) -> str | None:
    punch = scene.punch
    if punch is not None and (
        not np.isfinite(punch.centre).all() or punch.face_height < -limits.max_overlap
    ):
        return f"the punch left the box (face at {punch.face_height:.4g} m, below the floor)"
    return None


def _punch_too_fast(scene: Scene, report: StepReport, limits: Limits) -> str | None:
    punch = scene.punch
    if punch is not None and abs(punch.velocity[-1]) > limits.max_speed:
        return (
            f"the punch moves at {abs(punch.velocity[-1]):.3g} m/s, faster than "
            f"mechanics.max_speed = {limits.max_speed} m/s"
        )
    return None


def _overlap(scene: Scene, report: StepReport, limits: Limits) -> str | None:
    if not report.min_gap < -limits.max_overlap:
        return None
    table = scene.candidates
    worst = int(np.argmin(table.gap))
    return (
        f"candidate {table.candidate[worst]} and antagonist {table.antagonist[worst]} "
        f"({KIND_NAMES[table.kind[worst]]}) overlap by {-report.min_gap:.3g} m, more than "
        f"mechanics.max_overlap × R_min = {limits.max_overlap:.3g} m (lower "
        "mechanics.dt or raise mechanics.overlap_correction; docs/stress.md)"
    )


#: The blow-up checks, in the order they are tried: (scene, report, limits) -> problem or None.
STEP_CHECKS: tuple[Callable[[Scene, StepReport, Limits], str | None], ...] = (
    _non_finite,
    _too_fast,
    _punch_left,
    _punch_too_fast,
    _overlap,
)


def blow_up(scene: Scene, report: StepReport, limits: Limits) -> str | None:
    """What is wrong with the scene after a step (the first of :data:`STEP_CHECKS` to find
    something), as a phrase for the RunError; None when nothing is."""
    for check in STEP_CHECKS:
        problem = check(scene, report, limits)
        if problem is not None:
            return problem
    return None


def sustained_overlap(report: StepReport, limits: Limits) -> float:
    """The overlap the step's law violation ε sustains, ε·Δt/β [m] (dem.nscd's penetration
    bound); 0 without overlap correction."""
    beta = limits.overlap_correction
    return report.violation * limits.dt / beta if beta > 0 else 0.0


def needed_skin(report: StepReport, threshold: float, alert_distance: float) -> float | None:
    """The skin [m] the candidate table needs after a step whose reach is beyond
    :data:`REACH_LIMIT` of its ``threshold`` (alert distance + skin) [m], with a 25 %
    margin; None when the current one covers the step."""
    if not report.reach > REACH_LIMIT:
        return None
    return report.reach * threshold / REACH_LIMIT * 1.25 - alert_distance


# ---------------------------------------------------------------------- rest
def kinetic_energy(scene: Scene) -> float:
    """Translational plus rotational kinetic energy of the particles [J]."""
    bodies = scene.bodies
    translational = 0.5 * np.sum(bodies.mass * np.sum(bodies.velocity**2, axis=1))
    rotational = 0.5 * np.sum(bodies.inertia * np.sum(bodies.spin**2, axis=1))
    return float(translational + rotational)


def _kinetic_energy_with_punch(scene: Scene) -> float:
    """The particles' kinetic energy plus a force-driven punch's [J] (a velocity-driven
    punch moves as imposed: its energy is not the bed's)."""
    energy = kinetic_energy(scene)
    punch = scene.punch
    if punch is not None:
        energy += (
            0.5
            * punch.mass
            * float(punch.velocity @ punch.velocity)
            * (punch.drive.mode == DRIVE_FORCE)
        )
    return energy


def loaded_contacts(scene: Scene) -> np.ndarray:
    """Sorted int64 codes of the contacts carrying a force (rows are sorted by key)."""
    table = scene.candidates
    loaded = table.impulse[:, 0] > 0.0
    n = max(scene.bodies.count, 64)
    return (table.kind[loaded] * n + table.candidate[loaded]) * n + table.antagonist[loaded]


def changed_fraction(current: np.ndarray, previous: np.ndarray | None) -> float:
    """Fraction of the loaded contacts that appeared or disappeared since the last step."""
    if previous is None:
        return 1.0
    changed = np.setxor1d(current, previous, assume_unique=True).size
    return changed / max(current.size, previous.size, 1)


def punch_arrived(scene: Scene) -> bool:
    """True unless a velocity-driven punch is still above its target depth."""
    punch = scene.punch
    if punch is None or punch.drive.mode != DRIVE_VELOCITY:
        return True
    return punch.face_height <= punch.surface_reference - punch.drive.depth + 1e-12


def is_calm(
    scene: Scene,
    contact_set: np.ndarray,
    previous_set: np.ndarray | None,
    criterion: RestCriterion,
    total_mass: float,
    drive_punch: bool,
) -> tuple[bool, float]:
    """Whether the step just taken meets the rest criterion, and the kinetic energy per
    mass [J/kg] it was judged on (module docstring)."""
    specific_energy = _kinetic_energy_with_punch(scene) / total_mass
    arrived = not drive_punch or punch_arrived(scene)
    calm = (
        specific_energy < criterion.kinetic_energy
        and arrived
        and changed_fraction(contact_set, previous_set) <= criterion.contact_change
    )
    return calm, specific_energy
