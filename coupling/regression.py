"""DEM-against-FEM regression baselines (``demfem compare CASE --baseline FILE``).

Regression asks whether the same bed and the same code still give the same comparison: a
different question from the verdict (is the continuum right?), with its own tolerance
(DESIGN.md, "When a verdict means something"). A baseline is a JSON file recorded by
``demfem baseline CASE`` and holds, for each metric of :data:`METRICS`:

* ``value``: the metric of the case as given — for the bundled punch case, from its
  committed packed state (deposition is chaotic and does not reproduce across processors,
  so the bed is part of the baseline) — in deterministic mode (``run.deterministic``);
* ``tolerance``, **which decides**: the reproducibility of that value, the spread (max −
  min) over repeated runs of the same bed, in deterministic mode (one thread) and threaded,
  never below :data:`RELATIVE_FLOOR` of the value (round-off a compiler or library update
  may move; see ``reproducibility.origin`` in the file). A metric further than that from its
  value, on either side, is a change of the code's results: a regression, or an
  improvement that needs the baseline recorded again, in a commit of its own saying why;
* ``ensemble`` and ``ensemble_spread``, **which decide nothing**: the metric over beds
  deposited from other seeds and its spread — the physical uncertainty of a comparison made
  on one bed, reported beside the check.

The file also names what it was recorded for — ``case``, ``smoke`` (the case's smoke size
or not) and ``overrides`` (the ``--set`` values, output settings left out) — and
:func:`check_baseline` refuses a run of another case, size or overrides, naming both.
"""

from __future__ import annotations

import json
import math
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dem.errors import InputError, RunError

__all__ = [
    "METRICS",
    "RELATIVE_FLOOR",
    "BaselineCheck",
    "check_baseline",
    "make_baseline",
    "metric_value",
    "read_baseline",
    "relevant_overrides",
]

#: The metrics a baseline holds (dotted paths into metrics.json): the verdict's two, the
#: other field errors, and the raw heat of both models (the most direct witness of a change
#: in either).
METRICS = (
    "coarse_grained.heated.final.relative_l2",
    "punch_heat.relative_difference",
    "punch_heat.dem",
    "punch_heat.fem",
    "final.relative_l2",
    "final.relative_linf",
    "heated.final.relative_l2",
    "coarse_grained.final.relative_l2",
    "coarse_grained.final.relative_linf",
    "regime.final.heated_particles",
)

#: Smallest reproducibility tolerance, relative to the value, when the case gives none: the
#: flagship's NSGS tolerance (mechanics.tolerance = 10⁻⁴). The contact impulses are known to
#: the solver's relative stopping tolerance only, and a round-off difference (another
#: processor, compiler or library) can move where it stops; a metric of the forces'
#: network moves by as much. Far below the 5 % change of a conductance law that
#: tests/test_regression.py must catch. ``demfem baseline`` takes the case's own
#: mechanics.tolerance.
RELATIVE_FLOOR = 1e-4

#: Overrides that change how a run is run or written, not its results: ignored when a
#: baseline's overrides are compared with a run's.
_IGNORED = ("output.", "run.deterministic", "run.progress_interval", "run.checkpoint_every")


def metric_value(metrics: dict, path: str) -> float | None:
    """The metric at a dotted path (None if absent or not a number)."""
    value = metrics
    for part in path.split("."):
        if not isinstance(value, dict) or part not in value:
            return None
        value = value[part]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value) if math.isfinite(value) else None


@dataclass(frozen=True)
class BaselineCheck:
    """One metric against its baseline: ``tolerance`` (reproducibility) decides;
    ``ensemble_spread`` (other beds) is reported beside it."""

    metric: str
    value: float | None
    baseline: float
    tolerance: float
    ensemble_spread: float | None = None

    @property
    def passed(self) -> bool:
        return self.value is not None and abs(self.value - self.baseline) <= self.tolerance

    def line(self) -> str:
        value = "missing" if self.value is None else f"{self.value:.6g}"
        status = "ok" if self.passed else "CHANGED"
        spread = "" if self.ensemble_spread is None else f"   (beds: ± {self.ensemble_spread:.3g})"
        return (
            f"{status:<8} {self.metric:<42} {value:>12}  baseline {self.baseline:.6g}"
            f" ± {self.tolerance:.2g}{spread}"
        )


