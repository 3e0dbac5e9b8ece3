"""The run's writers: the step CSV, the heat CSV, and the frames (state files and VTU).

Each writer writes into the run directory, or does nothing without one (a run in a test or
a notebook), and has the same four verbs:

* ``write`` — one row, or one frame;
* ``state()`` / ``restore(state)`` — what a checkpoint keeps of it (bytes written, frames
  listed), and taking it up again on resuming, which cuts the output back to the checkpoint;
* ``truncate_to`` — that cut: rows or frames written after a checkpoint go;
* ``seal()`` — leave the output consistent (closed CSV, PVDs listing exactly the VTU files
  present), at the end of a run and on an interruption.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from dem.errors import InputError
from dem.io.log import DEFAULT_COLUMNS, StepLog
from dem.io.state import write_state
from dem.io.vtk import VtkSeriesWriter, write_pvd
from dem.nscd import StepReport
from dem.run.guards import kinetic_energy
from dem.rundir import RunDirectory
from dem.scene import Scene
from dem.theta import theta

__all__ = ["LOG_COLUMNS", "CsvWriter", "FrameWriter", "HeatOutputs", "StepWriter", "open_writers"]

#: The per-step log's columns: the mechanics' own, then the phase and the smallest gap.
LOG_COLUMNS = (*DEFAULT_COLUMNS, "phase", "min_gap", "violation", "widened_skin")


class CsvWriter:
    """A CSV log (:class:`dem.io.log.StepLog`) that a checkpoint can cut back.

    Parameters
    ----------
    path : the file, or None to write nothing
    """

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self._log: StepLog | None = None

    @property
    def is_open(self) -> bool:
        return self._log is not None and not self._log.closed

    def open(self, columns: tuple[str, ...], append: bool = False) -> None:
        """Start the file with its header (or, ``append``, continue it)."""
        if self.path is not None:
            self._log = StepLog(self.path, columns, append=append)

    def write(self, row: Mapping[str, object]) -> None:
        if self._log is not None:
            self._log.write(row)

    def state(self) -> dict:
        """``bytes``: the file's size with every row flushed (None: not open)."""
        if self._log is None:
            return {"bytes": None}
        self._log.flush()
        return {"bytes": self._log.path.stat().st_size}

    def restore(self, state: dict, columns: tuple[str, ...]) -> None:
        """Cut the file back to ``state`` (when it was open then) and continue it."""
        if self.path is None:
            return
        if state["bytes"] is not None:
            self.truncate_to(state["bytes"])
        self.open(columns, append=True)

    def truncate_to(self, size: int) -> None:
        """Cut the file back to ``size`` bytes (rows written after a checkpoint go)."""
        path = self.path
        if path is None or not path.is_file():
            return
        if path.stat().st_size < size:
            raise InputError(
                str(path), path.stat().st_size, f"is shorter than at the checkpoint ({size} bytes)"
            )
        os.truncate(path, size)

    def seal(self) -> None:
        """Flush and close the file."""
        if self._log is not None:
            self._log.close()


class StepWriter(CsvWriter):
    """``steps.csv``: one row of :data:`LOG_COLUMNS` per NSCD step."""

    def write_step(self, scene: Scene, report: StepReport, phase: str, rebuilds: int) -> None:
        """The row of the step just taken (``rebuilds``: the detector's count so far)."""
        if self._log is None:
            return
        punch = scene.punch
        self._log.write(
            {
                "step": scene.step,
                "time": scene.time,
                "kinetic_energy": kinetic_energy(scene),
                "candidates": report.candidates,
                "solved_candidates": report.solved,
                "loaded_contacts": report.contacts,
                "iterations": report.iterations,
                "residual": report.residual,
                "converged": report.converged,
                "punch_force": report.punch_force if punch is not None else None,
                "punch_position": punch.face_height if punch is not None else None,
                "rebuilds": rebuilds,
                "phase": phase,
                "min_gap": report.min_gap if math.isfinite(report.min_gap) else None,
                "violation": report.violation,
                "widened_skin": report.widened_skin,
            }
        )


