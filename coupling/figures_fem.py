"""The FEM maps of the report: the FEM θ beside the error, over the domain or zoomed.

The one job of this module is to draw the FEM field of ``fem/final.vtu`` (a 2D mesh, or a
3D mesh's section through the punch's axis): :func:`fem_map_figure` over the whole domain,
and, on the window :func:`zoom_window` frames around the heated zone, :func:`zoom_figure`
with the force chains beside the FEM θ and the error.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cases.schema import celsius
from coupling.figures_chains import drawn_particles, render_force_chains
from coupling.figures_style import ERROR_MAP, TEMPERATURE_MAP, THETA_FLOOR, pyplot

__all__ = ["ZOOM_MARGIN", "ZOOM_THETA", "fem_map_figure", "zoom_figure", "zoom_window"]


def _fem_section(vtu: Path, scene) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Triangles of the FEM field to draw: the 2D mesh, or a 3D mesh's section through the
    punch axis normal to y. Returns points (n, 2) [m], triangles (m, 3), point data."""
    import pyvista as pv

    mesh = pv.read(vtu)
    if scene.dim == 3:
        centre = scene.punch.centre if scene.punch is not None else scene.box / 2
        mesh = mesh.slice(normal="y", origin=tuple(centre)).triangulate()
        axes = [0, 2]
    else:
        mesh = mesh.triangulate()
        axes = [0, 1]
    cells = mesh.cells_dict if hasattr(mesh, "cells_dict") else None
    triangles = (cells or {}).get(pv.CellType.TRIANGLE)
    if triangles is None:
        triangles = np.asarray(mesh.faces).reshape(-1, 4)[:, 1:]
    data = {name: np.asarray(mesh.point_data[name]) for name in mesh.point_data.keys()}
    return np.asarray(mesh.points)[:, axes], np.asarray(triangles), data


