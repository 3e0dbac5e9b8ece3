"""The run directory: one run per directory (run id, manifest, ``--force``), names that
stay names, and write failures as one line."""

from __future__ import annotations

import io
import json
import os
import re
import sys
from pathlib import Path

import pytest

from cases import case_path, load_case
from coupling import cli
from dem.errors import EXIT_INPUT_ERROR, InputError
from dem.rundir import (
    MANIFEST,
    PACKAGES,
    RunDirectory,
    check_name,
    check_one_run,
    read_manifest,
    record_files,
)


@pytest.fixture(scope="module")
def case():
    return load_case(case_path("two_spheres"))


def _files(root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()}


def _listed(root: Path) -> set[str]:
    return {f["path"] for f in read_manifest(root)["files"]}


def _fake_run(root: Path, case, force: bool = False, extra: str = "a") -> RunDirectory:
    """A run directory whose run writes a few outputs the way the simulation's writers do
    (straight to the paths, without telling the manifest), then closes."""
    run_dir = RunDirectory(root, case, force=force)
    (root / "heat.csv").write_text(f"time\n{extra}\n")
    run_dir.state_path(3).write_text(extra)
    (root / "fem").mkdir(exist_ok=True)
    (root / "fem" / "final.vtu").write_text(extra)
    run_dir.close()
    return run_dir


def test_every_run_has_its_own_id_and_the_manifest_lists_what_it_wrote(tmp_path, case):
    first = _fake_run(tmp_path / "a", case)
    second = _fake_run(tmp_path / "b", case)
    assert first.run_id != second.run_id
    assert re.fullmatch(r"\d{8}T\d{6}Z-[0-9a-f]{8}", first.run_id)
    manifest = read_manifest(first.path)
    assert manifest["run_id"] == first.run_id and manifest["closed"]
    assert manifest["started"] and manifest["command"]
    written = _files(first.path) - {MANIFEST}
    assert _listed(first.path) == written
    # Every size is the file's: the manifest was refreshed by scanning at close().
    for entry in manifest["files"]:
        assert entry["size"] == (first.path / entry["path"]).stat().st_size
    assert {"case.toml", "versions.json", "run.log", "heat.csv", "fem/final.vtu",
            "state/state_000003.h5"} <= written  # fmt: skip


def test_update_manifest_lists_files_written_since_and_a_resume_keeps_the_id(tmp_path, case):
    run_dir = RunDirectory(tmp_path / "r", case)
    (run_dir.path / "metrics.json").write_text("{}")
    assert "metrics.json" not in _listed(run_dir.path)  # not yet scanned
    run_dir.update_manifest()
    assert "metrics.json" in _listed(run_dir.path)
    run_dir.close()
    resumed = RunDirectory.reopen(run_dir.path)
    (resumed.path / "heat.csv").write_text("time\n1\n")
    resumed.close()
    manifest = read_manifest(run_dir.path)
    assert resumed.run_id == run_dir.run_id == manifest["run_id"]
    assert {"metrics.json", "heat.csv", "case.toml"} <= _listed(run_dir.path)
    assert len(manifest["resumed"]) == 1


def test_force_removes_the_earlier_runs_files_and_only_those(tmp_path, case):
    root = tmp_path / "run"
    first = _fake_run(root, case)
    (root / "state" / "state_000009.h5").write_text("b")  # a file its manifest lists? no:
    first.update_manifest()  # now it does (as a run that wrote it before closing would)
    # The user's own files: beside the outputs, in a folder of theirs, in the run's folders.
    (root / "notes.txt").write_text("mine")
    (root / "mine").mkdir()
    (root / "mine" / "data.csv").write_text("1,2\n")
    (root / "state" / "my_state.h5").write_text("mine too")
    earlier = _listed(root)
    with pytest.raises(InputError, match="not empty"):
        RunDirectory(root, case)
    second = RunDirectory(root, case, force=True)
    # Everything the earlier run listed is gone (the new run rewrote only its first files).
    left = _files(root)
    assert not (earlier - {"case.toml", "versions.json", "run.log"}) & left
    assert {"notes.txt", "mine/data.csv", "state/my_state.h5"} <= left
    second.close()
    # The user's files are not the new run's either.
    assert not {"notes.txt", "mine/data.csv", "state/my_state.h5"} & _listed(root)
    assert read_manifest(root)["user_files"] == ["mine/data.csv", "notes.txt",
                                                 "state/my_state.h5"]  # fmt: skip


