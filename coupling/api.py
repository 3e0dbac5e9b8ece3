"""The workbench from Python: load a case, build and run it, read a run directory, compare.

A short surface over the modules the command line drives, for notebooks and scripts
(docs/api.md has a worked example, which ``tests/test_api.py`` executes)::

    from coupling import api

    case = api.load_case("punch_2d", {"heat.duration": 20.0}, smoke=True)
    dem = api.run(case, "runs/notebook", force=True)        # the DEM alone
    files = api.open_run(dem.path)                          # heat.csv, steps.csv, states
    result = api.compare(case, "runs/notebook_vs_fem", force=True)   # DEM and FEM
    result.metrics["final"]["relative_l2"]

Everything is in SI units with temperatures in K, except the case's own keys, which keep
the file's units (°C for temperatures: docs/cases.md). Errors are those of the command
line: an :class:`~dem.errors.InputError` names the offending key or file.
"""

from __future__ import annotations

import csv
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import cases
from cases import Case
from cases.errors import InputError

__all__ = [
    "RunFiles",
    "RunOutput",
    "analytic_check",
    "build",
    "compare",
    "list_cases",
    "load_case",
    "open_run",
    "run",
]

_UNIT = re.compile(r"\s*\[([^\]]*)\]$")


def list_cases() -> list[str]:
    """The names of the bundled cases (``punch_2d``, ``two_spheres``, …)."""
    return [path.stem for path in cases.list_cases()]


def load_case(
    case: str | Path,
    overrides: Mapping[str, object] | None = None,
    *,
    smoke: bool = False,
) -> Case:
    """A validated case, by the name of a bundled case or by the path of a case file.

    Parameters
    ----------
    case : ``"punch_2d"`` (:func:`list_cases`) or a path to a TOML case file
    overrides : keys to change, as ``{"particles.count": 200, "heat.duration": 20.0}`` —
        dotted keys, or nested tables (``{"heat": {"duration": 20.0}}``); values are
        Python values (numbers, strings, booleans, lists), in the file's units
    smoke : start from the case's small smoke size (its ``case.smoke`` overrides, applied
        before ``overrides``), as ``--smoke`` on the command line

    Raises
    ------
    InputError
        ``case`` when there is neither such a file nor a bundled case of that name; the
        key of a bad override (unknown key, wrong type, impossible value).
    """
    path = cases.case_path(case)
    if not path.is_file():
        raise InputError(
            "case",
            str(case),
            f"no such file, nor a bundled case (bundled: {', '.join(list_cases())})",
        )
    flat = _flatten(dict(overrides or {}))
    strings = [f"{key}={_toml_value(key, value)}" for key, value in flat.items()]
    base = list(cases.load_case(path).case.smoke) if smoke else []
    return cases.load_case(path, [*base, *strings])


def _flatten(table: dict, prefix: str = "") -> dict[str, object]:
    flat: dict[str, object] = {}
    for key, value in table.items():
        if not isinstance(key, str) or not key:
            raise InputError("overrides", key, "keys are dotted names such as 'heat.duration'")
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(_flatten(dict(value), f"{name}."))
        else:
            flat[name] = value
    return flat


def _toml_value(key: str, value: object) -> str:
    import tomli_w  # noqa: PLC0415

    if isinstance(value, np.generic):
        value = value.item()
    try:
        return tomli_w.dumps({"v": value}).partition("=")[2].strip()
    except TypeError:
        raise InputError(
            key, value, "an override must be a number, string, boolean or list"
        ) from None


def build(case: Case):
    """The DEM scene of a case at its start (``dem.build.build_scene``): bodies, walls,
    punch; a packed start is read from its committed state."""
    from dem.build import build_scene  # noqa: PLC0415 (the DEM on use: numba)

    return build_scene(case)


