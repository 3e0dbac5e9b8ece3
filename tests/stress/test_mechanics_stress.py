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

import csv

import numpy as np
import pytest
from mechanics_scenes import (
    G,
    RecordingSimulation,
    Stepper,
    big_sphere_on_a_row,
    mechanical_energy,
    penetration_bound,
    scene_of,
)

from cases import CASES_DIR, load_case
from dem._kernels import detection as detection_kernels
from dem.active_set import FINISHER_GRAVITY, FINISHER_OVERLAP
from dem.build import build_scene
from dem.detection import Detector
from dem.nscd import NscdParameters
from dem.packing import loose_packing
from dem.rundir import RunDirectory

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


# ------------------------------------------------------------------ case-level runs
FLAGSHIP = CASES_DIR / "punch_2d.toml"
#: The flagship, loose and small (120 grains, about 3 layers), mechanics only.
SMALL = ["particles.initial=loose", "particles.count=120", "heat.enabled=false"]


def small_case(*overrides, packed: bool = False):
    base = ["heat.enabled=false"] if packed else SMALL
    return load_case(FLAGSHIP, [*base, *overrides])


def bed_weight(case) -> float:
    return float(build_scene(case).bodies.mass.sum() * G)


def check_run(recorder, case, error, margins=None, drive_work=0.0):
    """The checks every case-level stress run shares; returns the measured figures.

    * finite state;
    * overlaps within the law's bound ε_max·Δt/β (+ ε_max·Δt for the last step), or, beyond
      ``mechanics.max_overlap``, a RunError naming it: never silent;
    * every non-converged step counted in the phase summaries and warned in the log;
    * no mechanical energy created beyond the work of the drive and what the overlap
      correction returns (the separating velocity β|g|/Δt of the deepest overlap, per mass).
    """
    scene = recorder.scene
    reports = recorder.phase_reports()
    assert reports, "no step ran"
    assert np.isfinite(scene.bodies.position).all() and np.isfinite(scene.bodies.velocity).all()
    mechanics = case.mechanics
    dt, beta = mechanics.dt, mechanics.overlap_correction
    violation = max(report.violation for report in reports)
    bound = penetration_bound(violation, dt, beta) + violation * dt
    largest = max(0.0, -min(report.min_gap for report in reports))
    assert largest <= bound
    limit = mechanics.max_overlap * case.particles.radius_min
    if largest > limit:
        assert error is not None and "mechanics.max_overlap" in str(error)
    unconverged = sum(not report.converged for report in reports)
    counted = sum(phase.unconverged for phase in recorder.simulation.phases)
    # The step that tripped a blow-up check is reported by the RunError, not the summary.
    uncounted = int(error is not None and not reports[-1].converged)
    assert unconverged == counted + uncounted
    # Converged: the residual within the tolerance, nothing pending, and with the finisher
    # the law's violation within its gate (the larger of the one that sustains
    # FINISHER_OVERLAP of max_overlap, ε·Δt/β, and FINISHER_GRAVITY·g·Δt).
    gate = np.inf
    if mechanics.finisher != "none" and beta > 0:
        gate = max(FINISHER_OVERLAP * limit * beta / dt, FINISHER_GRAVITY * mechanics.gravity * dt)
    for report in reports:
        assert report.converged == (
            report.residual <= mechanics.tolerance and not report.pending
            and report.violation <= gate
        )  # fmt: skip
    if counted:
        assert any("stopped at its cap" in text for text in recorder.warnings())
    figures = dict(
        steps=len(reports), largest_overlap=largest, bound=bound, violation=violation,
        overlap_over_bound=largest / bound if bound > 0 else 0.0,
        max_overlap=limit, unconverged=unconverged,
        sweeps_per_step=float(np.mean([r.iterations for r in reports])),
        widened=sum(report.widened_skin > 0 for report in reports),
        error=str(error).split(":")[0] if error else "",
    )  # fmt: skip
    assert all(report.covered for report in reports)  # no contact could have been missed
    if margins is not None:
        margins(**figures)
    return figures


def energy_gain_allowed(scene, case, largest_overlap: float) -> float:
    """Kinetic energy [J] the overlap correction may return: every particle separating at
    β·δ/Δt, δ the deepest overlap (an upper bound: most contacts do not overlap at all)."""
    speed = case.mechanics.overlap_correction * largest_overlap / case.mechanics.dt
    return 0.5 * float(scene.bodies.mass.sum()) * speed**2


