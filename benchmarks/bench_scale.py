"""Scale: a 3D deposition of 10³–10⁵ spheres, stepped by the default NSCD solver.

    python benchmarks/bench_scale.py [--sizes N ...] [--steps K] [--wall-limit S]
                                     [--scene widened|deep_bed] [--out DIR] [--record]
                                     [--spatial-rows R] [--compact-rows R] [--table-order]
    python benchmarks/bench_scale.py --probe | --replay K ... | --kernel K ...

(``--kernel``: one captured solve swept by the table/Morton order × standard/compact
layout, the kernel alone: :func:`kernel_replay`.)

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
sys.path.insert(0, str(ROOT / "tests"))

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

    import dem.spatial_order
    from dem.nscd import nscd_step

    record: dict = {"scene": scene_name, "N": count, "started": f"{datetime.now(UTC):%H:%M:%S}",
                    "spatial order rows": dem.spatial_order.SPATIAL_ORDER_ROWS,
                    "compact rows": dem.spatial_order.COMPACT_ROWS,
                    "Morton": dem.spatial_order.MORTON_ORDER}  # fmt: skip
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


#: The probe's sweeps a step (tolerance ~0: every step makes exactly this many).
PROBE_SWEEPS = 50
#: Layers of the probe's wide packing: the widened deposition's lattice has 11–12 layers.
PROBE_LAYERS = 11


def probe_scene(layout: str, count: int, shuffle: bool):
    """A simple cubic lattice of about ``count`` spheres of R = 1 mm, each overlapping its
    six lattice neighbours (and the walls) by 2 µm, so every contact is loaded and changes
    at every sweep, numbered x fastest, then y, then layers along z (``loose_packing``'s
    and so the deposition's numbering): ``layout`` "cube" (N^(2/3) spheres a layer) or
    "wide" (``PROBE_LAYERS`` layers: the widened deposition's numbering); ``shuffle``
    renumbers the spheres at random."""
    from mechanics_scenes import scene_of

    radius = 1e-3
    spacing = 2.0 * radius * (1.0 - 1e-3)
    if layout == "cube":
        side = round(count ** (1.0 / 3.0))
        shape = (side, side, side)
    else:
        side = round(math.sqrt(count / PROBE_LAYERS))
        shape = (side, side, PROBE_LAYERS)
    grid = np.indices(shape[::-1]).reshape(3, -1)[::-1].T  # x fastest, z slowest
    position = radius * (1.0 - 1e-3) + spacing * grid.astype(np.float64)
    box = np.array(shape, dtype=np.float64) * spacing + 2.0 * radius
    if shuffle:
        position = position[np.random.default_rng(7).permutation(position.shape[0])]
    return scene_of(position, radius, box)


def probe(sizes: list[int], repeats: int) -> list[dict]:
    """The cost of a contact-sweep [ns CPU] in steps of exactly PROBE_SWEEPS sweeps
    (StepReport.sweep_cpu_time), per layout × numbering × row order (table or Morton), and
    the bytes a sweep streams: the per-contact arrays and the body arrays."""
    import dem.spatial_order
    from dem.detection import Detector
    from dem.nscd import NscdParameters, nscd_step

    alert, skin = 1e-4, 5e-4  # m, the flagship's (bench_scaling)
    params = NscdParameters(dt=1e-3, alert_distance=alert, tolerance=1e-300,
                            max_iterations=PROBE_SWEEPS, drive_punch=False,
                            finisher="none")  # fmt: skip
    saved = dem.spatial_order.SPATIAL_ORDER_ROWS, dem.spatial_order.COMPACT_ROWS
    rows = []
    try:
        for count in sizes:
            for layout, shuffle in (("cube", False), ("wide", False), ("wide", True)):
                scene = probe_scene(layout, count, shuffle)
                detector = Detector(3, scene.box, alert, skin)
                nscd_step(scene, detector, params)  # the table built
                bodies = scene.bodies
                state = (bodies.velocity.copy(), bodies.spin.copy(), bodies.position.copy(),
                         scene.candidates.copy())  # fmt: skip
                for order, threshold in (("table", 1 << 62), ("Morton, relabelled", 0)):
                    dem.spatial_order.SPATIAL_ORDER_ROWS = dem.spatial_order.COMPACT_ROWS = threshold
                    costs, walls = [], []
                    for _ in range(repeats):
                        # Every timed step solves the same problem from cold impulses, so
                        # that all PROBE_SWEEPS sweeps still change them (a converged warm
                        # start skips the body updates and times only the reads).
                        bodies.velocity[:], bodies.spin[:], bodies.position[:] = state[:3]
                        scene.candidates = state[3].copy()
                        scene.candidates.impulse[:] = 0.0
                        detector.invalidate()
                        report = nscd_step(scene, detector, params)
                        work = report.iterations * report.solved
                        costs.append(report.sweep_cpu_time / work * 1e9)
                        walls.append(report.sweep_time / work * 1e9)
                    # kind, candidate, antagonist; frame; w_n, w_t, shift, μ; r; status
                    contact_bytes = 3 * 8 + 9 * 8 + 4 * 8 + 3 * 8 + 8
                    body_bytes = 3 * 8 + 3 * 8 + 3 * 8  # velocity, spin; radius, 1/m, 1/I
                    rows.append({
                        "N": count, "layout": layout, "numbering": "shuffled" if shuffle else "as built",
                        "rows": order, "solved": report.solved, "loaded": report.contacts,
                        "ns CPU/contact-sweep (median)": float(np.median(costs)),
                        "ns wall": float(np.median(walls)),
                        "contact arrays [MB]": report.solved * contact_bytes / 1e6,
                        "body arrays [MB]": scene.bodies.count * body_bytes / 1e6,
                    })  # fmt: skip
                    print(rows[-1], flush=True)
    finally:
        dem.spatial_order.SPATIAL_ORDER_ROWS, dem.spatial_order.COMPACT_ROWS = saved
    return rows


def tiled_scene(scene, tiles: int):
    """``tiles`` × ``tiles`` copies of a deposited bed side by side in x and y (one
    R_max apart, numbered tile by tile, each in the deposition's own numbering), steel
    spheres in one box (mechanics_scenes.scene_of), with their velocities and spins."""
    from mechanics_scenes import scene_of

    bodies = scene.bodies
    pitch = scene.box[:2] + 2.0 * float(bodies.radius.max())
    parts = []
    for ty in range(tiles):
        for tx in range(tiles):
            shifted = bodies.position.copy()
            shifted[:, 0] += tx * pitch[0]
            shifted[:, 1] += ty * pitch[1]
            parts.append(shifted)
    box = scene.box.copy()
    box[:2] = tiles * pitch
    tiled = scene_of(np.concatenate(parts), np.tile(bodies.radius, tiles * tiles), box)
    tiled.bodies.velocity[:] = np.tile(bodies.velocity, (tiles * tiles, 1))
    tiled.bodies.spin[:] = np.tile(bodies.spin, (tiles * tiles, 1))
    return tiled


def replay(count: int, steps: int, tiles: list[int], repeats: int) -> list[dict]:
    """The widened deposition of ``count`` spheres run for ``steps`` steps, its bed then
    tiled k × k for each k of ``tiles``: one step of exactly PROBE_SWEEPS sweeps from that
    state (cold impulses), in the table order and in the spatial order, per contact-sweep
    [ns CPU]: the same local structure at k² times the size."""
    import copy

    from bench_deep_bed import parameters_of, start

    import dem.spatial_order
    from dem.detection import Detector
    from dem.nscd import NscdParameters, nscd_step

    case = scale_case("widened", count)
    scene, detector = start(case)
    for _ in range(steps):
        nscd_step(scene, detector, parameters_of(case))
    alert, skin = case.detection.alert_distance, case.detection.skin
    params = NscdParameters(dt=case.mechanics.dt, alert_distance=alert, tolerance=1e-300,
                            max_iterations=PROBE_SWEEPS, drive_punch=False,
                            finisher="none")  # fmt: skip
    saved = dem.spatial_order.SPATIAL_ORDER_ROWS, dem.spatial_order.COMPACT_ROWS
    rows = []
    try:
        for k in tiles:
            tiled = tiled_scene(scene, k)
            for order, threshold in (("table", 1 << 62), ("Morton, relabelled", 0)):
                dem.spatial_order.SPATIAL_ORDER_ROWS = dem.spatial_order.COMPACT_ROWS = threshold
                costs = []
                for _ in range(repeats):
                    trial = copy.deepcopy(tiled)
                    report = nscd_step(trial, Detector(3, trial.box, alert, skin), params)
                    costs.append(report.sweep_cpu_time / (report.iterations * report.solved))
                rows.append({"deposited N": count, "steps": steps, "tiles": f"{k} × {k}",
                             "N": tiled.bodies.count, "rows": order, "solved": report.solved,
                             "ns CPU/contact-sweep (median)": float(np.median(costs)) * 1e9})  # fmt: skip
                print(rows[-1], flush=True)
    finally:
        dem.spatial_order.SPATIAL_ORDER_ROWS, dem.spatial_order.COMPACT_ROWS = saved
    return rows


def spy_on(sweeps, captured: list):
    """``sweeps`` (relabelled_sweeps) that first appends its inputs to ``captured``:
    (common, order, symmetric, relaxation), the arrays copied before the sweeps change them."""

    def spy(common, order, *rest):
        captured.append((tuple(np.copy(a) if isinstance(a, np.ndarray) else a for a in common),
                         order, *rest[:2]))  # fmt: skip
        return sweeps(common, order, *rest)

    return spy


def captured_solve(scene, case) -> tuple:
    """The inputs of the serial sweeps of one NSCD step of ``scene`` from cold impulses,
    rows in the Morton order (``SPATIAL_ORDER_ROWS`` 0 for it): (common, order,
    symmetric, relaxation) as :func:`dem.spatial_order.relabelled_sweeps` received them,
    the mutable arrays copied before the sweeps changed them."""
    import dem.spatial_order
    from dem.detection import Detector
    from dem.nscd import NscdParameters, nscd_step

    alert, skin = case.detection.alert_distance, case.detection.skin
    params = NscdParameters(dt=case.mechanics.dt, alert_distance=alert, tolerance=1e-300,
                            max_iterations=1, drive_punch=False, finisher="none")  # fmt: skip
    saved = dem.spatial_order.SPATIAL_ORDER_ROWS, dem.spatial_order.relabelled_sweeps
    captured = []
    try:
        dem.spatial_order.SPATIAL_ORDER_ROWS = 0
        dem.spatial_order.relabelled_sweeps = spy_on(saved[1], captured)
        nscd_step(scene, Detector(3, scene.box, alert, skin), params)
    finally:
        dem.spatial_order.SPATIAL_ORDER_ROWS, dem.spatial_order.relabelled_sweeps = saved
    return captured[0]


#: Mutable members of the sweeps' ``common`` tuple: velocity, spin, punch velocity,
#: impulse, status (dem/nscd.py, _sweeps).
MUTABLE = (12, 13, 14, 15, 16)


def kernel_variants(common: tuple) -> dict:
    """The four ways to sweep the captured solve: (order, layout) → a call of the sweeps.
    "table": the rows in the table's (kind, candidate, antagonist) order, "Morton" as
    captured; "in place" the standard kernel on the bodies as numbered, "relabelled" the
    standard arrays over first-touch body copies (COMPACT_LAYOUT off), "compact" the
    compact copies (dem/_kernels/compact_sweep.py)."""
    import dem.spatial_order
    from dem._kernels import gauss_seidel

    table = np.lexsort((common[2], common[1], common[0]))
    # The per-contact members: kind … friction (0–7), impulse and status (15, 16).
    in_table = tuple(a[table] if k < 8 or k in (15, 16) else a for k, a in enumerate(common))

    # Tolerance −1: every call makes exactly `sweeps` sweeps, whatever the impulses do.
    def in_place(arrays, sweeps):
        return gauss_seidel.sweep_until_change(*arrays, None, False, None, -1.0, sweeps)

    def relabelled(compact):
        def call(arrays, sweeps):
            dem.spatial_order.COMPACT_LAYOUT = compact
            try:
                return dem.spatial_order.relabelled_sweeps(arrays, None, False, None, -1.0, sweeps)
            finally:
                dem.spatial_order.COMPACT_LAYOUT = True

        return call

    return {
        ("table", "in place"): (in_table, in_place),
        ("table", "compact"): (in_table, relabelled(True)),
        ("Morton", "relabelled"): (common, relabelled(False)),
        ("Morton", "compact"): (common, relabelled(True)),
    }


def kernel_replay(sizes: list[int], steps: int, tiles: list[int], repeats: int) -> list[dict]:
    """The widened deposition of each of ``sizes`` stepped ``steps`` times: its last step's
    first solver call (k = 0 in ``tiles``: warm-started, as the run solves it), or its bed
    after the steps tiled k × k (:func:`captured_solve`, cold impulses), captured and
    swept PROBE_SWEEPS times by each of :func:`kernel_variants`, from copies of the same
    inputs, the variants alternating within each of ``repeats`` rounds: ns CPU (wall) a
    contact-sweep of the whole call (copies and packing included), medians; and how far
    the variants sharing an order end apart."""
    from bench_deep_bed import parameters_of, start

    import dem.spatial_order
    from dem.nscd import nscd_step

    rows = []
    for count in sizes:
        case = scale_case("widened", count)
        scene, detector = start(case)
        for _ in range(steps - 1):
            nscd_step(scene, detector, parameters_of(case))
        # The last step's first solver call, warm-started as in a run, rows in Morton order.
        saved = dem.spatial_order.SPATIAL_ORDER_ROWS, dem.spatial_order.relabelled_sweeps
        warm = []
        try:
            dem.spatial_order.SPATIAL_ORDER_ROWS = 0
            dem.spatial_order.relabelled_sweeps = spy_on(saved[1], warm)
            nscd_step(scene, detector, parameters_of(case))
        finally:
            dem.spatial_order.SPATIAL_ORDER_ROWS, dem.spatial_order.relabelled_sweeps = saved
        for k in tiles:
            solve = warm[0] if k == 0 else captured_solve(tiled_scene(scene, k), case)
            common, order = solve[0], solve[1]
            assert order is None  # the default sweep order: the rows' own
            for row in time_variants(common, repeats):
                rows.append({"deposited N": count, "solve": f"step {steps}, warm" if k == 0
                             else f"tiled {k} × {k}, cold",
                             "N": scene.bodies.count * max(k, 1) ** 2, **row})  # fmt: skip
                print(rows[-1], flush=True)
    return rows


def relative_difference(a: np.ndarray, b: np.ndarray) -> float:
    """max |a − b| / max |b| (0 when both are 0)."""
    scale = float(np.abs(b).max()) if b.size else 0.0
    return float(np.abs(a - b).max()) / scale if scale > 0.0 else float(np.abs(a - b).max())


def time_variants(common: tuple, repeats: int) -> list[dict]:
    """Each of :func:`kernel_variants` of the captured solve ``common`` for PROBE_SWEEPS
    sweeps from copies of the same inputs, alternating within each of ``repeats`` rounds:
    a row a variant (ns CPU and wall a contact-sweep, medians; how far its impulses and
    velocities end from its order's standard layout's, max |a − b| / max |b|)."""
    variants = kernel_variants(common)
    times = {key: ([], []) for key in variants}
    ends = {}
    n = common[0].size
    work = n * PROBE_SWEEPS  # contact-sweeps a call
    for _ in range(repeats):
        for key, (arrays, call) in variants.items():
            trial = tuple(a.copy() if m in MUTABLE else a for m, a in enumerate(arrays))
            wall, cpu = time.perf_counter(), time.process_time()
            done, _ = call(trial, PROBE_SWEEPS)
            times[key][1].append(time.perf_counter() - wall)
            times[key][0].append(time.process_time() - cpu)
            assert done == PROBE_SWEEPS
            ends[key] = [trial[m] for m in MUTABLE]
    rows = []
    for key in variants:
        twin = ("table", "in place") if key[0] == "table" else ("Morton", "relabelled")
        rows.append({
            "solved": n, "order": key[0], "layout": key[1],
            "ns CPU/contact-sweep (median)": float(np.median(times[key][0])) / work * 1e9,
            "ns wall": float(np.median(times[key][1])) / work * 1e9,
            "impulses: max rel. diff from its order's standard": relative_difference(
                ends[key][3], ends[twin][3]
            ),
            "velocities: max rel. diff": relative_difference(ends[key][0], ends[twin][0]),
        })  # fmt: skip
    return rows


ROW_KEYS = ("N", "spatial order rows", "compact rows", "Morton", "steps", "setup wall [s]",
            "max violation [m/s]", "wall/step median [s]",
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
    parser.add_argument("--spatial-rows", type=int, default=None,
                        help="dem.spatial_order.SPATIAL_ORDER_ROWS for the run")  # fmt: skip
    parser.add_argument("--compact-rows", type=int, default=None,
                        help="dem.spatial_order.COMPACT_ROWS for the run")  # fmt: skip
    parser.add_argument("--table-order", action="store_true",
                        help="large solves in the table's order (compact copies still): "
                             "dem.spatial_order.MORTON_ORDER off")  # fmt: skip
    parser.add_argument("--probe", action="store_true",
                        help="time the sweep alone on dense packings: numbering × row order")  # fmt: skip
    parser.add_argument("--repeats", type=int, default=3, help="steps timed a probe setting")
    parser.add_argument("--replay", type=int, nargs="*", default=None, metavar="K",
                        help="deposit --sizes[0] for --steps, time one fixed-sweep step of "
                             "its bed tiled K × K (table and spatial order)")  # fmt: skip
    parser.add_argument("--kernel", type=int, nargs="*", default=None, metavar="K",
                        help="deposit each of --sizes for --steps, capture its last step's "
                             "solve (K = 0) or one of its bed tiled K × K, time the sweeps "
                             "alone: table/Morton order × standard/compact layout")  # fmt: skip
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.kernel is not None:
        rows = kernel_replay(args.sizes, args.steps, args.kernel or [0, 1, 3], args.repeats)
        with open("/proc/loadavg") as file:
            load = " ".join(file.read().split()[:3])
        text = "\n".join([
            f"## Sweep layouts, `bench_scale.py --kernel {' '.join(map(str, args.kernel))} "
            f"--sizes {' '.join(map(str, args.sizes))} --steps {args.steps}`", "",
            f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC; {machine()}; load average at the end "
            f"{load}; {PROBE_SWEEPS} sweeps a call, medians of "
            f"{args.repeats}, the variants alternating.", "",
            markdown_table(rows), "",
        ])  # fmt: skip
        (args.out / "scale_kernel.md").write_text(text, encoding="utf-8")
        print(text)
        return 0
    if args.probe or args.replay is not None:
        if args.probe:
            rows = probe(args.sizes, args.repeats)
        else:
            rows = replay(args.sizes[0], args.steps, args.replay or [1, 3], args.repeats)
        with open("/proc/loadavg") as file:
            load = " ".join(file.read().split()[:3])
        text = "\n".join([
            f"## Contact order {'probe' if args.probe else 'replay'}, `bench_scale.py "
            f"{'--probe' if args.probe else '--replay ' + ' '.join(map(str, args.replay))} "
            f"--sizes {' '.join(map(str, args.sizes))} --steps {args.steps}`", "",
            f"{datetime.now(UTC):%Y-%m-%d %H:%M} UTC; {machine()}; load average at the end "
            f"{load}; steps of exactly {PROBE_SWEEPS} sweeps, medians of {args.repeats}.", "",
            markdown_table(rows), "",
        ])  # fmt: skip
        name = "scale_probe.md" if args.probe else "scale_replay.md"
        (args.out / name).write_text(text, encoding="utf-8")
        print(text)
        return 0
    if args.spatial_rows is not None or args.compact_rows is not None or args.table_order:
        import dem.spatial_order

        if args.spatial_rows is not None:
            dem.spatial_order.SPATIAL_ORDER_ROWS = args.spatial_rows
        if args.compact_rows is not None:
            dem.spatial_order.COMPACT_ROWS = args.compact_rows
        dem.spatial_order.MORTON_ORDER = not args.table_order
    if args.child is not None:
        run_one(args.scene, args.child, args.steps, args.wall_limit, args.out)
        return 0
    rows = []
    for count in args.sizes:
        wall, cpu = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
        command = [sys.executable, __file__, "--child", str(count), "--scene", args.scene,
                   "--steps", str(args.steps), "--wall-limit", str(args.wall_limit),
                   "--out", str(args.out)]  # fmt: skip
        if args.spatial_rows is not None:
            command += ["--spatial-rows", str(args.spatial_rows)]
        if args.compact_rows is not None:
            command += ["--compact-rows", str(args.compact_rows)]
        if args.table_order:
            command.append("--table-order")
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
