"""The state file's layout and the values it may hold, declared once.

:data:`SCHEMA` is the layout of ``docs/state-format.md`` (group, dataset, dtype, shape,
units); :data:`VALUE_CHECKS` and :func:`check_values` say what each dataset's values must
be beyond their dtype and shape. The writer and the reader (:mod:`dem.io.state`) and the
validation all follow these tables, so the three cannot drift apart.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import fields

import numpy as np

from dem.bodies import Material
from dem.contacts import (
    SPHERE_PUNCH,
    SPHERE_SPHERE,
    SPHERE_WALL,
    STATUS_NO_CONTACT,
    STATUS_SLIP,
    STATUS_STICK,
)
from dem.errors import InputError
from dem.obstacles import DRIVE_FORCE, DRIVE_VELOCITY, PUNCH_BOX, PUNCH_CYLINDER

__all__ = [
    "FORMAT",
    "MATERIAL_FIELDS",
    "OPTIONAL_GROUPS",
    "SCHEMA",
    "SIZE_OF",
    "STRING",
    "VALUE_CHECKS",
    "VERSION",
    "check_values",
]

#: Value of the root attribute ``format``.
FORMAT = "demfem-state"
#: Value of the root attribute ``version``; bumped on any incompatible layout change.
VERSION = 1

#: Marker dtype of the variable-length UTF-8 string datasets.
STRING = "str"
#: The numeric fields of a material, one dataset each under ``materials/``.
MATERIAL_FIELDS = tuple(f.name for f in fields(Material) if f.name != "name")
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
        ("name", STRING, ("M",), ""),
        *((name, np.float64, ("M",), _MATERIAL_UNITS[name]) for name in MATERIAL_FIELDS),
        ("friction", np.float64, ("M", "M"), "1"),
        ("restitution", np.float64, ("M", "M"), "1"),
    ),
    "walls": (
        ("names", STRING, ("W",), ""),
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
#: The groups a state may omit (a scene without a punch).
OPTIONAL_GROUPS = ("punch",)
#: The dataset whose length defines each size symbol.
SIZE_OF = {"N": "bodies/radius", "M": "materials/name", "W": "walls/names", "C": "candidates/kind"}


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
    **{f"materials/{name}": _finite() for name in MATERIAL_FIELDS},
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
    "punch/surface_reference": _finite(),  # the settled bed's top: the drive's depth from it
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