@pytest.mark.parametrize(
    ("dt", "count"),
    [
        (1e-2, 120),
        pytest.param(1e-3, 400, marks=pytest.mark.slow),
        pytest.param(5e-3, 400, marks=pytest.mark.slow),
        pytest.param(1e-2, 400, marks=pytest.mark.slow),
    ],
)
def test_deposition_at_large_steps_settles_within_the_bound(dt, count, margins):
    # Δt = 1e-2 s: a grain falls 1 mm in its first step, 1.7 times the table's reach; the
    # step widens the skin (before the fix the bed blew up at step 2, an overlap of 0.36 mm).
    case = small_case(f"mechanics.dt={dt}", "run.duration=0", f"particles.count={count}")
    recorder = RecordingSimulation(case)
    start = mechanical_energy(recorder.scene)
    error = recorder.run()
    assert error is None and recorder.simulation.phases[0].at_rest
    figures = check_run(recorder, case, error, margins)
    gained = mechanical_energy(recorder.scene) - start
    assert gained <= energy_gain_allowed(recorder.scene, case, figures["largest_overlap"])
    margins(energy_lost=-gained, energy_start=start)


@pytest.mark.parametrize("friction", [0.3, pytest.param(1.0, marks=pytest.mark.slow)])
def test_deposition_in_3d_at_large_steps(friction, margins):
    # punch_3d loose with 300 grains (about 2 layers), Δt = 1e-2 s, deposition only.
    case = load_case(
        CASES_DIR / "punch_3d.toml",
        ["particles.count=300", "heat.enabled=false", "run.duration=0", "mechanics.dt=1e-2",
         f"contact_laws.friction={friction}"],
    )  # fmt: skip
    recorder = RecordingSimulation(case)
    start = mechanical_energy(recorder.scene)
    error = recorder.run()
    assert error is None and recorder.simulation.phases[0].at_rest
    figures = check_run(recorder, case, error, margins)
    gained = mechanical_energy(recorder.scene) - start
    assert gained <= energy_gain_allowed(recorder.scene, case, figures["largest_overlap"])


def test_high_friction_with_a_capped_solver_reports_every_unconverged_step(tmp_path, margins):
    # μ = 1 and 20 sweeps a step: Gauss–Seidel cannot converge on a settling bed; every such
    # step must be counted, written to steps.csv and warned in run.log, never silent.
    case = small_case("contact_laws.friction=1.0", "mechanics.max_iterations=20", "run.duration=0")
    run_dir = RunDirectory(tmp_path / "run", case)
    recorder = RecordingSimulation(case, run_dir=run_dir)
    error = recorder.run()
    run_dir.close()
    figures = check_run(recorder, case, error, margins)
    assert figures["unconverged"] > 0
    with open(run_dir.steps_csv, newline="") as file:
        rows = list(csv.DictReader(file))
    # A run the blow-up check stopped writes no row for the step that blew up (its state is
    # no state of the run: state/last_good.h5 is the step before; the error names it);
    # every step it completed, converged or not, is in steps.csv.
    reports = recorder.phase_reports()
    written = reports[:-1] if error is not None else reports
    assert [row["converged"] for row in rows].count("0") == sum(not r.converged for r in written)
    assert "stopped at its cap of 20 sweeps" in (run_dir.path / "run.log").read_text()


@pytest.mark.slow
def test_high_friction_on_the_flagship_bed_under_the_punch(margins):
    # The committed bed of 1000 grains (about 25 layers, jammed) with μ = 1, punched.
    case = small_case("contact_laws.friction=1.0", "run.duration=0.5", packed=True)
    recorder = RecordingSimulation(case)
    error = recorder.run()
    check_run(recorder, case, error, margins)
    assert error is None and recorder.simulation.phases[-1].at_rest


