"""The verdict of a comparison, computed once (DESIGN.md, "When a verdict means something").

:func:`verdict` reads a comparison's metrics (``metrics.json``) and its case's ``[compare]``
section and gives one of three outcomes:

* ``"outside"`` — outside the continuum's range: the heat reached too few diameters (the DEM's
  penetration length ℓ/d below ``compare.min_penetration_diameters``) or too few particles
  (θ > 0.1 in fewer than ``compare.min_heated_particles``). No continuum matches a field a
  few grains deep particle by particle, and its checks are reported but decide nothing;
* ``"pass"`` — inside the range, every check within its tolerance;
* ``"fail"`` — inside the range, a check beyond its tolerance (or not computable).

Before any of these, a scene the continuum cannot be compared with at all (``metrics["scene"]``,
:func:`coupling.compare.scene_facts`) gets ``"outside"`` with ``comparable`` false and the
reason in ``not_compared`` and the summary — never a pass, whatever the checks say:

* **held particles** (``heat.held_particles``, ``heat.held_region``): reservoirs inside the
  bed at imposed temperatures, which the continuum has no counterpart for — "not compared:
  held particles …";
* **no physics**: the heating reservoirs (the punch, the hot walls) gave the bed no heat over
  the window, or no heat reached beyond the particles touching them (θ_DEM ≤ HEATED_ZONE at
  every other particle at the end: a field one grain deep), with the run's own warnings of a
  punch that carries no force or delivers no heat (:mod:`dem.run.guards`) — "nothing could
  be compared: …".

The exit code follows ``"outside"`` (coupling/cli.py: 0, or with ``--strict`` EXIT_OUTSIDE).

A punch case checks the heated zone's coarse-grained relative L2 of θ (``compare.relative_l2``)
and the punch heat over the window (``compare.punch_heat``) — not the whole-domain mean |Δθ|,
which a bed that stays cold in both models makes small. A lattice case (no regime: the whole
slab heats) checks the fitted orders of the DEM–FEM difference under refinement
(``compare.min_order``), the largest |Δθ| (``compare.max_absolute``) and the relative L2, L∞
and mean |Δθ| at the centres.

The result, ``metrics["verdict"]``::

    {"outcome": "pass" | "fail" | "outside", "summary": one line, "passed": outcome == "pass",
     "checks": [{"metric": dotted path, "value", "tolerance", "bound": "upper" | "lower",
                 "unit", "passed", "origin", "name", "meaning", "key"}],
     "regime": {"penetration_dem_diameters", "penetration_fem_diameters",
                "penetration_estimate_diameters", "width_diameters", "width_over_penetration",
                "heated_particles", "contact_biot", "thresholds": {...}, "inside", "reason"}
               or None (lattice cases),
     "comparable": bool, "not_compared": the reason (None when comparable),
     "meaning": what the outcome means, one sentence}
"""

from __future__ import annotations

import dataclasses
import tomllib

from cases.loader import Case
from cases.schema import CompareSpec, celsius
from coupling.metrics import HEATED_THETA, HEATED_ZONE
from coupling.regression import metric_value

__all__ = ["OUTCOMES", "check_lines", "not_compared", "outcome_meaning", "regime_line", "verdict"]

OUTCOMES = ("pass", "fail", "outside")

#: A punch case's checks: (name, dotted metric path, [compare] key, meaning).
PUNCH_CHECKS = (
    ("heated-zone coarse-grained relative L2", "coarse_grained.heated.final.relative_l2",
     "relative_l2", "‖θ_FEM − θ_DEM‖₂/‖θ_DEM‖₂ on the mesh at the end, over the heated zone "
     "(θ > 0.01 in either model), the DEM coarse-grained"),
    ("punch heat", "punch_heat.relative_difference", "punch_heat",
     "|Q_FEM − Q_DEM| / Q_DEM, heat delivered by the punch over the window"),
)  # fmt: skip

