"""The case schema: every key a case file may hold, with its type, default, unit and check.

A case file is TOML. Each section below is a frozen dataclass whose fields are the keys of
that section; the field's metadata (made by :func:`key`) gives the unit, the documentation
and the check. Temperatures are given in °C in the file (keys ending in ``_celsius``) and
held in K in the typed objects: the loader (:mod:`cases.loader`) converts them once, and
nothing else converts. ``docs/cases.md`` is written from this module
(``python -m cases.schema > docs/cases.md``), so the documentation cannot drift from the code.

Two sections are tables of tables: ``[materials.NAME]`` (one :class:`MaterialSpec` per
name) and ``[[contact_laws.pair]]`` (per-pair overrides of friction and restitution).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields

__all__ = [
    "celsius",
    "kelvin",
    "SECTIONS",
    "SWEEP_ORDERS",
    "AirSpec",
    "BoxSpec",
    "CaseSpec",
    "CompareSpec",
    "ContactLawsSpec",
    "DetectionSpec",
    "HeatSpec",
    "LatticeSpec",
    "MaterialSpec",
    "MechanicsSpec",
    "OutputSpec",
    "PairSpec",
    "ParticlesSpec",
    "PunchSpec",
    "RunSpec",
    "key",
    "markdown",
]

#: The orders of ``mechanics.sweep_order``: a copy of ``dem.nscd.SWEEP_ORDERS`` (cases/
#: imports nothing of dem; tests/test_cases.py ties the two).
SWEEP_ORDERS = ("table", "upward", "downward")

#: Marks a key without default: the case file must give it.
REQUIRED = MISSING
CELSIUS_TO_KELVIN = 273.15


def kelvin(celsius: float) -> float:
    """°C → K. The workbench's one conversion (DESIGN.md): the loader's, and what reads a
    resolved case file's tables (in the file's °C) directly, as the report does."""
    return float(celsius) + CELSIUS_TO_KELVIN


def celsius(kelvin: float) -> float:
    """K → °C, to show a temperature the way the case files give it."""
    return float(kelvin) - CELSIUS_TO_KELVIN


@dataclass(frozen=True)
class Check:
    """A validity test with its wording: ``check(value)`` is None or what is wrong."""

    text: str
    test: Callable[[object], bool]

    def __call__(self, value: object) -> str | None:
        return None if self.test(value) else f"must be {self.text}"


positive = Check("> 0", lambda v: v > 0)
nonnegative = Check(">= 0", lambda v: v >= 0)
above_absolute_zero = Check("above absolute zero (> -273.15 °C)", lambda v: v > -CELSIUS_TO_KELVIN)
positive_vector = Check("a list of values > 0", lambda v: all(x > 0 for x in v))
poisson = Check("in (-1, 0.5)", lambda v: -1 < v < 0.5)


def between(low: float, high: float) -> Check:
    return Check(f"in [{low}, {high}]", lambda v: low <= v <= high)


def one_of(*choices: object) -> Check:
    return Check("one of " + ", ".join(map(repr, choices)), lambda v: v in choices)


def key(
    default: object = REQUIRED,
    unit: str = "-",
    doc: str = "",
    check: Check | None = None,
    kind: str | None = None,
    celsius: bool = False,
    derived: str = "",
) -> object:
    """A case key: a dataclass field carrying its unit, documentation and check.

    Parameters
    ----------
    default : the value when the file omits the key; :data:`REQUIRED` if it must be given
    unit : SI unit of the value held in the typed object (``"K"`` for temperatures)
    doc : one-line description for ``docs/cases.md``
    check : returns None when the value is valid, else what is wrong
    kind : ``"vector"`` for a list of floats whose length is the case's ``dim``
    celsius : the file gives the value in °C under the key ``<name>_celsius``; the typed
        object holds K
    derived : when the default depends on other keys, how it is computed (documentation;
        the loader computes it)
    """
    metadata = {
        "unit": unit,
        "doc": doc,
        "check": check,
        "kind": kind,
        "celsius": celsius,
        "derived": derived,
    }
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata=metadata)
    return field(default=default, metadata=metadata)


def file_key(f) -> str:
    """The name of a field's key in the case file."""
    return f"{f.name}_celsius" if f.metadata.get("celsius") else f.name


