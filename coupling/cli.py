"""The ``demfem`` command line.

    demfem list                          the bundled cases
    demfem case CASE [--set k=v ...]     print the case as resolved (TOML)
    demfem run CASE [--out DIR] [--set k=v ...] [--force] [--repack]
                                         run a case and write its run directory
    demfem compare CASE [--out DIR] [--set k=v ...] [--mesh-size H] [--width W]
                                         DEM and FEM on one case, metrics.json
    demfem fclib FILE... [--tol T] [--max-iter N]
                                         solve FCLIB frictional-contact problems

A user error (bad case, bad value, unreadable file) prints one line naming the field and
the value, with no traceback, and exits with :data:`dem.errors.EXIT_INPUT_ERROR`.

A comparison's outcome (:mod:`coupling.verdict`): ``pass`` and ``outside`` (the continuum's
range) exit 0, ``fail`` exits 0 — the verdict is reported; with ``--strict`` ``fail`` exits
:data:`EXIT_REGRESSION` and ``outside`` :data:`EXIT_OUTSIDE`. A baseline that does not hold
(``--baseline``) exits :data:`EXIT_REGRESSION` whatever the verdict.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import logging
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from cases.errors import (
    EXIT_INPUT_ERROR,
    EXIT_RUN_FAILED,
    EXIT_WRITE_FAILED,
    InputError,
    RunError,
    WriteError,
)
from coupling.summaries import baseline_lines, phase_table, summary_table  # re-exported
from dem.progress import progress_logging_handler

#: Exit code of a comparison that changed against its baseline, or (``--strict``) whose
#: verdict is "fail".
EXIT_REGRESSION = 5
#: Exit code of a comparison outside the continuum's range, with ``--strict``.
EXIT_OUTSIDE = 6
#: Exit code of an interrupted run (Ctrl-C), as a shell reports SIGINT.
EXIT_INTERRUPTED = 130

__all__ = [
    "EXIT_OUTSIDE",
    "EXIT_REGRESSION",
    "EXIT_WRITE_FAILED",
    "annotate_zeros",
    "exit_code",
    "main",
    "summary_table",
    "version",
]


def version() -> str:
    """The workbench's version (the installed distribution's, else pyproject's)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as installed

    try:
        return installed("demfem-workbench")
    except PackageNotFoundError:
        return "unknown (not installed)"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``demfem``; returns the exit code."""
    parser = _parser()
    args = parser.parse_args(argv)
    # The runs log under "demfem" (dem.rundir); the command shows them on the console, above
    # any progress bar (dem.progress), and takes its handler away again when it returns.
    console = progress_logging_handler(logging.INFO)
    root = logging.getLogger("demfem")
    root.setLevel(logging.INFO)
    root.addHandler(console)
    try:
        return args.handler(args)
    except InputError as error:
        print(f"demfem: error: {error}", file=sys.stderr)
        return EXIT_INPUT_ERROR
    except RunError as error:
        if isinstance(error, WriteError):  # an output was not written: the checkpoint stays
            print(f"demfem: {error}", file=sys.stderr)
            return EXIT_WRITE_FAILED
        print(f"demfem: run failed: {error}", file=sys.stderr)
        return EXIT_RUN_FAILED
    except KeyboardInterrupt:
        print("demfem: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # the output piped into a reader that stopped (| head)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    finally:
        root.removeHandler(console)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="demfem",
        description="DEM-FEM thermal validation workbench: NSCD thermal DEM of granular media "
        "and its continuum FEM reference.",
        epilog=f"Exit codes: 0 success (and any verdict without --strict), 2 bad command line, "
        f"{EXIT_INPUT_ERROR} invalid input (case, value or file), {EXIT_RUN_FAILED} run stopped "
        f"on a numerical failure, {EXIT_REGRESSION} comparison changed against its baseline "
        f"(or, with --strict, verdict 'fail'), {EXIT_OUTSIDE} with --strict: outside the "
        f"continuum's range, {EXIT_WRITE_FAILED} an output could not be written (disk full, "
        f"read-only), {EXIT_INTERRUPTED} interrupted (Ctrl-C), 143 stopped by SIGTERM.",
    )
    parser.add_argument("--version", action="version", version=f"demfem {version()}")
    commands = parser.add_subparsers(title="commands", metavar="COMMAND", required=True)

    listing = commands.add_parser("list", help="list the bundled cases")
    listing.set_defaults(handler=_list)

    case = commands.add_parser(
        "case", help="print a case as resolved (defaults and overrides applied)"
    )
    _case_arguments(case)
    case.add_argument(
        "--repack",
        action="store_true",
        help="as demfem run --repack: a loose start instead of the case's packed state",
    )
    case.set_defaults(handler=_case)

    run = commands.add_parser(
        "run",
        help="build a case's scene and write its run directory",
        description="Run a case's DEM: deposition (a loose start), the punch pressed in with "
        "the heat coupled, then the heating (on the frozen network, or fully coupled). Writes "
        "the run directory: the resolved case, the log, steps.csv, heat.csv, HDF5 states, "
        "VTU series. A blow-up stops the run with its diagnosis and state/last_good.h5.",
    )
    _case_arguments(run)
    run.add_argument("--out", type=Path, help="run directory (default: runs/<case name>)")
    run.add_argument(
        "--force", action="store_true", help="overwrite a run directory that holds files"
    )
    run.add_argument(
        "--repack",
        action="store_true",
        help="deposit a new bed from the case's seed instead of starting from its packed state",
    )
    run.add_argument(
        "--resume",
        type=Path,
        metavar="DIR",
        help="continue the run in DIR from its last checkpoint (DIR/state/checkpoint.h5); "
        "CASE and --set must give the case DIR was run with (DIR/case.toml does)",
    )
    run.set_defaults(handler=_run)

    compare = commands.add_parser(
        "compare",
        help="run a punch (or lattice) case's DEM and its FEM reference and compare them",
        description="The DEM of the case, then the FEM of the same geometry with K, C and h_a "
        "homogenised from the DEM's frozen state (never fitted), over the same heating "
        "window; θ = (T − T0)/(T_punch − T0) compared at the particle centres and on the "
        "mesh, probe histories, punch heat, both energy ledgers, the verdict against the "
        "case's [compare] tolerances. Writes metrics.json and fem/final.vtu into the run "
        "directory and prints a summary table (docs/validation.md discusses the flagship).",
    )
    _case_arguments(compare)
    compare.add_argument("--out", type=Path, help="run directory (default: runs/<case name>)")
    compare.add_argument(
        "--force", action="store_true", help="overwrite a run directory that holds files"
    )
    compare.add_argument("--repack", action="store_true", help="deposit a new bed first")
    compare.add_argument(
        "--mesh-size", type=float, help="FEM element size [m] (default: compare.mesh_size)"
    )
    compare.add_argument(
        "--width", type=float, help="coarse-graining cell [m] (default: compare.width)"
    )
    compare.add_argument(
        "--baseline",
        type=Path,
        metavar="FILE",
        help=f"regression baseline (JSON): exit {EXIT_REGRESSION} if a metric moved from its "
        "baseline by more than its reproducibility tolerance (this decides the exit code, "
        "whatever the verdict)",
    )
    compare.add_argument(
        "--report", action="store_true", help="also write the HTML report (report/index.html)"
    )
    compare.add_argument(
        "--strict",
        action="store_true",
        help=f"exit {EXIT_REGRESSION} when the verdict is 'fail' (a check beyond the tolerance "
        f"of the case's [compare] section) and {EXIT_OUTSIDE} when it is 'outside' the "
        "continuum's range; without it the verdict is reported only",
    )
    compare.set_defaults(handler=_compare)

    baseline = commands.add_parser(
        "baseline",
        help="record a regression baseline: the case's metrics, tolerances from their "
        "reproducibility over repeated runs, and the spread over beds from other seeds beside",
    )
    _case_arguments(baseline)
    baseline.add_argument("--out", type=Path, required=True, help="the baseline file (JSON)")
    baseline.add_argument(
        "--seeds", type=int, nargs="*", default=[1, 2, 3, 4, 5],
        help="seeds of the beds of the ensemble (reported, decides nothing; none: no ensemble)",
    )  # fmt: skip
    baseline.add_argument(
        "--repeats", type=int, default=2,
        help="runs of the committed bed in each mode (deterministic, threaded) whose spread is "
        "the tolerance (default 2)",
    )  # fmt: skip
    baseline.set_defaults(handler=_baseline)

    fclib = commands.add_parser(
        "fclib", help="solve FCLIB frictional-contact problems (HDF5) with the NSGS solver"
    )
    fclib.add_argument("files", nargs="+", type=Path, metavar="FILE", help="FCLIB HDF5 files")
    fclib.add_argument(
        "--tol", type=float, default=1e-4, help="relative error to reach (default 1e-4)"
    )
    fclib.add_argument("--max-iter", type=int, default=10000, help="sweep cap (default 10000)")
    fclib.set_defaults(handler=_fclib)
    for module in _COMMAND_MODULES:
        importlib.import_module(module).register(commands)
    return parser


#: Modules that add their own subcommand: each has ``register(commands)``, which adds a
#: parser to the argparse sub-parsers ``commands`` and sets its ``handler`` (a function of
#: the parsed arguments returning the exit code). Their top level imports nothing heavy.
_COMMAND_MODULES: tuple[str, ...] = ("coupling.report", "coupling.bench", "coupling.sweep")


def _case_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "case", help="a case file, or the name of a bundled case (see `demfem list`)"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a case key, e.g. --set particles.count=200 (repeatable)",
    )
    parser.add_argument(
        "--smoke",
        action="store_true",
        help="the case's small smoke size (its case.smoke overrides, before any --set)",
    )


def _load(args: argparse.Namespace):
    from cases import case_path, load_case

    path = case_path(args.case)
    overrides = list(args.overrides)
    if args.smoke:
        overrides = [*load_case(path).case.smoke, *overrides]
    return load_case(path, overrides)


def _echo(text: str) -> None:
    """print() that cannot fail on what the console cannot encode (a ``--out`` byte that
    is not UTF-8, on a strict stdout): those characters are backslash-escaped, as in the
    run's log."""
    try:
        print(text)
    except UnicodeEncodeError:
        encoding = getattr(sys.stdout, "encoding", None) or "utf-8"
        print(text.encode(encoding, "backslashreplace").decode(encoding))


