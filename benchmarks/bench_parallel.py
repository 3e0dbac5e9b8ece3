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
Every timed call starts from a copy of the same state and the settings alternate within
each repeat. The machine is shared: a speed-up is wall(1 thread) / wall(2 threads) in the
same run, and CPU time beside it says whether the second thread found a core.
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


def timed(function) -> tuple[float, float, object]:
    """Wall and CPU seconds of one call of ``function()``, and its result."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = function()
    return time.perf_counter() - wall, time.process_time() - cpu, result


#: (label, NscdParameters.parallel, threads)
SETTINGS = (
    ("serial, table order", False, 1),
    ("slabs", True, 1),
    ("slabs", True, 2),
)


def measure(count: int, repeats: int) -> list[dict]:
    """The rows of one size N: every timed call starts from a copy of the same state, and
    the settings alternate within each repeat (a step's cost depends on the state, and a
    shared machine's speed drifts: neither may pass for a setting's difference)."""
    scene = dense_scene(3, count)
    detector = Detector(3, scene.box, ALERT, SKIN)
    base = NscdParameters(
        dt=1e-3, alert_distance=ALERT, tolerance=1e-300, max_iterations=SWEEPS,
        drive_punch=False, finisher="none",  # the sweep kernels alone
    )  # fmt: skip
    nscd_step(scene, detector, base)  # the table built, impulses warm
    solved = nscd_step(scene, detector, base).solved
    start = copy.deepcopy((scene, detector))
    per = 1e9 / (SWEEPS * max(solved, 1))
    steps = {setting: [] for setting in SETTINGS}
    rebuilds = {1: [], 2: []}
    saved = dem.detection.SERIAL_REBUILD_PARTICLES
    dem.detection.SERIAL_REBUILD_PARTICLES = 0  # measure the pool at every size
    try:
        for repeat in range(repeats + 1):  # the first round compiles / loads, untimed
            for setting in SETTINGS:
                numba.set_num_threads(setting[2])
                twin, twin_detector = copy.deepcopy(start)
                params = replace(base, parallel=setting[1])
                measured = timed(lambda p=params, s=twin, d=twin_detector: nscd_step(s, d, p))
                if repeat:
                    steps[setting].append(measured)
            for threads in (1, 2):
                numba.set_num_threads(threads)
                twin, twin_detector = copy.deepcopy(start)
                measured = timed(
                    lambda s=twin, d=twin_detector: d.rebuild(s.bodies, s.walls, s.punch)
                )
                if repeat:
                    rebuilds[threads].append((*measured[:2], twin_detector.table.count))
    finally:
        dem.detection.SERIAL_REBUILD_PARTICLES = saved
    rows = []
    nan = float("nan")
    for setting in SETTINGS:
        label, parallel, threads = setting
        numba.set_num_threads(threads)
        # One step to the default tolerance from the same state: does the setting's order
        # need more sweeps?
        twin, twin_detector = copy.deepcopy(start)
        converged = nscd_step(
            twin, twin_detector,
            replace(base, parallel=parallel, tolerance=TOLERANCE, max_iterations=20_000),
        ).iterations  # fmt: skip
        runs = steps[setting]
        sweep_wall = statistics.median(r.sweep_time for _, _, r in runs)
        rows.append({"N": count, "part": "NSCD step", "setting": label, "threads": threads,
                     "wall [ms]": statistics.median(w for w, _, _ in runs) * 1e3,
                     "CPU [ms]": statistics.median(c for _, c, _ in runs) * 1e3,
                     "sweep wall [ms]": sweep_wall * 1e3,
                     "sweep CPU [ms]": statistics.median(r.sweep_cpu_time for _, _, r in runs) * 1e3,
                     "sweep wall/contact-sweep [ns]": sweep_wall * per,
                     "contacts": solved, f"sweeps to {TOLERANCE:g}": converged})  # fmt: skip
    for threads in (1, 2):
        runs = rebuilds[threads]
        rows.append({"N": count, "part": "rebuild", "setting": "prange", "threads": threads,
                     "wall [ms]": statistics.median(w for w, _, _ in runs) * 1e3,
                     "CPU [ms]": statistics.median(c for _, c, _ in runs) * 1e3,
                     "sweep wall [ms]": nan, "sweep CPU [ms]": nan,
                     "sweep wall/contact-sweep [ns]": nan, "contacts": runs[0][2],
                     f"sweeps to {TOLERANCE:g}": nan})  # fmt: skip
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
