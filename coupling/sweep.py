"""Parameter sweeps over cases, on Dask (``demfem sweep STUDY.toml``).

A *study file* (TOML, examples in ``cases/studies/``, reference in docs/studies.md)::

    [study]
    name = "conductance_law"            # the default output folder: runs/sweeps/<name>
    description = "..."
    case = "punch_2d"                   # a bundled case name, or a path from the study file
    smoke = true                        # start from the case's smoke overrides (case.smoke)
    kind = "run"                        # "run", "compare" or "function"
    function = "coupling.studies.biot:point"   # kind = "function": module:name or file.py:name
    combine = "product"                 # [parameters]: cartesian "product" or "zip"
    metrics = ["theta.axis_1d", "heat.punch_heat_flow"]   # dotted paths into the results

    [fixed]                             # the same for every point
    "output.vtu" = false

    [parameters]                        # what varies: lists, or grids
    "heat.conductance" = ["hertz", "constant"]
    "compare.mesh_size" = { start = 2e-3, stop = 8e-3, num = 3, spacing = "log" }
    "case.seed" = [1, 2, 3]

    [zip]                               # optional: keys that vary together, one more
    "particles.count" = [250, 500]      # factor of the product
    "box.size" = [[0.06, 0.15], [0.085, 0.15]]

A point's *settings* are the fixed entries and one value of each varied key. For the case
kinds every setting is a ``--set`` override of the case (validated before anything runs:
a bad key is an :class:`~dem.errors.InputError` naming it); a ``function`` gets the settings
whose keys have no dot as its arguments, and the case (if the study names one) with the
dotted ones applied. Kinds: ``run`` runs the case (:func:`run_results` says what its
results hold), ``compare`` calls :func:`coupling.compare.compare` and takes its
``metrics``, ``function`` calls ``fn(settings, case, out) -> dict``.

**Identity.** A point is named by a stable hash of what defines it (:func:`point_id`:
kind, case, function and the settings, as canonical JSON). **Output** (``--out DIR``)::

    DIR/study.toml        the study file as given
    DIR/points/ID.json    one per finished point (status, settings, metrics, results,
                          error and traceback of a failed point, elapsed time, host)
    DIR/results.csv       one row per point in the study's order, rewritten as points end
                          (columns and units: :func:`write_table`)
    DIR/runs/ID/          the run directory of a run or compare point

A point's JSON is written the moment it ends (atomically: a write interrupted leaves no
half file), so a rerun of the same study skips every point that is done and computes the
rest (failed ones included: they are retried). A point that raises is recorded as failed
with its error and the others go on.

**Execution.** One worker (``--workers 1``) runs in this process. Otherwise a
``dask.distributed.LocalCluster`` of one worker process per core (or ``--workers N``), one
thread each, with ``NUMBA_NUM_THREADS=1`` so the workers' numba kernels do not
oversubscribe the cores; or, with ``--scheduler ADDRESS``, an existing Dask cluster, with
nothing else changed (its workers need the workbench installed and must see the case and
study paths). Worker processes are started by *spawn*, which is Dask's default: numba's
OpenMP threading layer (the one this machine has) is not fork-safe, and a forked worker
that inherited a started OpenMP pool could hang. Points in a worker with several threads
run one at a time (:data:`_POINT_LOCK`): the numba kernels are not made to run
concurrently in one process.
"""

from __future__ import annotations

import argparse
import csv
import fnmatch
import hashlib
import importlib
import importlib.util
import io
import itertools
import json
import math
import os
import platform
import re
import sys
import threading
import time
import tomllib
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from cases.errors import EXIT_INPUT_ERROR, EXIT_RUN_FAILED, InputError

__all__ = [
    "KINDS",
    "RUN_UNITS",
    "Point",
    "Study",
    "SweepSummary",
    "extract",
    "load_study",
    "parse_study",
    "point_id",
    "quiet",
    "read_table",
    "register",
    "run_point",
    "run_results",
    "metric_unit",
    "run_sweep",
    "table_units",
    "write_table",
]

