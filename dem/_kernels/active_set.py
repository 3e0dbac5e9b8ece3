"""Kernels of the active-set correction between Gauss–Seidel sweeps (:mod:`dem.active_set`).

Flat arrays in, no objects (STYLE.md, rule 2). The contact Jacobian G (rows: the local
components of the contacts; columns: the bodies' velocities and spins) is never formed:
a product with the Delassus operator W = G M⁻¹ Gᵀ scatters the impulses to the bodies
(linear and angular, as :func:`dem._kernels.nscd.apply_impulses` does) and gathers the
relative velocities they cause (:func:`dem._kernels.nscd.relative_normal_velocity`'s
local velocity, every component): one scatter and one gather over the contacts, about
the memory traffic of one Gauss–Seidel sweep.

On the *face* of the active set — a 0/1 ``mask`` (n, d): component 0 of the contacts
that carry a normal impulse, the tangential components of those that stick — the
correction solves P W P δ = −P (u + s e_n) (P the mask) by Jacobi-preconditioned
conjugate gradients (:func:`conjugate_gradient`), starting from δ = 0. P W P is
symmetric positive semi-definite (singular on hyperstatic networks); CG on it reduces
the energy norm of the error monotonically while pᵀ W p > 0, which is all a few
iterations need (it stops at a direction of zero curvature).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dem._config import JIT
from dem._kernels.codes import SPHERE_PUNCH, SPHERE_SPHERE, STATUS_NO_CONTACT
from dem._kernels.gauss_seidel import _project_cone_2d, _project_cone_3d
from dem._kernels.nscd import _apply_impulse

__all__ = [
    "FLAT",
    "apply_correction",
    "conjugate_gradient",
    "delassus_product",
    "face_residual",
    "limit_step",
]


#: CG stops before a direction whose curvature pᵀ W p is below this fraction of pᵀ D p
#: (D the Delassus diagonal): the null space of a hyperstatic face
#: (:func:`conjugate_gradient`).
FLAT = 1e-5


@njit(**JIT)
def _scatter(
    kind, candidate, antagonist, frame, radius, inv_mass, inv_inertia, punch_inv_mass, x, mask,
    dv, dw, dp,
):  # fmt: skip
    """dv, dw, dp += M⁻¹ Gᵀ (P x): the masked local impulses ``x`` on the bodies, the
    arithmetic of the sweeps' update (dem/_kernels/gauss_seidel.py) written out per d."""
    dim = dv.shape[1]
    for alpha in range(kind.shape[0]):
        if mask[alpha, 0] == 0.0:
            continue
        k = kind[alpha]
        i = candidate[alpha]
        j = antagonist[alpha]
        if dim == 2:
            nx, ny = frame[alpha, 0, 0], frame[alpha, 0, 1]
            d_n = x[alpha, 0]
            d_t = mask[alpha, 1] * x[alpha, 1]
            px = d_n * nx - d_t * ny
            py = d_n * ny + d_t * nx
            dv[i, 0] += inv_mass[i] * px
            dv[i, 1] += inv_mass[i] * py
            dw[i, 0] -= radius[i] * inv_inertia[i] * d_t
            if k == SPHERE_SPHERE:
                dv[j, 0] -= inv_mass[j] * px
                dv[j, 1] -= inv_mass[j] * py
                dw[j, 0] -= radius[j] * inv_inertia[j] * d_t
            elif k == SPHERE_PUNCH and punch_inv_mass > 0.0:
                dp[1] -= punch_inv_mass * py
            continue
        nx, ny, nz = frame[alpha, 0, 0], frame[alpha, 0, 1], frame[alpha, 0, 2]
        ax, ay, az = frame[alpha, 1, 0], frame[alpha, 1, 1], frame[alpha, 1, 2]
        bx, by, bz = frame[alpha, 2, 0], frame[alpha, 2, 1], frame[alpha, 2, 2]
        d_n = x[alpha, 0]
        d_1 = mask[alpha, 1] * x[alpha, 1]
        d_2 = mask[alpha, 2] * x[alpha, 2]
        px = d_n * nx + d_1 * ax + d_2 * bx
        py = d_n * ny + d_1 * ay + d_2 * by
        pz = d_n * nz + d_1 * az + d_2 * bz
        # n × P = d_1 t2 − d_2 t1
        qx = d_1 * bx - d_2 * ax
        qy = d_1 * by - d_2 * ay
        qz = d_1 * bz - d_2 * az
        m_i = inv_mass[i]
        s_i = radius[i] * inv_inertia[i]
        dv[i, 0] += m_i * px
        dv[i, 1] += m_i * py
        dv[i, 2] += m_i * pz
        dw[i, 0] -= s_i * qx
        dw[i, 1] -= s_i * qy
        dw[i, 2] -= s_i * qz
        if k == SPHERE_SPHERE:
            m_j = inv_mass[j]
            s_j = radius[j] * inv_inertia[j]
            dv[j, 0] -= m_j * px
            dv[j, 1] -= m_j * py
            dv[j, 2] -= m_j * pz
            dw[j, 0] -= s_j * qx
            dw[j, 1] -= s_j * qy
            dw[j, 2] -= s_j * qz
        elif k == SPHERE_PUNCH and punch_inv_mass > 0.0:
            dp[2] -= punch_inv_mass * pz


