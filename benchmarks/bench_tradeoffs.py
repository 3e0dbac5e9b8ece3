"""Run time against error for each knob that trades one for the other.

    python benchmarks/bench_tradeoffs.py [--size tiny|quick|full] [--out DIR]
                                         [--only KNOB ...] [--repeats R] [--no-append]

Knobs (each a table ``DIR/KNOB.csv`` / ``.md`` and a plot ``DIR/KNOB.png`` of error
against run time with the Pareto front marked; :mod:`tradeoff_study`):

* ``thermal_chain`` — the DEM thermal step Δt of the explicit, backward-Euler and
  Crank–Nicolson integrators (:mod:`dem.thermal`) on a chain of equal spheres, hot wall at
  one end, adiabatic at the other, against the exact solution of the chain's ODE
  (eigen-decomposition of its tridiagonal matrix, built here apart from dem.thermal, its
  eigenvalues checked against the closed form 4H/C sin²((2k−1)π/(2(2n+1)))).
* ``thermal_punch`` — the same on the flagship (``punch_2d`` from its packed state, the
  punch pressed in, network frozen): 20 s of heating (quick: 10 s) against Crank–Nicolson
  at Δt = 1 ms.
* ``nsgs`` — the NSCD solver's tolerance and sweep cap over the punching, against a
  tightly converged run (tolerance 1e-5, same sweep order and warm start: the code's);
  judged by θ after the heating that follows, with the spread of the contact forces.
* ``detection`` — the candidate table's skin and the alert distance over the punching:
  detection time, contacts missed against naive O(N²) detection at every step, and the
  largest overlap.
* ``fem`` — FEM element size and order and the coarse-graining width
  (:func:`coupling.compare.compare`), against the finest run.
* ``freeze`` — the frozen-mechanics fast path (``heat.freeze``, its step ``heat.dt``)
  against the fully coupled heating (``heat.freeze=false``).

``--size tiny`` is for the tests (seconds), ``quick`` for ``demfem bench --quick``.
Sections are appended to benchmarks/RESULTS.md unless ``--no-append``.
"""

from __future__ import annotations

import argparse
import copy
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from common import append_results  # noqa: E402
from tradeoff_study import Study, write_study  # noqa: E402

from cases import CASES_DIR, load_case  # noqa: E402
from dem.contacts import SPHERE_SPHERE, SPHERE_WALL  # noqa: E402
from dem.errors import RunError  # noqa: E402
from dem.thermal import HeatNetwork, TemperatureSchedule, ThermalParameters, ThermalStepper  # noqa: E402

SIZES = ("tiny", "quick", "full")
T_COLD, T_HOT = 293.15, 1273.15  # K: the flagship's bed and punch


def median_time(call, repeats: int):
    """(median wall time [s], last result) of ``repeats`` calls of ``call()``."""
    times, result = [], None
    for _ in range(repeats):
        started = time.perf_counter()
        result = call()
        times.append(time.perf_counter() - started)
    return statistics.median(times), result


# ---------------------------------------------------------------- thermal: chain
def chain_scene(count: int, radius: float = 1e-3):
    """``count`` touching steel spheres on a line from the left wall to the right one."""
    sys.path.insert(0, str(ROOT / "tests"))
    from mechanics_scenes import scene_of

    from dem.detection import Detector

    box = np.array([2.0 * radius * count, 10.0 * radius])
    x = radius * (1.0 + 2.0 * np.arange(count))
    position = np.stack([x, np.full(count, 5.0 * radius)], axis=1)
    scene = scene_of(position, radius, box)
    scene.candidates = Detector(2, box, 1e-5, 1e-5).update(scene.bodies, scene.walls, None)
    return scene


