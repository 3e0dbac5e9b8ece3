"""The punch scene's gmsh geometry, built from the case and a DEM state with the punch in."""

from __future__ import annotations

import meshio
import numpy as np
import pytest

from cases import CASES_DIR, load_case
from dem.build import build_scene
from dem.errors import InputError
from dem.simulation import Simulation
from fem_reference.boundary import ImposedTemperature, Robin
from fem_reference.geometry import FREE_SURFACE, PUNCH, free_surface, punch_geometry
from fem_reference.heat import HeatProblem
from fem_reference.meshing import load_mesh
from fem_reference.output import Probes, locate
from fem_reference.transient import TransientSolver

# A 1 mm indentation, not the case's 2 mm: 2 mm into this loose 120-sphere bed jams a chain
# under the velocity-driven punch, and Gauss–Seidel crossed mechanics.max_overlap there at
# tolerances 0.5, 0.9, 1.1 and 2e-4 (only the default 1e-4 passed, at 55 % of the limit);
# at 1 mm the largest overlap is 1-1.5 % of it at 0.5-2e-4 (docs/performance.md).
SMALL_2D = [
    "particles.initial=loose", "particles.count=120", "heat.enabled=false",
    "punch.indentation=1e-3",
]  # fmt: skip
SMALL_3D = [
    "particles.initial=loose",
    "particles.count=300",
    "box.size=[0.025, 0.025, 0.06]",
    "punch.width=0.01",
    "heat.enabled=false",
]


@pytest.fixture(scope="module")
def pressed_2d():
    """A small 2D bed deposited and punched by the DEM (about 6 s)."""
    case = load_case(CASES_DIR / "punch_2d.toml", SMALL_2D)
    scene = build_scene(case)
    Simulation(case, scene).run()
    return case, scene


def lowered_3d(shape: str = "cylinder"):
    """A 3D loose bed with the punch lowered onto it: the geometry needs only that the face
    touches the particles under it (a real 3D run is the slow test below)."""
    case = load_case(
        CASES_DIR / "punch_3d.toml", [*SMALL_3D, f"punch.shape={shape}", "punch.depth=0.006"]
    )
    scene = build_scene(case)
    punch = scene.punch
    offset = scene.bodies.position[:, :2] - punch.centre[:2]
    if shape == "cylinder":
        under = np.linalg.norm(offset, axis=1) < punch.half[0]
    else:
        under = np.all(np.abs(offset) < punch.half[:2], axis=1)
    top = float(np.max(scene.bodies.position[under, 2] + scene.bodies.radius[under]))
    punch.centre[2] = top - 0.2 * case.particles.radius_min + punch.half[2]
    return case, scene


def facet_midpoints_and_sizes(mesh, facets):
    points = mesh.p[:, mesh.facets[:, facets]]  # (dim, dim, n)
    midpoints = points.mean(axis=1)
    if mesh.dim() == 2:
        sizes = np.linalg.norm(points[:, 1] - points[:, 0], axis=0)
    else:
        sizes = 0.5 * np.linalg.norm(
            np.cross((points[:, 1] - points[:, 0]).T, (points[:, 2] - points[:, 0]).T), axis=1
        )
    return midpoints, sizes


def element_measure(mesh) -> float:
    vertices = mesh.p[:, mesh.t]
    edges = np.moveaxis(vertices[:, 1:] - vertices[:, :1], -1, 0)
    return float(np.abs(np.linalg.det(edges)).sum()) / (2.0 if mesh.dim() == 2 else 6.0)


