"""The HTML validation report of a comparison run directory (``demfem report RUN_DIR``).

:func:`write_report` reads what ``demfem compare`` wrote (``manifest.json``, ``case.toml``,
``metrics.json``, ``heat.csv``, the DEM states ``state/heat_NNNN.h5``, ``fem/final.vtu``,
``versions.json``, ``run.log``) and writes ``RUN_DIR/report/index.html``: one
self-contained file (figures embedded as base64 PNG, CSS inline, nothing fetched; the page
itself is drawn by :mod:`coupling.report_html`) with, after a summary holding the
verdict and the regime, the force chains of the paper's Fig. 1, the FEM temperature and
error maps, the same three zoomed on the punch, the θ histories at the probes, both energy
ledgers, the checks against the case's tolerances, and the parameters, seed, versions and
timings. The PNGs are written beside it and listed in the run's manifest.
``docs/report.md`` describes each figure.

**One run.** A directory whose files belong to different runs (``metrics.json``'s run id
is not the manifest's, or a file the report reads is not the run's) is refused, naming
them (:func:`dem.rundir.check_one_run`).

**One verdict.** The report shows the verdict the comparison wrote (``metrics.json``), and
recomputes one with :func:`coupling.verdict.verdict` only for a run that has none (an
older run directory), saying so.

What the run directory lacks is left out with a note, not invented: one without
``probes`` or ``ledger_history`` gets the DEM side from ``heat.csv`` alone.

Importing this module imports nothing heavy (the CLI loads it for ``register``).
"""

from __future__ import annotations

import argparse
import csv
import fnmatch
import json
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from cases.schema import celsius, kelvin
from dem.errors import InputError
from dem.rundir import check_one_run, read_manifest, record_files

__all__ = [
    "RunData",
    "boundary_is_perfect",
    "load_run",
    "register",
    "run_verdict",
    "unit_of",
    "write_report",
]

#: A Robin coefficient this many times the contacts' own ΣH_w/A_w (A_w bounded by the box)
#: is the half-cell correction 1/h = A_w/ΣH_w − δ/K_nn cancelling to round-off (a lattice
#: wall: 5.6e14 W/(K·m) against 0.4): the wall conducts perfectly, and is shown so.
_PERFECT_RATIO = 1e6


@dataclass
class RunData:
    """What the report reads from a comparison run directory.

    ``heat`` maps each ``heat.csv`` column to its values (one per DEM heat output);
    ``states`` are the ``state/heat_NNNN.h5`` paths in output order.
    """

    path: Path
    case: dict
    metrics: dict
    heat: dict[str, list[float]]
    states: list[Path]
    versions: dict = field(default_factory=dict)
    log: str = ""
    fem_vtu: Path | None = None
    manifest: dict | None = None  # None: a directory written before run ids

    @property
    def dim(self) -> int:
        return int(self.case["case"].get("dim", 2))

    @property
    def cold(self) -> float:
        """T_0, the particles' initial temperature [K]."""
        return kelvin(self.case["particles"]["temperature_celsius"])

    @property
    def has_punch(self) -> bool:
        return bool(self.case.get("punch", {}).get("enabled", "punch" in self.case))

    @property
    def hot(self) -> float:
        """The hot temperature of θ [K]: the punch's, or a lattice's hot wall's."""
        if self.has_punch:
            return kelvin(self.case["punch"]["temperature_celsius"])
        return kelvin(self.case["box"]["hot_temperature_celsius"])

    @property
    def hot_name(self) -> str:
        return "the punch" if self.has_punch else "the hot wall"


# --------------------------------------------------------------------------------------
# Reading the run directory


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(str(path), None, "missing: not a comparison run directory") from None
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(str(path), None, f"unreadable ({error})") from None


def _read_json(path: Path) -> dict:
    try:
        value = json.loads(_read_text(path))
    except json.JSONDecodeError as error:
        raise InputError(str(path), None, f"not valid JSON ({error})") from None
    if not isinstance(value, dict):
        raise InputError(str(path), type(value).__name__, "expected a JSON object")
    return value


