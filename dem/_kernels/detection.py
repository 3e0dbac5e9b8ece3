"""Numba kernels of contact detection: linked cells and the candidate table.

Flat float64/int64 arrays and scalars in, results written into arrays the caller owns: no
objects, no allocation. :mod:`dem.detection` validates the inputs, sizes the buffers and
calls these in order (see :class:`dem.detection.Detector`).

Layouts shared by the kernels
-----------------------------
position : (N, dim) float64, radius : (N,) float64 [m]
cell_shape : (3,) int64 cells per axis, padded with 1 in 2D; cell_width : (3,) float64 [m]
cell_of : (N,) int64 flat cell of each particle, ``(c0 * s1 + c1) * s2 + c2``
cell_start : (n_cells + 1,) int64 and cell_particles : (N,) int64, a counting sort: the
    particles of cell ``c`` are ``cell_particles[cell_start[c]:cell_start[c + 1]]``, in
    increasing index order
pair_slots : (N, K) int64 the sphere–sphere antagonists j > i of particle i, sorted, in
    ``pair_slots[i, :pair_count[i]]`` (K the capacity per particle)
wall_mask : (N,) int64, bit k set when wall k is a candidate of particle i
punch_hit : (N,) int64, 1 when the punch is a candidate of particle i
offset : (3N + 1,) int64, row of the first candidate of (kind, particle i) at
    ``offset[kind * N + i]``, so rows come out sorted by (kind, candidate, antagonist)
punch_shape : int, PUNCH_BOX, PUNCH_CYLINDER or :data:`NO_PUNCH`

Geometry (DESIGN.md, Mechanics; dem/contacts.py): the normal points from the antagonist to
the candidate, the gap is the signed surface distance along it, and the contact point is
``x_i − n (R_i + gap/2)``, midway across the gap.
"""

from __future__ import annotations

import math

from numba import njit, prange

from dem._config import JIT, JIT_PARALLEL
from dem._kernels.codes import SPHERE_PUNCH, SPHERE_SPHERE, SPHERE_WALL
from dem.obstacles import PUNCH_CYLINDER

__all__ = [
    "NO_PUNCH",
    "bin_particles",
    "candidate_offsets",
    "carry_impulses",
    "displacement_since",
    "gather_candidates",
    "refresh_candidates",
    "refresh_candidates_serial",
    "search_candidates",
]

#: ``punch_shape`` value meaning "the scene has no punch".
NO_PUNCH = -1


# --------------------------------------------------------------------------- geometry


@njit(**JIT)
def _pair_contact(position, radius, i, j):
    """Gap [m] and unit normal (n0, n1, n2) from particle j to particle i (n2 = 0 in 2D)."""
    dim = position.shape[1]
    d0 = position[i, 0] - position[j, 0]
    d1 = position[i, 1] - position[j, 1]
    d2 = position[i, 2] - position[j, 2] if dim == 3 else 0.0
    distance = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    gap = distance - radius[i] - radius[j]
    if distance > 0.0:
        return gap, d0 / distance, d1 / distance, d2 / distance
    # Coincident centres leave the direction free; the vertical keeps it deterministic.
    if dim == 3:
        return gap, 0.0, 0.0, 1.0
    return gap, 0.0, 1.0, 0.0


@njit(**JIT)
def _wall_contact(position, radius, i, wall_normal, wall_offset, k):
    """Gap g = n_k·x_i − c_k − R_i [m] and the wall's inward unit normal."""
    dim = position.shape[1]
    height = 0.0
    for a in range(dim):
        height += wall_normal[k, a] * position[i, a]
    n2 = wall_normal[k, 2] if dim == 3 else 0.0
    return height - wall_offset[k] - radius[i], wall_normal[k, 0], wall_normal[k, 1], n2


