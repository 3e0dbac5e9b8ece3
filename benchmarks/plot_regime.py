"""Tables and figures of the regime study (cases/studies/regime.toml; docs/validation.md,
"Regime study").

    python benchmarks/plot_regime.py [SWEEP_DIR ...] [--figures FIGURES_DIR]

reads every finished point's JSON in each ``SWEEP_DIR/points`` (default
``runs/sweeps/regime``: ``demfem sweep cases/studies/regime.toml`` writes them; a sweep of
the same case with a longer heating may be given beside it; each holds the comparison's whole
``metrics.json``, its per-output rows included, so nothing is recomputed), prints markdown
tables and writes ``regime.png``, ``regime_k_boundary.png`` and ``regime_penetration.png``
into ``FIGURES_DIR`` (default ``docs/figures/validation``).

The heating window is read from the per-output metrics of the one 2000 s heating of each
point: at each DEM heat output t (every 40 s) the DEM's penetration length ℓ/d (θ = 0.1 on
the axis), the heated count (θ_DEM > 0.1), the heated-zone coarse-grained relative L2 of θ
and the punch heat's relative difference over [0, t]. *Agreement* at an output is the
verdict's pair of checks at the schema's default tolerances (coupling.verdict.PUNCH_CHECKS:
L2 ≤ 0.2 and punch heat within 10 %). A point's *entry* is the first output from 120 s on
after which agreement holds at every later output; the study's threshold is read from the
entries' ℓ/d and heated counts (their spread over the three beds).
"""

from __future__ import annotations

import json
import math
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from coupling.studies import markdown_table, spread

__all__ = ["Point", "entry", "load_points", "main", "report"]

#: The agreement criteria: the verdict's default tolerances (cases/schema.py CompareSpec,
#: issue 12: "punch heat within 10 % and heated-zone coarse-grained relative L2 under 0.2").
L2_TOLERANCE = 0.2
PUNCH_TOLERANCE = 0.1
#: The start of the heating window the brief asks for (the flagship's 120 s).
WINDOW_START = 120.0


@dataclass
class Point:
    """One finished point of the sweep: its settings and its per-output series."""

    id: str
    bed: str
    law: str
    convection: str
    drive: str
    conductivity: str
    boundary: str
    times: np.ndarray  # s, heating time from the freeze
    ell: np.ndarray  # ℓ/d, DEM (NaN: beyond the bed)
    ell_fem: np.ndarray
    heated: np.ndarray  # count, θ_DEM > 0.1
    l2: np.ndarray  # heated-zone coarse-grained relative L2 (NaN where undefined)
    punch: np.ndarray  # |Q_FEM − Q_DEM| / Q_DEM over [0, t]
    centre_l2: np.ndarray  # heated-zone relative L2 at the particle centres
    elapsed: float  # s, the point's wall time
    ratio: list = field(default_factory=list)  # virtual K / affine K per axis
    punch_contacts: float = math.nan  # ΣH of the punch's contacts [W/K]
    estimate: float = math.nan  # √(K/h_a)/d

    @property
    def duration(self) -> float:
        """The heating's length [s] (2000 s in regime.toml)."""
        return float(self.times[-1])

    @property
    def setting(self) -> tuple:
        return (self.law, self.convection, self.drive, self.conductivity, self.boundary,
                round(self.duration))  # fmt: skip

    @property
    def default(self) -> bool:
        """The workbench's default continuum (affine K, boundary as the contacts sit)."""
        return self.conductivity == "affine" and self.boundary == "contacts"

    def agrees(self) -> np.ndarray:
        return (self.l2 <= L2_TOLERANCE) & (self.punch <= PUNCH_TOLERANCE)


def _number(value) -> float:
    return math.nan if value is None else float(value)


def _convection(settings: dict) -> str:
    if settings.get("heat.convection") == "ozisik":
        return "Nu = 2"
    value = float(settings.get("heat.convection_coefficient", 0.0))
    return "none" if value == 0 else f"H_v = {value:g}"