def chain_exact(count: int, conductance: float, capacity: float, times: np.ndarray):
    """θ (len(times), count) of the chain: C dT/dt = −A T + b, A = H·tridiag(−1, 2, −1)
    with the last row's diagonal H (adiabatic end), b = H T_hot e_0, T(0) = T_cold;
    θ = 1 − V exp(−Λt/C) Vᵀ 1."""
    a = conductance * (2.0 * np.eye(count) - np.eye(count, k=1) - np.eye(count, k=-1))
    a[-1, -1] = conductance
    eigenvalues, vectors = np.linalg.eigh(a / capacity)
    k = np.arange(1, count + 1)
    closed = 4.0 * conductance / capacity * np.sin((2 * k - 1) * np.pi / (2 * (2 * count + 1))) ** 2
    # The closed form of a Dirichlet–Neumann chain; eigh agrees to round-off (1e-10 relative).
    if not np.allclose(eigenvalues, np.sort(closed), rtol=1e-10, atol=0.0):
        raise RuntimeError("the chain's eigenvalues do not match their closed form")
    weights = vectors.T @ np.ones(count)
    decay = np.exp(-np.outer(times, eigenvalues))
    return 1.0 - (decay * weights) @ vectors.T


def knob_thermal_chain(size: str, repeats: int) -> Study:
    count = {"tiny": 20, "quick": 100, "full": 200}[size]
    conductance = 1e-3  # W/K, on every contact (the constant law's default)
    scene = chain_scene(count)
    capacity = float(scene.bodies.heat_capacity[0])
    tau = capacity / conductance
    t_end = 0.02 * count**2 * tau  # the front has crossed about a third of the chain
    theta_exact = chain_exact(count, conductance, capacity, np.array([t_end]))[0]
    table = scene.candidates
    live = (table.kind == SPHERE_SPHERE) | ((table.kind == SPHERE_WALL) & (table.antagonist == 0))
    if int(live.sum()) != count:  # count − 1 pairs and the left wall
        raise RuntimeError(f"chain of {count}: {int(live.sum())} conducting rows")
    network = HeatNetwork(scene, np.where(live, conductance, 0.0), np.zeros(count))
    limit = network.explicit_limit()  # C/(2H)
    walls = [TemperatureSchedule(T_HOT, T_HOT)] + [TemperatureSchedule(T_COLD, T_COLD)] * 3
    rows = []
    steps_list = {"tiny": (4, 16), "quick": (4, 16, 64, 256), "full": (4, 16, 64, 256, 1024)}[size]
    plan = [("backward_euler", t_end / s) for s in steps_list]
    plan += [("crank_nicolson", t_end / s) for s in steps_list]
    plan += [("explicit", limit / f) for f in {"tiny": (1, 4), "quick": (1, 2, 4, 8),
                                               "full": (1, 2, 4, 8, 16)}[size]]  # fmt: skip
    for integrator, dt in plan:
        parameters = ThermalParameters(integrator, safety=1.0)

        def run(integrator=integrator, dt=dt, parameters=parameters):
            scene.bodies.temperature[:] = T_COLD
            network.forget_factorisation()  # time the factorisation too (the solve caches it)
            stepper = ThermalStepper(scene, parameters, walls, None, T_COLD)
            steps = math.ceil(t_end / dt - 1e-9)
            for k in range(steps):
                stepper.step(network, min(dt, t_end - k * dt))
            return stepper

        elapsed, stepper = median_time(run, repeats)
        theta = (scene.bodies.temperature - T_COLD) / (T_HOT - T_COLD)
        rows.append({
            "group": integrator, "setting": f"{dt:.3g} s", "dt [s]": dt,
            "dt / explicit limit": dt / limit, "steps": stepper.steps,
            "substeps": stepper.max_substeps, "time": elapsed,
            "error": float(np.abs(theta - theta_exact).max()),
        })  # fmt: skip
    notes = [
        f"Chain of {count} steel spheres (R = 1 mm, C = {capacity:.4g} J/K), H = "
        f"{conductance:g} W/K on every contact and at the hot wall (θ = 1 from t = 0), the "
        f"far end adiabatic; t_end = {t_end:.4g} s = 0.02 n² C/H; explicit limit C/(2H) = "
        f"{limit:.4g} s (explicit rows use safety 1, no sub-steps).",
        "Error: max over the spheres of |θ − θ_exact| at t_end; θ_exact from the "
        "eigen-decomposition of the chain's matrix (closed-form eigenvalues checked).",
        "Expected orders: backward Euler 1, Crank–Nicolson 2 (its two backward-Euler "
        "start-up steps add a first-order term), explicit 1.",
    ]
    for group in ("backward_euler", "crank_nicolson"):
        mine = [r for r in rows if r["group"] == group]
        if len(mine) >= 3:
            order = np.polyfit(np.log([r["dt [s]"] for r in mine[-3:]]),
                               np.log([r["error"] for r in mine[-3:]]), 1)[0]  # fmt: skip
            notes.append(f"{group}: fitted order over the three smallest steps {order:.2f}.")
    return Study("thermal_chain", "DEM thermal step Δt: chain against its exact solution",
                 "max |θ − θ_exact| at t_end [-]", rows, repeats, notes)  # fmt: skip


