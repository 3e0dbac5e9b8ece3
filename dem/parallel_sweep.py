"""The parallel sweep of the NSCD step (``NscdParameters.parallel``): how the solved
contacts are split into groups that share no movable body, and the sweep over them.

:func:`sweep` is what :func:`dem.nscd._sweeps` calls when ``parallel`` is set; its kernels
are in :mod:`dem._kernels.slab_sweep`. The contacts are split into slabs of the bed
along its widest horizontal axis (:func:`dem._kernels.slab_sweep.partition_slabs`):
each sweep visits every slab's interior contacts in parallel, then the contacts across
two neighbouring slabs, then a serial group (the force-driven punch's contacts).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from dem._kernels import gauss_seidel, slab_sweep
from dem.scene import Scene

__all__ = [
    "MAX_SLABS",
    "MIN_SLAB_CONTACTS",
    "Partition",
    "partition",
    "slab_axis",
    "sweep",
]

#: Slabs the bed is cut into at most: fixed (not the thread count, so the result does not
#: depend on the threads), even (two threads take half each), and few (each slab a large
#: chunk of work; more slabs, more interface contacts swept apart from their slab). On
#: the 10⁵ dense packing 4 beat 2 and 8 on one and on two threads (50 sweeps, medians of
#: 7, 17 December 2026: 273, 320, 281 ms on one thread, 148, 208, 165 ms on two).
MAX_SLABS = 4
#: Contacts a slab holds at least (fewer slabs otherwise; with one slab the sweep is the
#: serial kernel's, in the order asked, bitwise). Below ~50 000 contacts two threads did
#: not pay here: on the dense 10⁴ packing (29 829 contacts, 50 sweeps, two runs, medians
#: of 5, 17 December 2026) the slab sweep took 15.9 and 20.4 ms on two threads against
#: 16.4 and 17.1 ms for the serial one (the partition and gathers ~1.5 ms of it, the
#: machine's own two-thread gain on this memory-bound loop 1.05–1.39×); on the 10⁵ one
#: (298 023) 202 and 206 ms against 284 and 265 ms.
MIN_SLAB_CONTACTS = 25_000


def slab_axis(box: np.ndarray, gravity: np.ndarray) -> int:
    """The widest axis of ``box`` [m] across ``gravity`` [m/s²] (any axis without gravity)."""
    box = np.asarray(box, dtype=np.float64)
    gravity = np.asarray(gravity, dtype=np.float64)
    width = box.copy()
    if np.any(gravity != 0.0):
        width[int(np.argmax(np.abs(gravity)))] = -np.inf
    return int(np.argmax(width))


class Partition(NamedTuple):
    """The contacts of a solve split into slab tasks (:func:`partition`; the arrays of
    :func:`dem._kernels.slab_sweep.partition_slabs`)."""

    slabs: int  #: S, the number of slabs
    axis: int  #: the axis the slabs are cut along
    grouped: np.ndarray  #: (n,) the contacts task by task
    task_start: np.ndarray  #: (2S + 1,) where each task starts in ``grouped``
    phase_start: np.ndarray  #: (PHASES + 1,) the first task of each phase
    slab: np.ndarray  #: (N,) each particle's slab
    renumber: np.ndarray  #: (N,) each particle's index in slab order


def partition(
    scene: Scene,
    kind: np.ndarray,
    candidate: np.ndarray,
    antagonist: np.ndarray,
    order: np.ndarray,
    punch_is_body: bool,
) -> Partition:
    """The slab partition of the contacts (kind, candidate, antagonist) visited in ``order``
    (a permutation of their rows) at the particles' current positions [m], along
    :func:`slab_axis`, with at most :data:`MAX_SLABS` slabs of :data:`MIN_SLAB_CONTACTS`
    contacts each; ``punch_is_body``: the punch is moved by its contacts (force-driven)."""
    position = scene.bodies.position
    axis = slab_axis(scene.box, scene.gravity)
    grouped = np.empty_like(order)
    task_start = np.zeros(2 * MAX_SLABS + 1, dtype=np.int64)
    phase_start = np.zeros(slab_sweep.PHASES + 1, dtype=np.int64)
    slab = np.empty(position.shape[0], dtype=np.int64)
    renumber = np.empty(position.shape[0], dtype=np.int64)
    tasks = slab_sweep.partition_slabs(
        kind, candidate, antagonist, order, position, axis, punch_is_body, MAX_SLABS,
        MIN_SLAB_CONTACTS, grouped, task_start, phase_start, slab, renumber,
    )  # fmt: skip
    return Partition(
        tasks // 2, axis, grouped, task_start[: tasks + 1], phase_start, slab, renumber
    )


def sweep(
    scene: Scene,
    arguments: tuple,
    common: tuple,
    order: np.ndarray | None,
    punch_is_body: bool,
    symmetric: bool,
    relaxation: float | None,
    tolerance: float,
    budget: int,
) -> tuple[int, float]:
    """Gauss–Seidel over the solved contacts in parallel groups; returns (sweeps, relative
    change of the last one), as :func:`dem._kernels.gauss_seidel.sweep_until_change`.

    ``arguments`` is (kind, candidate, antagonist, frame) of the solved rows, ``common``
    the serial kernel's arguments up to ``status`` (see :func:`dem.nscd._sweeps`), whose
    ``impulse`` and ``status`` receive the result; ``order`` the sweep order asked (None:
    the rows' own), kept within each group; ``punch_is_body`` whether the punch is moved
    by its contacts (a force-driven punch).
    """
    kind, candidate, antagonist = arguments[0], arguments[1], arguments[2]
    asked = order
    if order is None:
        order = np.arange(kind.shape[0], dtype=np.int64)
    part = partition(scene, kind, candidate, antagonist, order, punch_is_body)
    grouped, renumber = part.grouped, part.renumber
    if part.slabs == 1 and part.task_start[2] == part.task_start[1]:  # one slab, no serial group
        return gauss_seidel.sweep_until_change(
            *common, asked, symmetric, relaxation, tolerance, budget
        )  # fmt: skip
    # The rows in task order, so that every task is a contiguous loop (the serial kernel's
    # fast path), and the particles in slab order; what the sweep changes is put back in
    # the callers' order after.
    (_, _, _, frame, w_n, w_t, shift, friction, radius, inv_mass, inv_inertia,
     punch_inv_mass, velocity, spin, punch_velocity, impulse, status) = common  # fmt: skip
    (g_kind, g_candidate, g_antagonist, g_frame, g_w_n, g_w_t, g_shift, g_friction, g_radius,
     g_inv_mass, g_inv_inertia, g_velocity, g_spin, g_impulse, g_status) = slab_sweep.gather_slabs(
        grouped, renumber, kind, candidate, antagonist, frame, w_n, w_t, shift, friction,
        radius, inv_mass, inv_inertia, velocity, spin, impulse, status,
    )  # fmt: skip
    result = slab_sweep.sweep_slabs_until_change(
        g_kind, g_candidate, g_antagonist, g_frame, g_w_n, g_w_t, g_shift, g_friction,
        g_radius, g_inv_mass, g_inv_inertia, punch_inv_mass, g_velocity, g_spin,
        punch_velocity, g_impulse, g_status, part.task_start, part.phase_start, symmetric,
        relaxation, tolerance, budget,
    )  # fmt: skip
    slab_sweep.scatter_slabs(
        grouped, renumber, g_velocity, g_spin, g_impulse, g_status, velocity, spin, impulse,
        status,
    )  # fmt: skip
    return result
