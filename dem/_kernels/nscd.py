"""Kernels of the NSCD step for spheres: local frames, Delassus blocks, impulses on bodies.

The Gauss–Seidel sweeps that use them are in :mod:`dem._kernels.gauss_seidel`. Flat
arrays in, no objects (STYLE.md, rule 2). Kinds and statuses are those of
:mod:`dem._kernels.codes`: kind 0 sphere–sphere (antagonist a particle), 1 sphere–wall
(antagonist a wall), 2 sphere–punch.
Local frames hold the normal first: ``frame[α, 0] = n``, then the tangents.

Sphere contacts have a diagonal Delassus block W = diag(w_n, w_t, …, w_t) with
w_n = Σ 1/m and w_t = w_n + Σ R²/I (the rotation of a sphere moves its contact point only
tangentially), solved exactly by ``solve_diagonal_exact``. The one exception is a contact
with a force-driven punch, a body free to translate vertically only: its block gains
(1/M_p) h hᵀ with h_k = e_vertical · frame_k, no longer diagonal; those few contacts are
solved by the iterated bipotential predictor–corrector with ρ = 1/(w_t + 1/M_p), below
2/λ_max(W) by Weyl's inequality.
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
from dem._kernels.coulomb import bipotential_local_iteration

__all__ = [
    "apply_impulses",
    "build_frames",
    "first_touch_labels",
    "relative_normal_velocity",
    "spatial_order",
]


#: Local iterations allowed for a non-diagonal (force-driven punch) block, and their tolerance.
LOCAL_MAX_ITERATIONS = 200
LOCAL_TOLERANCE = 1e-12


@njit(**JIT)
def _tangents(normal: np.ndarray, frame: np.ndarray) -> None:
    """frame[0] = n; frame[1:] an orthonormal tangent basis, continuous in n except where
    |n_x| crosses 0.6 (3D) — harmless: the blocks are isotropic in the tangent plane."""
    dim = normal.shape[0]
    for k in range(dim):
        frame[0, k] = normal[k]
    if dim == 2:
        frame[1, 0] = -normal[1]
        frame[1, 1] = normal[0]
        return
    # t1 = the unit component of e (e_x, or e_y when n is close to e_x) orthogonal to n.
    ex, ey = (1.0, 0.0) if abs(normal[0]) < 0.6 else (0.0, 1.0)
    dot = ex * normal[0] + ey * normal[1]
    t0 = ex - dot * normal[0]
    t1 = ey - dot * normal[1]
    t2 = -dot * normal[2]
    norm = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    frame[1, 0] = t0 / norm
    frame[1, 1] = t1 / norm
    frame[1, 2] = t2 / norm
    # t2 = n × t1
    frame[2, 0] = normal[1] * frame[1, 2] - normal[2] * frame[1, 1]
    frame[2, 1] = normal[2] * frame[1, 0] - normal[0] * frame[1, 2]
    frame[2, 2] = normal[0] * frame[1, 1] - normal[1] * frame[1, 0]


@njit(**JIT)
def build_frames(
    kind: np.ndarray,
    candidate: np.ndarray,
    antagonist: np.ndarray,
    normal: np.ndarray,
    radius: np.ndarray,
    inv_mass: np.ndarray,
    inv_inertia: np.ndarray,
    punch_inv_mass: float,
    frame: np.ndarray,
    w_n: np.ndarray,
    w_t: np.ndarray,
) -> None:
    """Local frames and the diagonal of each contact's Delassus block.

    Parameters
    ----------
    kind, candidate, antagonist : (n,) int64
    normal : (n, d) unit normals, antagonist → candidate
    radius, inv_mass, inv_inertia : (N,) per particle [m], [1/kg], [1/(kg·m²)]
        (zero inverse mass and inertia for a fixed particle)
    punch_inv_mass : 1/M_p for a force-driven punch, 0 for a velocity-driven one [1/kg]
    frame : (n, d, d) out, rows n, t (, t2)
    w_n, w_t : (n,) out, the diagonal of W [1/kg]; for a force-driven punch contact the
        punch's part is left out here and added by the sweep
    """
    for alpha in range(kind.shape[0]):
        _tangents(normal[alpha], frame[alpha])
        i = candidate[alpha]
        translation = inv_mass[i]
        rotation = radius[i] * radius[i] * inv_inertia[i]
        if kind[alpha] == SPHERE_SPHERE:
            j = antagonist[alpha]
            translation += inv_mass[j]
            rotation += radius[j] * radius[j] * inv_inertia[j]
        w_n[alpha] = translation
        w_t[alpha] = translation + rotation


@njit(**JIT)
def _contact_velocity(
    alpha: int,
    kind: np.ndarray,
    candidate: np.ndarray,
    antagonist: np.ndarray,
    frame: np.ndarray,
    radius: np.ndarray,
    velocity: np.ndarray,
    spin: np.ndarray,
    punch_velocity: np.ndarray,
    u_local: np.ndarray,
) -> None:
    """Local relative velocity of the candidate with respect to the antagonist at the contact.

    Contact points are taken on the sphere surfaces, lever arms −R_i n (candidate) and
    +R_j n (antagonist): ω × (−R n) is tangential, which makes W diagonal.
    """
    dim = velocity.shape[1]
    i = candidate[alpha]
    n = frame[alpha, 0]
    # Global relative velocity (g0, g1, g2), then its local components into u_local.
    g0 = velocity[i, 0]
    g1 = velocity[i, 1]
    g2 = velocity[i, 2] if dim == 3 else 0.0
    r_i = radius[i]
    if dim == 2:
        # ω e_z × (−R n) = −R ω (−n_y, n_x)
        g0 += r_i * spin[i, 0] * n[1]
        g1 -= r_i * spin[i, 0] * n[0]
    else:
        # ω × (−R n) = −R (ω × n)
        g0 -= r_i * (spin[i, 1] * n[2] - spin[i, 2] * n[1])
        g1 -= r_i * (spin[i, 2] * n[0] - spin[i, 0] * n[2])
        g2 -= r_i * (spin[i, 0] * n[1] - spin[i, 1] * n[0])
    k = kind[alpha]
    if k == SPHERE_SPHERE:
        j = antagonist[alpha]
        r_j = radius[j]
        g0 -= velocity[j, 0]
        g1 -= velocity[j, 1]
        if dim == 2:
            # antagonist point velocity v_j + ω_j e_z × (R_j n) = v_j + R_j ω_j (−n_y, n_x)
            g0 += r_j * spin[j, 0] * n[1]
            g1 -= r_j * spin[j, 0] * n[0]
        else:
            g2 -= velocity[j, 2]
            g0 -= r_j * (spin[j, 1] * n[2] - spin[j, 2] * n[1])
            g1 -= r_j * (spin[j, 2] * n[0] - spin[j, 0] * n[2])
            g2 -= r_j * (spin[j, 0] * n[1] - spin[j, 1] * n[0])
    elif k == SPHERE_PUNCH:
        g0 -= punch_velocity[0]
        g1 -= punch_velocity[1]
        if dim == 3:
            g2 -= punch_velocity[2]
    for m in range(dim):
        f = frame[alpha, m]
        total = g0 * f[0] + g1 * f[1]
        if dim == 3:
            total += g2 * f[2]
        u_local[m] = total


@njit(**JIT)
def relative_normal_velocity(
    kind: np.ndarray,
    candidate: np.ndarray,
    antagonist: np.ndarray,
    frame: np.ndarray,
    radius: np.ndarray,
    velocity: np.ndarray,
    spin: np.ndarray,
    punch_velocity: np.ndarray,
    out: np.ndarray,
) -> None:
    """u_n of every contact for the given velocities (n,) [m/s]."""
    dim = velocity.shape[1]
    u_local = np.empty(dim)
    for alpha in range(kind.shape[0]):
        _contact_velocity(
            alpha,
            kind,
            candidate,
            antagonist,
            frame,
            radius,
            velocity,
            spin,
            punch_velocity,
            u_local,
        )
        out[alpha] = u_local[0]


@njit(**JIT)
def _apply_impulse(
    alpha: int,
    delta: np.ndarray,
    kind: np.ndarray,
    candidate: np.ndarray,
    antagonist: np.ndarray,
    frame: np.ndarray,
    radius: np.ndarray,
    inv_mass: np.ndarray,
    inv_inertia: np.ndarray,
    velocity: np.ndarray,
    spin: np.ndarray,
    punch_velocity: np.ndarray,
    punch_inv_mass: float,
) -> None:
    """Add the local impulse increment ``delta`` to the candidate and its opposite to the
    antagonist (velocities and spins), so a sweep stays O(contacts)."""
    dim = velocity.shape[1]
    f = frame[alpha]
    p0 = delta[0] * f[0, 0] + delta[1] * f[1, 0]
    p1 = delta[0] * f[0, 1] + delta[1] * f[1, 1]
    p2 = 0.0
    if dim == 3:
        p0 += delta[2] * f[2, 0]
        p1 += delta[2] * f[2, 1]
        p2 = delta[0] * f[0, 2] + delta[1] * f[1, 2] + delta[2] * f[2, 2]
    n = f[0]
    i = candidate[alpha]
    velocity[i, 0] += inv_mass[i] * p0
    velocity[i, 1] += inv_mass[i] * p1
    # torque impulse (−R_i n) × P
    s_i = -radius[i] * inv_inertia[i]
    if dim == 2:
        spin[i, 0] += s_i * (n[0] * p1 - n[1] * p0)
    else:
        velocity[i, 2] += inv_mass[i] * p2
        spin[i, 0] += s_i * (n[1] * p2 - n[2] * p1)
        spin[i, 1] += s_i * (n[2] * p0 - n[0] * p2)
        spin[i, 2] += s_i * (n[0] * p1 - n[1] * p0)
    k = kind[alpha]
    if k == SPHERE_SPHERE:
        j = antagonist[alpha]
        velocity[j, 0] -= inv_mass[j] * p0
        velocity[j, 1] -= inv_mass[j] * p1
        # torque impulse on j: (+R_j n) × (−P) = −R_j n × P
        s_j = -radius[j] * inv_inertia[j]
        if dim == 2:
            spin[j, 0] += s_j * (n[0] * p1 - n[1] * p0)
        else:
            velocity[j, 2] -= inv_mass[j] * p2
            spin[j, 0] += s_j * (n[1] * p2 - n[2] * p1)
            spin[j, 1] += s_j * (n[2] * p0 - n[0] * p2)
            spin[j, 2] += s_j * (n[0] * p1 - n[1] * p0)
    elif k == SPHERE_PUNCH and punch_inv_mass > 0.0:
        punch_velocity[dim - 1] -= punch_inv_mass * (p2 if dim == 3 else p1)


@njit(**JIT)
def _general_contact(
    alpha, kind, candidate, antagonist, frame, w_n, w_t, shift, friction, radius, inv_mass,
    inv_inertia, punch_inv_mass, velocity, spin, punch_velocity, impulse, status,
) -> tuple[float, float]:  # fmt: skip
    """A contact with the force-driven punch: full block, iterated bipotential local law.

    The block is diag(w_n, w_t, …) + (1/M_p) h hᵀ, h_k = e_vertical · frame_k; ρ =
    1/(w_t + 1/M_p) is below 2/λ_max(W) (Weyl). Returns this contact's (change², size²)."""
    dim = velocity.shape[1]
    vertical = dim - 1
    u_local = np.empty(dim)
    b = np.empty(dim)
    r_new = np.empty(dim)
    delta = np.empty(dim)
    block = np.empty((dim, dim))
    work_u = np.empty(dim)
    work_tau = np.empty(dim)
    _contact_velocity(
        alpha, kind, candidate, antagonist, frame, radius, velocity, spin, punch_velocity, u_local
    )
    for p in range(dim):
        for q in range(dim):
            block[p, q] = punch_inv_mass * frame[alpha, p, vertical] * frame[alpha, q, vertical]
        block[p, p] += w_n[alpha] if p == 0 else w_t[alpha]
    for p in range(dim):
        total = u_local[p]
        for q in range(dim):
            total -= block[p, q] * impulse[alpha, q]
        b[p] = total
        r_new[p] = impulse[alpha, p]
    b[0] += shift[alpha]
    mu = friction[alpha]
    rho = 1.0 / (w_t[alpha] + punch_inv_mass)
    bipotential_local_iteration(
        b, block, mu, rho, r_new, work_u, work_tau, LOCAL_TOLERANCE, LOCAL_MAX_ITERATIONS
    )
    status[alpha] = _status_of(r_new, mu)
    change = 0.0
    size = 0.0
    for p in range(dim):
        delta[p] = r_new[p] - impulse[alpha, p]
        change += delta[p] * delta[p]
        size += r_new[p] * r_new[p]
        impulse[alpha, p] = r_new[p]
    _apply_impulse(
        alpha, delta, kind, candidate, antagonist, frame, radius, inv_mass, inv_inertia,
        velocity, spin, punch_velocity, punch_inv_mass,
    )  # fmt: skip
    return change, size


