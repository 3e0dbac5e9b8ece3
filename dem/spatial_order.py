"""The order the sweeps of a large solve visit its contacts, and the body arrays they touch.

Step 6 of :func:`dem.nscd.nscd_step`. Solves of at least ``SPATIAL_ORDER_ROWS`` contacts are
swept in the Morton order of their contact points (:func:`spatial_rows`), over copies of the
body arrays stored in the order the sweep first touches them (:func:`relabelled_sweeps`): on
a shuffled bed a contact-sweep cost 57 ns of CPU at 10³ spheres and 152 at 10⁵ in the
table's order, 55 in this one (benchmarks/bench_scale.py --probe; docs/performance.md,
"Scale"). The cause is the cache misses on the bodies, not the contact arrays' bandwidth.
The sweeps of these solves run over the compact copies of :mod:`dem._kernels.compact_sweep`
(113 B a 3D contact against 160, one record a body, the local law without divisions,
the next bodies prefetched): the real 10⁵ step-78 solve 52.5 → 43.8 ns CPU a
contact-sweep (bench_scale.py --kernel), the result the standard kernel's to rounding.
Solves of ``COMPACT_ROWS`` to ``SPATIAL_ORDER_ROWS`` contacts run over the same compact
copies in the table's order (:func:`swept_over_copies`).
"""

from __future__ import annotations

import numpy as np

from dem._kernels import compact_sweep, gauss_seidel
from dem._kernels import nscd as kernels
from dem.contacts import SPHERE_PUNCH, SPHERE_SPHERE

__all__ = [
    "COMPACT_LAYOUT",
    "COMPACT_ROWS",
    "MORTON_ORDER",
    "SPATIAL_ORDER_ROWS",
    "relabelled_sweeps",
    "spatial_rows",
    "swept_over_copies",
]

#: Solves of at least this many contacts sweep them in the Morton order of their contact
#: points (:func:`spatial_rows`) instead of the table's (kind, candidate, antagonist)
#: order, and (serial sweeps) over copies of the body arrays stored in the order the sweep
#: first touches them (:func:`relabelled_sweeps`). Below it, the table's order, bitwise
#: the sweeps of before (the flagship: about 2000 contacts). Measured (bench_scale.py,
#: the widened deposition's first 78 steps): 75.9 → 53.6–56.2 ns CPU a contact-sweep at
#: 10⁵ spheres, the sweeps a step unchanged; at 10⁴ the order applied to every solve gave
#: 40.3 against 44.8. Not lower: with 10 000 the 8800-sphere deep bed (~27 000 contacts)
#: took 408 sweeps a step against 330 in the table order (one run each, not resolved).
SPATIAL_ORDER_ROWS = 50_000

#: Solves of at least this many contacts, and below ``SPATIAL_ORDER_ROWS``, are swept in
#: the table's order over the compact copies (:func:`relabelled_sweeps`,
#: :func:`swept_over_copies`): the layout without the Morton order, which moved the deep
#: bed's sweeps. Measured (bench_scale.py --spatial-rows 10000 --table-order, 17 December):
#: the widened 10⁴ deposition's kernel 44.5/42.6 → 39.6 ns CPU a contact-sweep with the
#: sweeps a step identical; the 8800-sphere deep bed's first 300 steps 186.8 → 163.2 s
#: (646 → 666 sweeps a step: rounding in a chaotic deposition). 20 000, not 10 000: the
#: bundled cases (at most 2500 spheres, about three contacts a sphere at rest) stay
#: bitwise the standard kernel's with a margin.
COMPACT_ROWS = 20_000

#: The sweeps of :func:`relabelled_sweeps` over the compact copies of
#: :mod:`dem._kernels.compact_sweep` (fewer bytes a contact, no division: the standard
#: sweeps' result to rounding); False: the standard arrays over relabelled bodies, bitwise
#: the sweeps in place (benchmarks/bench_scale.py --kernel compares both).
COMPACT_LAYOUT = True


#: Solves of ``SPATIAL_ORDER_ROWS`` and up are swept in the Morton order; False: in the
#: table's order, still over the compact copies (the order and the layout are separable;
#: benchmarks/bench_scale.py --table-order measures the layout alone).
MORTON_ORDER = True


def swept_over_copies(count: int) -> bool:
    """Whether a serial solve of ``count`` contacts is swept by :func:`relabelled_sweeps`
    (over copies of the body arrays, compact with ``COMPACT_LAYOUT``): from
    ``COMPACT_ROWS`` contacts, or from ``SPATIAL_ORDER_ROWS`` if that is lower."""
    return count >= min(COMPACT_ROWS, SPATIAL_ORDER_ROWS)


