"""Fixtures shared by several test modules."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def smoke_comparison(tmp_path_factory):
    """The smoke comparison of the flagship, run once for the session: the committed bed
    (1000 particles), the case's smoke size (20 s of heating), DEM then FEM, through
    :func:`coupling.compare.compare` with a run directory. Returns (case, result, path).
    Tests may add files to the directory (the report) but must not change what is there."""
    from cases import CASES_DIR, load_case
    from coupling.compare import compare
    from dem.rundir import RunDirectory

    flagship = CASES_DIR / "punch_2d.toml"
    case = load_case(flagship, load_case(flagship).case.smoke)
    run_dir = RunDirectory(tmp_path_factory.mktemp("smoke-comparison") / "run", case)
    try:
        result = compare(case, run_dir)
    finally:
        run_dir.close()
    return case, result, run_dir.path
