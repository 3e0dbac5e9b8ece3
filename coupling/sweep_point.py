"""One point of a sweep: compute it and return its record (in a worker or in process).

The one job of this module is :func:`run_point`: parse the study from the text a task
carries, find the point, compute it by the study's kind (``run``, ``compare`` or
``function``) and return its record, an exception recorded as a failed point. It also
says what a ``run`` point's results hold (:func:`run_results`, :data:`RUN_UNITS`). Dask
workers import this module by name to unpickle :func:`run_point`.
"""

from __future__ import annotations

import os
import platform
import threading
import time
import traceback
from pathlib import Path

from coupling.sweep_study import Point, Study, parse_study, point_case, resolve_function

__all__ = ["RUN_UNITS", "quiet", "run_point", "run_results"]

#: Points in one worker process run one at a time (module docstring).
_POINT_LOCK = threading.Lock()


def run_point(spec: dict) -> dict:
    """Compute one point (in a worker or in this process) and return its record.

    ``spec``: ``study`` (the study file's text), ``source`` (its path), ``id`` and
    ``run_dir`` (the point's run folder). An exception is caught and recorded (status
    "failed", its message and traceback); KeyboardInterrupt and SystemExit are not.
    """
    started = time.perf_counter()
    record = {
        "id": spec["id"],
        "host": platform.node(),
        "pid": os.getpid(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    with _POINT_LOCK:
        try:
            study = parse_study(spec["study"], spec["source"], check_cases=False)
            point = next(p for p in study.points if p.id == spec["id"])
            record["results"] = _compute(study, point, Path(spec["run_dir"]))
            record["status"] = "done"
        except Exception as error:  # recorded: one failed point does not stop the sweep
            record["status"] = "failed"
            record["error"] = f"{type(error).__name__}: {error}"
            record["traceback"] = traceback.format_exc()
    record["elapsed"] = time.perf_counter() - started
    return record


def _compute(study: Study, point: Point, out: Path) -> dict:
    case = point_case(study, point)
    if study.kind == "function":
        function = resolve_function(study.function, study.source.parent)
        arguments = {k: v for k, v in point.settings.items() if "." not in k}
        return function(arguments, case, out)
    from dem.rundir import RunDirectory

    run_dir = quiet(RunDirectory(out, case, force=True))
    try:
        if study.kind == "compare":
            from coupling.compare import compare

            return compare(case, run_dir).metrics  # its [compare] settings from the case
        from dem.build import build_scene
        from dem.simulation import Simulation

        simulation = Simulation(case, build_scene(case), run_dir)
        simulation.run()
        return run_results(case, simulation)
    finally:
        run_dir.close()


def quiet(run_dir):
    """The run directory with its log to ``run.log`` only: the sweep's terminal shows the
    sweep's progress, not every point's."""
    import logging

    for handler in list(run_dir.logger.handlers):
        # Every handler but the file's: a StreamHandler, or dem.progress's console handler.
        if not isinstance(handler, logging.FileHandler):
            run_dir.logger.removeHandler(handler)
    run_dir.logger.propagate = False  # nor through a console handler of the "demfem" logger
    return run_dir


#: Units of :func:`run_results` (dotted path or pattern -> unit; "count", "1" a ratio).
RUN_UNITS = {
    "particles": "count",
    "phases.*": "count",
    "phases.*.simulated_time": "s",
    "phases.*.wall_time": "s",
    "phases.*.at_rest": "",
    "phases.*.punch_force": "N",
    "heat.*": "J",
    "heat.time": "s",
    "heat.*_heat_flow": "W",
    "heat.T_*": "K",
    "theta.*": "1",
    "series.time": "s",
    "series.punch_heat_flow": "W",
}


def run_results(case, simulation) -> dict:
    """What a ``run`` point reports, for its metric paths.

    ``phases.NAME.{steps, simulated_time, wall_time, sweeps, unconverged, at_rest,
    contacts, punch_force}`` per phase (``deposition``, ``punching``, ``heating (frozen)``);
    ``heat.*`` the last heat output (``time`` [s], ``stored``, ``reservoir_punch``, ``air``
    … [J], ``punch_heat_flow`` [W], ``T_<probe>`` [K]); ``theta.<probe>`` θ = (T − T₀) /
    (T_punch − T₀) at the probes at the end; ``series.time`` and ``series.punch_heat_flow``
    over the heat outputs; ``particles`` the count; ``units`` the unit of each (dotted
    paths, ``*`` any key; the most specific pattern applies: :func:`metric_unit`).
    """
    results: dict = {
        "particles": int(simulation.scene.bodies.count),
        "phases": {},
        "units": dict(RUN_UNITS),
    }
    for phase in simulation.phases:
        results["phases"][phase.name] = {
            key: getattr(phase, key)
            for key in (
                "steps",
                "simulated_time",
                "wall_time",
                "sweeps",
                "unconverged",
                "at_rest",
                "contacts",
                "punch_force",
            )
        }
    outputs = simulation.heat_outputs
    if outputs:
        last = {k: float(v) for k, v in outputs[-1].items() if k != "temperature"}
        results["heat"] = last
        results["series"] = {
            "time": [float(row["time"]) for row in outputs],
            "punch_heat_flow": [float(row["punch_heat_flow"]) for row in outputs],
        }
        if case.punch is not None:
            t0, span = (
                case.particles.temperature,
                case.punch.temperature - case.particles.temperature,
            )
            results["theta"] = {
                key[2:]: (value - t0) / span for key, value in last.items() if key.startswith("T_")
            }
    return results