def spatial_rows(rows: np.ndarray, kind: np.ndarray, point: np.ndarray) -> np.ndarray:
    """The solved ``rows`` (ascending table rows) in the order the sweeps visit them: the
    table's own below ``SPATIAL_ORDER_ROWS`` (or without ``MORTON_ORDER``), else by kind,
    then by the Morton code of their contact points ``point[rows]`` (ties in table order;
    :func:`dem._kernels.nscd.spatial_order`)."""
    if rows.size < SPATIAL_ORDER_ROWS or not MORTON_ORDER:
        return rows
    order = np.empty(rows.size, dtype=np.int64)
    kernels.spatial_order(kind[rows], np.ascontiguousarray(point[rows]), order)
    return rows[order]


def relabelled_sweeps(
    common: tuple,
    order: np.ndarray | None,
    symmetric: bool,
    relaxation: float | None,
    tolerance: float,
    budget: int,
) -> tuple[int, float]:
    """The serial sweeps over copies of the body arrays in the order the sweep first
    touches the bodies (:func:`dem._kernels.nscd.first_touch_labels`: a first touch is the
    next entry, not a cache miss), velocities and spins copied back after: the same
    arithmetic in the same order, bitwise the sweeps on the bodies in place (standard
    arrays).

    With ``COMPACT_LAYOUT`` (and no force-driven punch contact) the copies are the compact
    ones of :mod:`dem._kernels.compact_sweep` (contacts in their sweep order, 113 B a 3D
    contact against 160, one record a body; the result to rounding), impulses and
    statuses copied back to their rows; else the standard arrays, bodies relabelled."""
    kind, candidate, antagonist = common[0], common[1], common[2]
    radius, inv_mass, inv_inertia = common[8], common[9], common[10]
    punch_inv_mass, velocity, spin = common[11], common[12], common[13]
    visit = (kind, candidate, antagonist) if order is None else (
        kind[order], candidate[order], antagonist[order]
    )  # fmt: skip
    labels = np.empty(radius.size, dtype=np.int64)
    new_label = np.empty(radius.size, dtype=np.int64)
    touched = kernels.first_touch_labels(*visit, labels, new_label)
    labels = labels[:touched]
    # A force-driven punch's contacts have a full Delassus block: the standard kernel.
    general = punch_inv_mass > 0.0 and bool(np.any(kind == SPHERE_PUNCH))
    if COMPACT_LAYOUT and not general and touched < 2**31:
        return _compact_sweeps(common, order, labels, new_label, symmetric, relaxation,
                               tolerance, budget)  # fmt: skip
    spheres = kind == SPHERE_SPHERE
    local_antagonist = np.where(spheres, new_label[antagonist], antagonist)
    local_velocity = velocity[labels]
    local_spin = spin[labels]
    sweeps, residual = gauss_seidel.sweep_until_change(
        kind, new_label[candidate], local_antagonist, *common[3:8], radius[labels],
        inv_mass[labels], inv_inertia[labels], common[11], local_velocity, local_spin,
        *common[14:], order, symmetric, relaxation, tolerance, budget,
    )  # fmt: skip
    velocity[labels] = local_velocity
    spin[labels] = local_spin
    return sweeps, residual


def _compact_sweeps(
    common: tuple,
    order: np.ndarray | None,
    labels: np.ndarray,
    new_label: np.ndarray,
    symmetric: bool,
    relaxation: float | None,
    tolerance: float,
    budget: int,
) -> tuple[int, float]:
    """:func:`relabelled_sweeps` over the compact copies: the contacts packed in the order
    the sweeps visit them (``order``, or the rows'), the bodies in ``labels``' order: the
    standard kernel's contact sequence and law, its result to rounding."""
    kind, candidate, antagonist, frame = common[0], common[1], common[2], common[3]
    velocity, spin, punch_velocity, impulse, status = common[12:17]
    n, dim = frame.shape[0], frame.shape[1]
    visit = np.arange(n, dtype=np.int64) if order is None else order
    record = np.empty((n, 10 if dim == 3 else 6))
    index = np.empty((n, 2), dtype=np.int32)
    compact_sweep.pack_contacts(kind, candidate, antagonist, frame, *common[4:8], visit,
                                new_label, record, index)  # fmt: skip
    body = np.empty((labels.size, dim + spin.shape[1] + 3))
    compact_sweep.pack_bodies(labels, common[8], common[9], common[10], velocity, spin, body)
    local_impulse = np.ascontiguousarray(impulse[visit])
    local_status = status[visit].astype(np.int8)
    sweeps, residual = compact_sweep.compact_sweep_until_change(
        record, index, body, punch_velocity, local_impulse, local_status, symmetric,
        relaxation, tolerance, budget,
    )  # fmt: skip
    compact_sweep.unpack_bodies(labels, body, velocity, spin)
    impulse[visit] = local_impulse
    status[visit] = local_status
    return sweeps, residual