@dataclass(frozen=True, kw_only=True)
class CaseSpec:
    name: str = key(doc="case name, used for the run directory")
    dim: int = key(doc="2 (monolayer of spheres, centres in a plane) or 3", check=one_of(2, 3))
    description: str = key("", doc="free text")
    seed: int = key(0, doc="seed of every random draw of the case (packing, …)", check=nonnegative)
    smoke: list = key(
        [], doc='overrides ("section.key=value") that make the case\'s small smoke size (`--smoke`)'
    )


@dataclass(frozen=True, kw_only=True)
class MaterialSpec:
    density: float = key(unit="kg/m³", doc="mass density", check=positive)
    young_modulus: float = key(unit="Pa", doc="Young's modulus E", check=positive)
    poisson_ratio: float = key(unit="-", doc="Poisson ratio ν", check=poisson)
    conductivity: float = key(unit="W/(m·K)", doc="thermal conductivity λ", check=positive)
    heat_capacity: float = key(unit="J/(kg·K)", doc="specific heat capacity c_p", check=positive)
    emissivity: float = key(0.0, unit="-", doc="grey-body emissivity ε", check=between(0.0, 1.0))


@dataclass(frozen=True, kw_only=True)
class PairSpec:
    materials: list = key(doc="the two material names of the pair (order does not matter)")
    friction: float = key(unit="-", doc="Coulomb coefficient μ of the pair", check=nonnegative)
    restitution: float = key(
        0.0, unit="-", doc="Newton restitution e of the pair", check=between(0.0, 1.0)
    )


@dataclass(frozen=True, kw_only=True)
class ContactLawsSpec:
    friction: float = key(
        0.3, unit="-", doc="Coulomb coefficient μ of every pair", check=nonnegative
    )
    restitution: float = key(
        0.0, unit="-", doc="Newton restitution e of every pair", check=between(0.0, 1.0)
    )
    pair: list = key(
        [], doc="`[[contact_laws.pair]]` tables overriding friction/restitution for one pair"
    )


