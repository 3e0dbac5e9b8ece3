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