def test_force_on_a_directory_without_manifest_removes_the_known_outputs(tmp_path, case):
    root = tmp_path / "old"
    (root / "state").mkdir(parents=True)
    (root / "vtk").mkdir()
    for name in ("case.toml", "metrics.json", "heat.csv", "state/heat_0003.h5",
                 "vtk/particles.pvd", "vtk/particles_000001.vtu", "report/index.html"):  # fmt: skip
        (root / name).parent.mkdir(exist_ok=True)
        (root / name).write_text("old")
    (root / "README").write_text("mine")
    (root / "state" / "kept.h5").write_text("mine")
    RunDirectory(root, case, force=True).close()
    assert _files(root) - _listed(root) == {MANIFEST, "README", "state/kept.h5"}
    assert not (root / "metrics.json").exists() and not (root / "report").exists()


def test_a_hand_edited_manifest_cannot_make_force_delete_outside(tmp_path, case):
    root = tmp_path / "run"
    outside = tmp_path / "precious.txt"
    outside.write_text("keep")
    _fake_run(root, case)
    manifest = read_manifest(root)
    manifest["files"] += [{"path": "../precious.txt", "size": 4},
                          {"path": str(outside), "size": 4}]  # fmt: skip
    (root / MANIFEST).write_text(json.dumps(manifest))
    RunDirectory(root, case, force=True).close()
    assert outside.read_text() == "keep"


def test_record_files_adds_the_report_and_check_one_run_refuses_mixtures(tmp_path, case):
    root = tmp_path / "run"
    run_dir = _fake_run(root, case)
    (root / "report").mkdir()
    (root / "report" / "index.html").write_text("<html>")
    record_files(root, [root / "report" / "index.html"], by="report")
    assert "report/index.html" in _listed(root)
    read = ["case.toml", "heat.csv", "fem/final.vtu", "metrics.json"]
    assert check_one_run(root, read, {})["run_id"] == run_dir.run_id
    # A file of another run, and one changed after the manifest, are named.
    (root / "metrics.json").write_text("{}")
    (root / "heat.csv").write_text("time\nchanged since\n")
    with pytest.raises(InputError, match=r"heat\.csv \(changed.*metrics\.json \(not written"):
        check_one_run(root, read, {})
    run_dir.path.joinpath("heat.csv").write_text("time\na\n")
    record_files(root, [root / "metrics.json"], by="test")
    # A file that carries another run's id is named with it, whatever its size.
    with pytest.raises(InputError, match=r"metrics\.json \(run 1999"):
        check_one_run(root, read, {"metrics.json": "19990101T000000Z-00000000"})
    assert check_one_run(root, read, {"metrics.json": run_dir.run_id}) is not None
    assert check_one_run(tmp_path, read, {}) is None  # no manifest: nothing to check


@pytest.mark.parametrize("name", ["../../escaped", "/tmp/abs", "a/b", "a\\b", "..", ".hidden",
                                  "", "nul\0byte"])  # fmt: skip
def test_names_that_would_become_paths_are_refused(name):
    with pytest.raises(InputError, match="case.name"):
        check_name("case.name", name)


