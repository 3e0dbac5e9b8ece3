"""Both cores: the slab-parallel sweep and the parallel detection at 1 and 2 threads.

    python benchmarks/bench_parallel.py [--sizes N ...] [--repeats R] [--out DIR] [--record]

On bench_scaling's dense 3D packing (nearly equal spheres, most neighbours within the
alert distance) of N = 10³ … 10⁵ particles:

* **sweep**: one NSCD step with exactly 50 sweeps (tolerance 0), detection included, as
  (a) the serial sweep in table order (today's default), (b) the slab sweep
  (``dem.parallel_sweep``, ``NscdParameters.parallel``) on one and on two threads;
  besides the step, its time in the sweep kernel (``StepReport.sweep_time``,
  the slab sweep's partition and gathers included) and per contact per sweep [ns], and
  the sweeps the same step takes to the default tolerance 1e-4 in that setting's order;
* **rebuild**: a forced rebuild of the candidate table on one and on two threads (the
  detector's own rule runs rebuilds under ``SERIAL_REBUILD_PARTICLES`` on one thread; it
  is lifted here to measure both);

each the median over repeats of wall time and of the process's CPU time (all threads).
The machine is shared: a speed-up is wall(1 thread) / wall(2 threads) in the same run,
and CPU time beside it says whether the second thread found a core.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

import numba

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests"))

from bench_scaling import ALERT, SKIN, dense_scene  # noqa: E402
from common import append_results, machine, markdown_table  # noqa: E402

import dem.detection  # noqa: E402
from dem.detection import Detector  # noqa: E402
from dem.nscd import NscdParameters, nscd_step  # noqa: E402

SWEEPS = 50
#: The tolerance of the "sweeps to" column (NscdParameters' default).
TOLERANCE = 1e-4


def timed(function, repeats: int) -> tuple[float, float, list]:
    """Median wall and CPU seconds of ``function()`` over ``repeats`` calls, and its results."""
    walls, cpus, results = [], [], []
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        results.append(function())
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
    return statistics.median(walls), statistics.median(cpus), results


#: (label, NscdParameters.parallel, threads)
SETTINGS = (
    ("serial, table order", False, 1),
    ("slabs", True, 1),
    ("slabs", True, 2),
)


def measure(count: int, repeats: int) -> list[dict]:
    scene = dense_scene(3, count)
    detector = Detector(3, scene.box, ALERT, SKIN)
    base = NscdParameters(
        dt=1e-3, alert_distance=ALERT, tolerance=1e-300, max_iterations=SWEEPS,
        drive_punch=False,
    )  # fmt: skip
    nscd_step(scene, detector, base)  # the table built, impulses warm
    solved = nscd_step(scene, detector, base).solved
    start = copy.deepcopy((scene, detector))  # the state every setting's "sweeps to" starts from
    rows = []
    per = 1e9 / (SWEEPS * max(solved, 1))
    for label, parallel, threads in SETTINGS:
        numba.set_num_threads(threads)
        params = replace(base, parallel=parallel)
        nscd_step(scene, detector, params)  # compiled / loaded, and the pool started
        wall, cpu, reports = timed(lambda p=params: nscd_step(scene, detector, p), repeats)
        sweep_wall = statistics.median(r.sweep_time for r in reports)
        sweep_cpu = statistics.median(r.sweep_cpu_time for r in reports)
        # One step to the default tolerance from the same state for every setting: does
        # the setting's order need more sweeps?
        twin, twin_detector = copy.deepcopy(start)
        converged = nscd_step(
            twin, twin_detector, replace(params, tolerance=TOLERANCE, max_iterations=20_000)
        ).iterations
        rows.append({"N": count, "part": "NSCD step", "setting": label, "threads": threads,
                     "wall [ms]": wall * 1e3, "CPU [ms]": cpu * 1e3,
                     "sweep wall [ms]": sweep_wall * 1e3, "sweep CPU [ms]": sweep_cpu * 1e3,
                     "sweep wall/contact-sweep [ns]": sweep_wall * per,
                     "contacts": solved, f"sweeps to {TOLERANCE:g}": converged})  # fmt: skip
    saved = dem.detection.SERIAL_REBUILD_PARTICLES
    dem.detection.SERIAL_REBUILD_PARTICLES = 0  # measure the pool at every size
    try:
        for threads in (1, 2):
            numba.set_num_threads(threads)
            detector.rebuild(scene.bodies, scene.walls, scene.punch)
            wall, cpu, _ = timed(
                lambda: detector.rebuild(scene.bodies, scene.walls, scene.punch), repeats
            )
            nan = float("nan")
            rows.append({"N": count, "part": "rebuild", "setting": "prange", "threads": threads,
                         "wall [ms]": wall * 1e3, "CPU [ms]": cpu * 1e3,
                         "sweep wall [ms]": nan, "sweep CPU [ms]": nan,
                         "sweep wall/contact-sweep [ns]": nan,
                         "contacts": detector.table.count, f"sweeps to {TOLERANCE:g}": nan})  # fmt: skip
    finally:
        dem.detection.SERIAL_REBUILD_PARTICLES = saved
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="*", default=[1000, 10_000, 100_000])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path("bench-results/parallel"))
    parser.add_argument("--record", action="store_true")
    args = parser.parse_args(argv)
    threads = numba.get_num_threads()
    rows = []
    try:
        for count in args.sizes:
            rows += measure(count, args.repeats)
            print(markdown_table(rows[-len(SETTINGS) - 2 :]), flush=True)
    finally:
        numba.set_num_threads(threads)
    for row in rows:  # speed-up against the 1-thread row of the same part and setting
        ones = [r for r in rows if r["N"] == row["N"] and r["part"] == row["part"]
                and r["threads"] == 1 and (r["setting"] == row["setting"])]  # fmt: skip
        row["speed-up (wall)"] = ones[0]["wall [ms]"] / row["wall [ms]"] if ones else float("nan")
        serial = [r for r in rows if r["N"] == row["N"] and r["setting"] == SETTINGS[0][0]]
        row["sweep vs serial (wall)"] = serial[0]["sweep wall [ms]"] / row["sweep wall [ms]"]
    with open("/proc/loadavg") as file:
        load = " ".join(file.read().split()[:3])
    header = [
        "## Parallel sweep and detection, 1 and 2 threads (`benchmarks/bench_parallel.py`)",
        "",
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC; {machine()}; threading layer "
        f"{numba.threading_layer()}; load average {load} (shared machine); medians of "
        f"{args.repeats}; NSCD step with {SWEEPS} sweeps, detection included.",
        "",
    ]
    text = "\n".join(header + [markdown_table(rows), ""])
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "parallel.md").write_text(text, encoding="utf-8")
    print(text)
    if args.record:
        append_results(header + [markdown_table(rows), ""])
    return 0


if __name__ == "__main__":
    sys.exit(main())
