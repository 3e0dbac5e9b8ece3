"""The HTML validation report of a comparison run directory (``demfem report RUN_DIR``).

:func:`write_report` reads what ``demfem compare`` wrote (``case.toml``, ``metrics.json``,
``heat.csv``, the DEM states ``state/heat_NNNN.h5``, ``fem/final.vtu``, ``versions.json``,
``run.log``) and writes ``RUN_DIR/report/index.html``: one self-contained file (figures
embedded as base64 PNG, CSS inline, nothing fetched) with, after a summary holding the
verdict, the force chains of the paper's Fig. 1, the FEM temperature and error maps, the
θ histories at the probes, both energy ledgers, the metrics against the case's
tolerances, and the parameters, seed, versions and timings. The PNGs are written beside
it. ``docs/report.md`` describes each figure.

What the run directory lacks is left out with a note, not invented: an older
``metrics.json`` without ``verdict`` gets the verdict computed here from the case's
``[compare]`` tolerances (said so in the report), one without ``probes`` or
``ledger_history`` gets the DEM side from ``heat.csv`` alone.

Importing this module imports nothing heavy (the CLI loads it for ``register``).
"""

from __future__ import annotations

import argparse
import base64
import csv
import html
import json
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from dem.errors import InputError

__all__ = ["RunData", "load_run", "register", "write_report"]

_CELSIUS = 273.15
#: Below this penetration (in mean diameters) the summary says that no continuum can match
#: the particles one by one: a coarse-graining cell is four diameters wide by default.
_FEW_DIAMETERS = 5.0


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

    @property
    def cold(self) -> float:
        """T_0, the particles' initial temperature [K]."""
        return float(self.case["particles"]["temperature_celsius"]) + _CELSIUS

    @property
    def has_punch(self) -> bool:
        return bool(self.case.get("punch", {}).get("enabled", "punch" in self.case))

    @property
    def hot(self) -> float:
        """The hot temperature of θ [K]: the punch's, or a lattice's hot wall's."""
        if self.has_punch:
            return float(self.case["punch"]["temperature_celsius"]) + _CELSIUS
        return float(self.case["box"]["hot_temperature_celsius"]) + _CELSIUS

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
    metrics = _read_json(path / "metrics.json")
    for key in ("per_time", "final"):
        if key not in metrics:
            raise InputError(f"{path / 'metrics.json'}:{key}", None,
                             "missing: not the metrics of a comparison")  # fmt: skip
    heat = _read_heat(path / "heat.csv")
    states = sorted((path / "state").glob("heat_*.h5"))
    if not states:
        raise InputError(str(path / "state" / "heat_*.h5"), None,
                         "no DEM state at a heat output: not a comparison run directory")  # fmt: skip
    versions = _read_json(path / "versions.json") if (path / "versions.json").exists() else {}
    log = _read_text(path / "run.log") if (path / "run.log").exists() else ""
    vtu = path / "fem" / "final.vtu"
    return RunData(path, case, metrics, heat, states, versions, log, vtu if vtu.exists() else None)


# --------------------------------------------------------------------------------------
# What the report derives


def _floats(values) -> list[float]:
    """JSON numbers with null (NaN or ∞ written by the comparison) as NaN."""
    return [float("nan") if v is None else float(v) for v in values]