class FrameWriter:
    """State files (``state/state_NNNNNN.h5`` by step while the mechanics runs,
    ``state/heat_NNNN.h5`` by heat output) and, with ``output.vtu``, a VTU frame of the
    particles and the contacts beside each (``vtk/*.pvd``).

    Parameters
    ----------
    run_dir : the run directory, or None to write nothing
    vtu : whether VTU frames are written
    dt : the mechanical step [s] (contact forces are impulse / dt)
    state_every : heat outputs between two heat-output frames (``output.state_every``): the
        frame of output k is written when k is a multiple of it (0: none); the heat.csv row
        of every output is written whatever this is
    theta_scale : (T_0, T_hot) [K] of a heated run (:func:`dem.theta.theta_scale`): its
        particle VTUs then carry the point field ``theta`` = (T − T_0)/(T_hot − T_0) [1];
        None writes none
    """

    def __init__(
        self,
        run_dir: RunDirectory | None,
        vtu: bool,
        dt: float,
        state_every: int = 1,
        theta_scale: tuple[float, float] | None = None,
    ) -> None:
        self.run_dir = run_dir
        self.dt = dt
        self.state_every = state_every
        self.theta_scale = theta_scale
        self.vtk = VtkSeriesWriter(run_dir.vtk_dir) if run_dir is not None and vtu else None
        #: Heat-output state files written so far.
        self.heat_frames = 0

    def write(
        self,
        scene: Scene,
        contact_data: Callable[[], Mapping[str, np.ndarray] | None] | None = None,
        heat_output: bool = False,
        heating_start: float | None = None,
    ) -> None:
        """A state file of ``scene`` and, unless one was written at this time already, a VTU
        frame (``contact_data()``: per-candidate arrays to draw, asked only then).
        ``heating_start``: the run's time the heating window started at [s], once it has,
        written as the state file's ``/extra/heating_start`` (docs/state-format.md)."""
        if self.run_dir is None:
            return
        if heat_output:
            index = self.heat_frames
            self.heat_frames += 1
            if self.state_every == 0 or index % self.state_every:
                return  # an hour of heating need not write a full state at every output
            path = self.run_dir.path / "state" / f"heat_{index:04d}.h5"
        else:
            path = self.run_dir.state_path(scene.step)
        extra = None if heating_start is None else {"heating_start": float(heating_start)}
        write_state(path, scene, extra)
        vtk = self.vtk
        if vtk is not None and (not vtk.frames or vtk.frames[-1] != scene.time):
            data = contact_data() if contact_data is not None else None
            points = None
            if self.theta_scale is not None:
                points = {"theta": theta(scene.bodies.temperature, *self.theta_scale)}
            vtk.write(scene, self.dt, point_data=points, contact_data=data)

    def write_last_good(self, scene: Scene) -> str:
        """Write ``scene`` as ``state/last_good.h5`` (the state before a failed step);
        returns where it went, for the message."""
        if self.run_dir is None:
            return "not written (no run directory)"
        path = self.run_dir.path / "state" / "last_good.h5"
        write_state(path, scene)
        return f"written to {path}"

    def state(self) -> dict:
        """``heat_frames`` written and the VTU frames' times (None without VTU)."""
        return {
            "heat_frames": self.heat_frames,
            "vtk_frames": None if self.vtk is None else list(self.vtk.frames),
        }

    def restore(self, state: dict, step: int) -> None:
        """Take up the series of ``state`` at ``step``: later frames go (:meth:`truncate_to`)."""
        self.heat_frames = int(state["heat_frames"])
        if self.vtk is not None:
            self.vtk.frames = list(state["vtk_frames"] or [])
        self.truncate_to(step, self.heat_frames)

    def truncate_to(self, step: int, heat_frames: int) -> None:
        """Remove the state files after ``step`` and from heat output ``heat_frames`` on, and
        the VTU files the series does not list."""
        self.seal()
        if self.run_dir is None:
            return
        state_dir = self.run_dir.path / "state"
        for path in state_dir.glob("state_*.h5"):
            match = re.fullmatch(r"state_(\d+)\.h5", path.name)
            if match and int(match.group(1)) > step:
                path.unlink()
        for path in state_dir.glob("heat_*.h5"):
            match = re.fullmatch(r"heat_(\d+)\.h5", path.name)
            if match and int(match.group(1)) >= heat_frames:
                path.unlink()

    def seal(self) -> None:
        """Make the VTK series consistent: the PVDs list the frames written, and no VTU file
        of a frame they do not list is left (one cut short by an interruption)."""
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


