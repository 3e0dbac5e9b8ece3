"""The Gauss–Seidel sweep of the NSCD step by slabs of the bed, on several threads.

The bed is cut into S slabs along a horizontal axis (:func:`partition_slabs`; S fixed by
the geometry and the contact count, never by the thread count), and
:func:`sweep_slabs_until_change` sweeps them between :func:`gather_slabs` and
:func:`scatter_slabs` (driven by :func:`dem.parallel_sweep.sweep`). A contact whose
particles lie in one slab is interior to it; one across two neighbouring slabs is an
interface contact; a contact with the force-driven punch (a movable body touching many
particles) or across more slabs goes to a serial group. Walls and a velocity-driven
punch are not moved by their contacts and constrain nothing. A sweep is four phases —
every slab's interior, the interfaces (k, k + 1) of even k, those of odd k (one phase
when no particle is in two interfaces), the serial group — and the tasks of a phase
write disjoint bodies, so each phase runs its tasks in parallel (``prange``) with the
result of visiting them one after the other. The sweep is thus Gauss–Seidel in task
order (each task in the rows' own order), bitwise the same on any number of threads; the
sums of the stopping test are added per task in task order. The contacts are gathered in
task order and the particles renumbered slab by slab once per solve (O(n)), so that each
task is a contiguous loop — the serial kernel's fast path — over bodies of its own slab:
no two threads write one cache line but at the slabs' ends, and a slab's bodies are near
each other in memory.

The passes themselves are :mod:`dem._kernels.gauss_seidel`'s (the same arithmetic a
contact, so a slab sweep is bitwise the serial kernel's over the contacts in task order).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from dem._config import JIT, JIT_PARALLEL
from dem._kernels.codes import SPHERE_PUNCH, SPHERE_SPHERE
from dem._kernels.gauss_seidel import _sweep

__all__ = [
    "PHASES",
    "gather_slabs",
    "partition_slabs",
    "scatter_slabs",
    "sweep_slabs_until_change",
]

#: Phases of a slab sweep (:func:`partition_slabs`): interiors, even interfaces, odd
#: interfaces, the serial group.
PHASES = 4


@njit(**JIT)
def partition_slabs(
    kind: np.ndarray,
    candidate: np.ndarray,
    antagonist: np.ndarray,
    order: np.ndarray,
    position: np.ndarray,
    axis: int,
    punch_is_body: bool,
    max_slabs: int,
    min_contacts: int,
    grouped: np.ndarray,
    task_start: np.ndarray,
    phase_start: np.ndarray,
    slab: np.ndarray,
    renumber: np.ndarray,
) -> int:
    """Split the contacts into slab tasks along ``axis`` (module docstring).

    The slabs are cut where the count of the contacts (by their candidate's coordinate on
    ``axis``) reaches k/S of the whole, so that they hold about as many contacts each; S
    is the largest even number ≤ ``max_slabs`` for which the particles' extent on
    ``axis`` is at least S times the longest contact along it and every slab holds
    ``min_contacts`` contacts on average (1 when fewer than two fit). A particle is in
    the slab of its centre (``position`` (N, d) [m]); a contact whose particles are in
    one slab k is interior to k, one across slabs k and k + 1 an interface of (k, k + 1);
    a contact with the force-driven punch (``punch_is_body``) or across more than two
    slabs goes to the serial group. Walls and a velocity-driven punch are not moved by
    their contacts and do not count.

    ``grouped`` (n,) receives the contacts task by task, each task in ``order``'s order;
    ``task_start`` (≥ 2·max_slabs + 1,) the start of each task in ``grouped``;
    ``phase_start`` (≥ PHASES + 1,) the first task of each phase: the interiors S tasks;
    the interfaces of even k; those of odd k (none when no particle is in two interfaces:
    then all are in the previous phase); the serial group, one task. The tasks of one
    phase share no particle. ``slab`` (N,) receives each particle's slab, ``renumber``
    (N,) its index when the particles are sorted by slab, within a slab in the order the
    tasks (in ``grouped``) first touch them, then the untouched ones by index. Returns the
    number of tasks, 2S. Depends on the inputs
    only, not on the threads: deterministic.
    """
    n = order.shape[0]
    n_particles = position.shape[0]
    lo = math.inf
    hi = -math.inf
    for body in range(n_particles):
        lo = min(lo, position[body, axis])
        hi = max(hi, position[body, axis])
    reach = 0.0
    for alpha in range(kind.shape[0]):
        if kind[alpha] == SPHERE_SPHERE:
            reach = max(
                reach, abs(position[candidate[alpha], axis] - position[antagonist[alpha], axis])
            )
    extent = hi - lo if n_particles else 0.0
    slabs = max_slabs
    if reach > 0.0:
        slabs = min(slabs, int(extent / reach))
    slabs = min(slabs, n // max(min_contacts, 1))
    slabs -= slabs % 2
    if slabs < 2 or not extent > 0.0:
        slabs = 1
    # Cuts at equal counts of the contacts, from a histogram of their candidates.
    bins = 64 * slabs
    scale = bins / extent if extent > 0.0 else 0.0
    body_bin = np.empty(n_particles, dtype=np.int64)
    for body in range(n_particles):
        body_bin[body] = min(int((position[body, axis] - lo) * scale), bins - 1)
    histogram = np.zeros(bins, dtype=np.int64)
    for p in range(n):
        histogram[body_bin[candidate[order[p]]]] += 1
    slab_of_bin = np.empty(bins, dtype=np.int64)
    running = 0
    for b in range(bins):
        slab_of_bin[b] = min((running * slabs) // max(n, 1), slabs - 1)
        running += histogram[b]
    body_counts = np.zeros(slabs + 1, dtype=np.int64)
    for body in range(n_particles):
        slab[body] = slab_of_bin[body_bin[body]]
        body_counts[slab[body] + 1] += 1
    # Task ids: interiors 0…S−1, interfaces S…2S−2 (of (k, k+1) at S + k), serial 2S−1.
    serial = 2 * slabs - 1
    task = np.empty(n, dtype=np.int64)
    owner = np.full(n_particles, -1, dtype=np.int64)
    split = False  # a particle in two interfaces: the interfaces run in two phases
    for p in range(n):
        alpha = order[p]
        k = kind[alpha]
        i = candidate[alpha]
        if k == SPHERE_PUNCH and punch_is_body:
            task[p] = serial
        elif k != SPHERE_SPHERE:
            task[p] = slab[i]
        else:
            j = antagonist[alpha]
            if slab[i] == slab[j]:
                task[p] = slab[i]
            elif abs(slab[i] - slab[j]) == 1:
                t = slabs + min(slab[i], slab[j])
                task[p] = t
                split |= (owner[i] != -1 and owner[i] != t) or (owner[j] != -1 and owner[j] != t)
                owner[i] = t
                owner[j] = t
            else:
                task[p] = serial
    # The tasks in sweep order (a rank per task id), then a stable counting sort.
    rank = np.arange(serial + 1)
    if split:  # the interfaces of even k first (k = 0, 2, …), then the odd ones
        for k in range(slabs - 1):
            rank[slabs + k] = slabs + (k // 2 if k % 2 == 0 else slabs // 2 + k // 2)
    counts = np.zeros(serial + 2, dtype=np.int64)
    for p in range(n):
        counts[rank[task[p]] + 1] += 1
    task_start[0] = 0
    for t in range(serial + 1):
        task_start[t + 1] = task_start[t] + counts[t + 1]
    cursor = task_start[: serial + 1].copy()
    for p in range(n):
        r = rank[task[p]]
        grouped[cursor[r]] = order[p]
        cursor[r] += 1
    phase_start[0] = 0
    phase_start[1] = slabs
    phase_start[2] = slabs + slabs // 2 if split else serial
    phase_start[3] = serial
    phase_start[4] = serial + 1
    # The particles renumbered slab by slab, so that two threads never write particles
    # whose velocities share a cache line (but at the slabs' ends); within a slab in the
    # order the sweep first touches them (the next label is then the next entry of the
    # body arrays, on a shuffled bed too), the particles no contact touches after.
    for k in range(slabs):
        body_counts[k + 1] += body_counts[k]
    renumber[:] = -1
    for p in range(n):
        alpha = grouped[p]
        for body in (candidate[alpha], antagonist[alpha] if kind[alpha] == SPHERE_SPHERE else -1):
            if body >= 0 and renumber[body] == -1:
                renumber[body] = body_counts[slab[body]]
                body_counts[slab[body]] += 1
    for body in range(n_particles):
        if renumber[body] == -1:
            renumber[body] = body_counts[slab[body]]
            body_counts[slab[body]] += 1
    return serial + 1


@njit(**JIT_PARALLEL)
def gather_slabs(
    grouped, renumber, kind, candidate, antagonist, frame, w_n, w_t, shift, friction, radius,
    inv_mass, inv_inertia, velocity, spin, impulse, status,
):  # fmt: skip
    """The contacts' arrays in ``grouped`` order and the particles' in slab order
    (``renumber``: old index → new), the particle indices of the contacts renumbered
    (a wall's or the punch's antagonist index kept); returns them as a tuple in the order
    of the arguments from ``kind``."""
    n = grouped.shape[0]
    dim = frame.shape[1]
    g_kind = np.empty(n, dtype=kind.dtype)
    g_candidate = np.empty(n, dtype=candidate.dtype)
    g_antagonist = np.empty(n, dtype=antagonist.dtype)
    g_frame = np.empty((n, dim, dim))
    g_w_n = np.empty(n)
    g_w_t = np.empty(n)
    g_shift = np.empty(n)
    g_friction = np.empty(n)
    g_impulse = np.empty((n, dim))
    g_status = np.empty(n, dtype=status.dtype)
    for p in prange(n):
        alpha = grouped[p]
        g_kind[p] = kind[alpha]
        g_candidate[p] = renumber[candidate[alpha]]
        j = antagonist[alpha]
        g_antagonist[p] = renumber[j] if kind[alpha] == SPHERE_SPHERE else j
        for a in range(dim):
            for b in range(dim):
                g_frame[p, a, b] = frame[alpha, a, b]
            g_impulse[p, a] = impulse[alpha, a]
        g_w_n[p] = w_n[alpha]
        g_w_t[p] = w_t[alpha]
        g_shift[p] = shift[alpha]
        g_friction[p] = friction[alpha]
        g_status[p] = status[alpha]
    m = renumber.shape[0]
    g_radius = np.empty(m)
    g_inv_mass = np.empty(m)
    g_inv_inertia = np.empty(m)
    g_velocity = np.empty((m, velocity.shape[1]))
    g_spin = np.empty((m, spin.shape[1]))
    for body in prange(m):
        q = renumber[body]
        g_radius[q] = radius[body]
        g_inv_mass[q] = inv_mass[body]
        g_inv_inertia[q] = inv_inertia[body]
        for a in range(velocity.shape[1]):
            g_velocity[q, a] = velocity[body, a]
        for a in range(spin.shape[1]):
            g_spin[q, a] = spin[body, a]
    return (
        g_kind, g_candidate, g_antagonist, g_frame, g_w_n, g_w_t, g_shift, g_friction,
        g_radius, g_inv_mass, g_inv_inertia, g_velocity, g_spin, g_impulse, g_status,
    )  # fmt: skip


@njit(**JIT_PARALLEL)
def scatter_slabs(grouped, renumber, g_velocity, g_spin, g_impulse, g_status, velocity, spin,
                  impulse, status):  # fmt: skip
    """Undo :func:`gather_slabs` for what a sweep changes: the velocities, spins, impulses
    and statuses back in the callers' order, in place."""
    for p in prange(grouped.shape[0]):
        alpha = grouped[p]
        for a in range(impulse.shape[1]):
            impulse[alpha, a] = g_impulse[p, a]
        status[alpha] = g_status[p]
    for body in prange(renumber.shape[0]):
        q = renumber[body]
        for a in range(velocity.shape[1]):
            velocity[body, a] = g_velocity[q, a]
        for a in range(spin.shape[1]):
            spin[body, a] = g_spin[q, a]