@njit(**JIT)
def _box_distance(x0, x1, x2, c0, c1, c2, h0, h1, h2, dim):
    """Signed distance [m] from a point to an axis-aligned box, and the unit normal.

    Outside, the normal runs from the closest point (a face, edge or corner) to the point.
    Inside or on the surface, the nearest face gives the outward normal and minus the
    depth; ties go to the lower axis, then to the low face, so the choice is
    deterministic. In 2D the third components are ignored (pass zeros).
    """
    e0 = x0 - min(max(x0, c0 - h0), c0 + h0)
    e1 = x1 - min(max(x1, c1 - h1), c1 + h1)
    e2 = x2 - min(max(x2, c2 - h2), c2 + h2) if dim == 3 else 0.0
    outside = e0 * e0 + e1 * e1 + e2 * e2
    if outside > 0.0:
        distance = math.sqrt(outside)
        return distance, e0 / distance, e1 / distance, e2 / distance
    depth = x0 - (c0 - h0)
    n0, n1, n2 = -1.0, 0.0, 0.0
    if (c0 + h0) - x0 < depth:
        depth, n0, n1, n2 = (c0 + h0) - x0, 1.0, 0.0, 0.0
    if x1 - (c1 - h1) < depth:
        depth, n0, n1, n2 = x1 - (c1 - h1), 0.0, -1.0, 0.0
    if (c1 + h1) - x1 < depth:
        depth, n0, n1, n2 = (c1 + h1) - x1, 0.0, 1.0, 0.0
    if dim == 3:
        if x2 - (c2 - h2) < depth:
            depth, n0, n1, n2 = x2 - (c2 - h2), 0.0, 0.0, -1.0
        if (c2 + h2) - x2 < depth:
            depth, n0, n1, n2 = (c2 + h2) - x2, 0.0, 0.0, 1.0
    return -depth, n0, n1, n2


@njit(**JIT)
def _cylinder_distance(x0, x1, x2, c0, c1, c2, cylinder_radius, half_height):
    """Signed distance [m] from a point to a vertical cylinder (axis along z), and the normal.

    Outside, the closest point lies on the mantle, a disc or the rim. Inside or on the
    surface, the nearest of mantle, bottom and top gives the outward normal (ties in that
    order). On the axis the radial direction is taken along +x.
    """
    r0 = x0 - c0
    r1 = x1 - c1
    rho = math.sqrt(r0 * r0 + r1 * r1)
    u0, u1 = 1.0, 0.0
    if rho > 0.0:
        u0, u1 = r0 / rho, r1 / rho
    radial = max(rho - cylinder_radius, 0.0)
    axial = x2 - min(max(x2, c2 - half_height), c2 + half_height)
    if radial > 0.0 or axial != 0.0:
        distance = math.sqrt(radial * radial + axial * axial)
        return distance, u0 * radial / distance, u1 * radial / distance, axial / distance
    depth = cylinder_radius - rho
    n0, n1, n2 = u0, u1, 0.0
    if x2 - (c2 - half_height) < depth:
        depth, n0, n1, n2 = x2 - (c2 - half_height), 0.0, 0.0, -1.0
    if (c2 + half_height) - x2 < depth:
        depth, n0, n1, n2 = (c2 + half_height) - x2, 0.0, 0.0, 1.0
    return -depth, n0, n1, n2


@njit(**JIT)
def _punch_contact(position, radius, i, punch_shape, punch_centre, punch_half):
    """Gap [m] between particle i and the punch, and the normal from the punch to i."""
    dim = position.shape[1]
    x2 = position[i, 2] if dim == 3 else 0.0
    c2 = punch_centre[2] if dim == 3 else 0.0
    h2 = punch_half[2] if dim == 3 else 0.0
    if punch_shape == PUNCH_CYLINDER:
        distance, n0, n1, n2 = _cylinder_distance(
            position[i, 0], position[i, 1], x2, punch_centre[0], punch_centre[1], c2,
            punch_half[0], h2,
        )  # fmt: skip
    else:
        distance, n0, n1, n2 = _box_distance(
            position[i, 0], position[i, 1], x2, punch_centre[0], punch_centre[1], c2,
            punch_half[0], punch_half[1], h2, dim,
        )  # fmt: skip
    return distance - radius[i], n0, n1, n2


# --------------------------------------------------------------------------- linked cells