def test_2d_mesh_of_a_punched_bed(pressed_2d, tmp_path):
    case, scene = pressed_2d
    punch = scene.punch
    mesh_size = 2e-3
    result = punch_geometry(case, scene, mesh_size=mesh_size, path=tmp_path / "bed.msh")
    mesh = result.mesh
    assert set(mesh.boundaries) == {"left", "right", "bottom", PUNCH, FREE_SURFACE}
    assert set(mesh.subdomains) == {"bed"} and mesh.subdomains["bed"].size == mesh.t.shape[1]

    # Walls lie on their planes (1e-9 m: gmsh places nodes on planar entities exactly).
    for name, axis, value in (("left", 0, 0.0), ("right", 0, scene.box[0]), ("bottom", 1, 0.0)):
        midpoints, _ = facet_midpoints_and_sizes(mesh, mesh.boundaries[name])
        np.testing.assert_allclose(midpoints[axis], value, atol=1e-9)
    # The punch part is on the punch's boundary, at or above its face, and its face part
    # spans the whole footprint.
    low, high = punch.bounds()
    midpoints, sizes = facet_midpoints_and_sizes(mesh, mesh.boundaries[PUNCH])
    on_face = np.abs(midpoints[1] - punch.face_height) < 1e-9
    on_side = (np.abs(midpoints[0] - low[0]) < 1e-9) | (np.abs(midpoints[0] - high[0]) < 1e-9)
    assert np.all(on_face | on_side) and np.all(midpoints[1] >= punch.face_height - 1e-9)
    assert sizes[on_face].sum() == pytest.approx(2 * punch.half[0], rel=1e-9)
    # Refinement: the punch corners carry edge_size (mesh_size/4, gmsh within ~50 %); the
    # bulk mesh_size (within gmsh's usual 1.5).
    assert sizes.min() <= 1.5 * mesh_size / 4
    _, surface_sizes = facet_midpoints_and_sizes(mesh, mesh.boundaries[FREE_SURFACE])
    assert surface_sizes.max() <= 1.5 * mesh_size

    # The region is exactly the polygon under the surface stations, cut at the face.
    stations = result.surface
    inside = (stations[:, 0] > low[0] + 1e-12) & (stations[:, 0] < high[0] - 1e-12)
    assert not inside.any()  # no station under the footprint; both edges are stations
    outside_area = sum(
        np.trapezoid(part[:, 1], part[:, 0])
        for part in (stations[stations[:, 0] <= low[0]], stations[stations[:, 0] >= high[0]])
    )
    expected = outside_area + 2 * punch.half[0] * punch.face_height
    assert element_measure(mesh) == pytest.approx(expected, rel=1e-9)
    # Every particle centre is in the meshed region (the surface is the particles' envelope).
    assert np.all(locate(mesh, scene.bodies.position) >= 0)
    # The surface comes from the DEM: each station lies on some particle's top (or is
    # interpolated between two that do).
    tops = scene.bodies.position[:, 1] + scene.bodies.radius
    assert np.isin(np.round(stations[:, 1], 12), np.round(tops, 12)).mean() > 0.8

    # Written and read back (MSH 4.1 through meshio): the same parts, facet for facet.
    again = load_mesh(tmp_path / "bed.msh")
    assert set(again.boundaries) == set(mesh.boundaries)
    for name in mesh.boundaries:
        np.testing.assert_array_equal(
            np.sort(again.boundaries[name]), np.sort(mesh.boundaries[name])
        )
    names = set(meshio.read(tmp_path / "bed.msh").field_data)
    assert names == {"bed", "left", "right", "bottom", PUNCH, FREE_SURFACE}


def test_heat_on_the_punched_bed_with_its_named_parts(pressed_2d):
    # The mesh's parts take conditions by name: the punch hot, the walls Robin to 20 °C, the
    # free surface left adiabatic; the field is sampled at the particle centres.
    case, scene = pressed_2d
    mesh = punch_geometry(case, scene, mesh_size=2e-3).mesh
    hot, cold = case.punch.temperature, case.box.temperature
    conditions = {"punch": ImposedTemperature(hot)}
    conditions.update({wall: Robin(50.0, cold) for wall in ("left", "right", "bottom")})
    problem = HeatProblem(mesh, 1.0, capacity=2e3, boundary_conditions=conditions)
    solver = TransientSolver(problem, 5.0, theta=1.0, initial=cold)
    solver.run(20)
    ledger = solver.ledger
    # The punch's reaction feeds the bed; the walls take heat out; the ledger closes to
    # round-off (its bound), the free surface passing nothing.
    assert ledger.terms["punch"] > 0
    assert all(ledger.terms[wall] < 0 for wall in ("left", "right", "bottom"))
    assert abs(ledger.residual) <= ledger.bound
    centres = Probes(problem, scene.bodies.position)(solver.temperature)
    assert np.all(np.isfinite(centres))
    face_centre = np.array([scene.punch.centre[0], scene.punch.face_height])
    distance = np.linalg.norm(scene.bodies.position - face_centre, axis=1)
    # Heated from the punch only: every centre lies between the two temperatures (a strict
    # physical bound; the field is smooth at the centres, far from P1's undershoots at the
    # punch corners), hottest next to the face, coolest at the far corner (measured ~1150 K
    # and ~340 K for 1273 K and 293 K).
    assert np.all((centres > cold) & (centres < hot))
    assert centres[np.argmin(distance)] - centres[np.argmax(distance)] > 0.5 * (hot - cold)


