"""The NSCD step's solver options: the per-step sweep cap, sweep orders, relaxation and the
parallel slab sweep (dem/nscd.py, dem/_kernels/gauss_seidel.py; the slab sweep's own
tests are in test_parallel_sweep.py)."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from mechanics_scenes import scene_of
from test_nscd_kernel import random_problem

from dem import nscd, parallel_sweep
from dem._kernels import gauss_seidel
from dem._kernels import nscd as kernels
from dem._kernels.codes import SPHERE_PUNCH
from dem._kernels.coulomb import project_coulomb, solve_diagonal_exact
from dem.detection import Detector
from dem.errors import InputError
from dem.nscd import NscdParameters, nscd_step


def frames_of(dim, kind, candidate, antagonist, normal, radius, inv_mass, inv_inertia):
    n = kind.size
    frame = np.empty((n, dim, dim))
    w_n, w_t = np.empty(n), np.empty(n)
    kernels.build_frames(
        kind, candidate, antagonist, normal, radius, inv_mass, inv_inertia, 0.0, frame, w_n, w_t
    )
    return frame, w_n, w_t


def twin_sweeps(dim, problem, frame, w_n, w_t, order, symmetric, relaxation, sweeps):
    """Naive projected SOR over explicit contact Jacobians: the kernels' twin."""
    (kind, candidate, antagonist, _, radius, inv_mass, inv_inertia, velocity, spin,
     punch_velocity, shift, friction, impulse) = problem  # fmt: skip
    count = radius.size
    rot = 1 if dim == 2 else 3
    per = dim + rot
    V = np.concatenate([np.concatenate([velocity[b], spin[b]]) for b in range(count)])
    M_inv = np.concatenate([[inv_mass[b]] * dim + [inv_inertia[b]] * rot for b in range(count)])
    r = impulse.copy()
    for sweep in range(1, sweeps + 1):
        visit = order[::-1] if symmetric and sweep % 2 == 0 else order
        for a in visit:
            # H_a V by finite differences of the kernel's own velocity (linear in V): the
            # twin takes the Jacobian from relative_normal_velocity's definition instead.
            H = jacobian(dim, a, kind, candidate, antagonist, frame, radius, count)
            u = H @ V
            if kind[a] == SPHERE_PUNCH:
                u -= frame[a] @ punch_velocity
            W = np.diag([w_n[a]] + [w_t[a]] * (dim - 1))
            b = u - W @ r[a]
            b[0] += shift[a]
            new = np.empty(dim)
            solve_diagonal_exact(b, w_n[a], w_t[a], friction[a], new)
            if relaxation != 1.0:
                project_coulomb(relaxation * new + (1 - relaxation) * r[a], friction[a], new)
            V += M_inv * (H.T @ (new - r[a]))
            r[a] = new
    twin = V.reshape(count, per)
    return twin[:, :dim], twin[:, dim:], r


def jacobian(dim, alpha, kind, candidate, antagonist, frame, radius, count):
    from test_nscd_kernel import contact_jacobian

    return contact_jacobian(dim, alpha, kind, candidate, antagonist, frame, radius, count)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize(("symmetric", "relaxation"), [(False, 1.0), (True, 1.0), (True, 1.4)])
