"""The page of the validation report: :func:`document` turns a run's data, verdict and
figures (:mod:`coupling.report`) into one self-contained HTML string — CSS inline, the
figures embedded as base64 PNG, no script, nothing fetched. Every number shown carries its
unit (a column of its own, or the header's brackets); θ errors are dimensionless [1]."""

from __future__ import annotations

import base64
import html
import json
import time

from cases.schema import celsius
from coupling.report import (
    RunData,
    boundary_is_perfect,
    dem_ledger,
    fem_ledger,
    heating_start,
    heating_times,
    since_heating_start,
    unit_of,
)

__all__ = ["document"]

#: The three outcomes as the page names them.
_OUTCOMES = {"pass": "pass", "fail": "fail", "outside": "outside the continuum's range"}

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; color: #222;
       max-width: 1100px; margin: 2em auto; padding: 0 1em; line-height: 1.45; }
h1 { margin-bottom: 0.2em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: 0.2em;
       margin-top: 2em; }
.subtitle { color: #555; margin-top: 0; }
.summary { background: #f6f6f6; border-left: 6px solid #888; padding: 0.8em 1.2em; }
.summary.pass { border-color: #2a8a3e; } .summary.fail { border-color: #c0392b; }
.summary.outside { border-color: #b9770e; }
.badge { display: inline-block; padding: 0.1em 0.6em; border-radius: 0.3em; color: white;
         font-weight: bold; }
.badge.pass { background: #2a8a3e; } .badge.fail { background: #c0392b; }
.badge.outside { background: #b9770e; } .badge.none { background: #888; }
.badge.muted { background: #aaa; }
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


def _badge(outcome: str | None, muted: bool = False, comparable: bool = True) -> _Html:
    """The outcome as a coloured badge; ``muted`` for a check that decides nothing;
    ``comparable`` False for a scene with nothing to compare (held particles, no heat
    beyond the punch's grains): "not compared", not "outside the continuum's range"."""
    kind = outcome if outcome in _OUTCOMES else "none"
    label = _OUTCOMES.get(outcome, "no verdict")
    if not comparable and outcome == "outside":
        label = "not compared"
    if muted:
        return _Html(f'<span class="badge muted">({_e(label)})</span>')
    return _Html(f'<span class="badge {kind}">{_e(label)}</span>')


def _check_badge(check: dict, outcome: str | None) -> _Html:
    return _badge("pass" if check.get("passed") else "fail", muted=outcome == "outside")


def _regime_text(regime: dict | None, run: RunData, summary: str = "") -> str:
    if regime is None:
        return ("" if run.has_punch else
                "A lattice: the whole slab heats, so no scale-separation threshold applies.")  # fmt: skip
    from coupling.verdict import regime_line

    line = regime_line(regime).removeprefix("regime: ")
    reason = str(regime.get("reason", ""))
    if reason.partition(": ")[2] in summary:  # the verdict's summary gave it already
        reason = ""
    meaning = str(regime.get("meaning", ""))
    return (f"<b>Regime</b>: {_e(line)}." + (f" {_e(reason)}." if reason else "")
            + (f" {_e(meaning[0].upper() + meaning[1:])}." if meaning else ""))  # fmt: skip


def _summary(run: RunData, result: dict) -> str:
    case, metrics = run.case, run.metrics
    outcome = result.get("outcome")
    final = metrics["final"]
    times = heating_times(run)
    coarse = metrics.get("coarse_grained", {})
    cg, heated = coarse.get("final"), coarse.get("heated", {}).get("final")
    summary = str(result.get("summary", ""))
    head, dash, rest = summary.partition(" — ")
    if dash and head.split()[0].lower() == str(outcome):  # the badge says it already
        summary = rest
    badge = _badge(outcome, comparable=result.get("comparable") is not False)
    text = [f"<b>Verdict: {badge}</b> — {_e(summary.rstrip('.'))}."]
    regime = _regime_text(result.get("regime"), run, summary)
    if regime:
        text.append(regime)
    if result.get("recomputed"):
        text.append('<span class="note">This run\'s metrics.json holds no verdict (written '
                    "before the comparison gave one): the report recomputed it from the "
                    "metrics and the case's [compare] section.</span>")  # fmt: skip
    text += [
        f"Case <b>{_e(case['case']['name'])}</b> ({run.dim}D, "
        f"{case.get('particles', {}).get('count', '?')} particles, seed "
        f"{case['case'].get('seed', '?')}): {_e(case['case'].get('description', ''))}. The DEM "
        f"and its continuum FEM reference were compared over {times[-1]:.4g} s of heating "
        f"from the freeze of the mechanics, at {len(times)} outputs: the heating window runs "
        f"from t = {heating_start(run):.6g} s to {heating_start(run) + times[-1]:.6g} s of the "
        "run's clock, the time of every file of the run (heat.csv, steps.csv, the state files, "
        "the ParaView series); the figures' and tables' <i>time since heating start</i> is t "
        "less the window's start.",
        f"At the end, θ = (T − T₀)/(T_hot − T₀) [1], T_hot {run.hot_name}'s "
        f"{celsius(run.hot):.4g} °C, at the {metrics.get('particles_compared', '?')} particle "
        f"centres differs by relative L2 {_number(final.get('relative_l2'), 3)}, relative L∞ "
        f"{_number(final.get('relative_linf'), 3)} and mean |Δθ| "
        f"{_number(final.get('mean_absolute'), 3)}"
        + (f"; on the mesh, against the DEM coarse-grained, relative L2 "
           f"{_number(cg.get('relative_l2'), 3)} over the whole bed" if cg else "")
        + (f" and {_number(heated.get('relative_l2'), 3)} over the heated zone (θ > 0.01 in "
           "either model)" if heated else "") + ".",
    ]  # fmt: skip
    penetration = metrics.get("penetration", {})
    if penetration and result.get("regime") is None:
        text.append(
            f"Heat penetrates {_number(penetration.get('dem_diameters'), 2)} mean diameters "
            f"below the punch in the DEM and {_number(penetration.get('fem_diameters'), 2)} in "
            f"the FEM (√(K/h_a): {_number(penetration.get('continuum_estimate_diameters'), 2)})."
        )
    ratio = metrics.get("radiation_over_convection")
    if ratio is not None and run.has_punch:
        on = bool(case.get("heat", {}).get("radiation"))
        text.append(
            f"At the punch temperature radiation would exchange {ratio:.3g} times what "
            "still-air convection does: "
            + ("radiation is on in this case." if on else "radiation is off in this case, so "
               "that is heat neither model carries.")
        )  # fmt: skip
    kind = outcome if outcome in _OUTCOMES else "none"
    return f'<div class="summary {kind}"><p>{" ".join(text)}</p></div>'


def _figure_html(fig) -> str:
    if fig.path is None:
        return (f'<h2 id="{fig.name}">{_e(fig.title)}</h2><p class="note">{_e(fig.note)}</p>'
                f"<p>{_e(fig.caption)}</p>")  # fmt: skip
    data = base64.b64encode(fig.path.read_bytes()).decode("ascii")
    return (f'<h2 id="{fig.name}">{_e(fig.title)}</h2><figure><img alt="{_e(fig.title)}" '
            f'src="data:image/png;base64,{data}"><figcaption>{_e(fig.caption)} '
            f"(<code>{_e(fig.path.name)}</code>)</figcaption></figure>")  # fmt: skip


def _unit(run: RunData, path: str) -> str:
    """A unit for a table cell: '1' for a dimensionless ratio, '—' where none is known."""
    unit = unit_of(run.metrics, path, run.dim)
    # The table's notes ("1 (θ errors); nodes: count") give the value's unit first.
    return unit.split(";")[0].split(" (")[0] or "—"


def _tolerance(check: dict) -> str:
    sign = "≥" if check.get("bound") == "lower" else "≤"
    return f"{sign} {_number(check.get('tolerance'))}"


def _metrics_html(run: RunData, result: dict) -> str:
    metrics, outcome = run.metrics, result.get("outcome")
    rows = [[c.get("name", c.get("metric", "")), _Html(f"<code>{_e(c.get('metric', ''))}</code>"),
             c.get("value"), c.get("unit") or _unit(run, c.get("metric", "")), _tolerance(c),
             _check_badge(c, outcome), c.get("origin", ""), c.get("meaning", "")]
            for c in result.get("checks", [])]  # fmt: skip
    parts = [
        '<h2 id="metrics-table">Checks and verdict</h2>',
        "<p>Each check is a metric of the comparison against its tolerance, with where the "
        "tolerance comes from. θ errors are dimensionless [1]."
        + (" Outside the continuum's range the checks are shown in brackets: they decide "
           "nothing." if outcome == "outside" else "") + "</p>",
        _table(["check", "metric", "value", "unit", "tolerance", "result", "origin",
                "meaning"], rows),
    ]  # fmt: skip
    cg = {row["time"]: row for row in metrics.get("coarse_grained", {}).get("per_time", [])}
    header = ["time t [s]", "time since heating start [s]", "rel. L2 (centres) [1]",
              "rel. L∞ (centres) [1]", "mean |Δθ| (centres) [1]"]  # fmt: skip
    if cg:
        header += ["rel. L2 (mesh) [1]", "rel. L∞ (mesh) [1]", "mean |Δθ| (mesh) [1]"]
    rows, start = [], heating_start(run)
    for row in metrics["per_time"]:
        since = since_heating_start(run, row.get("time"))
        line = [start + since if "heating_start" not in metrics else row.get("time"), since,
                row.get("relative_l2"), row.get("relative_linf"),
                row.get("mean_absolute")]  # fmt: skip
        if cg:
            other = cg.get(row.get("time"), {})
            line += [other.get(k) for k in ("relative_l2", "relative_linf", "mean_absolute")]
        rows.append(line)
    parts += ["<h3>θ errors at each output</h3>", _table(header, rows)]
    parts.append(_scales_html(run, result))
    unit = "W/(K·m)" if run.dim == 2 else "W/(K·m²)"
    rows = [[name, "perfect (imposed T)" if boundary_is_perfect(run, b) else b.get("coefficient"),
             b.get("contacts")] for name, b in metrics.get("boundaries", {}).items()]  # fmt: skip
    if rows:
        parts += ["<h3>FEM boundary conditions from the DEM contacts</h3>",
                  f"<p>Robin coefficient h [{unit}] (1/h = A_w/ΣH_w − δ/K_nn, DESIGN.md; "
                  "perfect, an imposed temperature, where that is ≤ 0 or cancels to "
                  "round-off) and the wall contacts' ΣH_w [W/K].</p>",
                  _table(["boundary", f"h [{unit}]", "ΣH_w [W/K]"], rows)]  # fmt: skip
    return "".join(parts)


def _scales_html(run: RunData, result: dict) -> str:
    metrics = run.metrics
    rows = []
    punch = metrics.get("punch_heat")
    if punch and run.has_punch:
        rows += [["punch heat over the window, DEM", punch.get("dem"), "J"],
                 ["punch heat over the window, FEM", punch.get("fem"), "J"],
                 ["relative difference", punch.get("relative_difference"), "1"]]  # fmt: skip
    regime = result.get("regime")
    if regime:
        diameters = "mean particle diameters"
        rows += [["penetration ℓ/d, DEM (θ = 0.1 on the axis)",
                  regime.get("penetration_dem_diameters"), diameters],
                 ["penetration ℓ/d, FEM", regime.get("penetration_fem_diameters"), diameters],
                 ["√(K/h_a)/d", regime.get("penetration_estimate_diameters"), diameters],
                 ["coarse-graining width w/d", regime.get("width_diameters"), diameters],
                 ["w/ℓ", regime.get("width_over_penetration"), "1"],
                 ["particles above θ = 0.1", regime.get("heated_particles"), "count"],
                 ["contact Biot number", regime.get("contact_biot"), "1"]]  # fmt: skip
    else:
        for key, label in (("dem_diameters", "penetration, DEM"),
                           ("fem_diameters", "penetration, FEM"),
                           ("continuum_estimate_diameters", "√(K/h_a)")):  # fmt: skip
            if key in metrics.get("penetration", {}):
                rows.append([label, metrics["penetration"][key], "mean particle diameters"])
    if "mean_diameter" in metrics.get("penetration", {}):
        rows.append(["mean diameter d", metrics["penetration"]["mean_diameter"], "m"])
    if metrics.get("radiation_over_convection") is not None and run.has_punch:
        on = bool(run.case.get("heat", {}).get("radiation"))
        rows.append([f"radiation / convection at T_punch (radiation {'on' if on else 'off'} in "
                     "this case)", metrics["radiation_over_convection"], "1"])  # fmt: skip
    if "max_absolute" in metrics:
        rows.append(["max |Δθ| at the centres, end", metrics["max_absolute"], "1"])
    rows.append(["particles compared", metrics.get("particles_compared"), "count"])
    parts = ["<h3>Scale figures</h3>", _table(["quantity", "value", "unit"], rows)]
    lattice = metrics.get("lattice")
    if isinstance(lattice, dict):
        rows = []
        for key, value in lattice.items():
            entries = value.items() if isinstance(value, dict) else [(None, value)]
            for sub, item in entries:
                if isinstance(item, (int, float, str)) or item is None:
                    path = f"lattice.{key}" + (f".{sub}" if sub else "")
                    rows.append([path.removeprefix("lattice."), item, _unit(run, path)])
        parts += ["<h3>The lattice</h3>", _table(["quantity", "value", "unit"], rows)]
    return "".join(parts)


def _ledger_html(run: RunData) -> str:
    dem = {k: float(v[-1]) for k, v in dem_ledger(run).items()}
    fem = {k: float(v[-1]) for k, v in fem_ledger(run)[0].items()}
    names = list(dict.fromkeys([*dem, *fem]))
    rows = [[n, dem.get(n), fem.get(n)] for n in names]
    return ("<h3>Ledgers at the end of the window, from the freeze</h3>"
            + _table(["term", "DEM [J]", "FEM [J]"], rows))  # fmt: skip


def _provenance_html(run: RunData, timings: dict) -> str:
    parts = ['<h2 id="parameters">Parameters, versions and timings</h2>']
    manifest = run.manifest
    if manifest:
        parts.append(
            f"<p>Run <code>{_e(manifest['run_id'])}</code>, started "
            f"{_e(manifest.get('started'))} by <code>{_e(manifest.get('command'))}</code>"
            + (f", resumed {_e(', '.join(manifest['resumed']))}" if manifest.get("resumed")
               else "")
            + f"; {len(manifest.get('files', []))} files listed in its manifest.json, every "
            "file this report read among them.</p>"
        )  # fmt: skip
    else:
        parts.append('<p class="note">This run directory has no manifest.json (written before '
                     "run ids): which run wrote each file could not be checked.</p>")  # fmt: skip
    params = run.metrics.get("parameters", {})
    if params:
        rows = [[k, v, _unit(run, f"parameters.{k}")] for k, v in params.items()]
        parts += ["<h3>Comparison</h3>", _table(["parameter", "value", "unit"], rows)]
    seed = run.case["case"].get("seed")
    parts.append(f"<p>Seed: <b>{_e(seed)}</b>. The case as resolved (every default filled in; "
                 "temperatures in °C, everything else SI; docs/cases.md gives each key's "
                 "unit):</p>")  # fmt: skip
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
    parts += ["<h3>Wall times</h3>", _table(["stage", "wall time [s]"], rows)]
    if run.log:
        parts.append(f"<details><summary>run.log</summary><pre>{_e(run.log)}</pre></details>")
    return "".join(parts)


def document(run: RunData, result: dict, figs: list, timings: dict) -> str:
    """The report page: summary, figures, checks, ledgers, provenance (module docstring)."""
    name = run.case["case"]["name"]
    by_name = {f.name: f for f in figs}
    body = [
        f"<h1>DEM–FEM validation report: {_e(name)}</h1>",
        f'<p class="subtitle">Run directory <code>{_e(run.path.resolve())}</code>, report '
        f"written {_e(time.strftime('%Y-%m-%d %H:%M %Z'))}</p>",
        _summary(run, result),
        "<p>Contents: " + ", ".join(f'<a href="#{f.name}">{_e(f.title)}</a>' for f in figs)
        + ', <a href="#metrics-table">checks and verdict</a>, '
        '<a href="#parameters">parameters</a>.</p>',
        _figure_html(by_name["force_chains"]),
        _figure_html(by_name["fem_maps"]),
        _figure_html(by_name["zoom"]) if "zoom" in by_name else "",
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
