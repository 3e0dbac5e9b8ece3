"""Wall time of the main job, ``demfem compare punch_2d`` end to end, split into its parts.

Each run is a child process (``python -m coupling.cli compare punch_2d --report``) from the
committed packed state, so it pays what a user pays: imports, numba compilation (cold: an
empty numba cache) or cache loading (warm), the DEM (punching with the coupled heat, then
the frozen heating), the FEM (meshing and assembly, the march) and the report. The parts
come from the run's ``metrics.json`` timings; "start-up and compile" is the child's wall
time less those parts. Cold and warm runs alternate, so that the machine's load is shared
between them; medians over the repeats.

    python benchmarks/bench_compare.py [--repeats 3] [--heat 120] [--no-append]

Goals (issue 6): under 2 minutes from a cold start, under 1 minute warm.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import append_results, machine, markdown_table  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PARTS = ("dem_punching", "dem_heating", "fem_setup", "fem_march", "report")


def one_run(cache: str, out: Path, heat: float, report: bool) -> dict[str, float]:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache}
    command = [sys.executable, "-m", "coupling.cli", "compare", "punch_2d", "--out", str(out),
               "--force", "--set", f"heat.duration={heat}"]  # fmt: skip
    if report:
        command.append("--report")
    started = time.perf_counter()
    subprocess.run(command, cwd=ROOT, env=env, check=True, capture_output=True)
    total = time.perf_counter() - started
    timings = json.loads((out / "metrics.json").read_text())["timings"]
    parts = {part: float(timings.get(part, 0.0)) for part in PARTS}
    parts["start-up and compile"] = total - sum(parts.values())
    parts["total"] = total
    return parts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--heat", type=float, default=120.0, help="heating window [s]")
    parser.add_argument("--no-report", action="store_true", help="leave the report out")
    parser.add_argument("--no-append", action="store_true")
    args = parser.parse_args()
    runs: dict[str, list[dict]] = {"cold": [], "warm": []}
    with tempfile.TemporaryDirectory() as work:
        warm_cache = os.path.join(work, "warm-cache")
        one_run(warm_cache, Path(work) / "prime", args.heat, False)  # fills the warm cache
        for k in range(args.repeats):
            with tempfile.TemporaryDirectory() as cold_cache:
                runs["cold"].append(
                    one_run(cold_cache, Path(work) / f"cold{k}", args.heat, not args.no_report)
                )
            runs["warm"].append(
                one_run(warm_cache, Path(work) / f"warm{k}", args.heat, not args.no_report)
            )
            print(f"repeat {k + 1}: cold {runs['cold'][-1]['total']:.1f} s, "
                  f"warm {runs['warm'][-1]['total']:.1f} s", flush=True)  # fmt: skip
    rows = []
    for start, samples in runs.items():
        row = {"start": start}
        for key in samples[0]:
            row[f"{key} [s]"] = statistics.median(s[key] for s in samples)
        rows.append(row)
    table = markdown_table(rows)
    print(table)
    if not args.no_append:
        append_results([
            "", f"## `demfem compare punch_2d` end to end ({time.strftime('%Y-%m-%d')})", "",
            f"Machine: {machine('shared with other jobs while measured')}. "
            f"`benchmarks/bench_compare.py --repeats {args.repeats} --heat {args.heat:g}`: "
            "child processes from the committed packed state, cold (empty numba cache) and "
            "warm alternating; medians. Goals: < 120 s cold, < 60 s warm.", "", table, "",
        ])  # fmt: skip


if __name__ == "__main__":
    main()
