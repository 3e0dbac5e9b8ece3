"""The bundled cases (TOML files beside this module) and the case loader.

Importing this package computes nothing: ``load_case`` reads a file when called.
"""

from __future__ import annotations

from pathlib import Path

from cases.loader import Case, load_case, parse_case, write_case

__all__ = ["CASES_DIR", "Case", "case_path", "list_cases", "load_case", "parse_case", "write_case"]

#: Folder of the bundled case files (installed as package data).
CASES_DIR = Path(__file__).resolve().parent


def list_cases() -> list[Path]:
    """The bundled case files, sorted by name."""
    return sorted(CASES_DIR.glob("*.toml"))


def case_path(name_or_path: str | Path) -> Path:
    """A case file given as a path, or by the name of a bundled case (``punch_2d``)."""
    path = Path(name_or_path)
    if path.is_file():  # a directory named like a bundled case (an --out) is not a case
        return path
    bundled = CASES_DIR / f"{path.stem}.toml"
    if path.suffix in ("", ".toml") and len(path.parts) <= 2 and bundled.exists():
        return bundled
    return path  # load_case reports it as unreadable
