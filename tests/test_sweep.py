"""The sweep machinery (coupling.sweep): the same table in process and on a Dask cluster,
resume after an interruption, failed points recorded, bad study files refused.

The points are a cheap study function written into the test's folder (a file the workers
import by path), so these tests exercise the machinery, not the physics.
"""

from __future__ import annotations

import csv
import json
import os
import textwrap

import pytest

from coupling.sweep import load_study, main, read_table, run_sweep, table_units
from dem.errors import EXIT_INPUT_ERROR, EXIT_RUN_FAILED, InputError

POINTS = '''
import os
import time
from pathlib import Path

def square(settings, case, out):
    """x² · scale; raises for x = fail; logs each call (pid, x, y) to calls.log beside it."""
    with open(Path(__file__).with_name("calls.log"), "a") as log:
        log.write(f"{os.getpid()} {settings['x']} {settings['y']}\\n")
    if settings["x"] == settings.get("fail"):
        raise ValueError(f"x = {settings['x']} is the failing value")
    marker = Path(__file__).with_name("interrupt")  # Ctrl-C at this x, while the file is there
    if marker.exists() and settings["x"] == int(marker.read_text()):
        raise KeyboardInterrupt
    time.sleep(settings.get("sleep", 0.0))
    return {"value": settings["x"] ** 2 * settings["scale"], "pair": [settings["x"], settings["y"]]}


def numpy_point(settings, case, out):
    """What a study function computing with numpy returns: numpy scalars, a units table."""
    import numpy as np
    x = np.float64(settings["x"])
    return {
        "error": x / 3.0, "count": np.int64(7), "converged": np.bool_(True),
        "nan": np.float64("nan"), "profile": np.linspace(0.0, 1.0, 3),
        "units": {"error": "1 (relative)", "time": "s", "count": "count"},
    }
'''


def study_file(folder, fixed: str = "", name: str = "toy"):
    (folder / "points.py").write_text(POINTS)
    path = folder / "study.toml"
    path.write_text(
        textwrap.dedent(f"""
        [study]
        name = "{name}"
        kind = "function"
        function = "points.py:square"
        metrics = ["value", "pair.-1"]
        [fixed]
        scale = 2.0
        {fixed}
        [parameters]
        x = [1, 2, 3, 4]
        y = {{ start = 0.1, stop = 10.0, num = 3, spacing = "log" }}
        """)
    )
    return path


def calls(folder) -> list[tuple[int, int, float]]:
    log = folder / "calls.log"
    if not log.exists():
        return []
    return [
        (int(p), int(x), float(y))
        for p, x, y in (line.split() for line in log.read_text().splitlines())
    ]


def without_timing(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in row.items() if k != "elapsed"} for row in rows]


def test_the_study_file_makes_the_cartesian_product_with_stable_ids(tmp_path):
    study = load_study(study_file(tmp_path))
    # 4 values of x times the log grid 0.1, 1, 10 (12 significant digits: exactly 1.0).
    assert [(p.varied["x"], p.varied["y"]) for p in study.points] == [
        (x, y) for x in (1, 2, 3, 4) for y in (0.1, 1.0, 10.0)
    ]
    assert all(p.settings["scale"] == 2.0 for p in study.points)
    # The id is a function of the settings alone: the same file elsewhere gives the same
    # ids; a changed fixed value changes every one.
    other = tmp_path / "elsewhere"
    other.mkdir()
    assert [p.id for p in load_study(study_file(other)).points] == [p.id for p in study.points]
    changed = load_study(study_file(other, fixed="offset = 1"))
    assert not {p.id for p in changed.points} & {p.id for p in study.points}
    assert len({p.id for p in study.points}) == 12


