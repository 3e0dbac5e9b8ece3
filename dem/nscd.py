"""One step of non-smooth contact dynamics (Moreau–Jean θ-scheme) for spheres.

Paper eq. (1)–(3); DESIGN.md, Mechanics. :func:`nscd_step` advances a scene by Δt:

1. **Drive the punch**: its velocity for the step, v_p (imposed profile), or its free
   velocity under the imposed force (force drive: the punch translates vertically only,
   loaded by the force F and not by its own weight, so F is the whole load it applies).
2. **Middle configuration**: q_m = q_k + (1 − θ) Δt v_k, for the particles and a
   force-driven punch; a velocity-driven punch moves by (1 − θ) Δt v_p, then θ Δt v_p.
3. **Detection** at q_m (:class:`dem.detection.Detector`): candidates with their gaps g,
   normals n (antagonist → candidate); those with g ≤ alert distance enter the solver.
   After the solve (6), if the bodies approach each other by more than the table covers
   (2·max|v_{k+1}|·Δt > :attr:`~dem.detection.Detector.coverage`: a pair missing from the
   table could close unseen), the skin is widened to twice that travel and the step
   redone from here, warm-started like the first detection from the previous step's
   impulses (at most ``MAX_DETECTION_ROUNDS`` detections; StepReport.widened_skin). The
   impulses of the solve with the too-narrow skin are not carried over: they were found
   without the pairs the table missed, and warm-starting from them let fast punches and
   loose beds overlap past mechanics.max_overlap (tests/stress, tests/test_fem_geometry).
4. **Free velocity**: v_free = v_k + Δt g (gravity; spins unchanged: no torques).
5. **Local frames and Delassus blocks** (diagonal for spheres, see dem/_kernels/nscd.py).
6. **NSGS** (Gauss–Seidel over contacts, warm-started from the previous step's impulses)
   with the local law below, to the tolerance of :class:`NscdParameters`, in its sweep
   order and relaxation, serial (dem/_kernels/gauss_seidel.py) or in parallel
   (dem/parallel_sweep.py). Serial solves of ``dem.spatial_order.COMPACT_ROWS`` contacts
   and more are swept over compact copies of their arrays, the bodies stored in the order
   the sweep first touches them; from ``SPATIAL_ORDER_ROWS`` in the Morton order of the
   contact points (the caches: on a shuffled bed, 57 ns CPU a contact-sweep at 10³, 152 at
   10⁵ in the table's order, 55 in this one; benchmarks/bench_scale.py --probe); smaller
   solves in the table's order, in place (dem/spatial_order.py).
   ``max_iterations`` bounds the sweeps of the whole step: every solve of it (the
   active-set rounds of 6, the redone detections of 3) draws on one budget, and a step
   that spends it before its last solve converges is reported unconverged; a solve or a
   round that another may follow keeps ``RESERVE`` of what is left for it. With
   ``finisher="active_set"`` the sweeps come in chunks with CG corrections on the active
   set between them (dem/active_set.py), each CG iteration a sweep of the budget.
7. **Update**: v_{k+1} from the sweeps; q_{k+1} = q_m + θ Δt v_{k+1}.

**The local law, with its gap shift.** The middle configurations of two successive steps
are Δt v_{k+1} apart (q_m^{k+1} = q_{k+1} + (1 − θ) Δt v_{k+1} = q_m^k + Δt v_{k+1}), so
the law constrains the relative normal velocity u_n = u_n^{k+1}:

    r_n ≥ 0,   u_n + s ≥ 0,   r_n (u_n + s) = 0,   with Coulomb friction on r_t,

where s = g/Δt for a contact still open at q_m (g ≥ 0: it may close exactly, and there
is no force at a distance: r_n > 0 only if the gap would otherwise close within the
step); s = β g/Δt for an overlapping one (g < 0: it separates at β |g|/Δt, undoing a
fraction β = ``overlap_correction`` of the overlap a step — without it the solver's
residual velocity on persistent contacts lets overlaps drift deeper step after step);
and, with restitution e > 0 on a contact predicted to close (g + Δt u_n^free ≤ 0) while
approaching (u_n^k < 0), s = −e |u_n^k| (Newton's law; the bodies then rebound without
closing the last g⁺ — an O(Δt) position error, the velocity exact).

**Penetration bound.** For g ≥ 0 the next middle gap is g + Δt u_n ≥ 0, and for g < 0 it
is at least (1 − β) g: a step never deepens an overlap beyond the solver's violation of
the law, ε = max(0, −(u_n + s)) over the solved contacts (StepReport.violation), times Δt,
plus the curvature of the contact over the step (|u_t|² Δt² / (2 (R_i + R_j)) for a
rolling or sliding pair); overlaps left by these decay by the factor 1 − β a step, to a
level of order ε Δt / β on persistent contacts. The end-of-step gap is g + θ Δt u_n.
The sweeps stop on the change of the impulses, not on ε: in a deep bed at rest
Gauss–Seidel's impulses change slowly while ε stays near 1.5 % of g Δt (measured on the
flagship's 1000-grain bed, tolerance 1e-4, docs/stress.md), so the persistent overlap is
about 0.3 g Δt²: 3 µm at Δt = 1e-3 s, 0.3 mm at Δt = 1e-2 s (beyond the blow-up check).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from dem import active_set, parallel_sweep, spatial_order
from dem._kernels import gauss_seidel
from dem._kernels import nscd as kernels
from dem.contacts import SPHERE_PUNCH, SPHERE_SPHERE, SPHERE_WALL, CandidateTable
from dem.detection import Detector
from dem.errors import InputError
from dem.obstacles import DRIVE_FORCE, DRIVE_VELOCITY
from dem.scene import Scene
from dem.step_report import StepReport

#: Rounds of active-set growth allowed in one step (each resumes the sweeps).
MAX_ACTIVE_SET_ROUNDS = 10
#: Detections allowed in one step: the first, then up to two with a widened skin.
MAX_DETECTION_ROUNDS = 3
#: The share of a step's sweep budget left that a solve keeps for a redetection that may
#: follow, and an active-set round for a round that may follow (each spent on its own
#: contacts when none does). Without it, a first solve that spent the budget left the
#: next none: its new contacts closed with no force (tests/stress' 3D deposition at
#: Δt = 1e-2, μ = 1: step 2 swept 6000 times, then not at all, and a sphere went 0.97 mm
#: into a wall). A quarter is a choice, not a tuned value: it changes only solves that
#: would spend more than three quarters of what is left (none on the smoke baseline).
RESERVE = 0.25
#: A widened skin is this many times the step's travel: the table then covers the next
#: step's travel too before the displacement rule (skin/2) rebuilds it.
SKIN_MARGIN = 2.0
#: Orders the sweeps may visit the contacts in (NscdParameters.sweep_order).
SWEEP_ORDERS = ("table", "upward", "downward")

__all__ = [
    "SWEEP_ORDERS",
    "NscdParameters",
    "StepReport",
    "contact_friction",
    "nscd_step",
    "punch_drive_velocity",
]


@dataclass(frozen=True)
class NscdParameters:
    """Parameters of the NSCD step.

    Attributes
    ----------
    dt : time step [s], > 0
    theta : θ of the Moreau–Jean scheme, in [0.5, 1]
    tolerance : NSGS stops when the relative change of the impulses over a sweep is below it
    max_iterations : cap on NSGS sweeps a step
    alert_distance : candidates with a gap below it enter the solver [m]
    drive_punch : whether the punch follows its drive (False: held still, e.g. while the
        bed is deposited)
    overlap_correction : β in [0, 1]: an overlapping contact separates at β |g| / Δt
    sweep_order : the order the Gauss–Seidel sweeps visit the contacts, one of
        :data:`SWEEP_ORDERS`: "table" (the candidate table's sorted order), "upward"
        (by the height of the contact point along −gravity, from the supports up), or
        "downward" (from the free surface down); without gravity "upward" and
        "downward" are the table order
    symmetric : alternate the direction of successive sweeps (symmetric Gauss–Seidel)
    relaxation : ω in (0, 2): each contact's update is r ← proj_K(ω r_new + (1 − ω) r_old)
        (1: plain Gauss–Seidel)
    parallel : sweep the contacts by slabs of the bed in parallel (dem/parallel_sweep.py):
        Gauss–Seidel in slab order, bitwise the same on any number of threads; below 50 000
        solved contacts the serial sweep
    finisher : one of :data:`dem.active_set.FINISHERS`: "active_set", the default (every
        ``finisher_sweeps`` unconverged sweeps, a CG correction on the active set of at most
        ``finisher_iterations`` iterations, each counted as a sweep against
        ``max_iterations``; dem/active_set.py), or "none" (Gauss–Seidel alone)
    finisher_sweeps : Gauss–Seidel sweeps between two corrections, >= 1
    finisher_iterations : CG iterations a correction, at most, >= 1
    max_overlap : the overlap the run stops at [m] (``mechanics.max_overlap`` × R_min; inf:
        none). With the finisher, a step's last solve is not done while its law violation
        ε sustains more than ``active_set.FINISHER_OVERLAP`` of it (ε Δt / β, the penetration
        bound above) and exceeds ``active_set.FINISHER_GRAVITY`` |g| Δt: it sweeps on, Gauss–Seidel alone,
        and a step whose budget runs out first is unconverged (dem/active_set.py, "the
        law's gate")
    """

    dt: float
    theta: float = 0.5
    tolerance: float = 1e-4
    max_iterations: int = 2000
    alert_distance: float = 0.0
    drive_punch: bool = True
    overlap_correction: float = 0.05
    sweep_order: str = "table"
    symmetric: bool = False
    relaxation: float = 1.0
    parallel: bool = False
    finisher: str = "active_set"
    finisher_sweeps: int = 20
    finisher_iterations: int = 10
    max_overlap: float = np.inf

    def __post_init__(self) -> None:
        if not self.dt > 0:
            raise InputError("mechanics.dt", self.dt, "must be > 0")
        if not 0.5 <= self.theta <= 1.0:
            raise InputError("mechanics.theta", self.theta, "must be in [0.5, 1]")
        if not self.tolerance > 0:
            raise InputError("mechanics.tolerance", self.tolerance, "must be > 0")
        if self.max_iterations < 1:
            raise InputError("mechanics.max_iterations", self.max_iterations, "must be >= 1")
        if not 0.0 <= self.overlap_correction <= 1.0:
            raise InputError(
                "mechanics.overlap_correction", self.overlap_correction, "must be in [0, 1]"
            )
        if self.sweep_order not in SWEEP_ORDERS:
            raise InputError(
                "mechanics.sweep_order", self.sweep_order, f"must be one of {list(SWEEP_ORDERS)}"
            )
        if not 0.0 < self.relaxation < 2.0:
            raise InputError("mechanics.relaxation", self.relaxation, "must be in (0, 2)")
        if self.finisher not in active_set.FINISHERS:
            raise InputError(
                "mechanics.finisher", self.finisher, f"must be one of {list(active_set.FINISHERS)}"
            )
        if self.finisher_sweeps < 1:
            raise InputError("mechanics.finisher_sweeps", self.finisher_sweeps, "must be >= 1")
        if not self.max_overlap > 0:
            raise InputError("mechanics.max_overlap", self.max_overlap, "must be > 0")
        if self.finisher_iterations < 1:
            raise InputError(
                "mechanics.finisher_iterations", self.finisher_iterations, "must be >= 1"
            )


def punch_drive_velocity(scene: Scene, dt: float) -> float:
    """Vertical velocity of a velocity-driven punch over the next step [m/s].

    Descends at the drive's speed until its face is ``drive.depth`` below the bed's
    surface reference, arriving exactly there, then holds (velocity 0).
    """
    punch = scene.punch
    target = punch.surface_reference - punch.drive.depth
    remaining = max(punch.face_height - target, 0.0)
    return -min(punch.drive.speed, remaining / dt)


def contact_friction(scene: Scene, kind: np.ndarray, candidate: np.ndarray, antagonist: np.ndarray):
    """Friction μ and restitution e of each candidate, from the materials of its two bodies."""
    materials = scene.materials
    own = scene.bodies.material[candidate]
    other = np.empty_like(own)
    spheres = kind == SPHERE_SPHERE
    other[spheres] = scene.bodies.material[antagonist[spheres]]
    walls = kind == SPHERE_WALL
    other[walls] = scene.walls.material[antagonist[walls]]
    punch = kind == SPHERE_PUNCH
    if np.any(punch):
        other[punch] = scene.punch.material
    return materials.friction[own, other], materials.restitution[own, other]


def nscd_step(scene: Scene, detector: Detector, params: NscdParameters) -> StepReport:
    """Advance ``scene`` by one step, in place (the step order is in the module docstring).

    Returns the :class:`StepReport`. The candidate table of the scene is replaced by the
    detector's, with the step's impulses [N·s] and statuses.
    """
    dt, theta = params.dt, params.theta
    bodies, punch = scene.bodies, scene.punch
    dim = scene.dim
    movable = ~bodies.fixed
    inv_mass = np.where(movable, 1.0 / bodies.mass, 0.0)
    inv_inertia = np.where(movable, 1.0 / bodies.inertia, 0.0)

    # 1. The punch's velocity over the step (and its inverse mass if it is a free body).
    punch_velocity = np.zeros(dim)
    punch_inv_mass = 0.0
    start_punch_velocity = np.zeros(dim)
    if punch is not None:
        start_punch_velocity = punch.velocity.copy()
        if params.drive_punch and punch.drive.mode == DRIVE_VELOCITY:
            punch_velocity[-1] = punch_drive_velocity(scene, dt)
        elif params.drive_punch and punch.drive.mode == DRIVE_FORCE:
            punch_inv_mass = 1.0 / punch.mass
            punch_velocity[-1] = punch.velocity[-1] - dt * punch.drive.force * punch_inv_mass

    # 2. Middle configuration.
    start_velocity = bodies.velocity.copy()
    start_spin = bodies.spin.copy()
    bodies.position += (1.0 - theta) * dt * start_velocity
    if punch is not None:
        # A prescribed punch moves with its known velocity of the step, so that it travels
        # exactly Δt·v_p (and stops exactly at its depth); a free punch like a particle.
        prescribed = punch_inv_mass == 0.0
        punch.centre += (
            (1.0 - theta) * dt * (punch_velocity if prescribed else start_punch_velocity)
        )

    # 3. Detection at the middle configuration, then 4–6 over its table. When the solved
    # velocities approach two bodies by more than the table is known to cover (a pair
    # missing from it could close unseen), the skin is widened to cover that travel and the
    # step is redone from the detection (the previous table's impulses still warm-start it).
    # All the solves of the step share one budget of max_iterations sweeps; a solve that
    # may be redone keeps RESERVE of what is left for the redone one, and spends it on its
    # own table when no redetection follows.
    previous_table = scene.candidates
    widened_skin = 0.0
    iterations = corrections = 0
    sweep_time = sweep_cpu_time = 0.0
    for detection_round in range(1, MAX_DETECTION_ROUNDS + 1):
        table = detector.update(bodies, scene.walls, punch, table=previous_table)
        last = detection_round == MAX_DETECTION_ROUNDS
        reserve = 0 if last else int(RESERVE * (params.max_iterations - iterations))
        for continued in (False, True):
            solution = _solve(
                scene, table, params, inv_mass, inv_inertia, punch_inv_mass, start_velocity,
                start_spin, start_punch_velocity, punch_velocity.copy(),
                params.max_iterations - iterations - (0 if continued else reserve),
                continued or not reserve,
            )  # fmt: skip
            iterations += solution.iterations
            corrections += solution.corrections
            sweep_time += solution.sweep_time
            sweep_cpu_time += solution.sweep_cpu_time
            travel = 2.0 * dt * _fastest(solution.velocity, solution.punch_velocity)
            redo = travel > detector.coverage and not last
            settled = _converged(solution, params, scene)
            if continued or redo or settled or not reserve or iterations >= params.max_iterations:
                break
            # The reserve is not needed for a redetection: the same table, solved on from
            # the impulses just found.
            table.impulse[:] = solution.impulse
            table.status[:] = solution.status
        if not redo:
            break
        widened_skin = max(detector.skin, SKIN_MARGIN * travel)
        detector.widen(widened_skin)  # and rebuild: the displacement since the last one is gone
    scene.candidates = table
    velocity, spin, punch_velocity = solution.velocity, solution.spin, solution.punch_velocity
    impulse, solved, frame = solution.impulse, solution.solved, solution.frame
    n_all = table.count

    table.impulse[:] = impulse
    table.status[:] = solution.status

    # 7. Update.
    bodies.velocity[:] = velocity
    bodies.spin[:] = spin
    bodies.position += theta * dt * velocity
    if punch is not None:
        punch.velocity[:] = punch_velocity
        punch.centre += theta * dt * punch_velocity
    scene.time += dt
    scene.step += 1

    # Report: forces from the global impulses P = Σ_k r_k frame_k (antagonist on candidate).
    global_impulse = np.einsum("ak,akd->ad", impulse, frame) if n_all else np.zeros((0, dim))
    on_punch = table.kind == SPHERE_PUNCH
    on_walls = table.kind == SPHERE_WALL
    end_gap = table.gap + theta * dt * solution.end_u_n
    return StepReport(
        iterations=int(iterations),
        residual=solution.residual,
        converged=_converged(solution, params, scene),
        candidates=table.count,
        solved=int(np.count_nonzero(solved)),
        contacts=int(np.count_nonzero(impulse[:, 0] > 0.0)) if n_all else 0,
        punch_force=float(-global_impulse[on_punch, -1].sum() / dt),
        wall_force=global_impulse[on_walls].sum(axis=0) / dt,
        min_gap=float(end_gap[solved].min()) if solved.any() else np.inf,
        reach=_reach(bodies.velocity, punch_velocity, dt, detector.threshold),
        widened_skin=widened_skin,
        covered=bool(travel <= detector.coverage),
        violation=solution.violation,
        sweep_time=sweep_time,
        sweep_cpu_time=sweep_cpu_time,
        correction_iterations=int(corrections),
        pending=bool(solution.pending),
    )


@dataclass
class _Solution:
    """Velocities and impulses of one solve of a step (steps 4–6) over one table."""

    velocity: np.ndarray
    spin: np.ndarray
    punch_velocity: np.ndarray
    impulse: np.ndarray
    status: np.ndarray
    solved: np.ndarray
    end_u_n: np.ndarray
    frame: np.ndarray
    iterations: int
    residual: float
    violation: float
    pending: bool  # candidates closed by the solved velocities were left out (rounds spent)
    sweep_time: float = 0.0  # wall [s] in the sweep kernel
    sweep_cpu_time: float = 0.0  # process CPU [s] in the sweep kernel
    corrections: int = 0  # sweep-equivalents of the finisher's corrections (in iterations)


def _solve(
    scene: Scene,
    table: CandidateTable,
    params: NscdParameters,
    inv_mass: np.ndarray,
    inv_inertia: np.ndarray,
    punch_inv_mass: float,
    start_velocity: np.ndarray,
    start_spin: np.ndarray,
    start_punch_velocity: np.ndarray,
    punch_velocity: np.ndarray,
    budget: int,
    gated: bool,
) -> _Solution:
    """Steps 4–6 of :func:`nscd_step` over ``table`` (at the middle configuration);
    ``punch_velocity`` is the punch's velocity of the step before the solve (updated in
    place for a force-driven punch); at most ``budget`` sweeps over all active-set rounds;
    ``gated``: the finisher's law gate on its last round (a solve that a redetection may
    follow is not gated: the redone one would undo what the sweeping-on bought, and it
    would spend the budget the redone solve needs)."""
    dt = params.dt
    bodies = scene.bodies
    dim = scene.dim
    movable = ~bodies.fixed

    # 5. Local frames and the diagonal of the Delassus blocks, for every candidate.
    n_all = table.count
    frame = np.empty((n_all, dim, dim))
    w_n = np.empty(n_all)
    w_t = np.empty(n_all)
    kernels.build_frames(
        table.kind, table.candidate, table.antagonist, table.normal, bodies.radius, inv_mass,
        inv_inertia, punch_inv_mass, frame, w_n, w_t,
    )  # fmt: skip

    # 4. Free velocity, and the normal velocities the selection and the law's shift need.
    velocity = start_velocity.copy()
    velocity[movable] += dt * scene.gravity
    spin = start_spin.copy()
    free_u_n = np.empty(n_all)
    kernels.relative_normal_velocity(
        table.kind, table.candidate, table.antagonist, frame, bodies.radius, velocity, spin,
        punch_velocity, free_u_n,
    )  # fmt: skip
    # Candidates within the alert distance, or predicted to come within it, are solved;
    # the others carry no impulse unless the solved velocities bring them to contact.
    friction, restitution = contact_friction(scene, table.kind, table.candidate, table.antagonist)
    start_u_n = np.empty(n_all)
    kernels.relative_normal_velocity(
        table.kind, table.candidate, table.antagonist, frame, bodies.radius, start_velocity,
        start_spin, start_punch_velocity, start_u_n,
    )  # fmt: skip
    closing = table.gap + dt * free_u_n <= 0.0
    newton = np.where(closing, restitution * np.maximum(-start_u_n, 0.0), 0.0)
    # Open gaps may close exactly; overlaps are undone at a fraction β of their depth a step.
    gap_shift = np.where(table.gap >= 0.0, table.gap, params.overlap_correction * table.gap) / dt
    shift = np.where(newton > 0.0, -newton, gap_shift)
    impulse = np.where(table.gap[:, None] <= params.alert_distance, table.impulse, 0.0)
    status = np.zeros(n_all, dtype=np.int64)
    solved = (table.gap <= params.alert_distance) | (
        table.gap + dt * free_u_n <= params.alert_distance
    )

    # 6. NSGS, warm-started; then the active set grows by any unsolved candidate that the
    # solved velocities close, and the sweeps resume (rarely more than one round).
    iterations, residual, rounds, pending = 0, 0.0, 0, False
    sweep_time = sweep_cpu_time = 0.0
    corrections = 0
    rows = spatial_order.spatial_rows(np.flatnonzero(solved), table.kind, table.point)
    warm = rows
    end_u_n = np.empty(n_all)
    while rows.size:
        rounds += 1
        sub_impulse = np.ascontiguousarray(impulse[rows])
        sub_status = np.zeros(rows.size, dtype=np.int64)
        arguments = (table.kind[rows], table.candidate[rows], table.antagonist[rows], frame[rows])
        if warm.size:
            kernels.apply_impulses(
                *arguments, bodies.radius, inv_mass, inv_inertia, velocity, spin, punch_velocity,
                punch_inv_mass, sub_impulse,
            )  # fmt: skip
        sub_status[:] = table.status[rows]
        sweep_arguments = (
            params, scene, table, rows, arguments, w_n, w_t, shift, friction, inv_mass,
            inv_inertia, punch_inv_mass, velocity, spin, punch_velocity, sub_impulse, sub_status,
        )  # fmt: skip
        # A round that may be followed by another keeps RESERVE of the budget left for it,
        # and sweeps on with it when no contact is reached (with the finisher's law gate).
        reserve = int(RESERVE * (budget - iterations)) if rounds < MAX_ACTIVE_SET_ROUNDS else 0
        for continued in (False, True):
            wall, cpu = time.perf_counter(), time.process_time()
            allowed = budget - iterations - (0 if continued else reserve)
            if params.finisher != "none":
                # The law's gate only on a solve no round follows: a round's sweeps on
                # the grown set would undo the sweeping-on it bought.
                finished = _finish(sweep_arguments, allowed, gated and (continued or not reserve))
                sweeps, residual = finished.sweeps + finished.corrections, finished.residual
                corrections += finished.corrections
            else:
                sweeps, residual = _sweeps(*sweep_arguments, allowed)
            sweep_time += time.perf_counter() - wall
            sweep_cpu_time += time.process_time() - cpu
            iterations += sweeps
            impulse[rows] = sub_impulse
            status[rows] = sub_status
            kernels.relative_normal_velocity(
                table.kind, table.candidate, table.antagonist, frame, bodies.radius, velocity,
                spin, punch_velocity, end_u_n,
            )  # fmt: skip
            reached = ~solved & (table.gap + dt * end_u_n <= 0.0)
            met = residual <= params.tolerance and (
                params.finisher == "none"
                or -np.min(end_u_n[rows] + shift[rows]) <= _violation_limit(params, scene)
            )
            if continued or reached.any() or met or not reserve:
                break
        pending = bool(reached.any())
        if not pending or rounds >= MAX_ACTIVE_SET_ROUNDS or iterations >= budget:
            break
        solved |= reached
        rows = spatial_order.spatial_rows(np.flatnonzero(solved), table.kind, table.point)
        warm = np.zeros(0, dtype=np.int64)  # impulses already in the velocities; new rows at 0
        impulse[reached] = 0.0

    # How far the solved velocities break the law u_n + s ≥ 0 (the sweeps stop on the change
    # of the impulses, not on this): each step deepens a middle gap by at most Δt times it.
    # Over the solved contacts and any candidate the final velocities close that a spent
    # sweep budget left out of the solve (pending): it closes with no force, and the bound
    # on what the step deepens must see it too.
    if rounds:
        closing = solved | (table.gap + dt * end_u_n <= 0.0)
        broken = np.maximum(-(end_u_n + shift), 0.0)[closing]
    else:
        broken = np.zeros(0)
    violation = float(broken.max()) if broken.size else 0.0
    return _Solution(
        velocity, spin, punch_velocity, impulse, status, solved, end_u_n, frame,
        int(iterations), float(residual), violation, pending, sweep_time, sweep_cpu_time,
        int(corrections),
    )  # fmt: skip


def _finish(sweep_arguments: tuple, budget: int, gated: bool) -> active_set.Finished:
    """The solve's sweeps in chunks with the active-set corrections between them
    (:func:`dem.active_set.solve`) over the rows of ``sweep_arguments`` (:func:`_sweeps`'
    arguments but the budget), ``gated``: with the law's gate (:func:`_violation_limit`)."""
    (params, scene, _, rows, arguments, w_n, w_t, shift, friction, inv_mass, inv_inertia,
     punch_inv_mass, velocity, spin, punch_velocity, sub_impulse, sub_status) = sweep_arguments  # fmt: skip
    kind, candidate, antagonist, frame = arguments
    radius = scene.bodies.radius
    problem = active_set.FaceProblem(
        kind, candidate, antagonist, frame, radius, inv_mass, inv_inertia, punch_inv_mass,
        w_n[rows], w_t[rows], shift[rows], friction[rows], velocity, spin,
        punch_velocity, sub_impulse, sub_status,
    )  # fmt: skip
    return active_set.solve(
        lambda chunk, tolerance: _sweeps(*sweep_arguments, chunk, tolerance), problem,
        params.tolerance, budget, params.finisher_sweeps, params.finisher_iterations,
        _violation_limit(params, scene) if gated else np.inf,
    )  # fmt: skip


