"""Running a case: deposition, the punch, the heating, with writers, progress, blow-up
checks, checkpoints and a clean stop on Ctrl-C.

:class:`Simulation` owns the scene, the detector and the outputs of one run. Its
:meth:`Simulation.run` is the one place where the order of a run is written;
:meth:`Simulation.resume` continues a run from its last checkpoint (``demfem run --resume``).

**Checkpoints** (``state/checkpoint.h5``, :mod:`dem.io.checkpoint`, docs/state-format.md)
are written at *clean points* — between two steps of a loop, and between two stages —
where the scene, the detector, the heat and the outputs agree: at the start of a run, every
``run.checkpoint_every`` seconds of wall time, on an interruption and at the end. They hold
everything the rest of the run depends on, so a run stopped and resumed ends bitwise where
the same run taken straight through does (in deterministic mode, DESIGN.md): nothing in a
run draws random numbers (the only randomness is the seeded loose packing, made before the
run), and every other input of a step is saved.

**Ctrl-C.** While :meth:`Simulation.run` runs in the main thread, the first SIGINT only
asks the run to stop: the loop finishes its step and stops at the next clean point, writes a
checkpoint and ``state/interrupted.h5``, closes its logs, leaves the VTK series consistent,
says how to resume and raises :class:`KeyboardInterrupt` for the command line (exit code
130). A second Ctrl-C raises at once; the outputs are then sealed as they are, and the last
checkpoint (a clean point) is what a resume continues from: on resuming, the CSV logs are cut
back to their length at that checkpoint and later VTU and state frames are removed.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numba
import numpy as np

from cases.loader import Case, load_case
from dem.build import surface_under
from dem.detection import Detector
from dem.errors import InputError, RunError
from dem.heating import HeatModel
from dem.io.checkpoint import Checkpoint, bytes_array, read_checkpoint, write_checkpoint
from dem.io.log import DEFAULT_COLUMNS, StepLog
from dem.io.state import write_state
from dem.io.vtk import VtkSeriesWriter, write_pvd
from dem.nscd import NscdParameters, StepReport, nscd_step
from dem.obstacles import DRIVE_FORCE, DRIVE_VELOCITY
from dem.progress import Progress
from dem.rundir import RunDirectory, package_versions
from dem.scene import Scene

__all__ = ["PhaseSummary", "Simulation", "kinetic_energy"]

#: The per-step log's columns: the mechanics' own, then the phase and the smallest gap.
LOG_COLUMNS = (*DEFAULT_COLUMNS, "phase", "min_gap", "violation", "widened_skin")
#: The overlap a step's law violation ε sustains, ε·Δt/β (dem.nscd's penetration bound),
#: is warned about (once) beyond this fraction of mechanics.max_overlap × R_min: the early
#: sign of a blow-up (docs/stress.md).
OVERLAP_WARNING = 0.5
#: The skin is raised when the reach of a step (dem.nscd.StepReport.reach) exceeds this.
REACH_LIMIT = 0.8
#: Wall time between two periodic checkpoints when the case does not say
#: (``run.checkpoint_every``; 0 turns the periodic ones off) [s].
DEFAULT_CHECKPOINT_EVERY = 600.0
#: The stages of a run, in order ("finishing": the last frame; "done": nothing left).
STAGES = ("start", "deposition", "punching", "heating", "finishing", "done")
#: Case keys that may differ between a run and its resumption (they change no result).
RESUMABLE_CHANGES = ("run.progress_interval", "run.checkpoint_every")
#: The methods an observer may define (Simulation.add_observer).
OBSERVER_EVENTS = ("on_step", "on_heat_output", "on_freeze", "on_clean_point")


def kinetic_energy(scene: Scene) -> float:
    """Translational plus rotational kinetic energy of the particles [J]."""
    bodies = scene.bodies
    translational = 0.5 * np.sum(bodies.mass * np.sum(bodies.velocity**2, axis=1))
    rotational = 0.5 * np.sum(bodies.inertia * np.sum(bodies.spin**2, axis=1))
    return float(translational + rotational)


@dataclass
class PhaseSummary:
    """What a phase did: its name, steps, simulated and wall time, solver statistics."""

    name: str
    steps: int = 0
    simulated_time: float = 0.0
    wall_time: float = 0.0
    sweeps: int = 0
    unconverged: int = 0
    at_rest: bool = False
    contacts: int = 0
    punch_force: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def sweeps_per_step(self) -> float:
        return self.sweeps / self.steps if self.steps else 0.0


@dataclass
class _Loop:
    """Where the loop of a phase is: what a checkpoint needs to continue it."""

    name: str
    done: int = 0  # iterations completed
    start_time: float = 0.0  # simulated time at the loop's start [s]
    calm_steps: int = 0  # consecutive steps meeting the rest criteria
    previous_set: np.ndarray | None = None  # loaded contacts of the last step (int64 codes)
    wall_before: float = 0.0  # wall time spent in the loop before this process resumed it [s]
    resumed_at: float = 0.0  # perf_counter() when this process entered the loop [s]

    def wall_time(self) -> float:
        return self.wall_before + time.perf_counter() - self.resumed_at


class Simulation:
    """The run of one case.

    Parameters
    ----------
    case : the validated case
    scene : its scene (:func:`dem.build.build_scene`)
    run_dir : where outputs go; None runs without writing anything (tests)
    observers : objects told what the run does (see :meth:`add_observer`)

    Attributes
    ----------
    stage : the stage the run is in, one of :data:`STAGES`
    checkpoint_every : wall time between periodic checkpoints [s] (0: none); from
        ``run.checkpoint_every``, :data:`DEFAULT_CHECKPOINT_EVERY` when the case has no such key
    heat_outputs : one entry per heat output, the heat.csv row with the particle
        temperatures [K] under ``"temperature"``
    """

    def __init__(
        self,
        case: Case,
        scene: Scene,
        run_dir: RunDirectory | None = None,
        observers: Iterable[object] = (),
        *,
        _checkpoint: Checkpoint | None = None,
    ) -> None:
        self.case = case
        self.scene = scene
        self.run_dir = run_dir
        if case.run.deterministic:
            # One thread (DESIGN.md, Deterministic mode); the kernels' results do not depend
            # on the thread count, but one thread rules out any reduction-order effect.
            numba.set_num_threads(1)
        self.detector = Detector(
            dim=scene.dim,
            box=scene.box,
            alert_distance=case.detection.alert_distance,
            skin=case.detection.skin,
        )
        mechanics = case.mechanics
        self.parameters = NscdParameters(
            dt=mechanics.dt,
            theta=mechanics.theta,
            tolerance=mechanics.tolerance,
            max_iterations=mechanics.max_iterations,
            alert_distance=case.detection.alert_distance,
            overlap_correction=mechanics.overlap_correction,
        )
        self.max_overlap = mechanics.max_overlap * case.particles.radius_min
        self.total_mass = float(scene.bodies.mass.sum())
        self.log = run_dir.logger if run_dir is not None else None
        self.steps_log: StepLog | None = None
        if run_dir is not None and _checkpoint is None:
            self.steps_log = StepLog(run_dir.steps_csv, LOG_COLUMNS)
        self.vtk = (
            VtkSeriesWriter(run_dir.vtk_dir) if run_dir is not None and case.output.vtu else None
        )
        self.phases: list[PhaseSummary] = []
        self.last_report: StepReport | None = None
        self._warned_unconverged = False
        self._warned_violation = False
        self.heat = HeatModel(case, scene, self._info) if case.heat.enabled else None
        self.heat_log: StepLog | None = None
        self._next_heat_output = 0.0
        self._heat_frames = 0
        self._heating = False
        #: One entry per heat output: the heat.csv row, with the particle temperatures [K].
        self.heat_outputs: list[dict] = []
        # Contact forces of the last steps, for the frozen network's average.
        self._forces: deque[tuple[bytes, np.ndarray]] = deque(maxlen=case.heat.freeze_average_steps)
        # Where the run is (saved by checkpoints).
        self.stage = "start"
        self._loop: _Loop | None = None
        self._punch_at_rest = True
        # Checkpoints and stopping.
        self.checkpoint_every = float(
            getattr(case.run, "checkpoint_every", DEFAULT_CHECKPOINT_EVERY)
        )
        self._observers: dict[str, list[Callable]] = {event: [] for event in OBSERVER_EVENTS}
        for observer in observers:
            self.add_observer(observer)
        self.checkpoints = 0  # written by this process
        self._last_checkpoint = time.perf_counter()
        self._stop_requested = False
        self._clean = False  # True while at a clean point
        self._bar: Progress | None = None
        if _checkpoint is not None:
            self._restore(_checkpoint)

    def add_observer(self, observer: object) -> None:
        """Tell ``observer`` what the run does, through whichever of these methods it has
        (the others are skipped):

        * ``on_step(simulation, report, phase)`` after each NSCD step that passed the blow-up
          checks, its row logged, its heat advanced and its frame written
          (``report``: :class:`dem.nscd.StepReport`, ``phase``: the phase's name);
        * ``on_heat_output(simulation, row)`` at each heat output, with the entry just
          appended to :attr:`heat_outputs` (the heat.csv row and ``"temperature"`` [K]);
        * ``on_freeze(simulation, network)`` right after the frozen heat network is built:
          ``simulation.scene`` is then the state of the freeze, ``network.conductance`` and
          ``network.radiation`` [W/K] are per row of ``simulation.scene.candidates``;
        * ``on_clean_point(simulation)`` at every clean point (between two steps, between two
          stages), before the stop and checkpoint checks; raising KeyboardInterrupt there is
          a clean Ctrl-C.

        Observers are called in the order they were added; they must not change the scene.
        """
        for event in OBSERVER_EVENTS:
            method = getattr(observer, event, None)
            if method is not None:
                self._observers[event].append(method)

    def _notify(self, event: str, *args) -> None:
        for method in self._observers[event]:
            method(self, *args)

    # ------------------------------------------------------------------ resuming
    @classmethod
    def resume(cls, directory: str | os.PathLike, case: Case | None = None) -> Simulation:
        """The run of the run directory ``directory``, ready to continue from its last
        checkpoint (``state/checkpoint.h5``) with :meth:`run`.

        Parameters
        ----------
        directory : a run directory written by a run (``demfem run --out DIR``)
        case : the case given on the command line, or None for the one the directory
            holds (``case.toml``). It must be that case: only the keys of
            :data:`RESUMABLE_CHANGES` may differ.

        Raises
        ------
        InputError
            not a run directory, no or a damaged checkpoint, or a different case.
        """
        directory = Path(directory)
        if not (directory / "case.toml").is_file():
            raise InputError("--resume", str(directory), "is not a run directory (no case.toml)")
        stored = load_case(directory / "case.toml")
        if case is None:
            case = stored
        else:
            _check_same_case(case, stored, directory)
        checkpoint_path = directory / "state" / "checkpoint.h5"
        if not checkpoint_path.is_file():
            raise InputError(
                "--resume",
                str(directory),
                "holds no checkpoint (state/checkpoint.h5) to resume from",
            )
        checkpoint = read_checkpoint(checkpoint_path)
        run_dir = RunDirectory.reopen(directory)
        try:
            simulation = cls(case, checkpoint.scene, run_dir, _checkpoint=checkpoint)
        except (KeyError, IndexError, TypeError) as error:
            run_dir.close()
            raise InputError(
                str(checkpoint_path),
                "/extra/checkpoint",
                f"incomplete or from another version of the workbench ({error!r} missing or wrong)",
            ) from None
        versions_path = directory / "versions.json"
        if versions_path.is_file():
            then = json.loads(versions_path.read_text())
            changed = sorted(k for k, v in package_versions().items() if then.get(k) != v)
            if changed:
                simulation._warn(
                    "resumed with other versions than the run started with (%s): the result may "
                    "differ from an uninterrupted run's beyond round-off",
                    ", ".join(changed),
                )
        return simulation

    # ------------------------------------------------------------------ the run
    def run(self) -> list[PhaseSummary]:
        """Run the case's stages (or what is left of them, after :meth:`resume`), in order:

        1. **Deposition** (a loose start with ``run.deposit``): NSCD steps with the punch
           held still, no heat, until the bed is at rest (see :meth:`advance`) or
           ``run.deposition_time`` has passed (an error: the bed did not settle). The
           packed state is written to ``packed.h5``.
        2. **Punching** (a case with a punch): the punch is placed ``punch.clearance``
           above the bed's surface under it, then driven (velocity: down to its depth, then
           held; force: pushed) until the bed is at rest, within ``run.duration``. Heating
           starts here (the punch is hot from its placement): after each NSCD step the
           temperatures advance over the network of that step's contact forces.
        3. **Heating** for ``heat.duration``: with ``heat.freeze`` (and the bed at rest) the
           mechanics is frozen — the network fixed under the contact forces averaged over
           the last ``heat.freeze_average_steps`` steps — and only the heat equation
           advances, with its own step ``heat.dt``; otherwise the NSCD steps go on, fully
           coupled, at the mechanical step.

        Each NSCD step (:func:`dem.nscd.nscd_step`) is followed by the blow-up checks,
        the per-step log row, and a state and VTU frame every ``output.every`` steps and
        at the end of each phase; the heating writes ``heat.csv`` (ledger, punch heat flow,
        probe temperatures) and a state and VTU frame every ``heat.output_interval``.
        Checkpoints and Ctrl-C: see the module docstring. Every loop drives a progress bar
        (:class:`dem.progress.Progress`, drawn on a terminal) and the periodic log lines give
        its estimated time to go. Returns the phase summaries.

        Raises
        ------
        KeyboardInterrupt
            on Ctrl-C, once the state is saved and the outputs are closed (see above).
        RunError
            a blow-up, a bed that does not settle, a heat step that fails.
        """
        previous_handler = self._catch_sigint()
        try:
            self._run_stages()
            if self._stop_requested:  # Ctrl-C after the last clean point: the run is complete
                raise KeyboardInterrupt
        except KeyboardInterrupt:
            self._interrupted()
            raise
        finally:
            if previous_handler is not None:
                signal.signal(signal.SIGINT, previous_handler)
            self._close_bar()
            self.close()
        return self.phases

    def _run_stages(self) -> None:
        case = self.case
        start = case.particles.initial
        deposit = start == "loose" and case.run.deposit
        punching = self.scene.punch is not None and case.run.duration > 0
        # A listed start without a punch (an incline, a column) moves for run.duration.
        motion = self.scene.punch is None and start == "list" and case.run.duration > 0
        heating = self.heat is not None and case.heat.duration > 0
        if self.stage == "start":
            self._info(
                "case %s: %dD, %d particles, box %s m; stages: deposition %s, %s, heat %s",
                case.case.name, self.scene.dim, self.scene.bodies.count, self.scene.box.tolist(),
                "on (loose start)" if deposit else f"off ({start} start)" if start != "loose"
                else "off (run.deposit = false)",
                f"mechanics on for run.duration = {case.run.duration} s" if motion
                else "punching off (no punch)" if self.scene.punch is None
                else "punching off (run.duration = 0)" if not punching
                else f"punching on ({case.punch.drive} drive)",
                "off (heat.enabled = false)" if self.heat is None else self.heat.describe(),
            )  # fmt: skip
            self._write_frame()
            self._enter("deposition", checkpoint=True)
        elif self.stage == "done":
            self._info(
                "the run is complete (t = %.6g s, step %d): nothing to resume",
                self.scene.time,
                self.scene.step,
            )
            return
        if self.stage == "deposition":
            if deposit:
                summary = self.advance(
                    "deposition", drive_punch=False, limit=case.run.deposition_time
                )
                if not summary.at_rest:
                    self._write_frame()
                    raise RunError(
                        f"deposition: the bed is not at rest after run.deposition_time = "
                        f"{case.run.deposition_time} s (kinetic energy {kinetic_energy(self.scene):.3g} J);"
                        " raise run.deposition_time or run.rest_kinetic_energy"
                    )
                if self.run_dir is not None:
                    write_state(self.run_dir.path / "packed.h5", self.scene)
            self._enter("punching")
        if self.stage == "punching":
            if punching:
                if self._loop is None:
                    self.place_punch()
                self._punch_at_rest = self.advance(
                    "punching", drive_punch=True, limit=case.run.duration, heat=True
                ).at_rest
            elif motion:
                self._punch_at_rest = self.advance(
                    "mechanics", drive_punch=False, limit=case.run.duration, heat=True,
                    until_rest=False,
                ).at_rest  # fmt: skip
            self._enter("heating")
        if self.stage == "heating":
            if heating:
                frozen = case.heat.freeze and self._punch_at_rest
                if self._loop is None:
                    self.heat.place_probes()
                    self.start_heat_outputs()
                    if frozen:
                        self._info(
                            "mechanics frozen at t = %.4g s: the bed is at rest; heat alone from here",
                            self.scene.time,
                        )
                    else:
                        reason = (
                            "heat.freeze = false"
                            if not case.heat.freeze
                            else "the bed is not at rest"
                        )
                        self._info("mechanics not frozen (%s): heating fully coupled", reason)
                if frozen:
                    self.heat_frozen(case.heat.duration)
                else:
                    self.advance(
                        "heating",
                        drive_punch=True,
                        limit=case.heat.duration,
                        heat=True,
                        until_rest=False,
                    )
                ledger = self.heat.stepper.ledger
                self._info(
                    "heat: ledger after %.4g s: stored %.4g J, punch %.4g J, air %.4g J, residual %.3g J",
                    self.heat.stepper.time, ledger.stored, ledger.reservoirs.get("punch", 0.0),
                    ledger.air, ledger.residual,
                )  # fmt: skip
            self._enter("finishing")
        self._write_frame()
        self.stage = "done"
        if self.run_dir is not None:
            self.write_checkpoint()

    def _enter(self, stage: str, checkpoint: bool = False) -> None:
        """Start ``stage`` (its loop not begun): a clean point."""
        self.stage = stage
        self._loop = None
        self._clean_point(checkpoint=checkpoint)

    def _open_loop(self, name: str) -> tuple[PhaseSummary, _Loop, bool]:
        """The summary and loop state of the phase ``name``: resumed from a checkpoint if it
        was running there, else new. Returns (summary, loop, whether it is new)."""
        fresh = self._loop is None or self._loop.name != name
        if fresh:
            summary = PhaseSummary(name)
            self.phases.append(summary)
            self._loop = _Loop(name, start_time=self.scene.time)
        else:
            summary = self.phases[-1]
        self._loop.resumed_at = time.perf_counter()
        return summary, self._loop, fresh

    def heat_frozen(self, duration: float) -> PhaseSummary:
        """Advance the heat alone over the frozen network for ``duration`` [s] (phase 3)."""
        summary, loop, fresh = self._open_loop("heating (frozen)")
        if fresh:
            network = self.heat.freeze(self.average_force())
            self._notify("on_freeze", network)
        dt = self.case.heat.dt
        steps = math.ceil(duration / dt - 1e-9)
        bar = self._open_bar("heating", duration, start=summary.simulated_time)
        next_progress = time.perf_counter() + self.case.run.progress_interval
        for k in range(loop.done, steps):
            self._clean_point()
            snapshot = self.scene.bodies.temperature.copy()
            step = min(dt, duration - k * dt)
            self.scene.time += step  # the mechanics is frozen, time goes on
            self._heat_step(step, None, snapshot)
            summary.steps += 1
            summary.simulated_time += step
            loop.done = k + 1
            bar.update(summary.simulated_time)
            now = time.perf_counter()
            if now >= next_progress:
                next_progress = now + self.case.run.progress_interval
                self._info(
                    "heating (frozen): t = %.4g s of %.4g s, step %d of %d; %s",
                    summary.simulated_time, duration, k + 1, steps, bar.eta_text(),
                )  # fmt: skip
        self._close_bar()
        summary.wall_time = loop.wall_time()
        summary.at_rest = True
        self._info(
            "heating (frozen): %d steps of %.3g s (%.4g s) in %.2f s",
            summary.steps, dt, summary.simulated_time, summary.wall_time,
        )  # fmt: skip
        return summary

    def _heat_step(
        self, dt: float, normal_force: np.ndarray | None, snapshot: np.ndarray | None = None
    ) -> None:
        if normal_force is not None:
            self._forces.append((self.scene.candidates.keys().tobytes(), normal_force.copy()))
        before = self.scene.bodies.temperature.copy() if snapshot is None else snapshot
        try:
            self.heat.advance(dt, normal_force)
        except FloatingPointError as error:
            self.scene.bodies.temperature[:] = before
            where = "not written (no run directory)"
            if self.run_dir is not None:
                path = self.run_dir.path / "state" / "last_good.h5"
                write_state(path, self.scene)
                where = f"written to {path}"
            raise RunError(
                f"heat: {error} at t = {self.heat.stepper.time:.4g} s; the last good state is {where}"
            ) from None
        if self._heating and self.heat.stepper.time >= self._next_heat_output - 1e-9:
            self._heat_output()

    def average_force(self) -> np.ndarray:
        """Mean normal contact force per candidate of the current table [N] over the
        recorded steps with that table (the frozen network's forces); the last step's when
        none was recorded."""
        keys = self.scene.candidates.keys().tobytes()
        same = [force for table_keys, force in self._forces if table_keys == keys]
        if not same:
            return self.scene.candidates.impulse[:, 0] / self.parameters.dt
        return np.mean(same, axis=0)

    def start_heat_outputs(self) -> None:
        """Start the heating's outputs (heat.csv, :attr:`heat_outputs`, state and VTU
        frames): one now, then every ``heat.output_interval`` of heat time."""
        self._heating = True
        self._next_heat_output = self.heat.stepper.time
        if self.run_dir is not None:
            self.heat_log = StepLog(self.run_dir.path / "heat.csv", self.heat.columns())
        self._heat_output()

    def _heat_output(self) -> None:
        self._next_heat_output += self.case.heat.output_interval
        row = self.heat.row()
        if self.heat_log is not None:
            self.heat_log.write(row)
        entry = {**row, "temperature": self.scene.bodies.temperature.copy()}
        self.heat_outputs.append(entry)
        self._write_frame(heat_output=True)
        self._notify("on_heat_output", entry)

    def place_punch(self) -> None:
        """Put the punch ``clearance`` above the bed's surface under it, at rest, and take
        that surface as the reference of the drive's depth."""
        punch = self.scene.punch
        bed_top = surface_under(self.scene, punch.shape, punch.centre, punch.half)
        punch.centre[-1] = bed_top + self.case.punch.clearance + punch.half[-1]
        punch.velocity[:] = 0.0
        punch.surface_reference = bed_top
        self._info(
            "punch placed: face at %.5g m, %.3g m above the bed",
            punch.face_height,
            self.case.punch.clearance,
        )

    def advance(
        self,
        name: str,
        drive_punch: bool,
        limit: float,
        heat: bool = False,
        until_rest: bool = True,
    ) -> PhaseSummary:
        """Step for ``limit`` seconds of simulated time, or (``until_rest``) until the bed is
        at rest: for ``run.rest_steps`` steps, the kinetic energy per mass below
        ``run.rest_kinetic_energy``, at most a fraction ``run.rest_contact_change`` of the
        loaded contacts appearing or disappearing a step, a velocity-driven punch arrived.
        With ``heat``, the temperatures advance after each step over the network of that
        step's contact forces. A loop a checkpoint was taken in continues where it was."""
        summary, loop, _ = self._open_loop(name)
        parameters = NscdParameters(**{**vars(self.parameters), "drive_punch": drive_punch})
        run = self.case.run
        started = time.perf_counter()
        steps_before = summary.steps
        next_progress = started + run.progress_interval
        max_steps = math.ceil(limit / parameters.dt - 1e-9)
        bar = self._open_bar(
            name, limit, may_stop_early=until_rest, start=self.scene.time - loop.start_time
        )
        for k in range(loop.done, max_steps):
            self._clean_point()
            snapshot = self.scene.copy()
            report = nscd_step(self.scene, self.detector, parameters)
            self.last_report = report
            self._check_blow_up(report, snapshot, name)
            summary.steps += 1
            summary.sweeps += report.iterations
            if not report.converged:
                summary.unconverged += 1
                if not self._warned_unconverged:
                    self._warn(
                        "step %d: the contact solver stopped at its cap of %d sweeps (residual %.2e > %.1e); "
                        "further non-converged steps are counted in the summary and steps.csv",
                        self.scene.step, parameters.max_iterations, report.residual, parameters.tolerance,
                    )  # fmt: skip
                    self._warned_unconverged = True
            self._log_step(report, name)
            contact_set = self._loaded_contacts()
            if heat and self.heat is not None:
                self._heat_step(parameters.dt, self.scene.candidates.impulse[:, 0] / parameters.dt)
            if self.scene.step % self.case.output.every == 0:
                self._write_frame()
            if report.reach > REACH_LIMIT:
                self._grow_skin(report)
            self._notify("on_step", report, name)
            specific_energy = self._kinetic_energy_with_punch() / self.total_mass
            arrived = not drive_punch or self._punch_arrived()
            calm = (
                specific_energy < run.rest_kinetic_energy
                and arrived
                and _changed_fraction(contact_set, loop.previous_set) <= run.rest_contact_change
            )
            loop.calm_steps = loop.calm_steps + 1 if calm else 0
            loop.previous_set = contact_set
            loop.done = k + 1
            bar.update(self.scene.time - loop.start_time)
            now = time.perf_counter()
            if now >= next_progress:
                next_progress = now + run.progress_interval
                rate = (summary.steps - steps_before) / (now - started)
                self._progress(name, summary, report, specific_energy, rate, bar)
            if until_rest and loop.calm_steps >= run.rest_steps:
                summary.at_rest = True
                break
        self._close_bar()
        summary.simulated_time = self.scene.time - loop.start_time
        summary.wall_time = loop.wall_time()
        if self.last_report is not None:
            summary.contacts = self.last_report.contacts
            summary.punch_force = self.last_report.punch_force
        self._write_frame()
        self._info(
            "%s: %d steps (%.3f s simulated) in %.1f s, %.1f sweeps a step, %d steps not converged, %s",
            name, summary.steps, summary.simulated_time, summary.wall_time, summary.sweeps_per_step,
            summary.unconverged, "at rest" if summary.at_rest else "NOT at rest",
        )  # fmt: skip
        return summary

    def close(self) -> None:
        """Flush and close the CSV logs (the run directory's log stays open: its owner closes it)."""
        if self.steps_log is not None:
            self.steps_log.close()
        if self.heat_log is not None:
            self.heat_log.close()

    # ------------------------------------------------------------------ clean points, checkpoints
    def _clean_point(self, checkpoint: bool = False) -> None:
        """Between two steps or two stages, where everything agrees: the hook, then a
        requested stop (Ctrl-C), then the periodic (or a forced) checkpoint."""
        self._clean = True
        self._notify("on_clean_point")
        if self._stop_requested:
            raise KeyboardInterrupt
        if self.run_dir is not None and (
            checkpoint
            or (
                self.checkpoint_every > 0
                and time.perf_counter() - self._last_checkpoint >= self.checkpoint_every
            )
        ):
            self.write_checkpoint()
        self._clean = False

    def write_checkpoint(self, path: str | os.PathLike | None = None) -> Path:
        """Write the run's whole state (default ``state/checkpoint.h5``), atomically.

        Call it at a clean point (:attr:`on_clean_point`): a checkpoint taken inside a step
        would not describe a state the run passes through. Returns the path.
        """
        if self.run_dir is None and path is None:
            raise ValueError("write_checkpoint: no run directory, give a path")
        path = Path(path) if path is not None else self.run_dir.checkpoint_path
        meta, arrays = self._checkpoint_record()
        write_checkpoint(path, self.scene, meta, arrays)
        self.checkpoints += 1
        self._last_checkpoint = time.perf_counter()
        return path

    def _checkpoint_record(self) -> tuple[dict, dict]:
        """(meta, arrays) of a checkpoint: see docs/state-format.md, Checkpoints."""
        for log in (self.steps_log, self.heat_log):
            if log is not None:
                log.flush()
        loop = self._loop
        meta = {
            "stage": self.stage,
            "punch_at_rest": self._punch_at_rest,
            "loop": None if loop is None else {
                "name": loop.name, "done": loop.done, "start_time": loop.start_time,
                "calm_steps": loop.calm_steps, "has_previous_set": loop.previous_set is not None,
                "wall_time": loop.wall_time(),
            },
            "phases": [asdict(phase) for phase in self.phases],
            "last_report": None if self.last_report is None else _report_record(self.last_report),
            "warned_unconverged": self._warned_unconverged,
            "detector": {
                "alert_distance": self.detector.alert_distance, "skin": self.detector.skin,
                "fresh": self.detector.table is None,
            },
            "forces": len(self._forces),
            "heating": self._heating,
            "next_heat_output": self._next_heat_output,
            "heat_frames": self._heat_frames,
            "heat_outputs": [
                {key: value for key, value in output.items() if key != "temperature"}
                for output in self.heat_outputs
            ],
            "outputs": {
                "steps_csv_bytes": _size(self.steps_log),
                "heat_csv_bytes": _size(self.heat_log),
                "vtk_frames": None if self.vtk is None else list(self.vtk.frames),
            },
        }  # fmt: skip
        arrays: dict = {"detector": self.detector.state()}
        if loop is not None and loop.previous_set is not None:
            arrays["previous_set"] = loop.previous_set
        # The force average's deque, concatenated (one HDF5 dataset costs ~0.4 ms to
        # create), each distinct candidate-key block once (they are mostly all the same).
        blocks: dict[bytes, int] = {}
        for keys, _ in self._forces:
            blocks.setdefault(keys, len(blocks))
        arrays["forces"] = {
            "keys": bytes_array(b"".join(blocks)),
            "key_bytes": np.array([len(keys) for keys in blocks], dtype=np.int64),
            "key_block": np.array([blocks[keys] for keys, _ in self._forces], dtype=np.int64),
            "force": np.concatenate([force for _, force in self._forces] or [np.zeros(0)]),
            "force_count": np.array([len(force) for _, force in self._forces], dtype=np.int64),
        }
        if self.heat_outputs:
            arrays["heat_output_temperature"] = np.stack(
                [output["temperature"] for output in self.heat_outputs]
            )
        if self.heat is not None:
            heat = self.heat.state()
            stepper, network = heat["stepper"], heat["network"]
            meta["heat"] = {
                "stepper": {key: value for key, value in stepper.items() if key != "initial"},
                "probes": heat["probes"],
                "radiation_age": heat["radiation_age"],
                "network": network is not None,
            }
            arrays["heat"] = {"initial": stepper["initial"], "frozen_force": heat["frozen_force"]}
            if network is not None:
                arrays["heat"] |= network
        return meta, arrays

    def _restore(self, checkpoint: Checkpoint) -> None:
        """Take up the run where ``checkpoint`` left it (the scene is already its scene)."""
        meta, arrays = checkpoint.meta, checkpoint.arrays
        self.stage = meta["stage"]
        if self.stage not in STAGES:
            raise InputError("checkpoint.stage", self.stage, f"must be one of {', '.join(STAGES)}")
        self._punch_at_rest = bool(meta["punch_at_rest"])
        self.phases = [PhaseSummary(**phase) for phase in meta["phases"]]
        if meta["loop"] is not None:
            record = meta["loop"]
            self._loop = _Loop(
                record["name"], done=record["done"], start_time=record["start_time"],
                calm_steps=record["calm_steps"], wall_before=record["wall_time"],
                previous_set=arrays["previous_set"] if record["has_previous_set"] else None,
            )  # fmt: skip
        if meta["last_report"] is not None:
            self.last_report = _report_from_record(meta["last_report"])
        self._warned_unconverged = bool(meta["warned_unconverged"])
        detector = meta["detector"]
        self.detector = Detector(
            dim=self.scene.dim,
            box=self.scene.box,
            alert_distance=detector["alert_distance"],
            skin=detector["skin"],
        )
        if not detector["fresh"]:
            self.detector.restore(arrays["detector"], self.scene.candidates)
        forces = arrays["forces"]
        data = np.asarray(forces["keys"], dtype=np.uint8).tobytes()
        key_ends = np.cumsum(np.atleast_1d(forces["key_bytes"])).tolist()
        blocks = [data[start:end] for start, end in zip([0, *key_ends][:-1], key_ends, strict=True)]
        force_ends = np.cumsum(np.atleast_1d(forces["force_count"])).tolist()
        force = np.asarray(forces["force"], dtype=np.float64)
        for k, block in enumerate(np.atleast_1d(forces["key_block"]).tolist()[: meta["forces"]]):
            start = force_ends[k - 1] if k else 0
            self._forces.append((blocks[block], force[start : force_ends[k]].copy()))
        self._heating = bool(meta["heating"])
        self._next_heat_output = float(meta["next_heat_output"])
        self._heat_frames = int(meta["heat_frames"])
        temperatures = arrays.get("heat_output_temperature")
        self.heat_outputs = [
            {**row, "temperature": np.array(temperatures[k])}
            for k, row in enumerate(meta["heat_outputs"])
        ]
        if self.heat is not None and "heat" in meta:
            record, saved = meta["heat"], arrays["heat"]
            network = None
            if record["network"]:
                network = {"conductance": saved["conductance"], "radiation": saved["radiation"]}
            self.heat.restore({
                "stepper": {**record["stepper"], "initial": saved["initial"]},
                "probes": record["probes"], "radiation_age": record["radiation_age"],
                "frozen_force": saved["frozen_force"], "network": network,
            })  # fmt: skip
        if self.run_dir is not None:
            self._restore_outputs(meta["outputs"], checkpoint)
        self._info(
            "resumed from %s: t = %.6g s, step %d, stage %s%s",
            self.run_dir.checkpoint_path if self.run_dir is not None else "a checkpoint",
            self.scene.time, self.scene.step, self.stage,
            "" if self._loop is None else f" ({self._loop.name}, {self._loop.done} steps into it)",
        )  # fmt: skip

    def _restore_outputs(self, outputs: dict, checkpoint: Checkpoint) -> None:
        """Cut the outputs back to the checkpoint: the CSV logs to their length then, the
        VTU frames and state files written after it removed; then reopen the logs."""
        run_dir = self.run_dir
        steps_csv = run_dir.steps_csv
        _truncate(steps_csv, outputs["steps_csv_bytes"])
        self.steps_log = StepLog(steps_csv, LOG_COLUMNS, append=True)
        if self._heating and self.heat is not None:
            heat_csv = run_dir.path / "heat.csv"
            _truncate(heat_csv, outputs["heat_csv_bytes"])
            self.heat_log = StepLog(heat_csv, self.heat.columns(), append=True)
        if self.vtk is not None:
            self.vtk.frames = list(outputs["vtk_frames"] or [])
            self._seal_vtk()
        state_dir = run_dir.path / "state"
        run_dir.interrupted_path.unlink(missing_ok=True)  # it describes a stop now undone
        for path in state_dir.glob("state_*.h5"):
            match = re.fullmatch(r"state_(\d+)\.h5", path.name)
            if match and int(match.group(1)) > self.scene.step:
                path.unlink()
        for path in state_dir.glob("heat_*.h5"):
            match = re.fullmatch(r"heat_(\d+)\.h5", path.name)
            if match and int(match.group(1)) >= self._heat_frames:
                path.unlink()

    def _seal_vtk(self) -> None:
        """Make the VTK series consistent: the PVDs list the frames written, and no VTU
        file of a frame they do not list is left (one cut short by an interruption)."""
        vtk = self.vtk
        if vtk is None:
            return
        count = len(vtk.frames)
        for series, pvd in (("particles", vtk.particles_pvd), ("contacts", vtk.contacts_pvd)):
            pattern = re.compile(re.escape(f"{vtk.prefix}{series}_") + r"(\d+)\.vtu")
            for path in vtk.directory.glob(f"{vtk.prefix}{series}_*.vtu"):
                match = pattern.fullmatch(path.name)
                if match and int(match.group(1)) >= count:
                    path.unlink()
            if count or pvd.exists():
                write_pvd(pvd, [(t, vtk.file_name(series, k)) for k, t in enumerate(vtk.frames)])

    # ------------------------------------------------------------------ Ctrl-C
    def _catch_sigint(self):
        """In the main thread, make the first Ctrl-C a request to stop at the next clean
        point; returns the handler to put back (None when nothing was changed)."""
        if threading.current_thread() is not threading.main_thread():
            return None
        current = signal.getsignal(signal.SIGINT)
        if current is not signal.default_int_handler:
            return None  # someone else handles Ctrl-C (a Dask worker, a debugger): leave it

        def request_stop(signum, frame) -> None:
            self._stop_requested = True
            signal.signal(signal.SIGINT, signal.default_int_handler)  # a second one: at once
            sys.stderr.write(
                "\ninterrupt: the run stops after this step and saves its state "
                "(Ctrl-C again to stop at once)\n"
            )

        signal.signal(signal.SIGINT, request_stop)
        return current

    def _interrupted(self) -> None:
        """After a KeyboardInterrupt: save the state if at a clean point, seal the outputs,
        say where the run stopped and how to resume."""
        self._close_bar()
        if self.run_dir is None:
            self._clean = False
            return
        try:
            self._seal_vtk()
            run_dir = self.run_dir
            resume = f"demfem run {run_dir.path / 'case.toml'} --resume {run_dir.path}"
            if self._clean:
                self.write_checkpoint()
                shutil.copyfile(run_dir.checkpoint_path, run_dir.interrupted_path)
                self._warn(
                    "interrupted at t = %.6g s, step %d (%s); state written to %s; resume with %s",
                    self.scene.time, self.scene.step, self._where(), run_dir.interrupted_path, resume,
                )  # fmt: skip
            elif run_dir.checkpoint_path.is_file():
                shutil.copyfile(run_dir.checkpoint_path, run_dir.interrupted_path)
                self._warn(
                    "interrupted inside a step at t = %.6g s, step %d; the state of the last checkpoint "
                    "is kept (%s, copied to %s); resume with %s",
                    self.scene.time, self.scene.step, run_dir.checkpoint_path,
                    run_dir.interrupted_path, resume,
                )  # fmt: skip
            else:
                self._warn(
                    "interrupted at t = %.6g s, step %d, before any checkpoint: nothing to resume",
                    self.scene.time,
                    self.scene.step,
                )
        finally:
            self._clean = False
            self.close()

    @property
    def where(self) -> tuple[str, str | None, int]:
        """Where the run is: (stage, the running loop's phase name or None, its steps done)."""
        loop = self._loop
        return (self.stage, None, 0) if loop is None else (self.stage, loop.name, loop.done)

    def _where(self) -> str:
        if self._loop is not None:
            return f"{self._loop.name}, {self._loop.done} steps into it"
        return f"before {self.stage}" if self.stage not in ("finishing", "done") else "at the end"

    # ------------------------------------------------------------------ progress bars
    def _open_bar(
        self, label: str, total: float, may_stop_early: bool = False, start: float = 0.0
    ) -> Progress:
        self._close_bar()
        self._bar = Progress(label, total, "s", may_stop_early=may_stop_early, start=start)
        return self._bar

    def _close_bar(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    # ------------------------------------------------------------------ checks
    def _loaded_contacts(self) -> np.ndarray:
        """Sorted int64 codes of the contacts carrying a force (rows are sorted by key)."""
        table = self.scene.candidates
        loaded = table.impulse[:, 0] > 0.0
        n = max(self.scene.bodies.count, 64)
        return (table.kind[loaded] * n + table.candidate[loaded]) * n + table.antagonist[loaded]

    def _punch_arrived(self) -> bool:
        punch = self.scene.punch
        if punch is None or punch.drive.mode != DRIVE_VELOCITY:
            return True
        return punch.face_height <= punch.surface_reference - punch.drive.depth + 1e-12

    def _kinetic_energy_with_punch(self) -> float:
        energy = kinetic_energy(self.scene)
        punch = self.scene.punch
        if punch is not None:
            energy += (
                0.5
                * punch.mass
                * float(punch.velocity @ punch.velocity)
                * (punch.drive.mode == DRIVE_FORCE)
            )
        return energy

    def _check_blow_up(self, report: StepReport, snapshot: Scene, phase: str) -> None:
        bodies = self.scene.bodies
        problem = None
        bad = np.flatnonzero(
            ~np.isfinite(bodies.velocity).all(axis=1) | ~np.isfinite(bodies.position).all(axis=1)
        )
        if bad.size:
            problem = f"particle {bad[0]} has a non-finite position or velocity"
        else:
            speed = np.sqrt(np.sum(bodies.velocity**2, axis=1))
            fastest = int(np.argmax(speed)) if speed.size else 0
            if speed.size and speed[fastest] > self.case.mechanics.max_speed:
                problem = (
                    f"particle {fastest} moves at {speed[fastest]:.3g} m/s, faster than "
                    f"mechanics.max_speed = {self.case.mechanics.max_speed} m/s"
                )
            elif (punch := self.scene.punch) is not None and (
                not np.isfinite(punch.centre).all() or punch.face_height < -self.max_overlap
            ):
                problem = (
                    f"the punch left the box (face at {punch.face_height:.4g} m, below the floor)"
                )
            elif punch is not None and abs(punch.velocity[-1]) > self.case.mechanics.max_speed:
                problem = (
                    f"the punch moves at {abs(punch.velocity[-1]):.3g} m/s, faster than "
                    f"mechanics.max_speed = {self.case.mechanics.max_speed} m/s"
                )
            elif report.min_gap < -self.max_overlap:
                table = self.scene.candidates
                worst = int(np.argmin(table.gap))
                problem = (
                    f"candidate {table.candidate[worst]} and antagonist {table.antagonist[worst]} "
                    f"(kind {table.kind[worst]}) overlap by {-report.min_gap:.3g} m, more than "
                    f"mechanics.max_overlap × R_min = {self.max_overlap:.3g} m (lower "
                    "mechanics.dt or raise mechanics.overlap_correction; docs/stress.md)"
                )
        if problem is None:
            return
        where = "not written (no run directory)"
        if self.run_dir is not None:
            path = self.run_dir.path / "state" / "last_good.h5"
            write_state(path, snapshot)
            where = f"written to {path}"
        raise RunError(
            f"blow-up in {phase} at step {self.scene.step} (t = {self.scene.time:.4g} s): {problem}; "
            f"the last good state (step {snapshot.step}) is {where}"
        )

    def _snapshot(self) -> Scene:
        # Kept for coupling/compare.py until it captures the freeze with an on_freeze
        # observer and Scene.copy(); nothing here calls it.
        return self.scene.copy()

    def _grow_skin(self, report: StepReport) -> None:
        travel = 0.5 * report.reach * self.detector.threshold  # the fastest particle's step [m]
        needed = (
            report.reach * self.detector.threshold / REACH_LIMIT * 1.25
            - self.detector.alert_distance
        )
        old = self.detector.skin
        self.detector = Detector(
            dim=self.scene.dim,
            box=self.scene.box,
            alert_distance=self.detector.alert_distance,
            skin=needed,
        )
        self._info(
            "step %d: particles move %.3g m in a step, more than the candidate table covers; skin raised "
            "from %.3g m to %.3g m",
            self.scene.step, travel, old, needed,
        )  # fmt: skip

    # ------------------------------------------------------------------ outputs
    def _log_step(self, report: StepReport, phase: str) -> None:
        if self.steps_log is None:
            return
        punch = self.scene.punch
        self.steps_log.write(
            {
                "step": self.scene.step,
                "time": self.scene.time,
                "kinetic_energy": kinetic_energy(self.scene),
                "contacts": report.contacts,
                "active_contacts": report.solved,
                "iterations": report.iterations,
                "residual": report.residual,
                "converged": report.converged,
                "punch_force": report.punch_force if punch is not None else None,
                "punch_position": punch.face_height if punch is not None else None,
                "rebuilds": self.detector.rebuilds,
                "phase": phase,
                "min_gap": report.min_gap if math.isfinite(report.min_gap) else None,
                "violation": report.violation,
                "widened_skin": report.widened_skin,
            }
        )
        beta = self.parameters.overlap_correction
        sustained = report.violation * self.parameters.dt / beta if beta > 0 else 0.0
        if sustained > OVERLAP_WARNING * self.max_overlap and not self._warned_violation:
            self._warned_violation = True
            self._warn(
                "step %d: the contact solver leaves the law violated by %.3g m/s, which sustains "
                "overlaps of %.3g m (ε·Δt/β), more than half of mechanics.max_overlap × R_min = "
                "%.3g m; lower mechanics.dt, tighten mechanics.tolerance or raise "
                "mechanics.overlap_correction",
                self.scene.step, report.violation, sustained, self.max_overlap,
            )  # fmt: skip

    def _write_frame(self, heat_output: bool = False) -> None:
        """A state file and a VTU frame: named by step while the mechanics runs, by heat
        output index (``state/heat_NNNN.h5``) for the outputs of the heating."""
        if self.run_dir is None:
            return
        if heat_output:
            path = self.run_dir.path / "state" / f"heat_{self._heat_frames:04d}.h5"
            self._heat_frames += 1
        else:
            path = self.run_dir.state_path(self.scene.step)
        write_state(path, self.scene)
        if self.vtk is not None and (not self.vtk.frames or self.vtk.frames[-1] != self.scene.time):
            contact_data = self.heat.contact_data() if self.heat is not None else None
            self.vtk.write(self.scene, self.parameters.dt, contact_data=contact_data)

    def _progress(self, name, summary, report, specific_energy, rate, bar) -> None:
        punch = self.scene.punch
        punch_text = (
            ""
            if punch is None
            else f", punch face {punch.face_height:.5f} m, force {report.punch_force:.3g} N"
        )
        self._info(
            "%s: t = %.3f s, step %d, %.0f steps/s, %.0f sweeps/step, %d contacts, KE/m = %.2e J/kg%s; %s",
            name, self.scene.time, self.scene.step, rate, summary.sweeps_per_step,
            report.contacts, specific_energy, punch_text, bar.eta_text(),
        )  # fmt: skip

    def _info(self, message: str, *args) -> None:
        if self.log is not None:
            self.log.info(message, *args)

    def _warn(self, message: str, *args) -> None:
        if self.log is not None:
            self.log.warning(message, *args)


def _changed_fraction(current: np.ndarray, previous: np.ndarray | None) -> float:
    """Fraction of the loaded contacts that appeared or disappeared since the last step."""
    if previous is None:
        return 1.0
    changed = np.setxor1d(current, previous, assume_unique=True).size
    return changed / max(current.size, previous.size, 1)


def _report_record(report: StepReport) -> dict:
    """A StepReport as JSON-able values (its array as a list)."""
    record = asdict(report)
    record["wall_force"] = np.asarray(report.wall_force).tolist()
    return record


def _report_from_record(record: dict) -> StepReport:
    known = {f.name for f in fields(StepReport)}
    values = {key: value for key, value in record.items() if key in known}
    values["wall_force"] = np.array(values["wall_force"], dtype=np.float64)
    return StepReport(**values)


def _size(log: StepLog | None) -> int | None:
    """Bytes of a (flushed) CSV log on disk, or None without a log."""
    return None if log is None else log.path.stat().st_size


def _truncate(path: Path, size: int | None) -> None:
    """Cut ``path`` back to ``size`` bytes (rows written after a checkpoint go)."""
    if size is None or not path.is_file():
        return
    if path.stat().st_size < size:
        raise InputError(
            str(path), path.stat().st_size, f"is shorter than at the checkpoint ({size} bytes)"
        )
    os.truncate(path, size)


def _flat(table: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out |= _flat(value, name + ".")
        else:
            out[name] = value
    return out


def _check_same_case(case: Case, stored: Case, directory: Path) -> None:
    """Refuse to resume a run with another case than its own (RESUMABLE_CHANGES aside)."""
    given, then = _flat(case.resolved), _flat(stored.resolved)
    differ = sorted(
        key
        for key in given.keys() | then.keys()
        if key not in RESUMABLE_CHANGES and given.get(key) != then.get(key)
    )
    if differ:
        key = differ[0]
        raise InputError(
            "--resume",
            str(directory),
            f"was run with another case: {key} = {then.get(key)!r} there, {given.get(key)!r} now"
            + (f" (and {len(differ) - 1} more keys)" if len(differ) > 1 else ""),
        )
