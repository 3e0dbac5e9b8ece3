"""Study files: read and validate a study TOML into its points (``demfem sweep``).

The one job of this module is to turn a study file (format in :mod:`coupling.sweep` and
docs/studies.md) into a :class:`Study`: its sections and keys checked, its lists and grids
expanded into the :class:`Point` s of a product (or a zip), each point named by a stable
hash (:func:`point_id`), the grid's size checked against the memory budget
(:func:`cases.budget.check_count`) before any point is built, and every point's case
overrides validated by loading the case once (:func:`point_case`). Nothing here runs a
point: that is :mod:`coupling.sweep_point`.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import itertools
import json
import math
import re
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

from cases.errors import InputError

__all__ = [
    "KINDS",
    "POINT_BYTES",
    "Point",
    "Study",
    "load_study",
    "parse_study",
    "point_case",
    "point_id",
    "resolve_function",
]

#: What a point runs.
KINDS = ("run", "compare", "function")
_STUDY_KEYS = {"name", "description", "case", "smoke", "kind", "function", "combine", "metrics"}
_SECTIONS = {"study", "fixed", "parameters", "zip"}
_GRID_KEYS = {"start", "stop", "num", "spacing"}
#: Columns of results.csv besides the varied keys and the metrics (write_table).
_COLUMNS = ("id", "status", "elapsed", "failure")


@dataclass(frozen=True)
class Point:
    """One point of a study: ``index`` in the study's order, ``varied`` the values of the
    varied keys, ``settings`` those and the fixed ones (key → TOML value)."""

    id: str
    index: int
    varied: dict
    settings: dict

    def overrides(self) -> list[str]:
        """The settings as ``key=value`` overrides (the value as TOML)."""
        return [f"{key}={_toml_value(value)}" for key, value in self.settings.items()]

    def label(self) -> str:
        return ", ".join(f"{key}={_short(value)}" for key, value in self.varied.items())


@dataclass(frozen=True)
class Study:
    """A validated study file (module docstring)."""

    name: str
    description: str
    source: Path
    kind: str
    case: Path | None
    smoke: bool
    function: str | None
    metrics: tuple[str, ...]
    varied_keys: tuple[str, ...]
    points: tuple[Point, ...]
    text: str


def load_study(path: str | Path, *, check_cases: bool = True) -> Study:
    """Read and validate a study file; every point's case is loaded once to check it
    (``check_cases``).

    Raises
    ------
    InputError
        unreadable file, bad TOML, unknown section or key, a missing or ill-typed entry,
        a grid or zip of the wrong shape, or a case override the case refuses (the
        :class:`~dem.errors.InputError` of :func:`cases.load_case`, naming the case key).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(str(path), "", f"cannot read the study file ({error})") from None
    return parse_study(text, path, check_cases=check_cases)


