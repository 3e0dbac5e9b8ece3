"""Robin coefficients as the contacts sit (coupling.boundary_field): the field conserves
each contact's conductance under the FEM's own quadrature, has the kernel's shape, agrees
with its naive twin, and applies the half-cell correction facet by facet."""

from __future__ import annotations

import numpy as np
import pytest
from mechanics_scenes import scene_of
from skfem import MeshTet, MeshTri

from coupling.boundary_field import boundary_field, facet_shares, part_rows
from dem.detection import Detector

R = 1e-3
D = 2 * R
H = 1e-3  # W/K


def detected(scene):
    scene.candidates = Detector(scene.dim, scene.box, 1e-5, 1e-5).update(
        scene.bodies, scene.walls, None
    )
    return scene


def square_lattice(columns: int, rows: int):
    points = [[R + D * i, R + D * j] for j in range(rows) for i in range(columns)]
    return detected(scene_of(points, R, [columns * D, rows * D], gravity=np.zeros(2)))


def cubic_lattice(n: int):
    points = [
        [R + D * i, R + D * j, R + D * k] for k in range(n) for j in range(n) for i in range(n)
    ]
    return detected(scene_of(points, R, [n * D] * 3, gravity=np.zeros(3)))


def uneven(length: float, count: int, rng) -> np.ndarray:
    """Node coordinates 0..length, unevenly spaced (facets of 0.3–1.7 of the mean)."""
    steps = rng.uniform(0.3, 1.7, count)
    return np.concatenate([[0.0], np.cumsum(steps) / steps.sum() * length])


def box_mesh_2d(box, rng, nodes=(17, 11)):
    mesh = MeshTri.init_tensor(uneven(box[0], nodes[0], rng), uneven(box[1], nodes[1], rng))
    tol = 1e-12
    return mesh.with_boundaries({
        "left": lambda x: x[0] < tol, "right": lambda x: x[0] > box[0] - tol,
        "bottom": lambda x: x[1] < tol, "top": lambda x: x[1] > box[1] - tol,
    })  # fmt: skip


def box_mesh_3d(box, rng, nodes=5):
    mesh = MeshTet.init_tensor(*(uneven(extent, nodes, rng) for extent in box))
    tol = 1e-12
    return mesh.with_boundaries({
        "left": lambda x: x[0] < tol, "right": lambda x: x[0] > box[0] - tol,
        "front": lambda x: x[1] < tol, "back": lambda x: x[1] > box[1] - tol,
        "bottom": lambda x: x[2] < tol, "top": lambda x: x[2] > box[2] - tol,
    })  # fmt: skip


def random_wall_conductances(scene, rng):
    """Every row a random conductance; a fifth of the wall rows conduct nothing."""
    h = rng.uniform(0.2, 1.8, scene.candidates.count) * H
    walls = scene.candidates.kind == 1
    h[walls & (rng.uniform(size=h.size) < 0.2)] = 0.0
    return h


@pytest.mark.parametrize("dim", [2, 3])
def test_the_raw_field_integrates_to_the_contacts_conductance_under_the_fem_quadrature(dim):
    from fem_reference import HeatProblem, Robin

    rng = np.random.default_rng(18 + dim)
    scene = square_lattice(14, 9) if dim == 2 else cubic_lattice(5)
    mesh = box_mesh_2d(scene.box, rng) if dim == 2 else box_mesh_3d(scene.box, rng)
    h = random_wall_conductances(scene, rng)
    walls = ("left", "right", "bottom", "top") if dim == 2 else ("left", "bottom", "back")
    for name in walls:
        total = h[part_rows(scene, h, name)].sum()
        field = boundary_field(scene, h, name, mesh, H, 4 * D, half_cell=False)
        assert field.contact_sum == pytest.approx(total, rel=1e-15)
        # Σ_f h_f |f| = Σ_c H_c Σ_f S_cf with each row of S summing to 1: round-off only.
        assert field.integral(raw=True) == pytest.approx(total, rel=1e-12)
        for order in (1, 2):
            # The FEM's own quadrature (P1: degree 2, P2: degree 4) of the callable: the
            # field is constant on each facet, so every rule integrates it exactly.
            problem = HeatProblem(
                mesh, H, boundary_conditions={name: Robin(field, 1.0)}, order=order
            )
            delivered = problem.robin_heat_flow(name, np.zeros(problem.n_dofs), 0.0)
            assert delivered == pytest.approx(total, rel=1e-12)


