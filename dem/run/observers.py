"""Observers: what a run tells the code that watches it.

An observer is any object; :class:`Observers` calls whichever of the methods of
:class:`Observer` it defines (the others are skipped), in the order the observers were
added. The comparison captures the frozen network with ``on_freeze``, the benchmarks time
a phase with ``on_step``, the checkpoint tests stop a run with ``on_clean_point``, a
notebook records what it needs — none of them touching the simulation's private state.
Observers must not change the scene.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

__all__ = ["OBSERVER_EVENTS", "Observer", "Observers"]

#: The methods an observer may define.
OBSERVER_EVENTS = ("on_step", "on_heat_output", "on_freeze", "on_clean_point")


class Observer(Protocol):
    """The methods an observer may define (each optional)."""

    def on_step(self, simulation, report, phase: str) -> None:
        """After each NSCD step that passed the blow-up checks, its row logged, its heat
        advanced and its frame written (``report``: :class:`dem.nscd.StepReport`, ``phase``:
        the phase's name)."""

    def on_heat_output(self, simulation, row: dict) -> None:
        """At each heat output, with the entry just appended to ``simulation.heat_outputs``
        (the heat.csv row and ``"temperature"`` (N,) [K])."""

    def on_freeze(self, simulation, network) -> None:
        """Right after the frozen heat network is built: ``simulation.scene`` is then the
        state of the freeze; ``network.conductance`` and ``network.radiation`` [W/K] are per
        row of ``simulation.scene.candidates`` (:class:`dem.thermal.HeatNetwork`)."""

    def on_clean_point(self, simulation) -> None:
        """At every clean point (between two steps, between two stages), before the stop
        and checkpoint checks; raising KeyboardInterrupt there is a clean Ctrl-C."""


class Observers:
    """The observers of one run, by event."""

    def __init__(self) -> None:
        self._methods: dict[str, list[Callable]] = {event: [] for event in OBSERVER_EVENTS}

    def add(self, observer: object) -> None:
        """Call ``observer``'s methods of :data:`OBSERVER_EVENTS` from now on."""
        for event in OBSERVER_EVENTS:
            method = getattr(observer, event, None)
            if method is not None:
                self._methods[event].append(method)

    def notify(self, event: str, simulation, *args) -> None:
        """Call every observer's ``event`` method with ``simulation`` and ``args``."""
        for method in self._methods[event]:
            method(simulation, *args)
