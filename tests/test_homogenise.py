"""Homogenisation of DEM states: lattices against their exact conductivities."""

from __future__ import annotations

import numpy as np
import pytest
from mechanics_scenes import scene_of

from coupling.homogenise import (
    boundary_conductance,
    coarse_grain,
    homogenise,
    kernel_homogenise,
    virtual_conductivity,
)
from coupling.virtual import (
    virtual_conductivity_field,
    virtual_conductivity_local,
    virtual_experiment,
)
from dem.detection import Detector
from dem.errors import InputError

R = 1e-3
D = 2 * R
H = 1e-3  # W/K, every touching pair
TOLERANCE = 1e-9  # m: lattice neighbours touch to round-off


def lattice_scene(kind: str, columns: int, rows: int, shift: float = 0.0):
    """A square or triangular lattice of touching spheres filling a box wall to wall in x."""
    if kind == "square":
        pitch = D
        points = [
            [R + D * i + shift, R + D * j + shift] for j in range(rows) for i in range(columns)
        ]
        box = [columns * D + 2 * shift, rows * D + 2 * shift]
    else:
        pitch = np.sqrt(3.0) / 2.0 * D
        points = []
        for j in range(rows):
            offset = R if j % 2 == 0 else 2 * R
            count = columns if j % 2 == 0 else columns - 1
            points += [[offset + D * i, R + pitch * j] for i in range(count)]
        box = [columns * D, R + pitch * (rows - 1) + R]
    scene = scene_of(points, R, box, gravity=np.zeros(2))
    scene.candidates = Detector(2, scene.box, 1e-5, 1e-5).update(scene.bodies, scene.walls, None)
    touching = scene.candidates.gap <= TOLERANCE
    return scene, np.where(touching, H, 0.0), pitch


def test_square_lattice_gives_k_equal_h_identity_in_every_interior_cell():
    # Centres at (k + 3/4) d: contact midpoints never fall on the boundaries of 4d cells.
    scene, h, _ = lattice_scene("square", 24, 24, shift=0.25 * D)
    fields = homogenise(scene, h, np.zeros(scene.bodies.count), width=4 * D)
    interior = fields.conductivity[1:-1, 1:-1]
    # 16 particles a cell, 16 contacts of H d² along each axis over an area 16 d²: exactly H.
    np.testing.assert_allclose(interior[..., 0, 0], H, rtol=1e-12)
    np.testing.assert_allclose(interior[..., 1, 1], H, rtol=1e-12)
    np.testing.assert_allclose(interior[..., 0, 1], 0.0, atol=1e-12 * H)
    c = scene.bodies.heat_capacity[0]
    np.testing.assert_allclose(fields.capacity[1:-1, 1:-1], 16 * c / (4 * D) ** 2, rtol=1e-12)
    np.testing.assert_allclose(fields.porosity[1:-1, 1:-1], 1 - np.pi / 4, rtol=1e-12)


def test_triangular_lattice_gives_root_three_h():
    scene, h, pitch = lattice_scene("triangular", 40, 46)
    # Over a window of whole lattice cells the count is exact: 3 contacts of H d² per
    # particle, one particle per area (√3/2) d², so K = (3/2) H d² / ((√3/2) d²) = √3 H.
    fields = homogenise(scene, h, np.zeros(scene.bodies.count), width=float(scene.box.max()) * 2)
    total = fields.conductivity[0, 0] * fields.width**2  # Σ H l⊗l over every contact
    pairs = (scene.candidates.kind == 0) & (h > 0)
    assert pairs.sum() < 3 * scene.bodies.count  # the edges have fewer neighbours
    # Per contact, Σ l⊗l averages to (d²/2) I over the three directions; the sample's edges
    # miss some directions more than others, an O(perimeter/area) ≈ 2 % effect here.
    np.testing.assert_allclose(
        total / (H * pairs.sum()), 0.5 * D**2 * np.eye(2), rtol=2e-2, atol=1e-12 * D**2
    )
    # The DEM experiment on the lattice: the affine value is exact for the infinite lattice
    # (K_DEM / K_affine = 1); a finite sample's top and bottom rows lack half their diagonal
    # neighbours, a deficit of about 1/(2 rows) in the flow: measured −1.1 % at 46 rows,
    # so 120 rows and 0.6 %.
    tall, h_tall, _ = lattice_scene("triangular", 30, 120)
    assert virtual_conductivity(tall, h_tall) == pytest.approx(np.sqrt(3.0) * H, rel=6e-3)


def test_virtual_conductivity_of_the_square_lattice_is_h():
    scene, h, _ = lattice_scene("square", 20, 12)
    assert virtual_conductivity(scene, h) == pytest.approx(H, rel=1e-9)  # a linear profile: exact


