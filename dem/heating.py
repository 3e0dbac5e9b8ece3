"""The thermal model of a case: its laws, reservoirs, probes and outputs, over a run.

:class:`HeatModel` turns a case's ``[heat]`` section into the pieces of :mod:`dem.thermal`:
the conductance law (:mod:`dem.conductance`), the convection coefficient of every particle
(:mod:`dem.air`, once: T_a is constant), radiation when on (:mod:`dem.radiation`), the
reservoir schedules (each wall at its temperature — ``box.hot_walls`` at
``box.hot_temperature`` from ``box.hot_from`` on —, adiabatic walls closed, the punch at its
temperature, stepped or ramped from the start of heating), the held particles
(``heat.held_particles``, reservoirs at their ``heat.held_temperatures``) and the probes
(:func:`probe_particles` under a punch, :func:`case_probes` anywhere). The simulation calls
:meth:`HeatModel.advance` after each mechanical step while the mechanics runs (the network
rebuilt from that step's forces), and :meth:`HeatModel.advance` with a frozen network once
the bed is at rest.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from cases.loader import Case
from cases.schema import celsius
from dem.air import air_properties, convection_coefficient
from dem.conductance import ConductanceLaw, contact_conductance
from dem.contacts import SPHERE_PUNCH, SPHERE_SPHERE, SPHERE_WALL
from dem.errors import InputError
from dem.radiation import radiation_conductance
from dem.scene import Scene
from dem.thermal import HeatNetwork, TemperatureSchedule, ThermalParameters, ThermalStepper

__all__ = ["GAS_DOUBLE_COUNT", "HeatModel", "case_probes", "held_temperatures", "probe_particles"]

#: The warning of convection to ambient air beside gas-gap conduction (log and describe()).
GAS_DOUBLE_COUNT = (
    "convection to the air at air.temperature is on (heat.convection = {convection}) together "
    "with gas-gap conduction (heat.conductance = {law}): inside a closed bed the still gas is "
    "counted twice, once as conduction between the grains and once as a sink from every grain "
    "to a reservoir at air.temperature (Nu = 2 at rest is conduction into an unbounded gas, "
    "which a packed bed has not); set heat.convection = 'none' for a closed bed"
)


def case_probes(
    scene: Scene, probes: list[dict], require_particles: bool = True
) -> tuple[dict[str, int], dict[str, np.ndarray]]:
    """The named probes of ``heat.probes`` where the particles are now.

    Returns the point probes (name → index of the particle nearest the point) and the
    region probes (name → indices, sorted, of the particles whose centres lie in the box
    [low, high], bounds included), a thermocouple's mean. ``require_particles`` false
    accepts an empty box (the check of a case before its bed has settled).

    Raises
    ------
    InputError
        ``heat.probes[k]``: a coordinate list of the wrong length, a box with low > high,
        a box holding no particle, a name given twice.
    """
    points: dict[str, int] = {}
    regions: dict[str, np.ndarray] = {}
    position = scene.bodies.position
    for k, probe in enumerate(probes):
        name = probe["name"]
        where = f"heat.probes[{k}]"
        if name in points or name in regions:
            raise InputError(f"{where}.name", name, "is the name of another probe")
        for key in ("point", "low", "high"):
            if key in probe and len(probe[key]) != scene.dim:
                raise InputError(
                    f"{where}.{key}", probe[key], f"must have {scene.dim} components (case.dim)"
                )
        if "point" in probe:
            point = np.asarray(probe["point"], dtype=np.float64)
            points[name] = int(np.argmin(np.sum((position - point) ** 2, axis=1)))
            continue
        low = np.asarray(probe["low"], dtype=np.float64)
        high = np.asarray(probe["high"], dtype=np.float64)
        if np.any(low > high):
            raise InputError(f"{where}.low", probe["low"], f"must be <= high = {probe['high']}")
        inside = np.flatnonzero(np.all((position >= low) & (position <= high), axis=1))
        if inside.size == 0 and require_particles:
            raise InputError(
                where, {"low": probe["low"], "high": probe["high"]},
                "holds no particle centre when the heating starts",
            )  # fmt: skip
        regions[name] = inside.astype(np.int64)
    return points, regions


def held_temperatures(case: Case, count: int) -> np.ndarray | None:
    """(N,) imposed temperature of each held particle [K], NaN for the others; None when
    the case holds none.

    Raises
    ------
    InputError
        ``heat.held_particles`` with an index out of range or repeated,
        ``heat.held_temperatures_celsius`` of another length than 1 or the indices'.
    """
    heat = case.heat
    indices = list(heat.held_particles)
    if not indices:
        if heat.held_temperatures:
            raise InputError(
                "heat.held_temperatures_celsius", list(heat.held_temperatures),
                "is read only with heat.held_particles",
            )  # fmt: skip
        return None
    bad = [k for k in indices if k >= count]
    if bad:
        raise InputError("heat.held_particles", bad[0], f"must be < the particle count {count}")
    if len(set(indices)) != len(indices):
        raise InputError("heat.held_particles", indices, "holds an index twice")
    values = list(heat.held_temperatures)
    if len(values) not in (1, len(indices)):
        raise InputError(
            "heat.held_temperatures_celsius", [celsius(v) for v in values],
            f"must hold 1 or {len(indices)} values (one per held particle)",
        )  # fmt: skip
    held = np.full(count, np.nan)
    held[np.array(indices, dtype=np.int64)] = values if len(values) > 1 else values[0]
    return held


def probe_particles(scene: Scene, depths: list[float]) -> dict[str, int]:
    """Probe particles: the nearest to points on the punch's axis, ``depths`` mean diameters
    below its face, and one beside the punch (two mean diameters beyond its edge, one below
    its face; none when that is outside the box, beside a lid). Names ``axis_<depth>d``
    and ``beside``."""
    punch = scene.punch
    bodies = scene.bodies
    if punch is None or bodies.count == 0:
        return {}
    diameter = 2.0 * float(bodies.radius.mean())
    points = {}
    for depth in depths:
        point = punch.centre.copy()
        point[-1] = punch.face_height - depth * diameter
        points[f"axis_{depth:g}d"] = point
    beside = punch.centre.copy()
    beside[0] = punch.centre[0] + punch.half[0] + 2.0 * diameter
    beside[-1] = punch.face_height - diameter
    if beside[0] < scene.box[0]:  # none beside a lid that spans the box
        points["beside"] = beside
    return {
        name: int(np.argmin(np.sum((bodies.position - point) ** 2, axis=1)))
        for name, point in points.items()
    }


class HeatModel:
    """The heat of one run.

    Parameters
    ----------
    case : the validated case
    scene : its scene; ``bodies.temperature`` is advanced in place
    info : a logging function (message, *arguments), or None
    """

    def __init__(self, case: Case, scene: Scene, info: Callable[..., None] | None = None) -> None:
        heat = case.heat
        self.case = case
        self.scene = scene
        self.info = info or (lambda *args: None)
        # The gas between the grains: air at T_a, unless air.conductivity says otherwise
        # (a measured gas), which leaves the convection reservoir at air.temperature.
        gas_conductivity = (
            case.air.conductivity or air_properties(case.air.temperature).conductivity
        )
        self.law = ConductanceLaw(
            name=heat.conductance,
            constant=heat.constant_conductance,
            wall_constant=heat.wall_conductance,
            tolerance=heat.conduction_tolerance,
            gas_conductivity=gas_conductivity,
            gas_cutoff=heat.gas_cutoff,
            gas_min_gap=heat.gas_min_gap,
        )
        self._warned: set[str] = set()
        self._explicit_coupled = False
        h_v = convection_coefficient(
            heat.convection,
            2.0 * scene.bodies.radius,
            case.air.velocity,
            case.air.temperature,
            constant=heat.convection_coefficient,
            warn=self._warn_once,
        )
        self.air_conductance = h_v * 4.0 * np.pi * scene.bodies.radius**2
        self.convection_on = bool(np.any(self.air_conductance > 0))
        #: Warnings about the case's physics (in the log, once, and in describe()).
        self.warnings: list[str] = []
        if self.convection_on and self.law.uses_gas:
            self.warnings.append(
                GAS_DOUBLE_COUNT.format(convection=heat.convection, law=heat.conductance)
            )
        for message in self.warnings:
            self.info("heat: warning: %s", message)
        names = scene.walls.names
        self.adiabatic = np.array([name in case.box.adiabatic for name in names], dtype=bool)
        bed = case.particles.temperature
        # Each wall at its own temperature (box.hot_walls); the hot ones step from
        # box.temperature at box.hot_from.
        hot = set(case.box.hot_walls)
        wall_schedules = [
            TemperatureSchedule(case.box.temperature, float(t), start=case.box.hot_from)
            if name in hot
            else TemperatureSchedule(float(t), float(t))
            for name, t in zip(names, scene.walls.temperature, strict=True)
        ]
        #: (N,) imposed temperatures of the held particles [K] (NaN: free), or None.
        self.held = held_temperatures(case, scene.bodies.count)
        if self.held is not None:
            mask = np.isfinite(self.held)
            scene.bodies.temperature[mask] = self.held[mask]
        punch_schedule = None
        if scene.punch is not None:
            punch_schedule = TemperatureSchedule(
                bed, case.punch.temperature, case.punch.temperature_ramp,
                start=case.punch.temperature_from,
            )  # fmt: skip
        #: m·c_p of a punch that is a body (``punch.capacity``) [J/K], or None.
        self.punch_capacity = None
        if scene.punch is not None and case.punch.capacity:
            spec = case.punch
            if spec.temperature_ramp > 0 or spec.temperature_from > 0:
                raise InputError(
                    "punch.capacity", True,
                    "a punch with a heat capacity starts at punch.temperature: "
                    "punch.temperature_ramp and punch.temperature_from must be 0",
                )  # fmt: skip
            material = scene.materials.materials[scene.punch.material]
            self.punch_capacity = scene.punch.mass * material.heat_capacity
        self.stepper = ThermalStepper(
            scene,
            ThermalParameters(integrator=heat.integrator),
            wall_schedules,
            punch_schedule,
            case.air.temperature,
            on_substep=lambda count, limit: self.info(
                "heat: explicit step split into %d sub-steps (positivity limit %.3g s)",
                count,
                limit,
            ),
            on_warning=self._warn_once,  # Crank–Nicolson beyond its monotone steps: in run.log
            punch_capacity=self.punch_capacity,
        )
        if self.held is not None or heat.held_region:
            self.stepper.ledger.reservoirs["held"] = 0.0
        if heat.held_region and len(heat.held_region) != 2:
            raise InputError(
                "heat.held_region", [list(p) for p in heat.held_region], "must be [low, high]"
            )
        #: Point probes: name → particle index; region probes: name → particle indices.
        self.probes: dict[str, int] = {}
        self.regions: dict[str, np.ndarray] = {}
        # Checked now (a wrong probe fails at the start, not after the deposition); placed
        # where the particles are when the heating starts (place_probes).
        self.probes, self.regions = case_probes(scene, list(heat.probes), require_particles=False)
        self.probes = probe_particles(scene, heat.probe_depths) | self.probes
        self.network: HeatNetwork | None = None
        self._radiation_age = 0
        self._frozen_force = np.zeros(0)

    # ------------------------------------------------------------------ stages
    def describe(self) -> str:
        """Which thermal terms are on, and why (for the run log)."""
        heat = self.case.heat
        parts = [f"conductance {heat.conductance}", f"integrator {heat.integrator}"]
        if self.convection_on:
            h_v = self.air_conductance / (4.0 * np.pi * self.scene.bodies.radius**2)
            parts.append(
                f"convection {heat.convection} (H_v {h_v.min():.3g}-{h_v.max():.3g} W/(m²·K))"
            )
        elif heat.convection == "none":
            parts.append("convection none (no air term)")
        else:
            parts.append("convection off (H_v = 0)")
        if self.case.air.conductivity:
            parts.append(
                f"gas conductivity {self.law.gas_conductivity:.4g} W/(m·K) (air.conductivity)"
            )
        if self.held is not None:
            parts.append(f"{int(np.isfinite(self.held).sum())} held particles")
        parts.append("radiation on" if heat.radiation else "radiation off")
        if self.adiabatic.any():
            parts.append(
                "adiabatic walls: " + ", ".join(np.array(self.scene.walls.names)[self.adiabatic])
            )
        parts += [f"WARNING: {message}" for message in self.warnings]
        return "; ".join(parts)

    def _warn_once(self, message: str) -> None:
        if message not in self._warned:
            self._warned.add(message)
            self.info("heat: %s", message)

    # ------------------------------------------------------------------ stepping
    def build_network(self, normal_force: np.ndarray) -> HeatNetwork:
        """The network of the scene's current candidates under ``normal_force`` [N] per row."""
        scene = self.scene
        conductance = contact_conductance(scene, self.law, normal_force)
        radiation = None
        if self.case.heat.radiation:
            walls, punch = self.stepper.reservoir_temperatures(self.stepper.time)
            radiation = radiation_conductance(
                scene, scene.bodies.temperature, walls, punch, self.case.heat.radiation_range
            )
        self.network = HeatNetwork(
            scene, conductance, self.air_conductance, radiation, self.adiabatic, self.held
        )
        self._radiation_age = 0
        return self.network

    def advance(self, dt: float, normal_force: np.ndarray | None = None) -> None:
        """One thermal step of ``dt`` [s]: over a network rebuilt from ``normal_force`` (the
        mechanics runs), or over the current one (frozen; re-linearised every
        ``heat.radiation_interval`` steps when radiation is on)."""
        if normal_force is not None or self.network is None:
            self.build_network(
                np.zeros(self.scene.candidates.count) if normal_force is None else normal_force
            )
        elif self.case.heat.radiation and self._radiation_age >= self.case.heat.radiation_interval:
            self.build_network(self._frozen_force)
        self.stepper.step(self.network, dt, self._coupled_integrator(dt, normal_force))
        self._radiation_age += 1

    def _coupled_integrator(self, dt: float, normal_force: np.ndarray | None) -> str | None:
        """The integrator of a step taken with the mechanics (a network new at every step):
        explicit when Δt is within the explicit scheme's positivity limit (safety 1/2), where
        it is as accurate as the implicit schemes and needs no factorisation — backward
        Euler refactorised the network at every 1 ms mechanical step, 12 % of the flagship's
        run (docs/performance.md); otherwise the case's own (None)."""
        if normal_force is None or self.case.heat.integrator == "explicit":
            return None
        limit = self.network.explicit_limit()
        if not dt <= 0.5 * limit:
            return None
        if not self._explicit_coupled:
            self._explicit_coupled = True
            self.info(
                "heat: steps taken with the mechanics are explicit (Δt = %.3g s, positivity "
                "limit %.3g s): no factorisation per mechanical step; heat.integrator = %s "
                "once the mechanics is frozen", dt, limit, self.case.heat.integrator,
            )  # fmt: skip
        return "explicit"

    def place_probes(self) -> None:
        """Choose the probe particles where the particles are now: around the punch
        (``heat.probe_depths``) and the case's named probes (``heat.probes``)."""
        points, self.regions = case_probes(self.scene, list(self.case.heat.probes))
        self.probes = probe_particles(self.scene, self.case.heat.probe_depths) | points
        self._hold_region()

    def _hold_region(self) -> None:
        """Hold the particles in ``heat.held_region`` now (the start of heating): their
        temperature set, and the stored heat measured from it (the jump is imposed, not
        heat any flux brought)."""
        heat = self.case.heat
        if not heat.held_region:
            return
        low, high = (np.asarray(corner, dtype=np.float64) for corner in heat.held_region)
        position = self.scene.bodies.position
        inside = np.flatnonzero(np.all((position >= low) & (position <= high), axis=1))
        if inside.size == 0:
            raise InputError(
                "heat.held_region", [list(p) for p in heat.held_region],
                "holds no particle centre when the heating starts",
            )  # fmt: skip
        if self.held is None:
            self.held = np.full(self.scene.bodies.count, np.nan)
        self.held[inside] = heat.held_region_temperature
        self.scene.bodies.temperature[inside] = heat.held_region_temperature
        self.stepper.initial[inside] = heat.held_region_temperature
        self.network = None  # rebuilt with the held set at the next step
        self.info("heat: %d particles held in heat.held_region", inside.size)

    def freeze(self, normal_force: np.ndarray) -> HeatNetwork:
        """Fix the network under the given (averaged) contact forces [N]; the log says how
        many particles each reservoir touches and what they conduct."""
        self._frozen_force = normal_force
        network = self.build_network(normal_force)
        for name, (count, total) in self.reservoir_contacts().items():
            if count:
                self.info("heat: %s: %d conducting contacts, ΣH = %.4g W/K", name, count, total)
        return network

    def reservoir_contacts(self) -> dict[str, tuple[int, float]]:
        """Per reservoir (each wall, the punch — a lid —, the held particles): the number
        of its contacts that conduct (H > 0) in the current network and their sum ΣH [W/K]
        (radiation included when on). Empty before a network exists."""
        network = self.network
        if network is None:
            return {}
        total = network.conductance + network.radiation
        on = total > 0
        out = {}
        walls = network.kind == SPHERE_WALL
        for k, name in enumerate(network.wall_names):
            rows = on & walls & (network.antagonist == k)
            out[name] = (int(rows.sum()), float(total[rows].sum()))
        rows = on & (network.kind == SPHERE_PUNCH)
        out["punch"] = (int(rows.sum()), float(total[rows].sum()))
        if self.held is not None:
            pairs = network.kind == SPHERE_SPHERE
            one = pairs & on & (network.held[network.candidate] != network.held[network.antagonist])
            out["held"] = (int(one.sum()), float(total[one].sum()))
        return out

    @property
    def frozen_force(self) -> np.ndarray:
        """The normal force per candidate the network was frozen under [N] (empty before)."""
        return self._frozen_force

    # ------------------------------------------------------------------ restarts
    def state(self) -> dict:
        """What a bitwise restart needs: the stepper's :meth:`~dem.thermal.ThermalStepper.state`,
        the probes, the frozen force and the steps since the radiation was last linearised,
        and the network's conductances (the same conductances on the same table give the same
        matrix, bitwise). Plain values and arrays (copies)."""
        network = self.network
        return {
            "stepper": self.stepper.state(),
            "probes": dict(self.probes),
            "regions": {name: index.copy() for name, index in self.regions.items()},
            "held": None if self.held is None else self.held.copy(),
            "radiation_age": self._radiation_age,
            "frozen_force": self._frozen_force.copy(),
            "network": None
            if network is None
            else {"conductance": network.conductance.copy(), "radiation": network.radiation.copy()},
        }

    def restore(self, state: dict) -> None:
        """Continue from :meth:`state` (the temperatures are restored with the scene); the
        network's factorisation is rebuilt at its first solve."""
        self.stepper.restore(state["stepper"])
        self.probes = {name: int(index) for name, index in state["probes"].items()}
        self.regions = {
            name: np.asarray(index, dtype=np.int64).copy()
            for name, index in state.get("regions", {}).items()
        }
        if state.get("held") is not None:
            self.held = np.asarray(state["held"], dtype=np.float64).copy()
        self._radiation_age = int(state["radiation_age"])
        self._frozen_force = np.asarray(state["frozen_force"], dtype=np.float64).copy()
        network = state["network"]
        self.network = None
        if network is not None:
            self.network = HeatNetwork(
                self.scene, np.asarray(network["conductance"], dtype=np.float64),
                self.air_conductance, np.asarray(network["radiation"], dtype=np.float64),
                self.adiabatic, self.held,
            )  # fmt: skip

    # ------------------------------------------------------------------ outputs
    def punch_heat_flow(self) -> float:
        """Heat flow from the punch into the bed now [W] (conduction and radiation)."""
        if self.network is None or self.scene.punch is None:
            return 0.0
        walls, punch = self.stepper.reservoir_temperatures(self.stepper.time)
        reservoir = self.network.reservoir_temperature(walls, punch)
        flow = self.network.heat_flow(self.scene.bodies.temperature, reservoir)
        return float(-flow[self.network.kind == SPHERE_PUNCH].sum())

    def columns(self) -> tuple[str, ...]:
        names = [f"reservoir_{name}" for name in self.stepper.ledger.reservoirs]
        probes = [f"T_{name}" for name in (*self.probes, *self.regions)]
        body = ("punch_temperature",) if self.punch_capacity is not None else ()
        return (
            "time", "stored", *names, "air", "radiated", "residual", "punch_heat_flow", *body,
            *probes,
        )  # fmt: skip

    def row(self) -> dict[str, float]:
        ledger = self.stepper.ledger
        temperature = self.scene.bodies.temperature
        values = {"time": self.stepper.time, "stored": ledger.stored}
        values |= {f"reservoir_{name}": value for name, value in ledger.reservoirs.items()}
        values |= {"air": ledger.air, "radiated": ledger.radiated, "residual": ledger.residual}
        values["punch_heat_flow"] = self.punch_heat_flow()
        if self.punch_capacity is not None:
            values["punch_temperature"] = self.stepper.punch_temperature
        values |= {f"T_{name}": float(temperature[index]) for name, index in self.probes.items()}
        values |= {
            f"T_{name}": float(temperature[index].mean()) for name, index in self.regions.items()
        }
        return values

    def contact_data(self) -> dict[str, np.ndarray]:
        """Per candidate: conductance [W/K] and heat flow [W] (positive from candidate to antagonist)."""
        if self.network is None:
            return {}
        walls, punch = self.stepper.reservoir_temperatures(self.stepper.time)
        reservoir = self.network.reservoir_temperature(walls, punch)
        flow = self.network.heat_flow(self.scene.bodies.temperature, reservoir)
        return {"conductance": self.network.conductance + self.network.radiation, "heat_flow": flow}
