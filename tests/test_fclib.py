"""FCLIB reader (dem.fclib) and the NSGS solver on problems in Delassus form (dem.nsgs).

The problems are the bundled copies in ``tests/data/fclib`` (origin and licence in its
README); these tests never read anything outside the repository.

Tolerances. The solver's error is compared with a naive numpy recomputation to 1e-9
relative: both evaluate the same residual in float64, but the matrix–vector products sum
in a different order, so they differ by round-off of the products (≈ 1e-16 of ‖W‖‖r‖),
which relative to the residual (≥ 1e-9 of the same scale at the tolerances used here) is
below 1e-7; 1e-9 · error + 1e-15 leaves room for that. Analytic problems are checked to
1e-12 relative: they are solved to tol = 1e-14, and the residual bounds the error of r
by the conditioning of W (≤ 10 here).
"""

from __future__ import annotations

import math
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.sparse as sp

from dem.errors import InputError
from dem.fclib import Problem, load
from dem.nsgs import Solution, format_report, prepare, relative_error, report, solve

DATA = Path(__file__).parent / "data" / "fclib"

# The file table of tests/data/fclib/README.md: d, contacts, nonzeros of W, distinct μ.
TABLE = {
    "Box_Stacks-i0122-82-5-condensed": (3, 82, 2016, {0.3}),
    "BoxesStack1-i100000-32": (3, 52, 5328, {0.7}),
    "Capsules-i100-889": (3, 276, 11736, {0.7}),
    "Capsules-i101-404": (3, 225, 9099, {0.7}),
    "Capsules-i122-1617": (3, 296, 12420, {0.7}),
    "Capsules-i125-1213": (3, 286, 11772, {0.7}),
    "KaplasTower-i1061-4": (3, 570, 116784, {0.3}),
    "LMGC_100_PR_PerioBox-i00361-60-03000": (3, 60, 7848, {0.3, 0.5}),
    "OneObject-i100000-499": (3, 24, 1476, {0.3}),
    "RockPile_tob1": (3, 463, 32697, {1.0}),
    "Spheres-i099-356-679-condensed": (3, 356, 7166, {0.7}),
    "spheres-in-a-box-98-i10000-256-10-condensed": (3, 256, 17424, {0.1}),
    "fc2d_FrictionContactProblem00071": (2, 89, 1140, {0.9}),
    "fc2d_FrictionContactProblem00237": (2, 376, 6588, {0.9}),
    "fc2d_FrictionContactProblem00727": (2, 367, 6306, {0.9}),
    "fc2d_granularflowonwall_00069_00350-condensed": (2, 69, 508, {0.5}),
    "fc2d_granularflowonwall_00230_00206-condensed": (2, 230, 1052, {0.5}),
    "fc2d_granularflowonwall_02020_00213": (2, 2020, 20608, {0.5}),
    "fc2d_granularflowonwall_07002_00801": (2, 7002, 125788, {0.5}),
}
# Plain NSGS (Siconos 4.4's among them) does not bring these to 1e-4: see
# test_plain_nsgs_cycles_on_one_object and test_relaxation_brings_the_hard_two_to_tolerance.
HARD = {"OneObject-i100000-499", "RockPile_tob1"}
TOL = 1e-4


def path_of(name: str) -> Path:
    return DATA / f"{name}.hdf5"


# --------------------------------------------------------------------------- naive twins


def naive_projection(tau: np.ndarray, mu: float) -> np.ndarray:
    """Projection on {‖r_t‖ ≤ μ r_n}, written out again (not the kernel)."""
    normal, tangent = tau[0], tau[1:]
    norm_t = float(np.linalg.norm(tangent))
    if normal >= 0.0 and norm_t <= mu * normal:
        return tau.copy()
    if mu * norm_t <= -normal:
        return np.zeros_like(tau)
    r_n = (normal + mu * norm_t) / (1.0 + mu * mu)
    return np.concatenate([[r_n], mu * r_n * tangent / norm_t])