def open_writers(
    run_dir: RunDirectory | None,
    vtu: bool,
    dt: float,
    fresh: bool = True,
    state_every: int = 1,
    theta_scale: tuple[float, float] | None = None,
) -> tuple[StepWriter, CsvWriter, FrameWriter]:
    """The writers of a run in ``run_dir`` (None: writing nothing): steps.csv — started with
    its header when ``fresh``, else left to a checkpoint's restore —, heat.csv (opened when
    the heating starts) and the frames (``vtu``: with VTU; ``dt``: the mechanical step [s];
    ``state_every``, ``theta_scale``: see :class:`FrameWriter`)."""
    path = run_dir.path if run_dir is not None else None
    steps = StepWriter(path / "steps.csv" if path is not None else None)
    if fresh:
        steps.open(LOG_COLUMNS)
    heat = CsvWriter(path / "heat.csv" if path is not None else None)
    return steps, heat, FrameWriter(run_dir, vtu, dt, state_every, theta_scale)


class HeatOutputs:
    """The heating's outputs kept in memory, and their clock.

    Two clocks meet here. The run's clock (``scene.time``) is the one every file of a run
    is written on (heat.csv's ``time``, steps.csv, the state files, the PVDs,
    docs/state-format.md "One clock"). The heat model's own clock
    (``HeatModel.stepper.time``) starts at 0 with the first heated step and is what the
    reservoir schedules (``punch.temperature_ramp``) are functions of; it decides when an
    output is due and is kept beside each row as ``heat_time``, so that a continuum
    marching the same schedules can follow it (:func:`coupling.pipeline.march`).

    Parameters
    ----------
    interval : heat time between two outputs [s] (``heat.output_interval``)

    Attributes
    ----------
    started : whether the outputs have started (with the heating)
    next : heat time of the next output [s]
    heating_start : the run's time at the first output, where the heating window starts
        [s] (None before it)
    rows : one entry per output: the heat.csv row (``time`` on the run's clock [s]), the
        heat model's clock ``heat_time`` [s] and ``"temperature"`` (N,) [K]
    """

    def __init__(self, interval: float) -> None:
        self.interval = interval
        self.started = False
        self.next = 0.0
        self.heating_start: float | None = None
        self.rows: list[dict] = []

    def start(self, time: float, run_time: float | None = None) -> None:
        """The first output is due at heat time ``time`` [s], the run's time ``run_time``
        [s] (the start of the heating window; default ``time``)."""
        self.started = True
        self.next = time
        self.heating_start = float(time if run_time is None else run_time)

    def due(self, time: float) -> bool:
        """Whether an output is due at heat time ``time`` [s]."""
        return self.started and time >= self.next - 1e-9

    def add(
        self, row: Mapping[str, float], temperature: np.ndarray, heat_time: float | None = None
    ) -> dict:
        """Keep the output ``row`` with the heat clock's ``heat_time`` [s] (default the
        row's ``time``) and a copy of ``temperature`` [K]; returns the entry."""
        self.next += self.interval
        heat_time = row["time"] if heat_time is None else heat_time
        entry = {**row, "heat_time": heat_time, "temperature": temperature.copy()}
        self.rows.append(entry)
        return entry

    def state(self) -> dict:
        return {
            "started": self.started,
            "next": self.next,
            "heating_start": self.heating_start,
            "rows": [{k: v for k, v in row.items() if k != "temperature"} for row in self.rows],
            "temperature": np.stack([row["temperature"] for row in self.rows])
            if self.rows
            else None,
        }

    def restore(self, state: dict) -> None:
        self.started = bool(state["started"])
        self.next = float(state["next"])
        self.heating_start = state.get("heating_start")  # None: a checkpoint before it
        temperature = state["temperature"]
        self.rows = [
            {**row, "temperature": np.array(temperature[k])} for k, row in enumerate(state["rows"])
        ]
