"""The punch scene's continuum geometry, built with gmsh from the case and the DEM state.

The region is the part of the box the packing fills once the DEM has run: below the bed's
free surface, outside the punch. Nothing is typed in: the box, the walls and their names,
the punch (shape, footprint, final face height) come from the state (checked against the
case), the free surface from the particles.

Free surface
    Heights s_k at stations a ``spacing`` apart (default one largest particle diameter,
    ``2·particles.radius_max``): the highest particle top z_i + R_i among the particles
    whose centres lie within ``spacing`` of the station (horizontally, max-norm) and
    outside the punch footprint — the envelope a rough plate would rest on. Stations
    without such a particle (under the punch, or in a hole) are filled by interpolation
    (2D) or by the discrete harmonic fill of their neighbours (3D). The surface is
    piecewise linear through the stations — the polyline in 2D, two planar triangles per
    grid cell in 3D — so it never overshoots them, and every station is a mesh node: the
    meshed region is that polyhedron exactly. In 2D, stations sit exactly on the
    footprint's edges. The free surface is adiabatic (the natural condition).

Punch
    Under the footprint the region reaches the punch face; beside it, the bed's surface.
    So the region is ``box \\ ((air above s \\ column below the face) ∪ column above the
    face)`` (OCC booleans), and the punch part is the face plus the punch's sides below the
    surface where the bed rose above the face (an indentation); where the bed lies below
    the face beside the punch, the step down is free surface.

Lid
    A punch whose footprint spans the box (a lid resting on the bed, issue 15) leaves no
    free surface: the region is the box below the face, the face all of its top, one
    ``punch`` part; its edges meet the walls at right angles and are not refined.

Parts (``mesh.boundaries``): one per wall that bounds the region, named as in the state
(``left``, ``right``, ``bottom``; ``front``, ``back`` in 3D), ``punch`` and
``free_surface``; the region is the subdomain ``bed``. 2D: triangles in the (x, z) plane;
3D: tetrahedra. Mesh size ``mesh_size`` in the bulk, ``edge_size`` at the punch's edges
(the corners and rims of the punch part, where the temperature gradient is singular),
growing linearly away from them.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cases.errors import InputError
from fem_reference.bed import PUNCH_CYLINDER, BedState, bed_state
from fem_reference.meshing import check_mesh_size, gmsh_session, load_mesh, write_mesh

__all__ = [
    "BED",
    "FREE_SURFACE",
    "PUNCH",
    "PunchMesh",
    "free_surface",
    "punch_geometry",
    "spans_box",
]

PUNCH, FREE_SURFACE, BED = "punch", "free_surface", "bed"

# Entity classification in model units (lengths / largest box side). Centres of mass are
# exact integrals: 1e-6 (0.15 µm on a 0.15 m box) places a face on a plane. Bounding
# boxes are padded by OCC's tolerance, 1e-7 on primitives but more on faces the booleans
# cut (up to 1e-4 was seen): 1e-3 (0.15 mm, under a particle radius) for containment.
_ON_PLANE = 1e-6
_IN_BOX = 1e-3
# Size gradient away from the punch edges: each element at most ~30 % larger than its
# neighbour towards the edge (a smooth grading; the usual quality rule of thumb).
_GRADING = 0.3


@dataclass
class PunchMesh:
    """A meshed punch scene.

    Attributes
    ----------
    mesh : skfem.MeshTri1 or MeshTet1        coordinates in m, named parts (module docstring)
    path : Path or None                      the MSH 4.1 file (None: written to a temporary file)
    surface : ndarray                        free-surface stations [m]: (n, 2) rows (x, s) in 2D,
                                             (n_y, n_x, 3) grid of (x, y, s) in 3D
    face_height : float                      the punch face's height [m]
    estimated_elements : float               the size guard's estimate (uniform mesh)
    """

    mesh: object
    path: Path | None
    surface: np.ndarray
    face_height: float
    estimated_elements: float

    @property
    def boundary_names(self) -> tuple[str, ...]:
        return tuple(sorted(self.mesh.boundaries))


def _check_inputs(case, scene: BedState) -> None:
    if scene.dim != case.dim:
        raise InputError("state", f"{scene.dim}D", f"the case is {case.dim}D")
    box = np.asarray(case.box.size, dtype=np.float64)
    if box.shape != scene.box.shape or np.any(np.abs(box - scene.box) > 1e-9 * box.max()):
        raise InputError(
            "state", scene.box.tolist(), f"its box is not the case's box.size = {box.tolist()}"
        )
    punch = scene.punch
    if punch is None or case.punch is None:
        raise InputError("punch", None, "the punch geometry needs a scene with a punch")
    if abs(2.0 * punch.half[0] - case.punch.width) > 1e-9 * case.punch.width:
        raise InputError(
            "state",
            2.0 * punch.half[0],
            f"its punch is not the case's punch.width = {case.punch.width}",
        )
    low, high = punch.bounds()
    inside = np.all(low[:-1] > 0.0) and np.all(high[:-1] < scene.box[:-1])
    if not inside and not spans_box(scene):
        raise InputError(
            "punch", low.tolist(),
            "the footprint must lie strictly inside the box, or span it (a lid)",
        )  # fmt: skip
    under = punch.footprint(scene.position[:, :-1])
    if not under.any():
        raise InputError("punch", punch.centre.tolist(), "no particle lies under the punch")
    tops = scene.position[:, -1] + scene.radius
    gap = punch.face_height - float(tops[under].max())
    if gap > case.detection.alert_distance:
        raise InputError(
            "punch",
            punch.face_height,
            f"the face is {gap:.3g} m above the bed under it: not pressed in (run the DEM first)",
        )
    if punch.face_height <= 0.0:
        raise InputError("punch", punch.face_height, "the face is at or below the floor")


def spans_box(scene) -> bool:
    """Whether the scene's punch is a lid: a box footprint covering the whole box floor
    (to 10⁻⁹ of the box)."""
    punch = scene.punch
    if punch is None or punch.shape == PUNCH_CYLINDER:
        return False
    low, high = punch.bounds()
    tolerance = 1e-9 * float(np.max(scene.box))
    return bool(np.all(low[:-1] <= tolerance) and np.all(high[:-1] >= scene.box[:-1] - tolerance))


def _station_heights(scene: BedState, stations: np.ndarray, spacing: float) -> np.ndarray:
    """Highest particle top near each station (n, dim−1), NaN where there is none."""
    horizontal = scene.position[:, :-1]
    keep = ~scene.punch.footprint(horizontal)
    horizontal = horizontal[keep]
    tops = (scene.position[:, -1] + scene.radius)[keep]
    heights = np.full(stations.shape[0], -np.inf)
    for start in range(0, stations.shape[0], 256):  # chunks: stations × particles booleans
        chunk = stations[start : start + 256]
        near = np.all(np.abs(chunk[:, None, :] - horizontal[None, :, :]) <= spacing, axis=2)
        heights[start : start + 256] = np.where(near, tops[None, :], -np.inf).max(
            axis=1, initial=-np.inf
        )
    heights[~np.isfinite(heights)] = np.nan
    return heights


def free_surface(case, scene, spacing: float | None = None) -> np.ndarray:
    """The bed's free-surface stations from a DEM state (module docstring).

    Parameters
    ----------
    case : cases.Case
    scene : dem.scene.Scene or BedState
        The DEM state, with the punch pressed in (a file: :func:`~fem_reference.bed.read_bed_state`).
    spacing : float, optional         station spacing [m]; default 2·particles.radius_max

    Returns
    -------
    ndarray
        2D: (n, 2) rows (x, s) [m], x increasing from 0 to the box width, with stations on
        both footprint edges; 3D: (n_y, n_x, 3) grid of (x, y, s) [m] over the box floor.
    """
    scene = bed_state(scene)
    _check_inputs(case, scene)
    spacing = 2.0 * case.particles.radius_max if spacing is None else float(spacing)
    if not (math.isfinite(spacing) and spacing > 0):
        raise InputError("spacing", spacing, "the surface station spacing must be positive")
    box, punch = scene.box, scene.punch
    if spans_box(scene):  # a lid: the bed fills the box up to its face
        if scene.dim == 2:
            x = np.linspace(0.0, box[0], max(1, math.ceil(box[0] / spacing)) + 1)
            return np.column_stack([x, np.full(x.shape, punch.face_height)])
        xs = np.linspace(0.0, box[0], max(1, math.ceil(box[0] / spacing)) + 1)
        ys = np.linspace(0.0, box[1], max(1, math.ceil(box[1] / spacing)) + 1)
        grid = np.stack(np.meshgrid(xs, ys), axis=-1)
        return np.concatenate([grid, np.full((*grid.shape[:2], 1), punch.face_height)], axis=-1)
    if scene.dim == 2:
        low, high = punch.bounds()
        left = np.linspace(0.0, low[0], max(1, math.ceil(low[0] / spacing)) + 1)
        right = np.linspace(high[0], box[0], max(1, math.ceil((box[0] - high[0]) / spacing)) + 1)
        x = np.concatenate([left, right])
        heights = _station_heights(scene, x[:, None], spacing)
        known = np.isfinite(heights)
        if not known.any():
            raise InputError("state", "particles", "no particle lies beside the punch")
        heights = np.interp(x, x[known], heights[known])
        surface = np.column_stack([x, heights])
    else:
        xs = np.linspace(0.0, box[0], max(1, math.ceil(box[0] / spacing)) + 1)
        ys = np.linspace(0.0, box[1], max(1, math.ceil(box[1] / spacing)) + 1)
        grid = np.stack(np.meshgrid(xs, ys), axis=-1)  # (n_y, n_x, 2)
        heights = _station_heights(scene, grid.reshape(-1, 2), spacing).reshape(grid.shape[:2])
        known = np.isfinite(heights)
        if not known.any():
            raise InputError("state", "particles", "no particle lies beside the punch")
        heights = _harmonic_fill(heights, known)
        surface = np.concatenate([grid, heights[..., None]], axis=-1)
    if surface[..., -1].max() >= box[-1]:
        raise InputError("state", float(surface[..., -1].max()), "the bed reaches the box's top")
    return surface


def _harmonic_fill(heights: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Fill unknown grid values by the mean of their neighbours (Jacobi to convergence)."""
    values = np.where(known, heights, np.nanmean(heights))
    for _ in range(10 * sum(values.shape) ** 2):
        padded = np.pad(values, 1, mode="edge")
        mean = 0.25 * (padded[:-2, 1:-1] + padded[2:, 1:-1] + padded[1:-1, :-2] + padded[1:-1, 2:])
        change = np.max(np.abs(mean - values)[~known], initial=0.0)
        values = np.where(known, heights, mean)
        if change <= 1e-12 * max(float(np.ptp(values[known])), 1e-300):
            break
    return values


