"""The run of a case, as parts.

* :mod:`dem.run.simulation` — :class:`Simulation`: the stages and the step loop; its
  ``run()`` docstring is the order of a run;
* :mod:`dem.run.writers` — steps.csv, heat.csv, state and VTU frames;
* :mod:`dem.run.heat_steps` — a heat step with its guards, and the heat outputs;
* :mod:`dem.run.guards` — blow-up and rest checks, functions of the scene, the step
  report and the limits;
* :mod:`dem.run.forces` — the force average the frozen network is built under;
* :mod:`dem.run.checkpoint` — a checkpoint as the states of the parts; resuming;
* :mod:`dem.run.interrupt` — stopping cleanly on a signal;
* :mod:`dem.run.observers` — what a run tells the code watching it;
* :mod:`dem.run.phases`, :mod:`dem.run.messages` — where the run is; what it logs.

No part imports :class:`Simulation`; it composes them.
"""

from dem.run.checkpoint import RESUMABLE_CHANGES
from dem.run.guards import kinetic_energy
from dem.run.observers import OBSERVER_EVENTS, Observer
from dem.run.phases import STAGES, PhaseSummary
from dem.run.simulation import Simulation
from dem.run.writers import LOG_COLUMNS

__all__ = [
    "LOG_COLUMNS",
    "OBSERVER_EVENTS",
    "RESUMABLE_CHANGES",
    "STAGES",
    "Observer",
    "PhaseSummary",
    "Simulation",
    "kinetic_energy",
]