# ---------------------------------------------------------------- the flagship, pressed
def punched(overrides: list[str] = ()):
    """``punch_2d`` from its packed state with the punch pressed in and no heating yet
    (heat.duration = 0): the Simulation, ready for a heating phase."""
    from dem.build import build_scene
    from dem.run import Simulation

    case = load_case(CASES_DIR / "punch_2d.toml", ["heat.duration=0", *overrides])
    simulation = Simulation(case, build_scene(case))
    simulation.run()
    return simulation


def copy_of(simulation):
    """A deep copy of a simulation (its network's SuperLU factor, which cannot be copied,
    dropped first: it is refactorised on the next solve)."""
    if simulation.heat is not None and simulation.heat.network is not None:
        simulation.heat.network.forget_factorisation()
    return copy.deepcopy(simulation)


def heat_frozen_from(simulation, integrator: str, dt: float, duration: float, safety=0.5):
    """A copy of a pressed simulation, heated for ``duration`` over its frozen network with
    the given integrator and step; returns (wall time [s], θ (N,), steps, substeps)."""
    sim = copy_of(simulation)
    network = sim.heat.freeze(sim.average_force())
    old = sim.heat.stepper
    stepper = ThermalStepper(sim.scene, ThermalParameters(integrator, safety=safety),
                             old.wall_schedules, old.punch_schedule, old.air_temperature)  # fmt: skip
    stepper.time = old.time
    started = time.perf_counter()
    steps = math.ceil(duration / dt - 1e-9)
    for k in range(steps):
        stepper.step(network, min(dt, duration - k * dt))
    elapsed = time.perf_counter() - started
    theta = (sim.scene.bodies.temperature - T_COLD) / (T_HOT - T_COLD)
    return elapsed, theta, stepper.steps, stepper.max_substeps


