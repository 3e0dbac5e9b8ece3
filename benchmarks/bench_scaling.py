"""Cost per particle and per contact as N grows: detection, an NSCD step, a thermal step.

    python benchmarks/bench_scaling.py [--size tiny|quick|full] [--out DIR] [--repeats R]
                                       [--no-append]

Sizes (``full``): detection 10³–10⁵ in 2D and 3D (``bench_detection.measure``, its loose
packing and box punch); an NSCD step and a thermal step 10³–10⁵ in 2D and 10³–5·10⁴ in
3D, on a dense jittered packing of nearly equal steel spheres (radii 1–1.01 mm, row gaps
below the 0.1 mm alert distance, so most neighbours are contacts) under gravity:

* NSCD step: :func:`dem.nscd.nscd_step` with 50 sweeps (tolerance 1e-30, cap 50, so every
  size does the same work per contact; the sweeps done are reported, since a sweep that
  changes nothing ends the solve), detection included; median over repeats;
* thermal step: one explicit step and one backward-Euler step (SuperLU factorisation
  apart) on the network of the contacts, every contact conducting (H uniform in
  0.5–1.5 mW/K);
* memory: bytes per particle of the bodies, the candidate table, the detector's buffers
  and the heat network's matrix (``nbytes`` of their arrays).

The exponent p of time ∝ N^p is fitted (least squares on log–log) for each series: p = 1
is O(N). Writes ``DIR/scaling.csv``, ``scaling.md`` and ``scaling.png``.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests"))

import bench_detection  # noqa: E402
from common import append_results, machine, markdown_table, save_figure  # noqa: E402
from mechanics_scenes import scene_of  # noqa: E402

from dem.contacts import SPHERE_SPHERE  # noqa: E402
from dem.detection import Detector  # noqa: E402
from dem.nscd import NscdParameters, nscd_step  # noqa: E402
from dem.packing import loose_packing  # noqa: E402
from dem.thermal import HeatNetwork, TemperatureSchedule, ThermalParameters, ThermalStepper  # noqa: E402

ALERT, SKIN = 1e-4, 5e-4  # m, the flagship's
#: The timer: CPU time of the process (all its threads) by default. On a machine shared by
#: many processes the wall time mostly measures the waiting for a core, which grows with
#: the length of the measured call and bends every curve; CPU time does not (``--clock``).
CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}
clock = CLOCKS["cpu"]
SWEEPS = 50
SIZES = {
    "tiny": {"detection": {2: (1000, 3000), 3: (1000, 3000)}, "step": {2: (1000, 3000), 3: (1000, 3000)}},
    "quick": {"detection": {2: (1000, 10_000), 3: (1000, 10_000)},
              "step": {2: (1000, 10_000), 3: (1000, 10_000)}},
    "full": {"detection": {2: (1000, 10_000, 100_000), 3: (1000, 10_000, 100_000)},
             "step": {2: (1000, 10_000, 100_000), 3: (1000, 10_000, 50_000)}},
}  # fmt: skip


def dense_scene(dim: int, count: int, seed: int = 3):
    """A packing of nearly equal spheres whose row gaps are below the alert distance."""
    lattice = 2.0 * 1.01e-3 * 1.02
    side = (count ** (1.0 / dim) + 2) * lattice
    box = np.full(dim, side)
    position, radius = loose_packing(count, 1e-3, 1.01e-3, box, seed=seed, margin=0.02)
    return scene_of(position, radius, box)


def nbytes(obj, names) -> int:
    return sum(getattr(obj, name).nbytes for name in names)


def step_row(dim: int, count: int, repeats: int) -> dict:
    scene = dense_scene(dim, count)
    detector = Detector(dim, scene.box, ALERT, SKIN)
    parameters = NscdParameters(dt=1e-3, alert_distance=ALERT, tolerance=1e-30,
                                max_iterations=SWEEPS, drive_punch=False,
                                finisher="none")  # fmt: skip
    nscd_step(scene, detector, parameters)  # the table built, impulses warm
    samples, reports = [], []
    for _ in range(repeats):
        started = clock()
        reports.append(nscd_step(scene, detector, parameters))
        samples.append(clock() - started)
    nscd = statistics.median(samples)
    solved = reports[-1].solved
    # The cap is 50 but NSGS stops early when a sweep changes nothing at all (a residual of
    # exactly 0, e.g. every contact open): count the sweeps done.
    sweeps = statistics.median(report.iterations for report in reports)
    table = scene.candidates
    pairs = table.kind == SPHERE_SPHERE
    rng = np.random.default_rng(0)
    conductance = np.where(table.gap <= ALERT, rng.uniform(0.5e-3, 1.5e-3, table.count), 0.0)
    conducting = int(np.count_nonzero(conductance))
    network = HeatNetwork(scene, conductance, np.full(count, 1e-5))
    schedules = [TemperatureSchedule(293.15, 293.15)] * scene.walls.count
    scene.bodies.temperature[:] = rng.uniform(293.0, 400.0, count)
    explicit = ThermalStepper(scene, ThermalParameters("explicit"), schedules, None, 293.15)
    limit = network.explicit_limit()
    samples = []
    for _ in range(repeats):
        started = clock()
        explicit.step(network, 0.5 * limit)  # one sub-step
        samples.append(clock() - started)
    explicit_time = statistics.median(samples)
    implicit = ThermalStepper(scene, ThermalParameters("backward_euler"), schedules, None, 293.15)
    started = clock()
    implicit.step(network, 1.0)
    factorise = clock() - started
    samples = []
    for _ in range(repeats):
        started = clock()
        implicit.step(network, 1.0)
        samples.append(clock() - started)
    implicit_time = statistics.median(samples)
    bodies = scene.bodies
    body_names = ("position", "velocity", "spin", "radius", "material", "mass", "inertia",
                  "temperature", "heat_capacity")  # fmt: skip
    table_names = ("kind", "candidate", "antagonist", "gap", "normal", "point", "impulse", "status")
    matrix = network.matrix
    memory = {
        "bodies [B/particle]": nbytes(bodies, body_names) / count,
        "table [B/particle]": nbytes(table, table_names) / count,
        "detector [B/particle]": detector.nbytes / count,
        "heat matrix [B/particle]": (
            matrix.data.nbytes + matrix.indices.nbytes + matrix.indptr.nbytes
        )
        / count,  # fmt: skip
    }
    return {
        "dim": dim, "N": count, "candidates": table.count, "solved": solved,
        "sphere pairs": int(pairs.sum()), "conducting": conducting,
        "NSCD step [ms]": nscd * 1e3, "NSCD [ns/particle]": nscd / count * 1e9,
        "sweeps": sweeps,
        "NSCD [ns/contact/sweep]": nscd / max(solved, 1) / max(sweeps, 1) * 1e9,
        "explicit step [ns/contact]": explicit_time / conducting * 1e9,
        "BE factorisation [ms]": factorise * 1e3,
        "BE step [ns/particle]": implicit_time / count * 1e9,
        **memory,
        "memory total [B/particle]": sum(memory.values()),
    }  # fmt: skip


def detection_row(dim: int, count: int, repeats: int) -> dict:
    r = bench_detection.measure(dim, count, repeats)
    return {"dim": dim, "N": count, "candidates/N": r["candidates"],
            "rebuild [ns/particle]": r["rebuild"] / count * 1e9,
            "update [ns/particle]": r["update"] / count * 1e9,
            "step [ns/particle]": r["step"] / count * 1e9,
            "detector [B/particle]": r["detector_bytes"],
            "table [B/particle]": r["table_bytes"]}  # fmt: skip


def exponent(rows: list[dict], key: str, per: str | None = None) -> float:
    """p in (cost ∝ N^p), cost = key × (per or N)/1e9 (the columns are per unit)."""
    n = np.array([r["N"] for r in rows], dtype=float)
    units = np.array([r[per] if per else r["N"] for r in rows], dtype=float)
    cost = np.array([r[key] for r in rows]) * units
    return float(np.polyfit(np.log(n), np.log(cost), 1)[0]) if len(rows) > 1 else float("nan")


def plot(detection: list[dict], steps: list[dict], path: Path, note: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for dim in (2, 3):
        mine = [r for r in detection if r["dim"] == dim]
        for key in ("rebuild [ns/particle]", "step [ns/particle]"):
            axes[0].plot([r["N"] for r in mine], [r[key] for r in mine], "o-",
                         label=f"{dim}D detection {key.split()[0]}")  # fmt: skip
        mine = [r for r in steps if r["dim"] == dim]
        for key in ("NSCD [ns/particle]", "BE step [ns/particle]"):
            axes[1].plot([r["N"] for r in mine], [r[key] for r in mine], "o-",
                         label=f"{dim}D {key.split(' [')[0]}")  # fmt: skip
        axes[1].plot([r["N"] for r in mine],
                     [r["explicit step [ns/contact]"] * r["conducting"] / r["N"] for r in mine],
                     "s--", label=f"{dim}D explicit step")  # fmt: skip
    for ax, title in zip(axes, ("contact detection", f"NSCD step ({SWEEPS} sweeps) and thermal step"),
                         strict=True):  # fmt: skip
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("N particles")
        ax.set_ylabel("time per particle [ns] (flat = O(N))")
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    save_figure(figure, path, note)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=tuple(SIZES), default="full")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "scaling")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--clock", choices=tuple(CLOCKS), default="cpu")
    parser.add_argument("--no-append", action="store_true")
    args = parser.parse_args(argv)
    global clock
    clock = CLOCKS[args.clock]
    # bench_detection times with time.perf_counter: give it the same clock.
    bench_detection.time = type("Clock", (), {"perf_counter": staticmethod(clock)})
    sizes = SIZES[args.size]
    repeats = max(1, args.repeats)
    bench_detection.measure(2, 200, 1)  # compile / cache load before timing
    step_row(2, 300, 1)
    step_row(3, 300, 1)
    detection = [
        detection_row(d, n, max(5, repeats)) for d in (2, 3) for n in sizes["detection"][d]
    ]
    steps = []
    for dim in (2, 3):
        for n in sizes["step"][dim]:
            steps.append(step_row(dim, n, repeats))
            print(steps[-1], flush=True)
    fits = []
    for dim in (2, 3):
        mine = [r for r in detection if r["dim"] == dim]
        for key in ("rebuild [ns/particle]", "update [ns/particle]", "step [ns/particle]"):
            fits.append(
                {"dim": dim, "series": f"detection {key.split()[0]}", "p": exponent(mine, key)}
            )
        mine = [r for r in steps if r["dim"] == dim]
        fits.append(
            {
                "dim": dim,
                "series": f"NSCD step ({SWEEPS} sweeps)",
                "p": exponent(mine, "NSCD [ns/particle]"),
            }
        )
        fits.append(
            {
                "dim": dim,
                "series": "NSCD per contact-sweep",
                "p": exponent(mine, "NSCD [ns/contact/sweep]", "solved"),
            }
        )
        fits.append(
            {
                "dim": dim,
                "series": "explicit thermal step",
                "p": exponent(mine, "explicit step [ns/contact]", "conducting"),
            }
        )
        fits.append(
            {
                "dim": dim,
                "series": "backward-Euler step (factorised)",
                "p": exponent(mine, "BE step [ns/particle]"),
            }
        )
        fits.append(
            {
                "dim": dim,
                "series": "backward-Euler factorisation",
                "p": exponent(
                    [{**r, "f": r["BE factorisation [ms]"] * 1e6 / r["N"]} for r in mine], "f"
                ),
            }
        )
    # fmt: skip
    date = subprocess.run(["date"], capture_output=True, text=True).stdout.strip()
    where = machine("shared with other agents while measured")
    args.out.mkdir(parents=True, exist_ok=True)
    for name, rows in (
        ("scaling_detection", detection),
        ("scaling_steps", steps),
        ("scaling_fits", fits),
    ):
        with (args.out / f"{name}.csv").open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    note = f"{date}; {where}; {args.clock} time, medians over {repeats} repeats"
    plot(detection, steps, args.out / "scaling.png", note)
    text = [
        "", f"## Scaling with N (`benchmarks/bench_scaling.py --size {args.size}`), {date}", "",
        f"Machine: {where}. {'CPU' if args.clock == 'cpu' else 'Wall'} time "
        "(`--clock`; CPU time: all the process's threads, so detection's two numba threads "
        f"add up). Medians over {repeats} repeats (detection: "
        f"{max(5, repeats)}, as bench_detection). Detection: bench_detection's loose packing, "
        "radii 1–2 mm, box punch. Steps: a dense packing of radii 1–1.01 mm whose row gaps are "
        f"below the alert distance, under gravity; the NSCD step does exactly {SWEEPS} sweeps "
        "(detection included); thermal steps on every contact within the alert distance; "
        "backward Euler factorised once (SuperLU), then solves. Memory: `nbytes` of the arrays.",
        "", markdown_table(detection), "", markdown_table(steps), "",
        "Fitted exponents p of the total cost ∝ N^p (1 = O(N)):", "", markdown_table(fits), "",
        "Plot: `scaling.png`.", "",
    ]  # fmt: skip
    (args.out / "scaling.md").write_text("\n".join(text))
    print("\n".join(text))
    if not args.no_append:
        append_results(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