def naive_error(problem: Problem, r: np.ndarray) -> float:
    """‖r − proj(r − (u + μ‖u_t‖e_n))‖ / max(‖q‖, ‖r‖, ‖u‖), u = W r + q, in plain numpy."""
    u = problem.W @ r + problem.q
    d = problem.dim
    residual = np.empty_like(r)
    for alpha in range(problem.n_contacts):
        ra, ua = r[d * alpha : d * alpha + d], u[d * alpha : d * alpha + d]
        shifted = ra - ua
        shifted[0] -= problem.mu[alpha] * np.linalg.norm(ua[1:])
        residual[d * alpha : d * alpha + d] = ra - naive_projection(shifted, problem.mu[alpha])
    scale = max(np.linalg.norm(problem.q), np.linalg.norm(r), np.linalg.norm(u))
    return float(np.linalg.norm(residual) / scale)


# --------------------------------------------------------------------------- reader


def test_bundled_set_is_the_readme_table():
    assert {p.stem for p in DATA.glob("*.hdf5")} == set(TABLE)
    readme = (DATA / "README.md").read_text()
    assert "Apache-2.0" in readme and "6070f0f6fcd9e12457f509211e88a1a583b811bc" in readme
    for name in TABLE:
        assert name in readme


@pytest.mark.parametrize("name", sorted(TABLE))
def test_load_reads_every_bundled_file(name):
    dim, contacts, nonzeros, mus = TABLE[name]
    problem = load(path_of(name))
    assert problem.name == name
    assert problem.dim == dim and problem.n_contacts == contacts
    assert isinstance(problem.W, sp.csr_matrix)
    assert problem.W.shape == (dim * contacts, dim * contacts)
    assert problem.W.nnz == nonzeros  # stored zeros dropped (LMGC_100 stores 1728 of them)
    assert problem.q.shape == (dim * contacts,) and problem.q.dtype == np.float64
    assert set(np.unique(problem.mu).tolist()) == mus
    assert problem.title


