"""Output of the heat model: VTU files, PVD and XDMF time series, and sampling at points.

Fields are nodal vectors of a :class:`~fem_reference.heat.HeatProblem` (P1 or P2). Files
carry them on linear cells, which every reader shows: P1 fields on the mesh itself, P2
fields on the mesh refined once with the P2 values at the new vertices (exact there).
Points are 3D in the files (a zero z column in 2D: meshio warns otherwise; in an
axisymmetric model the columns are r, z, 0).

Probes evaluate the finite-element field at arbitrary points — probe positions, particle
centres — through the basis functions of the element holding each point, and its
gradient ∇T [K/m] and heat flux density −K∇T (W/m² in 3D and axisymmetric models, W/m in
2D) through their gradients. The gradient of a P1 field is constant per element and
jumps across faces: at a point on a face it is the gradient of one of the elements
sharing it.
"""

from __future__ import annotations

import contextlib
from numbers import Real
from pathlib import Path

import meshio
import numpy as np
from meshio.xdmf import TimeSeriesWriter

from cases.errors import InputError
from fem_reference.boundary import call_field

__all__ = [
    "Probes",
    "PvdSeries",
    "XdmfSeries",
    "conductivity_at",
    "linear_cells",
    "locate",
    "read_pvd",
    "write_time_series",
    "write_vtu",
]

_CELL_TYPES = {2: "triangle", 3: "tetra", 1: "line"}


def linear_cells(problem, fields: dict[str, np.ndarray]) -> meshio.Mesh:
    """The fields as a meshio mesh of linear cells (module docstring).

    Parameters
    ----------
    problem : HeatProblem
    fields : name -> nodal vector (n_dofs,)
    """
    for name, values in fields.items():
        if np.shape(values) != (problem.n_dofs,):
            raise InputError(f"fields.{name}", np.shape(values), f"expected ({problem.n_dofs},)")
    mesh = problem.mesh
    if problem.order == 1:
        points, cells = mesh.p, mesh.t
        data = {name: np.asarray(values, dtype=np.float64) for name, values in fields.items()}
    else:
        data = {}
        for name, values in fields.items():
            refined, data[name] = problem.basis.refinterp(np.asarray(values, dtype=np.float64), 1)
        if not fields:
            refined, _ = problem.basis.refinterp(np.zeros(problem.n_dofs), 1)
        points, cells = refined.p, refined.t
    points = np.vstack([points, np.zeros((3 - points.shape[0], points.shape[1]))]).T
    return meshio.Mesh(points, [(_CELL_TYPES[mesh.dim()], cells.T)], point_data=data)


