"""The FCLIB sweep with its error check fused into the next sweep (dem/_kernels/nsgs.py):
the same iterate, sweeps and error as a separate check after every sweep."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dem import nsgs
from dem._kernels import nsgs as kernels
from dem.fclib import load

DATA = Path(__file__).resolve().parent / "data" / "fclib"


def separate_checks(prepared, tol, max_iter=10_000):
    """NSGS one sweep a kernel call, the error measured by a separate pass after each."""
    p = prepared
    r = np.zeros(p.q.shape[0])
    u = np.empty_like(r)
    residual, norm_r, norm_u = kernels.natural_map_error(
        p.indptr, p.indices, p.data, p.q, p.mu, p.dim, r, u, p.work
    )
    error = residual / max(p.norm_q, norm_r, norm_u)
    sweeps = 0
    while error > tol and sweeps < max_iter:
        # check_every 2 with one sweep: the kernel's separate check after its last sweep.
        taken, error, _ = kernels.sweep_until_natural_map(
            p.indptr, p.indices, p.data, p.q, p.mu, p.dim, p.blocks, p.inverse_blocks,
            p.local_kind, p.rho, r, u, tol, 1, 2, p.norm_q, 1.0, 0.1, 1000, error,
        )  # fmt: skip
        sweeps += taken
    return r, u.copy(), sweeps, error


@pytest.mark.parametrize(
    "name", ["fc2d_FrictionContactProblem00727", "fc2d_granularflowonwall_00230_00206-condensed"]
)
def test_fused_check_is_the_separate_check_bitwise_with_closed_form_local_solves(name):
    prepared = nsgs.prepare(load(DATA / f"{name}.hdf5"))
    fused = nsgs.solve(prepared, tol=1e-6)
    r, u, sweeps, error = separate_checks(prepared, 1e-6)
    # 2D: every local solve is a closed form, which the local tolerance does not touch, so
    # the iterates are the same bits and the fused check stops on the same sweep.
    assert fused.converged and fused.iterations == sweeps
    assert np.array_equal(fused.r, r) and np.array_equal(fused.u, u)
    assert fused.error == error


def test_fused_check_reports_the_error_of_the_iterate_it_returns():
    problem = load(DATA / "KaplasTower-i1061-4.hdf5")  # 3D, iterated local solves
    prepared = nsgs.prepare(problem)
    fused = nsgs.solve(prepared, tol=1e-5)
    _, _, sweeps, _ = separate_checks(prepared, 1e-5)
    assert fused.converged
    # The returned u is W r + q of the returned r, and the error is that r's.
    W = problem.W
    # Round-off of a sum whose terms are as large as |W||r| + |q| (u cancels them).
    magnitude = abs(W) @ np.abs(fused.r) + np.abs(problem.q)
    assert np.all(np.abs(fused.u - (W @ fused.r + problem.q)) <= 1e-13 * magnitude.max())
    assert fused.error == pytest.approx(nsgs.relative_error(problem, fused.r), rel=1e-12)
    # The local tolerance follows the error one sweep later: other local stops, about the
    # same sweeps (measured 204 against 204 at 1e-4; a few per cent is the allowance).
    assert abs(fused.iterations - sweeps) <= max(3, 0.05 * sweeps)


def csr_and_block_sweeps(prepared, tol, n_sweeps, omega, local_kind=None, start=None):
    """The CSR kernel (fused check) and the block kernel from the same start: their outputs."""
    p = prepared
    kind = p.local_kind if local_kind is None else local_kind
    outputs = []
    for blocked in (False, True):
        r = np.zeros(p.q.shape[0]) if start is None else start.copy()
        u = np.empty_like(r)
        if blocked:
            out = kernels.sweep_blocks_until_natural_map(
                p.block_indptr, p.block_indices, p.block_data, p.q, p.mu, p.dim, p.blocks,
                p.inverse_blocks, kind, p.rho, r, u, p.r_old, tol, n_sweeps, p.norm_q, omega,
                0.1, 1000, 1.0,
            )  # fmt: skip
        else:
            out = kernels.sweep_until_natural_map(
                p.indptr, p.indices, p.data, p.q, p.mu, p.dim, p.blocks, p.inverse_blocks,
                kind, p.rho, r, u, tol, n_sweeps, 1, p.norm_q, omega, 0.1, 1000, 1.0,
            )  # fmt: skip
        outputs.append((r, u, out))
    return outputs


@pytest.mark.parametrize(
    "name",
    [
        "KaplasTower-i1061-4",  # 3D, iterated local solves
        "Spheres-i099-356-679-condensed",  # 3D, diagonal and iterated blocks
        "fc2d_granularflowonwall_02020_00213",  # 2D, diagonal and general blocks, zeros in blocks
        "fc2d_FrictionContactProblem00727",  # 2D, diagonal blocks
    ],
)
@pytest.mark.parametrize("omega", [1.0, 0.9])
def test_block_kernel_is_the_csr_kernel_bitwise(name, omega):
    """W in d×d blocks: the same sums in the same order and the scalar local solvers, so
    the same iterate, velocities, sweeps and error, to the bit; at the end of a call
    (here 60 sweeps, below the tolerance reached) and at a stop on the tolerance."""
    prepared = nsgs.prepare(load(DATA / f"{name}.hdf5"))
    for tol, n_sweeps in ((1e-30, 60), (1e-3, 10_000)):
        (r1, u1, out1), (r2, u2, out2) = csr_and_block_sweeps(prepared, tol, n_sweeps, omega)
        assert out1 == out2
        assert np.array_equal(r1, r2) and np.array_equal(u1, u2)
    assert out1[1] <= 1e-3  # the second pair stopped on the tolerance


@pytest.mark.parametrize(
    "name", ["fc2d_FrictionContactProblem00071", "Box_Stacks-i0122-82-5-condensed"]
)
def test_block_kernel_with_every_local_solve_iterated_is_the_csr_kernel(name):
    """The profile's "iterated local" variant (every contact by the predictor–corrector),
    which the block kernel serves through the array solvers, from a warm start."""
    prepared = nsgs.prepare(load(DATA / f"{name}.hdf5"))
    kind = np.full_like(prepared.local_kind, kernels.LOCAL_ITERATED)
    start = nsgs.solve(prepared, tol=1e-2).r
    (r1, u1, out1), (r2, u2, out2) = csr_and_block_sweeps(prepared, 1e-6, 500, 1.0, kind, start)
    assert out1 == out2 and out1[1] <= 1e-6
    assert np.array_equal(r1, r2) and np.array_equal(u1, u2)


def test_block_error_is_the_csr_error_bitwise():
    rng = np.random.default_rng(3)
    for name in ("KaplasTower-i1061-4", "fc2d_granularflowonwall_02020_00213"):
        p = nsgs.prepare(load(DATA / f"{name}.hdf5"))
        r = rng.normal(size=p.q.shape[0])
        u1, u2 = np.empty_like(r), np.empty_like(r)
        e1 = kernels.natural_map_error(p.indptr, p.indices, p.data, p.q, p.mu, p.dim, r, u1, p.work)
        e2 = kernels.natural_map_error_blocks(
            p.block_indptr, p.block_indices, p.block_data, p.q, p.mu, p.dim, r, u2, p.work
        )
        assert e1 == e2 and np.array_equal(u1, u2)