@dataclass
class RunOutput:
    """A finished DEM run.

    Attributes
    ----------
    case : Case
    simulation : the ``Simulation`` that ran (``.scene`` its final state, ``.phases`` the
        phase summaries, ``.heat_outputs`` the heat.csv rows with the temperatures (N,) [K])
    path : the run directory, or None when nothing was written
    """

    case: Case
    simulation: object
    path: Path | None

    @property
    def scene(self):
        """The final DEM state (positions [m], temperatures [K], contacts …)."""
        return self.simulation.scene

    def files(self) -> RunFiles:
        """The run directory's files (:func:`open_run`)."""
        if self.path is None:
            raise InputError("path", None, "this run wrote no directory (out=None)")
        return open_run(self.path)

    def analytic_check(self) -> str | None:
        """The verification case's analytic check (:func:`analytic_check`), or None."""
        return analytic_check(self.case, self.simulation)


def _run_directory(case: Case, out, force: bool, echo: bool):
    if out is None:
        return None
    from coupling.sweep import quiet  # noqa: PLC0415
    from dem.rundir import RunDirectory  # noqa: PLC0415

    run_dir = RunDirectory(Path(out), case, force=force)
    return run_dir if echo else quiet(run_dir)


def _simulation_class():
    try:
        from dem.run import Simulation  # noqa: PLC0415 (dem/run/ since issue 13)
    except ImportError:  # pragma: no cover - before the split
        from dem.simulation import Simulation  # noqa: PLC0415
    return Simulation


def run(
    case: Case,
    out: str | Path | None = None,
    *,
    force: bool = False,
    echo: bool = False,
    scene=None,
) -> RunOutput:
    """Run the DEM of a case (its stages: deposition or packed start, punch, heating), as
    ``demfem run``.

    Parameters
    ----------
    case : from :func:`load_case`
    out : the run directory to write (docs/state-format.md, docs/architecture.md); None
        writes nothing (the results stay in memory: ``RunOutput.simulation``)
    force : replace an earlier run in ``out`` (only the files its manifest lists)
    echo : show the run's log lines (and its progress bar on a terminal); by default
        they go to ``run.log`` only
    scene : a scene to start from instead of :func:`build` of the case
    """
    run_dir = _run_directory(case, out, force, echo)
    try:
        simulation = _simulation_class()(case, scene if scene is not None else build(case), run_dir)
        simulation.run()
    finally:
        if run_dir is not None:
            run_dir.close()
    return RunOutput(case, simulation, None if run_dir is None else Path(out))


def compare(
    case: Case,
    out: str | Path | None = None,
    *,
    force: bool = False,
    echo: bool = False,
    mesh_size: float | None = None,
    width: float | None = None,
    element_order: int | None = None,
):
    """Run the DEM and the FEM of a case and compare them, as ``demfem compare``.

    Returns ``coupling.compare.ComparisonResult``: ``times`` [s] from the freeze,
    ``dem_theta`` and ``fem_theta`` (n_times, N) θ at the particle centres, ``metrics``
    (also ``out/metrics.json``; their units in ``metrics["units"]``). ``mesh_size`` [m],
    ``width`` [m] and ``element_order`` override the case's ``[compare]`` settings;
    ``out``, ``force`` and ``echo`` as in :func:`run`.
    """
    from coupling.compare import compare as compare_models  # noqa: PLC0415

    run_dir = _run_directory(case, out, force, echo)
    try:
        return compare_models(
            case, run_dir, mesh_size=mesh_size, width=width, element_order=element_order
        )
    finally:
        if run_dir is not None:
            run_dir.close()


