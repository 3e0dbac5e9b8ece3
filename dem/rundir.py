"""The run directory: what every run leaves on disk.

Layout (``docs/architecture.md`` shows how it is used)::

    DIR/
      case.toml          the case as resolved: every value, after overrides (file units)
      versions.json      Python, platform and package versions
      run.log            the run's log (also shown on the terminal)
      steps.csv          one row per step (dem.io.log.StepLog)
      state/state_NNNNNN.h5   state files (dem.io.state; docs/state-format.md)
      state/checkpoint.h5     the last checkpoint (dem.io.checkpoint): what --resume continues
      state/interrupted.h5    after Ctrl-C: the state the run stopped at (a checkpoint too)
      vtk/particles.pvd, vtk/contacts.pvd and their VTU files (dem.io.vtk)
"""

from __future__ import annotations

import json
import logging
import platform
import sys
from importlib import metadata
from pathlib import Path

from cases.loader import Case, write_case
from dem.errors import InputError

__all__ = ["PACKAGES", "RunDirectory", "package_versions"]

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


class RunDirectory:
    """Creates a run directory and hands out its paths.

    Parameters
    ----------
    path : the directory; created if missing
    case : the resolved case, written to ``case.toml``
    force : allow a directory that already holds files (they are overwritten)

    Raises
    ------
    InputError
        when ``path`` exists and holds files and ``force`` is false, or cannot be created.
    """

    def __init__(self, path: str | Path, case: Case, force: bool = False) -> None:
        self.path = Path(path)
        if self.path.exists() and not self.path.is_dir():
            raise InputError("--out", str(self.path), "exists and is not a directory")
        if self.path.is_dir() and any(self.path.iterdir()) and not force:
            raise InputError(
                "--out", str(self.path), "exists and is not empty (use --force to overwrite)"
            )
        try:
            for sub in ("", "state", "vtk"):
                (self.path / sub).mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise InputError(
                "--out", str(self.path), f"cannot create the run directory ({error})"
            ) from None
        write_case(case, self.path / "case.toml")
        (self.path / "versions.json").write_text(json.dumps(package_versions(), indent=2) + "\n")
        self.logger = self._open_log()

    @classmethod
    def reopen(cls, path: str | Path) -> RunDirectory:
        """An existing run directory, to continue its run (``demfem run --resume``): nothing
        is rewritten, and the log is appended to.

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
        self.logger = self._open_log(mode="a")
        return self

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

    def _open_log(self, mode: str = "w") -> logging.Logger:
        logger = logging.getLogger(f"demfem.run.{id(self)}")
        logger.setLevel(logging.INFO)
        logger.propagate = False
        handler = logging.FileHandler(self.path / "run.log", mode=mode, encoding="utf-8")
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        logger.addHandler(handler)
        console = logging.StreamHandler(sys.stderr)
        console.setFormatter(logging.Formatter("%(message)s"))
        logger.addHandler(console)
        return logger

    def close(self) -> None:
        """Close the log's handlers (the directory stays)."""
        for handler in list(self.logger.handlers):
            handler.close()
            self.logger.removeHandler(handler)
