"""The look shared by the report's figures: colour maps, scales and the pyplot handle.

The one job of this module is what every figure of :mod:`coupling.figures` draws with:
the temperature colour map :data:`TEMPERATURE_MAP` (registered with matplotlib on first
use), the error map, the smallest θ resolved, the widest contact, and :func:`pyplot`
(matplotlib on the Agg backend, so that no display is needed).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "CONTACT_WIDTH",
    "ERROR_MAP",
    "TEMPERATURE_MAP",
    "THETA_FLOOR",
    "pyplot",
    "temperature_colormap",
]

#: Name of the colour map of temperatures (cold end T_0, hot end the punch), registered
#: with matplotlib by :func:`temperature_colormap`: ``turbo`` from 0.1 to 0.95, which drops
#: its near-black ends, so that the cold end (blue) stays visible on white and black
#: contacts read on every colour; it has no light band (``coolwarm``'s grey-white middle
#: vanished on the page).
TEMPERATURE_MAP = "demfem_theta"
_TEMPERATURE_RANGE = (0.1, 0.95)
#: Diverging colour map of the error map, distinct from the temperature map.
ERROR_MAP = "PuOr_r"
#: Smallest θ the force-chain figure resolves (its colour scale is logarithmic): 10⁻⁴ of
#: the punch's 980 K span is 0.1 K, below which a particle is drawn at the cold end.
THETA_FLOOR = 1e-4
#: Widest contact (the largest normal force), as a fraction of the smallest radius.
CONTACT_WIDTH = 0.9


def pyplot():
    """matplotlib.pyplot on the Agg backend, with :data:`TEMPERATURE_MAP` registered."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    temperature_colormap()
    return plt


def temperature_colormap():
    """The colour map :data:`TEMPERATURE_MAP`, registered with matplotlib on first use."""
    import matplotlib
    from matplotlib.colors import ListedColormap

    if TEMPERATURE_MAP not in matplotlib.colormaps:
        base = matplotlib.colormaps["turbo"]
        colours = base(np.linspace(*_TEMPERATURE_RANGE, 256))
        matplotlib.colormaps.register(ListedColormap(colours, name=TEMPERATURE_MAP))
    return matplotlib.colormaps[TEMPERATURE_MAP]
