"""The figures of the validation report (``docs/report.md`` says what each one shows).

Each ``*_figure`` function draws one figure, writes it as a PNG and returns the path.
The force chains (the paper's Fig. 1) are rendered off-screen by pyvista/VTK
(:func:`render_force_chains`, a raw RGB image) and framed by matplotlib (axes in mm and a
colour bar); every other figure is matplotlib alone, with the Agg backend so that no
display is needed.

pyvista draws every line of a mesh with one width, so a contact whose width must be
proportional to its normal force is drawn as a quad: the branch segment (centre to
centre, or centre to contact point for a wall or the punch) widened by ``w = w_max ·
F_n / max F_n`` across, with ``w_max`` a fraction of the smallest radius.

Temperatures are shown as the rise θ = (T − T_0)/(T_punch − T_0) (DESIGN.md, The
comparison layer) or in °C; the colour map :data:`TEMPERATURE_MAP` runs from T_0 (its
cold end) to the punch (its hot end) in every temperature figure. It has no light band:
every θ, the cold end included, stays visible on the white page, and black contacts read
on all of it.

The heat of the flagship sits in two or three diameters under the punch, a sliver of the
whole bed: :func:`zoom_window` frames the heated zone and :func:`zoom_figure` draws the
force chains, the FEM θ and the error on that one window.
"""

from __future__ import annotations

import ctypes.util
import os
from pathlib import Path

import numpy as np

from cases.schema import celsius
from dem.errors import RunError