def _list(args: argparse.Namespace) -> int:
    from cases import list_cases, load_case

    cases = [(path, load_case(path)) for path in list_cases()]
    width = max(len(case.case.name) for _, case in cases) + 2
    for path, case in cases:
        print(
            f"{case.case.name:<{width}} {case.dim}D  {case.particles.count:>6} "
            f"{'particle ' if case.particles.count == 1 else 'particles'}  "
            f"{case.case.description}"
        )
        print(f"{'':<{width}} {path}")
    return 0


def _case(args: argparse.Namespace) -> int:
    import tomli_w

    from dem.build import build_scene

    if args.repack:
        args.overrides = ["particles.initial=loose", *args.overrides]
    case = _load(args)
    # The checks demfem run makes before it writes anything (the packed state's count and
    # dimension, the starting state inside the box and without overlaps): a case this
    # prints is one that run accepts, and one it refuses is refused here in the same line.
    build_scene(case)
    print(annotate_zeros(tomli_w.dumps(case.resolved)), end="")
    return 0


def annotate_zeros(text: str) -> str:
    """The resolved case's TOML with a comment after each key set to 0 that means
    something else (``mesh_size = 0.0  # 0: two mean particle diameters``), the meaning
    from the schema's documentation of the key ("… (0: meaning)"); still valid TOML."""
    import re

    from cases.keys import file_key
    from cases.schema import SECTIONS

    meanings: dict[tuple[str, str], str] = {}
    for section, (spec, _, _) in SECTIONS.items():
        for f in dataclasses.fields(spec):
            found = re.search(r"\(0: ([^()]*(?:\([^()]*\)[^()]*)*)\)|; 0: (.*)$", f.metadata["doc"])
            if found:
                meanings[section, file_key(f)] = (found.group(1) or found.group(2)).strip()
    lines, section = [], ""
    for line in text.splitlines():
        header = re.fullmatch(r"\[([^\]]+)\]", line)
        if header:
            section = header.group(1).split(".")[0]  # [materials.steel] -> materials
        name, equals, value = line.partition(" = ")
        meaning = meanings.get((section, name))
        if equals and meaning and value in ("0", "0.0"):
            line = f"{line}  # 0: {meaning}"
        lines.append(line)
    return "\n".join(lines) + ("\n" if text.endswith("\n") else "")