def knob_thermal_punch(size: str, repeats: int) -> Study:
    duration = {"tiny": 1.0, "quick": 10.0, "full": 20.0}[size]
    simulation = punched()
    reference_dt = 1e-3 if size != "tiny" else 1e-2
    _, theta_ref, _, _ = heat_frozen_from(simulation, "crank_nicolson", reference_dt, duration)
    _, theta_check, _, _ = heat_frozen_from(
        simulation, "crank_nicolson", 2 * reference_dt, duration
    )
    network = copy_of(simulation).heat.freeze(simulation.average_force())
    limit = network.explicit_limit()
    rows = [{"group": "reference", "setting": f"CN {reference_dt:g} s", "dt [s]": reference_dt,
             "time": float("nan"), "error": 0.0, "reference": True}]  # fmt: skip
    steps = {"tiny": (1.0, 0.25), "quick": (5.0, 2.0, 0.5, 0.1),
             "full": (10.0, 5.0, 2.0, 0.5, 0.1, 0.02)}[size]  # fmt: skip
    plan = [(name, dt) for name in ("backward_euler", "crank_nicolson") for dt in steps]
    plan += [("explicit", duration / 10), ("explicit", limit)]
    for integrator, dt in plan:
        samples, theta, count, substeps = [], None, 0, 1
        for _ in range(repeats):
            elapsed, theta, count, substeps = heat_frozen_from(simulation, integrator, dt, duration)
            samples.append(elapsed)
        rows.append({
            "group": integrator, "setting": f"{dt:.3g} s", "dt [s]": dt, "steps": count,
            "substeps": substeps, "time": statistics.median(samples),
            "error": float(np.abs(theta - theta_ref).max()),
        })  # fmt: skip
    notes = [
        f"punch_2d from its packed state ({simulation.scene.bodies.count} particles), punch "
        f"pressed in, network frozen under the averaged forces; {duration:g} s of heating. "
        f"Reference: Crank–Nicolson at Δt = {reference_dt:g} s; against Δt = "
        f"{2 * reference_dt:g} s it differs by {np.abs(theta_check - theta_ref).max():.2g} "
        "(the reference's own error is below that).",
        f"Explicit positivity limit min C/A_ii = {limit:.3g} s; explicit rows sub-step "
        "automatically at 0.5 of it, so their cost is set by the limit, not by Δt.",
        "Error: max over the particles of |θ − θ_ref| at the end of the heating. Times: "
        "the heating loop alone (factorisation included, mechanics excluded).",
    ]
    return Study("thermal_punch", "DEM thermal step Δt on the punch (frozen network)",
                 "max |θ − θ_ref| at the end [-]", rows, repeats, notes)  # fmt: skip


