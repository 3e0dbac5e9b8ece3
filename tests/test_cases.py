"""Case files: loading, defaults, overrides, °C→K conversion, round trip, rejection of bad input."""

from __future__ import annotations

import dataclasses
import json
import re
import tomllib
from dataclasses import fields

import pytest

from cases import CASES_DIR, case_path, list_cases, load_case, parse_case, write_case
from cases.schema import CELSIUS_TO_KELVIN, SECTIONS, file_key, markdown
from dem.errors import InputError

FLAGSHIP = CASES_DIR / "punch_2d.toml"


def test_bundled_cases_load_and_are_listed():
    names = {path.stem for path in list_cases()}
    assert {"punch_2d", "punch_3d"} <= names
    for path in list_cases():
        case = load_case(path)
        assert case.case.name == path.stem


def test_flagship_holds_the_design_numbers():
    # DESIGN.md, "The flagship case (punch_2d)": the table's values, typed in once here.
    case = load_case(FLAGSHIP)
    steel = case.materials["steel"]
    assert (steel.density, steel.young_modulus, steel.poisson_ratio) == (7800.0, 210e9, 0.3)
    assert (steel.heat_capacity, steel.conductivity, steel.emissivity) == (460.0, 45.0, 0.6)
    assert case.dim == 2 and case.particles.count == 1000
    assert (case.particles.radius_min, case.particles.radius_max) == (1e-3, 2e-3)
    assert case.box.size == (0.12, 0.15)
    assert case.contact_laws.friction == 0.3 and case.contact_laws.restitution == 0.0
    assert (case.punch.width, case.punch.height, case.punch.speed) == (0.03, 0.02, 0.01)
    assert case.punch.indentation == 2e-3
    assert (case.mechanics.dt, case.mechanics.theta, case.mechanics.gravity) == (1e-3, 0.5, 9.81)
    assert case.heat.conductance == "hertz" and case.heat.convection == "ozisik"
    assert case.heat.radiation is False and case.heat.duration == 120.0
    assert case.air.velocity == 0.0


def test_temperatures_are_converted_once_to_kelvin():
    case = load_case(FLAGSHIP)
    # The file gives °C; the typed case holds K; the resolved tables keep the file's °C.
    assert case.punch.temperature == 1000.0 + CELSIUS_TO_KELVIN
    assert case.particles.temperature == 20.0 + CELSIUS_TO_KELVIN
    assert case.resolved["punch"]["temperature_celsius"] == 1000.0


def test_defaults_are_filled_and_derived_defaults_computed():
    text = FLAGSHIP.read_text().replace("alert_distance = 1.0e-4", "").replace("skin = 5.0e-4", "")
    case = parse_case(text)
    assert case.detection.alert_distance == pytest.approx(
        0.1 * case.particles.radius_min, rel=1e-15
    )
    assert case.detection.skin == pytest.approx(0.5 * case.particles.radius_min, rel=1e-15)
    assert case.output.every == 100 and case.run.deterministic is False


def test_overrides_use_the_file_path_and_are_validated():
    case = load_case(
        FLAGSHIP,
        [
            "particles.initial=loose",
            "particles.count=200",
            "punch.temperature_celsius=800",
            "box.size=[0.1, 0.2]",
        ],
    )
    assert case.particles.count == 200
    assert case.punch.temperature == 800.0 + CELSIUS_TO_KELVIN
    assert case.box.size == (0.1, 0.2)
    case = load_case(FLAGSHIP, ["heat.convection=constant"])  # a bare word is a string
    assert case.heat.convection == "constant"
    with pytest.raises(InputError, match="particles.count"):
        load_case(FLAGSHIP, ["particles.count=-5"])
    with pytest.raises(InputError, match="particles.colour"):
        load_case(FLAGSHIP, ["particles.colour=3"])
    with pytest.raises(InputError, match="--set"):
        load_case(FLAGSHIP, ["particles.count"])


def test_write_load_override_write_round_trips(tmp_path):
    case = load_case(
        FLAGSHIP, ["particles.initial=loose", "particles.count=321", "mechanics.theta=0.75"]
    )
    first = tmp_path / "first.toml"
    write_case(case, first)
    again = load_case(first)
    assert again == case
    for section in SECTIONS:
        if section not in ("materials",):
            assert getattr(again, section) == getattr(case, section)
    assert again.materials == case.materials
    # Overriding the written file and writing again changes exactly the overridden key.
    second = tmp_path / "second.toml"
    write_case(load_case(first, ["punch.speed=0.02"]), second)
    a, b = tomllib.loads(first.read_text()), tomllib.loads(second.read_text())
    assert b["punch"].pop("speed") == 0.02 and a["punch"].pop("speed") == 0.01
    assert a == b


