"""From a validated case to a scene: materials, particles, walls and the punch.

``build_scene(case)`` is the one place where a case's numbers become a :class:`Scene`.
Particles come from a seeded loose packing (``particles.initial = "loose"``), a packed
state file (``"packed"``), a Bravais lattice (``"lattice"``, :func:`dem.packing.lattice_geometry`:
each particle's heat capacity set to ``lattice.capacity`` times its lattice cell, so C is
held fixed under refinement; the triangular lattice's mirror sites, centred on the bottom
wall and on y = rows·d, half) or the positions and radii listed in the case (``"list"``);
either way the starting state is checked: every value finite, every particle inside the
box, no overlap beyond ``particles.overlap_tolerance``, the punch inside the box and clear
of the particles. A lattice or listed start, which no deposition precedes, gets its
candidate table now, so that a heat-only run conducts from its first step.

``particles.rotation = false`` locks the rotations (inertia × :data:`LOCKED_INERTIA`).

Walls: every wall at ``box.temperature``, those named in ``box.hot_walls`` at
``box.hot_temperature``. Gravity: ``mechanics.gravity`` along −e_vertical, tilted by
``mechanics.incline_degrees`` towards +x (the floor is then an incline).

Punch placement: centred on the box's horizontal centre (plus ``punch.offset`` along x),
its face ``punch.clearance`` above the bed's surface under it (:func:`surface_under`). Its mass is its
material's density times its volume; in 2D the rectangle is given the monolayer's
thickness 2·R_max, the same convention that makes 2D particles spheres.
"""

from __future__ import annotations

import numpy as np

from cases.loader import Case
from dem.bodies import Bodies, Material, MaterialTable
from dem.errors import InputError
from dem.obstacles import (
    DRIVE_FORCE,
    DRIVE_VELOCITY,
    PUNCH_BOX,
    PUNCH_CYLINDER,
    Punch,
    PunchDrive,
    box_walls,
)
from dem.packing import lattice_geometry, loose_packing
from dem.scene import Scene

#: Factor on the inertia of particles whose rotation is locked (``particles.rotation = false``).
LOCKED_INERTIA = 1.0e30

__all__ = [
    "build_materials",
    "build_punch",
    "build_scene",
    "check_start",
    "find_overlaps",
    "place_punch",
    "surface_under",
]


def build_materials(case: Case) -> MaterialTable:
    """The material table, ids in the order of the case file; friction and restitution per pair."""
    names = list(case.materials)
    materials = tuple(Material(name=name, **vars(spec)) for name, spec in case.materials.items())
    n = len(names)
    friction = np.full((n, n), case.contact_laws.friction)
    restitution = np.full((n, n), case.contact_laws.restitution)
    for pair in case.contact_laws.pair:
        a, b = (names.index(m) for m in pair.materials)
        friction[a, b] = friction[b, a] = pair.friction
        restitution[a, b] = restitution[b, a] = pair.restitution
    return MaterialTable(materials=materials, friction=friction, restitution=restitution)


