"""Contact conductance laws: the heat a contact, or a narrow gap, conducts per kelvin [W/K].

One conductance per row of the candidate table, so the heat flow of a row is
Q_ij = H_ij (T_i − T_j), positive from the candidate i to its antagonist j (a particle, a
wall or the punch; DESIGN.md, Heat). The laws (``ConductanceLaw.name``):

``hertz``
    Paper eq. (5), after Watson (2002): H_c = 2 λ a with a the Hertz contact radius,

        H_c = 2 λ (3 F a* / (4 E*))^(1/3),     F = max(r_n/Δt, 0)  [N]

    a* = R_i R_j/(R_i + R_j) for two spheres and a* = R_i against a wall or the punch
    (the sphere–plane limit R_j → ∞); 1/E* = (1 − ν_i²)/E_i + (1 − ν_j²)/E_j;
    λ = 2 λ_i λ_j/(λ_i + λ_j). An unloaded contact conducts nothing.
``constant``
    H (sphere pairs) or H_w (sphere–wall and sphere–punch pairs) across every row whose gap
    is at most a tolerance, loaded or not, so that touching lattices conduct without
    gravity.
``gas_gap``
    Conduction through the gas lens around each contact and between near neighbours
    (Batchelor & O'Brien 1977; Rong & Horio 1999):

        H_g = 2π λ_g a* ln((δ_c + s)/(g⁺ + s))   for g < δ_c,   0 beyond,

    g⁺ = max(g, 0). Derivation and limits in :func:`gas_gap_conductance`.
``hertz+gas_gap``
    The sum of the two.

Why these forms
---------------
The spreading resistance of a circular spot of radius a on a half-space of conductivity λ
is 1/(4 λ a) (Carslaw & Jaeger; Holm). Two spheres touching through a Hertz patch are two
such resistances in series: 1/(4 λ_i a) + 1/(4 λ_j a) = 1/(2 λ a) with λ the harmonic mean
above. That is why the harmonic mean, and not the arithmetic one, enters eq. (5); the law
holds while a ≪ R (Biot ≪ 1: the resistance inside the grain is neglected).

References
----------
Watson, L.V. (2002). Discrete modeling of heat conduction in granular media. Thesis,
University of Pittsburgh.
Johnson, K.L. (1985). Contact Mechanics. Cambridge University Press, eq. (4.22).
Batchelor, G.K., O'Brien, R.W. (1977). Thermal or electrical conduction through a granular
material. Proc. R. Soc. Lond. A 355, 313–333. doi:10.1098/rspa.1977.0100
Rong, D., Horio, M. (1999). DEM simulation of char combustion in a fluidized bed. 2nd Int.
Conf. on CFD in the Minerals and Process Industries, CSIRO, Melbourne, 65–70.
Zhou, Z.Y., Yu, A.B., Zulli, P. (2009). Particle scale study of heat transfer in packed and
bubbling fluidized beds. AIChE J. 55, 868–884. doi:10.1002/aic.11823
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dem.bodies import MaterialTable
from dem.contacts import SPHERE_PUNCH, SPHERE_SPHERE, SPHERE_WALL
from dem.errors import InputError
from dem.scene import Scene

__all__ = [
    "LAW_NAMES",
    "ConductanceLaw",
    "contact_conductance",
    "effective_radius",
    "SemiInfiniteFit",
    "below_probe_model",
    "fit_below_probe",
    "fit_semi_infinite",
    "gas_gap_conductance",
    "hertz_coefficient",
    "pair_materials",
]

#: The conductance laws, as the case file names them (``heat.conductance``).
LAW_NAMES = ("hertz", "constant", "gas_gap", "hertz+gas_gap")


def _check_number(field: str, value: float, positive: bool = False) -> None:
    """Raise InputError unless ``value`` is a finite real ≥ 0 (> 0 when ``positive``)."""
    bound = "> 0" if positive else ">= 0"
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise InputError(field, value, f"must be a number {bound}")
    if not math.isfinite(value) or value < 0.0 or (positive and value == 0.0):
        raise InputError(field, value, f"must be finite and {bound}")


@dataclass(frozen=True)
class ConductanceLaw:
    """A contact conductance law and its parameters (SI units).

    Attributes
    ----------
    name : str
        One of :data:`LAW_NAMES`: ``"hertz"``, ``"constant"``, ``"gas_gap"``,
        ``"hertz+gas_gap"``.
    constant : float
        H [W/K] of a sphere pair under the ``constant`` law, ≥ 0.
    wall_constant : float
        H_w [W/K] of a sphere–wall or sphere–punch pair under the ``constant`` law, ≥ 0
        (the case loader defaults it to H).
    tolerance : float
        [m], ≥ 0: the ``constant`` law conducts across every row whose gap is ≤ this,
        loaded or not.
    gas_conductivity : float
        λ_g [W/(m·K)] of the interstitial gas, > 0 (the caller passes air at T_a,
        :func:`dem.air.air_properties`).
    gas_cutoff : float
        δ_c [m]: surface separations beyond this carry no gas conduction; > 0 for the
        gas-gap laws. Every pair within δ_c must be in the candidate table: the detector
        guarantees that for gaps up to its alert distance only.
    gas_min_gap : float
        s [m], > 0: smallest separation in the gas-gap integral, standing for the surface
        roughness and the gas's temperature-jump distance (a few mean free paths; 68 nm
        for air at 20 °C and 1 atm).

    Raises
    ------
    InputError
        Naming the case key (``heat.conductance``, ``heat.constant_conductance``,
        ``heat.wall_conductance``, ``heat.conduction_tolerance``, ``air.conductivity``,
        ``heat.gas_cutoff``, ``heat.gas_min_gap``) of an unknown law or a value out of range.
    """

    name: str
    constant: float = 0.0
    wall_constant: float = 0.0
    tolerance: float = 0.0
    gas_conductivity: float = 0.0262
    gas_cutoff: float = 0.0
    gas_min_gap: float = 1e-7

    def __post_init__(self) -> None:
        if self.name not in LAW_NAMES:
            raise InputError(
                "heat.conductance", self.name, f"must be one of {', '.join(LAW_NAMES)}"
            )
        _check_number("heat.constant_conductance", self.constant)
        _check_number("heat.wall_conductance", self.wall_constant)
        _check_number("heat.conduction_tolerance", self.tolerance)
        _check_number("air.conductivity", self.gas_conductivity, positive=True)
        _check_number("heat.gas_cutoff", self.gas_cutoff)
        _check_number("heat.gas_min_gap", self.gas_min_gap, positive=True)
        if self.uses_gas and self.gas_cutoff == 0.0:
            raise InputError(
                "heat.gas_cutoff", self.gas_cutoff,
                f"must be > 0 [m] for the {self.name!r} law (a zero lens conducts nothing)",
            )  # fmt: skip

    @property
    def uses_hertz(self) -> bool:
        """True when the law has the Hertz term."""
        return self.name in ("hertz", "hertz+gas_gap")

    @property
    def uses_gas(self) -> bool:
        """True when the law has the gas-gap term."""
        return self.name in ("gas_gap", "hertz+gas_gap")


def pair_materials(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Material ids of both sides of every row of ``scene.candidates``.

    Returns
    -------
    material_i, material_j : ndarray of int64, shape (n_candidates,)
        The candidate's material, and the antagonist's: a particle's, the wall's
        (``scene.walls.material``) or the punch's.

    Raises
    ------
    ValueError
        When the table has sphere–punch rows and the scene has no punch.
    """
    table = scene.candidates
    material_i = scene.bodies.material[table.candidate]
    # Every row starts as a sphere pair; obstacle rows are overwritten below. The index is
    # taken from the candidate where the antagonist is not a particle so it stays in range.
    sphere = table.kind == SPHERE_SPHERE
    material_j = scene.bodies.material[np.where(sphere, table.antagonist, table.candidate)]
    wall = table.kind == SPHERE_WALL
    if wall.any():
        material_j[wall] = scene.walls.material[table.antagonist[wall]]
    punch = table.kind == SPHERE_PUNCH
    if punch.any():
        if scene.punch is None:
            raise ValueError("the candidate table has sphere–punch rows but the scene has no punch")
        material_j[punch] = scene.punch.material
    return material_i, material_j