def load_points(folder: Path) -> list[Point]:
    """The finished points of the sweep folder (coupling.sweep's points/*.json)."""
    points = []
    for file in sorted((Path(folder) / "points").glob("*.json")):
        record = json.loads(file.read_text(encoding="utf-8"))
        if record.get("status") != "done":
            continue
        settings, m = record["settings"], record["results"]
        seed = settings.get("case.seed")
        bed = "committed" if settings.get("particles.initial") == "packed" else f"seed {seed}"
        regime = m["regime"]["per_time"]
        heated_cg = m["coarse_grained"]["heated"]["per_time"]
        punch = m["punch_heat"]["per_time"]
        points.append(
            Point(
                id=record["id"],
                bed=bed,
                law=settings["heat.conductance"],
                convection=_convection(settings),
                drive=settings.get("punch.drive", "velocity"),
                conductivity=settings.get("compare.conductivity", "affine"),
                boundary=settings.get("compare.boundary", "contacts"),
                # Time since heating start: metrics.json is on the run's clock since
                # heating_start was recorded (older points hold the derived axis already).
                times=np.array([row["time"] for row in regime]) - m.get("heating_start", 0.0),
                ell=np.array([_number(row["penetration_dem_diameters"]) for row in regime]),
                ell_fem=np.array([_number(row["penetration_fem_diameters"]) for row in regime]),
                heated=np.array([row["heated_particles"] for row in regime], dtype=float),
                l2=np.array([_number(row["relative_l2"]) for row in heated_cg]),
                punch=np.array([_number(row["relative_difference"]) for row in punch]),
                centre_l2=np.array(
                    [_number(row["relative_l2"]) for row in m["heated"]["per_time"]]
                ),
                elapsed=float(record.get("elapsed") or math.nan),
                ratio=(m.get("conductivity") or {}).get("ratio") or [],
                punch_contacts=_number(
                    (m.get("boundaries") or {}).get("punch", {}).get("contacts")
                ),
                estimate=_number(m["regime"].get("penetration_estimate_diameters")),
            )
        )
    return points


def entry(point: Point) -> int | None:
    """Index of the first output in the window (t ≥ 120 s) after which the point agrees at
    every later output, or None if it does not agree at its last output."""
    agree = point.agrees()
    window = np.flatnonzero(point.times >= WINDOW_START - 1e-9)
    if window.size == 0 or not agree[-1]:
        return None
    k = window[-1]
    while k - 1 >= window[0] and agree[k - 1]:
        k -= 1
    return int(k)


def _pm(values, digits: int = 2) -> str:
    mean, std, count = spread(values)
    if count == 0:
        return "–"
    return f"{mean:.{digits}g} ± {std:.{max(1, digits - 1)}g}"


def _groups(points: list[Point]) -> dict[tuple, list[Point]]:
    groups: dict[tuple, list[Point]] = {}
    for point in points:
        groups.setdefault(point.setting, []).append(point)
    return groups


def _at(point: Point, t: float, values: np.ndarray) -> float:
    k = int(np.argmin(np.abs(point.times - t)))
    return float(values[k])


