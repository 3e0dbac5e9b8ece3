"""Loading, overriding, validating and writing case files.

``load_case(path, overrides)`` reads TOML, applies ``--set key=value`` overrides to the raw
tables (the same path as the file: an override is validated exactly like a file entry),
rejects unknown keys, checks every value's type and range, fills defaults, converts
temperatures from °C to K (the only conversion in the workbench) and returns a frozen
:class:`Case`. ``case.resolved`` keeps the validated tables in the file's units, with
every default filled in: :func:`write_case` writes it, and loading that file gives the
same case again. One value's type and magnitude are checked by :mod:`cases.values`, a
name that becomes a path by :mod:`cases.names`, the memory and steps a case needs by
:mod:`cases.budget`.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import MISSING, dataclass, fields
from pathlib import Path
from typing import Any

import tomli_w

from cases.budget import check_case
from cases.errors import InputError
from cases.lattice import lattice_geometry
from cases.names import check_name
from cases.schema import (
    CELSIUS_TO_KELVIN,
    SECTIONS,
    AirSpec,
    BoxSpec,
    CaseSpec,
    CompareSpec,
    ContactLawsSpec,
    DetectionSpec,
    HeatSpec,
    LatticeSpec,
    MaterialSpec,
    MechanicsSpec,
    OutputSpec,
    PairSpec,
    ParticlesSpec,
    PunchSpec,
    RunSpec,
    file_key,
)
from cases.values import MAGNITUDE, check_finite, check_type, is_number

__all__ = [
    "MAGNITUDE",
    "Case",
    "apply_override",
    "load_case",
    "parse_case",
    "punch_face_area",
    "validate_compare_options",
    "write_case",
]


def _lattice(tables: dict):
    lattice = tables["lattice"]
    return lattice_geometry(
        lattice["kind"], lattice["columns"], lattice["rows"], tables["box"]["size"]
    )


def _particle_count(tables: dict) -> object:
    particles = tables["particles"]
    if particles["initial"] == "lattice":
        return _lattice(tables).count
    if particles["initial"] == "list":
        if not particles["positions"]:
            raise InputError("particles.positions", [], "required when particles.initial = 'list'")
        return len(particles["positions"])
    return MISSING


def _particle_radius(pick) -> object:
    def derive(tables: dict) -> object:
        particles = tables["particles"]
        if particles["initial"] == "lattice":
            return _lattice(tables).radius
        if particles["initial"] == "list" and particles["radii"]:
            return float(pick(particles["radii"]))
        return MISSING

    return derive


# Derived defaults: (section, key) -> function of the resolved tables (file units); MISSING
# when the key has no derived value in this case (it is then required).
_DERIVED = {
    ("particles", "count"): _particle_count,
    ("particles", "radius_min"): _particle_radius(min),
    ("particles", "radius_max"): _particle_radius(max),
    ("detection", "alert_distance"): lambda tables: 0.1 * tables["particles"]["radius_min"],
    ("detection", "skin"): lambda tables: 0.5 * tables["particles"]["radius_min"],
    ("heat", "wall_conductance"): lambda tables: tables["heat"]["constant_conductance"],
    ("heat", "conduction_tolerance"): lambda tables: 1e-6 * tables["particles"]["radius_min"],
    ("heat", "gas_cutoff"): lambda tables: 0.5 * tables["particles"]["radius_min"],
    ("heat", "radiation_range"): lambda tables: tables["particles"]["radius_max"],
}


@dataclass(frozen=True)
class Case:
    """A validated case; SI units, temperatures in K.

    ``punch`` is None when the case has no punch; ``lattice`` is read only when
    ``particles.initial = "lattice"`` (defaults otherwise). ``resolved`` holds the same case in the
    file's units (°C), every default filled in; ``source`` is the file it came from (None
    for a case parsed from text), against which relative paths are resolved.
    """

    case: CaseSpec
    materials: dict[str, MaterialSpec]
    contact_laws: ContactLawsSpec
    box: BoxSpec
    particles: ParticlesSpec
    punch: PunchSpec | None
    air: AirSpec
    mechanics: MechanicsSpec
    detection: DetectionSpec
    heat: HeatSpec
    run: RunSpec
    output: OutputSpec
    compare: CompareSpec
    lattice: LatticeSpec
    resolved: dict
    source: Path | None = None

    @property
    def dim(self) -> int:
        return self.case.dim

    def path_of(self, relative: str) -> Path:
        """A path from the case file, resolved against the case file's folder."""
        base = self.source.parent if self.source is not None else Path.cwd()
        return (base / relative).resolve()

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Case):
            return NotImplemented
        return self.resolved == other.resolved


