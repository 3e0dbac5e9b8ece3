"""The virtual conductivity experiment on a slab of a packing (coupling.virtual's
``window``): a layered lattice, whose layers' conductivities are known exactly."""

from __future__ import annotations

import numpy as np
import pytest
from mechanics_scenes import scene_of

from coupling.virtual import virtual_experiment
from dem.contacts import SPHERE_SPHERE
from dem.detection import Detector
from dem.errors import InputError

R = 1e-3
D = 2 * R
H_LOW, H_HIGH = 1e-3, 3e-3  # W/K: the lower and the upper layers' pairs
TOLERANCE = 1e-9  # m: lattice neighbours touch to round-off


def layered(columns: int = 12, rows: int = 30):
    """A square lattice wall to wall in x whose pairs conduct H_LOW below y = rows·d/2 (by
    the pair's midpoint) and H_HIGH above; no wall conducts (a free packing)."""
    points = [[R + D * i, R + D * j] for j in range(rows) for i in range(columns)]
    scene = scene_of(points, R, [columns * D, rows * D], gravity=np.zeros(2))
    scene.candidates = Detector(2, scene.box, 1e-5, 1e-5).update(scene.bodies, scene.walls, None)
    table = scene.candidates
    sphere = (table.kind == SPHERE_SPHERE) & (table.gap <= TOLERANCE)
    y = scene.bodies.position[:, 1]
    middle = 0.5 * (y[table.candidate] + y[np.where(sphere, table.antagonist, 0)])
    h = np.where(sphere, np.where(middle < 0.5 * rows * D, H_LOW, H_HIGH), 0.0)
    return scene, h


def test_a_window_measures_its_own_layer_of_a_layered_bed():
    scene, h = layered()
    height = float(scene.box[1])
    # Each layer alone: a square lattice of one H, K = H exactly (a linear steady profile).
    upper = virtual_experiment(scene, h, axis=1, window=(0.55 * height, height))
    lower = virtual_experiment(scene, h, axis=1, window=(0.0, 0.45 * height))
    assert upper.conductivity == pytest.approx(H_HIGH, rel=1e-9)
    assert lower.conductivity == pytest.approx(H_LOW, rel=1e-9)
    assert upper.drive == "layers" and upper.removed > 0  # the rest of the bed left out
    # The whole bed across the interface: neither layer's value, between them (its line fit
    # straddles both gradients: measured 1.59e-3, near their series value 1.5e-3).
    whole = virtual_experiment(scene, h, axis=1)
    assert 1.1 * H_LOW < whole.conductivity < 0.9 * H_HIGH
    with pytest.raises(InputError, match="low < high"):
        virtual_experiment(scene, h, axis=1, window=(0.02, 0.01))