def punch_geometry(
    case,
    scene,
    *,
    mesh_size: float,
    edge_size: float | None = None,
    spacing: float | None = None,
    path: str | Path | None = None,
) -> PunchMesh:
    """Mesh the region a pressed punch scene's packing fills (module docstring).

    Parameters
    ----------
    case : cases.Case
        The case the state belongs to (box, punch width, particle radii, alert distance).
    scene : dem.scene.Scene or BedState
        The DEM's final state; a state file is read with
        :func:`~fem_reference.bed.read_bed_state` first (a path here is an InputError).
    mesh_size : float
        Element size in the bulk [m], > 0.
    edge_size : float, optional
        Element size at the punch's edges [m], in (0, mesh_size]; default mesh_size/4.
    spacing : float, optional
        Free-surface station spacing [m] (:func:`free_surface`).
    path : path, optional
        Where to write the mesh (MSH 4.1); default a temporary file, removed once read.

    Raises
    ------
    InputError
        ``mesh_size`` / ``edge_size`` non-positive, or far too small for the memory;
        ``state`` / ``punch`` when the state does not fit the case or has no pressed punch.
    """
    scene = bed_state(scene)
    surface = free_surface(case, scene, spacing)
    dim = scene.dim
    measure = _region_measure(scene, surface)
    elements = check_mesh_size(mesh_size, measure, dim)
    edge_size = mesh_size / 4.0 if edge_size is None else edge_size
    if not (math.isfinite(edge_size) and 0 < edge_size <= mesh_size):
        raise InputError("edge_size", edge_size, f"must be in (0, mesh_size = {mesh_size}]")
    check_mesh_size(edge_size, _edge_measure(scene, mesh_size), dim, field="edge_size")
    with tempfile.TemporaryDirectory() as folder:
        target = Path(path) if path is not None else Path(folder) / "punch.msh"
        with gmsh_session("punch") as gmsh:
            _build(gmsh, scene, surface, mesh_size, edge_size)
            write_mesh(gmsh, target, scale=float(scene.box.max()))
        mesh = load_mesh(target)
    if PUNCH not in (mesh.boundaries or {}):
        raise InputError("punch", scene.punch.face_height, "the punch does not touch the region")
    return PunchMesh(mesh, Path(path) if path is not None else None, surface,
                     scene.punch.face_height, elements)  # fmt: skip


