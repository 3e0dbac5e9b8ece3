"""Stress suite of the heat: conductance contrasts of 1e6, steps 1e4 times the explicit
limit, radiation at 1000 °C, long runs (issue 7, item 3; docs/stress.md).

Checks: finite temperatures; the discrete maximum principle — every temperature stays
within [min, max] of the initial temperatures, the reservoirs' and the air's — for the
explicit scheme within its limit (it sub-steps beyond it, and refuses a step that would
need more than MAX_EXPLICIT_SUBSTEPS sub-steps) and for backward Euler at any step;
Crank–Nicolson, not monotone beyond 2 min C/A_ii, is measured there (its excursion), the
stepper must warn, and its C-norm distance to the steady state must not grow (A-stability);
the energy ledger closed; steady states against exact solutions computed apart.

The default run holds a fast subset; the full set is marked slow:

    pytest -m slow tests/stress
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import scipy.optimize
from mechanics_scenes import RecordingSimulation, scene_of

from cases import CASES_DIR, load_case
from dem.detection import Detector
from dem.errors import InputError
from dem.packing import loose_packing
from dem.radiation import STEFAN_BOLTZMANN, radiation_conductance
from dem.thermal import (
    MAX_EXPLICIT_SUBSTEPS,
    HeatNetwork,
    TemperatureSchedule,
    ThermalParameters,
    ThermalStepper,
)

T0 = 293.15  # K, the bed, the cold wall and the air
HOT = 1273.15  # K, 1000 °C: the punch's temperature in the flagship
BOX = np.array([0.03, 0.03])


def packed_network(seed: int, contrast: float, count: int = 60, air_g: float = 1e-5):
    """A seeded 2D packing whose touching rows (gap ≤ 0.5 mm) conduct, with conductances
    log-uniform over ``contrast`` (1e-3 W/K down to 1e-3/contrast); left wall hot, right
    wall cold, floor and top adiabatic; air at T0 through G = ``air_g`` per particle.

    Returns the scene (random initial temperatures in [T0, 400 K]), its network and a
    stepper factory ``stepper(integrator, **parameters)``.
    """
    rng = np.random.default_rng(seed)
    position, radius = loose_packing(count, 1e-3, 2e-3, BOX, seed, margin=0.0)
    scene = scene_of(position, radius, BOX)
    scene.candidates = Detector(2, BOX, 5e-4, 5e-4).update(scene.bodies, scene.walls, None)
    scene.bodies.temperature[:] = rng.uniform(T0, 400.0, scene.bodies.count)
    table = scene.candidates
    exponent = rng.uniform(0.0, math.log10(contrast), table.count) if contrast > 1 else 0.0
    h = np.where(table.gap <= 5e-4, 1e-3 * 10.0 ** (-exponent), 0.0)
    adiabatic = np.array([False, False, True, True])  # left, right, bottom, top
    network = HeatNetwork(scene, h, np.full(scene.bodies.count, air_g), adiabatic_walls=adiabatic)
    schedules = [TemperatureSchedule(T0, t) for t in (HOT, T0, T0, T0)]

    def stepper(integrator, **parameters):
        return ThermalStepper(
            scene, ThermalParameters(integrator=integrator, **parameters), schedules, None, T0
        )

    return scene, network, stepper


def bounds(scene) -> tuple[float, float]:
    """The maximum principle's range: initial temperatures, reservoirs (T0, HOT), air (T0)."""
    t = scene.bodies.temperature
    return min(float(t.min()), T0), max(float(t.max()), HOT)


def excursion(temperature, low, high) -> float:
    """How far [K] the temperatures leave [low, high] (0 inside)."""
    return float(max(low - temperature.min(), temperature.max() - high, 0.0))


def steady_state(network) -> np.ndarray:
    """A T = b solved densely (numpy), apart from the stepper's sparse factorisation."""
    reservoir = network.reservoir_temperature(np.array([HOT, T0, T0, T0]), np.nan)
    return np.linalg.solve(network.matrix.toarray(), network.source(reservoir, T0))