def test_case_path_finds_bundled_cases_by_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert case_path("punch_2d") == FLAGSHIP
    assert case_path("cases/punch_2d.toml") == FLAGSHIP
    # A directory named like a bundled case (`--out chain` made one) is not the case: it
    # was, and `demfem run chain` then failed with IsADirectoryError.
    (tmp_path / "chain").mkdir()
    assert case_path("chain") == CASES_DIR / "chain.toml"
    assert load_case(case_path("chain")).case.name == "chain"


def test_docs_cases_md_is_the_generated_reference():
    # docs/cases.md is generated from the schema; a key added without regenerating fails here.
    docs = (CASES_DIR.parent / "docs" / "cases.md").read_text()
    assert docs.strip() == markdown().strip()
    for spec, _, _ in SECTIONS.values():
        for f in fields(spec):
            assert f"`{file_key(f)}`" in docs


def flagship_with(old: str, new: str) -> str:
    text = FLAGSHIP.read_text()
    assert old in text, old  # the edit must hit the file, or the test proves nothing
    return text.replace(old, new, 1)


BAD_CASES = [
    # (edit of the flagship text, field named in the message, words of the reason)
    (("radius_min = 1.0e-3", "radius_min = -1.0e-3"), "particles.radius_min", "> 0"),
    (("radius_min = 1.0e-3", "radius_min = 3.0e-3"), "particles.radius_min", "radius_max"),
    (("density = 7800.0", "density = 0.0"), "materials.steel.density", "> 0"),
    (("young_modulus = 210.0e9", "young_modulus = -1.0"), "materials.steel.young_modulus", "> 0"),
    (("dt = 1.0e-3", "dt = 0.0"), "mechanics.dt", "> 0"),
    (("dt = 1.0e-3", "dt = nan"), "mechanics.dt", "finite"),
    (("gravity = 9.81", "gravity = inf"), "mechanics.gravity", "finite"),
    (("friction = 0.3", "friction = -0.1"), "contact_laws.friction", ">= 0"),
    (("count = 1000", "count = 1000.5"), "particles.count", "integer"),
    (("count = 1000", 'count = "many"'), "particles.count", "integer"),
    (("theta = 0.5", "theta = 0.2"), "mechanics.theta", "[0.5, 1.0]"),
    (("[box]", "[box]\ncolour = 1"), "box.colour", "unknown key"),
    (("[box]", "[boxes]\nx = 1\n[box]"), "boxes", "unknown section"),
    (("temperature_celsius = 1000.0", "temperature = 1000.0"), "punch.temperature", "_celsius"),
    (("size = [0.12, 0.15]", "size = [0.12]"), "box.size", "2 components"),
    (('shape = "rectangle"', 'shape = "cylinder"'), "punch.shape", "case.dim = 2"),
    (
        (
            'material = "steel"\ntemperature_celsius = 20.0\n\n[particles]',
            'material = "wood"\n[particles]',
        ),
        "box.material",
        "no such material",
    ),  # fmt: skip
    (("dim = 2", "dim = 4"), "case.dim", "one of 2, 3"),
    (("[case]", "[case"), "punch_2d.toml", "not valid TOML"),
]


@pytest.mark.parametrize(("edit", "field_name", "reason"), BAD_CASES, ids=[b[1] for b in BAD_CASES])
def test_bad_case_values_name_the_field(edit, field_name, reason):
    with pytest.raises(InputError) as caught:
        parse_case(flagship_with(*edit), name="punch_2d.toml")
    message = str(caught.value)
    assert field_name in message and reason in message, message
    assert "\n" not in message


# ------------------------------------------------------------------ malformed case files
def edited(name: str, *edits: tuple[str, str]) -> str:
    """A bundled case's text with each (old, new) edit applied once; every edit must hit."""
    text = (CASES_DIR / f"{name}.toml").read_text()
    for old, new in edits:
        assert old in text, old  # the edit must hit the file, or the test proves nothing
        text = text.replace(old, new, 1)
    return text


