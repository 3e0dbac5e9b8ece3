"""NSCD mechanics: cost of a Gauss–Seidel sweep, and wall time per simulated second.

    python benchmarks/bench_nscd.py [--quick] [--repeats K] [--no-record]

1. **Sweep cost**, in ns per contact per sweep, on settled beds: the flagship's committed
   2D packed state (1000 particles) and a 3D bed deposited here from ``punch_3d``. Steps of
   a fixed sweep count (a tolerance never met, the cap at 200), the time in the sweeps
   as each step reports it (``StepReport.sweep_time``, ``sweep_cpu_time``: measured from
   outside the kernel, no kernel swapped), wall and CPU, median over repeats.
2. **Wall time per simulated second** at Δt = 10⁻³ s and the case's solver tolerance, of
   the 2D flagship (settling from the loose packing, then the punch) and of the 3D box of
   ``punch_3d`` (about 2000 spheres), each phase apart, with sweeps per step and contacts.

Compile time (first calls of every kernel, from the numba cache when present) is reported
apart. Results are appended to benchmarks/RESULTS.md unless --no-record.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common import append_results, machine, markdown_table  # noqa: E402

from cases import CASES_DIR, load_case  # noqa: E402
from dem.build import build_scene  # noqa: E402
from dem.detection import Detector  # noqa: E402
from dem.nscd import NscdParameters, nscd_step  # noqa: E402
from dem.simulation import Simulation  # noqa: E402


def warm_up() -> float:
    """Compile (or load from the cache) every kernel on a tiny scene; returns seconds."""
    started = time.perf_counter()
    for name, count in (("punch_2d", 30), ("punch_3d", 30)):
        case = load_case(
            CASES_DIR / f"{name}.toml", ["particles.initial=loose", f"particles.count={count}"]
        )
        simulation = Simulation(case, build_scene(case))
        simulation.advance("warm-up", drive_punch=False, limit=0.01)
    return time.perf_counter() - started


def sweep_cost(scene, repeats: int, sweeps: int = 200) -> tuple[float, float, int]:
    """Median ns per contact per sweep on a settled scene (wall, CPU), and the contact count.

    Measured from outside the kernel: each step runs exactly ``sweeps`` sweeps (a tolerance
    no sweep meets, the cap at ``sweeps``) and reports the time its solves spent in the
    sweeps (:attr:`dem.nscd.StepReport.sweep_time`, ``sweep_cpu_time``)."""
    case_alert = 1e-4
    detector = Detector(scene.dim, scene.box, case_alert, 5e-4)
    settle = NscdParameters(dt=1e-3, alert_distance=case_alert, tolerance=1e-4, drive_punch=False,
                            finisher="none")  # fmt: skip
    for _ in range(3):
        nscd_step(scene, detector, settle)
    timed = replace(settle, tolerance=1e-300, max_iterations=sweeps)
    walls: list[float] = []
    cpus: list[float] = []
    contacts = 0
    for _ in range(repeats):
        report = nscd_step(scene, detector, timed)
        contacts = report.solved
        per = 1e9 / max(report.iterations, 1) / max(contacts, 1)
        walls.append(report.sweep_time * per)
        cpus.append(report.sweep_cpu_time * per)
    return statistics.median(walls), statistics.median(cpus), contacts


def phase_rows(case_name: str, overrides: list[str]) -> list[dict]:
    case = load_case(CASES_DIR / f"{case_name}.toml", ["particles.initial=loose", *overrides])
    scene = build_scene(case)
    simulation = Simulation(case, scene)
    simulation.run()
    rows = []
    for phase in simulation.phases:
        rows.append(
            {
                "case": case_name,
                "N": scene.bodies.count,
                "phase": phase.name,
                "steps": phase.steps,
                "simulated [s]": phase.simulated_time,
                "wall [s]": phase.wall_time,
                "wall per simulated s": phase.wall_time / max(phase.simulated_time, 1e-12),
                "sweeps/step": phase.sweeps_per_step,
                "unconverged": phase.unconverged,
                "contacts": phase.contacts,
                "at rest": phase.at_rest,
            }
        )
    return rows, simulation


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="small beds (a smoke run of the script)"
    )
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()

    compile_seconds = warm_up()
    print(f"compile / cache load of the kernels: {compile_seconds:.2f} s")

    count_2d = 200 if args.quick else 1000
    count_3d = 600 if args.quick else 2000  # fewer spheres leave a sparse floor layer that rolls on
    rows_2d, simulation_2d = phase_rows("punch_2d", [f"particles.count={count_2d}"])
    rows_3d, simulation_3d = phase_rows("punch_3d", [f"particles.count={count_3d}"])
    mechanics_rows = rows_2d + rows_3d
    print(markdown_table(mechanics_rows))

    sweep_rows = []
    for label, simulation in (("2D", simulation_2d), ("3D", simulation_3d)):
        wall, cpu, contacts = sweep_cost(simulation.scene, args.repeats)
        sweep_rows.append({"bed": label, "particles": simulation.scene.bodies.count, "contacts": contacts,
                           "wall ns per contact-sweep (median)": wall,
                           "CPU ns per contact-sweep (median)": cpu})  # fmt: skip
    print(markdown_table(sweep_rows))

    if args.no_record:
        return
    date = subprocess.run(["date"], capture_output=True, text=True).stdout.strip()
    text = [
        "",
        f"## NSCD mechanics (`benchmarks/bench_nscd.py{' --quick' if args.quick else ''}`), {date}",
        "",
        f"Machine: {machine()}. Sweep cost: median over {args.repeats} steps of",
        "200 sweeps each (the time the steps report in their sweeps), on the bed left by",
        "the run below at rest under the punch. Run rows: one run each (a deposition is not",
        "repeatable in seconds), the",
        "case's defaults (Δt = 1e-3 s, tolerance 1e-4, cap 6000 sweeps a step), loose start.",
        f"Compile time of all kernels (warm-up, numba cache as found): {compile_seconds:.2f} s.",
        "",
        markdown_table(sweep_rows),
        "",
        markdown_table(mechanics_rows),
        "",
    ]
    append_results(text)


if __name__ == "__main__":
    main()
