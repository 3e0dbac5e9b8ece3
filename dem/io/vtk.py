"""VTU/PVD time series of a run, for ParaView: particles and contact force chains.

Each call of :meth:`VtkSeriesWriter.write` writes one frame, two VTU files:

``{prefix}particles_{k:06d}.vtu``
    One vertex cell per particle at its centre, with point data ``radius`` [m],
    ``velocity`` (3 components) [m/s], ``spin`` (3 components; (0, 0, ω) in 2D) [rad/s],
    ``material`` (id), ``temperature`` [K], ``fixed`` (0/1), plus any extra point arrays.
``{prefix}contacts_{k:06d}.vtu``
    One line cell per active candidate (status stick or slip, unless a mask is given): the
    segment between the two centres, or for a wall or punch candidate from the sphere
    centre to the contact point. Cell data: ``normal_force`` r_n/Δt [N],
    ``tangential_force`` ‖r_t‖/Δt [N], ``normal`` (3 components, from antagonist to
    candidate), ``gap`` [m], ``status``, ``kind``, ``candidate``, ``antagonist``.

and rewrites the two collections ``{prefix}particles.pvd`` and ``{prefix}contacts.pvd``
listing every frame with its time. All files are written under a temporary name and
renamed into place, so a run that dies at any moment leaves a series ParaView opens.

Points are always 3D: in 2D a zero z column is added (meshio warns on 2D points, and
ParaView's vector glyphs need three components). In 2D the forces are those on the
monolayer's spheres [N], as in the rest of the workbench.

meshio 5.3.5 writes a valid VTU for an empty contact set (zero points, zero cells, the
cell arrays declared empty; VTK reads it), but cannot read such a file back itself: read
contact files with VTK/pyvista, or expect meshio to raise when a frame had no contacts.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ElementTree
from collections.abc import Mapping
from pathlib import Path

import meshio
import numpy as np

from dem.contacts import SPHERE_SPHERE, STATUS_NO_CONTACT
from dem.errors import InputError
from dem.io.state import atomic_target
from dem.scene import Scene

__all__ = ["VtkSeriesWriter", "contacts_mesh", "particles_mesh", "write_pvd"]

_PARTICLE_ARRAYS = ("radius", "velocity", "spin", "material", "temperature", "fixed")


class VtkSeriesWriter:
    """Writes one particles VTU and one contacts VTU per frame, and keeps the PVDs current.

    Parameters
    ----------
    directory : str or path-like
        Output directory, created if needed. All files of the series go there; the PVDs
        name their VTUs relative to it, so the directory can be moved as a whole.
    prefix : str, default ""
        Prepended to every file name: ``prefix="punch_"`` gives
        ``punch_particles_000000.vtu`` and ``punch_particles.pvd``.

    Attributes
    ----------
    frames : list of float
        Time [s] of every frame written so far; frame ``k`` is ``frames[k]``.

    Notes
    -----
    A new writer starts at frame 0 and overwrites the PVDs: files of an earlier series
    with the same prefix stay on disk but are no longer listed.
    """

    def __init__(self, directory: str | os.PathLike, prefix: str = "") -> None:
        if os.sep in prefix or (os.altsep and os.altsep in prefix):
            raise InputError("prefix", prefix, "must be a file-name prefix, not a path")
        self.directory = Path(directory)
        self.prefix = prefix
        self.frames: list[float] = []
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(
                str(self.directory), "directory", f"cannot be created ({exc})"
            ) from exc

    @property
    def particles_pvd(self) -> Path:
        """Path of the particles collection."""
        return self.directory / f"{self.prefix}particles.pvd"

    @property
    def contacts_pvd(self) -> Path:
        """Path of the contacts collection."""
        return self.directory / f"{self.prefix}contacts.pvd"

    def file_name(self, series: str, frame: int) -> str:
        """Name of frame ``frame`` of ``series`` (``"particles"`` or ``"contacts"``)."""
        return f"{self.prefix}{series}_{frame:06d}.vtu"

    def write(
        self,
        scene: Scene,
        dt: float,
        point_data: Mapping[str, np.ndarray] | None = None,
        contact_mask: np.ndarray | None = None,
        contact_data: Mapping[str, np.ndarray] | None = None,
    ) -> int:
        """Write one frame of ``scene`` at ``scene.time`` and update both PVDs.

        Parameters
        ----------
        scene : Scene
        dt : float
            The step whose impulses the candidate table holds [s]; forces are impulse/dt.
        point_data : mapping of str to ndarray (N,) or (N, k), optional
            Extra per-particle arrays (e.g. heat flow, coordination). Pass vectors with 3
            components, as ParaView expects.
        contact_mask : bool ndarray (n_candidates,), optional
            Candidates to draw; by default those with a status other than no-contact.
        contact_data : mapping of str to ndarray (n_candidates,), optional
            Extra per-candidate arrays (e.g. conductance, heat flow), written as cell data
            of the drawn candidates.

        Returns
        -------
        int
            The frame index ``k`` just written.
        """
        frame = len(self.frames)
        particles = self.file_name("particles", frame)
        contacts = self.file_name("contacts", frame)
        _write_vtu(self.directory / particles, particles_mesh(scene, point_data))
        _write_vtu(self.directory / contacts, contacts_mesh(scene, dt, contact_mask, contact_data))
        self.frames.append(float(scene.time))
        # The PVDs are rewritten last, so they only ever list VTUs that are complete.
        for pvd, series in ((self.particles_pvd, "particles"), (self.contacts_pvd, "contacts")):
            entries = [(t, self.file_name(series, k)) for k, t in enumerate(self.frames)]
            write_pvd(pvd, entries)
        return frame


def particles_mesh(scene: Scene, point_data: Mapping[str, np.ndarray] | None = None) -> meshio.Mesh:
    """The particles of ``scene`` as a meshio mesh of vertex cells (see module docstring).

    Raises
    ------
    ValueError
        If an extra array does not have one row per particle or reuses a built-in name.
    """
    bodies = scene.bodies
    n = bodies.count
    spin = np.zeros((n, 3))
    if scene.dim == 2:
        spin[:, 2] = bodies.spin[:, 0]  # in-plane rotation is about e_z
    else:
        spin[:] = bodies.spin
    data = {
        "radius": np.asarray(bodies.radius, dtype=np.float64),
        "velocity": _pad3(bodies.velocity),
        "spin": spin,
        "material": np.asarray(bodies.material, dtype=np.int64),
        "temperature": np.asarray(bodies.temperature, dtype=np.float64),
        # VTK has no boolean arrays; 0/1 bytes colour and threshold fine in ParaView.
        "fixed": np.asarray(bodies.fixed, dtype=np.uint8),
    }
    for name, values in (point_data or {}).items():
        values = np.asarray(values)
        if name in _PARTICLE_ARRAYS:
            raise ValueError(f"point_data: {name!r} is a built-in particle array")
        if values.ndim not in (1, 2) or values.shape[0] != n:
            raise ValueError(f"point_data[{name!r}]: expected shape ({n},) or ({n}, k)")
        data[name] = values
    cells = [("vertex", np.arange(n, dtype=np.int64).reshape(n, 1))]
    return meshio.Mesh(_pad3(bodies.position), cells, point_data=data)


def contacts_mesh(
    scene: Scene,
    dt: float,
    mask: np.ndarray | None = None,
    contact_data: Mapping[str, np.ndarray] | None = None,
) -> meshio.Mesh:
    """The candidates of ``scene`` selected by ``mask`` as line cells (see module docstring).

    Each line has its own two points (2·n points for n lines), so no particle's centre is
    shared between cells and obstacle contacts need no extra bookkeeping.

    Parameters
    ----------
    scene : Scene
    dt : float   time step the impulses were taken over [s], > 0
    mask : bool ndarray (n_candidates,), optional; default: status ≠ no contact
    contact_data : extra (n_candidates,) arrays, written for the selected rows
    """
    dt = float(dt)
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt = {dt!r}: must be a finite positive time step [s]")
    table = scene.candidates
    if mask is None:
        mask = table.status != STATUS_NO_CONTACT
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != (table.count,):
        raise ValueError(f"contact_mask: expected shape ({table.count},), got {mask.shape}")
    rows = np.flatnonzero(mask)
    n = rows.size
    kind = table.kind[rows]
    candidate = table.candidate[rows]
    antagonist = table.antagonist[rows]
    position = scene.bodies.position
    start = position[candidate]
    # Obstacles have no centre to draw to: their end of the line is the contact point.
    end = np.where(
        (kind == SPHERE_SPHERE)[:, None],
        position[np.where(kind == SPHERE_SPHERE, antagonist, candidate)],
        table.point[rows],
    )
    points = np.empty((2 * n, 3))
    points[0::2] = _pad3(start)
    points[1::2] = _pad3(end)
    impulse = table.impulse[rows]
    data = {
        "normal_force": impulse[:, 0] / dt,
        "tangential_force": np.linalg.norm(impulse[:, 1:], axis=1) / dt,
        "normal": _pad3(table.normal[rows]),
        "gap": table.gap[rows].astype(np.float64),
        "status": table.status[rows].astype(np.int8),
        "kind": kind.astype(np.int64),
        "candidate": candidate.astype(np.int64),
        "antagonist": antagonist.astype(np.int64),
    }
    for name, values in (contact_data or {}).items():
        values = np.asarray(values)
        if values.shape[:1] != (table.count,):
            raise ValueError(
                f"contact_data[{name!r}]: expected {table.count} rows, got {values.shape}"
            )
        data[name] = values[rows].astype(np.float64)
    cells = [("line", np.arange(2 * n, dtype=np.int64).reshape(n, 2))]
    return meshio.Mesh(points, cells, cell_data={name: [v] for name, v in data.items()})


def write_pvd(path: str | os.PathLike, entries: list[tuple[float, str]]) -> None:
    """Write a ParaView collection (PVD) listing ``(time [s], file name)`` entries, atomically.

    File names are written as given, so they should be relative to the PVD's directory.
    Times are written with ``repr`` so they read back as the same float.
    """
    root = ElementTree.Element(
        "VTKFile", type="Collection", version="0.1", byte_order="LittleEndian"
    )
    collection = ElementTree.SubElement(root, "Collection")
    for time, name in entries:
        ElementTree.SubElement(
            collection, "DataSet", timestep=repr(float(time)), group="", part="0", file=name
        )
    ElementTree.indent(root)
    path = Path(path)
    with atomic_target(path) as tmp:
        ElementTree.ElementTree(root).write(tmp, encoding="utf-8", xml_declaration=True)


def _write_vtu(path: Path, mesh: meshio.Mesh) -> None:
    with atomic_target(path) as tmp:
        # The temporary name does not end in .vtu, so the format is named explicitly.
        meshio.write(tmp, mesh, file_format="vtu")


def _pad3(array: np.ndarray) -> np.ndarray:
    """(n, 2) or (n, 3) -> (n, 3) float64, zero z column added in 2D."""
    array = np.asarray(array, dtype=np.float64)
    out = np.zeros((array.shape[0], 3))
    out[:, : array.shape[1]] = array
    return out
