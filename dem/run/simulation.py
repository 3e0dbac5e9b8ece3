"""The run of a case: its stages and the loop that steps them.

:class:`Simulation` owns the scene, the detector and the parts of one run — the writers
(:mod:`dem.run.writers`), the heat steps and outputs (:mod:`dem.run.heat_steps`), the
guards (:mod:`dem.run.guards`), the force average of the frozen network
(:mod:`dem.run.forces`), the checkpoints (:mod:`dem.run.checkpoint`), the stop on a signal
(:mod:`dem.run.interrupt`) and its observers (:meth:`Simulation.add_observer`).
:meth:`Simulation.run`'s docstring is the order of a run; :meth:`Simulation.advance`'s the
order of a mechanical step within it; :meth:`Simulation.resume` continues a run from its
last checkpoint (``demfem run --resume``).

**Clean points** are the moments between two steps of a loop, and between two stages,
where the scene, the detector, the heat and the outputs agree. There, observers'
``on_clean_point`` runs, a stop a signal asked for takes effect, and checkpoints are
written: at the start, every ``run.checkpoint_every`` s of wall time, on an interruption
and at the end. A checkpoint holds everything the rest of the run depends on, so a run
stopped and resumed ends bitwise where the same run taken straight through does (in
deterministic mode, DESIGN.md): nothing in a run draws random numbers (the only randomness
is the seeded loose packing, made before the run), and every other input of a step is saved.
"""

from __future__ import annotations

import math
import os
import signal
import time
from collections.abc import Iterable
from pathlib import Path

import numba
import numpy as np

from cases.loader import Case
from dem._config import deterministic
from dem.build import place_punch
from dem.detection import Detector
from dem.errors import InputError, RunError
from dem.heating import HeatModel
from dem.io.checkpoint import Checkpoint
from dem.io.state import write_state
from dem.nscd import NscdParameters, StepReport, nscd_step
from dem.packing import scaled_friction
from dem.progress import BarSlot
from dem.run import checkpoint as checkpoints
from dem.run import guards
from dem.run.forces import ForceAverage
from dem.run.heat_steps import HeatSteps
from dem.run.interrupt import StopRequest, keep_interrupted_state
from dem.run.messages import RunMessages
from dem.run.observers import Observers
from dem.run.phases import PhaseSummary, RunProgress, stage_plan
from dem.run.writers import HeatOutputs, open_writers
from dem.rundir import RunDirectory
from dem.scene import Scene
from dem.theta import theta_scale

__all__ = ["Simulation"]


