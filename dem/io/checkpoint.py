"""The checkpoint file: a state file plus where the run is, for ``demfem run --resume``.

A checkpoint is a :mod:`dem.io.state` file (the whole :class:`~dem.scene.Scene`, bitwise)
whose ``/extra/checkpoint`` group holds the rest of a run's state: the phase it is in and
its loop's progress, the detector's references, the thermal stepper and its ledger, the
heat network, the contact forces kept for the frozen network's average, the outputs
written so far. The layout is in ``docs/state-format.md`` (section "Checkpoints"); what
goes in it is decided by :mod:`dem.run.checkpoint` (the state of each part of the run),
which hands this module two things:

* ``meta``: a JSON-able mapping of plain values (stage, counters, summaries, ledger). It is
  stored as one JSON string: Python writes a float with ``repr`` and reads it back as the
  same float, so the round trip is bitwise, infinities and NaN included;
* ``arrays``: named numeric arrays, or nested mappings of them (HDF5 datasets, bitwise).

Writing is atomic (write-then-rename, fsync'ed: :func:`dem.io.state.write_state`), so a
run killed while checkpointing keeps its previous checkpoint.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dem.errors import InputError
from dem.io.state import read_extra, read_state, write_state
from dem.scene import Scene

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "Checkpoint",
    "bytes_array",
    "read_checkpoint",
    "write_checkpoint",
]

#: Value of ``/extra/checkpoint/format``.
CHECKPOINT_FORMAT = "demfem-checkpoint"
#: Value of ``/extra/checkpoint/version``; bumped on any incompatible change (2: one entry
#: per part of the run, dem.run.checkpoint).
CHECKPOINT_VERSION = 2


@dataclass
class Checkpoint:
    """What :func:`read_checkpoint` returns: the scene, the plain values and the arrays."""

    scene: Scene
    meta: dict
    arrays: dict


def write_checkpoint(
    path: str | os.PathLike, scene: Scene, meta: Mapping, arrays: Mapping[str, object]
) -> None:
    """Write a checkpoint of ``scene`` with the run's ``meta`` (JSON-able) and ``arrays``.

    Raises
    ------
    ValueError
        If ``meta`` is not JSON-able or an array is not numeric (a bug of the caller).
    InputError
        If the file cannot be written.
    """
    record = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        # allow_nan: inf and NaN (a report's min_gap with no contact) round-trip too.
        "meta": json.dumps(meta, allow_nan=True),
        "arrays": dict(arrays),
    }
    write_state(path, scene, extra={"checkpoint": record})


def read_checkpoint(path: str | os.PathLike) -> Checkpoint:
    """Read a checkpoint written by :func:`write_checkpoint`.

    Raises
    ------
    InputError
        If the file is missing, damaged, not a state file, or a state file that is not a
        checkpoint of a known version.
    """
    path = Path(path)
    scene = read_state(path, ordered=True)  # a run continues from its table
    record = read_extra(path).get("checkpoint")
    if not isinstance(record, dict) or record.get("format") != CHECKPOINT_FORMAT:
        raise InputError(str(path), "/extra/checkpoint", "not a checkpoint (a plain state file?)")
    version = record.get("version")
    if version != CHECKPOINT_VERSION:
        raise InputError(
            str(path),
            version,
            f"unsupported checkpoint version (this reader knows version {CHECKPOINT_VERSION})",
        )
    try:
        meta = json.loads(record["meta"])
    except (KeyError, TypeError, json.JSONDecodeError) as error:
        raise InputError(str(path), "/extra/checkpoint/meta", f"unreadable ({error})") from None
    # 0-d values come back as Python scalars, groups as dicts (dem.io.state.read_extra).
    return Checkpoint(scene=scene, meta=meta, arrays=record.get("arrays", {}))


def bytes_array(data: bytes) -> np.ndarray:
    """Raw bytes as a uint8 array (to store an exact byte key in HDF5)."""
    return np.frombuffer(data, dtype=np.uint8).copy()
