"""Reader of frictional contact problems in the FCLIB "local" HDF5 layout.

An FCLIB local problem (Acary, Brémond, Koziniak, Kumar, Dubois 2014, FCLIB: a collection
of discrete 3D frictional contact problems, https://hal.inria.fr/hal-00945820) is given in
Delassus form: find u, r ∈ R^{d·nc} with

    u = W r + q,   K_μ ∋ r ⟂ u + μ‖u_t‖ e_n ∈ K_μ*   (contact by contact)

the unknowns ordered contact by contact, normal component first. The file layout read
here (``/fclib_local``)::

    spacedim                     int[1]      d, 2 or 3
    W/{m,n,nz,nzmax}             int[1]      sizes and storage convention (below)
    W/p, W/i                     int[...]    pointers / indices
    W/x                          float64[...]
    vectors/q                    float64[m]
    vectors/mu                   float64[m/d]
    info/{title,description,math_info}       strings (optional)

Matrix storage, as Siconos writes it (``fclib_matrix`` with CSparse's meaning of the
fields; the comment in ``fclib.h`` swaps i and p for triplets, the data does not):

* ``nz == -1``: compressed columns, p = column pointers (n + 1), i = row indices;
* ``nz == -2``: compressed rows, p = row pointers (m + 1), i = column indices;
* ``nz ≥ 0``: nz triplets, **i = row, p = column**; repeated entries are summed.

Arrays may be longer than needed (nzmax > entries): only the first p[-1] (compressed) or
nz (triplet) entries are read. Explicitly stored zeros are dropped, so ``W.nnz`` counts
true nonzeros.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import scipy.sparse as sp

from dem.errors import InputError

__all__ = ["CSC", "CSR", "Problem", "load"]

#: FCLIB ``nz`` code of a compressed-column matrix.
CSC = -1
#: FCLIB ``nz`` code of a compressed-row matrix.
CSR = -2

_ROOT = "/fclib_local"


@dataclass(frozen=True)
class Problem:
    """A frictional contact problem in Delassus form, u = W r + q.

    Attributes
    ----------
    name : str
        Short name (the file stem for a loaded problem).
    title : str
        The file's ``info/title`` (empty when absent).
    dim : int
        Space dimension d, 2 or 3: each contact has d unknowns, normal first.
    W : scipy.sparse.csr_matrix, (d·nc, d·nc) float64
        Delassus operator [velocity per impulse], canonical (sorted indices, no duplicates,
        no stored zeros). It is symmetric positive semi-definite for a mechanical system,
        but some data sets carry slightly non-symmetric W and nothing here assumes symmetry.
    q : (d·nc,) float64
        Free local velocity [velocity].
    mu : (nc,) float64
        Friction coefficient of each contact, ≥ 0.
    """

    name: str
    title: str
    dim: int
    W: sp.csr_matrix
    q: np.ndarray
    mu: np.ndarray

    @property
    def n_contacts(self) -> int:
        """Number of contacts nc."""
        return self.mu.shape[0]


def load(path: str | Path) -> Problem:
    """Read the local problem ``/fclib_local`` of an FCLIB HDF5 file.

    Parameters
    ----------
    path : str or Path
        The ``.hdf5`` file.

    Returns
    -------
    Problem
        With ``name`` the file stem.

    Raises
    ------
    InputError
        If the file is missing, a directory or not HDF5, lacks an entry of the layout (the error names
        the file and the entry, e.g. ``/fclib_local/W/x``), or holds inconsistent data
        (sizes, an unknown storage code, indices out of range, non-finite values, μ < 0).
    """
    path = Path(path)
    if path.is_dir():  # not "no such file": it exists (issue 14, finding 10)
        raise InputError(str(path), "/", "is a directory, not an FCLIB problem file")
    if not path.is_file():
        raise InputError(str(path), "/", "no such file")
    try:
        file = h5py.File(path, "r")
    except OSError as exc:
        raise InputError(str(path), "/", f"not a readable HDF5 file ({exc})") from exc
    with file:
        reader = _Reader(file, path)
        dim = reader.integer("spacedim")
        if dim not in (2, 3):
            raise InputError(str(path), f"{_ROOT}/spacedim", f"is {dim}, must be 2 or 3")
        W = reader.matrix("W")
        q = reader.vector("vectors/q")
        mu = reader.vector("vectors/mu")
        title = reader.text("info/title")
    m = W.shape[0]
    if W.shape[1] != m or m % dim != 0 or m == 0:
        raise InputError(
            str(path), f"{_ROOT}/W", f"is {W.shape[0]}×{W.shape[1]}, must be square, d·nc × d·nc"
        )
    if q.shape[0] != m:
        raise InputError(
            str(path), f"{_ROOT}/vectors/q", f"has {q.shape[0]} entries, W has {m} rows"
        )
    if mu.shape[0] != m // dim:
        raise InputError(
            str(path), f"{_ROOT}/vectors/mu", f"has {mu.shape[0]} entries, expected nc = {m // dim}"
        )
    if np.any(mu < 0.0):
        raise InputError(str(path), f"{_ROOT}/vectors/mu", "must be ≥ 0")
    return Problem(name=path.stem, title=title, dim=dim, W=W, q=q, mu=mu)


class _Reader:
    """Reads entries under ``/fclib_local``; a missing or malformed one is an InputError."""

    def __init__(self, file: h5py.File, path: Path) -> None:
        self.file = file
        self.path = path

    def _dataset(self, entry: str) -> np.ndarray:
        name = f"{_ROOT}/{entry}"
        try:
            node = self.file[name]
        except (KeyError, OSError, RuntimeError) as exc:
            raise InputError(
                str(self.path), name, "missing entry of an FCLIB local problem"
            ) from exc
        if not isinstance(node, h5py.Dataset):
            raise InputError(str(self.path), name, "must be a dataset, found a group")
        try:
            return np.asarray(node[()])
        except (OSError, RuntimeError, TypeError) as exc:
            raise InputError(str(self.path), name, f"cannot be read ({exc})") from exc

    def integer(self, entry: str) -> int:
        value = self._dataset(entry)
        if value.dtype.kind not in "iu" or value.size != 1:
            raise InputError(
                str(self.path),
                f"{_ROOT}/{entry}",
                f"must be one integer, found {value.dtype}{value.shape}",
            )
        return int(value.reshape(-1)[0])

    def indices(self, entry: str, count: int) -> np.ndarray:
        value = self._dataset(entry)
        if value.dtype.kind not in "iu" or value.ndim != 1 or value.shape[0] < count:
            raise InputError(
                str(self.path),
                f"{_ROOT}/{entry}",
                f"must be ≥ {count} integers, found {value.dtype}{value.shape}",
            )
        return value[:count].astype(np.int64)

    def vector(self, entry: str, count: int | None = None) -> np.ndarray:
        value = self._dataset(entry)
        if value.dtype.kind not in "fiu" or value.ndim != 1:
            raise InputError(
                str(self.path),
                f"{_ROOT}/{entry}",
                f"must be a 1-D real array, found {value.dtype}{value.shape}",
            )
        if count is not None:
            if value.shape[0] < count:
                raise InputError(
                    str(self.path),
                    f"{_ROOT}/{entry}",
                    f"has {value.shape[0]} entries, needs {count}",
                )
            value = value[:count]
        value = np.ascontiguousarray(value, dtype=np.float64)
        if not np.all(np.isfinite(value)):
            raise InputError(str(self.path), f"{_ROOT}/{entry}", "holds NaN or infinite values")
        return value

    def text(self, entry: str) -> str:
        if f"{_ROOT}/{entry}" not in self.file:
            return ""
        value = self._dataset(entry)
        if value.dtype.kind == "S":
            return value.tobytes().decode("utf-8", "replace").rstrip("\x00").strip()
        if value.dtype.kind == "O" and isinstance(value.item(), bytes | str):
            item = value.item()
            return (item.decode("utf-8", "replace") if isinstance(item, bytes) else item).strip()
        return ""

    def matrix(self, entry: str) -> sp.csr_matrix:
        """The matrix ``entry`` in canonical CSR form, whatever its storage convention."""
        m = self.integer(f"{entry}/m")
        n = self.integer(f"{entry}/n")
        nz = self.integer(f"{entry}/nz")
        where = f"{_ROOT}/{entry}"
        if m < 0 or n < 0:
            raise InputError(str(self.path), where, f"has negative size {m}×{n}")
        if nz == CSR or nz == CSC:
            outer = m if nz == CSR else n
            inner = n if nz == CSR else m
            pointers = self.indices(f"{entry}/p", outer + 1)
            count = int(pointers[-1])
            if pointers[0] != 0 or np.any(np.diff(pointers) < 0):
                raise InputError(
                    str(self.path), f"{where}/p", "pointers must start at 0 and not decrease"
                )
            index = self.indices(f"{entry}/i", count)
            values = self.vector(f"{entry}/x", count)
            if count and (index.min() < 0 or index.max() >= inner):
                raise InputError(str(self.path), f"{where}/i", f"indices outside [0, {inner})")
            kind = sp.csr_matrix if nz == CSR else sp.csc_matrix
            matrix = kind((values, index, pointers), shape=(m, n))
        elif nz >= 0:
            rows = self.indices(f"{entry}/i", nz)
            columns = self.indices(f"{entry}/p", nz)
            values = self.vector(f"{entry}/x", nz)
            if nz and (rows.min() < 0 or rows.max() >= m):
                raise InputError(str(self.path), f"{where}/i", f"row indices outside [0, {m})")
            if nz and (columns.min() < 0 or columns.max() >= n):
                raise InputError(str(self.path), f"{where}/p", f"column indices outside [0, {n})")
            matrix = sp.coo_matrix((values, (rows, columns)), shape=(m, n))
        else:
            raise InputError(
                str(self.path),
                f"{where}/nz",
                f"is {nz}: must be -1 (CSC), -2 (CSR) or ≥ 0 (triplets)",
            )
        csr = sp.csr_matrix(matrix, dtype=np.float64)
        csr.sum_duplicates()
        csr.eliminate_zeros()
        csr.sort_indices()
        return csr
