"""Performance profile on the bundled FCLIB problems: the workbench's NSGS variants and Siconos.

    python benchmarks/bench_fclib_profile.py [--size tiny|quick|full] [--out DIR]
                                             [--repeats R] [--no-siconos] [--no-append]
                                             [--variants V ...] [--tolerances T ...]

Every problem of ``tests/data/fclib`` is solved from r = 0 to 1e-4 and to 1e-8 (the
Siconos 4.4 relative natural-map error, :mod:`dem.nsgs`) by each solver, at most
``cap`` sweeps (full 10⁴, quick 10³); the wall and the CPU time are medians over repeats
(full size 5, quick 3). **The default solve and Siconos's are interleaved**, problem by problem and
repeat by repeat (workbench then Siconos, then Siconos then workbench, …; Siconos's
runner kept running as a server, ``siconos_fclib_runner.py --serve``), with the same
tolerance, cap and error definition (Siconos's solution re-measured here), so that a load
that moves during the run falls on both alike; ``uptime`` before and after and the load
average at each problem are recorded. The other variants run after the pair, on their own
(they are timed against each other, not against Siconos; a solve over ``LONG`` s is timed
once). Both processes run with one BLAS thread. Solvers:

* ``default`` — :func:`dem.nsgs.solve` as it is (ω = 1, exact local solves where a closed
  form exists, predictor–corrector with ρ = 1/λ_max otherwise, contacts in file order);
* ``ω 0.9``, ``ω 1.2`` — relaxation (``omega``);
* ``local 1 iter`` — ``local_max_iter=1``: one predictor–corrector step per 3D slip solve;
* ``ρ ×0.5``, ``ρ ×1.8`` — the local step ρ scaled (3D slip solves; ρ < 2/λ_max is the
  contraction bound, so ×1.8 is near it);
* ``iterated local`` — every contact by the predictor–corrector, no closed form;
* ``reversed``, ``shuffled`` — sweep orders: the problem's contacts permuted (reversed;
  one seeded random permutation), W, q, μ permuted alike;
* ``Siconos NSGS`` — Siconos 4.4's ``fc3d_nsgs`` / ``fc2d_nsgs`` with its default options
  (Debian ``python3-siconos`` under /usr/bin/python3, driven through
  ``siconos_fclib_runner.py``; the problem handed over as CSR arrays), its time taken
  around the driver call, its solution's error re-measured here with ``dem.nsgs``.

The ρ and local-kind variants wrap the private ``dem.nsgs._local_setup`` (the solver does
not offer them as options); ``iterated local`` is the same law solved the slow way.

Performance profile (Dolan and Moré 2002, https://doi.org/10.1007/s101070100263): for
each tolerance, ρ_s(τ) = fraction of problems solver s solves within τ × the best time of
any solver on that problem (unsolved: never). Writes ``DIR/fclib_profile.{csv,md,png,json}``
(the JSON: every row with every repeat's times, and the two ``uptime`` lines).
"""

from __future__ import annotations

import os

# Both solvers are sequential; OpenBLAS's threads (numpy's norms and the set-up's linear
# algebra) spin on the other core for a while after a call and were counted in the
# workbench's CPU time (CPU > wall on the 7002-contact problem): one thread, as Siconos's.
for _variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import csv  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from contextlib import contextmanager  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from common import append_results, machine, markdown_table, save_figure  # noqa: E402

from dem import nsgs  # noqa: E402
from dem._kernels import nsgs as kernels  # noqa: E402
from dem.fclib import Problem, load  # noqa: E402

