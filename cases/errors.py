"""The workbench's errors, at the bottom of its import graph.

Every package (``cases``, ``dem``, ``fem_reference``, ``coupling``) imports its errors from
here, and this module imports nothing of theirs: so the case layer and the FEM reference
can raise them without importing the DEM, and no import cycle runs through them
(tests/test_imports.py). :mod:`dem.errors` re-exports them.

A user error (a malformed case file, an impossible value, an unreadable file) is reported
by the command line as one line naming the field and the value, with no traceback, and a
distinct exit code (:data:`EXIT_INPUT_ERROR`). Anything else is a bug and keeps its
traceback.
"""

from __future__ import annotations

__all__ = [
    "EXIT_INPUT_ERROR",
    "EXIT_RUN_FAILED",
    "EXIT_WRITE_FAILED",
    "InputError",
    "RunError",
    "WriteError",
]

#: Exit code of the ``demfem`` command for invalid input (case, override or file).
EXIT_INPUT_ERROR = 3
#: Exit code of the ``demfem`` command when a run stopped on a numerical failure.
EXIT_RUN_FAILED = 4
#: Exit code of a run stopped because an output could not be written (disk full,
#: read-only, a file where a folder should be, an unencodable name).
EXIT_WRITE_FAILED = 7


class InputError(ValueError):
    """Invalid user input: names the field, the offending value and what was expected.

    Parameters
    ----------
    field : str
        Dotted path of the offending entry, e.g. ``"particles.radius_min"``, or a file path.
    value : object
        The value that was given.
    reason : str
        What is wrong, phrased so that ``f"{field} = {value!r}: {reason}"`` reads well.
    """

    def __init__(self, field: str, value: object, reason: str) -> None:
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(f"{field} = {_short(value)}: {reason}")


class RunError(RuntimeError):
    """A run stopped on a numerical failure (blow-up, NaN); the last good state is on disk."""


class WriteError(RunError):
    """An output of the run could not be written; the last checkpoint is intact (every
    checkpoint is written atomically), so ``--resume`` continues from it once the cause
    is fixed."""


def _short(value: object, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