def write_vtu(path: str | Path, problem, fields: dict[str, np.ndarray]) -> Path:
    """Write the fields (name -> nodal vector) to a VTU file; returns its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meshio.write(path, linear_cells(problem, fields), file_format="vtu")
    return path


class XdmfSeries:
    """An XDMF time series of fields on a fixed mesh (one .xdmf and its .h5 side by side).

    meshio writes the .h5 into the current directory, not beside the .xdmf
    (ENVIRONMENT.md): opening and closing therefore change into the target's folder for
    the moment they take (the process's working directory: not for threads).

    Use as a context manager::

        with XdmfSeries("out/run.xdmf", problem) as series:
            series.write(t, {"temperature": T})
    """

    def __init__(self, path: str | Path, problem) -> None:
        self.path = Path(path).resolve()
        self.problem = problem
        self._writer = None

    def __enter__(self) -> XdmfSeries:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        template = linear_cells(self.problem, {})
        with contextlib.chdir(self.path.parent):
            self._writer = TimeSeriesWriter(self.path.name)
            self._writer.__enter__()
            self._writer.write_points_cells(template.points, template.cells)
        return self

    def write(self, time: float, fields: dict[str, np.ndarray]) -> None:
        """Append the fields (name -> nodal vector) at ``time`` [s]."""
        if self._writer is None:
            raise RuntimeError("XdmfSeries.write outside its with-block")
        data = linear_cells(self.problem, fields).point_data
        self._writer.write_data(float(time), point_data=data)

    def __exit__(self, *exc) -> None:
        with contextlib.chdir(self.path.parent):
            self._writer.__exit__(*exc)
        self._writer = None

    @property
    def h5_path(self) -> Path:
        return self.path.with_suffix(".h5")


class PvdSeries:
    """A ParaView time series of fields on a fixed mesh: one VTU a time and a PVD listing
    them with their times, the format of the DEM's ``vtk/particles.pvd`` — open both in
    ParaView and they play on one time axis when their times are the same clock.

    Each :meth:`write` writes ``<stem>/<stem>_NNNN.vtu`` beside the PVD and rewrites the
    PVD (through a temporary file and a rename): a run stopped midway leaves a series
    that opens, with the outputs written so far. Times are written with ``repr`` (they
    read back as the same float). Use as a context manager or call :meth:`write` only::

        with PvdSeries("out/fem.pvd", problem) as series:
            series.write(t, {"T": T, "theta": (T - T0) / span})
    """

    def __init__(self, path: str | Path, problem) -> None:
        self.path = Path(path)
        if self.path.suffix != ".pvd":
            raise InputError("path", str(path), "a ParaView collection ends in .pvd")
        self.problem = problem
        self.folder = self.path.with_suffix("")
        self.entries: list[tuple[float, str]] = []

    def write(self, time: float, fields: dict[str, np.ndarray]) -> Path:
        """Write the fields (name -> nodal vector (n_dofs,)) at ``time`` [s]; returns the
        VTU's path. Times must increase."""
        time = float(time)
        if self.entries and not time > self.entries[-1][0]:
            raise InputError("time", time, f"must follow the last output, {self.entries[-1][0]} s")
        self.folder.mkdir(parents=True, exist_ok=True)
        name = f"{self.folder.name}_{len(self.entries):04d}.vtu"
        target = self.folder / name
        meshio.write(target, linear_cells(self.problem, fields), file_format="vtu")
        self.entries.append((time, f"{self.folder.name}/{name}"))
        _write_pvd(self.path, self.entries)
        return target

    def __enter__(self) -> PvdSeries:
        return self

    def __exit__(self, *exc) -> None:
        return None


def write_time_series(path: str | Path, problem, times, fields: dict[str, np.ndarray]) -> Path:
    """Write a whole time series at once (:class:`PvdSeries`): ``times`` (n,) [s] and
    ``fields`` name -> (n, n_dofs) nodal values; returns the PVD's path."""
    times = np.asarray(times, dtype=np.float64).reshape(-1)
    for name, values in fields.items():
        if np.shape(values)[:1] != times.shape:
            raise InputError(
                f"fields.{name}",
                np.shape(values),
                f"expected ({times.size}, n_dofs): one row a time",
            )
    series = PvdSeries(path, problem)
    for k, time in enumerate(times):
        series.write(time, {name: np.asarray(values)[k] for name, values in fields.items()})
    return series.path


def read_pvd(path: str | Path) -> list[tuple[float, Path]]:
    """The (time [s], file) entries of a PVD collection, files as absolute paths."""
    from xml.etree import ElementTree  # noqa: PLC0415

    path = Path(path)
    root = ElementTree.parse(path).getroot()
    return [
        (float(entry.get("timestep")), (path.parent / entry.get("file")).resolve())
        for entry in root.iter("DataSet")
    ]


def _write_pvd(path: Path, entries: list[tuple[float, str]]) -> None:
    from xml.etree import ElementTree  # noqa: PLC0415

    root = ElementTree.Element(
        "VTKFile", type="Collection", version="0.1", byte_order="LittleEndian"
    )
    collection = ElementTree.SubElement(root, "Collection")
    for time, name in entries:
        ElementTree.SubElement(
            collection, "DataSet", timestep=repr(time), group="", part="0", file=name
        )
    ElementTree.indent(root)
    temporary = path.with_name(f".{path.name}.tmp")
    ElementTree.ElementTree(root).write(temporary, encoding="utf-8", xml_declaration=True)
    temporary.replace(path)


class Probes:
    """Values of nodal fields at fixed points (probes, particle centres).

    Parameters
    ----------
    problem : HeatProblem
    points : ndarray (n, dim)
        [m]; (r, z) in an axisymmetric model.
    allow_outside : bool
        False: a point outside the mesh raises; True: its value is NaN (``inside`` says
        which points are in the mesh).

    Raises
    ------
    InputError
        ``points`` of the wrong shape, or outside the mesh when not allowed.
    """

    def __init__(self, problem, points: np.ndarray, *, allow_outside: bool = False) -> None:
        points = np.atleast_2d(np.asarray(points, dtype=np.float64))
        dim = problem.mesh.dim()
        if points.ndim != 2 or points.shape[1] != dim:
            raise InputError("points", points.shape, f"expected (n, {dim}) coordinates in m")
        self.points = points
        self.problem, self.dim = problem, dim
        self.cells = cells = locate(problem.mesh, points)
        self.inside = cells >= 0
        if not allow_outside and not self.inside.all():
            first = int(np.flatnonzero(~self.inside)[0])
            raise InputError("points", points[first].tolist(), "lies outside the mesh")
        self._matrix = None
        self._gradients = None
        if self.inside.any():
            self._matrix = _probe_matrix(problem.basis, points[self.inside], cells[self.inside])

    def __call__(self, field: np.ndarray) -> np.ndarray:
        """The field (n_dofs,) at the points (n,); NaN outside the mesh."""
        values = np.full(self.points.shape[0], np.nan)
        if self._matrix is not None:
            values[self.inside] = self._matrix @ field
        return values

    def gradient(self, field: np.ndarray) -> np.ndarray:
        """∇T of the field (n_dofs,) at the points, (n, dim) [K/m]; NaN outside the mesh."""
        if self._gradients is None and self._matrix is not None:
            inside = self.inside
            self._gradients = _probe_matrix(
                self.problem.basis, self.points[inside], self.cells[inside], gradient=True
            )
        values = np.full(self.points.shape, np.nan)
        if self._gradients is not None:
            values[self.inside] = np.column_stack([matrix @ field for matrix in self._gradients])
        return values

    def flux(self, field: np.ndarray) -> np.ndarray:
        """The heat flux density q = −K∇T at the points, (n, dim): W/m² in 3D and
        axisymmetric models, W/m in 2D (K a sheet conductance); NaN outside the mesh.
        K is the problem's conductivity field at each point (of the element holding it)."""
        gradient = self.gradient(field)
        values = np.full(self.points.shape, np.nan)
        inside = self.inside
        if inside.any():
            tensor = conductivity_at(
                self.problem.conductivity, self.points[inside], self.cells[inside], self.dim
            )
            values[inside] = -np.einsum("pij,pj->pi", tensor, gradient[inside])
        return values


def conductivity_at(conductivity, points: np.ndarray, cells: np.ndarray, dim: int) -> np.ndarray:
    """The conductivity field of a :class:`~fem_reference.heat.HeatProblem` at points
    (n, dim) in the elements ``cells``: (n, dim, dim) [W/(m·K), W/K in 2D]."""
    n = points.shape[0]
    if callable(conductivity):
        value = np.asarray(call_field(conductivity, points.T[:, :, None]), dtype=np.float64)
        if value.ndim <= 2:  # an isotropic scalar field, (n, 1)
            return np.broadcast_to(value, (n, 1)).reshape(n)[:, None, None] * np.eye(dim)
        return np.moveaxis(np.broadcast_to(value, (dim, dim, n, 1))[..., 0], -1, 0)
    if isinstance(conductivity, Real):
        return np.broadcast_to(float(conductivity) * np.eye(dim), (n, dim, dim))
    value = np.asarray(conductivity, dtype=np.float64)
    if value.shape == (dim, dim):
        return np.broadcast_to(value, (n, dim, dim))
    if value.ndim == 1:
        return value[cells][:, None, None] * np.eye(dim)
    return value[cells]


def locate(mesh, points: np.ndarray, candidates: int = 16) -> np.ndarray:
    """The simplex holding each point (n, dim), −1 for points outside the mesh.

    Candidates are the elements with the nearest centroids (a k-d tree), tested by their
    barycentric coordinates (≥ −1e-10: a point on a shared face belongs to either side);
    scikit-fem's own finder falls back to testing every element against every point,
    which a 10⁶-element mesh cannot hold in memory.
    """
    from scipy.spatial import cKDTree  # noqa: PLC0415

    vertices = mesh.p[:, mesh.t]  # (dim, dim+1, n_elements)
    origin = vertices[:, 0]
    jacobian = np.moveaxis(vertices[:, 1:] - origin[:, None], -1, 0)  # (n_el, dim, dim) rows: x
    inverse = np.linalg.inv(jacobian)
    tree = cKDTree(vertices.mean(axis=1).T)
    cells = np.full(points.shape[0], -1, dtype=np.int64)
    pending = np.arange(points.shape[0])
    for k in (candidates, 8 * candidates):
        if pending.size == 0:
            break
        k = min(k, mesh.t.shape[1])
        _, near = tree.query(points[pending], k)
        near = near.reshape(pending.size, k)
        local = np.einsum("pkij,pkj->pki", inverse[near], points[pending, None, :] - origin.T[near])
        barycentric = np.concatenate([1 - local.sum(axis=2, keepdims=True), local], axis=2)
        hit = barycentric.min(axis=2) >= -1e-10
        found = hit.any(axis=1)
        cells[pending[found]] = near[found, hit[found].argmax(axis=1)]
        pending = pending[~found]
    return cells


def _probe_matrix(basis, points: np.ndarray, cells: np.ndarray, gradient: bool = False):
    """Sparse (n, n_dofs): row p holds the basis functions of cell[p] at point p; with
    ``gradient``, a list of dim such matrices, one per derivative ∂/∂x_k."""
    from scipy.sparse import coo_matrix  # noqa: PLC0415

    local = basis.mapping.invF(points.T[:, :, None], tind=cells)
    functions = [
        basis.elem.gbasis(basis.mapping, local, k, tind=cells)[0] for k in range(basis.Nbfun)
    ]
    rows = np.tile(np.arange(points.shape[0]), basis.Nbfun)
    columns = basis.element_dofs[:, cells].ravel()
    shape = (points.shape[0], basis.N)
    if gradient:
        grads = np.array([f.grad for f in functions])  # (Nbfun, dim, n, 1)
        return [
            coo_matrix((grads[:, k].reshape(-1), (rows, columns)), shape=shape).tocsr()
            for k in range(grads.shape[1])
        ]
    values = np.array(functions).reshape(basis.Nbfun, -1)
    return coo_matrix((values.ravel(), (rows, columns)), shape=shape).tocsr()
