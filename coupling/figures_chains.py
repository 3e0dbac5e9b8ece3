"""The force-chain figure (the paper's Fig. 1): rendered off-screen, framed by matplotlib.

The one job of this module is to draw a DEM state's particles by temperature and its
contacts by normal force: :func:`render_force_chains` renders with pyvista/VTK off-screen
(a raw RGB image; :func:`check_renderer` refuses first, in one line, where VTK can open no
window) and :func:`force_chain_figure` frames it with axes in mm and a θ colour bar.

pyvista draws every line of a mesh with one width, so a contact whose width must be
proportional to its normal force is drawn as a quad: the branch segment (centre to
centre, or centre to contact point for a wall or the punch) widened by ``w = w_max ·
F_n / max F_n`` across, with ``w_max`` = :data:`~coupling.figures_style.CONTACT_WIDTH`
of the smallest radius.
"""

from __future__ import annotations

import ctypes.util
import os
from pathlib import Path

import numpy as np

from cases.schema import celsius
from coupling.figures_style import (
    CONTACT_WIDTH,
    TEMPERATURE_MAP,
    THETA_FLOOR,
    pyplot,
    temperature_colormap,
)
from dem.errors import RunError

__all__ = [
    "check_renderer",
    "contact_segments",
    "drawn_particles",
    "force_chain_figure",
    "render_force_chains",
]

_SIDES = 32  # polygon sides of a particle's disc: round at the figure's resolution


def check_renderer() -> None:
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


def drawn_particles(scene) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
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
    check_renderer()
    import pyvista as pv

    pv.OFF_SCREEN = True
    centres, radii, depth, rows, axes = drawn_particles(scene)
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

    plt = pyplot()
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
