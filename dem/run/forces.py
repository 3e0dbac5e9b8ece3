"""The contact forces of the last mechanical steps, averaged for the frozen heat network.

The frozen network (``heat.freeze``) is built under the normal force of each candidate
averaged over the last ``heat.freeze_average_steps`` steps of the mechanical phase that ran
last (deposition, punching, the motion of a listed start), not under the last step's
impulses alone: a step stopped at its sweep cap leaves impulses that are not yet the
equilibrium's. A step counts only with the candidate table of the freeze (the same rows:
same keys), so the average is a mean of like with like.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from dem.contacts import CandidateTable

__all__ = ["ForceAverage"]


class ForceAverage:
    """The normal contact forces [N] of the last ``steps`` steps, each with its table's keys.

    Parameters
    ----------
    steps : how many steps are kept (``heat.freeze_average_steps``)
    """

    def __init__(self, steps: int) -> None:
        self._forces: deque[tuple[bytes, np.ndarray]] = deque(maxlen=steps)

    def __len__(self) -> int:
        return len(self._forces)

    def clear(self) -> None:
        """Forget every step (a new mechanical phase starts)."""
        self._forces.clear()

    def record(self, table: CandidateTable, normal_force: np.ndarray) -> None:
        """Keep the normal force [N] per row of ``table`` of the step just taken (copied)."""
        self._forces.append((table.keys().tobytes(), normal_force.copy()))

    def mean(self, table: CandidateTable, fallback: np.ndarray) -> np.ndarray:
        """Mean normal force per row of ``table`` over the kept steps with that table's
        rows; ``fallback`` [N] (per row) when none was kept with it."""
        keys = table.keys().tobytes()
        same = [force for table_keys, force in self._forces if table_keys == keys]
        if not same:
            return fallback
        return np.mean(same, axis=0)

    # ------------------------------------------------------------------ restarts
    def state(self) -> dict:
        """The kept steps as a few arrays: each distinct key block once (they are mostly all
        the same, and one HDF5 dataset costs ~0.4 ms to create), the forces concatenated."""
        blocks: dict[bytes, int] = {}
        for keys, _ in self._forces:
            blocks.setdefault(keys, len(blocks))
        return {
            "count": len(self._forces),
            "keys": np.frombuffer(b"".join(blocks), dtype=np.uint8).copy(),
            "key_bytes": np.array([len(keys) for keys in blocks], dtype=np.int64),
            "key_block": np.array([blocks[keys] for keys, _ in self._forces], dtype=np.int64),
            "force": np.concatenate([force for _, force in self._forces] or [np.zeros(0)]),
            "force_count": np.array([len(force) for _, force in self._forces], dtype=np.int64),
        }

    def restore(self, state: dict) -> None:
        """Continue from :meth:`state`."""
        data = np.asarray(state["keys"], dtype=np.uint8).tobytes()
        key_ends = np.cumsum(np.atleast_1d(state["key_bytes"])).tolist()
        blocks = [data[start:end] for start, end in zip([0, *key_ends][:-1], key_ends, strict=True)]
        force_ends = np.cumsum(np.atleast_1d(state["force_count"])).tolist()
        force = np.asarray(state["force"], dtype=np.float64)
        self._forces.clear()
        for k, block in enumerate(np.atleast_1d(state["key_block"]).tolist()[: state["count"]]):
            start = force_ends[k - 1] if k else 0
            self._forces.append((blocks[block], force[start : force_ends[k]].copy()))
