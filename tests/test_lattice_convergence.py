"""DEM against FEM on the Bravais lattices of the case files lattice_2d (square,
triangular) and lattice_3d (simple cubic), between a hot and a cold wall (DESIGN.md, the
verification ladder): the lattice is a finite-difference scheme of the continuum, so the
DEM–FEM difference falls as O(d²) when the lattice is refined at fixed K and C
(``--set lattice.columns=N``); and the homogenised K of each lattice against its
hand-computed value, with the DEM's virtual-conductivity experiment beside it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cases import CASES_DIR, load_case
from coupling.homogenise import boundary_conductance, homogenise, virtual_conductivity
from coupling.lattice import compare_lattice, lattice_continuum, lattice_width
from dem.build import build_scene
from dem.contacts import SPHERE_SPHERE
from dem.heating import HeatModel
from dem.packing import lattice_geometry


def lattice_scene(name: str, kind: str, columns: int):
    case = load_case(
        CASES_DIR / f"{name}.toml", [f"lattice.kind={kind}", f"lattice.columns={columns}"]
    )
    scene = build_scene(case)
    network = HeatModel(case, scene).build_network(np.zeros(scene.candidates.count))
    geometry = lattice_geometry(kind, columns, case.lattice.rows, scene.box)
    return case, scene, network.conductance, geometry


def test_square_lattice_homogenises_to_h_identity_and_the_dem_experiment_agrees():
    case, scene, conductance, geometry = lattice_scene("lattice_2d", "square", 16)
    h = conductance[scene.candidates.kind == SPHERE_SPHERE].max()
    assert h == pytest.approx(case.lattice.conductivity, rel=1e-15)  # the case's K sets H = K
    width = lattice_width(geometry)  # 2d, shrunk so that no midpoint lies on a face
    fields = homogenise(scene, conductance, np.zeros(scene.bodies.count), width)
    interior = tuple(slice(1, (n - 2) // 2 + 1) for n in geometry.sites)
    # A cell holds 4 sites and 4 + 4 whole contacts of H d² along each axis, over an area
    # (2d)² (the cell itself is a little smaller): K = H·I exactly, as a sheet conductance.
    k = fields.conductivity[interior] * (width / (2 * geometry.spacing)) ** 2
    np.testing.assert_allclose(k, np.broadcast_to(h * np.eye(2), k.shape), atol=1e-12 * h)
    c = fields.capacity[interior] * (width / (2 * geometry.spacing)) ** 2
    np.testing.assert_allclose(c, case.lattice.capacity, rtol=1e-12)
    # The walls' H_w = 2K makes them perfect: 1/h_w = A_w/ΣH_w − δ/K = d/(2H) − (d/2)/H = 0.
    assert boundary_conductance(scene, conductance, "left", h).perfect
    # K_DEM / K_affine = 1: the steady profile of a square lattice is exactly linear.
    assert virtual_conductivity(scene, conductance) / h == pytest.approx(1.0, rel=1e-9)


def test_simple_cubic_lattice_homogenises_to_h_over_d_identity():
    case, scene, conductance, geometry = lattice_scene("lattice_3d", "cubic", 12)
    d = geometry.spacing
    h = conductance[scene.candidates.kind == SPHERE_SPHERE].max()
    width = lattice_width(geometry)
    fields = homogenise(scene, conductance, np.zeros(scene.bodies.count), width)
    interior = tuple(slice(1, (n - 2) // 2 + 1) for n in geometry.sites)
    # 8 sites a cell, 4 + 4 contacts of H d² per axis over (2d)³: K = H/d·I exactly.
    k = fields.conductivity[interior] * (width / (2 * d)) ** 3
    assert k.size > 0
    np.testing.assert_allclose(k, np.broadcast_to(h / d * np.eye(3), k.shape), atol=1e-12 * h / d)
    assert h / d == pytest.approx(case.lattice.conductivity, rel=1e-12)
    assert virtual_conductivity(scene, conductance) / (h / d) == pytest.approx(1.0, rel=1e-9)


def test_triangular_lattice_homogenises_to_root_three_h_and_the_dem_experiment_agrees():
    case, scene, conductance, geometry = lattice_scene("lattice_2d", "triangular", 24)
    h = conductance[scene.candidates.kind == SPHERE_SPHERE].max()
    assert h == pytest.approx(case.lattice.conductivity / math.sqrt(3.0), rel=1e-15)
    d, a = geometry.spacing, geometry.pitch
    m = geometry.sites[1]
    width = lattice_width(geometry)
    fields = homogenise(scene, conductance, np.zeros(scene.bodies.count), width)
    # Cells two columns wide hold whole columns; over the full height of the band of
    # interior cells the sums are counted by hand. Per two columns: 4m diagonal contacts
    # (l = (±a, ±d/2)) and 2m − 1 along y (l = (0, d)), over the area 2a·m d between the
    # mirror lines. Hence K_xx = 4m H a² / (2a m d) = 2Ha/d = √3·H exactly, K_xy = 0 (the
    # diagonals' signs cancel in pairs) and K_yy = (2m − 1 + m) H d² / (√3 m d²) =
    # √3·H·(1 − 1/(3m)): the two contacts crossing the mirror lines are not in the sample,
    # a deficit that does not touch the flow along x.
    band = slice(1, (geometry.sites[0] - 2) // 2 + 1)
    cells = fields.conductivity[band].shape[0]
    total = fields.conductivity[band].sum(axis=(0, 1)) * width**2
    k = total / (cells * 2 * a * m * d)
    root3 = math.sqrt(3.0)
    assert k[0, 0] == pytest.approx(root3 * h, rel=1e-12)
    assert abs(k[0, 1]) <= 1e-12 * h
    assert k[1, 1] == pytest.approx(root3 * h * (1.0 - 1.0 / (3 * m)), rel=1e-12)
    # C and D of the comparison: the case's, exactly (the mirror sites carry half capacity).
    continuum = lattice_continuum(scene, conductance, geometry)
    assert continuum["capacity"] == pytest.approx(case.lattice.capacity, rel=1e-12)
    assert continuum["conductivity"] == pytest.approx(case.lattice.conductivity, rel=1e-12)
    # K_DEM/K_affine = 1. virtual_conductivity takes the section as the centres' span plus
    # a diameter, (m + 1) d; the mirror sample's is m d, hence the factor. The steady
    # profile is linear but near the cold wall's corners, where an even number of columns
    # ends on an odd column and its half sites touch the wall with a whole H_w (measured:
    # 1 − 4.1e-5, 1 − 1.8e-5, 1 − 2.1e-6 at 12, 24, 48 columns); 1e-4 bounds it.
    measured = virtual_conductivity(scene, conductance) * (m + 1) / m
    assert measured / k[0, 0] == pytest.approx(1.0, rel=1e-4)


def lattice_errors(name: str, kind: str, levels: list[int]) -> dict[str, np.ndarray]:
    """DEM–FEM differences of θ at the end (t·K/(C L²) = 0.02) at each refinement level."""
    rows = []
    for columns in levels:
        case = load_case(
            CASES_DIR / f"{name}.toml", [f"lattice.kind={kind}", f"lattice.columns={columns}"]
        )
        result = compare_lattice(case)
        assert result.metrics["lattice"]["dimensionless_time"] == pytest.approx(0.02, rel=1e-9)
        error = np.abs(result.fem_theta[-1] - result.dem_theta[-1])
        rows.append((result.metrics["final"]["relative_l2"], error.max()))
    values = np.array(rows)
    return {"relative_l2": values[:, 0], "max": values[:, 1]}


def fitted_order(levels: list[int], errors: np.ndarray) -> float:
    return float(-np.polyfit(np.log(levels), np.log(errors), 1)[0])


LATTICES = [
    # (case, kind, default levels, slow levels)
    ("lattice_2d", "square", [5, 10, 20], [10, 20, 40, 80]),
    ("lattice_2d", "triangular", [10, 20, 40], [10, 20, 40, 80]),
    ("lattice_3d", "cubic", [4, 8, 16], [8, 16, 32]),
]


def _check_orders(name, kind, levels):
    errors = lattice_errors(name, kind, levels)
    # The bound: a fitted order of at least 1.7 (2 for the finite-difference analogy).
    # The FEM's own errors are far below the finest lattice's (measured at 80 columns: P2 on
    # L/512 instead of L/128 moves the largest difference by 1e-8 of 2.5e-4; Δt/4 moves each
    # model by 1.3e-6 and their difference by 2e-9, the time error being shared).
    assert fitted_order(levels, errors["relative_l2"]) >= 1.7, errors
    assert fitted_order(levels, errors["max"]) >= 1.7, errors
    assert np.all(np.diff(errors["relative_l2"]) < 0) and np.all(np.diff(errors["max"]) < 0)
    return errors


@pytest.mark.parametrize(("name", "kind", "levels"), [(c, k, d) for c, k, d, _ in LATTICES],
                         ids=[k for _, k, _, _ in LATTICES])  # fmt: skip
def test_lattice_dem_fem_difference_falls_at_second_order(name, kind, levels):
    _check_orders(name, kind, levels)


@pytest.mark.slow
@pytest.mark.parametrize(("name", "kind", "levels"), [(c, k, s) for c, k, _, s in LATTICES],
                         ids=[k for _, k, _, _ in LATTICES])  # fmt: skip
def test_lattice_dem_fem_difference_falls_at_second_order_on_finer_lattices(name, kind, levels):
    errors = _check_orders(name, kind, levels)
    print(kind, levels, {key: value.tolist() for key, value in errors.items()})


@pytest.mark.parametrize("name", ["lattice_2d", "lattice_3d"])
def test_compare_lattice_writes_metrics_within_the_case_tolerances(name, tmp_path):
    import json

    from cases import case_path
    from dem.rundir import RunDirectory

    path = case_path(name)
    case = load_case(path, load_case(path).case.smoke)
    run_dir = RunDirectory(tmp_path / name, case)
    try:
        result = compare_lattice(case, run_dir)
    finally:
        run_dir.close()
    metrics = json.loads((tmp_path / name / "metrics.json").read_text())
    final = metrics["final"]
    assert all(math.isfinite(final[k]) for k in ("relative_l2", "relative_linf", "mean_absolute"))
    # θ of a heating from 0 towards 1 stays in [0, 1] (the DEM network's maximum principle;
    # P2's over- and undershoots: −3e-13 measured): the issue's bounds [−0.01, 1.01].
    for theta in (result.dem_theta, result.fem_theta):
        assert theta.min() >= -0.01 and theta.max() <= 1.01
    # The case's own tolerances (its [compare] section) hold at the smoke size.
    assert final["relative_l2"] <= case.compare.relative_l2
    assert final["relative_linf"] <= case.compare.relative_linf
    assert final["mean_absolute"] <= case.compare.mean_absolute
    assert metrics["boundaries"]["left"]["contacts"] > 0