#: What a point runs.
KINDS = ("run", "compare", "function")
_STUDY_KEYS = {"name", "description", "case", "smoke", "kind", "function", "combine", "metrics"}
_SECTIONS = {"study", "fixed", "parameters", "zip"}
_GRID_KEYS = {"start", "stop", "num", "spacing"}
#: Columns of results.csv besides the varied keys and the metrics (write_table).
_COLUMNS = ("id", "status", "elapsed", "failure")
#: Points in one worker process run one at a time (module docstring).
_POINT_LOCK = threading.Lock()


@dataclass(frozen=True)
class Point:
    """One point of a study: ``index`` in the study's order, ``varied`` the values of the
    varied keys, ``settings`` those and the fixed ones (key → TOML value)."""

    id: str
    index: int
    varied: dict
    settings: dict

    def overrides(self) -> list[str]:
        """The settings as ``key=value`` overrides (the value as TOML)."""
        return [f"{key}={_toml_value(value)}" for key, value in self.settings.items()]

    def label(self) -> str:
        return ", ".join(f"{key}={_short(value)}" for key, value in self.varied.items())


@dataclass(frozen=True)
class Study:
    """A validated study file (module docstring)."""

    name: str
    description: str
    source: Path
    kind: str
    case: Path | None
    smoke: bool
    function: str | None
    metrics: tuple[str, ...]
    varied_keys: tuple[str, ...]
    points: tuple[Point, ...]
    text: str


@dataclass
class SweepSummary:
    """What a sweep did: counts of points, the output folder, the wall time [s]."""

    out: Path
    total: int
    skipped: int = 0
    done: int = 0
    failed: int = 0
    not_run: int = 0
    wall_time: float = 0.0
    records: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------- study files