def load_case(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Case:
    """Read, override and validate a case file.

    Parameters
    ----------
    path : the TOML file
    overrides : ``"section.key=value"`` strings; the value is read as a TOML value (a bare
        word that is not valid TOML is taken as a string)

    Raises
    ------
    InputError
        unreadable file, TOML syntax error, unknown key, wrong type or invalid value.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(
            str(path), "", f"cannot read the case file ({error.__class__.__name__}: {error})"
        ) from None
    return parse_case(text, overrides, source=path.resolve(), name=str(path))


def parse_case(
    text: str,
    overrides: list[str] | tuple[str, ...] = (),
    source: Path | None = None,
    name: str = "<case>",
) -> Case:
    """Validate a case given as TOML text (see :func:`load_case`)."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise InputError(name, "", f"not valid TOML ({error})") from None
    for override in overrides:
        apply_override(raw, override)
    return _validate(raw, source)


def apply_override(raw: dict, override: str) -> None:
    """Set ``section.key=value`` in the raw tables, in place."""
    if not isinstance(override, str):
        raise InputError("--set", override, "expected a string key=value")
    dotted, sep, value_text = override.partition("=")
    dotted = dotted.strip()
    if not sep or not dotted:
        raise InputError("--set", override, "expected key=value, e.g. particles.count=200")
    try:
        value = tomllib.loads(f"v = {value_text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = value_text.strip()
    parts = dotted.split(".")
    table = raw
    for part in parts[:-1]:
        table = table.setdefault(part, {})
        if not isinstance(table, dict):
            raise InputError(dotted, override, f"'{part}' is not a table")
    table[parts[-1]] = value


def validate_compare_options(mesh_size: object = None, width: object = None) -> None:
    """Refuse ``demfem compare``'s ``--mesh-size`` and ``--width`` unless each is None (the
    case's value) or a finite length > 0 [m] — before the DEM runs, which used to go first
    and leave a half-written run directory (issue 14, finding 8).

    Raises
    ------
    InputError
        naming the option, its value and what was expected.
    """
    for option, value in (("--mesh-size", mesh_size), ("--width", width)):
        if value is None:
            continue
        if not is_number(value) or not math.isfinite(value) or value <= 0:
            raise InputError(option, value, "must be a finite length > 0 [m]")
        check_finite(option, value)


def write_case(case: Case, path: str | Path) -> None:
    """Write the resolved case (file units, every default filled in) as TOML."""
    Path(path).write_bytes(tomli_w.dumps(case.resolved).encode("utf-8"))


def _validate(raw: dict, source: Path | None) -> Case:
    unknown = sorted(set(raw) - set(SECTIONS))
    if unknown:
        raise InputError(
            unknown[0], raw[unknown[0]], f"unknown section; known: {', '.join(SECTIONS)}"
        )
    for section, (_, required, _) in SECTIONS.items():
        if required and section not in raw:
            raise InputError(f"[{section}]", "missing", "this section is required")
        if section in raw and not isinstance(raw[section], dict):
            raise InputError(section, raw[section], "must be a table")

    resolved: dict[str, Any] = {}
    dim = _section(raw, "case", CaseSpec, resolved, dim=None)["dim"]
    if not raw["materials"]:
        raise InputError("materials", {}, "define at least one material as [materials.NAME]")
    resolved["materials"] = {}
    for name, table in raw["materials"].items():
        if not isinstance(table, dict):
            raise InputError(f"materials.{name}", table, "must be a table [materials.NAME]")
        resolved["materials"][name] = _fill(f"materials.{name}", table, MaterialSpec, dim, resolved)
    for section in (
        "box",
        "lattice",
        "particles",
        "contact_laws",
        "air",
        "mechanics",
        "detection",
        "heat",
        "run",
        "output",
        "compare",
    ):
        _section(raw, section, SECTIONS[section][0], resolved, dim)
    if "punch" in raw:
        punch = raw["punch"]
        if punch.get("enabled", True) is False:
            # A disabled punch needs no geometry: the keys are still checked, not kept.
            _fill("punch", {**_PUNCH_PLACEHOLDERS, **punch}, PunchSpec, dim, resolved)
            resolved["punch"] = {"enabled": False}
        else:
            _section(raw, "punch", PunchSpec, resolved, dim)

    _cross_checks(resolved, dim)
    check_case(resolved)  # the memory and the steps it needs: refused before any allocation
    if resolved["particles"]["initial"] == "lattice":
        _lattice_conductances(raw, resolved)
    elif "lattice" not in raw:
        del resolved["lattice"]  # not a lattice case: the section's defaults are noise
    return _typed(resolved, source)


def _lattice_conductances(raw: dict, resolved: dict) -> None:
    """A lattice case's H and H_w come from ``lattice.conductivity`` (held fixed when the
    lattice is refined); a file or override giving other values is an error."""
    heat = resolved["heat"]
    if heat["conductance"] != "constant":
        raise InputError(
            "heat.conductance", heat["conductance"],
            "must be 'constant' when particles.initial = 'lattice' (H is set from lattice.conductivity)",
        )  # fmt: skip
    h, h_wall = _lattice(resolved).conductances(resolved["lattice"]["conductivity"])
    given = raw.get("heat", {})
    for name, value in (("constant_conductance", h), ("wall_conductance", h_wall)):
        if name in given and not math.isclose(given[name], value, rel_tol=1e-9):
            raise InputError(
                f"heat.{name}", given[name],
                f"is set by lattice.conductivity in a lattice case (to {value:.6g} W/K here); leave it out",
            )  # fmt: skip
        heat[name] = value


def _section(raw: dict, name: str, spec: type, resolved: dict, dim: int | None) -> dict:
    resolved[name] = _fill(name, raw.get(name, {}), spec, dim, resolved)
    return resolved[name]


def _fill(where: str, table: dict, spec: type, dim: int | None, resolved: dict) -> dict:
    """Validate one table against its spec; returns it with defaults filled (file units)."""
    by_key = {file_key(f): f for f in fields(spec)}
    for given in table:
        if given not in by_key:
            hint = ""
            plain = given.removesuffix("_celsius")
            if plain in {f.name for f in fields(spec) if f.metadata.get("celsius")}:
                hint = f" (temperatures are given in °C as '{plain}_celsius')"
            raise InputError(
                f"{where}.{given}", table[given], f"unknown key{hint}; known: {', '.join(by_key)}"
            )
    out: dict[str, Any] = {}
    for name, f in by_key.items():
        path = f"{where}.{name}"
        derived = MISSING
        if name not in table and (where, name) in _DERIVED:
            derived = _DERIVED[(where, name)]({**resolved, where: out})
        if name in table:
            value = check_type(path, table[name], f, dim)
        elif derived is not MISSING:
            value = derived
        elif f.default is not MISSING:
            value = f.default
        elif f.default_factory is not MISSING:
            value = f.default_factory()
        else:
            raise InputError(path, "missing", "this key is required")
        check = f.metadata.get("check")
        reason = check(value) if check is not None else None
        if reason:
            raise InputError(path, value, reason)
        out[name] = value
    if spec is ContactLawsSpec:
        for k, p in enumerate(out["pair"]):
            if not isinstance(p, dict):
                raise InputError(
                    f"{where}.pair[{k}]", p,
                    "must be a table [[contact_laws.pair]] with materials = [A, B]",
                )  # fmt: skip
        out["pair"] = [
            _fill(f"{where}.pair[{k}]", p, PairSpec, dim, resolved)
            for k, p in enumerate(out["pair"])
        ]
    return out


_PUNCH_PLACEHOLDERS = {"width": 1.0, "height": 1.0, "material": ""}


def _check_smoke(smoke: list) -> None:
    """``case.smoke``: overrides ``key=value`` (applied by ``--smoke`` before any
    ``--set``), named as the case's own key when malformed."""
    for k, entry in enumerate(smoke):
        dotted = entry.partition("=")[0].strip() if isinstance(entry, str) else ""
        if not isinstance(entry, str) or "=" not in entry or not dotted:
            raise InputError(
                f"case.smoke[{k}]",
                entry,
                "must be an override 'key=value', e.g. 'heat.duration=20'",
            )


def _cross_checks(resolved: dict, dim: int) -> None:
    # The name becomes the run directory (runs/<name>/...): refused here, when the case is
    # read, with the rule dem.rundir applies, rather than only when a run makes it.
    check_name("case.name", resolved["case"]["name"])
    _check_smoke(resolved["case"]["smoke"])
    materials = resolved["materials"]
    particles = resolved["particles"]
    if particles["radius_min"] > particles["radius_max"]:
        raise InputError(
            "particles.radius_min",
            particles["radius_min"],
            f"must not exceed particles.radius_max = {particles['radius_max']}",
        )
    if particles["initial"] == "packed" and not particles["packed_state"]:
        raise InputError("particles.packed_state", "", "required when particles.initial = 'packed'")
    if particles["initial"] in ("lattice", "list") and (
        particles["positions"] or particles["initial"] == "lattice"
    ):
        # Count and radii follow from the lattice or the list; a file giving them (a
        # resolved case.toml does) must agree, or it describes another scene.
        for name, derive in (
            ("count", _particle_count),
            ("radius_min", _particle_radius(min)),
            ("radius_max", _particle_radius(max)),
        ):
            value = derive(resolved)
            if value is not MISSING and not math.isclose(particles[name], value, rel_tol=1e-9):
                raise InputError(
                    f"particles.{name}", particles[name],
                    f"follows from the {particles['initial']} when particles.initial ="
                    f" '{particles['initial']}' (here {value:.6g}); leave it out",
                )  # fmt: skip
    if particles["initial"] == "list":
        count = len(particles["positions"])
        if count == 0:
            raise InputError("particles.positions", [], "required when particles.initial = 'list'")
        if particles["count"] != count:
            raise InputError(
                "particles.count", particles["count"], f"must equal len(particles.positions) = {count}"
            )  # fmt: skip
        if len(particles["radii"]) not in (1, count):
            raise InputError(
                "particles.radii", particles["radii"], f"must hold 1 or {count} values (one per position)"
            )  # fmt: skip
        if particles["temperatures_celsius"] and len(particles["temperatures_celsius"]) != count:
            raise InputError(
                "particles.temperatures_celsius", particles["temperatures_celsius"],
                f"must hold {count} values (one per position), or none",
            )  # fmt: skip
    else:
        for name in ("positions", "radii", "temperatures_celsius"):
            if particles[name]:
                raise InputError(
                    f"particles.{name}", particles[name], "is read only when particles.initial = 'list'"
                )  # fmt: skip
    names = [
        ("particles.material", particles["material"]),
        ("box.material", resolved["box"]["material"]),
    ]
    punch = resolved.get("punch")
    if punch is not None and punch["enabled"]:
        names.append(("punch.material", punch["material"]))
        allowed = ("rectangle",) if dim == 2 else ("box", "cylinder")
        if punch["shape"] not in allowed:
            raise InputError(
                "punch.shape", punch["shape"], f"must be one of {allowed} when case.dim = {dim}"
            )
        _punch_force_from_pressure(punch, dim)
        if punch["drive"] == "force" and punch["force"] <= 0:
            raise InputError(
                "punch.force", punch["force"], "must be > 0 when punch.drive = 'force'"
            )
    for where, name in names:
        if name not in materials:
            raise InputError(where, name, f"no such material; defined: {', '.join(materials)}")
    walls = ("left", "right", "bottom", "top")
    if dim == 3:
        walls = ("left", "right", "front", "back", "bottom", "top")
    for key_name in ("adiabatic", "hot_walls"):
        for name in resolved["box"][key_name]:
            if name not in walls:
                raise InputError(
                    f"box.{key_name}", name, f"no such wall; the walls are {', '.join(walls)}"
                )
    for k, pair in enumerate(resolved["contact_laws"]["pair"]):
        pair_names = pair["materials"]
        if len(pair_names) != 2 or not all(isinstance(n, str) for n in pair_names):
            raise InputError(
                f"contact_laws.pair[{k}].materials", pair_names, "must be two material names"
            )
        for n in pair_names:
            if n not in materials:
                raise InputError(f"contact_laws.pair[{k}].materials", n, "no such material")


def punch_face_area(punch: dict) -> float:
    """The area [m²] of a 3D punch's face, from its resolved table (file units): a box's
    width × depth (depth 0: the width), a cylinder's π·width²/4."""
    width = punch["width"]
    if punch["shape"] == "cylinder":
        return math.pi * width * width / 4.0
    return width * (punch["depth"] or width)


def _punch_force_from_pressure(punch: dict, dim: int) -> None:
    """``punch.pressure`` → ``punch.force`` = pressure × face area [N], in place, so that
    the rest of the workbench reads the force only. The resolved table keeps both; a file
    giving both is accepted only when they agree (a resolved case.toml), else refused
    naming both keys."""
    pressure = punch["pressure"]
    if pressure == 0:
        return
    if punch["drive"] != "force":
        raise InputError("punch.pressure", pressure, "is read only when punch.drive = 'force'")
    if dim == 2:
        raise InputError(
            "punch.pressure", pressure,
            "has no meaning in 2D (case.dim = 2): the monolayer's spheres have real masses, not"
            " masses per unit depth, so there is no depth for a pressure to act over; give"
            " punch.force [N]",
        )  # fmt: skip
    area = punch_face_area(punch)
    force = pressure * area
    if not (math.isfinite(force) and 1 / MAGNITUDE <= force <= MAGNITUDE):
        raise InputError(
            "punch.pressure", pressure,
            f"makes a force of {force:g} N on a face of {area:g} m², outside"
            f" [{1 / MAGNITUDE:g}, {MAGNITUDE:g}] N",
        )  # fmt: skip
    if punch["force"] > 0 and not math.isclose(punch["force"], force, rel_tol=1e-9):
        raise InputError(
            "punch.force", punch["force"],
            f"and punch.pressure = {pressure:g} Pa are both given: give one or the other"
            f" (the pressure makes {force:.6g} N on this face of {area:.6g} m²)",
        )  # fmt: skip
    punch["force"] = force


def _typed(resolved: dict, source: Path | None) -> Case:
    def build(spec: type, table: dict) -> Any:
        values = {}
        for f in fields(spec):
            value = table[file_key(f)]
            if f.metadata.get("celsius"):
                if isinstance(value, list):
                    value = tuple(v + CELSIUS_TO_KELVIN for v in value)
                else:
                    value = value + CELSIUS_TO_KELVIN
            elif isinstance(value, list):
                value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
            values[f.name] = value
        return spec(**values)

    laws = dict(resolved["contact_laws"])
    laws["pair"] = [build(PairSpec, {**p, "materials": p["materials"]}) for p in laws["pair"]]
    punch = resolved.get("punch")
    return Case(
        case=build(CaseSpec, resolved["case"]),
        materials={
            name: build(MaterialSpec, table) for name, table in resolved["materials"].items()
        },
        contact_laws=build(ContactLawsSpec, laws),
        box=build(BoxSpec, resolved["box"]),
        particles=build(ParticlesSpec, resolved["particles"]),
        punch=build(PunchSpec, punch) if punch is not None and punch["enabled"] else None,
        air=build(AirSpec, resolved["air"]),
        mechanics=build(MechanicsSpec, resolved["mechanics"]),
        detection=build(DetectionSpec, resolved["detection"]),
        heat=build(HeatSpec, resolved["heat"]),
        run=build(RunSpec, resolved["run"]),
        output=build(OutputSpec, resolved["output"]),
        compare=build(CompareSpec, resolved["compare"]),
        lattice=build(
            LatticeSpec,
            resolved.get("lattice") or _fill("lattice", {}, LatticeSpec, None, resolved),
        ),
        resolved=resolved,
        source=source,
    )
