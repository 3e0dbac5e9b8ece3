"""Contact detection (dem.detection) against naive O(N²) twins and analytic distances.

Tolerance used throughout: gaps, normals and contact points are compared with the naive
numpy computation to 1e-12 relative, with an absolute floor of 1e-12 times the scene's
length scale (the box). Both sides evaluate the same closed forms in float64 but in a
different operation order (numpy reductions, ``Punch.closest_point``), so they differ by
a few ulps of coordinates of size ≤ box, about 1e-17 m; a gap is a difference of such
lengths, so its error is absolute, not relative to the (possibly tiny) gap. 1e-12 leaves
four orders of magnitude of margin over rounding, yet is 1e-9 of a particle radius: any
real mistake (a wrong face, a sign, a missing R) is many orders larger.
"""

from __future__ import annotations

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dem.bodies import Bodies, rot_dim
from dem.contacts import SPHERE_PUNCH, SPHERE_SPHERE, SPHERE_WALL, CandidateTable
from dem.detection import MAX_CELLS_PER_PARTICLE, Detector
from dem.errors import InputError
from dem.obstacles import DRIVE_VELOCITY, PUNCH_BOX, PUNCH_CYLINDER, Punch, PunchDrive, box_walls

RTOL = 1e-12  # see the module docstring
ALERT = 1.0e-4  # m, the punch_2d default (0.1 R_min)
SKIN = 5.0e-4  # m (0.5 R_min)


# --------------------------------------------------------------------------- scenes


def make_bodies(position: np.ndarray, radius: np.ndarray) -> Bodies:
    position = np.array(position, dtype=np.float64)
    n, dim = position.shape
    ones = np.ones(n)
    return Bodies(
        position=position,
        velocity=np.zeros((n, dim)),
        spin=np.zeros((n, rot_dim(dim))),
        radius=np.array(radius, dtype=np.float64),
        material=np.zeros(n, dtype=np.int64),
        mass=ones.copy(),
        inertia=ones.copy(),
        temperature=np.full(n, 293.15),
        heat_capacity=ones.copy(),
    )


def make_punch(shape: int, centre, half) -> Punch:
    centre = np.array(centre, dtype=np.float64)
    return Punch(
        shape=shape,
        centre=centre,
        half=np.array(half, dtype=np.float64),
        velocity=np.zeros_like(centre),
        material=0,
        temperature=1273.15,
        mass=1.0,
        drive=PunchDrive(DRIVE_VELOCITY, 0.01, 0.002, 0.0),
        surface_reference=0.0,
    )