@njit(**JIT)
def _gather(
    kind, candidate, antagonist, frame, radius, velocity, spin, punch_velocity, out, mask, dot
):  # fmt: skip
    """out = G v: every local component of every contact's relative velocity [m/s] (the
    sweeps' local velocity, dem/_kernels/gauss_seidel.py, written out per d); with a
    ``mask`` (None: none) out = P G v; returns out · ``dot`` (0 when ``dot`` is None)."""
    dim = velocity.shape[1]
    total = 0.0
    for alpha in range(kind.shape[0]):
        if mask is not None and mask[alpha, 0] == 0.0:
            for c in range(dim):
                out[alpha, c] = 0.0
            continue
        k = kind[alpha]
        i = candidate[alpha]
        j = antagonist[alpha]
        if dim == 2:
            nx, ny = frame[alpha, 0, 0], frame[alpha, 0, 1]
            dvx = velocity[i, 0]
            dvy = velocity[i, 1]
            omega = radius[i] * spin[i, 0]
            if k == SPHERE_SPHERE:
                dvx -= velocity[j, 0]
                dvy -= velocity[j, 1]
                omega += radius[j] * spin[j, 0]
            elif k == SPHERE_PUNCH:
                dvx -= punch_velocity[0]
                dvy -= punch_velocity[1]
            out[alpha, 0] = dvx * nx + dvy * ny
            out[alpha, 1] = -dvx * ny + dvy * nx - omega
        else:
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
            out[alpha, 0] = dvx * nx + dvy * ny + dvz * nz
            out[alpha, 1] = dvx * ax + dvy * ay + dvz * az - (ox * bx + oy * by + oz * bz)
            out[alpha, 2] = dvx * bx + dvy * by + dvz * bz + (ox * ax + oy * ay + oz * az)
        if mask is not None:
            for c in range(1, dim):
                out[alpha, c] *= mask[alpha, c]
        if dot is not None:
            for c in range(dim):
                total += out[alpha, c] * dot[alpha, c]
    return total


@njit(**JIT)
def limit_step(x: np.ndarray, mask: np.ndarray, inverse: np.ndarray, impulse: np.ndarray,
               trust: float) -> float:  # fmt: skip
    """Scale the face's step ``x`` down, if need be, so that ‖P x‖_D ≤ ``trust`` ‖P r‖_D
    (D the Delassus diagonal, 1/``inverse``; r the ``impulse``), in one pass and a scaling;
    returns the factor applied (1: within)."""
    step = impulses = 0.0
    for alpha in range(x.shape[0]):
        for c in range(x.shape[1]):
            if mask[alpha, c] > 0.0:
                d = 1.0 / inverse[alpha, c]
                step += d * x[alpha, c] * x[alpha, c]
                impulses += d * impulse[alpha, c] * impulse[alpha, c]
    bound = trust * trust * impulses
    if step <= bound:
        return 1.0
    factor = math.sqrt(bound / step)
    for alpha in range(x.shape[0]):
        for c in range(x.shape[1]):
            x[alpha, c] *= factor
    return factor


@njit(**JIT)
def face_residual(
    kind: np.ndarray,
    candidate: np.ndarray,
    antagonist: np.ndarray,
    frame: np.ndarray,
    radius: np.ndarray,
    velocity: np.ndarray,
    spin: np.ndarray,
    punch_velocity: np.ndarray,
    shift: np.ndarray,
    gradient: np.ndarray,
) -> None:
    """``gradient`` (n, d) out: u + s e_n [m/s], u the local velocities of the current
    ``velocity``/``spin``: on the face, the residual of its equalities u_n + s = 0,
    u_t = 0, and everywhere the gradient of the step's energy
    f(r) = ½ rᵀ W r + rᵀ (u_free + s e_n) (u = W r + u_free): on a fixed face the
    correction's linear system is f's Newton step."""
    _gather(
        kind, candidate, antagonist, frame, radius, velocity, spin, punch_velocity, gradient, None,
        None,
    )  # fmt: skip
    for alpha in range(kind.shape[0]):
        gradient[alpha, 0] += shift[alpha]


