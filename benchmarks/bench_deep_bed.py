"""Deep beds stall Gauss–Seidel: sweeps a step of the NSCD solver's variants on a deposition.

    python benchmarks/bench_deep_bed.py [--size quick|2100|8800] [--steps K]
        [--variants NAME ...] [--lockstep] [--out DIR] [--record]

The scene (built from a seed, so every run deposits the same bed): monodisperse steel
spheres of 6.4 mm (R = 3.2 mm) in a narrow box, from ``punch_3d``'s materials, dropped as
a loose lattice and deposited under gravity for a fixed number of 1 ms steps. Sizes:
``quick`` about 600 spheres in 0.03 × 0.03 m (about 0.15 m deep), ``2100`` the issue's
2100 spheres in 0.05 × 0.05 m (0.22 m deep), ``8800`` 8800 in 0.105 × 0.1 m.

Each variant of :class:`dem.nscd.NscdParameters` (sweep order, symmetric sweeps,
relaxation, parallel slabs, the active-set finisher ``active_set kK mM``: K sweeps between
corrections of at most M CG iterations) deposits the same bed for the same steps, one
after the other in one process; with ``--lockstep`` every variant solves every step from
the first variant's state instead (a deposition is chaotic: each variant's own bed soon
differs, and single runs do not resolve differences of tens of per cent; only variants of
the same tolerance compare this way, as a looser one is warm-started from tighter
impulses). A finisher's CG iterations count as sweeps (``sweeps`` = GS + CG, both given).
Reported per variant: sweeps a step (mean, 95th percentile), steps at the cap
(``mechanics.max_iterations``) and unconverged, the largest law violation, wall and CPU
time, the bed's height at the end; and its **accuracy** against a tight-tolerance
reference on common states: at a few steps of the baseline run the state is saved, each
variant solves the next step from it, and the velocities are compared with those of a
solve to tolerance 1e-7 (from the same state, table order). The error is reported as the
position error it leaves in one step, max |v − v_ref| Δt / R_min (rms, median and the rms
of the particles below the 99th percentile beside). ``--scene punch_3d`` runs the same on
the deposition of ``punch_3d``, ``--scene punch_2d`` on the flagship's punching from its
committed bed (heat off, punch driven).
"""

from __future__ import annotations

import argparse
import copy
import math
import resource
import sys
import time
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from common import append_results, machine, markdown_table  # noqa: E402

from cases import CASES_DIR, load_case  # noqa: E402
from dem import active_set  # noqa: E402
from dem.build import build_scene, surface_under  # noqa: E402
from dem.detection import Detector  # noqa: E402
from dem.nscd import NscdParameters, nscd_step  # noqa: E402