@dataclass(frozen=True, kw_only=True)
class BoxSpec:
    size: list = key(
        unit="m", kind="vector", check=positive_vector,
        doc="box extent: [width, height] in 2D, [width, depth, height] in 3D; the box is [0, size]",
    )  # fmt: skip
    material: str = key(doc="material of the walls (a name under [materials])")
    temperature: float = key(
        20.0, unit="K", celsius=True, check=above_absolute_zero, doc="temperature of every wall"
    )
    adiabatic: list = key(
        [], doc="names of the walls that conduct no heat (left, right, bottom, top; front, back in 3D)"
    )  # fmt: skip
    hot_walls: list = key(
        [], doc="names of the walls held at `hot_temperature` instead of `temperature` (hot and cold walls)"
    )  # fmt: skip
    hot_temperature: float = key(
        100.0, unit="K", celsius=True, check=above_absolute_zero,
        doc="temperature of the walls named in `hot_walls` (from `hot_from` on)",
    )  # fmt: skip
    hot_from: float = key(
        0.0, unit="s", check=nonnegative,
        doc="heat time at which the walls of `hot_walls` step from `temperature` to"
        " `hot_temperature` (0: at the start of heating; a settling period before the step)",
    )  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class ParticlesSpec:
    initial: str = key(
        "loose", check=one_of("loose", "packed", "lattice", "list"),
        doc="'loose': a seeded jittered lattice filled from the floor; 'packed': read `packed_state`;"
        " 'lattice': the Bravais lattice of `[lattice]`; 'list': the `positions` and `radii` given",
    )  # fmt: skip
    positions: list = key(
        [], unit="m", kind="points",
        doc="'list': the centres, one [x, y] (or [x, y, z]) per particle",
    )  # fmt: skip
    radii: list = key(
        [], unit="m", kind="floats", check=positive_vector,
        doc="'list': the radius of each particle (one value: every particle)",
    )  # fmt: skip
    count: int = key(
        doc="number of particles N", check=positive,
        derived="required, except: the lattice's site count ('lattice'), len(positions) ('list')",
    )  # fmt: skip
    radius_min: float = key(
        unit="m", doc="smallest radius R_min (radii uniform in [R_min, R_max])", check=positive,
        derived="required, except: half the lattice spacing ('lattice'), min(radii) ('list')",
    )  # fmt: skip
    radius_max: float = key(
        unit="m", doc="largest radius R_max", check=positive,
        derived="required, except: half the lattice spacing ('lattice'), max(radii) ('list')",
    )  # fmt: skip
    material: str = key(doc="material of the particles (a name under [materials])")
    temperature: float = key(
        20.0, unit="K", celsius=True, check=above_absolute_zero, doc="initial temperature"
    )
    temperatures: list = key(
        [], unit="K", celsius=True, kind="floats",
        check=Check("a list of values above absolute zero (> -273.15 °C)",
                    lambda v: all(x > -CELSIUS_TO_KELVIN for x in v)),
        doc="initial temperature of each particle, in the order of `positions` ('list' only;"
        " empty: every particle at `temperature`)",
    )  # fmt: skip
    packed_state: str = key(
        "", doc="state file (path relative to the case file) read when initial = 'packed'"
    )
    rotation: bool = key(
        True,
        doc="false locks the particles' rotation (their inertia made 10³⁰ times a sphere's:"
        " no torque turns them), the sliding block of the incline test",
    )
    lattice_margin: float = key(
        0.05, unit="-", check=nonnegative,
        doc="spacing of the loose lattice beyond the largest diameter, as a fraction of 2·R_max",
    )  # fmt: skip
    overlap_tolerance: float = key(
        1.0e-2, unit="-", check=nonnegative,
        doc="largest overlap accepted in a starting state, as a fraction of R_min (a bed deposited"
        " by the NSCD mechanics keeps overlaps of a few µm from its fastest collisions)",
    )  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class LatticeSpec:
    kind: str = key(
        "square", check=one_of("square", "triangular", "cubic"),
        doc="'square' or 'triangular' (2D), 'cubic' (simple cubic, 3D)",
    )  # fmt: skip
    columns: int = key(
        10, check=Check(">= 2", lambda v: v >= 2),
        doc="sites along x, wall to wall: the first and last touch the left and right walls,"
        " which sets the spacing d (dem.packing.lattice_geometry)",
    )  # fmt: skip
    rows: int = key(
        0, check=nonnegative,
        doc="sites along y (and z in 3D); 0: as many as fit in the box. Triangular: the even"
        " columns' count; the odd ones hold one more, centred on the mirror lines y = 0, rows·d",
    )  # fmt: skip
    conductivity: float = key(
        1.0e-3, unit="W/K (2D), W/(m·K) (3D)", check=positive,
        doc="K of the lattice, held fixed under refinement: sets H = K (square), K/√3"
        " (triangular), K·d (cubic), and H_w = 2K·d^(dim−2), a perfectly conducting wall",
    )  # fmt: skip
    capacity: float = key(
        2.0e4, unit="J/(K·m²) (2D), J/(K·m³) (3D)", check=positive,
        doc="C of the lattice, held fixed under refinement: each particle's m·c_p is C times"
        " its lattice cell (d², √3/2·d², d³; half on the mirror lines); its mass stays the material's",
    )  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class PunchSpec:
    enabled: bool = key(True, doc="whether the scene has a punch")
    shape: str = key(
        "rectangle", check=one_of("rectangle", "box", "cylinder"),
        doc="'rectangle' (2D), 'box' or 'cylinder' (3D, vertical axis)",
    )  # fmt: skip
    width: float = key(unit="m", doc="width along x (the diameter of a cylinder)", check=positive)
    height: float = key(unit="m", doc="height along the vertical axis", check=positive)
    depth: float = key(
        0.0, unit="m", doc="extent along y of a 3D box (0: equal to width)", check=nonnegative
    )
    offset: float = key(
        0.0, unit="m", doc="horizontal offset of the punch axis from the box centre (along x)"
    )
    clearance: float = key(
        1.0e-3, unit="m", check=nonnegative,
        doc="gap between the punch face and the bed surface under it when the punch is placed",
    )  # fmt: skip
    material: str = key(doc="material of the punch (a name under [materials])")
    temperature: float = key(
        1000.0, unit="K", celsius=True, check=above_absolute_zero, doc="punch temperature"
    )
    temperature_ramp: float = key(
        0.0, unit="s", check=nonnegative,
        doc="the punch's temperature ramps linearly from the bed's over this time (0: a step)",
    )  # fmt: skip
    temperature_from: float = key(
        0.0, unit="s", check=nonnegative,
        doc="heat time at which the punch's step (or ramp) starts; before it the punch is at the"
        " bed's temperature (a lid resting on the bed through a settling period)",
    )  # fmt: skip
    capacity: bool = key(
        False,
        doc="true: the punch is a body of heat capacity m·c_p (its mass, its material's c_p),"
        " at `temperature` when the heating starts, cooling by the heat it gives (its"
        " temperature in heat.csv as `punch_temperature`); false: a reservoir",
    )
    drive: str = key(
        "velocity",
        check=one_of("velocity", "force"),
        doc="imposed velocity profile or imposed force",
    )
    speed: float = key(0.01, unit="m/s", doc="descent speed of the velocity drive", check=positive)
    indentation: float = key(
        2.0e-3, unit="m", check=nonnegative,
        doc="velocity drive: the face stops this far below the bed's surface under it, then holds",
    )  # fmt: skip
    force: float = key(
        0.0, unit="N", check=nonnegative,
        doc="downward force of the force drive (or give `pressure`; a resolved case holds both)",
    )  # fmt: skip
    pressure: float = key(
        0.0, unit="Pa", check=nonnegative,
        doc="force drive, 3D only: the force as a pressure on the punch face, force = pressure"
        " × face area (box: width × depth; cylinder: π·width²/4), converted by the loader; give"
        " `force` or `pressure`, not both (0: not given). Refused in 2D: the monolayer's"
        " spheres have real masses, not masses per unit depth, so no depth exists for a"
        " pressure to act over",
    )  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class AirSpec:
    temperature: float = key(
        20.0, unit="K", celsius=True, check=above_absolute_zero, doc="air temperature T_a"
    )
    velocity: float = key(
        0.0, unit="m/s", doc="air velocity for the convection correlation", check=nonnegative
    )
    conductivity: float = key(
        0.0, unit="W/(m·K)", check=nonnegative,
        doc="λ_g of the gas between the grains, read by the gas-gap laws (0: air's, from the"
        " table at `temperature`); the convection reservoir stays at `temperature`",
    )  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class MechanicsSpec:
    dt: float = key(1.0e-3, unit="s", doc="time step Δt of the NSCD mechanics", check=positive)
    theta: float = key(0.5, unit="-", doc="θ of the Moreau–Jean scheme", check=between(0.5, 1.0))
    gravity: float = key(
        9.81,
        unit="m/s²",
        doc="gravitational acceleration, along −e_vertical (tilted by `incline_degrees`)",
        check=nonnegative,
    )
    incline_degrees: float = key(
        0.0, unit="°", check=Check("in [0, 90)", lambda v: 0 <= v < 90),
        doc="gravity tilted by α towards +x: the floor is an incline of angle α"
        " (g = g·(sin α, …, −cos α))",
    )  # fmt: skip
    tolerance: float = key(
        1.0e-4, unit="-", doc="convergence tolerance of the Gauss–Seidel solver", check=positive
    )
    max_iterations: int = key(
        6000, check=positive,
        doc="sweep budget of one step: the Gauss–Seidel sweeps of all its solver calls together"
        " (active-set rounds, a redetection with a wider skin); a step that spends it is counted"
        " unconverged. 6000 is three calls at the former per-call cap of 2000, which the"
        " depositions of punch_2d from other seeds need (at 2000 a step a seed-3 bed stops on"
        " the overlap guard at step 75)",
    )  # fmt: skip
    max_speed: float = key(
        20.0, unit="m/s", check=positive, doc="blow-up: the run stops if a particle moves faster"
    )  # fmt: skip
    max_overlap: float = key(
        0.1, unit="-", check=positive,
        doc="blow-up: the run stops if two bodies overlap by more than this fraction of R_min",
    )  # fmt: skip
    overlap_correction: float = key(
        0.05, unit="-", check=between(0.0, 1.0),
        doc="β: an overlapping contact separates at β·|gap|/Δt (0: overlaps are never undone)",
    )  # fmt: skip
    sweep_order: str = key(
        "table", check=one_of(*SWEEP_ORDERS),
        doc="order the Gauss–Seidel sweeps visit the contacts in: 'table' (the candidate"
        " table's sorted order), 'upward' (by the contact point's height along −gravity, from"
        " the supports up), 'downward' (from the free surface down); without gravity"
        " 'upward' and 'downward' are the table order (dem.nscd.NscdParameters)",
    )  # fmt: skip
    symmetric_sweep: bool = key(
        False, doc="alternate the direction of successive sweeps (symmetric Gauss–Seidel)"
    )
    relaxation: float = key(
        1.0, unit="-", check=Check("in (0, 2)", lambda v: 0 < v < 2),
        doc="ω: each contact's update is r ← proj_K(ω·r_new + (1 − ω)·r_old) (1: plain"
        " Gauss–Seidel; > 1 over-relaxation)",
    )  # fmt: skip
    parallel_sweep: bool = key(
        False,
        doc="sweep the contacts by colours in parallel (no two contacts of a colour share a"
        " body): a Gauss–Seidel sweep in colour-major order, bitwise the same on any number"
        " of threads",
    )