__all__ = [
    "ERROR_MAP",
    "TEMPERATURE_MAP",
    "THETA_FLOOR",
    "energy_ledger_figure",
    "fem_map_figure",
    "force_chain_figure",
    "metrics_history_figure",
    "probe_history_figure",
    "render_force_chains",
    "ZOOM_MARGIN",
    "ZOOM_THETA",
    "temperature_colormap",
    "zoom_figure",
    "zoom_window",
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
_SIDES = 32  # polygon sides of a particle's disc: round at the figure's resolution


def _pyplot():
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


# --------------------------------------------------------------------------------------
# Force chains (pyvista, off-screen)


def _check_renderer() -> None:
    """Refuse to render, with a clear message, where VTK can open no window at all.

    VTK's wheels pick a window at run time: X when ``DISPLAY`` is set, else EGL, else
    OSMesa. Without any of them VTK prints C++ errors and may crash the process, so look
    for the libraries first.
    """
    if os.environ.get("DISPLAY"):
        return
    # Name the window class, or VTK tries X first and warns "bad X server connection".
    if ctypes.util.find_library("EGL"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
        return
    if ctypes.util.find_library("OSMesa"):
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkOSOpenGLRenderWindow")
        return
    raise RunError(
        "off-screen rendering is unavailable: no DISPLAY and neither libEGL nor libOSMesa "
        "was found; install libegl1 (Debian; ./tasks.sh setup does it) or libosmesa6"
    )


def contact_segments(scene, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The force-carrying contacts of a state as segments.

    Parameters
    ----------
    scene : dem.scene.Scene
    dt : mechanical step [s]; the normal force is the normal impulse over it

    Returns
    -------
    start, end : (n, dim) [m]: centre to centre for two particles, centre to contact point
        for a wall or the punch
    normal_force : (n,) [N], all > 0
    """
    from dem.contacts import SPHERE_SPHERE, STATUS_NO_CONTACT

    table = scene.candidates
    force = table.impulse[:, 0] / dt
    keep = (table.status != STATUS_NO_CONTACT) & (force > 0)
    i, j, kind = table.candidate[keep], table.antagonist[keep], table.kind[keep]
    start = scene.bodies.position[i]
    end = table.point[keep].copy()
    pair = kind == SPHERE_SPHERE
    end[pair] = scene.bodies.position[j[pair]]
    return start, end, force[keep]


def _plane(scene) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The particles drawn (centres in the figure's plane, radii, depths, row numbers) and
    the two axes of that plane.

    2D: the x–y plane seen from +z (every particle, depth 0). 3D: the slab one mean
    diameter thick around the vertical plane through the punch's axis normal to y, seen
    from −y, each particle at its full radius and at depth y_c − y so that the nearer
    ones cover the farther (a single section would cut a few particles per chain only).
    """
    position, radius = scene.bodies.position, scene.bodies.radius
    if scene.dim == 2:
        rows = np.arange(len(radius))
        return position, radius, np.zeros(len(radius)), rows, np.array([0, 1])
    centre = scene.punch.centre if scene.punch is not None else scene.box / 2
    offset = position[:, 1] - centre[1]
    rows = np.flatnonzero(np.abs(offset) < radius.mean())
    return position[rows][:, [0, 2]], radius[rows], -offset[rows], rows, np.array([0, 2])


def _polygons(points: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """The VTK face array [n, i0, …, i(n−1), …] of consecutive polygons of the given sizes."""
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    faces = []
    for offset, size in zip(offsets, sizes, strict=True):
        faces.append([size, *range(offset, offset + size)])
    return np.concatenate(faces).astype(np.int64) if faces else np.zeros(0, np.int64)


def render_force_chains(
    scene,
    dt: float,
    cold: float,
    hot: float,
    *,
    width: int = 1200,
    window: tuple[float, float, float, float] | None = None,
) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """Render the paper's Fig. 1 off-screen: particles by temperature, contacts by force.

    Parameters
    ----------
    scene : dem.scene.Scene (a DEM state, e.g. the last heat output)
    dt : mechanical step [s] (normal force = normal impulse / dt)
    cold, hot : T_0 and T_punch [K]: θ = (T − cold)/(hot − cold), drawn on a log scale
        from :data:`THETA_FLOOR` (cold end) to 1 (hot end, the punch's colour)
    width : image width [px]; the height follows the drawn region's aspect
    window : (x_min, x_max, y_min, y_max) [m] in the figure's plane to frame (a zoom,
        :func:`zoom_window`); default the box, up to just above the punch

    Returns
    -------
    image : (height, width, 3) uint8 RGB
    extent : (x_min, x_max, y_min, y_max) [m] of the region the image covers
    """
    _check_renderer()
    import pyvista as pv

    pv.OFF_SCREEN = True
    centres, radii, depth, rows, axes = _plane(scene)
    theta = (scene.bodies.temperature[rows] - cold) / (hot - cold)
    colour = np.log10(np.clip(theta, THETA_FLOOR, 1.0))
    n = len(radii)
    angle = np.linspace(0.0, 2.0 * np.pi, _SIDES, endpoint=False)
    ring = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    discs = (centres[:, None, :] + radii[:, None, None] * ring[None]).reshape(-1, 2)
    polygons, sizes, cell_colour = [discs], [np.full(n, _SIDES)], [colour]
    if scene.punch is not None:
        low, high = scene.punch.bounds()
        low, high = low[axes], high[axes]
        polygons.append(np.array([[low[0], low[1]], [high[0], low[1]], [high[0], high[1]],
                                  [low[0], high[1]]]))  # fmt: skip
        sizes.append(np.array([4]))
        cell_colour.append(np.array([0.0]))  # θ = 1 by definition
    front = 2.0 * float(scene.bodies.radius.max())  # before every disc, towards the camera
    points = np.concatenate(polygons)
    depths = np.concatenate([np.repeat(depth, _SIDES), np.full(len(points) - n * _SIDES, front)])
    sizes = np.concatenate(sizes)
    bodies = pv.PolyData(np.column_stack([points, depths]), _polygons(points, sizes))
    bodies.cell_data["log_theta"] = np.concatenate(cell_colour)

    start, end, force = contact_segments(scene, dt)
    if scene.dim == 3:  # the contacts between two drawn particles, or one and an obstacle
        cut = np.zeros(len(scene.bodies.radius), bool)
        cut[rows] = True
        table = scene.candidates
        from dem.contacts import SPHERE_SPHERE, STATUS_NO_CONTACT

        keep = (table.status != STATUS_NO_CONTACT) & (table.impulse[:, 0] > 0)
        i, j = table.candidate[keep], table.antagonist[keep]
        inside = cut[i] & np.where(table.kind[keep] == SPHERE_SPHERE, cut[j], True)
        start, end, force = start[inside][:, axes], end[inside][:, axes], force[inside]
    plotter = pv.Plotter(off_screen=True, window_size=(width, width))
    plotter.set_background("white")
    cmap = temperature_colormap()
    plotter.add_mesh(bodies, scalars="log_theta", cmap=cmap, clim=(np.log10(THETA_FLOOR), 0.0),
                     lighting=False, show_scalar_bar=False)  # fmt: skip
    if len(force):
        segment = end - start
        length = np.maximum(np.linalg.norm(segment, axis=1), 1e-300)
        across = np.stack([-segment[:, 1], segment[:, 0]], axis=1) / length[:, None]
        half = 0.5 * CONTACT_WIDTH * radii.min() * force / force.max()
        offset = across * half[:, None]
        quads = np.stack([start - offset, end - offset, end + offset, start + offset], axis=1)
        quads = quads.reshape(-1, 2)
        contacts = pv.PolyData(np.column_stack([quads, np.full(len(quads), 1.5 * front)]),
                               _polygons(quads, np.full(len(force), 4)))  # fmt: skip
        plotter.add_mesh(contacts, color="black", lighting=False)
    box = scene.box[axes]
    top = float(box[1])
    if scene.punch is not None:
        top = min(top, float(scene.punch.bounds()[1][axes[1]]) + 0.05 * box[0])
    top = max(top, float((centres[:, 1] + radii).max()))
    frame = np.array([[0, 0, 0], [box[0], 0, 0], [box[0], top, 0], [0, top, 0]], float)
    walls = pv.PolyData(frame, lines=np.array([5, 0, 1, 2, 3, 0]))
    plotter.add_mesh(walls, color="dimgray", line_width=4, lighting=False)
    extent = (0.0, float(box[0]), 0.0, top) if window is None else tuple(map(float, window))
    across, high = extent[1] - extent[0], extent[3] - extent[2]
    height = int(round(width * high / across))
    plotter.window_size = (width, height)
    plotter.enable_parallel_projection()
    middle = ((extent[0] + extent[1]) / 2, (extent[2] + extent[3]) / 2)
    plotter.camera.focal_point = (*middle, 0.0)  # the camera at +z of the plane
    plotter.camera.position = (*middle, 10.0 * float(box.max()))
    plotter.camera.up = (0.0, 1.0, 0.0)
    plotter.camera.parallel_scale = high / 2
    plotter.camera.clipping_range = (1e-3 * float(box.max()), 100.0 * float(box.max()))
    image = plotter.screenshot(return_img=True)
    plotter.close()
    if image is None or np.asarray(image).std() == 0.0:
        raise RunError("the off-screen renderer returned a blank image")
    return np.asarray(image)[..., :3], extent


def force_chain_figure(scene, dt: float, cold: float, hot: float, path: Path) -> Path:
    """The rendered force chains framed with axes in mm and a θ colour bar in °C too."""
    from matplotlib.colors import LogNorm

    plt = _pyplot()
    image, extent = render_force_chains(scene, dt, cold, hot)
    mm = [1e3 * e for e in extent]
    aspect = (extent[3] - extent[2]) / (extent[1] - extent[0])
    fig, ax = plt.subplots(figsize=(9.0, 7.4 * aspect + 0.8), dpi=130, layout="constrained")
    ax.imshow(image, extent=mm, interpolation="antialiased")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("z [mm]" if scene.dim == 3 else "y [mm]")
    mappable = plt.cm.ScalarMappable(LogNorm(THETA_FLOOR, 1.0), TEMPERATURE_MAP)
    bar = fig.colorbar(mappable, ax=ax, shrink=0.8, pad=0.02)
    bar.set_label(
        f"θ = (T − T₀)/(T_hot − T₀) [1], log scale;  T = {celsius(cold):.4g} °C + "
        f"{hot - cold:.4g} K · θ"
    )
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


# --------------------------------------------------------------------------------------
# FEM maps (matplotlib)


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
    plt = _pyplot()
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


# --------------------------------------------------------------------------------------
# Zoom on the punch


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
    centres, radii, _, rows, axes = _plane(scene)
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

    plt = _pyplot()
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


# --------------------------------------------------------------------------------------
# Histories (matplotlib)


def probe_history_figure(
    times: np.ndarray,
    names: list[str],
    dem: np.ndarray,
    fem: np.ndarray | None,
    path: Path,
) -> Path:
    """θ at the probes against heating time, DEM solid and FEM dashed.

    The axis is symmetric-logarithmic (linear within ±10⁻⁶, 1 mK of the 980 K span): θ
    spans decades between the probes, and a scheme's undershoot below 0 stays visible.

    Parameters
    ----------
    times : (n_times,) heating time [s]
    names : n_probes probe names
    dem, fem : (n_times, n_probes) θ [1]; ``fem`` None when the run holds no FEM probes
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9.5, 4.8), dpi=140, layout="constrained")
    for k, name in enumerate(names):
        (line,) = ax.plot(times, dem[:, k], "-o", markersize=3, label=f"{name} DEM")
        if fem is not None:
            ax.plot(times, fem[:, k], "--s", markersize=3, color=line.get_color(),
                    label=f"{name} FEM")  # fmt: skip
    ax.set_yscale("symlog", linthresh=1e-6)
    ax.axhline(0.0, color="gray", linewidth=0.8)
    ax.set_xlabel("heating time t [s]")
    ax.set_ylabel("θ = (T − T₀)/(T_hot − T₀)  [1]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small", loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def energy_ledger_figure(
    dem_times: np.ndarray,
    dem: dict[str, np.ndarray],
    fem_times: np.ndarray | None,
    fem: dict[str, np.ndarray],
    path: Path,
) -> Path:
    """Both energy ledgers over time [J], side by side on one energy axis.

    ``dem`` and ``fem`` map a ledger term (stored, punch, walls, air, radiation,
    residual) to its cumulative energy at each time; a FEM entry of length 1 is the final
    value only, drawn as a marker at the last time.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.6), dpi=140, layout="constrained",
                             sharex=True, sharey=True)  # fmt: skip
    # One colour per term in both panels; the walls in shades of green.
    colours = {"stored": "C0", "punch": "C1", "air": "C3", "radiation": "C4", "source": "C5",
               "residual": "gray", "left": "#2ca02c", "right": "#74c476", "bottom": "#006d2c",
               "top": "#a1d99b"}  # fmt: skip
    styles = {"stored": "-", "residual": ":"}
    for ax, title, times, ledger in (
        (axes[0], "DEM", dem_times, dem),
        (axes[1], "FEM", fem_times, fem),
    ):
        for name, values in ledger.items():
            values = np.atleast_1d(np.asarray(values, dtype=float))
            if times is not None and len(values) == len(times) and len(values) > 1:
                ax.plot(times, values, styles.get(name, "-"), marker="o", markersize=3,
                        color=colours.get(name), label=name)  # fmt: skip
            else:
                ax.plot([dem_times[-1]], values[-1:], "D", color=colours.get(name),
                        label=f"{name} (final)")  # fmt: skip
        ax.axhline(0.0, color="gray", linewidth=0.8)
        ax.set_title(f"{title} energy ledger")
        ax.set_xlabel("heating time t [s]")
        ax.grid(True, alpha=0.3)
        if ledger:
            ax.legend(fontsize="small")
        else:
            ax.text(0.5, 0.5, "not in this run's metrics", transform=ax.transAxes,
                    ha="center", color="gray")  # fmt: skip
    axes[0].set_ylabel("cumulative energy [J]")
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def metrics_history_figure(
    times: np.ndarray,
    series: dict[str, np.ndarray],
    flow_times: np.ndarray,
    flows: dict[str, np.ndarray],
    path: Path,
    punch: bool = True,
) -> Path:
    """θ error metrics against heating time (left) and the punch's heat flow (right; left
    out when ``punch`` is false, a case without one).

    ``series`` maps a label to an error metric at each time [1]; ``flows`` maps a model to
    the punch's heat flow [W] at each of ``flow_times`` [s].
    """
    plt = _pyplot()
    panels = 2 if punch else 1
    fig, axes = plt.subplots(1, panels, figsize=(5.5 * panels, 4.4), dpi=140,
                             layout="constrained", squeeze=False)  # fmt: skip
    axes = axes[0]
    for label, values in series.items():
        values = np.asarray(values, dtype=float)
        axes[0].plot(times, np.where(values > 0, values, np.nan), "-o", markersize=3, label=label)
    axes[0].set_yscale("log")
    axes[0].set_xlabel("heating time t [s]")
    axes[0].set_ylabel("error of θ  [1]")
    axes[0].set_title("DEM–FEM difference")
    if punch:
        for label, values in flows.items():
            axes[1].plot(flow_times, np.asarray(values, dtype=float), "-o", markersize=3,
                         label=label)  # fmt: skip
        axes[1].set_xlabel("heating time t [s]")
        axes[1].set_ylabel("heat flow out of the punch [W]")
        axes[1].set_title("punch heat flow")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small")
        else:
            ax.text(0.5, 0.5, "not in this run's metrics", transform=ax.transAxes,
                    ha="center", color="gray")  # fmt: skip
    fig.savefig(path)
    plt.close(fig)
    return Path(path)
