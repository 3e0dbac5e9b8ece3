"""The sections of a case that say what the scene is: identity (``[case]``), materials,
contact laws and their per-pair overrides, the box, the particles, the Bravais lattice,
the punch and the air. Each is a frozen dataclass written in the key DSL of
:mod:`cases.keys`; :mod:`cases.schema` gathers them with the run's sections
(:mod:`cases.spec_run`) into :data:`cases.schema.SECTIONS`.
"""

from __future__ import annotations

from dataclasses import dataclass

from cases.keys import (
    CELSIUS_TO_KELVIN,
    Check,
    above_absolute_zero,
    between,
    key,
    nonnegative,
    one_of,
    poisson,
    positive,
    positive_vector,
)

__all__ = [
    "AirSpec",
    "BoxSpec",
    "CaseSpec",
    "ContactLawsSpec",
    "LatticeSpec",
    "MaterialSpec",
    "PairSpec",
    "ParticlesSpec",
    "PunchSpec",
]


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