@pytest.mark.parametrize(
    "weights",
    [pytest.param(100.0, id="100W"), pytest.param(1000.0, marks=pytest.mark.slow, id="1000W")],
)
def test_a_punch_forced_beyond_the_bearing_capacity_runs_to_the_floor(weights, margins):
    # F = 100 bed weights, far beyond the bearing capacity (DESIGN.md: 0.3-0.5): the punch
    # sinks through the thin bed until the grains under it jam against the floor; then the
    # rigid grains must carry F through a jammed network, the solver's violation grows and
    # so do the overlaps: the run ends at rest or stopped by the blow-up check, never hangs.
    force = weights * bed_weight(small_case())
    case = small_case("punch.drive=force", f"punch.force={force!r}", "run.duration=1.0")
    recorder = RecordingSimulation(case)
    error = recorder.run()
    assert error is None or "blow-up in punching" in str(error)
    check_run(recorder, case, error, margins)
    punch = recorder.scene.punch
    diameter = 2.0 * case.particles.radius_max
    # It sank into the bed (below the surface it was placed over) and stayed above the
    # floor, on the grains jammed under it: rigid grains let it no deeper.
    assert punch.face_height < punch.surface_reference
    assert 0.0 < punch.face_height < punch.surface_reference
    if error is None:  # at rest: the bed holds the punch up with F (1e-3: momentum left)
        assert recorder.phase_reports("punching")[-1].punch_force == pytest.approx(force, rel=1e-3)
    margins(face_height=punch.face_height, surface=punch.surface_reference,
            sank_diameters=(punch.surface_reference - punch.face_height) / diameter)  # fmt: skip


@pytest.mark.parametrize(
    "speed", [pytest.param(1.0, id="1m/s"), pytest.param(0.3, marks=pytest.mark.slow, id="0.3m/s")]
)
def test_a_fast_punch_is_tracked_by_the_table(speed, margins):
    # 1 m/s, 100 times the flagship's: 1 mm a step, beyond the table's reach (0.6 mm); the
    # step widens the skin so no contact with the punch is missed. Driven into the thin bed
    # at that speed the grains jam against it: overlaps grow and the blow-up check stops
    # the run (a prescribed punch cannot yield), with the message naming the limit.
    case = small_case(f"punch.speed={speed}", "run.duration=0.5")
    recorder = RecordingSimulation(case)
    error = recorder.run()
    figures = check_run(recorder, case, error, margins)
    assert figures["widened"] > 0
    assert error is None or "blow-up in punching" in str(error)


def test_a_sphere_ten_times_larger_rests_on_a_layer_of_small_ones(margins):
    # Radius ratio 10: one sphere of R = 5 mm on a floor layer of spheres of 0.5 mm. At
    # rest the floor carries the total weight and each small sphere under the big one
    # carries its share; detection with cells sized for the big one finds every pair the
    # naive all-pairs search finds.
    scene = big_sphere_on_a_row()
    count = scene.bodies.count - 1
    stepper = Stepper(scene, dt=1e-3, tolerance=1e-6)
    stepper.step(100)
    weight = scene.bodies.mass.sum() * G
    error = np.array([r.wall_force[-1] / weight - 1 for r in stepper.reports[50:]])
    # The floor carries every body. Step by step to the impulses' tolerance 1e-6 amplified
    # by the mass ratio of 1000 (the slow mode of the big sphere on its two supports: the
    # sweeps stop on a change of 1e-6 a sweep, and the error that change leaves grows with
    # the mass ratio). Measured on steps 50–99: 3.5e-4 at most with Gauss–Seidel alone, 7.2e-4
    # with the finisher (1e-7: 3.4e-5 and 6.6e-5; one step's 4e-6, which this test once
    # asserted to 1e-4, was one lucky step of either). On average, to 1e-4: the mean floor
    # force is the weight plus the bodies' momentum change over the 50 steps, and at rest
    # their speeds stay below 5e-5 m/s (M·5e-5/(M·g·0.05 s) = 1e-4); measured -3e-6 (GS)
    # and -1.3e-6 (finisher).
    assert np.abs(error).max() <= 1e-6 * 1000
    assert abs(error.mean()) <= 1e-4
    bound = nscd_bound(stepper.reports, stepper.parameters)
    assert -min(r.min_gap for r in stepper.reports) <= max(bound, 1e-12)
    table = scene.candidates
    alert = stepper.parameters.alert_distance
    close = (table.kind == 0) & (table.gap <= alert)
    pairs = np.sort(np.stack([table.candidate[close], table.antagonist[close]], axis=1), axis=1)
    found = {tuple(pair) for pair in pairs.tolist()}
    x, r = scene.bodies.position, scene.bodies.radius  # the naive all-pairs twin
    naive = {(i, j) for i in range(len(r)) for j in range(i + 1, len(r))
             if np.linalg.norm(x[i] - x[j]) - r[i] - r[j] <= alert}  # fmt: skip
    assert found == naive and len(naive) >= count
    margins(largest_overlap=-min(r.min_gap for r in stepper.reports), bound=bound,
            floor_force_error=float(np.abs(error).max()), mean_error=float(error.mean()))  # fmt: skip


