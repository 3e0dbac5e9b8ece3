"""Anderson acceleration of the NSCD step's Gauss–Seidel sweeps (an option, off by default).

Gauss–Seidel moves information a few contacts a sweep, so on a deep bed the impulses
that carry the weight down the bed converge slowly, as a long-wavelength mode (issue
16). Anderson acceleration (type II; Walker and Ni 2011,
https://doi.org/10.1137/10078356X) treats ``period`` sweeps as a fixed-point map
G: r ↦ G(r) on the stacked local impulses and extrapolates from the last ``memory``
iterates, x_k and f_k = G(x_k) − x_k:

    γ = argmin ‖f_k − ΔF γ‖₂,     x_{k+1} = G(x_k) − ΔG γ,

ΔF and ΔG the differences of successive f and G(x). The extrapolated impulses are
projected back contact by contact onto the Coulomb cone (r_n ≥ 0, ‖r_t‖ ≤ μ r_n) and the
body velocities are moved by the change, so that the next sweep starts from a consistent
(velocity, impulse) pair. The stopping rule is unchanged: a plain Gauss–Seidel sweep whose
relative change of the impulses is ≤ the tolerance (the sweep after an extrapolation
measures its distance from a fixed point), within the same sweep budget.
"""

from __future__ import annotations

import numpy as np

from dem._kernels import gauss_seidel
from dem._kernels import nscd as kernels

__all__ = ["PERIOD", "anderson_sweeps", "project_cones"]

#: Gauss–Seidel sweeps between two extrapolations (one application of G).
PERIOD = 5
#: Tikhonov weight of the least-squares problem, relative to the largest diagonal entry of
#: ΔFᵀΔF: keeps γ bounded when successive residuals are nearly parallel.
REGULARISATION = 1e-10


def project_cones(impulse: np.ndarray, friction: np.ndarray) -> None:
    """Euclidean projection of each row (r_n, r_t…) of ``impulse`` (n, d) on its Coulomb
    cone ‖r_t‖ ≤ μ r_n, in place (inside: unchanged; in the polar cone: 0; else the cone's
    surface, as dem._kernels.coulomb.project_coulomb)."""
    rn = impulse[:, 0]
    norm_t = np.linalg.norm(impulse[:, 1:], axis=1)
    inside = (rn >= 0.0) & (norm_t <= friction * rn)
    polar = ~inside & (friction * norm_t <= -rn)
    surface = ~inside & ~polar
    on = (rn[surface] + friction[surface] * norm_t[surface]) / (1.0 + friction[surface] ** 2)
    scale = np.where(
        norm_t[surface] > 0.0, friction[surface] * on / np.maximum(norm_t[surface], 1e-300), 0.0
    )
    impulse[surface, 1:] *= scale[:, None]
    impulse[surface, 0] = on
    impulse[polar] = 0.0


def anderson_sweeps(
    common: tuple,
    arguments: tuple,
    radius: np.ndarray,
    inv_mass: np.ndarray,
    inv_inertia: np.ndarray,
    punch_inv_mass: float,
    friction: np.ndarray,
    order: np.ndarray | None,
    symmetric: bool,
    relaxation: float | None,
    tolerance: float,
    budget: int,
    memory: int,
) -> tuple[int, float]:
    """Gauss–Seidel sweeps (:func:`dem._kernels.gauss_seidel.sweep_until_change` in
    ``order``, ``symmetric``, ``relaxation``) with an Anderson extrapolation every
    :data:`PERIOD` sweeps, from the last ``memory`` iterates.

    ``common`` is the kernel's argument tuple up to ``status`` (its velocity, spin,
    punch velocity, impulse and status arrays are updated in place); ``arguments`` is
    (kind, candidate, antagonist, frame) for applying impulse changes to the bodies;
    ``friction`` (n,) the contacts' μ. At most ``budget`` sweeps. Returns (sweeps,
    relative change of the last sweep), as the kernel does.
    """
    velocity, spin, punch_velocity, impulse = common[12], common[13], common[14], common[15]
    status = common[16]
    done, error = 0, np.inf
    x = impulse.ravel().copy()
    f_history: list[np.ndarray] = []
    g_history: list[np.ndarray] = []
    f_last = g_last = None
    period = PERIOD
    while done < budget:
        sweeps, error = gauss_seidel.sweep_until_change(
            *common, order, symmetric, relaxation, tolerance, min(period, budget - done)
        )
        done += sweeps
        period = PERIOD
        if error <= tolerance or done >= budget:
            break
        g = impulse.ravel().copy()
        f = g - x
        if f_last is not None:
            f_history.append(f - f_last)
            g_history.append(g - g_last)
            if len(f_history) > memory:
                f_history.pop(0)
                g_history.pop(0)
        f_last, g_last = f, g
        x = g
        if not f_history:
            continue
        delta_f = np.stack(f_history, axis=1)
        normal = delta_f.T @ delta_f
        normal[np.diag_indices_from(normal)] += REGULARISATION * max(
            normal.diagonal().max(), 1e-300
        )
        gamma = np.linalg.solve(normal, delta_f.T @ f)
        extrapolated = (g - np.stack(g_history, axis=1) @ gamma).reshape(impulse.shape)
        project_cones(extrapolated, friction)
        saved = (velocity.copy(), spin.copy(), punch_velocity.copy(), impulse.copy(), status.copy())
        change = np.ascontiguousarray(extrapolated - impulse)
        kernels.apply_impulses(
            *arguments, radius, inv_mass, inv_inertia, velocity, spin, punch_velocity,
            punch_inv_mass, change,
        )  # fmt: skip
        impulse[:] = extrapolated
        # Safeguard: one sweep from the extrapolated impulses; kept only if it changes them
        # less than the last plain sweep did (closer to a fixed point), else undone and the
        # history forgotten (the active set moved: the old differences mislead).
        last_plain = error
        sweeps, error = gauss_seidel.sweep_until_change(
            *common, order, symmetric, relaxation, tolerance, 1
        )
        done += sweeps
        if error <= tolerance:
            break
        if error < last_plain:
            x = extrapolated.ravel().copy()
            period = PERIOD - 1  # that sweep was the first of G(x)
            continue
        for array, value in zip(
            (velocity, spin, punch_velocity, impulse, status), saved, strict=True
        ):
            array[...] = value
        error = last_plain
        f_history.clear()
        g_history.clear()
        f_last = g_last = None
    return done, error
