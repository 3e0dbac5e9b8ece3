"""Air: its properties against temperature, and the convection coefficient of a particle.

Properties of dry air at 1 atm from Incropera, DeWitt, Bergman & Lavine, *Fundamentals of
Heat and Mass Transfer*, 6th ed. (Wiley, 2007), Table A.4, rows 250–1300 K (they cover the
20–1000 °C of the workbench's cases), interpolated linearly in temperature. The table's own
consistency (ρT constant for an ideal gas, Pr = μ c_p/λ) is checked in tests/test_air.py,
which is how a mistyped entry would show.

Convection (paper eq. 6, DESIGN.md Heat): each particle exchanges H_v 4πR_i² (T_a − T_i)
with the air, H_v = Nu λ_air/d, Re = ρ u d/μ, all with the diameter d = 2R_i and the air
properties at T_a (constant). Correlations (``heat.convection``):

``ozisik``
    The Whitaker (1972) correlation for a single sphere, as Özışık (1985) gives it:
    Nu = 2 + (0.4 Re^½ + 0.06 Re^⅔) Pr^0.4 (μ_∞/μ_s)^¼, for 3.5 ≤ Re ≤ 7.6·10⁴,
    0.71 ≤ Pr ≤ 380. The properties are all taken at T_a, the surface included, so
    μ_∞/μ_s = 1 (a particle much hotter than the air would have a ratio below 1: 0.4 for a
    grain at 1000 °C in air at 20 °C, where the correlation is out of its range anyway).
``wakao_kaguei``
    Wakao, Kaguei & Funazkri (1979) for particles in a packed bed, Re on the superficial
    velocity: Nu = 2 + 1.1 Re^0.6 Pr^⅓, for 15 ≤ Re ≤ 8500.
``constant``
    H_v given directly (``heat.convection_coefficient``).
``none``
    No exchange with the air (H_v = 0, and no air term in the ledger): a closed bed, whose
    still gas conducts between the grains (the gas-gap laws) and is no reservoir.

Still air (Re = 0) gives Nu = 2, conduction into an infinite still medium, for both
correlations and with no warning: it is their common limit, not an extrapolation. A
positive Re outside a correlation's range calls the ``warn`` callback (the thermal stage
makes that once per run); Pr is not checked (air's 0.68–0.73 is at Whitaker's lower edge).

References
----------
Incropera, F.P., DeWitt, D.P., Bergman, T.L., Lavine, A.S. (2007). Fundamentals of Heat and
Mass Transfer, 6th ed., Wiley, Table A.4.
Whitaker, S. (1972). Forced convection heat transfer correlations for flow in pipes, past
flat plates, single cylinders, single spheres, and for flow in packed beds and tube
bundles. AIChE J. 18, 361–371. doi:10.1002/aic.690180219
Özışık, M.N. (1985). Heat Transfer: A Basic Approach. McGraw-Hill, New York.
Wakao, N., Kaguei, S., Funazkri, T. (1979). Effect of fluid dispersion coefficients on
particle-to-fluid heat transfer coefficients in packed beds. Chem. Eng. Sci. 34, 325–336.
doi:10.1016/0009-2509(79)85064-2
Wakao, N., Kaguei, S. (1982). Heat and Mass Transfer in Packed Beds. Gordon and Breach.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cases.schema import celsius
from dem.errors import InputError

__all__ = [
    "CORRELATIONS",
    "TEMPERATURE_RANGE",
    "VALIDITY",
    "AirProperties",
    "CorrelationRangeWarning",
    "air_properties",
    "convection_coefficient",
    "nusselt",
]

#: The convection correlations, as the case file names them (``heat.convection``).
CORRELATIONS = ("ozisik", "wakao_kaguei", "constant", "none")
#: Reynolds-number range (low, high), bounds included, in which each correlation was fitted.
VALIDITY = {"ozisik": (3.5, 7.6e4), "wakao_kaguei": (15.0, 8500.0)}

# Incropera et al. (2007), Table A.4, air at 1 atm, entries as printed:
#   T [K], ρ [kg/m³], c_p [kJ/(kg·K)], μ·10⁷ [N·s/m²], λ·10³ [W/(m·K)], Pr.
# c_p is kept only for the table's consistency check (Pr = μ c_p/λ).
_TABLE_A4 = np.array(
    [
        [250.0, 1.3947, 1.006, 159.6, 22.3, 0.720],
        [300.0, 1.1614, 1.007, 184.6, 26.3, 0.707],
        [350.0, 0.9950, 1.009, 208.2, 30.0, 0.700],
        [400.0, 0.8711, 1.014, 230.1, 33.8, 0.690],
        [450.0, 0.7740, 1.021, 250.7, 37.3, 0.686],
        [500.0, 0.6964, 1.030, 270.1, 40.7, 0.684],
        [550.0, 0.6329, 1.040, 288.4, 43.9, 0.683],
        [600.0, 0.5804, 1.051, 305.8, 46.9, 0.685],
        [650.0, 0.5356, 1.063, 322.5, 49.7, 0.690],
        [700.0, 0.4975, 1.075, 338.8, 52.4, 0.695],
        [750.0, 0.4643, 1.087, 354.6, 54.9, 0.702],
        [800.0, 0.4354, 1.099, 369.8, 57.3, 0.709],
        [850.0, 0.4097, 1.110, 384.3, 59.6, 0.716],
        [900.0, 0.3868, 1.121, 398.1, 62.0, 0.720],
        [950.0, 0.3666, 1.131, 411.3, 64.3, 0.723],
        [1000.0, 0.3482, 1.141, 424.4, 66.7, 0.726],
        [1100.0, 0.3166, 1.159, 449.0, 71.5, 0.728],
        [1200.0, 0.2902, 1.175, 473.0, 76.3, 0.728],
        [1300.0, 0.2679, 1.189, 496.0, 82.0, 0.719],
    ]
)
_TEMPERATURE = _TABLE_A4[:, 0]  # [K]
_DENSITY = _TABLE_A4[:, 1]  # [kg/m³]
# Column 2, c_p [kJ/(kg·K)], is kept as the table gives it; no law here uses it.
_VISCOSITY = _TABLE_A4[:, 3] * 1e-7  # [Pa·s]
_CONDUCTIVITY = _TABLE_A4[:, 4] * 1e-3  # [W/(m·K)]
_PRANDTL = _TABLE_A4[:, 5]  # [-]

#: Temperatures [K] the table covers, bounds included.
TEMPERATURE_RANGE = (float(_TEMPERATURE[0]), float(_TEMPERATURE[-1]))


class CorrelationRangeWarning(UserWarning):
    """A convection correlation used outside the Reynolds range it was fitted on."""


@dataclass(frozen=True)
class AirProperties:
    """Dry air at 1 atm at one temperature (SI units).

    Attributes
    ----------
    conductivity : float   λ [W/(m·K)]
    viscosity : float      dynamic viscosity μ [Pa·s]
    density : float        ρ [kg/m³]
    prandtl : float        Pr = μ c_p/λ [-]
    """

    conductivity: float
    viscosity: float
    density: float
    prandtl: float


def air_properties(temperature: float) -> AirProperties:
    """Properties of dry air at 1 atm at ``temperature`` [K], from Incropera Table A.4.

    Linear interpolation between the table's rows (50 K apart up to 1000 K, 100 K above).
    The density goes as 1/T, so between rows it comes out high by up to (ΔT/T)²/4: 0.6 %
    at 325 K, 0.4 % at 293 K, 0.2 % above 500 K. λ, μ and Pr are nearly linear and keep
    the table's three or four digits.

    Parameters
    ----------
    temperature : float
        [K], within :data:`TEMPERATURE_RANGE` (250–1300 K).

    Returns
    -------
    AirProperties

    Raises
    ------
    InputError
        ``air.temperature`` outside the table (no extrapolation) or not a finite number.
    """
    low, high = TEMPERATURE_RANGE
    try:
        value = float(temperature)
    except (TypeError, ValueError):
        raise InputError("air.temperature", temperature, "must be a number [K]") from None
    if not (low <= value <= high):  # also catches NaN
        raise InputError(
            "air.temperature", temperature,
            f"is outside the air property table, {low:g}–{high:g} K "
            f"({celsius(low):g}–{celsius(high):g} °C; Incropera et al., Table A.4)",
        )  # fmt: skip
    return AirProperties(
        conductivity=float(np.interp(value, _TEMPERATURE, _CONDUCTIVITY)),
        viscosity=float(np.interp(value, _TEMPERATURE, _VISCOSITY)),
        density=float(np.interp(value, _TEMPERATURE, _DENSITY)),
        prandtl=float(np.interp(value, _TEMPERATURE, _PRANDTL)),
    )


def _check_correlation(correlation: str) -> None:
    if correlation not in CORRELATIONS:
        raise InputError(
            "heat.convection", correlation, f"must be one of {', '.join(CORRELATIONS)}"
        )


def nusselt(correlation: str, reynolds: np.ndarray, prandtl: float) -> np.ndarray:
    """Particle Nusselt number Nu = H_v d/λ_air of a convection correlation.

    Parameters
    ----------
    correlation : str
        ``"ozisik"``: Nu = 2 + (0.4 Re^½ + 0.06 Re^⅔) Pr^0.4 (Whitaker 1972, viscosity
        ratio 1); ``"wakao_kaguei"``: Nu = 2 + 1.1 Re^0.6 Pr^⅓ (Wakao et al. 1979).
    reynolds : array_like
        Particle Reynolds numbers Re = ρ u d/μ [-], ≥ 0.
    prandtl : float
        Pr of the air [-], > 0.

    Returns
    -------
    ndarray, shape of ``reynolds``
        Nu ≥ 2; exactly 2 where Re = 0. No range check here (see
        :func:`convection_coefficient`).

    Raises
    ------
    InputError
        ``heat.convection`` for an unknown correlation, or ``"constant"`` or ``"none"``,
        which have no Nusselt number (their H_v is given).
    ValueError
        For a negative or non-finite Re, or a Pr that is not > 0.
    """
    _check_correlation(correlation)
    if correlation in ("constant", "none"):
        raise InputError(
            "heat.convection", correlation, "has no Nusselt number: H_v is given directly"
        )
    reynolds = np.asarray(reynolds, dtype=np.float64)
    if not np.all(np.isfinite(reynolds)) or np.any(reynolds < 0.0):
        raise ValueError("Reynolds numbers must be finite and >= 0")
    if not (math.isfinite(prandtl) and prandtl > 0.0):
        raise ValueError(f"the Prandtl number must be finite and > 0, got {prandtl!r}")
    if correlation == "ozisik":
        return 2.0 + (0.4 * np.sqrt(reynolds) + 0.06 * reynolds ** (2.0 / 3.0)) * prandtl**0.4
    return 2.0 + 1.1 * reynolds**0.6 * prandtl ** (1.0 / 3.0)


def _range_message(correlation: str, reynolds: np.ndarray) -> str | None:
    """The warning for the positive Re outside the correlation's range, or None."""
    low, high = VALIDITY[correlation]
    moving = reynolds[reynolds > 0.0]  # still air (Re = 0) is the exact limit Nu = 2
    outside = (moving < low) | (moving > high)
    if not outside.any():
        return None
    return (
        f"convection correlation {correlation!r}: particle Reynolds numbers "
        f"{moving.min():.3g} to {moving.max():.3g} ({int(outside.sum())} of {moving.size} "
        f"particles outside {low:g} <= Re <= {high:g}, the range it was fitted on); "
        "Nu is extrapolated there"
    )