MALFORMED = [
    # (id, case file text or a special path, text the one line must hold)
    ("typo", edited("punch_2d", ("count = 1000", "cuont = 1000")),
     "particles.cuont = 1000: unknown key; known: initial, positions"),
    ("wrong type", edited("punch_2d", ("radius_max = 2.0e-3", 'radius_max = "2 mm"')),
     "particles.radius_max = '2 mm': must be a number"),
    ("missing required", edited("punch_2d", ("count = 1000\n", "")),
     "particles.count = 'missing': this key is required"),
    ("missing section", re.sub(r"\[box\].*?(?=\[particles\])", "", edited("punch_2d"), flags=re.S),
     "[box] = 'missing': this section is required"),
    ("R_min > R_max", edited("punch_2d", ("radius_min = 1.0e-3", "radius_min = 3.0e-3")),
     "particles.radius_min = 0.003: must not exceed particles.radius_max = 0.002"),
    ("too many particles",
     edited("punch_2d", ('initial = "packed"', 'initial = "loose"'), ("count = 1000", "count = 5000")),
     "particles.count = 5000: more particles than fit in the box"),
    ("too many lattice rows", edited("lattice_2d", ("rows = 0 ", "rows = 100 ")),
     "lattice.rows = 100: more rows than fit"),
    ("lattice kind of the other dimension", edited("lattice_2d", ('kind = "square"', 'kind = "cubic"')),
     "lattice.kind = 'cubic': does not fit case.dim = 2"),
    ("lattice H given twice",
     edited("lattice_2d",
            ('conductance = "constant"', 'conductance = "constant"\nconstant_conductance = 5e-3')),
     "heat.constant_conductance = 0.005: is set by lattice.conductivity"),
    ("radii of the wrong length",
     edited("two_spheres", ("radii = [2.0e-3, 1.5e-3]", "radii = [2e-3, 1e-3, 1e-3]")),
     "particles.radii = [0.002, 0.001, 0.001]: must hold 1 or 2 values"),
    ("point of the wrong dimension", edited("two_spheres", ("[0.0515, 0.05]]", "[0.0515, 0.05, 0.0]]")),
     "particles.positions = [[0.048, 0.05], [0.0515, 0.05, 0.0]]: every point must have 2 components"),
    ("unknown hot wall", edited("chain", ('hot_walls = ["left"]', 'hot_walls = ["middle"]')),
     "box.hot_walls = 'middle': no such wall"),
    ("lattice count given", edited("lattice_2d", ('initial = "lattice"', 'initial = "lattice"\ncount = 5')),
     "particles.count = 5: follows from the lattice"),
    ("list without positions",
     edited("two_spheres", ("positions = [[0.048, 0.05], [0.0515, 0.05]]", ""),
            ("temperatures_celsius = [100.0, 20.0]", "")),
     "particles.positions = []: required when particles.initial = 'list'"),
    ("bad TOML", edited("punch_2d", ("[case]", "[case")), "not valid TOML"),
    ("missing file", "<missing>", "cannot read the case file (FileNotFoundError"),
    ("directory", "<directory>", "cannot read the case file (IsADirectoryError"),
    ("not text", "<binary>", "cannot read the case file (UnicodeDecodeError"),
]  # fmt: skip


