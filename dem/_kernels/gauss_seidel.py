"""The Gauss–Seidel sweeps of the NSCD step: ordered, symmetric, relaxed, or coloured in parallel.

Flat arrays in, no objects (STYLE.md, rule 2); the local frames, Delassus diagonals and
the velocity helpers are in :mod:`dem._kernels.nscd`. One contact's update (the body of
every sweep) is :func:`_contact_2d` / :func:`_contact_3d`:

    b = u − W r_α + shift e_n    (u from the current body velocities)
    r_α ← the exact local solution of u = b + W r under Coulomb's law (W diagonal)
    with relaxation ω ≠ 1:  r_α ← proj_K(ω r_α^new + (1 − ω) r_α^old)
    the change of r_α applied to both bodies at once.

Projected over-relaxation keeps every iterate in the cone, so the velocities stay those
of admissible impulses. The stopping rule of every kernel here is the relative change of
the impulses over a sweep (the simulation's rule; the FCLIB kernel of
:mod:`dem._kernels.nsgs` stops on the natural-map error instead):

    e_k = ‖r^k − r^{k−1}‖ / ‖r^k‖ ≤ tolerance     (e_k = 0 when every impulse is 0).

**Order.** ``order`` is the permutation of the contacts a sweep visits (None: the arrays'
own order); ``symmetric`` alternates its direction (forward, backward, …: symmetric
Gauss–Seidel). ``relaxation`` None is plain Gauss–Seidel (ω = 1).

**Specialised by type.** ``order`` and ``relaxation`` may be None, and numba compiles a
version of the kernel for each type, removing the branches that a None rules out (its
dead-branch pruning on ``is None``). The simulation's default — table order, ω = 1 —
thus runs the loop of the kernel before these options existed (commit 52e7795): a
contiguous forward loop with no relaxation code, bitwise the same arithmetic. Measured on
the flagship punching, every solve replayed by both kernels from the same inputs (medians
of 3 runs, 17 December 2026): the indexed loop with the relaxation test cost 28.9 ns of
CPU a contact-sweep against 23.4 ns for the old kernel; the index array and the
relaxation code each took about half of the difference.

**Colours** (:func:`colour_contacts`, :func:`sweep_coloured_until_change`): contacts are
grouped so that no two of one colour share a movable body (a particle, or a force-driven
punch); the contacts of one colour are then independent and are swept in parallel
(``prange``). The result is a Gauss–Seidel sweep in colour-major order, the same
whatever the number of threads: each colour is cut into fixed blocks whose sums of
squares are added in block order, so the stopping test, too, is bitwise independent of
the thread count.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from dem._config import JIT, JIT_PARALLEL
from dem._kernels.codes import (
    SPHERE_PUNCH,
    SPHERE_SPHERE,
    STATUS_NO_CONTACT,
    STATUS_SLIP,
    STATUS_STICK,
)
from dem._kernels.nscd import _general_contact

__all__ = ["COLOUR_BLOCKS", "colour_contacts", "sweep_coloured_until_change", "sweep_until_change"]

#: Blocks a colour is cut into for the parallel sweep: the unit of work of a thread and of
#: the deterministic reduction (a fixed number, so the sums do not depend on the threads).
COLOUR_BLOCKS = 64
#: Colours a body can take part in: one bit each of an int64 mask. A contact whose bodies
#: use them all goes to a last, serial group (never seen: a sphere touches at most ~14).
MAX_COLOURS = 63
#: Phases of a slab sweep (:func:`partition_slabs`): interiors, even interfaces, odd
#: interfaces, the serial group.
PHASES = 4


@njit(**JIT)
def _project_cone_2d(rn, rt, mu):
    """Euclidean projection of (r_n, r_t) on the 2D Coulomb cone, and the status."""
    norm_t = abs(rt)
    if rn >= 0.0 and norm_t <= mu * rn:
        if rn == 0.0:
            return 0.0, 0.0, STATUS_NO_CONTACT
        return rn, rt, STATUS_STICK if norm_t < mu * rn else STATUS_SLIP
    if mu * norm_t <= -rn:
        return 0.0, 0.0, STATUS_NO_CONTACT
    n = (rn + mu * norm_t) / (1.0 + mu * mu)
    return n, mu * n * (1.0 if rt > 0.0 else -1.0), STATUS_SLIP


@njit(**JIT)
def _sweep_2d(
    order, first, last, backward, kind, candidate, antagonist, frame, w_n, w_t, shift,
    friction, radius, inv_mass, inv_inertia, punch_inv_mass, velocity, spin, punch_velocity,
    impulse, status, relaxation,
):  # fmt: skip
    """Update the contacts ``order[first:last]`` in turn (backwards when ``backward``; with
    ``order`` None: the contacts ``first:last``, forwards only), in 2D (t = (−n_y, n_x), so
    n × t = 1); returns (Σ change², Σ size²).

    Local velocity: u_n = Δv·n, u_t = Δv·t − (R_i ω_i + R_j ω_j); an impulse increment
    (d_n, d_t) changes v_i by P/m_i, ω_i by −R_i d_t/I_i (and the opposite on j)."""
    change = 0.0
    size = 0.0
    for s in range(last - first):
        if order is None:  # forward in the given arrays' own order (the caller's rule)
            alpha = first + s
        else:
            alpha = order[last - 1 - s] if backward else order[first + s]
        k = kind[alpha]
        if k == SPHERE_PUNCH and punch_inv_mass > 0.0:
            c, z = _general_contact(
                alpha, kind, candidate, antagonist, frame, w_n, w_t, shift, friction, radius,
                inv_mass, inv_inertia, punch_inv_mass, velocity, spin, punch_velocity, impulse, status,
            )  # fmt: skip
            change += c
            size += z
            continue
        i = candidate[alpha]
        nx = frame[alpha, 0, 0]
        ny = frame[alpha, 0, 1]
        r_i = radius[i]
        dvx = velocity[i, 0]
        dvy = velocity[i, 1]
        omega = r_i * spin[i, 0]
        j = antagonist[alpha]
        if k == SPHERE_SPHERE:
            r_j = radius[j]
            dvx -= velocity[j, 0]
            dvy -= velocity[j, 1]
            omega += r_j * spin[j, 0]
        elif k == SPHERE_PUNCH:
            dvx -= punch_velocity[0]
            dvy -= punch_velocity[1]
        u_n = dvx * nx + dvy * ny
        u_t = -dvx * ny + dvy * nx - omega
        wn = w_n[alpha]
        wt = w_t[alpha]
        rn_old = impulse[alpha, 0]
        rt_old = impulse[alpha, 1]
        b_n = u_n - wn * rn_old + shift[alpha]
        b_t = u_t - wt * rt_old
        # The exact local solution (solve_diagonal_exact, written out for d = 2).
        if b_n >= 0.0:
            rn = 0.0
            rt = 0.0
            code = STATUS_NO_CONTACT
        else:
            rn = -b_n / wn
            limit = friction[alpha] * rn
            rt = -b_t / wt
            if abs(rt) <= limit:
                code = STATUS_STICK
            else:
                rt = -limit if b_t > 0.0 else limit
                code = STATUS_SLIP
        if relaxation is not None and relaxation != 1.0:
            rn, rt, code = _project_cone_2d(
                relaxation * rn + (1.0 - relaxation) * rn_old,
                relaxation * rt + (1.0 - relaxation) * rt_old,
                friction[alpha],
            )
        status[alpha] = code
        d_n = rn - rn_old
        d_t = rt - rt_old
        impulse[alpha, 0] = rn
        impulse[alpha, 1] = rt
        size += rn * rn + rt * rt
        if d_n == 0.0 and d_t == 0.0:
            continue
        change += d_n * d_n + d_t * d_t
        px = d_n * nx - d_t * ny
        py = d_n * ny + d_t * nx
        velocity[i, 0] += inv_mass[i] * px
        velocity[i, 1] += inv_mass[i] * py
        spin[i, 0] -= r_i * inv_inertia[i] * d_t
        if k == SPHERE_SPHERE:
            velocity[j, 0] -= inv_mass[j] * px
            velocity[j, 1] -= inv_mass[j] * py
            spin[j, 0] -= radius[j] * inv_inertia[j] * d_t
    return change, size


@njit(**JIT)
def _project_cone_3d(rn, r1, r2, mu):
    """Euclidean projection of (r_n, r_1, r_2) on the Coulomb cone, and the status."""
    norm_t = math.sqrt(r1 * r1 + r2 * r2)
    if rn >= 0.0 and norm_t <= mu * rn:
        if rn == 0.0:
            return 0.0, 0.0, 0.0, STATUS_NO_CONTACT
        return rn, r1, r2, STATUS_STICK if norm_t < mu * rn else STATUS_SLIP
    if mu * norm_t <= -rn:
        return 0.0, 0.0, 0.0, STATUS_NO_CONTACT
    n = (rn + mu * norm_t) / (1.0 + mu * mu)
    scale = mu * n / norm_t
    return n, scale * r1, scale * r2, STATUS_SLIP


@njit(**JIT)
def _sweep_3d(
    order, first, last, backward, kind, candidate, antagonist, frame, w_n, w_t, shift,
    friction, radius, inv_mass, inv_inertia, punch_inv_mass, velocity, spin, punch_velocity,
    impulse, status, relaxation,
):  # fmt: skip
    """Update the contacts ``order[first:last]`` in turn (backwards when ``backward``; with
    ``order`` None: the contacts ``first:last``, forwards only), in 3D (t2 = n × t1, so
    n × t1 = t2, n × t2 = −t1); returns (Σ change², Σ size²).

    With Ω = R_i ω_i + R_j ω_j: u_n = Δv·n, u_t1 = Δv·t1 − Ω·t2, u_t2 = Δv·t2 + Ω·t1; an
    increment (d_n, d_1, d_2) changes ω_i by −R_i (d_1 t2 − d_2 t1)/I_i (and likewise j)."""
    change = 0.0
    size = 0.0
    for s in range(last - first):
        if order is None:  # forward in the given arrays' own order (the caller's rule)
            alpha = first + s
        else:
            alpha = order[last - 1 - s] if backward else order[first + s]
        k = kind[alpha]
        if k == SPHERE_PUNCH and punch_inv_mass > 0.0:
            c, z = _general_contact(
                alpha, kind, candidate, antagonist, frame, w_n, w_t, shift, friction, radius,
                inv_mass, inv_inertia, punch_inv_mass, velocity, spin, punch_velocity, impulse, status,
            )  # fmt: skip
            change += c
            size += z
            continue
        i = candidate[alpha]
        j = antagonist[alpha]
        nx, ny, nz = frame[alpha, 0, 0], frame[alpha, 0, 1], frame[alpha, 0, 2]
        ax, ay, az = frame[alpha, 1, 0], frame[alpha, 1, 1], frame[alpha, 1, 2]
        bx, by, bz = frame[alpha, 2, 0], frame[alpha, 2, 1], frame[alpha, 2, 2]
        r_i = radius[i]
        dvx, dvy, dvz = velocity[i, 0], velocity[i, 1], velocity[i, 2]
        ox, oy, oz = r_i * spin[i, 0], r_i * spin[i, 1], r_i * spin[i, 2]
        if k == SPHERE_SPHERE:
            r_j = radius[j]
            dvx -= velocity[j, 0]
            dvy -= velocity[j, 1]
            dvz -= velocity[j, 2]
            ox += r_j * spin[j, 0]
            oy += r_j * spin[j, 1]
            oz += r_j * spin[j, 2]
        elif k == SPHERE_PUNCH:
            dvx -= punch_velocity[0]
            dvy -= punch_velocity[1]
            dvz -= punch_velocity[2]
        u_n = dvx * nx + dvy * ny + dvz * nz
        u_1 = dvx * ax + dvy * ay + dvz * az - (ox * bx + oy * by + oz * bz)
        u_2 = dvx * bx + dvy * by + dvz * bz + (ox * ax + oy * ay + oz * az)
        wn = w_n[alpha]
        wt = w_t[alpha]
        rn_old = impulse[alpha, 0]
        r1_old = impulse[alpha, 1]
        r2_old = impulse[alpha, 2]
        b_n = u_n - wn * rn_old + shift[alpha]
        b_1 = u_1 - wt * r1_old
        b_2 = u_2 - wt * r2_old
        # The exact local solution (solve_diagonal_exact, written out for d = 3).
        if b_n >= 0.0:
            rn = 0.0
            r1 = 0.0
            r2 = 0.0
            code = STATUS_NO_CONTACT
        else:
            rn = -b_n / wn
            limit = friction[alpha] * rn
            norm_b = math.sqrt(b_1 * b_1 + b_2 * b_2)
            if norm_b <= limit * wt:
                r1 = -b_1 / wt
                r2 = -b_2 / wt
                code = STATUS_STICK
            else:
                scale = -limit / norm_b
                r1 = scale * b_1
                r2 = scale * b_2
                code = STATUS_SLIP
        if relaxation is not None and relaxation != 1.0:
            rn, r1, r2, code = _project_cone_3d(
                relaxation * rn + (1.0 - relaxation) * rn_old,
                relaxation * r1 + (1.0 - relaxation) * r1_old,
                relaxation * r2 + (1.0 - relaxation) * r2_old,
                friction[alpha],
            )
        status[alpha] = code
        d_n = rn - rn_old
        d_1 = r1 - r1_old
        d_2 = r2 - r2_old
        impulse[alpha, 0] = rn
        impulse[alpha, 1] = r1
        impulse[alpha, 2] = r2
        size += rn * rn + r1 * r1 + r2 * r2
        if d_n == 0.0 and d_1 == 0.0 and d_2 == 0.0:
            continue
        change += d_n * d_n + d_1 * d_1 + d_2 * d_2
        px = d_n * nx + d_1 * ax + d_2 * bx
        py = d_n * ny + d_1 * ay + d_2 * by
        pz = d_n * nz + d_1 * az + d_2 * bz
        # n × P = d_1 t2 − d_2 t1
        qx = d_1 * bx - d_2 * ax
        qy = d_1 * by - d_2 * ay
        qz = d_1 * bz - d_2 * az
        m_i = inv_mass[i]
        s_i = r_i * inv_inertia[i]
        velocity[i, 0] += m_i * px
        velocity[i, 1] += m_i * py
        velocity[i, 2] += m_i * pz
        spin[i, 0] -= s_i * qx
        spin[i, 1] -= s_i * qy
        spin[i, 2] -= s_i * qz
        if k == SPHERE_SPHERE:
            m_j = inv_mass[j]
            s_j = radius[j] * inv_inertia[j]
            velocity[j, 0] -= m_j * px
            velocity[j, 1] -= m_j * py
            velocity[j, 2] -= m_j * pz
            spin[j, 0] -= s_j * qx
            spin[j, 1] -= s_j * qy
            spin[j, 2] -= s_j * qz
    return change, size


@njit(**JIT)
def _sweep(
    order, first, last, backward, kind, candidate, antagonist, frame, w_n, w_t, shift,
    friction, radius, inv_mass, inv_inertia, punch_inv_mass, velocity, spin, punch_velocity,
    impulse, status, relaxation,
):  # fmt: skip
    """One pass over ``order[first:last]``: :func:`_sweep_2d` or :func:`_sweep_3d`.

    A pass is one call: a call per contact would pass ~20 arrays each time (their
    reference counts updated at every call), measured 5–20× the cost of the update."""
    if velocity.shape[1] == 2:
        return _sweep_2d(
            order, first, last, backward, kind, candidate, antagonist, frame, w_n, w_t,
            shift, friction, radius, inv_mass, inv_inertia, punch_inv_mass, velocity, spin,
            punch_velocity, impulse, status, relaxation,
        )  # fmt: skip
    return _sweep_3d(
        order, first, last, backward, kind, candidate, antagonist, frame, w_n, w_t, shift,
        friction, radius, inv_mass, inv_inertia, punch_inv_mass, velocity, spin,
        punch_velocity, impulse, status, relaxation,
    )  # fmt: skip


@njit(**JIT)
def sweep_until_change(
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
    order: np.ndarray | None,
    symmetric: bool,
    relaxation: float | None,
    tolerance: float,
    max_iterations: int,
) -> tuple[int, float]:
    """Nonlinear Gauss–Seidel over the contacts until the impulses stop changing.

    On entry ``velocity``, ``spin`` and ``punch_velocity`` are the free velocities plus the
    effect of the warm-start ``impulse`` (the caller applies it); on exit they are the
    end-of-step velocities and ``impulse`` the local impulses [N·s].

    Sweeps visit the contacts in ``order`` (a permutation of 0…n−1; None: 0…n−1 as a
    contiguous loop, the fast default), backwards on even sweeps when ``symmetric``; each
    contact is updated by the exact local law (module docstring), relaxed by
    ``relaxation`` ω ∈ (0, 2) (None: plain Gauss–Seidel, compiled without the relaxation),
    or, for a force-driven punch contact, by the iterated bipotential law (not relaxed).

    Stops when the relative change of a sweep, e_k (module docstring), is ≤ ``tolerance``
    or after ``max_iterations`` sweeps (0 sweeps: returns (0, inf)).

    Returns (sweeps, e_last).
    """
    n = kind.shape[0]
    # The backward sweeps of the arrays' own order go through an index array; the forward
    # ones keep the contiguous loop.
    identity = np.arange(n if symmetric and order is None else 0)
    error = math.inf
    for sweep in range(1, max_iterations + 1):
        backward = symmetric and sweep % 2 == 0
        if order is None and backward:
            change, size = _sweep(
                identity, 0, n, True, kind, candidate, antagonist, frame, w_n, w_t, shift,
                friction, radius, inv_mass, inv_inertia, punch_inv_mass, velocity, spin,
                punch_velocity, impulse, status, relaxation,
            )  # fmt: skip
        else:
            change, size = _sweep(
                order, 0, n, backward, kind, candidate, antagonist, frame, w_n, w_t, shift,
                friction, radius, inv_mass, inv_inertia, punch_inv_mass, velocity, spin,
                punch_velocity, impulse, status, relaxation,
            )  # fmt: skip
        error = math.sqrt(change / size) if size > 0.0 else 0.0
        if error <= tolerance:
            return sweep, error
    return max_iterations, error


@njit(**JIT)
def colour_contacts(
    kind: np.ndarray,
    candidate: np.ndarray,
    antagonist: np.ndarray,
    order: np.ndarray,
    n_particles: int,
    punch_is_body: bool,
    coloured: np.ndarray,
    colour_start: np.ndarray,
) -> int:
    """Greedy colouring: no two contacts of one colour share a particle (or the punch when
    ``punch_is_body``, a force-driven punch). Walls and a velocity-driven punch are not
    moved by the contacts and so do not constrain the colours.

    Contacts are taken in ``order`` and each gets the smallest colour neither of its bodies
    has yet, so the result depends on ``order`` only (deterministic). ``coloured`` (n,)
    receives the contacts colour by colour, each colour in ``order``'s order;
    ``colour_start`` (≥ MAX_COLOURS + 2,) the start of each colour in it. Contacts whose
    bodies already use all MAX_COLOURS colours form one last colour, which the sweep then
    visits serially. Returns the number of colours.
    """
    n = order.shape[0]
    mask = np.zeros(n_particles + 1, dtype=np.int64)
    colour = np.empty(n, dtype=np.int64)
    counts = np.zeros(MAX_COLOURS + 1, dtype=np.int64)
    used_colours = 0
    for p in range(n):
        alpha = order[p]
        i = candidate[alpha]
        taken = mask[i]
        j = -1
        if kind[alpha] == SPHERE_SPHERE:
            j = antagonist[alpha]
        elif kind[alpha] == SPHERE_PUNCH and punch_is_body:
            j = n_particles
        if j >= 0:
            taken |= mask[j]
        c = 0
        while c < MAX_COLOURS and (taken >> c) & 1:
            c += 1
        colour[p] = c
        counts[c] += 1
        if c < MAX_COLOURS:
            mask[i] |= 1 << c
            if j >= 0:
                mask[j] |= 1 << c
        used_colours = max(used_colours, c + 1)
    colour_start[0] = 0
    for c in range(used_colours):
        colour_start[c + 1] = colour_start[c] + counts[c]
    cursor = colour_start[:used_colours].copy()
    for p in range(n):
        c = colour[p]
        coloured[cursor[c]] = order[p]
        cursor[c] += 1
    return used_colours


@njit(**JIT_PARALLEL)
def sweep_coloured_until_change(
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
    coloured: np.ndarray,
    colour_start: np.ndarray,
    n_colours: int,
    symmetric: bool,
    relaxation: float | None,
    tolerance: float,
    max_iterations: int,
) -> tuple[int, float]:
    """:func:`sweep_until_change` over the colours of :func:`colour_contacts`, each colour
    in parallel (``prange`` over COLOUR_BLOCKS fixed blocks of it).

    The colours are visited in turn (backwards on even sweeps when ``symmetric``); the
    contacts of one colour share no movable body, so their updates commute and the sweep
    is Gauss–Seidel in colour-major order, bitwise the same on any number of threads (the
    last colour, when it holds contacts beyond MAX_COLOURS, is swept serially). Same
    arguments, stopping rule and result as :func:`sweep_until_change`, ``coloured`` and
    ``colour_start`` replacing ``order``.
    """
    block_change = np.zeros(COLOUR_BLOCKS)
    block_size = np.zeros(COLOUR_BLOCKS)
    error = math.inf
    for sweep in range(1, max_iterations + 1):
        change = 0.0
        size = 0.0
        backward = symmetric and sweep % 2 == 0
        for step in range(n_colours):
            c = n_colours - 1 - step if backward else step
            lo = colour_start[c]
            count = colour_start[c + 1] - lo
            blocks = min(COLOUR_BLOCKS, count)
            if c == MAX_COLOURS:
                blocks = min(1, count)  # the overflow colour may share bodies: serial
            for b in prange(blocks):
                first = lo + (count * b) // blocks
                last = lo + (count * (b + 1)) // blocks
                block_change[b], block_size[b] = _sweep(
                    coloured, first, last, backward, kind, candidate, antagonist, frame, w_n,
                    w_t, shift, friction, radius, inv_mass, inv_inertia, punch_inv_mass,
                    velocity, spin, punch_velocity, impulse, status, relaxation,
                )  # fmt: skip
            for b in range(blocks):
                change += block_change[b]
                size += block_size[b]
        error = math.sqrt(change / size) if size > 0.0 else 0.0
        if error <= tolerance:
            return sweep, error
    return max_iterations, error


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
    """Split the contacts into slab tasks along ``axis`` (module docstring, "Slabs").

    The slabs are cut where the count of the contacts (by their candidate's coordinate on
    ``axis``) reaches k/S of the whole, so that they hold about as many contacts each; S
    is the largest even number ≤ ``max_slabs`` for which the particles' extent on
    ``axis`` is at least S times the longest contact along it (1 when fewer than two
    fit). A particle is in the slab of its centre (``position`` (N, d) [m]); a contact
    whose particles are in one slab k is interior to k, one across slabs k and k + 1 an
    interface of (k, k + 1); a contact with the force-driven punch (``punch_is_body``) or
    across more than two slabs goes to the serial group. Walls and a velocity-driven
    punch are not moved by their contacts and do not count.

    ``grouped`` (n,) receives the contacts task by task, each task in ``order``'s order;
    ``task_start`` (≥ 2·max_slabs + 1,) the start of each task in ``grouped``;
    ``phase_start`` (≥ PHASES + 1,) the first task of each phase: the interiors S tasks;
    the interfaces of even k; those of odd k (none when no particle is in two interfaces:
    then all are in the previous phase); the serial group, one task. The tasks of one
    phase share no particle. ``slab`` (N,) receives each particle's slab, ``renumber``
    (N,) its rank when the particles are sorted by slab (stably). Returns the number of
    tasks, 2S. Depends on the inputs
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
    # The particles renumbered slab by slab (stably): two threads then never write
    # particles whose velocities share a cache line, but at the slabs' ends.
    for k in range(slabs):
        body_counts[k + 1] += body_counts[k]
    for body in range(n_particles):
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
    """:func:`sweep_until_change` over the tasks of :func:`partition_slabs`, the contact
    arrays given in its ``grouped`` order (task t is the rows task_start[t]:task_start[t+1]).

    Each sweep visits the PHASES phases in turn (backwards, and each task backwards, on even
    sweeps when ``symmetric``); the tasks of a phase share no movable body and run in
    parallel (``prange``; a phase of one task runs on the calling thread). The sweep is thus
    Gauss–Seidel in task order, the same on any number of threads, and the sums of the
    stopping test are added per task in task order: bitwise independent of the threads.
    Same arguments otherwise, stopping rule and result as :func:`sweep_until_change`.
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
