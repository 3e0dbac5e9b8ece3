"""The bundled packed-bed case (issue 15) in its smoke size: a deposited bed under a lid,
heated from the lid, probes at depths, the effective conductivity fitted beside ZBS."""

from __future__ import annotations

import numpy as np
import pytest

from cases import case_path, load_case
from coupling.studies import zbs_conductivity
from dem.air import air_properties
from dem.build import build_scene
from dem.conductance import fit_semi_infinite
from dem.packing import core_packing_fraction
from dem.run import Simulation


def bed_conductivity(simulation) -> dict:
    """The bed's effective conductivity from the region probes' histories, beside ZBS.

    Depths from the lid's face at rest to each region's mean centre height; θ from the
    bed's initial temperature and the lid's; the semi-infinite erfc fitted with a surface
    offset (the lid's contact resistance); k = α (1 − ε) ρ c_p with ε = 1 − the core
    packing fraction; ZBS at that porosity with the gas's conductivity (air.conductivity
    or air's at air.temperature), point contacts."""
    case, heat, scene = simulation.case, simulation.heat, simulation.scene
    names = list(heat.regions)
    position = scene.bodies.position
    face = scene.punch.face_height
    depth = np.array([face - position[heat.regions[n], -1].mean() for n in names])
    rows = simulation.heat_outputs
    cold, hot = case.particles.temperature, case.punch.temperature
    # The heat model's clock (from the lid's step); heat.csv's "time" is the run's.
    time = np.array([row.get("heat_time", row["time"]) for row in rows])
    theta = np.array([[(row[f"T_{n}"] - cold) / (hot - cold) for n in names] for row in rows])
    fit = fit_semi_infinite(depth, time, theta)
    fraction, _ = core_packing_fraction(position, scene.bodies.radius, scene.box)
    material = case.materials[case.particles.material]
    capacity = fraction * material.density * material.heat_capacity
    gas = case.air.conductivity or air_properties(case.air.temperature).conductivity
    return {
        "depth": depth,
        "fit": fit,
        "porosity": 1.0 - fraction,
        "conductivity": fit.conductivity(capacity),
        "zbs": zbs_conductivity(1.0 - fraction, material.conductivity, gas),
        "lid": heat.reservoir_contacts()["punch"],
    }


def smoke(*overrides: str):
    path = case_path("packed_bed_3d")
    return load_case(path, [*load_case(path).case.smoke, *overrides])


def test_the_packed_bed_smoke_heats_from_its_lid_and_fits_a_conductivity(tmp_path):
    from dem.rundir import RunDirectory

    case = smoke()
    assert case.heat.convection == "none" and case.heat.conductance == "hertz+gas_gap"
    run_dir = RunDirectory(tmp_path / "run", case)
    try:
        simulation = Simulation(case, build_scene(case), run_dir)
        simulation.run()
    finally:
        run_dir.close()
    heat = simulation.heat
    ledger = heat.stepper.ledger
    # Every wall adiabatic, no air: all the heat is the lid's, to round-off.
    assert ledger.air == 0.0 and ledger.reservoirs["punch"] > 0
    assert ledger.reservoirs["punch"] == pytest.approx(ledger.stored, rel=1e-9)
    scene = simulation.scene
    # The lid rests on the bed: its face within a diameter of the bed's top.
    assert scene.bed_top() - scene.punch.face_height < 2.0 * case.particles.radius_max
    last = simulation.heat_outputs[-1]
    assert last["T_upper"] > last["T_lower"] > case.particles.temperature
    result = bed_conductivity(simulation)
    count, conductance = result["lid"]
    assert count >= 4 and conductance > 0
    # A deposited bed of frictional spheres: a core porosity of a loose random packing.
    assert 0.35 < result["porosity"] < 0.55
    # A bed four diameters deep is no continuum: only the order of magnitude is checked
    # (the deep beds of docs/studies.md come 16 % under ZBS with hertz+gas_gap).
    assert 0.1 * result["zbs"] < result["conductivity"] < 10.0 * result["zbs"]

    # The same numbers from the run directory alone (coupling.packed_bed: heat.csv on the
    # run's clock, steps.csv for the lid's step, the last state file for the depths and ε).
    from coupling.packed_bed import bed_conductivity as from_files

    files = from_files(run_dir.path)
    assert files["names"] == ["upper", "lower"]
    np.testing.assert_allclose(files["depth"], result["depth"], rtol=1e-12)
    assert files["porosity"] == pytest.approx(result["porosity"], rel=1e-12)
    # heat.csv's 17 significant digits against the rows in memory: the fits agree to 1e-6.
    assert files["fits"]["erfc_offset"]["diffusivity"] == pytest.approx(
        result["fit"].diffusivity, rel=1e-6
    )
    # k from the capacity of the region the probes span (coupling.packed_bed), whose
    # porosity the sampling measures there: a random packing's, near the core's.
    assert 0.35 < files["region_porosity"] < 0.6
    material = case.materials[case.particles.material]
    capacity = (1 - files["region_porosity"]) * material.density * material.heat_capacity
    assert files["fits"]["erfc_offset"]["conductivity"] == pytest.approx(
        files["fits"]["erfc_offset"]["diffusivity"] * capacity, rel=1e-12
    )
    assert files["zbs"] == pytest.approx(result["zbs"], rel=1e-12)
    assert files["lid"][0] == count and files["lid"][1] == pytest.approx(conductance, rel=1e-3)

    # The end-of-run summary of `demfem run` gives the fit beside ZBS (issue 15): the same
    # numbers as the files', printed as they are formatted there.
    from coupling.cli import phase_table

    printed = phase_table([], simulation)
    line = next(line for line in printed.splitlines() if "packed bed:" in line)
    assert f"erfc fit {files['fits']['erfc_offset']['conductivity']:.3g} with" in line
    assert f"Zehner–Bauer–Schlünder {files['zbs']:.3g} at the core porosity" in line
    assert "(probes upper, lower)" in line


