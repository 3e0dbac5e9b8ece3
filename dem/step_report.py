"""What one NSCD step did (:func:`dem.nscd.nscd_step` returns it; the run writes it to
steps.csv and keeps the last one in its checkpoints)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["StepReport"]


@dataclass(frozen=True)
class StepReport:
    """What one step did.

    Attributes
    ----------
    iterations : NSGS sweeps of the step, over all its solver calls (active-set rounds and
        detections with a widened skin), at most ``max_iterations``; with a finisher, the
        sweep-equivalents of its corrections included (``correction_iterations``)
    residual : relative change of the impulses over the last sweep (inf when the step's
        sweep budget was spent before its last solve could sweep)
    converged : residual ≤ tolerance within the step's budget of ``max_iterations`` sweeps,
        no contact ``pending``, and with the finisher the law's violation within its gate
        (dem.nscd.NscdParameters.max_overlap)
    candidates : candidates in the table
    solved : candidates within the alert distance (entered the solver)
    contacts : contacts carrying a force (r_n > 0)
    punch_force : upward force of the bed on the punch [N] (0 without a punch)
    wall_force : (dim,) total force of the walls on the particles [N]
    min_gap : smallest gap at the end of the step among the solved candidates [m]
        (negative: an overlap)
    reach : 2·max|v|·Δt / (alert distance + skin): above 1, two particles may approach
        each other by more than the candidate table covers within one step, so a contact
        can be missed (raise ``detection.skin``)
    widened_skin : the skin [m] the step widened the detector to (0: not widened): the
        solved velocities approached two bodies by more than the table covered, so the
        step was redone with a table that does
    covered : whether the step's travel (2·max|v|·Δt) is within the detector's coverage
        (:attr:`dem.detection.Detector.coverage`); False only when
        ``dem.nscd.MAX_DETECTION_ROUNDS`` widenings did not suffice: a contact may have been missed
    violation : ε, the largest violation of the gap-shifted law max(0, −(u_n + s)) over the
        solved contacts [m/s]: this step deepened a middle gap by at most ε·Δt (see the
        penetration bound of dem.nscd's docstring)
    sweep_time : wall time [s] the step spent in the Gauss–Seidel kernel (all its solves);
        with ``iterations`` and ``solved`` it gives the cost of a contact-sweep, measured
        from outside the kernel (benchmarks/bench_nscd.py)
    sweep_cpu_time : the process's CPU time [s] over the same calls (all threads)
    correction_iterations : the part of ``iterations`` the finisher's corrections spent (CG
        iterations and their passes over the contacts, each one sweep-equivalent:
        dem/active_set.py; 0 without a finisher): the Gauss–Seidel sweeps are
        ``iterations − correction_iterations``
    pending : the step's budget was spent when the solved velocities had closed contacts
        the solve did not include (they close with no force): unconverged whatever the
        residual of the last sweep
    """

    iterations: int
    residual: float
    converged: bool
    candidates: int
    solved: int
    contacts: int
    punch_force: float
    wall_force: np.ndarray
    min_gap: float
    reach: float
    widened_skin: float = 0.0
    covered: bool = True
    violation: float = 0.0
    sweep_time: float = 0.0
    sweep_cpu_time: float = 0.0
    correction_iterations: int = 0
    pending: bool = False
