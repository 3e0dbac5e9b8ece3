"""benchmarks/bench_nscd.py times the sweeps from outside: the step's own report, no kernel
swapped at run time (issue 13: no monkeypatching of library code)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from test_nscd_solver import pile

from dem._kernels import gauss_seidel
from dem.detection import Detector
from dem.nscd import NscdParameters, nscd_step

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))


def test_a_step_reports_the_time_of_its_sweeps():
    scene = pile(3, 30, seed=2)
    params = NscdParameters(dt=1e-3, alert_distance=1e-4, tolerance=1e-300, max_iterations=40)
    detector = Detector(3, scene.box, 1e-4, 5e-4)
    for _ in range(20):  # the pile falls onto the floor: contacts, then 40 sweeps a step
        started = time.perf_counter()
        report = nscd_step(scene, detector, params)
        elapsed = time.perf_counter() - started
        # The sweeps are part of the step, so their time is within the step's.
        assert 0.0 <= report.sweep_time <= elapsed
        assert report.sweep_cpu_time >= 0.0
        if report.solved == 0:
            assert report.iterations == 0
    assert report.solved > 0 and report.iterations == 40 and report.sweep_time > 0.0


def test_sweep_cost_measures_without_swapping_the_kernel():
    import bench_nscd

    kernel = gauss_seidel.sweep_until_change
    scene = pile(2, 40, seed=1)
    wall, cpu, contacts = bench_nscd.sweep_cost(scene, repeats=3, sweeps=20)
    assert gauss_seidel.sweep_until_change is kernel
    assert contacts > 0
    # A contact-sweep is a few tens of ns of arithmetic; anything from 1 ns to 0.1 ms a
    # contact-sweep is a measurement (the machine is shared), zero or NaN is not.
    assert np.isfinite(wall) and 1.0 < wall < 1e5
    assert np.isfinite(cpu) and 0.0 <= cpu < 1e5