@dataclass(frozen=True, kw_only=True)
class DetectionSpec:
    alert_distance: float = key(
        unit="m", check=nonnegative, derived="0.1 · particles.radius_min",
        doc="candidates with a gap below this are contacts for the mechanics",
    )  # fmt: skip
    skin: float = key(
        unit="m", check=nonnegative, derived="0.5 · particles.radius_min",
        doc="extra distance kept in the candidate table; rebuilt when something moved skin/2",
    )  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class HeatSpec:
    enabled: bool = key(True, doc="run the thermal model (false: a purely mechanical run)")
    conductance: str = key(
        "hertz", check=one_of("hertz", "constant", "gas_gap", "hertz+gas_gap"),
        doc="contact conductance law (docs/validation.md, Thermal laws)",
    )  # fmt: skip
    constant_conductance: float = key(
        1.0e-3, unit="W/K", check=nonnegative, doc="H of a particle pair, `constant` law"
    )  # fmt: skip
    wall_conductance: float = key(
        unit="W/K", check=nonnegative, derived="heat.constant_conductance",
        doc="H_w of a particle–wall or particle–punch pair, `constant` law",
    )  # fmt: skip
    conduction_tolerance: float = key(
        unit="m", check=nonnegative, derived="1e-6 · particles.radius_min",
        doc="the `constant` law conducts across every pair whose gap is within this",
    )  # fmt: skip
    gas_cutoff: float = key(
        unit="m", check=nonnegative, derived="0.5 · particles.radius_min",
        doc="`gas_gap`: surface separations beyond this carry no gas conduction",
    )  # fmt: skip
    gas_min_gap: float = key(
        1.0e-7, unit="m", check=positive, doc="`gas_gap`: smallest separation (roughness, mean free path)"
    )  # fmt: skip
    convection: str = key(
        "ozisik", check=one_of("ozisik", "wakao_kaguei", "constant", "none"),
        doc="convection correlation; 'none': no exchange with the air at all (a closed bed,"
        " where still gas is the gas-gap law's: docs/validation.md, Thermal laws)",
    )  # fmt: skip
    convection_coefficient: float = key(
        0.0, unit="W/(m²·K)", check=nonnegative, doc="H_v of the `constant` correlation"
    )  # fmt: skip
    radiation: bool = key(False, doc="grey-body radiation (linearised, lagged temperatures)")
    radiation_range: float = key(
        unit="m", check=nonnegative, derived="particles.radius_max",
        doc="radiation: candidates within this gap exchange",
    )  # fmt: skip
    radiation_interval: int = key(
        10, check=positive, doc="radiation: thermal steps between re-linearisations (refactorisations)"
    )  # fmt: skip
    integrator: str = key(
        "backward_euler", check=one_of("explicit", "backward_euler", "crank_nicolson"), doc="time integrator"
    )  # fmt: skip
    dt: float = key(0.5, unit="s", check=positive, doc="thermal step once the mechanics is frozen")
    duration: float = key(
        120.0, unit="s", doc="heating time after the punch has come to rest", check=nonnegative
    )  # fmt: skip
    output_interval: float = key(
        5.0, unit="s", doc="time between temperature outputs", check=positive
    )
    freeze: bool = key(
        True, doc="freeze the mechanics once the bed is at rest (false: fully coupled)"
    )
    freeze_average_steps: int = key(
        20, check=positive, doc="contact forces of the frozen network: mean over this many last steps"
    )  # fmt: skip
    probe_depths: list = key(
        [1.0, 3.0, 5.0, 10.0], kind="floats",
        check=Check("a list of values >= 0", lambda v: all(x >= 0 for x in v)),
        doc="probe particles on the axis below the punch face, at these depths in mean diameters",
    )  # fmt: skip
    probes: list = key(
        [], check=Check(
            "a list of tables {name, point = [x, …]} (the nearest particle) or {name, low = [x, …],"
            " high = [x, …]} (the mean over the particles whose centres are in that box)",
            lambda v: all(_is_probe(p) for p in v),
        ),
        doc="named probes (`[[heat.probes]]`), columns `T_<name>` of heat.csv, placed when the"
        " heating starts; with a punch, beside its `probe_depths`",
    )  # fmt: skip
    held_particles: list = key(
        [], check=Check("a list of particle indices >= 0",
                        lambda v: all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in v)),
        doc="particles held at `held_temperatures` through the whole run: reservoirs of the"
        " heat model, their heat in the ledger as `reservoir_held`",
    )  # fmt: skip
    held_temperatures: list = key(
        [], unit="K", celsius=True, kind="floats",
        check=Check("a list of values above absolute zero (> -273.15 °C)",
                    lambda v: all(x > -CELSIUS_TO_KELVIN for x in v)),
        doc="temperature of each held particle (one value: all of them)",
    )  # fmt: skip
    held_region: list = key(
        [], unit="m", kind="points",
        doc="[low, high] corners of a box: the particles whose centres are in it when the"
        " heating starts are held at `held_region_temperature` from then on (empty: none)",
    )  # fmt: skip
    held_region_temperature: float = key(
        20.0, unit="K", celsius=True, check=above_absolute_zero,
        doc="temperature of the particles of `held_region`",
    )  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class RunSpec:
    deposit: bool = key(
        True, doc="deposit a loose packing under gravity until at rest before punching"
    )
    deposition_time: float = key(
        3.0, unit="s", check=positive,
        doc="longest deposition; the run stops with an error if not at rest then",
    )  # fmt: skip
    deposition_friction_factor: float = key(
        1.0, unit="-", check=between(0.0, 1.0),
        doc="every pair's friction times this during the deposition, restored after it: < 1"
        " pours a denser bed (each deposition logs its core packing fraction)",
    )  # fmt: skip
    duration: float = key(
        2.0, unit="s", check=nonnegative,
        doc="longest punching phase (drive, then hold until the bed is at rest)",
    )  # fmt: skip
    rest_kinetic_energy: float = key(
        1.0e-6, unit="J/kg", check=positive,
        doc="at rest when the kinetic energy per unit mass of the particles stays below this",
    )  # fmt: skip
    rest_contact_change: float = key(
        0.01, unit="-", check=between(0.0, 1.0),
        doc="... and at most this fraction of the loaded contacts appears or disappears a step",
    )  # fmt: skip
    rest_steps: int = key(20, doc="... for this many consecutive steps", check=positive)
    progress_interval: float = key(
        5.0, unit="s", doc="wall time between progress lines", check=positive
    )
    deterministic: bool = key(False, doc="one thread, sorted contacts: bitwise-reproducible runs")
    checkpoint_every: float = key(
        60.0, unit="s", check=nonnegative,
        doc="wall time between two checkpoints (state/checkpoint.h5, which demfem run --resume "
        "continues from); 0: only at the start, on a signal and at the end. 60 s loses at most "
        "a minute of work; a checkpoint costs 47 ms CPU on the flagship, 60 ms on punch_3d "
        "(0.1 % of CPU; 0.6 % and 1.4 % of wall time on a loaded machine, docs/stress.md)",
    )  # fmt: skip