def load_study(path: str | Path, *, check_cases: bool = True) -> Study:
    """Read and validate a study file; every point's case is loaded once to check it
    (``check_cases``).

    Raises
    ------
    InputError
        unreadable file, bad TOML, unknown section or key, a missing or ill-typed entry,
        a grid or zip of the wrong shape, or a case override the case refuses (the
        :class:`~dem.errors.InputError` of :func:`cases.load_case`, naming the case key).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(str(path), "", f"cannot read the study file ({error})") from None
    return parse_study(text, path, check_cases=check_cases)


def parse_study(text: str, path: str | Path, *, check_cases: bool = True) -> Study:
    """Validate a study given as TOML text; ``path`` is where it came from (relative case
    and function paths start from its folder). See :func:`load_study`."""
    path = Path(path)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise InputError(str(path), "", f"not valid TOML ({error})") from None
    for section in raw:
        if section not in _SECTIONS:
            raise InputError(
                section, raw[section], f"unknown section; expected {sorted(_SECTIONS)}"
            )
    study = raw.get("study")
    if not isinstance(study, dict):
        raise InputError("study", study, "a [study] table is required")
    for key in study:
        if key not in _STUDY_KEYS:
            raise InputError(
                f"study.{key}", study[key], f"unknown key; expected {sorted(_STUDY_KEYS)}"
            )
    name = _string(study, "name", required=True)
    if not name or "/" in name or name.startswith("."):
        raise InputError("study.name", name, "must be a plain folder name")
    kind = _string(study, "kind", required=True)
    if kind not in KINDS:
        raise InputError("study.kind", kind, f"must be one of {list(KINDS)}")
    function = _string(study, "function")
    if kind == "function" and not function:
        raise InputError(
            "study.function", function, "kind = 'function' needs module:name or file.py:name"
        )
    if function and ":" not in function:
        raise InputError("study.function", function, "expected module:name or file.py:name")
    if kind != "function" and function:
        raise InputError("study.function", function, f"only for kind = 'function', not {kind!r}")
    case_name = _string(study, "case")
    if kind != "function" and not case_name:
        raise InputError("study.case", case_name, f"kind = {kind!r} needs a case")
    case = _case_file(case_name, path) if case_name else None
    smoke = study.get("smoke", False)
    if not isinstance(smoke, bool):
        raise InputError("study.smoke", smoke, "must be true or false")
    combine = _string(study, "combine") or "product"
    if combine not in ("product", "zip"):
        raise InputError("study.combine", combine, "must be 'product' or 'zip'")
    metrics = study.get("metrics")
    if not (
        isinstance(metrics, list) and metrics and all(isinstance(m, str) and m for m in metrics)
    ):
        raise InputError("study.metrics", metrics, "a non-empty list of dotted paths")
    _check_columns(metrics, [*_table(raw, "parameters"), *_table(raw, "zip")])
    fixed = _table(raw, "fixed")
    parameters = {
        key: _values(f"parameters.{key}", value) for key, value in _table(raw, "parameters").items()
    }
    zipped = {key: _values(f"zip.{key}", value) for key, value in _table(raw, "zip").items()}
    seen: dict[str, str] = {}
    for section, table in (("fixed", fixed), ("parameters", parameters), ("zip", zipped)):
        for key in table:
            if key in seen:
                raise InputError(f"{section}.{key}", table[key], f"also set in [{seen[key]}]")
            seen[key] = section
    factors = _factors(parameters, combine) + _factors(zipped, "zip")
    varied_keys = tuple([*parameters, *zipped])
    points = []
    for index, combination in enumerate(itertools.product(*factors)):
        varied = {key: value for factor in combination for key, value in factor.items()}
        settings = {**fixed, **varied}
        identity = {
            "kind": kind,
            "case": case_name,
            "smoke": smoke,
            "function": function,
            "settings": settings,
        }
        points.append(Point(point_id(identity), index, varied, settings))
    if len({p.id for p in points}) != len(points):
        raise InputError("parameters", varied_keys, "two points have the same settings")
    result = Study(
        name,
        _string(study, "description") or "",
        path.resolve(),
        kind,
        case,
        smoke,
        function,
        tuple(metrics),
        varied_keys,
        tuple(points),
        text,
    )
    for point in points if check_cases else ():  # every override checked before anything runs
        point_case(result, point)
    if kind == "function":
        _resolve_function(function, result.source.parent)
    return result


def _check_columns(metrics: list[str], varied: list[str]) -> None:
    """Every column of results.csv has its own name (the table's readers key by name)."""
    taken = {name: "a column of results.csv" for name in _COLUMNS}
    taken.update({key: "a varied key" for key in varied})
    seen: set[str] = set()
    for metric in metrics:
        if metric in seen:
            raise InputError("study.metrics", metric, "is listed twice")
        if metric in taken:
            raise InputError(
                "study.metrics", metric, f"is also {taken[metric]}: a column needs its own name"
            )
        seen.add(metric)


def point_id(identity: dict) -> str:
    """Stable name of a point: the first 12 hex digits of the SHA-256 of its canonical JSON
    (sorted keys, no spaces), the same on every machine and Python version."""
    canonical = json.dumps(identity, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()[:12]


def point_case(study: Study, point: Point):
    """The point's case (the study's case with the smoke and the dotted settings applied),
    or None for a function study without a case."""
    if study.case is None:
        return None
    from cases import load_case

    overrides = [o for o in point.overrides() if "." in o.partition("=")[0]]
    if study.smoke:
        overrides = [*load_case(study.case).case.smoke, *overrides]
    return load_case(study.case, overrides)


def _string(table: dict, key: str, required: bool = False) -> str | None:
    value = table.get(key)
    if value is None and not required:
        return None
    if not isinstance(value, str):
        raise InputError(f"study.{key}", value, "must be a string")
    return value


def _table(raw: dict, section: str) -> dict:
    value = raw.get(section, {})
    if not isinstance(value, dict):
        raise InputError(section, value, "must be a table")
    return value


def _case_file(name: str, study_path: Path) -> Path:
    from cases import case_path

    relative = study_path.parent / name
    path = relative if relative.exists() else case_path(name)
    if not path.exists():
        raise InputError("study.case", name, "no such case file or bundled case (demfem list)")
    return path.resolve()


def _values(where: str, value) -> list:
    """A list as given, or a grid {start, stop, num, spacing = "linear" | "log"}."""
    if isinstance(value, list):
        if not value:
            raise InputError(where, value, "an empty list of values")
        return value
    if isinstance(value, dict):
        unknown = set(value) - _GRID_KEYS
        if unknown:
            raise InputError(
                where, value, f"unknown grid keys {sorted(unknown)}; expected {sorted(_GRID_KEYS)}"
            )
        start, stop, num = value.get("start"), value.get("stop"), value.get("num")
        spacing = value.get("spacing", "linear")
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in (start, stop)):
            raise InputError(where, value, "a grid needs numbers start and stop")
        if not (isinstance(num, int) and not isinstance(num, bool) and num >= 1):
            raise InputError(where, value, "a grid needs an integer num >= 1")
        if spacing not in ("linear", "log"):
            raise InputError(where, spacing, "spacing must be 'linear' or 'log'")
        if spacing == "log" and not (start > 0 and stop > 0):
            raise InputError(where, value, "a log grid needs start and stop > 0")
        if num == 1:
            return [float(start)]
        if spacing == "linear":
            grid = [start + (stop - start) * k / (num - 1) for k in range(num)]
        else:
            ratio = math.log(stop / start)
            grid = [start * math.exp(ratio * k / (num - 1)) for k in range(num)]
        # 12 significant digits: 1.0, not 1.0000000000000002, in the table and the ids.
        return [float(f"{value:.12g}") for value in grid]
    raise InputError(where, value, "must be a list of values or a grid {start, stop, num}")


def _factors(table: dict[str, list], combine: str) -> list[list[dict]]:
    """The axes of the product: one per key, or one for all keys zipped."""
    if not table:
        return []
    if combine == "product":
        return [[{key: value} for value in values] for key, values in table.items()]
    lengths = {key: len(values) for key, values in table.items()}
    if len(set(lengths.values())) != 1:
        raise InputError("zip", lengths, "zipped lists must have the same length")
    keys = list(table)
    return [[dict(zip(keys, row, strict=True)) for row in zip(*table.values(), strict=True)]]


def _toml_value(value) -> str:
    import tomli_w

    return tomli_w.dumps({"v": value}).partition("=")[2].strip()


def _short(value) -> str:
    text = json.dumps(value) if not isinstance(value, str) else value
    return text if len(text) <= 24 else text[:21] + "..."


# ---------------------------------------------------------------------------- one point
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
        function = _resolve_function(study.function, study.source.parent)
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


def extract(results: dict, path: str):
    """The value at a dotted path (``a.b.0``: list indices allowed, negative too); None
    where the path does not lead anywhere."""
    value = results
    for part in path.split("."):
        if isinstance(value, dict) and part in value:
            value = value[part]
        elif isinstance(value, list) and _is_index(part) and -len(value) <= int(part) < len(value):
            value = value[int(part)]
        else:
            return None
    return value


def _is_index(text: str) -> bool:
    return text.lstrip("-").isdigit()


def _resolve_function(spec: str, base: Path):
    """``module:name`` or ``file.py:name`` (a path from the study file's folder)."""
    target, _, name = spec.rpartition(":")
    if target.endswith(".py"):
        file = (base / target).resolve()
        if not file.exists():
            raise InputError("study.function", spec, f"no file {file}")
        module_name = f"_demfem_study_{hashlib.sha256(str(file).encode()).hexdigest()[:8]}"
        module = sys.modules.get(module_name)
        if module is None:
            loader = importlib.util.spec_from_file_location(module_name, file)
            module = importlib.util.module_from_spec(loader)
            loader.loader.exec_module(module)
            sys.modules[module_name] = module
    else:
        try:
            module = importlib.import_module(target)
        except ImportError as error:
            raise InputError("study.function", spec, f"cannot import {target} ({error})") from None
    function = getattr(module, name, None)
    if not callable(function):
        raise InputError("study.function", spec, f"{target} has no function {name}")
    return function


# ---------------------------------------------------------------------------- the sweep
def run_sweep(
    study: Study | str | Path,
    out: str | Path | None = None,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    max_points: int | None = None,
    echo=print,
) -> SweepSummary:
    """Run the points of a study that are not done yet (module docstring).

    Parameters
    ----------
    study : the study, or its file
    out : output folder (default ``runs/sweeps/<study name>``)
    workers : worker processes of the local cluster (default: one per core); 1 runs the
        points in this process. Ignored with ``scheduler``.
    scheduler : address of an existing Dask scheduler (``tcp://host:8786``)
    max_points : compute at most this many points in this call (the rest stay to do)
    echo : where progress lines go
    """
    study = study if isinstance(study, Study) else load_study(study)
    out = Path(out) if out is not None else Path("runs") / "sweeps" / study.name
    (out / "points").mkdir(parents=True, exist_ok=True)
    (out / "study.toml").write_text(study.text, encoding="utf-8")
    started = time.perf_counter()
    records = _read_records(out, study)
    summary = SweepSummary(out, len(study.points), records=records)
    todo = [p for p in study.points if records.get(p.id, {}).get("status") != "done"]
    summary.skipped = len(study.points) - len(todo)
    if max_points is not None:
        summary.not_run = max(0, len(todo) - max_points)
        todo = todo[:max_points]
    else:
        summary.not_run = 0
    write_table(study, records, out / "results.csv")
    echo(
        f"sweep {study.name}: {len(study.points)} points, {summary.skipped} already done, "
        f"{len(todo)} to compute; output in {out}"
    )
    progress = _Progress(study, summary, len(todo), echo)

    def finished(record: dict) -> None:
        records[record["id"]] = _complete(study, record)
        _write_json(out / "points" / f"{record['id']}.json", records[record["id"]])
        write_table(study, records, out / "results.csv")
        progress.finished(records[record["id"]])

    specs = [
        {
            "study": study.text,
            "source": str(study.source),
            "id": p.id,
            "run_dir": str((out / "runs" / p.id).resolve()),
        }
        for p in todo
    ]
    if not specs:
        pass
    elif scheduler is None and (workers or os.cpu_count() or 1) == 1:
        progress.workers = 1
        for spec in specs:
            progress.running = 1
            finished(run_point(spec))
    else:
        _run_on_dask(specs, scheduler, workers, progress, finished)
    summary.wall_time = time.perf_counter() - started
    echo(
        f"sweep {study.name}: {summary.done} done, {summary.failed} failed, "
        f"{summary.skipped} skipped (done before), {summary.not_run} left to do, "
        f"in {_duration(summary.wall_time)}; table {out / 'results.csv'}"
    )
    return summary


def _run_on_dask(specs, scheduler, workers, progress, finished) -> None:
    import dask
    from dask.distributed import Client, LocalCluster, as_completed

    # By reference to the installed module, even when this file runs as __main__
    # (python -m coupling.sweep): workers import it rather than unpickle a copy.
    from coupling.sweep import run_point as task

    cluster = None
    if scheduler is None:
        count = workers or os.cpu_count() or 1
        # spawn, not fork: numba's OpenMP layer is not fork-safe (module docstring).
        with dask.config.set({"distributed.worker.multiprocessing-method": "spawn"}):
            cluster = LocalCluster(
                n_workers=count,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                env={"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"},
            )
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        info = client.scheduler_info()
        progress.workers = max(1, sum(w.get("nthreads", 1) for w in info["workers"].values()))
        futures = {
            client.submit(task, spec, key=f"demfem-point-{spec['id']}", pure=False): spec
            for spec in specs
        }
        progress.running = min(progress.workers, len(futures))
        for future in as_completed(futures):
            spec = futures[future]
            try:
                record = future.result()
            except Exception as error:  # the worker died (KilledWorker) or lost the task
                record = {
                    "id": spec["id"],
                    "status": "failed",
                    "elapsed": None,
                    "error": f"{type(error).__name__}: {error}",
                }
            progress.running = min(progress.workers, progress.pending - 1)
            finished(record)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _complete(study: Study, record: dict) -> dict:
    """The record with the point's settings and its metrics extracted from the results."""
    point = next(p for p in study.points if p.id == record["id"])
    record = {
        "id": point.id,
        "index": point.index,
        "varied": point.varied,
        "settings": point.settings,
        **record,
    }
    results = record.get("results") or {}
    record["metrics"] = {path: extract(results, path) for path in study.metrics}
    missing = [path for path, value in record["metrics"].items() if value is None]
    if record["status"] == "done" and missing:
        record["missing_metrics"] = missing
    return record


def _read_records(out: Path, study: Study) -> dict:
    """The records of this study's points already on disk (unreadable files are ignored:
    those points are computed again); metrics re-extracted, as the study may ask for new
    ones."""
    records = {}
    ids = {p.id for p in study.points}
    for file in (out / "points").glob("*.json"):
        if file.stem not in ids:
            continue
        try:
            record = json.loads(file.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            continue
        records[file.stem] = _complete(study, record)
    return records


def write_table(study: Study, records: dict, path: Path) -> None:
    """results.csv: one row per point in the study's order (points not finished have
    status "todo").

    Columns: ``id``, ``status`` (done, failed, todo), the varied keys, the metrics,
    ``elapsed [s]`` (the point's wall time) and ``failure`` (the error of a failed point).
    Every name is unique (:func:`parse_study` refuses a metric named like another column).
    A metric's header carries its unit in brackets, ``heat.punch_heat_flow [W]``, where
    the points' results say it (:func:`metric_unit`). Cells hold plain numbers (numpy
    scalars converted, floats as their shortest round-trip text, ``nan``/``inf`` as
    such), ``true``/``false``, text, or lists and tables as JSON text; empty for a value
    the point does not have.
    """
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    units = _units(study, records)
    writer.writerow(
        [
            "id",
            "status",
            *study.varied_keys,
            *(f"{m} [{units[m]}]" if units.get(m) else m for m in study.metrics),
            "elapsed [s]",
            "failure",
        ]
    )
    for point in study.points:
        record = records.get(point.id, {})
        metrics = record.get("metrics", {})
        elapsed = record.get("elapsed")
        writer.writerow(
            [
                point.id,
                record.get("status", "todo"),
                *(_cell(point.varied[key]) for key in study.varied_keys),
                *(_cell(metrics.get(m)) for m in study.metrics),
                "" if elapsed is None else f"{elapsed:.3f}",
                record.get("error", ""),
            ]
        )
    _write_text(path, buffer.getvalue())


def read_table(path: str | Path) -> list[dict]:
    """results.csv as a list of rows (strings), keyed by the column names without their
    units (``heat.punch_heat_flow``, ``elapsed``); :func:`table_units` gives the units."""
    with open(path, newline="", encoding="utf-8") as handle:
        reader = csv.reader(handle)
        header = [_UNIT.sub("", name) for name in next(reader)]
        return [dict(zip(header, row, strict=True)) for row in reader]


def table_units(path: str | Path) -> dict[str, str]:
    """The units in results.csv's header: column name -> unit (columns with one only)."""
    with open(path, newline="", encoding="utf-8") as handle:
        header = next(csv.reader(handle))
    return {
        _UNIT.sub("", name): match.group(1)
        for name in header
        if (match := _UNIT.search(name)) is not None
    }


_UNIT = re.compile(r" \[([^\]]*)\]$")


def metric_unit(results: dict, path: str) -> str | None:
    """The unit of the metric ``path`` from a point's results: their ``units`` table
    (dotted path or ``fnmatch`` pattern -> unit, as ``metrics.json`` and
    :func:`run_results` have it; the most specific pattern wins). An explanation in
    parentheses is dropped (``1 (θ errors)`` → ``1``); a compound entry (``…; …``) gives
    no unit."""
    units = results.get("units") if isinstance(results, dict) else None
    if not isinstance(units, dict):
        return None
    unit = units.get(path)
    if unit is None:
        matches = [p for p in units if fnmatch.fnmatchcase(path, p)]
        if not matches:
            return None
        unit = units[max(matches, key=lambda p: len(p.replace("*", "")))]
    if not isinstance(unit, str) or ";" in unit:
        return None
    return re.sub(r"\s*\(.*\)\s*$", "", unit).strip() or None


def _units(study: Study, records: dict) -> dict[str, str]:
    """Each metric's unit, from the first finished point that gives one."""
    units: dict[str, str] = {}
    for point in study.points:
        results = records.get(point.id, {}).get("results")
        if not results:
            continue
        for metric in study.metrics:
            if metric not in units and (unit := metric_unit(results, metric)):
                units[metric] = unit
    return units


def _cell(value) -> str:
    """A value as a CSV cell (write_table): plain numbers, never ``np.float64(…)``."""
    import numpy as np

    if isinstance(value, np.generic | np.ndarray):
        value = value.tolist()
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, list | tuple | dict):
        return json.dumps(value, default=_json_default)
    return str(value)


def _write_json(path: Path, record: dict) -> None:
    _write_text(path, json.dumps(record, indent=1, default=_json_default) + "\n")


def _json_default(value):
    import numpy as np

    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)


