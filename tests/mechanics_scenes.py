"""Small hand-built scenes for the mechanics tests (imported by the test modules)."""

from __future__ import annotations

import numpy as np

from dem.bodies import Bodies, Material, MaterialTable
from dem.detection import Detector
from dem.nscd import NscdParameters, StepReport, nscd_step
from dem.obstacles import box_walls
from dem.scene import Scene

STEEL = Material("steel", 7800.0, 210e9, 0.3, 45.0, 460.0, 0.6)
G = 9.81


def scene_of(
    position,
    radius,
    box,
    friction: float = 0.3,
    restitution: float = 0.0,
    gravity=None,
) -> Scene:
    """Steel spheres in a box [0, box], at rest; gravity −G e_vertical unless given."""
    position = np.atleast_2d(np.asarray(position, dtype=np.float64))
    dim = position.shape[1]
    materials = MaterialTable((STEEL,), np.array([[friction]]), np.array([[restitution]]))
    radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), (position.shape[0],)).copy()
    bodies = Bodies.from_spheres(
        position, radius, np.zeros(radius.size, dtype=np.int64), materials, 293.15
    )
    if gravity is None:
        gravity = np.zeros(dim)
        gravity[-1] = -G
    box = np.asarray(box, dtype=np.float64)
    return Scene(
        dim=dim,
        box=box,
        gravity=np.asarray(gravity, dtype=np.float64),
        bodies=bodies,
        materials=materials,
        walls=box_walls(box, 0, 293.15),
        punch=None,
        air_temperature=293.15,
    )


def big_sphere_on_a_row(count: int = 40, small: float = 0.5e-3, big: float = 5e-3) -> Scene:
    """One sphere of radius ``big`` on the two middle spheres of a floor row of ``count``
    spheres of radius ``small``, each touching its neighbours (2D, 1e-6 m above them).

    Mass ratio (big/small)³, 1000 by default; its contact network is hyperstatic (a row of
    sticking spheres on the floor closes loops of contacts)."""
    xs = small + 2 * small * np.arange(count)
    position = [[x, small] for x in xs] + [[xs.mean(), 0.0]]
    position[-1][1] = small + np.sqrt((big + small) ** 2 - small**2) + 1e-6
    return scene_of(position, [small] * count + [big], [2 * small * count, 0.03])


class Stepper:
    """Steps a scene with its own detector; keeps the reports."""

    def __init__(self, scene: Scene, dt=1e-3, theta=0.5, tolerance=1e-10, max_iterations=20000,
                 alert_distance=1e-4, skin=5e-4) -> None:  # fmt: skip
        self.scene = scene
        self.detector = Detector(scene.dim, scene.box, alert_distance, skin)
        self.parameters = NscdParameters(
            dt=dt, theta=theta, tolerance=tolerance, max_iterations=max_iterations,
            alert_distance=alert_distance,
        )  # fmt: skip
        self.reports: list[StepReport] = []

    def step(self, count: int = 1) -> StepReport:
        for _ in range(count):
            self.reports.append(nscd_step(self.scene, self.detector, self.parameters))
        return self.reports[-1]

    def contact_forces(self) -> np.ndarray:
        """Normal force r_n/Δt of every candidate of the last step [N]."""
        return self.scene.candidates.impulse[:, 0] / self.parameters.dt


# ---------------------------------------------------------------- stress helpers
def mechanical_energy(scene: Scene) -> float:
    """Kinetic plus gravitational potential energy of the particles [J] (zero at the floor)."""
    bodies = scene.bodies
    kinetic = 0.5 * np.sum(bodies.mass * np.sum(bodies.velocity**2, axis=1))
    kinetic += 0.5 * np.sum(bodies.inertia * np.sum(bodies.spin**2, axis=1))
    potential = -np.sum(bodies.mass * (bodies.position @ scene.gravity))
    return float(kinetic + potential)


def penetration_bound(violation: float, dt: float, overlap_correction: float) -> float:
    """Deepest persistent overlap [m] the gap-shifted law allows (dem/nscd.py docstring).

    A step deepens a middle gap by at most ε·Δt (ε the solve's violation of u_n + s ≥ 0
    [m/s], StepReport.violation) and undoes the fraction β of an overlap, so overlaps stay
    below ε·Δt/β. Curvature of rolling pairs adds |u_t|²Δt²/(2(R_i + R_j)) a step, which
    the tests keep negligible (resting beds) or add themselves.
    """
    return violation * dt / max(overlap_correction, 1e-300)


class RecordingSimulation:
    """A :class:`dem.simulation.Simulation` of a case that keeps every step's report and
    every message it logs (on top of its run directory, when it has one).

    ``reports`` holds (phase, StepReport) per NSCD step, ``messages`` (level, text).
    """

    def __init__(self, case, scene=None, run_dir=None) -> None:
        from dem.build import build_scene
        from dem.simulation import Simulation

        recorder = self

        class _Simulation(Simulation):
            def _check_blow_up(self, report, snapshot, phase):
                recorder.reports.append((phase, report))
                super()._check_blow_up(report, snapshot, phase)

            def _info(self, message, *args):
                recorder.messages.append(("info", message % args))
                super()._info(message, *args)

            def _warn(self, message, *args):
                recorder.messages.append(("warning", message % args))
                super()._warn(message, *args)

        self.reports: list[tuple[str, StepReport]] = []
        self.messages: list[tuple[str, str]] = []
        self.simulation = _Simulation(case, build_scene(case) if scene is None else scene, run_dir)

    @property
    def scene(self) -> Scene:
        return self.simulation.scene

    def run(self):
        """Run the case; returns the RunError raised, or None."""
        from dem.errors import RunError

        try:
            self.simulation.run()
        except RunError as error:
            return error
        return None

    def phase_reports(self, phase: str | None = None) -> list[StepReport]:
        return [report for name, report in self.reports if phase is None or name == phase]

    def warnings(self) -> list[str]:
        return [text for level, text in self.messages if level == "warning"]