def build_scene(case: Case) -> Scene:
    """The scene a case describes, at time 0 (or at the time of its packed state).

    Raises
    ------
    InputError
        when the particles do not fit, the starting state is invalid or the punch does not
        fit in the box.
    """
    materials = build_materials(case)
    dim = case.dim
    box = np.array(case.box.size, dtype=np.float64)
    gravity = np.zeros(dim)
    incline = np.radians(case.mechanics.incline_degrees)
    gravity[0] = case.mechanics.gravity * np.sin(incline)
    gravity[-1] = -case.mechanics.gravity * np.cos(incline)
    walls = box_walls(box, materials.id_of(case.box.material), case.box.temperature)
    for name in case.box.hot_walls:
        walls.temperature[walls.names.index(name)] = case.box.hot_temperature
    particles = case.particles

    if particles.initial == "packed":
        from dem.io.state import read_state  # the state module needs h5py: import on demand

        # ordered: the run starts from this candidate table (warm start, bitwise resume),
        # so an unsorted one is refused here, naming the file, not mid-run by the detector.
        packed = read_state(case.path_of(particles.packed_state), ordered=True)
        if packed.bodies.count != particles.count or packed.dim != dim:
            raise InputError(
                "particles.packed_state",
                particles.packed_state,
                f"holds {packed.bodies.count} particles in {packed.dim}D; the case asks for"
                f" {particles.count} in {dim}D (use --repack to deposit a new bed)",
            )
        radius = packed.bodies.radius
        span = particles.radius_max - particles.radius_min
        if (
            radius.min() < particles.radius_min - 1e-9 * span
            or radius.max() > particles.radius_max + 1e-9 * span
        ):
            raise InputError(
                "particles.packed_state",
                particles.packed_state,
                f"radii span [{radius.min():.4g}, {radius.max():.4g}] m, outside the case's "
                f"[{particles.radius_min}, {particles.radius_max}] m",
            )
        # The state gives the geometry and motion; the case gives materials and temperatures.
        material = np.full(particles.count, materials.id_of(particles.material), dtype=np.int64)
        bodies = Bodies.from_spheres(
            packed.bodies.position, radius, material, materials, particles.temperature
        )
        bodies.velocity[:] = packed.bodies.velocity
        bodies.spin[:] = packed.bodies.spin
        time, step, candidates = packed.time, packed.step, packed.candidates
    elif particles.initial in ("lattice", "list"):
        if particles.initial == "lattice":
            lattice = case.lattice
            geometry = lattice_geometry(lattice.kind, lattice.columns, lattice.rows, box)
            position = geometry.positions()
            radius = np.full(geometry.count, geometry.radius)
        else:
            position = np.array(particles.positions, dtype=np.float64).reshape(-1, dim)
            radius = np.broadcast_to(
                np.array(particles.radii, dtype=np.float64), (particles.count,)
            ).copy()
        temperature = (
            np.array(particles.temperatures) if particles.temperatures else particles.temperature
        )
        material = np.full(particles.count, materials.id_of(particles.material), dtype=np.int64)
        bodies = Bodies.from_spheres(position, radius, material, materials, temperature)
        if particles.initial == "lattice":
            bodies.heat_capacity[:] = (
                case.lattice.capacity * geometry.cell * geometry.capacity_weights()
            )
        time, step, candidates = 0.0, 0, None
    else:
        position, radius = loose_packing(
            particles.count,
            particles.radius_min,
            particles.radius_max,
            box,
            case.case.seed,
            particles.lattice_margin,
        )
        material = np.full(particles.count, materials.id_of(particles.material), dtype=np.int64)
        bodies = Bodies.from_spheres(position, radius, material, materials, particles.temperature)
        time, step, candidates = 0.0, 0, None

    if not particles.rotation:
        # Locked: the contact impulses' torque changes the spin by 1e-30 of a sphere's.
        bodies.inertia *= LOCKED_INERTIA
    scene = Scene(
        dim=dim,
        box=box,
        gravity=gravity,
        bodies=bodies,
        materials=materials,
        walls=walls,
        punch=None,
        air_temperature=case.air.temperature,
        candidates=candidates,
        time=time,
        step=step,
    )
    tolerance = particles.overlap_tolerance * particles.radius_min
    # A triangular lattice's mirror sites have their centres on the bottom (and top) wall.
    mirror = particles.initial == "lattice" and case.lattice.kind == "triangular"
    check_start(scene, tolerance, protrusion=particles.radius_max + tolerance if mirror else None)
    if particles.initial in ("lattice", "list"):
        from dem.detection import Detector

        scene.candidates = Detector(
            dim, box, case.detection.alert_distance, case.detection.skin
        ).update(scene.bodies, scene.walls, None)
    if case.punch is not None:
        scene.punch = build_punch(case, scene, materials)
    return scene


def build_punch(case: Case, scene: Scene, materials: MaterialTable) -> Punch:
    """The punch of the case, placed ``clearance`` above the bed (see the module docstring)."""
    spec = case.punch
    dim = scene.dim
    half = np.empty(dim)
    half[0] = 0.5 * spec.width
    if dim == 3:
        half[1] = 0.5 * (spec.depth if spec.shape == "box" and spec.depth > 0 else spec.width)
    half[-1] = 0.5 * spec.height
    shape = PUNCH_CYLINDER if spec.shape == "cylinder" else PUNCH_BOX

    centre = 0.5 * scene.box.copy()
    centre[0] += spec.offset
    bed_top = surface_under(scene, shape, centre, half)
    centre[-1] = bed_top + spec.clearance + half[-1]

    low, high = centre - half, centre + half
    outside = np.flatnonzero((low < 0.0) | (high > scene.box))
    if outside.size:
        axis = int(outside[0])
        raise InputError(
            "punch",
            f"[{low[axis]:.4g}, {high[axis]:.4g}] m along axis {axis}",
            f"the punch ({spec.width} m wide, {spec.height} m high, {spec.clearance} m above the bed top at "
            f"{bed_top:.4g} m) does not fit in box.size = {scene.box.tolist()}",
        )

    if shape == PUNCH_CYLINDER:
        volume = np.pi * half[0] ** 2 * spec.height
    else:
        volume = float(np.prod(2.0 * half)) * (2.0 * case.particles.radius_max if dim == 2 else 1.0)
    material = materials.id_of(spec.material)
    return Punch(
        shape=shape,
        centre=centre,
        half=half,
        velocity=np.zeros(dim),
        material=material,
        temperature=spec.temperature,
        mass=float(volume * materials.materials[material].density),
        drive=PunchDrive(
            mode=DRIVE_FORCE if spec.drive == "force" else DRIVE_VELOCITY,
            speed=spec.speed,
            depth=spec.indentation,
            force=spec.force,
        ),
        surface_reference=bed_top,
    )


