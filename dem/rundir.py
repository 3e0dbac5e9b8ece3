"""The run directory: what every run leaves on disk, and which run left it.

Layout (``docs/architecture.md`` shows how it is used)::

    DIR/
      manifest.json      the run's id, command, start, and every file it wrote (with sizes)
      case.toml          the case as resolved: every value, after overrides (file units)
      versions.json      Python, platform and package versions
      run.log            the run's log (also shown on the terminal)
      steps.csv          one row per step (dem.io.log.StepLog)
      state/state_NNNNNN.h5   state files (dem.io.state; docs/state-format.md)
      state/checkpoint.h5     the last checkpoint (dem.io.checkpoint): what --resume continues
      state/interrupted.h5    after Ctrl-C: the state the run stopped at (a checkpoint too)
      vtk/particles.pvd, vtk/contacts.pvd and their VTU files (dem.io.vtk)

**One directory, one run.** Every run gets a fresh :attr:`RunDirectory.run_id` (UTC time
and random hex; ``--resume`` keeps the run's). ``manifest.json`` lists the files the run
wrote: it is refreshed by scanning the directory, at :meth:`RunDirectory.close` and at any
:meth:`RunDirectory.update_manifest`, so that the writers elsewhere need not register
their files. A file that was in the directory before the run started (and that no earlier
manifest lists) is the user's: never listed, never removed. ``--force`` first removes
exactly the files an earlier run's manifest lists (or, in a directory written before
manifests, the files the workbench is known to write), and nothing else.
:func:`check_one_run` is how a reader (``demfem report``) refuses a directory that holds
files of different runs.
"""

from __future__ import annotations

import fnmatch
import json
import logging
import os
import platform
import secrets
import shlex
import sys
import time
from importlib import metadata
from pathlib import Path

from cases.loader import Case, write_case
from cases.names import check_name  # re-exported: the rule has one home (cases/names.py)
from dem.errors import InputError

__all__ = [
    "KNOWN_OUTPUTS",
    "MANIFEST",
    "PACKAGES",
    "RunDirectory",
    "check_name",
    "check_one_run",
    "new_run_id",
    "package_versions",
    "read_manifest",
    "record_files",
]

#: Distributions whose versions every run records.
PACKAGES = (
    "demfem-workbench",
    "numpy",
    "scipy",
    "numba",
    "llvmlite",
    "scikit-fem",
    "meshio",
    "pyvista",
    "vtk",
    "gmsh",
    "h5py",
    "matplotlib",
    "tomli_w",
    "pyamg",
    "dask",
    "distributed",
)

#: The manifest's file name, at the top of the run directory.
MANIFEST = "manifest.json"

#: What the workbench writes into a run directory (patterns relative to it), for a
#: directory written before manifests existed: ``--force`` removes these and nothing else.
KNOWN_OUTPUTS = (
    MANIFEST,
    "case.toml",
    "versions.json",
    "run.log",
    "steps.csv",
    "heat.csv",
    "metrics.json",
    "packed.h5",
    "state/state_*.h5",
    "state/heat_*.h5",
    "state/checkpoint.h5",
    "state/interrupted.h5",
    "state/last_good.h5",
    "state/.*.tmp",
    "vtk/*.pvd",
    "vtk/*.vtu",
    "vtk/.*.tmp",
    "fem/*",
    "report/index.html",
    "report/index.html.part",
    "report/*.png",
)


def package_versions() -> dict[str, str]:
    """Python, platform and the version of each of :data:`PACKAGES` ("missing" if absent)."""
    versions = {"python": sys.version.split()[0], "platform": platform.platform()}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "missing"
    return versions


def new_run_id() -> str:
    """A fresh run id: the UTC time to the second and 8 random hex digits
    (``20261217T080142Z-3f9a0c1e``); two runs started in the same second still differ."""
    return f"{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}-{secrets.token_hex(4)}"


def _iso(seconds: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(seconds))


def _walk(root: Path) -> dict[str, os.stat_result]:
    """Every regular file under ``root`` (symbolic links not followed) by its path
    relative to ``root`` with '/' separators."""
    found: dict[str, os.stat_result] = {}
    for folder, dirs, files in os.walk(root, followlinks=False):
        base = Path(folder).relative_to(root)
        for name in files:
            full = Path(folder) / name
            try:
                info = full.lstat()
            except OSError:  # removed while we looked (an atomic rename)
                continue
            found[(base / name).as_posix()] = info
        dirs.sort()
    return found