def effective_radius(scene: Scene) -> np.ndarray:
    """a* [m] of every row: R_i R_j/(R_i + R_j) for sphere pairs, R_i against an obstacle.

    Returns
    -------
    ndarray, shape (n_candidates,)
    """
    table = scene.candidates
    radius = scene.bodies.radius
    radius_i = radius[table.candidate]
    sphere = table.kind == SPHERE_SPHERE
    # R_j → ∞ (a plane) for walls and the punch: R_i R_j/(R_i + R_j) → R_i.
    radius_j = radius[np.where(sphere, table.antagonist, table.candidate)]
    pair = radius_i * radius_j / (radius_i + radius_j)
    return np.where(sphere, pair, radius_i)


def hertz_coefficient(materials: MaterialTable) -> np.ndarray:
    """2 λ (3/(4 E*))^(1/3) of every material pair, so that H_c = coefficient · (F a*)^(1/3).

    Parameters
    ----------
    materials : MaterialTable
        Conductivity λ [W/(m·K)], Young's modulus E [Pa] and Poisson ratio ν of each id.

    Returns
    -------
    ndarray, shape (n_materials, n_materials)
        [W/(K·N^(1/3)·m^(1/3))], symmetric; λ is the harmonic mean 2 λ_i λ_j/(λ_i + λ_j)
        and 1/E* = (1 − ν_i²)/E_i + (1 − ν_j²)/E_j (paper eq. 5).
    """
    conductivity = materials.column("conductivity")
    compliance = (1.0 - materials.column("poisson_ratio") ** 2) / materials.column("young_modulus")
    product = conductivity[:, None] * conductivity[None, :]
    total = conductivity[:, None] + conductivity[None, :]
    # Two insulating materials (λ_i = λ_j = 0) conduct nothing rather than 0/0.
    harmonic = np.divide(2.0 * product, total, out=np.zeros_like(total), where=total > 0.0)
    pair_compliance = compliance[:, None] + compliance[None, :]  # 1/E* [1/Pa]
    return 2.0 * harmonic * np.cbrt(0.75 * pair_compliance)


