"""dem.build: the packed state a case starts from is read checked and ordered."""

from __future__ import annotations

import shutil

import h5py
import numpy as np
import pytest

from cases import CASES_DIR, load_case
from dem.build import build_scene
from dem.errors import EXIT_INPUT_ERROR, InputError
from dem.io.state import SCHEMA, read_state

FLAGSHIP = CASES_DIR / "punch_2d.toml"


def unsorted_copy(tmp_path):
    """The committed bed with its first two candidate rows swapped (every candidate
    dataset alike, so each row stays a valid candidate: only the order is wrong)."""
    path = tmp_path / "unsorted.h5"
    shutil.copyfile(CASES_DIR / "punch_2d_packed.h5", path)
    with h5py.File(path, "r+") as file:
        for name, *_ in SCHEMA["candidates"]:
            data = file[f"candidates/{name}"]
            rows = np.array(data[:2])
            assert len(data) > 2  # the bed has a candidate table to reorder
            data[0], data[1] = rows[1], rows[0]
    return path


def test_the_packed_state_is_read_ordered(tmp_path):
    path = unsorted_copy(tmp_path)
    # Each row is valid: the plain reading accepts the file, so only `ordered` refuses it.
    assert read_state(path).candidates.kind.size > 2
    case = load_case(FLAGSHIP, [f'particles.packed_state="{path}"'])
    with pytest.raises(InputError) as caught:
        build_scene(case)
    message = str(caught.value)
    assert message.startswith(f"{path}:/candidates[1] = ") and "strictly increasing" in message
    assert "\n" not in message


def test_the_committed_bed_builds(tmp_path):
    # The twin of the test above: the same copy, unswapped, starts a scene.
    path = tmp_path / "sorted.h5"
    shutil.copyfile(CASES_DIR / "punch_2d_packed.h5", path)
    scene = build_scene(load_case(FLAGSHIP, [f'particles.packed_state="{path}"']))
    assert scene.bodies.count == 1000 and scene.candidates.kind.size > 2


def test_a_run_from_an_unsorted_bed_is_refused_before_its_directory(tmp_path, capsys):
    from coupling.cli import main

    path = unsorted_copy(tmp_path)
    out = tmp_path / "run"
    code = main(
        ["run", str(FLAGSHIP), "--set", f'particles.packed_state="{path}"', "--out", str(out)]
    )
    err = capsys.readouterr().err
    assert code == EXIT_INPUT_ERROR, err
    assert err.count("\n") == 1 and "strictly increasing" in err and str(path) in err, err
    assert not out.exists()