@dataclass
class RunFiles:
    """A run directory as arrays.

    Attributes
    ----------
    path : Path
    case : dict          the resolved case (``case.toml``: every key, in the file's units)
    heat : dict          ``heat.csv``: column -> (n_outputs,) array (``time`` [s], ledger
                         terms [J], ``punch_heat_flow`` [W], ``T_<probe>`` [K]); {} if none
    steps : dict         ``steps.csv``: column -> (n_logged_steps,) array (numbers as
                         float, text such as ``phase`` as str)
    units : dict         ``"heat.<column>"`` / ``"steps.<column>"`` -> unit, where a header
                         carries one (``name [unit]``)
    metrics : dict or None   ``metrics.json`` of a comparison
    states : list of Path    the DEM states at the heat outputs (``state/heat_NNNN.h5``)
    """

    path: Path
    case: dict
    heat: dict[str, np.ndarray] = field(default_factory=dict)
    steps: dict[str, np.ndarray] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)
    metrics: dict | None = None
    states: list[Path] = field(default_factory=list)

    def state(self, index: int = -1):
        """The DEM state of heat output ``index`` (a ``dem.scene.Scene``: positions [m],
        temperatures [K], radii, contacts; docs/state-format.md)."""
        from dem.io import read_state  # noqa: PLC0415

        if not self.states:
            raise InputError(str(self.path / "state"), None, "no DEM state at a heat output")
        return read_state(self.states[index])


def open_run(path: str | Path) -> RunFiles:
    """Read a run directory written by :func:`run`, :func:`compare` or the command line.

    Raises
    ------
    InputError
        ``path`` when it is not a directory or has no ``case.toml``; a CSV file that cannot
        be read.
    """
    import json  # noqa: PLC0415
    import tomllib  # noqa: PLC0415

    path = Path(path)
    if not (path / "case.toml").is_file():
        raise InputError("path", str(path), "not a run directory (no case.toml)")
    case = tomllib.loads((path / "case.toml").read_text(encoding="utf-8"))
    files = RunFiles(path, case)
    for name in ("heat", "steps"):
        table, units = _read_csv(path / f"{name}.csv")
        setattr(files, name, table)
        files.units.update({f"{name}.{column}": unit for column, unit in units.items()})
    if (path / "metrics.json").is_file():
        files.metrics = json.loads((path / "metrics.json").read_text(encoding="utf-8"))
    files.states = sorted((path / "state").glob("heat_*.h5"))
    return files