def read_manifest(path: str | Path) -> dict | None:
    """The manifest of the run directory ``path``, or None when it has none.

    Raises
    ------
    InputError
        when ``manifest.json`` exists but is not a manifest.
    """
    file = Path(path) / MANIFEST
    if not file.is_file():
        return None
    try:
        manifest = json.loads(file.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InputError(str(file), None, f"unreadable or not JSON ({error})") from None
    if not isinstance(manifest, dict) or not isinstance(manifest.get("run_id"), str):
        raise InputError(str(file), None, "not a run manifest (no run_id)")
    files = manifest.get("files", [])
    if not isinstance(files, list) or not all(
        isinstance(f, dict) and isinstance(f.get("path"), str) for f in files
    ):
        raise InputError(f"{file}:files", None, "expected a list of {path, size} entries")
    return manifest


def _inside(root: Path, relative: str) -> Path | None:
    """``root / relative`` when that names a place inside ``root`` (a hand-edited manifest
    must not make ``--force`` delete elsewhere), else None."""
    if not relative or Path(relative).is_absolute() or ".." in Path(relative).parts:
        return None
    target = root / relative
    parent = os.path.realpath(target.parent)
    real_root = os.path.realpath(root)
    if parent != real_root and not parent.startswith(real_root + os.sep):
        return None
    return target


def _write_json(path: Path, value: dict) -> None:
    """Write through a temporary file and rename: a reader never sees half a manifest."""
    temporary = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        temporary.write_text(json.dumps(value, indent=2) + "\n", encoding="utf-8")
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)


def record_files(path: str | Path, files: list[str | Path], by: str) -> None:
    """Add files written into a run directory after its run ended (the report) to its
    manifest, with ``by`` naming the writer; a directory without a manifest is left as it
    is. ``--force`` then removes them with the rest of the run."""
    root = Path(path)
    manifest = read_manifest(root)
    if manifest is None:
        return
    entries = {f["path"]: f for f in manifest.get("files", [])}
    for file in files:
        relative = Path(file).resolve().relative_to(root.resolve()).as_posix()
        size = (root / relative).stat().st_size
        entries[relative] = {"path": relative, "size": size, "by": by}
    manifest["files"] = sorted(entries.values(), key=lambda f: f["path"])
    _write_json(root / MANIFEST, manifest)


def check_one_run(path: str | Path, read: list[str], ids: dict[str, str | None]) -> dict | None:
    """Refuse a run directory whose files belong to different runs.

    Parameters
    ----------
    path : the run directory
    read : the files (relative paths) a reader is about to use; those that exist must be
        listed in the manifest with the size they have now
    ids : the run id each of some files carries in its content (``metrics.json``'s
        ``run_id``; None for an older file that carries none): each must be the
        manifest's. Such a file may be rewritten by its run after the manifest was written
        (``demfem compare --report`` adds the report's time), so its size is not compared

    Returns
    -------
    The manifest, or None for a directory written before manifests (nothing to check).

    Raises
    ------
    InputError
        naming the files that are not the manifest's run's, and both runs where known.
    """
    root = Path(path)
    manifest = read_manifest(root)
    if manifest is None:
        return None
    run_id = manifest["run_id"]
    listed = {f["path"]: f for f in manifest.get("files", [])}
    foreign = []
    for name, other in ids.items():
        if other is not None and other != run_id:
            foreign.append(f"{name} (run {other})")
    for name in read:
        file = root / name
        if not file.is_file():
            continue
        entry = listed.get(name)
        if entry is None:
            foreign.append(f"{name} (not written by this run)")
        elif name in ids:
            continue  # rewritten by its own run after the manifest: its id decides
        elif entry.get("size") is not None and entry["size"] != file.stat().st_size:
            foreign.append(f"{name} (changed after this run listed it)")
    if foreign:
        raise InputError(
            str(root / MANIFEST),
            f"run {run_id}",
            "the directory holds files of other runs: "
            + ", ".join(foreign)
            + " (rerun the comparison into an empty directory)",
        )
    return manifest