def _write_text(path: Path, text: str) -> None:
    """Write through a temporary file and rename: readers never see half a file."""
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    temporary.write_text(text, encoding="utf-8")
    os.replace(temporary, path)


class _Progress:
    """Progress lines: points done, running, failed, and the estimated time left (mean
    time of the points done so far × points left / workers)."""

    def __init__(self, study: Study, summary: SweepSummary, count: int, echo) -> None:
        self.study, self.summary, self.count, self.echo = study, summary, count, echo
        self.workers, self.running, self.started = 1, 0, time.perf_counter()
        self.times: list[float] = []

    @property
    def pending(self) -> int:
        return self.count - self.summary.done - self.summary.failed

    def finished(self, record: dict) -> None:
        if record["status"] == "done":
            self.summary.done += 1
        else:
            self.summary.failed += 1
        if record.get("elapsed") is not None:
            self.times.append(record["elapsed"])
        left = self.pending
        eta = ""
        if left and self.times:
            seconds = sum(self.times) / len(self.times) * math.ceil(left / self.workers)
            eta = f", about {_duration(seconds)} left"
        point = next(p for p in self.study.points if p.id == record["id"])
        elapsed = record.get("elapsed")
        what = "done" if record["status"] == "done" else f"FAILED ({record.get('error', '')})"
        self.echo(
            f"[{self.summary.done + self.summary.failed}/{self.count}] {record['id']} "
            f"{point.label() or '(one point)'}: {what}"
            f"{'' if elapsed is None else f' in {_duration(elapsed)}'} — "
            f"{self.summary.done} done, {min(self.running, left)} running, "
            f"{self.summary.failed} failed, {left} to go{eta}"
        )


