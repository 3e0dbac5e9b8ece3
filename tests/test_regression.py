"""Regression baselines (coupling/regression.py, ``demfem compare --baseline``): the
reproducibility tolerance decides, the bed ensemble is reported beside it; a baseline is
refused for another case, size or overrides; a 5 % change of the conductance law fails the
committed baseline (exit 5) while the unchanged code holds it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cases import CASES_DIR
from coupling.cli import EXIT_REGRESSION, main
from coupling.regression import (
    RELATIVE_FLOOR,
    BaselineCheck,
    check_baseline,
    make_baseline,
    relevant_overrides,
)
from dem.errors import EXIT_INPUT_ERROR, InputError, RunError

FLAGSHIP = CASES_DIR / "punch_2d.toml"
BASELINE = Path(__file__).parent / "data" / "baselines" / "punch_2d_smoke.json"


def small_baseline(tmp_path, **fields) -> Path:
    entry = {"value": 1.0, "tolerance": 1e-4, "ensemble_spread": 0.3}
    baseline = {"case": "punch_2d", "smoke": True, "overrides": ["heat.duration=20"],
                "metrics": {"punch_heat.dem": entry}, **fields}  # fmt: skip
    path = tmp_path / "baseline.json"
    path.write_text(json.dumps(baseline))
    return path


def test_a_baseline_for_another_case_size_or_overrides_is_refused_naming_both(tmp_path):
    path = small_baseline(tmp_path)
    metrics = {"punch_heat": {"dem": 1.0}}
    # The same run: output settings and the mode of the run do not count; values are read
    # as the case loader reads them (20 and 20.0 are one duration).
    same = ["heat.duration=20.0", "output.vtu=false", "run.deterministic=true"]
    assert all(c.passed for c in check_baseline(metrics, path, "punch_2d", True, same))
    for case, smoke, overrides, named in (
        ("punch_3d", True, ["heat.duration=20"], "'punch_3d --smoke --set heat.duration=20'"),
        ("punch_2d", False, ["heat.duration=20"], "'punch_2d --set heat.duration=20'"),
        ("punch_2d", True, ["heat.duration=40"], "'punch_2d --smoke --set heat.duration=40'"),
        ("punch_2d", True, [], "this run 'punch_2d --smoke'"),
    ):
        with pytest.raises(InputError) as error:
            check_baseline(metrics, path, case, smoke, overrides)
        message = str(error.value)
        assert "\n" not in message
        assert "'punch_2d --smoke --set heat.duration=20'" in message and named in message
    # A baseline that does not say what it was recorded for is refused too.
    old = small_baseline(tmp_path, case=None)
    data = json.loads(old.read_text())
    del data["case"]
    old.write_text(json.dumps(data))
    with pytest.raises(InputError, match="names no 'case'"):
        check_baseline(metrics, old, "punch_2d", True, [])


def test_the_reproducibility_tolerance_decides_on_both_sides():
    ok = BaselineCheck("m", 1.00009, 1.0, 1e-4, ensemble_spread=0.5)
    above = BaselineCheck("m", 1.0002, 1.0, 1e-4, ensemble_spread=0.5)
    below = BaselineCheck("m", 0.9998, 1.0, 1e-4, ensemble_spread=0.5)  # an 'improvement'
    assert ok.passed and not above.passed and not below.passed
    # The line shows the ensemble spread beside, and a value inside it still fails.
    assert above.line().startswith("CHANGED") and "beds: ± 0.5" in above.line()
    assert relevant_overrides(["a.b=1", "output.vtu=false", "a.b=2"]) == {"a.b": 2}


def test_make_baseline_takes_the_tolerance_from_repeats_and_reports_the_ensemble():
    calls = []

    def run(overrides, deterministic):
        calls.append((tuple(overrides), deterministic))
        seeded = any(o.startswith("case.seed=") for o in overrides)
        k = len(calls)
        # Repeats of the committed bed wobble by 1e-3 (threaded) and 0 (deterministic);
        # other beds by ±0.2. A metric that never moves gets the floor.
        value = 2.0 + (0.2 * (-1) ** k if seeded else 1e-3 * (k == 2))
        return {"final": {"relative_l2": value}, "punch_heat": {"dem": 5.0}}

    baseline = make_baseline(run, "punch_2d", True, ["heat.duration=20", "output.vtu=false"],
                             [1, 2, 3], repeats=2, progress=lambda line: None, floor=1e-4)  # fmt: skip
    assert [d for _, d in calls] == [False, False, True, True, False, False, False]
    l2 = baseline["metrics"]["final.relative_l2"]
    assert l2["value"] == 2.0  # the first deterministic run's
    assert l2["tolerance"] == pytest.approx(1e-3)
    assert l2["ensemble_spread"] == pytest.approx(0.4)
    assert baseline["metrics"]["punch_heat.dem"]["tolerance"] == pytest.approx(5e-4)  # the floor
    assert baseline["overrides"] == ["heat.duration=20"] and baseline["smoke"] is True
    assert "decides nothing" in baseline["origin"]["ensemble"]
    assert "decides" in baseline["origin"]["tolerance"]
    assert baseline["failed_seeds"] == {}

    def blows_up(overrides, deterministic):
        if "case.seed=2" in overrides:
            raise RunError("blow-up in deposition at step 85")
        return {"final": {"relative_l2": 2.0}}

    # A bed of another seed that fails is listed with its error; the baseline is recorded.
    baseline = make_baseline(blows_up, "punch_2d", True, [], [1, 2, 3], progress=lambda line: None)
    assert "step 85" in baseline["failed_seeds"]["2"]
    assert len(baseline["metrics"]["final.relative_l2"]["ensemble"]) == 2


def test_the_committed_baseline_says_where_each_tolerance_comes_from():
    baseline = json.loads(BASELINE.read_text())
    assert baseline["case"] == "punch_2d" and baseline["smoke"] is True
    assert {"value", "tolerance", "ensemble"} <= baseline["origin"].keys()
    relative = [
        e["tolerance"] / abs(e["value"]) for e in baseline["metrics"].values() if e["value"]
    ]
    # Reproducibility, not the bed ensemble: well under 1 % of each value (issue 12).
    assert max(relative) < 0.01
    assert min(relative) >= RELATIVE_FLOOR * (1 - 1e-12)


def test_the_unchanged_code_holds_the_committed_baseline(smoke_comparison):
    _, result, _ = smoke_comparison  # tests/conftest.py: the committed bed, --smoke
    checks = check_baseline(result.metrics, BASELINE, "punch_2d", True, [])
    assert checks and all(c.passed for c in checks), "\n".join(c.line() for c in checks)


def test_a_five_percent_conductance_change_fails_the_baseline(tmp_path, capsys, monkeypatch):
    # The Hertz conductances scaled by 1.05 where the heat model builds its network: a 5 %
    # regression of one law, the kind of change a baseline exists to catch.
    import dem.heating

    original = dem.heating.contact_conductance
    monkeypatch.setattr(dem.heating, "contact_conductance",
                        lambda *args, **kwargs: 1.05 * original(*args, **kwargs))  # fmt: skip
    out = tmp_path / "run"
    args = ["compare", str(FLAGSHIP), "--smoke", "--out", str(out), "--set", "output.vtu=false"]
    assert main([*args, "--baseline", str(BASELINE)]) == EXIT_REGRESSION
    printed = capsys.readouterr()
    assert "CHANGED" in printed.out and "punch_heat.dem" in printed.out
    # The verdict above the list says the regression check decides, and the list says so too.
    summary, _, regression = printed.out.partition("regression against the baseline")
    assert "the regression check below decides the exit code" in summary
    assert regression.lstrip().split("\n")[0].count("decides the exit code (CHANGED)") == 1
    assert "moved from its baseline" in printed.err


def test_a_bad_baseline_file_is_refused_before_the_run(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    code = main(["compare", str(FLAGSHIP), "--out", str(tmp_path / "r"), "--baseline", str(bad)])
    assert code == EXIT_INPUT_ERROR
    assert "--baseline" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
    # A good file recorded for the smoke size, given to a full-size run: refused, no run.
    code = main(
        ["compare", str(FLAGSHIP), "--out", str(tmp_path / "r"), "--baseline", str(BASELINE)]
    )
    assert code == EXIT_INPUT_ERROR
    assert "'punch_2d --smoke'" in capsys.readouterr().err and not (tmp_path / "r").exists()


def test_ensemble_values_in_the_file_are_finite():
    for entry in json.loads(BASELINE.read_text())["metrics"].values():
        assert np.all(np.isfinite(entry["ensemble"])) and np.isfinite(entry["tolerance"])


def test_a_baseline_whose_tolerance_is_not_a_number_is_refused_before_any_run(tmp_path):
    # Issue 14, finding 8: a tolerance "big" used to fail with a ValueError after the whole
    # comparison; now the file is refused on reading, naming the file and the entry.
    import json

    from coupling.regression import read_baseline
    from dem.errors import InputError

    source = Path(__file__).parent / "data" / "baselines" / "punch_2d_smoke.json"
    baseline = json.loads(source.read_text())
    name = next(iter(baseline["metrics"]))
    baseline["metrics"][name]["tolerance"] = "big"
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(baseline))
    with pytest.raises(InputError, match=rf"metrics\.{name}\.tolerance"):
        read_baseline(bad)
