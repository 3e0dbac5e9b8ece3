"""The Gauss–Seidel sweeps of the NSCD step: ordered, symmetric or relaxed.

Flat arrays in, no objects (STYLE.md, rule 2); the local frames, Delassus diagonals and
the velocity helpers are in :mod:`dem._kernels.nscd`. One contact's update (the body of
every sweep) is written out in :func:`_sweep_2d` / :func:`_sweep_3d`:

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

**In parallel**: :mod:`dem._kernels.slab_sweep` runs these passes over slabs of the bed
on several threads (:func:`dem.parallel_sweep.sweep`). **Large solves** (serial, from
``dem.spatial_order.SPATIAL_ORDER_ROWS`` contacts): :mod:`dem._kernels.compact_sweep`, the
same update over a compact copy of the contacts and bodies.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dem._config import JIT
from dem._kernels.codes import (
    SPHERE_PUNCH,
    SPHERE_SPHERE,
    STATUS_NO_CONTACT,
    STATUS_SLIP,
    STATUS_STICK,
)
from dem._kernels.nscd import _general_contact

__all__ = ["sweep_until_change"]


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
