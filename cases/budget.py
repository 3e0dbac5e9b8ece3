"""What a case will allocate and how long it will step, checked before anything runs.

A case with ``particles.count = 1e9`` used to fail at once with a MemoryError traceback,
one with 1e7 ran for 104 s and wrote 1.86 GB before failing, ``lattice.columns = 200000``
tried to allocate 298 GiB, and ``mechanics.dt = 1e-40`` would step for ever (issue 14,
finding 6). :func:`check_case` estimates the memory a run of the case needs from its
sizes and compares it with the memory available, and counts the steps its durations ask
for; either beyond its limit is one line naming the key, the estimate and the limit
(:class:`cases.errors.InputError`, exit 3). :func:`check_count` is the same for any count
of things of a known size (a sweep's grid of points).

The estimate is a model, not a measurement of the allocator: it is meant to refuse a size
that cannot fit by a wide margin, never one that would.
"""

from __future__ import annotations

import math
import os

from cases.errors import InputError

__all__ = [
    "MAX_STEPS",
    "PARTICLE_BYTES",
    "available_memory",
    "check_case",
    "check_count",
    "estimate_bytes",
    "format_bytes",
]

#: Bytes a particle costs a run, by dimension: its arrays (position, velocity, spin,
#: radius, material, mass, inertia, temperature, heat capacity: 15 doubles in 3D) held
#: about four times (the scene, the step's snapshot, the middle configuration, the
#: checkpoint being written), and its share of the candidate table (about 6 candidates a
#: particle in 2D, 12 in 3D, each 3 integers, 1 + 3·dim doubles and a status; the table
#: and its carried copy) and of the heat network (a sparse row per particle, its
#: factorisation). A rounded upper estimate.
PARTICLE_BYTES = {2: 2048, 3: 4096}
#: Steps a duration may ask for (run.duration / mechanics.dt, heat.duration / heat.dt):
#: 1e9 mechanical steps are more than a week at the flagship's 1 ms of wall time a step.
MAX_STEPS = 1e9


def available_memory() -> int | None:
    """Memory available to a new allocation [bytes] (Linux ``MemAvailable``, else the
    physical memory), or None when it cannot be told."""
    try:
        with open("/proc/meminfo", encoding="ascii") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, OSError, ValueError):
        return None


def format_bytes(count: float) -> str:
    """``count`` bytes in binary units (``"1.5 GiB"``)."""
    for unit, scale in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if count >= scale:
            return f"{count / scale:.3g} {unit}"
    return f"{count:.0f} B"


def check_count(
    field: str, value: object, count: float, bytes_each: float, what: str,
    available: int | None = None,
) -> None:  # fmt: skip
    """Refuse ``count`` things of ``bytes_each`` bytes when they cannot fit in memory.

    Parameters
    ----------
    field, value : the key that sets the count and its value, for the message
    count : how many [-]
    bytes_each : the bytes one costs [bytes]
    what : what they are, plural ("particles", "grid points")
    available : the memory available [bytes] (default :func:`available_memory`)

    Raises
    ------
    InputError
        naming ``field``, the value, the estimate and the memory available.
    """
    available = available_memory() if available is None else available
    needed = float(count) * float(bytes_each)
    if available is not None and needed > available:
        raise InputError(
            field, value,
            f"{count:.3g} {what} need about {format_bytes(needed)} of memory "
            f"({format_bytes(bytes_each)} each), more than the {format_bytes(available)} "
            "available",
        )  # fmt: skip


def estimate_bytes(tables: dict) -> float:
    """The memory a run of the resolved case ``tables`` (file units) needs [bytes]."""
    dim = tables["case"]["dim"]
    return float(tables["particles"]["count"]) * PARTICLE_BYTES.get(dim, PARTICLE_BYTES[3])


def check_case(tables: dict, available: int | None = None) -> None:
    """Refuse a resolved case (``tables``, file units, every default filled in) whose run
    cannot fit in memory or would take more than :data:`MAX_STEPS` steps.

    Raises
    ------
    InputError
        naming the key (``particles.count``, or ``lattice.columns`` when the lattice sets
        the count; ``mechanics.dt``, ``heat.dt``), the estimate and the limit.
    """
    particles = tables["particles"]
    count = particles["count"]
    if particles["initial"] == "lattice":
        field, value = "lattice.columns", tables["lattice"]["columns"]
    else:
        field, value = "particles.count", count
    dim = tables["case"]["dim"]
    check_count(field, value, count, PARTICLE_BYTES.get(dim, PARTICLE_BYTES[3]),
                "particles", available)  # fmt: skip
    mechanics, run, heat = tables["mechanics"], tables["run"], tables["heat"]
    spans = [
        # The coupled heating (heat.freeze = false) steps the mechanics too.
        (
            "mechanics.dt",
            mechanics["dt"],
            max(
                run["duration"], run["deposition_time"], 0.0 if heat["freeze"] else heat["duration"]
            ),
        ),
        ("heat.dt", heat["dt"], heat["duration"] if heat["enabled"] else 0.0),
    ]
    for field, dt, duration in spans:
        if dt > 0 and duration > 0:
            steps = duration / dt
            if not math.isfinite(steps) or steps > MAX_STEPS:
                raise InputError(
                    field, dt,
                    f"makes {steps:.3g} steps of a duration of {duration:g} s, more than "
                    f"{MAX_STEPS:.0e} (a step this small never ends)",
                )  # fmt: skip