def gas_gap_conductance(
    gap: np.ndarray,
    a_star: np.ndarray,
    gas_conductivity: float,
    cutoff: float,
    min_gap: float,
) -> np.ndarray:
    """Conductance of the gas lens between two spheres, or a sphere and a plane [W/K].

        H_g = 2π λ_g a* ln((δ_c + s)/(g⁺ + s))   for g < δ_c,   0 for g ≥ δ_c

    Parameters
    ----------
    gap : (n,) surface gap g on the line of centres [m]; overlaps (g < 0) count as touching
    a_star : (n,) effective radius a* [m] (R_i R_j/(R_i + R_j), or R_i against a plane)
    gas_conductivity : λ_g [W/(m·K)]
    cutoff : δ_c [m], the largest local separation that conducts
    min_gap : s [m], > 0

    Returns
    -------
    ndarray, shape (n,), ≥ 0

    Notes
    -----
    *Derivation.* Near the line of centres the two surfaces are paraboloids: at the radial
    distance r from that line the local separation is

        h(r) = g⁺ + r²/(2R_i) + r²/(2R_j) = g⁺ + r²/(2a*).

    Heat is taken to cross the gas one-dimensionally, along the line of centres, through
    each annulus of area 2πr dr; the annulus conducts λ_g 2πr dr/(h(r) + s), s adding the
    temperature-jump distance of a rarefied gas and the roughness so that touching
    surfaces do not conduct infinitely. Summed in parallel over the lens where h ≤ δ_c,
    i.e. r² ≤ 2a*(δ_c − g⁺), with u = h(r) + s, du = r dr/a*:

        H_g = ∫ 2π r λ_g/(h(r) + s) dr = 2π λ_g a* ∫_{g⁺+s}^{δ_c+s} du/u
            = 2π λ_g a* ln((δ_c + s)/(g⁺ + s)).

    This is the particle–fluid–particle term of Rong & Horio (1999) and Zhou et al. (2009)
    with the exact sphere surfaces replaced by paraboloids and max(h, s) by h + s, which
    gives the closed form. Batchelor & O'Brien (1977) found the same logarithm for nearly
    touching spheres much more conductive than the fluid (λ_s/λ_g ≫ 1): most of the heat
    crosses the fluid in the thin gap near the contact, where the conductance per unit
    area is largest.

    *Limits.* (1) Paraboloids: the lens radius r_c = √(2 a* δ_c) must stay below R. For
    two equal spheres the closed form exceeds the same integral over the exact sphere
    surfaces by 0.7 % at δ_c = 0.1 R, 2.9 % at 0.5 R, 5.5 % at R (tests/test_conductance.py).
    (2) One-dimensional conduction across the gas, with the solid
    isothermal: Batchelor & O'Brien's inner cutoff is set by the solid itself, at
    separations of order a* (λ_g/λ_s)²; for steel in air (λ_s/λ_g ≈ 1700) that is 10⁻¹⁰ m,
    far below s, so the rarefied gas, not the solid, bounds the integral. (3) The Hertz
    patch of radius a_c is ignored: the gas there would carry about π a_c² λ_g/s, 10⁻⁶ W/K
    for steel grains under their weight, negligible. (4) Still gas: no convection inside
    the lens. (5) Only rows of the candidate table are summed: pairs farther apart than
    the table's reach are missing.
    """
    separation = np.maximum(gap, 0.0)
    separation += min_gap
    np.divide(cutoff + min_gap, separation, out=separation)
    np.log(separation, out=separation)
    np.maximum(separation, 0.0, out=separation)  # g ≥ δ_c: no lens
    separation *= (2.0 * math.pi * gas_conductivity) * a_star
    return separation


