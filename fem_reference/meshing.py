"""gmsh sessions, mesh files and the mesh-size guard shared by the geometries.

Habits from ENVIRONMENT.md, kept in one place:

- ``gmsh.initialize(interruptible=False)`` (the default replaces the Ctrl-C handler and
  fails outside the main thread), always finalised, even on error;
- meshes written as MSH 4.1 (with 2.2 scikit-fem keeps only outer-boundary tags and an
  interior part such as a contact patch is lost);
- physical names read back with meshio into ``mesh.boundaries`` / ``mesh.subdomains``,
  skipping the ``gmsh:`` bookkeeping keys;
- geometry built in units of a characteristic length (OCC pads bounding boxes by about
  1e-7 model units and its boolean tolerance is of that order: features of 10⁻⁶ m must
  not meet it), the saved mesh scaled back to metres by ``Mesh.ScalingFactor``.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import os
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from numbers import Real
from pathlib import Path

import skfem

from cases.errors import InputError

__all__ = [
    "BYTES_PER_ELEMENT",
    "available_memory",
    "check_element_count",
    "check_mesh_size",
    "estimated_elements",
    "gmsh_session",
    "load_mesh",
    "write_mesh",
]

#: Peak memory per element of meshing, loading and a P1 solve [B], measured on the punch
#: meshes (gmsh's 3D Delaunay dominates in 3D). A guard against mesh sizes wrong by orders
#: of magnitude, not a prediction.
BYTES_PER_ELEMENT = {2: 1500, 3: 4000}


@contextmanager
def gmsh_session(name: str) -> Iterator[object]:
    """A gmsh session with an empty model ``name``; finalised on exit, error or not.

    Yields the ``gmsh`` module (imported on use: it needs system GL libraries), initialised
    with ``interruptible=False`` (so Ctrl-C stays Python's, and it works outside the main
    thread) and its terminal output off. gmsh keeps one global state: a second session
    while one is open raises RuntimeError. Example::

        with gmsh_session("plate") as gmsh:
            gmsh.model.occ.addRectangle(0, 0, 0, 1, 0.5)
            gmsh.model.occ.synchronize()
            gmsh.model.addPhysicalGroup(2, [1], name="plate")
            gmsh.model.mesh.generate(2)
            write_mesh(gmsh, "plate.msh", scale=0.1)   # model units of 0.1 m
        mesh = load_mesh("plate.msh")
    """
    import gmsh  # noqa: PLC0415 (gmsh needs system GL libraries: import on use)

    if gmsh.isInitialized():
        raise RuntimeError("a gmsh session is already open (gmsh keeps one global state)")
    gmsh.initialize(interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add(name)
        yield gmsh
    finally:
        gmsh.finalize()


def write_mesh(gmsh, path: str | Path, scale: float = 1.0) -> Path:
    """Write the current gmsh mesh to ``path`` as MSH 4.1, coordinates times ``scale``
    (the geometry built in units of a characteristic length, the file in metres); only
    the physical groups — the named parts :func:`load_mesh` reads back. Returns the path.

    Parameters
    ----------
    gmsh : the module yielded by :func:`gmsh_session`
    path : target file (its folder is created)
    scale : factor from model units to metres
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
    gmsh.option.setNumber("Mesh.ScalingFactor", float(scale))
    gmsh.option.setNumber("Mesh.SaveAll", 0)  # only the physical groups: the named parts
    gmsh.write(str(path))
    return path


def load_mesh(path: str | Path) -> skfem.Mesh:
    """A mesh file (MSH 4.1 from gmsh, or any format meshio reads) as a scikit-fem mesh.

    Named boundary parts land in ``mesh.boundaries`` (facet indices), named volumes
    (surfaces in 2D) in ``mesh.subdomains`` (element indices); gmsh's bookkeeping keys
    (``gmsh:...``) are dropped.

    Nothing is printed: meshio's blank lines and warnings and scikit-fem's log lines
    during the read are silenced.

    Raises
    ------
    InputError
        ``mesh`` when the file is missing, unreadable, or holds no triangles or tetrahedra
        (a line mesh, a quadrilateral mesh).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("mesh", str(path), "no such file")
    try:
        with _silenced():
            mesh = skfem.Mesh.load(str(path))
    except (NotImplementedError, ValueError, KeyError, IndexError) as error:
        raise InputError(
            "mesh", str(path), f"not a readable triangle/tetrahedron mesh ({error})"
        ) from None
    if not isinstance(mesh, skfem.MeshTri1 | skfem.MeshTet1):
        raise InputError(
            "mesh",
            str(path),
            f"holds no triangles or tetrahedra (its highest cells make a {type(mesh).__name__})",
        )
    boundaries = {k: v for k, v in (mesh.boundaries or {}).items() if not k.startswith("gmsh:")}
    subdomains = {k: v for k, v in (mesh.subdomains or {}).items() if not k.startswith("gmsh:")}
    return type(mesh)(mesh.p, mesh.t, boundaries or None, subdomains or None)


@contextmanager
def _silenced() -> Iterator[None]:
    """meshio prints a blank line (and its warnings) on every read, scikit-fem logs
    "Failure to parse tags" for meshes it then refuses: neither is the caller's business —
    what matters is raised as an InputError."""
    logger = logging.getLogger("skfem")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with (
            contextlib.redirect_stdout(io.StringIO()),
            contextlib.redirect_stderr(io.StringIO()),
            warnings.catch_warnings(),
        ):
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)


def available_memory() -> int:
    """Memory available to a new allocation [B] (``MemAvailable`` on Linux)."""
    try:
        with open("/proc/meminfo") as file:
            for line in file:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")


def estimated_elements(measure: float, mesh_size: float, dim: int) -> float:
    """Elements a mesh of size h needs for a region of area/volume ``measure``.

    An equilateral triangle of side h has area (√3/4)·h², a regular tetrahedron volume
    h³/(6√2): the counts below are what a uniform mesh of size h holds (a refined one more).
    """
    if dim == 2:
        return measure / (math.sqrt(3.0) / 4.0 * mesh_size**2)
    return measure / (mesh_size**3 / (6.0 * math.sqrt(2.0)))


def check_mesh_size(
    mesh_size: float, measure: float, dim: int, field: str = "mesh_size", memory: int | None = None
) -> float:
    """Reject a non-positive mesh size, or one whose mesh would not fit in memory.

    Parameters
    ----------
    mesh_size : float     target element size h [m]
    measure : float       area (2D) or volume (3D) to mesh [m², m³]
    dim : int
    field : str           name in the error message
    memory : int, optional
        Bytes available (default: :func:`available_memory`).

    Returns
    -------
    float : the estimated number of elements.
    """
    if not (isinstance(mesh_size, Real) and math.isfinite(mesh_size) and mesh_size > 0):
        raise InputError(field, mesh_size, "the mesh size must be a positive length in m")
    elements = estimated_elements(measure, mesh_size, dim)
    check_element_count(elements, dim, field, mesh_size, memory)
    return elements


def check_element_count(
    elements: float, dim: int, field: str, value: object, memory: int | None = None
) -> None:
    """Raise ``InputError(field, value)`` when ``elements`` would not fit in memory."""
    needed = elements * BYTES_PER_ELEMENT[dim]
    memory = available_memory() if memory is None else memory
    if needed > memory:
        raise InputError(
            field,
            value,
            f"far too small: about {elements:.3g} elements needing ~{needed / 2**30:.3g} GiB, "
            f"more than the {memory / 2**30:.3g} GiB available",
        )