def _run(args: argparse.Namespace) -> int:
    from dem.build import build_scene
    from dem.run import Simulation
    from dem.rundir import RunDirectory

    started = time.perf_counter()
    if args.repack:
        args.overrides = ["particles.initial=loose", *args.overrides]
    case = _load(args)
    if args.resume is not None:
        simulation = Simulation.resume(args.resume, case)  # InputError: not that run's case
        run_dir = simulation.run_dir
    else:
        scene = build_scene(case)  # invalid input is refused before anything is written
        out = args.out if args.out is not None else Path("runs") / case.case.name
        run_dir = RunDirectory(out, case, force=args.force)
        simulation = Simulation(case, scene, run_dir)
    try:
        phases = simulation.run()
        run_dir.logger.info(
            "run directory %s written in %.2f s", run_dir.path, time.perf_counter() - started
        )
    except KeyboardInterrupt:  # a signal stopped it at a clean point: 130 (SIGINT), 143 (SIGTERM)
        from dem.run.interrupt import EXIT_CODES

        print("demfem: interrupted", file=sys.stderr)
        return EXIT_CODES.get(simulation.stopped_by, EXIT_INTERRUPTED)
    finally:
        run_dir.close()
    _echo(phase_table(phases, simulation))
    return 0


def _compare(args: argparse.Namespace) -> int:
    from coupling.compare import compare
    from coupling.metrics import write_metrics
    from dem.rundir import RunDirectory

    if args.repack:
        args.overrides = ["particles.initial=loose", *args.overrides]
    case = _load(args)
    if case.punch is None and case.particles.initial != "lattice":
        raise InputError(
            "case", case.case.name,
            "has neither a punch nor a lattice: there is no continuum to compare it with "
            "(run it with demfem run)",
        )  # fmt: skip
    from cases.loader import validate_compare_options

    validate_compare_options(args.mesh_size, args.width)  # before the DEM runs
    if args.baseline is not None:
        from coupling.regression import check_baseline

        # A bad baseline, or one recorded for another run, is refused before the run.
        check_baseline({}, args.baseline, case.case.name, args.smoke, args.overrides)
    out = args.out if args.out is not None else Path("runs") / case.case.name
    run_dir = RunDirectory(out, case, force=args.force)
    try:
        result = compare(case, run_dir, mesh_size=args.mesh_size, width=args.width)
        run_dir.logger.info("metrics in %s", run_dir.path / "metrics.json")
    finally:
        run_dir.close()
    report = None
    if args.report:  # after the run directory is closed: the report shows the whole log
        from coupling.report import write_report

        started = time.perf_counter()
        report = write_report(run_dir.path)
        result.metrics["timings"]["report"] = time.perf_counter() - started
        write_metrics(run_dir.path / "metrics.json", result.metrics)
    checks = None
    if args.baseline is not None:
        from coupling.regression import check_baseline

        checks = check_baseline(
            result.metrics, args.baseline, case.case.name, args.smoke, args.overrides
        )
    _echo(summary_table(result.metrics, baseline=checks, strict=args.strict))
    if report is not None:
        _echo(f"report: {report}")
    if checks is not None:
        _echo(baseline_lines(checks, args.baseline))
    code = exit_code(result.metrics["verdict"]["outcome"], args.strict, checks)
    if checks is not None and code == EXIT_REGRESSION and not all(c.passed for c in checks):
        print(
            "demfem: a metric moved from its baseline beyond its reproducibility", file=sys.stderr
        )
    return code