def test_a_local_dask_cluster_gives_the_table_of_the_in_process_run(tmp_path):
    from dask.distributed import LocalCluster

    path = study_file(tmp_path)
    local = run_sweep(path, tmp_path / "in_process", workers=1, echo=lambda line: None)
    assert local.done == 12 and local.failed == 0
    expected = read_table(tmp_path / "in_process" / "results.csv")
    # The values are x²·scale, computed here, not by the sweep.
    assert [float(row["value"]) for row in expected] == [
        2.0 * x * x for x in (1, 2, 3, 4) for _ in range(3)
    ]
    (tmp_path / "calls.log").unlink()
    cluster = LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    )
    try:
        remote = run_sweep(path, tmp_path / "dask", scheduler=cluster.scheduler_address,
                           echo=lambda line: None)  # fmt: skip
    finally:
        cluster.close()
    assert remote.done == 12
    assert without_timing(read_table(tmp_path / "dask" / "results.csv")) == without_timing(expected)
    # The points ran in the two worker processes, not here.
    pids = {pid for pid, _, _ in calls(tmp_path)}
    assert os.getpid() not in pids and len(pids) == 2
    # The default path: run_sweep's own local cluster of 2 workers, started and stopped.
    (tmp_path / "calls.log").unlink()
    own = run_sweep(path, tmp_path / "own", workers=2, echo=lambda line: None)
    assert own.done == 12
    assert without_timing(read_table(tmp_path / "own" / "results.csv")) == without_timing(expected)
    assert os.getpid() not in {pid for pid, _, _ in calls(tmp_path)}


def test_an_interrupted_sweep_resumes_computing_only_the_missing_points(tmp_path):
    path = study_file(tmp_path)
    out = tmp_path / "out"
    (tmp_path / "interrupt").write_text("3")  # Ctrl-C during the first point with x = 3
    with pytest.raises(KeyboardInterrupt):
        run_sweep(path, out, workers=1, echo=lambda line: None)
    # The six points before it were written as they ended; nothing of the interrupted one.
    assert len(list((out / "points").glob("*.json"))) == 6
    rows = read_table(out / "results.csv")
    assert [row["status"] for row in rows] == ["done"] * 6 + ["todo"] * 6
    assert len(calls(tmp_path)) == 7
    (tmp_path / "interrupt").unlink()
    summary = run_sweep(path, out, workers=1, echo=lambda line: None)
    assert (summary.skipped, summary.done, summary.failed) == (6, 6, 0)
    # Only the six missing points ran again, from the interrupted one on.
    assert [(x, y) for _, x, y in calls(tmp_path)[7:]] == [
        (x, y) for x in (3, 4) for y in (0.1, 1.0, 10.0)
    ]
    rows = read_table(out / "results.csv")
    assert [row["status"] for row in rows] == ["done"] * 12
    assert [float(row["value"]) for row in rows] == [
        2.0 * x * x for x in (1, 2, 3, 4) for _ in range(3)
    ]


def test_max_points_and_removed_files_recompute_only_what_is_missing(tmp_path):
    path = study_file(tmp_path)
    out = tmp_path / "out"
    first = run_sweep(path, out, workers=1, max_points=5, echo=lambda line: None)
    assert (first.done, first.not_run) == (5, 7)
    assert len(calls(tmp_path)) == 5
    second = run_sweep(path, out, workers=1, echo=lambda line: None)
    assert (second.skipped, second.done) == (5, 7)
    done_calls = calls(tmp_path)
    assert len(done_calls) == 12  # every point computed exactly once over the two runs
    assert len({(x, y) for _, x, y in done_calls}) == 12
    # Remove two points' files: only those two are computed again, the table is whole.
    ids = [p.id for p in load_study(path).points]
    for gone in (ids[2], ids[9]):
        (out / "points" / f"{gone}.json").unlink()
    third = run_sweep(path, out, workers=1, echo=lambda line: None)
    assert (third.skipped, third.done) == (10, 2)
    assert [(x, y) for _, x, y in calls(tmp_path)[12:]] == [(1, 10.0), (4, 0.1)]
    rows = read_table(out / "results.csv")
    assert [row["status"] for row in rows] == ["done"] * 12
    assert [float(row["value"]) for row in rows] == [
        2.0 * x * x for x in (1, 2, 3, 4) for _ in range(3)
    ]


