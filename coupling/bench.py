"""``demfem bench``: the time-against-error studies, the scaling and the FCLIB profile.

    demfem bench [--quick] [--out DIR] [--only KNOB ...] [--record]

Runs, each in its own Python process (a crash or a stray global in one cannot touch the
next, and each starts from the numba cache as a user's run does):

* ``benchmarks/bench_tradeoffs.py`` — one table and one plot (error against run time,
  Pareto front) per knob: ``thermal_chain``, ``thermal_punch``, ``nsgs``, ``detection``,
  ``fem``, ``freeze``;
* ``benchmarks/bench_scaling.py`` (knob ``scaling``) — cost and memory per particle
  against N, with the fitted exponents;
* ``benchmarks/bench_fclib_profile.py`` (knob ``fclib``) — the NSGS variants and Siconos
  on the FCLIB problems, as a performance profile;
* ``benchmarks/bench_deep_bed.py`` (knob ``deep_bed``) — sweeps a step of the NSCD
  solver's variants on the deposition of a deep bed (quick: 600 spheres; full: 2100).

``--quick`` runs every part at its small size (under 10 minutes on the 2-core machine);
the default is the full size (not yet timed as a whole: its FCLIB profile alone took 23
minutes of wall time on the shared machine). Outputs go to ``DIR/tradeoffs``,
``DIR/scaling``, ``DIR/fclib`` and ``DIR/deep_bed``, with ``DIR/index.md`` listing them and the time of
each part. ``--record`` appends the sections to ``benchmarks/RESULTS.md``.

This module's top level imports nothing heavy: the CLI loads it for ``--help``.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import time
from pathlib import Path

from dem.errors import InputError, RunError

__all__ = ["KNOBS", "register", "run_bench"]

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
#: The knobs of bench_tradeoffs.py (kept in step with its KNOBS), then the other parts.
TRADEOFF_KNOBS = ("thermal_chain", "thermal_punch", "nsgs", "detection", "fem", "freeze")
KNOBS = (*TRADEOFF_KNOBS, "scaling", "fclib", "deep_bed")
#: bench_deep_bed.py's bed for each bench size (tiny: the tests' seconds).
DEEP_BED_SIZES = {"tiny": "tiny", "quick": "quick", "full": "2100"}


def register(commands) -> None:
    """Add ``bench`` to the ``demfem`` subcommands."""
    parser = commands.add_parser(
        "bench",
        help="time against error of each knob, scaling with N, FCLIB performance profile",
        description=__doc__.splitlines()[0],
    )
    parser.add_argument("--quick", action="store_true", help="small sizes (< 10 min)")
    parser.add_argument("--out", type=Path, default=Path("bench-results"),
                        help="results directory (default: ./bench-results)")  # fmt: skip
    parser.add_argument("--only", nargs="+", metavar="KNOB", default=None,
                        help=f"run only these: {', '.join(KNOBS)}")  # fmt: skip
    parser.add_argument("--record", action="store_true",
                        help="append the sections to benchmarks/RESULTS.md")  # fmt: skip
    # The tests' size (seconds): not for users, so not in --help.
    parser.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)
    parser.set_defaults(handler=_bench)


def _bench(args: argparse.Namespace) -> int:
    size = "tiny" if args.tiny else "quick" if args.quick else "full"
    return run_bench(args.only or list(KNOBS), size, args.out, args.record)


def run_bench(knobs: list[str], size: str, out: Path, record: bool = False) -> int:
    """Run the chosen parts at ``size`` ("tiny", "quick" or "full") into ``out``.

    Returns 0; raises InputError for an unknown knob and RunError when a part fails
    (its script's last error line in the message).
    """
    unknown = [k for k in knobs if k not in KNOBS]
    if unknown:
        raise InputError("--only", unknown[0], f"must be one of {', '.join(KNOBS)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    append = [] if record else ["--no-append"]
    tradeoffs = [k for k in knobs if k in TRADEOFF_KNOBS]
    parts = []
    if tradeoffs:
        parts.append(("tradeoffs", "bench_tradeoffs.py",
                      ["--size", size, "--out", str(out / "tradeoffs"), "--only", *tradeoffs]))  # fmt: skip
    if "scaling" in knobs:
        parts.append(
            ("scaling", "bench_scaling.py", ["--size", size, "--out", str(out / "scaling")])
        )
    if "fclib" in knobs:
        parts.append(
            ("fclib", "bench_fclib_profile.py", ["--size", size, "--out", str(out / "fclib")])
        )
    if "deep_bed" in knobs:
        parts.append(("deep_bed", "bench_deep_bed.py",
                      ["--size", DEEP_BED_SIZES[size], "--out", str(out / "deep_bed"),
                       *(["--record"] if record else [])]))  # fmt: skip
    index = [
        f"# demfem bench ({size})", "",
        "CPU time is that of the part's process (user + system): on a machine shared with "
        "other work it is what the wall time would be alone (the parts are single-threaded "
        "but for numba's detection threads).", "",
        "| part | wall time [s] | CPU time [s] | outputs |", "|---|---|---|---|",
    ]  # fmt: skip
    started_all = time.perf_counter()
    cpu_total = 0.0
    for name, script, arguments in parts:
        print(f"demfem bench: {name} ({script} {' '.join(arguments)}); log {out / name}.log",
              flush=True)  # fmt: skip
        started = time.perf_counter()
        cpu_before = _children_cpu()
        log = out / f"{name}.log"  # written as the part runs: tail -f it to follow
        with log.open("w") as handle:
            # bench_deep_bed.py appends only when asked (--record, in its arguments).
            extra = [] if name == "deep_bed" else append
            process = subprocess.run(
                [sys.executable, "-u", str(BENCHMARKS / script), *arguments, *extra],
                stdout=handle, stderr=subprocess.STDOUT,
            )  # fmt: skip
        elapsed = time.perf_counter() - started
        cpu = _children_cpu() - cpu_before
        cpu_total += cpu
        if process.returncode != 0:
            last = (log.read_text().strip().splitlines() or ["no message"])[-1]
            raise RunError(f"bench part {name} failed (exit {process.returncode}): {last}; "
                           f"log in {log}")  # fmt: skip
        outputs = sorted(
            p.name for p in (out / name).glob("*") if p.suffix in (".md", ".png", ".csv")
        )
        index.append(f"| {name} | {elapsed:.1f} | {cpu:.1f} | {', '.join(outputs)} |")
        print(f"demfem bench: {name} done in {elapsed:.1f} s (CPU {cpu:.1f} s)", flush=True)
    total = time.perf_counter() - started_all
    index += ["", f"Total: {total:.1f} s wall, {cpu_total:.1f} s CPU.", ""]
    (out / "index.md").write_text("\n".join(index))
    print(f"demfem bench: all done in {total:.1f} s (CPU {cpu_total:.1f} s); {out / 'index.md'}")
    return 0


def _children_cpu() -> float:
    """User + system CPU time of the finished child processes so far [s]."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime
