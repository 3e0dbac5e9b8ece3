"""The sweep's spatial order for large solves (dem/spatial_order.py, ``SPATIAL_ORDER_ROWS``): the
Morton order of the contacts against a naive twin, the relabelled body arrays bitwise
neutral, the compact sweeps of those solves (dem/_kernels/compact_sweep.py) the standard
kernel's to rounding (a force-driven punch keeps the standard kernel), a spatially
ordered step equal to the table-ordered one within the solver's tolerance (its impulses
stored back in table order, so the warm start carries), and the flagship far below the
threshold, so its steps are bitwise those of the table order."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from mechanics_scenes import scene_of
from test_nscd_kernel import random_problem
from test_nscd_solver import frames_of

import dem.spatial_order
from dem._kernels import compact_sweep, gauss_seidel
from dem._kernels import nscd as kernels
from dem.contacts import SPHERE_PUNCH, SPHERE_SPHERE
from dem.detection import Detector
from dem.nscd import NscdParameters, nscd_step
from dem.spatial_order import spatial_rows

NEVER = 1 << 62  # a threshold no solve reaches: the table order


def twin_morton_order(kind: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Morton codes written bit by bit, sorted by (kind, code) with numpy's stable lexsort."""
    dim = point.shape[1]
    bits = 20 if dim == 3 else 30
    low = point.min(axis=0)
    span = float((point.max(axis=0) - low).max())
    steps = (1 << bits) - 1
    cells = np.clip(((point - low) * (steps / span)).astype(np.int64), 0, steps)
    code = np.zeros(point.shape[0], dtype=np.int64)
    for axis in range(dim):
        for b in range(bits):
            code |= ((cells[:, axis] >> b) & 1) << (dim * b + axis)
    return np.lexsort((code, kind))


@pytest.mark.parametrize("dim", [2, 3])
def test_the_spatial_order_is_the_naive_morton_order_and_a_permutation(dim):
    rng = np.random.default_rng(dim)
    n = 5000
    point = rng.uniform(-0.1, 0.3, (n, dim))
    point[17] = point[4000]  # equal points: the stable order keeps them in row order
    point[18] = point[4000]
    kind = rng.integers(0, 3, n).astype(np.int64)
    kind[17] = kind[18] = kind[4000]
    order = np.empty(n, dtype=np.int64)
    kernels.spatial_order(kind, point, order)
    assert np.array_equal(np.sort(order), np.arange(n))
    assert np.array_equal(order, twin_morton_order(kind, point))
    ties = [k for k in order if k in (17, 18, 4000)]
    assert ties == [17, 18, 4000]
    # Contacts close in space are close in the order: a sweep's neighbours share bodies.
    steps = np.linalg.norm(np.diff(point[order], axis=0), axis=1)
    assert np.median(steps) < 0.2 * np.median(np.linalg.norm(np.diff(point, axis=0), axis=1))


def test_spatial_rows_keeps_the_table_order_below_the_threshold(monkeypatch):
    rng = np.random.default_rng(0)
    point = rng.uniform(0.0, 1.0, (50, 3))
    kind = np.zeros(50, dtype=np.int64)
    rows = np.flatnonzero(rng.uniform(size=50) < 0.5)
    monkeypatch.setattr(dem.spatial_order, "SPATIAL_ORDER_ROWS", rows.size + 1)
    assert spatial_rows(rows, kind, point) is rows
    monkeypatch.setattr(dem.spatial_order, "SPATIAL_ORDER_ROWS", rows.size)
    ordered = spatial_rows(rows, kind, point)
    assert np.array_equal(np.sort(ordered), rows)
    assert np.array_equal(ordered, rows[twin_morton_order(kind[rows], point[rows])])