def verdict(run: RunData) -> dict:
    """The comparison's verdict (``metrics.json``), or, for a run written before the
    comparison gave one, the final metrics at the particle centres and the punch heat
    against the case's ``[compare]`` tolerances (``computed_by_report`` then True)."""
    if "verdict" in run.metrics:
        return {**run.metrics["verdict"], "computed_by_report": False}
    tolerances = run.case.get("compare", {})
    final = run.metrics["final"]
    punch = run.heat.get("reservoir_punch", [])
    dem_heat = punch[-1] - punch[0] if punch else None
    fem_heat = run.metrics.get("ledgers", {}).get("fem", {}).get("terms", {}).get("punch")
    values = {
        "relative_l2": final.get("relative_l2"),
        "relative_linf": final.get("relative_linf"),
        "mean_absolute": final.get("mean_absolute"),
        "punch_heat": abs(fem_heat - dem_heat) / abs(dem_heat)
        if dem_heat and fem_heat is not None
        else None,
    }
    meaning = {
        "relative_l2": "‖θ_FEM − θ_DEM‖₂/‖θ_DEM‖₂ at the particle centres at the end",
        "relative_linf": "max |θ_FEM − θ_DEM| / max |θ_DEM| at the particle centres at the end",
        "mean_absolute": "mean over the particles of |θ_FEM − θ_DEM| at the end",
        "punch_heat": "|Q_FEM − Q_DEM| / Q_DEM, heat delivered by the punch over the window",
    }
    checks = []
    for key, value in values.items():
        if key not in tolerances or (key == "punch_heat" and not run.has_punch):
            continue
        tolerance = float(tolerances[key])
        checks.append({"name": key.replace("_", " "), "key": f"compare.{key}", "value": value,
                       "tolerance": tolerance,
                       "passed": value is not None and value == value and value <= tolerance,
                       "meaning": meaning[key]})  # fmt: skip
    return {"passed": bool(checks) and all(c["passed"] for c in checks), "checks": checks,
            "computed_by_report": True}  # fmt: skip