def report(points: list[Point]) -> str:
    """The markdown tables: per setting, the values at 120 s and 2000 s and the entry."""
    rows = []
    for setting, group in _groups(points).items():
        law, convection, drive, conductivity, boundary, duration = setting
        entries = [entry(p) for p in group]
        reached = [(p, k) for p, k in zip(group, entries, strict=True) if k is not None]
        rows.append([
            law, convection, drive, f"{duration:g}",
            "" if conductivity == "affine" else "virtual K",
            "" if boundary == "contacts" else "uniform h",
            len(group),
            _pm([_at(p, WINDOW_START, p.ell) for p in group]),
            _pm([_at(p, WINDOW_START, p.l2) for p in group]),
            _pm([_at(p, WINDOW_START, p.punch) for p in group]),
            _pm([p.ell[-1] for p in group]),
            _pm([p.heated[-1] for p in group], 3),
            _pm([p.l2[-1] for p in group]),
            _pm([p.punch[-1] for p in group]),
            f"{len(reached)}/{len(group)}",
            _pm([p.ell[k] for p, k in reached]) if reached else "–",
            _pm([p.heated[k] for p, k in reached], 3) if reached else "–",
            _pm([p.times[k] for p, k in reached], 3) if reached else "–",
        ])  # fmt: skip
    header = [
        "law", "convection", "punch", "heating [s]", "K", "boundary", "beds",
        "ℓ/d 120 s", "L2 120 s", "ΔQ 120 s", "ℓ/d end", "heated end", "L2 end",
        "ΔQ end", "beds agreeing", "entry ℓ/d", "entry heated", "entry t [s]",
    ]  # fmt: skip
    text = [markdown_table(header, rows)]
    text.append("\n" + _thresholds(points))
    text.append("\n" + _pooled(points))
    text.append("\n" + _pooled(points, "heated", (0, 25, 50, 75, 100, 125, 150, 200, 400)))
    ratios = [p.ratio for p in points if p.ratio]
    if ratios:
        text.append(
            "\nvirtual K / affine K per axis: "
            + ", ".join(
                f"{law}: {_pm([p.ratio[0] for p in points if p.ratio and p.law == law], 3)} (x), "
                f"{_pm([p.ratio[-1] for p in points if p.ratio and p.law == law], 3)} (y)"
                for law in sorted({p.law for p in points if p.ratio})
            )
        )
    times = [p.elapsed for p in points]
    text.append(
        f"\n{len(points)} points, {len({p.bed for p in points})} beds; wall time per point "
        f"{_pm(times, 3)} s (median {np.median(times):.0f} s), total {sum(times) / 60:.0f} min "
        "of point time"
    )
    return "\n".join(text)


def _thresholds(points: list[Point]) -> str:
    """Entry ℓ/d and heated count over every default-continuum point that agrees, and the
    settings that never do."""
    default = [p for p in points if p.default]
    reached = [(p, entry(p)) for p in default]
    good = [(p, k) for p, k in reached if k is not None]
    never = sorted({" / ".join(p.setting[:3]) for p, k in reached if k is None})
    lines = []
    if good:
        ell = [p.ell[k] for p, k in good]
        heated = [p.heated[k] for p, k in good]
        lines.append(
            f"default continuum: {len(good)} of {len(default)} points agree from some output on; "
            f"entry ℓ/d {_pm(ell)} (range {min(ell):.3g}–{max(ell):.3g}), heated count "
            f"{_pm(heated, 3)} (range {min(heated):.0f}–{max(heated):.0f})"
        )
    lines.append("never agreeing (at least one bed): " + ("; ".join(never) or "none"))
    return "\n".join(lines)


def _pooled(points: list[Point], by: str = "ell", edges=(0, 2, 4, 6, 8, 10, 12, 14, 20)) -> str:
    """Share of the outputs (t ≥ 120 s, default continuum) that agree, per band of ℓ/d
    (``by = "ell"``) or of the heated count (``"heated"``), per law and load."""
    default = [p for p in points if p.default]
    name = "ℓ/d" if by == "ell" else "heated"
    bands = list(zip(edges[:-1], edges[1:], strict=True))
    rows = []
    for law in sorted({p.law for p in default}):
        for drive in sorted({p.drive for p in default}):
            cells = []
            for low, high in bands:
                agree, total = 0, 0
                for p in default:
                    if p.law != law or p.drive != drive:
                        continue
                    x = getattr(p, by)
                    band = (p.times >= WINDOW_START - 1e-9) & (x >= low) & (x < high)
                    agree += int(p.agrees()[band].sum())
                    total += int(band.sum())
                cells.append(f"{agree}/{total}" if total else "–")
            rows.append([law, drive, *cells])
    header = ["law", "punch", *(f"{name} {lo}–{hi}" for lo, hi in bands)]
    return (
        f"outputs that agree, by {name} (t ≥ 120 s, default continuum, every convection):\n\n"
        + markdown_table(header, rows)
    )


