"""Anderson acceleration of the NSCD sweeps (dem/anderson.py, NscdParameters.anderson):
the same step as plain Gauss–Seidel within the tolerance, inside the sweep budget, and
fewer sweeps on a column that stalls Gauss–Seidel."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from mechanics_scenes import scene_of
from test_nscd_solver import pile, settle

from dem._kernels.coulomb import project_coulomb
from dem.anderson import project_cones
from dem.errors import InputError
from dem.nscd import NscdParameters


@pytest.mark.parametrize("dim", [2, 3])
def test_project_cones_is_the_kernel_projection_row_by_row(dim):
    rng = np.random.default_rng(dim)
    impulse = rng.normal(size=(400, dim))
    impulse[:50, 1:] = 0.0  # on the axis
    impulse[50:60] = 0.0  # the apex
    friction = rng.uniform(0.0, 1.0, 400)
    friction[:20] = 0.0  # K_0 is the ray r_t = 0, r_n ≥ 0
    expected = np.empty_like(impulse)
    for k in range(impulse.shape[0]):
        project_coulomb(impulse[k].copy(), friction[k], expected[k])
    projected = impulse.copy()
    project_cones(projected, friction)
    # The same formula in another association (numpy's norm): round-off of the impulses.
    np.testing.assert_allclose(projected, expected, rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("dim", [2, 3])
def test_anderson_solves_the_same_step_within_the_tolerance(dim):
    tolerance = 1e-9
    base = NscdParameters(dt=1e-3, tolerance=tolerance, max_iterations=50_000, alert_distance=1e-4)
    scene = pile(dim, 40, seed=dim)
    settle(scene, base, 40)  # a settled pile: a network under load
    results = {}
    for memory in (0, 5):
        twin = copy.deepcopy(scene)
        params = NscdParameters(**{**vars(base), "anderson": memory})
        report = settle(twin, params, 1)[0]
        assert report.converged and report.iterations <= params.max_iterations
        results[memory] = twin.bodies.velocity
    # Both stop on a sweep changing the impulses by ≤ 1e-9 relative: their velocities differ
    # by the unresolved part, a few tolerances of the velocity scale g·Δt (as the parallel
    # sweep's test in test_nscd_solver.py).
    assert np.max(np.abs(results[5] - results[0])) <= 100 * tolerance * 9.81 * base.dt


def column(count: int):
    """``count`` equal spheres stacked on the floor of a narrow box, touching."""
    radius = 1e-3
    position = np.zeros((count, 2))
    position[:, 0] = 2e-3
    position[:, 1] = radius + 2 * radius * np.arange(count)
    return scene_of(position, radius, [4e-3, 2 * radius * count + 0.01], friction=0.3)


def test_anderson_needs_fewer_sweeps_on_a_column_and_keeps_the_budget():
    # Gauss–Seidel carries the weight down a column one contact a sweep, so a column of
    # 40 spheres needs hundreds of sweeps a step; the extrapolation resolves that mode.
    sweeps = {}
    for memory in (0, 10):
        scene = column(40)
        params = NscdParameters(dt=1e-3, tolerance=1e-6, max_iterations=20_000,
                                alert_distance=1e-4, anderson=memory)  # fmt: skip
        reports = settle(scene, params, 5)
        assert all(r.converged for r in reports)
        sweeps[memory] = sum(r.iterations for r in reports)
        # At rest each contact carries the weight of the spheres above it: the floor 40
        # weights, the sphere–sphere contacts 39, 38, …, 1 (side walls carry nothing);
        # 1e-3: the tolerance's 1e-6 relative change leaves far less than that.
        weight = scene.bodies.mass[0] * 9.81
        loads = np.sort(scene.candidates.impulse[:, 0] / params.dt)[::-1][:40]
        np.testing.assert_allclose(loads, weight * np.arange(40, 0, -1), rtol=1e-3)
    assert sweeps[10] < 0.5 * sweeps[0], sweeps
    capped = NscdParameters(dt=1e-3, tolerance=1e-12, max_iterations=37, alert_distance=1e-4,
                            anderson=10)  # fmt: skip
    report = settle(column(40), capped, 3)[-1]
    assert report.iterations <= 37 and not report.converged


def test_anderson_options_are_checked():
    with pytest.raises(InputError, match="mechanics.anderson"):
        NscdParameters(dt=1e-3, anderson=-1)
    with pytest.raises(InputError, match="mechanics.anderson"):
        NscdParameters(dt=1e-3, anderson=5, parallel=True)