@pytest.mark.slow
def test_deposition_with_a_radius_ratio_of_ten(margins):
    # Radii uniform in [0.2, 2] mm: R_min sets the alert distance, the skin and the
    # blow-up's max_overlap (0.02 mm), R_max the cells.
    case = small_case("particles.radius_min=2e-4", "particles.count=200", "run.duration=0")
    recorder = RecordingSimulation(case)
    error = recorder.run()
    assert error is None and recorder.simulation.phases[0].at_rest
    check_run(recorder, case, error, margins)


@pytest.mark.parametrize("finisher", ["none", "active_set"])
def test_large_steps_on_the_jammed_flagship_bed_are_stopped_by_the_blow_up_check(finisher, margins):
    # Δt = 1e-2 s on the committed bed of 1000 grains under the punch: Gauss–Seidel's
    # violation stays near 1.5 % of g·Δt (the sweeps stop on the impulses' change), so the
    # persistent overlap ε·Δt/β ≈ 0.3 g Δt² = 0.3 mm exceeds mechanics.max_overlap (0.1 mm):
    # the run stops with a RunError naming it, before any state goes bad. So with the
    # finisher: its law gate asks for no less than FINISHER_GRAVITY·g·Δt (9.8e-3 m/s here),
    # and with a gate from the overlap alone (5e-5 m/s) the deposition of tests/stress at
    # this step blew up instead, every step at the cap.
    case = small_case(
        "mechanics.dt=1e-2", "run.duration=0.5", f"mechanics.finisher={finisher}", packed=True
    )
    recorder = RecordingSimulation(case)
    error = recorder.run()
    assert error is not None and "mechanics.max_overlap" in str(error)
    figures = check_run(recorder, case, error, margins)
    # The overlap grew as the bound says, by at most ε·Δt a step (never a jump).
    gaps = np.array([report.min_gap for report in recorder.phase_reports()])
    deepening = np.diff(np.minimum(gaps, 0.0))
    assert -deepening.min() <= figures["violation"] * case.mechanics.dt * (1 + 1e-9)


@pytest.mark.slow
def test_large_steps_on_the_flagship_bed_run_with_a_stronger_overlap_correction(margins):
    # The same Δt = 1e-2 s with β = 0.5: the persistent overlap ε·Δt/β is ten times smaller
    # and stays below max_overlap: the remedy the blow-up message should point to.
    case = small_case(
        "mechanics.dt=1e-2", "mechanics.overlap_correction=0.5", "run.duration=0.5", packed=True
    )
    recorder = RecordingSimulation(case)
    error = recorder.run()
    assert error is None
    check_run(recorder, case, error, margins)


@pytest.mark.slow
def test_the_flagship_bed_under_sixteen_bed_weights(margins):
    # DESIGN.md: LMGC90's runs blow up at 16 bed weights on the punch. The committed bed of
    # 1000 grains (about 25 layers): the punch sinks, the run ends at rest or is stopped by
    # a blow-up check with its message, never hangs and never goes silently bad.
    probe = small_case(packed=True)
    force = 16.0 * bed_weight(probe)
    case = small_case("punch.drive=force", f"punch.force={force!r}", "run.duration=0.5",
                      packed=True)  # fmt: skip
    recorder = RecordingSimulation(case)
    error = recorder.run()
    assert error is None or "blow-up in punching" in str(error)
    check_run(recorder, case, error, margins)
    punch = recorder.scene.punch
    assert 0.0 < punch.face_height < punch.surface_reference
    margins(sank_diameters=(punch.surface_reference - punch.face_height)
            / (2.0 * case.particles.radius_max))  # fmt: skip