def sweep_inputs(dim: int, seed: int, order_seed: int | None):
    """A random problem (test_nscd_kernel.random_problem) for the sweep kernels: its kinds,
    a random visiting order from ``order_seed`` (None: the rows' own order), and a function
    returning fresh copies of the sweeps' arguments (the ``common`` tuple of
    dem.nscd._sweeps: the velocities, impulses and statuses last, new each call)."""
    (kind, candidate, antagonist, normal, radius, inv_mass, inv_inertia, velocity, spin,
     punch_velocity, shift, friction, impulse) = random_problem(dim, seed=seed)  # fmt: skip
    frame, w_n, w_t = frames_of(dim, kind, candidate, antagonist, normal, radius, inv_mass,
                                inv_inertia)  # fmt: skip
    order = None
    if order_seed is not None:
        order = np.random.default_rng(order_seed).permutation(kind.size).astype(np.int64)

    def fresh() -> tuple:
        return (kind, candidate, antagonist, frame, w_n, w_t, shift, friction, radius,
                inv_mass, inv_inertia, 0.0, velocity.copy(), spin.copy(), punch_velocity.copy(),
                impulse.copy(), np.zeros(kind.size, dtype=np.int64))  # fmt: skip

    return kind, order, fresh


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("ordered", [False, True])
def test_relabelled_body_arrays_give_bitwise_the_sweeps_in_place(monkeypatch, dim, ordered):
    """Same arithmetic on the same values in the same order: equality is exact (the
    standard arrays over relabelled bodies: COMPACT_LAYOUT off)."""
    monkeypatch.setattr(dem.spatial_order, "COMPACT_LAYOUT", False)
    kind, order, fresh = sweep_inputs(dim, 11 + dim, 1 if ordered else None)
    params = NscdParameters(dt=1e-3, tolerance=1e-300, max_iterations=25)
    results = []
    for relabelled in (False, True):
        common = fresh()
        v, w, p, r, status = common[12:]
        if relabelled:
            out = dem.spatial_order.relabelled_sweeps(
                common, order, params.symmetric, None, params.tolerance, params.max_iterations
            )
        else:
            out = gauss_seidel.sweep_until_change(
                *common, order, False, None, params.tolerance, params.max_iterations
            )
        results.append((out, v, w, p, r, status))
    (out_a, *arrays_a), (out_b, *arrays_b) = results
    assert out_a == out_b
    for a, b in zip(arrays_a, arrays_b, strict=True):
        assert np.array_equal(a, b)
    # The relabelling did move the bodies: the problem has spheres shared by contacts.
    assert np.count_nonzero(kind == SPHERE_SPHERE) > 5


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize(
    ("ordered", "symmetric", "relaxation"),
    [(False, False, None), (True, False, None), (False, True, None), (True, True, 1.3)],
)
def test_the_compact_sweeps_equal_the_standard_ones_to_rounding(monkeypatch, dim, ordered,
                                                                symmetric, relaxation):  # fmt: skip
    """The compact copies (dem/_kernels/compact_sweep.py) against the standard kernel on
    the bodies in place, from the same inputs, in 2D and 3D, with walls and a
    velocity-driven punch, in the rows' order or an explicit one, symmetric and relaxed:
    the same contact sequence and the same law; only the products by the stored 1/w_n,
    1/w_t (and the squared stick test) round differently from the divisions."""
    kind, order, fresh = sweep_inputs(dim, 21 + dim, 2 if ordered else None)
    initial = fresh()
    friction, impulse = initial[7], initial[15]
    calls = []
    real = compact_sweep.compact_sweep_until_change
    monkeypatch.setattr(compact_sweep, "compact_sweep_until_change",
                        lambda *a: calls.append(1) or real(*a))  # fmt: skip
    results = []
    for compact in (False, True):
        common = fresh()
        v, w, _, r, status = common[12:]
        if compact:
            out = dem.spatial_order.relabelled_sweeps(common, order, symmetric, relaxation,
                                                      1e-300, 4)  # fmt: skip
        else:
            out = gauss_seidel.sweep_until_change(*common, order, symmetric, relaxation,
                                                  1e-300, 4)  # fmt: skip
        results.append((out, v, w, r, status))
    assert calls == [1]  # the compact kernel did the sweeps
    (out_a, v_a, w_a, r_a, s_a), (out_b, v_b, w_b, r_b, s_b) = results
    assert out_a[0] == out_b[0] == 4
    # An update rounds each of its ~30 operations to 2^-53 ≈ 1.1e-16 relative either way;
    # 4 sweeps of 30 contacts chain ~100 updates through shared bodies: 1e-12 relative
    # is that times ~100 of margin, and 1e-4 (the solver tolerance) is far away.
    for a, b in ((v_a, v_b), (w_a, w_b), (r_a, r_b)):
        assert np.abs(a - b).max() <= 1e-12 * np.abs(b).max()
    # The statuses agree (the law's stick/slip test is on b, away from its edge here),
    # except, relaxed, stick against slip for an impulse projected onto the cone's surface
    # (where the projection puts it: the strict test |r_t| < μ r_n then decides by an ulp).
    edge = s_a != s_b
    if relaxation is None:
        assert not edge.any()
    assert set(s_a[edge]) | set(s_b[edge]) <= {1, 2}
    norm_t = np.linalg.norm(r_b[:, 1:], axis=1)
    assert np.all(np.abs(norm_t - friction * r_b[:, 0])[edge] <= 1e-12 * r_b[edge, 0])
    assert not np.array_equal(r_a, r_b)  # the roundings did differ (the test can fail)
    # Every status occurs and the impulses moved: the test exercises the whole law.
    assert set(np.unique(s_b)) == {0, 1, 2} or dim == 2
    assert not np.array_equal(r_b, impulse)


