"""The two ends every comparison shares: the DEM run with its frozen network, and the FEM
march over the DEM's heating window (DESIGN.md, The comparison layer).

    case ──run_dem──▶ DemRun (the simulation, FrozenNetwork: the state of the freeze)
                          │  (the caller derives its continuum problem from it)
    problem ──march──▶ Marched: θ of both models at every DEM heat output

:func:`run_dem` runs :class:`dem.run.Simulation` with a :class:`FrozenNetwork`
observer, whose ``on_freeze(sim, network)`` the simulation calls right after it builds the
frozen heat network: the scene of that moment, the particle temperatures and the per-row
conductances are what the continuum is derived from. :func:`march` advances the FEM
problem with the DEM's step and scheme, its clock on the DEM's (so a reservoir schedule —
``punch.temperature_ramp`` — is the same function of time in both), and records θ
(:func:`coupling.metrics.theta`) of both models at each of the DEM's heat outputs. The punch
comparison (:mod:`coupling.compare`), the lattice comparison (:mod:`coupling.lattice`) and the
study functions (:mod:`coupling.studies`) use both.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from cases.loader import Case
from coupling.metrics import theta
from dem.build import build_scene
from dem.errors import RunError
from dem.progress import Progress
from dem.run import Simulation
from dem.rundir import RunDirectory

__all__ = ["CoolingPunch", "DemRun", "FrozenNetwork", "Marched", "march", "run_dem"]


class FrozenNetwork:
    """Observer of a simulation that keeps the state of the freeze (``on_freeze``).

    Attributes (None until the freeze)
    ----------
    scene : a copy of the scene when the network froze (positions, candidates, punch)
    temperature : (N,) particle temperatures then [K]
    contact : (n_rows,) contact conductance of each candidate row [W/K]
    radiation : (n_rows,) linearised radiative conductance of each row then [W/K] (zeros
        with radiation off)
    conductance : contact + radiation [W/K]: radiation, when on, is part of the network the
        continuum is derived from
    normal_force : (n_rows,) the averaged normal force the network was built under [N]
    punch_temperature : the temperature of a punch with a heat capacity then [K] (None for
        a reservoir punch, or no punch)
    """

    def __init__(self) -> None:
        self.punch_temperature = None
        self.scene = None
        self.temperature = None
        self.contact = None
        self.radiation = None
        self.conductance = None
        self.normal_force = None

    @property
    def frozen(self) -> bool:
        return self.scene is not None

    def __getitem__(self, name: str):
        # DemRun.frozen was a dict ("scene", "temperature", "conductance"); callers that
        # index it (benchmarks/study_width.py) keep working.
        return getattr(self, name)

    def on_freeze(self, sim, network) -> None:
        self.scene = sim.scene.copy()
        self.temperature = sim.scene.bodies.temperature.copy()
        self.contact = np.array(network.conductance, dtype=float, copy=True)
        self.radiation = np.array(network.radiation, dtype=float, copy=True)
        self.conductance = self.contact + self.radiation
        self.normal_force = np.array(sim.heat.frozen_force, dtype=float, copy=True)
        if sim.heat.punch_capacity is not None:
            self.punch_temperature = float(sim.heat.stepper.punch_temperature)


class CoolingPunch:
    """A punch with a heat capacity (``punch.capacity``) as the FEM's reservoir temperature.

    As in the DEM (:class:`dem.thermal.ThermalStepper`), the punch is one body of m·c_p
    whose temperature falls, after each step, by the heat it gave the bed in that step
    over m·c_p; a step's load uses the temperature the step before left (lagged one step).
    So T_p = T_p0 − Q_punch/(m·c_p) after every step, Q_punch the FEM ledger's punch term.

    Parameters
    ----------
    temperature : the punch's temperature at the freeze [K]
    capacity : its m·c_p [J/K]
    """

    def __init__(self, temperature: float, capacity: float) -> None:
        self.initial = float(temperature)
        self.temperature = float(temperature)
        self.capacity = float(capacity)

    def __call__(self, x, t):  # the FEM boundary's f(x, t): the same at every point
        return self.temperature

    def after_step(self, rates: dict, dt: float) -> None:
        """The step's heat given by the punch: its rate [W] (positive into the bed) × dt."""
        self.temperature -= dt * float(rates.get("punch", 0.0)) / self.capacity


