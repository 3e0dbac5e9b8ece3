"""The case schema: every key a case file may hold, with its type, default, unit and check.

A case file is TOML. Each section is a frozen dataclass whose fields are the keys of
that section; the field's metadata (made by :func:`cases.keys.key`) gives the unit, the
documentation and the check. The sections live in :mod:`cases.spec_scene` (what the scene
is) and :mod:`cases.spec_run` (how it is run and judged), the key DSL in :mod:`cases.keys`;
this module gathers them into :data:`SECTIONS` and re-exports them, so that
``from cases.schema import HeatSpec`` keeps working. Temperatures are given in °C in the
file (keys ending in ``_celsius``) and held in K in the typed objects: the loader
(:mod:`cases.loader`) converts them once, and nothing else converts. ``docs/cases.md`` is
written from this module (``python -m cases.schema > docs/cases.md``), so the
documentation cannot drift from the code.

Two sections are tables of tables: ``[materials.NAME]`` (one :class:`MaterialSpec` per
name) and ``[[contact_laws.pair]]`` (per-pair overrides of friction and restitution).
"""

from __future__ import annotations

from dataclasses import fields

from cases.keys import (
    CELSIUS_TO_KELVIN,
    REQUIRED,
    Check,
    between,
    celsius,
    check_text,
    describe_default,
    file_key,
    kelvin,
    key,
    one_of,
)
from cases.spec_run import (
    SWEEP_ORDERS,
    CompareSpec,
    DetectionSpec,
    HeatSpec,
    MechanicsSpec,
    OutputSpec,
    RunSpec,
)
from cases.spec_scene import (
    AirSpec,
    BoxSpec,
    CaseSpec,
    ContactLawsSpec,
    LatticeSpec,
    MaterialSpec,
    PairSpec,
    ParticlesSpec,
    PunchSpec,
)

__all__ = [
    "CELSIUS_TO_KELVIN",
    "REQUIRED",
    "Check",
    "between",
    "celsius",
    "check_text",
    "describe_default",
    "file_key",
    "kelvin",
    "one_of",
    "SECTIONS",
    "SWEEP_ORDERS",
    "AirSpec",
    "BoxSpec",
    "CaseSpec",
    "CompareSpec",
    "ContactLawsSpec",
    "DetectionSpec",
    "HeatSpec",
    "LatticeSpec",
    "MaterialSpec",
    "MechanicsSpec",
    "OutputSpec",
    "PairSpec",
    "ParticlesSpec",
    "PunchSpec",
    "RunSpec",
    "key",
    "markdown",
]

#: Section name → (spec class, whether the section is required, what it describes).
SECTIONS: dict[str, tuple[type, bool, str]] = {
    "case": (CaseSpec, True, "identity of the case"),
    "materials": (MaterialSpec, True, "one table per material: `[materials.NAME]`"),
    "contact_laws": (ContactLawsSpec, False, "friction and restitution"),
    "box": (BoxSpec, True, "the box and its walls"),
    "particles": (ParticlesSpec, True, "the particles"),
    "lattice": (LatticeSpec, False, "the Bravais lattice of `particles.initial = 'lattice'`"),
    "punch": (
        PunchSpec,
        False,
        "the driven, heated punch (omit the section, or enabled = false, for none)",
    ),
    "air": (AirSpec, False, "the surrounding air"),
    "mechanics": (MechanicsSpec, False, "NSCD time stepping and contact solver"),
    "detection": (DetectionSpec, False, "contact detection"),
    "heat": (HeatSpec, False, "thermal model (read by the thermal stage)"),
    "run": (RunSpec, False, "the run"),
    "output": (OutputSpec, False, "what a run writes"),
    "compare": (CompareSpec, False, "the DEM–FEM comparison: FEM mesh, homogenisation, tolerances"),
}


def markdown() -> str:
    """The case-file reference (``docs/cases.md``), generated from the schema."""
    lines = [
        "# Case files",
        "",
        "A case is a TOML file (`cases/*.toml`; `demfem list` lists the bundled ones).",
        "Every key is validated on loading; an unknown key or a wrong type is an error naming",
        "the key. Values are SI. **Temperatures are given in °C**, under keys ending in",
        "`_celsius`; the loader converts them to K once. `demfem run CASE --set key=value`",
        "overrides any key through the same path (`--set particles.count=200`,",
        "`--set punch.temperature_celsius=800`, `--set 'box.size=[0.1, 0.2]'`).",
        "The run directory keeps `case.toml`, the case as resolved (every default filled in,",
        "after overrides).",
        "",
        "Geometry: the box is [0, size] per axis; the vertical axis is the last one (y in 2D,",
        "z in 3D) and gravity points down it.",
        "",
        "*Generated from `cases/schema.py`: `python -m cases.schema > docs/cases.md`.*",
        "",
    ]
    for section, (spec, required, what) in SECTIONS.items():
        header = "[materials.NAME]" if section == "materials" else f"[{section}]"
        lines += [f"## `{header}` — {what}{' (required)' if required else ''}", ""]
        lines += [
            "| key | unit (in the file) | default | check | meaning |",
            "|---|---|---|---|---|",
        ]
        for f in fields(spec):
            unit = "°C" if f.metadata.get("celsius") else f.metadata["unit"]
            check = f.metadata["check"]
            check_cell = check_text(check)
            lines.append(
                f"| `{file_key(f)}` | {unit} | {describe_default(f)} | {check_cell} | {f.metadata['doc']} |"
            )
        if section == "contact_laws":
            lines += ["", "Each `[[contact_laws.pair]]` table:", ""]
            lines += ["| key | unit | default | check | meaning |", "|---|---|---|---|---|"]
            for f in fields(PairSpec):
                lines.append(
                    f"| `{f.name}` | {f.metadata['unit']} | {describe_default(f)} |"
                    f" {check_text(f.metadata['check'])} | {f.metadata['doc']} |"
                )
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    print(markdown())
