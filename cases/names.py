"""Names that become path components: a case's name (its run directory under ``runs/``)
and a study's name.

The rule lives here, at the bottom of the import graph, so that the loader refuses a bad
``case.name`` when the case is read (``demfem case`` included, before any command makes
a directory) without importing the DEM; :func:`dem.rundir.check_name` applies the same
rule when a run directory is made (tests/test_cases.py ties the two).
"""

from __future__ import annotations

import os
from pathlib import Path

from cases.errors import InputError

__all__ = ["check_name"]


def check_name(field: str, name: object) -> str:
    """A name that becomes a path component (a case or study name): refused, with one
    line, when it is empty, holds a path separator or a NUL, is ``.`` or ``..`` or starts
    with a dot, or is absolute.

    Parameters
    ----------
    field : the key the name was given under, e.g. ``"case.name"``
    name : the name

    Returns
    -------
    str
        ``name``, unchanged.

    Raises
    ------
    InputError
        naming ``field``, the value and what was expected.
    """
    if not isinstance(name, str) or not name:
        raise InputError(field, name, "expected a non-empty name")
    separators = {"/", "\\", "\0"} | ({os.sep, os.altsep} - {None})
    if any(s in name for s in separators) or name.startswith(".") or Path(name).is_absolute():
        raise InputError(
            field, name, "must be a plain name (no path separator, no leading dot, not '..')"
        )
    return name