def test_a_force_driven_punch_keeps_the_standard_kernel(monkeypatch):
    """Its contacts' blocks are not diagonal: the compact kernel is not called, and the
    relabelled standard sweeps are bitwise the sweeps in place."""
    (kind, candidate, antagonist, normal, radius, inv_mass, inv_inertia, velocity, spin,
     punch_velocity, shift, friction, impulse) = random_problem(3, seed=5)  # fmt: skip
    assert np.any(kind == SPHERE_PUNCH)
    frame, w_n, w_t = frames_of(3, kind, candidate, antagonist, normal, radius, inv_mass,
                                inv_inertia)  # fmt: skip
    monkeypatch.setattr(compact_sweep, "compact_sweep_until_change", None)  # a call fails
    results = []
    for relabelled in (False, True):
        v, w, p = velocity.copy(), spin.copy(), punch_velocity.copy()
        r, status = impulse.copy(), np.zeros(kind.size, dtype=np.int64)
        common = (kind, candidate, antagonist, frame, w_n, w_t, shift, friction, radius,
                  inv_mass, inv_inertia, 50.0, v, w, p, r, status)  # fmt: skip
        sweep = dem.spatial_order.relabelled_sweeps if relabelled else (
            lambda c, *rest: gauss_seidel.sweep_until_change(*c, *rest)
        )  # fmt: skip
        results.append((sweep(common, None, False, None, 1e-300, 10), v, w, p, r, status))
    (out_a, *arrays_a), (out_b, *arrays_b) = results
    assert out_a == out_b
    for a, b in zip(arrays_a, arrays_b, strict=True):
        assert np.array_equal(a, b)
    assert not np.array_equal(results[0][3], punch_velocity)  # the punch did move


def lattice_pile(shape=(6, 5, 4), friction: float = 0.3):
    """Spheres of 1 mm on a simple cubic lattice, each overlapping its neighbours and the
    walls by 2 µm (every contact loaded), numbered x fastest as loose_packing does, then
    shuffled so that the table order and the Morton order differ."""
    radius = 1e-3
    spacing = 2.0 * radius * (1.0 - 1e-3)
    grid = np.indices(shape[::-1]).reshape(3, -1)[::-1].T
    position = radius * (1.0 - 1e-3) + spacing * grid.astype(np.float64)
    position = position[np.random.default_rng(5).permutation(position.shape[0])]
    box = np.array(shape, dtype=np.float64) * spacing + 2.0 * radius
    return scene_of(position, radius, box, friction=friction)