RADIUS = 3.2e-3  # m: spheres of 6.4 mm
#: Size name → (particles, box width, box depth [m], steps of the deposition).
SIZES = {
    "tiny": (100, 0.02, 0.02, 40),
    "quick": (600, 0.03, 0.03, 400),
    "2100": (2100, 0.05, 0.05, 600),
    "8800": (8800, 0.105, 0.1, 600),
}
#: The variants (NscdParameters keyword overrides); "baseline" is Gauss–Seidel alone (the
#: default until the finisher became it, 17 December 2026), "active_set k20 m10" the default.
VARIANTS = {
    "baseline": {},
    "upward": {"sweep_order": "upward"},
    "downward": {"sweep_order": "downward"},
    "symmetric": {"symmetric": True},
    "upward+symmetric": {"sweep_order": "upward", "symmetric": True},
    "omega 1.3": {"relaxation": 1.3},
    "upward+omega 1.3": {"sweep_order": "upward", "relaxation": 1.3},
    "upward+symmetric+omega 1.3": {"sweep_order": "upward", "symmetric": True, "relaxation": 1.3},
    "parallel": {"parallel": True},
    "upward+parallel": {"sweep_order": "upward", "parallel": True},
    "tolerance 1.5e-4": {"tolerance": 1.5e-4},
    "tolerance 2e-4": {"tolerance": 2e-4},
    "tolerance 3e-4": {"tolerance": 3e-4},
    "symmetric, tolerance 3e-4": {"symmetric": True, "tolerance": 3e-4},
    # The active-set finisher (dem/active_set.py): k Gauss–Seidel sweeps between
    # corrections of at most m CG iterations.
    **{
        f"active_set k{k} m{m}": {
            "finisher": "active_set",
            "finisher_sweeps": k,
            "finisher_iterations": m,
        }
        for k, m in (
            (5, 10),
            (10, 5),
            (10, 10),
            (10, 20),
            (15, 10),
            (20, 5),
            (20, 8),
            (20, 10),
            (20, 15),
            (20, 30),
            (30, 10),
            (40, 10),
        )
    },  # fmt: skip
    # ... and without the law's violation gate (dem.active_set.FINISHER_OVERLAP).
    "active_set k20 m10, ungated": {
        "finisher": "active_set",
        "finisher_sweeps": 20,
        "finisher_iterations": 10,
        "max_overlap": math.inf,
    },
    # ... and at a looser tolerance, for the comparison at equal one-step error.
    **{
        f"active_set k20 m10, tolerance {tolerance:g}": {
            "finisher": "active_set",
            "finisher_sweeps": 20,
            "finisher_iterations": 10,
            "tolerance": tolerance,
        }
        for tolerance in (1.5e-4, 2e-4, 3e-4)
    },  # fmt: skip
    # ... and with the Gauss–Seidel part's own options (the part left on punch_3d).
    **{
        f"{name}+active_set k20 m10": {
            **options,
            "finisher": "active_set",
            "finisher_sweeps": 20,
            "finisher_iterations": 10,
        }
        for name, options in (
            ("upward", {"sweep_order": "upward"}),
            ("symmetric", {"symmetric": True}),
            ("omega 1.3", {"relaxation": 1.3}),
        )
    },  # fmt: skip
}
#: What `demfem bench` runs (the others by --variants).
DEFAULT_VARIANTS = (
    "baseline",
    "active_set k20 m10",
    "upward",
    "symmetric",
    "omega 1.3",
    "tolerance 3e-4",
)
#: Tolerance of the reference solve of a step (the default is 1e-4).
REFERENCE_TOLERANCE = 1e-7
REFERENCE_CAP = 50_000


def deep_bed_case(count: int, width: float, depth: float, seed: int = 20261217):
    """The deep-bed case: ``punch_3d``'s steel and contact laws, ``count`` spheres of
    6.4 mm dropped as a loose lattice into a box ``width`` × ``depth`` tall enough for it."""
    spacing = 2.0 * RADIUS * 1.05
    per_layer = math.floor(width / spacing) * math.floor(depth / spacing)
    height = 1.15 * math.ceil(count / per_layer) * spacing + 0.02
    overrides = [
        f"particles.count={count}",
        f"particles.radius_min={RADIUS}",
        f"particles.radius_max={RADIUS}",
        f"box.size=[{width}, {depth}, {height:.4f}]",
        f"case.seed={seed}",
        "heat.enabled=false",
        "run.duration=0",
        "particles.initial=loose",
    ]
    return load_case(CASES_DIR / "punch_3d.toml", overrides)


def parameters_of(case, **overrides) -> NscdParameters:
    """The case's NSCD parameters (the punch driven when the case punches), with
    ``overrides``."""
    mechanics = case.mechanics
    base = NscdParameters(
        dt=mechanics.dt,
        theta=mechanics.theta,
        tolerance=mechanics.tolerance,
        max_iterations=mechanics.max_iterations,
        alert_distance=case.detection.alert_distance,
        overlap_correction=mechanics.overlap_correction,
        drive_punch=case.run.duration > 0,
        max_overlap=mechanics.max_overlap * case.particles.radius_min,
        finisher="none",  # every variant from Gauss–Seidel alone, the finisher one of them
    )
    return replace(base, **overrides)


def punching_case(seed: int | None = None):
    """The flagship punching: ``punch_2d`` from its committed bed, heat off (``seed``
    unused: the bed is the committed one, so the punching is one run)."""
    return load_case(CASES_DIR / "punch_2d.toml", ["heat.enabled=false"])


def punch_3d_case(seed: int | None = None):
    """The deposition of ``punch_3d`` (2000 spheres of 1–2 mm), heat off; ``seed`` (None:
    the case's) seeds its loose packing."""
    overrides = ["heat.enabled=false", "run.duration=0"]
    if seed is not None:
        overrides.append(f"case.seed={seed}")
    return load_case(CASES_DIR / "punch_3d.toml", overrides)


#: Scene name → (case builder, steps); the deep bed's size and steps are in SIZES.
SCENES = {
    "deep_bed": (None, None),
    "punch_3d": (punch_3d_case, 520),
    "punch_2d": (punching_case, 340),
}