def test_a_failing_point_is_recorded_and_the_others_complete(tmp_path, capsys):
    path = study_file(tmp_path, fixed="fail = 2")
    out = tmp_path / "out"
    assert main([str(path), "--workers", "1", "--out", str(out)]) == EXIT_RUN_FAILED
    rows = read_table(out / "results.csv")
    failed = [row for row in rows if row["status"] == "failed"]
    assert [row["x"] for row in failed] == ["2", "2", "2"]
    assert all(row["failure"] == "ValueError: x = 2 is the failing value" for row in failed)
    assert sum(row["status"] == "done" for row in rows) == 9
    record = json.loads((out / "points" / f"{failed[0]['id']}.json").read_text())
    assert record["status"] == "failed" and "raise ValueError" in record["traceback"]
    assert "3 points failed" in capsys.readouterr().err
    # A rerun retries the failed points only.
    before = len(calls(tmp_path))
    run_sweep(path, out, workers=1, echo=lambda line: None)
    assert [x for _, x, _ in calls(tmp_path)[before:]] == [2, 2, 2]


BAD = [
    ("[study]\nname = 'x'\nkind = 'run'\ncase = 'punch_2d'\nmetrics = ['a']\ncolour = 1\n", "study.colour"),
    ("[study]\nname = 'x'\nkind = 'walk'\ncase = 'punch_2d'\nmetrics = ['a']\n", "study.kind"),
    ("[study]\nname = 'x'\nkind = 'run'\nmetrics = ['a']\n", "study.case"),
    ("[study]\nname = 'x'\nkind = 'run'\ncase = 'no_such_case'\nmetrics = ['a']\n", "study.case"),
    ("[study]\nname = 'x'\nkind = 'run'\ncase = 'punch_2d'\n", "study.metrics"),
    ("[study]\nname = 'x'\nkind = 'run'\ncase = 'punch_2d'\nmetrics = ['a']\n"
     "[parameters]\n'heat.conductnce' = ['hertz']\n", "heat.conductnce"),
    ("[study]\nname = 'x'\nkind = 'run'\ncase = 'punch_2d'\nmetrics = ['a']\n"
     "[parameters]\n'heat.conductance' = ['hertz', 'magic']\n", "heat.conductance"),
    ("[study]\nname = 'x'\nkind = 'run'\ncase = 'punch_2d'\nmetrics = ['a']\n"
     "[parameters]\n'case.seed' = { start = 1, stop = 3 }\n", "parameters.case.seed"),
    ("[study]\nname = 'x'\nkind = 'run'\ncase = 'punch_2d'\nmetrics = ['a']\n"
     "[parameters]\n'case.seed' = 4\n", "parameters.case.seed"),
    ("[study]\nname = 'x'\nkind = 'run'\ncase = 'punch_2d'\nmetrics = ['a']\n"
     "[zip]\n'case.seed' = [1, 2]\n'particles.count' = [100]\n", "zip"),
    ("[study]\nname = 'x'\nkind = 'function'\nfunction = 'points.py:nothing'\nmetrics = ['a']\n",
     "study.function"),
    ("[study]\nname = 'x'\nkind = 'run'\ncase = 'punch_2d'\nmetrics = ['a']\n[extra]\n", "extra"),
    ("[study\n", "study.toml"),
]  # fmt: skip


@pytest.mark.parametrize(("text", "field"), BAD)
def test_a_bad_study_file_is_an_input_error_naming_the_key(tmp_path, capsys, text, field):
    (tmp_path / "points.py").write_text(POINTS)
    path = tmp_path / "study.toml"
    path.write_text(text)
    with pytest.raises(InputError) as caught:
        load_study(path)
    assert caught.value.field.endswith(field)
    assert main([str(path), "--workers", "1", "--out", str(tmp_path / "out")]) == EXIT_INPUT_ERROR
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and field in error and "Traceback" not in error
    assert not (tmp_path / "out").exists()  # refused before anything is written