@dataclass(frozen=True, kw_only=True)
class OutputSpec:
    every: int = key(100, doc="steps between two state/VTU outputs", check=positive)
    state_every: int = key(
        1, check=nonnegative,
        doc="heat outputs between two heat-output state/VTU frames (`state/heat_NNNN.h5`, NNNN"
        " the output's number; 0: none); heat.csv gets a row at every output whatever this is",
    )  # fmt: skip
    vtu: bool = key(True, doc="write the VTU/PVD series of particles and contacts")


@dataclass(frozen=True, kw_only=True)
class CompareSpec:
    mesh_size: float = key(
        0.0, unit="m", check=nonnegative, doc="FEM element size (0: two mean particle diameters)"
    )
    element_order: int = key(1, doc="FEM Lagrange element order", check=one_of(1, 2))
    width: float = key(
        0.0, unit="m", check=nonnegative,
        doc="coarse-graining cell of the homogenisation (0: four mean particle diameters)",
    )  # fmt: skip
    conductivity: str = key(
        "affine", check=one_of("affine", "virtual"),
        doc="the continuum's K: 'affine', (1/V) Σ H l⊗l of the frozen network (an upper bound "
        "on a disordered packing); 'virtual', that field scaled per axis by the DEM's own "
        "effective conductivity over the affine one, one ratio for the bed "
        "(coupling.virtual.virtual_conductivity_field)",
    )  # fmt: skip
    boundary: str = key(
        "contacts", check=one_of("uniform", "contacts"),
        doc="the punch's and walls' Robin coefficients: 'contacts', a field along each part "
        "where its contacts sit, each contact's H kernel-smoothed, the half-cell correction "
        "per facet (coupling.boundary_field.boundary_field; issue 18 measured it right where "
        "few contacts conduct); 'uniform', each part's ΣH spread evenly over it "
        "(coupling.homogenise.boundary_conductance)",
    )  # fmt: skip
    relative_l2: float = key(
        0.2, unit="-", check=positive,
        doc="tolerance on the final relative L2 error of θ: a punch case's over the heated zone "
        "(θ > 0.01 in either model) on the mesh, the DEM coarse-grained; a lattice case's at "
        "the particle centres. Default: issue 12's agreement target (0.2), which the regime "
        "study met at every output with ℓ/d ≥ 8 (docs/validation.md, Regime study)",
    )  # fmt: skip
    punch_heat: float = key(
        0.1, unit="-", check=positive,
        doc="tolerance on |Q_FEM − Q_DEM| / Q_DEM, the heat delivered by the punch over the "
        "window. Default: issue 12's agreement target (10 %), which the regime study met at "
        "every output with ℓ/d ≥ 8 (docs/validation.md, Regime study)",
    )  # fmt: skip
    relative_linf: float = key(
        1.0, unit="-", check=positive,
        doc="lattice cases: tolerance on the final relative L∞ error of θ at the centres",
    )  # fmt: skip
    mean_absolute: float = key(
        0.05, unit="-", check=positive,
        doc="lattice cases: tolerance on the final mean |Δθ| at the centres (a punch case "
        "does not check it: a bed that stays cold in both models makes it small)",
    )  # fmt: skip
    max_absolute: float = key(
        0.05, unit="-", check=positive,
        doc="lattice cases: tolerance on the final max |Δθ| at the centres",
    )  # fmt: skip
    min_order: float = key(
        1.7, unit="-", check=positive,
        doc="lattice cases: least fitted order of the DEM–FEM difference as the lattice is "
        "refined at fixed K and C (2 for a finite-difference scheme; 1.7 allows the coarse "
        "levels' pre-asymptotic error)",
    )  # fmt: skip
    min_penetration_diameters: float = key(
        8.0, unit="-", check=nonnegative,
        doc="punch cases: below this penetration length ℓ/d of the DEM (θ = 0.1 on the axis, "
        "mean diameters) the outcome is 'outside' the continuum's range. 8 from the regime "
        "study (docs/validation.md): agreement starts at ℓ/d 6.7 ± 0.7 (at most 7.7 over 48 "
        "points, 3 beds) and all 386 outputs at ℓ/d ≥ 8 agree",
    )  # fmt: skip
    min_heated_particles: int = key(
        100, check=nonnegative,
        doc="punch cases: with fewer particles above θ = 0.1 at the end the outcome is "
        "'outside' the continuum's range. 100 from the regime study (docs/validation.md): "
        "agreement starts at 92 ± 12 heated particles, and when ℓ/d first reaches 8 the count "
        "is 122 ± 16 (at least 101), so it never excludes what the ℓ/d threshold admits",
    )  # fmt: skip


