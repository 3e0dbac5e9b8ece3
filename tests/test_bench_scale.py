"""benchmarks/bench_scale.py: the widened deposition keeps the bed's depth, and its
summary's per contact-sweep cost is the plain ratio of the recorded series."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))


def test_the_widened_box_keeps_the_particles_per_floor_area():
    import bench_scale

    for count in (1000, 10_000):
        case = bench_scale.scale_case("widened", count)
        width, depth, height = case.box.size
        # Same count per floor area as punch_3d (2000 in 0.05 × 0.05 m), same height, so
        # the settled bed is as deep at every N. Tolerance: the size is written with 5
        # decimals (m), 0.5e-5 of a 0.035 m width is 1.4e-4 an axis, 2.9e-4 on the area.
        assert count / (width * depth) == pytest.approx(2000 / 0.05**2, rel=5e-4)
        assert height == 0.12 and case.particles.count == count


def test_summary_against_a_hand_count():
    import bench_scale

    series = {
        "wall": [0.1, 0.3], "cpu": [0.2, 0.4], "sweeps": [10, 6000], "solved": [100, 50],
        "candidates": [150, 80], "sweep_wall": [1e-4, 6e-3], "sweep_cpu": [2e-4, 9e-3],
        "violation": [0.0, 0.02],
        "converged": [True, False],
    }  # fmt: skip
    summary = bench_scale.summarise(series, cap=6000)
    work = 10 * 100 + 6000 * 50  # contact-sweeps, counted by hand
    assert summary["sweep kernel wall [ns/contact-sweep]"] == pytest.approx(6.1e-3 / work * 1e9)
    assert summary["sweep kernel CPU [ns/contact-sweep]"] == pytest.approx(9.2e-3 / work * 1e9)
    assert summary["at cap"] == 1 and summary["unconverged"] == 1
    assert summary["sweeps/step mean"] == 3005.0
    assert summary["max violation [m/s]"] == 0.02


def test_a_small_deposition_records_its_steps(tmp_path):
    import bench_scale

    # 400 spheres: the smallest widened box (0.022 m) that still holds punch_3d's 0.016 m
    # punch, which the case validates even though the deposition does not use it.
    record = bench_scale.run_one("widened", 400, 15, math.inf, tmp_path)
    saved = json.loads((tmp_path / "scale_widened_400.json").read_text("utf-8"))
    assert saved["steps"] == record["steps"] == 15
    sweeps = np.asarray(saved["series"]["sweeps"])
    assert saved["sweeps/step mean"] == pytest.approx(sweeps.mean())
    # The kernel's time is part of each step's, so its share is within [0, 1].
    assert 0.0 <= saved["sweep kernel share of step CPU"] <= 1.0 + 1e-9
    assert saved["peak RSS [MB]"] > saved["rss after import [MB]"] * 0.5


def test_the_probe_scenes_number_their_lattice_as_the_deposition_and_shuffle_it():
    import bench_scale

    wide = bench_scale.probe_scene("wide", 11 * 36, shuffle=False)
    position = wide.bodies.position
    assert position.shape == (11 * 36, 3)
    # x fastest, then y, then the layers along z (loose_packing's numbering).
    assert position[1, 0] > position[0, 0] and position[1, 2] == position[0, 2]
    assert np.all(np.diff(position[:, 2]) >= 0.0)
    assert np.unique(position[:, 2]).size == bench_scale.PROBE_LAYERS
    # Lattice neighbours overlap (every contact loaded): spacing below the diameter.
    spacing = position[1, 0] - position[0, 0]
    assert spacing < 2.0 * wide.bodies.radius[0]
    shuffled = bench_scale.probe_scene("wide", 11 * 36, shuffle=True).bodies.position
    assert not np.array_equal(shuffled, position)
    assert np.array_equal(np.unique(shuffled, axis=0), np.unique(position, axis=0))


def test_the_probe_times_both_orders_on_the_same_contacts():
    import bench_scale

    rows = bench_scale.probe([216], repeats=1)
    assert len(rows) == 3 * 2  # cube, wide, wide shuffled; table and Morton rows
    for first, second in zip(rows[::2], rows[1::2], strict=True):
        assert first["rows"] == "table" and second["rows"].startswith("Morton")
        assert first["solved"] == second["solved"] > 216  # both solve the same table
        assert first["ns CPU/contact-sweep (median)"] > 0.0


def test_the_kernel_replay_times_four_variants_that_agree_within_an_order():
    import bench_scale

    rows = bench_scale.kernel_replay([400], 20, [0, 1], repeats=1)
    assert len(rows) == 2 * 4  # the warm solve and the 1 × 1 cold one; 4 variants each
    assert {(r["order"], r["layout"]) for r in rows} == {
        ("table", "in place"), ("table", "compact"), ("Morton", "relabelled"),
        ("Morton", "compact"),
    }  # fmt: skip
    for row in rows:
        assert row["solved"] > 100 and row["ns CPU/contact-sweep (median)"] > 0.0
        # The compact layout sweeps the same contacts in the same order as the standard
        # arrays; its products by 1/w for the divisions differ by an ulp an update, and
        # 50 sweeps of a dense bed amplify that (a few contacts near the stick/slip edge
        # may flip): 1e-6 is far below the solver tolerance 1e-4, far above the ulps.
        assert row["impulses: max rel. diff from its order's standard"] < 1e-6
        if row["layout"] in ("in place", "relabelled"):  # a variant against itself
            assert row["impulses: max rel. diff from its order's standard"] == 0.0