def test_zipped_keys_vary_together_as_one_factor(tmp_path):
    (tmp_path / "points.py").write_text(POINTS)
    path = tmp_path / "study.toml"
    path.write_text(
        '[study]\nname = "zipped"\nkind = "function"\nfunction = "points.py:square"\n'
        'metrics = ["value"]\n[fixed]\nscale = 1.0\n'
        "[parameters]\ny = [0.5, 2.0]\n[zip]\nx = [1, 2, 3]\nz = [10, 20, 30]\n"
    )
    study = load_study(path)
    # 2 values of y times the 3 zipped (x, z) pairs, not 2·3·3.
    assert [(p.varied["y"], p.varied["x"], p.varied["z"]) for p in study.points] == [
        (y, x, 10 * x) for y in (0.5, 2.0) for x in (1, 2, 3)
    ]
    run_sweep(study, tmp_path / "out", workers=1, echo=lambda line: None)
    header = (tmp_path / "out" / "results.csv").read_text().splitlines()[0]
    assert header == "id,status,y,x,z,value,elapsed [s],failure"


def test_every_cell_of_results_csv_is_a_plain_number_or_text_under_a_unique_name(tmp_path):
    # The biot_chain table: `np.float64(...)` strings in the cells (repr of numpy
    # scalars) and the column `error` twice (the metric and the failure message).
    (tmp_path / "points.py").write_text(POINTS)
    path = tmp_path / "study.toml"
    path.write_text(
        '[study]\nname = "numbers"\nkind = "function"\nfunction = "points.py:numpy_point"\n'
        'metrics = ["error", "count", "converged", "nan", "profile", "missing"]\n'
        "[parameters]\nx = [1, 2]\n"
    )
    run_sweep(path, tmp_path / "out", workers=1, echo=lambda line: None)
    with open(tmp_path / "out" / "results.csv", newline="") as handle:
        rows = list(csv.reader(handle))
    header, body = rows[0], rows[1:]
    assert len(set(header)) == len(header)  # no repeated column name
    assert header == ["id", "status", "x", "error [1]", "count [count]", "converged", "nan",
                      "profile", "missing", "elapsed [s]", "failure"]  # fmt: skip
    columns = dict(zip(header, zip(*body, strict=True), strict=True))
    for name in ["x", "error [1]", "count [count]", "nan", "elapsed [s]"]:
        for cell in columns[name]:
            float(cell)  # only numbers (nan is a number to every CSV reader)
    assert all("np." not in cell for row in body for cell in row)
    assert [float(c) for c in columns["error [1]"]] == [1 / 3, 2 / 3]  # shortest round trip
    assert columns["count [count]"] == ("7", "7") and columns["converged"] == ("true", "true")
    assert json.loads(columns["profile"][0]) == [0.0, 0.5, 1.0]
    assert columns["missing"] == ("", "") and columns["failure"] == ("", "")
    # read_table keys the rows by the names without units; table_units gives them.
    assert read_table(tmp_path / "out" / "results.csv")[0]["error"] == repr(1 / 3)
    assert table_units(tmp_path / "out" / "results.csv") == {
        "error": "1", "count": "count", "elapsed": "s"
    }  # fmt: skip


@pytest.mark.parametrize("metric", ["status", "failure", "x"])
def test_a_metric_named_like_another_column_is_refused(tmp_path, metric):
    (tmp_path / "points.py").write_text(POINTS)
    path = tmp_path / "study.toml"
    path.write_text(
        '[study]\nname = "clash"\nkind = "function"\nfunction = "points.py:square"\n'
        f'metrics = ["value", "{metric}"]\n[parameters]\nx = [1, 2]\n'
    )
    with pytest.raises(InputError) as caught:
        load_study(path)
    assert caught.value.field == "study.metrics" and caught.value.value == metric


def test_run_results_carry_their_units():
    from coupling.sweep import RUN_UNITS, metric_unit

    results = {"units": RUN_UNITS}
    assert metric_unit(results, "heat.punch_heat_flow") == "W"
    assert metric_unit(results, "heat.T_axis_1d") == "K"
    assert metric_unit(results, "heat.stored") == "J"
    assert metric_unit(results, "theta.axis_1d") == "1"
    assert metric_unit(results, "phases.punching.wall_time") == "s"
    assert metric_unit(results, "phases.punching.steps") == "count"
    assert metric_unit(results, "nowhere") is None