def heating_times(run: RunData) -> list[float]:
    """Heating time of each output [s], counted from the freeze (the first output)."""
    if "times" in run.metrics:
        return _floats(run.metrics["times"])
    return [t - run.heat["time"][0] for t in run.heat["time"]]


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
    reservoirs = sorted((n for n in columns if n.startswith("reservoir_")),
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
    span = f"{run.cold - _CELSIUS:.4g} °C to {run.hot - _CELSIUS:.4g} °C"

    started = time.perf_counter()
    plane = "the x–y plane seen from +z" if state.dim == 2 else (
        "the slab one mean diameter thick around the vertical plane through the punch's axis "
        "(normal to y), seen from −y, the nearer particles covering the farther")  # fmt: skip
    force = figures.contact_segments(state, dt)[2]
    contacts = (
        f"Black bands: the contacts carrying a normal force, of width proportional to it (the "
        f"largest, {force.max():.3g} N, is {figures.CONTACT_WIDTH:.1f} of the smallest radius "
        "wide)" if len(force) else "No contact carries a normal force"
    )  # fmt: skip
    chains = Figure(
        "force_chains", "Force chains and temperatures (the paper's Fig. 1)",
        f"The DEM state at the end of the heating window ({window:.4g} s), {plane}. "
        f"{contacts}; particles coloured by θ = (T − T₀)/(T_hot − T₀) on a log scale, from "
        f"θ ≤ {figures.THETA_FLOOR:g} (cold end) to 1 ({run.hot_name}, hot end); T₀ to T_hot is "
        f"{span}. Grey: the walls. Rendered off-screen by pyvista/VTK.",
    )  # fmt: skip
    chains.path = figures.force_chain_figure(state, dt, run.cold, run.hot, out / "force_chains.png")
    figs.append(chains)
    timings["force chains"] = time.perf_counter() - started

    started = time.perf_counter()
    fem_map = Figure(
        "fem_maps", "FEM temperature and error maps",
        f"Left: the FEM temperature at the end of the window ({window:.4g} s) as θ on the "
        f"force-chain figure's log scale, from θ ≤ {figures.THETA_FLOOR:g} to 1 (T₀ to T_hot is "
        f"{span}). Right: θ_FEM − θ_DEM with the DEM θ coarse-grained "
        "onto the FEM nodes (the same width as K and C), positive where the continuum is "
        "hotter. Hatched: the punch."
        + (" 3D: the vertical section through the punch axis." if state.dim == 3 else ""),
    )  # fmt: skip
    if run.fem_vtu is not None:
        fem_map.path = figures.fem_map_figure(run.fem_vtu, state, run.cold, run.hot,
                                              out / "fem_maps.png")  # fmt: skip
    else:
        fem_map.note = "The run directory holds no fem/final.vtu (written by newer comparisons)."
    figs.append(fem_map)
    timings["FEM maps"] = time.perf_counter() - started

    started = time.perf_counter()
    names, dem, fem = probe_theta(run)
    probe_times = np.asarray(times[: len(dem)])
    probes = Figure(
        "probes", "θ at the probes",
        "θ = (T − T₀)/(T_hot − T₀) against heating time at the probe particles (on the "
        "axis below the punch at the depths the name gives in mean diameters, and one beside "
        "the punch): DEM solid, FEM dashed (the FEM sampled at the same centres). Symmetric "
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
    ledgers = Figure(
        "ledgers", "Energy ledgers",
        "Cumulative energy [J] of each term from the freeze (the start of the window), heat "
        "into the bed positive: stored, delivered by the punch, exchanged with each wall, "
        "with the air (convection), radiated, and the residual the balance leaves (round-off "
        "in both models). DEM left, FEM right."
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
                series[f"{text}, {label}"] = _floats(row[key] for row in source)
    flows = {
        model: _floats(values) for model, values in run.metrics.get("punch_heat_flow", {}).items()
    }
    history = Figure(
        "metrics", "Errors and punch heat flow over time",
        "Left: the θ error metrics at each output (at the particle centres, and on the mesh "
        "with the DEM coarse-grained where the run has them), log scale. Right: the heat flow "
        "out of the punch into the bed [W] in each model (the FEM's from the discrete "
        "reaction; none before its first step).",
    )  # fmt: skip
    metric_times = [row["time"] for row in run.metrics["per_time"]]
    history.path = figures.metrics_history_figure(
        np.asarray(metric_times), series, np.asarray(times[: len(next(iter(flows.values()), []))]),
        flows, out / "metrics.png",
    )  # fmt: skip
    figs.append(history)
    timings["histories"] = time.perf_counter() - started
    return figs


# --------------------------------------------------------------------------------------
# HTML


_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; color: #222;
       max-width: 1100px; margin: 2em auto; padding: 0 1em; line-height: 1.45; }
h1 { margin-bottom: 0.2em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: 0.2em;
       margin-top: 2em; }
.subtitle { color: #555; margin-top: 0; }
.summary { background: #f6f6f6; border-left: 6px solid #888; padding: 0.8em 1.2em; }
.summary.pass { border-color: #2a8a3e; } .summary.fail { border-color: #c0392b; }
.badge { display: inline-block; padding: 0.1em 0.6em; border-radius: 0.3em; color: white;
         font-weight: bold; }
.badge.pass { background: #2a8a3e; } .badge.fail { background: #c0392b; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.92em; }
th, td { border: 1px solid #ddd; padding: 0.25em 0.6em; text-align: left; vertical-align: top; }
th { background: #f0f0f0; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
figure { margin: 1.2em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { color: #444; font-size: 0.92em; margin-top: 0.4em; }
.note { color: #8a5a00; } pre { background: #f6f6f6; padding: 0.8em; overflow-x: auto;
       font-size: 0.8em; } details { margin: 0.6em 0; }
.tables { display: flex; flex-wrap: wrap; gap: 0 2em; }
"""


def _e(value) -> str:
    return html.escape(str(value))


def _number(value, digits: int = 4) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return _e(value)


def _table(header: list[str], rows: list[list], numeric: bool = True) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = []
    for row in rows:
        cells = []
        for cell in row:
            if isinstance(cell, _Html):
                cells.append(f"<td>{cell}</td>")
            elif numeric and isinstance(cell, (int, float)) and not isinstance(cell, bool):
                cells.append(f'<td class="num">{_number(cell)}</td>')
            else:
                cells.append(f"<td>{_number(cell) if cell is None else _e(cell)}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


class _Html(str):
    """Markup that :func:`_table` inserts as is."""


def _badge(passed: bool) -> _Html:
    return _Html(
        f'<span class="badge {"pass" if passed else "fail"}">{"pass" if passed else "fail"}</span>'
    )


def _summary(run: RunData, result: dict) -> str:
    case, metrics = run.case, run.metrics
    passed = result["passed"]
    checks = result["checks"]
    failed = [c["name"] for c in checks if not c["passed"]]
    final = metrics["final"]
    times = heating_times(run)
    penetration = metrics.get("penetration", {})
    cg = metrics.get("coarse_grained", {}).get("final")
    text = [
        f"<b>Verdict: {_badge(passed)}</b> — {sum(c['passed'] for c in checks)} of "
        f"{len(checks)} checks within the case's tolerances"
        + (f"; failed: {_e(', '.join(failed))}." if failed else "."),
        f"Case <b>{_e(case['case']['name'])}</b> ({case['case'].get('dim', '?')}D, "
        f"{case.get('particles', {}).get('count', '?')} particles, seed "
        f"{case['case'].get('seed', '?')}): {_e(case['case'].get('description', ''))}. The DEM "
        f"and its continuum FEM reference were compared over {times[-1]:.4g} s of heating "
        f"from the freeze of the mechanics, at {len(times)} outputs.",
        f"At the end, θ = (T − T₀)/(T_hot − T₀), T_hot {run.hot_name}'s {run.hot - _CELSIUS:.4g} °C, at "
        f"the {metrics.get('particles_compared', '?')} "
        f"particle centres differs by relative L2 {_number(final.get('relative_l2'), 3)}, "
        f"relative L∞ {_number(final.get('relative_linf'), 3)} and mean |Δθ| "
        f"{_number(final.get('mean_absolute'), 3)}"
        + (f"; on the mesh, against the DEM coarse-grained, relative L2 "
           f"{_number(cg.get('relative_l2'), 3)} and mean |Δθ| {_number(cg.get('mean_absolute'), 3)}"
           if cg else "") + ".",
    ]  # fmt: skip
    if penetration:
        text.append(
            f"Heat penetrates {_number(penetration.get('dem_diameters'), 2)} mean diameters "
            f"below the punch in the DEM and {_number(penetration.get('fem_diameters'), 2)} in "
            f"the FEM (√(K/h_a) estimate {_number(penetration.get('continuum_estimate_diameters'), 2)})"
            + (
                " — where heat has reached only a few diameters no continuum can match the "
                "particles one by one."
                if (penetration.get("dem_diameters") or float("inf")) < _FEW_DIAMETERS
                else "."
            )
        )
    ratio = metrics.get("radiation_over_convection")
    if ratio is not None:
        text.append(f"At the punch temperature radiation would exchange {ratio:.3g} times what "
                    "still-air convection does (radiation is "
                    f"{'on' if case.get('heat', {}).get('radiation') else 'off'} in this case).")  # fmt: skip
    if result.get("computed_by_report"):
        text.append('<span class="note">This run\'s metrics.json holds no verdict: the report '
                    "computed it from the case's [compare] tolerances.</span>")  # fmt: skip
    return f'<div class="summary {"pass" if passed else "fail"}"><p>{" ".join(text)}</p></div>'


def _figure_html(fig: Figure) -> str:
    if fig.path is None:
        return (f'<h2 id="{fig.name}">{_e(fig.title)}</h2><p class="note">{_e(fig.note)}</p>'
                f"<p>{_e(fig.caption)}</p>")  # fmt: skip
    data = base64.b64encode(fig.path.read_bytes()).decode("ascii")
    return (f'<h2 id="{fig.name}">{_e(fig.title)}</h2><figure><img alt="{_e(fig.title)}" '
            f'src="data:image/png;base64,{data}"><figcaption>{_e(fig.caption)} '
            f"(<code>{_e(fig.path.name)}</code>)</figcaption></figure>")  # fmt: skip


def _metrics_html(run: RunData, result: dict) -> str:
    metrics = run.metrics
    rows = [[c["name"], _Html(f"<code>{_e(c.get('key', ''))}</code>"), c["value"],
             c["tolerance"], _badge(c["passed"]), c.get("meaning", "")]
            for c in result["checks"]]  # fmt: skip
    parts = [
        '<h2 id="metrics-table">Metrics and verdict</h2>',
        "<p>Each check is a metric at the end of the window against the tolerance of the "
        "case's <code>[compare]</code> section (θ errors are dimensionless).</p>",
        _table(["check", "tolerance key", "value", "tolerance", "verdict", "meaning"], rows),
    ]
    per_time = metrics["per_time"]
    cg = {row["time"]: row for row in metrics.get("coarse_grained", {}).get("per_time", [])}
    header = ["heating time [s]", "rel. L2 (centres)", "rel. L∞ (centres)", "mean |Δθ| (centres)"]
    if cg:
        header += ["rel. L2 (mesh)", "rel. L∞ (mesh)", "mean |Δθ| (mesh)"]
    rows = []
    for row in per_time:
        line = [row["time"], row["relative_l2"], row["relative_linf"], row["mean_absolute"]]
        if cg:
            other = cg.get(row["time"], {})
            line += [
                other.get("relative_l2"),
                other.get("relative_linf"),
                other.get("mean_absolute"),
            ]
        rows.append(line)
    parts += ["<h3>θ errors at each output</h3>", _table(header, rows)]
    scalars = []
    punch = metrics.get("punch_heat")
    if punch:
        scalars += [["punch heat over the window, DEM [J]", punch.get("dem")],
                    ["punch heat over the window, FEM [J]", punch.get("fem")],
                    ["relative difference [1]", punch.get("relative_difference")]]  # fmt: skip
    for key, label in (("dem_diameters", "penetration, DEM [mean diameters]"),
                       ("fem_diameters", "penetration, FEM [mean diameters]"),
                       ("continuum_estimate_diameters", "√(K/h_a) [mean diameters]"),
                       ("mean_diameter", "mean diameter [m]")):  # fmt: skip
        if key in metrics.get("penetration", {}):
            scalars.append([label, metrics["penetration"][key]])
    if "radiation_over_convection" in metrics:
        scalars.append(
            ["radiation / convection at T_punch [1]", metrics["radiation_over_convection"]]
        )
    scalars.append(["particles compared", metrics.get("particles_compared")])
    parts += ["<h3>Scale figures</h3>", _table(["quantity", "value"], scalars)]
    dim = int(run.case["case"].get("dim", 2))
    unit = "W/(m·K)" if dim == 2 else "W/(m²·K)"
    rows = [[name, "imposed T" if b.get("perfect") else b.get("coefficient"), b.get("contacts")]
            for name, b in metrics.get("boundaries", {}).items()]  # fmt: skip
    if rows:
        parts += ["<h3>FEM boundary conditions from the DEM contacts</h3>",
                  "<p>Robin coefficient h (1/h = A_w/ΣH_w − δ/K_nn, DESIGN.md; imposed "
                  "temperature where that is ≤ 0) and the wall contacts' ΣH_w.</p>",
                  _table(["boundary", f"h [{unit}]", "ΣH_w [W/K]"], rows)]  # fmt: skip
    return "".join(parts)


def _ledger_html(run: RunData) -> str:
    dem = {k: float(v[-1]) for k, v in dem_ledger(run).items()}
    fem = {k: float(v[-1]) for k, v in fem_ledger(run)[0].items()}
    names = list(dict.fromkeys([*dem, *fem]))
    rows = [[n, dem.get(n), fem.get(n)] for n in names]
    return ("<h3>Ledgers at the end of the window [J], from the freeze</h3>"
            + _table(["term", "DEM [J]", "FEM [J]"], rows))  # fmt: skip


def _provenance_html(run: RunData, timings: dict) -> str:
    parts = ['<h2 id="parameters">Parameters, versions and timings</h2>']
    params = run.metrics.get("parameters", {})
    if params:
        units = {"mesh_size": " [m]", "width": " [m]", "dt": " [s]"}
        rows = [[f"{k}{units.get(k, '')}", v] for k, v in params.items()]
        parts += ["<h3>Comparison</h3>", _table(["parameter", "value"], rows)]
    seed = run.case["case"].get("seed")
    parts.append(f"<p>Seed: <b>{_e(seed)}</b>. The case as resolved (every default filled in; "
                 "temperatures in °C, everything else SI):</p>")  # fmt: skip
    tables = []
    for section, values in run.case.items():
        if isinstance(values, dict):
            rows = [[k, json.dumps(v, ensure_ascii=False) if not isinstance(v, str) else v]
                    for k, v in values.items()]  # fmt: skip
            tables.append(
                f"<div><h4>[{_e(section)}]</h4>{_table(['key', 'value'], rows, False)}</div>"
            )
    parts.append(f'<div class="tables">{"".join(tables)}</div>')
    if run.versions:
        parts += [
            "<h3>Versions</h3>",
            _table(["package", "version"], [[k, v] for k, v in run.versions.items()], False),
        ]
    rows = [[f"comparison: {k}", v] for k, v in run.metrics.get("timings", {}).items()]
    rows += [[f"report: {k}", v] for k, v in timings.items()]
    parts += ["<h3>Wall times [s]</h3>", _table(["stage", "wall time [s]"], rows)]
    if run.log:
        parts.append(f"<details><summary>run.log</summary><pre>{_e(run.log)}</pre></details>")
    return "".join(parts)


def _document(run: RunData, result: dict, figs: list[Figure], timings: dict) -> str:
    name = run.case["case"]["name"]
    by_name = {f.name: f for f in figs}
    body = [
        f"<h1>DEM–FEM validation report: {_e(name)}</h1>",
        f'<p class="subtitle">Run directory <code>{_e(run.path.resolve())}</code>, report '
        f"written {_e(time.strftime('%Y-%m-%d %H:%M %Z'))}</p>",
        _summary(run, result),
        "<p>Contents: " + ", ".join(f'<a href="#{f.name}">{_e(f.title)}</a>' for f in figs)
        + ', <a href="#metrics-table">metrics and verdict</a>, '
        '<a href="#parameters">parameters</a>.</p>',
        _figure_html(by_name["force_chains"]),
        _figure_html(by_name["fem_maps"]),
        _metrics_html(run, result),
        _figure_html(by_name["probes"]),
        _figure_html(by_name["ledgers"]),
        _ledger_html(run),
        _figure_html(by_name["metrics"]),
        _provenance_html(run, timings),
    ]  # fmt: skip
    return ('<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>{_e(name)}: DEM–FEM validation report</title><style>{_CSS}</style>"
            f"</head><body>{''.join(body)}</body></html>\n")  # fmt: skip


def write_report(run_dir: str | Path) -> Path:
    """Write ``run_dir/report/index.html`` (self-contained) and its PNGs; returns the path.

    Raises
    ------
    InputError : the run directory, or a file it must hold, is missing or malformed
    RunError : off-screen rendering is unavailable (no EGL, OSMesa or display)
    """
    started = time.perf_counter()
    run = load_run(run_dir)
    out = run.path / "report"
    out.mkdir(exist_ok=True)
    timings: dict[str, float] = {}
    figs = _figures(run, out, timings)
    result = verdict(run)
    timings["total before writing the page"] = time.perf_counter() - started
    index = out / "index.html"
    partial = out / "index.html.part"
    partial.write_text(_document(run, result, figs, timings), encoding="utf-8")
    partial.replace(index)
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
        "run_dir", type=Path, metavar="RUN_DIR", help="a `demfem compare` run directory"
    )
    parser.add_argument("--open", action="store_true",
                        help="also open the report in the default web browser, if there is one")  # fmt: skip
    parser.set_defaults(handler=_report)


def _report(args: argparse.Namespace) -> int:
    path = write_report(args.run_dir)
    print(path)
    if args.open:
        import webbrowser

        webbrowser.open(path.resolve().as_uri())
    return 0
