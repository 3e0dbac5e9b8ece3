"""The state file: one HDF5 file holding everything needed to rebuild a :class:`Scene` bitwise.

The layout is documented in ``docs/state-format.md`` and declared once, in
:data:`SCHEMA` (:mod:`dem.io.state_layout`, with the values each dataset may hold,
:data:`VALUE_CHECKS`; both re-exported here): the writer and the reader below and the
validation all follow those tables, so the three cannot drift apart. The file is what
later stages read (the FEM reference builds its geometry from it, the comparison takes
the DEM temperatures from it, a restart resumes from it), hence the strict reading: a
file that is not a demfem state of a known version, or whose datasets have the wrong
dtype or shape, raises :class:`dem.errors.InputError` naming the file and the offending
entry, never a bare h5py traceback.

Writing is atomic: the file is written under a temporary name in the target directory,
flushed to disk and renamed over the target (``os.replace``), so a run killed while
checkpointing leaves the previous state intact, never a half-written file.
"""

from __future__ import annotations

import errno
import os
import secrets
import shutil
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

import h5py
import numpy as np

from dem.bodies import Bodies, Material, MaterialTable, rot_dim
from dem.contacts import CandidateTable
from dem.errors import InputError
from dem.io.state_layout import (
    FORMAT,
    MATERIAL_FIELDS,
    OPTIONAL_GROUPS,
    SCHEMA,
    SIZE_OF,
    STRING,
    VALUE_CHECKS,
    VERSION,
    check_values,
)
from dem.obstacles import Punch, PunchDrive, Walls
from dem.scene import Scene

__all__ = [
    "FORMAT",
    "SCHEMA",
    "VERSION",
    "VALUE_CHECKS",
    "atomic_target",
    "check_values",
    "read_extra",
    "read_state",
    "read_state_arrays",
    "write_state",
]


# --------------------------------------------------------------------------------------
# Writing


def write_state(
    path: str | os.PathLike, scene: Scene, extra: Mapping[str, object] | None = None
) -> None:
    """Write ``scene`` to an HDF5 state file, atomically.

    Parameters
    ----------
    path : str or path-like
        Target file (conventionally ``*.h5``); replaced if it exists. Its directory must
        exist.
    scene : Scene
        Written in full: clock, box, gravity, air temperature, bodies, materials, walls,
        punch (if any) and candidate table. Every array is stored at its canonical dtype
        (float64, int64, int8 for the contact status, bool for ``fixed``).
    extra : mapping, optional
        Additional named values stored under ``/extra`` and read back by
        :func:`read_extra` (e.g. the Verlet reference positions of a restart). Keys are
        names without ``/``; values are numeric or boolean arrays or scalars, strings, or
        nested mappings (stored as subgroups).

    Raises
    ------
    ValueError
        If the scene's arrays do not have the shapes the layout requires (an inconsistent
        scene is a bug upstream, caught here rather than in whoever reads the file).
    InputError
        If the file cannot be written (missing directory, no permission, disk full).
    """
    path = Path(path)
    arrays = _scene_arrays(scene)
    sizes = {"dim": scene.dim, "rot": rot_dim(scene.dim)}
    sizes |= {symbol: len(arrays[key]) for symbol, key in SIZE_OF.items()}
    # Validate everything before the file is created, so a bad scene writes nothing.
    datasets = []
    for group_name, schema in SCHEMA.items():
        if group_name == "punch" and scene.punch is None:
            continue
        for name, dtype, shape, units in schema:
            key = f"{group_name}/{name}"
            try:
                value = _canonical(arrays[key], dtype, shape, sizes)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"write_state: scene field {key}: {exc}") from exc
            datasets.append((group_name, name, value, dtype, units))
    _check_room(path, sum(value.nbytes for *_, value, _, _ in datasets))
    try:
        with atomic_target(path, durable=True) as tmp, h5py.File(tmp, "w") as file:
            file.attrs["format"] = FORMAT
            file.attrs["version"] = VERSION
            file.attrs["dim"] = scene.dim
            for group_name, name, value, dtype, units in datasets:
                group = file.require_group(group_name)
                dataset = _create(group, name, value, dtype)
                dataset.attrs["units"] = units
            if extra:
                _write_extra(file.create_group("extra"), extra, "extra")
    except OSError as exc:
        raise InputError(str(path), "/", f"cannot be written ({exc})") from exc


