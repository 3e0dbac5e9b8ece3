"""Kernels of the nonsmooth Gauss–Seidel (NSGS) solver on a problem in Delassus form.

The problem is u = W r + q with W in CSR arrays (``indptr``, ``indices``, ``data``) or in
block-sparse rows of d×d blocks (``block_indptr``, ``block_indices``, ``block_data``: the
blocks of block row α are ``block_indptr[α]`` … ``block_indptr[α + 1] − 1``, block p in
column block ``block_indices[p]`` with its d² entries row by row at
``block_data[d²·p …]``), the unknowns ordered contact by contact, normal component
first, d = ``dim`` per contact.
Every kernel takes flat arrays and scalars and allocates nothing inside its loops; work
vectors are allocated once per call, outside them. :mod:`dem.nsgs` validates the input
and calls these.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dem._config import JIT
from dem._kernels.coulomb import (
    bipotential_local_iteration,
    block_3d,
    diagonal_exact_2d,
    diagonal_exact_3d,
    exact_2d,
    solve_2d_exact,
    solve_block,
    solve_diagonal_exact,
)

__all__ = [
    "LOCAL_DIAGONAL",
    "LOCAL_EXACT_2D",
    "LOCAL_ITERATED",
    "diagonal_blocks",
    "natural_map_error",
    "natural_map_error_blocks",
    "sweep_blocks_until_natural_map",
    "sweep_until_natural_map",
]

# How each contact's local problem is solved (an integer id per contact, STYLE rule 4).
#: W_αα = diag(w_n, w_t, …, w_t): closed form, :func:`solve_diagonal_exact`.
LOCAL_DIAGONAL = 0
#: Any 2×2 block: closed form by cases, :func:`solve_2d_exact`.
LOCAL_EXACT_2D = 1
#: Any block: no contact and stick in closed form, slip by the bipotential
#: predictor–corrector iterated to convergence (:func:`solve_block`).
LOCAL_ITERATED = 2


@njit(**JIT)
def diagonal_blocks(
    indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, dim: int, blocks: np.ndarray
) -> None:
    """Copy the diagonal d×d blocks W_αα of a CSR matrix into ``blocks`` (nc, d, d)."""
    n_contacts = blocks.shape[0]
    for alpha in range(n_contacts):
        start = alpha * dim
        for k in range(dim):
            for m in range(dim):
                blocks[alpha, k, m] = 0.0
            row = start + k
            for p in range(indptr[row], indptr[row + 1]):
                column = indices[p]
                if start <= column < start + dim:
                    blocks[alpha, k, column - start] += data[p]


@njit(**JIT)
def natural_map_error(
    indptr: np.ndarray,
    indices: np.ndarray,
    data: np.ndarray,
    q: np.ndarray,
    mu: np.ndarray,
    dim: int,
    r: np.ndarray,
    u: np.ndarray,
    work: np.ndarray,
) -> tuple[float, float, float]:
    """u = W r + q, and the natural-map residual of the bipotential law at (r, u).

    Returns (‖F(r)‖₂, ‖r‖₂, ‖u‖₂) with F contact by contact
    F_α = r_α − proj(r_α − (u_α + μ_α‖u_α,t‖ e_n), K_μα), the residual Siconos computes
    (``fc3d_compute_error``, ρ = 1). ``u`` (d·nc,) receives W r + q; ``work`` is (d,).
    """
    n_rows = q.shape[0]
    for row in range(n_rows):
        total = q[row]
        for p in range(indptr[row], indptr[row + 1]):
            total += data[p] * r[indices[p]]
        u[row] = total
    return _natural_map_residual(mu, dim, r, u, work)


@njit(**JIT)
def _natural_map_residual(
    mu: np.ndarray, dim: int, r: np.ndarray, u: np.ndarray, work: np.ndarray
) -> tuple[float, float, float]:
    """(‖F(r)‖₂, ‖r‖₂, ‖u‖₂) of :func:`natural_map_error` for a ``u`` = W r + q given."""
    residual = 0.0
    norm_r = 0.0
    norm_u = 0.0
    # Scalar code, no slices nor calls with array arguments a contact (each costs a
    # reference count): project_coulomb and tangential_norm written out, the same
    # operations in the same order.
    for alpha in range(u.shape[0] // dim):
        start = alpha * dim
        squares = 0.0
        for k in range(1, dim):
            squares += u[start + k] * u[start + k]
        m = mu[alpha]
        slide = m * math.sqrt(squares)
        tau_n = r[start] - (u[start] + slide)
        work[0] = tau_n
        squares = 0.0
        for k in range(1, dim):
            work[k] = r[start + k] - u[start + k]
            squares += work[k] * work[k]
        norm_t = math.sqrt(squares)
        if tau_n >= 0.0 and norm_t <= m * tau_n:
            pass  # inside the cone: proj = τ
        elif m * norm_t <= -tau_n:
            for k in range(dim):
                work[k] = 0.0
        else:
            r_n = (tau_n + m * norm_t) / (1.0 + m * m)
            scale = m * r_n / norm_t
            work[0] = r_n
            for k in range(1, dim):
                work[k] = scale * work[k]
        for k in range(dim):
            difference = r[start + k] - work[k]
            residual += difference * difference
            norm_r += r[start + k] * r[start + k]
            norm_u += u[start + k] * u[start + k]
    return math.sqrt(residual), math.sqrt(norm_r), math.sqrt(norm_u)


@njit(**JIT)
def sweep_until_natural_map(
    indptr: np.ndarray,
    indices: np.ndarray,
    data: np.ndarray,
    q: np.ndarray,
    mu: np.ndarray,
    dim: int,
    blocks: np.ndarray,
    inverse_blocks: np.ndarray,
    local_kind: np.ndarray,
    rho: np.ndarray,
    r: np.ndarray,
    u: np.ndarray,
    tolerance: float,
    n_sweeps: int,
    check_every: int,
    norm_q: float,
    omega: float,
    local_tolerance: float,
    local_max_iterations: int,
    start_error: float,
) -> tuple[int, float, int]:
    """Up to ``n_sweeps`` Gauss–Seidel sweeps over the contacts, stopping on the natural map.

    The stopping rule is the natural-map error of Siconos (below); the simulation's
    sweeps (:func:`dem._kernels.gauss_seidel.sweep_until_change`) stop on the relative
    change of the impulses instead, on bodies rather than on a Delassus matrix.

    A sweep visits the contacts in order. For contact α (rows s = d·α … s + d − 1)

        b = q_α + Σ_{β≠α} W_αβ r_β      (the CSR rows, skipping the columns of block α)

    then r_α solves the local problem u_α = b + W_αα r_α under the bipotential law, by the
    method of ``local_kind[α]``: LOCAL_DIAGONAL and LOCAL_EXACT_2D in closed form;
    LOCAL_ITERATED (:func:`solve_block`, ``inverse_blocks[α]`` = W_αα⁻¹) in closed form
    for no contact and stick, and for slip by the predictor–corrector with step
    ``rho[α]`` < 2/λ_max(W_αα), warm-started from the current r_α, until its step is at
    most ``local_tolerance``·min(max(e, ``tolerance``), 1e-2) relative (e the last
    relative error measured), at most ``local_max_iterations`` times. With ``omega`` ≠ 1
    the new r_α is relaxed: r_α ← ω r_α^new + (1 − ω) r_α^old.

    Every ``check_every`` sweeps, and after the last one, the relative error
    ‖F(r)‖ / max(‖q‖, ‖r‖, ‖u‖) (:func:`natural_map_error`) is measured with u = W r + q
    recomputed; the loop stops when it is ≤ ``tolerance``.

    **Fused check** (``check_every`` = 1): sweep k + 1 walks every row of W anyway, so it
    also sums u = W r^k + q from a copy of r^k (the same products in the same order as
    :func:`natural_map_error`: bitwise the same u and error); when that error is ≤
    ``tolerance`` the loop returns r^k (the copy) and counts k sweeps, the (k + 1)-th
    sweep's work discarded. A check then costs an extra multiply-add a matrix entry and
    a copy of r instead of a second pass over W (measured: the separate check was ~45 %
    of a solve on the five largest bundled problems). The local tolerance of a sweep then
    follows the error of the iterate two sweeps back (one sweep later than with separate
    checks): 3D iterated local solves stop at slightly other points, the closed forms
    (2D and diagonal blocks) are unaffected. ``r`` (d·nc,) holds the start
    and receives the result, ``u`` receives W r + q at the last check; ``blocks`` is
    (nc, d, d) from :func:`diagonal_blocks`. ``start_error`` is the relative error of the
    starting r (it sets the first local tolerance).

    Returns
    -------
    (sweeps, error, capped) : (int, float, int)
        Sweeps done, the last relative error measured, and how many local iterated
        solves hit ``local_max_iterations`` (summed over the sweeps).
    """
    n_contacts = mu.shape[0]
    b = np.empty(dim)
    r_new = np.empty(dim)
    work_u = np.empty(dim)
    work_tau = np.empty(dim)
    fused = check_every == 1
    r_old = np.empty(r.shape[0] if fused else 0)
    error = start_error
    capped = 0
    for sweep in range(1, n_sweeps + 1):
        # Local solves need not be tighter than the global error reached so far (the next
        # sweep restarts them from where they stopped); 1e-2 keeps early sweeps sensible.
        local_tol = local_tolerance * min(max(error, tolerance), 1e-2)
        if fused:
            r_old[:] = r
        for alpha in range(n_contacts):
            start = alpha * dim
            for k in range(dim):
                row = start + k
                total = q[row]
                if fused:
                    full = q[row]
                    for p in range(indptr[row], indptr[row + 1]):
                        column = indices[p]
                        full += data[p] * r_old[column]
                        if column < start or column >= start + dim:
                            total += data[p] * r[column]
                    u[row] = full
                else:
                    for p in range(indptr[row], indptr[row + 1]):
                        column = indices[p]
                        if column < start or column >= start + dim:
                            total += data[p] * r[column]
                b[k] = total
            for k in range(dim):
                r_new[k] = r[start + k]
            kind = local_kind[alpha]
            taken = 0
            if kind == LOCAL_DIAGONAL:
                solve_diagonal_exact(b, blocks[alpha, 0, 0], blocks[alpha, 1, 1], mu[alpha], r_new)
            elif kind == LOCAL_EXACT_2D:
                if solve_2d_exact(b, blocks[alpha], mu[alpha], r_new) < 0:
                    # No case fitted (round-off at a case boundary): iterate the law instead.
                    taken = bipotential_local_iteration(
                        b,
                        blocks[alpha],
                        mu[alpha],
                        rho[alpha],
                        r_new,
                        work_u,
                        work_tau,
                        local_tol,
                        local_max_iterations,
                    )
            else:
                taken = solve_block(
                    b,
                    blocks[alpha],
                    inverse_blocks[alpha],
                    mu[alpha],
                    rho[alpha],
                    r_new,
                    work_u,
                    work_tau,
                    local_tol,
                    local_max_iterations,
                )
            if taken < 0:
                capped += 1
            if omega != 1.0:
                for k in range(dim):
                    r[start + k] = omega * r_new[k] + (1.0 - omega) * r[start + k]
            else:
                for k in range(dim):
                    r[start + k] = r_new[k]
        if fused and sweep > 1:  # sweep 1 summed u of the start, whose error is known
            residual, norm_r, norm_u = _natural_map_residual(mu, dim, r_old, u, work_tau)
            scale = max(norm_q, max(norm_r, norm_u))
            error = residual / scale if scale > 2.220446049250313e-16 else residual
            if error <= tolerance:
                r[:] = r_old  # the checked iterate, r^(sweep−1); u is its W r + q
                return sweep - 1, error, capped
        if (not fused and sweep % check_every == 0) or sweep == n_sweeps:
            residual, norm_r, norm_u = natural_map_error(
                indptr, indices, data, q, mu, dim, r, u, work_tau
            )
            scale = max(norm_q, max(norm_r, norm_u))
            error = residual / scale if scale > 2.220446049250313e-16 else residual
            if error <= tolerance:
                return sweep, error, capped
    return n_sweeps, error, capped


@njit(**JIT)
def natural_map_error_blocks(
    block_indptr: np.ndarray,
    block_indices: np.ndarray,
    block_data: np.ndarray,
    q: np.ndarray,
    mu: np.ndarray,
    dim: int,
    r: np.ndarray,
    u: np.ndarray,
    work: np.ndarray,
) -> tuple[float, float, float]:
    """:func:`natural_map_error` with W in block-sparse rows (module docstring).

    Each row's products are summed block by block and, in a block, column by column: the
    order of a CSR row with sorted columns, so the same bits as :func:`natural_map_error`
    on the same matrix.
    """
    size = dim * dim
    for alpha in range(mu.shape[0]):
        for k in range(dim):
            row = alpha * dim + k
            total = q[row]
            for p in range(block_indptr[alpha], block_indptr[alpha + 1]):
                column = block_indices[p] * dim
                offset = p * size + k * dim
                for m in range(dim):
                    total += block_data[offset + m] * r[column + m]
            u[row] = total
    return _natural_map_residual(mu, dim, r, u, work)


@njit(**JIT)
def sweep_blocks_until_natural_map(
    block_indptr: np.ndarray,
    block_indices: np.ndarray,
    block_data: np.ndarray,
    q: np.ndarray,
    mu: np.ndarray,
    dim: int,
    blocks: np.ndarray,
    inverse_blocks: np.ndarray,
    local_kind: np.ndarray,
    rho: np.ndarray,
    r: np.ndarray,
    u: np.ndarray,
    r_old: np.ndarray,
    tolerance: float,
    n_sweeps: int,
    norm_q: float,
    omega: float,
    local_tolerance: float,
    local_max_iterations: int,
    start_error: float,
) -> tuple[int, float, int]:
    """:func:`sweep_until_natural_map` with the fused check, on W in block-sparse rows.

    The same sweeps, local solves and stopping rule as :func:`sweep_until_natural_map`
    with ``check_every`` = 1, and the same floating-point operations in the same order
    (the products block by block, the local solvers' scalar twins of
    :mod:`dem._kernels.coulomb`): the same bits, in about a third of the time on the 3D
    problems. The gain is the layout (one column index a block instead of one an entry,
    and no test of the diagonal block an entry) and scalar code for d = 2 and d = 3 (no
    array slice a contact). ``r_old`` (d·nc,) is scratch (the copy of the last iterate).
    A negative ``start_error`` means "not known": the kernel measures the start's error
    first (u = W r + q in ``u``) and returns 0 sweeps if it is ≤ ``tolerance`` already.
    """
    if dim == 3:
        return _sweeps_3d(
            block_indptr, block_indices, block_data, q, mu, blocks, inverse_blocks,
            local_kind, rho, r, u, r_old, tolerance, n_sweeps, norm_q, omega,
            local_tolerance, local_max_iterations, start_error,
        )  # fmt: skip
    return _sweeps_2d(
        block_indptr, block_indices, block_data, q, mu, blocks, inverse_blocks,
        local_kind, rho, r, u, r_old, tolerance, n_sweeps, norm_q, omega,
        local_tolerance, local_max_iterations, start_error,
    )  # fmt: skip


@njit(**JIT)
def _checked_error(mu, dim, r, u, work, norm_q):
    """The relative natural-map error of r for a u = W r + q given (:func:`_natural_map_residual`)."""
    residual, norm_r, norm_u = _natural_map_residual(mu, dim, r, u, work)
    scale = max(norm_q, max(norm_r, norm_u))
    return residual / scale if scale > 2.220446049250313e-16 else residual


@njit(**JIT)
def _sweeps_3d(
    block_indptr, block_indices, block_data, q, mu, blocks, inverse_blocks, local_kind, rho,
    r, u, r_old, tolerance, n_sweeps, norm_q, omega, local_tolerance, local_max_iterations,
    start_error,
):  # fmt: skip
    """:func:`sweep_blocks_until_natural_map` for d = 3."""
    work = np.empty(3)
    error = start_error
    capped = 0
    if error < 0.0:  # not known: measure it (one call for a whole small solve)
        residual, norm_r, norm_u = natural_map_error_blocks(
            block_indptr, block_indices, block_data, q, mu, 3, r, u, work
        )
        scale = max(norm_q, max(norm_r, norm_u))
        error = residual / scale if scale > 2.220446049250313e-16 else residual
        if error <= tolerance:
            return 0, error, capped
    for sweep in range(1, n_sweeps + 1):
        local_tol = local_tolerance * min(max(error, tolerance), 1e-2)
        r_old[:] = r
        for alpha in range(mu.shape[0]):
            s = 3 * alpha
            # b: the products of the other contacts' current impulses; f: u = W r_old + q,
            # every block (the fused check). Per row, block after block: a CSR row's order.
            b0, b1, b2 = q[s], q[s + 1], q[s + 2]
            f0, f1, f2 = b0, b1, b2
            for p in range(block_indptr[alpha], block_indptr[alpha + 1]):
                c = 3 * block_indices[p]
                o = 9 * p
                x0, x1, x2 = r_old[c], r_old[c + 1], r_old[c + 2]
                f0 += block_data[o] * x0
                f0 += block_data[o + 1] * x1
                f0 += block_data[o + 2] * x2
                f1 += block_data[o + 3] * x0
                f1 += block_data[o + 4] * x1
                f1 += block_data[o + 5] * x2
                f2 += block_data[o + 6] * x0
                f2 += block_data[o + 7] * x1
                f2 += block_data[o + 8] * x2
                if c != s:
                    y0, y1, y2 = r[c], r[c + 1], r[c + 2]
                    b0 += block_data[o] * y0
                    b0 += block_data[o + 1] * y1
                    b0 += block_data[o + 2] * y2
                    b1 += block_data[o + 3] * y0
                    b1 += block_data[o + 4] * y1
                    b1 += block_data[o + 5] * y2
                    b2 += block_data[o + 6] * y0
                    b2 += block_data[o + 7] * y1
                    b2 += block_data[o + 8] * y2
            u[s], u[s + 1], u[s + 2] = f0, f1, f2
            old0, old1, old2 = r[s], r[s + 1], r[s + 2]
            if local_kind[alpha] == LOCAL_DIAGONAL:
                n0, n1, n2 = diagonal_exact_3d(
                    b0, b1, b2, blocks[alpha, 0, 0], blocks[alpha, 1, 1], mu[alpha]
                )
            else:
                n0, n1, n2, taken = block_3d(
                    b0, b1, b2, blocks, inverse_blocks, alpha, mu[alpha], rho[alpha],
                    old0, old1, old2, local_tol, local_max_iterations,
                )  # fmt: skip
                if taken < 0:
                    capped += 1
            if omega != 1.0:
                n0 = omega * n0 + (1.0 - omega) * old0
                n1 = omega * n1 + (1.0 - omega) * old1
                n2 = omega * n2 + (1.0 - omega) * old2
            r[s], r[s + 1], r[s + 2] = n0, n1, n2
        if sweep > 1:  # sweep 1 summed u of the start, whose error is known
            error = _checked_error(mu, 3, r_old, u, work, norm_q)
            if error <= tolerance:
                r[:] = r_old  # the checked iterate, r^(sweep−1); u is its W r + q
                return sweep - 1, error, capped
        if sweep == n_sweeps:
            residual, norm_r, norm_u = natural_map_error_blocks(
                block_indptr, block_indices, block_data, q, mu, 3, r, u, work
            )
            scale = max(norm_q, max(norm_r, norm_u))
            error = residual / scale if scale > 2.220446049250313e-16 else residual
    return n_sweeps, error, capped


@njit(**JIT)
def _sweeps_2d(
    block_indptr, block_indices, block_data, q, mu, blocks, inverse_blocks, local_kind, rho,
    r, u, r_old, tolerance, n_sweeps, norm_q, omega, local_tolerance, local_max_iterations,
    start_error,
):  # fmt: skip
    """:func:`sweep_blocks_until_natural_map` for d = 2."""
    work = np.empty(2)
    b = np.empty(2)  # the array forms of the rare iterated local solves
    r_new = np.empty(2)
    work_tau = np.empty(2)
    error = start_error
    capped = 0
    if error < 0.0:  # not known: measure it (one call for a whole small solve)
        residual, norm_r, norm_u = natural_map_error_blocks(
            block_indptr, block_indices, block_data, q, mu, 2, r, u, work
        )
        scale = max(norm_q, max(norm_r, norm_u))
        error = residual / scale if scale > 2.220446049250313e-16 else residual
        if error <= tolerance:
            return 0, error, capped
    for sweep in range(1, n_sweeps + 1):
        local_tol = local_tolerance * min(max(error, tolerance), 1e-2)
        r_old[:] = r
        for alpha in range(mu.shape[0]):
            s = 2 * alpha
            b0, b1 = q[s], q[s + 1]
            f0, f1 = b0, b1
            for p in range(block_indptr[alpha], block_indptr[alpha + 1]):
                c = 2 * block_indices[p]
                o = 4 * p
                x0, x1 = r_old[c], r_old[c + 1]
                f0 += block_data[o] * x0
                f0 += block_data[o + 1] * x1
                f1 += block_data[o + 2] * x0
                f1 += block_data[o + 3] * x1
                if c != s:
                    y0, y1 = r[c], r[c + 1]
                    b0 += block_data[o] * y0
                    b0 += block_data[o + 1] * y1
                    b1 += block_data[o + 2] * y0
                    b1 += block_data[o + 3] * y1
            u[s], u[s + 1] = f0, f1
            old0, old1 = r[s], r[s + 1]
            kind = local_kind[alpha]
            status = 0
            if kind == LOCAL_DIAGONAL:
                n0, n1 = diagonal_exact_2d(
                    b0, b1, blocks[alpha, 0, 0], blocks[alpha, 1, 1], mu[alpha]
                )
            elif kind == LOCAL_EXACT_2D:
                n0, n1, status = exact_2d(
                    b0, b1, blocks[alpha, 0, 0], blocks[alpha, 0, 1], blocks[alpha, 1, 0],
                    blocks[alpha, 1, 1], mu[alpha],
                )  # fmt: skip
            else:
                status = -1
            if status < 0:
                # No closed-form case fitted (round-off at a case boundary), or the
                # iterated law asked for: iterate the law (arrays; rare, or a variant).
                b[0], b[1] = b0, b1
                r_new[0], r_new[1] = old0, old1
                if kind == LOCAL_EXACT_2D:
                    taken = bipotential_local_iteration(
                        b, blocks[alpha], mu[alpha], rho[alpha], r_new, work, work_tau,
                        local_tol, local_max_iterations,
                    )  # fmt: skip
                else:
                    taken = solve_block(
                        b, blocks[alpha], inverse_blocks[alpha], mu[alpha], rho[alpha], r_new,
                        work, work_tau, local_tol, local_max_iterations,
                    )  # fmt: skip
                if taken < 0:
                    capped += 1
                n0, n1 = r_new[0], r_new[1]
            if omega != 1.0:
                n0 = omega * n0 + (1.0 - omega) * old0
                n1 = omega * n1 + (1.0 - omega) * old1
            r[s], r[s + 1] = n0, n1
        if sweep > 1:
            error = _checked_error(mu, 2, r_old, u, work, norm_q)
            if error <= tolerance:
                r[:] = r_old
                return sweep - 1, error, capped
        if sweep == n_sweeps:
            residual, norm_r, norm_u = natural_map_error_blocks(
                block_indptr, block_indices, block_data, q, mu, 2, r, u, work
            )
            scale = max(norm_q, max(norm_r, norm_u))
            error = residual / scale if scale > 2.220446049250313e-16 else residual
    return n_sweeps, error, capped
