"""The NSGS sweep kernels against a naive twin built from explicit H matrices and Delassus blocks."""

from __future__ import annotations

import numpy as np
import pytest

from dem._kernels import gauss_seidel
from dem._kernels import nscd as kernels
from dem._kernels.coulomb import solve_diagonal_exact
from dem.contacts import SPHERE_PUNCH, SPHERE_SPHERE, SPHERE_WALL


def skew(a: np.ndarray) -> np.ndarray:
    """[a]× such that [a]× b = a × b (3D)."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def random_problem(dim: int, seed: int):
    """Random particles, sphere–sphere / wall / punch contacts with random normals, velocities."""
    rng = np.random.default_rng(seed)
    count, n_contacts = 12, 30
    radius = rng.uniform(1e-3, 2e-3, count)
    mass = 4.0 / 3.0 * np.pi * radius**3 * 7800.0
    inv_mass, inv_inertia = 1.0 / mass, 1.0 / (0.4 * mass * radius**2)
    kind = rng.choice([SPHERE_SPHERE, SPHERE_SPHERE, SPHERE_WALL, SPHERE_PUNCH], n_contacts).astype(
        np.int64
    )
    candidate = rng.integers(0, count - 1, n_contacts).astype(np.int64)
    antagonist = np.where(kind == SPHERE_SPHERE, rng.integers(candidate + 1, count), 0).astype(
        np.int64
    )
    normal = rng.normal(size=(n_contacts, dim))
    normal /= np.linalg.norm(normal, axis=1)[:, None]
    velocity = rng.normal(scale=0.1, size=(count, dim))
    spin = rng.normal(scale=10.0, size=(count, 1 if dim == 2 else 3))
    punch_velocity = np.zeros(dim)
    punch_velocity[-1] = -0.01
    shift = rng.uniform(-0.05, 0.05, n_contacts)
    friction = rng.uniform(0.0, 0.8, n_contacts)
    impulse = rng.uniform(0, 1e-6, size=(n_contacts, dim))
    return (kind, candidate, antagonist, normal, radius, inv_mass, inv_inertia, velocity, spin,
            punch_velocity, shift, friction, impulse)  # fmt: skip


def contact_jacobian(dim, alpha, kind, candidate, antagonist, frame, radius, count):
    """H_α (dim × ndof): local relative velocity = H_α V, V = [v_1, ω_1, …, v_N, ω_N]."""
    rot = 1 if dim == 2 else 3
    per = dim + rot
    H = np.zeros((dim, per * count))
    n = frame[alpha, 0]

    def block(body: int, sign: float, lever: np.ndarray) -> None:
        # velocity of the material point at `lever` from the centre: v + ω × lever
        H[:, per * body : per * body + dim] += sign * frame[alpha]
        if dim == 2:
            cross = np.array([-lever[1], lever[0]])  # ω e_z × lever = ω (−l_y, l_x)
            H[:, per * body + dim] += sign * frame[alpha] @ cross
        else:
            H[:, per * body + dim : per * body + per] += sign * frame[alpha] @ (-skew(lever))

    i = candidate[alpha]
    block(i, 1.0, -radius[i] * n)
    if kind[alpha] == SPHERE_SPHERE:
        j = antagonist[alpha]
        block(j, -1.0, radius[j] * n)
    return H


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sweeps_match_the_naive_twin(dim, seed):
    (kind, candidate, antagonist, normal, radius, inv_mass, inv_inertia, velocity, spin,
     punch_velocity, shift, friction, impulse) = random_problem(dim, seed)  # fmt: skip
    count, n_contacts = radius.size, kind.size
    frame = np.empty((n_contacts, dim, dim))
    w_n, w_t = np.empty(n_contacts), np.empty(n_contacts)
    kernels.build_frames(
        kind, candidate, antagonist, normal, radius, inv_mass, inv_inertia, 0.0, frame, w_n, w_t
    )
    np.testing.assert_allclose(
        np.einsum("aij,akj->aik", frame, frame),
        np.broadcast_to(np.eye(dim), frame.shape),
        atol=1e-14,
    )

    rot = 1 if dim == 2 else 3
    per = dim + rot
    M_inv = np.zeros(per * count)
    for b in range(count):
        M_inv[per * b : per * b + dim] = inv_mass[b]
        M_inv[per * b + dim : per * (b + 1)] = inv_inertia[b]
    H = [
        contact_jacobian(dim, a, kind, candidate, antagonist, frame, radius, count)
        for a in range(n_contacts)
    ]
    # The Delassus blocks are diagonal, diag(w_n, w_t, …): the claim the exact solver rests on.
    for a in range(n_contacts):
        W = H[a] @ (M_inv[:, None] * H[a].T)
        expected = np.diag([w_n[a]] + [w_t[a]] * (dim - 1))
        np.testing.assert_allclose(W, expected, rtol=1e-12, atol=1e-12 * w_t[a])

    V = np.concatenate([np.concatenate([velocity[b], spin[b]]) for b in range(count)])
    r = impulse.copy()
    sweeps = 3
    for _ in range(sweeps):
        for a in range(n_contacts):
            u = H[a] @ V
            if kind[a] == SPHERE_PUNCH:
                u -= frame[a] @ punch_velocity
            b = u - np.diag([w_n[a]] + [w_t[a]] * (dim - 1)) @ r[a]
            b[0] += shift[a]
            new = np.empty(dim)
            solve_diagonal_exact(b, w_n[a], w_t[a], friction[a], new)
            V += M_inv * (H[a].T @ (new - r[a]))
            r[a] = new

    status = np.zeros(n_contacts, dtype=np.int64)
    v, w, p, imp = velocity.copy(), spin.copy(), punch_velocity.copy(), impulse.copy()
    # tolerance 0 forces exactly `sweeps` sweeps
    done, _ = gauss_seidel.sweep_until_change(
        kind, candidate, antagonist, frame, w_n, w_t, shift, friction, radius, inv_mass, inv_inertia,
        0.0, v, w, p, imp, status, np.arange(n_contacts), False, 1.0, 0.0, sweeps,
    )  # fmt: skip
    assert done == sweeps
    twin = V.reshape(count, per)
    # Same arithmetic in another order: agreement to round-off of the velocities (~1e-16 m/s).
    np.testing.assert_allclose(v, twin[:, :dim], rtol=0, atol=1e-13)
    np.testing.assert_allclose(w, twin[:, dim:], rtol=0, atol=1e-10)
    np.testing.assert_allclose(imp, r, rtol=0, atol=1e-18)
    assert np.array_equal(p, punch_velocity)  # a velocity-driven punch is not moved by contacts