#: Section name → (spec class, whether the section is required, what it describes).
SECTIONS: dict[str, tuple[type, bool, str]] = {
    "case": (CaseSpec, True, "identity of the case"),
    "materials": (MaterialSpec, True, "one table per material: `[materials.NAME]`"),
    "contact_laws": (ContactLawsSpec, False, "friction and restitution"),
    "box": (BoxSpec, True, "the box and its walls"),
    "particles": (ParticlesSpec, True, "the particles"),
    "lattice": (LatticeSpec, False, "the Bravais lattice of `particles.initial = 'lattice'`"),
    "punch": (
        PunchSpec,
        False,
        "the driven, heated punch (omit the section, or enabled = false, for none)",
    ),
    "air": (AirSpec, False, "the surrounding air"),
    "mechanics": (MechanicsSpec, False, "NSCD time stepping and contact solver"),
    "detection": (DetectionSpec, False, "contact detection"),
    "heat": (HeatSpec, False, "thermal model (read by the thermal stage)"),
    "run": (RunSpec, False, "the run"),
    "output": (OutputSpec, False, "what a run writes"),
    "compare": (CompareSpec, False, "the DEM–FEM comparison: FEM mesh, homogenisation, tolerances"),
}


def _is_probe(probe: object) -> bool:
    """Whether ``probe`` is a probe table of :attr:`HeatSpec.probes` (the dimension is
    checked when the probes are placed)."""

    def numbers(value: object) -> bool:
        return isinstance(value, list) and all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in value
        )

    if not isinstance(probe, dict) or not isinstance(probe.get("name"), str):
        return False
    keys = set(probe) - {"name"}
    if keys == {"point"}:
        return numbers(probe["point"])
    return keys == {"low", "high"} and numbers(probe["low"]) and numbers(probe["high"])