@njit(**JIT)
def _cell_coordinate(x, width, count):
    """Cell index of coordinate x along one axis, clamped into [0, count − 1].

    Clamping is monotone and 1-Lipschitz in the index, so two points closer than a cell
    width still land in the same or adjacent cells even outside the box.
    """
    t = x / width
    if t < 1.0:  # also catches t < 0 before the int conversion
        return 0
    if t >= count:
        return count - 1
    return int(t)


@njit(**JIT)
def bin_particles(position, cell_width, cell_shape, cell_of, cell_start, cell_particles):
    """Counting sort of the particles into linked cells, O(N + n_cells).

    Sequential on purpose: the sort is stable (increasing index within a cell), which
    makes every later traversal independent of the thread count, and it is cheap next to
    the neighbour search.

    Parameters
    ----------
    position : (N, dim) [m]; the grid covers [0, cell_shape·cell_width]
    cell_width : (3,) [m]; cell_shape : (3,) int64
    cell_of : (N,) int64, out; cell_start : (≥ n_cells + 1,) int64, out;
    cell_particles : (N,) int64, out
    """
    n, dim = position.shape
    s0, s1, s2 = cell_shape[0], cell_shape[1], cell_shape[2]
    n_cells = s0 * s1 * s2
    for c in range(n_cells + 1):
        cell_start[c] = 0
    for i in range(n):
        c0 = _cell_coordinate(position[i, 0], cell_width[0], s0)
        c1 = _cell_coordinate(position[i, 1], cell_width[1], s1)
        c2 = _cell_coordinate(position[i, 2], cell_width[2], s2) if dim == 3 else 0
        cell = (c0 * s1 + c1) * s2 + c2
        cell_of[i] = cell
        cell_start[cell + 1] += 1
    for c in range(n_cells):
        cell_start[c + 1] += cell_start[c]
    # Place with cell_start as a cursor (it ends one cell ahead), then shift it back.
    for i in range(n):
        cell = cell_of[i]
        cell_particles[cell_start[cell]] = i
        cell_start[cell] += 1
    for c in range(n_cells, 0, -1):
        cell_start[c] = cell_start[c - 1]
    cell_start[0] = 0