def random_scene(dim: int, n: int, punch_shape: int, seed: int):
    """Radii uniform in [1, 2] mm, uniform centres (many overlaps), a tenth placed near the
    walls, a tenth around the punch (inside, at faces, edges, corners), a few outside."""
    rng = np.random.default_rng(seed)
    box = np.array([0.12, 0.15]) if dim == 2 else np.array([0.06, 0.05, 0.07])
    radius = rng.uniform(1e-3, 2e-3, n)
    position = rng.uniform(0.0, 1.0, (n, dim)) * box
    near_wall = rng.choice(n, n // 10, replace=False)
    for i in near_wall:
        axis = rng.integers(dim)
        distance = radius[i] + rng.uniform(-0.5e-3, 1.0e-3)
        position[i, axis] = distance if rng.random() < 0.5 else box[axis] - distance
    centre = box * np.array([0.5] * (dim - 1) + [0.7])
    half = np.array([0.015, 0.01]) if dim == 2 else np.array([0.012, 0.009, 0.008])
    if punch_shape == PUNCH_CYLINDER:
        half[1] = half[0]  # radius half[0], half height half[-1]
    punch = make_punch(punch_shape, centre, half)
    reach = np.abs(half) + 3e-3
    near_punch = rng.choice(np.setdiff1d(np.arange(n), near_wall), n // 10, replace=False)
    position[near_punch] = centre + rng.uniform(-1.0, 1.0, (near_punch.size, dim)) * reach
    outside = rng.choice(n, 5, replace=False)
    position[outside, 0] = rng.uniform(-2e-3, -1e-4, 5)  # just outside the low x wall
    return box, make_bodies(position, radius), box_walls(box, 0, 293.15), punch


# --------------------------------------------------------------------------- naive twins


def naive_punch(punch: Punch, position: np.ndarray, radius: np.ndarray):
    """Gap (N,) and normal (N, dim) from the reference closest point, faces by brute force."""
    x = np.atleast_2d(position)
    e = x - punch.closest_point(x)
    distance = np.linalg.norm(e, axis=1)
    low, high = punch.bounds()
    dim = x.shape[1]
    # Inside is decided from the shape, not from e = 0: c + (x − c) need not round to x.
    if punch.shape == PUNCH_CYLINDER:
        rho = np.linalg.norm(x[:, :2] - punch.centre[:2], axis=1)
        outside = (rho > punch.half[0]) | (x[:, -1] < low[-1]) | (x[:, -1] > high[-1])
    else:
        outside = np.any((x < low) | (x > high), axis=1)
    faces_depth, faces_normal = [], []
    if punch.shape == PUNCH_CYLINDER:
        radial = x[:, :2] - punch.centre[:2]
        rho = np.linalg.norm(radial, axis=1)
        unit = np.where(rho[:, None] > 0, radial / np.where(rho > 0, rho, 1.0)[:, None], [1.0, 0.0])
        faces_depth.append(punch.half[0] - rho)
        faces_normal.append(np.column_stack([unit, np.zeros(len(x))]))
        axes = [dim - 1]
    else:
        axes = range(dim)
    for axis in axes:
        for depth, sign in ((x[:, axis] - low[axis], -1.0), (high[axis] - x[:, axis], 1.0)):
            normal = np.zeros_like(x)
            normal[:, axis] = sign
            faces_depth.append(depth)
            faces_normal.append(normal)
    nearest = np.argmin(np.stack(faces_depth), axis=0)  # first minimum: the kernels' tie rule
    inside_normal = np.stack(faces_normal)[nearest, np.arange(len(x))]
    inside_depth = np.stack(faces_depth)[nearest, np.arange(len(x))]
    safe = np.where(outside, distance, 1.0)
    normal = np.where(outside[:, None], e / safe[:, None], inside_normal)
    gap = np.where(outside, distance, -inside_depth) - radius
    return gap, normal


def naive_geometry(keys, position, radius, walls, punch):
    """Gap, normal and point of given keys (m, 3), computed directly in numpy."""
    kind, i, j = keys.T
    dim = position.shape[1]
    gap = np.empty(len(keys))
    normal = np.empty((len(keys), dim))
    pair = kind == SPHERE_SPHERE
    d = position[i[pair]] - position[j[pair]]
    distance = np.sqrt(np.sum(d * d, axis=1))
    gap[pair] = distance - radius[i[pair]] - radius[j[pair]]
    normal[pair] = d / distance[:, None]
    wall = kind == SPHERE_WALL
    if wall.any():
        n_w = walls.normal[j[wall]]
        gap[wall] = (
            np.sum(n_w * position[i[wall]], axis=1) - walls.offset[j[wall]] - radius[i[wall]]
        )
        normal[wall] = n_w
    on_punch = kind == SPHERE_PUNCH
    if on_punch.any():
        gap[on_punch], normal[on_punch] = naive_punch(
            punch, position[i[on_punch]], radius[i[on_punch]]
        )
    point = position[i] - normal * (radius[i] + gap / 2)[:, None]
    return gap, normal, point


def naive_keys(position, radius, walls, punch, threshold):
    """Every (kind, candidate, antagonist) with gap ≤ threshold by exhaustive search, sorted."""
    keys = []
    n = len(radius)
    for i in range(n - 1):
        d = position[i] - position[i + 1 :]
        gap = np.sqrt(np.sum(d * d, axis=1)) - radius[i] - radius[i + 1 :]
        keys += [(SPHERE_SPHERE, i, j) for j in np.flatnonzero(gap <= threshold) + i + 1]
    if walls is not None:
        gap = position @ walls.normal.T - walls.offset - radius[:, None]
        keys += [(SPHERE_WALL, i, k) for i, k in zip(*np.nonzero(gap <= threshold), strict=True)]
    if punch is not None:
        gap, _ = naive_punch(punch, position, radius)
        keys += [(SPHERE_PUNCH, i, 0) for i in np.flatnonzero(gap <= threshold)]
    keys = np.array(keys, dtype=np.int64).reshape(-1, 3)
    return keys[np.lexsort(keys.T[::-1])]


def assert_geometry(table, keys, bodies, walls, punch, scale):
    gap, normal, point = naive_geometry(keys, bodies.position, bodies.radius, walls, punch)
    np.testing.assert_allclose(table.gap, gap, rtol=RTOL, atol=RTOL * scale)
    np.testing.assert_allclose(table.normal, normal, rtol=RTOL, atol=RTOL)
    np.testing.assert_allclose(table.point, point, rtol=RTOL, atol=RTOL * scale)


def assert_matches_naive(table, bodies, walls, punch, threshold, scale):
    keys = naive_keys(bodies.position, bodies.radius, walls, punch, threshold)
    np.testing.assert_array_equal(table.keys(), keys)
    assert_geometry(table, keys, bodies, walls, punch, scale)


def assert_sorted(table):
    keys = table.keys()
    order = np.lexsort(keys.T[::-1])
    np.testing.assert_array_equal(order, np.arange(len(keys)))
    assert len(np.unique(keys, axis=0)) == len(keys), "duplicate keys"
    pair = table.kind == SPHERE_SPHERE
    assert np.all(table.candidate[pair] < table.antagonist[pair])


SCENES = [
    pytest.param(2, 1500, PUNCH_BOX, 1, id="2d-rectangle"),
    pytest.param(3, 2000, PUNCH_BOX, 2, id="3d-box"),
    pytest.param(3, 300, PUNCH_CYLINDER, 3, id="3d-cylinder-300"),
    pytest.param(3, 1200, PUNCH_CYLINDER, 4, id="3d-cylinder"),
]


# --------------------------------------------------------------------------- rebuild


@pytest.mark.parametrize(("dim", "n", "shape", "seed"), SCENES)
def test_rebuild_matches_naive_search(dim, n, shape, seed):
    box, bodies, walls, punch = random_scene(dim, n, shape, seed)
    detector = Detector(dim, box, ALERT, SKIN, max_radius=2e-3)
    table = detector.update(bodies, walls, punch)
    assert detector.rebuilds == 1 and detector.last_rebuild_reason == "first"
    assert_sorted(table)
    assert_matches_naive(table, bodies, walls, punch, ALERT + SKIN, box.max())
    # The scene exercises every kind, overlaps and punch interiors.
    assert set(np.unique(table.kind)) == {SPHERE_SPHERE, SPHERE_WALL, SPHERE_PUNCH}
    assert np.any(table.gap < 0) and np.any(table.gap[table.kind == SPHERE_PUNCH] < -1e-3)
    assert np.all(table.impulse == 0.0) and np.all(table.status == 0)


@pytest.mark.parametrize(("dim", "n", "shape", "seed"), SCENES)
def test_moves_within_half_skin_refresh_without_missing_contacts(dim, n, shape, seed):
    box, bodies, walls, punch = random_scene(dim, n, shape, seed)
    detector = Detector(dim, box, ALERT, SKIN)
    table = detector.update(bodies, walls, punch)
    rng = np.random.default_rng(seed + 100)
    at_rebuild = bodies.position.copy()
    for step in range(3):
        # Random directions, lengths up to 0.49 skin from the rebuild positions; the punch
        # moves down 0.45 skin: the worst case closes a gap by almost a full skin.
        direction = rng.normal(size=(n, dim))
        direction /= np.linalg.norm(direction, axis=1)[:, None]
        moved = bodies.copy()
        moved.position = at_rebuild + direction * rng.uniform(0, 0.49 * SKIN, (n, 1))
        punch.centre = punch.centre.copy()
        punch.centre[-1] -= 0.15 * SKIN
        refreshed = detector.update(moved, walls, punch)
        assert refreshed is table
        assert detector.rebuilds == 1 and detector.updates == step + 1
        assert detector.moved <= 0.5 * SKIN
        contacts = naive_keys(moved.position, moved.radius, walls, punch, ALERT)
        stored = {tuple(k) for k in table.keys()}
        assert all(tuple(k) in stored for k in contacts), (
            "a contact within the alert distance is missing"
        )
        assert_geometry(table, table.keys(), moved, walls, punch, box.max())


@pytest.mark.parametrize(("dim", "n", "shape", "seed"), SCENES[:2])
def test_moves_beyond_half_skin_rebuild(dim, n, shape, seed):
    box, bodies, walls, punch = random_scene(dim, n, shape, seed)
    detector = Detector(dim, box, ALERT, SKIN)
    detector.update(bodies, walls, punch)
    bodies.position[7, 0] += 0.51 * SKIN
    table = detector.update(bodies, walls, punch)
    assert detector.rebuilds == 2 and detector.last_rebuild_reason == "moved"
    assert detector.last_rebuild_moved == pytest.approx(0.51 * SKIN)
    assert_matches_naive(table, bodies, walls, punch, ALERT + SKIN, box.max())
    # The punch alone moving beyond half the skin also rebuilds.
    punch.centre = punch.centre - np.eye(dim)[-1] * 0.6 * SKIN
    table = detector.update(bodies, walls, punch)
    assert detector.rebuilds == 3 and detector.last_rebuild_moved == pytest.approx(0.6 * SKIN)
    assert_matches_naive(table, bodies, walls, punch, ALERT + SKIN, box.max())


def test_impulses_carried_over_a_rebuild():
    box, bodies, walls, punch = random_scene(2, 800, PUNCH_BOX, 5)
    detector = Detector(2, box, ALERT, SKIN)
    old = detector.update(bodies, walls, punch)
    rng = np.random.default_rng(5)
    old.impulse[:] = rng.normal(size=old.impulse.shape)
    old.status[:] = rng.integers(0, 3, old.count)
    before = {tuple(k): (old.impulse[r].copy(), old.status[r]) for r, k in enumerate(old.keys())}
    bodies.position += rng.uniform(-1.0, 1.0, bodies.position.shape) * 2 * SKIN
    new = detector.update(bodies, walls, punch)
    assert new is not old and detector.last_rebuild_reason == "moved"
    survivors = 0
    for r, key in enumerate(map(tuple, new.keys())):
        if key in before:
            survivors += 1
            np.testing.assert_array_equal(new.impulse[r], before[key][0])
            assert new.status[r] == before[key][1]
        else:
            assert np.all(new.impulse[r] == 0.0) and new.status[r] == 0
    assert 0 < survivors < new.count  # both branches exercised
    # The old table is left as it was: the caller may still hold it.
    assert {tuple(k) for k in old.keys()} == set(before)


def test_capacity_grows_on_overflow():
    box, bodies, walls, punch = random_scene(3, 1000, PUNCH_CYLINDER, 6)
    tiny = Detector(3, box, ALERT, SKIN, capacity_per_particle=1)
    table = tiny.update(bodies, walls, punch)
    assert tiny.growths == 1 and tiny.capacity_per_particle > 1
    assert_matches_naive(table, bodies, walls, punch, ALERT + SKIN, box.max())
    roomy = Detector(3, box, ALERT, SKIN, capacity_per_particle=64)
    reference = roomy.update(bodies, walls, punch)
    assert roomy.growths == 0
    for name in ("kind", "candidate", "antagonist", "gap", "normal", "point"):
        np.testing.assert_array_equal(getattr(table, name), getattr(reference, name))


def test_result_independent_of_thread_count():
    box, bodies, walls, punch = random_scene(3, 1500, PUNCH_BOX, 7)
    threads = numba.get_num_threads()
    tables = []
    try:
        for count in (1, numba.config.NUMBA_NUM_THREADS):
            numba.set_num_threads(count)
            tables.append(Detector(3, box, ALERT, SKIN).update(bodies, walls, punch))
    finally:
        numba.set_num_threads(threads)
    for name in ("kind", "candidate", "antagonist", "gap", "normal", "point"):
        np.testing.assert_array_equal(getattr(tables[0], name), getattr(tables[1], name))


def test_huge_box_caps_cells_and_clamps_outside_particles():
    rng = np.random.default_rng(8)
    n = 300
    box = np.array([100.0, 100.0, 100.0])  # 2·10¹⁵ cells of 4.6 mm without the cap
    position = 0.02 + rng.uniform(0.0, 0.03, (n, 3))
    position[:20] -= 0.05  # outside the box on every axis: clamped into the corner cell
    bodies = make_bodies(position, rng.uniform(1e-3, 2e-3, n))
    walls = box_walls(box, 0, 293.15)
    detector = Detector(3, box, ALERT, SKIN)
    table = detector.update(bodies, walls, None)
    assert np.prod(detector.cell_shape) <= MAX_CELLS_PER_PARTICLE * n
    assert np.all(detector.cell_width >= 2 * 2e-3 + ALERT + SKIN)
    assert detector.nbytes < 2000 * n  # O(N) memory, not O(cells)
    assert_matches_naive(table, bodies, walls, None, ALERT + SKIN, 0.1)


def test_rebuild_reasons_and_counters():
    box, bodies, walls, punch = random_scene(2, 300, PUNCH_BOX, 9)
    detector = Detector(2, box, ALERT, SKIN)
    table = detector.update(bodies, walls, punch)
    detector.update(bodies, walls, punch)
    assert (detector.rebuilds, detector.updates) == (1, 1)
    bodies.radius[3] *= 1.01
    detector.update(bodies, walls, punch)
    assert detector.last_rebuild_reason == "radius"
    detector.update(bodies, walls, None)
    assert detector.last_rebuild_reason == "punch"
    assert not np.any(detector.table.kind == SPHERE_PUNCH)
    detector.update(bodies, box_walls(box * 1.01, 0, 293.15), None)
    assert detector.last_rebuild_reason == "walls"
    detector.update(bodies, walls, None, table=table)
    assert detector.last_rebuild_reason == "table"
    detector.invalidate()
    detector.update(bodies, walls, None)
    assert detector.last_rebuild_reason == "invalidated"
    detector.rebuild(bodies, walls, None)
    assert detector.last_rebuild_reason == "forced"
    assert (detector.rebuilds, detector.updates) == (7, 1)


def copy_table(table: CandidateTable) -> CandidateTable:
    names = ("kind", "candidate", "antagonist", "gap", "normal", "point", "impulse", "status")
    return CandidateTable(table.dim, **{name: getattr(table, name).copy() for name in names})


def test_restart_from_state_is_bitwise():
    box, bodies, walls, punch = random_scene(3, 600, PUNCH_CYLINDER, 10)
    rng = np.random.default_rng(10)
    moves = rng.normal(scale=0.1 * SKIN, size=(12, *bodies.position.shape))
    original = Detector(3, box, ALERT, SKIN)
    history, saved = [], None
    for step, move in enumerate(moves):
        bodies.position += move
        table = original.update(bodies, walls, punch)
        table.impulse[:] = step  # what the mechanics would write
        history.append(copy_table(table))
        if step == 4:
            saved = (original.state(), copy_table(table), bodies.position.copy())
            rebuilds_at_save = original.rebuilds
    assert original.rebuilds > rebuilds_at_save  # the resumed run crosses a rebuild
    state, table, position = saved
    bodies.position = position
    resumed = Detector(3, box, ALERT, SKIN)
    resumed.restore(state, table)
    for step in range(5, len(moves)):
        bodies.position += moves[step]
        table = resumed.update(bodies, walls, punch)
        table.impulse[:] = step
        for name in ("kind", "candidate", "antagonist", "gap", "normal", "point", "impulse"):
            np.testing.assert_array_equal(getattr(table, name), getattr(history[step], name))
    assert (resumed.rebuilds, resumed.updates) == (original.rebuilds, original.updates)


# --------------------------------------------------------------------------- punch geometry


def punch_rows(dim, punch, position, radius):
    detector = Detector(dim, np.full(dim, 0.1), ALERT, SKIN)
    table = detector.update(make_bodies(position, radius), None, punch)
    on_punch = table.kind == SPHERE_PUNCH
    np.testing.assert_array_equal(table.candidate[on_punch], np.arange(len(radius)))
    return table.gap[on_punch], table.normal[on_punch], table.point[on_punch]


def check_analytic(dim, punch, offsets, expected_gap, expected_normal, anchor):
    """Spheres of R = 1.5 mm at ``anchor + offsets``; compare with the analytic answer."""
    radius = np.full(len(offsets), 1.5e-3)
    position = np.asarray(anchor) + np.asarray(offsets)
    gap, normal, point = punch_rows(dim, punch, position, radius)
    expected_normal = np.asarray(expected_normal, dtype=np.float64)
    np.testing.assert_allclose(gap, expected_gap, rtol=RTOL, atol=RTOL * 0.1)
    np.testing.assert_allclose(normal, expected_normal, rtol=RTOL, atol=RTOL)
    reach = (radius + np.asarray(expected_gap) / 2)[:, None]
    np.testing.assert_allclose(
        point, position - expected_normal * reach, rtol=RTOL, atol=RTOL * 0.1
    )


def test_rectangle_corner_face_and_inside():
    punch = make_punch(PUNCH_BOX, [0.05, 0.06], [0.015, 0.01])
    corner = [0.065, 0.07]
    R = 1.5e-3
    offsets = [
        [0.6e-3, 0.8e-3],  # beyond the top-right corner, overlapping: distance 1 mm
        [1.2e-3, 1.6e-3],  # same direction, open: distance 2 mm
        [-0.005, 1.6e-3],  # above the top face
        [-0.001, -0.0095],  # inside, nearest face the right one (1 mm deep)
        [-0.015, -0.0198],  # inside, nearest face the bottom one (0.2 mm deep)
    ]
    gaps = [1e-3 - R, 2e-3 - R, 1.6e-3 - R, -1e-3 - R, -0.2e-3 - R]
    normals = [[0.6, 0.8], [0.6, 0.8], [0.0, 1.0], [1.0, 0.0], [0.0, -1.0]]
    check_analytic(2, punch, offsets, gaps, normals, corner)


def test_box_edge_and_corner():
    punch = make_punch(PUNCH_BOX, [0.05, 0.05, 0.06], [0.01, 0.008, 0.006])
    corner = [0.06, 0.058, 0.054]  # high x, high y, low z corner
    R = 1.5e-3
    offsets = [
        [0.3e-3, -0.004, -0.4e-3],  # beside the x-high/z-low edge: distance 0.5 mm
        [0.8e-3, 0.4e-3, -0.8e-3],  # beyond the corner: distance 1.2 mm
        [0.002, -0.004, 0.003],  # beside the x-high face
    ]
    gaps = [0.5e-3 - R, 1.2e-3 - R, 2e-3 - R]
    normals = [[0.6, 0.0, -0.8], [2 / 3, 1 / 3, -2 / 3], [1.0, 0.0, 0.0]]
    check_analytic(3, punch, offsets, gaps, normals, corner)


def test_cylinder_rim_mantle_discs_and_inside():
    radius_c, half_height = 0.01, 0.006
    centre = np.array([0.05, 0.05, 0.06])
    punch = make_punch(PUNCH_CYLINDER, centre, [radius_c, radius_c, half_height])
    R = 1.5e-3
    angle = 0.7
    u = np.array([np.cos(angle), np.sin(angle), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    offsets = [
        (radius_c + 0.6e-3) * u + (half_height + 0.8e-3) * up,  # beyond the top rim: 1 mm
        (radius_c + 0.9e-3) * u - (half_height + 1.2e-3) * up,  # beyond the bottom rim: 1.5 mm
        (radius_c + 1.0e-3) * u + 0.002 * up,  # beside the mantle
        0.5 * radius_c * u - (half_height + 1.7e-3) * up,  # below the bottom disc
        (radius_c - 0.5e-3) * u,  # inside, nearest the mantle
        0.3 * radius_c * u + (half_height - 0.3e-3) * up,  # inside, nearest the top
        (half_height - 0.2e-3) * up,  # on the axis, inside, nearest the top
    ]
    gaps = [1e-3 - R, 1.5e-3 - R, 1e-3 - R, 1.7e-3 - R, -0.5e-3 - R, -0.3e-3 - R, -0.2e-3 - R]
    normals = [0.6 * u + 0.8 * up, 0.6 * u - 0.8 * up, u, -up, u, up, up]
    check_analytic(3, punch, offsets, gaps, normals, centre)


def test_coincident_centres_take_the_vertical():
    bodies = make_bodies([[0.01, 0.02, 0.03], [0.01, 0.02, 0.03]], [1e-3, 2e-3])
    table = Detector(3, [0.05] * 3, ALERT, SKIN).update(bodies, None)
    assert table.count == 1 and table.gap[0] == pytest.approx(-3e-3)
    np.testing.assert_array_equal(table.normal[0], [0.0, 0.0, 1.0])


# --------------------------------------------------------------------------- input errors


def test_invalid_input_names_the_field():
    box, bodies, walls, punch = random_scene(2, 50, PUNCH_BOX, 11)
    with pytest.raises(InputError, match="detector.skin"):
        Detector(2, box, ALERT, -1e-4)
    with pytest.raises(InputError, match="detector.box"):
        Detector(2, [0.1, 0.0], ALERT, SKIN)
    detector = Detector(2, box, ALERT, SKIN, max_radius=1.5e-3)
    with pytest.raises(InputError, match=r"bodies.radius\[\d+\].*max_radius"):
        detector.update(bodies, walls, punch)
    detector = Detector(2, box, ALERT, SKIN)
    detector.update(bodies, walls, punch)
    bodies.position[17, 1] = np.nan  # caught on the refresh path too
    with pytest.raises(InputError, match=r"bodies.position\[17\]"):
        detector.update(bodies, walls, punch)
    with pytest.raises(InputError, match=r"bodies.position\[17\]"):
        Detector(2, box, ALERT, SKIN).update(bodies, walls, punch)
    with pytest.raises(InputError, match="bodies.position"):
        Detector(3, [0.1] * 3, ALERT, SKIN).update(bodies, None)
    with pytest.raises(InputError, match="punch.shape"):
        cylinder = make_punch(PUNCH_CYLINDER, [0.05, 0.1], [0.01, 0.01])
        Detector(2, box, ALERT, SKIN).update(make_bodies([[0.01, 0.01]], [1e-3]), walls, cylinder)
    bad_walls = box_walls(box, 0, 293.15)
    bad_walls.normal[2] *= 2.0
    with pytest.raises(InputError, match=r"walls.normal\[2\]"):
        Detector(2, box, ALERT, SKIN).update(make_bodies([[0.01, 0.01]], [1e-3]), bad_walls)


def test_unsorted_table_is_rejected():
    box, bodies, walls, punch = random_scene(2, 300, PUNCH_BOX, 12)
    table = Detector(2, box, ALERT, SKIN).update(bodies, walls, punch)
    table.candidate[[0, 1]] = table.candidate[[1, 0]]
    table.antagonist[[0, 1]] = table.antagonist[[1, 0]]
    with pytest.raises(InputError, match="sorted"):
        Detector(2, box, ALERT, SKIN).update(bodies, walls, punch, table=table)


# --------------------------------------------------------------------------- properties


def small_scene(seed: int, dim: int, n: int):
    rng = np.random.default_rng(seed)
    box = np.full(dim, 0.02)
    radius = rng.uniform(1e-3, 2e-3, n)
    position = rng.uniform(0.0, 1.0, (n, dim)) * box
    half = np.full(dim, 0.004)
    shape = PUNCH_CYLINDER if dim == 3 and seed % 2 else PUNCH_BOX
    punch = make_punch(shape, box * 0.6, half)
    return box, make_bodies(position, radius), box_walls(box, 0, 293.15), punch


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), dim=st.sampled_from([2, 3]), n=st.integers(2, 80))
def test_permuting_particles_permutes_the_table(seed, dim, n):
    box, bodies, walls, punch = small_scene(seed, dim, n)
    table = Detector(dim, box, ALERT, SKIN).update(bodies, walls, punch)
    permutation = np.random.default_rng(seed + 1).permutation(n)  # new particle q is old p[q]
    new_index = np.argsort(permutation)
    permuted = make_bodies(bodies.position[permutation], bodies.radius[permutation])
    other = Detector(dim, box, ALERT, SKIN).update(permuted, walls, punch)
    pair = table.kind == SPHERE_SPHERE
    i = new_index[table.candidate]
    j = np.where(pair, new_index[np.where(pair, table.antagonist, 0)], table.antagonist)
    swapped = pair & (i > j)
    keys = np.column_stack([table.kind, np.where(swapped, j, i), np.where(swapped, i, j)])
    order = np.lexsort(keys.T[::-1])
    np.testing.assert_array_equal(other.keys(), keys[order])
    sign = np.where(swapped, -1.0, 1.0)[:, None]
    # A swapped pair's point is reached from the other sphere: x_j + n (R_j + g/2).
    np.testing.assert_allclose(other.gap, table.gap[order], rtol=RTOL, atol=RTOL * 0.02)
    np.testing.assert_allclose(other.normal, (sign * table.normal)[order], rtol=RTOL, atol=RTOL)
    np.testing.assert_allclose(other.point, table.point[order], rtol=RTOL, atol=RTOL * 0.02)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    dim=st.sampled_from([2, 3]),
    n=st.integers(1, 80),
    shift=st.lists(st.floats(-0.03, 0.03), min_size=3, max_size=3),
)
def test_translating_the_scene_keeps_the_table(seed, dim, n, shift):
    box, bodies, walls, punch = small_scene(seed, dim, n)
    table = Detector(dim, box, ALERT, SKIN).update(bodies, walls, punch)
    shift = np.array(shift[:dim])
    moved = make_bodies(bodies.position + shift, bodies.radius)
    moved_walls = box_walls(box, 0, 293.15)
    moved_walls.offset += moved_walls.normal @ shift
    moved_punch = make_punch(punch.shape, punch.centre + shift, punch.half)
    # The detector's grid stays on [0, box]: most particles may now be clamped outside it.
    other = Detector(dim, box, ALERT, SKIN).update(moved, moved_walls, moved_punch)
    np.testing.assert_array_equal(other.keys(), table.keys())
    scale = 0.05  # coordinates now reach |box| + |shift|
    np.testing.assert_allclose(other.gap, table.gap, rtol=RTOL, atol=RTOL * scale)
    np.testing.assert_allclose(other.normal, table.normal, rtol=RTOL, atol=RTOL)
    np.testing.assert_allclose(other.point - shift, table.point, rtol=RTOL, atol=RTOL * scale)


def test_the_detection_split_keeps_its_names_and_its_size():
    # Issue 13: dem/detection.py (660 lines) split: the validation of the detector's
    # inputs moved to dem.detection_inputs; the names others read stay in dem.detection.
    import inspect

    import dem.detection as detection
    import dem.detection_inputs as inputs

    assert detection.MAX_WALLS is inputs.MAX_WALLS == 63
    for name in ("Detector", "MAX_CELLS_PER_PARTICLE", "SERIAL_REBUILD_PARTICLES",
                 "SERIAL_REFRESH_ROWS"):  # fmt: skip
        assert name in detection.__all__ and hasattr(detection, name)
    for module in (detection, inputs):
        assert module.__doc__ and all(hasattr(module, name) for name in module.__all__)
        assert len(inspect.getsource(module).splitlines()) < 600, module.__name__