def test_ordered_symmetric_relaxed_sweeps_match_the_naive_twin(dim, symmetric, relaxation):
    problem = random_problem(dim, 7)
    (kind, candidate, antagonist, normal, radius, inv_mass, inv_inertia, velocity, spin,
     punch_velocity, shift, friction, impulse) = problem  # fmt: skip
    frame, w_n, w_t = frames_of(
        dim, kind, candidate, antagonist, normal, radius, inv_mass, inv_inertia
    )
    order = np.random.default_rng(3).permutation(kind.size).astype(np.int64)
    v, w, imp = velocity.copy(), spin.copy(), impulse.copy()
    status = np.zeros(kind.size, dtype=np.int64)
    done, _ = gauss_seidel.sweep_until_change(
        kind, candidate, antagonist, frame, w_n, w_t, shift, friction, radius, inv_mass,
        inv_inertia, 0.0, v, w, punch_velocity.copy(), imp, status, order, symmetric,
        relaxation, 0.0, 4,
    )  # fmt: skip
    assert done == 4
    tv, tw, tr = twin_sweeps(dim, problem, frame, w_n, w_t, order, symmetric, relaxation, 4)
    # Same arithmetic in another association: round-off of the velocities (~1e-16 m/s).
    np.testing.assert_allclose(v, tv, rtol=0, atol=1e-13)
    np.testing.assert_allclose(w, tw, rtol=0, atol=1e-10)
    np.testing.assert_allclose(imp, tr, rtol=0, atol=1e-18)
    # Projected relaxation keeps every impulse in its cone (to round-off).
    norm_t = np.linalg.norm(imp[:, 1:], axis=1)
    assert np.all(imp[:, 0] >= 0) and np.all(norm_t <= friction * imp[:, 0] * (1 + 1e-12))


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("symmetric", [False, True])
def test_the_specialised_default_is_the_indexed_sweep_bitwise(dim, symmetric):
    """order None and relaxation None (the default's contiguous loop without the relaxation
    code) are the identity order at ω = 1, bit for bit: the same updates in the same order."""
    problem = random_problem(dim, 9)
    (kind, candidate, antagonist, normal, radius, inv_mass, inv_inertia, velocity, spin,
     punch_velocity, shift, friction, impulse) = problem  # fmt: skip
    frame, w_n, w_t = frames_of(
        dim, kind, candidate, antagonist, normal, radius, inv_mass, inv_inertia
    )
    results = []
    for order, relaxation in ((np.arange(kind.size), 1.0), (None, None)):
        state = [velocity.copy(), spin.copy(), punch_velocity.copy(), impulse.copy()]
        status = np.zeros(kind.size, dtype=np.int64)
        done = gauss_seidel.sweep_until_change(
            kind, candidate, antagonist, frame, w_n, w_t, shift, friction, radius, inv_mass,
            inv_inertia, 0.0, *state, status, order, symmetric, relaxation, 0.0, 5,
        )  # fmt: skip
        results.append([*state, status, np.array(done)])
    for indexed, specialised in zip(*results, strict=True):
        assert np.array_equal(indexed, specialised)


