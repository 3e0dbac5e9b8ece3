"""The records of a sweep's points and its table, results.csv (``demfem sweep``).

The one job of this module is what a sweep writes and reads back about its points: a
point's record completed with its settings and the metrics extracted from its results
(:func:`extract`), the records on disk read back for a resume, the table results.csv
(:func:`write_table`: one row per point, units in the headers, plain numbers in the cells)
and its readers (:func:`read_table`, :func:`table_units`), every file written atomically.
"""

from __future__ import annotations

import csv
import fnmatch
import io
import json
import os
import re
from pathlib import Path

from coupling.sweep_study import Study

__all__ = [
    "complete_record",
    "extract",
    "metric_unit",
    "read_records",
    "read_table",
    "table_units",
    "write_json",
    "write_table",
    "write_text",
]


def extract(results: dict, path: str):
    """The value at a dotted path (``a.b.0``: list indices allowed, negative too); None
    where the path does not lead anywhere."""
    value = results
    for part in path.split("."):
        if isinstance(value, dict) and part in value:
            value = value[part]
        elif isinstance(value, list) and _is_index(part) and -len(value) <= int(part) < len(value):
            value = value[int(part)]
        else:
            return None
    return value


def _is_index(text: str) -> bool:
    return text.lstrip("-").isdigit()


def complete_record(study: Study, record: dict) -> dict:
    """The record with the point's settings and its metrics extracted from the results."""
    point = next(p for p in study.points if p.id == record["id"])
    record = {
        "id": point.id,
        "index": point.index,
        "varied": point.varied,
        "settings": point.settings,
        **record,
    }
    results = record.get("results") or {}
    record["metrics"] = {path: extract(results, path) for path in study.metrics}
    missing = [path for path, value in record["metrics"].items() if value is None]
    if record["status"] == "done" and missing:
        record["missing_metrics"] = missing
    return record


def read_records(out: Path, study: Study) -> dict:
    """The records of this study's points already on disk (unreadable files are ignored:
    those points are computed again); metrics re-extracted, as the study may ask for new
    ones."""
    records = {}
    ids = {p.id for p in study.points}
    for file in (out / "points").glob("*.json"):
        if file.stem not in ids:
            continue
        try:
            record = json.loads(file.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            continue
        records[file.stem] = complete_record(study, record)
    return records


def write_table(study: Study, records: dict, path: Path) -> None:
    """results.csv: one row per point in the study's order (points not finished have
    status "todo").

    Columns: ``id``, ``status`` (done, failed, todo), the varied keys, the metrics,
    ``elapsed [s]`` (the point's wall time) and ``failure`` (the error of a failed point).
    Every name is unique (:func:`parse_study` refuses a metric named like another column).
    A metric's header carries its unit in brackets, ``heat.punch_heat_flow [W]``, where
    the points' results say it (:func:`metric_unit`). Cells hold plain numbers (numpy
    scalars converted, floats as their shortest round-trip text, ``nan``/``inf`` as
    such), ``true``/``false``, text, or lists and tables as JSON text; empty for a value
    the point does not have.
    """
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    units = _units(study, records)
    writer.writerow(
        [
            "id",
            "status",
            *study.varied_keys,
            *(f"{m} [{units[m]}]" if units.get(m) else m for m in study.metrics),
            "elapsed [s]",
            "failure",
        ]
    )
    for point in study.points:
        record = records.get(point.id, {})
        metrics = record.get("metrics", {})
        elapsed = record.get("elapsed")
        writer.writerow(
            [
                point.id,
                record.get("status", "todo"),
                *(_cell(point.varied[key]) for key in study.varied_keys),
                *(_cell(metrics.get(m)) for m in study.metrics),
                "" if elapsed is None else f"{elapsed:.3f}",
                record.get("error", ""),
            ]
        )
    write_text(path, buffer.getvalue())


def read_table(path: str | Path) -> list[dict]:
    """results.csv as a list of rows (strings), keyed by the column names without their
    units (``heat.punch_heat_flow``, ``elapsed``); :func:`table_units` gives the units."""
    with open(path, newline="", encoding="utf-8") as handle:
        reader = csv.reader(handle)
        header = [_UNIT.sub("", name) for name in next(reader)]
        return [dict(zip(header, row, strict=True)) for row in reader]


def table_units(path: str | Path) -> dict[str, str]:
    """The units in results.csv's header: column name -> unit (columns with one only)."""
    with open(path, newline="", encoding="utf-8") as handle:
        header = next(csv.reader(handle))
    return {
        _UNIT.sub("", name): match.group(1)
        for name in header
        if (match := _UNIT.search(name)) is not None
    }


_UNIT = re.compile(r" \[([^\]]*)\]$")


def metric_unit(results: dict, path: str) -> str | None:
    """The unit of the metric ``path`` from a point's results: their ``units`` table
    (dotted path or ``fnmatch`` pattern -> unit, as ``metrics.json`` and
    :func:`run_results` have it; the most specific pattern wins). An explanation in
    parentheses is dropped (``1 (θ errors)`` → ``1``); a compound entry (``…; …``) gives
    no unit."""
    units = results.get("units") if isinstance(results, dict) else None
    if not isinstance(units, dict):
        return None
    unit = units.get(path)
    if unit is None:
        matches = [p for p in units if fnmatch.fnmatchcase(path, p)]
        if not matches:
            return None
        unit = units[max(matches, key=lambda p: len(p.replace("*", "")))]
    if not isinstance(unit, str) or ";" in unit:
        return None
    return re.sub(r"\s*\(.*\)\s*$", "", unit).strip() or None


def _units(study: Study, records: dict) -> dict[str, str]:
    """Each metric's unit, from the first finished point that gives one."""
    units: dict[str, str] = {}
    for point in study.points:
        results = records.get(point.id, {}).get("results")
        if not results:
            continue
        for metric in study.metrics:
            if metric not in units and (unit := metric_unit(results, metric)):
                units[metric] = unit
    return units


def _cell(value) -> str:
    """A value as a CSV cell (write_table): plain numbers, never ``np.float64(…)``."""
    import numpy as np

    if isinstance(value, np.generic | np.ndarray):
        value = value.tolist()
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, list | tuple | dict):
        return json.dumps(value, default=_json_default)
    return str(value)


def write_json(path: Path, record: dict) -> None:
    write_text(path, json.dumps(record, indent=1, default=_json_default) + "\n")


def _json_default(value):
    import numpy as np

    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)


def write_text(path: Path, text: str) -> None:
    """Write through a temporary file and rename: readers never see half a file."""
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    temporary.write_text(text, encoding="utf-8")
    os.replace(temporary, path)
