"""The workbench's errors (:class:`InputError`, exit code 3; :class:`RunError`, exit code 4),
re-exported from :mod:`cases.errors`, where they are defined at the bottom of the import
graph so that the case layer and the FEM reference use them without importing the DEM."""

from cases.errors import (
    EXIT_INPUT_ERROR,
    EXIT_RUN_FAILED,
    EXIT_WRITE_FAILED,
    InputError,
    RunError,
    WriteError,
)

__all__ = [
    "EXIT_INPUT_ERROR",
    "EXIT_RUN_FAILED",
    "EXIT_WRITE_FAILED",
    "InputError",
    "RunError",
    "WriteError",
]