# ---------------------------------------------------------------------------- figures
_COLOURS = {
    ("hertz+gas_gap", "none"): "tab:blue",
    ("hertz+gas_gap", "H_v = 2"): "tab:cyan",
    ("hertz+gas_gap", "Nu = 2"): "tab:purple",
    ("hertz", "none"): "tab:red",
    ("hertz", "H_v = 2"): "tab:orange",
    ("hertz", "Nu = 2"): "tab:brown",
}
_LINES = {"velocity": "-", "force": "--"}


def _mean_curve(group: list[Point], values: str, x: str):
    """Mean and sample sd over the beds at each output time (the beds share the times)."""
    length = min(len(p.times) for p in group)
    xs = np.array([getattr(p, x)[:length] for p in group])
    ys = np.array([getattr(p, values)[:length] for p in group])
    # An output where every bed's value is undefined (ℓ beyond the bed, no heated zone yet)
    # is NaN in the curve, without numpy's warning about it.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return (
            np.nanmean(xs, axis=0),
            np.nanmean(ys, axis=0),
            np.nanstd(ys, axis=0, ddof=1) if len(group) > 1 else np.zeros(length),
            np.nanstd(xs, axis=0, ddof=1) if len(group) > 1 else np.zeros(length),
            group[0].times[:length],
        )


def _panel(axes, groups, values, x, tolerance, ylabel, xlabel, style, log=True):
    for setting, group in groups.items():
        colour, line, label = style(setting)
        mx, my, sy, sx, times = _mean_curve(group, values, x)
        keep = times >= WINDOW_START - 1e-9
        axes.plot(mx[keep], my[keep], line, color=colour, label=label, lw=1.4)
        low = np.maximum(my - sy, 1e-3 if log else 0.0)
        axes.fill_between(mx[keep], low[keep], (my + sy)[keep], color=colour, alpha=0.15, lw=0)
        # The ends of the window, marked: 120 s (open circle) and 2000 s (filled).
        axes.plot(mx[keep][:1], my[keep][:1], "o", mfc="w", color=colour, ms=4)
        axes.errorbar(mx[-1:], my[-1:], xerr=sx[-1:], yerr=[my[-1:] - low[-1:], sy[-1:]],
                      fmt="o", color=colour, ms=4, capsize=2)  # fmt: skip
    axes.axhline(tolerance, color="k", lw=0.8, ls=":")
    # The field errors span two decades (log); the punch heat's spread reaches 0 (linear).
    axes.set_yscale("log" if log else "linear")
    axes.set_xlabel(xlabel)
    axes.set_ylabel(ylabel)
    axes.grid(alpha=0.3, which="both")


