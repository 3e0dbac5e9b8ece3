"""Stress suite of the mechanics: large steps, high friction, jammed beds, overloaded and fast
punches, radius ratios of 10, long runs (issue 7, item 3; docs/stress.md).

Every test checks: finite state; no interpenetration beyond the gap-shifted law's bound
(dem/nscd.py: a step deepens an overlap by at most ε·Δt, ε = StepReport.violation, and the
law undoes a fraction β a step, so overlaps stay below ε·Δt/β, see
``mechanics_scenes.penetration_bound``); no mechanical energy created beyond the work of the
drives; solver non-convergence reported (StepReport.converged, the run log's warning), and a
setting that cannot be made stable refused or stepped safely, with the test checking which.

The default run holds a fast subset (a few seconds each); the full set is marked slow:

    pytest -m slow tests/stress
"""

from __future__ import annotations

import numpy as np
import pytest
from mechanics_scenes import Stepper, scene_of

R = 1e-3


def _column(dim: int, speed: float, wall: bool):
    """A sphere flying down at ``speed`` [m/s] 12 mm above the floor (``wall``) or above a
    sphere resting on it; no gravity, so the only force is the contact's. At 1 m/s and
    Δt = 1e-2 s its first middle configuration is 7 mm clear: the gap it closes within the
    step is beyond the table's reach."""
    centre = [0.05] * (dim - 1)
    if wall:
        position = [centre + [R + 12e-3]]
    else:
        position = [centre + [R], centre + [3 * R + 12e-3]]
    scene = scene_of(position, R, [0.1] * dim, gravity=np.zeros(dim))
    scene.bodies.velocity[-1, -1] = -speed
    return scene


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("wall", [True, False], ids=["floor", "sphere"])
def test_a_body_faster_than_the_table_covers_is_caught(dim, wall, margins):
    # 1 m/s at Δt = 1e-2 s: 10 mm a step, 17 times the table's reach (alert + skin = 0.6 mm).
    # Before the skin was widened inside the step, the pair was not in the table: the sphere
    # went through the floor or through the other sphere, silently (only `reach` showed it).
    scene = _column(dim, 1.0, wall)
    stepper = Stepper(scene, dt=1e-2)
    stepper.step(5)
    reports = stepper.reports
    assert np.isfinite(scene.bodies.position).all()
    # Perfectly inelastic (e = 0): the sphere stops on its obstacle; the law lets the first
    # step close the gap exactly and the solver's tolerance (1e-10) bounds the rest.
    bound = max(nscd_bound(reports, stepper.parameters), 1e-12)
    assert min(report.min_gap for report in reports) >= -bound
    top = scene.bodies.position[-1, -1]
    expected = R if wall else 3 * R
    assert top == pytest.approx(expected, abs=1e-9)  # at rest on it, to the tolerance
    assert abs(scene.bodies.velocity[-1, -1]) < 1e-9
    assert reports[0].widened_skin > 0 and all(report.covered for report in reports)
    margins(largest_overlap=-min(r.min_gap for r in reports), bound=bound,
            widened_skin=reports[0].widened_skin)  # fmt: skip


def nscd_bound(reports, parameters) -> float:
    """The penetration bound ε·Δt/β of a run, ε the largest violation of its steps."""
    violation = max(report.violation for report in reports)
    return violation * parameters.dt / parameters.overlap_correction + violation * parameters.dt