def test_a_case_named_like_a_path_writes_nothing(tmp_path, case, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    table = case_path("two_spheres").read_text().replace('name = "two_spheres"',
                                                          'name = "../../escaped"')  # fmt: skip
    path = tmp_path / "evil.toml"
    path.write_text(table)
    assert cli.main(["run", str(path)]) == EXIT_INPUT_ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "case.name" in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["evil.toml"]
    assert check_name("case.name", "punch_2d") == "punch_2d"


def test_out_naming_a_file_is_one_line(tmp_path, capsys):
    target = tmp_path / "a_file"
    target.write_text("x")
    for out in (target, target / "below"):
        assert cli.main(["run", "two_spheres", "--out", str(out), "--force"]) == EXIT_INPUT_ERROR
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err and str(target) in err
    assert target.read_text() == "x"


def _non_utf8_run(tmp_path, monkeypatch, stdout_errors: str) -> tuple[int, Path]:
    # stdout as the console has it: under the C, POSIX and C.UTF-8 locales Python writes
    # with surrogateescape (the byte goes out as it came in); under other UTF-8 locales or
    # PYTHONIOENCODING=utf-8, strict.
    monkeypatch.setattr(
        sys, "stdout", io.TextIOWrapper(io.BytesIO(), encoding="utf-8", errors=stdout_errors)
    )
    out = tmp_path / os.fsdecode(b"run_\xff")
    return cli.main(["run", "two_spheres", "--out", str(out)]), out


def test_an_out_path_with_a_byte_that_is_not_utf8_logs_every_line(tmp_path, monkeypatch, capfd):
    # Finding 9: `--out` holding the byte 0xff (Python's "\udcff") ran to exit 0 but
    # printed a "--- Logging error ---" traceback and lost run.log's last line, the one
    # naming the directory: run.log's handler encoded strict UTF-8.
    # capfd, not capsys: its stderr replaces what it cannot encode, as Python's own stderr
    # (backslashreplace) does; capsys's is strict, which no console is.
    code, out = _non_utf8_run(tmp_path, monkeypatch, "surrogateescape")
    err = capfd.readouterr().err
    assert code == 0 and "Logging error" not in err and "Traceback" not in err
    last = (out / "run.log").read_text(encoding="utf-8").splitlines()[-1]
    assert "run directory" in last and "run_\\udcff" in last  # the byte as its escape


def test_an_out_path_that_is_not_utf8_on_a_strict_console(tmp_path, monkeypatch, capfd):
    # The same run with a strict stdout: it ran to its end, then the summary's print of the
    # path raised UnicodeEncodeError (exit 1, a traceback) after the whole run.
    code, _ = _non_utf8_run(tmp_path, monkeypatch, "strict")
    assert code == 0 and "Traceback" not in capfd.readouterr().err


def test_a_compare_report_under_an_out_path_that_is_not_utf8(tmp_path, monkeypatch, capfd):
    # The report shows its run directory's path: written strict, the page raised
    # UnicodeEncodeError (exit 1) after the figures were made; the summary's print too.
    monkeypatch.setattr(
        sys, "stdout", io.TextIOWrapper(io.BytesIO(), encoding="utf-8", errors="strict")
    )
    out = tmp_path / os.fsdecode(b"cmp_\xff")
    code = cli.main(["compare", "lattice_2d", "--smoke", "--report", "--out", str(out)])
    assert code == 0 and "Traceback" not in capfd.readouterr().err
    assert "cmp_\\udcff" in (out / "report" / "index.html").read_text(encoding="utf-8")


def test_force_onto_a_read_only_directory_is_one_line(tmp_path, case, monkeypatch, capsys):
    root = tmp_path / "run"
    _fake_run(root, case)

    def refuse(self, *args, **kwargs):  # what unlink does in a read-only directory
        raise PermissionError(13, "Permission denied", str(self))

    with monkeypatch.context() as patch:
        patch.setattr(Path, "unlink", refuse)
        assert cli.main(["run", "two_spheres", "--out", str(root), "--force"]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Permission denied" in err and "Traceback" not in err
    # Nothing removed, and a write failure is one line too.
    assert (root / "heat.csv").exists()
    with monkeypatch.context() as patch:
        patch.setattr(Path, "write_text", refuse)
        with pytest.raises(InputError, match="Permission denied"):
            RunDirectory(tmp_path / "other", case)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_force_onto_a_really_read_only_directory(tmp_path, case):
    root = tmp_path / "run"
    _fake_run(root, case)
    root.chmod(0o500)
    try:
        with pytest.raises(InputError, match="Permission denied"):
            RunDirectory(root, case, force=True)
    finally:
        root.chmod(0o700)


def test_versions_name_the_solver_and_cluster_packages():
    assert {"pyamg", "dask", "distributed"} <= set(PACKAGES)