class Simulation:
    """The run of one case.

    Parameters
    ----------
    case : the validated case
    scene : its scene (:func:`dem.build.build_scene`), advanced in place
    run_dir : where outputs go; None runs without writing anything (tests, notebooks)
    observers : objects told what the run does (see :meth:`add_observer`)

    Attributes
    ----------
    heat : the heat model, or None with ``heat.enabled = false``
    progress : where the run is (stage, loop, phase summaries, last report)
    forces : the force average the network is frozen under
    outputs : the heat outputs so far and their clock
    heat_steps : the heat steps and outputs (:class:`dem.run.heat_steps.HeatSteps`), or None
    steps_log, heat_log, frames : the writers (:mod:`dem.run.writers`)
    checkpoint_every : wall time between periodic checkpoints [s] (0: none),
        ``run.checkpoint_every``
    checkpoints : checkpoints written by this process
    idle : what the run found to have no physics (a punch that carries no force, a
        heating the punch gives no heat to), each also warned in the log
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
        if case.run.deterministic or deterministic():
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
            sweep_order=mechanics.sweep_order,
            symmetric=mechanics.symmetric_sweep,
            relaxation=mechanics.relaxation,
            parallel=mechanics.parallel_sweep,
            finisher=mechanics.finisher,
            finisher_sweeps=mechanics.finisher_sweeps,
            finisher_iterations=mechanics.finisher_iterations,
            max_overlap=mechanics.max_overlap * case.particles.radius_min,
        )
        self.limits = guards.Limits.from_case(case)
        self.rest = guards.RestCriterion.from_case(case)
        self.total_mass = float(scene.bodies.mass.sum())
        self.log = run_dir.logger if run_dir is not None else None
        # The writers (nothing is written without a run directory).
        self.steps_log, self.heat_log, self.frames = open_writers(
            run_dir, case.output.vtu, mechanics.dt, fresh=_checkpoint is None,
            state_every=case.output.state_every,
            theta_scale=theta_scale(case) if case.heat.enabled else None,
        )  # fmt: skip
        self.heat = HeatModel(case, scene, self._info) if case.heat.enabled else None
        self.outputs = HeatOutputs(case.heat.output_interval)
        self.heat_steps = None if self.heat is None else HeatSteps(
            scene, self.heat, self.outputs, self.heat_log, self.frames, self._frame, self._notify
        )  # fmt: skip
        self.forces = ForceAverage(case.heat.freeze_average_steps)
        self.progress = RunProgress()  # where the run is
        self.messages = RunMessages(self._info, self._warn)
        # Checkpoints, stopping, observers.
        self.checkpoint_every = float(case.run.checkpoint_every)
        self.checkpoints = 0
        self._last_checkpoint = time.perf_counter()
        self._stop = StopRequest()
        self.idle: list[str] = []  # warnings of a scene with no physics (the summary's)
        self._clean = False  # True while at a clean point
        self._bars = BarSlot()  # the progress bar of the loop running
        self._observers = Observers()
        for observer in observers:
            self.add_observer(observer)
        if _checkpoint is not None:
            self._restore(_checkpoint)

    def add_observer(self, observer: object) -> None:
        """Tell ``observer`` what the run does through whichever of the methods of
        :class:`dem.run.observers.Observer` it has: ``on_step(simulation, report, phase)``,
        ``on_heat_output(simulation, row)``, ``on_freeze(simulation, network)``,
        ``on_clean_point(simulation)``."""
        self._observers.add(observer)

    def _notify(self, event: str, *args) -> None:
        self._observers.notify(event, self, *args)

    @property
    def stage(self) -> str:  # one of dem.run.phases.STAGES
        return self.progress.stage

    @property
    def phases(self) -> list[PhaseSummary]:  # the summary of every phase so far
        return self.progress.phases

    @property
    def last_report(self) -> StepReport | None:  # the last NSCD step's report
        return self.progress.last_report

    @property
    def heat_outputs(self) -> list[dict]:  # heat.csv rows + "heat_time" [s], "temperature" [K]
        return self.outputs.rows

    @property
    def where(self) -> tuple[str, str | None, int]:  # (stage, loop's phase or None, its steps)
        return self.progress.where

    @property
    def stopped_by(self) -> signal.Signals | None:  # the signal that stopped the run, if any
        return self._stop.signal

    @classmethod
    def resume(cls, directory: str | os.PathLike, case: Case | None = None) -> Simulation:
        """The run of the run directory ``directory``, ready to continue from its last
        checkpoint (``state/checkpoint.h5``) with :meth:`run`.

        Parameters
        ----------
        directory : a run directory written by a run (``demfem run --out DIR``)
        case : the case given on the command line, or None for the one the directory
            holds (``case.toml``). It must be that case: only the keys of
            :data:`dem.run.checkpoint.RESUMABLE_CHANGES` may differ.

        Raises
        ------
        InputError
            not a run directory, no or a damaged checkpoint, or a different case.
        """
        return checkpoints.resume(cls, directory, case)

    # ------------------------------------------------------------------ the run
    def run(self) -> list[PhaseSummary]:
        """Run the case's stages, or what is left of them after :meth:`resume`; returns
        the phase summaries. In order::

            catch SIGINT: the first asks for a stop at the next clean point
            start        log the stages and why; a frame; a checkpoint
            deposition   a loose start with run.deposit:
                             advance, punch still, no heat, until at rest
                             (RunError beyond run.deposition_time); write packed.h5
            punching     a punch and run.duration > 0:
                             place the punch punch.clearance above the bed (once)
                             advance, punch driven, heat after each step, until at rest
                             (at most run.duration)
                         a listed start without a punch and run.duration > 0:
                             advance, heat after each step, for run.duration; at rest
                             if the last run.rest_steps steps were calm
            heating      heat on and heat.duration > 0:
                             place the probes and start the heat outputs (once)
                             heat.freeze and at rest:
                                 freeze the network under the forces averaged over the
                                 last heat.freeze_average_steps steps (observers: on_freeze)
                                 step the heat alone at heat.dt for heat.duration
                             else: advance fully coupled for heat.duration
            finishing    a last frame; stage "done"; a checkpoint
            on a stop    a checkpoint and state/interrupted.h5, outputs sealed,
                         KeyboardInterrupt (the command line: exit code 130)
            always       the SIGINT handler put back, the progress bar and the logs closed

        Every transition between two stages is a clean point. Each step of ``advance`` is
        written out in :meth:`advance`; the heat outputs (``heat.csv``, a state and a VTU
        frame) come every ``heat.output_interval`` of heat time. Every loop drives a
        progress bar (:class:`dem.progress.Progress`) and the periodic log lines give its
        estimated time to go.

        Raises
        ------
        KeyboardInterrupt
            on Ctrl-C, once the state is saved and the outputs are sealed (see above).
        RunError
            a blow-up, a bed that does not settle, a heat step that fails.
        """
        self._stop.install()
        for number, handler in self._stop.left.items():
            self._info("%s is %s in this process: it will not stop the run", number.name, handler)
        try:
            self._run_stages()
            if self._stop.requested:  # Ctrl-C after the last clean point: the run is complete
                raise KeyboardInterrupt
        except KeyboardInterrupt:
            self._interrupted()
            raise
        except (OSError, InputError) as error:
            failure = guards.write_failure(error)
            if failure is None:
                raise
            raise failure from None
        finally:
            self._stop.uninstall()
            self._bars.close()
            self.close()
        return self.phases

    def _run_stages(self) -> None:
        if self.stage == "done":
            self.messages.complete(self.scene)
            return
        if self.stage == "start":
            self._start()
        if self.stage == "deposition":
            self._deposition()
        if self.stage == "punching":
            self._punching()
        if self.stage == "heating":
            self._heating_stage()
        self._frame()
        self.progress.stage = "done"
        if self.run_dir is not None:
            self.write_checkpoint()

    # ------------------------------------------------------------------ stages
    def _plan(self) -> dict[str, bool]:
        return stage_plan(self.case, self.scene.punch is not None, self.heat is not None)

    def _start(self) -> None:
        self.messages.stages(self.case, self.scene, self._plan(), self.heat)
        self._frame()
        self._enter("deposition", checkpoint=True)

    def _deposition(self) -> None:
        run = self.case.run
        if self._plan()["deposit"]:
            with scaled_friction(self.scene, run.deposition_friction_factor):
                summary = self.advance("deposition", drive_punch=False, limit=run.deposition_time)
            self.messages.packing(summary, self.scene, run.deposition_friction_factor)
            if not summary.at_rest:
                self._frame()
                raise RunError(
                    f"deposition: the bed is not at rest after run.deposition_time = "
                    f"{run.deposition_time} s (kinetic energy "
                    f"{guards.kinetic_energy(self.scene):.3g} J); raise run.deposition_time or "
                    "run.rest_kinetic_energy"
                )
            if self.run_dir is not None:
                write_state(self.run_dir.path / "packed.h5", self.scene)
        self._enter("punching")

    def _punching(self) -> None:
        plan, duration = self._plan(), self.case.run.duration
        if plan["punching"]:
            if self.progress.loop is None:
                place_punch(self.scene, self.case.punch.clearance)
                self.messages.punch_placed(self.scene.punch.face_height, self.case.punch.clearance)
            self.progress.punch_at_rest = self.advance(
                "punching", drive_punch=True, limit=duration, heat=True
            ).at_rest
            self._say_if_idle(guards.idle_punch(self.last_report, self.progress.punch_peak_force))
        elif plan["motion"]:
            self.progress.punch_at_rest = self.advance(
                "mechanics", drive_punch=False, limit=duration, heat=True, until_rest=False
            ).at_rest
        self._enter("heating")

    def _heating_stage(self) -> None:
        heat = self.case.heat
        if self._plan()["heating"]:
            frozen = heat.freeze and self.progress.punch_at_rest
            if self.progress.loop is None:
                self.heat.place_probes()
                self.start_heat_outputs()
                self.messages.heating_mode(frozen, heat.freeze, self.scene.time)
            if frozen:
                self.heat_frozen(heat.duration)
            else:
                self.advance(
                    "heating", drive_punch=True, limit=heat.duration, heat=True, until_rest=False
                )
            self.messages.ledger(self.heat)
            self._say_if_idle(guards.idle_heating(self.scene, self.heat))
        self._enter("finishing")

    def _say_if_idle(self, problem: str | None) -> None:
        """Warn of a scene with no physics (:func:`dem.run.guards.idle_punch`,
        :func:`~dem.run.guards.idle_heating`), and keep it for the summary (:attr:`idle`)."""
        if problem is not None:
            self.idle.append(problem)
            self._warn("%s", problem)

    def _enter(self, stage: str, checkpoint: bool = False) -> None:
        """Start ``stage`` (its loop not begun): a clean point."""
        self.progress.stage = stage
        self.progress.loop = None
        self._clean_point(checkpoint=checkpoint)

    # ------------------------------------------------------------------ the mechanical loop
    def advance(
        self,
        name: str,
        drive_punch: bool,
        limit: float,
        heat: bool = False,
        until_rest: bool = True,
    ) -> PhaseSummary:
        """Step the mechanics for ``limit`` seconds of simulated time, or (``until_rest``)
        until the bed is at rest (:func:`dem.run.guards.is_calm` for ``run.rest_steps``
        steps in a row). A loop a checkpoint was taken in continues where it was. Each
        step::

            clean point (observers, a requested stop, the periodic checkpoint)
            keep a copy of the scene: the last good state
            nscd_step (dem.nscd: drive the punch, detection, NSGS, update)
            guards.blow_up -> RunError, the last good state in state/last_good.h5
            steps.csv row; warn once of a capped solve and of a sustained overlap
            record the normal forces (the frozen network's average)
            with heat: the temperatures advance over this step's network
            a frame every output.every steps
            widen the detector's skin if the step's reach calls for it
            observers: on_step
            rest test; stop when at rest (until_rest)

        Returns the phase's summary.
        """
        summary, loop, fresh = self.progress.open_loop(name, self.scene.time)
        if fresh:  # the frozen network averages the last steps of the last mechanical phase
            self.forces.clear()
        parameters = NscdParameters(**{**vars(self.parameters), "drive_punch": drive_punch})
        run = self.case.run
        started = time.perf_counter()
        next_progress = started + run.progress_interval
        max_steps = math.ceil(limit / parameters.dt - 1e-9)
        elapsed, rest = self.scene.time - loop.start_time, run.rest_steps * parameters.dt
        end = guards.drive_end(self.scene, rest) if drive_punch and until_rest else None
        approach = end is not None and not self.progress.punch_peak_force  # not bearing yet
        bar = self._bars.open(name, limit, "s", may_stop_early=until_rest, start=elapsed,
                              expected=None if end is None else elapsed + end,
                              await_remeasure=approach)  # fmt: skip
        for k in range(loop.done, max_steps):
            self._clean_point()
            snapshot = self.scene.copy()
            report = nscd_step(self.scene, self.detector, parameters)
            self.progress.last_report = report
            self._check_blow_up(report, snapshot, name)
            if drive_punch and self.progress.bore(report.punch_force):  # its first bearing:
                bar.remeasure()  # the steps cost more from here (and guards.idle_punch's peak)
            summary.steps += 1
            summary.sweeps += report.iterations
            if not report.converged:
                summary.unconverged += 1
                self.messages.unconverged(self.scene.step, report, parameters)
            self.steps_log.write_step(self.scene, report, name, self.detector.rebuilds)
            self._warn_violation(report)
            contact_set = guards.loaded_contacts(self.scene)
            normal_force = self.scene.candidates.impulse[:, 0] / parameters.dt
            if self.heat is not None:
                self.forces.record(self.scene.candidates, normal_force)
                if heat:
                    self._heat_step(parameters.dt, normal_force)
            if self.scene.step % self.case.output.every == 0:
                self._frame()
            self._widen_skin(report)
            self._notify("on_step", report, name)
            calm, specific_energy = guards.is_calm(
                self.scene, contact_set, loop.previous_set, self.rest, self.total_mass, drive_punch
            )
            loop.calm_steps = loop.calm_steps + 1 if calm else 0
            loop.previous_set = contact_set
            loop.done = k + 1
            bar.update(self.scene.time - loop.start_time)
            now = time.perf_counter()
            if now >= next_progress:
                next_progress = now + run.progress_interval
                self.messages.progress(
                    name, self.scene, summary, report, specific_energy, bar, parameters.dt
                )
            if until_rest and loop.calm_steps >= run.rest_steps:
                summary.at_rest = True
                break
        self._bars.close()
        # Judged at rest whether or not the phase could stop there (a listed start runs its
        # full run.duration): the last run.rest_steps steps were calm.
        summary.at_rest = loop.calm_steps >= run.rest_steps
        summary.simulated_time = self.scene.time - loop.start_time
        summary.wall_time = loop.wall_time()
        if self.last_report is not None:
            summary.contacts = self.last_report.contacts
            summary.punch_force = self.last_report.punch_force
        self._frame()
        self.messages.phase_done(summary)
        return summary

    def _check_blow_up(self, report: StepReport, snapshot: Scene, phase: str) -> None:
        # A method (not an inline call) so that the stress tests can record every step.
        guards.raise_if_blown_up(
            self.scene, report, self.limits, snapshot, phase, self.frames.write_last_good
        )

    def _warn_violation(self, report: StepReport) -> None:
        sustained = guards.sustained_overlap(report, self.limits)
        if sustained > guards.OVERLAP_WARNING * self.limits.max_overlap:
            self.messages.violation(self.scene.step, report, sustained, self.limits.max_overlap)

    def _widen_skin(self, report: StepReport) -> None:
        """Widen the detector's skin when the step's reach calls for it
        (:func:`dem.run.guards.widen_skin`), and say so."""
        widened = guards.widen_skin(self.detector, report)
        if widened is not None:
            self.messages.skin_raised(self.scene.step, *widened, self.detector.skin)

    # ------------------------------------------------------------------ heat
    def heat_frozen(self, duration: float, dt: float | None = None) -> PhaseSummary:
        """Advance the heat alone over the frozen network for ``duration`` [s]: the network
        fixed under :meth:`average_force` (observers: ``on_freeze``), then heat steps of
        ``dt`` [s] (default ``heat.dt``), a clean point before each."""
        summary, loop, fresh = self.progress.open_loop("heating (frozen)", self.scene.time)
        if fresh:
            network = self.heat.freeze(self.average_force())
            self._notify("on_freeze", network)
        dt = self.case.heat.dt if dt is None else dt
        steps = math.ceil(duration / dt - 1e-9)
        bar = self._bars.open("heating", duration, "s", start=summary.simulated_time)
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
                self.messages.frozen_progress(summary, duration, steps, bar, self.scene.time)
        self._bars.close()
        summary.wall_time = loop.wall_time()
        summary.at_rest = True
        self.messages.frozen_done(summary, dt)
        return summary

    def _heat_step(self, dt: float, normal_force, snapshot=None) -> None:
        self.heat_steps.step(dt, normal_force, snapshot)  # a method: tests/test_robust.py

    def average_force(self) -> np.ndarray:
        """Mean normal contact force per candidate of the current table [N] over the
        recorded steps with that table (the frozen network's forces); the last step's when
        none was recorded."""
        table = self.scene.candidates
        return self.forces.mean(table, table.impulse[:, 0] / self.parameters.dt)

    def start_heat_outputs(self) -> None:
        """Start the heating's outputs (heat.csv, :attr:`heat_outputs`, state and VTU
        frames): one now, then every ``heat.output_interval`` of heat time."""
        self.heat_steps.start_outputs()

    def _frame(self, heat_output: bool = False) -> None:
        """A state file and a VTU frame of the scene now (:meth:`FrameWriter.write`)."""
        self.frames.write(self.scene, self._contact_data, heat_output, self.outputs.heating_start)

    def _contact_data(self) -> dict[str, np.ndarray] | None:
        return self.heat.contact_data() if self.heat is not None else None

    # ------------------------------------------------------------------ clean points, checkpoints
    def _clean_point(self, checkpoint: bool = False) -> None:
        """Between two steps or two stages, where everything agrees: the observers, then a
        requested stop (Ctrl-C), then the periodic (or a forced) checkpoint."""
        self._clean = True
        self._notify("on_clean_point")
        if self._stop.requested:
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

        Call it at a clean point (an ``on_clean_point`` observer): a checkpoint taken
        inside a step would not describe a state the run passes through. Returns the path.
        """
        if self.run_dir is None and path is None:
            raise ValueError("write_checkpoint: no run directory, give a path")
        path = Path(path) if path is not None else self.run_dir.checkpoint_path
        checkpoints.save(path, self.scene, self.state())
        self.checkpoints += 1
        self._last_checkpoint = time.perf_counter()
        return path

    def state(self) -> dict:
        """The state of every part of the run besides the scene
        (:func:`dem.run.checkpoint.run_state`)."""
        return checkpoints.run_state(self)

    def _restore(self, checkpoint: Checkpoint) -> None:
        """Take up the run where ``checkpoint`` left it (the scene is already its scene)."""
        self.detector = checkpoints.restore_parts(self, checkpoint)
        loop = self.progress.loop
        self.messages.resumed(
            self.run_dir.checkpoint_path if self.run_dir is not None else "a checkpoint",
            self.scene, self.stage, None if loop is None else self.progress.where_text(),
        )  # fmt: skip

    # ------------------------------------------------------------------ stopping
    def _interrupted(self) -> None:
        """After a KeyboardInterrupt: save the state if at a clean point, seal the outputs,
        say where the run stopped and how to resume."""
        self._bars.close()
        try:
            if self.run_dir is not None:
                self.frames.seal()
                keep_interrupted_state(
                    self.run_dir, self._clean, self.write_checkpoint, self.messages.warn,
                    self.scene.time, self.scene.step, self.progress.where_text(),
                )  # fmt: skip
        finally:
            self._clean = False
            self.close()

    def close(self) -> None:
        """Flush and close the CSV logs (the run directory's log stays open: its owner closes it)."""
        self.steps_log.seal()
        self.heat_log.seal()

    # ------------------------------------------------------------------ messages
    def _info(self, message: str, *args) -> None:
        if self.log is not None:
            self.log.info(message, *args)

    def _warn(self, message: str, *args) -> None:
        if self.log is not None:
            self.log.warning(message, *args)