def _region_measure(scene, surface: np.ndarray) -> float:
    """Area (2D) or volume (3D) under the free surface [m², m³] (the size guard's input)."""
    if scene.dim == 2:
        return float(np.trapezoid(surface[:, 1], surface[:, 0]))
    return float(surface[..., 2].mean() * scene.box[0] * scene.box[1])


def _edge_measure(scene, mesh_size: float) -> float:
    """Area/volume of the refined zone around the punch edges (the size guard's input)."""
    low, high = scene.punch.bounds()
    if scene.dim == 2:
        return 2 * math.pi * (3 * mesh_size) ** 2
    perimeter = 2 * float(np.sum(high[:-1] - low[:-1]))
    return 2 * perimeter * math.pi * (3 * mesh_size) ** 2


def _build(gmsh, scene, surface: np.ndarray, mesh_size: float, edge_size: float) -> None:
    """Build, tag and mesh the region in units of the largest box side."""
    occ = gmsh.model.occ
    dim, punch = scene.dim, scene.punch
    unit = float(scene.box.max())
    box = scene.box / unit
    stations = surface / unit
    face = punch.face_height / unit
    margin = 0.5 * float(np.diff(stations.reshape(-1, stations.shape[-1])[:2, 0])[0])
    margin = max(margin, 10 * _IN_BOX)
    sky = box[-1] + margin  # above everything the region may hold
    low, high = (bound / unit for bound in punch.bounds())
    if spans_box(scene):
        # A lid: the box below its face; no booleans, nothing refined at its edges.
        if dim == 2:
            region = [(2, occ.addRectangle(0.0, 0.0, 0.0, box[0], face))]
        else:
            region = [(3, occ.addBox(0.0, 0.0, 0.0, box[0], box[1], face))]
        occ.synchronize()
        parts = _classify(gmsh, scene, region, box, low, high, face)
        gmsh.model.addPhysicalGroup(dim, [tag for _, tag in region], name=BED)
        for name, tags in parts.items():
            gmsh.model.addPhysicalGroup(dim - 1, tags, name=name)
        _size_field(gmsh, dim, [], mesh_size / unit, mesh_size / unit)
        gmsh.model.mesh.generate(dim)
        return
    if dim == 2:
        points = np.vstack(
            [[-margin, stations[0, 1]], stations, [box[0] + margin, stations[-1, 1]]]
        )
        tags = [occ.addPoint(x, z, 0.0) for x, z in points]
        corner_right, corner_left = (
            occ.addPoint(box[0] + margin, sky, 0),
            occ.addPoint(-margin, sky, 0),
        )
        # Straight segments, not one degree-1 B-spline: each station is then a mesh node
        # and the meshed region is the polygon exactly (a spline's mesh cuts its corners).
        segments = [occ.addLine(start, end) for start, end in zip(tags[:-1], tags[1:], strict=True)]
        loop = occ.addCurveLoop([
            *segments, occ.addLine(tags[-1], corner_right),
            occ.addLine(corner_right, corner_left), occ.addLine(corner_left, tags[0]),
        ])  # fmt: skip
        air = [(2, occ.addPlaneSurface([loop]))]
        region = [(2, occ.addRectangle(0.0, 0.0, 0.0, box[0], box[1]))]
        below = [(2, occ.addRectangle(low[0], 0.0, 0.0, high[0] - low[0], face))]
        above = [(2, occ.addRectangle(low[0], face, 0.0, high[0] - low[0], sky - face))]
    else:
        grid = np.pad(stations, ((1, 1), (1, 1), (0, 0)), mode="edge")
        grid[0, :, 1] -= margin
        grid[-1, :, 1] += margin
        grid[:, 0, 0] -= margin
        grid[:, -1, 0] += margin
        air = [(3, _air_3d(occ, grid, sky))]
        region = [(3, occ.addBox(0.0, 0.0, 0.0, *box))]
        below, above = _punch_columns(occ, punch, unit, low, high, face, sky)
    # region = box \ ((air \ column below the face) ∪ column above the face): one cut by
    # a tool that already holds the punch's footprint. (Cutting the air first and fusing
    # the column back in lost most of the face in 3D: OCC's fuse left the column's inside
    # faces in place.)
    air, _ = occ.cut(air, below)
    region, _ = occ.cut(region, air + above)
    occ.synchronize()
    parts = _classify(gmsh, scene, region, box, low, high, face)
    gmsh.model.addPhysicalGroup(dim, [tag for _, tag in region], name=BED)
    for name, tags in parts.items():
        gmsh.model.addPhysicalGroup(dim - 1, tags, name=name)
    _size_field(gmsh, dim, parts.get(PUNCH, []), mesh_size / unit, edge_size / unit)
    gmsh.model.mesh.generate(dim)