# ------------------------------------------------------------------ long runs
@pytest.mark.parametrize(
    "steps", [pytest.param(2_000, id="2e3"), pytest.param(10_000, marks=pytest.mark.slow, id="1e4")]
)
def test_a_long_run_at_rest_does_not_drift(steps, margins):
    # 30 grains settled, then stepped on: no drift of the positions, no energy gained, the
    # overlaps bounded by the law however many steps (they decay by 1 − β a step).
    # Settled by Gauss–Seidel alone, then stepped with the default solver: the creep is a
    # property of the rest state, not of the solver stepping it. Measured (17 December
    # 2026): the finisher's own settled state creeps 1.02e-6 m in 1000 steps (one grain)
    # whether Gauss–Seidel or the finisher steps it, at 1e-6 or 1e-7; this state 1.43e-7.
    box = np.array([0.02, 0.04])
    position, radius = loose_packing(30, 1e-3, 1.5e-3, box, 1, margin=0.05)
    scene = scene_of(position, radius, box)
    stepper = Stepper(scene, dt=1e-3, tolerance=1e-6, max_iterations=5000)
    default = stepper.parameters
    stepper.parameters = NscdParameters(**{**vars(default), "finisher": "none"})
    stepper.step(500)  # settle (0.5 s)
    stepper.parameters = default
    start_position = scene.bodies.position.copy()
    start_energy = mechanical_energy(scene)
    first = len(stepper.reports)
    stepper.step(steps)
    reports = stepper.reports[first:]
    drift = float(np.abs(scene.bodies.position - start_position).max())
    bound = nscd_bound(reports, stepper.parameters)
    largest = max(0.0, -min(report.min_gap for report in reports))
    assert largest <= bound
    assert all(report.converged for report in reports)
    # At rest: the grains creep by less than 1e-5 m (1 % of R_min) over the run; the energy
    # does not grow by more than the round-off of its 1e-4 J (1e-9 relative).
    assert drift < 1e-5
    assert mechanical_energy(scene) <= start_energy * (1 + 1e-9)
    margins(steps=steps, drift=drift, largest_overlap=largest, bound=bound,
            sweeps_per_step=float(np.mean([r.iterations for r in reports])))  # fmt: skip


# ------------------------------------------------------------------ the detector's side
def test_a_widened_skin_survives_a_restart():
    # A restart (Detector.state / restore) must resume with the skin the run widened to,
    # or the resumed run would decide its rebuilds differently from the original.
    scene = _column(2, 1.0, wall=True)
    stepper = Stepper(scene, dt=1e-2)
    stepper.step(2)
    detector = stepper.detector
    assert detector.skin > 5e-4
    resumed = Detector(2, scene.box, detector.alert_distance, 5e-4)
    resumed.restore(detector.state(), scene.candidates)
    assert resumed.skin == detector.skin and resumed.coverage == detector.coverage


@pytest.mark.parametrize("dim", [2, 3])
def test_the_serial_refresh_is_the_parallel_one_bitwise(dim):
    # Small tables are refreshed on one thread (dem.detection.SERIAL_REFRESH_ROWS): the same
    # rows, the same arithmetic, so bitwise the same gaps, normals and points.
    box = np.array([0.03] * dim)
    position, radius = loose_packing(50, 1e-3, 2e-3, box, 4, margin=0.0)
    scene = scene_of(position, radius, box)
    detector = Detector(dim, box, 5e-4, 5e-4)
    table = detector.update(scene.bodies, scene.walls, None)
    arguments = detector._obstacles(scene.walls, None).kernel_arguments()
    outputs = []
    for kernel in (
        detection_kernels.refresh_candidates,
        detection_kernels.refresh_candidates_serial,
    ):
        gap, normal, point = (
            np.zeros(table.count),
            np.zeros((table.count, dim)),
            np.zeros((table.count, dim)),
        )
        kernel(table.kind, table.candidate, table.antagonist, scene.bodies.position,
               scene.bodies.radius, *arguments, gap, normal, point)  # fmt: skip
        outputs.append((gap, normal, point))
    for parallel, serial in zip(*outputs, strict=True):
        np.testing.assert_array_equal(parallel, serial)
    np.testing.assert_array_equal(outputs[1][0], table.gap)
