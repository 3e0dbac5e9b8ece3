"""DEM-against-FEM regression baselines (``demfem compare CASE --baseline FILE``).

A baseline is a JSON file recorded once, by ``demfem baseline CASE``, from a comparison that
has been checked against the analytic and verification tests:

* ``value``: each error metric of the comparison of the case as given (for the bundled
  punch case, from its committed packed state — deposition is chaotic and does not
  reproduce across processors, so the bed is part of the baseline);
* ``tolerance``: the spread of that metric (largest minus smallest) over an ensemble of the
  same case on beds deposited from other seeds: how much the metric moves between equally
  valid packings. A change of the code that moves a metric by more than that is not the
  packing's doing.

A comparison passes when every metric is at most its baseline value plus its tolerance (the
metrics are errors: smaller is better; a metric far *below* its baseline is reported as an
improvement, a hint to record the baseline again — in a commit of its own that says why).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dem.errors import InputError

__all__ = ["METRICS", "BaselineCheck", "check_baseline", "make_baseline", "metric_value"]

#: The metrics a baseline holds (dotted paths into metrics.json); all are errors.
METRICS = (
    "final.relative_l2",
    "final.relative_linf",
    "final.mean_absolute",
    "coarse_grained.final.relative_l2",
    "coarse_grained.final.relative_linf",
    "coarse_grained.final.mean_absolute",
    "punch_heat.relative_difference",
)


def metric_value(metrics: dict, path: str) -> float | None:
    """The metric at a dotted path (None if absent or not a number)."""
    value = metrics
    for part in path.split("."):
        if not isinstance(value, dict) or part not in value:
            return None
        value = value[part]
    return float(value) if isinstance(value, (int, float)) and math.isfinite(value) else None


@dataclass(frozen=True)
class BaselineCheck:
    """One metric against its baseline."""

    metric: str
    value: float | None
    baseline: float
    tolerance: float

    @property
    def passed(self) -> bool:
        return self.value is not None and self.value <= self.baseline + self.tolerance

    @property
    def improved(self) -> bool:
        return self.value is not None and self.value < self.baseline - self.tolerance

    def line(self) -> str:
        value = "missing" if self.value is None else f"{self.value:.4g}"
        status = "FAIL" if not self.passed else "better" if self.improved else "ok"
        return (
            f"{status:<6} {self.metric:<36} {value:>10}  baseline {self.baseline:.4g}"
            f" ± {self.tolerance:.3g}"
        )


def read_baseline(path: Path) -> dict:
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
    return baseline


def check_baseline(metrics: dict, path: Path) -> list[BaselineCheck]:
    """Every metric of the baseline file against the comparison's ``metrics``."""
    baseline = read_baseline(path)
    return [
        BaselineCheck(name, metric_value(metrics, name), float(e["value"]), float(e["tolerance"]))
        for name, e in baseline["metrics"].items()
    ]


def make_baseline(
    run: Callable[[Sequence[str]], dict],
    case_name: str,
    overrides: Sequence[str],
    seeds: Sequence[int],
    progress: Callable[[str], None] = print,
) -> dict:
    """Record a baseline: ``run(overrides)`` runs a comparison and returns its metrics.

    The values come from the case with ``overrides``; the tolerances from the same with
    ``particles.initial=loose`` and ``case.seed=s`` for each seed (a bed deposited anew).
    """
    if len(seeds) < 2:
        raise InputError("--seeds", len(seeds), "needs at least 2 seeds for a spread")
    started = time.perf_counter()
    reference = run(list(overrides))
    progress(f"baseline: reference run done in {time.perf_counter() - started:.0f} s")
    ensemble = []
    for k, seed in enumerate(seeds):
        ensemble.append(run([*overrides, "particles.initial=loose", f"case.seed={seed}"]))
        progress(
            f"baseline: seed {seed} done ({k + 1}/{len(seeds)}, "
            f"{time.perf_counter() - started:.0f} s)"
        )
    entries = {}
    for name in METRICS:
        value = metric_value(reference, name)
        values = [metric_value(m, name) for m in ensemble]
        values = [v for v in values if v is not None]
        if value is None or len(values) < 2:
            continue
        entries[name] = {
            "value": value,
            "tolerance": float(np.ptp(values)),
            "ensemble": values,
        }
    return {
        "case": case_name,
        "overrides": list(overrides),
        "seeds": list(seeds),
        "origin": (
            "value: the comparison of the case with these overrides; tolerance: the spread "
            "(max - min) of the metric over beds deposited from the listed seeds "
            "(coupling/regression.py)"
        ),
        "recorded": time.strftime("%Y-%m-%d"),
        "metrics": entries,
    }
