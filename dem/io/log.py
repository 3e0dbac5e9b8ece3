"""The per-step CSV log of a run: one row a step, a header line, flushed as it goes.

The log is for time histories (kinetic energy, solver effort, the punch's force and
position) read by plots, reports and regression tests with any CSV reader. Conventions:

* the first line is the header, the column names; no units line (it would break plain
  CSV readers): units are in :data:`COLUMN_UNITS`;
* a value not given for a step is written as an empty field;
* floats are written with ``repr``, the shortest text that reads back as the same float,
  so the log loses nothing against the state; booleans as ``1`` / ``0``;
* rows are flushed to the operating system every ``flush_every`` rows and on close, so a
  run that dies loses at most the last ``flush_every − 1`` rows.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from types import TracebackType

import numpy as np

from dem.errors import InputError

__all__ = ["COLUMN_UNITS", "DEFAULT_COLUMNS", "StepLog"]

#: Columns the mechanics fills, in order.
DEFAULT_COLUMNS = (
    "step",
    "time",
    "kinetic_energy",
    "candidates",
    "solved_candidates",
    "loaded_contacts",
    "iterations",
    "residual",
    "converged",
    "punch_force",
    "punch_position",
    "rebuilds",
)

#: Units of the default columns ("1" dimensionless, "" a count or a flag).
COLUMN_UNITS = {
    "step": "",  # steps taken when the row is written
    "time": "s",
    "kinetic_energy": "J",  # translational + rotational, of the particles
    # The contact counts of the step (dem.nscd.StepReport; docs/state-format.md, steps.csv),
    # from the widest to the narrowest: every row of the table, those the solver took,
    # those left carrying a force.
    "candidates": "",  # rows of the candidate table (StepReport.candidates)
    "solved_candidates": "",  # candidates within the alert distance, or predicted to close
    # within the step, so entered in the solver (StepReport.solved)
    "loaded_contacts": "",  # candidates carrying a force, r_n > 0 (StepReport.contacts)
    "iterations": "",  # NSGS sweeps of the step, all its solves together (≤ max_iterations)
    "residual": "1",  # the solver's convergence measure at exit (relative)
    "converged": "",  # 1 if the criterion was met within the step's sweep budget, else 0
    "punch_force": "N",  # vertical reaction of the bed on the punch
    "punch_position": "m",  # height of the punch's lower face
    "rebuilds": "",  # candidate-table rebuilds so far
}


class StepLog:
    """A CSV file written one row per step.

    Parameters
    ----------
    path : str or path-like
        The CSV file; its directory is created if needed.
    columns : iterable of str, default :data:`DEFAULT_COLUMNS`
        Column names, in order; unique, non-empty.
    flush_every : int, default 1
        Rows between flushes to the operating system. One flush a row costs a system
        call, negligible beside an NSCD step; raise it for very cheap steps.
    append : bool, default False
        Continue an existing log (a restart) instead of replacing it: its header must
        name the same columns. A missing or empty file is started afresh.

    Raises
    ------
    InputError
        If a column name is invalid, the file cannot be opened, or (``append``) the
        existing header differs.

    Examples
    --------
    >>> with StepLog("out/steps.csv") as log:  # doctest: +SKIP
    ...     log.write({"step": 1, "time": 1e-3, "converged": True})
    """

    def __init__(
        self,
        path: str | os.PathLike,
        columns: Iterable[str] = DEFAULT_COLUMNS,
        *,
        flush_every: int = 1,
        append: bool = False,
    ) -> None:
        self.path = Path(path)
        self.columns = tuple(columns)
        for name in self.columns:
            if not isinstance(name, str) or not name.strip():
                raise InputError("columns", name, "a column name must be a non-empty string")
        duplicates = sorted({name for name in self.columns if self.columns.count(name) > 1})
        if duplicates:
            raise InputError("columns", duplicates, "column names must be unique")
        if not isinstance(flush_every, int) or flush_every < 1:
            raise InputError("flush_every", flush_every, "must be an integer >= 1")
        self.flush_every = flush_every
        self.rows_written = 0
        self._index = {name: k for k, name in enumerate(self.columns)}
        self._pending = 0

        resume = append and self.path.is_file() and self.path.stat().st_size > 0
        if resume:
            self._check_header()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # newline="" lets the csv module own line endings (RFC 4180 quoting).
            self._file = open(self.path, "a" if resume else "w", newline="", encoding="utf-8")
        except OSError as exc:
            raise InputError(str(self.path), "log", f"cannot be opened ({exc})") from exc
        self._writer = csv.writer(self._file, lineterminator="\n")
        if not resume:
            self._writer.writerow(self.columns)
            self._file.flush()

    def _check_header(self) -> None:
        try:
            with open(self.path, newline="", encoding="utf-8") as file:
                header = tuple(next(csv.reader(file), ()))
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            raise InputError(str(self.path), "header", f"cannot be read ({exc})") from exc
        if header != self.columns:
            raise InputError(
                str(self.path), list(header), f"existing header differs from {list(self.columns)}"
            )

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has been called."""
        return self._file.closed

    def write(self, values: Mapping[str, object]) -> None:
        """Append one row.

        Parameters
        ----------
        values : mapping of column name to value
            Numbers (Python or NumPy scalars), booleans, strings or None; columns not
            given, and None, are written empty.

        Raises
        ------
        InputError
            If a key is not one of the log's columns (a typo would otherwise be lost).
        ValueError
            If the log is closed, or a value is not a scalar.
        """
        if self._file.closed:
            raise ValueError(f"{self.path}: the log is closed")
        row = [""] * len(self.columns)
        for name, value in values.items():
            index = self._index.get(name)
            if index is None:
                raise InputError(
                    f"{self.path} column", name, f"is not a column of this log {self.columns}"
                )
            row[index] = _format(name, value)
        self._writer.writerow(row)
        self.rows_written += 1
        self._pending += 1
        if self._pending >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        """Hand the buffered rows to the operating system."""
        if not self._file.closed:
            self._file.flush()
        self._pending = 0

    def close(self) -> None:
        """Flush and close the file (idempotent)."""
        if not self._file.closed:
            self._file.flush()
            self._file.close()

    def __enter__(self) -> StepLog:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def __del__(self) -> None:
        # A log dropped without close() (e.g. on an exception) still keeps its rows.
        file = getattr(self, "_file", None)
        if file is not None and not file.closed:
            file.close()


def _format(name: str, value: object) -> str:
    """One CSV field: empty for None, 1/0 for booleans, repr for floats."""
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value.item()
    if value is None:
        return ""
    if isinstance(value, bool | np.bool_):
        return "1" if value else "0"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        return repr(float(value))  # also 'nan', 'inf', '-inf', which float() reads back
    if isinstance(value, str):
        return value
    raise ValueError(f"column {name!r}: {value!r} is not a scalar")
