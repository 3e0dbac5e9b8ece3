"""The state file: one HDF5 file holding everything needed to rebuild a :class:`Scene` bitwise.

The layout is documented in ``docs/state-format.md`` and declared once here, in
:data:`SCHEMA`: the writer, the reader and the validation all follow that table, so the
three cannot drift apart. The file is what later stages read (the FEM reference builds its
geometry from it, the comparison takes the DEM temperatures from it, a restart resumes from
it), hence the strict reading: a file that is not a demfem state of a known version, or
whose datasets have the wrong dtype or shape, raises :class:`dem.errors.InputError` naming
the file and the offending entry, never a bare h5py traceback.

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
from dataclasses import fields
from pathlib import Path

import h5py
import numpy as np

from dem.bodies import Bodies, Material, MaterialTable, rot_dim
from dem.contacts import (
    SPHERE_PUNCH,
    SPHERE_SPHERE,
    SPHERE_WALL,
    STATUS_NO_CONTACT,
    STATUS_SLIP,
    STATUS_STICK,
    CandidateTable,
)
from dem.errors import InputError
from dem.obstacles import (
    DRIVE_FORCE,
    DRIVE_VELOCITY,
    PUNCH_BOX,
    PUNCH_CYLINDER,
    Punch,
    PunchDrive,
    Walls,
)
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

#: Value of the root attribute ``format``.
FORMAT = "demfem-state"
#: Value of the root attribute ``version``; bumped on any incompatible layout change.
VERSION = 1

_STR = "str"  # marker dtype of variable-length UTF-8 string datasets
_MATERIAL_FIELDS = tuple(f.name for f in fields(Material) if f.name != "name")
_MATERIAL_UNITS = {
    "density": "kg/m^3",
    "young_modulus": "Pa",
    "poisson_ratio": "1",
    "conductivity": "W/(m*K)",
    "heat_capacity": "J/(kg*K)",
    "emissivity": "1",
}

#: The layout: group -> ((dataset, dtype, shape, units), ...). Shape symbols: ``dim``
#: (2 or 3), ``rot`` (rotational dofs, 1 or 3), ``N`` particles, ``M`` materials,
#: ``W`` walls, ``C`` candidates. Units follow UDUNITS spelling; ``"1"`` is a dimensionless
#: quantity and ``""`` marks a non-quantity (an id, a code, a counter, a flag, a name).
SCHEMA: dict[str, tuple[tuple[str, object, tuple[str, ...], str], ...]] = {
    "scene": (
        ("box", np.float64, ("dim",), "m"),
        ("gravity", np.float64, ("dim",), "m/s^2"),
        ("time", np.float64, (), "s"),
        ("step", np.int64, (), ""),
        ("air_temperature", np.float64, (), "K"),
    ),
    "bodies": (
        ("position", np.float64, ("N", "dim"), "m"),
        ("velocity", np.float64, ("N", "dim"), "m/s"),
        ("spin", np.float64, ("N", "rot"), "rad/s"),
        ("radius", np.float64, ("N",), "m"),
        ("material", np.int64, ("N",), ""),
        ("mass", np.float64, ("N",), "kg"),
        ("inertia", np.float64, ("N",), "kg*m^2"),
        ("temperature", np.float64, ("N",), "K"),
        ("heat_capacity", np.float64, ("N",), "J/K"),
        ("fixed", np.bool_, ("N",), ""),
    ),
    "materials": (
        ("name", _STR, ("M",), ""),
        *((name, np.float64, ("M",), _MATERIAL_UNITS[name]) for name in _MATERIAL_FIELDS),
        ("friction", np.float64, ("M", "M"), "1"),
        ("restitution", np.float64, ("M", "M"), "1"),
    ),
    "walls": (
        ("names", _STR, ("W",), ""),
        ("normal", np.float64, ("W", "dim"), "1"),
        ("offset", np.float64, ("W",), "m"),
        ("material", np.int64, ("W",), ""),
        ("temperature", np.float64, ("W",), "K"),
    ),
    # Optional: present only when the scene has a punch.
    "punch": (
        ("shape", np.int64, (), ""),
        ("centre", np.float64, ("dim",), "m"),
        ("half", np.float64, ("dim",), "m"),
        ("velocity", np.float64, ("dim",), "m/s"),
        ("material", np.int64, (), ""),
        ("temperature", np.float64, (), "K"),
        ("mass", np.float64, (), "kg"),
        ("surface_reference", np.float64, (), "m"),
        ("drive_mode", np.int64, (), ""),
        ("drive_speed", np.float64, (), "m/s"),
        ("drive_depth", np.float64, (), "m"),
        ("drive_force", np.float64, (), "N"),
    ),
    "candidates": (
        ("kind", np.int64, ("C",), ""),
        ("candidate", np.int64, ("C",), ""),
        ("antagonist", np.int64, ("C",), ""),
        ("gap", np.float64, ("C",), "m"),
        ("normal", np.float64, ("C", "dim"), "1"),
        ("point", np.float64, ("C", "dim"), "m"),
        ("impulse", np.float64, ("C", "dim"), "N*s"),
        ("status", np.int8, ("C",), ""),
    ),
}
_OPTIONAL_GROUPS = ("punch",)
# The dataset whose length defines each size symbol.
_SIZE_OF = {"N": "bodies/radius", "M": "materials/name", "W": "walls/names", "C": "candidates/kind"}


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
    sizes |= {symbol: len(arrays[key]) for symbol, key in _SIZE_OF.items()}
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
    for name in _MATERIAL_FIELDS:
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
    if dtype is _STR:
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
    if dtype is _STR:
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
                **{name: float(arrays[f"materials/{name}"][k]) for name in _MATERIAL_FIELDS},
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
    for symbol, key in _SIZE_OF.items():
        node = file.get(key)
        if not isinstance(node, h5py.Dataset) or node.ndim != 1:
            raise InputError(str(path), f"/{key}", "missing, or not a one-dimensional dataset")
        sizes[symbol] = node.shape[0]

    arrays: dict[str, np.ndarray] = {"dim": np.int64(dim)}
    for group_name, schema in SCHEMA.items():
        if group_name in _OPTIONAL_GROUPS and group_name not in file:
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
            if (dtype is _STR) != is_str or (not is_str and node.dtype != np.dtype(dtype)):
                expected_dtype = "string" if dtype is _STR else np.dtype(dtype)
                raise InputError(
                    str(path), f"/{key}", f"has dtype {node.dtype}, expected {expected_dtype}"
                )
            try:
                arrays[key] = _load(node)
            except (OSError, UnicodeDecodeError) as exc:  # corrupt chunk, bad bytes
                raise InputError(str(path), f"/{key}", f"cannot be read ({exc})") from exc
    check_values(arrays, path, ordered)
    return arrays


# --------------------------------------------------------------------------------------
# Values


def _finite(low: float | None = None, strict: bool = False, allow_inf: bool = False):
    """A value test: no NaN, finite unless ``allow_inf`` (+inf only), above ``low``."""

    def test(value: np.ndarray, sizes: dict) -> tuple[np.ndarray, str]:
        bad = np.isnan(value) | (np.isinf(value) if not allow_inf else np.isneginf(value))
        what = "finite" if not allow_inf else "a number (not NaN)"
        if low is not None:
            bad |= value <= low if strict else value < low
            what += f" and {'>' if strict else '>='} {low:g}"
        return bad, f"must be {what}"

    return test


def _index(size: str, low: int = 0):
    """A value test: an integer in [low, sizes[size])."""

    def test(value: np.ndarray, sizes: dict) -> tuple[np.ndarray, str]:
        bad = (value < low) | (value >= sizes[size])
        return bad, f"must be an index in [{low}, {sizes[size]}) ({size} = {sizes[size]})"

    return test


def _codes(*codes: int):
    def test(value: np.ndarray, sizes: dict) -> tuple[np.ndarray, str]:
        return ~np.isin(value, codes), f"must be one of {', '.join(map(str, codes))}"

    return test


#: What each dataset's values must be (beyond its dtype and shape): ``group/name`` -> a
#: test of the array (or of the array and the sizes) returning (bad mask, what was
#: expected). A packed state or a checkpoint is read before anything is written, so a NaN
#: clock, a negative step or a candidate naming a body that does not exist is refused
#: there, naming the file and the dataset, never mid-run (issue 14, finding 1).
VALUE_CHECKS: dict[str, object] = {
    "scene/box": _finite(0.0, strict=True),
    "scene/gravity": _finite(),
    "scene/time": _finite(0.0),
    "scene/step": lambda v, sizes: (v < 0, "must be >= 0"),
    "scene/air_temperature": _finite(0.0, strict=True),
    "bodies/position": _finite(),
    "bodies/velocity": _finite(),
    "bodies/spin": _finite(),
    "bodies/radius": _finite(0.0, strict=True),
    "bodies/material": _index("M"),
    # Infinite mass, inertia or capacity: a body held fixed (in place or in temperature).
    "bodies/mass": _finite(0.0, strict=True, allow_inf=True),
    "bodies/inertia": _finite(0.0, strict=True, allow_inf=True),
    "bodies/temperature": _finite(0.0, strict=True),
    "bodies/heat_capacity": _finite(0.0, strict=True, allow_inf=True),
    **{f"materials/{name}": _finite() for name in _MATERIAL_FIELDS},
    "materials/density": _finite(0.0, strict=True),
    "materials/young_modulus": _finite(0.0, strict=True),
    "materials/conductivity": _finite(0.0),
    "materials/heat_capacity": _finite(0.0, strict=True),
    "materials/friction": _finite(0.0),
    "materials/restitution": lambda v, sizes: (~((v >= 0) & (v <= 1)), "must be in [0, 1]"),
    "walls/normal": _finite(),
    "walls/offset": _finite(),
    "walls/material": _index("M"),
    "walls/temperature": _finite(0.0, strict=True),
    "punch/shape": _codes(PUNCH_BOX, PUNCH_CYLINDER),
    "punch/centre": _finite(),
    "punch/half": _finite(0.0, strict=True),
    "punch/velocity": _finite(),
    "punch/material": _index("M"),
    "punch/temperature": _finite(0.0, strict=True),
    "punch/mass": _finite(0.0, strict=True, allow_inf=True),
    "punch/drive_mode": _codes(DRIVE_VELOCITY, DRIVE_FORCE),
    "punch/drive_speed": _finite(),
    "punch/drive_depth": _finite(),
    "punch/drive_force": _finite(),
    "candidates/kind": _codes(SPHERE_SPHERE, SPHERE_WALL, SPHERE_PUNCH),
    "candidates/candidate": _index("N"),
    "candidates/gap": _finite(),
    "candidates/normal": _finite(),
    "candidates/point": _finite(),
    "candidates/impulse": _finite(),
    "candidates/status": _codes(STATUS_NO_CONTACT, STATUS_STICK, STATUS_SLIP),
}


def check_values(
    arrays: Mapping[str, np.ndarray], path: str | os.PathLike, ordered: bool = False
) -> None:
    """Refuse a state whose values cannot describe a scene (:data:`VALUE_CHECKS`, and the
    antagonist of each candidate a body of its kind).

    Parameters
    ----------
    arrays : the layout's datasets by ``group/name`` (:func:`read_state_arrays`' keys)
    path : the file, for the message
    ordered : also require the candidate table sorted by (kind, candidate, antagonist)
        without repeats, as the detector does (every table the workbench writes is; a run
        restarting from the table needs it)

    Raises
    ------
    InputError
        naming the file, the dataset and entry, the value and what was expected.
    """
    path = str(path)
    sizes = {
        "N": len(arrays["bodies/radius"]),
        "M": len(arrays["materials/name"]),
        "W": len(arrays["walls/names"]),
    }
    for key, test in VALUE_CHECKS.items():
        if key not in arrays:
            continue  # an optional group (the punch) that is absent
        value = np.asarray(arrays[key])
        bad, expected = test(value, sizes)
        bad = np.asarray(bad)
        if bad.any():
            where = np.argwhere(bad.reshape(value.shape) if value.ndim else bad[None])[0]
            entry = value[tuple(where)] if value.ndim else value[()]
            index = "" if value.ndim == 0 else "[" + ", ".join(map(str, where)) + "]"
            raise InputError(f"{path}:/{key}{index}", entry.item(), expected)
    kind, candidate, antagonist = (
        np.asarray(arrays[f"candidates/{name}"]) for name in ("kind", "candidate", "antagonist")
    )
    sphere = kind == SPHERE_SPHERE
    limit = np.where(sphere, sizes["N"], np.where(kind == SPHERE_WALL, sizes["W"], 1))
    low = np.where(sphere, candidate + 1, 0)  # a sphere pair is listed once, i < j
    bad = np.flatnonzero((antagonist < low) | (antagonist >= limit))
    if bad.size:
        k = int(bad[0])
        raise InputError(
            f"{path}:/candidates/antagonist[{k}]", int(antagonist[k]),
            f"must name a body of its kind {int(kind[k])} (a particle j > candidate "
            f"{int(candidate[k])} below {sizes['N']}, a wall below {sizes['W']}, or 0 for the punch)",
        )  # fmt: skip
    if ordered and kind.size > 1:
        keys = (kind * (sizes["N"] + 1) + candidate) * (
            max(sizes["N"], sizes["W"]) + 1
        ) + antagonist
        bad = np.flatnonzero(np.diff(keys) <= 0)
        if bad.size:
            k = int(bad[0]) + 1
            raise InputError(
                f"{path}:/candidates[{k}]",
                [int(kind[k]), int(candidate[k]), int(antagonist[k])],
                "(kind, candidate, antagonist) must be strictly increasing down the table",
            )


def _load(node: h5py.Dataset) -> np.ndarray:
    if h5py.check_string_dtype(node.dtype) is not None:
        return np.asarray(node.asstr()[()], dtype=object)
    return np.asarray(node[()])