def test_out_that_is_a_file_or_cannot_be_made_is_one_line_naming_it(tmp_path, capsys):
    # Issue 14, finding 9: `demfem sweep --out FILE` was a NotADirectoryError traceback.
    from coupling.cli import main as demfem

    path = study_file(tmp_path)
    afile = tmp_path / "afile"
    afile.write_text("precious")
    for out in (afile, afile / "below", "/proc/no/such/place", tmp_path / "nul\x00byte"):
        assert demfem(["sweep", str(path), "--workers", "1", "--out", str(out)]) == 3
        error = capsys.readouterr().err
        assert error.count("\n") == 1 and error.startswith("demfem: error: --out = "), error
        assert "Traceback" not in error
    assert afile.read_text() == "precious"
    assert calls(tmp_path) == []  # refused before any point ran


def test_a_write_that_fails_mid_sweep_is_one_line_and_keeps_the_points(
    tmp_path, capsys, monkeypatch
):
    from coupling import sweep_table
    from coupling.cli import main as demfem

    path = study_file(tmp_path)
    out = tmp_path / "out"
    real = sweep_table.write_text
    points = []

    def full_disk(target, text):
        if target.suffix == ".json":
            if len(points) == 1:  # the second point's JSON meets a full disk
                raise OSError(28, "No space left on device")
            points.append(target)
        real(target, text)

    monkeypatch.setattr(sweep_table, "write_text", full_disk)
    code = demfem(["sweep", str(path), "--workers", "1", "--out", str(out)])
    monkeypatch.undo()
    error = capsys.readouterr().err
    assert code == EXIT_RUN_FAILED and error.count("\n") == 1, error
    assert "No space left on device" in error and ".json" in error
    assert len(list((out / "points").glob("*.json"))) == 1  # the first point's; resumable
    summary = run_sweep(path, out, workers=1, echo=lambda line: None)
    assert (summary.skipped, summary.done) == (1, 11)


def test_a_grid_too_large_for_memory_is_refused_before_it_is_built(tmp_path, monkeypatch):
    # Issue 14, finding 6: a grid of 1e9 points failed with a MemoryError.
    from coupling import sweep_study

    (tmp_path / "points.py").write_text(POINTS)
    path = tmp_path / "study.toml"

    def study(num: int) -> None:
        path.write_text(
            '[study]\nname = "big"\nkind = "function"\nfunction = "points.py:square"\n'
            'metrics = ["value"]\n[fixed]\nscale = 1.0\n[parameters]\ny = [1, 2]\n'
            f"x = {{ start = 0, stop = 1, num = {num} }}\n"
        )

    def built(*args):
        raise AssertionError("a grid was built before its size was checked")

    with monkeypatch.context() as patch:
        patch.setattr(sweep_study, "_values", built)
        study(10**12)
        with pytest.raises(InputError) as caught:
            load_study(path)
    assert caught.value.field == "parameters.x" and "2e+12 grid points" in str(caught.value)
    # Twenty grids of 2⁶³ points: an integer count no float holds (was an OverflowError).
    path.write_text(
        '[study]\nname = "big"\nkind = "function"\nfunction = "points.py:square"\n'
        'metrics = ["value"]\n[parameters]\n'
        + "".join(f"g{k} = {{ start = 0, stop = 1, num = {2**63 - 1} }}\n" for k in range(20))
    )
    with pytest.raises(InputError, match="inf grid points"):
        load_study(path)
    # The estimate is the points × POINT_BYTES against the memory available: 1 MiB holds
    # 256 points of 4 KiB; 2 × 100 points fit, 2 × 200 do not.
    monkeypatch.setattr("cases.budget.available_memory", lambda: 2**20)
    study(100)
    assert len(load_study(path).points) == 200
    study(200)
    with pytest.raises(InputError, match="400 grid points need about 1.56 MiB"):
        load_study(path)


