"""Siconos 4.4's NSGS on problems handed over as CSR arrays (run by /usr/bin/python3).

    /usr/bin/python3 benchmarks/siconos_fclib_runner.py FOLDER TOL MAX_ITER REPEATS

Debian's ``python3-siconos`` lives in Debian's own Python, not in the project's venv, so
``bench_fclib_profile.py`` writes each problem to ``FOLDER/NAME.npz`` (dim, CSR data,
indices, indptr of W, q, mu) and runs this script. For each problem it solves u = W r + q
with Coulomb friction (W in Siconos's sparse-block storage) by ``fc3d_driver`` /
``fc2d_driver`` and NSGS with Siconos's default options but the tolerance and the
iteration cap, from r = 0, ``REPEATS`` times; it prints
one JSON line (name, iterations, Siconos's own error, driver info, median wall and CPU
time of the driver call [s]) and saves the reaction to ``FOLDER/NAME.r.npy`` so that the caller can
measure its error with the workbench's definition.
"""

import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import siconos.numerics as sn


def main() -> None:
    folder, tol = Path(sys.argv[1]), float(sys.argv[2])
    max_iter, repeats = int(sys.argv[3]), int(sys.argv[4])
    for path in sorted(folder.glob("*.npz")):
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
        solver = sn.SICONOS_FRICTION_3D_NSGS if dim == 3 else sn.SICONOS_FRICTION_2D_NSGS
        driver = sn.fc3d_driver if dim == 3 else sn.fc2d_driver
        times, cpus = [], []
        for _ in range(repeats):
            options = sn.SolverOptions(solver)
            options.iparam[sn.SICONOS_IPARAM_MAX_ITER] = max_iter
            options.dparam[sn.SICONOS_DPARAM_TOL] = tol
            r = np.zeros(m)
            u = np.zeros(m)
            started, cpu = time.perf_counter(), time.process_time()
            info = driver(problem, r, u, options)
            times.append(time.perf_counter() - started)
            cpus.append(time.process_time() - cpu)
            if times[-1] > 1.0:
                break  # timed once, as the workbench's long solves (bench_fclib_profile.LONG)
        np.save(folder / f"{path.stem}.r.npy", r)
        print(
            json.dumps(
                {
                    "name": path.stem,
                    "iterations": int(options.iparam[sn.SICONOS_IPARAM_ITER_DONE]),
                    "error": float(options.dparam[sn.SICONOS_DPARAM_RESIDU]),
                    "info": int(info),
                    "time": statistics.median(times),
                    "cpu": statistics.median(cpus),
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
