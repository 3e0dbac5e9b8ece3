"""The active-set finisher between Gauss–Seidel sweeps (dem/active_set.py,
dem/_kernels/active_set.py): its matrix-free Delassus operator against the dense one, the
exact impulses of a frictionless column, the same step as Gauss–Seidel alone, the per-step
budget."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from mechanics_scenes import G, Stepper, big_sphere_on_a_row, scene_of
from test_nscd_kernel import contact_jacobian, random_problem
from test_nscd_solver import count_sweeps, frames_of, pile, settle

from dem import active_set
from dem._kernels import active_set as kernels
from dem._kernels.codes import SPHERE_PUNCH, SPHERE_SPHERE, SPHERE_WALL
from dem.detection import Detector
from dem.errors import InputError
from dem.nscd import NscdParameters, nscd_step


def dense_delassus(dim, kind, candidate, antagonist, frame, radius, inv_mass, inv_inertia):
    """W = G M⁻¹ Gᵀ built naively from every contact's Jacobian (test_nscd_kernel's twin)."""
    count = radius.size
    rot = 1 if dim == 2 else 3
    G_rows = np.vstack(
        [contact_jacobian(dim, a, kind, candidate, antagonist, frame, radius, count)
         for a in range(kind.size)]
    )  # fmt: skip
    M_inv = np.concatenate([[inv_mass[b]] * dim + [inv_inertia[b]] * rot for b in range(count)])
    return G_rows @ (M_inv[:, None] * G_rows.T)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed", [0, 1])
def test_the_matrix_free_product_is_the_dense_delassus_operator(dim, seed):
    (kind, candidate, antagonist, normal, radius, inv_mass, inv_inertia, velocity, spin,
     punch_velocity, shift, friction, impulse) = random_problem(dim, seed)  # fmt: skip
    # A velocity-driven punch is a fixed antagonist: its contacts move only the candidate.
    frame, w_n, w_t = frames_of(dim, kind, candidate, antagonist, normal, radius, inv_mass,
                                inv_inertia)  # fmt: skip
    dense = dense_delassus(dim, kind, candidate, antagonist, frame, radius, inv_mass, inv_inertia)
    rng = np.random.default_rng(seed)
    n = kind.size
    mask = (rng.uniform(size=(n, dim)) < 0.7).astype(np.float64)
    mask[:, 1:] *= mask[:, :1]  # tangents only on contacts whose normal is on the face
    x = rng.normal(size=(n, dim))
    out = np.empty((n, dim))
    kernels.delassus_product(
        kind, candidate, antagonist, frame, radius, inv_mass, inv_inertia, 0.0, x, mask,
        np.empty_like(velocity), np.empty_like(spin), np.empty(dim), out,
    )  # fmt: skip
    flat = mask.ravel()
    expected = flat * (dense @ (flat * x.ravel()))
    # Sums of a few dozen products of O(1/m) terms: round-off of a few ulps of the largest.
    np.testing.assert_allclose(out.ravel(), expected, rtol=1e-12, atol=1e-12 * np.abs(dense).max())
    # Its diagonal is the sweeps' Delassus diagonal (w_n, w_t, …) on every contact.
    np.testing.assert_allclose(np.diag(dense)[0::dim], w_n, rtol=1e-12)
    for c in range(1, dim):
        np.testing.assert_allclose(np.diag(dense)[c::dim], w_t, rtol=1e-12)
    assert np.any(kind == SPHERE_PUNCH)


def column(count: int, radius: float = 1e-3):
    """``count`` frictionless spheres stacked on the floor, touching, at rest."""
    position = np.array([[0.005, 0.005, radius * (1 + 2 * k)] for k in range(count)])
    return scene_of(position, radius, [0.01, 0.01, 2 * radius * count + 0.01], friction=0.0)


def one_step(scene, **options):
    params = NscdParameters(dt=1e-3, alert_distance=1e-4, **options)
    detector = Detector(scene.dim, scene.box, 1e-4, 5e-4)
    return nscd_step(scene, detector, params), params


def test_a_frictionless_column_gets_its_exact_impulses_in_few_sweeps():
    """The k-th contact from the top of a resting column carries the weight of the k
    spheres above it over the step: r_k = k m g Δt (the velocities stay zero). Gauss–Seidel
    moves that weight a contact a sweep and needs ~L² sweeps; the finisher's CG solves the
    column's (tridiagonal) face in ~L iterations."""
    count = 30
    results = {}
    for finisher in ("none", "active_set"):
        scene = column(count)
        # CG on the column's face (tridiagonal, L unknowns) converges in at most L
        # iterations: a correction of L + 10 solves it to round-off.
        report, params = one_step(
            scene, tolerance=1e-10, max_iterations=100_000, finisher=finisher,
            finisher_iterations=count + 10,
        )  # fmt: skip
        assert report.converged
        table = scene.candidates
        loaded = table.impulse[:, 0] > 0.0
        # A contact carries the spheres from its upper body up: the upper sphere of a pair,
        # the bottom one (0) on the floor.
        kind = table.kind[loaded]
        upper = np.where(
            kind == SPHERE_SPHERE,
            np.maximum(table.candidate[loaded], table.antagonist[loaded]),
            table.candidate[loaded],
        )
        assert np.count_nonzero(kind == SPHERE_WALL) == 1 and upper.min() == 0
        exact = (count - upper) * scene.bodies.mass[0] * G * params.dt
        results[finisher] = (report, table.impulse[loaded, 0], exact)
        assert np.count_nonzero(loaded) == count
    gs, finished = results["none"][0], results["active_set"][0]
    assert gs.correction_iterations == 0 and finished.correction_iterations > 0
    # The stopping rule bounds the last sweep's relative change (1e-10); Gauss–Seidel's
    # contraction on a column of L contacts is about 1 − π²/(4L²) a sweep, so the error
    # left is at most ~L²/2.5 ≈ 400 times that: 1e-7 relative covers both solvers.
    for _, impulse, exact in results.values():
        np.testing.assert_allclose(impulse, exact, rtol=1e-7)
    # Far fewer sweep-equivalents (GS sweeps and CG iterations together): measured 6237
    # sweeps against 53; a factor 10 leaves a wide margin. (With the default 10 CG
    # iterations a correction, shorter than the column, 801 against 6237.)
    assert finished.iterations * 10 < gs.iterations