def _read_heat(path: Path) -> dict[str, list[float]]:
    rows = list(csv.reader(_read_text(path).splitlines()))
    if len(rows) < 2 or "time" not in rows[0]:
        raise InputError(str(path), len(rows), "expected a header with 'time' and data rows")
    header = rows[0]
    columns: dict[str, list[float]] = {name: [] for name in header}
    for number, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise InputError(f"{path}:{number}", len(row), f"expected {len(header)} columns")
        try:
            for name, value in zip(header, row, strict=True):
                columns[name].append(float(value))
        except ValueError:
            raise InputError(f"{path}:{number}", row, "not a number") from None
    return columns


def load_run(run_dir: str | Path) -> RunData:
    """Read a comparison run directory; an :class:`InputError` names a missing or malformed
    file (or entry)."""
    path = Path(run_dir)
    if not path.is_dir():
        raise InputError("RUN_DIR", str(path), "not a directory")
    try:
        case = tomllib.loads(_read_text(path / "case.toml"))
    except tomllib.TOMLDecodeError as error:
        raise InputError(str(path / "case.toml"), None, f"not valid TOML ({error})") from None
    hot = (
        ("punch", "temperature_celsius") if "punch" in case else ("box", "hot_temperature_celsius")
    )
    for section, key in (("case", "name"), ("particles", "temperature_celsius"), hot,
                         ("mechanics", "dt")):  # fmt: skip
        if key not in case.get(section, {}):
            raise InputError(f"{path / 'case.toml'}:{section}.{key}", None, "missing")
    manifest = read_manifest(path)
    if manifest is not None and not (path / "metrics.json").is_file():
        raise InputError(str(path / "metrics.json"), None,
                         f"missing: the directory holds run {manifest['run_id']} "
                         f"(`{manifest.get('command')}`), which is not a comparison")  # fmt: skip
    metrics = _read_json(path / "metrics.json")
    for key, kind in (("per_time", list), ("final", dict)):
        if not isinstance(metrics.get(key), kind):
            raise InputError(f"{path / 'metrics.json'}:{key}", metrics.get(key),
                             f"expected a {'list' if kind is list else 'table'}: not the "
                             "metrics of a comparison")  # fmt: skip
    heat = _read_heat(path / "heat.csv")
    states = sorted((path / "state").glob("heat_*.h5"))
    if not states:
        raise InputError(str(path / "state" / "heat_*.h5"), None,
                         "no DEM state at a heat output: not a comparison run directory")  # fmt: skip
    read = ["case.toml", "metrics.json", "heat.csv", "versions.json", "run.log",
            "fem/final.vtu", *(s.relative_to(path).as_posix() for s in states)]  # fmt: skip
    run_id = metrics.get("run_id")
    manifest = check_one_run(
        path, read, {"metrics.json": run_id if isinstance(run_id, str) else None}
    )
    versions = _read_json(path / "versions.json") if (path / "versions.json").exists() else {}
    log = _read_text(path / "run.log") if (path / "run.log").exists() else ""
    vtu = path / "fem" / "final.vtu"
    return RunData(path, case, metrics, heat, states, versions, log,
                   vtu if vtu.exists() else None, manifest)  # fmt: skip


# --------------------------------------------------------------------------------------
# What the report derives


def _floats(values) -> list[float]:
    """JSON numbers with null (NaN or ∞ written by the comparison) as NaN."""
    return [float("nan") if v is None else float(v) for v in values]


def run_verdict(run: RunData) -> dict:
    """The verdict of the run: the one its ``metrics.json`` holds (``recomputed`` False),
    or, for a run that holds none, :func:`coupling.verdict.verdict` of its metrics and case
    (``recomputed`` True; the report says so). Layout: ``coupling.verdict``'s
    (``outcome`` pass / fail / outside, ``summary``, ``checks``, ``regime``); a verdict
    written before the three outcomes (``passed`` only) is read as pass or fail."""
    written = run.metrics.get("verdict")
    if isinstance(written, dict) and written.get("outcome") in ("pass", "fail", "outside"):
        return {**written, "recomputed": False}
    if isinstance(written, dict) and isinstance(written.get("checks"), list):
        return {**_upgrade(written), "recomputed": False}
    from cases.loader import load_case

    try:
        case = load_case(run.path / "case.toml")
    except InputError as error:  # a case from another version of the workbench
        return {"outcome": None, "summary": f"no verdict: the case does not load ({error})",
                "checks": [], "regime": None, "recomputed": True}  # fmt: skip
    from coupling.verdict import verdict

    return {**verdict(run.metrics, case), "recomputed": True}