def roundoff_budget(monkeypatch) -> list[float]:
    """Spy on every :meth:`ThermalStepper.step` of a run and add up the float64 round-off its
    energy balance can carry [J]: ``budget[0]`` after the run.

    A step's balance Σ C_i (T¹_i − T⁰_i) = Δt Σ_i (b − A T¹)_i holds only as well as the
    solve (SuperLU, direct: no iterative tolerance) satisfies (C/Δt + A) T¹ = rhs; its
    backward error is of order ε per term of that product (Higham, *Accuracy and Stability
    of Numerical Algorithms*, 2nd ed., Thm. 9.3: γ_n |L||U|, growth at most 2 for this
    diagonally dominant matrix; the rigorous γ_n is n ε, one ε a term is the estimate),
    and the stored term's absolute temperatures are each held to ε·T. One ε a term,
    summed linearly over the steps (the residual is not a random walk: the same rounding
    repeats with the same sign step after step, 338 of 340 coupled steps and all 40 frozen
    ones negative on the contrast's flagship):
    ε (Δt Σ_i (|A| |T¹|)_i + Σ_i C_i |T¹_i|) a step, explicit sub-steps and
    Crank–Nicolson's A T⁰ within it to the same order.
    """
    budget = [0.0]
    step = ThermalStepper.step
    eps = float(np.finfo(np.float64).eps)

    def counted(self, network, dt, integrator=None):
        step(self, network, dt, integrator)
        temperature = np.abs(self.scene.bodies.temperature)
        terms = dt * (abs(network.matrix) @ temperature).sum()
        budget[0] += eps * float(terms + (network.capacity * temperature).sum())

    monkeypatch.setattr(ThermalStepper, "step", counted)
    return budget


# ------------------------------------------------------------------ backward Euler
@pytest.mark.parametrize("contrast", [1.0, 1e6])
@pytest.mark.parametrize("ratio", [1.0, 1e2, 1e4])
def test_backward_euler_keeps_the_maximum_principle_at_any_step(contrast, ratio, margins):
    scene, network, stepper = packed_network(3, contrast)
    low, high = bounds(scene)
    dt = ratio * network.explicit_limit()
    heat = stepper("backward_euler")
    worst = 0.0
    for _ in range(40):
        heat.step(network, dt)
        worst = max(worst, excursion(scene.bodies.temperature, low, high))
    # (C/Δt + A) is an M-matrix: T¹ is a convex combination of T⁰ and the reservoirs, so
    # only the solve's round-off may leave the range: 1e-9 K on a 980 K span (κ ≤ 1e10).
    assert worst <= 1e-9
    ledger = heat.ledger
    # Each term from its own fluxes: the residual is round-off, 1e-10 of the largest term.
    assert abs(ledger.residual) <= 1e-10 * ledger.scale
    margins(excursion=worst, residual=ledger.residual / ledger.scale, dt_over_limit=ratio)


def _contrast_chain(count: int, contrast: float):
    """A chain of equal spheres between a hot left and a cold right wall whose pair
    conductances alternate between 1e-3 and 1e-3/contrast W/K; no air."""
    radius = 1e-3
    box = [2 * radius * count, 0.01]
    position = [[radius + 2 * radius * k, 0.005] for k in range(count)]
    scene = scene_of(position, radius, box, gravity=np.zeros(2))
    scene.candidates = Detector(2, np.array(box), 1e-4, 5e-4).update(
        scene.bodies, scene.walls, None
    )
    table = scene.candidates
    touching = table.gap <= 1e-9
    pair = table.kind == 0
    h_pair = np.where(table.candidate % 2 == 0, 1e-3, 1e-3 / contrast)
    h = np.where(pair, h_pair, 2e-3) * touching
    network = HeatNetwork(scene, h, np.zeros(count), adiabatic_walls=np.array([0, 0, 1, 1], bool))
    schedules = [TemperatureSchedule(T0, t) for t in (HOT, T0, T0, T0)]
    stepper = ThermalStepper(scene, ThermalParameters("backward_euler"), schedules, None, T0)
    return scene, network, stepper, h[pair & touching], h[~pair & touching]


