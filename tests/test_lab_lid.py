"""A lid on a settled bed (issue 15): a punch spanning the box, pressed with a force until
at rest, then held and heated."""

from __future__ import annotations

import numpy as np
import pytest

from cases import CASES_DIR, load_case
from dem.build import build_scene
from dem.contacts import SPHERE_WALL
from dem.run import Simulation

FLAGSHIP = CASES_DIR / "punch_2d.toml"
WIDTH = 0.03  # m: the box's, and the lid's
#: A square stack, 6 columns wall to wall and 5 rows, spheres of radius 2.5 mm.
STACK = [[2.5e-3 + 5e-3 * i, 2.5e-3 + 5e-3 * j] for j in range(5) for i in range(6)]


def lid_case(force: float, *overrides: str):
    """A 2D square stack of 6 × 5 steel spheres (R = 2.5 mm) filling a box 0.03 m wide,
    under a lid as wide as the box pressed with ``force`` [N]. The walls are of a
    frictionless copy of steel, so that no load goes down the side walls by friction
    (Janssen's arching): the floor then carries it all. A stack needs no deposition, which
    keeps the test to seconds; the deposited bed is the bundled packed-bed case's."""
    wall = (
        "{density = 7800.0, young_modulus = 210.0e9, poisson_ratio = 0.3, conductivity = 45.0,"
        " heat_capacity = 460.0}"
    )
    return load_case(
        FLAGSHIP,
        [
            "particles.initial=list", f"particles.positions={STACK}", "particles.radii=[2.5e-3]",
            f"box.size=[{WIDTH}, 0.04]", "particles.count=30",
            "particles.radius_min=2.5e-3", "particles.radius_max=2.5e-3",
            f"materials.wall={wall}", 'box.material="wall"',
            'contact_laws.pair=[{materials = ["steel", "wall"], friction = 0.0}]',
            f"punch.width={WIDTH}", "punch.height=0.005", "punch.drive=force",
            f"punch.force={force}", "punch.temperature_celsius=50.0",
            "heat.convection=none", "heat.duration=10", "heat.output_interval=5",
            "detection.alert_distance=2.5e-4", "detection.skin=1.25e-3", *overrides,
        ],
    )  # fmt: skip


def test_the_lid_comes_to_rest_and_the_floor_carries_the_bed_and_the_lid():
    force = 5.0  # N: about 8 times the bed's weight
    case = lid_case(force)
    faces = []

    class Face:
        def on_step(self, simulation, report, phase):
            if phase == "punching":
                faces.append(simulation.scene.punch.face_height)

    simulation = Simulation(case, build_scene(case), observers=[Face()])
    simulation.run()
    punching = next(phase for phase in simulation.phases if phase.name == "punching")
    assert punching.at_rest
    scene = simulation.scene
    assert faces[0] - faces[-1] > 0.5e-3  # it came down its clearance (1 mm) onto the bed
    # At rest: over the last run.rest_steps steps the lid moves by less than what the rest
    # test admits, rest_steps·Δt·√(2·rest_kinetic_energy) (its speed below the kinetic
    # energy per mass at rest; 28 µm here). Measured 1.0 µm peak to peak, 3.6 µm since the
    # solver's redone detections warm-start from the previous step (4590ff9).
    last = np.array(faces[-case.run.rest_steps :])
    run = case.run
    admitted = run.rest_steps * case.mechanics.dt * np.sqrt(2.0 * run.rest_kinetic_energy)
    assert last.max() - last.min() < admitted
    table = scene.candidates
    bottom = scene.walls.names.index("bottom")
    on_floor = (table.kind == SPHERE_WALL) & (table.antagonist == bottom)
    floor = float(table.impulse[on_floor, 0].sum()) / case.mechanics.dt
    weight = float(scene.bodies.mass.sum()) * case.mechanics.gravity
    # Vertical balance of the bed at rest with frictionless side walls: the 1 %.
    assert floor == pytest.approx(weight + force, rel=0.01)
    assert simulation.last_report.punch_force == pytest.approx(force, rel=0.01)
    # The lid touches the bed across its width and heats it like a hot wall.
    contacts = simulation.heat.reservoir_contacts()
    count, conductance = contacts["punch"]
    assert count >= 5 and conductance > 0
    network = simulation.heat.network
    on_lid = network.kind == 2  # SPHERE_PUNCH
    assert conductance == pytest.approx(float(network.conductance[on_lid].sum()), rel=1e-12)
    assert simulation.heat.stepper.ledger.reservoirs["punch"] > 0
    assert np.isfinite(scene.bodies.temperature).all()


