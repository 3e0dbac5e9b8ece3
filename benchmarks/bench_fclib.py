"""Benchmark of the NSGS solver (dem.nsgs) on the bundled FCLIB problems.

Run ``python benchmarks/bench_fclib.py [--repeats R] [--max-iter N] [--no-append]``.

For every problem in ``tests/data/fclib`` it solves from r = 0 to a relative error of
1e-4 and of 1e-8 (the Siconos 4.4 measure, see :mod:`dem.nsgs`), at most ``N`` sweeps
(default 10⁵), with plain NSGS (ω = 1), and reports the sweeps, the error reached, the
wall time (median over ``R`` repeats, default 3; the sweeps and errors are deterministic
and checked equal across repeats) and the cost per contact per sweep, with the error
checked every sweep (as solved: the check fused into the sweep, W walked in d×d blocks)
and every 10 sweeps (separate checks, W walked in CSR: :func:`dem.nsgs.solve`'s
``check_every``; the two differ in the layout as well as in the check since 17 December).
Every problem is also solved to 1e-4 with relaxation ω = 0.9 and 1.2, and the two
problems plain NSGS does not reliably bring to 1e-4 (``OneObject-i100000-499``,
``RockPile_tob1``, as Siconos 4.4's NSGS) to 1e-8 with ω = 0.9 too.

Compile time is measured apart, in child processes with an empty numba cache (cold
compile) and then with that cache filled (cache load). The table, with the date, the
machine and the number of repeats, is appended to ``benchmarks/RESULTS.md``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # a script, not a package: find dem from the repository

from common import compile_times, machine  # noqa: E402

from dem.fclib import Problem, load  # noqa: E402
from dem.nsgs import solve, warm_up  # noqa: E402

DATA = ROOT / "tests" / "data" / "fclib"
TOLERANCES = (1e-4, 1e-8)
HARD = ("OneObject-i100000-499", "RockPile_tob1")
RELAXED = (0.9, 1.2)
COST_SWEEPS = 2000  # cap of the runs that measure the cost per sweep


def timed_solve(problem: Problem, repeats: int, **options) -> dict:
    """Median wall time of ``repeats`` identical solves, with their (deterministic) outcome."""
    times, outcomes = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        solution = solve(problem, **options)
        times.append(time.perf_counter() - start)
        outcomes.append((solution.iterations, solution.error, solution.converged))
    if len(set(outcomes)) != 1:
        raise RuntimeError(f"{problem.name}: repeats differ: {outcomes}")
    sweeps, error, converged = outcomes[0]
    return {
        "sweeps": sweeps,
        "error": error,
        "converged": converged,
        "time": statistics.median(times),
    }


def sweep_cost(problem: Problem, repeats: int, check_every: int, setup: float) -> float:
    """ns per contact per sweep of a solve to 1e-8 capped at COST_SWEEPS, setup excluded."""
    run = timed_solve(
        problem, repeats, tol=TOLERANCES[-1], max_iter=COST_SWEEPS, check_every=check_every
    )
    return (run["time"] - setup) / (run["sweeps"] * problem.n_contacts) * 1e9


def measure(path: Path, repeats: int, max_iter: int) -> dict:
    problem = load(path)
    row = {
        "name": problem.name,
        "dim": problem.dim,
        "contacts": problem.n_contacts,
        "nnz": problem.W.nnz,
    }
    for tol in TOLERANCES:
        row[tol] = timed_solve(problem, repeats, tol=tol, max_iter=max_iter)
    row["setup"] = timed_solve(problem, repeats, tol=TOLERANCES[0], max_iter=0)["time"]
    row["ns_check_1"] = sweep_cost(problem, repeats, 1, row["setup"])
    row["ns_check_10"] = sweep_cost(problem, repeats, 10, row["setup"])
    row["relaxed"] = {
        omega: timed_solve(problem, repeats, tol=TOLERANCES[0], max_iter=max_iter, omega=omega)
        for omega in RELAXED
    }
    if problem.name in HARD:
        row["relaxed_tight"] = timed_solve(
            problem, repeats, tol=TOLERANCES[-1], max_iter=max_iter, omega=RELAXED[0]
        )
    return row


def probe_compile() -> None:
    """Child process: time the first solves on one-contact problems (compile or cache load)."""
    start = time.perf_counter()
    warm_up()
    print(json.dumps({"first": time.perf_counter() - start}))


def outcome(run: dict, time_unit: float, digits: int) -> str:
    mark = "" if run["converged"] else " ✗"
    return f"{run['sweeps']}{mark} | {run['error']:.1e} | {run['time'] / time_unit:.{digits}f}"


def markdown(
    rows: list[dict], repeats: int, max_iter: int, compile_cold: float, compile_warm: float
) -> str:
    date = subprocess.run(["date"], capture_output=True, text=True).stdout.strip()
    lines = [
        f"## NSGS on the FCLIB problems (`benchmarks/bench_fclib.py`), {date}",
        "",
        f"Machine: {machine('the solver is sequential')}. Medians of the wall time over "
        f"{repeats} repeats (sweeps and "
        "errors are deterministic, checked equal across repeats). Plain NSGS (ω = 1) from "
        f"r = 0, error = the Siconos 4.4 relative natural-map residual, at most {max_iter} "
        "sweeps; ✗ marks a run stopped by that cap (the error shown is then the last one). "
        f"Cost per contact per sweep: (wall time − setup)/(sweeps · nc) of a solve to 1e-8 "
        f"capped at {COST_SWEEPS} sweeps, with the error checked every sweep (as solved: fused, "
        "W in d×d blocks) and every 10 sweeps (separate checks, W in CSR); setup = a call of "
        "`solve` with no sweep (validation, diagonal blocks, their eigenvalues and inverses, "
        "the error of r = 0).",
        "",
        f"Compile (first solves, empty numba cache): {compile_cold:.2f} s; loading the same "
        f"kernels from the cache: {compile_warm:.2f} s.",
        "",
        "| problem | d | nc | nnz(W) | sweeps 1e-4 | error | time [ms] | sweeps 1e-8 | error "
        "| time [s] | setup [ms] | ns/contact/sweep (check each, each 10th) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['name']} | {row['dim']} | {row['contacts']} | {row['nnz']} | "
            f"{outcome(row[1e-4], 1e-3, 1)} | {outcome(row[1e-8], 1.0, 2)} | "
            f"{row['setup'] * 1e3:.2f} | {row['ns_check_1']:.0f}, {row['ns_check_10']:.0f} |"
        )
    low, high = RELAXED
    lines += [
        "",
        "With relaxation (`solve(..., omega=ω)`), to 1e-4:",
        "",
        f"| problem | ω = 1: sweeps | error | time [ms] | ω = {low}: sweeps | error | time [ms] "
        f"| ω = {high}: sweeps | error | time [ms] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['name']} | {outcome(row[1e-4], 1e-3, 1)} | "
            f"{outcome(row['relaxed'][low], 1e-3, 1)} | {outcome(row['relaxed'][high], 1e-3, 1)} |"
        )
    lines += [
        "",
        f"To 1e-8 with ω = {low}:",
        "",
        "| problem | sweeps | error | time [s] |",
        "|---|---|---|---|",
    ]
    for row in rows:
        if "relaxed_tight" in row:
            lines.append(f"| {row['name']} | {outcome(row['relaxed_tight'], 1.0, 2)} |")
    converged = {tol: sum(row[tol]["converged"] for row in rows) for tol in TOLERANCES}
    relaxed = {omega: sum(row["relaxed"][omega]["converged"] for row in rows) for omega in RELAXED}
    lines += [
        "",
        f"- Converged with ω = 1: {converged[1e-4]}/{len(rows)} problems to 1e-4, "
        f"{converged[1e-8]}/{len(rows)} to 1e-8; to 1e-4 with ω = {low}: "
        f"{relaxed[low]}/{len(rows)}, with ω = {high}: {relaxed[high]}/{len(rows)}.",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="repeats per measure")
    parser.add_argument("--max-iter", type=int, default=100_000, help="sweep cap")
    parser.add_argument("--only", nargs="*", default=None, help="problem names (default: all)")
    parser.add_argument("--no-append", action="store_true", help="do not write RESULTS.md")
    parser.add_argument("--probe-compile", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.probe_compile:
        probe_compile()
        return
    repeats = max(1, args.repeats)
    compile_cold, compile_warm = compile_times(__file__)
    print(f"compile: cold {compile_cold:.2f} s, from cache {compile_warm:.2f} s", flush=True)
    warm_up()
    paths = sorted(DATA.glob("*.hdf5"), key=lambda p: (p.name.startswith("fc2d"), p.name.lower()))
    if args.only:
        paths = [p for p in paths if p.stem in set(args.only)]
    rows = []
    for path in paths:
        rows.append(measure(path, repeats, args.max_iter))
        print(
            json.dumps({k if isinstance(k, str) else f"tol={k:g}": v for k, v in rows[-1].items()}),
            flush=True,
        )
    text = markdown(rows, repeats, args.max_iter, compile_cold, compile_warm)
    print(text)
    if not args.no_append:
        results = ROOT / "benchmarks" / "RESULTS.md"
        with results.open("a") as handle:
            handle.write("\n" + text)


if __name__ == "__main__":
    main()
