"""The Gauss–Seidel sweeps of large solves over a compact copy of the contacts and bodies.

The update of :func:`dem._kernels.gauss_seidel._sweep_3d` / ``_sweep_2d`` (their
docstrings give the equations) in the same contact sequence, over fewer bytes a contact
and fewer slow operations. Per contact, in the order the sweep visits them:

* ``record`` (n, 10) float64 in 3D: n (3), t1 (3), shift, μ, 1/w_n, 1/w_t — the second
  tangent formed in the kernel as t2 = n × t1 by the formula
  :func:`dem._kernels.nscd._tangents` builds it with (the same rounding); (n, 6) in 2D:
  n (2), shift, μ, 1/w_n, 1/w_t (t = (−n_y, n_x));
* ``index`` (n, 2) int32: the candidate's and the antagonist's rows of ``body``, the kind
  folded into the antagonist: ≥ 0 a particle (sphere–sphere), ``WALL``, ``PUNCH`` (a
  velocity-driven punch);
* ``impulse`` (n, d) float64 and ``status`` (n,) int8, read and written.

That is 80 + 8 + 24 + 1 = 113 B a 3D contact against the standard arrays' 160 (kind,
candidate, antagonist and status int64, the 3 × 3 frame, w_n, w_t, shift, μ, impulse);
the bodies interleaved, one record a particle (``body`` (m, 9) in 3D: v, ω, R, 1/m, 1/I;
(m, 6) in 2D), in the order the sweep first touches them.

**The local law in increment form.** With W = diag(w_n, w_t, w_t) the exact solution of
u = b + W r under Coulomb's law is the projection of the unconstrained r* = r_old − W⁻¹
(u + shift e_n) (b = u − W r_old + shift e_n): r_n = max(r*_n, 0); r_t = r*_t if
|r*_t| ≤ μ r_n (stick) else μ r_n r*_t/|r*_t| (slip). Stored inverses turn the divisions
into products and the stick test is squared, so a contact costs no division and a
square root only when it slips; the result is the standard kernel's to rounding (an ulp
or so an update, not bitwise: tests/test_contact_order.py). The bodies of the contact
``PREFETCH_AHEAD`` places ahead are prefetched (their rows are in ``index``; the hardware
cannot guess them).

Measured (bench_scale.py --kernel, the real step-78 solves of the widened deposition,
50 sweeps, 17 December): at 10⁵ spheres (270 612 contacts) 52.5 ns CPU a contact-sweep
with the standard arrays over relabelled bodies, 43.8 compact. In scratch variants on
the same solve the products for the divisions gave −17 %, the prefetch then −13 %, and
forming t1 too (24 B less) +25 % (a square root and three divisions). Contacts with a
force-driven punch (not a diagonal block) are not handled here: the caller keeps the
standard kernel for a solve that has any.
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from dem._config import JIT
from dem._kernels.codes import (
    SPHERE_PUNCH,
    SPHERE_SPHERE,
    STATUS_NO_CONTACT,
    STATUS_SLIP,
    STATUS_STICK,
)
from dem._kernels.gauss_seidel import _project_cone_2d, _project_cone_3d

__all__ = [
    "PUNCH",
    "WALL",
    "compact_sweep_until_change",
    "pack_bodies",
    "pack_contacts",
    "unpack_bodies",
]

#: The antagonist column of ``index`` for a contact with a wall, and with the punch.
WALL = -1
PUNCH = -2

#: The sweep asks the memory for the bodies of the contact this many places ahead (their
#: rows are known from ``index``, the hardware cannot guess them): on the 10⁵ deposition's
#: step-78 solve (270 612 contacts) 41.1 → 35.5 ns CPU a contact-sweep, 4 and 16 ahead
#: 37.1 and 36.0 (bench_scale.py --kernel, 17 December).
PREFETCH_AHEAD = 8


@intrinsic
def _prefetch(typingctx, array, row):
    """Hint the cache to fetch ``array[row, 0]`` (llvm.prefetch: read, high locality,
    data cache); no effect on the results."""

    def codegen(context, builder, signature, args):
        array_type, row_type = signature.args
        view = context.make_array(array_type)(context, builder, args[0])
        pointer = cgutils.get_item_pointer2(
            context, builder, data=view.data, shape=cgutils.unpack_tuple(builder, view.shape),
            strides=cgutils.unpack_tuple(builder, view.strides), layout=array_type.layout,
            inds=[context.cast(builder, args[1], row_type, types.intp),
                  context.get_constant(types.intp, 0)],
            wraparound=False, boundscheck=False,
        )  # fmt: skip
        byte = ir.IntType(8).as_pointer()
        word = ir.IntType(32)
        function = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(ir.VoidType(), [byte, word, word, word]),
            "llvm.prefetch.p0i8",
        )  # fmt: skip
        builder.call(function, [builder.bitcast(pointer, byte), ir.Constant(word, 0),
                                ir.Constant(word, 3), ir.Constant(word, 1)])  # fmt: skip
        return context.get_dummy_value()

    return types.void(array, row), codegen


@njit(**JIT)
def pack_contacts(
    kind: np.ndarray,
    candidate: np.ndarray,
    antagonist: np.ndarray,
    frame: np.ndarray,
    w_n: np.ndarray,
    w_t: np.ndarray,
    shift: np.ndarray,
    friction: np.ndarray,
    visit: np.ndarray,
    new_label: np.ndarray,
    record: np.ndarray,
    index: np.ndarray,
) -> None:
    """The contacts ``visit[0], visit[1], …`` into ``record`` and ``index`` (module docstring).

    Parameters
    ----------
    kind, candidate, antagonist : (n,) int64, the standard columns
    frame : (n, d, d) local frames (rows n, t1 (, t2))
    w_n, w_t : (n,) the Delassus diagonal [1/kg]; shift (n,) [m/s]; friction (n,) μ
    visit : (n,) int64, the contacts in the order the sweeps visit them
    new_label : (N,) int64, the row of each particle in ``body`` (:func:`pack_bodies`)
    record : (n, 10) (3D) or (n, 6) (2D) float64 out; index : (n, 2) int32 out
    """
    dim = frame.shape[1]
    for s in range(visit.shape[0]):
        alpha = visit[s]
        column = 0
        for row in range(dim - 1):  # n, then t1 in 3D (t2 = n × t1 is formed by the sweep)
            for axis in range(dim):
                record[s, column] = frame[alpha, row, axis]
                column += 1
        record[s, column] = shift[alpha]
        record[s, column + 1] = friction[alpha]
        record[s, column + 2] = 1.0 / w_n[alpha]
        record[s, column + 3] = 1.0 / w_t[alpha]
        index[s, 0] = new_label[candidate[alpha]]
        k = kind[alpha]
        if k == SPHERE_SPHERE:
            index[s, 1] = new_label[antagonist[alpha]]
        elif k == SPHERE_PUNCH:
            index[s, 1] = PUNCH
        else:
            index[s, 1] = WALL


@njit(**JIT)
def pack_bodies(
    labels: np.ndarray,
    radius: np.ndarray,
    inv_mass: np.ndarray,
    inv_inertia: np.ndarray,
    velocity: np.ndarray,
    spin: np.ndarray,
    body: np.ndarray,
) -> None:
    """Particles ``labels[0], labels[1], …`` into ``body`` rows: v (d), ω (1 or 3), R [m],
    1/m [1/kg], 1/I [1/(kg·m²)]."""
    dim = velocity.shape[1]
    rot = spin.shape[1]
    for row in range(labels.shape[0]):
        p = labels[row]
        for axis in range(dim):
            body[row, axis] = velocity[p, axis]
        for axis in range(rot):
            body[row, dim + axis] = spin[p, axis]
        body[row, dim + rot] = radius[p]
        body[row, dim + rot + 1] = inv_mass[p]
        body[row, dim + rot + 2] = inv_inertia[p]


@njit(**JIT)
def unpack_bodies(
    labels: np.ndarray, body: np.ndarray, velocity: np.ndarray, spin: np.ndarray
) -> None:
    """The velocities and spins of ``body`` back to the particles ``labels``."""
    dim = velocity.shape[1]
    for row in range(labels.shape[0]):
        p = labels[row]
        for axis in range(dim):
            velocity[p, axis] = body[row, axis]
        for axis in range(spin.shape[1]):
            spin[p, axis] = body[row, dim + axis]


@njit(**JIT)
def _compact_sweep_3d(record, index, body, punch_velocity, impulse, status, backward, relaxation):
    """One pass over the compact 3D contacts (backwards when ``backward``): the update of
    ``gauss_seidel._sweep_3d``, operation for operation; returns (Σ change², Σ size²)."""
    n = record.shape[0]
    change = 0.0
    size = 0.0
    for s in range(n):
        alpha = n - 1 - s if backward else s
        ahead = alpha - PREFETCH_AHEAD if backward else alpha + PREFETCH_AHEAD
        if 0 <= ahead < n:
            _prefetch(body, index[ahead, 0])
            if index[ahead, 1] >= 0:
                _prefetch(body, index[ahead, 1])
        i = index[alpha, 0]
        j = index[alpha, 1]
        nx, ny, nz = record[alpha, 0], record[alpha, 1], record[alpha, 2]
        ax, ay, az = record[alpha, 3], record[alpha, 4], record[alpha, 5]
        # t2 = n × t1, as dem._kernels.nscd._tangents forms it (the same rounding).
        bx = ny * az - nz * ay
        by = nz * ax - nx * az
        bz = nx * ay - ny * ax
        r_i = body[i, 6]
        dvx, dvy, dvz = body[i, 0], body[i, 1], body[i, 2]
        ox, oy, oz = r_i * body[i, 3], r_i * body[i, 4], r_i * body[i, 5]
        if j >= 0:
            r_j = body[j, 6]
            dvx -= body[j, 0]
            dvy -= body[j, 1]
            dvz -= body[j, 2]
            ox += r_j * body[j, 3]
            oy += r_j * body[j, 4]
            oz += r_j * body[j, 5]
        elif j == PUNCH:
            dvx -= punch_velocity[0]
            dvy -= punch_velocity[1]
            dvz -= punch_velocity[2]
        u_n = dvx * nx + dvy * ny + dvz * nz
        u_1 = dvx * ax + dvy * ay + dvz * az - (ox * bx + oy * by + oz * bz)
        u_2 = dvx * bx + dvy * by + dvz * bz + (ox * ax + oy * ay + oz * az)
        rn_old = impulse[alpha, 0]
        r1_old = impulse[alpha, 1]
        r2_old = impulse[alpha, 2]
        mu = record[alpha, 7]
        # The exact local solution in increment form (module docstring): the unconstrained
        # r = r_old − W⁻¹ (u + shift e_n), then the cone; no division, and no square root
        # unless the contact slips.
        rn = rn_old - (u_n + record[alpha, 6]) * record[alpha, 8]
        if rn <= 0.0:
            rn = 0.0
            r1 = 0.0
            r2 = 0.0
            code = STATUS_NO_CONTACT
        else:
            limit = mu * rn
            inv_wt = record[alpha, 9]
            r1 = r1_old - u_1 * inv_wt
            r2 = r2_old - u_2 * inv_wt
            stick = r1 * r1 + r2 * r2
            if stick <= limit * limit:
                code = STATUS_STICK
            else:
                scale = limit / math.sqrt(stick)
                r1 = scale * r1
                r2 = scale * r2
                code = STATUS_SLIP
        if relaxation is not None and relaxation != 1.0:
            rn, r1, r2, code = _project_cone_3d(
                relaxation * rn + (1.0 - relaxation) * rn_old,
                relaxation * r1 + (1.0 - relaxation) * r1_old,
                relaxation * r2 + (1.0 - relaxation) * r2_old,
                mu,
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
        qx = d_1 * bx - d_2 * ax
        qy = d_1 * by - d_2 * ay
        qz = d_1 * bz - d_2 * az
        m_i = body[i, 7]
        s_i = r_i * body[i, 8]
        body[i, 0] += m_i * px
        body[i, 1] += m_i * py
        body[i, 2] += m_i * pz
        body[i, 3] -= s_i * qx
        body[i, 4] -= s_i * qy
        body[i, 5] -= s_i * qz
        if j >= 0:
            m_j = body[j, 7]
            s_j = body[j, 6] * body[j, 8]
            body[j, 0] -= m_j * px
            body[j, 1] -= m_j * py
            body[j, 2] -= m_j * pz
            body[j, 3] -= s_j * qx
            body[j, 4] -= s_j * qy
            body[j, 5] -= s_j * qz
    return change, size


@njit(**JIT)
def _compact_sweep_2d(record, index, body, punch_velocity, impulse, status, backward, relaxation):
    """One pass over the compact 2D contacts (backwards when ``backward``): the update of
    ``gauss_seidel._sweep_2d``, operation for operation; returns (Σ change², Σ size²)."""
    n = record.shape[0]
    change = 0.0
    size = 0.0
    for s in range(n):
        alpha = n - 1 - s if backward else s
        ahead = alpha - PREFETCH_AHEAD if backward else alpha + PREFETCH_AHEAD
        if 0 <= ahead < n:
            _prefetch(body, index[ahead, 0])
            if index[ahead, 1] >= 0:
                _prefetch(body, index[ahead, 1])
        i = index[alpha, 0]
        j = index[alpha, 1]
        nx = record[alpha, 0]
        ny = record[alpha, 1]
        r_i = body[i, 3]
        dvx = body[i, 0]
        dvy = body[i, 1]
        omega = r_i * body[i, 2]
        if j >= 0:
            r_j = body[j, 3]
            dvx -= body[j, 0]
            dvy -= body[j, 1]
            omega += r_j * body[j, 2]
        elif j == PUNCH:
            dvx -= punch_velocity[0]
            dvy -= punch_velocity[1]
        u_n = dvx * nx + dvy * ny
        u_t = -dvx * ny + dvy * nx - omega
        rn_old = impulse[alpha, 0]
        rt_old = impulse[alpha, 1]
        mu = record[alpha, 3]
        rn = rn_old - (u_n + record[alpha, 2]) * record[alpha, 4]
        if rn <= 0.0:
            rn = 0.0
            rt = 0.0
            code = STATUS_NO_CONTACT
        else:
            limit = mu * rn
            rt = rt_old - u_t * record[alpha, 5]
            if abs(rt) <= limit:
                code = STATUS_STICK
            else:
                rt = limit if rt > 0.0 else -limit
                code = STATUS_SLIP
        if relaxation is not None and relaxation != 1.0:
            rn, rt, code = _project_cone_2d(
                relaxation * rn + (1.0 - relaxation) * rn_old,
                relaxation * rt + (1.0 - relaxation) * rt_old,
                mu,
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
        body[i, 0] += body[i, 4] * px
        body[i, 1] += body[i, 4] * py
        body[i, 2] -= r_i * body[i, 5] * d_t
        if j >= 0:
            body[j, 0] -= body[j, 4] * px
            body[j, 1] -= body[j, 4] * py
            body[j, 2] -= body[j, 3] * body[j, 5] * d_t
    return change, size


@njit(**JIT)
def compact_sweep_until_change(
    record: np.ndarray,
    index: np.ndarray,
    body: np.ndarray,
    punch_velocity: np.ndarray,
    impulse: np.ndarray,
    status: np.ndarray,
    symmetric: bool,
    relaxation: float | None,
    tolerance: float,
    max_iterations: int,
) -> tuple[int, float]:
    """:func:`dem._kernels.gauss_seidel.sweep_until_change` over the compact copy: the
    contacts in their rows' order (backwards on even sweeps when ``symmetric``), relaxed
    by ``relaxation`` (None: compiled without it), until the relative change of a sweep
    is ≤ ``tolerance`` or after ``max_iterations`` sweeps; ``body``'s velocities and spins,
    ``impulse`` [N·s] and ``status`` updated in place. Returns (sweeps, e_last)."""
    three = impulse.shape[1] == 3
    error = math.inf
    for sweep in range(1, max_iterations + 1):
        backward = symmetric and sweep % 2 == 0
        if three:
            change, size = _compact_sweep_3d(
                record, index, body, punch_velocity, impulse, status, backward, relaxation
            )
        else:
            change, size = _compact_sweep_2d(
                record, index, body, punch_velocity, impulse, status, backward, relaxation
            )
        error = math.sqrt(change / size) if size > 0.0 else 0.0
        if error <= tolerance:
            return sweep, error
    return max_iterations, error