def test_a_contrast_of_1e6_in_series_gives_the_series_resistance():
    scene, network, stepper, h_pairs, h_walls = _contrast_chain(9, 1e6)
    limit = network.explicit_limit()
    for _ in range(30):
        # 1e8 explicit limits: beyond the slowest time constant (C/H_weak = 1e6 limits).
        stepper.step(network, 1e8 * limit)
    t = scene.bodies.temperature
    # Steady: one flow Q through 1/H_w + Σ 1/H_pair + 1/H_w in series (analytic).
    q = (HOT - T0) / (np.sum(1.0 / h_walls) + np.sum(1.0 / h_pairs))
    drops = np.sort(q / h_pairs)  # the drop across each pair
    assert HOT - t[0] == pytest.approx(q / 2e-3, rel=1e-9)  # the hot wall's jump Q/H_w
    # Each interior drop Q/H_pair: the weak links carry almost the whole 980 K (1e-9
    # relative: backward Euler at Δt ≫ τ is at steady state to round-off).
    np.testing.assert_allclose(np.sort(-np.diff(t)), drops, rtol=1e-9)
    assert np.all((t >= T0) & (t <= HOT))


# ------------------------------------------------------------------ explicit
def test_explicit_within_its_limit_keeps_the_maximum_principle():
    scene, network, stepper = packed_network(5, 1e6)
    low, high = bounds(scene)
    heat = stepper("explicit", safety=1.0)
    limit = network.explicit_limit()
    worst = 0.0
    for _ in range(200):
        heat.step(network, limit)  # exactly the limit: one sub-step, weights ≥ 0
        worst = max(worst, excursion(scene.bodies.temperature, low, high))
    assert heat.max_substeps == 1
    assert worst <= 1e-9  # a convex combination; round-off of 200 steps on a 980 K span
    assert abs(heat.ledger.residual) <= 1e-10 * heat.ledger.scale


def test_explicit_sub_steps_1e4_limits_and_refuses_what_it_cannot_afford(margins):
    scene, network, stepper = packed_network(7, 1e6)
    low, high = bounds(scene)
    heat = stepper("explicit")  # safety 0.5
    calls = []
    heat.on_substep = lambda count, limit: calls.append(count)
    limit = network.explicit_limit()
    heat.step(network, 1e4 * limit)
    # 1e4 limits at safety 0.5: exactly ceil(1e4 / 0.5) = 20000 sub-steps, each within it.
    assert calls == [20000] and heat.max_substeps == 20000
    assert excursion(scene.bodies.temperature, low, high) <= 1e-9
    assert abs(heat.ledger.residual) <= 1e-10 * heat.ledger.scale
    # A step that would need more than MAX_EXPLICIT_SUBSTEPS is refused, naming the key.
    too_long = 1.01 * MAX_EXPLICIT_SUBSTEPS * 0.5 * limit
    with pytest.raises(InputError, match="heat.integrator") as refused:
        heat.step(network, too_long)
    assert "backward_euler" in str(refused.value) and "\n" not in str(refused.value)
    margins(substeps=20000, refused_substeps=math.ceil(too_long / (0.5 * limit)))


# ------------------------------------------------------------------ Crank–Nicolson
def _c_norm(scene, steady) -> float:
    deviation = scene.bodies.temperature - steady
    return float(np.sqrt(np.sum(scene.bodies.heat_capacity * deviation**2)))


