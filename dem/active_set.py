"""An active-set correction between chunks of Gauss–Seidel sweeps (``mechanics.finisher``).

Gauss–Seidel moves information a few contacts a sweep, so the mode it stalls on in a deep
bed — the weight carried down the bed — needs of the order of L² sweeps for L layers.
This finisher alternates the sweeps with a subspace correction on the active set, a
semismooth-Newton-like step solved by a Krylov method (:func:`solve`):

1. ``chunk`` Gauss–Seidel sweeps (the caller's, :func:`dem.nscd._sweeps`); stop if they
   converged (the step's own rule: the relative change of a sweep ≤ tolerance).
2. The face of the active set from the current impulses: A, the contacts with r_n > 0;
   S ⊂ A, those that stick. Unknowns δ: the normal components on A, the tangential ones
   on S; a sliding contact's tangential impulse follows its normal one along its slip
   direction (it stays on its cone, :func:`dem._kernels.active_set.apply_correction`).
3. The residual of the equalities the face asserts, u_n + s = 0 on A and u_t = 0 on S:
   the gradient of the step's energy f(r) = ½ rᵀ W r + rᵀ (u_free + s e_n) on the face.
4. P W P δ = −residual (P the face's 0/1 mask), solved approximately and matrix-free by
   Jacobi-preconditioned CG (:func:`dem._kernels.active_set.conjugate_gradient`): at most
   ``iterations`` products, or a residual drop of ``CG_TOLERANCE``, or a direction of next
   to no curvature (the null space of a hyperstatic face, which CG would otherwise fill
   with a self-equilibrated stress: ``dem._kernels.active_set.FLAT``). Where the step would
   pull a contact apart (r_n + δ_n < 0) it leaves A, where it would push a sticking one
   out of its cone it slides, and the step is solved again on that smaller face from the
   last one (at most ``FACE_ROUNDS`` faces, within the same CG iterations).
5. δ scaled down, if need be, to ‖P δ‖_D ≤ ``TRUST`` ‖P r‖_D (D the Delassus diagonal); then
   r ← proj_K(r + δ) contact by contact, the bodies moved by the change. The bound is a
   trust region: a step from CG's start at 0, shortened, still lowers the face's
   quadratic. Why: a sphere squeezed between a held punch and the floor carries any
   compression without moving (a null direction of W that a mixed CG direction hides
   from ``FLAT``). Corrections put compression there, the sweeps keep it, and the
   stopping rule (a relative change of the impulses) reads the inflated impulses as
   converged while the law stays broken. On test_cli's 60-sphere held-punch run, without
   the bound the punch force reached 35 N (Gauss–Seidel's: 0.2 N), with overlaps at
   ``max_overlap``: a blow-up at tolerances 1e-4 and 2e-4. With TRUST = 1 it ran through
   (largest overlap 60 % of the limit; Gauss–Seidel's 2–7 %); with 2 it still blew up at
   2e-4. On the benchmark scenes the step was within 0.68 of the impulses at the 99.9th
   percentile (the quick deep bed, the flagship, ``punch_3d``: the latter two bitwise
   unchanged, the quick bed 394 sweeps a step against 409, a chaotic deposition).
6. The safeguard: the chunk of sweeps after a correction must end with a smaller relative
   change than the chunk before it (the quantity the stopping rule judges, at the same
   number of sweeps into a chunk). If not, the impulses, statuses and velocities from
   before the correction are restored and the chunk doubles before the next correction.
   Measured on the 600-sphere quick bed (17 December 2026): the energy f and the local
   (Jacobi) residual rise after most corrections that the sweeps then converge faster
   from — the projection and the sliding contacts — so neither served as the merit (with
   f, 15 % of the corrections kept and 736 sweep-equivalents a step; with the local
   residual, 0.4 % kept, 801; kept always, 297–347, against Gauss–Seidel's 608).
7. Repeat until the sweeps converge or the step's budget is spent.
8. **The law's gate.** Converged sweeps are not the end while the law is broken by more
   than ``law_limit`` (ε = max(0, −(u_n + s)) over the contacts, one gather pass,
   counted as a sweep): Gauss–Seidel alone sweeps on in chunks of ``chunk`` (without the
   change rule, which cannot see it) until ε is within the limit or the budget is spent
   (the step is then unconverged: ``dem.nscd`` judges the final violation). Why: the
   stopping rule judges the change of the impulses relative to their size, and a
   self-equilibrated stress — one that corrections put on a chain the bodies cannot
   relieve, between a held punch and the floor — inflates the size without changing a
   velocity, so the change of the contacts still breaking the law vanishes in it. On
   test_cli's 60-sphere held-punch run the punch's arrival left 9.2 N of such stress; then
   every step "converged" in 1–2 sweeps with the law broken by up to 8.9·10⁻³ m/s (90 % of
   g Δt), and the overlaps grew to 60 % of ``max_overlap`` (Gauss–Seidel alone: 2.2 %). With the gate
   (:func:`violation_limit`: the larger of the violation that sustains 10 % of
   ``max_overlap`` and 10 % of g Δt) the run's deepest overlap was 8.1 %. The stress itself
   stays: it breaks no law (a jammed chain under a held rigid punch carries any
   compression; the rigid model leaves it undetermined).

**The budget stays honest.** A CG iteration is one scatter and one gather over the
contacts, about one sweep's memory traffic, and counts as one sweep against
``mechanics.max_iterations``; so do the residual's gather before the CG and the update's
pass after it (``PASSES_A_CORRECTION``). :class:`dem.nscd.StepReport` gives the
sweep-equivalents of the corrections apart (``correction_iterations``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dem._kernels import active_set as kernels
from dem._kernels.codes import STATUS_STICK

__all__ = [
    "CG_TOLERANCE",
    "FACE_ROUNDS",
    "FINISHERS",
    "FINISHER_GRAVITY",
    "FINISHER_OVERLAP",
    "PASSES_A_CORRECTION",
    "TRUST",
    "FaceProblem",
    "Finished",
    "solve",
    "violation_limit",
    "warm_up",
]

#: The finishers NscdParameters.finisher accepts: "none" (Gauss–Seidel alone, bitwise the
#: solver without this module) and "active_set".
FINISHERS = ("none", "active_set")
#: CG stops when the face residual has dropped by this factor: the projection and the
#: next sweeps change the active set anyway, so a Newton step solved to 1e-2 serves as
#: well as an exact one (an inexact Newton step's forcing term, Eisenstat and Walker 1996).
CG_TOLERANCE = 1e-2
#: Passes over the contacts a correction makes besides its CG products: the residual's
#: gather before, the update's scatter after.
PASSES_A_CORRECTION = 2
#: Faces a correction solves at most: the active set's, then up to two reduced ones where
#: the step left the cones (each warm-started from the step before).
FACE_ROUNDS = 3
#: A correction's step is scaled down to at most this multiple of the face's impulses (in
#: the norm of the Delassus diagonal D, ‖P δ‖_D ≤ TRUST ‖P r‖_D; step 5 of the docstring).
TRUST = 1.0
#: A finisher's last solve is not done while its law violation ε sustains more than this
#: fraction of the run's max_overlap (ε Δt / β): it sweeps on (Gauss–Seidel alone).
FINISHER_OVERLAP = 0.1
#: ... and more than this fraction of the velocity gravity gives in a step, |g| Δt (what a
#: solve must carry at least): Gauss–Seidel's own sweeps stop at about 1.5 % of it in a deep
#: bed (docs/stress.md), a swamped solve left up to 90 % (the held punch of test_cli), and
#: at large steps (Δt = 1e-2) the overlap bound alone asks for 0.05 % of it, which no
#: budget buys (tests/stress' deposition at 1e-2 then blew up, every step at the cap).
FINISHER_GRAVITY = 0.1


@dataclass
class FaceProblem:
    """One solve's contacts (the solved rows, in sweep order) and the arrays the sweeps
    update in place.

    Attributes
    ----------
    kind, candidate, antagonist : (n,) int64
    frame : (n, d, d) local frames, the normal first
    radius, inv_mass, inv_inertia : (N,) [m], [1/kg], [1/(kg·m²)]
    punch_inv_mass : 1/M_p for a force-driven punch, else 0 [1/kg]
    w_n, w_t : (n,) the Delassus diagonals [1/kg]
    shift : (n,) the gap shift s of the law u_n + s ≥ 0 [m/s]
    friction : (n,) μ
    velocity, spin, punch_velocity : the bodies' velocities, updated in place [m/s], [rad/s]
    impulse : (n, d) the local impulses [N·s], in place
    status : (n,) int64 statuses, in place
    """

    kind: np.ndarray
    candidate: np.ndarray
    antagonist: np.ndarray
    frame: np.ndarray
    radius: np.ndarray
    inv_mass: np.ndarray
    inv_inertia: np.ndarray
    punch_inv_mass: float
    w_n: np.ndarray
    w_t: np.ndarray
    shift: np.ndarray
    friction: np.ndarray
    velocity: np.ndarray
    spin: np.ndarray
    punch_velocity: np.ndarray
    impulse: np.ndarray
    status: np.ndarray


@dataclass(frozen=True)
class Finished:
    """What :func:`solve` did: Gauss–Seidel ``sweeps``, the relative change of the last
    sweep (``residual``; the one before a correction the safeguard undid), the
    sweep-equivalents of the corrections (``corrections``: CG products plus
    ``PASSES_A_CORRECTION`` a correction), corrections tried and kept."""

    sweeps: int
    residual: float
    corrections: int
    tried: int
    kept: int


def _gate(
    sweep: Callable[[int, float], tuple[int, float]],
    problem: FaceProblem,
    work: _Work | None,
    limit: float,
    chunk: int,
    budget: int,
    change: float,
) -> tuple[int, float]:
    """The law's gate (step 8 of the module docstring): while the law is broken by more
    than ``limit`` [m/s], ``chunk`` Gauss–Seidel sweeps more, within ``budget``
    sweep-equivalents (a check is one); ``change`` is that of the last sweep before it.
    Returns (sweep-equivalents, the change of the last sweep). Whether the law holds in the
    end the caller measures (dem.nscd: the step's violation, at no cost to the budget)."""
    gradient = work.gradient if work is not None else np.empty_like(problem.impulse)
    spent = 0
    while spent < budget:
        kernels.face_residual(
            problem.kind, problem.candidate, problem.antagonist, problem.frame, problem.radius,
            problem.velocity, problem.spin, problem.punch_velocity, problem.shift, gradient,
        )  # fmt: skip
        spent += 1
        if not (gradient.size and -gradient[:, 0].min() > limit) or spent >= budget:
            return spent, change
        # The change rule is blind here (that is why the gate is): a fixed chunk.
        done, change = sweep(min(chunk, budget - spent), 0.0)
        spent += done
    return spent, change


def violation_limit(
    max_overlap: float, overlap_correction: float, dt: float, gravity: float
) -> float:
    """The law violation [m/s] beyond which a finisher's last solve is not done (step 8): the
    larger of the one that sustains ``FINISHER_OVERLAP`` of ``max_overlap`` [m] (ε Δt / β,
    β = ``overlap_correction``) and ``FINISHER_GRAVITY`` ``gravity`` Δt [m/s² · s]; inf
    without overlap correction or ``max_overlap``."""
    if not overlap_correction > 0 or not np.isfinite(max_overlap):
        return np.inf
    overlap = FINISHER_OVERLAP * max_overlap * overlap_correction / dt
    return max(overlap, FINISHER_GRAVITY * gravity * dt)


def solve(
    sweep: Callable[[int, float], tuple[int, float]],
    problem: FaceProblem,
    tolerance: float,
    budget: int,
    chunk: int,
    iterations: int,
    law_limit: float = np.inf,
) -> Finished:
    """Gauss–Seidel in chunks of ``chunk`` sweeps (``sweep(budget, tolerance) -> (sweeps,
    change)``, stopping at a change ≤ ``tolerance``), each unconverged chunk followed by an
    active-set correction of at most ``iterations`` CG products, and once the sweeps
    converge, the law's gate at ``law_limit`` [m/s] (inf: none; :func:`violation_limit`)
    (module docstring),
    within ``budget`` sweep-equivalents in all."""
    sweeps = corrections = tried = kept = 0
    work = None
    saved = None  # the state before the last correction, and the change it was taken at
    length = chunk
    while True:
        left = budget - sweeps - corrections
        done, residual = sweep(min(length, left), tolerance)
        sweeps += done
        left -= done
        if saved is not None:  # the safeguard (step 6) judges the last correction
            if residual > saved[-1] and residual > tolerance:
                _restore(problem, saved)
                residual = saved[-1]
                length *= 2
            else:
                kept += 1
                length = chunk
            saved = None
        # A correction needs room for its passes and at least one sweep after it (the
        # convergence is judged by a sweep); else the rest of the budget is swept.
        cg = min(iterations, left - PASSES_A_CORRECTION - 1)
        if residual <= tolerance or cg < 1:
            if residual > tolerance and left > 0:
                done, residual = sweep(left, tolerance)
                sweeps += done
                left -= done
            if residual <= tolerance and np.isfinite(law_limit):
                done, residual = _gate(sweep, problem, work, law_limit, chunk, left, residual)
                sweeps += done
                if residual > tolerance and left - done > 0:
                    done, residual = sweep(left - done, tolerance)
                    sweeps += done
            return Finished(sweeps, residual, corrections, tried, kept)
        if work is None:
            work = _Work(problem)
        saved = (
            problem.impulse.copy(), problem.status.copy(), problem.velocity.copy(),
            problem.spin.copy(), problem.punch_velocity.copy(), residual,
        )  # fmt: skip
        cost = _correct(problem, work, cg)
        corrections += cost
        tried += 1
        if cost == 0:  # nothing carries a normal impulse: no face to correct on
            saved = None


def _restore(problem: FaceProblem, saved: tuple) -> None:
    """Put back the impulses, statuses and velocities from before a correction."""
    impulse, status, velocity, spin, punch_velocity, _ = saved
    problem.impulse[:] = impulse
    problem.status[:] = status
    problem.velocity[:] = velocity
    problem.spin[:] = spin
    problem.punch_velocity[:] = punch_velocity


class _Work:
    """The work arrays of a solve's corrections (allocated once a solve)."""

    def __init__(self, problem: FaceProblem) -> None:
        shape = problem.impulse.shape
        self.mask = np.zeros(shape)
        self.inv_diagonal = np.zeros(shape)
        self.rhs = np.empty(shape)
        self.x = np.empty(shape)
        self.residual = np.empty(shape)
        self.gradient = np.empty(shape)
        self.z = np.empty(shape)
        self.p = np.empty(shape)
        self.q = np.empty(shape)
        self.dv = np.empty_like(problem.velocity)
        self.dw = np.empty_like(problem.spin)
        self.dp = np.empty_like(problem.punch_velocity)
        diagonal = np.empty(shape)
        diagonal[:, 0] = problem.w_n
        diagonal[:, 1:] = problem.w_t[:, None]
        self.inverse = 1.0 / diagonal


def _correct(problem: FaceProblem, work: _Work, iterations: int) -> int:
    """One active-set correction (steps 2–5 of the module docstring); returns its cost in
    sweep-equivalents (0: no contact carries a normal impulse)."""
    loaded = problem.impulse[:, 0] > 0.0
    if not loaded.any():
        return 0
    geometry = (problem.kind, problem.candidate, problem.antagonist, problem.frame, problem.radius)
    bodies = (problem.inv_mass, problem.inv_inertia, problem.punch_inv_mass)
    kernels.face_residual(
        *geometry, problem.velocity, problem.spin, problem.punch_velocity, problem.shift,
        work.gradient,
    )  # fmt: skip
    mask = work.mask
    mask[:, 0] = loaded
    mask[:, 1:] = (loaded & (problem.status == STATUS_STICK))[:, None]
    # The face's Newton step, then the face reduced where the step leaves the cones (a
    # contact the step would pull apart leaves A, a sticking one it would push out of its
    # cone slides), and the step solved again from the last one on the smaller face,
    # within the correction's CG iterations.
    products = 0
    work.x[:] = 0.0
    impulse, friction = problem.impulse, problem.friction
    for _ in range(FACE_ROUNDS):
        np.multiply(mask, work.inverse, out=work.inv_diagonal)
        np.multiply(mask, work.gradient, out=work.rhs)
        np.negative(work.rhs, out=work.rhs)
        products += kernels.conjugate_gradient(
            *geometry, *bodies, mask, work.inv_diagonal, work.rhs, work.x, iterations - products,
            CG_TOLERANCE, work.dv, work.dw, work.dp, work.residual, work.z, work.p, work.q,
        )  # fmt: skip
        trial = impulse + mask * work.x
        pulled = (mask[:, 0] > 0.0) & (trial[:, 0] < 0.0)
        outside = (mask[:, 1] > 0.0) & (
            np.linalg.norm(trial[:, 1:], axis=1) > friction * trial[:, 0]
        ) & ~pulled  # fmt: skip
        if products >= iterations or not (pulled.any() or outside.any()):
            break
        mask[pulled] = 0.0
        mask[outside, 1:] = 0.0
        work.x *= mask
    kernels.limit_step(work.x, mask, work.inverse, impulse, TRUST)
    kernels.apply_correction(
        *geometry, *bodies, friction, work.x, mask, impulse, problem.status, problem.velocity,
        problem.spin, problem.punch_velocity,
    )  # fmt: skip
    return products + PASSES_A_CORRECTION


def warm_up() -> None:
    """Compile (or load from the cache) this module's kernels on a two-sphere column, in
    2D and 3D (the set-up's warm-up, dem/_kernels/warm.py, and benchmarks call it so that
    no timed solve compiles them)."""
    for dim in (2, 3):
        frame = np.zeros((2, dim, dim))
        for row in range(2):
            frame[row] = np.eye(dim)[[dim - 1, *range(dim - 1)]]  # n = e_vertical first
        problem = FaceProblem(
            kind=np.array([1, 0], dtype=np.int64),  # the floor under sphere 0, then 0–1
            candidate=np.array([0, 1], dtype=np.int64),
            antagonist=np.array([4, 0], dtype=np.int64),
            frame=frame, radius=np.ones(2), inv_mass=np.ones(2), inv_inertia=np.ones(2) * 2.5,
            punch_inv_mass=0.0, w_n=np.array([1.0, 2.0]), w_t=np.array([3.5, 7.0]),
            shift=np.zeros(2), friction=np.full(2, 0.3), velocity=-np.ones((2, dim)),
            spin=np.zeros((2, 1 if dim == 2 else 3)), punch_velocity=np.zeros(dim),
            impulse=np.full((2, dim), 0.0), status=np.zeros(2, dtype=np.int64),
        )  # fmt: skip
        problem.impulse[:, 0] = 0.5
        problem.status[:] = STATUS_STICK
        _correct(problem, _Work(problem), 2)
