"""Checkpoints of a run: the state of each part, composed into one file, and resuming.

A checkpoint (``state/checkpoint.h5``; the file format is :mod:`dem.io.checkpoint`, the
layout docs/state-format.md, "Checkpoints") is the scene plus the ``state()`` of every
other part of the run, each under its own name:

========== ==================================================================
``run``    the simulation's own: stage, the running loop, phase summaries, last report
``detector`` the detector's skin and references (:meth:`dem.detection.Detector.state`)
``forces`` the force average of the frozen network (:class:`dem.run.forces.ForceAverage`)
``heat``   the heat model (:meth:`dem.heating.HeatModel.state`), or None
``heat_outputs`` the heat outputs so far and the time of the next one
``outputs`` the writers (:mod:`dem.run.writers`): bytes of each CSV, frames written
========== ==================================================================

A part's state is a mapping of plain values and numpy arrays; :func:`compose` sends the
plain values to the JSON ``meta`` (bitwise for floats, :mod:`dem.io.checkpoint`) and the
arrays to HDF5 datasets, and :func:`decompose` puts each part back together, so that
``restore(state())`` is the identity for every part. Resuming (:func:`open_run`) checks
that the directory is a run directory with a checkpoint and that the case is its case.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from cases.loader import Case, load_case
from dem.detection import Detector
from dem.errors import InputError
from dem.io.checkpoint import Checkpoint, read_checkpoint, write_checkpoint
from dem.run.writers import LOG_COLUMNS
from dem.rundir import RunDirectory, package_versions
from dem.scene import Scene

__all__ = [
    "RESUMABLE_CHANGES",
    "TEMPORARIES",
    "changed_versions",
    "check_same_case",
    "compose",
    "decompose",
    "detector_state",
    "open_run",
    "remove_stale_temporaries",
    "restore_detector",
    "restore_parts",
    "resume",
    "run_state",
    "save",
]

#: Case keys that may differ between a run and its resumption (they change no result).
RESUMABLE_CHANGES = ("run.progress_interval", "run.checkpoint_every")


def compose(parts: Mapping[str, object]) -> tuple[dict, dict]:
    """(meta, arrays) of a checkpoint from the parts' states: arrays (and numpy scalars)
    to ``arrays``, every other value to ``meta``, nested mappings split alike."""
    meta: dict = {}
    arrays: dict = {}
    for key, value in parts.items():
        if isinstance(value, np.ndarray | np.generic):
            arrays[key] = value
        elif isinstance(value, Mapping):
            meta[key], inner = compose(value)
            if inner:
                arrays[key] = inner
        else:
            meta[key] = value
    return meta, arrays


def decompose(meta: Mapping, arrays: Mapping) -> dict:
    """The parts' states back from :func:`compose`'s (meta, arrays)."""
    out = dict(meta)
    for key, value in arrays.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = decompose(out[key], value)
        else:
            out[key] = value
    return out


def save(path: str | os.PathLike, scene: Scene, parts: Mapping[str, object]) -> None:
    """Write the checkpoint of ``scene`` and the parts' states to ``path``, atomically."""
    meta, arrays = compose(parts)
    write_checkpoint(path, scene, meta, arrays)


def run_state(simulation) -> dict:
    """The state of every part of ``simulation`` (a :class:`dem.run.Simulation`) besides
    its scene, by part (module docstring)."""
    sim = simulation
    return {
        "run": sim.progress.state(),
        "messages": sim.messages.state(),
        "detector": detector_state(sim.detector),
        "forces": sim.forces.state(),
        "heat": None if sim.heat is None else sim.heat.state(),
        "heat_outputs": sim.outputs.state(),
        "outputs": {
            "steps_csv": sim.steps_log.state(),
            "heat_csv": sim.heat_log.state(),
            "frames": sim.frames.state(),
        },
    }


def restore_parts(simulation, checkpoint: Checkpoint) -> Detector:
    """Restore every part of ``simulation`` from ``checkpoint`` (its scene is already the
    checkpoint's) and cut its outputs back to it; returns the detector to continue with."""
    sim = simulation
    parts = decompose(checkpoint.meta, checkpoint.arrays)
    sim.progress.restore(parts["run"])
    sim.messages.restore(parts["messages"])
    sim.forces.restore(parts["forces"])
    sim.outputs.restore(parts["heat_outputs"])
    if sim.heat is not None and parts["heat"] is not None:
        sim.heat.restore(parts["heat"])
    if sim.run_dir is not None:
        writers = parts["outputs"]
        sim.steps_log.restore(writers["steps_csv"], LOG_COLUMNS)
        if sim.outputs.started and sim.heat is not None:
            sim.heat_log.restore(writers["heat_csv"], sim.heat.columns())
        sim.frames.restore(writers["frames"], sim.scene.step)
        sim.run_dir.interrupted_path.unlink(missing_ok=True)  # a stop now undone
    return restore_detector(parts["detector"], sim.scene)