def test_disorder_lowers_the_conductivity_below_the_affine_bound():
    rng = np.random.default_rng(4)
    scene, h, _ = lattice_scene("square", 20, 12)
    h = h * rng.uniform(0.2, 1.8, h.size)  # disordered conductances, same mean
    fields = homogenise(scene, h, np.zeros(scene.bodies.count), width=float(scene.box.max()) * 2)
    affine = (
        fields.conductivity[0, 0, 0, 0]
        * fields.width**2
        / (np.ptp(scene.bodies.position[:, 0]) + D)
        / (np.ptp(scene.bodies.position[:, 1]) + D)
    )
    assert virtual_conductivity(scene, h) < affine


def test_boundary_conductance_of_a_wall_with_the_half_cell_correction():
    scene, h, _ = lattice_scene("square", 20, 12)
    hw = np.where(scene.candidates.kind == 1, 2 * H, h)
    left = boundary_conductance(scene, hw, "left", normal_conductivity=H)
    # 12 contacts of 2H over the wall's 12 d; δ = R: 1/h_w = 12 d/(24 H) − R/H = 0 → perfect.
    assert left.contact_sum == pytest.approx(24 * H) and left.area == pytest.approx(12 * D)
    assert left.offset == pytest.approx(R) and left.perfect
    weaker = boundary_conductance(
        scene, np.where(scene.candidates.kind == 1, 0.5 * H, h), "left", H
    )
    # 1/h_w = 12 d/(6 H) − R/H = 4R/H − R/H = 3R/H
    assert weaker.coefficient == pytest.approx(H / (3 * R), rel=1e-12) and not weaker.perfect


# ---------------------------------------------------------------- coarse-graining
def naive_coarse_grain(points, values, weights, at, width):
    """The kernel average written out over every pair (the twin of coarse_grain)."""
    sigma = width / np.sqrt(12.0)
    r = np.linalg.norm(at[:, None, :] - points[None, :, :], axis=2)
    k = weights[None, :] * np.exp(-0.5 * (r / sigma) ** 2) * (r <= 3 * sigma)
    return (k @ values) / k.sum(axis=1)


def test_coarse_grain_matches_its_naive_twin_on_random_points():
    rng = np.random.default_rng(7)
    points = rng.uniform(0, 1, (300, 2))
    values, weights = rng.normal(size=300), rng.uniform(0.5, 2.0, 300)
    at = rng.uniform(0.1, 0.9, (50, 2))
    fast = coarse_grain(points, values, weights, at, 0.2)
    # Same sums in another order: round-off only.
    assert np.allclose(fast, naive_coarse_grain(points, values, weights, at, 0.2), rtol=1e-12)


def test_coarse_grain_keeps_constants_and_lattice_linear_fields():
    d = 1.0
    grid = np.array([[i * d, j * d] for i in range(21) for j in range(21)])
    linear = 3.0 * grid[:, 0] - 2.0 * grid[:, 1] + 5.0
    weights = np.ones(len(grid))
    # At interior lattice points the kernel is symmetric, so a linear field is exact;
    # a constant is exact anywhere (beyond the packing too: the nearest particle's value).
    interior = grid[(grid.min(axis=1) >= 6) & (grid.max(axis=1) <= 14)]
    expected = 3.0 * interior[:, 0] - 2.0 * interior[:, 1] + 5.0
    assert np.allclose(coarse_grain(grid, linear, weights, interior, 4.0 * d), expected, atol=1e-12)
    anywhere = np.array([[0.3, 0.7], [-50.0, 3.0], [10.5, 10.5]])
    assert np.allclose(coarse_grain(grid, np.full(len(grid), 2.5), weights, anywhere, 4.0), 2.5)
    with pytest.raises(InputError, match="compare.width"):
        coarse_grain(grid, linear, weights, interior, 0.0)