def write_problem(path: Path, dense: np.ndarray, code: int, dim: int = 2, pad: int = 0) -> None:
    """An FCLIB local file holding ``dense`` stored with FCLIB code ``code``."""
    m, n = dense.shape
    with h5py.File(path, "w") as file:
        root = file.create_group("fclib_local")
        root["spacedim"] = np.array([dim], dtype=np.int32)
        group = root.create_group("W")
        if code == -2:
            matrix = sp.csr_matrix(dense)
            p, i, x = matrix.indptr, matrix.indices, matrix.data
        elif code == -1:
            matrix = sp.csc_matrix(dense)
            p, i, x = matrix.indptr, matrix.indices, matrix.data
        else:
            rows, columns = np.nonzero(dense)
            # Split one entry into two halves: triplets may repeat, and repeats add up.
            i = np.concatenate([rows, rows[:1]])
            p = np.concatenate([columns, columns[:1]])
            x = np.concatenate([dense[rows, columns], [0.0]])
            x[0] *= 0.5
            x[-1] = x[0]
            code = x.shape[0]
        # Padding beyond the entries in use (nzmax > nz), which readers must ignore.
        i = np.concatenate([i, np.full(pad, 10**6)]).astype(np.int32)
        x = np.concatenate([x, np.full(pad, np.nan)])
        if code >= 0:
            p = np.concatenate([p, np.full(pad, 10**6)])
        for key, value in (("m", m), ("n", n), ("nz", code), ("nzmax", x.shape[0])):
            group[key] = np.array([value], dtype=np.int32)
        group["p"] = np.asarray(p, dtype=np.int32)
        group["i"] = i
        group["x"] = x
        vectors = root.create_group("vectors")
        vectors["q"] = np.arange(m, dtype=np.float64)
        vectors["mu"] = np.full(m // dim, 0.4)
        info = root.create_group("info")
        info["title"] = np.bytes_("hand-made")


@pytest.mark.parametrize("code", [-1, -2, "triplet"])
def test_load_reads_the_three_matrix_conventions(tmp_path, code):
    """CSC (nz = −1), CSR (−2) and triplets (nz ≥ 0, i = row, p = column) give the same W."""
    rng = np.random.default_rng(4)
    dense = rng.normal(size=(6, 6)) * (rng.random((6, 6)) < 0.5)
    dense[0, 5] = 7.0  # W is not symmetric: a transposed reading would show
    dense[5, 0] = 0.0
    path = tmp_path / "hand.hdf5"
    write_problem(path, dense, code if code != "triplet" else 0, pad=3)
    problem = load(path)
    np.testing.assert_allclose(problem.W.toarray(), dense, rtol=1e-15, atol=0.0)
    assert problem.W.has_canonical_format
    assert problem.title == "hand-made" and problem.dim == 2 and problem.n_contacts == 3


def test_load_names_the_file_and_the_missing_entry(tmp_path):
    path = tmp_path / "hand.hdf5"
    write_problem(path, np.eye(4), -2)
    for entry in ("W/x", "W/p", "vectors/q", "vectors/mu", "spacedim", "W/nz"):
        broken = tmp_path / f"broken-{entry.replace('/', '_')}.hdf5"
        with h5py.File(path, "r") as source, h5py.File(broken, "w") as target:
            source.copy("fclib_local", target)
            del target[f"fclib_local/{entry}"]
        with pytest.raises(InputError) as caught:
            load(broken)
        assert str(broken) in str(caught.value)
        assert f"/fclib_local/{entry}" in str(caught.value)


def test_load_rejects_bad_files(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load(tmp_path / "absent.hdf5")
    folder = tmp_path / "folder.hdf5"
    folder.mkdir()
    with pytest.raises(InputError) as caught:  # it exists: not "no such file"
        load(folder)
    assert str(caught.value) == f"{folder} = '/': is a directory, not an FCLIB problem file"
    text = tmp_path / "text.hdf5"
    text.write_text("not hdf5")
    with pytest.raises(InputError, match="not a readable HDF5 file"):
        load(text)
    path = tmp_path / "hand.hdf5"
    write_problem(path, np.eye(4), -2)
    cases = {
        "fclib_local/W/nz": (np.array([-3], dtype=np.int32), "must be -1"),
        "fclib_local/vectors/mu": (np.array([0.3, -0.1]), "must be ≥ 0"),
        "fclib_local/vectors/q": (np.zeros(3), "W has 4 rows"),
        "fclib_local/spacedim": (np.array([4], dtype=np.int32), "must be 2 or 3"),
        "fclib_local/W/i": (np.array([0, 1, 2, 9], dtype=np.int32), "outside"),
    }
    for entry, (value, message) in cases.items():
        broken = tmp_path / "broken.hdf5"
        with h5py.File(path, "r") as source, h5py.File(broken, "w") as target:
            source.copy("fclib_local", target)
            del target[entry]
            target[entry] = value
        with pytest.raises(InputError, match=message):
            load(broken)


# --------------------------------------------------------------------------- solver


@pytest.mark.parametrize("name", sorted(TABLE))
def test_solve_every_bundled_problem(name, record_property):
    problem = load(path_of(name))
    solution = solve(problem, tol=TOL, max_iter=10000)
    assert isinstance(solution, Solution)
    naive = naive_error(problem, solution.r)
    # The reported error is the residual of the r returned (module docstring: 1e-9).
    assert solution.error == pytest.approx(naive, rel=1e-9, abs=1e-15)
    np.testing.assert_allclose(
        solution.u,
        problem.W @ solution.r + problem.q,
        rtol=0.0,
        atol=1e-12 * max(1.0, np.abs(solution.u).max()),
    )
    # Honest reporting: converged exactly when the recomputed error is within tol.
    assert solution.converged == (naive <= TOL)
    record_property("iterations", solution.iterations)
    record_property("error", solution.error)
    if name not in HARD:
        assert solution.converged and solution.iterations < 10000


def test_plain_nsgs_cycles_on_one_object(record_property):
    """Plain NSGS (ω = 1, local problems solved to convergence) stalls on OneObject.

    The error then cycles between about 1e-3 and 2e-3 (period 75 sweeps) and never comes
    near 1e-4, as Siconos 4.4's NSGS does not either; the solver says so (converged=False)
    and reports the error of the r it returns. RockPile_tob1, the other problem Siconos
    does not solve, does reach 1e-4 here with ω = 1 (≈ 1450 sweeps), but only narrowly —
    its plain-NSGS iterates jump by an order of magnitude now and then — so only
    honesty is asserted for it (test_solve_every_bundled_problem).
    """
    problem = load(path_of("OneObject-i100000-499"))
    solution = solve(problem, tol=TOL, max_iter=10000)
    record_property("error", solution.error)
    assert not solution.converged and solution.iterations == 10000
    assert 5e-4 < solution.error < 5e-3
    assert solution.error == pytest.approx(naive_error(problem, solution.r), rel=1e-9)


@pytest.mark.parametrize("name", sorted(HARD))
def test_relaxation_brings_the_hard_two_to_tolerance(name, record_property):
    """Under-relaxation ω = 0.9 damps the cycling: both reach 1e-4 (≈ 200 and 1500 sweeps)."""
    problem = load(path_of(name))
    solution = solve(problem, tol=TOL, max_iter=5000, omega=0.9)
    record_property("iterations", solution.iterations)
    assert solution.converged
    assert naive_error(problem, solution.r) <= TOL


@pytest.mark.parametrize(
    "name",
    [
        "Capsules-i100-889",
        "fc2d_FrictionContactProblem00071",
        "LMGC_100_PR_PerioBox-i00361-60-03000",
    ],
)
def test_relative_error_matches_the_naive_residual(name):
    problem = load(path_of(name))
    rng = np.random.default_rng(11)
    scale = float(np.linalg.norm(problem.q) / max(abs(problem.W).max(), 1e-300))
    for _ in range(3):
        r = rng.normal(size=problem.q.shape) * scale / problem.q.shape[0]
        assert relative_error(problem, r) == pytest.approx(naive_error(problem, r), rel=1e-9)


def test_warm_start():
    problem = load(path_of("KaplasTower-i1061-4"))
    cold = solve(problem, tol=1e-6)
    again = solve(problem, tol=1e-6, r0=cold.r)
    assert again.iterations == 0 and again.converged
    np.testing.assert_array_equal(again.r, cold.r)
    assert again.error == pytest.approx(cold.error, rel=1e-12)
    warm = solve(problem, tol=1e-8, r0=cold.r)
    assert warm.converged
    assert warm.iterations < solve(problem, tol=1e-8).iterations


def test_check_every_and_chunks_keep_the_error_honest():
    problem = load(path_of("fc2d_FrictionContactProblem00727"))
    every = solve(problem, tol=TOL)
    sparse_checks = solve(problem, tol=TOL, check_every=7)
    assert sparse_checks.converged and sparse_checks.iterations % 7 == 0
    assert every.iterations <= sparse_checks.iterations < every.iterations + 7
    capped = solve(problem, tol=1e-12, max_iter=13, check_every=5)
    assert capped.iterations == 13 and not capped.converged
    assert capped.error == pytest.approx(naive_error(problem, capped.r), rel=1e-9)


# --------------------------------------------------------------------------- analytic


def delassus(positions, radius, mass, inertia, contacts, dim):
    """W = H M⁻¹ Hᵀ and H for rigid spheres; ``contacts`` = (candidate, antagonist or
    None for the ground, contact point, normal from antagonist to candidate)."""
    rot = 1 if dim == 2 else 3
    dof = dim + rot
    H = np.zeros((dim * len(contacts), dof * len(positions)))
    for alpha, (i, j, point, normal) in enumerate(contacts):
        normal = np.asarray(normal, float)
        if dim == 2:
            frame = np.array([normal, [normal[1], -normal[0]]])
        else:
            helper = (
                np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
            )
            first = helper - (helper @ normal) * normal
            first /= np.linalg.norm(first)
            frame = np.array([normal, first, np.cross(normal, first)])
        for body, sign in ((i, 1.0), (j, -1.0)):
            if body is None:
                continue
            arm = np.asarray(point, float) - positions[body]
            # Velocity of the contact point of body: v + ω × arm.
            if dim == 2:
                spin = np.array([[-arm[1]], [arm[0]]])
            else:
                spin = -np.array([[0, -arm[2], arm[1]], [arm[2], 0, -arm[0]], [-arm[1], arm[0], 0]])
            point_velocity = np.hstack([np.eye(dim), spin])
            H[dim * alpha : dim * alpha + dim, dof * body : dof * body + dof] += (
                sign * frame @ point_velocity
            )
    inverse_mass = np.tile(
        np.r_[np.full(dim, 1.0 / mass), np.full(rot, 1.0 / inertia)], len(positions)
    )
    return H @ np.diag(inverse_mass) @ H.T, H


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("push", [0.3, 3.0])
def test_one_sphere_on_the_ground(dim, push):
    """A sphere on the ground after one step of gravity, pushed sideways at v0.

    W = diag(1/m, 3.5/m, …) (I = 2/5 m R²). r_n = m g Δt; below v0 = 3.5 μ g Δt the sphere
    starts rolling, r_t = −(2/7) m v0 (its centre keeps 5/7 of v0); above, it slides,
    r_t = −μ m g Δt.
    """
    mass, radius, g, dt, mu = 2.0, 0.1, 9.81, 1e-2, 0.4
    inertia = 0.4 * mass * radius**2
    centre = np.zeros(dim)
    centre[1] = radius
    normal = np.zeros(dim)
    normal[1] = 1.0
    W, H = delassus([centre], radius, mass, inertia, [(0, None, np.zeros(dim), normal)], dim)
    v_free = np.zeros(dim + (1 if dim == 2 else 3))
    v_free[0], v_free[1] = push * 3.5 * mu * g * dt, -g * dt
    q = H @ v_free
    problem = Problem("one sphere", "", dim, sp.csr_matrix(W), q, np.array([mu]))
    solution = solve(problem, tol=1e-14)
    assert solution.converged
    r = solution.r
    assert r[0] == pytest.approx(mass * g * dt, rel=1e-12)
    v0 = v_free[0]
    expected_t = -2.0 / 7.0 * mass * v0 if push < 1.0 else -mu * mass * g * dt
    assert np.linalg.norm(r[1:]) == pytest.approx(abs(expected_t), rel=1e-12)
    # The impulse along x on the sphere's centre: the v_x column of Hᵀ r.
    assert H[:, 0] @ r == pytest.approx(expected_t, rel=1e-12)
    assert abs(solution.u[0]) <= 1e-12 * g * dt  # u_n = 0: the sphere stays on the ground


@pytest.mark.parametrize("dim", [2, 3])
def test_column_of_two_spheres_carries_the_weight_above(dim):
    """Two spheres stacked on the ground: impulses 2 m g Δt and m g Δt, no friction used.

    The two contacts are coupled (W has off-diagonal blocks), so this exercises the
    Gauss–Seidel coupling; complementarity is checked on each contact.
    """
    mass, radius, g, dt, mu = 1.5, 0.05, 9.81, 1e-3, 0.3
    inertia = 0.4 * mass * radius**2
    up = np.zeros(dim)
    up[1] = 1.0
    centres = [radius * up, 3.0 * radius * up]
    contacts = [(0, None, np.zeros(dim), up), (1, 0, 2.0 * radius * up, up)]
    W, H = delassus(centres, radius, mass, inertia, contacts, dim)
    dof = dim + (1 if dim == 2 else 3)
    v_free = np.zeros(2 * dof)
    v_free[1] = v_free[dof + 1] = -g * dt
    problem = Problem("column", "", dim, sp.csr_matrix(W), H @ v_free, np.array([mu, mu]))
    solution = solve(problem, tol=1e-14)
    assert solution.converged
    r, u = solution.r.reshape(2, dim), solution.u.reshape(2, dim)
    np.testing.assert_allclose(r[:, 0], [2.0 * mass * g * dt, mass * g * dt], rtol=1e-12)
    np.testing.assert_allclose(r[:, 1:], 0.0, atol=1e-12 * mass * g * dt)
    # Signorini and Coulomb at the solution.
    scale_u = g * dt
    assert np.all(r[:, 0] >= 0.0) and np.all(u[:, 0] >= -1e-12 * scale_u)
    assert np.all(np.abs(r[:, 0] * u[:, 0]) <= 1e-12 * scale_u * mass * g * dt)
    assert np.all(np.linalg.norm(r[:, 1:], axis=1) <= mu * r[:, 0])
    # Both bodies end at rest: v = v_free + M⁻¹ Hᵀ r.
    inverse_mass = np.tile(np.r_[np.full(dim, 1.0 / mass), np.full(dof - dim, 1.0 / inertia)], 2)
    velocity = v_free + inverse_mass * (H.T @ solution.r)
    np.testing.assert_allclose(velocity, 0.0, atol=1e-12 * g * dt)


def test_open_contact_carries_nothing():
    problem = Problem(
        "open",
        "",
        3,
        sp.csr_matrix(np.diag([1.0, 3.5, 3.5])),
        np.array([0.2, 1.0, -1.0]),
        np.array([0.5]),
    )
    solution = solve(problem)
    assert solution.iterations == 0 and solution.converged
    np.testing.assert_array_equal(solution.r, 0.0)


# --------------------------------------------------------------------------- API


def test_solve_validates_its_input():
    good = Problem(
        "p", "", 2, sp.csr_matrix(np.diag([1.0, 3.0])), np.array([-1.0, 0.0]), np.array([0.3])
    )
    for kwargs, field in (
        ({"tol": 0.0}, "tol"),
        ({"tol": math.nan}, "tol"),
        ({"max_iter": -1}, "max_iter"),
        ({"max_iter": 2.5}, "max_iter"),
        ({"r0": np.zeros(3)}, "r0"),
        ({"omega": 2.0}, "omega"),
        ({"check_every": 0}, "check_every"),
    ):
        with pytest.raises(InputError, match=field):
            solve(good, **kwargs)
    bad_block = Problem("p", "", 2, sp.csr_matrix(np.diag([1.0, -3.0])), good.q, good.mu)
    with pytest.raises(InputError, match="positive definite"):
        solve(bad_block)
    bad_mu = Problem("p", "", 2, good.W, good.q, np.array([-0.1]))
    with pytest.raises(InputError, match="mu"):
        solve(bad_mu)
    bad_size = Problem("p", "", 3, good.W, good.q, good.mu)
    with pytest.raises(InputError):
        solve(bad_size)


def test_report_and_its_table():
    names = ["Capsules-i101-404", "OneObject-i100000-499"]
    rows = report([path_of(name) for name in names], tol=TOL, max_iter=200)
    assert [row["name"] for row in rows] == names
    for row in rows:
        assert set(row) == {
            "name", "dim", "contacts", "iterations", "setup", "time", "error", "converged",
        }  # fmt: skip
        assert row["time"] >= 0.0 and row["setup"] >= 0.0
    assert rows[0]["converged"] and not rows[1]["converged"] and rows[1]["iterations"] == 200
    table = format_report(rows).splitlines()
    assert len(table) == 2 + len(rows)
    assert table[0].split() == [
        "file",
        "d",
        "contacts",
        "iterations",
        "time",
        "[s]",
        "error",
        "converged",
    ]
    assert table[2].split()[0] == names[0] and table[2].split()[-1] == "yes"
    assert table[3].split()[-1] == "NO"
    assert len({len(line) for line in table}) == 1  # fixed width
    with pytest.raises(InputError, match="no such file"):
        report([DATA / "absent.hdf5"])


def test_a_prepared_problem_solves_as_the_problem_and_keeps_its_buffers():
    problem = load(path_of("Capsules-i101-404"))
    prepared = prepare(problem)
    direct = solve(problem, tol=1e-6, max_iter=500)
    first = solve(prepared, tol=1e-6, max_iter=500)
    again = solve(prepared, tol=1e-6, max_iter=500)
    # The same arithmetic on the same arrays: bitwise the same solution, every time.
    for other in (first, again):
        assert np.array_equal(other.r, direct.r) and np.array_equal(other.u, direct.u)
        assert other.iterations == direct.iterations and other.error == direct.error
    assert first.u is not again.u  # the returned u is a copy, not the prepared buffer


def test_the_fclib_command_says_a_directory_is_a_directory(tmp_path, capsys):
    from coupling.cli import main
    from dem.errors import EXIT_INPUT_ERROR

    assert main(["fclib", str(tmp_path)]) == EXIT_INPUT_ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert f"{tmp_path} = '/': is a directory" in err and "no such file" not in err, err