def test_3d_mesh_of_a_bed_with_a_box_punch_lowered():
    case, scene = lowered_3d("box")
    punch = scene.punch
    mesh = punch_geometry(case, scene, mesh_size=2.5e-3).mesh
    assert set(mesh.boundaries) == {"left", "right", "front", "back", "bottom", PUNCH, FREE_SURFACE}
    midpoints, areas = facet_midpoints_and_sizes(mesh, mesh.boundaries[PUNCH])
    on_face = np.abs(midpoints[2] - punch.face_height) < 1e-9
    low, high = punch.bounds()
    on_side = np.any(
        (np.abs(midpoints[:2] - low[:2, None]) < 1e-9)
        | (np.abs(midpoints[:2] - high[:2, None]) < 1e-9),
        axis=0,
    )
    # Planar faces are meshed exactly: the face is the footprint rectangle to round-off.
    assert np.all(on_face | on_side)
    assert areas[on_face].sum() == pytest.approx(4 * punch.half[0] * punch.half[1], rel=1e-9)
    assert np.all(locate(mesh, scene.bodies.position) >= 0)


def test_3d_mesh_of_a_bed_with_the_punch_lowered(tmp_path):
    case, scene = lowered_3d()
    punch = scene.punch
    result = punch_geometry(case, scene, mesh_size=2.5e-3, path=tmp_path / "bed.msh")
    mesh = result.mesh
    assert set(mesh.boundaries) == {"left", "right", "front", "back", "bottom", PUNCH, FREE_SURFACE}
    midpoints, areas = facet_midpoints_and_sizes(mesh, mesh.boundaries[PUNCH])
    radial = np.linalg.norm(midpoints[:2] - punch.centre[:2, None], axis=0)
    on_face = np.abs(midpoints[2] - punch.face_height) < 1e-9
    # Face triangles inside the disc; side triangles on the cylinder (chords: a facet's
    # midpoint lies inside the circle by at most h²/(8r) ≈ 0.16 mm at h = 2.5 mm, r = 5 mm).
    assert np.all(radial[on_face] <= punch.half[0] + 1e-9)
    assert np.all(np.abs(radial[~on_face] - punch.half[0]) < 0.2e-3)
    # The face's area is the disc's, up to the inscribed polygon's deficit (< 1 % here).
    assert areas[on_face].sum() == pytest.approx(np.pi * punch.half[0] ** 2, rel=1e-2)
    for name, axis, value in (("left", 0, 0.0), ("front", 1, 0.0), ("back", 1, scene.box[1])):
        wall, _ = facet_midpoints_and_sizes(mesh, mesh.boundaries[name])
        np.testing.assert_allclose(wall[axis], value, atol=1e-9)
    assert np.all(locate(mesh, scene.bodies.position) >= 0)
    again = load_mesh(tmp_path / "bed.msh")
    assert {k: len(v) for k, v in again.boundaries.items()} == {
        k: len(v) for k, v in mesh.boundaries.items()
    }


def test_free_surface_stations_follow_the_particles(pressed_2d):
    case, scene = pressed_2d
    stations = free_surface(case, scene)
    spacing = 2 * case.particles.radius_max
    # Stations a spacing apart or less, from wall to wall, but for the footprint's width.
    punch = scene.punch
    assert stations[0, 0] == 0.0 and stations[-1, 0] == pytest.approx(scene.box[0])
    gaps = np.sort(np.diff(stations[:, 0]))  # the edges are stations: exact to round-off
    assert gaps[-1] == pytest.approx(2 * punch.half[0], rel=1e-12)
    assert gaps[-2] <= spacing + 1e-12
    # The highest particle top outside the footprint is a station height (the envelope).
    outside = np.abs(scene.bodies.position[:, 0] - punch.centre[0]) >= punch.half[0]
    highest = np.max((scene.bodies.position[:, 1] + scene.bodies.radius)[outside])
    assert stations[:, 1].max() == pytest.approx(highest, abs=1e-12)  # the same number


