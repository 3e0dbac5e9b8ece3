"""Heat in the packing: one temperature per particle, the conductance network, its integrators
and an exact energy ledger.

Paper eq. (7), with reservoirs and radiation (DESIGN.md, Heat):

    C_i dT_i/dt = Σ_j H_ij (T_j − T_i) + Σ_k H_ik (T_k(t) − T_i) + G_i (T_a − T_i)

over the particle contacts j, the reservoir contacts k (walls and punch at imposed
temperatures T_k(t), an adiabatic wall conducting nothing) and the air, G_i = H_v 4πR_i².
A *held* particle (a case's ``heat.held_particles``) is a reservoir too: its temperature
is imposed, its row of the system is T_i = const, and its contacts with free particles
are reservoir contacts of those (their heat in the ledger as ``reservoirs["held"]``); its
own exchanges with walls, the punch and the air are the holder's business and count nowhere.
Radiation, when on, adds linearised conductances to the same rows (dem.radiation). In
matrix form C dT/dt = −A T + b(t), A = L + D (L the Laplacian of the particle contacts,
D = diag(Σ_k H_ik + G_i)), b = Σ_k H_ik T_k + G_i T_a.

Integrators, for a step Δt with A fixed over the step:

* ``explicit`` (forward Euler): sub-steps of at most ``safety`` × min_i C_i/A_ii, the
  positivity limit, under which no temperature leaves the range of its neighbours';
* ``backward_euler``: (C/Δt + A) T¹ = C/Δt T⁰ + b(t¹), unconditionally stable and
  positive (a discrete maximum principle at any step);
* ``crank_nicolson``: (C/Δt + A/2) T¹ = (C/Δt − A/2) T⁰ + (b⁰ + b¹)/2, second order,
  started with ``startup_steps`` backward-Euler steps to damp the first transient. Stable
  at any step but monotone only up to Δt = 2 min_i C_i/A_ii (twice the explicit limit:
  beyond it the diagonal of C/Δt − A/2 turns negative and a mode decays by a negative
  factor, down to −1 as Δt → ∞): larger steps overshoot the bounds of the maximum
  principle and oscillate about the solution; the stepper warns once (``on_warning``).

The explicit scheme refuses (InputError on ``heat.integrator``) a step that would need
more than ``MAX_EXPLICIT_SUBSTEPS`` sub-steps: it would run for hours where backward
Euler takes one solve.

The sparse system is factorised (scipy's SuperLU) once per matrix: once for a frozen
network, again whenever the conductances change.

**Energy ledger.** Each term is integrated from its own fluxes, evaluated at the very
temperatures the scheme uses over the step (T¹ for backward Euler, (T⁰ + T¹)/2 for
Crank–Nicolson, T⁰ for each explicit sub-step): heat given by each reservoir (positive into
the bed), taken from the air, radiated to the reservoirs; the stored heat is
Σ C_i (T_i − T_i⁰) from the temperatures alone. The scheme's own balance then makes the
residual stored − (reservoirs + air + radiated) round-off small, and a bug in any term
shows in it.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sparse
from scipy.sparse.linalg import splu

from dem.contacts import SPHERE_PUNCH, SPHERE_SPHERE, SPHERE_WALL
from dem.errors import InputError
from dem.scene import Scene

__all__ = [
    "INTEGRATORS",
    "EnergyLedger",
    "HeatNetwork",
    "TemperatureSchedule",
    "ThermalParameters",
    "ThermalStepper",
]

INTEGRATORS = ("explicit", "backward_euler", "crank_nicolson")
#: Largest number of explicit sub-steps in one step before the scheme refuses the step.
MAX_EXPLICIT_SUBSTEPS = 100_000


@dataclass(frozen=True)
class TemperatureSchedule:
    """A reservoir temperature in time: ``initial`` until ``start``, then ramped linearly
    to ``final`` over ``ramp_time`` (a step when ``ramp_time`` is 0) [K, s; times from the
    start of heating]. A step at ``start`` > 0 is taken by the first step ending after it
    (backward Euler: the step whose end time is past ``start``)."""

    initial: float
    final: float
    ramp_time: float = 0.0
    start: float = 0.0

    def __call__(self, time: float) -> float:
        elapsed = time - self.start
        if self.start > 0.0 and elapsed < 0.0:
            return self.initial
        if self.ramp_time <= 0.0 or elapsed >= self.ramp_time:
            return self.final
        return self.initial + (self.final - self.initial) * max(elapsed, 0.0) / self.ramp_time


@dataclass(frozen=True)
class ThermalParameters:
    """How the heat equation is advanced.

    Attributes
    ----------
    integrator : one of :data:`INTEGRATORS`
    safety : fraction of the explicit positivity limit a sub-step may use, in (0, 1]
    startup_steps : backward-Euler steps before Crank–Nicolson
    """

    integrator: str = "backward_euler"
    safety: float = 0.5
    startup_steps: int = 2

    def __post_init__(self) -> None:
        if self.integrator not in INTEGRATORS:
            raise InputError(
                "heat.integrator", self.integrator, f"must be one of {', '.join(INTEGRATORS)}"
            )
        # Not case keys (a case sets only heat.integrator): a wrong value is the caller's bug.
        if not 0.0 < self.safety <= 1.0:
            raise ValueError(f"ThermalParameters.safety = {self.safety!r}: must be in (0, 1]")
        if self.startup_steps < 0:
            raise ValueError(
                f"ThermalParameters.startup_steps = {self.startup_steps!r}: must be >= 0"
            )


@dataclass
class EnergyLedger:
    """Cumulated heat [J] since the start of heating; reservoirs give heat into the bed (> 0).

    ``reservoirs`` maps each reservoir's name (a wall's name, or "punch") to the heat it
    gave by conduction (and radiation to it, when on, is in ``radiated``).
    """

    reservoirs: dict[str, float] = field(default_factory=dict)
    air: float = 0.0
    radiated: float = 0.0
    stored: float = 0.0
    #: Σ C_i |T_i − T_i⁰| [J]: the heat that moved, the scale of a closed system's residual.
    moved: float = 0.0

    @property
    def supplied(self) -> float:
        """Heat into the bed from every source [J]."""
        return sum(self.reservoirs.values()) + self.air + self.radiated

    @property
    def residual(self) -> float:
        """stored − supplied [J]: round-off small when every term is right."""
        return self.stored - self.supplied

    @property
    def scale(self) -> float:
        """The largest cumulated term, or the heat moved if larger [J]: the residual's scale."""
        terms = [
            abs(self.stored),
            abs(self.air),
            abs(self.radiated),
            *map(abs, self.reservoirs.values()),
        ]
        return max([*terms, self.moved])


