"""The Python API (coupling.api): docs/api.md's example runs as written; cases by name
with dict overrides and the smoke size; the install the suite ran with is the declared one."""

from __future__ import annotations

import csv
import re
import tomllib
from pathlib import Path

import pytest

from cases import CASES_DIR
from cases import load_case as load_case_file
from coupling import api
from dem.errors import InputError

ROOT = Path(__file__).resolve().parents[1]


def test_the_worked_example_of_docs_api_md_runs(tmp_path, monkeypatch, capsys):
    text = (ROOT / "docs" / "api.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.DOTALL)
    assert len(blocks) == 1
    monkeypatch.chdir(tmp_path)
    exec(compile(blocks[0], "docs/api.md", "exec"), {})  # its own asserts check the physics
    out = capsys.readouterr().out
    assert "τ = " in out and "lattice: relative L2" in out
    assert (tmp_path / "runs" / "two_spheres" / "heat.csv").is_file()
    assert (tmp_path / "runs" / "lattice" / "metrics.json").is_file()
    # Every CSV the two runs wrote: unique column names, and a column with one number in
    # it holds only numbers (or nothing): what pandas and the csv module read as numbers.
    tables = sorted((tmp_path / "runs").rglob("*.csv"))
    assert {t.name for t in tables} >= {"heat.csv", "steps.csv"}
    for table in tables:
        with open(table, newline="", encoding="utf-8") as handle:
            header, *rows = list(csv.reader(handle))
        assert len(set(header)) == len(header), (table, header)
        columns = list(zip(*rows, strict=True)) if rows else [()] * len(header)
        for column, cells in zip(header, columns, strict=True):
            numbers = [_is_number(cell) for cell in cells if cell != ""]
            assert all(numbers) or not any(numbers), (table, column, cells[:3])


def test_a_case_by_name_with_dict_overrides_and_smoke_is_the_command_lines_case():
    by_api = api.load_case("punch_2d", {"particles": {"count": 200}, "output.vtu": False},
                           smoke=True)  # fmt: skip
    smoke = list(load_case_file(CASES_DIR / "punch_2d.toml").case.smoke)
    by_cli = load_case_file(
        CASES_DIR / "punch_2d.toml", [*smoke, "particles.count=200", "output.vtu=false"]
    )
    assert by_api == by_cli
    assert by_api.heat.duration == 20.0  # the smoke size's
    assert api.load_case(CASES_DIR / "two_spheres.toml") == api.load_case("two_spheres")


def test_bad_names_and_overrides_are_input_errors_naming_them():
    with pytest.raises(InputError) as caught:
        api.load_case("no_such_case")
    assert caught.value.field == "case" and "two_spheres" in str(caught.value)
    with pytest.raises(InputError) as caught:
        api.load_case("two_spheres", {"heat.duraton": 5.0})
    assert "heat.duraton" in caught.value.field
    with pytest.raises(InputError) as caught:
        api.load_case("two_spheres", {"heat.duration": object()})
    assert caught.value.field == "heat.duration"


def test_open_run_refuses_a_folder_that_is_not_a_run(tmp_path):
    with pytest.raises(InputError, match="not a run directory"):
        api.open_run(tmp_path)


def test_every_dependency_is_pinned_in_constraints_at_its_lower_bound():
    # pyproject's lower bounds are the versions the suite ran with, and constraints.txt
    # is that tested set: the two must not drift apart.
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, version = line.split("==")
            pins[canonicalize_name(name)] = version
    for text in [*project["dependencies"], *project["optional-dependencies"]["test"]]:
        requirement = Requirement(text)
        lower = [s.version for s in requirement.specifier if s.operator == ">="]
        assert lower == [pins[canonicalize_name(requirement.name)]], text
    # pyproject's comment says the CI job runs the suite at those bounds: .ci/run runs
    # tasks.sh's test task, whose set-up installs with the constraints file.
    assert "./tasks.sh test" in (ROOT / ".ci" / "run").read_text()
    assert "-c constraints.txt" in (ROOT / "tasks.sh").read_text()


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def test_the_package_docstring_names_modules_that_exist():
    # Issue 17: coupling/__init__.py said homogenisation, comparison, reports and sweeps
    # "are built here next" long after they were. Every module it names must exist, and it
    # must not promise anything for later.
    import coupling

    named = set(re.findall(r":mod:`coupling\.(\w+)`", coupling.__doc__))
    assert {"api", "cli", "compare", "report", "sweep"} <= named
    for name in named:
        assert (ROOT / "coupling" / f"{name}.py").is_file(), name
    assert "next" not in coupling.__doc__ and "Today" not in coupling.__doc__