def test_kernel_fields_are_the_affine_ones_inside_a_lattice_and_keep_c_at_the_edges():
    # A square lattice filling its box: inside, the smoothed Σ H l⊗l is H·I (sheet
    # conductance) and C = m c_p / d², up to the 4σ cut-off's jump e⁻⁸ (measured 7e-5);
    # at the walls, dividing by the kernel's weight inside the box keeps C within the
    # lattice's own discreteness there (the centres stop d/2 short of the wall).
    scene, h, _ = lattice_scene("square", 24, 24)
    box = scene.box
    inside = lambda x: np.all((x >= 0) & (x <= box), axis=1)  # noqa: E731
    interior = np.array([[x, y] for x in (20.6 * R, 24 * R) for y in (22 * R, 27.4 * R)])
    edge = np.array([[24 * R, 0.4 * R], [0.2 * R, 24 * R]])
    fields = kernel_homogenise(
        scene, h, np.zeros(scene.bodies.count), np.vstack([interior, edge]), inside, 4 * D
    )
    c = scene.bodies.heat_capacity[0] / D**2
    np.testing.assert_allclose(fields.conductivity[:4], np.broadcast_to(H * np.eye(2), (4, 2, 2)),
                               rtol=2e-4, atol=2e-4 * H)  # fmt: skip
    np.testing.assert_allclose(fields.capacity[:4], c, rtol=2e-4)
    # Deep inside, the kernel's weight is its integral within the 4σ cut-off, 1 − e⁻⁸, up
    # to the σ/3 quadrature grid (measured 1e-5).
    np.testing.assert_allclose(fields.coverage[:4], 1 - np.exp(-8), rtol=1e-3)
    # At a wall the weight is about half and C stays near the bulk (measured within 0.4 %).
    assert np.all(fields.coverage[4:] < 0.6)
    np.testing.assert_allclose(fields.capacity[4:], c, rtol=0.02)


# ---------------------------------------------------------------- the virtual experiment
def with_punch(columns: int, rows: int):
    """A square lattice under a box punch resting on its top row (the box 5 d taller)."""
    from dem.obstacles import DRIVE_VELOCITY, PUNCH_BOX, Punch, PunchDrive

    points = [[R + D * i, R + D * j] for j in range(rows) for i in range(columns)]
    scene = scene_of(points, R, [columns * D, (rows + 5) * D], gravity=np.zeros(2))
    centre = np.array([0.5 * columns * D, rows * D + D])
    scene.punch = Punch(
        shape=PUNCH_BOX, centre=centre, half=np.array([3 * D, D]), velocity=np.zeros(2),
        material=0, temperature=np.nan, mass=1.0,
        drive=PunchDrive(DRIVE_VELOCITY, 0.01, 0.002, 0.0), surface_reference=0.0,
    )  # fmt: skip
    scene.candidates = Detector(2, scene.box, 1e-5, 1e-5).update(
        scene.bodies, scene.walls, scene.punch
    )
    touching = scene.candidates.gap <= TOLERANCE
    return scene, np.where(touching, H, 0.0)


def test_virtual_conductivity_is_finite_with_a_punch_which_it_treats_as_adiabatic():
    scene, h = with_punch(20, 12)
    assert np.count_nonzero((scene.candidates.kind == 2) & (h > 0)) == 6  # the punch conducts
    across = virtual_experiment(scene, h, axis=0)
    # The square lattice's steady profile is linear whatever the punch does if it is
    # adiabatic: K = H exactly (round-off); a conducting punch would bend it.
    assert across.conductivity == pytest.approx(H, rel=1e-9) and across.punch == "adiabatic"
    assert across.drive == "walls" and across.removed == 0
    # Upwards the top wall touches nothing (a free surface): the end rows are held instead,
    # and the profile between them is linear again.
    up = virtual_experiment(scene, h, axis=1)
    assert up.drive == "layers" and up.conductivity == pytest.approx(H, rel=1e-9)
    assert up.ratio == pytest.approx(1.0, rel=1e-9)  # the affine K over the slab is H too
    plain, _, _ = lattice_scene("square", 20, 12)
    assert (
        virtual_experiment(plain, np.where(plain.candidates.gap <= TOLERANCE, H, 0.0)).punch
        == "absent"
    )


def test_rattlers_are_removed_and_the_result_is_the_network_without_them():
    rng = np.random.default_rng(12)
    scene, h, _ = lattice_scene("square", 16, 10)
    table = scene.candidates
    touching = h > 0
    h = np.where(touching, H * rng.uniform(0.5, 1.5, h.size), 0.0)
    # Two isolated particles (no conducting contact at all) and a pair conducting only to
    # each other: four particles the old solve made singular.
    index = lambda i, j: j * 16 + i  # noqa: E731
    isolated = [index(5, 4), index(10, 7)]
    pair = [index(3, 2), index(4, 2)]
    pairs = table.kind == 0
    inner = pairs & np.isin(table.candidate, pair) & np.isin(table.antagonist, pair)
    for k in isolated + pair:
        rows = (table.candidate == k) | (pairs & (table.antagonist == k))
        h[rows & ~inner] = 0.0
    result = virtual_experiment(scene, h)
    assert np.isfinite(result.conductivity) and result.removed == 4 and result.isolated == 2
    # The twin: the same network with those four particles deleted from the scene.
    keep = np.setdiff1d(np.arange(scene.bodies.count), isolated + pair)
    reduced = scene_of(scene.bodies.position[keep], R, scene.box, gravity=np.zeros(2))
    reduced.candidates = Detector(2, reduced.box, 1e-5, 1e-5).update(
        reduced.bodies, reduced.walls, None
    )
    old_index = keep[reduced.candidates.candidate]
    old_antagonist = np.where(
        reduced.candidates.kind == 0,
        keep[reduced.candidates.antagonist],
        reduced.candidates.antagonist,
    )
    lookup = {
        (k, c, a): v
        for k, c, a, v in zip(table.kind, table.candidate, table.antagonist, h, strict=True)
    }
    h_reduced = np.array(
        [
            lookup[key]
            for key in zip(reduced.candidates.kind, old_index, old_antagonist, strict=True)
        ]
    )
    twin = virtual_experiment(reduced, h_reduced)
    assert twin.removed == 0
    # The same linear system in another order: round-off.
    assert result.conductivity == pytest.approx(twin.conductivity, rel=1e-10)


