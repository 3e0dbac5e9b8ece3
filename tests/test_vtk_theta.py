"""θ on the particle VTUs of a heated run (issue 17, "Both models in ParaView"): the point
field ``theta`` = (T − T_0)/(T_hot − T_0), read back with meshio and checked against the
same VTU's ``temperature`` and the case's T_0 and T_hot (not against the writer's code)."""

from __future__ import annotations

import xml.etree.ElementTree as ElementTree

import meshio
import numpy as np

from cases import CASES_DIR, load_case
from dem.build import build_scene
from dem.run.writers import FrameWriter
from dem.rundir import RunDirectory


def _frames(pvd):
    root = ElementTree.parse(pvd).getroot()
    return [pvd.parent / d.get("file") for d in root.iter("DataSet")]


def test_the_particles_of_a_heated_run_carry_theta(smoke_comparison):
    case, _, path = smoke_comparison
    cold, hot = case.particles.temperature, case.punch.temperature  # K (the loader's)
    frames = _frames(path / "vtk" / "particles.pvd")
    first, last = meshio.read(frames[0]), meshio.read(frames[-1])
    for mesh in (first, last):
        temperature = mesh.point_data["temperature"]
        expected = (temperature - cold) / (hot - cold)
        # One subtraction and one division in float64 on both sides: to a few ulp of θ ≤ 1.
        np.testing.assert_allclose(mesh.point_data["theta"], expected, rtol=0, atol=1e-15)
    # The bed starts at T_0 (θ = 0 everywhere); after 20 s under a punch at 1000 °C the
    # particles touching it are heated (θ > 0.1: issue 12's heated count holds 2 of them,
    # coupling/metrics.HEATED_THETA) and none is above the punch (θ ≤ 1, the maximum
    # principle of backward Euler).
    assert np.all(first.point_data["theta"] == 0.0)
    theta = last.point_data["theta"]
    assert np.count_nonzero(theta > 0.1) >= 1 and theta.max() <= 1.0


def test_a_run_without_heat_writes_no_theta(tmp_path):
    case = load_case(CASES_DIR / "punch_2d.toml", ["heat.enabled=false"])
    scene = build_scene(case)
    run_dir = RunDirectory(tmp_path / "run", case)
    try:
        for scale, present in ((None, False), ((293.15, 1273.15), True)):
            writer = FrameWriter(run_dir, True, case.mechanics.dt, theta_scale=scale)
            writer.write(scene)
            mesh = meshio.read(_frames(run_dir.vtk_dir / "particles.pvd")[-1])
            assert ("theta" in mesh.point_data) is present
            scene.time += 1.0  # a new frame for the next writer
    finally:
        run_dir.close()
