"""The slab-parallel sweep (dem/parallel_sweep.py, dem/_kernels/slab_sweep.py): the
partition against its naive twin and its invariants, the sweep against the serial kernel
in the same order (bitwise), on one and two threads (bitwise), and whole steps against
the serial sweep (within the solver's tolerance)."""

from __future__ import annotations

import copy
from types import SimpleNamespace

import numba
import numpy as np
import pytest
from test_nscd_solver import pile, settle, slabs_at_every_size

from dem import parallel_sweep
from dem._kernels import gauss_seidel, slab_sweep
from dem._kernels import nscd as kernels
from dem._kernels.codes import SPHERE_PUNCH, SPHERE_SPHERE, SPHERE_WALL
from dem.detection import Detector
from dem.nscd import NscdParameters, nscd_step
from dem.obstacles import DRIVE_FORCE, PUNCH_BOX, Punch, PunchDrive

REACH = 3.2e-3  # contacts join particles closer than this [m] (radii 1–1.5 mm)


def random_bed(dim: int, count: int, side: float, seed: int, punch: bool):
    """Particles scattered in a box of width ``side`` [m]; contacts between particles
    closer than REACH, with the floor under the lowest and (``punch``) with a punch over
    the highest; the rows sorted by (kind, candidate, antagonist) like the candidate
    table. Returns the scene the partition reads and the serial kernel's arguments."""
    rng = np.random.default_rng(seed)
    position = rng.uniform(0.0, side, (count, dim))
    position[:, -1] *= 0.01 / side  # a bed 10 mm deep
    radius = rng.uniform(1e-3, 1.5e-3, count)
    mass = 4.0 / 3.0 * np.pi * radius**3 * 7800.0
    inv_mass, inv_inertia = 1.0 / mass, 1.0 / (0.4 * mass * radius**2)
    rows = []
    for i in range(count):
        for j in range(i + 1, count):
            if np.linalg.norm(position[i] - position[j]) < REACH:
                rows.append((SPHERE_SPHERE, i, j))
        if position[i, -1] < 2e-3:
            rows.append((SPHERE_WALL, i, 2 * (dim - 1)))
        if punch and position[i, -1] > 8e-3:
            rows.append((SPHERE_PUNCH, i, 0))
    kind, candidate, antagonist = (
        np.array(c, dtype=np.int64) for c in zip(*sorted(rows), strict=True)
    )
    normal = np.zeros((kind.size, dim))
    between = kind == SPHERE_SPHERE
    branch = position[candidate[between]] - position[antagonist[between]]
    normal[between] = branch / np.linalg.norm(branch, axis=1)[:, None]
    normal[kind == SPHERE_WALL, -1] = 1.0
    normal[kind == SPHERE_PUNCH, -1] = -1.0
    punch_inv_mass = 1.0 / 0.05 if punch else 0.0
    frame = np.empty((kind.size, dim, dim))
    w_n, w_t = np.empty(kind.size), np.empty(kind.size)
    kernels.build_frames(
        kind, candidate, antagonist, normal, radius, inv_mass, inv_inertia, punch_inv_mass,
        frame, w_n, w_t,
    )  # fmt: skip
    velocity = rng.normal(scale=0.05, size=(count, dim))
    velocity[:, -1] -= 0.1  # mostly approaching: most contacts load
    spin = rng.normal(scale=5.0, size=(count, 1 if dim == 2 else 3))
    punch_velocity = np.zeros(dim)
    punch_velocity[-1] = -0.05
    shift = rng.uniform(-0.02, 0.02, kind.size)
    friction = rng.uniform(0.1, 0.6, kind.size)
    impulse = rng.uniform(0.0, 1e-7, (kind.size, dim))
    status = np.zeros(kind.size, dtype=np.int64)
    gravity = np.zeros(dim)
    gravity[-1] = -9.81
    box = np.full(dim, side)
    box[-1] = 0.01
    scene = SimpleNamespace(
        bodies=SimpleNamespace(position=position, count=count), box=box, gravity=gravity
    )
    common = (kind, candidate, antagonist, frame, w_n, w_t, shift, friction, radius, inv_mass,
              inv_inertia, punch_inv_mass, velocity, spin, punch_velocity, impulse, status)  # fmt: skip
    return scene, common


def fresh(common):
    return tuple(x.copy() if isinstance(x, np.ndarray) else x for x in common)


