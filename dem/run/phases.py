"""Where a run is: its stages, the summary of each phase, the state of the running loop.

A run goes through :data:`STAGES` in order; a stage runs at most one *loop* (a phase: the
steps of the deposition, of the punching, of the heating), whose :class:`Loop` holds what
continuing it after a checkpoint needs, and whose :class:`PhaseSummary` is what the
summary table and ``metrics.json`` report. :class:`RunProgress` holds them all, with the
stage, for the checkpoint.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np

from cases.loader import Case
from dem.errors import InputError
from dem.nscd import StepReport

__all__ = ["STAGES", "Loop", "PhaseSummary", "RunProgress", "stage_plan"]

#: The stages of a run, in order ("finishing": the last frame; "done": nothing left).
STAGES = ("start", "deposition", "punching", "heating", "finishing", "done")


def stage_plan(case: Case, punch: bool, heat: bool) -> dict[str, bool]:
    """Which stages a case runs (``punch``: the scene has one; ``heat``: heat is on)."""
    start = case.particles.initial
    return {
        "deposit": start == "loose" and case.run.deposit,
        "punching": punch and case.run.duration > 0,
        # A listed start without a punch (an incline, a column) moves for run.duration.
        "motion": not punch and start == "list" and case.run.duration > 0,
        "heating": heat and case.heat.duration > 0,
    }


@dataclass
class PhaseSummary:
    """What a phase did: its name, steps, simulated and wall time [s], solver statistics,
    whether it ended at rest, its last step's contacts and punch force [N]."""

    name: str
    steps: int = 0
    simulated_time: float = 0.0
    wall_time: float = 0.0
    sweeps: int = 0
    unconverged: int = 0
    at_rest: bool = False
    contacts: int = 0
    punch_force: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def sweeps_per_step(self) -> float:
        return self.sweeps / self.steps if self.steps else 0.0

    def state(self) -> dict:
        """Plain values (JSON-able) for a checkpoint."""
        return asdict(self)

    @classmethod
    def from_state(cls, state: dict) -> PhaseSummary:
        return cls(**state)


@dataclass
class Loop:
    """Where the loop of a phase is: what a checkpoint needs to continue it.

    Attributes
    ----------
    name : the phase's name
    done : iterations completed
    start_time : simulated time at the loop's start [s]
    calm_steps : consecutive steps meeting the rest criteria
    previous_set : loaded contacts of the last step (sorted int64 codes), or None
    wall_before : wall time spent in the loop before this process took it up [s]
    resumed_at : ``time.perf_counter()`` when this process took the loop up [s]
    """

    name: str
    done: int = 0
    start_time: float = 0.0
    calm_steps: int = 0
    previous_set: np.ndarray | None = None
    wall_before: float = 0.0
    resumed_at: float = 0.0

    def wall_time(self) -> float:
        """Wall time spent in the loop so far, over every process that ran it [s]."""
        return self.wall_before + time.perf_counter() - self.resumed_at

    def state(self) -> dict:
        """Plain values and the contact-set array, for a checkpoint."""
        return {
            "name": self.name,
            "done": self.done,
            "start_time": self.start_time,
            "calm_steps": self.calm_steps,
            "previous_set": None if self.previous_set is None else self.previous_set.copy(),
            "wall_time": self.wall_time(),
        }

    @classmethod
    def from_state(cls, state: dict) -> Loop:
        previous = state["previous_set"]
        return cls(
            state["name"],
            done=int(state["done"]),
            start_time=float(state["start_time"]),
            calm_steps=int(state["calm_steps"]),
            previous_set=None if previous is None else np.asarray(previous, dtype=np.int64),
            wall_before=float(state["wall_time"]),
        )


@dataclass
class RunProgress:
    """Where the run is, as a checkpoint keeps it.

    Attributes
    ----------
    stage : one of :data:`STAGES`
    loop : the running loop, or None between two stages
    phases : the summary of every phase so far
    punch_at_rest : whether the last mechanical phase ended at rest (the freeze needs it)
    punch_peak_force : the largest force the driven punch carried so far [N]
    last_report : the last NSCD step's report, or None
    """

    stage: str = "start"
    loop: Loop | None = None
    phases: list[PhaseSummary] = field(default_factory=list)
    punch_at_rest: bool = True
    punch_peak_force: float = 0.0
    last_report: StepReport | None = None

    def open_loop(self, name: str, now: float) -> tuple[PhaseSummary, Loop, bool]:
        """The summary and loop of the phase ``name``: the running one if it is that phase
        (taken up after a checkpoint), else new, starting at simulated time ``now`` [s].
        Returns (summary, loop, whether it is new)."""
        fresh = self.loop is None or self.loop.name != name
        if fresh:
            self.phases.append(PhaseSummary(name))
            self.loop = Loop(name, start_time=now)
        self.loop.resumed_at = time.perf_counter()
        return self.phases[-1], self.loop, fresh

    def bore(self, force: float) -> bool:
        """Keep the largest force [N] the driven punch carried (:attr:`punch_peak_force`);
        True at the step it first bears on the bed."""
        first = self.punch_peak_force <= 0.0 < force
        self.punch_peak_force = max(self.punch_peak_force, force)
        return first

    @property
    def where(self) -> tuple[str, str | None, int]:
        """(stage, the running loop's phase name or None, its steps done)."""
        loop = self.loop
        return (self.stage, None, 0) if loop is None else (self.stage, loop.name, loop.done)

    def where_text(self) -> str:
        """Where the run is, for a message."""
        if self.loop is not None:
            return f"{self.loop.name}, {self.loop.done} steps into it"
        return f"before {self.stage}" if self.stage not in ("finishing", "done") else "at the end"

    def state(self) -> dict:
        """Plain values and arrays, for a checkpoint."""
        report = self.last_report
        return {
            "stage": self.stage,
            "loop": None if self.loop is None else self.loop.state(),
            "phases": [phase.state() for phase in self.phases],
            "punch_at_rest": self.punch_at_rest,
            "punch_peak_force": self.punch_peak_force,
            "last_report": None if report is None else {**vars(report)},
        }

    def restore(self, state: dict) -> None:
        """Continue from :meth:`state`.

        Raises
        ------
        InputError
            an unknown stage.
        """
        if state["stage"] not in STAGES:
            raise InputError(
                "checkpoint.stage", state["stage"], f"must be one of {', '.join(STAGES)}"
            )
        self.stage = state["stage"]
        self.loop = None if state["loop"] is None else Loop.from_state(state["loop"])
        self.phases = [PhaseSummary.from_state(phase) for phase in state["phases"]]
        self.punch_at_rest = bool(state["punch_at_rest"])
        self.punch_peak_force = float(state.get("punch_peak_force", 0.0))  # older checkpoints
        report = state["last_report"]
        if report is not None:
            # Fields this version does not know are dropped.
            known = {
                key: value
                for key, value in report.items()
                if key in StepReport.__dataclass_fields__
            }
            known["wall_force"] = np.array(known["wall_force"], dtype=np.float64)
            self.last_report = StepReport(**known)
