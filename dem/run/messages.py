"""The run's log lines: what each stage and phase says, and the once-only warnings.

:class:`RunMessages` words every line the run logs (run.log and the console, through the
run directory's logger) so that the simulation's code reads as the order of the run.
It keeps which once-only warnings were given, for the checkpoint.
"""

from __future__ import annotations

from collections.abc import Callable

from cases.loader import Case
from dem.nscd import NscdParameters, StepReport
from dem.packing import core_packing_fraction
from dem.progress import Progress
from dem.run.phases import PhaseSummary
from dem.scene import Scene

__all__ = ["RunMessages"]


class RunMessages:
    """The lines of one run.

    Parameters
    ----------
    info, warn : the logging functions (message, *arguments)
    """

    def __init__(self, info: Callable[..., None], warn: Callable[..., None]) -> None:
        self.info = info
        self.warn = warn
        self.warned_unconverged = False
        self.warned_violation = False

    def packing(self, summary: PhaseSummary, scene: Scene, friction_factor: float) -> None:
        """The core packing fraction of the deposited bed, in the log and the phase's notes
        (:func:`dem.packing.core_packing_fraction`); ``friction_factor``: the deposition's
        ``run.deposition_friction_factor``."""
        bodies = scene.bodies
        fraction, points = core_packing_fraction(bodies.position, bodies.radius, scene.box)
        note = f"core packing fraction {fraction:.4f} ({points} points, 2 diameters in)"
        if friction_factor != 1.0:
            note += f", deposited at {friction_factor:g} × friction"
        summary.notes.append(note)
        self.info("deposition: %s", note)

    def stages(self, case: Case, scene: Scene, plan: dict[str, bool], heat) -> None:
        """Which stages run, and why (``plan``: Simulation's stage plan, ``heat``: the heat
        model or None)."""
        start = case.particles.initial
        self.info(
            "case %s: %dD, %d particles, box %s m; stages: deposition %s, %s, heat %s",
            case.case.name, scene.dim, scene.bodies.count, scene.box.tolist(),
            "on (loose start)" if plan["deposit"] else f"off ({start} start)" if start != "loose"
            else "off (run.deposit = false)",
            f"mechanics on for run.duration = {case.run.duration} s" if plan["motion"]
            else "punching off (no punch)" if scene.punch is None
            else "punching off (run.duration = 0)" if not plan["punching"]
            else f"punching on ({case.punch.drive} drive)",
            "off (heat.enabled = false)" if heat is None else heat.describe(),
        )  # fmt: skip

    def punch_placed(self, face: float, clearance: float) -> None:
        self.info("punch placed: face at %.5g m, %.3g m above the bed", face, clearance)

    def unconverged(self, step: int, report: StepReport, parameters: NscdParameters) -> None:
        """Once a run: a step's solve stopped at its sweep cap."""
        if not self.warned_unconverged:
            self.warned_unconverged = True
            self.warn(
                "step %d: the contact solver stopped at its cap of %d sweeps (residual %.2e > %.1e); "
                "further non-converged steps are counted in the summary and steps.csv",
                step, parameters.max_iterations, report.residual, parameters.tolerance,
            )  # fmt: skip

    def violation(self, step: int, report: StepReport, sustained: float, limit: float) -> None:
        """Once a run: the law violation sustains ``sustained`` [m] of overlap, beyond half
        the ``limit`` [m]."""
        if not self.warned_violation:
            self.warned_violation = True
            self.warn(
                "step %d: the contact solver leaves the law violated by %.3g m/s, which sustains "
                "overlaps of %.3g m (ε·Δt/β), more than half of mechanics.max_overlap × R_min = "
                "%.3g m; lower mechanics.dt, tighten mechanics.tolerance or raise "
                "mechanics.overlap_correction",
                step, report.violation, sustained, limit,
            )  # fmt: skip

    def skin_raised(self, step: int, travel: float, old: float, new: float) -> None:
        self.info(
            "step %d: particles move %.3g m in a step, more than the candidate table covers; skin raised "
            "from %.3g m to %.3g m",
            step, travel, old, new,
        )  # fmt: skip

    def progress(
        self, name: str, scene: Scene, summary: PhaseSummary, report: StepReport,
        specific_energy: float, bar: Progress, dt: float,
    ) -> None:  # fmt: skip
        """The periodic line of a mechanical phase: its rate in steps/s is the progress
        ``bar``'s stepping rate (:meth:`dem.progress.Progress.stepping_rate`, in simulated
        s/s, over the step ``dt`` [s]), ``--`` until it is measured, so that the
        compilation of the first steps is not counted; the bar's estimated time to go."""
        rate = bar.stepping_rate()
        eta = bar.eta_text()
        punch = scene.punch
        punch_text = (
            ""
            if punch is None
            else f", punch face {punch.face_height:.5f} m, force {report.punch_force + 0.0:.3g} N"
        )
        self.info(
            "%s: t = %.3f s, step %d, %s steps/s, %.0f sweeps/step, %d loaded contacts, "
            "KE/m = %.2e J/kg%s; %s",
            name, scene.time, scene.step, "--" if rate is None else f"{rate / dt:.0f}",
            summary.sweeps_per_step,
            report.contacts, specific_energy, punch_text, eta,
        )  # fmt: skip

    def phase_done(self, summary: PhaseSummary) -> None:
        """The closing line of a mechanical phase."""
        self.info(
            "%s: %d steps (%.3f s simulated) in %.1f s, %.1f sweeps a step, %d steps not converged, %s",
            summary.name, summary.steps, summary.simulated_time, summary.wall_time,
            summary.sweeps_per_step, summary.unconverged,
            "at rest" if summary.at_rest else "NOT at rest",
        )  # fmt: skip

    def frozen_progress(
        self, summary: PhaseSummary, duration: float, steps: int, bar: Progress, time: float
    ) -> None:
        """The periodic line of the frozen heating (``time``: the run's [s]; ``bar``: its
        progress bar, for the estimated time to go)."""
        self.info(
            "heating (frozen): t = %.6g s, %.6g s of %.6g s, step %d of %d; %s",
            time, summary.simulated_time, duration, summary.steps, steps, bar.eta_text(),
        )  # fmt: skip

    def frozen_done(self, summary: PhaseSummary, dt: float) -> None:
        self.info(
            "heating (frozen): %d steps of %.3g s (%.6g s) in %.2f s",
            summary.steps, dt, summary.simulated_time, summary.wall_time,
        )  # fmt: skip

    def heating_mode(self, frozen: bool, freeze: bool, time: float) -> None:
        """Whether the heating runs on the frozen network, and why not."""
        if frozen:
            self.info(
                "mechanics frozen at t = %.4g s: the bed is at rest; heat alone from here", time
            )
        else:
            reason = "heat.freeze = false" if not freeze else "the bed is not at rest"
            self.info("mechanics not frozen (%s): heating fully coupled", reason)

    def ledger(self, heat) -> None:
        """The energy ledger at the end of the heating (``heat``: the heat model)."""
        ledger = heat.stepper.ledger
        self.info(
            "heat: ledger over %.6g s of heat transfer: stored %.4g J, punch %.4g J, air %.4g J, "
            "residual %.3g J",
            heat.stepper.time, ledger.stored, ledger.reservoirs.get("punch", 0.0),
            ledger.air, ledger.residual,
        )  # fmt: skip

    def resumed(self, path: object, scene: Scene, stage: str, where: str | None) -> None:
        self.info(
            "resumed from %s: t = %.6g s, step %d, stage %s%s",
            path, scene.time, scene.step, stage, "" if where is None else f" ({where})",
        )  # fmt: skip

    def versions_changed(self, changed: list[str]) -> None:
        """A resumed run with other package versions than it started with."""
        if changed:
            self.warn(
                "resumed with other versions than the run started with (%s): the result may "
                "differ from an uninterrupted run's beyond round-off",
                ", ".join(changed),
            )

    def complete(self, scene: Scene) -> None:
        self.info(
            "the run is complete (t = %.6g s, step %d): nothing to resume", scene.time, scene.step
        )

    def state(self) -> dict:
        return {
            "warned_unconverged": self.warned_unconverged,
            "warned_violation": self.warned_violation,
        }

    def restore(self, state: dict) -> None:
        self.warned_unconverged = bool(state["warned_unconverged"])
        self.warned_violation = bool(state["warned_violation"])