def _air_3d(occ, grid: np.ndarray, sky: float) -> int:
    """The solid above a surface given on a grid (n_y, n_x, 3), up to the height ``sky``.

    Two planar triangles per grid cell, not one bilinear B-spline surface: OCC's booleans
    silently did nothing with a box punch against the C0 B-spline (an empty intersection
    with a column it plainly crossed); planar faces are what it handles best, and each
    station becomes a mesh node (the surface is then meshed exactly, as in 2D).
    """
    n_y, n_x = grid.shape[:2]
    points = [[occ.addPoint(*grid[j, i]) for i in range(n_x)] for j in range(n_y)]
    lines: dict[tuple[int, int], int] = {}

    def line(start: int, end: int) -> int:
        if (end, start) in lines:
            return -lines[(end, start)]
        if (start, end) not in lines:
            lines[(start, end)] = occ.addLine(start, end)
        return lines[(start, end)]

    def face(corners: list[int]) -> int:
        loop = [line(a, b) for a, b in zip(corners, corners[1:] + corners[:1], strict=True)]
        return occ.addPlaneSurface([occ.addCurveLoop(loop)])

    faces = []
    for j in range(n_y - 1):
        for i in range(n_x - 1):
            a, b = points[j][i], points[j][i + 1]
            c, d = points[j + 1][i + 1], points[j + 1][i]
            faces += [face([a, b, c]), face([a, c, d])]
    corners = [(0, 0), (0, n_x - 1), (n_y - 1, n_x - 1), (n_y - 1, 0)]
    high = {key: occ.addPoint(grid[key][0], grid[key][1], sky) for key in corners}
    rims = [
        [points[0][i] for i in range(n_x)],
        [points[j][n_x - 1] for j in range(n_y)],
        [points[n_y - 1][i] for i in reversed(range(n_x))],
        [points[j][0] for j in reversed(range(n_y))],
    ]
    for side, rim in enumerate(rims):
        start, end = corners[side], corners[(side + 1) % 4]
        faces.append(face([*rim, high[end], high[start]]))
    faces.append(face([high[key] for key in reversed(corners)]))
    return occ.addVolume([occ.addSurfaceLoop(faces, sewing=True)])


