"""A fuzzer: random case tables and damaged state files, and only clean outcomes (issue 14).

The case tables are built from the schema itself (:data:`cases.schema.SECTIONS`: every key
of every section), one to three keys of the flagship overridden at a time with values of
random types and edge values — 0, negative, NaN, ±inf, huge, tiny, empty, wrong type,
nested tables — and given to ``demfem case`` in process (:func:`coupling.cli.main`) and,
for a fraction of them, to a few steps of ``demfem run`` at a tiny size. Every outcome
must be success or one line with exit code 2, 3 or 4: never another exception, a
traceback or a hang. The state files are the committed packed bed with a dataset removed,
truncated, set to NaN, reshaped or retyped, read by :func:`dem.io.state.read_state`: an
InputError naming the file, or a scene.

The default run draws a small budget (a few seconds); ``-m slow`` a large one. Counts go to
``FUZZ_COUNTS`` (a JSON file) when that variable is set; docs/stress.md has the figures.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import shutil
from collections import Counter
from dataclasses import fields

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cases import CASES_DIR
from cases.schema import SECTIONS, file_key
from coupling.cli import main
from dem.errors import InputError
from dem.io.state import SCHEMA, read_state

FLAGSHIP = CASES_DIR / "punch_2d.toml"
PACKED = CASES_DIR / "punch_2d_packed.h5"
#: A tiny run: 40 loose grains, 20 ms of punching, 1 s of heating.
TINY = [
    "particles.initial=loose", "particles.count=40", "box.size=[0.02, 0.05]",
    "punch.width=0.008", "punch.height=0.005", "run.duration=0.02", "run.deposition_time=0.3",
    "heat.duration=1", "heat.output_interval=1", "output.vtu=false", "output.every=1000",
]  # fmt: skip

KEYS = sorted(
    f"{section}.{file_key(f)}" if section != "materials" else f"materials.steel.{file_key(f)}"
    for section, (spec, _, _) in SECTIONS.items()
    for f in fields(spec)
)
EDGE_NUMBERS = [0, -1, 1, -0.0, math.nan, math.inf, -math.inf, 1e300, -1e300, 1e-300,
                2**63, 10**20, 1e9, 0.5]  # fmt: skip


def toml_value(value) -> str:
    """A Python value as the TOML text of an override's value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(value)


scalars = st.one_of(
    st.sampled_from(EDGE_NUMBERS),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.sampled_from(["", "steel", "..", "/tmp/x", "none", "hertz", "loose", "é\u00ff", "a=b"]),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.sampled_from("abxy"), inner, max_size=2)
    ),
    max_leaves=6,
)
overrides = st.lists(
    st.tuples(st.sampled_from(KEYS), values).map(lambda kv: f"{kv[0]}={toml_value(kv[1])}"),
    min_size=1,
    max_size=3,
)

COUNTS: Counter = Counter()


def outcome(argv) -> int:
    """Run the command line in process; the exit code (argparse's SystemExit included).
    Any other exception propagates: that is a finding."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as stop:
            code = stop.code
    text = err.getvalue()
    assert "Traceback" not in text, text
    if code not in (0, None):
        lines = [line for line in text.splitlines() if line.startswith("demfem")]
        assert code in (2, 3, 4) and (code == 2 or len(lines) == 1), text
    return 0 if code is None else code


def check_cases(data, tmp_path_factory, run_fraction: float) -> None:
    chosen = data.draw(overrides)
    argv = ["case", str(FLAGSHIP), *[a for o in chosen for a in ("--set", o)]]
    code = outcome(argv)
    COUNTS[f"case exit {code}"] += 1
    if code == 0 and data.draw(st.floats(0, 1)) < run_fraction:
        out = tmp_path_factory.mktemp("fuzz") / "run"
        tiny = [a for o in [*TINY, *chosen] for a in ("--set", o)]
        code = outcome(["run", str(FLAGSHIP), "--out", str(out), *tiny])
        COUNTS[f"run exit {code}"] += 1


# The default run's budgets draw the same examples every time (derandomize: a CI run is
# reproducible); the slow budget explores anew on each run.
@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=list(HealthCheck))  # fmt: skip
@given(data=st.data())
def test_fuzzed_cases_end_cleanly(data, tmp_path_factory):
    check_cases(data, tmp_path_factory, run_fraction=0.0)


@pytest.mark.slow
@settings(max_examples=600, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_fuzzed_cases_and_runs_end_cleanly(data, tmp_path_factory):
    check_cases(data, tmp_path_factory, run_fraction=0.1)


DATASETS = [f"{group}/{name}" for group, rows in SCHEMA.items() if group != "punch"
            for name, *_ in rows]  # fmt: skip
DAMAGES = ["remove", "nan", "reshape", "retype", "truncate", "negative", "huge"]


def damage(path, dataset: str, how: str, fraction: float) -> None:
    if how == "truncate":
        size = path.stat().st_size
        with open(path, "r+b") as file:
            file.truncate(int(size * fraction))
        return
    with h5py.File(path, "r+") as file:
        data = file[dataset][()]
        attrs = dict(file[dataset].attrs)
        if how == "remove":
            del file[dataset]
            return
        if how in ("nan", "negative", "huge"):
            if data.dtype.kind not in "fi" or data.dtype == object:
                return
            new = np.array(data, dtype=np.float64 if how == "nan" else data.dtype)
            flat = new.reshape(-1)
            if flat.size:
                # "huge": 1e15, or the largest value an integer dataset's type holds
                huge = 10**15 if new.dtype.kind == "f" else np.iinfo(new.dtype).max
                flat[int(fraction * (flat.size - 1))] = {"nan": np.nan, "negative": -3,
                                                         "huge": huge}[how]  # fmt: skip
            data = new
        elif how == "reshape":
            data = np.asarray(data).reshape(-1)[:-1] if np.size(data) > 1 else np.zeros(3)
        del file[dataset]
        if how == "retype":  # numbers as strings, strings as numbers
            if np.asarray(data).dtype == object:
                made = file.create_dataset(dataset, data=np.zeros(np.shape(data)))
            else:
                text = np.asarray(data).astype(str).astype(object)
                made = file.create_dataset(dataset, data=text, dtype=h5py.string_dtype())
        else:
            made = file.create_dataset(dataset, data=data)
        made.attrs.update(attrs)


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=list(HealthCheck))  # fmt: skip
@given(
    dataset=st.sampled_from(DATASETS),
    how=st.sampled_from(DAMAGES),
    fraction=st.floats(0, 1),
)
def test_damaged_state_files_are_refused_by_name(tmp_path_factory, dataset, how, fraction):
    path = tmp_path_factory.mktemp("damaged") / "state.h5"
    shutil.copy(PACKED, path)
    damage(path, dataset, how, fraction)
    try:
        read_state(path, ordered=True)
        COUNTS["state read"] += 1
    except InputError as error:
        assert str(path) in str(error) and "\n" not in str(error)
        COUNTS["state refused"] += 1


def teardown_module(module) -> None:
    target = os.environ.get("FUZZ_COUNTS")
    if target:
        with open(target, "w") as file:
            json.dump(dict(sorted(COUNTS.items())), file, indent=2)