@njit(**JIT)
def apply_impulses(
    kind: np.ndarray,
    candidate: np.ndarray,
    antagonist: np.ndarray,
    frame: np.ndarray,
    radius: np.ndarray,
    inv_mass: np.ndarray,
    inv_inertia: np.ndarray,
    velocity: np.ndarray,
    spin: np.ndarray,
    punch_velocity: np.ndarray,
    punch_inv_mass: float,
    impulse: np.ndarray,
) -> None:
    """Add every contact's local impulse to its bodies (the warm start before the sweeps)."""
    for alpha in range(kind.shape[0]):
        _apply_impulse(
            alpha, impulse[alpha], kind, candidate, antagonist, frame, radius, inv_mass, inv_inertia,
            velocity, spin, punch_velocity, punch_inv_mass,
        )  # fmt: skip


@njit(**JIT)
def _status_of(r: np.ndarray, mu: float) -> int:
    """Status of a local impulse: no contact, stick (inside the cone) or slip (on it)."""
    if r[0] <= 0.0:
        return STATUS_NO_CONTACT
    norm_t = 0.0
    for k in range(1, r.shape[0]):
        norm_t += r[k] * r[k]
    norm_t = math.sqrt(norm_t)
    return STATUS_SLIP if norm_t >= mu * r[0] * (1.0 - 1e-12) else STATUS_STICK