def _converged(solution: _Solution, params: NscdParameters, scene: Scene) -> bool:
    """The step's verdict: the change rule met, no contact pending, and with the finisher
    the law's gate (:func:`_violation_limit`)."""
    if not solution.residual <= params.tolerance or solution.pending:
        return False
    return params.finisher == "none" or solution.violation <= _violation_limit(params, scene)


def _violation_limit(params: NscdParameters, scene: Scene) -> float:
    """The finisher's law gate of this step (:func:`dem.active_set.violation_limit`) [m/s]."""
    return active_set.violation_limit(
        params.max_overlap,
        params.overlap_correction,
        params.dt,
        float(np.linalg.norm(scene.gravity)),
    )


def _sweeps(
    params: NscdParameters,
    scene: Scene,
    table: CandidateTable,
    rows: np.ndarray,
    arguments: tuple,
    w_n: np.ndarray,
    w_t: np.ndarray,
    shift: np.ndarray,
    friction: np.ndarray,
    inv_mass: np.ndarray,
    inv_inertia: np.ndarray,
    punch_inv_mass: float,
    velocity: np.ndarray,
    spin: np.ndarray,
    punch_velocity: np.ndarray,
    sub_impulse: np.ndarray,
    sub_status: np.ndarray,
    budget: int,
    tolerance: float | None = None,
) -> tuple[int, float]:
    """Gauss–Seidel over the solved ``rows`` in the order the parameters ask, at most
    ``budget`` sweeps; returns (sweeps, relative change of the last one), (0, inf) when
    the budget is spent."""
    if budget <= 0:
        return 0, np.inf
    order = _sweep_order(params.sweep_order, table.point[rows], scene.gravity)
    common = (
        *arguments, w_n[rows], w_t[rows], shift[rows], friction[rows], scene.bodies.radius,
        inv_mass, inv_inertia, punch_inv_mass, velocity, spin, punch_velocity, sub_impulse,
        sub_status,
    )  # fmt: skip
    # None: the kernel's specialisations without the index array or the relaxation code
    # (dem/_kernels/gauss_seidel.py: the default's loop, about 20 % cheaper a contact).
    relaxation = None if params.relaxation == 1.0 else params.relaxation
    tolerance = params.tolerance if tolerance is None else tolerance
    if not params.parallel:
        if spatial_order.swept_over_copies(rows.size):
            return spatial_order.relabelled_sweeps(
                common, order, params.symmetric, relaxation, tolerance, budget
            )
        return gauss_seidel.sweep_until_change(
            *common, order, params.symmetric, relaxation, tolerance, budget
        )
    return parallel_sweep.sweep(
        scene, arguments, common, order, punch_inv_mass > 0.0, params.symmetric, relaxation,
        tolerance, budget,
    )  # fmt: skip


def _sweep_order(name: str, point: np.ndarray, gravity: np.ndarray) -> np.ndarray | None:
    """The permutation of the solved contacts a sweep visits (NscdParameters.sweep_order);
    None for the table's own order."""
    weight = float(np.linalg.norm(gravity))
    if name == "table" or weight == 0.0:
        return None
    height = point @ (-np.asarray(gravity) / weight)
    # Stable: contacts at equal heights (a row on the floor) keep the table's order.
    order = np.argsort(height if name == "upward" else -height, kind="stable")
    return order.astype(np.int64)


def _fastest(velocity: np.ndarray, punch_velocity: np.ndarray) -> float:
    """The largest speed of a particle or of the punch [m/s]."""
    fastest = float(np.sqrt(np.max(np.sum(velocity**2, axis=1)))) if velocity.size else 0.0
    return max(fastest, float(np.linalg.norm(punch_velocity)))


def _reach(velocity: np.ndarray, punch_velocity: np.ndarray, dt: float, threshold: float) -> float:
    fastest = _fastest(velocity, punch_velocity)
    return 2.0 * fastest * dt / threshold if threshold > 0 else np.inf