def contact_conductance(scene: Scene, law: ConductanceLaw, normal_force: np.ndarray) -> np.ndarray:
    """Conductance [W/K] ≥ 0 of every row of ``scene.candidates`` under ``law``.

    Parameters
    ----------
    scene : Scene
        Its candidate table (kind, candidate, antagonist, gap [m]), the particles' radii
        [m] and materials, the walls' and the punch's materials.
    law : ConductanceLaw
    normal_force : ndarray, shape (n_candidates,)
        Normal contact force of each row [N]: the step's normal impulse r_n divided by Δt.
        Negative values (none in a converged NSCD step) count as 0. Only the Hertz term
        reads it.

    Returns
    -------
    ndarray, shape (n_candidates,)
        H of each row, in the table's order [W/K]; Q_ij = H (T_i − T_j) from i to j.

    Raises
    ------
    ValueError
        For a ``normal_force`` of the wrong shape or with non-finite entries, or
        sphere–punch rows in a scene without a punch.

    Notes
    -----
    Vectorised over the table, a handful of temporaries of n_candidates floats per call
    (about 0.2 ms for 10⁴ rows, see docs/validation.md), so it can run at every
    mechanical step. The material-pair coefficients are recomputed each call: n_materials
    is small.
    """
    table = scene.candidates
    n = table.count
    force = np.asarray(normal_force, dtype=np.float64)
    if force.shape != (n,):
        raise ValueError(f"normal_force has shape {force.shape}, expected ({n},)")
    if n and not np.isfinite(force).all():
        raise ValueError("normal_force has non-finite entries")
    if n == 0:
        return np.zeros(0)

    if law.name == "constant":
        conductance = np.where(
            table.kind == SPHERE_SPHERE, float(law.constant), float(law.wall_constant)
        )
        conductance[table.gap > law.tolerance] = 0.0  # loaded or not: only the gap counts
        return conductance

    a_star = effective_radius(scene)
    gas = None
    if law.uses_gas:
        gas = gas_gap_conductance(
            table.gap, a_star, law.gas_conductivity, law.gas_cutoff, law.gas_min_gap
        )
        if not law.uses_hertz:
            return gas
    material_i, material_j = pair_materials(scene)
    coefficient = hertz_coefficient(scene.materials)
    conductance = np.maximum(force, 0.0)  # an unloaded contact conducts nothing
    conductance *= a_star
    np.cbrt(conductance, out=conductance)
    conductance *= coefficient[material_i, material_j]
    if gas is not None:
        conductance += gas
    return conductance


@dataclass(frozen=True)
class SemiInfiniteFit:
    """The diffusivity of a bed fitted from probe histories (:func:`fit_semi_infinite`).

    Attributes
    ----------
    diffusivity : α [m²/s]
    offset : δ [m], the depth the surface resistance adds (0 when not fitted)
    rms : root-mean-square residual in θ [-]
    points : number of (time, probe) values fitted
    """

    diffusivity: float
    offset: float
    rms: float
    points: int

    def conductivity(self, volumetric_capacity: float) -> float:
        """k = α ρc [W/(m·K)] for the bed's volumetric heat capacity ρc [J/(m³·K)]
        ((1 − ε) ρ_s c_s for grains in a gas of negligible capacity)."""
        return self.diffusivity * volumetric_capacity


