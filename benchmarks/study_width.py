"""The effect of the coarse-graining width and the FEM element size on the flagship
comparison: one DEM run of ``punch_2d`` (the committed bed, 120 s of heating), then the
continuum model derived and solved again for each width and element size.

    python benchmarks/study_width.py [--heat 120] [--no-append]

The width sets both the homogenised K, C, h_a (the kernel's σ = width/√12) and the
coarse-graining of the DEM field the on-mesh metric compares with; the element size sets
how well the FEM resolves the thin heated layer under the punch. Neither is tuned: the
case's defaults are four and two mean diameters. The table shows what they change.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import append_results, machine, markdown_table  # noqa: E402

WIDTHS = (2.0, 3.0, 4.0, 6.0, 8.0)  # mean diameters
MESH_SIZES = (0.5, 1.0, 2.0)  # mean diameters


def main() -> None:
    from cases import case_path, load_case
    from coupling.compare import compare, run_dem

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--heat", type=float, default=120.0, help="heating window [s]")
    parser.add_argument("--no-append", action="store_true")
    args = parser.parse_args()
    case = load_case(case_path("punch_2d"), [f"heat.duration={args.heat}", "output.vtu=false"])
    dem = run_dem(case)
    diameter = 2.0 * float(dem.frozen["scene"].bodies.radius.mean())
    rows = []
    for mesh in MESH_SIZES:
        for width in WIDTHS:
            started = time.perf_counter()
            m = compare(case, mesh_size=mesh * diameter, width=width * diameter, dem=dem).metrics
            heat = m["punch_heat"]
            rows.append({
                "element [d]": mesh, "width [d]": width,
                "centres L2": m["final"]["relative_l2"],
                "centres L∞": m["final"]["relative_linf"],
                "mesh L2": m["coarse_grained"]["final"]["relative_l2"],
                "mesh L∞": m["coarse_grained"]["final"]["relative_linf"],
                "Q_FEM/Q_DEM": heat["fem"] / heat["dem"],
                "FEM penetration [d]": m["penetration"]["fem_diameters"] or float("nan"),
                "FEM time [s]": time.perf_counter() - started,
            })  # fmt: skip
            print(rows[-1], flush=True)
    table = markdown_table(rows)
    penetration = m["penetration"]["dem_diameters"]
    print(table)
    if not args.no_append:
        append_results([
            "", f"## Flagship comparison: coarse-graining width and element size "
            f"({time.strftime('%Y-%m-%d')})", "",
            f"Machine: {machine()}. `benchmarks/study_width.py --heat {args.heat:g}`: one DEM "
            f"run of punch_2d from the committed bed, {args.heat:g} s of heating (the DEM's "
            f"heat reaches {penetration} mean diameters, d = {diameter * 1e3:.2f} mm), the "
            "continuum derived and solved for each element size and width. Errors of θ at "
            "the end; 'centres': the FEM at the particle centres; 'mesh': the DEM "
            "coarse-grained onto the FEM nodes.", "", table, "",
        ])  # fmt: skip


if __name__ == "__main__":
    main()
