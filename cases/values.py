"""One value of a case file against its schema field: its type (a number, an integer, a
bool, a string, a list, a vector of ``case.dim`` components, a list of points) and its
magnitude (finite, within :data:`MAGNITUDE`). The loader (:mod:`cases.loader`) applies
these to every key before the field's own check and the cross-checks.
"""

from __future__ import annotations

import math

from cases.errors import InputError

__all__ = ["MAGNITUDE", "check_finite", "check_type", "is_number"]


def check_type(path: str, value: object, f, dim: int | None) -> object:
    """``value`` as the type its schema field declares (floats as ``float``).

    Parameters
    ----------
    path : the key's dotted path, for the message (``particles.radius_min``)
    value : the value the file (or an override) gave
    f : the schema field (:func:`dataclasses.fields` of a spec), its ``kind`` metadata
        (``vector``, ``points``, ``floats``) or its declared type deciding
    dim : the case's dimension, which a vector or a point must have (None: not checked)

    Raises
    ------
    InputError
        naming the key, the value and the type (or magnitude) expected.
    """
    kind = f.metadata.get("kind")
    declared = f.type if isinstance(f.type, str) else f.type.__name__
    if kind == "vector":
        if not isinstance(value, list) or not all(is_number(v) for v in value):
            raise InputError(path, value, "must be a list of numbers")
        if dim is not None and len(value) != dim:
            raise InputError(path, value, f"must have {dim} components (case.dim = {dim})")
        if not all(math.isfinite(v) for v in value):
            raise InputError(path, value, "every component must be finite (no NaN or inf)")
        for k, v in enumerate(value):
            check_finite(f"{path}[{k}]", v)
        return [float(v) for v in value]
    if kind == "points":
        if not isinstance(value, list) or not all(
            isinstance(p, list) and all(is_number(v) for v in p) for p in value
        ):
            raise InputError(path, value, "must be a list of points [x, y] (or [x, y, z])")
        if dim is not None and any(len(p) != dim for p in value):
            raise InputError(
                path, value, f"every point must have {dim} components (case.dim = {dim})"
            )
        if not all(math.isfinite(v) for p in value for v in p):
            raise InputError(path, value, "every component must be finite (no NaN or inf)")
        for k, p in enumerate(value):
            for v in p:
                check_finite(f"{path}[{k}]", v)
        return [[float(v) for v in p] for p in value]
    if kind == "floats":
        if not isinstance(value, list) or not all(is_number(v) for v in value):
            raise InputError(path, value, "must be a list of numbers")
        if not all(math.isfinite(v) for v in value):
            raise InputError(path, value, "every value must be finite (no NaN or inf)")
        for k, v in enumerate(value):
            check_finite(f"{path}[{k}]", v)
        return [float(v) for v in value]
    if declared == "float":
        if not is_number(value):
            raise InputError(path, value, "must be a number")
        check_finite(path, value)
        return float(value)
    if declared == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(path, value, "must be an integer")
        if abs(value) > MAGNITUDE:
            raise InputError(path, value, f"must be at most {MAGNITUDE:g} in magnitude")
        return value
    if declared == "bool":
        if not isinstance(value, bool):
            raise InputError(path, value, "must be true or false")
        return value
    if declared == "str":
        if not isinstance(value, str):
            raise InputError(path, value, "must be a string")
        return value
    if declared == "list":
        if not isinstance(value, list):
            raise InputError(path, value, "must be a list")
        return value
    raise TypeError(f"schema field {path} has an unsupported type {declared}")


def is_number(value: object) -> bool:
    """A TOML number (int or float), not a bool."""
    return isinstance(value, int | float) and not isinstance(value, bool)


#: Largest magnitude of a number in a case, and smallest of a non-zero one. The model
#: multiplies up to about six of them (σ·T⁴·area, m·v², ρ·c_p·R³, impulses squared in the
#: solver's residual); within 1e±50 such products stay inside float64's 1e±308, so an
#: absurd value (a density of 1e300, a conductivity of 1e200, a step of 1e-300 s) is
#: refused here, by name, rather than turning into NaN or inf mid-run (issue 14).
MAGNITUDE = 1e50


def check_finite(path: str, value: float) -> None:
    """Refuse (:class:`InputError` naming ``path``) a value that is not finite, or is
    non-zero and outside [1/MAGNITUDE, MAGNITUDE] in magnitude."""
    if not math.isfinite(value):
        raise InputError(path, value, "must be finite (no NaN or inf)")
    if value != 0 and not 1 / MAGNITUDE <= abs(value) <= MAGNITUDE:
        raise InputError(
            path, value,
            f"must be 0 or of magnitude between {1 / MAGNITUDE:g} and {MAGNITUDE:g} "
            "(beyond, the model's products overflow or vanish in double precision)",
        )  # fmt: skip
