"""The import graph: no cycle between the workbench's packages, the case layer at the
bottom, and every choice list of the schema tied to the names the modules implement.

The graph is read from the source (ast), every ``import`` and ``from … import`` at module
level and inside functions alike (a function-level import is a dependency too, only a
later one), so a cycle hidden behind a deferred import fails here as well.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("cases", "dem", "fem_reference", "coupling")


def _imports(path: Path) -> set[str]:
    """Top-level packages of PACKAGES imported anywhere in ``path``."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        found |= {name.split(".")[0] for name in names} & set(PACKAGES)
    return found


def package_graph() -> dict[str, dict[str, list[str]]]:
    """package -> imported package -> the files importing it (relative paths)."""
    graph: dict[str, dict[str, list[str]]] = {package: {} for package in PACKAGES}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            for other in _imports(path) - {package}:
                graph[package].setdefault(other, []).append(str(path.relative_to(ROOT)))
    return graph


def find_cycle(graph: dict[str, dict]) -> list[str] | None:
    """A cycle of ``graph`` as a list of nodes (first = last), or None (depth-first)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for other in sorted(graph.get(node, {})):
            if state.get(other) == 1:
                return path[path.index(other) :] + [other]
            if other not in state and (cycle := visit(other)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_cycle_finder_finds_a_cycle_and_only_a_cycle():
    # The test's own twin: a graph with a cycle two levels deep, and the same without it.
    assert find_cycle({"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b": 1}, "b": {"c": 1}, "c": {}}) is None


def test_no_import_cycle_between_the_packages():
    graph = package_graph()
    cycle = find_cycle(graph)
    if cycle:
        edges = [
            f"{a} -> {b}: {', '.join(graph[a][b][:3])}"
            for a, b in zip(cycle, cycle[1:], strict=False)
        ]
        pytest.fail("import cycle " + " -> ".join(cycle) + "\n" + "\n".join(edges))


def module_graph(packages: tuple[str, ...]) -> dict[str, set[str]]:
    """module -> the modules of ``packages`` it imports at module level (the imports run
    when it is imported). ``from package import name`` is an edge to ``package.name`` when
    that is a module (a submodule, not the package's ``__init__``)."""
    files = {}
    for package in packages:
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        targets: set[str] = set()
        for node in ast.parse(path.read_text(encoding="utf-8")).body:
            if isinstance(node, ast.Import):
                targets |= {alias.name for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                for alias in node.names:
                    sub = f"{node.module}.{alias.name}"
                    targets.add(sub if sub in files else node.module)
        graph[name] = {target for target in targets if target in files and target != name}
    return graph


def test_no_module_level_import_cycle_in_the_case_layer_and_the_dem():
    # Within a package too: a module-level cycle makes the import order matter (a name
    # missing from a half-imported module).
    graph = module_graph(("cases", "dem"))
    assert find_cycle({name: dict.fromkeys(targets) for name, targets in graph.items()}) is None


def test_the_case_layer_imports_no_other_package():
    # cases/ is the bottom: the errors (cases.errors) and the lattice geometry the loader
    # needs (cases.lattice) live there, so loading a case never imports the DEM.
    assert package_graph()["cases"] == {}


def test_loading_a_case_imports_neither_the_dem_nor_numba():
    code = (
        "import sys; from cases import CASES_DIR, load_case; import cases.errors; "
        "load_case(CASES_DIR / 'lattice_2d.toml'); "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dem', 'numba', "
        "'fem_reference', 'coupling')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "[]"


def test_the_errors_have_one_home():
    import cases.errors
    import dem.errors

    for name in cases.errors.__all__:
        assert getattr(dem.errors, name) is getattr(cases.errors, name), name


def _choices(spec, name: str) -> tuple:
    """The values the schema's ``one_of`` check of key ``name`` of ``spec`` accepts, read
    from the check's own wording (``one of 'a', 'b'``) and confirmed by its test."""
    check = next(f for f in fields(spec) if f.name == name).metadata["check"]
    assert check.text.startswith("one of ")
    choices = ast.literal_eval("(" + check.text[len("one of ") :] + ",)")
    assert all(check(value) is None for value in choices)
    return choices


def test_every_choice_list_is_the_modules_own():
    from cases.schema import HeatSpec
    from dem.air import CORRELATIONS
    from dem.conductance import LAW_NAMES
    from dem.thermal import INTEGRATORS

    assert _choices(HeatSpec, "conductance") == LAW_NAMES
    assert _choices(HeatSpec, "convection") == CORRELATIONS
    assert _choices(HeatSpec, "integrator") == INTEGRATORS