def test_the_fit_below_a_probe_recovers_the_diffusivity_whatever_the_lid_resistance():
    # Three probes of a semi-infinite solid stepped through a surface resistance (the
    # offset δ = 18 mm, as the full bed's lid): θ = erfc((x + δ)/(2√(αt))). The region below
    # the shallowest probe sees that probe's history as its surface, whatever made it: the
    # fit there returns α without knowing δ. Its only error is the piecewise-linear surface
    # history, second order in the output interval: measured 1.1e-6 at 10 s, 4.0e-5 at 60 s.
    from scipy.special import erfc

    from dem.conductance import fit_below_probe

    alpha, offset = 2.5e-7, 0.018
    depth = np.array([0.02, 0.05, 0.10])
    errors = []
    for interval in (10.0, 60.0):
        time = np.arange(interval, 3600.0 + 1e-9, interval)
        theta = erfc((depth[None, :] + offset) / (2.0 * np.sqrt(alpha * time[:, None])))
        fit = fit_below_probe(depth, time, theta)
        errors.append(abs(fit.diffusivity / alpha - 1.0))
        assert fit.offset == depth[0] and fit.rms < 1e-5
        # The model the fit uses (and the figure draws) gives the deeper probes' histories.
        from dem.conductance import below_probe_model

        model = below_probe_model(depth, time, theta, alpha)
        assert np.abs(model - theta[:, 1:]).max() < 1e-4
    assert errors[0] < 1e-5 and errors[1] < 1e-4
    # Second order: six times the interval, about 36 times the error (between 25 and 50).
    assert 25.0 < errors[1] / errors[0] < 50.0
    # The erfc fit without the offset cannot absorb the resistance: α comes out far low.
    from dem.conductance import fit_semi_infinite

    time = np.arange(10.0, 3600.0 + 1e-9, 10.0)
    theta = erfc((depth[None, :] + offset) / (2.0 * np.sqrt(alpha * time[:, None])))
    assert fit_semi_infinite(depth, time, theta, fit_offset=False).diffusivity < 0.7 * alpha
    with pytest.raises(ValueError, match="at least two probes"):
        fit_below_probe(depth[:1], time, theta[:, :1])


def test_the_solid_fraction_of_a_region_of_a_cubic_lattice_is_pi_over_six():
    # Touching spheres on a simple cubic lattice: π/6 = 0.5236 in any box of whole cells;
    # the Halton set's error at 2^17 points is near 1/samples (dem.packing): 1e-3 allowed.
    from dem.packing import region_packing_fraction

    radius, cells = 1e-3, 8
    axis = (np.arange(cells) + 0.5) * 2 * radius
    position = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    low, high = np.full(3, 2 * 2 * radius), np.full(3, 6 * 2 * radius)  # 4³ whole cells
    fraction = region_packing_fraction(position, np.full(len(position), radius), low, high)
    assert fraction == pytest.approx(np.pi / 6, abs=1e-3)

    # Thin slabs see the layering: a slab at distances u ∈ [a, b] R from a plane of centres
    # holds (π/4)(1 − (b³ − a³)/(3(b − a))) of solid (each sphere's section π R²(1 − u²) in
    # a cell of 4R²): 0.7828 through the centres' plane (u in [0, 0.1]), 0.0759 where the
    # spheres touch (u in [0.9, 1]).
    def exact(a: float, b: float) -> float:
        return np.pi / 4 * (1 - (b**3 - a**3) / (3 * (b - a)))

    radii = np.full(len(position), radius)
    # The slabs z ∈ [6.9, 7.1] mm (centres at 7 mm) and [7.9, 8.1] mm (spheres touching at 8
    # mm), each symmetric about its plane: u in [0, 0.1] and [0.9, 1] on either side.
    for bottom, top, a, b in ((0.0069, 0.0071, 0.0, 0.1), (0.0079, 0.0081, 0.9, 1.0)):
        thin = region_packing_fraction(position, radii, [0.004, 0.004, bottom], [0.012, 0.012, top])
        assert thin == pytest.approx(exact(a, b), abs=1e-3)
    assert np.isnan(region_packing_fraction(position, np.full(len(position), radius), high, low))
