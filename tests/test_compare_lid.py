"""Lids and held particles through `demfem compare` (issue 15), and a scene with no physics
(issue 14): the lid is the FEM's top boundary part, its Robin coefficient from its contacts,
and the continuum of a lattice under a lid matches the DEM; held particles, or a heating
that reaches nothing beyond the lid's grains, are "not compared" — never a pass."""

from __future__ import annotations

import pytest

from cases import case_path, load_case
from coupling.cli import EXIT_OUTSIDE, main
from coupling.compare import _measure, compare, run_dem

LID = case_path("lid_lattice_2d")


def lid_case(*overrides: str):
    return load_case(LID, list(overrides))


@pytest.fixture(scope="module")
def lid():
    """The lid on the square lattice: one DEM run, compared with both boundary modes."""
    case = lid_case()
    dem = run_dem(case)
    contacts = compare(case, dem=dem)
    uniform = compare(lid_case("compare.boundary=uniform"), dem=dem)
    return case, dem, contacts, uniform


def test_the_lid_is_the_top_boundary_part_spanning_the_box(lid):
    from fem_reference import punch_geometry

    case, dem, contacts, _ = lid
    state = dem.frozen.scene
    mesh = punch_geometry(case, state, mesh_size=contacts.metrics["parameters"]["mesh_size"]).mesh
    width = float(state.box[0])
    face = float(state.punch.face_height)
    # The lid spans the box: its part is the whole top of the region, the side walls reach
    # up to its face (straight facets on straight edges: exact to round-off).
    assert _measure(mesh, "punch") == pytest.approx(width, rel=1e-9)
    assert _measure(mesh, "left") == pytest.approx(face, rel=1e-9)
    assert _measure(mesh, "right") == pytest.approx(face, rel=1e-9)
    assert _measure(mesh, "bottom") == pytest.approx(width, rel=1e-9)


def test_the_lids_robin_coefficient_comes_from_its_contacts(lid):
    case, dem, contacts, uniform = lid
    columns = 10  # the case's lattice: ten columns under the lid
    h_wall = case.heat.wall_conductance
    for result in (contacts, uniform):
        part = result.metrics["boundaries"]["punch"]
        # Every top sphere touches the lid and conducts H_w: ΣH counted once, exactly.
        assert part["contact_count"] == columns
        assert part["contact_sum"] == pytest.approx(columns * h_wall, rel=1e-12)
        assert not part["perfect"]  # H_w = H: half a perfect wall's 2H, a finite Robin
        # The side walls and the floor are adiabatic: nothing else conducts.
        assert all(result.metrics["boundaries"][w]["contact_sum"] == 0 for w in ("left", "right"))
    # The field before the half-cell correction carries exactly ΣH (facet constants).
    assert contacts.metrics["boundaries"]["punch"]["raw_integral"] == pytest.approx(
        columns * h_wall, rel=1e-12
    )
    # Uniform: 1/h = W/ΣH − δ/K̄_zz with δ = R (the top centres a radius under the face) and
    # K = H in the lattice's bulk: h = 2H/d = 1 W/(K·m). The continuum's K̄ is lower within
    # a kernel width of the face and the floor (the half cells hold no bonds: the domain's
    # mean is 19/20 of the bulk's, giving h = 1.056), so h lies in [1, 1.06].
    radius = case.particles.radius_max
    bulk = 1.0 / (float(dem.frozen.scene.box[0]) / (columns * h_wall) - radius / h_wall)
    assert bulk == pytest.approx(1.0, rel=1e-9)
    assert 1.0 < uniform.metrics["boundaries"]["punch"]["coefficient"] < 1.06


def test_the_continuum_of_a_lattice_under_a_lid_matches_the_dem(lid):
    _, _, contacts, uniform = lid
    for result in (contacts, uniform):
        metrics = result.metrics
        verdict = metrics["verdict"]
        assert verdict["outcome"] == "pass" and verdict["comparable"], verdict["summary"]
        assert verdict["regime"]["inside"]
        # The lattice under the lid is 1D: θ at the axis probes (1, 5, 10 diameters down)
        # in both models within 0.03, measured 0.006, 0.024, 0.007 — the continuum's K
        # is short of the lattice's within a kernel width of the face (its half cell holds
        # no bond), which keeps its field 4-6 % under the DEM's (docs/validation.md).
        dem_theta, fem_theta = (
            metrics["probes"]["dem_theta"][-1],
            metrics["probes"]["fem_theta"][-1],
        )
        assert max(abs(a - b) for a, b in zip(dem_theta, fem_theta, strict=True)) < 0.03
        # The lid's heat: the FEM's within 10 % of the DEM's (the verdict's tolerance;
        # measured 4.0 %), both ledgers closed.
        assert metrics["punch_heat"]["relative_difference"] < 0.1
        ledger = metrics["ledgers"]["fem"]
        assert abs(ledger["residual"]) < 1e-8 * ledger["terms"]["punch"]