def fit_semi_infinite(
    depth: np.ndarray,
    time: np.ndarray,
    theta: np.ndarray,
    fit_offset: bool = True,
    theta_min: float = 1e-3,
) -> SemiInfiniteFit:
    """Fit the semi-infinite solid's step response to probe histories.

        θ(x, t) = erfc((x + δ) / (2 √(α t)))

    (a surface stepped at t = 0 to θ = 1 above a body at θ = 0; Carslaw & Jaeger,
    Conduction of Heat in Solids, 2nd ed., 1959, §2.4). δ ≥ 0 stands for a resistance
    between the heated face and the bed (a lid's contacts: δ = k/h_contact), fitted with
    ``fit_offset``, else 0. Least squares in θ over the values with θ ≥ ``theta_min`` in
    at least one probe at that time (before the front arrives the data say nothing of α).

    Parameters
    ----------
    depth : (n_probes,) depth of each probe below the heated face [m], ≥ 0
    time : (n_times,) time since the step [s]; values ≤ 0 are left out
    theta : (n_times, n_probes) (T − T_0)/(T_face − T_0) of each probe [-]

    Raises
    ------
    ValueError
        for shapes that disagree or fewer usable values than parameters.
    """
    from scipy.optimize import least_squares
    from scipy.special import erfc

    depth = np.asarray(depth, dtype=np.float64)
    time = np.asarray(time, dtype=np.float64)
    theta = np.asarray(theta, dtype=np.float64)
    if theta.shape != (time.size, depth.size):
        raise ValueError(f"theta has shape {theta.shape}, expected ({time.size}, {depth.size})")
    use = (time > 0) & np.any(theta >= theta_min, axis=1)
    t, values = time[use], theta[use]
    if values.size < 2 + fit_offset:
        raise ValueError("too few probe values after the front arrived to fit")
    # A first guess from the deepest probe's half-rise: erfc(u) = 1/2 at u ≈ 0.4769.
    scale = float(depth.max() if depth.max() > 0 else 1.0)
    guess = scale**2 / (4.0 * 0.4769**2 * float(t.mean()))

    def residual(parameters: np.ndarray) -> np.ndarray:
        alpha = math.exp(parameters[0]) * guess
        offset = parameters[1] * scale if fit_offset else 0.0
        model = erfc((depth[None, :] + offset) / (2.0 * np.sqrt(alpha * t[:, None])))
        return (model - values).ravel()

    start = np.array([0.0, 0.0]) if fit_offset else np.array([0.0])
    bounds = ([-20.0, 0.0], [20.0, 10.0]) if fit_offset else ([-20.0], [20.0])
    result = least_squares(residual, start, bounds=bounds, xtol=1e-12, ftol=1e-12)
    alpha = math.exp(result.x[0]) * guess
    offset = float(result.x[1] * scale) if fit_offset else 0.0
    rms = float(np.sqrt(np.mean(result.fun**2)))
    return SemiInfiniteFit(diffusivity=alpha, offset=offset, rms=rms, points=int(values.size))


def _ramp_response(distance: float, elapsed: np.ndarray, diffusivity: float) -> np.ndarray:
    """θ at ``distance`` below the surface of a semi-infinite solid whose surface θ rises
    as t from t = 0 (unit rate), at ``elapsed`` times: 4 t i²erfc(x/(2√(αt))), 0 for t ≤ 0
    (Carslaw & Jaeger 1959, §2.5, with i²erfc z = ((1 + 2z²) erfc z − 2z e^(−z²)/√π)/4)."""
    from scipy.special import erfc

    s = np.maximum(elapsed, 0.0)
    out = np.zeros_like(s)
    live = s > 0
    z = distance / (2.0 * np.sqrt(diffusivity * s[live]))
    integral = ((1.0 + 2.0 * z**2) * erfc(z) - 2.0 * z * np.exp(-(z**2)) / math.sqrt(math.pi)) / 4.0
    out[live] = 4.0 * s[live] * integral
    return out


def _duhamel(distance, t, knots, rate, alpha: float) -> np.ndarray:
    """(n_t, n_distances) θ at ``distance`` below a surface whose θ is piecewise linear
    between ``knots`` with slopes ``rate`` (:func:`fit_below_probe`)."""
    out = np.empty((t.size, distance.size))
    for column, x in enumerate(distance):
        start = _ramp_response(x, t[:, None] - knots[None, :-1], alpha)
        stop = _ramp_response(x, t[:, None] - knots[None, 1:], alpha)
        out[:, column] = (start - stop) @ rate
    return out