def detector_state(detector: Detector) -> dict:
    """The detector's skin (it may have widened), whether it has built a table, and its
    references (:meth:`dem.detection.Detector.state`)."""
    return {
        "alert_distance": detector.alert_distance,
        "skin": detector.skin,
        "fresh": detector.table is None,
        "references": detector.state(),
    }


def restore_detector(state: dict, scene: Scene) -> Detector:
    """The detector of :func:`detector_state`, on the scene's (restored) candidate table."""
    detector = Detector(
        dim=scene.dim, box=scene.box, alert_distance=state["alert_distance"], skin=state["skin"]
    )
    if not state["fresh"]:
        detector.restore(state["references"], scene.candidates)
    return detector


def _flat(table: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out |= _flat(value, name + ".")
        else:
            out[name] = value
    return out


def check_same_case(case: Case, stored: Case, directory: Path) -> None:
    """Refuse to resume a run with another case than its own (:data:`RESUMABLE_CHANGES`
    aside).

    Raises
    ------
    InputError
        naming the first key that differs, its value in the run and now.
    """
    given, then = _flat(case.resolved), _flat(stored.resolved)
    differ = sorted(
        key
        for key in given.keys() | then.keys()
        if key not in RESUMABLE_CHANGES and given.get(key) != then.get(key)
    )
    if differ:
        key = differ[0]
        raise InputError(
            "--resume",
            str(directory),
            f"was run with another case: {key} = {then.get(key)!r} there, {given.get(key)!r} now"
            + (f" (and {len(differ) - 1} more keys)" if len(differ) > 1 else ""),
        )


def open_run(
    directory: str | os.PathLike, case: Case | None = None
) -> tuple[Case, Checkpoint, RunDirectory]:
    """The case, the last checkpoint and the reopened run directory of ``directory``.

    Parameters
    ----------
    directory : a run directory written by a run (``demfem run --out DIR``)
    case : the case given on the command line, or None for the one the directory holds
        (``case.toml``); only the keys of :data:`RESUMABLE_CHANGES` may differ.

    Raises
    ------
    InputError
        not a run directory, no or a damaged checkpoint, or a different case.
    """
    directory = Path(directory)
    if not (directory / "case.toml").is_file():
        raise InputError("--resume", str(directory), "is not a run directory (no case.toml)")
    stored = load_case(directory / "case.toml")
    if case is None:
        case = stored
    else:
        check_same_case(case, stored, directory)
    checkpoint_path = directory / "state" / "checkpoint.h5"
    if not checkpoint_path.is_file():
        raise InputError(
            "--resume", str(directory), "holds no checkpoint (state/checkpoint.h5) to resume from"
        )
    checkpoint = read_checkpoint(checkpoint_path)
    remove_stale_temporaries(directory)
    return case, checkpoint, RunDirectory.reopen(directory)


#: The temporary files an atomic write leaves when its process is killed mid-write
#: (``dem.io.state.atomic_target``: ``.NAME.PID.HEX.tmp``), relative to the run directory.
TEMPORARIES = ("state/.*.tmp", "vtk/.*.tmp", ".*.tmp")


def remove_stale_temporaries(directory: str | os.PathLike) -> list[Path]:
    """Remove the temporary files a killed run left in its directory (a run being resumed
    is the only writer there); returns them."""
    directory = Path(directory)
    removed = []
    for pattern in TEMPORARIES:
        for path in directory.glob(pattern):
            if path.is_file():
                path.unlink(missing_ok=True)
                removed.append(path)
    return removed


def resume(factory: Callable, directory: str | os.PathLike, case: Case | None = None):
    """The simulation of the run in ``directory``, from its last checkpoint:
    ``factory(case, scene, run_dir, _checkpoint=checkpoint)`` (the Simulation class) on
    what :func:`open_run` returns; warns when package versions changed since the start.

    Raises
    ------
    InputError
        as :func:`open_run`, or a checkpoint missing what this version restores.
    """
    case, checkpoint, run_dir = open_run(directory, case)
    try:
        simulation = factory(case, checkpoint.scene, run_dir, _checkpoint=checkpoint)
    except (KeyError, IndexError, TypeError) as error:
        run_dir.close()
        raise InputError(
            str(run_dir.checkpoint_path),
            "/extra/checkpoint",
            f"incomplete or from another version of the workbench ({error!r} missing or wrong)",
        ) from None
    simulation.messages.versions_changed(changed_versions(directory))
    return simulation


def changed_versions(directory: str | os.PathLike) -> list[str]:
    """The packages whose version differs from the one the run in ``directory`` started
    with (``versions.json``), sorted; empty when the file is missing."""
    path = Path(directory) / "versions.json"
    if not path.is_file():
        return []
    then = json.loads(path.read_text())
    return sorted(k for k, v in package_versions().items() if then.get(k) != v)
