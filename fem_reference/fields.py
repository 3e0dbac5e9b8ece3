"""Coefficient fields of the heat equation, checked and evaluated at quadrature points.

The heat model (:mod:`fem_reference.heat`) takes its coefficients as *fields*; this module
turns each into the array a form needs and rejects physically meaningless values with an
:class:`~cases.errors.InputError` naming the field.

Scalar fields (capacity C, convection h_a, air temperature T_a, source s) may be given as

- a number (uniform);
- an array of shape (n_elements,): constant per element;
- a callable ``f(x)`` of the quadrature points ``x``, shape (dim, n_elements, n_points) [m],
  returning an array broadcastable to (n_elements, n_points); ``f(x, t)``, the convention
  of every function of the package (:mod:`fem_reference.boundary`), is accepted too and
  called with t = 0 (coefficients are constant in time: the matrices are assembled once).

The conductivity K may be given as

- a number k (isotropic, K = k·I);
- an array (dim, dim): one tensor everywhere;
- an array (n_elements,) (isotropic per element) or (n_elements, dim, dim) (tensor per
  element);
- a callable ``f(x)`` returning (dim, dim, n_elements, n_points), or a scalar field.

Evaluated fields have shape (n_elements, n_points) or (n_elements, 1) (per element,
broadcast over the points), and (dim, dim, n_elements, n_points or 1) for K: per-element
data is never copied to every quadrature point, which matters for 10⁶-element meshes.
"""

from __future__ import annotations

from collections.abc import Callable
from numbers import Real

import numpy as np

from cases.errors import InputError
from fem_reference.boundary import call_field

__all__ = ["ScalarField", "TensorField", "conductivity_at_points", "scalar_at_points"]

ScalarField = float | np.ndarray | Callable[[np.ndarray], np.ndarray]
TensorField = float | np.ndarray | Callable[[np.ndarray], np.ndarray]

# Symmetry and semi-definiteness are judged relative to the largest entry: a tensor built
# in floating point (e.g. a sum of l⊗l over contacts) is symmetric to a few ulps only.
_RELATIVE_TOLERANCE = 1e-12


def scalar_at_points(
    field: ScalarField,
    basis,
    name: str,
    *,
    minimum: float | None = None,
    strict: bool = False,
) -> np.ndarray:
    """A scalar field at the quadrature points of ``basis``.

    Parameters
    ----------
    field : number, ndarray (n_elements,) or callable
        See the module docstring.
    basis : skfem CellBasis or FacetBasis
        Its ``nelems`` elements (or facets) and quadrature points.
    name : str
        Field name used in error messages, e.g. ``"capacity"``.
    minimum : float, optional
        Smallest allowed value; values below it (or equal to it when ``strict``) raise.
    strict : bool
        Whether ``minimum`` itself is excluded.

    Returns
    -------
    ndarray, shape (n_elements, n_points) or (n_elements, 1)
    """
    n_elements, n_points = basis.nelems, basis.X.shape[-1]
    if callable(field):
        value = np.asarray(call_field(field, basis.global_coordinates().get(0)), dtype=np.float64)
        try:
            value = np.broadcast_to(value, (n_elements, n_points))
        except ValueError:
            raise InputError(
                name,
                f"array of shape {value.shape}",
                f"a callable field must return an array broadcastable to ({n_elements}, {n_points})",
            ) from None
    elif isinstance(field, Real):
        value = np.full((n_elements, 1), float(field))
    else:
        value = np.asarray(field, dtype=np.float64)
        if value.shape != (n_elements,):
            raise InputError(
                name,
                f"array of shape {value.shape}",
                f"expected a number, one value per element ({n_elements},) or a callable of x",
            )
        value = value[:, None]
    _check_scalar(value, name, minimum, strict)
    return value