@pytest.mark.parametrize("dim", [2, 3])
def test_the_finisher_solves_the_same_step_as_gauss_seidel_within_the_tolerance(dim):
    tolerance = 1e-9
    base = NscdParameters(dt=1e-3, tolerance=tolerance, max_iterations=50_000, alert_distance=1e-4)
    scene = pile(dim, 40, seed=dim)
    settle(scene, base, 40)  # a settled pile, so each step solves a network under load
    results = {}
    for finisher in ("none", "active_set"):
        twin = copy.deepcopy(scene)
        params = NscdParameters(**{**vars(base), "finisher": finisher, "finisher_sweeps": 5})
        report = settle(twin, params, 1)[0]
        assert report.converged
        results[finisher] = (twin.bodies.velocity, report)
    assert results["active_set"][1].correction_iterations > 0, "the finisher must have run"
    # Two solves converged to e ≤ 1e-9 in the impulses: their velocities differ by the
    # unresolved part, bounded by a few tolerances of the velocity scale g·Δt (as for the
    # parallel sweep, test_nscd_solver.py).
    scale = 9.81 * base.dt
    difference = np.max(np.abs(results["active_set"][0] - results["none"][0]))
    assert difference <= 100 * tolerance * scale


def test_cg_stops_short_of_the_null_space_of_a_hyperstatic_face():
    """tests/stress' sphere ten times larger on a row of small ones: the row of sticking
    spheres on the floor makes the faces hyperstatic, and their gap shifts contradict each
    other around the loops, so the rhs is not in the range of P W P. With 100 CG
    iterations a correction reached the null space, and before kernels.FLAT the first step
    put 1e16 N·s into a self-equilibrated stress the sweeps keep (floor forces of 1e30
    times the weight later). Each contact now carries at most the whole weight, and the floor
    the weight to the stress test's bound (tolerance × mass ratio)."""
    scene = big_sphere_on_a_row()
    stepper = Stepper(scene, dt=1e-3, tolerance=1e-6)
    stepper.parameters = NscdParameters(
        **{**vars(stepper.parameters), "finisher": "active_set", "finisher_iterations": 100}
    )
    weight = scene.bodies.mass.sum() * G
    corrected = 0
    for _ in range(20):
        report = stepper.step()
        corrected += report.correction_iterations > 0
        assert np.all(np.isfinite(scene.candidates.impulse))
        assert scene.candidates.impulse[:, 0].max() <= weight * stepper.parameters.dt
    assert corrected > 0, "the finisher must have corrected"
    for report in stepper.reports[10:]:
        assert report.wall_force[-1] == pytest.approx(weight, rel=1e-6 * 1000)


