"""Linear solvers for the heat model: a sparse direct factorisation, or AMG-preconditioned CG.

Every system the heat model solves is symmetric positive definite (capacity/Δt + θ·
conduction, both SPD once imposed temperatures are eliminated), and for a fixed time step
the matrix does not change: the direct solver factorises it once (SuperLU, minimum-degree
ordering of S + Sᵀ in symmetric mode without pivoting, which SPD matrices do not need;
ENVIRONMENT.md saw ``MMD_AT_PLUS_A`` hang on a 50k-unknown matrix, presumably with the
default partial pivoting — without it, it beat COLAMD on every mesh tried here) and the
iterative solver builds its smoothed-aggregation hierarchy once (pyamg); then each step
costs a pair of triangular solves or a few CG iterations.

``method="auto"`` takes the direct solver up to :data:`DIRECT_LIMIT` unknowns for a
matrix solved at every time step, :data:`SINGLE_SOLVE_LIMIT` for one solved once (by
dimension: fill-in grows like n^1.5 in 2D and n² in 3D), and CG beyond.

CG stops when ‖b − S x‖₂ ≤ tolerance·‖b‖₂ (scipy's criterion, with ``atol = 0``): the
energy ledger's bound on the heat CG leaves unaccounted for rests on exactly this.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from cases.errors import InputError

__all__ = ["DIRECT_LIMIT", "SINGLE_SOLVE_LIMIT", "LinearSolver", "SolverOptions"]

#: Largest number of unknowns ``method="auto"`` gives the direct solver, by dimension of
#: the mesh, from benchmarks/RESULTS.md (FEM section; backward Euler steps of P1/P2). 2D:
#: at 10⁶ unknowns SuperLU factorises in 17–25 s into 1.7–2.1 GB, then steps in 0.22–0.25 s
#: against AMG-CG's 2.8–5 s — direct pays after ~10 steps. 3D fill grows like n²: at
#: 3.6·10⁴ P1 takes 3–4.5 s to factorise and steps in 0.027 s against CG's 0.06 s (pays
#: after ~100 steps), P2 22–30 s for 0.065 s against 0.13 s (~400 steps); at 1.2·10⁵ P1,
#: 64 s and 2.2 GB for 0.17 s against 0.26 s (~700 steps). Hence 2·10⁴ in 3D (P2 at
#: 1.6·10⁴: 2.8 s, pays after ~70 steps), well below the issue's "~10⁵".
DIRECT_LIMIT = {1: 10**7, 2: 1_500_000, 3: 20_000}
#: The same for a matrix solved once (a steady state): nothing amortises the factorisation,
#: and AMG-CG's set-up plus one solve is cheaper from ~5·10⁴ unknowns in 2D (0.2 s against
#: 0.35 s at 6.6·10⁴) and ~5·10³ in 3D (P2 at 1.6·10⁴: 0.1 s against 2.8 s).
SINGLE_SOLVE_LIMIT = {1: 10**6, 2: 50_000, 3: 5_000}

_METHODS = ("auto", "direct", "cg")


@dataclass(frozen=True)
class SolverOptions:
    """How to solve the linear systems.

    Attributes
    ----------
    method : str
        ``"direct"`` (SuperLU, factorised once), ``"cg"`` (conjugate gradients with a
        smoothed-aggregation AMG V-cycle as preconditioner) or ``"auto"`` (direct up to
        :data:`DIRECT_LIMIT` unknowns, CG beyond).
    tolerance : float
        CG's relative residual ‖r‖₂/‖b‖₂ at which it stops.
    max_iterations : int
        CG iteration cap; reaching it raises ``RuntimeError`` (never a silent stop).
    """

    method: str = "auto"
    tolerance: float = 1e-10
    max_iterations: int = 1000

    def __post_init__(self) -> None:
        if self.method not in _METHODS:
            raise InputError("solver.method", self.method, f"must be one of {', '.join(_METHODS)}")
        if not 0 < self.tolerance < 1:
            raise InputError("solver.tolerance", self.tolerance, "must be in (0, 1)")
        if self.max_iterations < 1:
            raise InputError("solver.max_iterations", self.max_iterations, "must be ≥ 1")


class LinearSolver:
    """Solves S x = b for one SPD matrix S, prepared once.

    Parameters
    ----------
    matrix : sparse (n, n), SPD
    options : SolverOptions
    dim : int
        Dimension of the mesh (picks the ``auto`` limit).
    repeated : bool
        Whether the matrix will be solved many times (time steps: :data:`DIRECT_LIMIT`)
        or once (a steady state: :data:`SINGLE_SOLVE_LIMIT`), for ``auto``.

    Attributes
    ----------
    method : str                 ``"direct"`` or ``"cg"``, as chosen
    setup_time : float           factorisation or AMG set-up [s]
    iterations : int             CG iterations of the last solve (0 for direct)
    total_iterations : int
    factor_entries : int         non-zeros of L and U (direct; 0 for CG)
    """

    def __init__(
        self, matrix: sp.spmatrix, options: SolverOptions, dim: int, repeated: bool = True
    ) -> None:
        self.options = options
        size = matrix.shape[0]
        method = options.method
        if method == "auto":
            limits = DIRECT_LIMIT if repeated else SINGLE_SOLVE_LIMIT
            method = "direct" if size <= limits.get(dim, limits[3]) else "cg"
        self.method = method
        self.iterations = 0
        self.total_iterations = 0
        self.factor_entries = 0
        started = time.perf_counter()
        if size == 0:
            self._solve = lambda b, guess: np.zeros(0)
        elif method == "direct":
            # S is SPD: no pivoting is needed, and the symmetric minimum-degree ordering of
            # S + Sᵀ cuts the fill of the default COLAMD by 1.5–2× (2D P1/P2 punch and chain
            # meshes, 3D P1 and P2 cubes), with factorisations up to 2.5× faster.
            lu = spla.splu(
                sp.csc_matrix(matrix), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                options={"SymmetricMode": True},
            )  # fmt: skip
            self.factor_entries = lu.L.nnz + lu.U.nnz
            self._solve = lambda b, guess: lu.solve(b)
        else:
            import pyamg  # noqa: PLC0415 (only the iterative path needs it)

            self.matrix = sp.csr_matrix(matrix)
            hierarchy = pyamg.smoothed_aggregation_solver(self.matrix, symmetry="symmetric")
            self.preconditioner = hierarchy.aspreconditioner(cycle="V")
            self._solve = self._cg
        self.setup_time = time.perf_counter() - started

    def solve(self, rhs: np.ndarray, guess: np.ndarray | None = None) -> np.ndarray:
        """The solution of S x = ``rhs`` (n,); ``guess`` starts CG (ignored by the direct solver)."""
        return self._solve(rhs, guess)

    def _cg(self, rhs: np.ndarray, guess: np.ndarray | None) -> np.ndarray:
        count = 0

        def counter(_):
            nonlocal count
            count += 1

        solution, info = spla.cg(
            self.matrix,
            rhs,
            x0=guess,
            rtol=self.options.tolerance,
            atol=0.0,
            maxiter=self.options.max_iterations,
            M=self.preconditioner,
            callback=counter,
        )
        self.iterations = count
        self.total_iterations += count
        if info != 0:
            residual = np.linalg.norm(rhs - self.matrix @ solution) / max(
                np.linalg.norm(rhs), 1e-300
            )
            raise RuntimeError(
                f"CG did not reach the relative residual {self.options.tolerance:g} in "
                f"{self.options.max_iterations} iterations (reached {residual:.3g})"
            )
        return solution