@pytest.mark.parametrize("ratio", [1e2, 1e4])
def test_crank_nicolson_beyond_its_limit_warns_overshoots_and_stays_stable(ratio, margins):
    scene, network, stepper = packed_network(3, 1e6)
    low, high = bounds(scene)
    steady = steady_state(network)
    heat = stepper("crank_nicolson", startup_steps=0)
    messages = []
    heat.on_warning = messages.append
    dt = ratio * network.explicit_limit()
    distance = [_c_norm(scene, steady)]
    worst = 0.0
    for _ in range(40):
        heat.step(network, dt)
        worst = max(worst, excursion(scene.bodies.temperature, low, high))
        distance.append(_c_norm(scene, steady))
    # Warned, once, naming the integrator and the ratio to its limit.
    assert len(messages) == 1 and "crank_nicolson" in messages[0]
    assert heat.crank_nicolson_ratio == pytest.approx(ratio / 2)
    # A-stable: every mode's factor |(1 − λΔt/2)/(1 + λΔt/2)| ≤ 1, so the C-norm distance to
    # the steady state never grows (1e-12 relative: round-off).
    assert np.all(np.diff(distance) <= 1e-12 * distance[0])
    # Not monotone: the fast modes flip sign each step, so it overshoots (measured, in
    # docs/stress.md); the ledger still closes (the scheme's own balance).
    assert worst > 0.0
    assert abs(heat.ledger.residual) <= 1e-10 * heat.ledger.scale
    margins(excursion=worst, dt_over_limit=ratio, span=high - low)


def test_crank_nicolson_within_twice_the_limit_is_monotone_and_silent():
    scene, network, stepper = packed_network(3, 1e6)
    low, high = bounds(scene)
    heat = stepper("crank_nicolson", startup_steps=0)
    worst = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning at all
        for _ in range(100):
            heat.step(network, 2.0 * network.explicit_limit())
            worst = max(worst, excursion(scene.bodies.temperature, low, high))
    # Δt ≤ 2 min C/A_ii: C/Δt − A/2 has no negative entry, a convex combination again.
    assert worst <= 1e-9 and heat.crank_nicolson_ratio == pytest.approx(1.0)


# ------------------------------------------------------------------ radiation at 1000 °C
def test_radiation_from_a_wall_at_1000_c_reaches_the_nonlinear_steady_state(margins):
    # One steel sphere touching a wall at 1000 °C by radiation only (no conduction), cooled
    # by the air at 20 °C through G: ε σ A (T_w⁴ − T⁴) = G (T − T_a) at steady state.
    radius = 1e-3
    scene = scene_of([[radius, 0.05]], radius, [0.1, 0.1], gravity=np.zeros(2))
    scene.candidates = Detector(2, scene.box, 1e-4, 5e-4).update(scene.bodies, scene.walls, None)
    rows = scene.candidates.count
    g_air = 1e-4  # W/K: comparable with the radiative conductance at 1000 °C
    schedules = [TemperatureSchedule(HOT, HOT)] + [TemperatureSchedule(T0, T0)] * 3
    heat = ThermalStepper(scene, ThermalParameters("backward_euler"), schedules, None, T0)
    wall_t = np.array([HOT, T0, T0, T0])
    worst = 0.0
    for _ in range(200):
        g_rad = radiation_conductance(scene, scene.bodies.temperature, wall_t, np.nan, radius)
        network = HeatNetwork(scene, np.zeros(rows), np.array([g_air]), g_rad)
        heat.step(network, 100.0)  # 100 s: several time constants C/(G + G_rad) a step
        worst = max(worst, excursion(scene.bodies.temperature, T0, HOT))
    epsilon = 1.0 / (1.0 / 0.6 + 1.0 / 0.6 - 1.0)  # two steel surfaces, ε = 0.6
    area = 4.0 * np.pi * radius**2  # its only exchanging row: the left wall
    near = g_rad > 0
    assert near.sum() == 1  # only the left wall is within radiation_range = R

    def balance(t):
        return epsilon * STEFAN_BOLTZMANN * area * (HOT**4 - t**4) - g_air * (t - T0)

    exact = scipy.optimize.brentq(balance, T0, HOT, xtol=1e-12)
    # Re-linearised at every step, the lagged law's fixed point is the nonlinear balance
    # (the linearisation is exact at the lagged temperatures): 1e-8 K after 200 steps.
    assert scene.bodies.temperature[0] == pytest.approx(exact, abs=1e-8)
    assert worst == 0.0
    ledger = heat.ledger
    assert ledger.radiated > 0 and ledger.air < 0
    assert abs(ledger.residual) <= 1e-10 * ledger.scale
    margins(temperature=float(scene.bodies.temperature[0]), exact=exact, residual=ledger.residual)