#: A lattice case's checks: (name, path, key, meaning, bound).
LATTICE_CHECKS = (
    ("fitted order, relative L2", "lattice.order.relative_l2", "min_order",
     "−slope of log(relative L2 at the centres) against log(columns), K and C fixed", "lower"),
    ("fitted order, max |Δθ|", "lattice.order.max_absolute", "min_order",
     "−slope of log(max |Δθ|) against log(columns), K and C fixed", "lower"),
    ("max |Δθ| at the centres", "max_absolute", "max_absolute",
     "max over the particles of |θ_FEM − θ_DEM| at the end", "upper"),
    ("relative L2 at the centres", "final.relative_l2", "relative_l2",
     "‖θ_FEM − θ_DEM‖₂/‖θ_DEM‖₂ at the particle centres at the end", "upper"),
    ("relative L∞ at the centres", "final.relative_linf", "relative_linf",
     "max |θ_FEM − θ_DEM| / max |θ_DEM| at the particle centres at the end", "upper"),
    ("mean |Δθ| at the centres", "final.mean_absolute", "mean_absolute",
     "mean over the particles of |θ_FEM − θ_DEM| at the end", "upper"),
)  # fmt: skip

#: Where each default tolerance comes from (the case file may set its own).
DEFAULT_ORIGINS = {
    "relative_l2": "issue 12's agreement target (heated-zone coarse-grained L2 under 0.2), met "
    "by every output at ℓ/d ≥ 8 of the regime study (docs/validation.md, Regime study)",
    "punch_heat": "issue 12's agreement target (punch heat within 10 %), met by every output "
    "at ℓ/d ≥ 8 of the regime study (docs/validation.md, Regime study)",
    "relative_linf": "the schema's default",
    "mean_absolute": "the schema's default",
    "min_order": "the O(d²) of a lattice as a finite-difference scheme of the continuum "
    "(DESIGN.md, verification ladder), less 0.3 for the pre-asymptotic coarse levels "
    "(tests/test_lattice_convergence.py's bound)",
    "max_absolute": "the schema's default",
    "min_penetration_diameters": "the regime study (docs/validation.md): agreement starts at "
    "ℓ/d 6.7 ± 0.7 over 3 beds, and all 386 outputs at ℓ/d ≥ 8 agree",
    "min_heated_particles": "the regime study (docs/validation.md): agreement starts at 92 ± 12 "
    "heated particles; at ℓ/d = 8 the count is at least 101",
}


def _default(key: str):
    return next(f.default for f in dataclasses.fields(CompareSpec) if f.name == key)


def _origin(case: Case, key: str) -> str:
    value = getattr(case.compare, key)
    if key in _file_compare_keys(case):  # the case file says so, whatever the value
        return f"compare.{key} = {value:g}, the case's [compare] section ({case.case.name})"
    if value == _default(key):
        return f"compare.{key} default: {DEFAULT_ORIGINS[key]}"
    return f"compare.{key} = {value:g}, set for this run ({case.case.name}, an override)"


def _file_compare_keys(case: Case) -> set[str]:
    """The keys the case file's own [compare] section sets (empty for a case from text)."""
    if case.source is None or not case.source.is_file():
        return set()
    try:
        with open(case.source, "rb") as file:
            return set(tomllib.load(file).get("compare", {}))
    except (OSError, tomllib.TOMLDecodeError):
        return set()


def _check(metrics, case, name, path, key, meaning, bound="upper") -> dict:
    value = metric_value(metrics, path)
    tolerance = float(getattr(case.compare, key))
    if value is None:
        passed = False  # not computable (no heat reached anything): it cannot pass
    else:
        passed = value <= tolerance if bound == "upper" else value >= tolerance
    return {"metric": path, "value": value, "tolerance": tolerance, "bound": bound, "unit": "",
            "passed": bool(passed), "origin": _origin(case, key), "name": name,
            "meaning": meaning, "key": f"compare.{key}"}  # fmt: skip


def _regime(metrics: dict, case: Case) -> dict:
    """The regime block of the verdict: the final scale-separation numbers against the
    thresholds (ℓ from the DEM: the field the continuum is asked to represent)."""
    numbers = metrics["regime"]
    final = numbers["final"]
    thresholds = {
        "min_penetration_diameters": float(case.compare.min_penetration_diameters),
        "min_heated_particles": int(case.compare.min_heated_particles),
    }
    penetration = final["penetration_dem_diameters"]
    heated = int(final["heated_particles"])
    problems = []
    # None: θ stays above 0.1 down the whole axis (heat went beyond the bed): deep enough.
    if penetration is not None and penetration < thresholds["min_penetration_diameters"]:
        problems.append(
            f"ℓ/d = {penetration:.3g} (DEM, θ = {HEATED_THETA:g} on the axis) is below "
            f"compare.min_penetration_diameters = {thresholds['min_penetration_diameters']:g}"
        )
    if heated < thresholds["min_heated_particles"]:
        problems.append(
            f"{heated} particles above θ = {HEATED_THETA:g}, fewer than "
            f"compare.min_heated_particles = {thresholds['min_heated_particles']}"
        )
    inside = not problems
    if inside:
        depth = "beyond the bed" if penetration is None else f"{penetration:.3g}"
        reason = (
            f"inside the continuum's range: ℓ/d = {depth} ≥ "
            f"{thresholds['min_penetration_diameters']:g} and {heated} heated particles ≥ "
            f"{thresholds['min_heated_particles']}"
        )
    else:
        reason = "outside the continuum's range: " + "; ".join(problems)
    return {
        "meaning": _meaning(inside, case),
        "penetration_dem_diameters": penetration,
        "penetration_fem_diameters": final["penetration_fem_diameters"],
        "penetration_estimate_diameters": numbers["penetration_estimate_diameters"],
        "width_diameters": numbers["width_diameters"],
        "width_over_penetration": final["width_over_penetration"],
        "heated_particles": heated,
        "contact_biot": numbers["contact_biot"],
        "thresholds": thresholds,
        "inside": inside,
        "reason": reason,
    }


