"""The former home of the run, kept so that existing imports go on working: the run is
now the package :mod:`dem.run` (``from dem.run import Simulation``)."""

from dem.run import (
    LOG_COLUMNS,
    OBSERVER_EVENTS,
    RESUMABLE_CHANGES,
    STAGES,
    PhaseSummary,
    Simulation,
    kinetic_energy,
)

__all__ = [
    "LOG_COLUMNS",
    "OBSERVER_EVENTS",
    "RESUMABLE_CHANGES",
    "STAGES",
    "PhaseSummary",
    "Simulation",
    "kinetic_energy",
]