def twin_partition(kind, candidate, antagonist, order, position, axis, punch_is_body, max_slabs,
                   min_contacts):  # fmt: skip
    """The partition rule (partition_slabs' docstring) in plain Python: (slabs, each
    particle's slab, the task ids of the contacts in ``order``, the interfaces split)."""
    x = position[:, axis]
    lo, hi = float(x.min()), float(x.max())
    extent = hi - lo
    pairs = [a for a in range(kind.size) if kind[a] == SPHERE_SPHERE]
    reach = max((abs(x[candidate[a]] - x[antagonist[a]]) for a in pairs), default=0.0)
    slabs = max_slabs
    if reach > 0:
        slabs = min(slabs, int(extent / reach))
    slabs = min(slabs, len(order) // min_contacts)
    slabs -= slabs % 2
    if slabs < 2 or extent <= 0:
        slabs = 1
    bins = 64 * slabs
    scale = bins / extent
    bin_of = [min(int((x[b] - lo) * scale), bins - 1) for b in range(x.size)]
    histogram = [0] * bins
    for alpha in order:
        histogram[bin_of[candidate[alpha]]] += 1
    slab_of_bin, running = [], 0
    for count in histogram:  # a bin's slab: the contacts in the bins before it
        slab_of_bin.append(min(running * slabs // len(order), slabs - 1))
        running += count
    slab = np.array([slab_of_bin[bin_of[b]] for b in range(x.size)])
    tasks = []
    for alpha in order:
        i, j = candidate[alpha], antagonist[alpha]
        if kind[alpha] == SPHERE_PUNCH and punch_is_body:
            tasks.append(2 * slabs - 1)
        elif kind[alpha] != SPHERE_SPHERE or slab[i] == slab[j]:
            tasks.append(slab[i])
        elif abs(slab[i] - slab[j]) == 1:
            tasks.append(slabs + min(slab[i], slab[j]))
        else:
            tasks.append(2 * slabs - 1)
    interfaces = {}
    for alpha, task in zip(order, tasks, strict=True):
        if slabs <= task < 2 * slabs - 1:
            for body in (candidate[alpha], antagonist[alpha]):
                interfaces.setdefault(body, set()).add(task)
    split = any(len(found) > 1 for found in interfaces.values())
    return slabs, slab, tasks, split


def moved_bodies(kind, candidate, antagonist, alpha, punch_is_body, count):
    """The bodies a contact's update writes: its particles, and the force-driven punch."""
    bodies = {int(candidate[alpha])}
    if kind[alpha] == SPHERE_SPHERE:
        bodies.add(int(antagonist[alpha]))
    if kind[alpha] == SPHERE_PUNCH and punch_is_body:
        bodies.add(count)  # the punch, one body more
    return bodies


CASES = [  # (dim, particles, box width [m], force-driven punch)
    (2, 150, 0.06, False),
    (2, 150, 0.06, True),
    (3, 300, 0.02, False),
    (3, 300, 0.02, True),
    (3, 600, 0.06, True),
]


@pytest.mark.parametrize(("dim", "count", "side", "punch"), CASES)
def test_partition_matches_its_naive_twin(monkeypatch, dim, count, side, punch):
    monkeypatch.setattr(parallel_sweep, "MIN_SLAB_CONTACTS", 1)  # small scenes, several slabs
    scene, common = random_bed(dim, count, side, seed=dim + count, punch=punch)
    kind, candidate, antagonist = common[:3]
    order = np.random.default_rng(5).permutation(kind.size).astype(np.int64)
    part = parallel_sweep.partition(scene, kind, candidate, antagonist, order, punch)
    slabs, slab, tasks, split = twin_partition(
        kind, candidate, antagonist, order, scene.bodies.position, part.axis, punch,
        parallel_sweep.MAX_SLABS, 1,
    )  # fmt: skip
    assert part.axis == 0  # the box's widest horizontal axis (x; y is as wide in 3D)
    assert part.slabs == slabs > 1
    assert np.array_equal(part.slab, slab)
    # The tasks in sweep order: interiors, interfaces (even then odd k when split), serial.
    interfaces = list(range(slabs - 1))
    if split:
        interfaces = interfaces[0::2] + interfaces[1::2]
    sequence = list(range(slabs)) + [slabs + k for k in interfaces] + [2 * slabs - 1]
    tasks = np.array(tasks)
    for rank, task in enumerate(sequence):
        members = part.grouped[part.task_start[rank] : part.task_start[rank + 1]]
        assert members.tolist() == order[tasks == task].tolist()  # in order's order
    expected_phases = [0, slabs, slabs + slabs // 2 if split else 2 * slabs - 1, 2 * slabs - 1,
                       2 * slabs]  # fmt: skip
    assert part.phase_start.tolist() == expected_phases
    # Slab order of the particles: by slab; within a slab by the sweep's first touch, then
    # the untouched ones by index.
    first_touch = 2 * kind.size + np.arange(count)  # the untouched: after, by index
    for p, alpha in reversed(list(enumerate(part.grouped))):
        if kind[alpha] == SPHERE_SPHERE:
            first_touch[antagonist[alpha]] = 2 * p + 1  # the candidate, then the antagonist
        first_touch[candidate[alpha]] = 2 * p
    assert np.array_equal(np.argsort(part.renumber), np.lexsort((first_touch, slab)))


@pytest.mark.parametrize(("dim", "count", "side", "punch"), CASES)
def test_partition_invariants(monkeypatch, dim, count, side, punch):
    monkeypatch.setattr(parallel_sweep, "MIN_SLAB_CONTACTS", 1)
    scene, common = random_bed(dim, count, side, seed=7 * dim + count, punch=punch)
    kind, candidate, antagonist = common[:3]
    order = np.arange(kind.size, dtype=np.int64)
    part = parallel_sweep.partition(scene, kind, candidate, antagonist, order, punch)
    assert part.slabs > 1
    # Every contact in exactly one task.
    assert sorted(part.grouped.tolist()) == list(range(kind.size))
    assert part.task_start[-1] == kind.size
    # No two tasks of one phase write the same body (the force-driven punch included).
    for phase in range(slab_sweep.PHASES):
        owner = {}
        for task in range(part.phase_start[phase], part.phase_start[phase + 1]):
            for alpha in part.grouped[part.task_start[task] : part.task_start[task + 1]]:
                for body in moved_bodies(kind, candidate, antagonist, alpha, punch, count):
                    assert owner.setdefault(body, task) == task, f"phase {phase} shares {body}"
    # Interior tasks keep to their slab, interfaces to their two; the punch is serial.
    slabs = part.slabs
    for task in range(2 * slabs):
        members = part.grouped[part.task_start[task] : part.task_start[task + 1]]
        for alpha in members:
            bodies = moved_bodies(kind, candidate, antagonist, alpha, False, count)
            found = {int(part.slab[b]) for b in bodies}
            if task < slabs:
                assert found == {task}
            elif task < 2 * slabs - 1:
                k = task - slabs if part.phase_start[2] == part.phase_start[3] else None
                assert len(found) == 2 and max(found) - min(found) == 1
                if k is not None:
                    assert found == {k, k + 1}
    if punch:
        serial = part.grouped[part.task_start[-2] :]
        assert set(np.flatnonzero(kind == SPHERE_PUNCH)) <= set(serial.tolist())
    # The interfaces run in two phases exactly when a particle is in two of them (slabs
    # narrower than twice the reach); CASES has both.
    interfaces = {}
    for task in range(slabs, 2 * slabs - 1):
        for alpha in part.grouped[part.task_start[task] : part.task_start[task + 1]]:
            for body in (candidate[alpha], antagonist[alpha]):
                interfaces.setdefault(int(body), set()).add(task)
    split = part.phase_start[2] != part.phase_start[3]
    assert split == any(len(found) > 1 for found in interfaces.values())


@pytest.mark.parametrize(("dim", "count", "side", "punch"), CASES)
@pytest.mark.parametrize(("symmetric", "relaxation"), [(False, None), (True, None), (True, 1.3)])
def test_slab_sweep_is_the_serial_sweep_in_task_order_bitwise(
    monkeypatch, dim, count, side, punch, symmetric, relaxation
):
    monkeypatch.setattr(parallel_sweep, "MIN_SLAB_CONTACTS", 1)
    scene, common = random_bed(dim, count, side, seed=dim * count, punch=punch)
    kind, candidate, antagonist, frame = common[:4]
    part = parallel_sweep.partition(
        scene, kind, candidate, antagonist, np.arange(kind.size, dtype=np.int64), punch
    )
    parallel, serial = fresh(common), fresh(common)
    done = parallel_sweep.sweep(
        scene, (kind, candidate, antagonist, frame), parallel, None, punch, symmetric,
        relaxation, 0.0, 6,
    )  # fmt: skip
    gauss_seidel.sweep_until_change(*serial, part.grouped, symmetric, relaxation, 0.0, 6)
    assert done[0] == 6
    # velocity, spin, punch velocity, impulse, status: the same updates in the same order.
    for ours, theirs in zip(parallel[12:], serial[12:], strict=True):
        assert np.array_equal(ours, theirs)
    assert np.any(parallel[15] != common[15])  # the sweeps did change the impulses


@pytest.mark.parametrize("punch", [False, True])
def test_slab_sweep_is_bitwise_the_same_on_one_and_two_threads(monkeypatch, punch):
    monkeypatch.setattr(parallel_sweep, "MIN_SLAB_CONTACTS", 1)
    scene, common = random_bed(3, 600, 0.06, seed=21, punch=punch)
    arguments = common[:4]
    threads = numba.get_num_threads()
    runs = []
    try:
        for count in (2, 2, 1):
            numba.set_num_threads(min(count, numba.config.NUMBA_NUM_THREADS))
            state = fresh(common)
            # A stopping tolerance that ends the sweeps early: the stopping test's sums too
            # must not depend on the threads.
            done = parallel_sweep.sweep(
                scene, arguments, state, None, punch, True, None, 1e-6, 2000
            )
            runs.append((done, state[12:]))
    finally:
        numba.set_num_threads(threads)
    assert runs[0][0][0] < 2000  # stopped on the tolerance (192 and 586 sweeps), not the cap
    for done, state in runs[1:]:
        assert done == runs[0][0]
        for ours, theirs in zip(state, runs[0][1], strict=True):
            assert np.array_equal(ours, theirs)


def test_one_slab_is_the_serial_sweep():
    """Under MIN_SLAB_CONTACTS a slab, the parallel sweep is the serial kernel's, bitwise."""
    scene, common = random_bed(3, 300, 0.02, seed=4, punch=False)
    kind, candidate, antagonist, frame = common[:4]
    assert kind.size < 2 * parallel_sweep.MIN_SLAB_CONTACTS
    parallel, serial = fresh(common), fresh(common)
    done = parallel_sweep.sweep(
        scene, (kind, candidate, antagonist, frame), parallel, None, False, False, None, 1e-8, 200
    )
    assert done == gauss_seidel.sweep_until_change(*serial, None, False, None, 1e-8, 200)
    for ours, theirs in zip(parallel[12:], serial[12:], strict=True):
        assert np.array_equal(ours, theirs)


def punched_pile(dim: int, count: int, seed: int):
    """test_nscd_solver's pile of ``count`` spheres with a force-driven punch resting on it."""
    scene = pile(dim, count, seed=seed)
    top = float(np.max(scene.bodies.position[:, -1] + scene.bodies.radius))
    half = np.full(dim, 4e-3)
    half[-1] = 2e-3
    centre = np.full(dim, 6e-3)
    centre[-1] = top + 2e-5 + half[-1]
    scene.punch = Punch(
        PUNCH_BOX, centre, half, np.zeros(dim), 0, 293.15, 2e-3,
        PunchDrive(DRIVE_FORCE, 0.01, 1e-3, 0.5), top,
    )  # fmt: skip
    return scene


@pytest.mark.parametrize("dim", [2, 3])
def test_parallel_step_with_a_force_driven_punch_solves_the_serial_step(monkeypatch, dim):
    seen = slabs_at_every_size(monkeypatch)
    # 1e-7: in 2D the pile under the force-driven punch does not reach 1e-9 within 50 000
    # sweeps with either sweep (measured); 1e-7 takes 35. The sweeps alone (finisher
    # "none"), as the test compares two sweeps: with the finisher in both runs (its default)
    # the 2D step from this settled pile took 405 sweep-equivalents (72 CG) and the two
    # velocities differed by 4.2e-6 m/s against the bound's 2.6e-6 (nscd.RESERVE had
    # changed the settling); the finisher's stop on a relative change leaves more of the
    # error than two Gauss–Seidel orders do (docs/performance.md, the mass-ratio row).
    tolerance = 1e-7
    base = NscdParameters(dt=1e-3, tolerance=tolerance, max_iterations=50_000, alert_distance=1e-4,
                          finisher="none")  # fmt: skip
    scene = punched_pile(dim, 24 if dim == 2 else 60, seed=dim + 20)  # 8 and 7 layers
    settle(scene, base, 30)  # the punch pressed into a settled pile
    results = {}
    for parallel in (False, True):
        twin = copy.deepcopy(scene)
        detector = Detector(dim, twin.box, base.alert_distance, 5e-4)
        report = nscd_step(twin, detector, NscdParameters(**{**vars(base), "parallel": parallel}))
        assert report.converged
        results[parallel] = (twin.bodies.velocity, twin.punch.velocity, report.punch_force)
    # The parallel sweep ran with slabs and the punch's contacts in the serial group.
    assert seen and seen[-1].slabs > 1 and seen[-1].task_start[-1] > seen[-1].task_start[-2]
    assert results[True][2] > 0.0  # the punch bears on the pile
    # As test_nscd_solver's: two orders converged to e ≤ tolerance differ by a few
    # tolerances of the velocity the impulses cancel, here (g + F/M_punch)·Δt (0.26 m/s:
    # the punch's drive, 0.5 N on 2 g, dwarfs gravity).
    drive = scene.punch.drive.force / scene.punch.mass
    scale = (9.81 + drive) * base.dt
    assert np.max(np.abs(results[True][0] - results[False][0])) <= 100 * tolerance * scale
    assert np.max(np.abs(results[True][1] - results[False][1])) <= 100 * tolerance * scale