def parse_study(text: str, path: str | Path, *, check_cases: bool = True) -> Study:
    """Validate a study given as TOML text; ``path`` is where it came from (relative case
    and function paths start from its folder). See :func:`load_study`."""
    path = Path(path)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise InputError(str(path), "", f"not valid TOML ({error})") from None
    for section in raw:
        if section not in _SECTIONS:
            raise InputError(
                _spelled(section), raw[section], f"unknown section; expected {sorted(_SECTIONS)}"
            )
    study = raw.get("study")
    if not isinstance(study, dict):
        raise InputError("study", study, "a [study] table is required")
    for key in study:
        if key not in _STUDY_KEYS:
            raise InputError(
                f"study.{_spelled(key)}", study[key], f"unknown key; expected {sorted(_STUDY_KEYS)}"
            )
    name = _string(study, "name", required=True)
    _check_name(name)
    kind = _string(study, "kind", required=True)
    if kind not in KINDS:
        raise InputError("study.kind", kind, f"must be one of {list(KINDS)}")
    function = _string(study, "function")
    if kind == "function" and not function:
        raise InputError(
            "study.function", function, "kind = 'function' needs module:name or file.py:name"
        )
    if function and ":" not in function:
        raise InputError("study.function", function, "expected module:name or file.py:name")
    if kind != "function" and function:
        raise InputError("study.function", function, f"only for kind = 'function', not {kind!r}")
    case_name = _string(study, "case")
    if kind != "function" and not case_name:
        raise InputError("study.case", case_name, f"kind = {kind!r} needs a case")
    case = _case_file(case_name, path) if case_name else None
    smoke = study.get("smoke", False)
    if not isinstance(smoke, bool):
        raise InputError("study.smoke", smoke, "must be true or false")
    combine = _string(study, "combine") or "product"
    if combine not in ("product", "zip"):
        raise InputError("study.combine", combine, "must be 'product' or 'zip'")
    metrics = study.get("metrics")
    if not (
        isinstance(metrics, list) and metrics and all(isinstance(m, str) and m for m in metrics)
    ):
        raise InputError("study.metrics", metrics, "a non-empty list of dotted paths")
    tables = {section: _table(raw, section) for section in ("fixed", "parameters", "zip")}
    seen: dict[str, str] = {}
    for section, table in tables.items():
        for key in table:
            _check_key(section, key)
            if key in seen:
                raise InputError(f"{section}.{key}", table[key], f"also set in [{seen[key]}]")
            seen[key] = section
    _check_columns(metrics, [*tables["parameters"], *tables["zip"]])
    # The grid's size before any of it is built: a num of 1e9 is refused in one line, not
    # a MemoryError after minutes of building lists (issue 14, finding 6).
    _check_size(tables["parameters"], combine, tables["zip"])
    fixed = tables["fixed"]
    parameters = {
        key: _values(f"parameters.{key}", value) for key, value in tables["parameters"].items()
    }
    zipped = {key: _values(f"zip.{key}", value) for key, value in tables["zip"].items()}
    factors = _factors(parameters, combine, "parameters") + _factors(zipped, "zip", "zip")
    varied_keys = tuple([*parameters, *zipped])
    points = []
    for index, combination in enumerate(itertools.product(*factors)):
        varied = {key: value for factor in combination for key, value in factor.items()}
        settings = {**fixed, **varied}
        identity = {
            "kind": kind,
            "case": case_name,
            "smoke": smoke,
            "function": function,
            "settings": settings,
        }
        points.append(Point(point_id(identity), index, varied, settings))
    if len({p.id for p in points}) != len(points):
        raise InputError("parameters", varied_keys, "two points have the same settings")
    result = Study(
        name,
        _string(study, "description") or "",
        path.resolve(),
        kind,
        case,
        smoke,
        function,
        tuple(metrics),
        varied_keys,
        tuple(points),
        text,
    )
    for point in points if check_cases else ():  # every override checked before anything runs
        point_case(result, point)
    if kind == "function":
        resolve_function(function, result.source.parent)
    return result


def _check_columns(metrics: list[str], varied: list[str]) -> None:
    """Every column of results.csv has its own name (the table's readers key by name)."""
    taken = {name: "a column of results.csv" for name in _COLUMNS}
    taken.update({key: "a varied key" for key in varied})
    seen: set[str] = set()
    for metric in metrics:
        if metric in seen:
            raise InputError("study.metrics", metric, "is listed twice")
        if metric in taken:
            raise InputError(
                "study.metrics", metric, f"is also {taken[metric]}: a column needs its own name"
            )
        seen.add(metric)


#: Bytes a point of a study costs the sweep process, for the size check before a grid is
#: built (:func:`cases.budget.check_count`): measured 0.6 KiB for a Point with its settings
#: (tracemalloc, 30 000 points of three keys), plus its record, its row of results.csv
#: and, on Dask, its task and future in the scheduler: a rounded upper estimate.
POINT_BYTES = 4096
#: A key of [fixed], [parameters] or [zip]: a case key (dotted) or a function's argument.
_KEY = re.compile(r"[A-Za-z0-9_-]+(\.[A-Za-z0-9_-]+)*")
#: Longest study name (it is a folder name).
_NAME_LENGTH = 128


def _spelled(key: str) -> str:
    """A key as TOML spells it: bare when it can be, else quoted with escapes (so that a
    message naming it stays on one line)."""
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else json.dumps(key)


