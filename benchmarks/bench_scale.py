"""Scale: a 3D deposition of 10³–10⁵ spheres, stepped by the default NSCD solver.

    python benchmarks/bench_scale.py [--sizes N ...] [--steps K] [--wall-limit S]
                                     [--scene widened|deep_bed] [--out DIR] [--record]

Scenes (built from a seed, nothing fetched):

* ``widened`` (default): ``punch_3d``'s deposition (steel spheres of 1–2 mm, its materials,
  contact laws, Δt and solver defaults, heat off, no punch) with ``particles.count = N``
  and the box widened in x and y by √(N/2000) at the same height, so every N deposits a
  bed of the same depth (about 20 mm): the sweeps a step stay comparable across N, and the
  cost per contact-sweep can be compared;
* ``deep_bed``: ``bench_deep_bed.deep_bed_case`` (spheres of 6.4 mm; N = 8800 is the
  issue's 0.105 × 0.1 m bed, 0.22 m deep).

Each size runs in its own child process (so its peak resident memory, ``ru_maxrss``, is its
own), one after the other. Per size: the set-up time (build and the first step, which
loads or compiles the kernels), then ``--steps`` steps (or fewer if ``--wall-limit`` is
reached): wall and CPU time a step (median, mean), sweeps a step (mean, 95th percentile,
steps at the cap ``mechanics.max_iterations``), solved contacts a step, and the cost of a
contact-sweep, ns = Σ sweep_time / Σ (sweeps × solved contacts) over the steps (wall and
process CPU, from :attr:`dem.nscd.StepReport.sweep_time` and ``sweep_cpu_time``: the
kernel's time only, measured from outside it), beside the whole step's CPU per
contact-sweep. Writes ``DIR/scale_<scene>_<N>.json`` (per-step arrays included,
rewritten every 10 steps so a cut run leaves its steps) and ``DIR/scale_<scene>.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from common import append_results, machine, markdown_table  # noqa: E402

#: punch_3d's particle count and box (m), the widened scene's reference.
BASE_COUNT, BASE_WIDTH = 2000, 0.05


def scale_case(scene: str, count: int):
    """The case of ``scene`` with ``count`` spheres (see the module docstring)."""
    from bench_deep_bed import deep_bed_case

    from cases import CASES_DIR, load_case

    if scene == "deep_bed":
        if count == 8800:
            return deep_bed_case(8800, 0.105, 0.1)
        # The same depth as the 8800 bed: its footprint scaled with the count.
        side = math.sqrt(count / 8800 * 0.105 * 0.1)
        return deep_bed_case(count, side, side)
    width = BASE_WIDTH * math.sqrt(count / BASE_COUNT)
    overrides = [
        f"particles.count={count}",
        f"box.size=[{width:.5f}, {width:.5f}, 0.12]",
        "heat.enabled=false",
        "run.duration=0",
    ]
    return load_case(CASES_DIR / "punch_3d.toml", overrides)


def rss_mb() -> float:
    """Resident memory now [MB] (Linux /proc)."""
    with open("/proc/self/statm") as file:
        pages = int(file.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def run_one(scene_name: str, count: int, steps: int, wall_limit: float, out: Path) -> dict:
    """Deposit ``count`` spheres for up to ``steps`` steps in this process; the record."""
    from bench_deep_bed import parameters_of, start

    from dem.nscd import nscd_step

    record: dict = {"scene": scene_name, "N": count, "started": f"{datetime.now(UTC):%H:%M:%S}"}
    path = out / f"scale_{scene_name}_{count}.json"
    record["rss after import [MB]"] = rss_mb()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    case = scale_case(scene_name, count)
    scene, detector = start(case)
    params = parameters_of(case)
    record["build wall [s]"] = time.perf_counter() - wall0
    nscd_step(scene, detector, params)  # loads (or compiles) the kernels, builds the table
    record["setup wall [s]"] = time.perf_counter() - wall0
    record["setup CPU [s]"] = time.process_time() - cpu0
    record["cap"] = params.max_iterations
    record["box [m]"] = [float(x) for x in scene.box]
    series = {name: [] for name in ("wall", "cpu", "sweeps", "solved", "candidates",
                                    "sweep_wall", "sweep_cpu", "converged", "violation")}  # fmt: skip
    started = time.perf_counter()
    for k in range(steps):
        wall, cpu = time.perf_counter(), time.process_time()
        report = nscd_step(scene, detector, params)
        series["wall"].append(time.perf_counter() - wall)
        series["cpu"].append(time.process_time() - cpu)
        series["sweeps"].append(int(report.iterations))
        series["solved"].append(int(report.solved))
        series["candidates"].append(int(report.candidates))
        series["sweep_wall"].append(float(report.sweep_time))
        series["sweep_cpu"].append(float(report.sweep_cpu_time))
        series["converged"].append(bool(report.converged))
        series["violation"].append(float(report.violation))
        last = k + 1 == steps or time.perf_counter() - started > wall_limit
        if (k + 1) % 10 == 0 or last:
            record.update(summarise(series, params.max_iterations))
            record["series"] = series
            record["peak RSS [MB]"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            record["bed top [m]"] = float(
                np.max(scene.bodies.position[:, -1] + scene.bodies.radius)
            )
            path.write_text(json.dumps(record), encoding="utf-8")
            print(f"N={count} step {k + 1}: {record['wall/step median [s]']:.3f} s wall a step, "
                  f"{record['sweeps/step mean']:.0f} sweeps a step, "
                  f"{record['solved/step mean']:.0f} solved", flush=True)  # fmt: skip
        if last:
            break
    return record


def summarise(series: dict, cap: int) -> dict:
    """The summary numbers of the per-step series."""
    sweeps = np.asarray(series["sweeps"])
    solved = np.asarray(series["solved"])
    work = float(np.sum(sweeps * solved))  # contact-sweeps
    return {
        "steps": len(sweeps),
        "wall [s]": float(np.sum(series["wall"])),
        "CPU [s]": float(np.sum(series["cpu"])),
        "wall/step median [s]": float(np.median(series["wall"])),
        "CPU/step median [s]": float(np.median(series["cpu"])),
        "CPU/step mean [s]": float(np.mean(series["cpu"])),
        "sweeps/step mean": float(sweeps.mean()),
        "sweeps p95": float(np.percentile(sweeps, 95)),
        "at cap": int(np.count_nonzero(sweeps >= cap)),
        "unconverged": int(np.count_nonzero(~np.asarray(series["converged"]))),
        "max violation [m/s]": float(np.max(series.get("violation", [math.nan]))),
        "solved/step mean": float(solved.mean()),
        "solved max": int(solved.max()),
        "sweep kernel wall [ns/contact-sweep]": float(np.sum(series["sweep_wall"])) / work * 1e9
        if work else math.nan,
        "sweep kernel CPU [ns/contact-sweep]": float(np.sum(series["sweep_cpu"])) / work * 1e9
        if work else math.nan,
        "step CPU [ns/contact-sweep]": float(np.sum(series["cpu"])) / work * 1e9
        if work else math.nan,
        "sweep kernel share of step CPU": float(np.sum(series["sweep_cpu"]) / np.sum(series["cpu"])),
    }  # fmt: skip


ROW_KEYS = ("N", "steps", "setup wall [s]", "max violation [m/s]", "wall/step median [s]",
            "CPU/step median [s]",
            "CPU/step mean [s]", "sweeps/step mean", "sweeps p95", "at cap", "unconverged",
            "solved/step mean", "solved max", "sweep kernel CPU [ns/contact-sweep]",
            "sweep kernel wall [ns/contact-sweep]", "step CPU [ns/contact-sweep]",
            "sweep kernel share of step CPU", "peak RSS [MB]")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", type=int, default=[1000, 10_000])
    parser.add_argument("--scene", choices=("widened", "deep_bed"), default="widened")
    parser.add_argument("--steps", type=int, default=520, help="steps of 1 ms (punch_3d: 520)")
    parser.add_argument("--wall-limit", type=float, default=math.inf,
                        help="stop a size's stepping after this many seconds wall")  # fmt: skip
    parser.add_argument("--out", type=Path, default=Path("bench-results/scale"))
    parser.add_argument("--record", action="store_true", help="append to benchmarks/RESULTS.md")
    parser.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.child is not None:
        run_one(args.scene, args.child, args.steps, args.wall_limit, args.out)
        return 0
    rows = []
    for count in args.sizes:
        wall, cpu = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
        command = [sys.executable, __file__, "--child", str(count), "--scene", args.scene,
                   "--steps", str(args.steps), "--wall-limit", str(args.wall_limit),
                   "--out", str(args.out)]  # fmt: skip
        subprocess.run(command, check=True)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        record = json.loads((args.out / f"scale_{args.scene}_{count}.json").read_text("utf-8"))
        record["process wall [s]"] = time.perf_counter() - wall
        record["process CPU [s]"] = (after.ru_utime + after.ru_stime) - (
            cpu.ru_utime + cpu.ru_stime
        )
        rows.append({key: record.get(key) for key in (*ROW_KEYS, "process wall [s]",
                                                       "process CPU [s]")})  # fmt: skip
    with open("/proc/loadavg") as file:
        load = " ".join(file.read().split()[:3])
    header = [
        f"## Scale, `bench_scale.py --scene {args.scene} --sizes "
        f"{' '.join(map(str, args.sizes))} --steps {args.steps}`",
        "",
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC; {machine()}; load average at the end {load}; "
        "each size in its own process, one after the other.",
        "",
    ]
    text = "\n".join([*header, markdown_table(rows), ""])
    (args.out / f"scale_{args.scene}.md").write_text(text, encoding="utf-8")
    print(text)
    if args.record:
        append_results([*header, markdown_table(rows), ""])
    return 0


if __name__ == "__main__":
    sys.exit(main())
