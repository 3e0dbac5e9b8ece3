"""The figures of the validation report (``docs/report.md`` says what each one shows).

Each ``*_figure`` function draws one figure, writes it as a PNG and returns the path.
The force chains (the paper's Fig. 1) are rendered off-screen by pyvista/VTK
(:func:`render_force_chains`, a raw RGB image) and framed by matplotlib (axes in mm and a
colour bar); every other figure is matplotlib alone, with the Agg backend so that no
display is needed.

pyvista draws every line of a mesh with one width, so a contact whose width must be
proportional to its normal force is drawn as a quad: the branch segment (centre to
centre, or centre to contact point for a wall or the punch) widened by ``w = w_max ·
F_n / max F_n`` across, with ``w_max`` :data:`CONTACT_WIDTH` of the smallest radius.

Temperatures are shown as the rise θ = (T − T_0)/(T_punch − T_0) (DESIGN.md, The
comparison layer) or in °C; the colour map :data:`TEMPERATURE_MAP` runs from T_0 (its
cold end) to the punch (its hot end) in every temperature figure. It has no light band:
every θ, the cold end included, stays visible on the white page, and black contacts read
on all of it.

**Modules.** This one re-exports the public names of those that draw:
:mod:`coupling.figures_style` (colour maps, scales, pyplot), :mod:`coupling.figures_chains`
(the force chains, off-screen), :mod:`coupling.figures_fem` (the FEM maps and the zoom) and
:mod:`coupling.figures_history` (probes, ledgers, metrics over time).

The heat of the flagship sits in two or three diameters under the punch, a sliver of the
whole bed: :func:`zoom_window` frames the heated zone and :func:`zoom_figure` draws the
force chains, the FEM θ and the error on that one window.
"""

from __future__ import annotations

# ctypes.util stays an attribute of this module: tests/test_report.py patches
# figures.ctypes.util.find_library to check the renderer's refusal.
import ctypes.util  # noqa: F401

from coupling.figures_chains import (
    check_renderer,
    contact_segments,
    force_chain_figure,
    render_force_chains,
)
from coupling.figures_fem import (
    ZOOM_MARGIN,
    ZOOM_THETA,
    fem_map_figure,
    zoom_figure,
    zoom_window,
)
from coupling.figures_history import (
    energy_ledger_figure,
    metrics_history_figure,
    probe_history_figure,
)
from coupling.figures_style import (
    CONTACT_WIDTH,
    ERROR_MAP,
    TEMPERATURE_MAP,
    THETA_FLOOR,
    temperature_colormap,
)

__all__ = [
    "CONTACT_WIDTH",
    "ERROR_MAP",
    "TEMPERATURE_MAP",
    "THETA_FLOOR",
    "ZOOM_MARGIN",
    "ZOOM_THETA",
    "check_renderer",
    "contact_segments",
    "energy_ledger_figure",
    "fem_map_figure",
    "force_chain_figure",
    "metrics_history_figure",
    "probe_history_figure",
    "render_force_chains",
    "temperature_colormap",
    "zoom_figure",
    "zoom_window",
]

#: The former private name (tests/test_report.py calls it).
_check_renderer = check_renderer
