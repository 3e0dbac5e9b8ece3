"""The temperature rise θ, defined once for the whole workbench.

θ = (T − T_0)/(T_hot − T_0) [1]: T_0 the bed's starting temperature
(``particles.temperature``), T_hot the heat source's — the punch's (``punch.temperature``)
or, for a bed between a hot and a cold wall, the hot walls' (``box.hot_temperature``).
The comparison's metrics (:mod:`coupling.metrics`, which re-exports :func:`theta`), the
FEM's series and the particle VTUs of a heated run (:mod:`dem.run.writers`) all use it.
It lives in ``dem`` so that the run's writers can use it without importing the comparison
layer (docs/architecture.md, Import layers).
"""

from __future__ import annotations

import numpy as np

from cases.loader import Case

__all__ = ["theta", "theta_scale"]


def theta(temperature, cold: float, hot: float):
    """θ = (T − T_0)/(T_hot − T_0) [1] of temperatures [K] (a number or an array)."""
    return (np.asarray(temperature, dtype=float) - cold) / (hot - cold)


def theta_scale(case: Case) -> tuple[float, float] | None:
    """(T_0, T_hot) [K] of θ for ``case``: the particles' starting temperature and the
    punch's, or the hot walls'; None when the case has neither a punch nor hot walls, or
    when they are at T_0 (θ would divide by zero)."""
    cold = float(case.particles.temperature)
    if case.punch is not None:
        hot = float(case.punch.temperature)
    elif case.box.hot_walls:
        hot = float(case.box.hot_temperature)
    else:
        return None
    return (cold, hot) if hot != cold else None