@njit(**JIT)
def _slab_task(
    t, backward, identity, task_start, kind, candidate, antagonist, frame, w_n, w_t, shift,
    friction, radius, inv_mass, inv_inertia, punch_inv_mass, velocity, spin, punch_velocity,
    impulse, status, relaxation,
):  # fmt: skip
    """One pass over task ``t`` (the rows task_start[t]:task_start[t+1]); returns
    (Σ change², Σ size²).

    The task's rows are passed as slices starting at 0: a pass over ``first:last`` with a
    variable ``first`` cost 18 % more a contact than one from a constant 0 (the serial
    kernel's; 10⁴ dense packing, 17 December 2026), the slices cost nothing measurable."""
    lo = task_start[t]
    hi = task_start[t + 1]
    if backward:
        return _sweep(
            identity, 0, hi - lo, True, kind[lo:hi], candidate[lo:hi], antagonist[lo:hi],
            frame[lo:hi], w_n[lo:hi], w_t[lo:hi], shift[lo:hi], friction[lo:hi], radius,
            inv_mass, inv_inertia, punch_inv_mass, velocity, spin, punch_velocity,
            impulse[lo:hi], status[lo:hi], relaxation,
        )  # fmt: skip
    return _sweep(
        None, 0, hi - lo, False, kind[lo:hi], candidate[lo:hi], antagonist[lo:hi],
        frame[lo:hi], w_n[lo:hi], w_t[lo:hi], shift[lo:hi], friction[lo:hi], radius,
        inv_mass, inv_inertia, punch_inv_mass, velocity, spin, punch_velocity,
        impulse[lo:hi], status[lo:hi], relaxation,
    )  # fmt: skip