@njit(**JIT_PARALLEL)
def search_candidates(
    position, radius, threshold, cell_shape, cell_of, cell_start, cell_particles,
    wall_normal, wall_offset, punch_shape, punch_centre, punch_half,
    pair_slots, pair_count, wall_mask, punch_hit,
):  # fmt: skip
    """Find every candidate with gap ≤ ``threshold`` (alert distance + skin).

    Each particle i scans the 3^dim cells around its own and keeps the j > i within the
    threshold in its own row of ``pair_slots``, sorted by j; then it tests the walls and
    the punch. Iteration i writes only row i, so the ``prange`` is race-free and the
    result does not depend on the thread count.

    Returns
    -------
    int
        The largest number of sphere–sphere candidates of one particle. When it exceeds
        the capacity K = ``pair_slots.shape[1]`` the rows are incomplete (overflow): the
        caller grows ``pair_slots`` to at least that and calls again.
    """
    n, dim = position.shape
    capacity = pair_slots.shape[1]
    n_walls = wall_offset.shape[0]
    s0, s1, s2 = cell_shape[0], cell_shape[1], cell_shape[2]
    for i in prange(n):
        cell = cell_of[i]
        c2 = cell % s2
        c1 = (cell // s2) % s1
        c0 = cell // (s1 * s2)
        count = 0
        for a in range(max(c0 - 1, 0), min(c0 + 2, s0)):
            for b in range(max(c1 - 1, 0), min(c1 + 2, s1)):
                for c in range(max(c2 - 1, 0), min(c2 + 2, s2)):
                    neighbour = (a * s1 + b) * s2 + c
                    for p in range(cell_start[neighbour], cell_start[neighbour + 1]):
                        j = cell_particles[p]
                        if j <= i:
                            continue
                        if _pair_contact(position, radius, i, j)[0] <= threshold:
                            if count < capacity:
                                pair_slots[i, count] = j
                            count += 1
        pair_count[i] = count
        if count <= capacity:
            # Insertion sort: rows are short (a few neighbours), and sorted rows make the
            # table order independent of the cell traversal.
            for s in range(1, count):
                j = pair_slots[i, s]
                t = s - 1
                while t >= 0 and pair_slots[i, t] > j:
                    pair_slots[i, t + 1] = pair_slots[i, t]
                    t -= 1
                pair_slots[i, t + 1] = j
        mask = 0
        for k in range(n_walls):
            if _wall_contact(position, radius, i, wall_normal, wall_offset, k)[0] <= threshold:
                mask |= 1 << k
        wall_mask[i] = mask
        hit = 0
        if punch_shape != NO_PUNCH:
            gap = _punch_contact(position, radius, i, punch_shape, punch_centre, punch_half)[0]
            if gap <= threshold:
                hit = 1
        punch_hit[i] = hit
    required = 0
    for i in range(n):
        required = max(required, pair_count[i])
    return required


@njit(**JIT)
def candidate_offsets(pair_count, wall_mask, punch_hit, n_walls, offset):
    """Prefix sum of the per-particle counts in (kind, candidate) order; returns the total.

    ``offset[kind * N + i]`` is the first row of particle i's candidates of that kind.
    """
    n = pair_count.shape[0]
    offset[0] = 0
    for i in range(n):
        offset[i + 1] = offset[i] + pair_count[i]
    for i in range(n):
        walls = 0
        for k in range(n_walls):
            walls += (wall_mask[i] >> k) & 1
        offset[n + i + 1] = offset[n + i] + walls
    for i in range(n):
        offset[2 * n + i + 1] = offset[2 * n + i] + punch_hit[i]
    return offset[3 * n]


@njit(**JIT_PARALLEL)
def gather_candidates(
    pair_slots, pair_count, wall_mask, punch_hit, n_walls, offset, kind, candidate, antagonist
):
    """Write the keys (kind, candidate, antagonist) of every candidate at its sorted row.

    Particle i writes only its own rows (its segments of ``offset``): race-free.
    """
    n = pair_count.shape[0]
    for i in prange(n):
        row = offset[i]
        for s in range(pair_count[i]):
            kind[row + s] = SPHERE_SPHERE
            candidate[row + s] = i
            antagonist[row + s] = pair_slots[i, s]
        row = offset[n + i]
        for k in range(n_walls):
            if (wall_mask[i] >> k) & 1:
                kind[row] = SPHERE_WALL
                candidate[row] = i
                antagonist[row] = k
                row += 1
        if punch_hit[i]:
            row = offset[2 * n + i]
            kind[row] = SPHERE_PUNCH
            candidate[row] = i
            antagonist[row] = 0


# --------------------------------------------------------------------------- per step


@njit(**JIT_PARALLEL)
def refresh_candidates(
    kind, candidate, antagonist, position, radius, wall_normal, wall_offset,
    punch_shape, punch_centre, punch_half, gap, normal, point,
):  # fmt: skip
    """Recompute gap [m], normal and contact point [m] of the stored candidates only.

    Row r is written by iteration r alone (race-free). The rebuild calls this too, so a
    candidate's geometry is bitwise the same whether it was just found or carried over.
    """
    for r in prange(kind.shape[0]):
        _refresh_row(
            r, kind, candidate, antagonist, position, radius, wall_normal, wall_offset,
            punch_shape, punch_centre, punch_half, gap, normal, point,
        )  # fmt: skip


@njit(**JIT)
def refresh_candidates_serial(
    kind, candidate, antagonist, position, radius, wall_normal, wall_offset,
    punch_shape, punch_centre, punch_half, gap, normal, point,
):  # fmt: skip
    """:func:`refresh_candidates` on one thread, row by row (the same rows, bitwise): for
    tables too small to pay for waking the thread pool (``SERIAL_REFRESH_ROWS``)."""
    for r in range(kind.shape[0]):
        _refresh_row(
            r, kind, candidate, antagonist, position, radius, wall_normal, wall_offset,
            punch_shape, punch_centre, punch_half, gap, normal, point,
        )  # fmt: skip


@njit(**JIT)
def _refresh_row(
    r, kind, candidate, antagonist, position, radius, wall_normal, wall_offset,
    punch_shape, punch_centre, punch_half, gap, normal, point,
):  # fmt: skip
    """Gap, normal and point of row r (the body of both refresh kernels)."""
    dim = position.shape[1]
    i = candidate[r]
    if kind[r] == SPHERE_SPHERE:
        g, n0, n1, n2 = _pair_contact(position, radius, i, antagonist[r])
    elif kind[r] == SPHERE_WALL:
        g, n0, n1, n2 = _wall_contact(position, radius, i, wall_normal, wall_offset, antagonist[r])
    else:
        g, n0, n1, n2 = _punch_contact(position, radius, i, punch_shape, punch_centre, punch_half)
    gap[r] = g
    normal[r, 0] = n0
    normal[r, 1] = n1
    if dim == 3:
        normal[r, 2] = n2
    reach = radius[i] + 0.5 * g
    for a in range(dim):
        point[r, a] = position[i, a] - normal[r, a] * reach


@njit(**JIT)
def displacement_since(position, reference_position, radius, reference_radius):
    """Largest squared displacement since the last rebuild, with two checks in one pass.

    Returns
    -------
    worst : float
        max_i |x_i − x_i^ref|² [m²].
    first_non_finite : int
        The first particle with a non-finite coordinate, −1 when there is none.
    radius_changed : bool
        Whether any radius differs from its value at the rebuild (the table is then stale).
    """
    n, dim = position.shape
    worst = 0.0
    first_non_finite = -1
    radius_changed = False
    for i in range(n):
        moved = 0.0
        for a in range(dim):
            x = position[i, a]
            if first_non_finite < 0 and not math.isfinite(x):
                first_non_finite = i
            d = x - reference_position[i, a]
            moved += d * d
        worst = max(worst, moved)
        if radius[i] != reference_radius[i]:
            radius_changed = True
    return worst, first_non_finite, radius_changed


@njit(**JIT)
def _key_order(kind_a, candidate_a, antagonist_a, kind_b, candidate_b, antagonist_b):
    """−1, 0 or 1 as key a is before, equal to or after key b in (kind, candidate, antagonist)."""
    if kind_a != kind_b:
        return -1 if kind_a < kind_b else 1
    if candidate_a != candidate_b:
        return -1 if candidate_a < candidate_b else 1
    if antagonist_a != antagonist_b:
        return -1 if antagonist_a < antagonist_b else 1
    return 0


@njit(**JIT)
def carry_impulses(
    old_kind, old_candidate, old_antagonist, old_impulse, old_status,
    kind, candidate, antagonist, impulse, status,
):  # fmt: skip
    """Give each new candidate the impulse and status of the same key in the old table.

    A merge of two sorted key lists, O(n_old + n_new); candidates without a match start
    at zero impulse and ``status`` 0 (no contact).

    Returns
    -------
    int
        Number of candidates carried over, or −(r + 1) when the old table is not strictly
        sorted at row r (then nothing is guaranteed; the caller raises).
    """
    n_old = old_kind.shape[0]
    width = impulse.shape[1]
    for r in range(1, n_old):
        order = _key_order(
            old_kind[r - 1], old_candidate[r - 1], old_antagonist[r - 1],
            old_kind[r], old_candidate[r], old_antagonist[r],
        )  # fmt: skip
        if order >= 0:
            return -(r + 1)
    carried = 0
    p = 0
    for r in range(kind.shape[0]):
        order = 1
        while p < n_old:
            order = _key_order(
                old_kind[p], old_candidate[p], old_antagonist[p],
                kind[r], candidate[r], antagonist[r],
            )  # fmt: skip
            if order >= 0:
                break
            p += 1
        if p < n_old and order == 0:
            for a in range(width):
                impulse[r, a] = old_impulse[p, a]
            status[r] = old_status[p]
            carried += 1
            p += 1
        else:
            for a in range(width):
                impulse[r, a] = 0.0
            status[r] = 0
    return carried