def figures(points: list[Point], out: Path) -> list[Path]:
    """regime.png (every error against ℓ/d and the heated count), regime_k_boundary.png
    (affine against virtual K, contacts against uniform boundaries), regime_penetration.png
    (ℓ/d against heating time)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    written = []
    default = {k: v for k, v in _groups([p for p in points if p.default]).items()}

    def style(setting):
        law, convection, drive = setting[:3]
        long = setting[-1] > 2000  # a longer heating than regime.toml's: black, its length said
        return (
            "k" if long else _COLOURS.get((law, convection), "k"),
            _LINES.get(drive, "-"),
            f"{law}, {convection}, {drive}" + (f", {setting[-1]:g} s" if long else ""),
        )

    figure, axes = plt.subplots(3, 2, figsize=(11.0, 11.5), sharey="row")
    rows = (
        ("l2", L2_TOLERANCE, "heated-zone coarse-grained\nrelative L2 of θ"),
        ("punch", PUNCH_TOLERANCE, "punch heat |Q_FEM − Q_DEM|/Q_DEM"),
        ("centre_l2", math.nan, "heated-zone relative L2\nat the particle centres"),
    )
    for i, (values, tolerance, label) in enumerate(rows):
        _panel(
            axes[i, 0],
            default,
            values,
            "ell",
            tolerance,
            label,
            "ℓ/d (DEM, θ = 0.1 on the axis)",
            style,
            log=values != "punch",
        )
        _panel(
            axes[i, 1],
            default,
            values,
            "heated",
            tolerance,
            "",
            "particles with θ_DEM > 0.1",
            style,
            log=values != "punch",
        )
        axes[i, 1].set_xscale("log")
    axes[0, 0].legend(fontsize=7, loc="upper right", ncol=1)
    figure.suptitle(
        "Regime study, punch_2d: mean ± sd over 3 beds along each heating (2000 s; black "
        "16000 s)\nopen circle 120 s, filled the end; dotted: the agreement target",
        fontsize=10,
    )
    figure.tight_layout()
    written.append(out / "regime.png")
    figure.savefig(written[-1], dpi=100)
    plt.close(figure)

    # Affine against virtual K, contacts against uniform, on the convection-free velocity points.
    subset = {k: v for k, v in _groups(points).items()
              if k[1] == "none" and k[2] == "velocity"}  # fmt: skip
    if subset:
        colours = {"hertz+gas_gap": "tab:blue", "hertz": "tab:red"}
        lines = {("affine", "contacts"): "-", ("virtual", "contacts"): "--",
                 ("affine", "uniform"): ":"}  # fmt: skip

        def variant(setting):
            law, _, _, conductivity, boundary, duration = setting
            name = {("affine", "contacts"): "affine K, h as the contacts sit",
                    ("virtual", "contacts"): "virtual K, h as the contacts sit",
                    ("affine", "uniform"): "affine K, uniform h"}[conductivity, boundary]  # fmt: skip
            label = f"{law}: {name}" + (f", {duration:g} s" if duration > 2000 else "")
            return colours.get(law, "k"), lines[conductivity, boundary], label

        figure, axes = plt.subplots(1, 2, figsize=(11.0, 4.5))
        _panel(axes[0], subset, "l2", "ell", L2_TOLERANCE,
               "heated-zone coarse-grained relative L2", "ℓ/d (DEM)", variant)  # fmt: skip
        _panel(axes[1], subset, "punch", "ell", PUNCH_TOLERANCE,
               "punch heat relative difference", "ℓ/d (DEM)", variant, log=False)  # fmt: skip
        axes[0].legend(fontsize=7)
        figure.suptitle("Convection off, velocity punch: the continuum's K and boundary "
                        "coefficients (mean ± sd over 3 beds)", fontsize=10)  # fmt: skip
        figure.tight_layout()
        written.append(out / "regime_k_boundary.png")
        figure.savefig(written[-1], dpi=100)
        plt.close(figure)

    figure, axes = plt.subplots(figsize=(7.0, 4.5))
    for setting, group in default.items():
        colour, line, label = style(setting)
        mx, _, _, sx, times = _mean_curve(group, "ell", "ell")
        # From the first output on: a log time axis keeps 2000 s and 16000 s readable.
        axes.plot(times[1:], mx[1:], line, color=colour, label=label)
        axes.fill_between(times[1:], (mx - sx)[1:], (mx + sx)[1:], color=colour, alpha=0.15, lw=0)
    axes.set_xscale("log")
    axes.set_xlabel("heating time [s]")
    axes.set_ylabel("ℓ/d (DEM)")
    axes.grid(alpha=0.3)
    axes.legend(fontsize=7)
    axes.set_title("Penetration length over the heating (mean ± sd over 3 beds)", fontsize=10)
    figure.tight_layout()
    written.append(out / "regime_penetration.png")
    figure.savefig(written[-1], dpi=100)
    plt.close(figure)
    return written


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("sweeps", nargs="*", type=Path, default=[Path("runs/sweeps/regime")],
                        help="sweep output folders (default runs/sweeps/regime)")  # fmt: skip
    parser.add_argument("--figures", type=Path, default=Path("docs/figures/validation"))
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    points = [p for folder in args.sweeps for p in load_points(folder)]
    out = args.figures
    if not points:
        print(f"no finished points in {[str(f / 'points') for f in args.sweeps]}", file=sys.stderr)
        return 1
    print(report(points))
    for path in figures(points, out):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