def _punch_columns(occ, punch, unit, low, high, face, sky):
    """The punch's column below its face and above it (3D), in model units."""
    if punch.shape == PUNCH_CYLINDER:
        x, y = punch.centre[:-1] / unit
        radius = punch.half[0] / unit
        below = occ.addCylinder(x, y, 0.0, 0.0, 0.0, face, radius)
        above = occ.addCylinder(x, y, face, 0.0, 0.0, sky - face, radius)
    else:
        width, depth = high[0] - low[0], high[1] - low[1]
        below = occ.addBox(low[0], low[1], 0.0, width, depth, face)
        above = occ.addBox(low[0], low[1], face, width, depth, sky - face)
    return [(3, below)], [(3, above)]


def _classify(gmsh, scene, region, box, low, high, face) -> dict[str, list[int]]:
    """Name every boundary entity of the region: a wall, the punch, or the free surface."""
    dim = scene.dim
    parts: dict[str, list[int]] = {}
    for _, tag in gmsh.model.getBoundary(region, combined=True, oriented=False):
        bbox = np.array(gmsh.model.getBoundingBox(dim - 1, tag))
        lower, upper = bbox[:dim], bbox[3 : 3 + dim]
        centre = np.array(gmsh.model.occ.getCenterOfMass(dim - 1, tag))[:dim]
        name = None
        for wall, normal, offset in zip(
            scene.wall_names, scene.wall_normal, scene.wall_offset, strict=True
        ):
            axis = int(np.argmax(np.abs(normal)))
            plane = offset / normal[axis] / float(scene.box.max())
            if abs(centre[axis] - plane) < _ON_PLANE and upper[axis] - lower[axis] < 2 * _IN_BOX:
                name = wall
                break
        if name is None:
            # The punch: inside the footprint's column, at or above the face (the face and
            # the sides the bed rose along); below the face it is a step of free surface.
            inside = np.all(lower[:-1] > low[:-1] - _IN_BOX) and np.all(
                upper[:-1] < high[:-1] + _IN_BOX
            )
            name = PUNCH if inside and centre[-1] > face - _ON_PLANE else FREE_SURFACE
        parts.setdefault(name, []).append(tag)
    return parts


