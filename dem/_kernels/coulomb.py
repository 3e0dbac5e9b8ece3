"""Local frictional contact laws: the Coulomb-cone projection and the bipotential local solvers.

Notation (DESIGN.md, Mechanics; paper eq. 3). At one contact, in its local frame with the
normal component first, ``u`` is the relative velocity of the candidate with respect to
the antagonist and ``r`` the impulse of the antagonist on the candidate; d = 2 or 3.
The local problem is u = b + W r with W the contact's d×d Delassus block, and the law is
the bipotential one: r ∈ K_μ, ũ = u + μ‖u_t‖ e_n ∈ K_μ*, r·ũ = 0, whose solution is the
Coulomb law with Signorini's condition (u_n ≥ 0, r_n ≥ 0, u_n r_n = 0; stick when
‖r_t‖ < μ r_n, else u_t = −λ r_t with λ ≥ 0).

Every function works on 1-D float64 arrays of length d and writes into ``out``; they are
``@njit`` helpers inlined into the solver kernels, no allocation.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dem._config import JIT
from dem._kernels.codes import STATUS_NO_CONTACT, STATUS_SLIP, STATUS_STICK

# The status codes are re-exported for the tests and callers that import them from here.
__all__ = [
    "STATUS_NO_CONTACT",
    "STATUS_SLIP",
    "STATUS_STICK",
    "bipotential_local_iteration",
    "project_coulomb",
    "solve_2d_exact",
    "solve_block",
    "solve_diagonal_exact",
    "tangential_norm",
]


@njit(**JIT)
def tangential_norm(vector: np.ndarray) -> float:
    """‖v_t‖ of a local vector (normal component first).

    Not rescaled: components below about 1e-154 underflow (impulses and velocities in SI
    units are never that small), in exchange for a plain sum of squares in the hot loops.
    """
    total = 0.0
    for k in range(1, vector.shape[0]):
        total += vector[k] * vector[k]
    return math.sqrt(total)


@njit(**JIT)
def project_coulomb(tau: np.ndarray, mu: float, out: np.ndarray) -> int:
    """Euclidean projection of ``tau`` on the Coulomb cone K_μ = {r : ‖r_t‖ ≤ μ r_n}.

    The three outcomes (paper eq. 3, corrector):

    * inside the cone, ‖τ_t‖ ≤ μ τ_n and τ_n ≥ 0: r = τ (stick);
    * in the polar cone, μ‖τ_t‖ ≤ −τ_n: r = 0 (no contact);
    * otherwise onto the cone's surface: r_n = (τ_n + μ‖τ_t‖)/(1 + μ²),
      r_t = μ r_n τ_t/‖τ_t‖ (slip).

    The apex r = 0 belongs to the cone and to its polar cone; τ = 0 is reported as stick.
    Returns the status code. ``out`` may be ``tau`` itself.
    """
    d = tau.shape[0]
    tau_n = tau[0]
    norm_t = tangential_norm(tau)
    # τ_n ≥ 0 is implied by ‖τ_t‖ ≤ μ τ_n when μ > 0, but not when μ = 0: K_0 is the ray
    # {r_t = 0, r_n ≥ 0}, and (−1, 0) must go to the apex, not stay where it is.
    if tau_n >= 0.0 and norm_t <= mu * tau_n:
        for k in range(d):
            out[k] = tau[k]
        return STATUS_STICK
    if mu * norm_t <= -tau_n:
        for k in range(d):
            out[k] = 0.0
        return STATUS_NO_CONTACT
    r_n = (tau_n + mu * norm_t) / (1.0 + mu * mu)
    scale = mu * r_n / norm_t
    out[0] = r_n
    for k in range(1, d):
        out[k] = scale * tau[k]
    return STATUS_SLIP


@njit(**JIT)
def solve_diagonal_exact(b: np.ndarray, w_n: float, w_t: float, mu: float, out: np.ndarray) -> int:
    """Exact solution of the local problem u = b + W r when W = diag(w_n, w_t, …, w_t).

    That is the Delassus block of every contact between spheres and planes or translating
    boxes: translations act isotropically and a sphere's rotation only moves its contact
    point tangentially, so W has no normal–tangential coupling and an isotropic tangential
    part (w_n = Σ 1/m, w_t = w_n + Σ R²/I). Cases, in the order tried:

    * b_n ≥ 0: the contact opens, r = 0 (no contact);
    * r = −W⁻¹ b is in the cone: stick (u = 0);
    * else slip: u_n = 0 gives r_n = −b_n/w_n; ‖r_t‖ = μ r_n opposite to b_t (and so to
      u_t = b_t + w_t r_t, which keeps the direction of b_t since ‖b_t‖ > w_t μ r_n).

    ``b`` must already carry any gap shift or restitution term in its normal component.
    Returns the status code.
    """
    d = b.shape[0]
    if b[0] >= 0.0:
        for k in range(d):
            out[k] = 0.0
        return STATUS_NO_CONTACT
    r_n = -b[0] / w_n
    norm_bt = tangential_norm(b)
    if norm_bt <= mu * r_n * w_t:
        out[0] = r_n
        for k in range(1, d):
            out[k] = -b[k] / w_t
        return STATUS_STICK
    scale = -mu * r_n / norm_bt
    out[0] = r_n
    for k in range(1, d):
        out[k] = scale * b[k]
    return STATUS_SLIP


@njit(**JIT)
def solve_2d_exact(b: np.ndarray, W: np.ndarray, mu: float, out: np.ndarray) -> int:
    """Exact solution of the 2D local problem u = b + W r for a general 2×2 block W.

    In 2D the cone has two generatrices, so the local problem is solved by trying its
    cases in closed form (no iteration), in the order of :func:`solve_diagonal_exact`,
    the first consistent one being returned:

    * b_n ≥ 0: r = 0, u = b (no contact);
    * stick: r = −W⁻¹ b, if it is in the cone (r_n ≥ 0, |r_t| ≤ μ r_n), then u = 0;
    * slip with u_t = s |u_t|, s = ±1, so r_t = −s μ r_n: u_n = 0 gives
      r_n = −b_n / (W_nn − s μ W_nt), kept if r_n ≥ 0 and s u_t ≥ 0 with
      u_t = b_t + (W_tn − s μ W_tt) r_n. The direction opposite to the stick r_t is
      tried first; for a block without normal–tangential coupling only that one fits.

    Every solution of the local problem is of one of these forms, so one is found when a
    solution exists (it does when the symmetric part of W is positive definite). With
    strong normal–tangential coupling (μ |W_nt| comparable to W_nn) the solution need not
    be unique, and this order picks one. The slip test accepts s u_t down to −1e-12 of
    its terms' size, the round-off of the boundary between stick and slip.

    Parameters
    ----------
    b : (2,) float64
        Local free velocity (normal first) [m/s], including any gap shift.
    W : (2, 2) float64
        Delassus block [m/s per N·s]; need not be symmetric.
    mu : float
        Friction coefficient, ≥ 0.
    out : (2,) float64
        Receives the impulse r [N·s].

    Returns
    -------
    int
        The status code, or −1 when no case fits (a singular block, or round-off beyond
        the tolerance above); ``out`` is then left unchanged.
    """
    if b[0] >= 0.0:
        out[0] = 0.0
        out[1] = 0.0
        return STATUS_NO_CONTACT
    w_nn = W[0, 0]
    w_nt = W[0, 1]
    w_tn = W[1, 0]
    w_tt = W[1, 1]
    det = w_nn * w_tt - w_nt * w_tn
    stick_t = 0.0
    if det > 0.0:
        stick_n = -(w_tt * b[0] - w_nt * b[1]) / det
        stick_t = -(w_nn * b[1] - w_tn * b[0]) / det
        if stick_n >= 0.0 and abs(stick_t) <= mu * stick_n:
            out[0] = stick_n
            out[1] = stick_t
            return STATUS_STICK
    first = -1.0 if stick_t > 0.0 else 1.0
    for attempt in range(2):
        sign = first if attempt == 0 else -first
        denominator = w_nn - sign * mu * w_nt
        if denominator <= 0.0:
            continue
        r_n = -b[0] / denominator
        u_t = b[1] + (w_tn - sign * mu * w_tt) * r_n
        slack = 1e-12 * (abs(b[1]) + (abs(w_tn) + mu * abs(w_tt)) * r_n)
        if sign * u_t >= -slack:
            out[0] = r_n
            out[1] = -sign * mu * r_n
            return STATUS_SLIP
    return -1


@njit(**JIT)
def bipotential_local_iteration(
    b: np.ndarray,
    W: np.ndarray,
    mu: float,
    rho: float,
    r: np.ndarray,
    work_u: np.ndarray,
    work_tau: np.ndarray,
    tolerance: float,
    max_iterations: int,
) -> int:
    """The bipotential predictor–corrector (paper eq. 3) iterated to convergence on one contact.

    predictor  τ = r − ρ [u + μ‖u_t‖ e_n],   u = b + W r
    corrector  r = proj(τ, K_μ)

    with one scalar ρ. The map is a contraction for 0 < ρ < 2/λ_max(W) on stick and
    no-contact states; a single pass with ρ = 1/W_nn does not converge on sphere contacts,
    whose λ_max(W) is several times W_nn (rotational inertia). Iterates until the change
    of r is at most ``tolerance`` × max(‖r‖, ‖W⁻¹‖-free scale ‖b‖·ρ), or ``max_iterations``.
    ``r`` holds the starting guess (warm start) and receives the result.

    Returns the number of iterations taken, negated if the cap was reached.
    """
    d = b.shape[0]
    scale = 0.0
    for k in range(d):
        scale = max(scale, abs(b[k]) * rho)
    for iteration in range(1, max_iterations + 1):
        for k in range(d):
            total = b[k]
            for m in range(d):
                total += W[k, m] * r[m]
            work_u[k] = total
        slide = mu * tangential_norm(work_u)
        work_tau[0] = r[0] - rho * (work_u[0] + slide)
        for k in range(1, d):
            work_tau[k] = r[k] - rho * work_u[k]
        project_coulomb(work_tau, mu, work_tau)
        change = 0.0
        size = scale
        for k in range(d):
            change = max(change, abs(work_tau[k] - r[k]))
            size = max(size, abs(work_tau[k]))
            r[k] = work_tau[k]
        if change <= tolerance * size:
            return iteration
    return -max_iterations


@njit(**JIT)
def solve_block(
    b: np.ndarray,
    W: np.ndarray,
    W_inverse: np.ndarray,
    mu: float,
    rho: float,
    r: np.ndarray,
    work_u: np.ndarray,
    work_tau: np.ndarray,
    tolerance: float,
    max_iterations: int,
) -> int:
    """The local problem u = b + W r for a general d×d block: exact when it can be, else iterated.

    The cases are tried in the order of :func:`solve_diagonal_exact`:

    * b_n ≥ 0: r = 0 (no contact) — for any block, since then u = b has u_n ≥ 0;
    * r = −W⁻¹ b in the cone: stick (u = 0);
    * otherwise the contact slips, and :func:`bipotential_local_iteration` (paper eq. 3,
      one scalar ``rho`` < 2/λ_max(W)) runs from the warm start ``r``.

    The first two are fixed points of the predictor–corrector for every ρ > 0, so this is
    the same law, only solved in closed form where the contact state allows.

    Parameters
    ----------
    b : (d,) float64
        Local free velocity [m/s] (normal first).
    W, W_inverse : (d, d) float64
        The Delassus block and its inverse.
    mu, rho : float
        Friction coefficient; step of the iteration [N·s per m/s].
    r : (d,) float64
        Warm start; receives the impulse [N·s].
    work_u, work_tau : (d,) float64
        Scratch.
    tolerance, max_iterations
        As :func:`bipotential_local_iteration`.

    Returns
    -------
    int
        0 when solved in closed form, else the iterations taken (negated at the cap).
    """
    d = b.shape[0]
    if b[0] >= 0.0:
        for k in range(d):
            r[k] = 0.0
        return 0
    norm_t = 0.0
    for k in range(d):
        total = 0.0
        for m in range(d):
            total -= W_inverse[k, m] * b[m]
        work_tau[k] = total
        if k > 0:
            norm_t += total * total
    if work_tau[0] >= 0.0 and math.sqrt(norm_t) <= mu * work_tau[0]:
        for k in range(d):
            r[k] = work_tau[k]
        return 0
    return bipotential_local_iteration(
        b, W, mu, rho, r, work_u, work_tau, tolerance, max_iterations
    )


# --------------------------------------------------------------------------- scalar twins
#
# The same local solvers on scalars, for the FCLIB sweep kernels (dem/_kernels/nsgs.py):
# an array argument a contact (a slice of the blocks, or the length-d scratch vectors)
# costs a reference count and keeps the values in memory, about 100 ns a contact on the
# 2D problems, more than the contact's share of the matrix product. Each twin performs
# the operations of its array version in the same order, so its results are the same bits
# (tests/test_coulomb.py checks it on random inputs).


@njit(**JIT)
def diagonal_exact_2d(b0: float, b1: float, w_n: float, w_t: float, mu: float) -> tuple:
    """:func:`solve_diagonal_exact` for d = 2 on scalars: returns (r_n, r_t)."""
    if b0 >= 0.0:
        return 0.0, 0.0
    r_n = -b0 / w_n
    norm_bt = math.sqrt(b1 * b1)
    if norm_bt <= mu * r_n * w_t:
        return r_n, -b1 / w_t
    scale = -mu * r_n / norm_bt
    return r_n, scale * b1


@njit(**JIT)
def diagonal_exact_3d(b0: float, b1: float, b2: float, w_n: float, w_t: float, mu: float) -> tuple:
    """:func:`solve_diagonal_exact` for d = 3 on scalars: returns (r_n, r_t1, r_t2)."""
    if b0 >= 0.0:
        return 0.0, 0.0, 0.0
    r_n = -b0 / w_n
    norm_bt = math.sqrt(b1 * b1 + b2 * b2)
    if norm_bt <= mu * r_n * w_t:
        return r_n, -b1 / w_t, -b2 / w_t
    scale = -mu * r_n / norm_bt
    return r_n, scale * b1, scale * b2


@njit(**JIT)
def exact_2d(
    b0: float, b1: float, w_nn: float, w_nt: float, w_tn: float, w_tt: float, mu: float
) -> tuple:
    """:func:`solve_2d_exact` on scalars: returns (r_n, r_t, status), status −1 when no
    case fits (r is then (0, 0) and must not be used)."""
    if b0 >= 0.0:
        return 0.0, 0.0, STATUS_NO_CONTACT
    det = w_nn * w_tt - w_nt * w_tn
    stick_t = 0.0
    if det > 0.0:
        stick_n = -(w_tt * b0 - w_nt * b1) / det
        stick_t = -(w_nn * b1 - w_tn * b0) / det
        if stick_n >= 0.0 and abs(stick_t) <= mu * stick_n:
            return stick_n, stick_t, STATUS_STICK
    first = -1.0 if stick_t > 0.0 else 1.0
    for attempt in range(2):
        sign = first if attempt == 0 else -first
        denominator = w_nn - sign * mu * w_nt
        if denominator <= 0.0:
            continue
        r_n = -b0 / denominator
        u_t = b1 + (w_tn - sign * mu * w_tt) * r_n
        slack = 1e-12 * (abs(b1) + (abs(w_tn) + mu * abs(w_tt)) * r_n)
        if sign * u_t >= -slack:
            return r_n, -sign * mu * r_n, STATUS_SLIP
    return 0.0, 0.0, -1


@njit(**JIT)
def block_3d(
    b0: float,
    b1: float,
    b2: float,
    W: np.ndarray,
    W_inverse: np.ndarray,
    alpha: int,
    mu: float,
    rho: float,
    r0: float,
    r1: float,
    r2: float,
    tolerance: float,
    max_iterations: int,
) -> tuple:
    """:func:`solve_block` for d = 3 on scalars, the block ``W[alpha]`` (and its inverse
    ``W_inverse[alpha]``) read in place from the (nc, 3, 3) arrays.

    (r0, r1, r2) is the warm start. Returns (r_n, r_t1, r_t2, taken), ``taken`` as
    :func:`solve_block`'s return value (0: closed form; iterations, negated at the cap).
    """
    if b0 >= 0.0:
        return 0.0, 0.0, 0.0, 0
    s0 = 0.0 - W_inverse[alpha, 0, 0] * b0 - W_inverse[alpha, 0, 1] * b1
    s0 -= W_inverse[alpha, 0, 2] * b2
    s1 = 0.0 - W_inverse[alpha, 1, 0] * b0 - W_inverse[alpha, 1, 1] * b1
    s1 -= W_inverse[alpha, 1, 2] * b2
    s2 = 0.0 - W_inverse[alpha, 2, 0] * b0 - W_inverse[alpha, 2, 1] * b1
    s2 -= W_inverse[alpha, 2, 2] * b2
    if s0 >= 0.0 and math.sqrt(s1 * s1 + s2 * s2) <= mu * s0:
        return s0, s1, s2, 0
    w00, w01, w02 = W[alpha, 0, 0], W[alpha, 0, 1], W[alpha, 0, 2]
    w10, w11, w12 = W[alpha, 1, 0], W[alpha, 1, 1], W[alpha, 1, 2]
    w20, w21, w22 = W[alpha, 2, 0], W[alpha, 2, 1], W[alpha, 2, 2]
    scale = max(max(max(0.0, abs(b0) * rho), abs(b1) * rho), abs(b2) * rho)
    for iteration in range(1, max_iterations + 1):
        u0 = b0 + w00 * r0 + w01 * r1 + w02 * r2
        u1 = b1 + w10 * r0 + w11 * r1 + w12 * r2
        u2 = b2 + w20 * r0 + w21 * r1 + w22 * r2
        slide = mu * math.sqrt(u1 * u1 + u2 * u2)
        t0 = r0 - rho * (u0 + slide)
        t1 = r1 - rho * u1
        t2 = r2 - rho * u2
        norm_t = math.sqrt(t1 * t1 + t2 * t2)
        # project_coulomb, written out.
        if t0 >= 0.0 and norm_t <= mu * t0:
            pass
        elif mu * norm_t <= -t0:
            t0 = 0.0
            t1 = 0.0
            t2 = 0.0
        else:
            r_n = (t0 + mu * norm_t) / (1.0 + mu * mu)
            factor = mu * r_n / norm_t
            t0 = r_n
            t1 = factor * t1
            t2 = factor * t2
        change = max(max(max(0.0, abs(t0 - r0)), abs(t1 - r1)), abs(t2 - r2))
        size = max(max(max(scale, abs(t0)), abs(t1)), abs(t2))
        r0 = t0
        r1 = t1
        r2 = t2
        if change <= tolerance * size:
            return r0, r1, r2, iteration
    return r0, r1, r2, -max_iterations