def _below_probe_data(depth, time, theta):
    """The shallowest probe's history as knots and slopes, and the deeper probes."""
    order = np.argsort(depth)
    top, deeper = order[0], order[1:]
    distance = depth[deeper] - depth[top]
    if np.any(distance <= 0):
        raise ValueError(f"the probes' depths {depth.tolist()} must differ")
    keep = time > 0
    knots = np.concatenate(([0.0], time[keep]))  # θ₀ = 0 at the step, t = 0
    surface = np.concatenate(([0.0], theta[keep, top]))
    return top, deeper, distance, keep, knots, np.diff(surface) / np.diff(knots)


def below_probe_model(
    depth: np.ndarray, time: np.ndarray, theta: np.ndarray, diffusivity: float
) -> np.ndarray:
    """(n_times, n_probes − 1) θ of the deeper probes (in order of depth) that the
    shallowest probe's history gives at ``diffusivity`` [m²/s] (:func:`fit_below_probe`'s
    model; NaN at times ≤ 0)."""
    depth, time, theta = (np.asarray(a, dtype=np.float64) for a in (depth, time, theta))
    _, _, distance, keep, knots, rate = _below_probe_data(depth, time, theta)
    out = np.full((time.size, distance.size), np.nan)
    out[keep] = _duhamel(distance, time[keep], knots, rate, diffusivity)
    return out


def fit_below_probe(
    depth: np.ndarray,
    time: np.ndarray,
    theta: np.ndarray,
    theta_min: float = 1e-3,
) -> SemiInfiniteFit:
    """Fit the diffusivity of the bed below its shallowest probe, that probe's measured
    history as the surface temperature (the two-thermocouple method): no surface
    resistance enters, whatever the heated face's contacts conduct.

    The region below the shallowest probe (depth x₀) is a semi-infinite solid whose surface
    θ₀(t) is measured; with θ₀ piecewise linear between the outputs (θ₀ = 0 at t = 0, the
    step) Duhamel's superposition is exact:

        θ(x, t) = Σ_k r_k [F(x − x₀, t − t_{k−1}) − F(x − x₀, t − t_k)],
        r_k = (θ₀(t_k) − θ₀(t_{k−1}))/(t_k − t_{k−1}),   F(x, s) = 4 s i²erfc(x/(2√(α s)))

    (Carslaw & Jaeger, Conduction of Heat in Solids, 2nd ed., 1959, §2.5 for the linear
    rise, §2.14 for Duhamel's theorem). α is fitted by least squares on the deeper probes'
    values at the times where one of them has θ ≥ ``theta_min``. ``offset`` of the result
    is the shallowest probe's depth x₀ (the depth the fit starts from).

    Parameters
    ----------
    depth : (n_probes,) depths below the heated face [m], at least two distinct
    time : (n_times,) increasing times since the step [s]
    theta : (n_times, n_probes) θ of each probe [-]

    Raises
    ------
    ValueError
        for shapes that disagree, fewer than two probes, or too few values to fit.
    """
    from scipy.optimize import least_squares

    depth = np.asarray(depth, dtype=np.float64)
    time = np.asarray(time, dtype=np.float64)
    theta = np.asarray(theta, dtype=np.float64)
    if theta.shape != (time.size, depth.size) or depth.size < 2:
        raise ValueError(
            f"theta has shape {theta.shape}, expected ({time.size}, {depth.size}) with at "
            "least two probes"
        )
    if np.any(np.diff(time) <= 0):
        raise ValueError("time must increase")
    top, deeper, distance, keep, knots, rate = _below_probe_data(depth, time, theta)
    t, values = time[keep], theta[keep][:, deeper]
    use = np.any(values >= theta_min, axis=1)
    if np.count_nonzero(use) < 2:
        raise ValueError("too few values of the deeper probes after the front arrived to fit")
    t, values = t[use], values[use]
    guess = float(distance.max() ** 2 / (4.0 * 0.4769**2 * t.mean()))

    def residual(parameters: np.ndarray) -> np.ndarray:
        alpha = math.exp(parameters[0]) * guess
        return (_duhamel(distance, t, knots, rate, alpha) - values).ravel()

    result = least_squares(residual, np.array([0.0]), bounds=([-20.0], [20.0]),
                           xtol=1e-12, ftol=1e-12)  # fmt: skip
    alpha = math.exp(result.x[0]) * guess
    rms = float(np.sqrt(np.mean(result.fun**2)))
    return SemiInfiniteFit(diffusivity=alpha, offset=float(depth[top]), rms=rms,
                           points=int(values.size))  # fmt: skip