def _size_field(gmsh, dim: int, punch_tags: list[int], mesh_size: float, edge_size: float) -> None:
    """Size edge_size at the punch part's edges, growing by _GRADING per unit length."""
    field = gmsh.model.mesh.field
    gmsh.option.setNumber("Mesh.MeshSizeMax", mesh_size)
    gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
    gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
    if not punch_tags or edge_size >= mesh_size:
        return
    edges = gmsh.model.getBoundary([(dim - 1, tag) for tag in punch_tags], combined=False,
                                   oriented=False)  # fmt: skip
    edge_tags = sorted({abs(tag) for _, tag in edges})
    distance = field.add("Distance")
    if dim == 2:
        field.setNumbers(distance, "PointsList", edge_tags)
    else:
        field.setNumbers(distance, "CurvesList", edge_tags)
        field.setNumber(distance, "Sampling", 200)
    threshold = field.add("Threshold")
    field.setNumber(threshold, "InField", distance)
    field.setNumber(threshold, "SizeMin", edge_size)
    field.setNumber(threshold, "SizeMax", mesh_size)
    field.setNumber(threshold, "DistMin", 0.0)
    field.setNumber(threshold, "DistMax", (mesh_size - edge_size) / _GRADING)
    field.setAsBackgroundMesh(threshold)