def start(case):
    """The scene and its detector: for a deposition without its punch; for a punching with
    the punch placed ``punch.clearance`` above the bed under it, at rest (as a run does)."""
    scene = build_scene(case)
    if case.run.duration > 0 and scene.punch is not None:
        punch = scene.punch
        top = surface_under(scene, punch.shape, punch.centre, punch.half)
        punch.centre[-1] = top + case.punch.clearance + punch.half[-1]
        punch.velocity[:] = 0.0
        punch.surface_reference = top
    else:
        scene.punch = None
    detector = Detector(scene.dim, scene.box, case.detection.alert_distance, case.detection.skin)
    return scene, detector


def deposit(
    case, params: NscdParameters, steps: int, keep: tuple[int, ...] = (), progress: int = 0
) -> dict:
    """Deposit for ``steps`` steps; per-step sweeps and flags, and copies of the state
    before the steps in ``keep`` (for the accuracy check)."""
    scene, detector = start(case)
    iterations = np.zeros(steps, dtype=np.int64)
    converged = np.zeros(steps, dtype=bool)
    violation = np.zeros(steps)
    solved = np.zeros(steps, dtype=np.int64)
    corrections = np.zeros(steps, dtype=np.int64)
    solve_cpu = 0.0
    states = {}
    wall, cpu = time.perf_counter(), time.process_time()
    for k in range(steps):
        if k in keep:
            states[k] = copy.deepcopy((scene, detector))
        report = nscd_step(scene, detector, params)
        iterations[k] = report.iterations
        converged[k] = report.converged
        violation[k] = report.violation
        solved[k] = report.solved
        corrections[k] = report.correction_iterations
        solve_cpu += report.sweep_cpu_time
        if progress and (k + 1) % progress == 0:
            print(f"  step {k + 1}: {iterations[: k + 1].mean():.0f} sweeps a step so far, "
                  f"{report.solved} solved", flush=True)  # fmt: skip
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    top = float(np.max(scene.bodies.position[:, -1] + scene.bodies.radius))
    speed = float(np.sqrt(np.max(np.sum(scene.bodies.velocity**2, axis=1))))
    return {
        "iterations": iterations, "converged": converged, "violation": violation,
        "solved": solved, "states": states, "wall": wall, "cpu": cpu, "top": top,
        "speed": speed, "corrections": corrections, "solve_cpu": solve_cpu,
    }  # fmt: skip


def lockstep(
    case, variants: dict, steps: int, keep: tuple[int, ...] = (), progress: int = 0
) -> dict:
    """Every variant from the same states: the first variant deposits the bed, and before
    each of its steps every other variant solves that step from a copy of the same state
    (the chaos of a deposition otherwise sends each variant's bed its own way, and single
    runs do not resolve differences of a few tens of per cent: docs/performance.md).
    Per variant, per step: sweeps, corrections, convergence, violation, solve CPU, and
    the CPU of its steps; copies of the states before the steps in ``keep``."""
    scene, detector = start(case)
    names = list(variants)
    params = {name: parameters_of(case, **variants[name]) for name in names}
    runs = {
        name: {
            "iterations": np.zeros(steps, dtype=np.int64),
            "corrections": np.zeros(steps, dtype=np.int64),
            "converged": np.zeros(steps, dtype=bool),
            "violation": np.zeros(steps),
            "solve_cpu": 0.0,
            "wall": 0.0,
            "cpu": 0.0,
            "states": {},
        }  # fmt: skip
        for name in names
    }
    for k in range(steps):
        if k in keep:
            runs[names[0]]["states"][k] = copy.deepcopy((scene, detector))
        for name in names[1:] + names[:1]:  # the first variant last: it moves the state
            if name == names[0]:
                target = (scene, detector)
            else:
                target = copy.deepcopy((scene, detector))
            wall, cpu = time.perf_counter(), time.process_time()
            report = nscd_step(*target, params[name])
            run = runs[name]
            run["wall"] += time.perf_counter() - wall
            run["cpu"] += time.process_time() - cpu
            run["iterations"][k] = report.iterations
            run["corrections"][k] = report.correction_iterations
            run["converged"][k] = report.converged
            run["violation"][k] = report.violation
            run["solve_cpu"] += report.sweep_cpu_time
        if progress and (k + 1) % progress == 0:
            print(f"  step {k + 1}: " + ", ".join(
                f"{name} {runs[name]['iterations'][: k + 1].mean():.0f}" for name in names
            ), flush=True)  # fmt: skip
    top = float(np.max(scene.bodies.position[:, -1] + scene.bodies.radius))
    for run in runs.values():
        run["top"] = top
    return runs