#: Bits a pass of the radix sort: 2048 buckets, whose write cursors stay in the L1 cache
#: (16-bit digits took 30 ms for 3·10⁵ contacts, 11-bit digits XX ms).
_RADIX_BITS = 11


@njit(**JIT)
def _spread_bits(value: int, dim: int) -> int:
    """The low 20 (3D) or 30 (2D) bits of ``value`` spread ``dim`` apart (bit b moves to
    bit dim·b): the interleaving step of a Morton code (the usual mask-and-shift steps)."""
    x = value
    if dim == 3:
        x &= 0xFFFFF
        x = (x | (x << 32)) & 0x001F00000000FFFF
        x = (x | (x << 16)) & 0x001F0000FF0000FF
        x = (x | (x << 8)) & 0x100F00F00F00F00F
        x = (x | (x << 4)) & 0x10C30C30C30C30C3
        x = (x | (x << 2)) & 0x1249249249249249
        return x
    x &= 0x3FFFFFFF
    x = (x | (x << 16)) & 0x0000FFFF0000FFFF
    x = (x | (x << 8)) & 0x00FF00FF00FF00FF
    x = (x | (x << 4)) & 0x0F0F0F0F0F0F0F0F
    x = (x | (x << 2)) & 0x3333333333333333
    x = (x | (x << 1)) & 0x5555555555555555
    return x


