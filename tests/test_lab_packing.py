"""Denser beds and the core packing fraction every deposition reports (issue 15)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dem.packing import core_packing_fraction


@pytest.mark.parametrize("dim, exact", [(2, math.pi / 4.0), (3, math.pi / 6.0)])
def test_core_packing_fraction_of_a_square_and_a_cubic_lattice(dim, exact):
    # Touching spheres of radius 1 on a square (2D: discs, π/4) or simple cubic (3D: π/6)
    # lattice, 12 sites a side: the core (two diameters in from the walls) is all lattice.
    radius, sites = 1.0, 12
    axes = [radius + 2.0 * radius * np.arange(sites)] * dim
    position = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, dim)
    box = np.full(dim, 2.0 * radius * sites)
    box[-1] *= 2.0  # room above the bed: the core's top is the bed's, not the box's
    fraction, points = core_packing_fraction(position, np.full(len(position), radius), box)
    assert points > 1000
    # 2^17 Halton points: measured 0.04 % (2D) and 0.02 % (3D) off; 0.3 % is the sampling
    # error of 2·10⁵ random points (1.1/√N relative at φ ≈ 0.5), the study's method.
    assert fraction == pytest.approx(exact, rel=3e-3)
    # A missing sphere in the core lowers it by its share of the core.
    core = np.all((position > 4.0) & (position < box - 4.0), axis=1)
    fewer = np.delete(position, np.flatnonzero(core)[0], axis=0)
    lower, _ = core_packing_fraction(fewer, np.full(len(fewer), radius), box)
    assert lower < fraction


def deposited(*overrides: str):
    from cases import CASES_DIR, load_case
    from dem.build import build_scene
    from dem.run import Simulation

    case = load_case(
        CASES_DIR / "punch_2d.toml",
        [
            "particles.initial=loose", "particles.count=200", "box.size=[0.04, 0.1]",
            "punch.enabled=false", "heat.enabled=false", "run.duration=0",
            # The solver's sweep budget since 7abe363 stops some depositions at the default
            # 2000 sweeps (helper "solver" owns that): raised here.
            "mechanics.max_iterations=10000", *overrides,
        ],
    )  # fmt: skip
    simulation = Simulation(case, build_scene(case))
    simulation.run()
    return simulation


def test_a_deposition_at_reduced_friction_packs_denser_and_every_deposition_reports_it():
    plain = deposited()
    dense = deposited("run.deposition_friction_factor=0.0")
    fractions = []
    for simulation in (plain, dense):
        phase = simulation.phases[0]
        assert phase.name == "deposition" and phase.at_rest
        note = next(n for n in phase.notes if n.startswith("core packing fraction"))
        bodies = simulation.scene.bodies
        fraction, _ = core_packing_fraction(bodies.position, bodies.radius, simulation.scene.box)
        assert f"{fraction:.4f}" in note
        fractions.append(fraction)
    # The same seed, the same loose start: the frictionless pour settles denser.
    assert fractions[1] > fractions[0]
    # The friction is the case's again after the deposition.
    np.testing.assert_array_equal(dense.scene.materials.friction, plain.scene.materials.friction)
    assert float(dense.scene.materials.friction.max()) == dense.case.contact_laws.friction