# ---------------------------------------------------------------- NSGS tolerance and cap
def knob_nsgs(size: str, repeats: int) -> Study:
    heating = {"tiny": 1.0, "quick": 10.0, "full": 20.0}[size]
    # The reference's tolerance: 1e-5 takes 2596 sweeps a step over the punching (measured),
    # twelve times the default 1e-4; tighter would take tens of minutes a run here, and the
    # floor row shows that the packing's chaos, not the tolerance, sets θ's difference.
    reference_tol, reference_cap = {"tiny": 1e-5, "quick": 1e-5, "full": 1e-5}[size], 10_000
    plan = {
        "tiny": [("tolerance", 1e-2, 2000), ("cap", reference_tol, 20)],
        "quick": [("tolerance", t, 2000) for t in (1e-2, 1e-3, 1e-4)]
        + [("cap", reference_tol, 30), ("floor", 0.8 * reference_tol, reference_cap)],
        "full": [("tolerance", t, 2000) for t in (1e-2, 1e-3, 3e-4, 1e-4, 3e-5)]
        + [("cap", reference_tol, c) for c in (10, 30, 100, 300)]
        + [("floor", 0.8 * reference_tol, reference_cap)],
    }[size]

    def one(tol, cap):
        overrides = [f"mechanics.tolerance={tol}", f"mechanics.max_iterations={cap}"]
        samples = []
        for _ in range(repeats):
            simulation = punched(overrides)
            samples.append(simulation.phases[-1].wall_time)
        phase = simulation.phases[-1]
        force = simulation.average_force()
        keys = simulation.scene.candidates.keys()
        _, theta, _, _ = heat_frozen_from(simulation, "backward_euler", 0.5, heating)
        return (
            statistics.median(samples),
            phase,
            dict(zip(map(tuple, keys), force, strict=True)),
            theta,
        )

    _, ref_phase, ref_force, ref_theta = one(reference_tol, reference_cap)
    failures = []
    scale = max(ref_force.values())
    rows = [{"group": "reference", "setting": f"tol {reference_tol:g}", "time": float("nan"),
             "error": 0.0, "reference": True, "sweeps/step": ref_phase.sweeps_per_step,
             "unconverged steps": ref_phase.unconverged}]  # fmt: skip
    for group, tol, cap in plan:
        setting = {"tolerance": f"tol {tol:g}", "cap": f"cap {cap}"}.get(
            group, f"floor: tol {tol:g}"
        )
        try:
            elapsed, phase, force, theta = one(tol, cap)
        except RunError as error:  # the run refused to go on: a result, not a crash
            rows.append({"group": group, "setting": setting, "tolerance": tol, "cap": cap,
                         "time": float("nan"), "error": float("inf"),
                         "failed": str(error).split(":")[0]})  # fmt: skip
            failures.append(f"{setting}: {error}")
            continue
        common = [k for k in force if k in ref_force]
        loaded = [k for k in common if ref_force[k] > 0 or force[k] > 0]
        difference = np.array([force[k] - ref_force[k] for k in loaded])
        rows.append({
            "group": group, "setting": setting, "tolerance": tol, "cap": cap,
            "sweeps/step": phase.sweeps_per_step,
            "unconverged steps": phase.unconverged, "steps": phase.steps,
            "force spread (rms/max F_ref)": float(np.sqrt(np.mean(difference**2)) / scale)
            if loaded else float("nan"),
            "force spread (max/max F_ref)": float(np.abs(difference).max() / scale)
            if loaded else float("nan"),
            "contacts not in ref": len(force) - len(common),
            "time": elapsed, "error": float(np.abs(theta - ref_theta).max()),
            "rms Δθ": float(np.sqrt(np.mean((theta - ref_theta) ** 2))),
            "floor": group == "floor",
        })  # fmt: skip
    notes = [
        f"punch_2d from its packed state: the punching phase (its wall time is the time), "
        f"then {heating:g} s of heating on the frozen network (backward Euler, 0.5 s) whose "
        f"θ is compared. Reference: tolerance {reference_tol:g}, cap {reference_cap} "
        f"({ref_phase.sweeps_per_step:.0f} sweeps/step, {ref_phase.unconverged} steps at the "
        "cap); the same sweep order and warm start (the code's) in every run.",
        "Force spread: the averaged normal contact forces of the frozen network against the "
        "reference's, over the candidate pairs both runs hold, rms and max over the largest "
        "reference force. Forces of a hyperstatic packing are not unique: a spread at "
        "converged tolerances is the non-uniqueness, and θ is the judge.",
        "The floor row converges as tightly as the reference (tolerance 0.8× the "
        "reference's): its distance to the reference is what the chaos of the packing "
        "alone gives — two equally converged punchings end in different packings.",
        *[f"Failed (the blow-up check stopped it): {f}" for f in failures],
    ]
    return Study("nsgs", "NSGS tolerance and sweep cap over the punching",
                 "max |θ − θ_ref| after the heating [-]", rows, repeats, notes)  # fmt: skip


# ---------------------------------------------------------------- detection
def naive_missing(bodies, walls, table, alert: float) -> int:
    """Pairs (sphere–sphere and sphere–wall) with a gap ≤ ``alert`` by brute force, O(N²),
    that the candidate table lacks."""
    x, r = bodies.position, bodies.radius
    n = x.shape[0]
    keys = table.keys()[: table.count]
    pairs = keys[:, 0] == SPHERE_SPHERE
    walls_rows = keys[:, 0] == SPHERE_WALL
    held_pairs = keys[pairs, 1] * n + keys[pairs, 2]
    held_walls = keys[walls_rows, 1] * walls.count + keys[walls_rows, 2]
    found = []
    for start in range(0, n, 512):
        d = np.linalg.norm(x[start : start + 512, None, :] - x[None, :, :], axis=2)
        gap = d - r[start : start + 512, None] - r[None, :]
        i, j = np.nonzero(gap <= alert)
        i += start
        found.append(i[i < j] * n + j[i < j])
    found = np.concatenate(found)
    wall_gap = x @ walls.normal.T - walls.offset - r[:, None]
    a, w = np.nonzero(wall_gap <= alert)
    return int(np.count_nonzero(~np.isin(found, held_pairs))) + int(
        np.count_nonzero(~np.isin(a * walls.count + w, held_walls))
    )


