"""The sweep's runner: the points not done yet, in process or on a Dask cluster.

The one job of this module is :func:`run_sweep`: read the records already on disk, skip the
points that are done, send the others to :func:`coupling.sweep_point.run_point` (in this
process for one worker, otherwise on a local ``dask.distributed`` cluster started by
*spawn* or on an existing scheduler), write each record and the table as points end, and
print progress lines with an estimate of the time left. Execution details are in
:mod:`coupling.sweep`'s docstring.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from cases.errors import InputError, RunError
from coupling.sweep_point import run_point
from coupling.sweep_study import Study, load_study
from coupling.sweep_table import (
    complete_record,
    read_records,
    write_json,
    write_table,
    write_text,
)

__all__ = [
    "MAX_WORKERS_PER_CORE",
    "SweepSummary",
    "check_scheduler",
    "prepare_out",
    "run_sweep",
    "shown",
]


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
    if scheduler is not None:
        check_scheduler(scheduler)
    elif workers is not None and workers > MAX_WORKERS_PER_CORE * (os.cpu_count() or 1):
        raise InputError(
            "--workers", workers,
            f"at most {MAX_WORKERS_PER_CORE} local worker processes a core "
            f"({MAX_WORKERS_PER_CORE * (os.cpu_count() or 1)} here): a point uses a core",
        )  # fmt: skip
    out = Path(out) if out is not None else Path("runs") / "sweeps" / study.name
    prepare_out(out, study)
    started = time.perf_counter()
    records = read_records(out, study)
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
        f"{len(todo)} to compute; output in {shown(out)}"
    )
    progress = _Progress(study, summary, len(todo), echo)

    def finished(record: dict) -> None:
        records[record["id"]] = complete_record(study, record)
        file = out / "points" / f"{record['id']}.json"
        try:
            write_json(file, records[record["id"]])
            file = out / "results.csv"
            write_table(study, records, file)
        except OSError as error:  # disk full, folder removed: the points written are kept
            raise RunError(
                f"cannot write {shown(file)} ({error.strerror or error}); the points "
                "finished before are kept, a rerun resumes"
            ) from None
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
        f"in {_duration(summary.wall_time)}; table {shown(out / 'results.csv')}"
    )
    return summary


def prepare_out(out: Path, study: Study) -> None:
    """Make the output folder and write the study file into it, or refuse ``--out`` in one
    line: a file where the folder should be, a folder that cannot be made or written
    (read-only, a file on the way, a name the file system refuses).

    Raises
    ------
    InputError
        naming ``--out``, the path and the cause.
    """
    if out.exists() and not out.is_dir():
        raise InputError("--out", shown(out), "is a file, not a folder: give a folder")
    try:
        (out / "points").mkdir(parents=True, exist_ok=True)
        write_text(out / "study.toml", study.text)
    except (OSError, ValueError) as error:  # ValueError: a NUL in the path
        cause = getattr(error, "strerror", None) or str(error)
        raise InputError(
            "--out", shown(out), f"cannot make or write the folder ({cause})"
        ) from None


#: Local worker processes a core at most (``--workers``): the points are CPU-bound, so more
#: than a few a core only start processes that wait.
MAX_WORKERS_PER_CORE = 4


def check_scheduler(address: str) -> None:
    """Refuse a ``--scheduler`` that is no Dask address (``tcp://HOST:PORT``) before
    anything is written.

    Raises
    ------
    InputError
        naming ``--scheduler``, the address and what was expected.
    """
    from distributed.comm import parse_address
    from distributed.comm.addressing import parse_host_port

    try:
        scheme, location = parse_address(address)
        if scheme in ("tcp", "tls", "ws", "wss"):
            parse_host_port(location)
    except (ValueError, TypeError) as error:
        raise InputError(
            "--scheduler", address, f"not a Dask scheduler address like tcp://HOST:8786 ({error})"
        ) from None


def shown(path: Path) -> str:
    """A path as text that any terminal prints: an undecodable byte of a file name
    (``\\udcff`` from the command line) as its escape, not a UnicodeEncodeError."""
    return str(path).encode("utf-8", "backslashreplace").decode("utf-8")


def _run_on_dask(specs, scheduler, workers, progress, finished) -> None:
    import dask
    from dask.distributed import Client, LocalCluster, as_completed

    # run_point pickles by reference to coupling.sweep_point (the workers import that
    # module by name), even when coupling.sweep runs as __main__ (python -m coupling.sweep).
    task = run_point

    cluster = None
    if scheduler is None:
        # No more worker processes than points: each one costs a start of the workbench.
        count = min(workers or os.cpu_count() or 1, len(specs))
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
        try:
            client = Client(scheduler)
        except (OSError, TimeoutError) as error:  # nothing listens there, or too slowly
            cause = str(error).splitlines()[0] if str(error) else type(error).__name__
            raise InputError("--scheduler", scheduler, f"cannot connect ({cause})") from None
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
