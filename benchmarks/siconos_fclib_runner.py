"""Siconos 4.4's NSGS on problems handed over as CSR arrays (run by /usr/bin/python3).

    /usr/bin/python3 benchmarks/siconos_fclib_runner.py FOLDER TOL MAX_ITER REPEATS
    /usr/bin/python3 benchmarks/siconos_fclib_runner.py --serve FOLDER

Debian's ``python3-siconos`` lives in Debian's own Python, not in the project's venv, so
``bench_fclib_profile.py`` writes each problem to ``FOLDER/NAME.npz`` (dim, CSR data,
indices, indptr of W, q, mu) and runs this script. Each problem u = W r + q with Coulomb
friction (W in Siconos's sparse-block storage) is solved by ``fc3d_driver`` /
``fc2d_driver`` and NSGS with Siconos's default options but the tolerance and the
iteration cap, from r = 0.

* Batch form: every problem of FOLDER ``REPEATS`` times; one JSON line a problem (name,
  iterations, Siconos's own error, driver info, median wall and CPU time of the driver
  call [s]).
* ``--serve``: one solve a request, so that the caller can interleave Siconos's solves
  with its own problem by problem. Each line read from stdin is a JSON object
  ``{"name": ..., "tol": ..., "cap": ...}`` (the problem ``FOLDER/NAME.npz``, converted
  once and kept); the answer is one JSON line as above with the wall and CPU time of that
  one call (``"time"``, ``"cpu"`` [s]). An empty line or end of input ends the server.

Either way the reaction is saved to ``FOLDER/NAME.r.npy`` so that the caller can measure
its error with the workbench's definition.
"""

import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import siconos.numerics as sn


def siconos_problem(path: Path):
    """(dim, m, FrictionContactProblem) of ``path`` (an .npz of CSR arrays)."""
    data = np.load(path)
    dim = int(data["dim"])
    m = data["q"].shape[0]
    W = sp.csr_matrix((data["data"], data["indices"], data["indptr"]), shape=(m, m)).tocsc()
    W.indices = W.indices.astype(np.int64)
    W.indptr = W.indptr.astype(np.int64)
    # Siconos's own storage for NSGS: sparse blocks of d×d (fc2d_driver takes no other
    # sparse storage; fc3d_driver would take CSC too, the block storage is its usual one).
    info, blocks = sn.SBM_from_csparse(dim, W)
    if info != 0:
        raise RuntimeError(f"{path.stem}: SBM_from_csparse failed ({info})")
    matrix = sn.NM_new_SBM(m, m, blocks)
    problem = sn.FrictionContactProblem(dim, matrix, data["q"].copy(), data["mu"].copy())
    # Keep the block matrix alive beside the problem (the problem points into it).
    return dim, m, (problem, matrix, blocks)


def solve_once(dim: int, m: int, problem, tol: float, max_iter: int) -> dict:
    """One NSGS solve from r = 0: its outcome, r, and the wall and CPU time of the call."""
    solver = sn.SICONOS_FRICTION_3D_NSGS if dim == 3 else sn.SICONOS_FRICTION_2D_NSGS
    driver = sn.fc3d_driver if dim == 3 else sn.fc2d_driver
    options = sn.SolverOptions(solver)
    options.iparam[sn.SICONOS_IPARAM_MAX_ITER] = max_iter
    options.dparam[sn.SICONOS_DPARAM_TOL] = tol
    r = np.zeros(m)
    u = np.zeros(m)
    started, cpu = time.perf_counter(), time.process_time()
    info = driver(problem, r, u, options)
    wall, cpu = time.perf_counter() - started, time.process_time() - cpu
    return {
        "iterations": int(options.iparam[sn.SICONOS_IPARAM_ITER_DONE]),
        "error": float(options.dparam[sn.SICONOS_DPARAM_RESIDU]),
        "info": int(info),
        "time": wall,
        "cpu": cpu,
        "r": r,
    }


def batch(folder: Path, tol: float, max_iter: int, repeats: int) -> None:
    for path in sorted(folder.glob("*.npz")):
        dim, m, (problem, *_keep) = siconos_problem(path)
        times, cpus = [], []
        for _ in range(repeats):
            outcome = solve_once(dim, m, problem, tol, max_iter)
            times.append(outcome["time"])
            cpus.append(outcome["cpu"])
            if times[-1] > 1.0:
                break  # timed once, as the workbench's long solves (bench_fclib_profile.LONG)
        np.save(folder / f"{path.stem}.r.npy", outcome.pop("r"))
        outcome.update(name=path.stem, time=statistics.median(times), cpu=statistics.median(cpus))
        print(json.dumps(outcome), flush=True)


def serve(folder: Path) -> None:
    loaded = {}
    for line in sys.stdin:
        if not line.strip():
            break
        request = json.loads(line)
        name = request["name"]
        if name not in loaded:
            loaded[name] = siconos_problem(folder / f"{name}.npz")
        dim, m, (problem, *_keep) = loaded[name]
        outcome = solve_once(dim, m, problem, float(request["tol"]), int(request["cap"]))
        np.save(folder / f"{name}.r.npy", outcome.pop("r"))
        outcome["name"] = name
        print(json.dumps(outcome), flush=True)


def main() -> None:
    if sys.argv[1] == "--serve":
        serve(Path(sys.argv[2]))
        return
    folder, tol = Path(sys.argv[1]), float(sys.argv[2])
    batch(folder, tol, int(sys.argv[3]), int(sys.argv[4]))


if __name__ == "__main__":
    main()
