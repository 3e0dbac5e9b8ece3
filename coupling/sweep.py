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
run one at a time (a lock in :mod:`coupling.sweep_point`): the numba kernels are not made
to run concurrently in one process.

**Modules.** This one is the command (``demfem sweep``, ``python -m coupling.sweep``) and
re-exports the public names of the four that do the work: :mod:`coupling.sweep_study`
(the study file into its points), :mod:`coupling.sweep_point` (one point computed),
:mod:`coupling.sweep_runner` (the points not done, in process or on Dask) and
:mod:`coupling.sweep_table` (the records and results.csv).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from cases.errors import EXIT_INPUT_ERROR, EXIT_RUN_FAILED, InputError
from coupling.sweep_point import RUN_UNITS, quiet, run_point, run_results
from coupling.sweep_runner import SweepSummary, run_sweep, shown
from coupling.sweep_study import KINDS, Point, Study, load_study, parse_study, point_id
from coupling.sweep_table import extract, metric_unit, read_table, table_units, write_table

__all__ = [
    "KINDS",
    "RUN_UNITS",
    "Point",
    "Study",
    "SweepSummary",
    "extract",
    "load_study",
    "main",
    "metric_unit",
    "parse_study",
    "point_id",
    "quiet",
    "read_table",
    "register",
    "run_point",
    "run_results",
    "run_sweep",
    "table_units",
    "write_table",
]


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
            f"{shown(summary.out / 'results.csv')}); a rerun retries them",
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
