"""The extrapolated warm start (NscdParameters.warm_start = "extrapolated",
dem._kernels.nscd.extrapolate_impulses): the extrapolation against its formula and the
cone, the step before's impulses carried over a rebuild like the impulses, and a step
warm-started so reaching the same solution within the solver's tolerance."""

from __future__ import annotations

import numpy as np
import pytest
from mechanics_scenes import scene_of

from dem._kernels import nscd as kernels
from dem.detection import Detector
from dem.errors import InputError
from dem.nscd import NscdParameters, nscd_step


@pytest.mark.parametrize("dim", [2, 3])
def test_the_extrapolation_is_two_steps_ahead_projected_on_the_cone(dim):
    rng = np.random.default_rng(dim)
    n = 400
    impulse = rng.normal(size=(n, dim))
    before = rng.normal(size=(n, dim))
    impulse[:, 0] = np.abs(impulse[:, 0])
    before[:, 0] = np.abs(before[:, 0])
    impulse[:40, 0] = 0.0  # not loaded at the last step
    before[40:80, 0] = 0.0  # new at the last step
    friction = rng.uniform(0.0, 0.8, n)
    out = np.empty_like(impulse)
    kernels.extrapolate_impulses(impulse, before, friction, out)
    assert np.array_equal(out[:80], impulse[:80])
    tau = 2.0 * impulse[80:] - before[80:]
    mu = friction[80:]
    r = out[80:]
    tangential = np.linalg.norm(r[:, 1:], axis=1)
    assert np.all(r[:, 0] >= 0.0)
    assert np.all(tangential <= mu * r[:, 0] * (1 + 1e-12) + 1e-300)  # in the cone
    inside = (tau[:, 0] >= 0) & (np.linalg.norm(tau[:, 1:], axis=1) <= mu * tau[:, 0])
    assert inside.any() and (~inside).any()
    assert np.array_equal(r[inside], tau[inside])
    # The projection is the nearest point of the cone: no random cone point is nearer.
    for k in np.flatnonzero(~inside)[:50]:
        distance = np.linalg.norm(r[k] - tau[k])
        rn = rng.uniform(0.0, 3.0, 200)
        direction = rng.normal(size=(200, dim - 1))
        direction /= np.linalg.norm(direction, axis=1)[:, None]
        points = np.column_stack([rn, direction * (mu[k] * rn * rng.uniform(0, 1, 200))[:, None]])
        assert np.all(np.linalg.norm(points - tau[k], axis=1) >= distance - 1e-12)


def test_an_unknown_warm_start_is_refused_naming_the_field():
    with pytest.raises(InputError, match="mechanics.warm_start"):
        NscdParameters(dt=1e-3, warm_start="guess")


def pile():
    """A settling pile of 60 spheres: contacts persist from step to step."""
    rng = np.random.default_rng(3)
    grid = np.indices((5, 4, 3)).reshape(3, -1).T.astype(np.float64)
    position = 1.05e-3 + 2.1e-3 * grid + rng.uniform(-2e-5, 2e-5, grid.shape)
    return scene_of(position, 1e-3, np.array([0.0106, 0.0085, 0.02]))


def test_the_step_befores_impulses_are_carried_and_the_solution_is_the_same():
    """Both warm starts solve each step to 1e-10 on the impulses' change: the velocities
    agree to far below g·Δt (a different start, the same contraction to the same fixed
    point), while the extrapolated start changes the sweeps."""
    base = NscdParameters(dt=1e-3, alert_distance=1e-4, tolerance=1e-10,
                          max_iterations=100_000, drive_punch=False)  # fmt: skip
    runs = {}
    for warm in ("previous", "extrapolated"):
        params = NscdParameters(**{**base.__dict__, "warm_start": warm})
        scene = pile()
        detector = Detector(3, scene.box, 1e-4, 5e-4)
        reports, before_ok = [], True
        for _ in range(30):
            last = scene.candidates.copy()
            reports.append(nscd_step(scene, detector, params))
            table = scene.candidates
            # impulse_before is the last step's impulse of the same pair (0 for new pairs).
            keys = {tuple(k): i for i, k in enumerate(last.keys())}
            for row, key in enumerate(table.keys()):
                expected = last.impulse[keys[tuple(key)]] if tuple(key) in keys else 0.0
                before_ok &= bool(np.all(table.impulse_before[row] == expected))
        assert before_ok
        runs[warm] = (scene, reports, detector.rebuilds)
    (scene_a, reports_a, rebuilds), (scene_b, reports_b, _) = runs.values()
    assert rebuilds >= 2  # the carry over a rebuild was exercised
    assert all(r.converged for r in reports_a + reports_b)
    g_dt = 9.81 * base.dt
    # 1e-10 a sweep over at most a few thousand sweeps leaves ~1e-7 of the impulses; the
    # bed's trajectories diverge slowly over 30 steps from such differences: 1e-4 g·Δt.
    assert np.abs(scene_a.bodies.velocity - scene_b.bodies.velocity).max() < 1e-4 * g_dt
    assert [r.iterations for r in reports_a] != [r.iterations for r in reports_b]
