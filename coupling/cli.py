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
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from dem.errors import EXIT_INPUT_ERROR, EXIT_RUN_FAILED, InputError, RunError

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``demfem``; returns the exit code."""
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return args.handler(args)
    except InputError as error:
        print(f"demfem: error: {error}", file=sys.stderr)
        return EXIT_INPUT_ERROR
    except RunError as error:
        print(f"demfem: run failed: {error}", file=sys.stderr)
        return EXIT_RUN_FAILED


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="demfem",
        description="DEM-FEM thermal validation workbench: NSCD thermal DEM of granular media "
        "and its continuum FEM reference.",
        epilog=f"Exit codes: 0 success, 2 bad command line, {EXIT_INPUT_ERROR} invalid input "
        f"(case, value or file), {EXIT_RUN_FAILED} run stopped on a numerical failure.",
    )
    commands = parser.add_subparsers(title="commands", metavar="COMMAND", required=True)

    listing = commands.add_parser("list", help="list the bundled cases")
    listing.set_defaults(handler=_list)

    case = commands.add_parser(
        "case", help="print a case as resolved (defaults and overrides applied)"
    )
    _case_arguments(case)
    case.set_defaults(handler=_case)

    run = commands.add_parser("run", help="build a case's scene and write its run directory")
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
    run.set_defaults(handler=_run)

    compare = commands.add_parser(
        "compare",
        help="run a punch case's DEM and its FEM reference and compare them (metrics.json)",
    )
    _case_arguments(compare)
    compare.add_argument("--out", type=Path, help="run directory (default: runs/<case name>)")
    compare.add_argument(
        "--force", action="store_true", help="overwrite a run directory that holds files"
    )
    compare.add_argument("--repack", action="store_true", help="deposit a new bed first")
    compare.add_argument(
        "--mesh-size", type=float, help="FEM element size [m] (default: 2 mean diameters)"
    )
    compare.add_argument(
        "--width", type=float, help="coarse-graining cell [m] (default: 4 mean diameters)"
    )
    compare.set_defaults(handler=_compare)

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
_COMMAND_MODULES: tuple[str, ...] = ()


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


def _list(args: argparse.Namespace) -> int:
    from cases import list_cases, load_case

    for path in list_cases():
        case = load_case(path)
        print(
            f"{case.case.name:<16} {case.dim}D  {case.particles.count:>6} particles  {case.case.description}"
        )
        print(f"{'':<16} {path}")
    return 0


def _case(args: argparse.Namespace) -> int:
    import tomli_w

    print(tomli_w.dumps(_load(args).resolved), end="")
    return 0


def _run(args: argparse.Namespace) -> int:
    from dem.build import build_scene
    from dem.rundir import RunDirectory
    from dem.simulation import Simulation

    started = time.perf_counter()
    if args.repack:
        args.overrides = ["particles.initial=loose", *args.overrides]
    case = _load(args)
    scene = build_scene(case)  # invalid input is refused before anything is written
    out = args.out if args.out is not None else Path("runs") / case.case.name
    run_dir = RunDirectory(out, case, force=args.force)
    try:
        Simulation(case, scene, run_dir).run()
        run_dir.logger.info(
            "run directory %s written in %.2f s", run_dir.path, time.perf_counter() - started
        )
    finally:
        run_dir.close()
    return 0


def _compare(args: argparse.Namespace) -> int:
    from coupling.compare import compare
    from dem.rundir import RunDirectory

    if args.repack:
        args.overrides = ["particles.initial=loose", *args.overrides]
    case = _load(args)
    out = args.out if args.out is not None else Path("runs") / case.case.name
    run_dir = RunDirectory(out, case, force=args.force)
    try:
        result = compare(case, run_dir, mesh_size=args.mesh_size, width=args.width)
        final = result.metrics["final"]
        penetration = result.metrics["penetration"]
        run_dir.logger.info(
            "comparison at %.4g s of heating: θ relative L2 %.3g, L∞ %.3g, mean |Δθ| %.3g; heat penetrates "
            "%s (DEM) and %s (FEM) mean diameters; metrics in %s",
            final["time"], final["relative_l2"] or float("nan"),
            final["relative_linf"] or float("nan"), final["mean_absolute"],
            _number(penetration["dem_diameters"]), _number(penetration["fem_diameters"]),
            run_dir.path / "metrics.json",
        )  # fmt: skip
    finally:
        run_dir.close()
    return 0


def _number(value: float | None) -> str:
    return "beyond the bed" if value is None else f"{value:.2g}"


def _fclib(args: argparse.Namespace) -> int:
    from dem.nsgs import format_report, report

    print(format_report(report(args.files, tol=args.tol, max_iter=args.max_iter)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