def _meaning(inside: bool, case: Case) -> str:
    """What the regime study (docs/validation.md, Regime study) says the regime means for
    this case, in one sentence."""
    study = ("the regime study (docs/validation.md) finds DEM and continuum agreeing on "
             "punch beds from ℓ/d ≈ 7 (about 100 heated particles; every output at ℓ/d ≥ 8 "
             "of its 48 points agreed)")  # fmt: skip
    if inside:
        return f"{study}: here the errors are a test of the DEM against its continuum"
    heat = case.heat
    still_air = heat.convection in ("ozisik", "wakao_kaguei") and case.air.velocity == 0.0
    cap = ("; convection to still air (Nu = 2) holds ℓ/d near 1 (Hertz) to 4 (gas gap) "
           "however long the heating, so this case cannot get there") if still_air else ""  # fmt: skip
    return (f"{study}{cap}: no continuum can follow this field grain by grain, and its errors "
            "say nothing about the DEM (punch_2d_conductive is the flagship's bed inside the "
            "range)")  # fmt: skip


def not_compared(metrics: dict) -> str | None:
    """Why nothing of this scene can be compared with a continuum (module docstring), as
    the line the verdict gives; None when it can, or for metrics without ``scene`` (written
    before the comparison recorded it)."""
    facts = metrics.get("scene")
    if not facts:
        return None
    held = int(facts.get("held_particles", 0))
    if held:
        temperatures = ", ".join(f"{celsius(t):.4g} °C" for t in facts.get("held_temperatures", []))
        return (
            f"not compared: held particles ({held} held at {temperatures}: "
            "heat.held_particles, heat.held_region) are reservoirs inside the bed at imposed "
            "temperatures, which the continuum has no counterpart for"
        )
    heating = " and ".join(facts.get("heating") or []) or "no reservoir"
    reasons = []
    delivered = facts.get("heat_delivered")
    if delivered is None or not delivered > 0.0:
        reasons.append(
            f"the {heating} gave the bed no heat over the window "
            f"({0.0 if delivered is None else delivered:.3g} J in the DEM)"
        )
    elif int(facts.get("heated_beyond_boundary", 0)) == 0:
        reasons.append(
            f"no heat reached beyond the {facts.get('boundary_particles', 0)} particles "
            f"touching the {heating} (θ_DEM ≤ {HEATED_ZONE:g} at every other particle at the "
            "end): a field one grain deep"
        )
    if not reasons:
        return None
    reasons += list(facts.get("idle") or [])  # the run's own warnings say why
    return "nothing could be compared: " + "; ".join(reasons)


def outcome_meaning(result: dict) -> str:
    """What a verdict's outcome means, in one sentence (the console's and the report's
    line under the verdict)."""
    if result.get("comparable") is False:
        return (
            "the continuum has nothing to be compared with here; the checks decide nothing "
            "and say nothing about the DEM"
        )
    return {
        "pass": "",
        "fail": "the continuum does not match the DEM within the case's tolerances "
        "(docs/validation.md discusses where a continuum cannot follow the DEM)",
        "outside": "the heated zone is too thin for any continuum to follow the DEM; the "
        "outcome says nothing about the DEM (docs/validation.md)",
    }.get(result.get("outcome"), "")