def knob_detection(size: str, repeats: int) -> Study:
    from dem.build import build_scene
    from dem.run import Simulation

    skins = {"tiny": (5e-4,), "quick": (1e-4, 5e-4, 2e-3), "full": (5e-5, 1e-4, 2.5e-4, 5e-4,
                                                                     1e-3, 2e-3)}[size]  # fmt: skip
    alerts = {"tiny": (1e-4,), "quick": (1e-5, 1e-4, 3e-4), "full": (0.0, 1e-5, 3e-5, 1e-4,
                                                                     3e-4)}[size]  # fmt: skip
    plan = [("skin", 1e-4, s) for s in skins] + [("alert", a, 5e-4) for a in alerts if a != 1e-4]
    duration = 0.05 if size == "tiny" else None
    rows = []
    for group, alert, skin in plan:
        overrides = ["heat.enabled=false", f"detection.alert_distance={alert}",
                     f"detection.skin={skin}"]  # fmt: skip
        if duration:
            overrides.append(f"run.duration={duration}")
        case = load_case(CASES_DIR / "punch_2d.toml", overrides)
        detect_times, totals, missed, min_gap, steps = [], [], 0, np.inf, 0
        for repeat in range(repeats):
            simulation = Simulation(case, build_scene(case))
            detector = simulation.detector
            original = detector.update
            spent = [0.0, 0.0]  # detection, brute-force check [s]

            def update(bodies, walls, *rest, original=original, spent=spent,
                       check=repeat == 0, detector=detector, **options):  # fmt: skip
                nonlocal missed
                started = time.perf_counter()
                table = original(bodies, walls, *rest, **options)
                spent[0] += time.perf_counter() - started
                if check:  # once, untimed: every step against brute force
                    started = time.perf_counter()
                    missed += naive_missing(bodies, walls, table, detector.alert_distance)
                    spent[1] += time.perf_counter() - started
                return table

            detector.update = update
            simulation.run()
            phase = simulation.phases[-1]
            detect_times.append(spent[0] / phase.steps)
            totals.append((phase.wall_time - spent[1]) / phase.steps)
            steps = phase.steps
            min_gap = min(min_gap, simulation.last_report.min_gap)
        rows.append({
            "group": group, "setting": f"{group} {(alert if group == 'alert' else skin) * 1e3:g} mm",
            "alert [mm]": alert * 1e3, "skin [mm]": skin * 1e3, "steps": steps,
            "rebuilds": detector.rebuilds, "detection per step [ms]": statistics.median(detect_times) * 1e3,
            "step [ms]": statistics.median(totals) * 1e3, "missed contacts": missed,
            "last min gap / R_min": min_gap / case.particles.radius_min,
            "time": statistics.median(detect_times) * steps,
            "error": max(0.0, -min_gap / case.particles.radius_min),
        })  # fmt: skip
    notes = [
        "punch_2d from its packed state, heat off, the punching phase. Time: the detection "
        "calls of the whole phase (median over repeats); `step [ms]` is the whole NSCD step "
        "(the brute-force check's time taken out).",
        "Missed contacts: at every step of the first repeat, sphere–sphere and sphere–wall "
        "pairs with a gap ≤ alert distance by brute force O(N²) that the candidate table "
        "lacked, summed over the steps (the Verlet rule — rebuild when something moved "
        "skin/2 — promises 0).",
        "Error: the overlap at the end of the punching (−min gap over the solved candidates) "
        "over R_min; a small alert distance lets contacts enter the solver late.",
    ]
    return Study("detection", "Candidate-table skin and alert distance (punching)",
                 "overlap at the end / R_min [-]", rows, repeats, notes)  # fmt: skip