@njit(**JIT)
def spatial_order(kind: np.ndarray, point: np.ndarray, order: np.ndarray) -> None:
    """The contacts sorted by kind, then by the Morton (Z-order) code of their points.

    Morton codes on a grid of 2^20 (3D) or 2^30 (2D) steps along the longest side of the
    points' bounding box: points near each other in space get codes near each other, in
    every direction at once. The sort is a stable LSD radix sort of the 62-bit keys
    (kind above the code), 11 bits a pass: O(n), and contacts with equal keys keep their
    given order, so the result is the same on every machine.

    Parameters
    ----------
    kind : (n,) int64, 0 … 3
    point : (n, d) contact points [m]
    order : (n,) int64 out, the permutation: ``order[k]`` is the k-th contact in this order
    """
    n = point.shape[0]
    dim = point.shape[1]
    if n == 0:
        return
    low = np.empty(dim)
    span = 0.0
    for a in range(dim):
        lo = point[0, a]
        hi = point[0, a]
        for r in range(n):
            lo = min(lo, point[r, a])
            hi = max(hi, point[r, a])
        low[a] = lo
        span = max(span, hi - lo)
    steps = (1 << (20 if dim == 3 else 30)) - 1
    scale = steps / span if span > 0.0 else 0.0
    key = np.empty(n, dtype=np.int64)
    for r in range(n):
        code = kind[r] << 60
        for a in range(dim):
            cell = int((point[r, a] - low[a]) * scale)
            cell = min(max(cell, 0), steps)
            code |= _spread_bits(cell, dim) << a
        key[r] = code
    index = np.empty(n, dtype=np.int64)
    for r in range(n):
        index[r] = r
    # The keys travel with the indices, so that every pass reads both in sequence.
    next_key = np.empty(n, dtype=np.int64)
    next_index = np.empty(n, dtype=np.int64)
    counts = np.empty(1 << _RADIX_BITS, dtype=np.int64)
    mask = (1 << _RADIX_BITS) - 1
    for shift in range(0, 63, _RADIX_BITS):
        counts[:] = 0
        for r in range(n):
            counts[(key[r] >> shift) & mask] += 1
        if counts[(key[0] >> shift) & mask] == n:
            continue  # one digit for all: this pass would not move anything
        total = 0
        for d in range(1 << _RADIX_BITS):
            count = counts[d]
            counts[d] = total
            total += count
        for r in range(n):
            digit = (key[r] >> shift) & mask
            slot = counts[digit]
            next_key[slot] = key[r]
            next_index[slot] = index[r]
            counts[digit] = slot + 1
        key, next_key = next_key, key
        index, next_index = next_index, index
    order[:] = index


@njit(**JIT)
def first_touch_labels(
    kind: np.ndarray, candidate: np.ndarray, antagonist: np.ndarray, labels: np.ndarray,
    new_label: np.ndarray,
) -> int:  # fmt: skip
    """The particles the contacts touch, in the order a sweep over them first touches them.

    Parameters
    ----------
    kind, candidate, antagonist : (n,) int64, the contacts in their sweep order
    labels : (N,) int64 out: ``labels[:m]`` the particles touched, first touched first
    new_label : (N,) int64 out: the position of each particle in ``labels`` (−1 untouched)

    Returns m, the number of particles touched.
    """
    new_label[:] = -1
    count = 0
    for alpha in range(kind.shape[0]):
        i = candidate[alpha]
        if new_label[i] < 0:
            new_label[i] = count
            labels[count] = i
            count += 1
        if kind[alpha] == SPHERE_SPHERE:
            j = antagonist[alpha]
            if new_label[j] < 0:
                new_label[j] = count
                labels[count] = j
                count += 1
    return count