#: Room asked for before writing a state file, as a factor of its scene arrays' bytes and
#: a floor [bytes]: HDF5's metadata and checksums and a checkpoint's ``extra`` group come
#: on top (the committed 1000-particle packed state is 594600 bytes for 489216 bytes of
#: arrays); a generous margin, so that a disk this refuses is truly nearly full.
ROOM_FACTOR = 3.0
ROOM_FLOOR = 4 * 2**20


def _check_room(path: Path, nbytes: int) -> None:
    """Refuse to start a state file the disk has no room for: HDF5 on a full disk fails
    with a dozen tracebacks, and once (a checkpoint at the start of a run) with a
    segmentation fault (issue 14, finding 5), where this says it in one line."""
    try:
        free = shutil.disk_usage(path.parent).free
    except OSError:
        return  # the folder is missing: the write itself says so
    needed = ROOM_FACTOR * nbytes + ROOM_FLOOR
    if free < needed:
        error = OSError(
            errno.ENOSPC,
            f"No space left on device ({free / 2**20:.3g} MiB free, about "
            f"{needed / 2**20:.3g} MiB needed)",
            str(path),
        )
        raise InputError(str(path), "/", f"cannot be written ({error.strerror})") from error


def _scene_arrays(scene: Scene) -> dict[str, object]:
    """Every dataset of the layout, keyed ``group/name``, taken from ``scene``."""
    bodies, materials, walls, table = scene.bodies, scene.materials, scene.walls, scene.candidates
    arrays: dict[str, object] = {
        "scene/box": scene.box,
        "scene/gravity": scene.gravity,
        "scene/time": scene.time,
        "scene/step": scene.step,
        "scene/air_temperature": scene.air_temperature,
        "materials/name": [m.name for m in materials.materials],
        "materials/friction": materials.friction,
        "materials/restitution": materials.restitution,
        "walls/names": list(walls.names),
    }
    for name in MATERIAL_FIELDS:
        arrays[f"materials/{name}"] = [getattr(m, name) for m in materials.materials]
    for group, source in (("bodies", bodies), ("walls", walls), ("candidates", table)):
        for name, *_ in SCHEMA[group]:
            arrays.setdefault(f"{group}/{name}", getattr(source, name, None))
    punch = scene.punch
    if punch is not None:
        for name, *_ in SCHEMA["punch"]:
            source = punch.drive if name.startswith("drive_") else punch
            arrays[f"punch/{name}"] = getattr(source, name.removeprefix("drive_"))
    return arrays


def _canonical(value: object, dtype: object, shape: tuple[str, ...], sizes: dict) -> np.ndarray:
    """``value`` as an array of the layout's dtype and shape (ValueError if impossible)."""
    expected = tuple(sizes[symbol] for symbol in shape)
    if dtype is STRING:
        array = np.array([str(v) for v in value], dtype=object)
    else:
        array = np.asarray(value)
        # same_kind refuses float -> int (a truncation) but keeps int -> float, which is
        # exact for the small integers materials are sometimes given as.
        if not np.can_cast(array.dtype, dtype, "same_kind"):
            raise ValueError(f"cannot store {array.dtype} data as {np.dtype(dtype)}")
        array = array.astype(dtype, copy=False)
    if array.shape != expected:
        raise ValueError(f"expected shape {expected} ({shape}), got {array.shape}")
    return array


def _create(group: h5py.Group, name: str, value: np.ndarray, dtype: object) -> h5py.Dataset:
    if dtype is STRING:
        return group.create_dataset(name, data=value, dtype=h5py.string_dtype())
    # A Fletcher-32 checksum per chunk turns silent data corruption (a flipped bit in a
    # checkpoint) into a read error; HDF5 can only filter chunked, hence non-scalar, data.
    return group.create_dataset(name, data=value, fletcher32=value.ndim > 0)


def _write_extra(group: h5py.Group, extra: Mapping[str, object], where: str) -> None:
    for key, value in extra.items():
        if not isinstance(key, str) or not key or "/" in key:
            raise ValueError(f"{where}: key {key!r} must be a non-empty string without '/'")
        if isinstance(value, Mapping):
            _write_extra(group.create_group(key), value, f"{where}/{key}")
        elif isinstance(value, str):
            group.create_dataset(key, data=value, dtype=h5py.string_dtype())
        else:
            array = np.asarray(value)
            if array.dtype.kind not in "biufc":
                raise ValueError(f"{where}/{key}: cannot store {array.dtype} data")
            group.create_dataset(key, data=array)


