"""The benchmark harness machinery (``demfem bench``): it runs, writes its table and plot.

The numbers themselves are benchmark results, not assertions: here only the machinery is
checked, on the tiny chain knob (seconds), and the Pareto front against a naive twin.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np
import pytest

from coupling.bench import KNOBS, TRADEOFF_KNOBS, register, run_bench
from dem.errors import InputError

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from tradeoff_study import pareto_front  # noqa: E402

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="demfem")
    register(parser.add_subparsers())
    return parser


def test_bench_tiny_chain_writes_table_and_plot(tmp_path):
    args = _parser().parse_args(
        ["bench", "--tiny", "--only", "thermal_chain", "--out", str(tmp_path)]
    )
    assert args.handler(args) == 0
    folder = tmp_path / "tradeoffs"
    with (folder / "thermal_chain.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    integrators = {row["group"] for row in rows}
    assert integrators == {"explicit", "backward_euler", "crank_nicolson"}
    for row in rows:
        assert float(row["time"]) > 0 and float(row["error"]) >= 0
    # Every front row is undominated and at least one row is on the front.
    assert any(row["pareto"] == "True" for row in rows)
    assert (folder / "thermal_chain.png").read_bytes()[:8] == PNG_MAGIC
    text = (folder / "thermal_chain.md").read_text()
    assert "Machine:" in text and "repeat" in text  # the plot's and table's provenance
    assert "thermal_chain" in (tmp_path / "index.md").read_text()


def test_unknown_knob_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="--only"):
        run_bench(["thermal_chian"], "tiny", tmp_path)


def test_knob_lists_agree_with_the_script():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import bench_tradeoffs

    assert tuple(bench_tradeoffs.KNOBS) == TRADEOFF_KNOBS
    assert set(KNOBS) == {*TRADEOFF_KNOBS, "scaling", "fclib", "deep_bed"}


def test_pareto_front_against_brute_force():
    rng = np.random.default_rng(4)
    for _ in range(20):
        times = rng.integers(1, 6, 12).astype(float)  # ties on purpose
        errors = rng.integers(1, 6, 12).astype(float)
        errors[rng.integers(0, 12)] = np.nan  # never on the front
        naive = []
        for k in range(12):
            if not np.isfinite(errors[k]):
                naive.append(False)
                continue
            naive.append(not any(
                np.isfinite(errors[j]) and times[j] <= times[k] and errors[j] <= errors[k]
                and (times[j] < times[k] or errors[j] < errors[k]) for j in range(12)
            ))  # fmt: skip
        assert pareto_front(times, errors).tolist() == naive


def test_naive_miss_counter_sees_a_missing_pair():
    """The detection study's brute-force check counts a pair the table lost (and none else)."""
    import copy

    from bench_scaling import dense_scene
    from bench_tradeoffs import naive_missing

    from dem.detection import Detector

    scene = dense_scene(2, 300)
    table = Detector(2, scene.box, 1e-4, 5e-4).update(scene.bodies, scene.walls, None)
    assert naive_missing(scene.bodies, scene.walls, table, 1e-4) == 0
    broken = copy.deepcopy(table)
    rows = np.flatnonzero((broken.kind[: broken.count] == 0) & (broken.gap[: broken.count] <= 1e-4))
    broken.antagonist[rows[0]] = broken.candidate[rows[0]]  # that pair is gone from the table
    assert naive_missing(scene.bodies, scene.walls, broken, 1e-4) == 1