def test_bad_geometry_input_is_an_input_error(pressed_2d):
    case, scene = pressed_2d
    for size in (0.0, -1e-3, float("nan")):
        with pytest.raises(InputError, match="mesh_size") as caught:
            punch_geometry(case, scene, mesh_size=size)
        assert caught.value.field == "mesh_size"
    # 0.1 µm on a 0.12 × 0.08 m bed: ~10¹² triangles, far beyond any memory.
    with pytest.raises(InputError, match="far too small") as caught:
        punch_geometry(case, scene, mesh_size=1e-7)
    assert caught.value.field == "mesh_size"
    with pytest.raises(InputError) as caught:
        punch_geometry(case, scene, mesh_size=1e-3, edge_size=2e-3)
    assert caught.value.field == "edge_size"
    # The case's own starting scene: the punch hangs `clearance` above the bed.
    with pytest.raises(InputError, match="not pressed in") as caught:
        punch_geometry(case, build_scene(case), mesh_size=2e-3)
    assert caught.value.field == "punch"
    other = load_case(CASES_DIR / "punch_2d.toml", [*SMALL_2D, "box.size=[0.1, 0.15]"])
    with pytest.raises(InputError, match="box") as caught:
        punch_geometry(other, scene, mesh_size=2e-3)
    assert caught.value.field == "state"


@pytest.mark.slow
def test_flagship_mesh_from_the_committed_bed_pressed_by_the_dem(tmp_path):
    # The flagship: the committed packed bed, punched by the DEM (about 25 s), meshed.
    case = load_case(CASES_DIR / "punch_2d.toml", ["heat.enabled=false"])
    scene = build_scene(case)
    Simulation(case, scene).run()
    result = punch_geometry(case, scene, mesh_size=1e-3, path=tmp_path / "flagship.msh")
    mesh = result.mesh
    assert set(mesh.boundaries) == {"left", "right", "bottom", PUNCH, FREE_SURFACE}
    assert np.all(locate(mesh, scene.bodies.position) >= 0)
    midpoints, sizes = facet_midpoints_and_sizes(mesh, mesh.boundaries[PUNCH])
    on_face = np.abs(midpoints[1] - scene.punch.face_height) < 1e-9  # nodes on the face line
    assert sizes[on_face].sum() == pytest.approx(2 * scene.punch.half[0], rel=1e-9)


@pytest.mark.slow
def test_3d_mesh_from_a_dem_run(tmp_path):
    case = load_case(CASES_DIR / "punch_3d.toml", [*SMALL_3D, "run.rest_kinetic_energy=1e-5"])
    scene = build_scene(case)
    Simulation(case, scene).run()
    result = punch_geometry(case, scene, mesh_size=2e-3, path=tmp_path / "bed3.msh")
    assert set(result.mesh.boundaries) >= {"left", "right", "front", "back", "bottom", PUNCH}
    assert np.all(locate(result.mesh, scene.bodies.position) >= 0)


def test_a_state_file_read_without_the_dem_meshes_as_the_scene(tmp_path):
    # fem_reference reads the few datasets it needs itself (read_bed_state, h5py): the
    # arrays equal the scene's, and the mesh from the file is the mesh from the scene.
    from dem.io.state import write_state
    from fem_reference.bed import bed_state, read_bed_state

    case, scene = lowered_3d("box")
    write_state(tmp_path / "state.h5", scene)
    from_file, from_scene = read_bed_state(tmp_path / "state.h5"), bed_state(scene)
    for name in ("box", "position", "radius", "wall_normal", "wall_offset"):
        np.testing.assert_array_equal(getattr(from_file, name), getattr(from_scene, name))
    assert from_file.wall_names == from_scene.wall_names == tuple(scene.walls.names)
    assert from_file.punch.shape == scene.punch.shape
    assert from_file.punch.face_height == scene.punch.face_height
    np.testing.assert_array_equal(from_file.punch.bounds()[0], scene.punch.bounds()[0])
    a = punch_geometry(case, from_file, mesh_size=2.5e-3).mesh
    b = punch_geometry(case, scene, mesh_size=2.5e-3).mesh
    np.testing.assert_array_equal(a.p, b.p)
    with pytest.raises(InputError, match="read_bed_state") as caught:
        punch_geometry(case, tmp_path / "state.h5", mesh_size=2.5e-3)
    assert caught.value.field == "state"
    (tmp_path / "other.h5").write_bytes(b"not hdf5")
    with pytest.raises(InputError) as caught:
        read_bed_state(tmp_path / "other.h5")
    assert caught.value.field == "state"