def read_baseline(path: Path) -> dict:
    """The baseline file, its layout checked (InputError naming what is wrong)."""
    try:
        baseline = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputError("--baseline", str(path), "no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InputError("--baseline", str(path), f"is not a readable baseline ({error})") from None
    entries = baseline.get("metrics") if isinstance(baseline, dict) else None
    if not isinstance(entries, dict) or not entries:
        raise InputError("--baseline", str(path), "holds no 'metrics' table")
    for name, entry in entries.items():
        if not (isinstance(entry, dict) and {"value", "tolerance"} <= entry.keys()):
            raise InputError(f"--baseline metrics.{name}", entry, "needs 'value' and 'tolerance'")
        for key in ("value", "tolerance"):  # numbers, before the comparison runs (issue 14)
            number = entry[key]
            if (
                isinstance(number, bool)
                or not isinstance(number, (int, float))
                or not (math.isfinite(number) and (key == "value" or number >= 0))
            ):
                raise InputError(
                    f"{path}:metrics.{name}.{key}", number,
                    "must be a finite number" + (" ≥ 0" if key == "tolerance" else ""),
                )  # fmt: skip
    for key in ("case", "smoke", "overrides"):
        if key not in baseline:
            raise InputError(
                "--baseline", str(path),
                f"names no '{key}' (recorded before baselines said what they were recorded "
                "for): record it again with demfem baseline",
            )  # fmt: skip
    return baseline


def relevant_overrides(overrides: Sequence[str]) -> dict[str, object]:
    """``--set`` overrides as {key: value} (the last of a key wins; values read as TOML as
    the case loader does), without those that change no result (:data:`_IGNORED`)."""
    table: dict[str, object] = {}
    for override in overrides:
        key, _, text = override.partition("=")
        key = key.strip()
        if key.startswith(_IGNORED):
            continue
        try:
            table[key] = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            table[key] = text.strip()
    return table


def _describe(case: str, smoke: bool, overrides: dict) -> str:
    sets = "".join(f" --set {k}={v}" for k, v in sorted(overrides.items()))
    return f"'{case}{' --smoke' if smoke else ''}{sets}'"


def check_baseline(
    metrics: dict,
    path: Path,
    case_name: str | None = None,
    smoke: bool | None = None,
    overrides: Sequence[str] = (),
) -> list[BaselineCheck]:
    """Every metric of the baseline file against the comparison's ``metrics``.

    Parameters
    ----------
    metrics : the comparison's
    path : the baseline file
    case_name, smoke, overrides : what was run (the case's name, ``--smoke``, the ``--set``
        values); None skips that comparison (a caller that checks metrics of its own)

    Raises
    ------
    InputError
        the baseline was recorded for another case, size or overrides (one line naming both).
    """
    baseline = read_baseline(path)
    recorded = relevant_overrides(baseline["overrides"])
    if case_name is not None:
        given = relevant_overrides(overrides)
        mine = (case_name, bool(smoke), given)
        theirs = (baseline["case"], bool(baseline["smoke"]), recorded)
        if mine != theirs:
            raise InputError(
                "--baseline", str(path),
                f"was recorded for {_describe(*theirs)}, not for this run {_describe(*mine)}",
            )  # fmt: skip
    return [
        BaselineCheck(
            name,
            metric_value(metrics, name),
            float(e["value"]),
            float(e["tolerance"]),
            e.get("ensemble_spread"),
        )  # fmt: skip
        for name, e in baseline["metrics"].items()
    ]


def make_baseline(
    run: Callable[[Sequence[str], bool], dict],
    case_name: str,
    smoke: bool,
    overrides: Sequence[str],
    seeds: Sequence[int],
    repeats: int = 2,
    progress: Callable[[str], None] = print,
    floor: float = RELATIVE_FLOOR,
) -> dict:
    """Record a baseline: ``run(overrides, deterministic)`` runs a comparison and returns
    its metrics.

    The values come from the case with ``overrides`` in deterministic mode; the tolerances
    from ``repeats`` runs of it threaded and ``repeats`` deterministic (the reference one
    included); the ensemble from the same with ``particles.initial=loose`` and
    ``case.seed=s`` for each seed (a bed deposited anew; a seed whose run fails is listed
    in ``failed_seeds`` with its error). ``floor`` is the smallest
    tolerance relative to the value (:data:`RELATIVE_FLOOR`).
    """
    if repeats < 2:
        raise InputError("--repeats", repeats, "needs at least 2 runs for a spread")
    if seeds and len(seeds) < 2:
        raise InputError("--seeds", len(seeds), "needs at least 2 seeds for a spread (or none)")
    started = time.perf_counter()

    def timed(label: str, extra: Sequence[str], deterministic: bool) -> dict:
        metrics = run([*overrides, *extra], deterministic)
        progress(f"baseline: {label} done ({time.perf_counter() - started:.0f} s)")
        return metrics

    threaded = [timed(f"threaded run {k + 1}/{repeats}", [], False) for k in range(repeats)]
    exact = [timed(f"deterministic run {k + 1}/{repeats}", [], True) for k in range(repeats)]
    ensemble, failed = [], {}
    for seed in seeds:
        # A bed of another seed that does not make it to a comparison (a deposition that
        # blows up) is recorded as such: the ensemble is reported, it decides nothing.
        try:
            ensemble.append(
                timed(f"seed {seed}", ["particles.initial=loose", f"case.seed={seed}"], False)
            )
        except (RunError, InputError) as error:
            failed[str(seed)] = str(error)
            progress(f"baseline: seed {seed} failed ({error})")
    reference = exact[0]
    entries = {}
    spreads = []
    for name in METRICS:
        value = metric_value(reference, name)
        repeated = [metric_value(m, name) for m in (*exact, *threaded)]
        if value is None or any(v is None for v in repeated):
            continue
        spread = float(np.ptp(repeated))
        spreads.append(spread / abs(value) if value else spread)
        beds = [v for v in (metric_value(m, name) for m in ensemble) if v is not None]
        entries[name] = {
            "value": value,
            "tolerance": max(spread, floor * abs(value), 1e-300),
            "repeats": repeated,
            "reproducibility_spread": spread,
            "ensemble": beds,
            "ensemble_spread": float(np.ptp(beds)) if len(beds) >= 2 else None,
        }
    return {
        "case": case_name,
        "smoke": bool(smoke),
        "overrides": [o for o in overrides if not o.strip().startswith(_IGNORED)],
        "recorded": time.strftime("%Y-%m-%d"),
        "origin": {
            "value": "the comparison of the case with these overrides from its committed bed, "
            "in deterministic mode (run.deterministic = true: one thread)",
            "tolerance": f"decides: the reproducibility of the value, max - min over {repeats} "
            f"deterministic and {repeats} threaded runs of the same bed (repeats), at least "
            f"{floor:g} of the value (the case's NSGS tolerance mechanics.tolerance: the "
            "contact impulses are converged to that relative precision only, so a round-off "
            "difference can move them by as much, coupling/regression.py); the "
            "largest relative spread measured was "
            f"{max(spreads) if spreads else 0.0:.3g}",
            "ensemble": "decides nothing: the metric over beds deposited from the listed seeds "
            "(particles.initial = loose), and its spread: the physical uncertainty of a "
            "comparison made on one bed",
        },
        "reproducibility": {
            "deterministic_runs": repeats,
            "threaded_runs": repeats,
            "relative_floor": floor,
            "largest_relative_spread": max(spreads) if spreads else 0.0,
        },  # fmt: skip
        "seeds": list(seeds),
        "failed_seeds": failed,
        "metrics": entries,
    }
