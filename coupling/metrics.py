"""The numbers of a DEM-against-FEM comparison, each computed once (DESIGN.md, The
comparison layer; "When a verdict means something").

* :func:`theta` — the temperature rise θ = (T − T_0)/(T_hot − T_0), T_hot the punch's (or a
  lattice's hot wall's) temperature: the one definition every comparison uses, and the
  particle VTUs of a heated run (defined in :mod:`dem.theta`, re-exported here).
* Field errors at the particle centres (:func:`centre_errors`) and on the mesh, the DEM field
  coarse-grained there (:func:`nodal_errors`), each over the whole domain and over the
  **heated zone** — where θ > :data:`HEATED_ZONE` in either model — so that a bed that
  stays cold in both does not make a metric small.
* The scale-separation numbers (:func:`regime_numbers`): the penetration length ℓ in mean
  diameters d (θ = :data:`HEATED_THETA` on the axis below the punch face, DEM and FEM), the
  continuum estimate √(K/h_a)/d, the coarse-graining width w over d and over ℓ, the number
  of particles above θ = :data:`HEATED_THETA`, the contact Biot number Bi = H_c/(λ π R).
* :func:`write_metrics` — ``metrics.json``, plain JSON: no NaN (null instead), and a
  ``units`` table (:func:`units_table`) saying the unit of every number.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dem.contacts import SPHERE_SPHERE
from dem.theta import theta  # defined once, below the comparison layer (the run's VTUs use it)

__all__ = [
    "HEATED_THETA",
    "HEATED_ZONE",
    "centre_errors",
    "contact_biot",
    "fitted_order",
    "nodal_errors",
    "penetration_length",
    "plain",
    "regime_numbers",
    "theta",
    "units_table",
    "write_metrics",
]

#: θ below which a particle is not counted as heated, and the level on the axis that
#: defines the penetration length (DESIGN.md: "the depth ... at which θ on the axis falls
#: to 0.1").
HEATED_THETA = 0.1
#: θ above which (in either model) a point belongs to the heated zone of the field metrics
#: (issue 12: "where θ > 0.01 in either model").
HEATED_ZONE = 0.01


# ------------------------------------------------------------------------ field errors
def _row(t: float, dem: np.ndarray, fem: np.ndarray, weight: np.ndarray | None = None) -> dict:
    """Relative L2, relative L∞ and mean |Δθ| of one field pair (weights: lumped areas)."""
    weight = np.ones(dem.shape) if weight is None else weight
    difference = fem - dem
    if dem.size == 0:
        return {"time": float(t), "relative_l2": None, "relative_linf": None,
                "mean_absolute": None}  # fmt: skip
    norm = float(np.sqrt(weight @ dem**2))
    return {
        "time": float(t),
        "relative_l2": float(np.sqrt(weight @ difference**2) / norm) if norm > 0 else None,
        "relative_linf": float(np.abs(difference).max() / np.abs(dem).max()) if norm > 0 else None,
        "mean_absolute": float(weight @ np.abs(difference) / weight.sum()),
    }


def _heated(dem: np.ndarray, fem: np.ndarray) -> np.ndarray:
    return (dem > HEATED_ZONE) | (fem > HEATED_ZONE)


def centre_errors(dem: np.ndarray, fem: np.ndarray, times) -> dict:
    """θ errors at the particle centres at each output time.

    Parameters
    ----------
    dem, fem : (n_times, N) θ of the DEM particles and of the FEM sampled at their centres
        (NaN for a centre outside the mesh: those centres are left out)
    times : (n_times,) heating times [s]

    Returns
    -------
    ``{"per_time": [row], "final": row, "particles_compared": int, "heated": {"per_time",
    "final"}}``, a row holding ``time`` [s], ``relative_l2`` ‖θ_F − θ_D‖₂/‖θ_D‖₂,
    ``relative_linf`` max|Δθ|/max|θ_D| and ``mean_absolute`` mean |Δθ| (None where θ_D is
    zero); the heated rows are over the particles with θ > :data:`HEATED_ZONE` in either
    model at that time, with their count ``particles``.
    """
    inside = np.isfinite(fem).all(axis=0)
    rows, heated = [], []
    for k, t in enumerate(times):
        d, f = dem[k, inside], fem[k, inside]
        rows.append(_row(t, d, f))
        zone = _heated(d, f)
        heated.append({**_row(t, d[zone], f[zone]), "particles": int(zone.sum())})
    return {
        "per_time": rows,
        "final": rows[-1],
        "particles_compared": int(inside.sum()),
        "heated": {"per_time": heated, "final": heated[-1]},
    }


def nodal_errors(dem: np.ndarray, fem: np.ndarray, mass, times) -> dict:
    """θ errors on the mesh: the FEM nodal θ against the DEM θ coarse-grained onto the nodes.

    Norms of the finite-element functions, ‖e‖² = eᵀ M e with M = ∫ φ_i φ_j (``mass``,
    sparse); the mean |Δθ| weighted by the nodes' shares Σ_j |M_ij| of the area (volume).
    The heated rows take e and θ_D as zero at the nodes outside the heated zone (θ ≤
    :data:`HEATED_ZONE` in both), i.e. the norms over the zone's elements, with the zone's
    node count ``nodes`` and its share of the area ``area`` [m² in 2D, m³ in 3D].
    Same row layout as :func:`centre_errors`.
    """
    share = np.asarray(abs(mass).sum(axis=1)).ravel()
    rows, heated = [], []
    for k, t in enumerate(times):
        rows.append(_mesh_row(t, dem[k], fem[k], mass, share, np.ones(dem[k].shape, bool)))
        zone = _heated(dem[k], fem[k])
        heated.append({**_mesh_row(t, dem[k], fem[k], mass, share, zone),
                       "nodes": int(zone.sum()), "area": float(share[zone].sum())})  # fmt: skip
    return {
        "per_time": rows,
        "final": rows[-1],
        "heated": {"per_time": heated, "final": heated[-1]},
    }


def _mesh_row(t, dem, fem, mass, share, zone) -> dict:
    d = np.where(zone, dem, 0.0)
    e = np.where(zone, fem - dem, 0.0)
    norm = float(np.sqrt(max(d @ (mass @ d), 0.0)))
    return {
        "time": float(t),
        "relative_l2": float(np.sqrt(max(e @ (mass @ e), 0.0)) / norm) if norm > 0 else None,
        "relative_linf": float(np.abs(e).max() / np.abs(d).max()) if norm > 0 else None,
        "mean_absolute": float(share[zone] @ np.abs(e[zone]) / share[zone].sum())
        if zone.any()
        else None,
    }


def fitted_order(levels, errors) -> float | None:
    """Least-squares slope −d log(error)/d log(level) [1] (None with fewer than two finite,
    positive errors): the order of convergence in the refinement ``levels``."""
    levels, errors = np.asarray(levels, float), np.asarray(errors, float)
    good = np.isfinite(errors) & (errors > 0)
    if good.sum() < 2:
        return None
    return float(-np.polyfit(np.log(levels[good]), np.log(errors[good]), 1)[0])


# ------------------------------------------------------------------------ the regime
def penetration_length(scene, theta_field: np.ndarray, diameter: float) -> float | None:
    """Depth below the punch face, in mean diameters, at which θ on the axis falls to
    :data:`HEATED_THETA`: the particles within one diameter of the punch's axis, in order of
    depth, the first whose θ is below it (None if none is: the heat went beyond the bed).
    Particles with a non-finite θ (outside the FEM mesh) are skipped."""
    punch = scene.punch
    radial = np.linalg.norm(scene.bodies.position[:, :-1] - punch.centre[:-1], axis=1)
    axis = np.flatnonzero((radial < diameter) & np.isfinite(theta_field))
    depth = punch.face_height - scene.bodies.position[axis, -1]
    order = np.argsort(depth)
    below = np.flatnonzero(theta_field[axis][order] < HEATED_THETA)
    if below.size == 0:
        return None
    return float(depth[order][below[0]] / diameter)


def contact_biot(scene, conductance: np.ndarray) -> dict:
    """The contact Biot numbers Bi = H_c/(λ π R) [1] of the conducting rows (DESIGN.md,
    Heat: the one-temperature-per-particle assumption needs Bi ≪ 1), each row counted for
    its candidate and, between particles, for its antagonist too (λ and R of that particle).

    Returns ``{"max": …, "mean": …, "rows": n}`` (None and 0 when nothing conducts).
    """
    table = scene.candidates
    bodies = scene.bodies
    rows = np.flatnonzero(conductance > 0)
    if rows.size == 0:
        return {"max": None, "mean": None, "rows": 0}
    lam = scene.materials.column("conductivity")[bodies.material]
    pairs = rows[table.kind[rows] == SPHERE_SPHERE]
    particles = np.concatenate([table.candidate[rows], table.antagonist[pairs]])
    values = np.concatenate([conductance[rows], conductance[pairs]])
    biot = values / (lam[particles] * np.pi * bodies.radius[particles])
    return {"max": float(biot.max()), "mean": float(biot.mean()), "rows": int(rows.size)}


def regime_numbers(
    scene,
    dem_theta: np.ndarray,
    fem_theta: np.ndarray,
    times,
    diameter: float,
    width: float,
    estimate_diameters: float | None,
    biot: dict,
) -> dict:
    """The scale-separation numbers of a punch comparison, at each output time and final.

    Parameters
    ----------
    scene : the DEM state at the freeze (positions, the punch)
    dem_theta, fem_theta : (n_times, N) θ at the particle centres
    times : heating times [s]
    diameter : d, the mean particle diameter [m]
    width : w, the coarse-graining width [m]
    estimate_diameters : √(K/h_a)/d from the homogenised fields (None when h_a = 0: no
        convection, the estimate is infinite)
    biot : :func:`contact_biot` of the frozen network

    Returns
    -------
    ``{"per_time": [row], "final": row, ...}``; a row holds ``time`` [s],
    ``penetration_dem_diameters``, ``penetration_fem_diameters`` (ℓ/d; None: beyond the
    bed), ``width_over_penetration`` (w/ℓ_DEM, None when ℓ is), ``heated_particles``
    (θ_DEM > :data:`HEATED_THETA`); beside them the time-independent
    ``penetration_estimate_diameters``, ``width_diameters`` w/d, ``contact_biot`` (max) and
    ``contact_biot_mean``, ``mean_diameter`` d [m] and ``width`` w [m].
    """
    rows = []
    for k, t in enumerate(times):
        dem_l = penetration_length(scene, dem_theta[k], diameter)
        fem_l = penetration_length(scene, fem_theta[k], diameter)
        rows.append({
            "time": float(t),
            "penetration_dem_diameters": dem_l,
            "penetration_fem_diameters": fem_l,
            "width_over_penetration": width / (dem_l * diameter) if dem_l else None,
            "heated_particles": int(np.count_nonzero(dem_theta[k] > HEATED_THETA)),
        })  # fmt: skip
    return {
        "per_time": rows,
        "final": rows[-1],
        "penetration_estimate_diameters": estimate_diameters,
        "width_diameters": width / diameter,
        "contact_biot": biot["max"],
        "contact_biot_mean": biot["mean"],
        "mean_diameter": diameter,
        "width": width,
    }


# ------------------------------------------------------------------------ metrics.json
def units_table(dim: int) -> dict[str, str]:
    """The unit of every number in ``metrics.json`` (dotted paths, ``*`` any key; '1' a
    dimensionless ratio; θ is (T − T_0)/(T_hot − T_0))."""
    per_length = "W/(K·m)" if dim == 2 else "W/(K·m²)"
    sheet = "W/K" if dim == 2 else "W/(m·K)"
    capacity = "J/(K·m²)" if dim == 2 else "J/(K·m³)"
    return {
        "times": "s",
        "heating_start": "s (the run's time the heating window starts at)",
        "*.time": "s",
        "per_time.*": "1 (θ errors)",
        "final.*": "1 (θ errors)",
        "heated.*": "1 (θ errors); particles: count",
        "coarse_grained.*": "1 (θ errors); nodes: count; area: " + ("m²" if dim == 2 else "m³"),
        "max_absolute": "1 (θ)",
        "probes.dem_theta": "1 (θ)",
        "probes.fem_theta": "1 (θ)",
        "probes.positions": "m",
        "punch_heat.dem": "J",
        "punch_heat.fem": "J",
        "punch_heat.relative_difference": "1",
        "punch_heat.per_time.*": "J (relative_difference: 1)",
        "punch_heat_flow.*": "W",
        "punch_body.capacity": "J/K",
        "punch_body.*temperature": "K",
        "punch_body.fem_heat_given": "J",
        "ledgers.*": "J",
        "ledger_history.*": "J",
        "penetration.*_diameters": "mean particle diameters",
        "penetration.mean_diameter": "m",
        "regime.*penetration*": "mean particle diameters",
        "regime.width_diameters": "mean particle diameters",
        "regime.*width_over_penetration": "1",
        "regime.*heated_particles": "count",
        "regime.contact_biot*": "1",
        "regime.mean_diameter": "m",
        "regime.width": "m",
        "radiation_over_convection": "1",
        "boundaries.*.coefficient": per_length,
        "boundaries.*.mean_coefficient": per_length,
        "boundaries.*.contacts": "W/K",
        "boundaries.*.contact_sum": "W/K",
        "conductivity.ratio": "1 (virtual K / affine K)",
        "conductivity.virtual": sheet,
        "conductivity.affine": sheet,
        "lattice.conductivity": sheet,
        "lattice.case_conductivity": sheet,
        "lattice.capacity": capacity,
        "lattice.case_capacity": capacity,
        "lattice.diffusivity": "m²/s",
        "lattice.spacing": "m",
        "lattice.dimensionless_time": "1 (t·K/(C·L²))",
        "lattice.order.*": "1 (fitted order)",
        "lattice.levels.*": "columns; errors 1 (θ)",
        "parameters.mesh_size": "m",
        "parameters.width": "m",
        "parameters.dt": "s",
        "timings.*": "s (wall time)",
        "verdict.checks.*.value": "see the check's unit",
    }


def plain(value):
    """A metrics tree as plain JSON values: numpy scalars and arrays converted, NaN and ±inf
    as None (an infinite boundary coefficient is the perfect-conductor fallback, flagged
    beside it by ``perfect``)."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [plain(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    return value


def write_metrics(path: str | Path, metrics: dict) -> None:
    """Write ``metrics.json`` (the only writer of it): :func:`plain` JSON, NaN refused."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(plain(metrics), indent=2, allow_nan=False) + "\n")