def _check_name(name: str) -> None:
    """The study's name becomes a folder (runs/sweeps/NAME): one plain component, by the
    rule of a case's name (:func:`cases.names.check_name`), and one that prints on one
    line and fits a file system's name."""
    from cases.names import check_name

    check_name("study.name", name)
    if len(name) > _NAME_LENGTH or name != name.strip() or not name.isprintable():
        raise InputError(
            "study.name", name,
            f"must be printable, with no space at either end, and at most {_NAME_LENGTH} "
            "characters (it names a folder)",
        )  # fmt: skip


def _check_key(section: str, key: str) -> None:
    if not _KEY.fullmatch(key):
        raise InputError(
            f"{section}.{_spelled(key)}", key,
            "not a key: a case key (section.key) or a function's argument name, of letters, "
            "digits, '_' and '-'",
        )  # fmt: skip


def _check_size(parameters: dict, combine: str, zipped: dict) -> None:
    """Refuse a grid whose points cannot fit in memory, from the sizes of its lists and
    grids (each checked first) without building it."""
    from cases.budget import check_count

    sizes = {f"parameters.{k}": (_size(f"parameters.{k}", v), v) for k, v in parameters.items()}
    zip_sizes = {f"zip.{k}": (_size(f"zip.{k}", v), v) for k, v in zipped.items()}
    factors = []
    for section, table, how in (("parameters", sizes, combine), ("zip", zip_sizes, "zip")):
        if not table:
            continue
        if how == "product":
            factors += [(where, size, value) for where, (size, value) in table.items()]
            continue
        lengths = {where.partition(".")[2]: size for where, (size, _) in table.items()}
        if len(set(lengths.values())) != 1:
            raise InputError(section, lengths, "zipped lists must have the same length")
        where, (size, value) = next(iter(table.items()))
        factors.append((where, size, value))
    if not factors:
        return
    count = math.prod(size for _, size, _ in factors)
    where, _, value = max(factors, key=lambda factor: factor[1])
    # An integer beyond a float's range (twenty grids of 2⁶³ points) is infinitely many.
    check_count(where, value, float(count) if count < 1e300 else math.inf, POINT_BYTES,
                "grid points")  # fmt: skip


def point_id(identity: dict) -> str:
    """Stable name of a point: the first 12 hex digits of the SHA-256 of its canonical JSON
    (sorted keys, no spaces), the same on every machine and Python version. A TOML date or
    time is its ISO text."""
    canonical = json.dumps(
        identity, sort_keys=True, separators=(",", ":"), ensure_ascii=True, default=_iso
    )
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()[:12]


def point_case(study: Study, point: Point):
    """The point's case (the study's case with the smoke and the dotted settings applied),
    or None for a function study without a case."""
    if study.case is None:
        return None
    from cases import load_case

    overrides = [o for o in point.overrides() if "." in o.partition("=")[0]]
    if study.smoke:
        overrides = [*load_case(study.case).case.smoke, *overrides]
    return load_case(study.case, overrides)


def _string(table: dict, key: str, required: bool = False) -> str | None:
    value = table.get(key)
    if value is None and not required:
        return None
    if not isinstance(value, str):
        raise InputError(f"study.{key}", value, "must be a string")
    return value


def _table(raw: dict, section: str) -> dict:
    value = raw.get(section, {})
    if not isinstance(value, dict):
        raise InputError(section, value, "must be a table")
    return value


def _case_file(name: str, study_path: Path) -> Path:
    from cases import case_path

    relative = study_path.parent / name
    path = relative if relative.exists() else case_path(name)
    if not path.exists():
        raise InputError("study.case", name, "no such case file or bundled case (demfem list)")
    return path.resolve()


def _size(where: str, value) -> int:
    """The number of values of a list or a grid (validated: :func:`_values`), without
    building the grid."""
    if isinstance(value, list):
        if not value:
            raise InputError(where, value, "an empty list of values")
        return len(value)
    return _grid(where, value)[2]