@njit(**JIT)
def delassus_product(
    kind: np.ndarray,
    candidate: np.ndarray,
    antagonist: np.ndarray,
    frame: np.ndarray,
    radius: np.ndarray,
    inv_mass: np.ndarray,
    inv_inertia: np.ndarray,
    punch_inv_mass: float,
    x: np.ndarray,
    mask: np.ndarray,
    dv: np.ndarray,
    dw: np.ndarray,
    dp: np.ndarray,
    out: np.ndarray,
) -> float:
    """out = P W P x, matrix-free: scatter P x to the bodies (``dv``, ``dw``, ``dp``:
    (N, d), (N, 1|3), (d,) work arrays, zeroed here), gather the local velocities.

    A contact with a velocity-driven punch or a wall moves only its candidate; a
    force-driven punch (``punch_inv_mass`` > 0) moves with its contacts, as in the sweeps.
    Returns xᵀ P W P x (``x`` on the face: the curvature CG needs).
    """
    dv[:] = 0.0
    dw[:] = 0.0
    dp[:] = 0.0
    _scatter(
        kind, candidate, antagonist, frame, radius, inv_mass, inv_inertia, punch_inv_mass, x,
        mask, dv, dw, dp,
    )  # fmt: skip
    return _gather(kind, candidate, antagonist, frame, radius, dv, dw, dp, out, mask, x)


@njit(**JIT)
def _dot(a: np.ndarray, b: np.ndarray) -> float:
    total = 0.0
    for alpha in range(a.shape[0]):
        for c in range(a.shape[1]):
            total += a[alpha, c] * b[alpha, c]
    return total


@njit(**JIT)
def conjugate_gradient(
    kind: np.ndarray,
    candidate: np.ndarray,
    antagonist: np.ndarray,
    frame: np.ndarray,
    radius: np.ndarray,
    inv_mass: np.ndarray,
    inv_inertia: np.ndarray,
    punch_inv_mass: float,
    mask: np.ndarray,
    inv_diagonal: np.ndarray,
    rhs: np.ndarray,
    x: np.ndarray,
    max_iterations: int,
    relative_tolerance: float,
    dv: np.ndarray,
    dw: np.ndarray,
    dp: np.ndarray,
    residual: np.ndarray,
    z: np.ndarray,
    p: np.ndarray,
    q: np.ndarray,
) -> int:
    """Jacobi-preconditioned CG on P W P x = rhs from x as given (on the face: zero, or
    the previous solution on a smaller face, the warm start of a reduced face).

    ``inv_diagonal`` (n, d): 1/w_n, 1/w_t on the face (the Delassus diagonals), 0 off it.
    Stops after ``max_iterations`` products, when ‖residual‖ ≤ ``relative_tolerance`` ‖rhs‖,
    or before a step along a direction of next to no curvature: pᵀ W p ≤ ``FLAT`` pᵀ D p
    (D the diagonal), the null space of a hyperstatic network. ``residual``, ``z``, ``p``,
    ``q`` are (n, d) work arrays. Returns the products made (each one scatter and one
    gather over the contacts; a nonzero start costs one).

    Why ``FLAT`` and not zero: where the face's equalities contradict each other around a
    loop of contacts (gap shifts no rigid motion meets), the rhs is not in the range of
    P W P. CG solves the consistent part, stagnates, and then steps along the null space
    with curvatures at rounding level, injecting a self-equilibrated stress that changes
    no velocity, so the sweeps after it keep it and the wall forces (and the Hertz
    conductances) carry it. Measured on tests/stress' row of 40 sticking spheres under one
    ten times larger: 21 null directions holding 1e-3 of the rhs; the residual fell to
    7e-3 of the start by 50 iterations, then the curvatures of the directions, relative to
    D, fell from 1e-2 to 4e-6 (58), 3e-7 (60), 4e-15 (80), and |x| went from 1.7e-5 to
    5e-5 (60) and 3e3 N·s (80). The face's smallest nonzero eigenvalue relative to D
    was 6e-6 (a deep bed's is about (π/2L)², 1e-3 for 40 layers): stopping at such a
    direction is safe (CG stops early, a partial Newton step), stepping along it is not.
    """
    products = 0
    residual[:] = rhs
    if _dot(x, x) > 0.0:
        delassus_product(
            kind, candidate, antagonist, frame, radius, inv_mass, inv_inertia, punch_inv_mass, x,
            mask, dv, dw, dp, q,
        )  # fmt: skip
        products = 1
        for alpha in range(rhs.shape[0]):
            for c in range(rhs.shape[1]):
                residual[alpha, c] -= q[alpha, c]
    for alpha in range(rhs.shape[0]):
        for c in range(rhs.shape[1]):
            z[alpha, c] = inv_diagonal[alpha, c] * residual[alpha, c]
    p[:] = z
    rz = _dot(residual, z)
    limit = relative_tolerance * math.sqrt(_dot(rhs, rhs))
    if limit == 0.0 or products >= max_iterations:
        return products
    for iteration in range(products + 1, max_iterations + 1):
        curvature = delassus_product(
            kind, candidate, antagonist, frame, radius, inv_mass, inv_inertia, punch_inv_mass, p,
            mask, dv, dw, dp, q,
        )  # fmt: skip
        flat = 0.0
        for alpha in range(rhs.shape[0]):
            for c in range(rhs.shape[1]):
                if inv_diagonal[alpha, c] > 0.0:
                    flat += p[alpha, c] * p[alpha, c] / inv_diagonal[alpha, c]
        if not curvature > FLAT * flat:
            return iteration
        step = rz / curvature
        squares = rz_new = 0.0
        for alpha in range(rhs.shape[0]):  # one pass: x, the residual, z and their products
            for c in range(rhs.shape[1]):
                x[alpha, c] += step * p[alpha, c]
                residual[alpha, c] -= step * q[alpha, c]
                squares += residual[alpha, c] * residual[alpha, c]
                z[alpha, c] = inv_diagonal[alpha, c] * residual[alpha, c]
                rz_new += residual[alpha, c] * z[alpha, c]
        if math.sqrt(squares) <= limit:
            return iteration
        beta = rz_new / rz
        rz = rz_new
        for alpha in range(rhs.shape[0]):
            for c in range(rhs.shape[1]):
                p[alpha, c] = z[alpha, c] + beta * p[alpha, c]
    return max_iterations