# ---------------------------------------------------------------- FEM and homogenisation
def knob_fem(size: str, repeats: int) -> Study:
    from coupling.compare import compare, run_dem

    duration = {"tiny": 5.0, "quick": 10.0, "full": 20.0}[size]
    base = load_case(CASES_DIR / "punch_2d.toml", [f"heat.duration={duration}",
                                                   "heat.output_interval=5"])  # fmt: skip
    diameter = base.particles.radius_min + base.particles.radius_max  # mean diameter, m
    meshes = {"tiny": (4.0, 2.0), "quick": (4.0, 2.0, 1.0), "full": (6.0, 4.0, 2.0, 1.0, 0.5)}[size]
    widths = {"tiny": (4.0,), "quick": (8.0, 4.0, 2.0), "full": (12.0, 8.0, 4.0, 2.0)}[size]
    # The DEM run is the same for every FEM setting: run it once (compare(..., dem=...)).
    dem = run_dem(base)
    results = {}
    # A first comparison, untimed: the gmsh and scikit-fem imports, first calls.
    compare(base, mesh_size=meshes[0] * diameter, width=widths[0] * diameter, dem=dem)

    def run(mesh_factor, width_factor, order=1):
        key = (mesh_factor, width_factor, order)
        if key not in results:
            samples = []
            for _ in range(repeats):
                result = compare(base, mesh_size=mesh_factor * diameter, width=width_factor * diameter,
                                 element_order=order, dem=dem)  # fmt: skip
                samples.append(result.timings["fem_setup"] + result.timings["fem_march"])
            results[key] = (statistics.median(samples), result)
        return results[key]

    def row(group, setting, key, reference_key):
        elapsed, result = run(*key)
        _, reference = run(*reference_key)
        difference = np.abs(result.fem_theta[-1] - reference.fem_theta[-1])
        parameters = result.metrics["parameters"]
        return {"group": group, "setting": setting, "mesh / d": key[0], "width / d": key[1],
                "order": key[2], "elements": parameters["elements"],
                "nodes": parameters.get("nodes", ""), "time": elapsed,
                "error": float(np.nanmax(difference)),
                "DEM-FEM rel L2": result.metrics["final"]["relative_l2"],
                "reference": key == reference_key}  # fmt: skip

    rows = [row("mesh size", f"h {m:g}d", (m, 4.0, 1), (meshes[-1], 4.0, 1)) for m in meshes]
    rows += [row("width", f"w {w:g}d", (2.0, w, 1), (2.0, widths[-1], 1)) for w in widths]
    rows += [row("P2", f"P2 h {m:g}d", (m, 4.0, 2), (meshes[-1], 4.0, 1))
             for m in meshes[:-1]]  # fmt: skip
    notes = [
        f"punch_2d (packed state, {duration:g} s of heating); `coupling.compare.compare` with "
        f"mesh_size and width in mean diameters d = {diameter * 1e3:g} mm, one DEM run shared "
        "by all (and a first, untimed comparison as warm-up). Time: the FEM part "
        "(homogenisation, meshing, assembly, transient).",
        f"Error: max over the particle centres of |θ_FEM − θ_FEM,finest| at the end; mesh "
        f"and P2 rows against P1 at h = {meshes[-1]:g} d (width 4 d), width rows against "
        f"w = {widths[-1]:g} d (mesh 2 d). `DEM-FEM rel L2` is the comparison's own verdict "
        "(relative L2 of θ_FEM − θ_DEM at the end).",
    ]
    return Study("fem", "FEM element size and order, coarse-graining width",
                 "max |θ − θ_finest| at the end [-]", rows, repeats, notes)  # fmt: skip