class HeatNetwork:
    """The linear system C dT/dt = −A T + b of a scene's contact network at one moment.

    Parameters
    ----------
    scene : the scene (its candidate table defines the rows)
    conductance : (n_candidates,) contact conductance of each row [W/K], ≥ 0
    air_conductance : (N,) G_i = H_v 4πR_i² of each particle [W/K], ≥ 0
    radiation : (n_candidates,) linearised radiative conductance of each row [W/K], or None
    adiabatic_walls : (n_walls,) bool, walls that conduct nothing
    held_temperature : (N,) imposed temperature of each held particle [K], NaN for a free
        one; None: none held (see the module docstring)
    """

    def __init__(
        self,
        scene: Scene,
        conductance: np.ndarray,
        air_conductance: np.ndarray,
        radiation: np.ndarray | None = None,
        adiabatic_walls: np.ndarray | None = None,
        held_temperature: np.ndarray | None = None,
    ) -> None:
        table = scene.candidates
        n = scene.bodies.count
        self.count = n
        self.capacity = scene.bodies.heat_capacity
        if np.any(conductance < 0) or not np.all(np.isfinite(conductance)):
            raise ValueError("contact conductances must be finite and >= 0")
        conductance = conductance.astype(np.float64, copy=True)
        radiation = (
            np.zeros(table.count) if radiation is None else radiation.astype(np.float64, copy=True)
        )
        walls = table.kind == SPHERE_WALL
        if adiabatic_walls is not None and np.any(adiabatic_walls):
            closed = walls & adiabatic_walls[np.where(walls, table.antagonist, 0)]
            conductance[closed] = 0.0
            radiation[closed] = 0.0
        if held_temperature is None:
            held_temperature = np.full(n, np.nan)
        self.held_temperature = np.asarray(held_temperature, dtype=np.float64).copy()
        #: (N,) bool: the held particles.
        self.held = np.isfinite(self.held_temperature)
        pairs = table.kind == SPHERE_SPHERE
        if self.held.any():
            # A held particle's exchanges with reservoirs and the air are the holder's.
            off = ~pairs & self.held[table.candidate]
            conductance[off] = 0.0
            radiation[off] = 0.0
            air_conductance = np.where(self.held, 0.0, air_conductance)
        self.kind = table.kind
        self.candidate = table.candidate
        self.antagonist = table.antagonist
        self.conductance = conductance
        self.radiation = radiation
        self.air_conductance = air_conductance
        self.wall_names = scene.walls.names

        total = conductance + radiation
        i, j, h = table.candidate[pairs], table.antagonist[pairs], total[pairs]
        held_i, held_j = self.held[i], self.held[j]
        diagonal = air_conductance.astype(np.float64, copy=True)
        # A free end's diagonal takes its contact whether the other end is free or held;
        # the Laplacian's off-diagonal pairs only free with free.
        np.add.at(diagonal, i[~held_i], h[~held_i])
        np.add.at(diagonal, j[~held_j], h[~held_j])
        reservoir = ~pairs
        np.add.at(diagonal, table.candidate[reservoir], total[reservoir])
        self.diagonal = diagonal
        free = ~held_i & ~held_j
        #: Pair rows with exactly one end held: (row index, free end, held end).
        one = np.flatnonzero(pairs)[held_i != held_j]
        self._held_rows = (
            one,
            np.where(self.held[table.candidate[one]], table.antagonist[one], table.candidate[one]),
            np.where(self.held[table.candidate[one]], table.candidate[one], table.antagonist[one]),
        )
        i, j, h = i[free], j[free], h[free]
        rows = np.concatenate([i, j, np.arange(n)])
        cols = np.concatenate([j, i, np.arange(n)])
        values = np.concatenate([-h, -h, diagonal])
        self.matrix = sparse.csc_matrix((values, (rows, cols)), shape=(n, n))
        self._factor: tuple[float, float, object] | None = None

    # --------------------------------------------------------------- sources
    def reservoir_temperature(
        self, wall_temperature: np.ndarray, punch_temperature: float
    ) -> np.ndarray:
        """Temperature of each row's antagonist when it is a reservoir (NaN for particle rows)."""
        value = np.full(self.kind.shape[0], np.nan)
        walls = self.kind == SPHERE_WALL
        value[walls] = wall_temperature[self.antagonist[walls]]
        value[self.kind == SPHERE_PUNCH] = punch_temperature
        return value

    def source(self, reservoir_temperature: np.ndarray, air_temperature: float) -> np.ndarray:
        """b = Σ_k (H_ik + G^rad_ik) T_k + G_i T_a [W] for the given reservoir temperatures."""
        b = self.air_conductance * air_temperature
        rows = self.kind != SPHERE_SPHERE
        np.add.at(
            b,
            self.candidate[rows],
            (self.conductance[rows] + self.radiation[rows]) * reservoir_temperature[rows],
        )
        row, free, held = self._held_rows
        if row.size:
            total = self.conductance[row] + self.radiation[row]
            np.add.at(b, free, total * self.held_temperature[held])
        return b

    def explicit_limit(self) -> float:
        """min_i C_i / A_ii [s]: the largest forward-Euler step that keeps T positive-combined."""
        with np.errstate(divide="ignore"):
            limits = np.where(self.diagonal > 0, self.capacity / self.diagonal, np.inf)
        return float(limits.min()) if limits.size else np.inf

    def forget_factorisation(self) -> None:
        """Drop the cached factorisation: the next :meth:`solve` factorises again (to time
        it, or to deep-copy the network: a SuperLU object cannot be copied)."""
        self._factor = None

    def solve(self, dt: float, weight: float, rhs: np.ndarray) -> np.ndarray:
        """Solve (C/Δt + weight·A) x = rhs, factorising once per (Δt, weight)."""
        if self._factor is None or self._factor[0] != dt or self._factor[1] != weight:
            system = sparse.diags(self.capacity / dt) + weight * self.matrix
            self._factor = (dt, weight, splu(sparse.csc_matrix(system)))
        return self._factor[2].solve(rhs)

    # --------------------------------------------------------------- fluxes
    def heat_flow(self, temperature: np.ndarray, reservoir_temperature: np.ndarray) -> np.ndarray:
        """Heat flow of each row, H (T_candidate − T_antagonist) [W], positive from the
        candidate to the antagonist (DESIGN.md's sign), radiation included."""
        other = np.where(
            self.kind == SPHERE_SPHERE, temperature[self.antagonist], reservoir_temperature
        )
        return (self.conductance + self.radiation) * (temperature[self.candidate] - other)

    def ledger_increments(
        self,
        temperature: np.ndarray,
        reservoir_temperature: np.ndarray,
        air_temperature: float,
        dt: float,
    ) -> tuple[dict[str, float], float, float]:
        """Heat over Δt at constant ``temperature``: by reservoir (conduction, into the bed),
        from the air, and radiated from the reservoirs into the bed [J]."""
        rows = self.kind != SPHERE_SPHERE
        difference = np.where(rows, reservoir_temperature - temperature[self.candidate], 0.0)
        conduction = self.conductance * difference * dt
        radiation = self.radiation * difference * dt
        walls = self.kind == SPHERE_WALL
        by_wall = np.bincount(
            self.antagonist[walls], weights=conduction[walls], minlength=len(self.wall_names)
        )
        reservoirs = {name: float(by_wall[k]) for k, name in enumerate(self.wall_names)}
        reservoirs["punch"] = float(conduction[self.kind == SPHERE_PUNCH].sum())
        row, free, held = self._held_rows
        if self.held.any():
            total = self.conductance[row] + self.radiation[row]
            reservoirs["held"] = float(
                np.sum(total * (self.held_temperature[held] - temperature[free])) * dt
            )
        air = float(np.sum(self.air_conductance * (air_temperature - temperature)) * dt)
        return reservoirs, air, float(radiation.sum())