def convection_coefficient(
    correlation: str,
    diameter: np.ndarray,
    air_velocity: float,
    air_temperature: float,
    constant: float = 0.0,
    warn: Callable[[str], None] | None = None,
) -> np.ndarray:
    """Convection coefficient H_v [W/(m²·K)] of each particle (paper eq. 6).

        Re = ρ u d/μ,   Nu = nusselt(correlation, Re, Pr),   H_v = Nu λ/d

    with ρ, μ, λ, Pr of air at ``air_temperature``; the heat a particle takes from the air
    is H_v 4πR_i² (T_a − T_i).

    Parameters
    ----------
    correlation : str
        One of :data:`CORRELATIONS`.
    diameter : array_like, shape (N,)
        Particle diameters d = 2R [m], > 0.
    air_velocity : float
        Air speed u [m/s], ≥ 0 (superficial velocity for ``wakao_kaguei``).
    air_temperature : float
        T_a [K], within :data:`TEMPERATURE_RANGE` (not read by ``constant``).
    constant : float
        H_v [W/(m²·K)] of the ``constant`` correlation, ≥ 0 (ignored by the others).
    warn : callable, optional
        Called with one message when some particle's Re is positive and outside the
        correlation's range (:data:`VALIDITY`), **at every such call**: calling it once per
        run is the caller's business. By default the message goes to
        :func:`warnings.warn` as a :class:`CorrelationRangeWarning`. Re = 0 never warns.

    Returns
    -------
    ndarray, shape (N,)
        H_v ≥ 0 of each particle [W/(m²·K)].

    Raises
    ------
    InputError
        ``heat.convection`` (unknown correlation), ``heat.convection_coefficient``,
        ``air.velocity`` or ``air.temperature`` out of range.
    ValueError
        For diameters that are not finite and > 0.
    """
    _check_correlation(correlation)
    diameter = np.asarray(diameter, dtype=np.float64)
    if not np.all(np.isfinite(diameter)) or np.any(diameter <= 0.0):
        raise ValueError("particle diameters must be finite and > 0 [m]")
    if correlation == "none":
        return np.zeros(diameter.shape)
    if correlation == "constant":
        if not (math.isfinite(constant) and constant >= 0.0):
            raise InputError("heat.convection_coefficient", constant, "must be finite and >= 0")
        return np.full(diameter.shape, float(constant))
    if not (math.isfinite(air_velocity) and air_velocity >= 0.0):
        raise InputError("air.velocity", air_velocity, "must be finite and >= 0 [m/s]")
    air = air_properties(air_temperature)
    reynolds = (air.density * air_velocity / air.viscosity) * diameter
    message = _range_message(correlation, reynolds)
    if message is not None:
        if warn is None:
            warnings.warn(message, CorrelationRangeWarning, stacklevel=2)
        else:
            warn(message)
    return nusselt(correlation, reynolds, air.prandtl) * air.conductivity / diameter