def _upgrade(result: dict) -> dict:
    """A verdict in the current layout (one written before the three outcomes has
    ``passed`` and checks with ``key``, ``name``, ``meaning``)."""
    if result.get("outcome") in ("pass", "fail", "outside"):
        return result
    checks = [{"metric": c.get("metric", c.get("key", "")), "bound": "upper", "unit": "",
               "origin": f"{c.get('key', 'the case')} (the case's [compare] section)", **c}
              for c in result.get("checks", [])]  # fmt: skip
    outcome = "pass" if result.get("passed") and checks else "fail"
    failed = [c["name"] for c in checks if not c["passed"]]
    summary = f"{outcome.upper()} — " + (f"failed: {', '.join(failed)}" if failed
                                         else f"{len(checks)} checks within tolerance")  # fmt: skip
    return {"outcome": outcome, "summary": summary, "checks": checks, "regime": None}


def unit_of(metrics: dict, path: str, dim: int = 2) -> str:
    """The unit of the metric at the dotted ``path``: from the run's ``units`` table (exact
    key first, then the most specific ``*`` pattern), else the workbench's own table."""
    units = metrics.get("units")
    if not isinstance(units, dict):  # metrics written before they carried units
        from coupling.metrics import units_table

        units = units_table(dim)
    if path in units:
        return units[path]
    matches = [key for key in units if fnmatch.fnmatchcase(path, key)]
    return units[max(matches, key=lambda k: len(k.replace("*", "")))] if matches else ""


def boundary_is_perfect(run: RunData, boundary: dict) -> bool:
    """A wall the comparison imposed its temperature on, or whose Robin coefficient is the
    half-cell correction cancelling to round-off (:data:`_PERFECT_RATIO`)."""
    coefficient, contacts = boundary.get("coefficient"), boundary.get("contacts")
    if boundary.get("perfect") or coefficient is None:
        return True
    if not contacts:
        return False
    size = sorted((float(v) for v in run.case.get("box", {}).get("size", [1.0])), reverse=True)
    largest = size[0] if run.dim == 2 else size[0] * size[1]  # A_w is at most this
    return coefficient * largest / contacts > _PERFECT_RATIO


def heating_start(run: RunData) -> float:
    """The run's time at which the heating window starts (the freeze) [s]: metrics.json's
    ``heating_start``, else heat.csv's first time (the first heat output is the start of the
    window; docs/state-format.md, One clock)."""
    start = run.metrics.get("heating_start")
    return float(start) if start is not None else float(run.heat["time"][0])


def since_heating_start(run: RunData, time: float) -> float:
    """A metrics.json time [s] as time since the heating started [s] (the derived axis):
    a metrics.json with ``heating_start`` holds the run's clock, an older one the time since
    the freeze already."""
    return float(time) - heating_start(run) if "heating_start" in run.metrics else float(time)


def run_times(run: RunData) -> list[float]:
    """The run's time of each heat output [s]: heat.csv's ``time``, the clock of every file
    of the run."""
    return _floats(run.heat["time"])


def heating_times(run: RunData) -> list[float]:
    """Time since the heating started of each output [s] (the derived axis of the figures):
    metrics.json's ``times``, else heat.csv's, less :func:`heating_start`."""
    if "times" in run.metrics:
        return [since_heating_start(run, t) for t in _floats(run.metrics["times"])]
    start = heating_start(run)
    return [t - start for t in run.heat["time"]]


def probe_theta(run: RunData):
    """(names, DEM θ (n_times, n_probes), FEM θ or None) at the probes."""
    import numpy as np

    probes = run.metrics.get("probes")
    if probes and probes.get("names"):
        fem = probes.get("fem_theta")
        fem = np.array([_floats(row) for row in fem]) if fem else None
        dem = np.array([_floats(row) for row in probes["dem_theta"]])
        return list(probes["names"]), dem, fem
    names = [name[2:] for name in run.heat if name.startswith("T_")]
    dem = (np.array([run.heat[f"T_{n}"] for n in names]).T - run.cold) / (run.hot - run.cold)
    return names, dem, None


