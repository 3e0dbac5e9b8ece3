"""A fuzzer of study files: malformed studies end in a study or one line naming the field.

A valid study (a cheap study function, ``points.py:anything``, in the test's folder) is
damaged one to three ways at a time — a study key given a random type or an edge value,
an unknown section or key, an empty list, a grid with NaN, ±inf, a huge or negative
``num`` or a bad ``spacing``, zipped lists of different lengths, a bad study name (a
separator, ``..``, an absolute path, a control character, empty), a bad case reference (no
such file, a folder, a study given as a case, a garbage TOML, an absolute path), keys that
are not keys — and written as TOML (or, now and then, as broken text or bytes that are not
UTF-8). Each is given to :func:`coupling.sweep.load_study` and to ``demfem sweep`` in
process (:func:`coupling.cli.main`, one worker, at most two points). Every outcome must be
a study (exit 0) or an :class:`~cases.errors.InputError` whose message is one line that
starts with the field it names (exit 3, one line on stderr) — never another exception, a
traceback, a hang or a grid built before its size was checked; and the two must agree.

The default run draws a small derandomized budget (the same examples every run, a few
seconds); ``-m slow`` a large one that explores anew. Counts go to ``FUZZ_COUNTS_STUDIES``
(a JSON file) when that variable is set.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
from collections import Counter

import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cases import CASES_DIR
from cases.errors import InputError
from coupling.cli import main
from coupling.sweep import load_study

POINTS = '''
def anything(settings, case, out):
    """A point that accepts any settings: the fuzzer tests the study file, not a point."""
    return {"value": 1.0, "units": {"value": "1"}}
'''
#: The study the damages start from: valid, two points, no case.
BASE = {
    "study": {
        "name": "fuzzed",
        "kind": "function",
        "function": "points.py:anything",
        "metrics": ["value"],
    },
    "fixed": {"scale": 2.0},
    "parameters": {"x": [1, 2]},
}
STUDY_KEYS = ["name", "description", "case", "smoke", "kind", "function", "combine",
              "metrics", "colour", ""]  # fmt: skip
EDGE = [0, -1, 1, -0.0, math.nan, math.inf, -math.inf, 1e300, 1e-300, 2**63 - 1, 10**9,
        10**12, 0.5, True, False, "", "3", "log", "linear", "product", "zip", "run",
        "compare", "function"]  # fmt: skip
NAMES = ["", ".", "..", "../escaped", "/tmp/absolute", "a/b", "a\\b", ".hidden", " padded ",
         "tab\there", "new\nline", "nul\x00", "é\u00ff", "x" * 200, "ok_name"]  # fmt: skip
KEYS = ["x", "y", "case.seed", "heat.conductance", "particles.count", "a b", "", "x\ny",
        "../x", "é", "scale", "status", "value", "heat.", ".x", "output.vtu"]  # fmt: skip
CASES = ["punch_2d", "two_spheres", "no_such_case", "", ".", "/", "..", "/etc/hostname",
         "study.toml", "garbage.toml", "folder", "studies/biot.toml", "punch_2d.toml",
         str(CASES_DIR / "punch_2d.toml"), str(CASES_DIR / "studies" / "biot.toml")]  # fmt: skip

scalars = st.one_of(
    st.sampled_from(EDGE),
    st.dates(),  # TOML has dates and times: JSON has not
    st.times(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(NAMES),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=3), st.dictionaries(st.sampled_from("abxy"), inner, max_size=2)
    ),
    max_leaves=5,
)
grids = st.fixed_dictionaries(
    {},
    optional={
        "start": scalars,
        "stop": scalars,
        "num": st.sampled_from([0, 1, 2, 3, -1, 10**9, 10**12, 2**63 - 1, 1.5, True, "3"]),
        "spacing": st.sampled_from(["linear", "log", "cubic", 1]),
        "step": scalars,
    },
)
#: A parameter's value: a list (empty, or of random values), a grid, or not a list.
axis = st.one_of(st.lists(scalars, max_size=3), grids, values)


def damages():
    """One damage: a function of the study's tables (changed in place)."""
    return st.one_of(
        st.tuples(st.just("study key"), st.sampled_from(STUDY_KEYS), values),
        st.tuples(st.just("name"), st.sampled_from(NAMES), st.none()),
        st.tuples(st.just("case"), st.sampled_from(CASES), st.booleans()),
        st.tuples(st.just("parameter"), st.sampled_from(KEYS), axis),
        st.tuples(st.just("zip"), st.sampled_from(KEYS), axis),
        st.tuples(st.just("fixed"), st.sampled_from(KEYS), values),
        st.tuples(st.just("section"), st.sampled_from(["extra", "fixed", "zip", "study"]), values),
        st.tuples(
            st.just("metrics"), st.sampled_from(["value", "x", "status", "", "a.0"]), st.booleans()
        ),  # fmt: skip
        st.tuples(st.just("text"), st.sampled_from(["truncate", "bytes", "empty"]), st.none()),
        # Many grids of huge num: a count beyond a float's range.
        st.tuples(st.just("many"), st.integers(2, 25), st.just(2**63 - 1)),
        st.tuples(st.just("many"), st.integers(2, 4), st.just(3)),  # at most 81 points
    )


