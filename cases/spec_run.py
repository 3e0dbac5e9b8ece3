"""The sections of a case that say how it is run and judged: the NSCD mechanics and its
solver (``[mechanics]``), the contact detection, the heat model, the run's stages and
rest test, the outputs and the DEM–FEM comparison. Each is a frozen dataclass written in
the key DSL of :mod:`cases.keys`; :mod:`cases.schema` gathers them with the scene's
sections (:mod:`cases.spec_scene`) into :data:`cases.schema.SECTIONS`.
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
    positive,
)

__all__ = [
    "FINISHERS",
    "SWEEP_ORDERS",
    "CompareSpec",
    "DetectionSpec",
    "HeatSpec",
    "MechanicsSpec",
    "OutputSpec",
    "RunSpec",
]

#: The orders of ``mechanics.sweep_order``: a copy of ``dem.nscd.SWEEP_ORDERS`` (cases/
#: imports nothing of dem; tests/test_cases.py ties the two).
SWEEP_ORDERS = ("table", "upward", "downward")
#: The finishers of ``mechanics.finisher``: a copy of ``dem.active_set.FINISHERS``
#: (tests/test_active_set.py ties the two).
FINISHERS = ("none", "active_set")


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
        doc="blow-up: the run stops if two bodies overlap by more than this fraction of R_min;"
        " with the finisher, a step's last solve sweeps on while its law violation ε sustains"
        " more than a tenth of that overlap (ε·Δt/overlap_correction) and exceeds a tenth of"
        " gravity·dt (dem.active_set.FINISHER_OVERLAP, FINISHER_GRAVITY), and a step that cannot is"
        " unconverged",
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
        doc="sweep the contacts by slabs of the bed in parallel: Gauss–Seidel in slab order,"
        " bitwise the same on any number of threads; below 50 000 solved contacts the serial"
        " sweep (two threads pay from about 10⁵ particles, on an otherwise idle machine)",
    )
    finisher: str = key(
        "active_set", check=one_of(*FINISHERS),
        doc="'active_set' (the default): every mechanics.finisher_sweeps unconverged"
        " Gauss–Seidel sweeps, a conjugate-gradient correction of the impulses on the active"
        " set (normal impulses of the loaded contacts, tangential ones of the sticking ones),"
        " at most as large as those impulses, kept only if the sweeps after it converge"
        " faster; each CG iteration counts as a sweep against max_iterations"
        " (dem/active_set.py; measured side by side from the same states,"
        " benchmarks/bench_deep_bed.py --lockstep: 0.60–0.63 of Gauss–Seidel's sweeps a step"
        " on the punching and the punch_3d deposition, 0.62 on the 8800-sphere deep bed, none"
        " at the cap, at the same one-step error, docs/performance.md); 'none': Gauss–Seidel"
        " alone",
    )  # fmt: skip
    finisher_sweeps: int = key(
        20, check=positive, doc="Gauss–Seidel sweeps between two corrections of the finisher"
    )
    finisher_iterations: int = key(
        10, check=positive, doc="conjugate-gradient iterations of a correction, at most"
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