def exit_code(outcome: str, strict: bool, baseline=None) -> int:
    """The exit code of a comparison (module docstring): a baseline that does not hold
    decides; else 0, or with ``strict`` :data:`EXIT_REGRESSION` for "fail" and
    :data:`EXIT_OUTSIDE` for "outside"."""
    if baseline is not None and not all(check.passed for check in baseline):
        return EXIT_REGRESSION
    if strict and outcome == "fail":
        return EXIT_REGRESSION
    if strict and outcome == "outside":
        return EXIT_OUTSIDE
    return 0


def _baseline(args: argparse.Namespace) -> int:
    import numba

    from cases import case_path, load_case
    from coupling.compare import compare
    from coupling.regression import make_baseline

    path = case_path(args.case)
    given = load_case(path)
    smoke = list(given.case.smoke) if args.smoke else []
    name = given.case.name
    floor = load_case(path, [*smoke, *args.overrides]).mechanics.tolerance
    threads = numba.config.NUMBA_NUM_THREADS

    def run(extra, deterministic):
        # A deterministic run sets numba to one thread for the process: undo it for the next.
        numba.set_num_threads(threads)
        mode = ["run.deterministic=true"] if deterministic else ["run.deterministic=false"]
        return compare(load_case(path, [*smoke, *extra, "output.vtu=false", *mode])).metrics

    baseline = make_baseline(run, name, args.smoke, args.overrides, args.seeds,
                             repeats=args.repeats, progress=print, floor=floor)  # fmt: skip
    numba.set_num_threads(threads)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(baseline, indent=2) + "\n")
    _echo(f"baseline written to {args.out}")
    return 0


def _fclib(args: argparse.Namespace) -> int:
    from dem.nsgs import format_report, report

    print(format_report(report(args.files, tol=args.tol, max_iter=args.max_iter)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
