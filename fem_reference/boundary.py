"""Boundary conditions of the heat model, one per named boundary part of the mesh.

Sign convention (DESIGN.md, Heat): heat a boundary gives is positive *into* the domain.
Units: a boundary conductance H is per unit area [W/(m²·K)] in 3D and axisymmetric models
and per unit length [W/(m·K)] in 2D (where K is a sheet conductance [W/K]); a flux q is
[W/m²] in 3D and axisymmetric models, [W/m] in 2D. Temperatures in K, times in s.

**One convention for every function.** A quantity that may vary in space and time — an
imposed temperature, a Robin reservoir temperature, an imposed flux — is a number or a
function ``f(x, t)`` of the points ``x``, an array of shape (d, ...) [m] (facet quadrature
points (d, n_facets, n_points), or nodes (d, n)), and the time ``t`` [s], returning values
broadcastable to ``x.shape[1:]`` (a scalar for a value uniform in space). A one-argument
function is refused there: ``lambda t: ...`` and ``lambda x: ...`` would read alike.
A quantity that cannot vary in time — a Robin conductance, assembled into the matrix once —
is a number, one value per facet of the part, or ``f(x)``; ``f(x, t)`` is accepted too
and called with t = 0.

A part that is given no condition is adiabatic (the natural condition of the weak form),
as is a part given :class:`Adiabatic` explicitly; naming it says so in the code.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from numbers import Real

import numpy as np

from cases.errors import InputError

__all__ = [
    "Adiabatic",
    "BoundaryCondition",
    "ImposedFlux",
    "ImposedTemperature",
    "ImposedTemperatureField",
    "Robin",
    "SpaceTimeFunction",
    "call_field",
    "check_conditions",
    "evaluate",
    "takes_time",
]

#: f(x, t): points x (d, ...) [m], time t [s] -> values broadcastable to x.shape[1:].
SpaceTimeFunction = Callable[[np.ndarray, float], np.ndarray | float]


@dataclass(frozen=True)
class ImposedTemperature:
    """T = ``value`` on the part [K]: a number or f(x, t) (module docstring)."""

    value: float | SpaceTimeFunction


class ImposedTemperatureField(ImposedTemperature):
    """T = ``function(x, t)`` on the part [K] — :class:`ImposedTemperature` with a function
    (kept for the manufactured solutions that name it)."""

    def __init__(self, function: SpaceTimeFunction) -> None:
        object.__setattr__(self, "value", function)

    @property
    def function(self) -> SpaceTimeFunction:
        return self.value


@dataclass(frozen=True)
class Robin:
    """−K∇T·n = H (T − T_r): a boundary conductance ``conductance`` H (a number, one value
    per facet, or f(x); constant in time) to a reservoir at ``temperature`` T_r [K] (a
    number or f(x, t))."""

    conductance: float | np.ndarray | Callable[[np.ndarray], np.ndarray]
    temperature: float | SpaceTimeFunction


@dataclass(frozen=True)
class ImposedFlux:
    """K∇T·n = q: a heat flux ``flux`` q into the domain, a number or f(x, t)."""

    flux: float | SpaceTimeFunction


@dataclass(frozen=True)
class Adiabatic:
    """No heat crosses the part (K∇T·n = 0), e.g. the bed's free surface."""


BoundaryCondition = ImposedTemperature | Robin | ImposedFlux | Adiabatic


def takes_time(function: Callable) -> bool:
    """Whether ``function`` can be called as f(x, t) (two positional arguments).

    A callable whose signature cannot be read (some C functions) is taken as f(x, t).
    """
    try:
        parameters = inspect.signature(function).parameters.values()
    except (TypeError, ValueError):
        return True
    count = 0
    for parameter in parameters:
        if parameter.kind is inspect.Parameter.VAR_POSITIONAL:
            return True
        if parameter.kind in (
            inspect.Parameter.POSITIONAL_ONLY,
            inspect.Parameter.POSITIONAL_OR_KEYWORD,
        ):
            count += 1
    return count >= 2


def call_field(function: Callable, x: np.ndarray, time: float = 0.0) -> np.ndarray:
    """A time-invariant field's function at ``x``: f(x, t) at ``time``, or f(x)."""
    return function(x, time) if takes_time(function) else function(x)


def evaluate(value, x: np.ndarray, time: float, field: str) -> np.ndarray:
    """A number or f(x, t) at the points ``x`` (d, ...) and ``time`` [s], broadcast to
    ``x.shape[1:]``; must be finite.

    Raises
    ------
    InputError
        ``field`` when the values are not finite, or not broadcastable to the points.
    """
    shape = x.shape[1:]
    if callable(value):
        result = np.asarray(value(x, float(time)), dtype=np.float64)
        try:
            result = np.broadcast_to(result, shape)
        except ValueError:
            raise InputError(
                field,
                f"array of shape {result.shape}",
                f"f(x, t) must return values broadcastable to the points' shape {shape}",
            ) from None
    else:
        result = np.full(shape, float(value))
    if not np.all(np.isfinite(result)):
        raise InputError(field, _first_bad(result), f"is not finite at t = {time} s")
    return result


def _first_bad(values: np.ndarray) -> float:
    return float(values[~np.isfinite(values)].flat[0])


def _check_function(value, field: str) -> None:
    """A time-varying quantity: a finite number, or a function of (x, t)."""
    if callable(value):
        if not takes_time(value):
            raise InputError(
                field,
                getattr(value, "__name__", type(value).__name__),
                "a function here must be f(x, t) — x the points (d, ...) [m], t the time [s] "
                "(write lambda x, t: ...)",
            )
        return
    if not isinstance(value, Real) or not math.isfinite(value):
        raise InputError(field, value, "must be a finite number or a function f(x, t)")


def check_conditions(conditions: Mapping[str, BoundaryCondition], boundaries: Mapping) -> None:
    """Reject conditions on parts the mesh does not have, and impossible values.

    Parameters
    ----------
    conditions : mapping part name -> condition
    boundaries : the mesh's named boundary parts (``mesh.boundaries``)

    Raises
    ------
    InputError
        ``boundary_conditions`` for an unknown part or a value that is not a condition;
        ``boundary_conditions.NAME.conductance`` for a negative or non-finite conductance;
        ``boundary_conditions.NAME.temperature`` / ``.flux`` for a non-finite constant or a
        function that is not f(x, t).
    """
    known = sorted(name for name in boundaries if not name.startswith("gmsh:"))
    for name, condition in conditions.items():
        if name not in known:
            raise InputError(
                "boundary_conditions",
                name,
                f"the mesh has no boundary part of that name (it has {', '.join(known) or 'none'})",
            )
        field = f"boundary_conditions.{name}"
        if not isinstance(condition, ImposedTemperature | Robin | ImposedFlux | Adiabatic):
            raise InputError(field, condition, "is not a boundary condition")
        if isinstance(condition, Robin):
            if isinstance(condition.conductance, Real) and not (
                math.isfinite(condition.conductance) and condition.conductance >= 0
            ):
                raise InputError(f"{field}.conductance", condition.conductance, "must be ≥ 0")
            _check_function(condition.temperature, f"{field}.temperature")
        elif isinstance(condition, ImposedTemperature):
            _check_function(condition.value, f"{field}.temperature")
        elif isinstance(condition, ImposedFlux):
            _check_function(condition.flux, f"{field}.flux")