def test_simple_cubic_lattice_virtual_conductivity_is_h_over_d_and_the_field_ratio_one():
    n = 6
    points = [
        [R + D * i, R + D * j, R + D * k] for k in range(n) for j in range(n) for i in range(n)
    ]
    scene = scene_of(points, R, [n * D] * 3, gravity=np.zeros(3))
    scene.candidates = Detector(3, scene.box, 1e-5, 1e-5).update(scene.bodies, scene.walls, None)
    h = np.where(scene.candidates.gap <= TOLERANCE, H, 0.0)
    for axis in range(3):
        # A linear steady profile: K = H/d exactly (the lattice's hand-computed K).
        assert virtual_conductivity(scene, h, axis=axis) == pytest.approx(H / D, rel=1e-9)
    tensor = np.broadcast_to(H / D * np.eye(3), (4, 3, 3))
    field = virtual_conductivity_field(scene, h, tensor)
    np.testing.assert_allclose(field.ratio, 1.0, rtol=1e-9)
    np.testing.assert_allclose(field.conductivity, tensor, rtol=1e-9)


def test_the_virtual_field_scales_each_axis_by_its_ratio():
    rng = np.random.default_rng(4)
    scene, h, _ = lattice_scene("square", 20, 12)
    h = h * rng.uniform(0.2, 1.8, h.size)  # disorder: the DEM conducts less than affine
    tensor = np.array([[[2.0, 0.5], [0.5, 1.0]]]) * H
    field = virtual_conductivity_field(scene, h, tensor)
    assert np.all(field.ratio < 1.0)
    expected = [e.conductivity / e.affine for e in field.experiments]
    np.testing.assert_allclose(field.ratio, expected, rtol=1e-15)
    # S K S: the diagonal scaled by the ratios, the off-diagonal by their geometric mean.
    np.testing.assert_allclose(np.diag(field.conductivity[0]), np.diag(tensor[0]) * field.ratio)
    assert field.conductivity[0, 0, 1] == pytest.approx(0.5 * H * np.sqrt(np.prod(field.ratio)))


def test_the_local_virtual_conductivity_is_the_kernel_k_on_a_lattice_and_below_it_with_disorder():
    scene, h, _ = lattice_scene("square", 24, 24)
    box = scene.box
    inside = lambda x: np.all((x >= 0) & (x <= box), axis=1)  # noqa: E731
    at = np.array([[x, y] for x in (18.6 * R, 24 * R, 29.2 * R) for y in (20 * R, 27.4 * R)])
    fields = kernel_homogenise(scene, h, np.zeros(scene.bodies.count), at, inside, 4 * D)
    local = virtual_conductivity_local(scene, h, at, fields.coverage, 4 * D)
    # Linear steady profiles: the fitted gradients are exact and the smoothed flux is the
    # kernel K times them, so the two agree to round-off.
    np.testing.assert_allclose(local, fields.conductivity, rtol=1e-9, atol=1e-12 * H)
    rng = np.random.default_rng(6)
    disordered = h * rng.uniform(0.2, 1.8, h.size)
    affine = kernel_homogenise(scene, disordered, np.zeros(scene.bodies.count), at, inside, 4 * D)
    local = virtual_conductivity_local(scene, disordered, at, affine.coverage, 4 * D)
    assert np.all(np.isfinite(local))
    # The affine K is an upper bound on the network's (measured 0.89–0.96 of it here).
    trace = lambda k: np.trace(k, axis1=1, axis2=2)  # noqa: E731
    assert np.mean(trace(local)) < np.mean(trace(affine.conductivity))