@njit(**JIT)
def apply_correction(
    kind: np.ndarray,
    candidate: np.ndarray,
    antagonist: np.ndarray,
    frame: np.ndarray,
    radius: np.ndarray,
    inv_mass: np.ndarray,
    inv_inertia: np.ndarray,
    punch_inv_mass: float,
    friction: np.ndarray,
    x: np.ndarray,
    mask: np.ndarray,
    impulse: np.ndarray,
    status: np.ndarray,
    velocity: np.ndarray,
    spin: np.ndarray,
    punch_velocity: np.ndarray,
) -> None:
    """r ← proj_K(r + P x) contact by contact on the face, the bodies moved by the change
    (the cone of each contact: its Coulomb cone, statuses as the sweeps set them).

    A contact whose normal is on the face but not its tangents (it slides) keeps its
    tangential impulse's direction and its ratio to the normal one (r_t ← r_t r_n'/r_n,
    r_n' = max(r_n + x_n, 0)): it goes on sliding on its cone, as Coulomb's law has it,
    where a Euclidean projection of (r_n + x_n, r_t) would move its normal impulse too."""
    dim = velocity.shape[1]
    delta = np.empty(dim)
    for alpha in range(kind.shape[0]):
        if mask[alpha, 0] == 0.0:
            continue
        mu = friction[alpha]
        if mask[alpha, 1] == 0.0:
            normal = max(impulse[alpha, 0] + x[alpha, 0], 0.0)
            ratio = normal / impulse[alpha, 0]
            for c in range(dim):
                new = normal if c == 0 else ratio * impulse[alpha, c]
                delta[c] = new - impulse[alpha, c]
                impulse[alpha, c] = new
            status[alpha] = STATUS_NO_CONTACT if normal == 0.0 else status[alpha]
        elif dim == 2:
            rn, rt, code = _project_cone_2d(
                impulse[alpha, 0] + x[alpha, 0], impulse[alpha, 1] + mask[alpha, 1] * x[alpha, 1],
                mu,
            )  # fmt: skip
            delta[0] = rn - impulse[alpha, 0]
            delta[1] = rt - impulse[alpha, 1]
            impulse[alpha, 0] = rn
            impulse[alpha, 1] = rt
            status[alpha] = code
        else:
            rn, r1, r2, code = _project_cone_3d(
                impulse[alpha, 0] + x[alpha, 0], impulse[alpha, 1] + mask[alpha, 1] * x[alpha, 1],
                impulse[alpha, 2] + mask[alpha, 2] * x[alpha, 2], mu,
            )  # fmt: skip
            delta[0] = rn - impulse[alpha, 0]
            delta[1] = r1 - impulse[alpha, 1]
            delta[2] = r2 - impulse[alpha, 2]
            impulse[alpha, 0] = rn
            impulse[alpha, 1] = r1
            impulse[alpha, 2] = r2
            status[alpha] = code
        _apply_impulse(
            alpha, delta, kind, candidate, antagonist, frame, radius, inv_mass, inv_inertia,
            velocity, spin, punch_velocity, punch_inv_mass,
        )  # fmt: skip