def step_from(state, params: NscdParameters) -> tuple[np.ndarray, int]:
    """Velocities after one step from a saved (scene, detector), and its sweeps."""
    scene, detector = copy.deepcopy(state)
    report = nscd_step(scene, detector, params)
    return scene.bodies.velocity.copy(), report.iterations


def accuracy(states: dict, case, variants: dict) -> dict:
    """Per variant: the largest, the rms, the median and the trimmed rms (the rms of the
    particles below the 99th percentile of the baseline's error, each state apart: a few
    particles with non-unique contacts dominate the rms and the max, the same for every
    variant) one-step position error (in radii) against the tight reference, over the
    saved states, and the sweeps those steps took."""
    reference = parameters_of(case, tolerance=REFERENCE_TOLERANCE, max_iterations=REFERENCE_CAP)
    dt = reference.dt
    radius = case.particles.radius_min
    references = {k: step_from(state, reference) for k, state in states.items()}
    result = {}
    kept = {}  # state → the particles below the first variant's 99th percentile
    for name, overrides in variants.items():
        params = parameters_of(case, **overrides)
        worst, squares, count, sweeps, errors, trimmed = 0.0, 0.0, 0, [], [], []
        for k, state in states.items():
            velocity, taken = step_from(state, params)
            error = np.linalg.norm(velocity - references[k][0], axis=1) * dt / radius
            worst = max(worst, float(error.max()))
            squares += float(np.sum(error**2))
            count += error.size
            sweeps.append(taken)
            errors.append(error)
            if k not in kept:
                kept[k] = error < np.percentile(error, 99)
            trimmed.append(error[kept[k]])
        every = np.concatenate(errors) if errors else np.zeros(1)
        below = np.concatenate(trimmed) if trimmed else np.zeros(1)
        result[name] = (
            worst, math.sqrt(squares / max(count, 1)), sweeps, float(np.median(every)),
            float(np.sqrt(np.mean(below**2))) if below.size else 0.0,
        )  # fmt: skip
    result["reference sweeps"] = [references[k][1] for k in states]
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", choices=sorted(SCENES), default="deep_bed")
    parser.add_argument("--size", choices=sorted(SIZES), default="quick")
    parser.add_argument("--steps", type=int, default=None, help="deposition steps")
    parser.add_argument("--variants", nargs="*", default=None, choices=sorted(VARIANTS))
    parser.add_argument("--samples", type=int, default=4, help="states for the accuracy check")
    parser.add_argument("--seed", type=int, default=None,
                        help="seed of the deposited packing (deep_bed, punch_3d; default the "
                             "scene's own)")  # fmt: skip
    parser.add_argument("--out", type=Path, default=Path("bench-results/deep_bed"))
    parser.add_argument("--record", action="store_true", help="append to benchmarks/RESULTS.md")
    parser.add_argument("--lockstep", action="store_true",
                        help="every variant solves every step from the first variant's state "
                             "(instead of depositing its own bed)")  # fmt: skip
    parser.add_argument("--own-states", action="store_true",
                        help="each variant's accuracy from states of its own deposition (at "
                             "the first variant's dearest steps), not the first variant's: "
                             "the fair check across tolerances")  # fmt: skip
    parser.add_argument("--progress", type=int, default=0, help="print every this many steps")
    args = parser.parse_args(argv)
    builder, steps = SCENES[args.scene]
    if builder is None:
        count, width, depth, steps = SIZES[args.size]
        case = deep_bed_case(count, width, depth, *(() if args.seed is None else (args.seed,)))
        title = f"{args.size}: {count} spheres of 6.4 mm in {width} × {depth} m"
    else:
        case = builder(args.seed)
        count = case.particles.count
        punching = case.run.duration > 0
        title = f"{args.scene}: {count} particles, {case.dim}D, " + (
            "the punching from the committed bed" if punching else "deposition"
        )
        args.size = args.scene
    if args.seed is not None:
        title += f", seed {args.seed}"
        args.size = f"{args.size}_seed{args.seed}"
    steps = args.steps or steps
    names = args.variants or list(DEFAULT_VARIANTS)
    variants = {name: VARIANTS[name] for name in names}
    args.out.mkdir(parents=True, exist_ok=True)

    # Compile (or load) the kernels apart from the timings: two steps of every variant.
    compile_started = time.perf_counter()
    active_set.warm_up()  # the finisher's kernels: two steps need not reach a correction
    for overrides in variants.values():
        deposit(case, parameters_of(case, **overrides), 2)
    compile_time = time.perf_counter() - compile_started

    # States every tenth step of the first run; the accuracy check takes the `samples`
    # whose steps were the dearest for it (where the variants differ most).
    keep = tuple(range(0, steps, 10))
    rows, runs = [], {}
    cap = parameters_of(case).max_iterations
    if args.lockstep:
        runs = lockstep(case, variants, steps, keep, args.progress)
    for name, overrides in variants.items():
        if not args.lockstep:
            runs[name] = deposit(
                case, parameters_of(case, **overrides), steps,
                keep if not runs or args.own_states else (), args.progress,
            )  # fmt: skip
        run = runs[name]
        sweeps = run["iterations"]
        print(f"{name}: mean {sweeps.mean():.0f} sweeps a step, {run['wall']:.1f} s", flush=True)
        cg = run["corrections"]
        rows.append({
            "variant": name,
            "sweeps/step mean": float(sweeps.mean()),
            "p95": float(np.percentile(sweeps, 95)),
            "at cap": int(np.count_nonzero(sweeps >= cap)),
            "GS/step": float((sweeps - cg).mean()),
            "GS p95": float(np.percentile(sweeps - cg, 95)),
            "CG/step": float(cg.mean()),
            "solve CPU [s]": run["solve_cpu"],
            "unconverged": int(np.count_nonzero(~run["converged"])),
            "max violation [m/s]": float(run["violation"].max()),
            "bed top [m]": run["top"],
            "wall [s]": run["wall"],
            "CPU [s]": run["cpu"],
        })  # fmt: skip
    first = runs[next(iter(runs))]
    dearest = sorted(first["states"], key=lambda k: -first["iterations"][k])[: args.samples]
    keep = sorted(dearest)
    states = {k: first["states"][k] for k in keep}
    if args.own_states and not args.lockstep:
        errors = {}
        for name, overrides in variants.items():
            own = {k: runs[name]["states"][k] for k in keep}
            checked = accuracy(own, case, {name: overrides})
            errors[name] = checked[name]
            errors.setdefault("reference sweeps", []).extend(checked["reference sweeps"])
    else:
        errors = accuracy(states, case, variants)
    for row in rows:
        worst, rms, sweeps, median, trimmed = errors[row["variant"]]
        row["1-step error max [R]"] = worst
        row["rms [R]"] = rms
        row["median [R]"] = median
        row["rms < p99 [R]"] = trimmed
        row["sweeps of those steps"] = " ".join(str(s) for s in sweeps)
    table = markdown_table(rows)
    memory = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    with open("/proc/loadavg") as file:
        load = file.read().split()[:3]
    header = [
        f"## NSGS variants, sweeps a step ({title}, {steps} steps of {case.mechanics.dt:g} s)",
        "",
        f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC; {machine()}; load average {' '.join(load)}; "
        f"one run each, side by side in one process; compile {compile_time:.1f} s apart; "
        f"peak memory {memory:.0f} MB. "
        + (
            "Lockstep: every variant solves every step from the first one's state; wall and "
            "CPU are those of the variant's steps. "
            if args.lockstep
            else ""
        )
        + f"Cap {cap} sweeps a step (all solves of a step together; "
        f"a CG iteration of the finisher counts as one: sweeps = GS + CG). "
        + (
            f"Accuracy: one step from each variant's own states before steps {keep} (the first "
            f"variant's dearest of every tenth; the trimmed rms below each variant's own 99th "
            f"percentile), against "
            if args.own_states and not args.lockstep
            else f"Accuracy: one step from the first variant's states before steps {keep} (the "
            f"dearest of every tenth), against "
        )
        + f"tolerance {REFERENCE_TOLERANCE:g} (reference sweeps {errors['reference sweeps']}).",
        "",
    ]
    text = "\n".join(header + [table, ""])
    (args.out / f"deep_bed_{args.size}.md").write_text(text, encoding="utf-8")
    print(text)
    np.savez(
        args.out / f"deep_bed_{args.size}.npz",
        **{name.replace(" ", "_"): run["iterations"] for name, run in runs.items()},
    )
    if args.record:
        append_results(header + [table, ""])
    return 0


if __name__ == "__main__":
    sys.exit(main())
