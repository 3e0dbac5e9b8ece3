"""Thermal DEM: cost of a thermal step, and the flagship's heating coupled and frozen.

    python benchmarks/bench_thermal.py [--quick] [--repeats K] [--no-record]

1. **Step cost** on 2D networks of 10³–10⁵ particles (a dense jittered lattice, every
   candidate within the alert distance conducting): an explicit step per contact, and an
   implicit (backward-Euler) step on a frozen network, factorisation apart; medians.
2. **The flagship** (`punch_2d` from its packed state: punching, then heating at 1000 °C):
   10 s of heating fully coupled (NSCD steps go on at Δt = 1 ms) and with the frozen fast
   path (its own step, 0.5 s), side by side: wall time per simulated second of each, and
   the largest difference of θ = (T − T_0)/(T_punch − T_0) at 10 s; then the frozen path
   alone over the full 120 s.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from common import append_results, machine, markdown_table  # noqa: E402

from cases import CASES_DIR, load_case  # noqa: E402
from dem.build import build_scene  # noqa: E402
from dem.detection import Detector  # noqa: E402
from dem.packing import loose_packing  # noqa: E402
from dem.run import Simulation  # noqa: E402
from dem.thermal import HeatNetwork, TemperatureSchedule, ThermalParameters, ThermalStepper  # noqa: E402

sys.path.insert(0, str(ROOT / "tests"))
from mechanics_scenes import scene_of  # noqa: E402


def network_scene(count: int):
    side = (np.sqrt(count) + 2) * 2.0e-3 * 1.05
    box = np.array([side, side])
    position, radius = loose_packing(count, 1e-3, 1e-3 * 1.01, box, seed=3, margin=0.02)
    scene = scene_of(position, radius, box)
    scene.candidates = Detector(2, box, 1e-4, 1e-4).update(scene.bodies, scene.walls, None)
    rng = np.random.default_rng(0)
    conductance = np.where(
        scene.candidates.gap <= 1e-4, rng.uniform(0.5e-3, 1.5e-3, scene.candidates.count), 0.0
    )
    scene.bodies.temperature[:] = rng.uniform(293.0, 400.0, count)
    return scene, conductance


def step_costs(count: int, repeats: int) -> dict:
    scene, conductance = network_scene(count)
    network = HeatNetwork(scene, conductance, np.full(count, 1e-5))
    contacts = int(np.count_nonzero(conductance))
    schedules = [TemperatureSchedule(293.15, 293.15)] * scene.walls.count
    explicit = ThermalStepper(scene, ThermalParameters("explicit"), schedules, None, 293.15)
    limit = network.explicit_limit()
    samples = []
    for _ in range(repeats):
        started = time.perf_counter()
        explicit.step(network, 0.5 * limit)  # one sub-step
        samples.append(time.perf_counter() - started)
    explicit_ns = statistics.median(samples) / contacts * 1e9
    implicit = ThermalStepper(scene, ThermalParameters("backward_euler"), schedules, None, 293.15)
    started = time.perf_counter()
    implicit.step(network, 1.0)  # factorises
    factorise = time.perf_counter() - started
    samples = []
    for _ in range(repeats):
        started = time.perf_counter()
        implicit.step(network, 1.0)
        samples.append(time.perf_counter() - started)
    return {
        "N": count,
        "contacts": contacts,
        "explicit step [ns/contact]": explicit_ns,
        "implicit factorisation [ms]": factorise * 1e3,
        "implicit step, factorised [ms]": statistics.median(samples) * 1e3,
        "implicit step [ns/particle]": statistics.median(samples) / count * 1e9,
    }


def flagship(duration: float, freeze: bool, dt: float) -> Simulation:
    case = load_case(
        CASES_DIR / "punch_2d.toml",
        [
            f"heat.duration={duration}",
            f"heat.freeze={'true' if freeze else 'false'}",
            f"heat.dt={dt}",
        ],
    )
    simulation = Simulation(case, build_scene(case))
    simulation.run()
    return simulation


def heating_row(label: str, simulation: Simulation, span: float) -> dict:
    phase = simulation.phases[-1]
    theta = (simulation.scene.bodies.temperature - simulation.case.particles.temperature) / span
    return {
        "heating": label,
        "simulated [s]": phase.simulated_time,
        "wall [s]": phase.wall_time,
        "wall per simulated s": phase.wall_time / phase.simulated_time,
        "max θ": float(theta.max()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--no-record", action="store_true")
    args = parser.parse_args()

    sizes = [1000, 10000] if args.quick else [1000, 10000, 100000]
    cost_rows = [step_costs(n, args.repeats) for n in sizes]
    print(markdown_table(cost_rows))

    heating = 1.0 if args.quick else 10.0
    coupled = flagship(heating, freeze=False, dt=1e-3)
    frozen = flagship(heating, freeze=True, dt=0.5)
    span = coupled.case.punch.temperature - coupled.case.particles.temperature
    theta = [
        (s.scene.bodies.temperature - s.case.particles.temperature) / span
        for s in (coupled, frozen)
    ]
    difference = float(np.max(np.abs(theta[0] - theta[1])))
    full = flagship(120.0, freeze=True, dt=0.5)
    rows = [
        heating_row("coupled, Δt = 1 ms", coupled, span),
        heating_row("frozen, Δt = 0.5 s", frozen, span),
        heating_row("frozen, full 120 s", full, span),
    ]
    print(markdown_table(rows))
    print(f"max |Δθ| coupled vs frozen at {heating} s: {difference:.3g}")
    if args.no_record:
        return
    date = subprocess.run(["date"], capture_output=True, text=True).stdout.strip()
    text = [
        "",
        f"## Thermal DEM (`benchmarks/bench_thermal.py{' --quick' if args.quick else ''}`), {date}",
        "",
        f"Machine: {machine()}. Step costs: medians over {args.repeats} steps, 2D dense lattice,",
        "backward Euler with SuperLU (factorised once, then solves). Flagship rows: one run each,",
        "from the packed state; the heating phase only (the punching before it is the same).",
        "",
        markdown_table(cost_rows),
        "",
        markdown_table(rows),
        "",
        f"Largest |Δθ| between the coupled and the frozen heating at {heating} s: {difference:.3g}.",
        "",
    ]
    append_results(text)


if __name__ == "__main__":
    main()