def _outline(vtu: Path, scene, points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """The domain's outline as segments (k, 2, 2) [m] in the figure's plane: in 2D the
    edges of one triangle only; in 3D the section of the mesh's outer surface (a section's
    triangles do not conform, so its edges of one triangle are not all on the outline)."""
    if scene.dim == 2:
        edges = np.sort(triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        unique, count = np.unique(edges, axis=0, return_counts=True)
        return points[unique[count == 1]]
    import pyvista as pv

    centre = scene.punch.centre if scene.punch is not None else scene.box / 2
    surface = pv.read(vtu).extract_surface(algorithm="dataset_surface")
    section = surface.slice(normal="y", origin=tuple(centre))
    lines = np.asarray(section.lines).reshape(-1, 3)[:, 1:] if section.n_lines else []
    return np.asarray(section.points)[:, [0, 2]][np.asarray(lines, int)].reshape(-1, 2, 2)


def _fem_panels(
    fig, axes, vtu: Path, scene, cold: float, hot: float, window=None, bar="horizontal"
) -> None:
    """The FEM θ (log scale) and the error θ_FEM − θ_DEM on two axes, the domain outlined
    (the error's zero is white: without the outline the domain would vanish on the page),
    the punch hatched; ``window`` (x_min, x_max, y_min, y_max) [m] zooms both."""
    import matplotlib.tri as mtri
    from matplotlib.collections import LineCollection
    from matplotlib.colors import LogNorm
    from matplotlib.patches import Rectangle

    points, triangles, data = _fem_section(vtu, scene)
    mm = 1e3 * points
    grid = mtri.Triangulation(mm[:, 0], mm[:, 1], triangles)
    theta = np.clip((data["temperature"] - cold) / (hot - cold), THETA_FLOOR, 1.0)
    shown = axes[0].tripcolor(grid, theta, shading="gouraud", cmap=TEMPERATURE_MAP,
                              norm=LogNorm(THETA_FLOOR, 1.0))  # fmt: skip
    label = f"FEM θ [1], log scale;  T = {celsius(cold):.4g} °C + {hot - cold:.4g} K · θ"
    fig.colorbar(shown, ax=axes[0], orientation=bar,
                 label=label.split(";")[0] if bar == "vertical" else label)  # fmt: skip
    error = data["error"]
    if window is not None:  # the colour scale of what the window shows
        x, y = points[:, 0], points[:, 1]
        inside = (x >= window[0]) & (x <= window[1]) & (y >= window[2]) & (y <= window[3])
        error_shown = error[inside] if inside.any() else error
    else:
        error_shown = error
    limit = float(np.nanmax(np.abs(error_shown))) or 1.0
    shown = axes[1].tripcolor(grid, error, shading="gouraud", cmap=ERROR_MAP, vmin=-limit,
                              vmax=limit)  # fmt: skip
    label = "θ_FEM − θ_DEM (DEM coarse-grained to the nodes)  [1]"
    fig.colorbar(shown, ax=axes[1], orientation=bar,
                 label="θ_FEM − θ_DEM [1]" if bar == "vertical" else label)  # fmt: skip
    edges = 1e3 * _outline(vtu, scene, points, triangles)
    for ax, title in zip(axes, ("FEM θ", "error"), strict=True):
        ax.add_collection(LineCollection(edges, colors="dimgray", linewidths=0.8))
        ax.set_aspect("equal")
        if bar == "horizontal":
            ax.set_xlabel("x [mm]")
        ax.set_title(title)
        if scene.punch is not None:
            low, high = (1e3 * b[[0, scene.dim - 1]] for b in scene.punch.bounds())
            ax.add_patch(Rectangle(low, *(high - low), facecolor="none", edgecolor="black",
                                   hatch="//", linewidth=1.0, label="punch"))  # fmt: skip
        if window is not None:
            ax.set_xlim(1e3 * window[0], 1e3 * window[1])
            ax.set_ylim(1e3 * window[2], 1e3 * window[3])


def fem_map_figure(vtu: Path, scene, cold: float, hot: float, path: Path) -> Path:
    """The FEM temperature beside the error θ_FEM − θ_DEM (DEM coarse-grained to the nodes).

    The temperature is drawn as θ on the force-chain figure's log scale (from
    :data:`THETA_FLOOR` to 1, the colour bar also in °C), so that the two figures read
    alike and the decades over which heat spreads show; the error on a linear scale
    symmetric about 0. ``vtu`` holds point data ``temperature`` [K] and ``error``.
    """
    plt = pyplot()
    points = _fem_section(vtu, scene)[0]
    bottom, top = np.min(points[:, 1]), np.max(points[:, 1])
    if scene.punch is not None:
        top = max(top, scene.punch.bounds()[1][scene.dim - 1])
    top += 0.02 * (top - bottom)
    aspect = (top - bottom) / np.ptp(points[:, 0])
    fig, axes = plt.subplots(1, 2, figsize=(12.0, 5.4 * aspect + 1.5), dpi=140,
                             layout="constrained", sharey=True)  # fmt: skip
    _fem_panels(fig, axes, vtu, scene, cold, hot)
    axes[0].set_ylim(1e3 * bottom, 1e3 * top)
    axes[0].set_ylabel("z [mm]" if scene.dim == 3 else "y [mm]")
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


#: A particle is in the heated zone the zoom frames when its θ exceeds this (1 % of the
#: span, 9.8 K on the flagship: the zone DESIGN.md's field metrics are computed over).
ZOOM_THETA = 0.01
#: Margin of the zoom around the heated zone and the punch's face, in mean diameters.
ZOOM_MARGIN = 2.0


def zoom_window(scene, cold: float, hot: float) -> tuple[float, float, float, float]:
    """The window (x_min, x_max, y_min, y_max) [m], in the figures' plane, of the zoomed
    panels: the particles with θ > :data:`ZOOM_THETA` and the punch's face, with a margin
    of :data:`ZOOM_MARGIN` mean diameters, the punch's lower part above them, clipped to
    the box. Needs a punch."""
    centres, radii, _, rows, axes = drawn_particles(scene)
    theta = (scene.bodies.temperature[rows] - cold) / (hot - cold)
    diameter = 2.0 * float(scene.bodies.radius.mean())
    low, high = (b[axes] for b in scene.punch.bounds())
    face = float(low[1])
    x0, x1 = float(low[0]), float(high[0])
    y0 = face - diameter
    hot_rows = theta > ZOOM_THETA
    if hot_rows.any():
        x0 = min(x0, float((centres[hot_rows, 0] - radii[hot_rows]).min()))
        x1 = max(x1, float((centres[hot_rows, 0] + radii[hot_rows]).max()))
        y0 = min(y0, float((centres[hot_rows, 1] - radii[hot_rows]).min()))
    margin = ZOOM_MARGIN * diameter
    x0, x1, y0 = x0 - margin, x1 + margin, y0 - margin
    y1 = face + 0.25 * (face - y0)  # a quarter of the depth shown: the punch's lower part
    box = scene.box[axes]
    return max(x0, 0.0), min(x1, float(box[0])), max(y0, 0.0), min(y1, float(box[1]))


def zoom_figure(
    scene,
    dt: float,
    vtu: Path | None,
    cold: float,
    hot: float,
    path: Path,
    window: tuple[float, float, float, float] | None = None,
) -> Path:
    """The force chains, the FEM θ and the error, zoomed on one window around the punch
    (:func:`zoom_window` unless given); without ``vtu`` the force chains alone."""
    from matplotlib.colors import LogNorm

    plt = pyplot()
    window = zoom_window(scene, cold, hot) if window is None else window
    image, extent = render_force_chains(scene, dt, cold, hot, width=1000, window=window)
    aspect = (extent[3] - extent[2]) / (extent[1] - extent[0])
    panels = 3 if vtu is not None else 1
    # A thin hot zone is a wide window: the panels one above the other, full width.
    rows = aspect < 0.6
    bar = "vertical" if rows else "horizontal"
    if rows:
        size = (10.0, panels * (7.6 * aspect + 0.5) + 0.6)
        grid = {"nrows": panels, "ncols": 1, "sharex": True}
    else:
        size = (5.0 * panels, 5.0 * aspect + 1.6)
        grid = {"nrows": 1, "ncols": panels, "sharey": True}
    fig, axes = plt.subplots(**grid, figsize=size, dpi=140, layout="constrained", squeeze=False)
    axes = axes.ravel()
    axes[0].imshow(image, extent=[1e3 * e for e in extent], interpolation="antialiased")
    axes[0].set_title("force chains, particles by θ")
    vertical = "z [mm]" if scene.dim == 3 else "y [mm]"
    for ax in axes if rows else axes[:1]:
        ax.set_ylabel(vertical)
    for ax in axes[-1:] if rows else axes:
        ax.set_xlabel("x [mm]")
    mappable = plt.cm.ScalarMappable(LogNorm(THETA_FLOOR, 1.0), TEMPERATURE_MAP)
    fig.colorbar(mappable, ax=axes[0], orientation=bar, label="DEM θ [1], log scale")
    if vtu is not None:
        _fem_panels(fig, axes[1:], vtu, scene, cold, hot, window, bar)
    fig.savefig(path)
    plt.close(fig)
    return Path(path)