def describe_default(f) -> str:
    if f.metadata.get("derived"):
        return f.metadata["derived"]
    if f.default is not MISSING:
        return repr(f.default) if not isinstance(f.default, str) else f'"{f.default}"'
    if f.default_factory is not MISSING:
        return repr(f.default_factory())
    return "required"


def markdown() -> str:
    """The case-file reference (``docs/cases.md``), generated from the schema."""
    lines = [
        "# Case files",
        "",
        "A case is a TOML file (`cases/*.toml`; `demfem list` lists the bundled ones).",
        "Every key is validated on loading; an unknown key or a wrong type is an error naming",
        "the key. Values are SI. **Temperatures are given in °C**, under keys ending in",
        "`_celsius`; the loader converts them to K once. `demfem run CASE --set key=value`",
        "overrides any key through the same path (`--set particles.count=200`,",
        "`--set punch.temperature_celsius=800`, `--set 'box.size=[0.1, 0.2]'`).",
        "The run directory keeps `case.toml`, the case as resolved (every default filled in,",
        "after overrides).",
        "",
        "Geometry: the box is [0, size] per axis; the vertical axis is the last one (y in 2D,",
        "z in 3D) and gravity points down it.",
        "",
        "*Generated from `cases/schema.py`: `python -m cases.schema > docs/cases.md`.*",
        "",
    ]
    for section, (spec, required, what) in SECTIONS.items():
        header = "[materials.NAME]" if section == "materials" else f"[{section}]"
        lines += [f"## `{header}` — {what}{' (required)' if required else ''}", ""]
        lines += [
            "| key | unit (in the file) | default | check | meaning |",
            "|---|---|---|---|---|",
        ]
        for f in fields(spec):
            unit = "°C" if f.metadata.get("celsius") else f.metadata["unit"]
            check = f.metadata["check"]
            check_text = _check_text(check)
            lines.append(
                f"| `{file_key(f)}` | {unit} | {describe_default(f)} | {check_text} | {f.metadata['doc']} |"
            )
        if section == "contact_laws":
            lines += ["", "Each `[[contact_laws.pair]]` table:", ""]
            lines += ["| key | unit | default | check | meaning |", "|---|---|---|---|---|"]
            for f in fields(PairSpec):
                lines.append(
                    f"| `{f.name}` | {f.metadata['unit']} | {describe_default(f)} |"
                    f" {_check_text(f.metadata['check'])} | {f.metadata['doc']} |"
                )
        lines.append("")
    return "\n".join(lines)


def _check_text(check: Check | None) -> str:
    return "" if check is None else check.text.replace("|", "\\|")


if __name__ == "__main__":
    print(markdown())