class ThermalStepper:
    """Advances the particle temperatures of a scene over a network, keeping the ledger.

    Parameters
    ----------
    scene : the scene whose ``bodies.temperature`` [K] is advanced in place
    parameters : the integrator
    wall_schedules : one TemperatureSchedule per wall (its imposed temperature in time)
    punch_schedule : the punch's, or None
    air_temperature : T_a [K]
    on_substep : called with (number of sub-steps, limit [s]) when the explicit scheme
        sub-steps, so the caller can log it
    on_warning : called with a message when a step is beyond Crank–Nicolson's monotonicity
        limit (once per stepper); None: a Python ``RuntimeWarning``
    punch_capacity : m·c_p of a punch that is a body, not a reservoir [J/K], or None. Its
        temperature starts at ``punch_schedule(0)`` and falls, after each (sub-)step, by the
        heat it gave over that step divided by m·c_p (the ledger's own increment): lagged by
        one step, so T_p(t) = T_p(0) − Q_punch(t)/(m·c_p) holds to round-off, and the lag is
        small while Δt ≪ m·c_p/ΣH of its contacts
    """

    def __init__(
        self,
        scene: Scene,
        parameters: ThermalParameters,
        wall_schedules: list[TemperatureSchedule],
        punch_schedule: TemperatureSchedule | None,
        air_temperature: float,
        on_substep: Callable[[int, float], None] | None = None,
        on_warning: Callable[[str], None] | None = None,
        punch_capacity: float | None = None,
    ) -> None:
        self.scene = scene
        self.punch_capacity = punch_capacity
        #: The temperature of a capacity punch now [K] (None: the punch is a reservoir).
        self.punch_temperature = (
            None if punch_capacity is None or punch_schedule is None else punch_schedule(0.0)
        )
        self.parameters = parameters
        self.wall_schedules = wall_schedules
        self.punch_schedule = punch_schedule
        self.air_temperature = air_temperature
        self.on_substep = on_substep
        self.on_warning = on_warning
        #: Largest Δt / (2 min C_i/A_ii) of the Crank–Nicolson steps so far (> 1: not monotone).
        self.crank_nicolson_ratio = 0.0
        self.initial = scene.bodies.temperature.copy()
        self.time = 0.0
        self.steps = 0
        self.ledger = EnergyLedger(
            reservoirs={name: 0.0 for name in scene.walls.names} | {"punch": 0.0}
        )
        self.max_substeps = 1

    def state(self) -> dict:
        """What a bitwise restart needs: the clock, the step count (the Crank–Nicolson
        start-up counts it), the largest explicit sub-step count, the temperatures the
        stored heat is measured from and the ledger. Plain Python values and one array;
        the schedules are functions of :attr:`time` and need nothing saved."""
        ledger = self.ledger
        return {
            "time": self.time,
            "steps": self.steps,
            "max_substeps": self.max_substeps,
            "punch_temperature": self.punch_temperature,
            "initial": self.initial.copy(),
            "ledger": {
                "reservoirs": dict(ledger.reservoirs),
                "air": ledger.air,
                "radiated": ledger.radiated,
                "stored": ledger.stored,
                "moved": ledger.moved,
            },
        }

    def restore(self, state: dict) -> None:
        """Continue from :meth:`state` (the scene's temperatures are restored with the scene)."""
        initial = np.asarray(state["initial"], dtype=np.float64)
        if initial.shape != self.initial.shape:
            raise InputError(
                "checkpoint.heat.initial", initial.shape, f"must be {self.initial.shape}"
            )
        self.time = float(state["time"])
        self.steps = int(state["steps"])
        self.max_substeps = int(state["max_substeps"])
        if state.get("punch_temperature") is not None:
            self.punch_temperature = float(state["punch_temperature"])
        self.initial = initial.copy()
        ledger = state["ledger"]
        self.ledger = EnergyLedger(
            reservoirs={name: float(value) for name, value in ledger["reservoirs"].items()},
            air=float(ledger["air"]),
            radiated=float(ledger["radiated"]),
            stored=float(ledger["stored"]),
            moved=float(ledger["moved"]),
        )

    def reservoir_temperatures(self, time: float) -> tuple[np.ndarray, float]:
        walls = np.array([schedule(time) for schedule in self.wall_schedules])
        punch = self.punch_schedule(time) if self.punch_schedule is not None else np.nan
        if self.punch_temperature is not None:
            punch = self.punch_temperature  # a body: its own temperature, whatever the time
        return walls, punch

    def step(self, network: HeatNetwork, dt: float, integrator: str | None = None) -> None:
        """Advance the temperatures by ``dt`` [s] over ``network`` (fixed over the step);
        ``integrator`` overrides the parameters' for this step (one of :data:`INTEGRATORS`)."""
        if not dt > 0:
            raise InputError("heat.dt", dt, "must be > 0")
        temperature = self.scene.bodies.temperature
        t0, t1 = self.time, self.time + dt
        integrator = integrator or self.parameters.integrator
        if integrator == "crank_nicolson" and self.steps < self.parameters.startup_steps:
            integrator = "backward_euler"
        if integrator == "explicit":
            limit = network.explicit_limit()
            substeps = (
                max(1, int(np.ceil(dt / (self.parameters.safety * limit))))
                if np.isfinite(limit)
                else 1
            )
            if substeps > MAX_EXPLICIT_SUBSTEPS:
                raise InputError(
                    "heat.integrator",
                    "explicit",
                    f"a step of {dt:.3g} s would need {substeps} sub-steps (positivity limit "
                    f"{limit:.3g} s, more than {MAX_EXPLICIT_SUBSTEPS}): use backward_euler",
                )
            if substeps > 1 and substeps > self.max_substeps and self.on_substep is not None:
                self.on_substep(substeps, limit)
            self.max_substeps = max(self.max_substeps, substeps)
            h = dt / substeps
            for k in range(substeps):
                reservoir = network.reservoir_temperature(*self.reservoir_temperatures(t0 + k * h))
                rate = (
                    network.source(reservoir, self.air_temperature) - network.matrix @ temperature
                )
                self._account(network, temperature, reservoir, h)
                temperature += h * rate / network.capacity
        elif integrator == "backward_euler":
            reservoir = network.reservoir_temperature(*self.reservoir_temperatures(t1))
            rhs = network.capacity / dt * temperature + network.source(
                reservoir, self.air_temperature
            )
            new = network.solve(dt, 1.0, rhs)
            self._account(network, new, reservoir, dt)
            temperature[:] = new
        else:
            self._check_monotone(network, dt)
            reservoir0 = network.reservoir_temperature(*self.reservoir_temperatures(t0))
            reservoir1 = network.reservoir_temperature(*self.reservoir_temperatures(t1))
            b = 0.5 * (
                network.source(reservoir0, self.air_temperature)
                + network.source(reservoir1, self.air_temperature)
            )
            rhs = network.capacity / dt * temperature - 0.5 * (network.matrix @ temperature) + b
            new = network.solve(dt, 0.5, rhs)
            self._account(network, 0.5 * (temperature + new), 0.5 * (reservoir0 + reservoir1), dt)
            temperature[:] = new
        if network.held.any():
            # Their rows are T = const; the solve's round-off is not let through.
            temperature[network.held] = network.held_temperature[network.held]
        if not np.all(np.isfinite(temperature)):
            bad = int(np.flatnonzero(~np.isfinite(temperature))[0])
            raise FloatingPointError(f"the temperature of particle {bad} is not finite")
        self.time = t1
        self.steps += 1
        change = network.capacity * (temperature - self.initial)
        self.ledger.stored = float(change.sum())
        self.ledger.moved = float(np.abs(change).sum())

    def _check_monotone(self, network: HeatNetwork, dt: float) -> None:
        """Warn once when a Crank–Nicolson step exceeds 2 min C_i/A_ii, its positivity limit."""
        ratio = dt / (2.0 * network.explicit_limit())
        first = ratio > 1.0 and self.crank_nicolson_ratio <= 1.0
        self.crank_nicolson_ratio = max(self.crank_nicolson_ratio, ratio)
        if not first:
            return
        message = (
            f"heat.integrator = crank_nicolson at a step of {dt:.3g} s, {ratio:.3g} times its "
            f"monotonicity limit 2 min C/A_ii = {2.0 * network.explicit_limit():.3g} s: "
            "temperatures may overshoot the bounds of the maximum principle and oscillate "
            "(backward_euler keeps them at any step)"
        )
        if self.on_warning is not None:
            self.on_warning(message)
        else:
            warnings.warn(message, RuntimeWarning, stacklevel=3)

    def _account(
        self, network: HeatNetwork, temperature: np.ndarray, reservoir: np.ndarray, dt: float
    ) -> None:
        reservoirs, air, radiated = network.ledger_increments(
            temperature, reservoir, self.air_temperature, dt
        )
        for name, value in reservoirs.items():
            self.ledger.reservoirs[name] = self.ledger.reservoirs.get(name, 0.0) + value
        if self.punch_temperature is not None:
            self.punch_temperature -= reservoirs["punch"] / self.punch_capacity
        self.ledger.air += air
        self.ledger.radiated += radiated