def test_a_punch_with_a_heat_capacity_cools_by_its_heat_over_m_cp():
    # A thin hot lid (1 mm, 400 °C) on the stack: a body of m·c_p, not a reservoir.
    case = lid_case(
        5.0, "punch.capacity=true", "punch.height=0.001", "punch.temperature_celsius=400.0",
        "heat.duration=200", "heat.output_interval=50", "heat.integrator=crank_nicolson",
    )  # fmt: skip
    simulation = Simulation(case, build_scene(case))
    simulation.run()
    heat = simulation.heat
    punch = simulation.scene.punch
    # m·c_p from its material and volume (2D: the monolayer's thickness 2·R_max).
    volume = WIDTH * 0.001 * 2 * 2.5e-3
    assert heat.punch_capacity == pytest.approx(volume * 7800.0 * 460.0, rel=1e-12)
    delivered = heat.stepper.ledger.reservoirs["punch"]
    t0 = case.punch.temperature
    # Its temperature falls by exactly the heat it gave over m·c_p (to round-off).
    assert heat.stepper.punch_temperature == pytest.approx(
        t0 - delivered / heat.punch_capacity, rel=1e-13
    )
    assert 1.0 < t0 - heat.stepper.punch_temperature  # K: it did cool, visibly
    rows = simulation.heat_outputs
    # The heat goes on while the lid is pressed (the punching steps): at every output too.
    for row in rows:
        assert row["punch_temperature"] == pytest.approx(
            t0 - row["reservoir_punch"] / heat.punch_capacity, rel=1e-13
        )
    cooling = [row["punch_temperature"] for row in rows]
    assert all(a > b for a, b in zip(cooling, cooling[1:], strict=False))
    # The ledger still closes with the punch's heat in it.
    assert abs(heat.stepper.ledger.residual) < 1e-10 * heat.stepper.ledger.scale
    assert punch.mass > 0


def test_the_fem_geometry_of_a_lid_is_the_box_below_its_face_with_the_lid_on_top():
    from fem_reference.geometry import FREE_SURFACE, PUNCH, punch_geometry

    case = lid_case(5.0, "heat.duration=0")
    simulation = Simulation(case, build_scene(case))
    simulation.run()
    face = simulation.scene.punch.face_height
    mesh = punch_geometry(case, simulation.scene, mesh_size=0.004).mesh
    assert set(mesh.boundaries) == {"left", "right", "bottom", PUNCH}
    assert FREE_SURFACE not in mesh.boundaries
    p, t = mesh.p, mesh.t
    area = 0.5 * np.abs(
        (p[0, t[1]] - p[0, t[0]]) * (p[1, t[2]] - p[1, t[0]])
        - (p[0, t[2]] - p[0, t[0]]) * (p[1, t[1]] - p[1, t[0]])
    )
    # The region is the rectangle W × face exactly (straight edges: round-off only).
    assert area.sum() == pytest.approx(WIDTH * face, rel=1e-9)
    facets = mesh.facets[:, mesh.boundaries[PUNCH]]
    length = np.linalg.norm(p[:, facets[1]] - p[:, facets[0]], axis=0).sum()
    assert length == pytest.approx(WIDTH, rel=1e-9)  # the lid is the whole top
    assert np.allclose(p[1, facets], face, rtol=0, atol=1e-12)