def dem_ledger(run: RunData) -> dict[str, list[float]]:
    """The DEM ledger terms [J] at each output, counted from the freeze: stored, each
    reservoir (punch first, then the walls, named as the FEM's boundaries), air,
    radiation, residual."""
    import numpy as np

    source = run.metrics.get("ledger_history", {}).get("dem") or run.heat
    columns = {name: np.asarray(_floats(values)) for name, values in source.items()}
    reservoirs = sorted((n for n in columns if n.startswith("reservoir_")
                         and (run.has_punch or n != "reservoir_punch")),
                        key=lambda n: n != "reservoir_punch")  # fmt: skip
    ledger = {"stored": columns.get("stored")}
    ledger.update({n.removeprefix("reservoir_"): columns[n] for n in reservoirs})
    ledger.update(air=columns.get("air"), radiation=columns.get("radiated"),
                  residual=columns.get("residual"))  # fmt: skip
    return {name: v - v[0] for name, v in ledger.items() if v is not None}


def fem_ledger(run: RunData) -> tuple[dict[str, list[float]], bool]:
    """The FEM ledger terms [J] (stored, each boundary, air, source, residual); per output
    when the metrics hold its history (second value True), else the final values."""
    import numpy as np

    history = run.metrics.get("ledger_history", {}).get("fem")
    final = run.metrics.get("ledgers", {}).get("fem")
    source = history or final
    if not source:
        return {}, False
    ledger = {"stored": source.get("stored")}
    for name, values in source.get("terms", {}).items():
        ledger["air" if name == "convection" else name] = values
    ledger["residual"] = source.get("residual")
    ledger = {n: np.atleast_1d(np.asarray(_floats(np.atleast_1d(v)))) for n, v in ledger.items()
              if v is not None}  # fmt: skip
    return ledger, history is not None


# --------------------------------------------------------------------------------------
# The figures


@dataclass
class Figure:
    """One figure of the report: its PNG beside ``index.html``, title and caption."""

    name: str
    title: str
    caption: str
    path: Path | None = None
    note: str = ""  # why it is missing, when it is