def test_a_spatially_ordered_step_equals_the_table_order_within_the_tolerance(monkeypatch):
    """Frictionless, the step's velocities are unique (the minimum of a strictly convex
    problem); both orders solve it to 1e-11 on the impulses' change a sweep and agree."""
    params = NscdParameters(dt=1e-3, alert_distance=1e-4, tolerance=1e-11,
                            max_iterations=200_000, drive_punch=False)  # fmt: skip
    velocities = []
    for threshold in (NEVER, 0):
        monkeypatch.setattr(dem.spatial_order, "SPATIAL_ORDER_ROWS", threshold)
        scene = lattice_pile(friction=0.0)
        report = nscd_step(scene, Detector(3, scene.box, 1e-4, 5e-4), params)
        assert report.converged and report.solved > 300
        velocities.append(scene.bodies.velocity.copy())
    # The overlaps separate at β|g|/Δt = 1e-4 m/s; 1e-11 a sweep over the few thousand
    # sweeps this takes leaves an error of order 1e-8 of that: 1e-6 of it is the bound.
    speed = np.abs(velocities[0]).max()
    assert speed > 1e-5
    assert np.abs(velocities[0] - velocities[1]).max() < 1e-6 * speed
    assert not np.array_equal(velocities[0], velocities[1])  # the orders did differ


def test_a_compact_step_in_the_table_order_equals_the_in_place_one_within_the_tolerance(
    monkeypatch,
):
    """Solves from ``COMPACT_ROWS`` to ``SPATIAL_ORDER_ROWS`` contacts are swept over the
    compact copies in the table's own order: the frictionless step (unique velocities)
    agrees with the sweeps in place to the solver's tolerance, and not bitwise (the
    compact law is the same arithmetic rearranged)."""
    params = NscdParameters(dt=1e-3, alert_distance=1e-4, tolerance=1e-11,
                            max_iterations=200_000, drive_punch=False)  # fmt: skip
    monkeypatch.setattr(dem.spatial_order, "SPATIAL_ORDER_ROWS", NEVER)
    real = dem.spatial_order.relabelled_sweeps
    calls = []
    monkeypatch.setattr(dem.spatial_order, "relabelled_sweeps",
                        lambda *a: calls.append(a[1]) or real(*a))  # fmt: skip
    velocities = []
    for compact_rows in (NEVER, 0):
        monkeypatch.setattr(dem.spatial_order, "COMPACT_ROWS", compact_rows)
        scene = lattice_pile(friction=0.0)
        report = nscd_step(scene, Detector(3, scene.box, 1e-4, 5e-4), params)
        assert report.converged and report.solved > 300
        velocities.append(scene.bodies.velocity.copy())
        assert bool(calls) == (compact_rows == 0)
    assert all(order is None for order in calls)  # the table order: no permutation
    # The bound of the spatially ordered twin above, for the same reason.
    speed = np.abs(velocities[0]).max()
    assert speed > 1e-5
    assert np.abs(velocities[0] - velocities[1]).max() < 1e-6 * speed
    assert not np.array_equal(velocities[0], velocities[1])


def test_the_impulses_are_stored_back_in_the_table_order_and_carry(monkeypatch):
    """With friction and the spatial order: each particle's change of momentum over the
    step is the sum of its contacts' impulses as the table stores them, row by row (the
    sweeps apply exactly those increments; a row's impulse stored under another row's key
    breaks it), and the next step, warm-started from them, needs far fewer sweeps."""
    monkeypatch.setattr(dem.spatial_order, "SPATIAL_ORDER_ROWS", 0)
    params = NscdParameters(dt=1e-3, alert_distance=1e-4, tolerance=1e-8,
                            max_iterations=200_000, drive_punch=False)  # fmt: skip
    scene = lattice_pile(friction=0.3)
    detector = Detector(3, scene.box, 1e-4, 5e-4)
    bodies = scene.bodies
    reports = []
    for _ in range(3):
        start = bodies.velocity.copy()
        reports.append(nscd_step(scene, detector, params))
    table = scene.candidates
    n = table.count
    frame, w_n, w_t = np.empty((n, 3, 3)), np.empty(n), np.empty(n)
    inv_mass = 1.0 / bodies.mass
    kernels.build_frames(table.kind, table.candidate, table.antagonist, table.normal,
                         bodies.radius, inv_mass, 1.0 / bodies.inertia, 0.0, frame, w_n, w_t)  # fmt: skip
    impulse = np.einsum("ak,akd->ad", table.impulse, frame)
    balance = np.zeros_like(bodies.velocity)
    np.add.at(balance, table.candidate, impulse)
    spheres = table.kind == SPHERE_SPHERE
    np.add.at(balance, table.antagonist[spheres], -impulse[spheres])
    change = bodies.mass[:, None] * (bodies.velocity - start - params.dt * scene.gravity)
    # Round-off of the incremental updates: ~1e-16 relative per update, thousands of them.
    assert np.abs(balance - change).max() < 1e-9 * np.abs(change).max()
    assert reports[0].solved > 300
    assert reports[2].iterations < 0.5 * reports[0].iterations