@dataclass
class DemRun:
    """A finished DEM run: the simulation (its heat outputs, its heat model), the state at
    the freeze (``frozen``) and the wall times of its phases [s]."""

    simulation: Simulation
    frozen: FrozenNetwork
    timings: dict


def run_dem(case: Case, run_dir: RunDirectory | None = None) -> DemRun:
    """The DEM run of a case, keeping the state at the freeze (the continuum's source).

    Raises
    ------
    RunError
        heat off, or the mechanics never froze (heat.freeze = false, or the bed not at rest
        within run.duration): the comparison window starts at the freeze.
    """
    timings: dict[str, float] = {}
    started = time.perf_counter()
    scene = build_scene(case)
    simulation = Simulation(case, scene, run_dir)
    if simulation.heat is None:
        raise RunError("heat.enabled = false: there is no temperature field to compare")
    frozen = FrozenNetwork()
    simulation.add_observer(frozen)
    simulation.run()
    timings["dem"] = time.perf_counter() - started
    for phase in simulation.phases:
        timings[f"dem_{phase.name.split()[0]}"] = phase.wall_time
    if not frozen.frozen:
        raise RunError(
            "the DEM run never froze its mechanics (heat.freeze = false, or the bed not at "
            "rest within run.duration): the comparison window starts at the freeze"
        )
    return DemRun(simulation, frozen, timings)


@dataclass
class Marched:
    """Both models at the DEM's heat outputs.

    ``run_times`` (n_times,) the outputs' times on the run's clock [s] (heat.csv's, the
    state files' and the PVDs': docs/state-format.md, One clock), ``heating_start`` the
    first of them (the freeze) [s] and ``times`` (n_times,) the time since then [s] (a
    derived axis, from the heat model's clock); ``dem_theta``, ``fem_theta``
    (n_times, N) θ at the particle centres (NaN where a centre is outside the mesh);
    ``fem_nodal``, ``dem_nodal`` (n_times, n_dofs) the FEM nodal θ and the DEM θ
    coarse-grained onto the nodes (None without a coarse-graining); ``fem_probes``
    (n_times, n_probes) θ at the probe points; per output the FEM's heat rates into the
    domain per boundary part ``fem_rates`` [W], its stored heat and ledger residual [J] and
    its ledger terms ``fem_terms`` [J] (cumulative from the freeze); ``solver`` the
    TransientSolver at the end.
    """

    times: np.ndarray
    dem_theta: np.ndarray
    fem_theta: np.ndarray
    fem_nodal: np.ndarray | None
    dem_nodal: np.ndarray | None
    fem_probes: np.ndarray | None
    fem_rates: list[dict] = field(default_factory=list)
    fem_stored: list[float] = field(default_factory=list)
    fem_residual: list[float] = field(default_factory=list)
    fem_terms: list[dict] = field(default_factory=list)
    solver: object = None
    run_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    heating_start: float = 0.0


