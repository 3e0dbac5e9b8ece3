"""Clean tables (issue 17, "What must show that it works"): every CSV a run and a comparison
write, read with the csv module alone, holds only numbers in its numeric columns and no
repeated column name; the FEM's time series plays on the DEM's frames in ParaView.

The directory is the flagship's smoke comparison (tests/conftest.py: a DEM run with
punching and heating, then the FEM), so steps.csv has its punch columns and its text
column, and heat.csv its ledger and probe columns.
"""

from __future__ import annotations

import csv
import math
import re
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: The columns that hold words, not numbers (docs/state-format.md, steps.csv: `phase`).
TEXT_COLUMNS = {"steps.csv": {"phase"}}


@pytest.fixture(scope="module")
def run(smoke_comparison) -> Path:
    return smoke_comparison[2]


def _number(text: str) -> bool:
    try:
        value = float(text)
    except ValueError:
        return False
    return math.isfinite(value)


def test_every_csv_holds_numbers_under_unique_names(run):
    tables = sorted(run.rglob("*.csv"))
    assert {table.name for table in tables} >= {"heat.csv", "steps.csv"}
    for table in tables:
        with open(table, newline="", encoding="utf-8") as handle:
            header, *rows = list(csv.reader(handle))
        assert rows, table
        assert len(set(header)) == len(header), (table.name, header)
        assert all(len(row) == len(header) for row in rows), table.name
        text = TEXT_COLUMNS.get(table.name, set())
        for index, name in enumerate(header):
            cells = [row[index] for row in rows]
            if name in text:
                assert not any(_number(cell) for cell in cells), (table.name, name)
                continue
            # A numeric column: every cell a finite number (no 'np.float64(…)', no 'nan',
            # no empty cell in a run that has a punch and a heating).
            bad = [cell for cell in cells if not _number(cell)]
            assert not bad, (table.name, name, bad[:3])


def test_every_steps_column_has_its_unit_documented(run):
    # steps.csv carries no units line (plain CSV readers); its units are the table of
    # docs/state-format.md, which must name every column the run wrote.
    with open(run / "steps.csv", newline="", encoding="utf-8") as handle:
        header = next(csv.reader(handle))
    text = (ROOT / "docs" / "state-format.md").read_text(encoding="utf-8")
    section = text.split("## `steps.csv`", 1)[1].split("\n## ", 1)[0]
    documented = set(re.findall(r"^\| `(\w+)` \|", section, flags=re.MULTILINE))
    assert set(header) <= documented, set(header) - documented


def _pvd_times(path: Path) -> list[float]:
    return [float(d.get("timestep")) for d in ElementTree.parse(path).getroot().iter("DataSet")]


def test_the_fem_series_times_are_the_particles_frames_exactly(run):
    # ParaView (and pyvista's PVDReader) match time steps exactly: a FEM output 1e-14 s
    # after the particles' frame is a separate step, and at the frame's time the FEM
    # shows its previous output (14 of the flagship's 25 outputs, when the series was
    # written at freeze + heating time). So the FEM's times are the DEM's frames bit for bit.
    frames = set(_pvd_times(run / "vtk" / "particles.pvd"))
    fem = _pvd_times(run / "fem" / "fem.pvd")
    assert len(fem) == 5  # 0, 5, …, 20 s of heating
    assert [t for t in fem if t not in frames] == []


def test_every_heat_column_has_its_unit_documented(run):
    # heat.csv's units are docs/state-format.md's table too: each column the run wrote is
    # a row of it, literally or as one of its patterns (reservoir_<wall>, T_<probe>).
    with open(run / "heat.csv", newline="", encoding="utf-8") as handle:
        header = next(csv.reader(handle))
    text = (ROOT / "docs" / "state-format.md").read_text(encoding="utf-8")
    section = text.split("## `heat.csv`", 1)[1].split("\n## ", 1)[0]
    rows = [line.split(" | ")[0] for line in section.splitlines() if line.startswith("| `")]
    names = {name for row in rows for name in re.findall(r"`([\w<>]+)`", row)}
    patterns = [re.escape(n).replace("<wall>", r"\w+").replace("<probe>", r"\w+") for n in names]
    undocumented = [c for c in header if not any(re.fullmatch(p, c) for p in patterns)]
    assert not undocumented, undocumented