def test_a_single_contact_gives_the_kernel_centred_on_it():
    # One sphere resting on the floor of a wide box; the floor meshed in facets of d/8.
    x_c = 0.0317
    scene = detected(scene_of([[x_c, R]], R, [0.08, 0.02], gravity=np.zeros(2)))
    h = np.where(part_rows(scene, np.ones(scene.candidates.count), "bottom"), H, 0.0)
    assert np.count_nonzero(h) == 1
    mesh = MeshTri.init_tensor(np.linspace(0, 0.08, 321), np.linspace(0, 0.02, 11))
    mesh = mesh.with_boundaries({"bottom": lambda x: x[1] < 1e-12})
    width = 4 * D
    field = boundary_field(scene, h, "bottom", mesh, H, width, half_cell=False)
    middle = mesh.p[0, mesh.facets[:, field.facets]].mean(axis=0)
    weight = field.raw * field.measure
    centre = float(weight @ middle / weight.sum())
    variance = float(weight @ (middle - centre) ** 2 / weight.sum())
    sigma = width / np.sqrt(12.0)
    # Facet means on a grid symmetric about no particular point: the centre to far below
    # a facet (0.25 mm); measured 1e-8 m.
    assert centre == pytest.approx(x_c, abs=1e-3 * D)
    # The second moment of facet means of a Gaussian is σ² + L²/12 (L the facet length),
    # less the 4σ cut-off's 1.07e-3 relative on the variance (measured −5.5e-4 on σ).
    facet = 0.08 / 320
    assert np.sqrt(variance) == pytest.approx(np.sqrt(sigma**2 + facet**2 / 12), rel=2e-3)
    # Its peak is the 1D Gaussian's, H/(√(2π) σ), to the facet averaging (L²/(24σ²) =
    # 5e-4) and the cut-off (measured −9.5e-4).
    assert field.raw.max() == pytest.approx(H / (np.sqrt(2 * np.pi) * sigma), rel=5e-3)
    # And it is zero beyond the cut-off.
    assert np.all(field.raw[np.abs(middle - x_c) > 4 * sigma + facet] == 0.0)


def naive_shares(points, corners, width):
    """S[c, f] written out: every contact against every Gauss point of every facet."""
    from skfem.quadrature import get_quadrature
    from skfem.refdom import RefLine, RefTri

    from coupling.boundary_field import CUTOFF, QUADRATURE_DEGREE

    sigma = width / np.sqrt(12.0)
    dim = corners.shape[2]
    reference, weights = get_quadrature(RefLine if dim == 2 else RefTri, QUADRATURE_DEGREE)
    share = np.zeros((len(points), len(corners)))
    for f, vertices in enumerate(corners):
        edges = vertices[1:] - vertices[0]
        if dim == 2:
            size = np.linalg.norm(edges[0])
        else:
            size = np.linalg.norm(np.cross(edges[0], edges[1]))  # 2·area: RefTri's is 1/2
        for q in range(weights.size):
            y = vertices[0] + reference[:, q] @ edges
            for c, x in enumerate(points):
                r = np.linalg.norm(y - x)
                if r <= CUTOFF * sigma:
                    share[c, f] += weights[q] * size * np.exp(-0.5 * (r / sigma) ** 2)
    return share / share.sum(axis=1, keepdims=True)


@pytest.mark.parametrize("dim", [2, 3])
def test_facet_shares_match_the_naive_twin(dim):
    rng = np.random.default_rng(5)
    if dim == 2:
        mesh = box_mesh_2d([0.03, 0.02], rng)
        facets = mesh.boundaries["bottom"]
        points = np.stack([rng.uniform(0, 0.03, 9), np.zeros(9)], axis=1)
    else:
        mesh = box_mesh_3d([0.02, 0.02, 0.02], rng)
        facets = mesh.boundaries["bottom"]
        points = np.stack([rng.uniform(0, 0.02, 7), rng.uniform(0, 0.02, 7), np.zeros(7)], 1)
    corners = np.swapaxes(np.moveaxis(mesh.p[:, mesh.facets[:, facets]], 2, 0), 1, 2)
    fast, unreached = facet_shares(points, corners, 4 * D)
    assert unreached == 0
    # The same terms summed in another order: round-off.
    np.testing.assert_allclose(fast, naive_shares(points, corners, 4 * D), rtol=1e-12, atol=1e-15)