def _figures(run: RunData, out: Path, timings: dict) -> list[Figure]:
    import numpy as np

    from coupling import figures
    from dem.io.state import read_state

    figs: list[Figure] = []
    dt = float(run.case["mechanics"]["dt"])
    state = read_state(run.states[-1])
    times = heating_times(run)
    window = times[-1]
    span = f"{celsius(run.cold):.4g} °C to {celsius(run.hot):.4g} °C"
    punch = run.has_punch and state.punch is not None
    hatched = " Hatched: the punch." if punch else ""

    started = time.perf_counter()
    axis = "the punch's axis" if punch else "the box's centre"
    plane = "the x–y plane seen from +z" if state.dim == 2 else (
        f"the slab one mean diameter thick around the vertical plane through {axis} "
        "(normal to y), seen from −y, the nearer particles covering the farther")  # fmt: skip
    force = figures.contact_segments(state, dt)[2]
    contacts = (
        f"Black bands: the contacts carrying a normal force, of width proportional to it (the "
        f"largest, {force.max():.3g} N, is {figures.CONTACT_WIDTH:.1f} of the smallest radius "
        "wide)" if len(force) else "No contact carries a normal force"
    )  # fmt: skip
    colours = (
        f"particles coloured by θ = (T − T₀)/(T_hot − T₀) on a log scale, from θ ≤ "
        f"{figures.THETA_FLOOR:g} (cold end, blue) to 1 ({run.hot_name}, hot end, dark red); "
        f"T₀ to T_hot is {span}"
    )
    chains = Figure(
        "force_chains", "Force chains and temperatures (the paper's Fig. 1)",
        f"The DEM state at the end of the heating window ({window:.4g} s), {plane}. "
        f"{contacts}; {colours}. Grey: the walls. Rendered off-screen by pyvista/VTK.",
    )  # fmt: skip
    chains.path = figures.force_chain_figure(state, dt, run.cold, run.hot, out / "force_chains.png")
    figs.append(chains)
    timings["force chains"] = time.perf_counter() - started

    started = time.perf_counter()
    fem_map = Figure(
        "fem_maps", "FEM temperature and error maps",
        f"Left: the FEM temperature at the end of the window ({window:.4g} s) as θ on the "
        f"force-chain figure's log scale, from θ ≤ {figures.THETA_FLOOR:g} to 1 (T₀ to T_hot is "
        f"{span}). Right: θ_FEM − θ_DEM [1] with the DEM θ coarse-grained onto the FEM nodes "
        "(the same width as K and C), positive where the continuum is hotter; grey line: the "
        f"domain's outline.{hatched}"
        + (f" 3D: the vertical section through {axis}." if state.dim == 3 else ""),
    )  # fmt: skip
    if run.fem_vtu is not None:
        fem_map.path = figures.fem_map_figure(run.fem_vtu, state, run.cold, run.hot,
                                              out / "fem_maps.png")  # fmt: skip
    else:
        fem_map.note = "The run directory holds no fem/final.vtu (this comparison writes none)."
    figs.append(fem_map)
    timings["FEM maps"] = time.perf_counter() - started

    if punch:
        started = time.perf_counter()
        box = figures.zoom_window(state, run.cold, run.hot)
        zoom = Figure(
            "zoom", "Under the punch, zoomed",
            f"The window x = {1e3 * box[0]:.4g}–{1e3 * box[1]:.4g} mm, "
            f"{'z' if state.dim == 3 else 'y'} = {1e3 * box[2]:.4g}–{1e3 * box[3]:.4g} mm: the "
            f"particles above θ = {figures.ZOOM_THETA:g} and the punch's face with a margin of "
            f"{figures.ZOOM_MARGIN:g} mean diameters, at the end of the window. Left: the force "
            f"chains ({colours}). "
            + ("Middle: the FEM θ on the same log scale; right: θ_FEM − θ_DEM [1] on a scale "
               "set by the window. All three on the same window." if run.fem_vtu is not None
               else "The run holds no FEM field to zoom on.") + hatched,
        )  # fmt: skip
        zoom.path = figures.zoom_figure(state, dt, run.fem_vtu, run.cold, run.hot,
                                        out / "zoom.png", box)  # fmt: skip
        figs.append(zoom)
        timings["zoom"] = time.perf_counter() - started

    started = time.perf_counter()
    names, dem, fem = probe_theta(run)
    probe_times = np.asarray(times[: len(dem)])
    where = (
        "on the axis below the punch at the depths the name gives in mean diameters, and one "
        "beside the punch" if punch else "the particles the case's probes name"
    )  # fmt: skip
    probes = Figure(
        "probes", "θ at the probes",
        "θ = (T − T₀)/(T_hot − T₀) [1] against the time since heating start [s] (the run's "
        f"time t less the window's start) at the probe particles "
        f"({where}): DEM solid, FEM dashed (the FEM sampled at the same centres). Symmetric "
        "log scale, linear within ±10⁻⁶, so that values below 0 (a scheme's undershoot) show."
        + ("" if fem is not None else " This run's metrics hold no FEM probe histories."),
    )  # fmt: skip
    if names:
        probes.path = figures.probe_history_figure(probe_times, names, dem, fem, out / "probes.png")
    else:
        probes.note = "The case has no probes."
    figs.append(probes)

    ledger_dem = dem_ledger(run)
    ledger_fem, has_history = fem_ledger(run)
    source = "delivered by the punch, exchanged with each wall" if punch else (
        "exchanged with each wall (the hot wall delivering the heat)")  # fmt: skip
    ledgers = Figure(
        "ledgers", "Energy ledgers",
        "Cumulative energy [J] of each term from the freeze (the start of the window), heat "
        f"into the bed positive: stored, {source}, with the air (convection), radiated, and "
        "the residual the balance leaves (round-off in both models). DEM left, FEM right."
        + ("" if has_history else " This run's metrics hold the FEM ledger at the end only "
           "(diamonds)."),
    )  # fmt: skip
    dem_times = np.asarray(times[: len(next(iter(ledger_dem.values())))])
    ledgers.path = figures.energy_ledger_figure(
        dem_times, ledger_dem, np.asarray(times) if has_history else None, ledger_fem,
        out / "ledgers.png",
    )  # fmt: skip
    figs.append(ledgers)

    series = {}
    coarse = run.metrics.get("coarse_grained", {}).get("per_time")
    for label, source in (("at the centres", run.metrics["per_time"]), ("coarse-grained", coarse)):
        for key, text in (("relative_l2", "relative L2"), ("relative_linf", "relative L∞"),
                          ("mean_absolute", "mean |Δθ|")):  # fmt: skip
            if source:
                series[f"{text}, {label}"] = _floats(row.get(key) for row in source)
    flows = {
        model: _floats(values) for model, values in run.metrics.get("punch_heat_flow", {}).items()
    }
    history = Figure(
        "metrics", "Errors and punch heat flow over time" if punch else "Errors over time",
        "Left: the θ error metrics [1] at each output (at the particle centres, and on the "
        "mesh with the DEM coarse-grained where the run has them), log scale."
        + (" Right: the heat flow out of the punch into the bed [W] in each model (the FEM's "
           "from the discrete reaction; none before its first step)." if punch else ""),
    )  # fmt: skip
    metric_times = [since_heating_start(run, row["time"]) for row in run.metrics["per_time"]]
    history.path = figures.metrics_history_figure(
        np.asarray(metric_times), series, np.asarray(times[: len(next(iter(flows.values()), []))]),
        flows, out / "metrics.png", punch=punch,
    )  # fmt: skip
    figs.append(history)
    timings["histories"] = time.perf_counter() - started
    return figs


