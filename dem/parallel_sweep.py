"""The parallel sweep of the NSCD step (``NscdParameters.parallel``): how the solved
contacts are split into groups that share no movable body, and the sweep over them.

:func:`sweep` is what :func:`dem.nscd._sweeps` calls when ``parallel`` is set; its kernels
are in :mod:`dem._kernels.gauss_seidel`. Today the groups are the greedy colours of
:func:`dem._kernels.gauss_seidel.colour_contacts`, swept colour by colour.
"""

from __future__ import annotations

import numpy as np

from dem._kernels import gauss_seidel
from dem.scene import Scene

__all__ = ["sweep"]


def sweep(
    scene: Scene,
    arguments: tuple,
    common: tuple,
    order: np.ndarray | None,
    punch_is_body: bool,
    symmetric: bool,
    relaxation: float | None,
    tolerance: float,
    budget: int,
) -> tuple[int, float]:
    """Gauss–Seidel over the solved contacts in parallel groups; returns (sweeps, relative
    change of the last one), as :func:`dem._kernels.gauss_seidel.sweep_until_change`.

    ``arguments`` is (kind, candidate, antagonist, frame) of the solved rows, ``common``
    the serial kernel's arguments up to ``status`` (see :func:`dem.nscd._sweeps`);
    ``order`` the sweep order asked (None: the rows' own); ``punch_is_body`` whether the
    punch is moved by its contacts (a force-driven punch).
    """
    kind, candidate, antagonist = arguments[0], arguments[1], arguments[2]
    if order is None:
        order = np.arange(kind.shape[0], dtype=np.int64)
    coloured = np.empty_like(order)
    colour_start = np.zeros(gauss_seidel.MAX_COLOURS + 2, dtype=np.int64)
    n_colours = gauss_seidel.colour_contacts(
        kind, candidate, antagonist, order, scene.bodies.count, punch_is_body, coloured,
        colour_start,
    )  # fmt: skip
    return gauss_seidel.sweep_coloured_until_change(
        *common, coloured, colour_start, n_colours, symmetric, relaxation, tolerance, budget,
    )  # fmt: skip