@pytest.mark.parametrize(
    ("text", "expected"), [m[1:] for m in MALFORMED], ids=[m[0] for m in MALFORMED]
)
def test_malformed_case_files_give_one_line_naming_the_key_and_exit_code_3(
    text, expected, tmp_path, capsys
):
    from coupling.cli import main
    from dem.errors import EXIT_INPUT_ERROR

    path = tmp_path / "case.toml"
    if text == "<missing>":
        path = tmp_path / "no_such_case.toml"
    elif text == "<directory>":
        path = tmp_path / "folder.toml"
        path.mkdir()
    elif text == "<binary>":
        path.write_bytes(b"\xff\xfe[case]\x00")
    else:
        path.write_text(text, encoding="utf-8")
    code = main(["run", str(path), "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == EXIT_INPUT_ERROR, err
    lines = err.strip().splitlines()
    # One line, no traceback: `demfem: error: <key> = <value>: <what is wrong>`.
    assert len(lines) == 1 and lines[0].startswith("demfem: error: "), err
    assert "Traceback" not in err
    assert expected in lines[0], lines[0]
    assert not (tmp_path / "run").exists()  # refused before anything is written


@pytest.mark.parametrize("path", list_cases(), ids=lambda p: p.stem)
def test_every_bundled_case_round_trips_through_its_resolved_file(path, tmp_path):
    # The resolved file holds every key, derived ones included (a lattice's count and radii,
    # a list's); loading it gives the same case, and the same scene inputs.
    case = load_case(path)
    written = tmp_path / "resolved.toml"
    write_case(case, written)
    again = load_case(written)
    assert again == case
    assert again.particles == case.particles and again.lattice == case.lattice
    assert again.box == case.box and again.heat == case.heat


# ------------------------------------------------------------------ the sweep options
def test_sweep_keys_default_to_the_solvers_defaults_and_are_validated():
    # The schema copies the choice list and the defaults (cases/ imports nothing of dem):
    # tie both to dem.nscd, so that a new order or a changed default there fails here.
    from dataclasses import fields as dataclass_fields

    from cases.schema import SWEEP_ORDERS as SCHEMA_ORDERS
    from cases.schema import MechanicsSpec
    from dem.nscd import SWEEP_ORDERS, NscdParameters

    assert SCHEMA_ORDERS == SWEEP_ORDERS
    check = next(f for f in dataclass_fields(MechanicsSpec) if f.name == "sweep_order")
    assert check.metadata["check"].text == "one of " + ", ".join(map(repr, SWEEP_ORDERS))
    solver = {f.name: f.default for f in dataclass_fields(NscdParameters)}
    mechanics = load_case(FLAGSHIP).mechanics
    assert mechanics.sweep_order == solver["sweep_order"] == "table"
    assert mechanics.symmetric_sweep is solver["symmetric"] is False
    assert mechanics.relaxation == solver["relaxation"] == 1.0
    assert mechanics.parallel_sweep is solver["parallel"] is False
    given = load_case(
        FLAGSHIP,
        ["mechanics.sweep_order=upward", "mechanics.symmetric_sweep=true",
         "mechanics.relaxation=1.3", "mechanics.parallel_sweep=true"],
    ).mechanics  # fmt: skip
    assert (given.sweep_order, given.symmetric_sweep) == ("upward", True)
    assert (given.relaxation, given.parallel_sweep) == (1.3, True)
    for override, reason in (
        ("mechanics.sweep_order=sideways", "one of 'table', 'upward', 'downward'"),
        ("mechanics.relaxation=2.0", "in (0, 2)"),
        ("mechanics.relaxation=0", "in (0, 2)"),
        ("mechanics.symmetric_sweep=1", "true or false"),
        ("mechanics.parallel_sweep=yes", "true or false"),
    ):
        with pytest.raises(InputError, match=re.escape(reason)) as caught:
            load_case(FLAGSHIP, [override])
        assert override.partition("=")[0] in str(caught.value)


def test_every_solver_key_reaches_the_solver_of_the_run():
    # A key the schema accepts but the run does not pass on would be silently ignored:
    # set each one away from its default and read it back from the simulation's solver.
    from dem.build import build_scene
    from dem.run.simulation import Simulation

    overrides = {
        "mechanics.sweep_order=upward": ("sweep_order", "upward"),
        "mechanics.symmetric_sweep=true": ("symmetric", True),
        "mechanics.relaxation=1.3": ("relaxation", 1.3),
        "mechanics.parallel_sweep=true": ("parallel", True),
        "mechanics.finisher=active_set": ("finisher", "active_set"),
        "mechanics.finisher_sweeps=7": ("finisher_sweeps", 7),
        "mechanics.finisher_iterations=3": ("finisher_iterations", 3),
        "mechanics.tolerance=3e-4": ("tolerance", 3e-4),
        "mechanics.max_iterations=123": ("max_iterations", 123),
        "mechanics.overlap_correction=0.1": ("overlap_correction", 0.1),
    }
    case = load_case(FLAGSHIP, ["heat.enabled=false", *overrides])
    parameters = Simulation(case, build_scene(case)).parameters
    for override, (name, value) in overrides.items():
        assert getattr(parameters, name) == value, override


# ------------------------------------------------------------------ punch.pressure
PUNCH_3D = CASES_DIR / "punch_3d.toml"


@pytest.mark.parametrize(
    ("shape", "extra", "area"),
    [
        # The face areas typed in from the geometry: π r² of the 20 mm cylinder, w × d of a
        # 20 × 10 mm box, w² of a box whose depth is 0 (= width).
        ("cylinder", [], 3.141592653589793 * 0.01**2),
        ("box", ["punch.depth=0.01"], 0.02 * 0.01),
        ("box", [], 0.02 * 0.02),
    ],
)
def test_punch_pressure_becomes_the_force_on_the_face(shape, extra, area, tmp_path):
    base = ["punch.drive=force", "punch.width=0.02", f"punch.shape={shape}", *extra]
    case = load_case(PUNCH_3D, [*base, "punch.pressure=2.5e4"])
    assert case.punch.force == pytest.approx(2.5e4 * area, rel=1e-12)  # round-off only
    # The resolved case holds both, consistent, and reads back to the same case.
    written = tmp_path / "resolved.toml"
    write_case(case, written)
    assert load_case(written) == case and load_case(written).punch.force == case.punch.force
    # The force the rest of the code reads is the one given directly (pressure 0).
    direct = load_case(PUNCH_3D, [*base, f"punch.force={case.punch.force!r}"])
    assert direct.punch == dataclasses.replace(case.punch, pressure=0.0)


@pytest.mark.parametrize(
    ("case_path_", "overrides", "names"),
    [
        (PUNCH_3D, ["punch.drive=force", "punch.force=2.0", "punch.pressure=1e4"],
         ("punch.force", "punch.pressure")),
        (PUNCH_3D, ["punch.pressure=1e4"], ("punch.pressure", "punch.drive = 'force'")),
        (FLAGSHIP, ["punch.drive=force", "punch.pressure=1e4"], ("punch.pressure", "2D")),
        (PUNCH_3D, ["punch.drive=force", "punch.pressure=-1"], ("punch.pressure", ">= 0")),
    ],
    ids=["both", "velocity drive", "2D", "negative"],
)  # fmt: skip
def test_punch_pressure_is_refused_where_it_cannot_mean_one_force(case_path_, overrides, names):
    with pytest.raises(InputError) as caught:
        load_case(case_path_, overrides)
    message = str(caught.value)
    assert all(name in message for name in names), message
    assert "\n" not in message


# ------------------------------------------------------------------ case.name
BAD_NAMES = ["../../escaped", "/tmp/abs", "a/b", "a\\b", "..", ".", ".hidden", "", "nul\0byte"]


@pytest.mark.parametrize("name", BAD_NAMES)
def test_a_case_name_that_is_not_a_plain_name_is_refused_on_loading(name):
    # Refused by the loader (before any command makes a directory), one line naming the key
    # and the value, by the rule the run directory applies: both give the same message.
    from dem.rundir import check_name as rundir_check

    with pytest.raises(InputError) as caught:
        # A JSON string is a TOML basic string (the NUL as \u0000).
        load_case(FLAGSHIP, [f"case.name={json.dumps(name)}"])
    assert caught.value.field == "case.name" and caught.value.value == name
    assert str(caught.value).startswith(f"case.name = {name!r}: ")
    assert "\n" not in str(caught.value).replace(repr(name), "")
    with pytest.raises(InputError) as by_rundir:
        rundir_check("case.name", name)
    assert str(by_rundir.value) == str(caught.value)


def test_plain_case_names_pass_both_checks():
    from cases.names import check_name
    from dem.rundir import check_name as rundir_check

    for name in ("punch_2d", "a.b", "x..y", "name with spaces", "été"):
        assert check_name("case.name", name) == rundir_check("case.name", name) == name
        assert load_case(FLAGSHIP, [f'case.name="{name}"']).case.name == name


# ------------------------------------------------------------------ the schema's modules
def test_the_schema_split_keeps_its_import_paths_and_its_size():
    # Issue 13: cases/schema.py (716 lines) split into the key DSL (cases.keys), the scene's
    # sections (cases.spec_scene) and the run's (cases.spec_run); the loader's value checks
    # into cases.values. What others import from the old homes is the same object there.
    import importlib
    import inspect

    import cases.loader
    import cases.schema

    old_schema = ["CELSIUS_TO_KELVIN", "SECTIONS", "SWEEP_ORDERS", "celsius", "kelvin", "key",
                  "file_key", "markdown", "CompareSpec", "HeatSpec", "MechanicsSpec", "PunchSpec",
                  "PairSpec", "MaterialSpec", "REQUIRED", "Check", "between", "one_of"]  # fmt: skip
    for name in old_schema:
        assert hasattr(cases.schema, name), name
    assert cases.loader.MAGNITUDE == 1e50 and "MAGNITUDE" in cases.loader.__all__
    for module_name in ("keys", "spec_scene", "spec_run", "schema", "values", "names", "loader"):
        module = importlib.import_module(f"cases.{module_name}")
        assert module.__doc__ and module.__all__, module_name
        for name in module.__all__:
            assert hasattr(module, name), f"cases.{module_name}.{name}"
        assert len(inspect.getsource(module).splitlines()) < 600, module_name
    for spec, _, _ in cases.schema.SECTIONS.values():
        home = importlib.import_module(spec.__module__)
        assert getattr(cases.schema, spec.__name__) is getattr(home, spec.__name__)
