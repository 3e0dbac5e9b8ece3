"""The key DSL of the case schema: :func:`key` makes a dataclass field carrying a case
key's unit, documentation and check; :class:`Check` and the common checks; the one °C ↔ K
conversion (:func:`kelvin`, :func:`celsius`).

The sections' dataclasses (:mod:`cases.spec_scene`, :mod:`cases.spec_run`) are written in
this DSL; :mod:`cases.schema` gathers them and generates ``docs/cases.md`` from the
fields' metadata (:func:`describe_default`, :func:`check_text`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import MISSING, dataclass, field

__all__ = [
    "CELSIUS_TO_KELVIN",
    "REQUIRED",
    "Check",
    "above_absolute_zero",
    "between",
    "celsius",
    "check_text",
    "describe_default",
    "file_key",
    "kelvin",
    "key",
    "nonnegative",
    "one_of",
    "poisson",
    "positive",
    "positive_vector",
]

#: Marks a key without default: the case file must give it.
REQUIRED = MISSING
CELSIUS_TO_KELVIN = 273.15


def kelvin(celsius: float) -> float:
    """°C → K. The workbench's one conversion (DESIGN.md): the loader's, and what reads a
    resolved case file's tables (in the file's °C) directly, as the report does."""
    return float(celsius) + CELSIUS_TO_KELVIN


def celsius(kelvin: float) -> float:
    """K → °C, to show a temperature the way the case files give it."""
    return float(kelvin) - CELSIUS_TO_KELVIN


@dataclass(frozen=True)
class Check:
    """A validity test with its wording: ``check(value)`` is None or what is wrong."""

    text: str
    test: Callable[[object], bool]

    def __call__(self, value: object) -> str | None:
        return None if self.test(value) else f"must be {self.text}"


positive = Check("> 0", lambda v: v > 0)
nonnegative = Check(">= 0", lambda v: v >= 0)
above_absolute_zero = Check("above absolute zero (> -273.15 °C)", lambda v: v > -CELSIUS_TO_KELVIN)
positive_vector = Check("a list of values > 0", lambda v: all(x > 0 for x in v))
poisson = Check("in (-1, 0.5)", lambda v: -1 < v < 0.5)


def between(low: float, high: float) -> Check:
    return Check(f"in [{low}, {high}]", lambda v: low <= v <= high)


def one_of(*choices: object) -> Check:
    return Check("one of " + ", ".join(map(repr, choices)), lambda v: v in choices)


def key(
    default: object = REQUIRED,
    unit: str = "-",
    doc: str = "",
    check: Check | None = None,
    kind: str | None = None,
    celsius: bool = False,
    derived: str = "",
) -> object:
    """A case key: a dataclass field carrying its unit, documentation and check.

    Parameters
    ----------
    default : the value when the file omits the key; :data:`REQUIRED` if it must be given
    unit : SI unit of the value held in the typed object (``"K"`` for temperatures)
    doc : one-line description for ``docs/cases.md``
    check : returns None when the value is valid, else what is wrong
    kind : ``"vector"`` for a list of floats whose length is the case's ``dim``
    celsius : the file gives the value in °C under the key ``<name>_celsius``; the typed
        object holds K
    derived : when the default depends on other keys, how it is computed (documentation;
        the loader computes it)
    """
    metadata = {
        "unit": unit,
        "doc": doc,
        "check": check,
        "kind": kind,
        "celsius": celsius,
        "derived": derived,
    }
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata=metadata)
    return field(default=default, metadata=metadata)


def file_key(f) -> str:
    """The name of a field's key in the case file."""
    return f"{f.name}_celsius" if f.metadata.get("celsius") else f.name


def describe_default(f) -> str:
    if f.metadata.get("derived"):
        return f.metadata["derived"]
    if f.default is not MISSING:
        return repr(f.default) if not isinstance(f.default, str) else f'"{f.default}"'
    if f.default_factory is not MISSING:
        return repr(f.default_factory())
    return "required"


def check_text(check: Check | None) -> str:
    return "" if check is None else check.text.replace("|", "\\|")