def apply(tables: dict, damage) -> str | bytes | None:
    """Damage ``tables``; returns the file's content instead when the damage is to text."""
    what, key, value = damage
    study = tables.get("study")
    section = {"parameter": "parameters", "zip": "zip", "fixed": "fixed"}.get(what)
    if section is not None and not isinstance(tables.setdefault(section, {}), dict):
        return None  # an earlier damage made the table a scalar: nothing to damage in it
    if what in ("study key", "name", "case", "metrics") and not isinstance(study, dict):
        return None
    if what == "study key":
        study[key] = value
    elif what == "name":
        study["name"] = key
    elif what == "case":
        study["case"] = key
        study["smoke"] = value
    elif section is not None:
        tables[section][key] = value
    elif what == "section":
        tables[key] = value
    elif what == "metrics":
        metrics = study.get("metrics")
        study["metrics"] = [*metrics, key] if value and isinstance(metrics, list) else [key]
    elif what == "many" and isinstance(tables.setdefault("parameters", {}), dict):
        for k in range(key):
            tables["parameters"][f"g{k}"] = {"start": 0, "stop": 1, "num": value}
    elif what == "text":
        text = toml_text(tables) or ""
        return {"truncate": text[: len(text) // 2], "bytes": text.encode() + b"\xff\xfe",
                "empty": ""}[key]  # fmt: skip
    return None


def toml_text(tables: dict) -> str | None:
    """The tables as TOML, or None when TOML cannot say them (a value that is not a table
    where a table must be is written by hand as ``key = value``)."""
    try:
        return tomli_w.dumps(tables)
    except (TypeError, ValueError):
        # A section given a scalar: ``extra = 1`` at the top level is a key, not a section.
        scalars_first = {k: v for k, v in tables.items() if not isinstance(v, dict)}
        rest = {k: v for k, v in tables.items() if isinstance(v, dict)}
        try:
            return tomli_w.dumps({**scalars_first, **rest})
        except (TypeError, ValueError):
            return None


COUNTS: Counter = Counter()


def folder(tmp_path_factory):
    """The test's folder: the study function, a garbage case, a folder, the bundled studies
    reachable as studies/ (a study given as a case)."""
    base = tmp_path_factory.mktemp("fuzz-study")
    (base / "points.py").write_text(POINTS)
    (base / "garbage.toml").write_text("[case\nname = \n")
    (base / "folder").mkdir()
    (base / "studies").symlink_to(CASES_DIR / "studies")
    return base


def refused_in_one_line(error: InputError) -> None:
    message = str(error)
    assert error.field and "\n" not in message and "\r" not in message, repr(message)
    assert message.startswith(str(error.field)), repr(message)


def check(data, tmp_path_factory) -> None:
    base = folder(tmp_path_factory)
    tables = json.loads(json.dumps(BASE))
    content = None
    for damage in data.draw(st.lists(damages(), min_size=1, max_size=3)):
        content = apply(tables, damage) if content is None else content
    if content is None:
        content = toml_text(tables)
        if content is None:
            COUNTS["not writable as TOML"] += 1
            return
    path = base / "study.toml"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding="utf-8")
    try:
        study = load_study(path)
        accepted = True
        COUNTS["loaded"] += 1
    except InputError as error:
        refused_in_one_line(error)
        accepted = False
        COUNTS["refused"] += 1
    out = base / "out"
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(["sweep", str(path), "--workers", "1", "--max-points", "2", "--out",
                     str(out)])  # fmt: skip
    text = err.getvalue()
    assert "Traceback" not in text, text
    COUNTS[f"sweep exit {code}"] += 1
    if accepted:
        assert code == 0, text
        assert len(study.points) >= 1
    else:
        # The same refusal, one line, and nothing written.
        assert code == 3 and text.count("\n") == 1 and text.startswith("demfem: error:"), text
        assert not out.exists()


# The default run draws the same examples every time (derandomize: a CI run is
# reproducible); the slow budget explores anew on each run.
@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=list(HealthCheck))  # fmt: skip
@given(data=st.data())
def test_fuzzed_study_files_load_or_are_refused_in_one_line(data, tmp_path_factory):
    check(data, tmp_path_factory)


@pytest.mark.slow
@settings(max_examples=1500, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_many_fuzzed_study_files_load_or_are_refused_in_one_line(data, tmp_path_factory):
    check(data, tmp_path_factory)


def teardown_module(module) -> None:
    target = os.environ.get("FUZZ_COUNTS_STUDIES")
    if target:
        with open(target, "w") as file:
            json.dump(dict(sorted(COUNTS.items())), file, indent=2)
