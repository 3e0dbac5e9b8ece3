"""JIT policy in one place (STYLE.md, rule 4).

Every numba kernel of the package is compiled with these flags: cached on disk, no
fastmath (bitwise reproducibility in the deterministic mode), and ``parallel`` only for
kernels where no two threads write the same place. ``NUMBA_CACHE_DIR`` is honoured by
numba itself; the set-up script sets it for read-only installs and CI.
"""

from __future__ import annotations

import os

__all__ = ["JIT", "JIT_PARALLEL", "deterministic"]

#: Flags for sequential kernels.
JIT = {"cache": True, "fastmath": False, "nogil": True}
#: Flags for kernels safe to run with ``prange`` (each iteration writes its own slots).
JIT_PARALLEL = {**JIT, "parallel": True}


def deterministic() -> bool:
    """True when ``DEMFEM_DETERMINISTIC=1``: every run of the process is then in
    deterministic mode, as with ``run.deterministic = true`` (:class:`dem.run.Simulation`
    sets numba to one thread), whatever its case says."""
    return os.environ.get("DEMFEM_DETERMINISTIC", "0") == "1"