def test_a_correction_moves_the_face_by_at_most_trust_times_its_impulses(monkeypatch):
    """The trust region of step 5 (dem/active_set.py, TRUST): every correction applied has
    ‖P δ‖_D ≤ TRUST ‖P r‖_D. On the first steps of the big sphere settling on its row the
    Newton step CG finds is more than twice the impulses after the first chunk of sweeps
    (up to 25 times over 100 steps, measured before FLAT), so the bound acts there (the
    test fails if it is not applied)."""
    seen = {}
    factors = []
    limit, apply = kernels.limit_step, kernels.apply_correction

    def limit_spy(x, mask, inverse, impulse, trust):
        seen["diagonal"] = np.where(mask > 0.0, 1.0 / inverse, 0.0)
        factors.append(limit(x, mask, inverse, impulse, trust))
        return factors[-1]

    def apply_spy(*arguments):
        x, mask, impulse = arguments[9:12]  # the step, the face, the impulses before it
        diagonal = seen.pop("diagonal")
        step = np.sqrt(np.sum(diagonal * x**2))
        assert step <= active_set.TRUST * np.sqrt(np.sum(diagonal * (mask * impulse) ** 2)) * (
            1 + 1e-12
        )
        return apply(*arguments)

    monkeypatch.setattr(kernels, "limit_step", limit_spy)
    monkeypatch.setattr(kernels, "apply_correction", apply_spy)
    scene = big_sphere_on_a_row()
    stepper = Stepper(scene, dt=1e-3, tolerance=1e-6)
    stepper.parameters = NscdParameters(**{**vars(stepper.parameters), "finisher": "active_set"})
    stepper.step(3)
    assert factors and not seen, "every correction applied must have been bounded"
    assert min(factors) < 0.5, "the bound must have acted"


def test_the_step_budget_counts_the_cg_iterations(monkeypatch):
    """Each CG iteration (and each pass of a correction) is a sweep against the per-step
    cap: GS sweeps + correction iterations = StepReport.iterations ≤ max_iterations."""
    calls = count_sweeps(monkeypatch)
    cap = 40
    params = NscdParameters(
        dt=1e-3, tolerance=1e-12, max_iterations=cap, alert_distance=1e-4, finisher="active_set",
        finisher_sweeps=5, finisher_iterations=10,
    )  # fmt: skip
    scene = pile(3, 30, seed=5)
    detector = Detector(scene.dim, scene.box, 1e-4, 5e-4)
    corrected = 0
    for _ in range(20):
        calls.clear()
        report = nscd_step(scene, detector, params)
        assert report.iterations == sum(calls) + report.correction_iterations <= cap
        corrected += report.correction_iterations > 0
        if report.iterations == cap:
            assert not report.converged  # 1e-12 is not met within 40 sweep-equivalents
    assert corrected > 0


def swamped_column(count: int = 10, radius: float = 1e-3, stress: float = 1.0):
    """A frictionless column between the two x walls of a box 2R wide, its weight not
    carried (the column's impulses at 0) and the top sphere squeezed between the walls by a
    self-equilibrated ``stress`` [N·s] (no velocity changes: the sweeps keep it), as the
    warm start of the next step. Returns (scene, detector)."""
    position = np.array([[radius, 0.005, radius * (1 + 2 * k)] for k in range(count)])
    scene = scene_of(position, radius, [2 * radius, 0.01, 2 * radius * count + 0.01], friction=0.0)
    detector = Detector(scene.dim, scene.box, 1e-4, 5e-4)
    nscd_step(scene, detector, NscdParameters(dt=1e-3, alert_distance=1e-4, finisher="none"))
    scene.bodies.velocity[:] = 0.0
    table = scene.candidates
    table.impulse[:] = 0.0
    squeezed = (table.kind == SPHERE_WALL) & (table.candidate == count - 1) & (table.antagonist < 2)
    assert np.count_nonzero(squeezed) == 2 and np.all(table.gap[squeezed] < 1e-12)
    table.impulse[squeezed, 0] = stress
    return scene, detector