def _read_csv(path: Path) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """A CSV table as column arrays (float where every cell is a number), and the units
    its header gives (``name [unit]``, stripped from the names)."""
    if not path.is_file():
        return {}, {}
    with open(path, newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    if not rows:
        return {}, {}
    names, units = [], {}
    for header in rows[0]:
        match = _UNIT.search(header)
        name = _UNIT.sub("", header)
        names.append(name)
        if match:
            units[name] = match.group(1)
    columns = list(zip(*rows[1:], strict=True)) if rows[1:] else [() for _ in names]
    table = {}
    for name, cells in zip(names, columns, strict=True):
        try:
            table[name] = np.array([float(c) if c != "" else np.nan for c in cells])
        except ValueError:
            table[name] = np.array(cells, dtype=str)
    return table, units


# ------------------------------------------------------------------ the verification ladder
def analytic_check(case: Case, simulation) -> str | None:
    """The analytic check of a verification case (DESIGN.md, verification ladder), as one
    line for the run's summary: what the run gave, the exact value, their deviation.

    ``two_spheres`` (T₁ − T₂ against ΔT₀·exp(−t/τ), 1/τ = H (1/C₁ + 1/C₂)), ``chain`` (the
    linear steady state with a jump Q/H_w at each wall), ``lumped_cooling`` (T − T_a
    against (T₀ − T_a)·exp(−t/τ), τ = m c_p/(h 4πR²), h = Nu λ_air/d with Nu = 2 in still
    air), ``inclined_plane`` (the speed along the incline against a·t: a = g (sin α −
    μ cos α) sliding, 0 sticking, 5/7 g sin α rolling) and ``column`` (each contact's
    normal force against the weight above it). The exact values come from the case's
    parameters alone (masses 4/3·π·R³·ρ from its materials), never from the run. A case of
    one of these names whose settings leave the law's assumptions (an override that turns
    the air on, say) gets a line saying why nothing is checked; any other case None.

    Parameters
    ----------
    case : the resolved case the run used
    simulation : the finished ``Simulation`` (:attr:`RunOutput.simulation`)
    """
    check = _CHECKS.get(case.case.name)
    if check is None:
        return None
    try:
        return "analytic check: " + check(case, simulation)
    except _NotApplicable as reason:
        return f"analytic check: none ({reason})"


class _NotApplicable(Exception):
    """The law's assumptions do not hold for this case (the message says which)."""


def _sphere_capacity(case: Case, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mass [kg] and m·c_p [J/K] of spheres of the case's particle material."""
    material = case.materials[case.particles.material]
    mass = 4.0 / 3.0 * np.pi * np.asarray(radius, dtype=float) ** 3 * material.density
    return mass, mass * material.heat_capacity


def _heat_window(simulation) -> tuple[float, np.ndarray]:
    """The heating window's length [s] and the temperatures at its end [K]."""
    outputs = simulation.heat_outputs
    if not outputs:
        raise _NotApplicable("the run has no heat output")
    return float(outputs[-1]["time"] - outputs[0]["time"]), np.asarray(outputs[-1]["temperature"])


def _no_air(case: Case, law: str) -> None:
    heat = case.heat
    if not heat.enabled or heat.conductance != law or heat.radiation:
        raise _NotApplicable(f"the law assumes heat.conductance = {law!r} and no radiation")
    if heat.convection != "none" and not (
        heat.convection == "constant" and heat.convection_coefficient == 0.0
    ):
        raise _NotApplicable("the law assumes no air (heat.convection_coefficient = 0)")


def _deviation(value: float, exact: float, scale: float, unit: str) -> str:
    return f"deviation {value - exact:.3g} {unit} ({abs(value - exact) / scale:.2g} of {scale:.3g} {unit})"


def _two_spheres(case: Case, simulation) -> str:
    _no_air(case, "constant")
    particles = case.particles
    if len(particles.temperatures) != 2:
        raise _NotApplicable("the law is for two spheres with their own temperatures")
    _, capacity = _sphere_capacity(case, particles.radii)
    conductance = case.heat.constant_conductance  # W/K
    tau = 1.0 / (conductance * (1.0 / capacity[0] + 1.0 / capacity[1]))  # s
    elapsed, temperature = _heat_window(simulation)
    start = particles.temperatures[0] - particles.temperatures[1]  # K
    exact = start * np.exp(-elapsed / tau)
    value = float(temperature[0] - temperature[1])
    return (
        f"T1 − T2 = {value:.5g} K after {elapsed:.4g} s against ΔT0·exp(−t/τ) = {exact:.5g} K "
        f"(τ = {tau:.4g} s): {_deviation(value, exact, abs(start), 'K')}"
    )


def _chain(case: Case, simulation) -> str:
    _no_air(case, "constant")
    box = case.box
    if tuple(box.hot_walls) != ("left",) or case.dim != 2:
        raise _NotApplicable("the law is for a 2D chain heated from the left wall")
    conductance, wall = case.heat.constant_conductance, case.heat.wall_conductance  # W/K
    _, temperature = _heat_window(simulation)
    order = np.argsort(simulation.scene.bodies.position[:, 0])  # from the hot wall
    count = order.size
    span = box.hot_temperature - box.temperature  # K
    flow = span / (2.0 / wall + (count - 1) / conductance)  # W, through every contact
    exact = box.hot_temperature - flow * (1.0 / wall + np.arange(count) / conductance)
    worst = int(np.argmax(np.abs(temperature[order] - exact)))
    return (
        f"steady state T_i = T_hot − Q (1/H_w + i/H), Q = {flow:.4g} W: largest deviation at "
        f"sphere {worst} (from the hot wall), T = {temperature[order][worst]:.6g} K against "
        f"{exact[worst]:.6g} K: "
        f"{_deviation(float(temperature[order][worst]), float(exact[worst]), span, 'K')}"
    )


def _lumped_cooling(case: Case, simulation) -> str:
    from dem.air import air_properties  # noqa: PLC0415 (the air's property table)

    heat, air = case.heat, case.air
    if not heat.enabled or heat.radiation or len(case.particles.radii) != 1:
        raise _NotApplicable("the law is for one sphere cooling by convection alone")
    radius = case.particles.radii[0]
    if heat.convection == "constant":
        h = heat.convection_coefficient  # W/(m²·K)
        origin = "heat.convection_coefficient"
    elif air.velocity == 0.0 and heat.convection != "none":
        h = 2.0 * air_properties(air.temperature).conductivity / (2.0 * radius)  # Nu = 2
        origin = "Nu = 2, still air"
    else:
        raise _NotApplicable("the law takes h from Nu = 2 in still air (air.velocity = 0)")
    _, capacity = _sphere_capacity(case, [radius])
    tau = capacity[0] / (h * 4.0 * np.pi * radius**2)  # s
    elapsed, temperature = _heat_window(simulation)
    start = case.particles.temperature - air.temperature  # K
    exact = start * np.exp(-elapsed / tau)
    value = float(temperature[0] - air.temperature)
    return (
        f"T − T_a = {value:.5g} K after {elapsed:.4g} s against (T0 − T_a)·exp(−t/τ) = "
        f"{exact:.5g} K (h = {h:.4g} W/(m²·K) from {origin}, τ = {tau:.4g} s): "
        f"{_deviation(value, exact, abs(start), 'K')}"
    )


def _inclined_plane(case: Case, simulation) -> str:
    mechanics, friction = case.mechanics, case.contact_laws.friction
    if len(case.particles.radii) != 1 or case.particles.initial != "list":
        raise _NotApplicable("the law is for one sphere on the floor")
    alpha = np.radians(mechanics.incline_degrees)
    g = mechanics.gravity  # m/s²
    if not case.particles.rotation:  # a sliding block
        motion = "sticks" if np.tan(alpha) <= friction else "slides"
        a = 0.0 if motion == "sticks" else g * (np.sin(alpha) - friction * np.cos(alpha))
    elif np.tan(alpha) <= 3.5 * friction:  # rolls without slipping
        motion, a = "rolls", 5.0 / 7.0 * g * np.sin(alpha)
    else:
        motion, a = "slides", g * (np.sin(alpha) - friction * np.cos(alpha))
    elapsed = float(simulation.scene.time)  # s: a listed start at rest at t = 0
    speed = float(np.abs(simulation.scene.bodies.velocity[0, 0]))  # m/s, along the floor
    exact = a * elapsed
    scale = max(exact, g * elapsed * 1e-12)  # a sticking sphere: relative to g·t
    return (
        f"it {motion}: speed along the incline {speed:.6g} m/s after {elapsed:.4g} s against "
        f"a·t = {exact:.6g} m/s (a = {a:.5g} m/s²): {_deviation(speed, exact, scale, 'm/s')}"
    )


def _column(case: Case, simulation) -> str:
    scene, dt = simulation.scene, case.mechanics.dt
    mass, _ = _sphere_capacity(case, scene.bodies.radius)
    candidates = scene.candidates
    height = scene.bodies.position[:, -1]
    g = case.mechanics.gravity
    force = candidates.impulse[:, 0] / dt  # N: the normal impulse over the step
    floor = list(scene.walls.names).index("bottom")
    deviations = []
    for k in range(force.size):
        i, j = int(candidates.candidate[k]), int(candidates.antagonist[k])
        if candidates.kind[k] == 0:  # sphere–sphere: the weight above the lower one
            above = height > min(height[i], height[j]) + 1e-12
        elif candidates.kind[k] == 1 and j == floor:
            above = np.ones(height.size, bool)  # the floor carries every sphere
        else:
            continue
        deviations.append((float(force[k]), float(g * mass[above].sum())))
    if not deviations:
        raise _NotApplicable("no contact of the column carries a force")
    value, exact = max(deviations, key=lambda pair: abs(pair[0] - pair[1]))
    total = g * mass.sum()
    return (
        f"{len(deviations)} contacts against the weight above each: largest deviation "
        f"{value:.6g} N against {exact:.6g} N: {_deviation(value, exact, total, 'N')}"
    )


_CHECKS = {
    "two_spheres": _two_spheres,
    "chain": _chain,
    "lumped_cooling": _lumped_cooling,
    "inclined_plane": _inclined_plane,
    "column": _column,
}