def write_report(run_dir: str | Path) -> Path:
    """Write ``run_dir/report/index.html`` (self-contained) and its PNGs, and list them in
    the run's manifest; returns the path.

    Raises
    ------
    InputError : the run directory, or a file it must hold, is missing or malformed, or it
        holds files of different runs
    RunError : off-screen rendering is unavailable (no EGL, OSMesa or display)
    """
    from coupling.report_html import document

    started = time.perf_counter()
    run = load_run(run_dir)
    out = run.path / "report"
    try:
        out.mkdir(exist_ok=True)
        timings: dict[str, float] = {}
        figs = _figures(run, out, timings)
        result = run_verdict(run)
        timings["total before writing the page"] = time.perf_counter() - started
        index = out / "index.html"
        partial = out / "index.html.part"
        # backslashreplace: a run directory's path with a byte that is not UTF-8 (shown
        # in the page) is escaped, not a UnicodeEncodeError after the figures are made.
        partial.write_text(
            document(run, result, figs, timings), encoding="utf-8", errors="backslashreplace"
        )
        partial.replace(index)
        record_files(run.path, [index, *(f.path for f in figs if f.path is not None)],
                     by="report")  # fmt: skip
    except OSError as error:  # a read-only run directory, a full disk: one line
        where = error.filename or out
        raise InputError(str(where), None,
                         f"cannot write the report ({error.strerror or error})") from None  # fmt: skip
    return index


# --------------------------------------------------------------------------------------
# Command line


def register(commands) -> None:
    """Add ``demfem report RUN_DIR`` to the CLI's sub-parsers."""
    parser = commands.add_parser(
        "report",
        help="write the HTML validation report of a comparison run directory",
        description="Read a run directory written by `demfem compare` and write "
        "RUN_DIR/report/index.html (one self-contained file: figures embedded, no network) "
        "and its PNG figures beside it; prints the report's path.",
    )
    parser.add_argument(
        "run_dir", type=Path, metavar="RUN_DIR", nargs="?", default=None,
        help="a `demfem compare` run directory (default: the current directory, when it is one)",
    )  # fmt: skip
    parser.add_argument("--open", action="store_true",
                        help="also open the report in the default web browser, if there is one")  # fmt: skip
    parser.set_defaults(handler=_report)


def _report(args: argparse.Namespace) -> int:
    run_dir = args.run_dir
    if run_dir is None:
        here = Path.cwd()
        if not ((here / "manifest.json").is_file() or (here / "case.toml").is_file()):
            raise InputError("RUN_DIR", None, f"not given, and the current directory {here} is "
                             "not a run directory (no manifest.json or case.toml)")  # fmt: skip
        run_dir = here
    path = write_report(run_dir)
    print(path)
    if args.open:
        import webbrowser

        webbrowser.open(path.resolve().as_uri())
    return 0
