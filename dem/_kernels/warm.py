"""Compile every numba kernel of the package once, on tiny scenes (``./tasks.sh setup``).

numba compiles a kernel at its first call for each set of argument types and, with
``cache=True`` (dem/_config.py), writes the machine code to ``NUMBA_CACHE_DIR``; later
processes load it instead of compiling. :func:`warm_up` makes those first calls, in 2D
and 3D, with a velocity- and a force-driven punch, serial and parallel (slab) sweeps —
the sweep options too —, the large solves' compact sweeps, the active-set finisher and
the FCLIB solver, so that the first real run loads every kernel from the cache.

This is the one module under ``dem/_kernels`` that drives the Python layer (it needs
scenes to call the kernels as a run calls them); nothing imports it but the set-up.

    python -m dem._kernels.warm        # prints the seconds it took
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["warm_up"]


def _tiny_scene(dim: int, drive: int):
    """Eight steel spheres in a box under gravity, a punch resting on them (drive ``drive``)."""
    from dem.bodies import Bodies, Material, MaterialTable
    from dem.obstacles import PUNCH_BOX, Punch, PunchDrive, box_walls
    from dem.scene import Scene

    steel = Material("steel", 7800.0, 210e9, 0.3, 45.0, 460.0, 0.6)
    materials = MaterialTable((steel,), np.array([[0.3]]), np.array([[0.0]]))
    radius = np.full(8, 1e-3)
    position = np.zeros((8, dim))
    for k in range(8):
        position[k, 0] = 2e-3 + 2.05e-3 * (k % 4)
        if dim == 3:
            position[k, 1] = 2e-3
        position[k, -1] = 1e-3 + 2.05e-3 * (k // 4)
    bodies = Bodies.from_spheres(position, radius, np.zeros(8, dtype=np.int64), materials, 293.15)
    box = np.full(dim, 0.012)
    gravity = np.zeros(dim)
    gravity[-1] = -9.81
    half = np.full(dim, 3e-3)
    centre = np.full(dim, 6e-3)
    centre[-1] = 4.1e-3 + 2e-3 + half[-1]
    punch = Punch(
        PUNCH_BOX, centre, half, np.zeros(dim), 0, 1273.15, 1e-3,
        PunchDrive(drive, 0.01, 1e-4, 1e-3), 6.1e-3,
    )  # fmt: skip
    return Scene(
        dim=dim, box=box, gravity=gravity, bodies=bodies, materials=materials,
        walls=box_walls(box, 0, 293.15), punch=punch, air_temperature=293.15,
    )  # fmt: skip


def warm_up() -> float:
    """Call every kernel once (compiling it, or loading it from numba's cache); returns the
    seconds it took."""
    from dem import active_set, nsgs, parallel_sweep, spatial_order
    from dem.detection import Detector
    from dem.nscd import NscdParameters, nscd_step
    from dem.obstacles import DRIVE_FORCE, DRIVE_VELOCITY

    started = time.perf_counter()
    # The tiny scenes are far under the slab sweep's contacts a slab: let it cut them into
    # slabs here, so that its kernels (partition, gathers, the parallel sweep) compile too.
    min_slab_contacts = parallel_sweep.MIN_SLAB_CONTACTS
    spatial_rows = spatial_order.SPATIAL_ORDER_ROWS
    parallel_sweep.MIN_SLAB_CONTACTS = 1
    try:
        for dim in (2, 3):
            for drive in (DRIVE_VELOCITY, DRIVE_FORCE):
                for parallel in (False, True):
                    scene = _tiny_scene(dim, drive)
                    detector = Detector(dim, scene.box, 1e-4, 5e-4)
                    params = NscdParameters(dt=1e-3, alert_distance=1e-4, parallel=parallel)
                    for _ in range(3):
                        nscd_step(scene, detector, params)
                    detector.rebuild(scene.bodies, scene.walls, scene.punch)
            # The sweep kernels are compiled per argument type: the default (table order,
            # ω = 1: None, None) above, and here an explicit order with a relaxation (the
            # options of NscdParameters), serial and parallel, so that a run choosing them
            # does not compile either.
            for parallel in (False, True):
                scene = _tiny_scene(dim, DRIVE_VELOCITY)
                detector = Detector(dim, scene.box, 1e-4, 5e-4)
                options = NscdParameters(
                    dt=1e-3, alert_distance=1e-4, sweep_order="upward", symmetric=True,
                    relaxation=1.2, parallel=parallel,
                )  # fmt: skip
                for _ in range(3):
                    nscd_step(scene, detector, options)
        # Large solves (SPATIAL_ORDER_ROWS and up) sweep the Morton order over the compact
        # copies (dem/_kernels/compact_sweep.py): the threshold lifted so the tiny scenes
        # take that path, with ω = 1 (None) and a relaxation, plain and symmetric.
        spatial_order.SPATIAL_ORDER_ROWS = 0
        for dim in (2, 3):
            for relaxation, symmetric in ((1.0, False), (1.2, True)):
                scene = _tiny_scene(dim, DRIVE_VELOCITY)
                detector = Detector(dim, scene.box, 1e-4, 5e-4)
                options = NscdParameters(
                    dt=1e-3, alert_distance=1e-4, symmetric=symmetric, relaxation=relaxation
                )
                for _ in range(3):
                    nscd_step(scene, detector, options)
    finally:
        parallel_sweep.MIN_SLAB_CONTACTS = min_slab_contacts
        spatial_order.SPATIAL_ORDER_ROWS = spatial_rows
    nsgs.warm_up()
    active_set.warm_up()  # the finisher's CG kernels (mechanics.finisher)
    return time.perf_counter() - started


if __name__ == "__main__":
    print(f"numba kernels ready in {warm_up():.1f} s")