def test_the_half_cell_correction_facet_by_facet_and_its_cap():
    rng = np.random.default_rng(3)
    scene = square_lattice(14, 9)
    mesh = box_mesh_2d(scene.box, rng)
    h = np.where(scene.candidates.kind == 1, 0.2 * H, H)
    raw = boundary_field(scene, h, "bottom", mesh, H, 4 * D, half_cell=False)
    field = boundary_field(scene, h, "bottom", mesh, H, 4 * D)
    # Every contact has δ = R, so δ_f = R: 1/h_f = 1/h_raw,f − R/K on every facet.
    np.testing.assert_allclose(field.raw, raw.raw, rtol=1e-15)
    ratio = raw.raw * R / H
    assert ratio.max() < 0.9  # the uncapped regime (0.2 H per d of wall: r ≈ 0.1)
    np.testing.assert_allclose(field.coefficient, 1.0 / (1.0 / raw.raw - R / H), rtol=1e-12)
    assert not field.capped.any() and not field.perfect
    assert field.integral() > field.integral(raw=True)  # the correction adds conductance
    # Walls conducting 2H per diameter against K = H/2: r = (2H/d)·R/(H/2) = 2 where the
    # field is uniform, and above 1 near the ends too (the normalisation piles the end
    # contacts' kernels inside): capped at 10× and, failing on every facet, perfect.
    strong = np.where(scene.candidates.kind == 1, 2 * H, H)
    hot = boundary_field(scene, strong, "bottom", mesh, 0.5 * H, 4 * D)
    assert hot.perfect and hot.capped.all()
    np.testing.assert_allclose(hot.coefficient, 10.0 * hot.raw, rtol=1e-12)
    summary = hot.summary()
    assert summary["perfect"] and summary["half_cell"]["capped_fraction_of_measure"] == 1.0
    assert summary["unit"] == "W/(K·m)" and summary["contact_count"] == 14


def test_the_bulk_normal_conductivity_from_a_tensor_per_element():
    rng = np.random.default_rng(9)
    scene = square_lattice(14, 9)
    mesh = box_mesh_2d(scene.box, rng)
    h = np.where(scene.candidates.kind == 1, 0.2 * H, H)
    # A uniform anisotropic K: the bottom wall (normal y) sees K_yy, the left wall K_xx.
    tensor = np.broadcast_to(np.diag([3 * H, 2 * H]), (mesh.t.shape[1], 2, 2))
    for name, k_nn in (("bottom", 2 * H), ("left", 3 * H)):
        by_tensor = boundary_field(scene, h, name, mesh, tensor, 4 * D)
        by_number = boundary_field(scene, h, name, mesh, k_nn, 4 * D)
        np.testing.assert_allclose(by_tensor.coefficient, by_number.coefficient, rtol=1e-12)


def test_the_field_is_evaluated_at_points_of_either_signature_and_refuses_points_off_the_part():
    from skfem import ElementTriP1, FacetBasis

    rng = np.random.default_rng(11)
    scene = square_lattice(14, 9)
    mesh = box_mesh_2d(scene.box, rng)
    h = random_wall_conductances(scene, rng)
    field = boundary_field(scene, h, "left", mesh, H, 4 * D)
    basis = FacetBasis(mesh, ElementTriP1(), facets=mesh.boundaries["left"], intorder=4)
    x = basis.global_coordinates().get(0)  # (2, n_facets, n_points)
    values = field(x)
    assert values.shape == x.shape[1:]
    np.testing.assert_array_equal(values, np.broadcast_to(field.coefficient[:, None], values.shape))
    np.testing.assert_array_equal(field(x, 3.0), values)
    with pytest.raises(ValueError, match="not on boundary part 'left'"):
        field(np.array([[0.5 * scene.box[0]], [0.5 * scene.box[1]]]))


def test_a_part_without_conducting_contacts_is_adiabatic():
    rng = np.random.default_rng(2)
    scene = square_lattice(6, 4)
    mesh = box_mesh_2d(scene.box, rng, nodes=(7, 5))
    h = np.where(scene.candidates.kind == 1, 0.0, H)
    field = boundary_field(scene, h, "top", mesh, H, 4 * D)
    assert field.contact_sum == 0.0 and field.contact_count == 0 and not field.perfect
    assert np.all(field.coefficient == 0.0)