@pytest.mark.parametrize("integrator", ["backward_euler", "crank_nicolson"])
def test_radiation_at_1000_c_in_a_packing_at_1e3_explicit_limits(integrator, margins):
    scene, network, _ = packed_network(11, 1e3)
    low, high = bounds(scene)
    schedules = [TemperatureSchedule(T0, t) for t in (HOT, T0, T0, T0)]
    messages = []
    heat = ThermalStepper(
        scene, ThermalParameters(integrator, startup_steps=2), schedules, None, T0,
        on_warning=messages.append,
    )  # fmt: skip
    wall_t = np.array([HOT, T0, T0, T0])
    adiabatic = np.array([False, False, True, True])
    worst, dt = 0.0, None
    for step in range(100):
        if step % 10 == 0:  # re-linearised every 10 steps, heat.radiation_interval's default
            g_rad = radiation_conductance(scene, scene.bodies.temperature, wall_t, np.nan, 2e-3)
            network = HeatNetwork(
                scene, network.conductance, network.air_conductance, g_rad, adiabatic
            )
            dt = dt or 1e3 * network.explicit_limit()
        heat.step(network, dt)
        worst = max(worst, excursion(scene.bodies.temperature, low, high))
    ledger = heat.ledger
    assert np.isfinite(scene.bodies.temperature).all() and ledger.radiated > 0
    assert abs(ledger.residual) <= 1e-10 * ledger.scale  # round-off of the largest term
    if integrator == "backward_euler":
        # The lagged G_rad ≥ 0 keeps (C/Δt + A) an M-matrix: the maximum principle holds.
        assert worst <= 1e-9 and not messages
    else:
        assert len(messages) == 1  # beyond 2 min C/A_ii: warned, and measured
    margins(excursion=worst, residual=ledger.residual / ledger.scale, warned=len(messages))


# ------------------------------------------------------------------ long runs
@pytest.mark.parametrize(
    "steps",
    [pytest.param(10_000, id="1e4"), pytest.param(100_000, marks=pytest.mark.slow, id="1e5")],
)
def test_ten_thousand_steps_keep_the_ledger_closed_and_reach_the_steady_state(steps, margins):
    scene, network, stepper = packed_network(13, 1e6)
    low, high = bounds(scene)
    heat = stepper("backward_euler")
    steady = steady_state(network)
    # Steps of 1e3 explicit limits: the 1e4 steps span 1e7 limits, beyond the slowest time
    # constant (C/H over the weakest links, 1e6 limits): the end is the steady state.
    dt = 1e3 * network.explicit_limit()
    for _ in range(steps):
        heat.step(network, dt)
    worst = excursion(scene.bodies.temperature, low, high)
    ledger = heat.ledger
    # Round-off accumulates over the steps: 1e-9 of the largest term after 1e5 steps.
    assert abs(ledger.residual) <= 1e-9 * ledger.scale
    assert worst <= 1e-9
    # Steady to 1e-6 K: the decay of the slowest mode over 1e7 limits, and the round-off.
    np.testing.assert_allclose(scene.bodies.temperature, steady, rtol=0, atol=1e-6)
    margins(residual=ledger.residual / ledger.scale, steady_error=float(
        np.abs(scene.bodies.temperature - steady).max()))  # fmt: skip