@pytest.mark.parametrize(
    ("entry", "field"),
    [
        ('name = "../escaped"', "study.name"),
        ('name = "/tmp/absolute"', "study.name"),
        ('name = "new\\nline"', "study.name"),
        ('name = "a\\\\b"', "study.name"),
        ('name = ".."', "study.name"),
        ('[parameters]\n"a\\nb" = [1]', 'parameters."a\\nb"'),
        ('[parameters]\n"a b" = [1]', 'parameters."a b"'),
        ("[parameters]\nx = { start = nan, stop = 1, num = 3 }", "parameters.x"),
        ("[parameters]\nx = { start = 0, stop = inf, num = 3 }", "parameters.x"),
        ("[parameters]\nx = []", "parameters.x"),
        ('["odd\\nsection"]\na = 1', '"odd\\nsection"'),
    ],
)
def test_bad_names_keys_and_grids_are_one_line_naming_the_field(tmp_path, entry, field):
    (tmp_path / "points.py").write_text(POINTS)
    path = tmp_path / "study.toml"
    name = "" if entry.startswith("name") else 'name = "ok"\n'
    study, _, tables = entry.partition("\n[") if not entry.startswith("name") else (entry, "", "")
    if entry.startswith("["):
        study, tables = "", entry
    path.write_text(
        f'[study]\n{name}{study if entry.startswith("name") else ""}\nkind = "function"\n'
        f'function = "points.py:square"\nmetrics = ["value"]\n{tables}\n'
    )
    with pytest.raises(InputError) as caught:
        load_study(path)
    assert caught.value.field == field and "\n" not in str(caught.value)


def test_a_value_becomes_one_line_of_toml_that_reads_back_the_same():
    # The overrides were written by tomli_w: a table value came out as "[v]\na = 1", whose
    # text after the first "=" is "1", so a point's case got 1 for a table; lists spanned
    # several lines.
    import datetime
    import math
    import tomllib

    from coupling.sweep import Point

    values = [1, -2.5, 1e300, True, "quote \" and\nnewline é", [1, [2, 3.5]], [],
              {"a": 1, "b c": [True, "x"]}, datetime.date(1979, 5, 27),
              datetime.time(7, 32), math.inf]  # fmt: skip
    point = Point("id", 0, {}, {f"k{i}": v for i, v in enumerate(values)})
    for override, value in zip(point.overrides(), values, strict=True):
        text = override.partition("=")[2]
        assert "\n" not in text
        assert tomllib.loads(f"v = {text}")["v"] == value
    nan = Point("id", 0, {}, {"k": math.nan}).overrides()[0]
    assert math.isnan(tomllib.loads(f"v = {nan.partition('=')[2]}")["v"])


def test_toml_dates_are_values_like_any_other(tmp_path):
    # A TOML date in [parameters] raised TypeError in the point's id (json.dumps).
    (tmp_path / "points.py").write_text(POINTS)
    path = tmp_path / "study.toml"
    path.write_text(
        '[study]\nname = "dates"\nkind = "function"\nfunction = "points.py:square"\n'
        'metrics = ["value"]\n[fixed]\nscale = 1.0\nx = 2\n'
        "[parameters]\ny = [1979-05-27, 1979-05-28]\n"
    )
    study = load_study(path)
    assert len({p.id for p in study.points}) == 2
    assert [p.id for p in load_study(path).points] == [p.id for p in study.points]


def test_a_bad_scheduler_or_too_many_workers_is_one_line(tmp_path, capsys):
    # `--scheduler nonsense` was a ValueError traceback, an address where nothing listens
    # an OSError traceback after 30 s; `--workers 1000000` would start a million processes.
    import dask

    path = study_file(tmp_path)
    for option in (["--scheduler", "nonsense"], ["--scheduler", "tcp://:x"],
                   ["--workers", str(10**6)]):  # fmt: skip
        out = tmp_path / "out"
        assert main([str(path), *option, "--out", str(out)]) == EXIT_INPUT_ERROR
        error = capsys.readouterr().err
        assert error.count("\n") == 1 and f"{option[0]} = " in error, error
        assert not out.exists()  # refused before anything is written
    # Port 1 on this host: nothing listens (connect timeout shortened for the test).
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        code = main([str(path), "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path / "o")])
    error = capsys.readouterr().err
    assert code == EXIT_INPUT_ERROR and error.count("\n") == 1 and "cannot connect" in error
    assert calls(tmp_path) == []
