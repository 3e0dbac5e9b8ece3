"""The local contact law (dem._kernels.coulomb): cone projection and local solvers.

Properties of :func:`project_coulomb` (Hypothesis, 2D and 3D): the result is in the cone,
the projection is idempotent, its three outcomes match their geometric definitions, and
it is the Euclidean projection (Moreau's decomposition, the variational inequality, and a
brute-force minimisation). The exact local solvers are checked against the bipotential
predictor–corrector iterated with ρ < 2/λ_max, and the known trap — one pass per sweep
with ρ = 1/W_nn on a sphere block — is shown not to converge.

Tolerances. Inputs are at most 1e3 in size; every kernel evaluates closed forms of a few
operations, so its round-off is a few ulp of the input size, about 1e-13·‖τ‖. Vector
checks use ``ATOL·(1 + ‖τ‖)`` and inner products ``ATOL·(1 + ‖τ‖)²`` with ATOL = 1e-12:
ten times that round-off, and far below any real mistake (a wrong case, a missing μ or
1 + μ² is an O(1) relative error).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from dem._kernels.coulomb import (
    STATUS_NO_CONTACT,
    STATUS_SLIP,
    STATUS_STICK,
    bipotential_local_iteration,
    project_coulomb,
    solve_2d_exact,
    solve_block,
    solve_diagonal_exact,
)

ATOL = 1e-12  # see the module docstring

# Components are 0 or of size ≥ 1e-100: below about 1e-154 the squares in ‖τ_t‖ underflow
# (tangential_norm does not rescale, as impulses in SI units are never that small).
component = st.one_of(
    st.just(0.0),
    st.floats(1e-100, 1e3),
    st.floats(-1e3, -1e-100),
)
friction = st.floats(0.0, 2.0, allow_nan=False)


def vectors(dim: int):
    return st.lists(component, min_size=dim, max_size=dim).map(np.array)


any_vector = st.sampled_from([2, 3]).flatmap(vectors)


def project(tau: np.ndarray, mu: float) -> tuple[np.ndarray, int]:
    out = np.empty_like(tau)
    status = project_coulomb(tau.copy(), mu, out)
    return out, status


def in_cone(r: np.ndarray, mu: float, atol: float) -> bool:
    return r[0] >= -atol and np.linalg.norm(r[1:]) <= mu * r[0] + atol


def in_polar_cone(s: np.ndarray, mu: float, atol: float) -> bool:
    return mu * np.linalg.norm(s[1:]) <= -s[0] + atol


def natural_map(r: np.ndarray, u: np.ndarray, mu: float, rho: float) -> np.ndarray:
    """r − proj(r − ρ(u + μ‖u_t‖ e_n)): zero exactly at solutions of the local law."""
    tau = r - rho * u
    tau[0] -= rho * mu * np.linalg.norm(u[1:])
    projected, _ = project(tau, mu)
    return r - projected


SCAN = 20000


def scan_error(tau: np.ndarray, mu: float) -> float:
    """Bound on the overestimate of the squared distance by the 3D scan."""
    if tau.shape[0] == 2:
        return 0.0
    drop = mu * np.linalg.norm(tau[1:]) * (np.pi / SCAN) ** 2 / (2.0 * math.sqrt(1.0 + mu * mu))
    return 2.0 * float(np.linalg.norm(tau)) * drop


def brute_force_distance(tau: np.ndarray, mu: float) -> float:
    """min over the cone of ‖τ − s‖, by scanning its generatrices (the naive twin).

    On the generatrix g(θ) (unit vector), min_t≥0 ‖τ − t g‖ = ‖τ − max(0, τ·g) g‖. In
    2D there are two generatrices (exact); in 3D θ is scanned on ``SCAN`` points, θ* at
    most π/SCAN from one of them, where τ·g is smaller than at θ* by at most
    μ‖τ_t‖(π/SCAN)²/(2√(1 + μ²)): the squared distance is overestimated by at most
    2‖τ‖ times that (:func:`scan_error`).
    """
    if in_cone(tau, mu, 0.0):
        return 0.0
    norm = math.sqrt(1.0 + mu * mu)
    if tau.shape[0] == 2:
        generatrices = np.array([[1.0, mu], [1.0, -mu]]) / norm
    else:
        theta = np.linspace(0.0, 2.0 * np.pi, SCAN, endpoint=False)
        generatrices = (
            np.stack([np.ones_like(theta), mu * np.cos(theta), mu * np.sin(theta)], axis=1) / norm
        )
    along = np.maximum(generatrices @ tau, 0.0)
    # The residual vector τ − (τ·g) g, not √(‖τ‖² − (τ·g)²), which cancels catastrophically
    # when the distance is far below ‖τ‖ (found by hypothesis: τ = (512, −1e-4), μ = 0).
    best = int(np.argmax(along))
    return float(np.linalg.norm(tau - along[best] * generatrices[best]))


# --------------------------------------------------------------------------- projection


@settings(max_examples=400, deadline=None)
@given(tau=any_vector, mu=friction)
def test_projection_is_in_the_cone_and_idempotent(tau, mu):
    scale = 1.0 + np.linalg.norm(tau)
    r, _ = project(tau, mu)
    assert in_cone(r, mu, ATOL * scale)
    again, _ = project(r, mu)
    np.testing.assert_allclose(again, r, rtol=0.0, atol=ATOL * scale)


@settings(max_examples=400, deadline=None)
@given(tau=any_vector, mu=friction)
def test_projection_is_moreaus_decomposition(tau, mu):
    """τ = r + (τ − r) with r ∈ K, τ − r ∈ K° and r ⟂ τ − r: this is r = proj_K(τ)."""
    scale = 1.0 + np.linalg.norm(tau)
    r, _ = project(tau, mu)
    rest = tau - r
    assert in_cone(r, mu, ATOL * scale)
    assert in_polar_cone(rest, mu, ATOL * scale)
    assert abs(r @ rest) <= ATOL * scale**2


@settings(max_examples=400, deadline=None)
@given(tau=any_vector, mu=friction)
def test_three_cases_match_their_definitions(tau, mu):
    scale = 1.0 + np.linalg.norm(tau)
    norm_t = np.linalg.norm(tau[1:])
    r, status = project(tau, mu)
    # Away from the case boundaries (relative margin 1e-9, well above the round-off of a
    # norm) the status is forced; on them, either neighbour is right.
    margin = 1e-9 * scale
    if tau[0] >= 0.0 and norm_t <= mu * tau[0] - margin:
        assert status == STATUS_STICK
    elif mu * norm_t <= -tau[0] - margin:
        assert status == STATUS_NO_CONTACT
    elif norm_t > mu * tau[0] + margin and mu * norm_t > -tau[0] + margin:
        assert status == STATUS_SLIP
    if status == STATUS_STICK:  # inside the cone, left alone
        assert in_cone(tau, mu, margin)
        np.testing.assert_array_equal(r, tau)
    elif status == STATUS_NO_CONTACT:  # in the polar cone, sent to the apex
        assert in_polar_cone(tau, mu, margin)
        np.testing.assert_array_equal(r, np.zeros_like(tau))
    else:  # onto the surface, in the plane of τ and the axis
        assert status == STATUS_SLIP
        assert not in_cone(tau, mu, -margin) and not in_polar_cone(tau, mu, -margin)
        assert abs(np.linalg.norm(r[1:]) - mu * r[0]) <= ATOL * scale
        assert r[0] > 0.0 or mu == 0.0
        cross = r[1:] * norm_t - tau[1:] * np.linalg.norm(r[1:])
        assert np.all(np.abs(cross) <= ATOL * scale**2)


@settings(max_examples=300, deadline=None)
@given(tau=any_vector, mu=friction, seed=st.integers(0, 2**32 - 1))
def test_projection_satisfies_the_variational_inequality(tau, mu, seed):
    """(τ − r)·(s − r) ≤ 0 for every s in the cone (sampled, including r ± small steps)."""
    scale = 1.0 + np.linalg.norm(tau)
    r, _ = project(tau, mu)
    rng = np.random.default_rng(seed)
    dim = tau.shape[0]
    count = 200
    normal = rng.uniform(0.0, 2.0 * scale, count)
    direction = rng.normal(size=(count, dim - 1))
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-300)
    radius = mu * normal * rng.uniform(0.0, 1.0, count) ** (1.0 / (dim - 1))
    samples = np.column_stack([normal, radius[:, None] * direction])
    # Points of the cone near r probe the inequality where it is tight.
    near = r + 1e-3 * scale * rng.normal(size=(count, dim))
    near = np.array([project(point, mu)[0] for point in near])
    for s in np.vstack([samples, near, np.zeros((1, dim))]):
        assert (tau - r) @ (s - r) <= ATOL * scale**2 * 10


@settings(max_examples=200, deadline=None)
@given(tau=any_vector, mu=friction)
def test_projection_is_the_nearest_point_of_the_cone(tau, mu):
    scale = 1.0 + np.linalg.norm(tau)
    r, _ = project(tau, mu)
    distance = float(np.linalg.norm(tau - r))
    brute = brute_force_distance(tau, mu)
    assert distance <= brute + ATOL * scale
    assert brute**2 <= distance**2 + scan_error(tau, mu) + ATOL * scale**2


@settings(max_examples=200, deadline=None)
@given(tau=any_vector)
def test_frictionless_cone_is_the_normal_half_line(tau):
    r, status = project(tau, 0.0)
    expected = np.zeros_like(tau)
    expected[0] = max(tau[0], 0.0)
    np.testing.assert_array_equal(r, expected)
    if tau[0] < 0.0:
        assert status == STATUS_NO_CONTACT


def test_frictionless_negative_normal_goes_to_the_apex():
    """Regression: with μ = 0 and τ_t = 0, τ_n < 0 was returned unchanged as 'stick'."""
    for dim in (2, 3):
        tau = np.zeros(dim)
        tau[0] = -1.0
        r, status = project(tau, 0.0)
        assert status == STATUS_NO_CONTACT
        np.testing.assert_array_equal(r, np.zeros(dim))


# --------------------------------------------------------------------------- local solvers

# Sphere contact blocks: w_t = w_n + R²/I summed over the pair. A sphere on a wall in 3D,
# I = 2/5 m R², gives w_t = 3.5 w_n; a disc-like 2D monolayer sphere rolling in its plane
# is taken with w_t = 3 w_n (the ratio of a disc, I = 1/2 m R²).
SPHERE_RATIO = {2: 3.0, 3: 3.5}
LOCAL_STEP_TOL = 1e-13  # stop the iterated law when its step is 1e-13 of the scale


def sphere_block(dim: int, w_n: float) -> np.ndarray:
    return np.diag([w_n] + [SPHERE_RATIO[dim] * w_n] * (dim - 1))


def iterate_law(b, W, mu, rho, max_iterations=100_000, r=None):
    dim = b.shape[0]
    r = np.zeros(dim) if r is None else r.copy()
    taken = bipotential_local_iteration(
        b, W, mu, rho, r, np.empty(dim), np.empty(dim), LOCAL_STEP_TOL, max_iterations
    )
    return r, taken


local_case = st.tuples(
    st.sampled_from([2, 3]),
    st.floats(-3.0, 3.0),  # log10 w_n
    st.floats(0.0, 1.5),  # mu
    st.floats(-3.0, 3.0),  # log10 of the size of b
    st.integers(0, 2**32 - 1),
)


def draw_local(case):
    dim, log_w, mu, log_b, seed = case
    rng = np.random.default_rng(seed)
    b = rng.normal(size=dim) * 10.0**log_b
    return dim, 10.0**log_w, mu, b


@settings(max_examples=300, deadline=None)
@given(case=local_case)
def test_diagonal_exact_matches_the_iterated_law(case):
    """solve_diagonal_exact against the predictor–corrector with ρ = 1/λ_max = 1/w_t.

    Tolerance: the iteration stops when its step is ≤ 1e-13 of max(|r|, ρ|b|). With
    ρ = 1/w_t it finds no-contact states in one step and the tangential part of stick
    states at once; what remains contracts by 1 − w_n/w_t ≤ 0.72 a step (stick) or by
    (1 − w_n/w_t + μ²)/(1 + μ²) ≤ 0.93 (slip, μ ≤ 1.5), so the remaining error is at
    most 0.93/0.07 ≈ 14 steps: 1e-10 of that scale is a safe bound.
    """
    dim, w_n, mu, b = draw_local(case)
    W = sphere_block(dim, w_n)
    w_t = W[1, 1]
    exact = np.empty(dim)
    status = solve_diagonal_exact(b, w_n, w_t, mu, exact)
    rho = 1.0 / w_t
    iterated, taken = iterate_law(b, W, mu, rho)
    assert taken > 0
    scale = max(np.abs(exact).max(), rho * np.abs(b).max())
    np.testing.assert_allclose(iterated, exact, rtol=0.0, atol=1e-10 * scale)
    # And the exact r solves the local law: its status is the geometric one.
    u = b + W @ exact
    if status == STATUS_NO_CONTACT:
        assert np.all(exact == 0.0) and u[0] >= 0.0
    elif status == STATUS_STICK:
        np.testing.assert_allclose(u, 0.0, atol=ATOL * (1.0 + np.abs(b).max()))
    else:
        assert abs(u[0]) <= ATOL * (1.0 + np.abs(b).max())
        assert abs(np.linalg.norm(exact[1:]) - mu * exact[0]) <= ATOL * (1.0 + scale)


@settings(max_examples=300, deadline=None)
@given(case=local_case, log_rho=st.floats(-3.0, 3.0))
def test_exact_solution_is_a_fixed_point_for_any_rho(case, log_rho):
    """r = proj(r − ρ(u + μ‖u_t‖ e_n)) at the solution, for any ρ > 0 (not only ρ < 2/λ)."""
    dim, w_n, mu, b = draw_local(case)
    W = sphere_block(dim, w_n)
    exact = np.empty(dim)
    solve_diagonal_exact(b, w_n, W[1, 1], mu, exact)
    rho = 10.0**log_rho / w_n
    residual = natural_map(exact, b + W @ exact, mu, rho)
    scale = 1.0 + np.abs(exact).max() + rho * np.abs(b).max()
    assert np.abs(residual).max() <= ATOL * scale


def test_single_pass_with_rho_one_over_w_nn_does_not_converge():
    """The known trap: ρ = 1/W_nn > 2/λ_max on sphere blocks (λ_max = w_t = 3.5 w_n).

    On a stick state the tangential error is multiplied by 1 − w_t/w_n = −2.5 (3D) or −2
    (2D) at every pass, so passes with ρ = 1/W_nn — as many as one likes — bounce on the
    cone's surface and never reach the stick solution, while the same law with
    ρ = 1/λ_max converges (tolerance as in the test above).
    """
    rng = np.random.default_rng(20260101)
    tried = 0
    for dim in (2, 3):
        for _ in range(200):
            w_n = 10.0 ** rng.uniform(-3, 3)
            W = sphere_block(dim, w_n)
            mu = rng.uniform(0.1, 1.0)
            b = rng.normal(size=dim) * 10.0 ** rng.uniform(-3, 3)
            b[0] = -abs(b[0])
            exact = np.empty(dim)
            # Keep stick states well inside the cone: ‖r_t‖ ≤ μ r_n / 2.
            if solve_diagonal_exact(b, w_n, W[1, 1], mu, exact) != STATUS_STICK:
                continue
            if np.linalg.norm(exact[1:]) > 0.5 * mu * exact[0] or not np.any(b[1:]):
                continue
            tried += 1
            # One pass from r = 0 gives r_t = −b_t/w_n = (w_t/w_n) r_t^exact (unless clipped
            # by the cone, farther still): off by at least (w_t/w_n − 1)‖r_t^exact‖ ≥ 2‖r_t‖.
            one_pass, _ = iterate_law(b, W, mu, 1.0 / w_n, max_iterations=1)
            assert np.linalg.norm(one_pass - exact) > 0.1 * np.linalg.norm(exact[1:])
            trapped, taken = iterate_law(b, W, mu, 1.0 / w_n, max_iterations=2000)
            assert taken < 0  # the cap is reached
            assert np.linalg.norm(trapped - exact) > 0.1 * np.linalg.norm(exact[1:])
            good, taken = iterate_law(b, W, mu, 1.0 / W[1, 1])
            assert taken > 0
            scale = max(np.abs(exact).max(), np.abs(b).max() / W[1, 1])
            np.testing.assert_allclose(good, exact, rtol=0.0, atol=1e-10 * scale)
    assert tried > 50


def random_block(rng, dim: int, coupling: float, asymmetry: float) -> np.ndarray:
    """A positive definite block: sphere-like diagonal plus coupling, slightly non-symmetric."""
    w_n = 10.0 ** rng.uniform(-2, 2)
    basis = rng.normal(size=(dim, dim))
    block = sphere_block(dim, w_n) + coupling * w_n * (basis @ basis.T) / dim
    block += asymmetry * w_n * rng.normal(size=(dim, dim))
    return block


@pytest.mark.parametrize("dim", [2, 3])
def test_general_block_solvers_match_the_iterated_law(dim):
    """solve_2d_exact (2D) and solve_block (3D) on coupled, slightly non-symmetric blocks.

    The blocks have the Capsules-like asymmetry of 1e-3 and a moderate coupling
    (|W_nt| a few tenths of W_nn), for which the local solution is unique. Tolerance as
    in :func:`test_diagonal_exact_matches_the_iterated_law`, with the contraction factor
    of a coupled block (κ up to about 10) allowing up to ~100 steps of remaining error.
    """
    rng = np.random.default_rng(7 + dim)
    statuses = set()
    for _ in range(400):
        W = random_block(rng, dim, coupling=0.5, asymmetry=1e-3)
        mu = rng.uniform(0.0, 1.0)
        b = rng.normal(size=dim) * 10.0 ** rng.uniform(-2, 2)
        rho = 1.0 / np.linalg.eigvalsh(0.5 * (W + W.T))[-1]
        solved = np.zeros(dim)
        if dim == 2:
            status = solve_2d_exact(b, W, mu, solved)
            assert status >= 0
        else:
            taken = solve_block(
                b,
                W,
                np.linalg.inv(W),
                mu,
                rho,
                solved,
                np.empty(dim),
                np.empty(dim),
                LOCAL_STEP_TOL,
                100_000,
            )
            assert taken >= 0
            status = (
                STATUS_NO_CONTACT if b[0] >= 0 else (STATUS_STICK if taken == 0 else STATUS_SLIP)
            )
        statuses.add(status)
        iterated, taken = iterate_law(b, W, mu, rho)
        assert taken > 0
        scale = max(np.abs(iterated).max(), rho * np.abs(b).max())
        np.testing.assert_allclose(solved, iterated, rtol=0.0, atol=1e-9 * scale)
        residual = natural_map(solved, b + W @ solved, mu, rho)
        assert np.abs(residual).max() <= 1e-9 * scale
    assert statuses == {STATUS_NO_CONTACT, STATUS_STICK, STATUS_SLIP}


def test_solve_2d_exact_on_a_diagonal_block_is_solve_diagonal_exact():
    rng = np.random.default_rng(3)
    for _ in range(500):
        w_n = 10.0 ** rng.uniform(-3, 3)
        W = sphere_block(2, w_n)
        mu = rng.uniform(0.0, 1.5)
        b = rng.normal(size=2) * 10.0 ** rng.uniform(-3, 3)
        general, diagonal = np.empty(2), np.empty(2)
        status = solve_2d_exact(b, W, mu, general)
        assert status == solve_diagonal_exact(b, w_n, W[1, 1], mu, diagonal)
        np.testing.assert_allclose(general, diagonal, rtol=1e-14, atol=0.0)


@given(case=local_case)
@settings(max_examples=100, deadline=None)
def test_solve_block_on_a_sphere_block_is_exact(case):
    """solve_block's closed forms (no contact, stick) and its slip iteration on a sphere block."""
    dim, w_n, mu, b = draw_local(case)
    assume(dim == 3)
    W = sphere_block(dim, w_n)
    exact, solved = np.empty(dim), np.zeros(dim)
    status = solve_diagonal_exact(b, w_n, W[1, 1], mu, exact)
    work_u, work_tau = np.empty(dim), np.empty(dim)
    rho = 1.0 / W[1, 1]
    inverse = np.linalg.inv(W)
    taken = solve_block(b, W, inverse, mu, rho, solved, work_u, work_tau, LOCAL_STEP_TOL, 100_000)
    assert (taken == 0) == (status != STATUS_SLIP)
    scale = max(np.abs(exact).max(), np.abs(b).max() / W[1, 1])
    np.testing.assert_allclose(solved, exact, rtol=0.0, atol=1e-10 * scale)