def stepped_with_and_without_the_thresholds(monkeypatch, case, steps: int) -> list:
    """``steps`` steps of ``case`` from its start (bench_deep_bed.start) with the module's
    thresholds, then with both the spatial order's and the compact copies' out of reach:
    [(velocities, impulses, reports)] for each."""
    from bench_deep_bed import parameters_of, start

    results = []
    for threshold in (None, NEVER):
        if threshold is not None:
            monkeypatch.setattr(dem.spatial_order, "SPATIAL_ORDER_ROWS", threshold)
            monkeypatch.setattr(dem.spatial_order, "COMPACT_ROWS", threshold)
        scene, detector = start(case)
        params = parameters_of(case)
        reports = [nscd_step(scene, detector, params) for _ in range(steps)]
        results.append((scene.bodies.velocity.copy(), scene.candidates.impulse.copy(), reports))
    return results


def test_the_flagship_is_far_below_the_threshold_and_its_steps_are_bitwise_unchanged(
    monkeypatch,
):
    """The flagship punching's table (about 2450 rows) is swept in the table order: its
    steps are bitwise those with the spatial order and the compact copies switched off."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bench_deep_bed import punching_case

    case = punching_case()
    results = stepped_with_and_without_the_thresholds(monkeypatch, case, 20)
    (v_a, r_a, reports_a), (v_b, r_b, reports_b) = results
    # Margin: the punching's table grows little (2449 rows at its step 300).
    assert max(report.candidates for report in reports_a) < dem.spatial_order.COMPACT_ROWS / 3
    assert np.array_equal(v_a, v_b) and np.array_equal(r_a, r_b)
    assert [r.iterations for r in reports_a] == [r.iterations for r in reports_b]


@pytest.mark.parametrize("scene_name", ["punch_3d deposition", "deep bed"])
def test_solves_below_the_threshold_never_reach_the_compact_kernel(monkeypatch, scene_name):
    """``punch_3d``'s deposition (the widened bench_scale scene at 400 spheres) and the
    quick deep bed (600 spheres of 6.4 mm) are far below ``COMPACT_ROWS``: neither
    the spatial order nor the compact copies run, so their steps are bitwise those with
    the threshold out of reach (a spy on the spatial path would see any call)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import bench_scale
    from bench_deep_bed import SIZES, deep_bed_case

    if scene_name == "deep bed":
        count, width, depth, _ = SIZES["quick"]
        case = deep_bed_case(count, width, depth)
    else:
        case = bench_scale.scale_case("widened", 400)
    calls = []
    real = dem.spatial_order.relabelled_sweeps  # the way to the compact kernel (nscd.py)
    monkeypatch.setattr(dem.spatial_order, "relabelled_sweeps",
                        lambda *a: calls.append(1) or real(*a))  # fmt: skip
    results = stepped_with_and_without_the_thresholds(monkeypatch, case, 25)
    assert calls == []
    (v_a, r_a, reports_a), (v_b, r_b, reports_b) = results
    assert max(reports_a[-1].candidates, 1) < dem.spatial_order.COMPACT_ROWS / 10
    s_a, s_b = ([r.iterations for r in reports] for reports in (reports_a, reports_b))
    assert np.array_equal(v_a, v_b) and np.array_equal(r_a, r_b) and s_a == s_b
    assert sum(s_a) > 0  # the steps did sweep