class RunDirectory:
    """Creates a run directory and hands out its paths.

    Parameters
    ----------
    path : the directory; created if missing
    case : the resolved case, written to ``case.toml``
    force : allow a directory that already holds files: the files an earlier workbench run
        wrote there are removed first (those its manifest lists, or the
        :data:`KNOWN_OUTPUTS` where it has none); every other file stays
    command : the command line recorded in the manifest (default: this process's)

    Attributes
    ----------
    run_id : str
        This run's id (:func:`new_run_id`), in ``manifest.json`` and in every file that
        carries one (``metrics.json``).

    Raises
    ------
    InputError
        when the case's name is not a plain name, when ``path`` exists and holds files and
        ``force`` is false, is not a directory, or cannot be cleaned or written (one line
        naming the file and the cause).
    """

    def __init__(
        self, path: str | Path, case: Case, force: bool = False, *, command: str | None = None
    ) -> None:
        check_name("case.name", case.case.name)  # before anything is written
        self.path = Path(path)
        self.run_id = new_run_id()
        if self.path.exists() and not self.path.is_dir():
            raise InputError("--out", str(self.path), "exists and is not a directory")
        if self.path.is_dir() and any(self.path.iterdir()):
            if not force:
                raise InputError(
                    "--out", str(self.path), "exists and is not empty (use --force to overwrite)"
                )
            self._remove_earlier_run()
        try:
            for sub in ("", "state", "vtk"):
                (self.path / sub).mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise InputError(
                "--out", str(self.path), f"cannot create the run directory ({error})"
            ) from None
        self._started = time.time()
        self._before = _walk(self.path)  # the user's files: never listed, never removed
        self._earlier: set[str] = set()
        self._manifest = {
            "run_id": self.run_id,
            "command": command if command is not None else _command(),
            "started": _iso(self._started),
            "updated": _iso(self._started),
            "closed": False,
            "files": [],
            "user_files": sorted(self._before),
        }
        self._write(self.path / MANIFEST, self._write_manifest)
        self._write(self.path / "case.toml", lambda: write_case(case, self.path / "case.toml"))
        versions = json.dumps(package_versions(), indent=2) + "\n"
        self._write(self.path / "versions.json",
                    lambda: (self.path / "versions.json").write_text(versions))  # fmt: skip
        self.logger = self._write(self.path / "run.log", self._open_log)

    @classmethod
    def reopen(cls, path: str | Path) -> RunDirectory:
        """An existing run directory, to continue its run (``demfem run --resume``): nothing
        is rewritten, the log is appended to, and the run keeps its id (a directory
        written before manifests gets one now).

        Raises
        ------
        InputError
            when ``path`` holds no ``case.toml`` (it is not a run directory).
        """
        self = cls.__new__(cls)
        self.path = Path(path)
        if not (self.path / "case.toml").is_file():
            raise InputError("--resume", str(self.path), "is not a run directory (no case.toml)")
        for sub in ("state", "vtk"):
            (self.path / sub).mkdir(exist_ok=True)
        earlier = read_manifest(self.path)
        self._started = time.time()
        self._before = _walk(self.path)
        if earlier is None:  # an older run directory: what the workbench writes is the run's
            user = [p for p in self._before if not _known(p)]
            earlier = {"run_id": new_run_id(), "command": None, "started": None,
                       "files": [], "user_files": sorted(user)}  # fmt: skip
            self._earlier = {p for p in self._before if _known(p)}
        else:
            self._earlier = {f["path"] for f in earlier.get("files", [])}
        self.run_id = earlier["run_id"]
        self._manifest = dict(earlier)
        self._manifest["resumed"] = [*earlier.get("resumed", []), _iso(self._started)]
        self._manifest["resume_command"] = _command()
        self._before = {p: s for p, s in self._before.items() if p not in self._earlier}
        self.logger = self._open_log(mode="a")
        self.update_manifest()
        return self

    # ------------------------------------------------------------------ the manifest
    def update_manifest(self) -> Path:
        """Rewrite ``manifest.json`` from the directory as it is now: every file written
        since the run started (and, after a resume, every file the run had listed that is
        still there), with its size. Cheap (one directory walk); call it after writing
        outputs outside the run's own loop. Returns the manifest's path."""
        self._write(self.path / MANIFEST, self._write_manifest)
        return self.path / MANIFEST

    def _files(self) -> list[dict]:
        now = _walk(self.path)
        entries = []
        for relative, info in sorted(now.items()):
            if relative == MANIFEST or _is_temporary(relative):
                continue
            before = self._before.get(relative)
            mine = relative in self._earlier or before is None or (
                (before.st_size, before.st_mtime_ns) != (info.st_size, info.st_mtime_ns)
            )  # fmt: skip
            if mine:
                entries.append({"path": relative, "size": info.st_size})
        return entries

    def _write_manifest(self) -> None:
        self._manifest["files"] = self._files() if hasattr(self, "_before") else []
        self._manifest["updated"] = _iso(time.time())
        _write_json(self.path / MANIFEST, self._manifest)

    def _remove_earlier_run(self) -> None:
        """``--force``: remove what an earlier workbench run wrote here, and only that."""
        earlier = read_manifest(self.path)
        present = _walk(self.path)
        if earlier is not None:
            user = set(earlier.get("user_files", []))
            doomed = {f["path"] for f in earlier.get("files", [])}
            # A run that died before its manifest was refreshed: its known outputs too.
            doomed |= {p for p in present if _known(p) and p not in user}
        else:
            doomed = {p for p in present if _known(p)}
        for relative in sorted(doomed):
            target = _inside(self.path, relative)
            if target is None or relative not in present:
                continue
            try:
                target.unlink()
            except FileNotFoundError:
                pass
            except OSError as error:
                raise InputError(
                    "--force", str(target),
                    f"cannot remove the earlier run's file ({error.strerror or error})",
                ) from None  # fmt: skip
        # The folders the earlier run's files left empty (fem/, report/) go with them.
        folders = {Path(p).parent for p in doomed} - {Path(".")}
        for folder in sorted(folders, key=lambda f: len(f.parts), reverse=True):
            target = _inside(self.path, folder.as_posix())
            if target is not None and target.is_dir() and not target.is_symlink():
                try:
                    target.rmdir()  # only when empty: a user's file keeps it
                except OSError:
                    pass

    def _write(self, path: Path, write):
        """Run ``write`` (which writes ``path``); an OSError is one line naming the file."""
        try:
            return write()
        except OSError as error:
            raise InputError(
                "--out", str(path), f"cannot write the run directory ({error.strerror or error})"
            ) from None

    # ------------------------------------------------------------------ paths
    @property
    def checkpoint_path(self) -> Path:
        """The last checkpoint, which ``--resume`` continues from."""
        return self.path / "state" / "checkpoint.h5"

    @property
    def interrupted_path(self) -> Path:
        """The state an interrupted run stopped at."""
        return self.path / "state" / "interrupted.h5"

    def state_path(self, step: int) -> Path:
        """Path of the state file written at ``step``."""
        return self.path / "state" / f"state_{step:06d}.h5"

    @property
    def vtk_dir(self) -> Path:
        return self.path / "vtk"

    @property
    def steps_csv(self) -> Path:
        return self.path / "steps.csv"

    @property
    def manifest_path(self) -> Path:
        return self.path / MANIFEST

    def _open_log(self, mode: str = "w") -> logging.Logger:
        # Under the "demfem" hierarchy and propagating: the console is the host program's
        # to set up with the standard logging settings (the demfem command adds one handler
        # to the "demfem" logger, coupling.cli.main); the run's own file is its only handler.
        logger = logging.getLogger(f"demfem.run.{id(self)}")
        logger.setLevel(logging.INFO)
        # errors="backslashreplace": a path given with a byte that is not UTF-8 (Python holds
        # it as a lone surrogate, "\udcff") is written as its escape; strict UTF-8 made every
        # message naming the run directory a "--- Logging error ---" traceback on the
        # console and lost the line from run.log (issue 14, finding 9).
        handler = logging.FileHandler(
            self.path / "run.log", mode=mode, encoding="utf-8", errors="backslashreplace"
        )
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        logger.addHandler(handler)
        return logger

    def close(self) -> None:
        """Close the log's handlers and write the manifest (the directory stays)."""
        for handler in list(self.logger.handlers):
            handler.close()
            self.logger.removeHandler(handler)
        self._manifest["closed"] = True
        try:
            self._write_manifest()
        except OSError:  # a full disk: the run's own error, raised elsewhere, matters more
            pass


def _known(relative: str) -> bool:
    return any(fnmatch.fnmatchcase(relative, pattern) for pattern in KNOWN_OUTPUTS)


def _is_temporary(relative: str) -> bool:
    name = relative.rsplit("/", 1)[-1]
    return (name.startswith(".") and name.endswith(".tmp")) or name.endswith(".part")


def _command() -> str:
    argv = sys.argv or ["python"]
    return shlex.join([Path(argv[0]).name, *argv[1:]])