def _duration(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.1f} s"
    if seconds < 3600:
        return f"{int(seconds // 60)} min {int(seconds % 60)} s"
    return f"{int(seconds // 3600)} h {int(seconds % 3600 // 60)} min"


# ---------------------------------------------------------------------------- command line
def register(commands) -> None:
    """Add ``demfem sweep`` to the argparse sub-parsers ``commands`` (coupling.cli)."""
    parser = commands.add_parser(
        "sweep",
        help="run a parameter study (a study TOML) on a local or an existing Dask cluster",
        description="Run the points of a study file that are not done yet; one JSON per "
        "point and a CSV table in the output folder (docs/studies.md).",
    )
    parser.add_argument("study", type=Path, help="the study file (e.g. cases/studies/*.toml)")
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="an existing Dask scheduler, e.g. tcp://10.0.0.5:8786 (default: a local cluster)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="local worker processes (default: one per core; 1: in this process)",
    )
    parser.add_argument(
        "--out", type=Path, metavar="DIR", help="output folder (default: runs/sweeps/<study name>)"
    )
    parser.add_argument(
        "--max-points",
        type=int,
        metavar="N",
        help="compute at most N points now; a rerun does the rest",
    )
    parser.set_defaults(handler=_sweep)


def _sweep(args: argparse.Namespace) -> int:
    for name in ("workers", "max_points"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise InputError(f"--{name.replace('_', '-')}", value, "must be at least 1")
    try:
        summary = run_sweep(
            args.study,
            args.out,
            workers=args.workers,
            scheduler=args.scheduler,
            max_points=args.max_points,
        )
    except KeyboardInterrupt:
        print(
            "demfem sweep: interrupted; the points finished are kept, rerun to resume",
            file=sys.stderr,
        )
        return 130
    if summary.failed:
        print(
            f"demfem sweep: {summary.failed} points failed (their errors are in "
            f"{summary.out / 'results.csv'}); a rerun retries them",
            file=sys.stderr,
        )
        return EXIT_RUN_FAILED
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m coupling.sweep STUDY ...``, the same as ``demfem sweep``."""
    parser = argparse.ArgumentParser(prog="demfem")
    register(parser.add_subparsers(required=True))
    args = parser.parse_args(["sweep", *(sys.argv[1:] if argv is None else argv)])
    try:
        return args.handler(args)
    except InputError as error:
        print(f"demfem: error: {error}", file=sys.stderr)
        return EXIT_INPUT_ERROR


if __name__ == "__main__":
    sys.exit(main())
