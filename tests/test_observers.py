"""The run's public hooks: observers see every step, heat output, the freeze and every clean
point; the copies of the data model are independent; the heat model's state round-trips;
the guards are functions of the scene, the report and the limits."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from checkpoint_runs import small_case

from cases import CASES_DIR, load_case
from dem.build import build_scene
from dem.heating import HeatModel
from dem.nscd import StepReport
from dem.run import Simulation, guards


class Everything:
    def __init__(self) -> None:
        self.events: list[tuple] = []

    def on_step(self, simulation, report, phase):
        self.events.append(("step", phase, simulation.scene.step, report.iterations))

    def on_heat_output(self, simulation, row):
        assert row is simulation.heat_outputs[-1]
        self.events.append(("heat_output", row["time"]))

    def on_freeze(self, simulation, network):
        assert network is simulation.heat.network
        assert network.conductance.shape == (simulation.scene.candidates.count,)
        self.frozen_scene = simulation.scene.copy()
        self.events.append(("freeze", simulation.scene.step))

    def on_clean_point(self, simulation):
        self.events.append(("clean", simulation.where))


def test_observers_see_every_step_heat_output_freeze_and_clean_point():
    case = small_case("heat.duration=2", "heat.output_interval=1", "run.checkpoint_every=0")
    everything, steps_only = Everything(), SimpleNamespace(on_step=lambda sim, r, p: None)
    simulation = Simulation(case, build_scene(case), observers=[everything, steps_only])
    phases = simulation.run()
    kinds = [event[0] for event in everything.events]
    # One on_step per NSCD step, numbered as the scene's steps.
    steps = [event for event in everything.events if event[0] == "step"]
    assert len(steps) == sum(p.steps for p in phases if p.name != "heating (frozen)")
    assert [event[2] for event in steps] == list(range(1, len(steps) + 1))
    assert [event[1] for event in steps] == ["deposition"] * phases[0].steps + ["punching"] * (
        phases[1].steps
    )
    # One freeze, after the last mechanical step; the heat outputs at 0, 1 and 2 s.
    assert kinds.count("freeze") == 1 and kinds.index("freeze") > max(
        k for k, kind in enumerate(kinds) if kind == "step"
    )
    # The heat outputs: at the start of the heating (the heat clock ran through the
    # punching), then every second; 1e-12 s: the clock's sum of 1 ms steps.
    times = [e[1] for e in everything.events if e[0] == "heat_output"]
    assert len(times) == 3 and np.allclose(np.diff(times), 1.0, rtol=0, atol=1e-12)
    assert everything.frozen_scene.step == simulation.scene.step  # frozen: no more steps
    # A clean point before every step (mechanical or heat) and at every stage's entry.
    heat_steps = phases[-1].steps
    stages = ("deposition", "punching", "heating", "finishing")
    assert kinds.count("clean") == len(steps) + heat_steps + len(stages)


def test_a_scene_copy_is_independent_of_its_scene():
    scene = build_scene(load_case(CASES_DIR / "punch_2d.toml"))
    copy = scene.copy()
    for array in (copy.bodies.position, copy.candidates.impulse, copy.punch.centre,
                  copy.walls.offset, copy.box, copy.gravity):  # fmt: skip
        array += 1.0
    time = scene.time  # the packed state's clock
    copy.time += 5.0
    assert not np.shares_memory(scene.bodies.position, copy.bodies.position)
    fresh = build_scene(load_case(CASES_DIR / "punch_2d.toml"))
    for name in ("position", "velocity", "temperature"):
        assert np.array_equal(getattr(scene.bodies, name), getattr(fresh.bodies, name))
    assert np.array_equal(scene.candidates.impulse, fresh.candidates.impulse)
    assert np.array_equal(scene.punch.centre, fresh.punch.centre)
    assert np.array_equal(scene.walls.offset, fresh.walls.offset) and scene.time == time


def test_the_heat_models_state_round_trips():
    case = load_case(CASES_DIR / "punch_2d.toml", ["heat.radiation=true"])
    scene = build_scene(case)
    heat = HeatModel(case, scene)
    force = scene.candidates.impulse[:, 0] / case.mechanics.dt
    heat.freeze(force)
    for _ in range(3):
        heat.advance(0.5)
    state = heat.state()
    other = HeatModel(case, scene)
    other.restore(state)
    again = other.state()
    assert again["radiation_age"] == 3 and np.array_equal(again["frozen_force"], force)
    assert again["stepper"]["ledger"] == state["stepper"]["ledger"]
    for name in ("conductance", "radiation"):
        assert np.array_equal(again["network"][name], state["network"][name])
    # The restored model steps on exactly as the original does.
    before = scene.bodies.temperature.copy()
    heat.advance(0.5)
    after_original = scene.bodies.temperature.copy()
    scene.bodies.temperature[:] = before
    other.advance(0.5)
    assert np.array_equal(scene.bodies.temperature, after_original)


def _report(**values) -> StepReport:
    base = dict(
        iterations=1, residual=0.0, converged=True, candidates=0, solved=0, contacts=0,
        punch_force=0.0, wall_force=np.zeros(2), min_gap=math.inf, reach=0.0,
        widened_skin=0.0, covered=True, violation=0.0,
    )  # fmt: skip
    known = StepReport.__dataclass_fields__
    return StepReport(**{k: v for k, v in {**base, **values}.items() if k in known})


def test_the_guards_name_the_first_problem():
    case = load_case(CASES_DIR / "punch_2d.toml")
    scene = build_scene(case)
    limits = guards.Limits.from_case(case)
    assert guards.blow_up(scene, _report(), limits) is None
    scene.bodies.velocity[7, 0] = 2.0 * limits.max_speed
    assert "particle 7 moves at" in guards.blow_up(scene, _report(), limits)
    scene.bodies.position[3, 1] = np.nan  # a non-finite position is named first
    assert "particle 3 has a non-finite" in guards.blow_up(scene, _report(), limits)
    scene = build_scene(case)
    problem = guards.blow_up(scene, _report(min_gap=-2.0 * limits.max_overlap), limits)
    assert "mechanics.max_overlap" in problem
    # The rest test: a scene at rest whose loaded contacts did not change is calm.
    contacts = guards.loaded_contacts(scene)
    scene.bodies.velocity[:] = 0.0
    scene.bodies.spin[:] = 0.0
    rest = guards.RestCriterion.from_case(case)
    mass = float(scene.bodies.mass.sum())
    assert guards.is_calm(scene, contacts, contacts, rest, mass, drive_punch=False) == (True, 0.0)
    assert not guards.is_calm(scene, contacts, None, rest, mass, drive_punch=False)[0]
    assert guards.changed_fraction(np.array([1, 2, 3, 4]), np.array([1, 2, 3, 5])) == 0.5


@pytest.mark.parametrize("threshold", [1e-4])
def test_the_skin_is_widened_only_beyond_the_reach_limit(threshold):
    assert guards.needed_skin(_report(reach=guards.REACH_LIMIT), threshold, 1e-5) is None
    needed = guards.needed_skin(_report(reach=1.0), threshold, 1e-5)
    # reach · threshold / REACH_LIMIT · 1.25 − alert distance (the 25 % margin).
    assert needed == pytest.approx(1.0 * threshold / guards.REACH_LIMIT * 1.25 - 1e-5)
