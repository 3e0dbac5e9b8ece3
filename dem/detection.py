"""Contact detection: linked cells and a Verlet candidate table (the "see table").

At a *rebuild* the particles are counting-sorted into linked cells of width at least
2·R_max + alert_distance + skin, and every pair whose surface gap is at most
``alert_distance + skin`` is stored: sphere–sphere (candidate i < antagonist j),
sphere–wall (antagonist = wall index) and sphere–punch (antagonist = 0). At every other
step only the stored candidates are refreshed (gap, normal, contact point). A rebuild
happens when a particle, or the punch, has moved more than ``skin / 2`` since the last
one: a gap can then have closed by at most ``skin``, so no pair with a gap at most
``alert_distance`` is ever missing (DESIGN.md, Contact detection). Everything is O(N).

The table is sorted by (kind, candidate, antagonist) after every rebuild, by
construction and independently of the number of threads, which a bitwise restart needs
(DESIGN.md, Deterministic mode). Impulses and statuses of pairs that survive a rebuild
are carried over (warm start for the mechanics); new pairs start at zero.

Conventions (dem/contacts.py): the normal points from the antagonist to the candidate,
the gap is the signed surface distance along it (negative for overlap), the contact
point is ``x_i − n (R_i + gap/2)``. The punch follows dem/obstacles.py: a sphere centre
inside it gets the nearest face's outward normal and a negative gap.

The compiled kernels are in ``dem/_kernels/detection.py``; the bodies, walls and punch are
turned into their arrays and validated by :mod:`dem.detection_inputs`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from dem._kernels import detection as kernels
from dem.bodies import Bodies
from dem.contacts import CandidateTable
from dem.detection_inputs import (
    MAX_WALLS,
    Obstacles,
    bodies_arrays,
    check_finite_positions,
    check_radius,
    non_negative,
    obstacle_arrays,
    obstacles_record,
)
from dem.errors import InputError
from dem.obstacles import Punch, Walls

__all__ = [
    "MAX_CELLS_PER_PARTICLE",
    "MAX_WALLS",
    "SERIAL_REBUILD_PARTICLES",
    "SERIAL_REFRESH_ROWS",
    "Detector",
]

#: Cells per particle at most: a box huge compared with the packing gets larger cells
#: instead of more of them, so the grid's memory stays O(N).
MAX_CELLS_PER_PARTICLE = 8
#: Cells are this much wider than strictly needed, so that floor(x / width) rounding can
#: never put two particles within reach two cells apart.
_CELL_MARGIN = 1e-9
#: Tables with fewer rows are refreshed on one thread. On the shared 2-core machine (load
#: 13–15, medians of 200 interleaved calls) the parallel refresh of the flagship's 2449
#: rows took 16–28 ms, the serial one 0.21 ms; at 29199 rows 20 ms against 2.6 ms; a step
#: of 30 spheres fell from 23 ms to 0.65 ms. A row costs about 90 ns on one thread, so
#: the pool (2 cores at best) can pay off only for tables of about 1e5 rows and more.
SERIAL_REFRESH_ROWS = 100_000
#: Rebuilds of fewer particles run their parallel kernels on one thread
#: (``numba.set_num_threads(1)`` around them): the flagship's 1000 particles rebuilt in
#: 22–32 ms with the pool on the loaded machine, 0.8 ms on one thread (medians of 50).
SERIAL_REBUILD_PARTICLES = 20_000
#: Headroom added when the per-particle capacity grows, so a packing that slowly gains
#: neighbours does not regrow at every rebuild.
_GROWTH = 1.25


class Detector:
    """Linked-cell contact detection with a Verlet candidate table.

    Parameters
    ----------
    dim : int
        2 or 3.
    box : array_like, shape (dim,)
        Box extent [m]; the grid covers [0, box[k]] on each axis (particles slightly
        outside are clamped into the boundary cells, still found, only less efficiently).
    alert_distance : float
        Gap [m] below which a candidate is a contact for the mechanics, ≥ 0.
    skin : float
        Extra gap [m] kept in the table, ≥ 0; a rebuild happens when something moved
        more than ``skin / 2`` since the last one.
    max_radius : float, optional
        Largest particle radius [m]. When given it sets the cell width and every rebuild
        checks it; when None, the largest radius of the particles at each rebuild is used.
    capacity_per_particle : int
        Initial number of sphere–sphere candidate slots per particle (≥ 1); it grows on
        overflow (outside compiled code), see :attr:`growths`.

    Attributes
    ----------
    rebuilds : int
        Number of rebuilds done (by :meth:`update` or :meth:`rebuild`).
    updates : int
        Number of :meth:`update` calls that only refreshed the stored candidates.
    growths : int
        Number of times the per-particle capacity grew (each one a repeated search).
    capacity_per_particle : int
        Current sphere–sphere slots per particle K; the slots take N·K·8 bytes.
    moved : float
        Largest displacement of a particle or of the punch since the last rebuild, as
        measured at the last :meth:`update` [m] (0 right after a rebuild).
    last_rebuild_moved : float
        The value of ``moved`` that triggered the last rebuild [m]; ``inf`` when the
        last rebuild had another reason (see ``last_rebuild_reason``).
    last_rebuild_reason : str
        Why the last rebuild happened: "first", "table" (a table this detector did not
        build was passed), "invalidated", "count", "radius", "walls", "punch", "moved",
        "forced".
    cell_shape : tuple of int
        Cells per axis of the last rebuild's grid.
    cell_width : ndarray, shape (dim,)
        Cell width per axis of the last rebuild's grid [m].

    Notes
    -----
    A rebuild runs: counting sort into cells (sequential, O(N)); a neighbour search in
    ``prange`` over particles, each writing its own sorted row of candidate slots; a
    prefix sum of the per-particle counts in (kind, candidate) order; a gather of the
    keys into their sorted rows; the geometry of every row; the merge of impulses from
    the previous table. The slots hold N·K antagonists, K the largest count of one
    particle: memory is O(N) for a bounded size ratio of the particles.
    """

    def __init__(
        self,
        dim: int,
        box: np.ndarray,
        alert_distance: float,
        skin: float,
        max_radius: float | None = None,
        capacity_per_particle: int = 8,
    ) -> None:
        if dim not in (2, 3):
            raise InputError("detector.dim", dim, "must be 2 or 3")
        box = np.array(box, dtype=np.float64)
        if box.shape != (dim,) or not np.all(np.isfinite(box)) or np.any(box <= 0.0):
            raise InputError("detector.box", box.tolist(), f"must be {dim} finite extents > 0 [m]")
        self.dim = dim
        self.box = box
        self.alert_distance = non_negative("detector.alert_distance", alert_distance)
        self.skin = non_negative("detector.skin", skin)
        self.max_radius = None
        if max_radius is not None:
            self.max_radius = non_negative("detector.max_radius", max_radius)
            if self.max_radius == 0.0:
                raise InputError("detector.max_radius", max_radius, "must be > 0 [m]")
        if int(capacity_per_particle) < 1:
            raise InputError("detector.capacity_per_particle", capacity_per_particle, "must be ≥ 1")
        self.capacity_per_particle = int(capacity_per_particle)
        self.rebuilds = 0
        self.updates = 0
        self.growths = 0
        self.moved = 0.0
        self.last_rebuild_moved = math.inf
        self.last_rebuild_reason = ""
        self.cell_shape: tuple[int, ...] = ()
        self.cell_width = np.zeros(dim)
        self._table: CandidateTable | None = None
        self._no_punch = np.zeros(dim)  # centre and half extents passed when there is none
        self._allocate_particles(0)
        self._cell_start = np.zeros(1, dtype=np.int64)
        self._forget_references()

    # ------------------------------------------------------------------ public API

    @property
    def table(self) -> CandidateTable | None:
        """The table of the last :meth:`update` or :meth:`rebuild` (None before any)."""
        return self._table

    @property
    def threshold(self) -> float:
        """Gap kept in the table at a rebuild: alert_distance + skin [m]."""
        return self.alert_distance + self.skin

    @property
    def coverage(self) -> float:
        """Smallest gap [m] a pair missing from the table can have now: threshold − 2·moved.

        A pair left out at the last rebuild had a gap above the threshold, and each of its
        bodies moved at most ``moved`` since (a wall row: threshold − moved, more). A step
        whose bodies approach each other by less than this cannot close a missing pair.
        """
        return self.threshold - 2.0 * self.moved

    def widen(self, skin: float) -> None:
        """Raise the skin to ``skin`` [m] (never lower it) and make the next update rebuild
        (which restores the full coverage, alert_distance + skin)."""
        self.skin = max(self.skin, non_negative("detector.skin", skin))
        self.invalidate()

    @property
    def nbytes(self) -> int:
        """Bytes held by the detector's own buffers (cells, slots, references), not the table."""
        buffers = (
            self._cell_of, self._cell_particles, self._cell_start, self._pair_slots,
            self._pair_count, self._wall_mask, self._punch_hit, self._offset,
            self._reference_position, self._reference_radius,
        )  # fmt: skip
        return int(sum(buffer.nbytes for buffer in buffers))

    def update(
        self,
        bodies: Bodies,
        walls: Walls | None,
        punch: Punch | None = None,
        table: CandidateTable | None = None,
    ) -> CandidateTable:
        """Bring the candidate table up to date with the bodies, the walls and the punch.

        Rebuilds when needed (see the class notes and ``last_rebuild_reason``), else
        refreshes gap, normal and point of the stored candidates **in place**.

        Parameters
        ----------
        bodies : Bodies
            ``position`` (N, dim) [m] and ``radius`` (N,) [m] are read.
        walls : Walls or None
            Planes n·x = c, inward unit normals (n_walls ≤ 63).
        punch : Punch or None
        table : CandidateTable, optional
            The table to update; by default the one this detector returned last. A table
            this detector did not build (e.g. read from a state file) triggers a rebuild
            that carries its impulses over. Impulses are matched by key, so when N changes
            they carry correctly only if the remaining particles kept their indices.

        Returns
        -------
        CandidateTable
            Sorted by (kind, candidate, antagonist); gaps [m], normals, points [m].

        Raises
        ------
        InputError
            For shapes that do not match ``dim``, non-finite positions (naming the
            particle), radii that are not > 0 or exceed ``max_radius``, walls whose
            normals are not unit, an invalid punch, or an unsorted ``table``.
        """
        position, radius = bodies_arrays(self.dim, bodies)
        obstacles = self._obstacles(walls, punch)
        previous = self._table if table is None else table
        reason = self._rebuild_reason(position, radius, obstacles, previous)
        if reason:
            self.last_rebuild_moved = self.moved if reason == "moved" else math.inf
            return self._rebuild(position, radius, obstacles, previous, reason)
        _refresh(
            previous.kind, previous.candidate, previous.antagonist, position, radius,
            *obstacles.kernel_arguments(), previous.gap, previous.normal, previous.point,
        )  # fmt: skip
        self.updates += 1
        return previous

    def rebuild(
        self,
        bodies: Bodies,
        walls: Walls | None,
        punch: Punch | None = None,
        table: CandidateTable | None = None,
    ) -> CandidateTable:
        """Rebuild the table now, whatever moved; same parameters and result as :meth:`update`."""
        position, radius = bodies_arrays(self.dim, bodies)
        obstacles = self._obstacles(walls, punch)
        check_finite_positions(position)
        self.last_rebuild_moved = math.inf
        previous = self._table if table is None else table
        return self._rebuild(position, radius, obstacles, previous, "forced")

    def invalidate(self) -> None:
        """Make the next :meth:`update` rebuild (impulses of the current table still carry)."""
        self._forget_references()

    def state(self) -> dict[str, np.ndarray]:
        """What a bitwise restart needs besides the table: references and counters.

        Returns
        -------
        dict of str to ndarray
            ``reference_position`` (N, dim) [m], ``reference_radius`` (N,) [m],
            ``wall_normal``, ``wall_offset``, ``punch_shape`` (int64 scalar, −1 for none),
            ``punch_centre`` and ``punch_half`` [m], ``counters`` (rebuilds, updates,
            growths, capacity_per_particle), ``moved`` [m], ``skin`` [m] (it may have been
            widened, see :meth:`widen`) — all copies, ready for ``numpy.savez``.
        """
        return {
            "reference_position": self._reference_position.copy(),
            "reference_radius": self._reference_radius.copy(),
            "wall_normal": self._reference_obstacles.wall_normal.copy(),
            "wall_offset": self._reference_obstacles.wall_offset.copy(),
            "punch_shape": np.int64(self._reference_obstacles.punch_shape),
            "punch_centre": self._reference_obstacles.punch_centre.copy(),
            "punch_half": self._reference_obstacles.punch_half.copy(),
            "counters": np.array(
                [self.rebuilds, self.updates, self.growths, self.capacity_per_particle],
                dtype=np.int64,
            ),
            "moved": np.float64(self.moved),
            "skin": np.float64(self.skin),
        }

    def restore(self, state: dict[str, np.ndarray], table: CandidateTable) -> None:
        """Resume from :meth:`state` and the table saved with it (for a bitwise restart).

        The next :meth:`update` then decides on a rebuild exactly as the original run
        would have, and refreshes ``table`` in place.
        """
        reference_position = np.ascontiguousarray(state["reference_position"], dtype=np.float64)
        if reference_position.ndim != 2 or reference_position.shape[1] != self.dim:
            raise InputError(
                "state.reference_position", reference_position.shape, f"must be (N, {self.dim})"
            )
        if table.dim != self.dim:
            raise InputError("table.dim", table.dim, f"must be {self.dim}")
        n = reference_position.shape[0]
        self.rebuilds, self.updates, self.growths, capacity = (int(c) for c in state["counters"])
        self.capacity_per_particle = max(1, capacity)
        self._allocate_particles(n)
        self._reference_position = reference_position.copy()
        self._reference_radius = np.ascontiguousarray(
            state["reference_radius"], dtype=np.float64
        ).copy()
        self._reference_obstacles = obstacles_record(
            np.ascontiguousarray(state["wall_normal"], dtype=np.float64).reshape(-1, self.dim),
            np.ascontiguousarray(state["wall_offset"], dtype=np.float64),
            int(state["punch_shape"]),
            np.ascontiguousarray(state["punch_centre"], dtype=np.float64),
            np.ascontiguousarray(state["punch_half"], dtype=np.float64),
            copy=True,
        )
        self.moved = float(state["moved"])
        if "skin" in state:  # states saved before the skin could widen lack it
            self.skin = non_negative("state.skin", float(state["skin"]))
        self._has_reference = True
        self._table = table

    # ------------------------------------------------------------------ validation

    def _obstacles(self, walls: Walls | None, punch: Punch | None) -> Obstacles:
        """Walls and punch as flat arrays, validated unless unchanged since the last
        rebuild (:func:`dem.detection_inputs.obstacle_arrays`)."""
        return obstacle_arrays(self.dim, walls, punch, self._reference_obstacles, self._no_punch)

    # ------------------------------------------------------------------ internals

    def _forget_references(self) -> None:
        self._reference_position = np.zeros((0, self.dim))
        self._reference_radius = np.zeros(0)
        self._reference_obstacles = obstacles_record(
            np.zeros((0, self.dim)), np.zeros(0), kernels.NO_PUNCH, self._no_punch, self._no_punch
        )
        self._has_reference = False

    def _allocate_particles(self, n: int) -> None:
        """Per-particle buffers for N particles (reallocated only when N changes)."""
        self._cell_of = np.zeros(n, dtype=np.int64)
        self._cell_particles = np.zeros(n, dtype=np.int64)
        self._pair_slots = np.zeros((n, self.capacity_per_particle), dtype=np.int64)
        self._pair_count = np.zeros(n, dtype=np.int64)
        self._wall_mask = np.zeros(n, dtype=np.int64)
        self._punch_hit = np.zeros(n, dtype=np.int64)
        self._offset = np.zeros(3 * n + 1, dtype=np.int64)
        self._has_reference = False

    def _rebuild_reason(self, position, radius, obstacles: Obstacles, previous) -> str:
        """Why the table must be rebuilt now, or "" when a refresh suffices."""
        n = position.shape[0]
        if previous is None:
            check_finite_positions(position)
            return "first"
        if not self._has_reference:
            check_finite_positions(position)
            return "invalidated" if previous is self._table else "table"
        if previous is not self._table:
            check_finite_positions(position)
            return "table"
        if n != self._reference_position.shape[0]:
            check_finite_positions(position)
            return "count"
        worst, first_non_finite, radius_changed = kernels.displacement_since(
            position, self._reference_position, radius, self._reference_radius
        )
        if first_non_finite >= 0:
            raise InputError(
                f"bodies.position[{first_non_finite}]",
                position[first_non_finite].tolist(),
                "must be finite [m]",
            )
        if radius_changed:
            return "radius"
        reference = self._reference_obstacles
        if obstacles.walls_key != reference.walls_key:
            return "walls"
        if obstacles.punch_key != reference.punch_key:
            return "punch"
        # Particle and punch displacements are bounded apart, each by skin/2: a gap then
        # closes by at most skin, and every pair within the alert distance is stored.
        self.moved = math.sqrt(worst)
        if obstacles.punch_shape != kernels.NO_PUNCH:
            punch_moved = math.dist(
                obstacles.punch_centre.tolist(), reference.punch_centre.tolist()
            )
            self.moved = max(self.moved, punch_moved)
        if self.moved > 0.5 * self.skin:
            return "moved"
        return ""

    def _grid(self, n: int, largest_radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Cells per axis (padded to 3) and their widths [m] for this rebuild."""
        reach = (2.0 * largest_radius + self.threshold) * (1.0 + _CELL_MARGIN)
        shape = [max(1, int(extent // reach)) if reach > 0.0 else 1 for extent in self.box]
        cap = max(MAX_CELLS_PER_PARTICLE * n, 1)
        while math.prod(shape) > cap:
            # Enlarge the cells evenly; a repeat handles axes already down to one cell.
            scale = (math.prod(shape) / cap) ** (1.0 / self.dim)
            smaller = [max(1, int(s / scale)) for s in shape]
            if smaller == shape:
                smaller[int(np.argmax(shape))] -= 1
            shape = smaller
        # With one cell on an axis its width may fall below reach: harmless, every
        # particle is then in that one cell (clamped) and all pairs are examined.
        width = self.box / np.asarray(shape, dtype=np.float64)
        self.cell_shape = tuple(shape)
        self.cell_width = width.copy()
        padded_shape = np.ones(3, dtype=np.int64)
        padded_shape[: self.dim] = shape
        padded_width = np.ones(3)
        padded_width[: self.dim] = width
        return padded_shape, padded_width

    def _rebuild(
        self, position, radius, obstacles: Obstacles, previous, reason: str
    ) -> CandidateTable:
        if position.shape[0] >= SERIAL_REBUILD_PARTICLES:
            return self._rebuild_table(position, radius, obstacles, previous, reason)
        threads = numba.get_num_threads()
        numba.set_num_threads(1)
        try:
            return self._rebuild_table(position, radius, obstacles, previous, reason)
        finally:
            numba.set_num_threads(threads)

    def _rebuild_table(
        self, position, radius, obstacles: Obstacles, previous, reason: str
    ) -> CandidateTable:
        n = position.shape[0]
        largest_radius = check_radius(radius, self.max_radius)
        if self._cell_of.shape[0] != n:
            self._allocate_particles(n)
        cell_shape, cell_width = self._grid(n, largest_radius)
        n_cells = int(np.prod(cell_shape))
        if self._cell_start.shape[0] < n_cells + 1:
            self._cell_start = np.zeros(n_cells + 1, dtype=np.int64)
        kernels.bin_particles(
            position, cell_width, cell_shape, self._cell_of, self._cell_start, self._cell_particles
        )
        while True:
            required = kernels.search_candidates(
                position, radius, self.threshold, cell_shape, self._cell_of, self._cell_start,
                self._cell_particles, *obstacles.kernel_arguments(), self._pair_slots,
                self._pair_count, self._wall_mask, self._punch_hit,
            )  # fmt: skip
            if required <= self.capacity_per_particle:
                break
            # Overflow: some rows are incomplete. Grow outside compiled code and search
            # again; ``required`` is exact, so one retry always suffices.
            self.capacity_per_particle = max(required, math.ceil(_GROWTH * required))
            self._pair_slots = np.zeros((n, self.capacity_per_particle), dtype=np.int64)
            self.growths += 1
        n_walls = obstacles.wall_offset.shape[0]
        total = kernels.candidate_offsets(
            self._pair_count, self._wall_mask, self._punch_hit, n_walls, self._offset
        )
        table = CandidateTable(
            self.dim,
            kind=np.empty(total, dtype=np.int64),
            candidate=np.empty(total, dtype=np.int64),
            antagonist=np.empty(total, dtype=np.int64),
            gap=np.empty(total),
            normal=np.empty((total, self.dim)),
            point=np.empty((total, self.dim)),
            impulse=np.empty((total, self.dim)),
            status=np.empty(total, dtype=np.int8),
        )
        kernels.gather_candidates(
            self._pair_slots, self._pair_count, self._wall_mask, self._punch_hit, n_walls,
            self._offset, table.kind, table.candidate, table.antagonist,
        )  # fmt: skip
        _refresh(
            table.kind, table.candidate, table.antagonist, position, radius,
            *obstacles.kernel_arguments(), table.gap, table.normal, table.point,
        )  # fmt: skip
        self._carry(previous, table)
        self._reference_position = position.copy()
        self._reference_radius = radius.copy()
        self._reference_obstacles = obstacles_record(*obstacles.kernel_arguments(), copy=True)
        self._has_reference = True
        self._table = table
        self.moved = 0.0
        self.rebuilds += 1
        self.last_rebuild_reason = reason
        return table

    def _carry(self, previous: CandidateTable | None, table: CandidateTable) -> None:
        """Impulses and statuses of surviving pairs from ``previous`` into ``table``."""
        if previous is None:
            table.impulse[:] = 0.0
            table.status[:] = 0
            return
        if previous.dim != self.dim:
            raise InputError("table.dim", previous.dim, f"must be {self.dim}")
        carried = kernels.carry_impulses(
            np.ascontiguousarray(previous.kind, dtype=np.int64),
            np.ascontiguousarray(previous.candidate, dtype=np.int64),
            np.ascontiguousarray(previous.antagonist, dtype=np.int64),
            np.ascontiguousarray(previous.impulse, dtype=np.float64),
            np.ascontiguousarray(previous.status, dtype=np.int8),
            table.kind, table.candidate, table.antagonist, table.impulse, table.status,
        )  # fmt: skip
        if carried < 0:
            row = -carried - 1
            raise InputError(
                f"table.kind/candidate/antagonist[{row}]",
                previous.keys()[row].tolist(),
                "the table must be strictly sorted by (kind, candidate, antagonist)",
            )


def _refresh(*arguments) -> None:
    """The refresh kernel for the table's size: one thread below ``SERIAL_REFRESH_ROWS`` rows
    (the first argument, ``kind``, has one entry a row), the thread pool above."""
    if arguments[0].shape[0] < SERIAL_REFRESH_ROWS:
        kernels.refresh_candidates_serial(*arguments)
    else:
        kernels.refresh_candidates(*arguments)