DATA = ROOT / "tests" / "data" / "fclib"
RUNNER = ROOT / "benchmarks" / "siconos_fclib_runner.py"
SYSTEM_PYTHON = "/usr/bin/python3"
TOLERANCES = (1e-4, 1e-8)
#: Solves longer than this [s] are timed once, not repeated.
LONG = 1.0
CAPS = {"tiny": 200, "quick": 1000, "full": 10_000}
#: name → (solve options, ρ factor, force the iterated local solve, sweep order)
VARIANTS = {
    "default": ({}, 1.0, False, "file"),
    "ω 0.9": ({"omega": 0.9}, 1.0, False, "file"),
    "ω 1.2": ({"omega": 1.2}, 1.0, False, "file"),
    "local 1 iter": ({"local_max_iter": 1}, 1.0, False, "file"),
    "ρ ×0.5": ({}, 0.5, False, "file"),
    "ρ ×1.8": ({}, 1.8, False, "file"),
    "iterated local": ({}, 1.0, True, "file"),
    "reversed": ({}, 1.0, False, "reversed"),
    "shuffled": ({}, 1.0, False, "shuffled"),
}
QUICK_VARIANTS = ("default", "ω 0.9", "ω 1.2", "local 1 iter", "iterated local", "reversed")
TINY_PROBLEMS = ("fc2d_granularflowonwall_00069_00350-condensed", "Box_Stacks-i0122-82-5-condensed")


@contextmanager
def local_setup(rho_factor: float, iterated: bool):
    """dem.nsgs with its per-contact ρ scaled and/or every local solve iterated."""
    original = nsgs._local_setup

    def setup(*arguments):
        blocks, inverse, kind, rho = original(*arguments)
        if iterated:
            kind = np.full_like(kind, kernels.LOCAL_ITERATED)
        return blocks, inverse, kind, rho * rho_factor

    nsgs._local_setup = setup
    try:
        yield
    finally:
        nsgs._local_setup = original


def permuted(problem: Problem, order: str) -> Problem:
    """The same problem with its contacts visited in another order."""
    n, d = problem.n_contacts, problem.dim
    if order == "file":
        return problem
    perm = np.arange(n)[::-1] if order == "reversed" else np.random.default_rng(7).permutation(n)
    rows = (perm[:, None] * d + np.arange(d)).ravel()
    W = sp.csr_matrix(problem.W)[rows][:, rows]
    return Problem(problem.name, problem.title, d, sp.csr_matrix(W), problem.q[rows],
                   problem.mu[perm])  # fmt: skip


def workbench(problem: Problem, variant: str, tol: float, cap: int, repeats: int) -> dict:
    options, rho_factor, iterated, order = VARIANTS[variant]
    target = permuted(problem, order)
    times, cpus = [], []
    with local_setup(rho_factor, iterated):
        # Validation and local set-up once, outside the timer, as Siconos's conversion to
        # its block storage is outside its (dem.nsgs.prepare; its time is reported apart).
        started = time.perf_counter()
        prepared = nsgs.prepare(target)
        setup = time.perf_counter() - started
        for _ in range(repeats):
            started, cpu = time.perf_counter(), time.process_time()
            solution = nsgs.solve(prepared, tol=tol, max_iter=cap, **options)
            times.append(time.perf_counter() - started)
            cpus.append(time.process_time() - cpu)
            if times[-1] > LONG:
                break  # a long solve is timed once: the noise is a small part of it
    return {"sweeps": solution.iterations, "error": solution.error,
            "solved": solution.converged, "time": statistics.median(times),
            "cpu": statistics.median(cpus), "setup": setup}  # fmt: skip