def conductivity_at_points(field: TensorField, basis, name: str = "conductivity") -> np.ndarray:
    """The conductivity tensor K at the quadrature points of ``basis``.

    K must be symmetric positive semi-definite at every point (a zero eigenvalue is a
    direction that does not conduct; the steady problem is then not unique there).

    Returns
    -------
    ndarray, shape (dim, dim, n_elements, n_points) or (dim, dim, n_elements, 1)
        [W/(m·K)] in 3D and axisymmetric models, [W/K] (a sheet conductance) in 2D.
    """
    dim = basis.mesh.dim()
    n_elements, n_points = basis.nelems, basis.X.shape[-1]
    if callable(field):
        value = np.asarray(call_field(field, basis.global_coordinates().get(0)), dtype=np.float64)
        if value.ndim == 2 or value.ndim == 0:  # an isotropic scalar field
            value = _isotropic(np.broadcast_to(value, (n_elements, n_points)), dim)
        elif value.shape[:2] != (dim, dim):
            raise InputError(
                name,
                f"array of shape {value.shape}",
                f"a callable conductivity must return ({dim}, {dim}, n_elements, n_points)",
            )
        else:
            value = np.broadcast_to(value, (dim, dim, n_elements, n_points))
    elif isinstance(field, Real):
        value = float(field) * np.eye(dim)[:, :, None, None]
    else:
        value = np.asarray(field, dtype=np.float64)
        if value.shape == (dim, dim):
            value = value[:, :, None, None]
        elif value.shape == (n_elements,):
            value = _isotropic(value[:, None], dim)
        elif value.shape == (n_elements, dim, dim):
            value = np.moveaxis(value, 0, -1)[:, :, :, None]
        else:
            raise InputError(
                name,
                f"array of shape {value.shape}",
                f"expected a number, ({dim}, {dim}), ({n_elements},) or ({n_elements}, {dim}, {dim})",
            )
    _check_tensor(value, name)
    return value


def _isotropic(scalar: np.ndarray, dim: int) -> np.ndarray:
    return np.eye(dim)[:, :, None, None] * scalar[None, None]


def _check_scalar(value: np.ndarray, name: str, minimum: float | None, strict: bool) -> None:
    if not np.all(np.isfinite(value)):
        raise InputError(name, _worst(value, ~np.isfinite(value)), "must be finite everywhere")
    if minimum is None:
        return
    bad = value <= minimum if strict else value < minimum
    if np.any(bad):
        relation = ">" if strict else "≥"
        raise InputError(name, _worst(value, bad), f"must be {relation} {minimum} everywhere")


def _check_tensor(value: np.ndarray, name: str) -> None:
    if not np.all(np.isfinite(value)):
        raise InputError(name, "non-finite entries", "must be finite everywhere")
    scale = float(np.max(np.abs(value))) if value.size else 0.0
    tolerance = _RELATIVE_TOLERANCE * max(scale, np.finfo(float).tiny)
    asymmetry = np.abs(value - np.swapaxes(value, 0, 1))
    if np.any(asymmetry > tolerance):
        raise InputError(
            name,
            f"|K - K^T| up to {float(asymmetry.max()):.3g}",
            "the conductivity tensor must be symmetric",
        )
    # Semi-definite iff every principal minor is ≥ 0 (Sylvester's criterion for the
    # semi-definite case needs all of them, not just the leading ones); vectorised over
    # the points, unlike an eigen-decomposition per point.
    dim = value.shape[0]
    minors = [(value[k, k], 1) for k in range(dim)]
    for i in range(dim):
        for j in range(i + 1, dim):
            minors.append((value[i, i] * value[j, j] - value[i, j] * value[j, i], 2))
    if dim == 3:
        minors.append((np.linalg.det(np.moveaxis(value, (0, 1), (-2, -1))), 3))
    for minor, size in minors:
        # A minor of size k scales as K^k; its round-off as k·ulp·|K|^k.
        if np.any(minor < -size * tolerance * scale ** (size - 1)):
            raise InputError(
                name,
                f"a principal minor of {float(minor.min()):.3g}",
                "the conductivity tensor must be positive semi-definite (no negative conductivity)",
            )


def _worst(value: np.ndarray, mask: np.ndarray) -> float:
    return float(value[np.broadcast_to(mask, value.shape)].flat[0])
