"""The machinery of a time-against-error study: Pareto front, table, plot, summary.

A *study* is a list of rows, one per setting of a knob, each with the run ``time`` [s]
(a median over repeats), the ``error`` against the study's reference (its unit in the
study's ``error_label``) and any other columns. :func:`write_study` marks the Pareto
front, writes ``NAME.csv``, ``NAME.md`` and ``NAME.png`` to a results directory and
returns the Markdown section. Used by ``bench_tradeoffs.py`` and ``tests/test_bench.py``.
"""

from __future__ import annotations

import csv
import math
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from common import machine, markdown_table, save_figure

__all__ = ["Study", "pareto_front", "write_study"]


@dataclass
class Study:
    """One knob's (time, error) pairs.

    Attributes
    ----------
    name : file stem of the outputs (``thermal_chain`` …)
    title : what was varied, for the plot and the section heading
    error_label : what ``error`` is, with its unit
    rows : one dict per setting with at least ``setting`` (str), ``group`` (str: the
        series the point belongs to in the plot), ``time`` [s] and ``error``; a row
        with ``reference=True`` is the reference itself (left out of the plot and front);
        one with ``floor=True`` is also drawn as a band: the error of a run as good as the
        reference: differences of that size are noise
    repeats : repeats each time is the median of
    notes : lines printed under the table (what the reference is, caveats)
    """

    name: str
    title: str
    error_label: str
    rows: list[dict]
    repeats: int
    notes: list[str] = field(default_factory=list)


def pareto_front(times, errors) -> np.ndarray:
    """Boolean mask of the points no other point dominates (time ≤ and error ≤, one <).

    Points with a non-finite time or error are never on the front.
    """
    times = np.asarray(times, dtype=float)
    errors = np.asarray(errors, dtype=float)
    finite = np.isfinite(times) & np.isfinite(errors)
    front = finite.copy()
    for k in np.flatnonzero(finite):
        dominated = (
            finite
            & (times <= times[k])
            & (errors <= errors[k])
            & ((times < times[k]) | (errors < errors[k]))
        )
        front[k] = not dominated.any()
    return front


def _date() -> str:
    return subprocess.run(["date"], capture_output=True, text=True).stdout.strip()


def write_study(study: Study, out: Path, note: str = "") -> str:
    """Mark the front, write ``out/NAME.{csv,md,png}``; return the Markdown section."""
    out.mkdir(parents=True, exist_ok=True)
    rows = study.rows
    candidates = [r for r in rows if not r.get("reference")]
    front = pareto_front([r["time"] for r in candidates], [r["error"] for r in candidates])
    for row, on in zip(candidates, front, strict=True):
        row["pareto"] = bool(on)
    for row in rows:
        row.setdefault("pareto", False)
    keys: list[str] = []
    for row in rows:
        keys += [k for k in row if k not in keys]
    table = [{k: row.get(k, "") for k in keys} for row in rows]
    with (out / f"{study.name}.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=keys)
        writer.writeheader()
        writer.writerows(table)
    date = _date()
    where = machine(note)
    lines = [
        f"### {study.title}",
        "",
        f"{date}. Machine: {where} (shared with other agents while measured: compare rows "
        f"of one table, measured side by side). Times: medians over {study.repeats} "
        f"repeat(s). Error: {study.error_label}. `pareto` marks the front.",
        "",
        markdown_table(table),
        "",
        *[f"- {line}" for line in study.notes],
        "",
        f"Plot: `{study.name}.png`.",
        "",
    ]
    text = "\n".join(lines)
    (out / f"{study.name}.md").write_text(text)
    _plot(study, candidates, front, out / f"{study.name}.png", date, where)
    return text


def _plot(study: Study, rows: list[dict], front: np.ndarray, path: Path, date: str, where: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(7.0, 5.0))
    groups = list(dict.fromkeys(r["group"] for r in rows))
    for group in groups:
        mine = [r for r in rows if r["group"] == group and _plottable(r)]
        if not mine:
            continue
        axes.plot(
            [r["time"] for r in mine], [r["error"] for r in mine], "o-", label=group, alpha=0.8
        )
        for r in mine:
            axes.annotate(str(r["setting"]), (r["time"], r["error"]), fontsize=7,
                          xytext=(3, 3), textcoords="offset points")  # fmt: skip
    for r in rows:
        if r.get("floor") and _plottable(r):  # an error no setting can go below: a band
            axes.axhline(r["error"], color="0.5", lw=6, alpha=0.3,
                         label=f"{r['setting']}: as converged as the reference")  # fmt: skip
    on = [r for r, f in zip(rows, front, strict=True) if f and _plottable(r)]
    on.sort(key=lambda r: r["time"])
    if on:
        axes.step([r["time"] for r in on], [r["error"] for r in on], where="post", color="k",
                  lw=1.0, ls="--", label="Pareto front")  # fmt: skip
        axes.plot([r["time"] for r in on], [r["error"] for r in on], "s", mfc="none",
                  mec="k", ms=10)  # fmt: skip
    axes.set_xscale("log")
    if all(r["error"] > 0 for r in rows if _plottable(r)):
        axes.set_yscale("log")
    axes.set_xlabel("run time [s] (median)")
    axes.set_ylabel(study.error_label)
    axes.set_title(study.title, fontsize=10)
    axes.grid(True, which="both", alpha=0.3)
    axes.legend(fontsize=8)
    save_figure(figure, path, f"{date}; {where}; {study.repeats} repeat(s), medians; "
                "shared machine", fontsize=5.5)  # fmt: skip


def _plottable(row: dict) -> bool:
    return (
        all(
            isinstance(row[k], int | float) and math.isfinite(row[k]) and row[k] >= 0
            for k in ("time", "error")
        )
        and row["time"] > 0
    )