class SiconosServer:
    """Siconos's runner in ``--serve`` mode: one solve a request, so the caller can
    interleave its own solves with Siconos's problem by problem (``siconos_fclib_runner.py``).

    Use as a context manager; :meth:`solve` returns the row of one solve, its error
    re-measured with the workbench's definition (:func:`dem.nsgs.relative_error`).
    """

    def __init__(self, paths: list[Path]):
        self.folder = Path(tempfile.mkdtemp(prefix="fclib_siconos_"))
        self.problems = {}
        for path in paths:
            problem = load(path)
            W = sp.csr_matrix(problem.W)
            np.savez(self.folder / f"{problem.name}.npz", dim=problem.dim, data=W.data,
                     indices=W.indices, indptr=W.indptr, q=problem.q, mu=problem.mu)  # fmt: skip
            self.problems[problem.name] = problem
        self.process = subprocess.Popen(
            [SYSTEM_PYTHON, str(RUNNER), "--serve", str(self.folder)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip

    def __enter__(self) -> SiconosServer:
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.process.communicate("\n", timeout=30)
        except (subprocess.TimeoutExpired, OSError, ValueError):
            self.process.kill()
        shutil.rmtree(self.folder, ignore_errors=True)

    def solve(self, name: str, tol: float, cap: int) -> dict:
        self.process.stdin.write(json.dumps({"name": name, "tol": tol, "cap": cap}) + "\n")
        self.process.stdin.flush()
        line = self.process.stdout.readline()
        if not line:
            raise RuntimeError(f"the Siconos runner stopped: {self.process.stderr.read()[-500:]}")
        row = json.loads(line)
        r = np.load(self.folder / f"{name}.r.npy")
        error = nsgs.relative_error(self.problems[name], r)
        return {"sweeps": row["iterations"], "error": error, "siconos error": row["error"],
                "solved": error <= tol * 1.0001, "time": row["time"], "cpu": row["cpu"],
                "info": row["info"]}  # fmt: skip


def siconos_unavailable() -> str | None:
    """Why Siconos cannot run here, or None."""
    if not Path(SYSTEM_PYTHON).exists():
        return f"{SYSTEM_PYTHON} is missing"
    check = subprocess.run([SYSTEM_PYTHON, "-c", "import siconos.numerics, scipy"],
                           capture_output=True, text=True)  # fmt: skip
    if check.returncode != 0:
        return ("Siconos cannot be imported by /usr/bin/python3 (apt-get install -y "
                f"python3-siconos python3-scipy): {check.stderr.strip().splitlines()[-1]}")  # fmt: skip
    return None


def side_by_side(
    problem: Problem, server: SiconosServer, tol: float, cap: int, repeats: int
) -> tuple[dict, dict]:
    """The default workbench solve and Siconos's, interleaved repeat by repeat.

    Repeat i runs the workbench then Siconos for even i, Siconos then the workbench for
    odd i (so a load that drifts within the problem's measurement falls on both alike);
    each row gets the medians of the wall and the CPU time over the repeats, every
    repeat's times (``times``, ``cpus``) and the load average when measured.
    """
    prepared = nsgs.prepare(problem)
    mine = {"time": [], "cpu": []}
    theirs = {"time": [], "cpu": []}
    outcome = other = None
    load_before = os.getloadavg()[0]
    for repeat in range(repeats):
        for who in (0, 1) if repeat % 2 == 0 else (1, 0):
            if who == 0:
                started, cpu = time.perf_counter(), time.process_time()
                outcome = nsgs.solve(prepared, tol=tol, max_iter=cap)
                mine["time"].append(time.perf_counter() - started)
                mine["cpu"].append(time.process_time() - cpu)
            else:
                other = server.solve(problem.name, tol, cap)
                theirs["time"].append(other["time"])
                theirs["cpu"].append(other["cpu"])
    load = 0.5 * (load_before + os.getloadavg()[0])
    ours = {"sweeps": outcome.iterations, "error": outcome.error, "solved": outcome.converged,
            "time": statistics.median(mine["time"]), "cpu": statistics.median(mine["cpu"]),
            "times": mine["time"], "cpus": mine["cpu"], "load": load}  # fmt: skip
    other = {**other, "time": statistics.median(theirs["time"]),
             "cpu": statistics.median(theirs["cpu"]), "times": theirs["time"],
             "cpus": theirs["cpu"], "load": load}  # fmt: skip
    return ours, other


def profile(rows: list[dict], solvers: list[str], tol: float, taus: np.ndarray) -> dict:
    """ρ_s(τ) for each solver: the fraction of problems solved within τ × the best time."""
    names = sorted({r["problem"] for r in rows})
    best = {}
    for name in names:
        times = [
            r["time"] for r in rows if r["problem"] == name and r["tol"] == tol and r["solved"]
        ]
        best[name] = min(times) if times else None
    curves = {}
    for solver in solvers:
        ratios = []
        for name in names:
            mine = [
                r
                for r in rows
                if r["problem"] == name and r["tol"] == tol and r["solver"] == solver
            ]
            if mine and mine[0]["solved"] and best[name]:
                ratios.append(mine[0]["time"] / best[name])
            else:
                ratios.append(np.inf)
        ratios = np.array(ratios)
        curves[solver] = np.array([(ratios <= tau).mean() for tau in taus])
    return curves


def plot(curves: dict, taus: np.ndarray, path: Path, note: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(curves), figsize=(5.5 * len(curves), 4.5), squeeze=False)
    for ax, (tol, mine) in zip(axes[0], curves.items(), strict=True):
        for solver, curve in mine.items():
            ax.step(taus, curve, where="post", label=solver,
                    lw=2.0 if solver in ("default", "Siconos NSGS") else 1.0)  # fmt: skip
        ax.set_xscale("log")
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("τ (time within τ × the best solver's)")
        ax.set_ylabel("fraction of problems solved")
        ax.set_title(f"tolerance {tol:g}", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    save_figure(figure, path, note)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=tuple(CAPS), default="full")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "fclib")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--no-siconos", action="store_true")
    parser.add_argument("--no-append", action="store_true")
    parser.add_argument("--variants", nargs="*", choices=list(VARIANTS), default=None,
                        help="the workbench variants (default: all at full size)")  # fmt: skip
    parser.add_argument("--tolerances", nargs="*", type=float, default=None)
    args = parser.parse_args(argv)
    global TOLERANCES
    TOLERANCES = tuple(args.tolerances or TOLERANCES)
    cap = CAPS[args.size]
    repeats = args.repeats or {"tiny": 1, "quick": 3, "full": 5}[args.size]
    variants = list(VARIANTS) if args.size == "full" else list(QUICK_VARIANTS)
    paths = sorted(DATA.glob("*.hdf5"), key=lambda p: (p.name.startswith("fc2d"), p.name.lower()))
    if args.size == "tiny":
        paths = [p for p in paths if p.stem in TINY_PROBLEMS]
        variants = ["default", "reversed"]
    variants = args.variants or variants
    nsgs.warm_up()
    with local_setup(1.0, True):
        nsgs.warm_up()
    why_not = "--no-siconos" if args.no_siconos else siconos_unavailable()
    uptime_before = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    rows = []
    server = None if why_not else SiconosServer(paths)
    try:
        for path in paths:
            problem = load(path)
            head = {"problem": problem.name, "d": problem.dim, "nc": problem.n_contacts}
            for tol in TOLERANCES:
                if server is not None:
                    # The comparison the issue asks for: the default and Siconos interleaved.
                    ours, theirs = side_by_side(problem, server, tol, cap, repeats)
                    rows.append({**head, "tol": tol, "solver": "default", **ours})
                    rows.append({**head, "tol": tol, "solver": "Siconos NSGS", **theirs})
                for variant in variants:
                    if server is not None and variant == "default":
                        continue
                    row = workbench(problem, variant, tol, cap, repeats)
                    rows.append({**head, "tol": tol, "solver": variant, **row})
            print(f"{problem.name}: done", flush=True)
    finally:
        if server is not None:
            server.__exit__(None, None, None)
    uptime_after = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    solvers = list(dict.fromkeys(["default", *variants])) if server else list(variants)
    if server is None:
        siconos_note = f"Siconos NSGS not in the profile: {why_not}."
    else:
        solvers.append("Siconos NSGS")
        siconos_note = ("Siconos 4.4 NSGS (python3-siconos, default options: "
                        "its own local solver and error evaluation), same tolerance and cap, "
                        f"interleaved with the default solve repeat by repeat ({repeats} each, "
                        "alternating which goes first); `solved` by the error re-measured "
                        f"here. uptime before: `{uptime_before}`; after: `{uptime_after}`.")  # fmt: skip
    taus = np.logspace(0, 3, 200)
    curves = {tol: profile(rows, solvers, tol, taus) for tol in TOLERANCES}
    date = subprocess.run(["date"], capture_output=True, text=True).stdout.strip()
    where = machine("the solvers are sequential; shared with other agents while measured")
    args.out.mkdir(parents=True, exist_ok=True)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with (args.out / "fclib_profile.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=keys)
        writer.writeheader()
        writer.writerows([{k: r.get(k, "") for k in keys} for r in rows])
    plot(curves, taus, args.out / "fclib_profile.png",
         f"{date}; {where}; medians over {repeats} repeat(s); cap {cap} sweeps")  # fmt: skip
    summary = []
    for tol in TOLERANCES:
        for solver in solvers:
            mine = [r for r in rows if r["tol"] == tol and r["solver"] == solver]
            curve = curves[tol][solver]
            at = {tau: float(curve[np.searchsorted(taus, tau)]) for tau in (1.0, 2.0, 10.0)}
            summary.append({
                "tol": tol, "solver": solver, "solved": f"{sum(r['solved'] for r in mine)}/{len(mine)}",
                "ρ(1) best": at[1.0], "ρ(2)": at[2.0], "ρ(10)": at[10.0],
                "total time [s]": float(sum(r["time"] for r in mine)),
                "median sweeps (solved)": float(np.median([r["sweeps"] for r in mine if r["solved"]]))
                if any(r["solved"] for r in mine) else float("nan"),
            })  # fmt: skip
    ratios = []
    if "Siconos NSGS" in solvers:
        # The measure: workbench (default) time over Siconos's, on the problems both
        # solve; and on each of the five largest problems (by contacts).
        largest = sorted({(r["nc"], r["problem"]) for r in rows}, reverse=True)[:5]
        for tol in TOLERANCES:
            by = {(r["problem"], r["solver"]): r for r in rows if r["tol"] == tol}
            both = {r["problem"] for r in rows}
            shared = [n for n in sorted(both)
                      if by[(n, "default")]["solved"] and by[(n, "Siconos NSGS")]["solved"]]  # fmt: skip
            # CPU time beside the wall time: the machine is shared, the wall time waits for
            # a core; both solvers are single-threaded.
            for measure, what in (("time", ""), ("cpu", ", CPU time")):
                ratio = {
                    n: by[(n, "default")][measure] / by[(n, "Siconos NSGS")][measure]
                    for n in set(shared) | {name for _, name in largest}
                }
                big = "; ".join(f"{name} {ratio[name]:.2f}" for _, name in largest)
                ratios.append(
                    f"- tolerance {tol:g}{what}: median workbench/Siconos "
                    f"{np.median([ratio[n] for n in shared]):.2f} over the {len(shared)} problems "
                    f"both solve; five largest: {big}"
                )
    detail = []
    for r in rows:
        detail.append({"problem": r["problem"], "tol": r["tol"], "solver": r["solver"],
                       "sweeps": r["sweeps"], "error": r["error"], "solved": r["solved"],
                       "time [ms]": r["time"] * 1e3, "CPU [ms]": r.get("cpu", float("nan")) * 1e3,
                       "setup [ms]": r.get("setup", float("nan")) * 1e3,
                       "load": r.get("load", float("nan"))})  # fmt: skip
    text = [
        "", f"## FCLIB performance profile (`benchmarks/bench_fclib_profile.py --size {args.size}`), {date}",
        "", f"Machine: {where}. {len(paths)} problems, tolerances {TOLERANCES}, at most {cap} "
        f"sweeps (iterations), from r = 0; times are medians over {repeats} repeat(s) (a "
        f"solve longer than {LONG:g} s timed once). "
        f"{siconos_note} ρ(τ): fraction of the problems solved within τ × the best time.",
        "", markdown_table(summary), "", *ratios, "", "Plot: `fclib_profile.png`; every run in "
        "`fclib_profile.csv` / below.", "", "<details><summary>every run</summary>", "",
        markdown_table(detail), "", "</details>", "",
    ]  # fmt: skip
    (args.out / "fclib_profile.md").write_text("\n".join(text))
    (args.out / "fclib_profile.json").write_text(json.dumps(
        {"uptime": [uptime_before, uptime_after], "rows": rows}, default=float, indent=0))  # fmt: skip
    print("\n".join(text[:8]))
    if not args.no_append:
        append_results(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