def place_punch(scene: Scene, clearance: float) -> None:
    """Put the scene's punch ``clearance`` [m] above the bed's surface under it
    (:func:`surface_under`), at rest, and take that surface as the reference of the
    drive's depth (``punch.surface_reference`` [m])."""
    punch = scene.punch
    bed_top = surface_under(scene, punch.shape, punch.centre, punch.half)
    punch.centre[-1] = bed_top + clearance + punch.half[-1]
    punch.velocity[:] = 0.0
    punch.surface_reference = bed_top


def surface_under(scene: Scene, shape: int, centre: np.ndarray, half: np.ndarray) -> float:
    """Height of the bed's surface under a punch footprint [m]: the highest particle top
    among the particles whose horizontal extent overlaps the footprint (the whole bed's
    top if none does). The punch is placed, and its depth measured, from this surface.
    """
    bodies = scene.bodies
    if bodies.count == 0:
        return 0.0
    horizontal = bodies.position[:, :-1] - centre[:-1]
    if shape == PUNCH_CYLINDER:
        under = np.linalg.norm(horizontal, axis=1) < half[0] + bodies.radius
    else:
        under = np.all(np.abs(horizontal) < half[:-1] + bodies.radius[:, None], axis=1)
    if not under.any():
        return scene.bed_top()
    return float(np.max(bodies.position[under, -1] + bodies.radius[under]))


def check_start(scene: Scene, overlap_tolerance: float, protrusion: float | None = None) -> None:
    """Reject a starting state with non-finite values, particles outside the box or overlaps.

    Parameters
    ----------
    scene : the scene to check
    overlap_tolerance : largest accepted overlap between particles [m]
    protrusion : largest accepted protrusion through a wall [m] (default
        ``overlap_tolerance``; a lattice's mirror sites sit on their wall, one radius out)
    """
    if protrusion is None:
        protrusion = overlap_tolerance
    bodies = scene.bodies
    for name in ("position", "velocity", "spin", "radius", "temperature"):
        values = getattr(bodies, name)
        bad = np.flatnonzero(~np.isfinite(values).reshape(bodies.count, -1).all(axis=1))
        if bad.size:
            raise InputError(
                f"particles.{name}[{bad[0]}]", values[bad[0]], "must be finite (no NaN or inf)"
            )
    bad = np.flatnonzero(bodies.radius <= 0)
    if bad.size:
        raise InputError(f"particles.radius[{bad[0]}]", bodies.radius[bad[0]], "must be > 0")

    low = bodies.position - bodies.radius[:, None]
    high = bodies.position + bodies.radius[:, None]
    outside = np.flatnonzero(((low < -protrusion) | (high > scene.box + protrusion)).any(axis=1))
    if outside.size:
        k = int(outside[0])
        raise InputError(
            f"particles.position[{k}]",
            bodies.position[k].tolist(),
            f"particle of radius {bodies.radius[k]:.4g} m is outside box.size = {scene.box.tolist()}",
        )

    overlaps = find_overlaps(bodies.position, bodies.radius, overlap_tolerance)
    if overlaps.size:
        i, j = overlaps[0]
        gap = (
            np.linalg.norm(bodies.position[i] - bodies.position[j])
            - bodies.radius[i]
            - bodies.radius[j]
        )
        raise InputError(
            f"particles.position[{i}]",
            bodies.position[i].tolist(),
            f"overlaps particle {j} by {-gap:.3g} m, more than the tolerance {overlap_tolerance:.3g} m"
            f" ({len(overlaps)} overlapping pairs in all)",
        )


def find_overlaps(position: np.ndarray, radius: np.ndarray, tolerance: float) -> np.ndarray:
    """Pairs (i < j) overlapping by more than ``tolerance`` [m], sorted; (k, 2) int64.

    A one-off check of a starting state, so a k-d tree (scipy) serves: O(N log N), and
    independent of the detection kernels it helps to validate.
    """
    from scipy.spatial import cKDTree

    if radius.size < 2:
        return np.zeros((0, 2), dtype=np.int64)
    pairs = cKDTree(position).query_pairs(2.0 * float(radius.max()), output_type="ndarray")
    if pairs.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    distance = np.linalg.norm(position[pairs[:, 0]] - position[pairs[:, 1]], axis=1)
    overlapping = pairs[distance - radius[pairs[:, 0]] - radius[pairs[:, 1]] < -tolerance]
    overlapping = np.sort(overlapping, axis=1)
    return overlapping[np.lexsort((overlapping[:, 1], overlapping[:, 0]))].astype(np.int64)