@njit(**JIT_PARALLEL)
def sweep_slabs_until_change(
    kind: np.ndarray,
    candidate: np.ndarray,
    antagonist: np.ndarray,
    frame: np.ndarray,
    w_n: np.ndarray,
    w_t: np.ndarray,
    shift: np.ndarray,
    friction: np.ndarray,
    radius: np.ndarray,
    inv_mass: np.ndarray,
    inv_inertia: np.ndarray,
    punch_inv_mass: float,
    velocity: np.ndarray,
    spin: np.ndarray,
    punch_velocity: np.ndarray,
    impulse: np.ndarray,
    status: np.ndarray,
    task_start: np.ndarray,
    phase_start: np.ndarray,
    symmetric: bool,
    relaxation: float | None,
    tolerance: float,
    max_iterations: int,
) -> tuple[int, float]:
    """:func:`dem._kernels.gauss_seidel.sweep_until_change` over the tasks of
    :func:`partition_slabs`, the contact
    arrays given in its ``grouped`` order (task t is the rows task_start[t]:task_start[t+1]).

    Each sweep visits the PHASES phases in turn (backwards, and each task backwards, on even
    sweeps when ``symmetric``); the tasks of a phase share no movable body and run in
    parallel (``prange``; a phase of one task runs on the calling thread). The sweep is thus
    Gauss–Seidel in task order, the same on any number of threads, and the sums of the
    stopping test are added per task in task order: bitwise independent of the threads.
    Same arguments otherwise, stopping rule and result as the serial kernel.
    """
    n = kind.shape[0]
    n_tasks = phase_start[PHASES]
    task_change = np.zeros(n_tasks)
    task_size = np.zeros(n_tasks)
    identity = np.arange(n if symmetric else 0)  # the backward sweeps' index array
    error = math.inf
    for sweep in range(1, max_iterations + 1):
        backward = symmetric and sweep % 2 == 0
        for step in range(PHASES):
            phase = PHASES - 1 - step if backward else step
            first_task = phase_start[phase]
            tasks = phase_start[phase + 1] - first_task
            if tasks == 0 or task_start[first_task + tasks] == task_start[first_task]:
                continue
            if tasks == 1:
                task_change[first_task], task_size[first_task] = _slab_task(
                    first_task, backward, identity, task_start, kind, candidate, antagonist,
                    frame, w_n, w_t, shift, friction, radius, inv_mass, inv_inertia,
                    punch_inv_mass, velocity, spin, punch_velocity, impulse, status, relaxation,
                )  # fmt: skip
                continue
            for offset in prange(tasks):
                t = first_task + offset
                task_change[t], task_size[t] = _slab_task(
                    t, backward, identity, task_start, kind, candidate, antagonist, frame, w_n,
                    w_t, shift, friction, radius, inv_mass, inv_inertia, punch_inv_mass,
                    velocity, spin, punch_velocity, impulse, status, relaxation,
                )  # fmt: skip
        change = 0.0
        size = 0.0
        for t in range(n_tasks):
            change += task_change[t]
            size += task_size[t]
        error = math.sqrt(change / size) if size > 0.0 else 0.0
        if error <= tolerance:
            return sweep, error
    return max_iterations, error
