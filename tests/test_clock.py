"""One clock (issue 17; docs/state-format.md, One clock): every file of a run gives its times
on the run's simulated time, and the start of the heating window is recorded.

The smoke comparison of the flagship (tests/conftest.py: the committed bed, whose clock
starts at 0.201 s, 20 s of heating, outputs every 5 s) is read back file by file with
plain readers — csv, xml, h5py, json —, never with the code that wrote the files, and the
times are checked to agree. The committed bed makes the test able to fail: the heat
model's own clock starts at 0 when the run starts, 0.201 s behind the run's, so a file
written on it (heat.csv before this test) is 0.201 s off.
"""

from __future__ import annotations

import csv
import json
import re
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import h5py
import numpy as np
import pytest

#: The comparison's FEM series adds the heating time to the freeze's time (coupling/compare.py),
#: which rounds the sum differently from the DEM's clock by a few ulp of 20 s; 1e-9 s is far
#: below the 1 ms mechanical step, so a file on another clock (0.201 s off) cannot pass.
ROUND_OFF = 1e-9


@pytest.fixture(scope="module")
def run(smoke_comparison) -> Path:
    return smoke_comparison[2]


def _column(path: Path, name: str, kind=float) -> list:
    with open(path, newline="", encoding="utf-8") as file:
        return [kind(row[name]) for row in csv.DictReader(file)]


def _pvd_times(path: Path) -> list[tuple[float, str]]:
    root = ElementTree.parse(path).getroot()
    return [(float(d.get("timestep")), d.get("file")) for d in root.iter("DataSet")]


def _state_time(path: Path) -> tuple[float, int, float | None]:
    with h5py.File(path, "r") as file:
        start = file["extra/heating_start"][()] if "extra/heating_start" in file else None
        return float(file["scene/time"][()]), int(file["scene/step"][()]), start


def test_every_file_of_a_run_is_on_the_run_clock(run):
    heat_times = _column(run / "heat.csv", "time")
    assert len(heat_times) == 5  # 0, 5, …, 20 s of heating
    start = heat_times[0]
    # The committed bed starts at 0.201 s and the punch comes to rest a few tenths later;
    # the heating window is 20 s long in 5 s outputs (heat.output_interval), to round-off.
    assert 0.201 < start < 2.0
    np.testing.assert_allclose(np.diff(heat_times), 5.0, rtol=0, atol=ROUND_OFF)

    # steps.csv: the run's time after each step; it runs up to the freeze, where the heating
    # window starts (the last mechanical step).
    step_times = dict(zip(_column(run / "steps.csv", "step", int),
                          _column(run / "steps.csv", "time"), strict=True))  # fmt: skip
    assert max(step_times.values()) == start

    # The particles' frames: one at every heat output, at exactly heat.csv's time (both are
    # the scene's clock, written with repr).
    frames = [t for t, _ in _pvd_times(run / "vtk" / "particles.pvd")]
    assert all(t in frames for t in heat_times)
    assert frames[0] == pytest.approx(0.201, abs=ROUND_OFF)  # the bed's clock goes on

    # The FEM's series: one output at each of the DEM's.
    fem = [t for t, _ in _pvd_times(run / "fem" / "fem.pvd")]
    np.testing.assert_allclose(fem, heat_times, rtol=0, atol=ROUND_OFF)

    # The state files: heat_NNNN.h5 at heat.csv's times with the window's start recorded;
    # state_NNNNNN.h5 of a mechanical step at that step's steps.csv time, with the window's
    # start once it has started.
    heat_states = sorted((run / "state").glob("heat_*.h5"))
    assert len(heat_states) == len(heat_times)
    for path, expected in zip(heat_states, heat_times, strict=True):
        time, _, heating_start = _state_time(path)
        assert time == expected and heating_start == start
    mechanical = 0
    for path in sorted((run / "state").glob("state_*.h5")):
        time, step, heating_start = _state_time(path)
        if heating_start is None:  # written before the heating window
            assert int(re.fullmatch(r"state_(\d+)\.h5", path.name).group(1)) == step
            assert time == step_times.get(step, frames[0]) and time < start
            mechanical += 1
        else:  # the freeze's frame, or the final one after the heating
            assert heating_start == start and time in (start, heat_times[-1])
    assert mechanical >= 3  # the first frame and one every output.every = 100 steps

    # metrics.json: its times, less the window's start, are heat.csv's.
    metrics = json.loads((run / "metrics.json").read_text())
    derived = np.array(heat_times) - metrics.get("heating_start", start)
    if "heating_start" in metrics:
        np.testing.assert_allclose(metrics["times"], heat_times, rtol=0, atol=ROUND_OFF)
    else:  # the derived axis: time since heating start
        np.testing.assert_allclose(metrics["times"], derived, rtol=0, atol=ROUND_OFF)
    per_time = [row["time"] for row in metrics["per_time"]]
    assert per_time == metrics["times"]

    # The run log: the freeze at the window's start, on the same clock.
    log = (run / "run.log").read_text()
    frozen = re.search(r"mechanics frozen at t = ([0-9.]+) s", log)
    assert frozen is not None and float(frozen.group(1)) == pytest.approx(start, abs=5e-4)


def test_metrics_json_is_on_the_run_clock_with_the_heating_start(run):
    heat_times = _column(run / "heat.csv", "time")
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["heating_start"] == heat_times[0]
    np.testing.assert_allclose(metrics["times"], heat_times, rtol=0, atol=0)
