"""Nonsmooth Gauss–Seidel (NSGS) with the bipotential local law, on problems in Delassus form.

The problem (FCLIB "local" form, :class:`dem.fclib.Problem`): find u, r ∈ R^{d·nc} with

    u = W r + q,   K_μ ∋ r ⟂ u + μ‖u_t‖ e_n ∈ K_μ*   (contact by contact)

which is Coulomb's law with Signorini's condition in the bipotential form of de Saxcé and
Feng (1998, https://doi.org/10.1016/S0895-7177(98)00119-8). Gauss–Seidel sweeps visit the
contacts in order; for contact α, with the current impulses of all the others,

    b = q_α + Σ_{β≠α} W_αβ r_β,    then solve  u_α = b + W_αα r_α  under the law.

Local solver (:mod:`dem._kernels.coulomb`), chosen per contact from its diagonal block:

* W_αα = diag(w_n, w_t, …, w_t) (spheres on planes, 2D discs): closed form
  (:func:`~dem._kernels.coulomb.solve_diagonal_exact`);
* any other 2×2 block: closed form by cases (:func:`~dem._kernels.coulomb.solve_2d_exact`);
* any other 3×3 block: no contact (b_n ≥ 0 gives r = 0) and stick (r = −W_αα⁻¹ b in the
  cone) in closed form, and slip by the predictor–corrector of the paper's eq. (3),

      τ = r − ρ [u + μ‖u_t‖ e_n],   r = proj(τ, K_μ),   u = b + W_αα r,

  with one scalar ρ = 1/λ_max(½(W_αα + W_ααᵀ)) per contact (computed once; < 2/λ_max,
  the bound for a contraction on stick states), iterated from the current r_α until its
  step is 0.1·min(max(e, tol), 1e-2) of the impulse scale, e the last relative error
  measured. A single pass with ρ = 1/W_nn instead would not converge: sphere blocks have
  λ_max ≈ 3.5 W_nn.

No contact and stick are fixed points of the predictor–corrector for every ρ > 0, so
solving them in closed form changes only the cost, not the law. Slip in 3D has no closed
form for a general block, hence the iteration there.

Convergence is measured as Siconos 4.4 does (``fc3d_compute_error``, ``fc2d_compute_error``):
the natural-map residual with ρ = 1,

    error = ‖r − proj_K(r − (u + μ‖u_t‖ e_n))‖₂ / max(‖q‖₂, ‖r‖₂, ‖u‖₂),   u = W r + q,

the projection taken contact by contact and u recomputed from r, every ``check_every``
sweeps (default: every sweep) and after the last one. The residual adds impulses and
velocities as Siconos does, so on a badly scaled W (max |W| = 2e-5 in
``LMGC_100_PR_PerioBox``) it is dominated by one of the two.

The default sweep (``check_every`` = 1) walks W in d×d blocks with the check fused into
it and the local solvers on scalars
(:func:`dem._kernels.nsgs.sweep_blocks_until_natural_map`): the same arithmetic as the
CSR kernel, in a third of its time on the 3D problems (docs/performance.md, FCLIB).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from dem._kernels import nsgs as kernels
from dem.errors import InputError
from dem.fclib import Problem, load

__all__ = [
    "PreparedProblem",
    "Solution",
    "format_report",
    "prepare",
    "relative_error",
    "report",
    "solve",
    "warm_up",
]

# Local solves stop at this fraction of the current global error (never looser than 1e-3,
# never tighter than a tenth of tol): tighter would only cost, since the next sweep restarts
# each local iteration from where the last one stopped.
_LOCAL_TOLERANCE = 0.1
# Relative size below which off-diagonal entries, and the difference of the two tangential
# diagonal entries, count as zero (about 50 ulp): the diagonal block's closed form then
# differs from the exact one by that much.
_DIAGONAL_TOLERANCE = 1e-14
# Sweeps per kernel call are sized to about this many matrix-entry visits (about 0.1 s), so
# that Ctrl-C is handled between calls.
_CHUNK_VISITS = 20_000_000


class Solution(NamedTuple):
    """Result of :func:`solve`.

    Attributes
    ----------
    r : (d·nc,) float64
        Local impulses, contact by contact, normal first [impulse].
    u : (d·nc,) float64
        Local velocities u = W r + q at that r [velocity].
    iterations : int
        Gauss–Seidel sweeps done.
    error : float
        Relative natural-map error at r (module docstring).
    converged : bool
        ``error ≤ tol``.
    """

    r: np.ndarray
    u: np.ndarray
    iterations: int
    error: float
    converged: bool


class PreparedProblem(NamedTuple):
    """A :class:`~dem.fclib.Problem` validated once and set up for :func:`solve`.

    Holds W as CSR arrays and in block-sparse rows of d×d blocks (``block_indptr``,
    ``block_indices``, ``block_data``, :mod:`dem._kernels.nsgs`; the sweeps walk these,
    the separate checks of ``check_every`` > 1 the CSR), q, μ, each contact's diagonal
    block, its inverse, local solver and step ρ (module docstring), ‖q‖ and the work
    buffers of a solve: solving the same problem again (other tolerances, starts or
    options) then costs the sweeps only, as Siconos's driver does on a matrix already in
    its storage.
    """

    name: str
    dim: int
    indptr: np.ndarray
    indices: np.ndarray
    data: np.ndarray
    q: np.ndarray
    mu: np.ndarray
    blocks: np.ndarray
    inverse_blocks: np.ndarray
    local_kind: np.ndarray
    rho: np.ndarray
    norm_q: float
    work: np.ndarray
    block_indptr: np.ndarray
    block_indices: np.ndarray
    block_data: np.ndarray
    r_old: np.ndarray


def prepare(problem: Problem) -> PreparedProblem:
    """Validate ``problem`` and set up its local solvers once (see :func:`solve`).

    Raises
    ------
    InputError
        As :func:`solve`.
    """
    dim, W, q, mu = _checked_problem(problem)
    indptr = W.indptr.astype(np.int64)
    indices = W.indices.astype(np.int64)
    data = np.ascontiguousarray(W.data, dtype=np.float64)
    blocks, inverse_blocks, local_kind, rho = _local_setup(indptr, indices, data, dim, mu)
    # d×d blocks with their entries contiguous, one column index a block (scipy keeps the
    # blocks of a row in column order: the order of the CSR row, so the same sums).
    bsr = sp.bsr_matrix(W, blocksize=(dim, dim))
    bsr.sort_indices()
    return PreparedProblem(
        str(getattr(problem, "name", "")), dim, indptr, indices, data, q, mu, blocks,
        inverse_blocks, local_kind, rho, float(np.linalg.norm(q)), np.empty(dim),
        bsr.indptr.astype(np.int64), bsr.indices.astype(np.int64),
        np.ascontiguousarray(bsr.data, dtype=np.float64).reshape(-1), np.empty(q.shape[0]),
    )  # fmt: skip


def solve(
    problem: Problem | PreparedProblem,
    tol: float = 1e-4,
    max_iter: int = 10000,
    r0: np.ndarray | None = None,
    *,
    omega: float = 1.0,
    check_every: int = 1,
    local_max_iter: int = 1000,
) -> Solution:
    """Solve u = W r + q with Coulomb friction by NSGS and the bipotential local law.

    Parameters
    ----------
    problem : Problem or PreparedProblem
        d, W (d·nc × d·nc, sparse or dense), q (d·nc,), μ (nc,). Every diagonal block
        W_αα must have a positive definite symmetric part. A :func:`prepare`-d problem
        is not validated nor set up again (its scratch buffers are reused; the returned
        ``r`` and ``u`` are new arrays).
    tol : float
        Stop when the relative error (module docstring, as Siconos 4.4) is ≤ ``tol``.
    max_iter : int
        At most this many sweeps; the error is always measured after the last one.
    r0 : (d·nc,) float64, optional
        Warm start (default zero).
    omega : float
        Relaxation of each contact's update, r_α ← ω r_α^new + (1 − ω) r_α^old, in (0, 2).
        The default 1 is plain NSGS. On the bundled FCLIB problems (benchmarks/RESULTS.md)
        ω = 0.9 damps the cycling of plain NSGS on ``OneObject-i100000-499`` (which it
        then solves) at the price of 10–30 % more sweeps elsewhere; ω = 1.2 saves 20–40 %
        of the sweeps on most problems but then ``RockPile_tob1`` stalls. Over-relaxed
        iterates may leave the cone; the error is measured on them all the same.
    check_every : int
        Measure the error every this many sweeps. 1 (default): each check is fused into
        the next sweep's pass over W (the same error, at an extra multiply-add a matrix
        entry), W walked in d×d blocks
        (:func:`dem._kernels.nsgs.sweep_blocks_until_natural_map`); more: a separate pass
        over W every ``check_every`` sweeps, W walked in CSR
        (:func:`dem._kernels.nsgs.sweep_until_natural_map`).
    local_max_iter : int
        Cap on the predictor–corrector iterations of one local slip solve.

    Returns
    -------
    Solution
        r, u = W r + q, sweeps, error and ``error ≤ tol``. When the cap is reached the
        last iterate is returned with ``converged=False``.

    Raises
    ------
    InputError
        On inconsistent sizes, non-finite values, μ < 0, a diagonal block that is not
        positive definite, or out-of-range options.
    """
    prepared = problem if isinstance(problem, PreparedProblem) else prepare(problem)
    (_, dim, indptr, indices, data, q, mu, blocks, inverse_blocks, local_kind, rho, norm_q,
     work, block_indptr, block_indices, block_data, r_old) = prepared  # fmt: skip
    m = q.shape[0]
    # The option checks written out (a small solve is a few tens of µs: every call counts).
    if not (type(tol) is float and 0.0 < tol < math.inf):
        tol = _positive_finite("tol", tol)
    if not (type(max_iter) is int and max_iter >= 0):
        max_iter = _integer("max_iter", max_iter, 0)
    if not (type(check_every) is int and check_every >= 1):
        check_every = _integer("check_every", check_every, 1)
    if not (type(local_max_iter) is int and local_max_iter >= 1):
        local_max_iter = _integer("local_max_iter", local_max_iter, 1)
    if not (isinstance(omega, _REALS) and 0.0 < omega < 2.0):
        raise InputError("omega", omega, "must be in (0, 2)")
    u = np.empty(m)  # returned: a fresh array, not a buffer of the prepared problem
    if r0 is None:
        r = np.zeros(m)
    else:
        r = np.array(r0, dtype=np.float64, copy=True).reshape(-1)
        if r.shape != (m,) or not np.all(np.isfinite(r)):
            raise InputError("r0", np.shape(r0), f"must be {m} finite values")

    omega = float(omega)
    chunk = max(1, _CHUNK_VISITS // (data.shape[0] + m))
    if check_every == 1:
        # The first call measures the start's error itself (error −1: unknown), so a
        # small problem is one kernel call.
        sweeps, error = 0, -1.0
        while sweeps == 0 and error < 0.0 or error > tol and sweeps < max_iter:
            taken, error, _capped = kernels.sweep_blocks_until_natural_map(
                block_indptr, block_indices, block_data, q, mu,
                dim, blocks, inverse_blocks, local_kind, rho, r, u, r_old, tol,
                min(chunk, max_iter - sweeps), norm_q, omega, _LOCAL_TOLERANCE,
                local_max_iter, error,
            )  # fmt: skip
            sweeps += taken
    else:
        residual, norm_r, norm_u = kernels.natural_map_error(
            indptr, indices, data, q, mu, dim, r, u, work
        )
        error = _relative(residual, norm_q, norm_r, norm_u)
        sweeps = 0
        chunk = max(check_every, chunk - chunk % check_every)
        while error > tol and sweeps < max_iter:
            taken, error, _capped = kernels.sweep_until_natural_map(
                indptr, indices, data, q, mu, dim, blocks, inverse_blocks, local_kind, rho,
                r, u, tol, min(chunk, max_iter - sweeps), check_every, norm_q, omega,
                _LOCAL_TOLERANCE, local_max_iter, error,
            )  # fmt: skip
            sweeps += taken
    return Solution(r=r, u=u, iterations=sweeps, error=float(error), converged=bool(error <= tol))


def relative_error(problem: Problem, r: np.ndarray) -> float:
    """The relative natural-map error of impulses ``r`` (module docstring), as :func:`solve` measures it."""
    dim, W, q, mu = _checked_problem(problem)
    r = np.ascontiguousarray(r, dtype=np.float64).reshape(-1)
    if r.shape != q.shape:
        raise InputError("r", r.shape, f"must have {q.shape[0]} entries")
    u = np.empty_like(q)
    residual, norm_r, norm_u = kernels.natural_map_error(
        W.indptr.astype(np.int64),
        W.indices.astype(np.int64),
        np.ascontiguousarray(W.data, dtype=np.float64),
        q,
        mu,
        dim,
        r,
        u,
        np.empty(dim),
    )
    return _relative(residual, float(np.linalg.norm(q)), norm_r, norm_u)


def report(
    paths: Iterable[str | Path],
    tol: float = 1e-4,
    max_iter: int = 10000,
    *,
    omega: float = 1.0,
) -> list[dict]:
    """Solve each FCLIB file from r = 0 and tabulate the outcome (``demfem fclib``).

    The kernels are compiled (or loaded from numba's cache) on a tiny problem first, so
    the times are solve times only.

    Parameters
    ----------
    paths : iterable of str or Path
        FCLIB HDF5 files (:func:`dem.fclib.load`).
    tol, max_iter, omega
        As :func:`solve`.

    Returns
    -------
    list of dict
        One per file, keys ``name`` (file stem), ``dim``, ``contacts``, ``iterations``
        (sweeps), ``setup`` (wall time of :func:`prepare`: validation and local set-up
        [s]), ``time`` (wall time of :func:`solve` on the prepared problem [s]),
        ``error`` (relative), and ``converged``.

    Raises
    ------
    InputError
        For an unreadable file (see :func:`dem.fclib.load`) or a bad option.
    """
    warm_up()
    rows = []
    for path in paths:
        problem = load(path)
        start = time.perf_counter()
        prepared = prepare(problem)
        setup = time.perf_counter() - start
        start = time.perf_counter()
        solution = solve(prepared, tol=tol, max_iter=max_iter, omega=omega)
        elapsed = time.perf_counter() - start
        rows.append(
            {
                "name": problem.name,
                "dim": problem.dim,
                "contacts": problem.n_contacts,
                "iterations": solution.iterations,
                "setup": setup,
                "time": elapsed,
                "error": solution.error,
                "converged": solution.converged,
            }
        )
    return rows


def format_report(rows: Sequence[dict]) -> str:
    """A fixed-width text table of :func:`report` rows (one line each, plus a header); the
    set-up time is left out (the solve's ``time`` is the sweeps on the prepared problem)."""
    width = max([len("file")] + [len(str(row["name"])) for row in rows])
    header = (
        f"{'file':<{width}}  {'d':>1}  {'contacts':>8}  {'iterations':>10}  "
        f"{'time [s]':>9}  {'error':>8}  converged"
    )
    lines = [header, "-" * len(header)]
    for row in rows:
        lines.append(
            f"{row['name']:<{width}}  {row['dim']:>1d}  {row['contacts']:>8d}  "
            f"{row['iterations']:>10d}  {row['time']:>9.4f}  {row['error']:>8.1e}  "
            f"{'yes' if row['converged'] else 'NO':>9}"
        )
    return "\n".join(lines)


def _checked_problem(problem: Problem) -> tuple[int, sp.csr_matrix, np.ndarray, np.ndarray]:
    """dim, canonical CSR W, q and μ of ``problem``, after checking sizes and values."""
    for field in ("dim", "W", "q", "mu"):
        if not hasattr(problem, field):
            raise InputError(f"problem.{field}", None, "missing: expected a dem.fclib.Problem")
    dim = problem.dim
    if dim not in (2, 3):
        raise InputError("problem.dim", dim, "must be 2 or 3")
    q = np.ascontiguousarray(problem.q, dtype=np.float64)
    mu = np.ascontiguousarray(problem.mu, dtype=np.float64)
    m = q.shape[0] if q.ndim == 1 else -1
    if m <= 0 or m % dim != 0:
        raise InputError(
            "problem.q", q.shape, f"must be a non-empty vector of d·nc entries (d = {dim})"
        )
    if mu.shape != (m // dim,):
        raise InputError("problem.mu", mu.shape, f"must have nc = {m // dim} entries")
    W = problem.W
    W = (
        sp.csr_matrix(W, dtype=np.float64)
        if sp.issparse(W)
        else sp.csr_matrix(np.asarray(W, float))
    )
    if W.shape != (m, m):
        raise InputError("problem.W", W.shape, f"must be {m}×{m}")
    if not W.has_canonical_format:
        W = W.copy()
        W.sum_duplicates()
    for name, values in (("problem.q", q), ("problem.mu", mu), ("problem.W", W.data)):
        if not np.all(np.isfinite(values)):
            raise InputError(name, "NaN or inf", "must be finite")
    if np.any(mu < 0.0):
        raise InputError("problem.mu", float(mu.min()), "must be ≥ 0")
    return dim, W, q, mu


def _local_setup(
    indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, dim: int, mu: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Diagonal blocks, their inverses, each contact's local solver and its step ρ."""
    n_contacts = mu.shape[0]
    blocks = np.empty((n_contacts, dim, dim))
    kernels.diagonal_blocks(indptr, indices, data, dim, blocks)
    symmetric = 0.5 * (blocks + blocks.transpose(0, 2, 1))
    eigenvalues = np.linalg.eigvalsh(symmetric)
    bad = np.flatnonzero(~(eigenvalues[:, 0] > 0.0))
    if bad.size:
        alpha = int(bad[0])
        raise InputError(
            "problem.W",
            f"contact {alpha}, λ_min = {eigenvalues[alpha, 0]:.3e}",
            f"the symmetric part of each diagonal block must be positive definite ({bad.size} are not)",
        )
    rho = 1.0 / eigenvalues[:, -1]
    scale = np.abs(blocks).max(axis=(1, 2))
    off_diagonal = np.abs(blocks * (1.0 - np.eye(dim))).max(axis=(1, 2))
    isotropic = np.abs(blocks[:, 1, 1] - blocks[:, -1, -1]) <= _DIAGONAL_TOLERANCE * scale
    diagonal = (off_diagonal <= _DIAGONAL_TOLERANCE * scale) & isotropic
    general = kernels.LOCAL_EXACT_2D if dim == 2 else kernels.LOCAL_ITERATED
    local_kind = np.where(diagonal, kernels.LOCAL_DIAGONAL, general).astype(np.int64)
    inverse_blocks = np.ascontiguousarray(np.linalg.inv(blocks))
    return blocks, inverse_blocks, local_kind, rho


def _relative(residual: float, norm_q: float, norm_r: float, norm_u: float) -> float:
    scale = max(norm_q, norm_r, norm_u)
    return residual / scale if scale > np.finfo(float).eps else residual


def _positive_finite(name: str, value: float) -> float:
    if not isinstance(value, _REALS) or not math.isfinite(value) or value <= 0.0:
        raise InputError(name, value, "must be a finite number > 0")
    return float(value)


_INTEGERS = (int, np.integer)
_REALS = (int, float)


def _integer(name: str, value: int, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, _INTEGERS) or value < minimum:
        raise InputError(name, value, f"must be an integer ≥ {minimum}")
    return int(value)


def warm_up() -> None:
    """Compile (or load from the cache) the kernels on a one-contact problem, both layouts."""
    for dim in (2, 3):
        W = sp.csr_matrix(np.diag([1.0] + [2.0] * (dim - 1)) + 0.1 * np.ones((dim, dim)))
        q = np.zeros(dim)
        q[0] = -1.0
        q[1] = 0.5
        problem = Problem("warm-up", "", dim, W, q, np.array([0.3]))
        solve(problem, tol=1e-12, max_iter=3)  # the block kernel (fused checks)
        solve(problem, tol=1e-12, max_iter=3, check_every=2)  # the CSR kernel