def march(
    problem,
    simulation: Simulation,
    *,
    initial,
    centres: np.ndarray,
    cold: float,
    hot: float,
    coarse: Callable[[np.ndarray], np.ndarray] | None = None,
    probe_points: np.ndarray | None = None,
    bodies: tuple = (),
) -> Marched:
    """Advance the FEM ``problem`` over the DEM run's heating window, recording both fields.

    Parameters
    ----------
    problem : the continuum's HeatProblem (its reservoir temperatures functions of the DEM's
        heat clock, or constants)
    simulation : the finished DEM run (its ``heat_outputs``, case, heat stepper)
    initial : the FEM field at the freeze [K]: nodal values or a number
    centres : (N, d_mesh) the particle centres in the mesh's coordinates [m]
    cold, hot : T_0 and T_hot of θ [K]
    coarse : the DEM θ (N,) → the coarse-grained DEM θ at the FEM nodes, or None
    probe_points : (n, d_mesh) where to record the FEM θ besides the centres, or None
    bodies : reservoirs whose temperature follows the heat they give (:class:`CoolingPunch`):
        told each step's rates and Δt after the step

    The FEM takes the DEM's heat step and scheme (backward Euler, or Crank–Nicolson after the
    DEM's start-up steps of backward Euler) from the time of the first heat output (the
    freeze) on the DEM heat model's clock (``heat_time`` of each output: the clock the
    reservoir schedules are functions of; an output without it is on one clock with the
    run), and records each output at the DEM's times on the run's clock (``run_times``).
    """
    from fem_reference import Probes, TransientSolver

    case = simulation.case
    outputs = simulation.heat_outputs
    heat_times = [row.get("heat_time", row["time"]) for row in outputs]
    start = heat_times[0]
    crank_nicolson = case.heat.integrator == "crank_nicolson"
    startup = simulation.heat.stepper.parameters.startup_steps if crank_nicolson else 0
    solver = TransientSolver(problem, case.heat.dt, theta=0.5 if crank_nicolson else 1.0,
                             initial=initial, time=start, startup_steps=startup)  # fmt: skip
    at_centres = Probes(problem, centres, allow_outside=True)
    probes = Probes(problem, probe_points, allow_outside=True) if probe_points is not None else None
    times, dem, fem, fem_nodal, dem_nodal, fem_probes = [], [], [], [], [], []
    result = Marched(np.zeros(0), np.zeros(0), np.zeros(0), None, None, None)
    with Progress("FEM", heat_times[-1] - start, "s") as progress:
        before = [solver.time]

        def after_step(solver) -> None:  # the step just taken: to the bodies, to the bar
            for body in bodies:
                body.after_step(solver.rates, solver.time - before[0])
            before[0] = solver.time
            progress.update(solver.time - start)

        for row, target in zip(outputs, heat_times, strict=True):
            # Steps of the DEM's Δt to the output exactly (the DEM's steps land on it, so
            # these are the same steps; fem_reference.TransientSolver.advance).
            solver.advance(target, after_step)
            dem_row = theta(row["temperature"], cold, hot)
            # The heating time of the output: both clocks are sums of steps, so their
            # difference carries their round-off (4.999999999999999 for 5 s after a freeze
            # at 0.427 s); to the nanosecond, far below any step, it is the time the case set.
            times.append(round(target - start, 9))
            dem.append(dem_row)
            fem.append(theta(at_centres(solver.temperature), cold, hot))
            if coarse is not None:
                fem_nodal.append(theta(solver.temperature, cold, hot))
                dem_nodal.append(coarse(dem_row))
            if probes is not None:
                fem_probes.append(theta(probes(solver.temperature), cold, hot))
            result.fem_rates.append({k: float(v) for k, v in solver.rates.items()})
            result.fem_stored.append(float(solver.ledger.stored))
            result.fem_residual.append(float(solver.ledger.residual))
            result.fem_terms.append({k: float(v) for k, v in solver.ledger.terms.items()})
    result.times = np.array(times)
    result.run_times = np.array([float(row["time"]) for row in outputs])
    result.heating_start = float(result.run_times[0])
    result.dem_theta, result.fem_theta = np.array(dem), np.array(fem)
    if coarse is not None:
        result.fem_nodal, result.dem_nodal = np.array(fem_nodal), np.array(dem_nodal)
    if probes is not None:
        result.fem_probes = np.array(fem_probes)
    result.solver = solver
    return result