def _grid(where: str, value) -> tuple[float, float, int, str]:
    """A grid's start, stop, num and spacing, validated."""
    if isinstance(value, dict):
        unknown = set(value) - _GRID_KEYS
        if unknown:
            raise InputError(
                where, value, f"unknown grid keys {sorted(unknown)}; expected {sorted(_GRID_KEYS)}"
            )
        start, stop, num = value.get("start"), value.get("stop"), value.get("num")
        spacing = value.get("spacing", "linear")
        if not all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for v in (start, stop)
        ):
            raise InputError(where, value, "a grid needs finite numbers start and stop")
        if not (isinstance(num, int) and not isinstance(num, bool) and num >= 1):
            raise InputError(where, value, "a grid needs an integer num >= 1")
        if spacing not in ("linear", "log"):
            raise InputError(where, spacing, "spacing must be 'linear' or 'log'")
        if spacing == "log" and not (start > 0 and stop > 0):
            raise InputError(where, value, "a log grid needs start and stop > 0")
        return start, stop, num, spacing
    raise InputError(where, value, "must be a list of values or a grid {start, stop, num}")


def _values(where: str, value) -> list:
    """A list as given, or a grid {start, stop, num, spacing = "linear" | "log"}."""
    if isinstance(value, list):
        if not value:
            raise InputError(where, value, "an empty list of values")
        return value
    if isinstance(value, dict):
        start, stop, num, spacing = _grid(where, value)
        if num == 1:
            return [float(start)]
        if spacing == "linear":
            grid = [start + (stop - start) * k / (num - 1) for k in range(num)]
        else:
            ratio = math.log(stop / start)
            grid = [start * math.exp(ratio * k / (num - 1)) for k in range(num)]
        # 12 significant digits: 1.0, not 1.0000000000000002, in the table and the ids.
        return [float(f"{value:.12g}") for value in grid]
    raise InputError(where, value, "must be a list of values or a grid {start, stop, num}")


def _factors(table: dict[str, list], combine: str, section: str) -> list[list[dict]]:
    """The axes of the product: one per key, or one for all keys zipped."""
    if not table:
        return []
    if combine == "product":
        return [[{key: value} for value in values] for key, values in table.items()]
    lengths = {key: len(values) for key, values in table.items()}
    if len(set(lengths.values())) != 1:
        raise InputError(section, lengths, "zipped lists must have the same length")
    keys = list(table)
    return [[dict(zip(keys, row, strict=True)) for row in zip(*table.values(), strict=True)]]


def _toml_value(value) -> str:
    """A value as inline TOML, on one line (the text of a ``--set`` override)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, int | str):
        # JSON's string escapes are TOML's basic-string escapes.
        return json.dumps(value, ensure_ascii=False) if isinstance(value, str) else str(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        items = (
            f"{json.dumps(k, ensure_ascii=False)} = {_toml_value(v)}" for k, v in value.items()
        )
        return "{" + ", ".join(items) + "}"
    return value.isoformat()  # a TOML date, time or date-time


def _iso(value) -> str:
    """A TOML date or time in JSON: its ISO text."""
    if hasattr(value, "isoformat"):
        return value.isoformat()
    raise TypeError(f"{type(value).__name__} is not a TOML value")


def _short(value) -> str:
    text = json.dumps(value, default=_iso) if not isinstance(value, str) else value
    return text if len(text) <= 24 else text[:21] + "..."


def resolve_function(spec: str, base: Path):
    """``module:name`` or ``file.py:name`` (a path from the study file's folder)."""
    target, _, name = spec.rpartition(":")
    if target.endswith(".py"):
        file = (base / target).resolve()
        if not file.exists():
            raise InputError("study.function", spec, f"no file {file}")
        module_name = f"_demfem_study_{hashlib.sha256(str(file).encode()).hexdigest()[:8]}"
        module = sys.modules.get(module_name)
        if module is None:
            loader = importlib.util.spec_from_file_location(module_name, file)
            module = importlib.util.module_from_spec(loader)
            loader.loader.exec_module(module)
            sys.modules[module_name] = module
    else:
        try:
            module = importlib.import_module(target)
        except ImportError as error:
            raise InputError("study.function", spec, f"cannot import {target} ({error})") from None
    function = getattr(module, name, None)
    if not callable(function):
        raise InputError("study.function", spec, f"{target} has no function {name}")
    return function
