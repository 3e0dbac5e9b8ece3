"""The heat's side of a run's steps: one heat step with its guards, and the heat outputs.

:class:`HeatSteps` is the part of a :class:`dem.run.Simulation` that advances the
temperatures over one step — after each mechanical step (over that step's network), or on
the frozen network — and writes a heat output when one is due: the ``heat.csv`` row on the
run's clock (docs/state-format.md, One clock), the row kept in memory with the heat model's
own clock beside it (:class:`dem.run.writers.HeatOutputs`), a state and VTU frame, and the
observers' ``on_heat_output``. A step that fails (a floating-point error in the solve, a
non-finite temperature) or a ledger that does not close raises :class:`RunError` with the
last good state written (``state/last_good.h5``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from dem.errors import RunError
from dem.heating import HeatModel
from dem.run import guards
from dem.run.writers import CsvWriter, FrameWriter, HeatOutputs
from dem.scene import Scene

__all__ = ["HeatSteps", "heat_content"]


class HeatSteps:
    """Heat steps and heat outputs of one run.

    Parameters
    ----------
    scene : the run's scene (its temperatures advanced in place)
    heat : the run's heat model
    outputs : the heat outputs kept in memory, and their clock
    heat_log : ``heat.csv``'s writer
    frames : the frames' writer (the last good state of a failed step)
    frame : writes a state and VTU frame of the scene now; called with
        ``heat_output=True`` at a heat output
    notify : tells the run's observers of an event: ``notify(event, *args)``
    """

    def __init__(
        self,
        scene: Scene,
        heat: HeatModel,
        outputs: HeatOutputs,
        heat_log: CsvWriter,
        frames: FrameWriter,
        frame: Callable[..., None],
        notify: Callable[..., None],
    ) -> None:
        self.scene = scene
        self.heat = heat
        self.outputs = outputs
        self.heat_log = heat_log
        self.frames = frames
        self.frame = frame
        self.notify = notify

    def step(
        self, dt: float, normal_force: np.ndarray | None, snapshot: np.ndarray | None = None
    ) -> None:
        """One heat step of ``dt`` [s] (over this step's network under ``normal_force`` [N],
        or the frozen one), then a heat output when one is due. ``snapshot``: the
        temperatures before the step [K], put back if it fails (default: copied here)."""
        temperature = self.scene.bodies.temperature
        before = temperature.copy() if snapshot is None else snapshot
        heat = self.heat
        try:
            self.heat.advance(dt, normal_force)
        except FloatingPointError as error:
            temperature[:] = before
            where = self.frames.write_last_good(self.scene)
            raise RunError(
                f"heat: {error} at t = {heat.stepper.time:.4g} s; the last good state is {where}"
            ) from None
        problem = guards.non_finite_temperature(temperature)
        if problem is not None:
            temperature[:] = before
            where = self.frames.write_last_good(self.scene)
            raise RunError(
                f"heat: {problem} after the step to t = {heat.stepper.time:.4g} s; the last "
                f"good state is {where}"
            )
        if self.outputs.due(heat.stepper.time):
            self.output()

    def start_outputs(self) -> None:
        """Start the heating's outputs: one now, then every ``heat.output_interval`` of the
        heat model's time; the run's time now is where the heating window starts."""
        self.outputs.start(self.heat.stepper.time, self.scene.time)
        self.heat_log.open(self.heat.columns())
        self.output()

    def output(self) -> None:
        """A heat output now (module docstring); RunError if the ledger does not close."""
        stepper = self.heat.stepper
        problem = guards.ledger_problem(
            stepper.ledger,
            content=heat_content(self.scene, stepper.initial),
            steps=stepper.steps * stepper.max_substeps,  # at most the sub-steps taken
        )
        if problem is not None:
            where = self.frames.write_last_good(self.scene)
            raise RunError(
                f"heat: {problem} at t = {self.heat.stepper.time:.4g} s; the state is {where}"
            )
        # heat.csv on the run's clock (docs/state-format.md, One clock); the heat model's
        # own clock, which the reservoir schedules follow, kept beside it in memory.
        row = self.heat.row()
        heat_time, row["time"] = row["time"], self.scene.time
        self.heat_log.write(row)
        entry = self.outputs.add(row, self.scene.bodies.temperature, heat_time)
        self.frame(heat_output=True)
        self.notify("on_heat_output", entry)


def heat_content(scene: Scene, initial: np.ndarray) -> float:
    """Σ C_i max(|T_i|, |T_i⁰|) [J]: the size of the numbers the ledger's stored term is a
    difference of (its round-off floor, :data:`dem.run.guards.LEDGER_ROUNDOFF`)."""
    bodies = scene.bodies
    magnitude = np.maximum(np.abs(bodies.temperature), np.abs(initial))
    return float(np.sum(bodies.heat_capacity * magnitude))