@pytest.mark.parametrize("budget", [20_000, 30])
def test_the_finisher_is_not_done_while_the_law_is_broken(budget):
    """Step 8 of dem/active_set.py, the law's gate. A self-stress of 1 N·s on the top sphere
    of a column whose weight (3e-7 N·s a sphere) is not yet carried: the first sweep changes
    the impulses by ~1e-6 of their size, so the change rule (1e-4) calls it converged, the
    column falling into itself at ~g·Δt. With the gate the finisher sweeps on until the
    violation is within its limit (dem.active_set.violation_limit), or, on a budget too small
    for that, reports the step unconverged. Without the gate (max_overlap inf) the same
    step ends broken and "converged": the test's twin that shows the gate is what acts."""
    radius = 1e-3
    options = {
        "dt": 1e-3,
        "alert_distance": 1e-4,
        "max_iterations": budget,
        "finisher": "active_set",
    }
    results = {}
    for max_overlap in (0.1 * radius, np.inf):
        scene, detector = swamped_column(radius=radius)
        params = NscdParameters(**options, max_overlap=max_overlap)
        report = nscd_step(scene, detector, params)
        results[max_overlap] = report
        squeezed = scene.candidates.impulse[:, 0].max()
        assert squeezed == pytest.approx(1.0, rel=1e-6)  # the stress breaks no law: it stays
    # The larger of the violation that sustains FINISHER_OVERLAP of max_overlap (ε Δt / β:
    # 5e-4 m/s) and FINISHER_GRAVITY g Δt (9.8e-4 m/s).
    overlap = active_set.FINISHER_OVERLAP * 0.1 * radius * params.overlap_correction / params.dt
    limit = max(overlap, active_set.FINISHER_GRAVITY * G * params.dt)
    gated, ungated = results[0.1 * radius], results[np.inf]
    assert ungated.converged and ungated.violation > 5 * limit  # measured 0.0098 m/s, 10×
    if budget > 1000:
        assert gated.converged and gated.violation <= limit
        assert gated.iterations > 10 * ungated.iterations
    else:
        assert not gated.converged and gated.iterations == budget


def test_finisher_none_is_gauss_seidel_alone_bitwise(monkeypatch):
    """'none' never enters the finisher, whatever its other settings, and steps bitwise
    like 'none' without them."""

    def forbidden(*arguments, **keywords):
        raise AssertionError("the finisher ran with finisher='none'")

    monkeypatch.setattr(active_set, "solve", forbidden)
    runs = []
    for options in (
        {"finisher": "none"},
        {"finisher": "none", "finisher_sweeps": 3, "finisher_iterations": 7},
    ):
        scene = pile(3, 30, seed=2)
        params = NscdParameters(dt=1e-3, alert_distance=1e-4, **options)
        reports = settle(scene, params, 15)
        assert all(r.correction_iterations == 0 for r in reports)
        runs.append((scene.bodies.position.copy(), scene.candidates.impulse.copy(),
                     [r.iterations for r in reports]))  # fmt: skip
    assert np.array_equal(runs[0][0], runs[1][0])
    assert np.array_equal(runs[0][1], runs[1][1])
    assert runs[0][2] == runs[1][2]


@pytest.mark.parametrize(
    ("field", "value"),
    [("finisher", "newton"), ("finisher_sweeps", 0), ("finisher_iterations", 0)],
)
def test_bad_finisher_options_name_the_key(field, value):
    with pytest.raises(InputError, match=f"mechanics.{field}"):
        NscdParameters(dt=1e-3, **{field: value})


def test_the_case_keys_are_the_solvers_options():
    """cases/ imports nothing of dem: its copy of the finishers and its defaults are tied to
    dem.active_set and dem.nscd here, and a case can set them (and names a bad one)."""
    from dataclasses import fields as dataclass_fields

    from cases import CASES_DIR, load_case
    from cases.spec_run import FINISHERS, MechanicsSpec

    assert FINISHERS == active_set.FINISHERS
    schema = {f.name: f.default for f in dataclass_fields(MechanicsSpec)}
    solver = {f.name: f.default for f in dataclass_fields(NscdParameters)}
    for name in ("finisher", "finisher_sweeps", "finisher_iterations"):
        assert schema[name] == solver[name], name
    flagship = CASES_DIR / "punch_2d.toml"
    given = load_case(
        flagship, ["mechanics.finisher=active_set", "mechanics.finisher_iterations=5"]
    ).mechanics
    assert (given.finisher, given.finisher_iterations) == ("active_set", 5)
    with pytest.raises(InputError, match="mechanics.finisher"):
        load_case(flagship, ["mechanics.finisher=newton"])