# ------------------------------------------------------------------ the flagship, coupled
CONTRAST = [
    "heat.conductance=constant", "heat.constant_conductance=1e3", "heat.wall_conductance=1e-3"
]  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize(
    ("label", "overrides"),
    [
        ("hertz", ["heat.integrator=backward_euler"]),
        ("contrast_1e6", [*CONTRAST, "heat.integrator=backward_euler"]),
        ("contrast_1e6_cn", [*CONTRAST, "heat.integrator=crank_nicolson", "heat.dt=5"]),
    ],
)
def test_the_flagship_heated_at_1000_c_with_radiation(label, overrides, margins, monkeypatch):
    # The committed bed, the punch at 1000 °C pressed in, 20 s of heating, radiation on;
    # with the constant law, particle pairs conduct 1e6 times more than the walls and the
    # punch (1e3 against 1e-3 W/K): the explicit limit falls to ~1e-5 s, so the mechanical
    # step is 1e2 limits and heat.dt = 5 s is 1e5-1e6 of them.
    case = load_case(
        CASES_DIR / "punch_2d.toml",
        ["heat.duration=20", "heat.output_interval=5", "heat.radiation=true", *overrides],
    )
    recorder = RecordingSimulation(case)
    budget = roundoff_budget(monkeypatch)
    start = recorder.scene.bodies.temperature.copy()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        error = recorder.run()
    assert error is None
    heat = recorder.simulation.heat
    outputs = np.array([row["temperature"] for row in recorder.simulation.heat_outputs])
    low, high = min(float(start.min()), T0), HOT
    worst = excursion(outputs, low, high)
    ledger = heat.stepper.ledger
    assert ledger.radiated > 0 and np.isfinite(outputs).all()
    # Closed to the round-off of its solves, roundoff_budget's ε a term: 1221 pairs of
    # 1e3 W/K at ~295 K make Σ|A||T¹| 1.4e9 W where 8 W flow into the bed, so the
    # contrast's residual is 2.5e4 times the Hertz law's. Measured (2026-12-17):
    # 1.69e-7 J, 2.6 % of its budget 6.5e-6 J (1.1e-9 of the scale 153 J);
    # Crank–Nicolson 2.3 %, Hertz 6.7e-12 J, 0.5 % of 1.4e-9 J. The same run solved in
    # extended precision (long-double iterative refinement against the ledger's own
    # per-contact conductances) closes to 2.8e-12 J: no heat flow is missing. Radiated
    # heat counted 1e-6 too high leaves 8.9e-5 J, 14 times the budget.
    assert abs(ledger.residual) <= budget[0]
    # In a run the stepper's warning goes to the run's log (dem.heating: on_warning), a
    # Python warning only without one: count both.
    warned = [str(w.message) for w in caught if "crank_nicolson" in str(w.message)]
    warned += [text for _, text in recorder.messages if "monotonicity limit" in text]
    if "heat.integrator=crank_nicolson" in overrides:
        assert heat.stepper.crank_nicolson_ratio > 1 and len(warned) == 1
    else:
        assert worst <= 1e-9 and not warned  # backward Euler: the maximum principle
    margins(excursion=worst, residual=ledger.residual / ledger.scale,
            residual_of_budget=ledger.residual / budget[0], radiated=ledger.radiated,
            hottest=float(outputs.max()),
            crank_nicolson_ratio=heat.stepper.crank_nicolson_ratio)  # fmt: skip


@pytest.mark.slow
def test_the_flagship_refuses_an_explicit_heating_it_cannot_afford():
    # Explicit with the contrast of 1e6: the positivity limit is 7.5e-6 s, so each 1 ms
    # step of the punching takes 266 sub-steps (allowed, logged), and the frozen heating's
    # heat.dt = 0.5 s would take 1.3e5: refused with the InputError naming the key.
    case = load_case(
        CASES_DIR / "punch_2d.toml",
        ["heat.duration=1", "heat.output_interval=1", *CONTRAST, "heat.integrator=explicit"],
    )
    recorder = RecordingSimulation(case)
    with pytest.raises(InputError, match="heat.integrator") as refused:
        recorder.run()
    assert "use backward_euler" in str(refused.value)
    assert any("sub-steps" in text for _, text in recorder.messages)