def pile(dim: int, count: int, seed: int):
    """Spheres dropped at random heights into a small box (a few layers deep)."""
    rng = np.random.default_rng(seed)
    side = 0.012
    radius = rng.uniform(1e-3, 1.5e-3, count)
    spacing = 3.2e-3
    per_row = int(side // spacing)
    cells = per_row ** (dim - 1)
    position = np.empty((count, dim))
    for k in range(count):
        layer, cell = divmod(k, cells)
        horizontal = np.unravel_index(cell, (per_row,) * (dim - 1))
        position[k, :-1] = (np.array(horizontal) + 0.5) * spacing + rng.uniform(
            -3e-4, 3e-4, dim - 1
        )
        position[k, -1] = 1.6e-3 + layer * spacing
    box = [side] * (dim - 1) + [0.2]
    return scene_of(position, radius, box, friction=0.3)


def settle(scene, params, steps, skin=5e-4):
    detector = Detector(scene.dim, scene.box, params.alert_distance, skin)
    return [nscd_step(scene, detector, params) for _ in range(steps)]


def slabs_at_every_size(monkeypatch) -> list:
    """Let the slab sweep cut these small piles into slabs (MIN_SLAB_CONTACTS 1); returns
    the list the partitions of the run are appended to."""
    monkeypatch.setattr(parallel_sweep, "MIN_SLAB_CONTACTS", 1)
    seen = []
    partition = parallel_sweep.partition

    def spy(*args):
        seen.append(partition(*args))
        return seen[-1]

    monkeypatch.setattr(parallel_sweep, "partition", spy)
    return seen


@pytest.mark.parametrize("dim", [2, 3])
def test_parallel_sweep_solves_the_same_step_within_the_tolerance(monkeypatch, dim):
    seen = slabs_at_every_size(monkeypatch)
    tolerance = 1e-9
    base = NscdParameters(dt=1e-3, tolerance=tolerance, max_iterations=50_000, alert_distance=1e-4)
    scene = pile(dim, 40, seed=dim)
    settle(scene, base, 40)  # a settled pile, so each step solves a network under load
    import copy

    results = {}
    for parallel in (False, True):
        twin = copy.deepcopy(scene)
        params = NscdParameters(**{**vars(base), "parallel": parallel})
        report = settle(twin, params, 1)[0]
        assert report.converged
        results[parallel] = twin.bodies.velocity
    assert seen and all(part.slabs > 1 for part in seen)  # the slab sweep did run
    # Two Gauss–Seidel orders converged to e ≤ 1e-9 in the impulses: their velocities differ
    # by the unresolved part, bounded by a few tolerances of the velocity scale g·Δt.
    scale = 9.81 * base.dt
    assert np.max(np.abs(results[True] - results[False])) <= 100 * tolerance * scale


def test_deterministic_parallel_runs_are_bitwise_identical_on_two_threads(monkeypatch):
    seen = slabs_at_every_size(monkeypatch)
    params = NscdParameters(dt=1e-3, tolerance=1e-6, alert_distance=1e-4, parallel=True)
    threads = numba.get_num_threads()
    runs = []
    try:
        for count in (2, 2, 1):
            numba.set_num_threads(min(count, numba.config.NUMBA_NUM_THREADS))
            scene = pile(3, 60, seed=11)
            reports = settle(scene, params, 30)
            runs.append((scene.bodies.position.copy(), scene.candidates.impulse.copy(),
                         [r.iterations for r in reports]))  # fmt: skip
    finally:
        numba.set_num_threads(threads)
    assert max(part.slabs for part in seen) > 1
    for other in runs[1:]:  # two runs on 2 threads, and one on 1 thread: the same bits
        assert np.array_equal(runs[0][0], other[0])
        assert np.array_equal(runs[0][1], other[1])
        assert runs[0][2] == other[2]


def count_sweeps(monkeypatch) -> list[int]:
    """The sweeps of every call of the serial sweep kernel from now on, appended to the
    list returned (a spy on gauss_seidel.sweep_until_change)."""
    calls: list[int] = []
    original = gauss_seidel.sweep_until_change

    def counting(*arguments):
        result = original(*arguments)
        calls.append(result[0])
        return result

    monkeypatch.setattr(gauss_seidel, "sweep_until_change", counting)
    return calls


@pytest.mark.parametrize("finisher", ["none", "active_set"])
def test_the_sweep_cap_bounds_all_the_solves_of_a_step(monkeypatch, finisher):
    """A fast sphere onto a pile through a thin skin: steps redo their detection (and may add
    active-set rounds); the sweeps of all the solves of a step stay within the cap, the
    finisher's CG iterations counted with them, and the last solve of every step sweeps
    (a finite residual: nscd.RESERVE; without it 4 of the 6 redone steps' last solves got
    no sweep and the sphere overlapped by 0.98 mm, against 0.54 mm)."""
    calls = count_sweeps(monkeypatch)
    solves = []  # with the finisher, one call of nscd._finish a solve (its chunks are calls)
    finish = nscd._finish

    def counted(*arguments):
        solves.append(1)
        return finish(*arguments)

    monkeypatch.setattr(nscd, "_finish", counted)
    cap = 25
    params = NscdParameters(
        dt=1e-3, tolerance=1e-12, max_iterations=cap, alert_distance=1e-5, finisher=finisher
    )
    scene = pile(3, 30, seed=5)
    scene.bodies.velocity[-1, -1] = -3.0  # the top sphere thrown down at 3 m/s
    detector = Detector(scene.dim, scene.box, 1e-5, 1e-5)
    several = widened = 0
    for _ in range(40):
        calls.clear()
        solves.clear()
        report = nscd_step(scene, detector, params)
        assert report.iterations == sum(calls) + report.correction_iterations <= cap
        assert np.isfinite(report.residual)
        several += (len(solves) if finisher != "none" else len(calls)) > 1
        widened += report.widened_skin > 0
        if report.iterations == cap:
            # The budget spent: a tolerance of 1e-12 is not met in 25 sweeps of a pile.
            assert not report.converged
    assert widened > 0 and several > 0, "the scene must exercise several solves in one step"


def test_a_spent_budget_is_counted_unconverged():
    scene = pile(2, 20, seed=1)
    params = NscdParameters(dt=1e-3, tolerance=1e-12, max_iterations=3, alert_distance=1e-4)
    reports = settle(scene, params, 30)
    loaded = [r for r in reports if r.solved > 0]
    assert loaded and all(r.iterations <= 3 for r in reports)
    assert all(not r.converged for r in loaded if r.iterations == 3)


@pytest.mark.parametrize(
    ("field", "value"), [("sweep_order", "sideways"), ("relaxation", 2.0), ("relaxation", 0.0)]
)
def test_bad_solver_options_name_the_key(field, value):
    with pytest.raises(InputError, match=f"mechanics.{field}"):
        NscdParameters(dt=1e-3, **{field: value})
