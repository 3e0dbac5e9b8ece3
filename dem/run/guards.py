"""The checks a run makes after each step: has it blown up, is the bed at rest.

Each is a function of the scene, the step's :class:`dem.nscd.StepReport` and the case's
limits, with no state of its own; the simulation raises, warns or stops on what they say.

* **Blow-up** (:func:`blow_up`): the first of :data:`STEP_CHECKS` that finds a problem
  names it — a non-finite position or velocity, a NaN solver residual or a non-finite
  impulse or punch force, a particle faster than
  ``mechanics.max_speed``, the punch out of the box or too fast, an overlap deeper than
  ``mechanics.max_overlap`` × R_min. A new check is one more function in that tuple.
* **Rest** (:func:`is_calm`): a step is calm when the kinetic energy per mass (with a
  force-driven punch's) is below ``run.rest_kinetic_energy``, a velocity-driven punch has
  arrived, and at most a fraction ``run.rest_contact_change`` of the loaded contacts
  appeared or disappeared; the bed is at rest after ``run.rest_steps`` calm steps in a row.
* **Heat** (:func:`non_finite_temperature` after every heat step, :func:`ledger_problem`
  at every heat output): a temperature or a ledger term that is not finite, a ledger whose
  residual exceeds :data:`LEDGER_BOUND` of its scale.
* **Early signs**: :func:`sustained_overlap` (the overlap a step's law violation sustains,
  warned about beyond :data:`OVERLAP_WARNING` of the limit) and :func:`needed_skin` (the
  candidate table's skin a step's reach calls for, beyond :data:`REACH_LIMIT`).
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cases.loader import Case
from dem.contacts import KIND_NAMES
from dem.errors import EXIT_WRITE_FAILED, RunError, WriteError  # re-exported
from dem.nscd import StepReport
from dem.obstacles import DRIVE_FORCE, DRIVE_VELOCITY
from dem.scene import Scene

__all__ = [
    "EXIT_WRITE_FAILED",
    "LEDGER_BOUND",
    "LEDGER_FLOOR",
    "LEDGER_ROUNDOFF",
    "OVERLAP_WARNING",
    "REACH_LIMIT",
    "STEP_CHECKS",
    "Limits",
    "RestCriterion",
    "WriteError",
    "blow_up",
    "changed_fraction",
    "drive_end",
    "idle_heating",
    "idle_punch",
    "is_calm",
    "kinetic_energy",
    "ledger_problem",
    "loaded_contacts",
    "needed_skin",
    "non_finite_temperature",
    "punch_arrived",
    "raise_if_blown_up",
    "sustained_overlap",
    "widen_skin",
    "write_failure",
]

#: The overlap a step's law violation ε sustains, ε·Δt/β (dem.nscd's penetration bound),
#: is warned about (once) beyond this fraction of mechanics.max_overlap × R_min: the early
#: sign of a blow-up (docs/stress.md).
OVERLAP_WARNING = 0.5
#: The skin is raised when the reach of a step (dem.nscd.StepReport.reach) exceeds this.
REACH_LIMIT = 0.8
#: The heat ledger's residual may not exceed this fraction of its scale
#: (dem.thermal.EnergyLedger.scale) at a heat output: about 1000 times the worst closure
#: the stress suite measured (1.1e-9 of the largest term on the flagship with a
#: conductance contrast of 1e6, 2.6 % of the round-off budget of its solves, 4.3e-8 of the
#: scale; 1e-9 after 1e5 steps; docs/stress.md), so round-off never trips it while a heat
#: flow lost or counted twice (a part in a million of the heat moved) does.
LEDGER_BOUND = 1e-6
#: ... plus this many joules: a ledger that has moved no heat yet has a zero scale.
LEDGER_FLOOR = 1e-12
#: ... plus this fraction of the bed's heat content Σ C_i |T_i| [J] per heat step (sub-steps
#: counted): the stored term is Σ C_i (T_i − T_i⁰) of absolute temperatures, each held to
#: an ulp (ε·T, ε = 2.2e-16) and rounded again at every step, so a ledger that moved almost
#: no heat closes only to about ε·content·steps, however right its flows. Measured on the
#: frictionless flagship smoke (`contact_laws.friction = 0`: the punch never touches the
#: bed, 4e-11 J moved, content 1.67e4 J): the residual grew steadily, by 0.035 ε·content a
#: frozen step (-5.1e-12 J after 40), which the floor alone called "does not close" (exit
#: 4). One ε a step: 28 times that drift; 2.2e-11 of the content after 1e5 steps.
LEDGER_ROUNDOFF = float(np.finfo(np.float64).eps)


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


def _non_finite_solve(scene: Scene, report: StepReport, limits: Limits) -> str | None:
    # A NaN residual or impulse (a density of 1e300 made every step's residual NaN, and the
    # ledger report -1.9e283 J, with exit 0: issue 14, finding 2) stops the run at the step.
    if math.isnan(report.residual):
        return "the solver's residual is NaN"
    impulse = scene.candidates.impulse
    bad = np.flatnonzero(~np.isfinite(impulse).all(axis=1)) if impulse.size else impulse[:0]
    if bad.size:
        table = scene.candidates
        k = int(bad[0])
        return (
            f"the impulse of candidate {table.candidate[k]} and antagonist "
            f"{table.antagonist[k]} ({KIND_NAMES[table.kind[k]]}) is not finite"
        )
    if not math.isfinite(report.punch_force):
        return "the punch force is not finite"
    return None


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
    _non_finite_solve,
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


# ---------------------------------------------------------------------- heat
def non_finite_temperature(temperature: np.ndarray) -> str | None:
    """The first particle whose temperature [K] is NaN or infinite, as a phrase; None
    when all are finite (checked after every heat step: O(N), a fraction of the step)."""
    bad = np.flatnonzero(~np.isfinite(temperature))
    if bad.size:
        return f"the temperature of particle {bad[0]} is {temperature[bad[0]]}"
    return None


def ledger_problem(
    ledger, bound: float | None = None, content: float = 0.0, steps: int = 0
) -> str | None:
    """What is wrong with an energy ledger (:class:`dem.thermal.EnergyLedger`): a term
    that is not finite, or a residual (stored − supplied) beyond ``bound`` (default
    :data:`LEDGER_BOUND`) of its scale plus the round-off floor (:data:`LEDGER_FLOOR` +
    :data:`LEDGER_ROUNDOFF` · ``content`` · (``steps`` + 1)); None when it closes.
    Checked at every heat output.

    Parameters
    ----------
    ledger : the ledger [J]
    bound : the residual allowed, as a fraction of the ledger's scale [-]
    content : the bed's heat content Σ C_i max(|T_i|, |T_i⁰|) [J] (0: no round-off floor)
    steps : the heat steps taken, their explicit sub-steps counted
    """
    bound = LEDGER_BOUND if bound is None else bound
    terms = {
        "stored": ledger.stored,
        "air": ledger.air,
        "radiated": ledger.radiated,
        **{f"reservoir {name}": value for name, value in ledger.reservoirs.items()},
    }
    for name, value in terms.items():
        if not math.isfinite(value):
            return f"the heat ledger's {name} term is {value} J"
    scale = ledger.scale
    floor = LEDGER_FLOOR + LEDGER_ROUNDOFF * content * (steps + 1)
    if abs(ledger.residual) > bound * scale + floor:
        return (
            f"the heat ledger does not close: residual {ledger.residual:.3g} J of "
            f"{scale:.3g} J, more than {bound:g} of it (a heat flow counted wrong)"
        )
    return None


# ---------------------------------------------------------------------- no physics
def idle_punch(report: StepReport | None, peak_force: float = 0.0) -> str | None:
    """A punch that carries no force at the end of its drive, as a warning; None when it
    bears on the bed. ``peak_force`` [N], the largest force it carried during the drive,
    says which: it never touched the bed (the bed slumped away from it —
    ``contact_laws.friction = 0`` —, or it stopped short), or the bed relaxed away from a
    punch held in place, whose frozen network then conducts nothing from it."""
    if report is None or report.punch_force > 0.0:
        return None
    force = abs(report.punch_force)
    if peak_force > 0.0:
        return (
            f"punching: the punch carries no force at the end of its drive ({force:.3g} N; up "
            f"to {peak_force:.3g} N during it): the bed relaxed away from the held punch, so "
            "no heat passes from it by contact once the mechanics is frozen"
        )
    return (
        f"punching: the punch carries no force at the end of its drive and never did ({force:.3g} "
        "N): it never touched the bed (a frictionless bed slumps away from it, or the drive "
        "stops short of it), so no heat passes from it by contact"
    )


def idle_heating(scene: Scene, heat) -> str | None:
    """A heating in which the punch gave no heat (its ledger term exactly 0 J), as a
    warning; None without a punch or when it gave some."""
    if scene.punch is None or heat is None or heat.stepper is None:
        return None
    given = heat.stepper.ledger.reservoirs.get("punch")
    if given is None or given != 0.0:
        return None
    return (
        "heating: the punch delivered no heat (0 J over the heating): no contact of it "
        "conducts (is the punch touching the bed? is the conductance law loaded?)"
    )


# ---------------------------------------------------------------------- write failures
#: The name dem.io.state.atomic_target gives its temporary file, around the target's name.
_TEMPORARY = re.compile(r"^\.(.+)\.\d+\.[0-9a-f]+\.tmp$")


def write_failure(error: BaseException) -> WriteError | None:
    """The :class:`WriteError` for an OSError raised while writing an output (directly,
    or as the cause of the InputError :func:`dem.io.state.write_state` raises), as one
    line naming the file and the cause; None for any other error."""
    cause = error if isinstance(error, OSError) else error.__cause__
    if not isinstance(cause, OSError):
        return None
    name = cause.filename if cause.filename is not None else getattr(error, "field", "?")
    # The file the run was writing, not the atomic writer's temporary beside it
    # (dem.io.state.atomic_target: ".state_000150.h5.<pid>.<hex>.tmp" on a read-only disk).
    temporary = _TEMPORARY.match(os.path.basename(str(name)))
    if temporary is not None:
        name = os.path.join(os.path.dirname(str(name)), temporary.group(1))
    reason = cause.strerror or str(cause)
    return WriteError(
        f"cannot write {name} ({reason}); checkpoints are written atomically, so the last "
        "one, if any, is intact: resume with --resume once there is room (or the directory "
        "is writable)"
    )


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


def widen_skin(detector, report: StepReport) -> tuple[float, float] | None:
    """Widen ``detector``'s skin (:meth:`dem.detection.Detector.widen`, the same path the
    step itself uses: its counters go on) when the step's reach calls for it
    (:func:`needed_skin`). Returns (the fastest particle's travel in the step [m], the skin
    before [m]) when it widened, else None."""
    needed = needed_skin(report, detector.threshold, detector.alert_distance)
    if needed is None:
        return None
    travel = 0.5 * report.reach * detector.threshold  # the fastest particle's step [m]
    old = detector.skin
    detector.widen(needed)
    return travel, old


def raise_if_blown_up(
    scene: Scene,
    report: StepReport,
    limits: Limits,
    snapshot: Scene,
    phase: str,
    write_last_good: Callable[[Scene], str],
) -> None:
    """RunError if the step just taken blew up (:func:`blow_up`), with ``snapshot``, the
    state before the step, written as the last good state (``write_last_good(scene)``
    returns where it went, for the message)."""
    problem = blow_up(scene, report, limits)
    if problem is None:
        return
    where = write_last_good(snapshot)
    raise RunError(
        f"blow-up in {phase} at step {scene.step} (t = {scene.time:.4g} s): {problem}; "
        f"the last good state (step {snapshot.step}) is {where}"
    )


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


def drive_end(scene: Scene, rest: float) -> float | None:
    """The time left until a velocity-driven punch reaches its target depth and the bed
    has been calm for ``rest`` [s] after it: where a punching loop that stops at rest is
    expected to end (its bar runs to it, dem.progress ``expected``, not to the phase's
    limit). None for a force drive or no punch: nothing to foresee."""
    punch = scene.punch
    if punch is None or punch.drive.mode != DRIVE_VELOCITY or not punch.drive.speed > 0:
        return None
    target = punch.surface_reference - punch.drive.depth
    return max(punch.face_height - target, 0.0) / punch.drive.speed + rest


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