def test_a_region_probe_is_compared_as_the_mean_of_its_particles(lid):
    # The case's slab (rows 14 and 15, 20 spheres): the DEM's θ is heat.csv's region mean,
    # the FEM's the mean of its θ at the same centres; both equal the means of the
    # centre-by-centre fields to round-off, and agree as the axis probes do.
    import numpy as np

    _, dem, contacts, _ = lid
    position = dem.frozen.scene.bodies.position
    inside = np.flatnonzero((position[:, 1] >= 0.028) & (position[:, 1] <= 0.032))
    regions = contacts.metrics["regions"]
    assert regions["names"] == ["slab_5d"] and regions["particles"] == [inside.size] == [20]
    # abs: θ = (T − T₀)/ΔT from temperatures near 293 K rounds at ε·293/80 ≈ 1e-15 per value.
    for k in range(len(contacts.times)):
        dem_mean = contacts.dem_theta[k, inside].mean()
        assert regions["dem_theta"][k][0] == pytest.approx(dem_mean, rel=1e-12, abs=1e-14)
        fem_mean = np.nanmean(contacts.fem_theta[k, inside])
        assert regions["fem_theta"][k][0] == pytest.approx(fem_mean, rel=1e-12, abs=1e-14)
    # The slab 5 d down at the end: within 0.03 (the axis probe at 5 d: 0.387 against 0.411).
    assert abs(regions["dem_theta"][-1][0] - regions["fem_theta"][-1][0]) < 0.03


def test_held_particles_are_not_compared_even_when_every_check_passes(tmp_path, capsys):
    # One corner particle of the floor held at the bed's 20 °C: far from the lid, it changes
    # nothing the checks see (both pass as they stand), but the continuum has no reservoir
    # inside the bed: the verdict says so, with the reason, and never passes.
    out = tmp_path / "held"
    overrides = ["heat.held_particles=[0]", "heat.held_temperatures_celsius=[20]"]
    args = ["compare", "lid_lattice_2d", "--out", str(out), "--strict"]
    code = main([*args, *(item for o in overrides for item in ("--set", o))])
    printed = capsys.readouterr().out
    assert code == EXIT_OUTSIDE  # --strict: 'outside' (coupling/cli.py's rule)
    assert "verdict: NOT COMPARED — held particles (1 held at 20 °C" in printed
    import json

    verdict = json.loads((out / "metrics.json").read_text())["verdict"]
    assert verdict["outcome"] == "outside" and verdict["comparable"] is False
    assert verdict["not_compared"].startswith("not compared: held particles")
    assert all(check["passed"] for check in verdict["checks"])  # it would have passed
    # The line under the verdict says why nothing is decided, not "the heated zone is too
    # thin" (the outside verdict's wording, wrong for held particles).
    assert "(the continuum has nothing to be compared with here" in printed
    assert "heated zone is too thin" not in printed
    # The report's badge says "not compared", not "outside the continuum's range".
    assert main(["report", str(out)]) == 0
    page = (out / "report" / "index.html").read_text()
    summary = page[page.index("<b>Verdict:") :][:300]
    assert "not compared</span>" in summary and "outside the continuum" not in summary


@pytest.mark.parametrize(
    ("overrides", "reason"),
    [
        # One heat step of 1 s: θ reaches 0.0075 at most beyond the top row.
        (["heat.duration=1", "heat.output_interval=1"],
         "nothing could be compared: no heat reached beyond the 10 particles touching the punch"),
        # A lid whose contacts conduct nothing: no heat in at all, and the run's warning.
        (["heat.wall_conductance=0", "heat.duration=50"],
         "nothing could be compared: the punch gave the bed no heat over the window (0 J"),
    ],
    ids=["one-grain-deep", "no-heat"],
)  # fmt: skip
def test_a_scene_with_no_physics_says_nothing_could_be_compared(overrides, reason):
    metrics = compare(lid_case(*overrides)).metrics
    verdict = metrics["verdict"]
    assert verdict["outcome"] == "outside" and not verdict["passed"]
    assert verdict["comparable"] is False
    assert verdict["not_compared"].startswith(reason), verdict["not_compared"]
    assert verdict["summary"].startswith("NOTHING COULD BE COMPARED — ")
    if "wall_conductance" in overrides[0]:
        # The run's own warning (dem.run.guards.idle_heating) is part of the reason.
        assert "the punch delivered no heat" in verdict["not_compared"]
        assert metrics["scene"]["heat_delivered"] == 0.0


@pytest.mark.slow
def test_the_packed_bed_smoke_compares_with_its_lid_as_the_top_part():
    # The bundled packed bed at smoke size (120 deposited spheres under a box-wide lid):
    # the comparison runs, the lid's part carries the contacts the heat model counts.
    path = case_path("packed_bed_3d")
    case = load_case(path, load_case(path).case.smoke)
    dem = run_dem(case)
    result = compare(case, dem=dem)
    part = result.metrics["boundaries"]["punch"]
    count, conductance = dem.simulation.heat.reservoir_contacts()["punch"]
    assert part["contact_count"] == count and count >= 4
    assert part["contact_sum"] == pytest.approx(conductance, rel=1e-12)
    assert part["raw_integral"] == pytest.approx(conductance, rel=1e-12)
    from fem_reference import punch_geometry

    mesh = punch_geometry(
        case, dem.frozen.scene, mesh_size=result.metrics["parameters"]["mesh_size"]
    ).mesh
    box = dem.frozen.scene.box
    # The lid's flat face spans the box's section (flat facets: exact to round-off).
    assert _measure(mesh, "punch") == pytest.approx(box[0] * box[1], rel=1e-9)
    assert result.metrics["verdict"]["comparable"]