@contextmanager
def atomic_target(path: Path, durable: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it over ``path`` on success.

    The temporary file sits in the same directory so that ``os.replace`` is an atomic
    rename on one file system. On any exception it is removed and ``path`` is untouched.
    With ``durable``, the data is fsync'ed before the rename (and the directory after it),
    so that even a power cut leaves either the old or the new file, not an empty one.
    """
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        yield tmp
        if durable:
            _fsync(tmp, os.O_RDONLY)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if durable and hasattr(os, "O_DIRECTORY"):
        _fsync(path.parent, os.O_RDONLY | os.O_DIRECTORY)


def _fsync(path: Path, flags: int) -> None:
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# --------------------------------------------------------------------------------------
# Reading


def read_state(path: str | os.PathLike, ordered: bool = False) -> Scene:
    """Rebuild the :class:`Scene` stored in a state file.

    Every array comes back with the values and dtype it was written with (bitwise), and
    scalars as Python ``int`` / ``float``. The values are checked (:func:`check_values`):
    a state that cannot be a scene is refused here, before anything uses it.

    Parameters
    ----------
    path : str or path-like
    ordered : also require the candidate table sorted (:func:`check_values`): a state a
        run starts or resumes from

    Raises
    ------
    InputError
        If the file is missing or unreadable, is not a demfem state file of a supported
        version, or lacks a dataset or has one of the wrong dtype or shape.
    """
    with _open(path) as file:
        arrays = _read_checked(file, Path(path), ordered)
    dim = int(arrays["dim"])
    scalar = {key: value.item() for key, value in arrays.items() if np.ndim(value) == 0}

    materials = MaterialTable(
        materials=tuple(
            Material(
                name=str(arrays["materials/name"][k]),
                **{name: float(arrays[f"materials/{name}"][k]) for name in MATERIAL_FIELDS},
            )
            for k in range(len(arrays["materials/name"]))
        ),
        friction=arrays["materials/friction"],
        restitution=arrays["materials/restitution"],
    )
    bodies = Bodies(**{name: arrays[f"bodies/{name}"] for name, *_ in SCHEMA["bodies"]})
    walls = Walls(
        names=tuple(str(name) for name in arrays["walls/names"]),
        normal=arrays["walls/normal"],
        offset=arrays["walls/offset"],
        material=arrays["walls/material"],
        temperature=arrays["walls/temperature"],
    )
    punch = None
    if "punch/shape" in arrays:
        punch = Punch(
            shape=scalar["punch/shape"],
            centre=arrays["punch/centre"],
            half=arrays["punch/half"],
            velocity=arrays["punch/velocity"],
            material=scalar["punch/material"],
            temperature=scalar["punch/temperature"],
            mass=scalar["punch/mass"],
            drive=PunchDrive(
                mode=scalar["punch/drive_mode"],
                speed=scalar["punch/drive_speed"],
                depth=scalar["punch/drive_depth"],
                force=scalar["punch/drive_force"],
            ),
            surface_reference=scalar["punch/surface_reference"],
        )
    candidates = CandidateTable(
        dim, **{name: arrays[f"candidates/{name}"] for name, *_ in SCHEMA["candidates"]}
    )
    return Scene(
        dim=dim,
        box=arrays["scene/box"],
        gravity=arrays["scene/gravity"],
        bodies=bodies,
        materials=materials,
        walls=walls,
        punch=punch,
        air_temperature=scalar["scene/air_temperature"],
        candidates=candidates,
        time=scalar["scene/time"],
        step=scalar["scene/step"],
    )


def read_state_arrays(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Every dataset of a state file as a flat dict, without building a Scene.

    For readers that need a few arrays (the FEM reference takes positions, radii and
    temperatures) or want to compare two files dataset by dataset.

    Returns
    -------
    dict
        ``"group/name"`` -> ndarray (0-d for scalars; strings decoded to ``str`` objects),
        for every dataset of the file including those under ``extra/``. The layout's
        datasets are checked as :func:`read_state` checks them.

    Raises
    ------
    InputError
        As :func:`read_state`.
    """
    with _open(path) as file:
        _read_checked(file, Path(path))
        arrays: dict[str, np.ndarray] = {}

        def visit(name: str, node: object) -> None:
            if isinstance(node, h5py.Dataset):
                arrays[name] = _load(node)

        file.visititems(visit)
    return arrays


def read_extra(path: str | os.PathLike) -> dict[str, object]:
    """The ``extra`` mapping given to :func:`write_state` (empty if there was none).

    Arrays come back as ndarrays of their written dtype, 0-d values as Python scalars
    (``int``, ``float``, ``bool``, ``complex``), strings as ``str``, subgroups as dicts.

    Raises
    ------
    InputError
        As :func:`read_state`.
    """
    with _open(path) as file:
        _read_checked(file, Path(path))
        if "extra" not in file:
            return {}
        return _read_group(file["extra"])


def _read_group(group: h5py.Group) -> dict[str, object]:
    out: dict[str, object] = {}
    for key, node in group.items():
        if isinstance(node, h5py.Group):
            out[key] = _read_group(node)
        else:
            value = _load(node)
            out[key] = value.item() if value.ndim == 0 else value
    return out


@contextmanager
def _open(path: str | os.PathLike) -> Iterator[h5py.File]:
    """Open a state file for reading, turning h5py's errors into InputError."""
    path = Path(path)
    if path.is_dir():
        raise InputError(str(path), "/", "is a directory, not a state file")
    if not path.is_file():
        raise InputError(str(path), "/", "no such file")
    try:
        file = h5py.File(path, "r")
    except OSError as exc:
        raise InputError(str(path), "/", f"not a readable HDF5 file ({exc})") from exc
    with file:
        try:
            yield file
        except (OSError, KeyError, RuntimeError) as exc:
            # h5py reports damaged metadata or data (a truncated file, a bad checksum)
            # as one of these while reading, after the file opened fine.
            raise InputError(str(path), "/", f"damaged HDF5 file ({exc})") from exc


def _read_checked(file: h5py.File, path: Path, ordered: bool = False) -> dict[str, np.ndarray]:
    """Check format, version, dtypes and shapes; return the layout's datasets (+ ``dim``)."""
    fmt = file.attrs.get("format")
    if isinstance(fmt, bytes):
        fmt = fmt.decode("utf-8", "replace")
    if fmt != FORMAT:
        raise InputError(str(path), fmt, f"attribute 'format' is not {FORMAT!r}")
    version = file.attrs.get("version")
    if isinstance(version, np.integer):
        version = int(version)
    if not isinstance(version, int) or not 1 <= version <= VERSION:
        raise InputError(
            str(path), version, f"unsupported 'version' (this reader knows 1 to {VERSION})"
        )
    dim = file.attrs.get("dim")
    if not isinstance(dim, int | np.integer) or dim not in (2, 3):
        raise InputError(str(path), dim, "attribute 'dim' must be 2 or 3")
    sizes = {"dim": int(dim), "rot": rot_dim(int(dim))}
    for symbol, key in SIZE_OF.items():
        node = file.get(key)
        if not isinstance(node, h5py.Dataset) or node.ndim != 1:
            raise InputError(str(path), f"/{key}", "missing, or not a one-dimensional dataset")
        sizes[symbol] = node.shape[0]

    arrays: dict[str, np.ndarray] = {"dim": np.int64(dim)}
    for group_name, schema in SCHEMA.items():
        if group_name in OPTIONAL_GROUPS and group_name not in file:
            continue
        for name, dtype, shape, _ in schema:
            key = f"{group_name}/{name}"
            node = file.get(key)
            if not isinstance(node, h5py.Dataset):
                raise InputError(str(path), f"/{key}", "missing dataset")
            expected = tuple(sizes[symbol] for symbol in shape)
            if node.shape != expected:
                raise InputError(
                    str(path), f"/{key}", f"has shape {node.shape}, expected {expected} {shape}"
                )
            is_str = h5py.check_string_dtype(node.dtype) is not None
            if (dtype is STRING) != is_str or (not is_str and node.dtype != np.dtype(dtype)):
                expected_dtype = "string" if dtype is STRING else np.dtype(dtype)
                raise InputError(
                    str(path), f"/{key}", f"has dtype {node.dtype}, expected {expected_dtype}"
                )
            try:
                arrays[key] = _load(node)
            except (OSError, UnicodeDecodeError) as exc:  # corrupt chunk, bad bytes
                raise InputError(str(path), f"/{key}", f"cannot be read ({exc})") from exc
    check_values(arrays, path, ordered)
    return arrays


def _load(node: h5py.Dataset) -> np.ndarray:
    if h5py.check_string_dtype(node.dtype) is not None:
        return np.asarray(node.asstr()[()], dtype=object)
    return np.asarray(node[()])