def verdict(metrics: dict, case: Case) -> dict:
    """The outcome of a comparison from its metrics and its case (module docstring).

    Parameters
    ----------
    metrics : a punch comparison's (with ``regime``, ``coarse_grained.heated``,
        ``punch_heat``) or a lattice comparison's (with ``lattice.order``, ``max_absolute``)
    case : the case compared (its ``[compare]`` tolerances and thresholds)

    Returns
    -------
    dict, ``metrics["verdict"]``'s layout (module docstring)
    """
    if "lattice" in metrics:
        checks = [_check(metrics, case, n, p, k, m, b) for n, p, k, m, b in LATTICE_CHECKS]
        regime = None
    else:
        checks = [_check(metrics, case, n, p, k, m) for n, p, k, m in PUNCH_CHECKS]
        # Metrics written before the comparison measured its regime have none: the checks
        # alone then decide, and the summary says the regime is unknown.
        regime = _regime(metrics, case) if "regime" in metrics else None
    failed = [c for c in checks if not c["passed"]]
    reason = not_compared(metrics)
    if reason is not None:
        outcome = "outside"
        if regime is not None:  # the regime's numbers stand; what they mean here does not
            regime = {**regime, "meaning": f"{reason}: the checks decide nothing"}
        head, _, why = reason.partition(": ")
        summary = (
            f"{head.upper()} — {why}; the {len(checks)} checks "
            f"({'fail' if failed else 'pass'} as they stand) decide nothing here"
        )
    elif regime is not None and not regime["inside"]:
        outcome = "outside"
        state = "fail" if failed else "pass"
        summary = (
            f"OUTSIDE the continuum's range — {regime['reason'].split(': ', 1)[1]}; the "
            f"{len(checks)} checks ({state} as they stand) decide nothing here"
        )
    elif failed:
        outcome = "fail"
        summary = "FAIL — " + "; ".join(_short(c) for c in failed)
    else:
        outcome = "pass"
        summary = "PASS — " + "; ".join(_short(c) for c in checks)
    if regime is None and "lattice" not in metrics:
        summary += " (the regime was not measured: metrics from before it was)"
    result = {"outcome": outcome, "summary": summary, "passed": outcome == "pass",
              "checks": checks, "regime": regime, "comparable": reason is None,
              "not_compared": reason}  # fmt: skip
    result["meaning"] = outcome_meaning(result)
    return result


def _short(check: dict) -> str:
    value = "n/a" if check["value"] is None else f"{check['value']:.3g}"
    sign = "≤" if check["bound"] == "upper" else "≥"
    relation = sign if check["passed"] else "not " + sign
    return f"{check['name']} {value} {relation} {check['tolerance']:.3g}"


def regime_line(regime: dict | None) -> str:
    """One line for the console: the regime's numbers and what they mean."""
    if regime is None:
        return "regime: a lattice (the whole slab heats): no scale-separation threshold applies"

    def number(value, digits=3):
        return "n/a" if value is None else f"{value:.{digits}g}"

    estimate = regime["penetration_estimate_diameters"]
    estimate_text = "∞ (h_a = 0: no convection)" if estimate is None else number(estimate)
    dem = regime["penetration_dem_diameters"]
    return (
        f"regime: ℓ/d DEM {'beyond the bed' if dem is None else number(dem)}, FEM "
        f"{number(regime['penetration_fem_diameters'])}, √(K/h_a)/d {estimate_text}; "
        f"w/d {number(regime['width_diameters'])}, w/ℓ "
        f"{number(regime['width_over_penetration'])}; {regime['heated_particles']} particles "
        f"above θ = {HEATED_THETA:g}; contact Biot {number(regime['contact_biot'], 2)} — "
        f"{'inside' if regime['inside'] else 'outside'} the continuum's range"
    )


def check_lines(result: dict) -> list[str]:
    """The checks as table rows for the console (what each is against and where from)."""
    outside = result["outcome"] == "outside"
    header = "result (decides nothing: outside the range)" if outside else "result"
    if result.get("comparable") is False:
        header = "result (decides nothing: not comparable)"
    lines = [f"  {'check':<40} {'value':>10} {'tolerance':>12}  {header}"]
    for check in result["checks"]:
        value = "n/a" if check["value"] is None else f"{check['value']:.3g}"
        sign = "≤" if check["bound"] == "upper" else "≥"
        state = "pass" if check["passed"] else "fail" if outside else "FAIL"
        lines.append(
            f"  {check['name']:<40} {value:>10} {sign + ' ' + format(check['tolerance'], '.3g'):>12}"
            f"  {f'({state})' if outside else state}"
        )
    return lines
