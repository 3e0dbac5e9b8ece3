"""The scalar twins of the local solvers (dem._kernels.coulomb, "scalar twins").

The FCLIB sweep kernels on d×d blocks call ``diagonal_exact_2d``, ``diagonal_exact_3d``,
``exact_2d`` and ``block_3d`` instead of the array solvers, promising the same
floating-point operations in the same order. Checked here on random inputs: the same bits
as :func:`solve_diagonal_exact`, :func:`solve_2d_exact` and :func:`solve_block` (with the
same iteration count), every case (no contact, stick, slip) drawn; and, independently of
the array solvers, ``block_3d``'s answer satisfies the Coulomb law: the natural map
r = proj_K(r − ρ(u + μ‖u_t‖ e_n)) with the cone projection written out in numpy here.

Tolerance of the law check: the iteration stops when its step is ≤ 1e-13 of
max(|r|, ρ|b|); on these blocks (condition number ≤ ~10) the remaining error is at most
~100 such steps, so 1e-9 of that scale bounds the residual (as tests/test_coulomb.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from dem._kernels.coulomb import (
    STATUS_NO_CONTACT,
    STATUS_SLIP,
    STATUS_STICK,
    block_3d,
    diagonal_exact_2d,
    diagonal_exact_3d,
    exact_2d,
    solve_2d_exact,
    solve_block,
    solve_diagonal_exact,
)


def random_block(rng, dim: int, coupling: float, asymmetry: float) -> np.ndarray:
    """Positive definite: sphere-like diagonal (w_t = 3 w_n), coupling, a little asymmetry."""
    w_n = 10.0 ** rng.uniform(-2, 2)
    basis = rng.normal(size=(dim, dim))
    block = np.diag([w_n] + [3.0 * w_n] * (dim - 1)) + coupling * w_n * (basis @ basis.T) / dim
    return block + asymmetry * w_n * rng.normal(size=(dim, dim))


def cone_projection(tau: np.ndarray, mu: float) -> np.ndarray:
    """Euclidean projection on {‖r_t‖ ≤ μ r_n}, in numpy (not the kernel's)."""
    normal, tangent = tau[0], tau[1:]
    norm_t = float(np.linalg.norm(tangent))
    if normal >= 0.0 and norm_t <= mu * normal:
        return tau.copy()
    if mu * norm_t <= -normal:
        return np.zeros_like(tau)
    r_n = (normal + mu * norm_t) / (1.0 + mu * mu)
    return np.concatenate([[r_n], mu * r_n * tangent / norm_t])


@pytest.mark.parametrize("dim", [2, 3])
def test_diagonal_twins_are_solve_diagonal_exact_bitwise(dim):
    rng = np.random.default_rng(11 + dim)
    statuses = set()
    for _ in range(3000):
        w_n = 10.0 ** rng.uniform(-3, 3)
        w_t = w_n * rng.uniform(1.0, 4.0)
        mu = rng.choice([0.0, rng.uniform(0.0, 1.5)])
        b = rng.normal(size=dim) * 10.0 ** rng.uniform(-3, 3)
        expected = np.empty(dim)
        statuses.add(solve_diagonal_exact(b, w_n, w_t, mu, expected))
        if dim == 2:
            got = diagonal_exact_2d(b[0], b[1], w_n, w_t, mu)
        else:
            got = diagonal_exact_3d(b[0], b[1], b[2], w_n, w_t, mu)
        assert np.array_equal(np.array(got), expected), (b, w_n, w_t, mu)
    assert statuses == {STATUS_NO_CONTACT, STATUS_STICK, STATUS_SLIP}


def test_exact_2d_is_solve_2d_exact_bitwise():
    rng = np.random.default_rng(5)
    statuses = set()
    for _ in range(3000):
        # Strong coupling now and then, so that the no-case-fits outcome (−1) is drawn too.
        W = random_block(rng, 2, coupling=rng.choice([0.5, 3.0]), asymmetry=1e-3)
        mu = rng.uniform(0.0, 1.5)
        b = rng.normal(size=2) * 10.0 ** rng.uniform(-2, 2)
        expected = np.full(2, np.nan)
        status = solve_2d_exact(b, W, mu, expected)
        r_n, r_t, got_status = exact_2d(b[0], b[1], W[0, 0], W[0, 1], W[1, 0], W[1, 1], mu)
        assert got_status == status
        statuses.add(status)
        if status >= 0:
            assert np.array_equal(np.array([r_n, r_t]), expected)
    assert {STATUS_NO_CONTACT, STATUS_STICK, STATUS_SLIP} <= statuses


def test_block_3d_is_solve_block_bitwise_and_solves_the_law():
    rng = np.random.default_rng(17)
    n = 400
    blocks = np.array([random_block(rng, 3, coupling=0.5, asymmetry=1e-3) for _ in range(n)])
    inverses = np.linalg.inv(blocks)
    outcomes = {"closed": 0, "iterated": 0, "capped": 0}
    for alpha in range(n):
        W = blocks[alpha]
        mu = rng.uniform(0.0, 1.0)
        rho = 1.0 / np.linalg.eigvalsh(0.5 * (W + W.T))[-1]
        b = rng.normal(size=3) * 10.0 ** rng.uniform(-2, 2)
        start = rng.normal(size=3) * rng.choice([0.0, 1.0]) * np.abs(b).max() * rho
        for tolerance, cap in ((1e-13, 100_000), (1e-3, 1000), (1e-13, 2)):
            expected = start.copy()
            taken = solve_block(
                b, W, inverses[alpha], mu, rho, expected, np.empty(3), np.empty(3), tolerance, cap
            )
            *got, got_taken = block_3d(b[0], b[1], b[2], blocks, inverses, alpha, mu, rho,
                                       *start, tolerance, cap)  # fmt: skip
            assert got_taken == taken
            assert np.array_equal(np.array(got), expected), (alpha, tolerance, cap)
            outcomes["closed" if taken == 0 else ("capped" if taken < 0 else "iterated")] += 1
        # The converged answer solves the local law (independently of solve_block).
        *r, taken = block_3d(b[0], b[1], b[2], blocks, inverses, alpha, mu, rho, *start,
                             1e-13, 100_000)  # fmt: skip
        assert taken >= 0
        r = np.array(r)
        u = b + W @ r
        tau = r - rho * (u + mu * np.linalg.norm(u[1:]) * np.eye(3)[0])
        scale = max(np.abs(r).max(), rho * np.abs(b).max())
        np.testing.assert_allclose(cone_projection(tau, mu), r, rtol=0.0, atol=1e-9 * scale)
    assert all(count > 0 for count in outcomes.values()), outcomes