# ---------------------------------------------------------------- frozen against coupled
def knob_freeze(size: str, repeats: int) -> Study:
    duration = {"tiny": 0.2, "quick": 1.0, "full": 2.0}[size]
    simulation = punched()
    coupled_times = []
    coupled_repeats = 1  # the coupled run is 10³ NSCD steps a simulated second
    for _ in range(coupled_repeats):
        sim = copy_of(simulation)
        sim.heat.place_probes()
        sim.start_heat_outputs()
        phase = sim.advance("heating", drive_punch=True, limit=duration, heat=True,
                            until_rest=False)  # fmt: skip
        coupled_times.append(phase.wall_time)
    theta_coupled = (sim.scene.bodies.temperature - T_COLD) / (T_HOT - T_COLD)
    rows = [{"group": "coupled", "setting": "coupled 1 ms", "dt [s]": sim.parameters.dt,
             "time": statistics.median(coupled_times), "error": 0.0, "reference": True}]  # fmt: skip
    for dt in {"tiny": (0.1,), "quick": (0.5, 0.1, 0.01), "full": (1.0, 0.5, 0.1, 0.01, 0.001)}[
        size
    ]:
        samples = []
        for _ in range(repeats):
            sim = copy_of(simulation)
            sim.heat.place_probes()
            sim.start_heat_outputs()
            samples.append(sim.heat_frozen(duration, dt=dt).wall_time)
        theta = (sim.scene.bodies.temperature - T_COLD) / (T_HOT - T_COLD)
        rows.append({"group": "frozen", "setting": f"frozen {dt:g} s", "dt [s]": dt,
                     "time": statistics.median(samples),
                     "error": float(np.abs(theta - theta_coupled).max())})  # fmt: skip
    speedup = rows[0]["time"] / min(r["time"] for r in rows[1:])
    notes = [
        f"punch_2d from its packed state, punch pressed in; then {duration:g} s of heating "
        "fully coupled (NSCD steps at 1 ms, the network rebuilt each step) or frozen "
        "(the network under the forces averaged over the last steps, backward Euler at "
        f"heat.dt). Reference: the coupled run ({coupled_repeats} repeat(s)); its time is in "
        "the first row.",
        f"Coupled / fastest frozen wall time: {speedup:.0f}×.",
        "Error: max over the particles of |θ_frozen − θ_coupled| at the end.",
    ]
    return Study("freeze", "Frozen-mechanics fast path against the coupled heating",
                 "max |θ − θ_coupled| at the end [-]", rows, repeats, notes)  # fmt: skip


KNOBS = {
    "thermal_chain": knob_thermal_chain,
    "thermal_punch": knob_thermal_punch,
    "nsgs": knob_nsgs,
    "detection": knob_detection,
    "fem": knob_fem,
    "freeze": knob_freeze,
}
#: Repeats by size and knob: a knob whose every setting is a whole punch run (mechanics
#: deterministic, only the timing noisy) is repeated less.
REPEATS = {
    "tiny": dict.fromkeys(
        ("thermal_chain", "thermal_punch", "nsgs", "detection", "fem", "freeze"), 1
    ),
    "quick": {
        "thermal_chain": 3,
        "thermal_punch": 3,
        "nsgs": 1,
        "detection": 1,
        "fem": 1,
        "freeze": 3,
    },
    "full": {
        "thermal_chain": 5,
        "thermal_punch": 5,
        "nsgs": 1,
        "detection": 3,
        "fem": 1,
        "freeze": 3,
    },
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=SIZES, default="full")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "tradeoffs")
    parser.add_argument("--only", nargs="*", choices=sorted(KNOBS), default=None)
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--no-append", action="store_true")
    args = parser.parse_args(argv)
    sections = []
    for name in args.only or list(KNOBS):
        repeats = args.repeats or REPEATS[args.size][name]
        started = time.perf_counter()
        study = KNOBS[name](args.size, repeats)
        text = write_study(study, args.out)
        print(text, flush=True)
        print(f"[{name}: {time.perf_counter() - started:.1f} s]", flush=True)
        sections.append(text)
    if not args.no_append:
        append_results(["", f"## Time against error (`benchmarks/bench_tradeoffs.py --size "
                        f"{args.size}`)", "", *sections])  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
