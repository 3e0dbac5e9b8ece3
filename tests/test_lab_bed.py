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
    time = np.array([row["time"] for row in rows])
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


def test_the_packed_bed_smoke_heats_from_its_lid_and_fits_a_conductivity():
    case = smoke()
    assert case.heat.convection == "none" and case.heat.conductance == "hertz+gas_gap"
    simulation = Simulation(case, build_scene(case))
    simulation.run()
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
