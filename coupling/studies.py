"""Study functions for ``demfem sweep`` (kind = "function"; study files in cases/studies/).

Each is ``fn(settings, case, out) -> dict`` (coupling.sweep): ``settings`` the point's
undotted settings, ``case`` the study's case with the dotted ones applied (or None),
``out`` the point's folder. Results are plain JSON (numbers, lists, tables).

* :func:`biot_point` — the lumped (one temperature per particle) model the DEM uses
  against the particle-resolved FEM (:mod:`fem_reference.resolved`), two spheres or a
  chain, over a contact-radius ratio a/R and a convective Biot number Bi = hR/λ.
* :func:`packed_bed_point` — the effective conductivity of a deposited random packing
  (:func:`coupling.homogenise.virtual_conductivity`) for several conductance laws on the
  same frozen contact forces, beside the Zehner–Bauer–Schlünder correlation
  (:func:`zbs_conductivity`) at the packing's measured porosity.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np

from dem.errors import InputError

__all__ = [
    "BIOT_UNITS",
    "PACKED_BED_UNITS",
    "biot_point",
    "biot_report",
    "markdown_table",
    "conductance_report",
    "lumped_chain",
    "packed_bed_point",
    "packed_bed_report",
    "resolution_report",
    "spread",
    "zbs_conductivity",
]


# ---------------------------------------------------------------------------- Biot ≪ 1
def lumped_chain(
    capacity: float, contact: float, wall: float | None, air: float, count: int
) -> tuple[np.ndarray, np.ndarray]:
    """The DEM's linear system for N equal spheres in a row: C dT/dt = −A T + b.

    Parameters
    ----------
    capacity : C = ρ c_p (4/3)πR³ of one sphere [J/K]
    contact : H between neighbours [W/K]
    wall : H_w to an isothermal wall at each end [W/K], None for free ends
    air : G = h 4πR², each sphere's exchange with the air [W/K]
    count : N

    Returns A (N, N) [W/K] and the unit loads (N, 2): b = loads @ (T_low, T_high) + G T_a.
    """
    matrix = np.zeros((count, count))
    for i in range(count - 1):
        matrix[[i, i + 1], [i, i + 1]] += contact
        matrix[[i, i + 1], [i + 1, i]] -= contact
    matrix += air * np.eye(count)
    loads = np.zeros((count, 2))
    if wall is not None:
        matrix[0, 0] += wall
        matrix[-1, -1] += wall
        loads[0, 0], loads[-1, 1] = wall, wall
    return matrix / capacity, loads / capacity


def _lumped_history(rate, loads, ends, air_rate, t_air, initial, times) -> np.ndarray:
    """Exact solution of dT/dt = −rate T + loads·ends + air_rate·T_a at ``times`` (n_t, N):
    eigenvectors of the symmetric rate matrix (uniform capacity), no time-stepping error."""
    steady = np.linalg.solve(rate, loads @ ends + air_rate * t_air)
    values, vectors = np.linalg.eigh(rate)
    start = vectors.T @ (initial - steady)
    return steady + (np.exp(-np.outer(times, values)) * start) @ vectors.T


#: Units of :func:`biot_point`'s results (dotted path or pattern -> unit, the convention of
#: ``metrics.json``'s table, :func:`coupling.metrics.units_table`: '1' a dimensionless
#: ratio, an explanation in parentheses; the sweep puts them in results.csv's headers).
BIOT_UNITS = {
    "model": "",
    "contact_ratio": "1 (a/R)",
    "biot": "1 (hR/λ)",
    "error": "1 (|T̄_resolved − T_lumped|/ΔT)",
    "signed_error": "1 ((T̄_resolved − T_lumped)/ΔT)",
    "error_time": "s",
    "error_sphere": "index (1 the first sphere)",
    "tau_fast": "s",
    "tau_slow": "s",
    "diffusion_time": "s (R²ρc_p/λ)",
    "windows.*.duration": "s",
    "windows.*.steps": "count",
    "windows.*.dt": "s",
    "elements": "count",
    "timings.*": "s",
}


def biot_point(settings: dict, case, out: Path) -> dict:
    """Largest error of the lumped model against the resolved one (the Biot ≪ 1 study).

    Settings: ``model`` ("pair": two isolated spheres, one hot, relaxing and cooling;
    "chain": ``count`` spheres between a hot and a cold isothermal patch, from cold),
    ``contact_ratio`` a/R, ``biot`` Bi = hR/λ of the convection on the curved surfaces
    (air at the cold temperature), ``radius`` R [m], ``conductivity`` λ [W/(m·K)],
    ``capacity`` ρc_p [J/(m³·K)], optional ``steps_per_tau`` (default 80), ``max_steps``
    (2000), ``count`` (chain: 3).

    The lumped model is the DEM's (paper eq. 5–6): one temperature per sphere, capacity
    ρc_p (4/3)πR³ of the whole ball, H = 2λa between spheres (two half-spaces through a
    disc of radius a), H_w = 4λa to an isothermal patch (one half-space: the spreading
    resistance 1/(4λa) of the sphere's side alone), convection h·4πR². It is solved
    exactly; the resolved model is ResolvedChain (P2, Crank–Nicolson after 4 backward Euler
    steps) to five times the lumped model's slowest time constant τ_slow, in two windows
    (see the code: the start at Δt = τ_fast/``steps_per_tau``, then the whole at most
    ``max_steps`` steps). The error is max over time and spheres of
    |T̄_resolved − T_lumped| / ΔT, T̄ the volume mean, ΔT the initial temperature
    difference; the signed error at that moment is also reported. ``units`` is
    :data:`BIOT_UNITS`.
    """
    from fem_reference.resolved import ResolvedChain, sphere_chain_mesh

    started = time.perf_counter()
    model = settings.get("model", "pair")
    if model not in ("pair", "chain"):
        raise InputError("model", model, "must be 'pair' or 'chain'")
    ratio, biot = float(settings["contact_ratio"]), float(settings["biot"])
    radius = float(settings.get("radius", 1.5e-3))
    conductivity = float(settings.get("conductivity", 45.0))
    capacity = float(settings.get("capacity", 7800.0 * 460.0))
    count = 2 if model == "pair" else int(settings.get("count", 3))
    a = ratio * radius
    h = biot * conductivity / radius
    sphere = capacity * 4.0 / 3.0 * math.pi * radius**3
    contact, air = 2.0 * conductivity * a, h * 4.0 * math.pi * radius**2
    wall = 4.0 * conductivity * a if model == "chain" else None
    rate, loads = lumped_chain(sphere, contact, wall, air, count)
    values = np.linalg.eigvalsh(rate)
    t_cold, span = 293.15, 100.0
    ends = np.array([t_cold + span, t_cold])
    tau_fast, tau_slow = 1.0 / values.max(), 1.0 / values.min()
    steps_per_tau = float(settings.get("steps_per_tau", 80))
    max_steps = int(settings.get("max_steps", 2000))
    duration = 5.0 * tau_slow
    # Two windows: the start, five fastest time constants at Δt = τ_fast/steps_per_tau
    # (it must also resolve the spheres' own diffusion time R²/α, which it does at 80:
    # the error changed by 4e-5 from 80 to 320 steps per τ_fast at a/R = 0.01, Bi = 10⁻³),
    # then the whole transient with at most max_steps steps, read after the first window.
    window = min(duration, 5.0 * tau_fast)
    windows = [(window, math.ceil(steps_per_tau * window / tau_fast))]
    if window < duration:
        windows.append((duration, min(max_steps, math.ceil(steps_per_tau * duration / tau_fast))))

    mesh_started = time.perf_counter()
    chain = sphere_chain_mesh(count, radius, a, end_contact_radius=a if wall else None)
    resolved = ResolvedChain(
        chain, conductivity, capacity, convection=h, air_temperature=t_cold,
        end_temperatures=tuple(ends) if wall else None,
    )  # fmt: skip
    initial = np.full(count, t_cold)
    if model == "pair":
        initial[0] += span
    mesh_time = time.perf_counter() - mesh_started
    times, differences, steps = [], [], []
    for k, (length, count_steps) in enumerate(windows):
        history = resolved.run(
            initial, length / count_steps, count_steps, theta=0.5, startup_steps=4
        )
        lumped = _lumped_history(rate, loads, ends, air / sphere, t_cold, initial, history.time)
        keep = history.time > window if k > 0 else slice(None)
        times.append(history.time[keep])
        differences.append(((history.mean_temperature - lumped) / span)[keep])
        steps.append({"duration": length, "steps": count_steps, "dt": length / count_steps})
    times, difference = np.concatenate(times), np.concatenate(differences)
    worst = np.unravel_index(int(np.argmax(np.abs(difference))), difference.shape)
    return {
        "model": model,
        "contact_ratio": ratio,
        "biot": biot,
        "error": float(np.abs(difference).max()),
        "signed_error": float(difference[worst]),
        "error_time": float(times[worst[0]]),
        "error_sphere": int(worst[1]) + 1,
        "tau_fast": tau_fast,
        "tau_slow": tau_slow,
        "diffusion_time": radius**2 * capacity / conductivity,
        "windows": steps,
        "elements": int(chain.mesh.t.shape[1]),
        "timings": {"mesh": mesh_time, "total": time.perf_counter() - started},
        "units": dict(BIOT_UNITS),
    }


# ---------------------------------------------------------------------------- packed bed
def zbs_conductivity(
    porosity: float, solid: float, fluid: float, flattening: float = 0.0, shape: float = 1.25
) -> float:
    """Zehner–Bauer–Schlünder effective conductivity of a packed bed of spheres [W/(m·K)].

        k/λ_f = (1 − √(1−ε)) + √(1−ε) [φ κ + (1 − φ) k_c/λ_f],      κ = λ_s/λ_f,
        k_c/λ_f = 2/N [B(κ−1)/(N² κ) ln(κ/B) − (B+1)/2 − (B−1)/N],   N = 1 − B/κ,
        B = C_f ((1−ε)/ε)^(10/9),  C_f = 1.25 for spheres

    (Zehner & Schlünder, Chem. Ing. Tech. 42 (1970) 933, doi:10.1002/cite.330421408;
    the flattening coefficient φ from Bauer & Schlünder, Int. Chem. Eng. 18 (1978) 189;
    the form of the VDI Heat Atlas, 2nd ed. (2010), D6.3, without radiation and without
    the Smoluchowski effect of the gas). φ = 0: point contacts, all heat through the gas.
    """
    kappa = solid / fluid
    b = shape * ((1.0 - porosity) / porosity) ** (10.0 / 9.0)
    n = 1.0 - b / kappa
    core = 2.0 / n * (b * (kappa - 1.0) / (n**2 * kappa) * math.log(kappa / b)
                      - (b + 1.0) / 2.0 - (b - 1.0) / n)  # fmt: skip
    root = math.sqrt(1.0 - porosity)
    return fluid * ((1.0 - root) + root * (flattening * kappa + (1.0 - flattening) * core))


#: Units of :func:`packed_bed_point`'s results (as :data:`BIOT_UNITS`).
PACKED_BED_UNITS = {
    "conductivity.*": "W/(m·K)",
    "contacts.*": "count",
    "porosity": "1",
    "particles": "count",
    "bed_height": "m",
    "coordination": "1 (loaded contacts per particle)",
    "flattening": "1 (mean (a/R)²)",
    "fluid_conductivity": "W/(m·K)",
    "solid_conductivity": "W/(m·K)",
    "zbs*": "W/(m·K)",
    "timings.*": "s",
}


def packed_bed_point(settings: dict, case, out: Path) -> dict:
    """Effective conductivity of a deposited packing for each law of ``settings["laws"]``.

    The case (3D, no punch) is run: a loose lattice deposited under gravity until at rest,
    the mechanics frozen (one heat step), the contact forces of the frozen network kept.
    For each law the conductances of the same contacts under the same forces
    (:func:`dem.conductance.contact_conductance`) give K along x by
    :func:`coupling.homogenise.virtual_conductivity` (walls x = 0 and x = L at 1 K and
    0 K, gradient fitted over the middle half). The porosity is measured in the core the
    gradient is fitted in (x in the middle half, a mean diameter from the side walls, the
    floor and the bed's top), by sampling 2·10⁵ points; the ZBS correlation is evaluated
    there, with the air's conductivity at the case's air temperature, with φ = 0 and with
    φ = the mean (a/R)² of the Hertz contacts between particles (Bauer–Schlünder's
    flattening: the contacts' share of a sphere's cross-section). Rows that conduct
    nothing (rattlers under the Hertz law) are given a negligible conductance (see code).
    ``units`` is :data:`PACKED_BED_UNITS`.
    """
    from scipy.spatial import cKDTree

    from coupling.homogenise import virtual_conductivity
    from coupling.pipeline import FrozenNetwork
    from coupling.sweep_point import quiet
    from dem.air import air_properties
    from dem.build import build_scene
    from dem.conductance import contact_conductance
    from dem.contacts import SPHERE_SPHERE
    from dem.run import Simulation
    from dem.rundir import RunDirectory

    if case is None or case.dim != 3 or case.punch is not None:
        raise InputError(
            "study.case", getattr(case, "case", None), "needs a 3D case without a punch"
        )
    laws = settings.get("laws", ["hertz", "hertz+gas_gap"])
    started = time.perf_counter()
    scene = build_scene(case)
    run_dir = quiet(RunDirectory(out, case, force=True))
    frozen = FrozenNetwork()
    try:
        simulation = Simulation(case, scene, run_dir, observers=[frozen])
        simulation.run()
    finally:
        run_dir.close()
    if not frozen.frozen:
        raise RuntimeError("the packing never froze: no contact forces to measure with")
    force = frozen.normal_force
    scene = frozen.scene  # the state the network froze in (the same as at the end here)
    bodies = scene.bodies
    diameter = 2.0 * float(bodies.radius.mean())
    top = float((bodies.position[:, 2] + bodies.radius).max())
    low = np.array([0.25 * scene.box[0], diameter, diameter])
    high = np.array([0.75 * scene.box[0], scene.box[1] - diameter, top - diameter])
    rng = np.random.default_rng(case.case.seed)
    samples = low + (high - low) * rng.random((200_000, 3))
    near = cKDTree(bodies.position).query_ball_point(samples, float(bodies.radius.max()))
    solid = np.fromiter(
        (any(np.sum((bodies.position[j] - x) ** 2) <= bodies.radius[j] ** 2 for j in js)
         for x, js in zip(samples, near, strict=True)), dtype=bool, count=len(samples),
    )  # fmt: skip
    porosity = 1.0 - float(solid.mean())

    material = case.materials[case.particles.material]
    fluid = air_properties(case.air.temperature).conductivity
    results: dict = {"conductivity": {}, "contacts": {}}
    table = scene.candidates
    pairs = table.kind == SPHERE_SPHERE
    for law_name in laws:
        law = dataclasses.replace(simulation.heat.law, name=law_name)
        conductance = contact_conductance(scene, law, force)
        results["contacts"][law_name] = int(np.count_nonzero(conductance[pairs] > 0))
        # Rattlers (particles no loaded contact holds) make the Hertz network singular:
        # every candidate row that conducts nothing gets 10⁻⁹ of the largest conductance,
        # which fixes their temperatures at their neighbours' and carries no heat that
        # shows (a relative 10⁻⁹ per row).
        conductance = np.where(conductance > 0, conductance, 1e-9 * conductance.max())
        results["conductivity"][law_name] = float(virtual_conductivity(scene, conductance, axis=0))
    hertz = contact_conductance(
        scene, dataclasses.replace(simulation.heat.law, name="hertz"), force
    )
    loaded = pairs & (hertz > 0)
    i, j = table.candidate[loaded], table.antagonist[loaded]
    contact_radius = hertz[loaded] / (2.0 * material.conductivity)  # H = 2λa
    flattening = float(
        np.mean((contact_radius / (0.5 * (bodies.radius[i] + bodies.radius[j]))) ** 2)
    )
    results |= {
        "porosity": porosity,
        "particles": int(bodies.count),
        "bed_height": top,
        "coordination": 2.0 * int(loaded.sum()) / bodies.count,
        "flattening": flattening,
        "fluid_conductivity": fluid,
        "solid_conductivity": material.conductivity,
        "zbs": zbs_conductivity(porosity, material.conductivity, fluid),
        "zbs_flattened": zbs_conductivity(porosity, material.conductivity, fluid, flattening),
        "zbs_contacts_only": math.sqrt(1.0 - porosity) * flattening * material.conductivity,
        "timings": {"total": time.perf_counter() - started},
        "units": dict(PACKED_BED_UNITS),
    }
    return results


# ---------------------------------------------------------------------------- the report
def _records(folder: Path) -> list[dict]:
    """The point records of a sweep's output folder (coupling.sweep), in the study's order."""
    records = [json.loads(p.read_text()) for p in sorted((folder / "points").glob("*.json"))]
    return sorted(records, key=lambda r: r.get("index", 0))


def spread(values) -> tuple[float, float, int]:
    """Mean, sample standard deviation (0 for one value) and count of the finite values."""
    values = np.array([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    if values.size == 0:
        return math.nan, math.nan, 0
    return float(values.mean()), float(values.std(ddof=1)) if values.size > 1 else 0.0, values.size


def _pm(values, scale: float = 1.0, digits: int = 3) -> str:
    mean, std, count = spread(values)
    if count == 0:
        return "–"
    return f"{mean * scale:.{digits}g} ± {std * scale:.{2 if digits > 2 else 1}g}"


def markdown_table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def biot_report(folder: Path, chain: Path | None, figures: Path) -> str:
    """Table and map of the lumped model's error over a/R and Bi (docs/studies.md)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = [r for r in _records(folder) if r["status"] == "done"]
    ratios = sorted({r["results"]["contact_ratio"] for r in records})
    biots = sorted({r["results"]["biot"] for r in records})
    error = np.full((len(biots), len(ratios)), np.nan)
    for r in records:
        res = r["results"]
        error[biots.index(res["biot"]), ratios.index(res["contact_ratio"])] = res["error"]

    def band(e: float) -> str:
        if not np.isfinite(e):
            return "–"
        mark = "< 1 %" if e < 0.01 else "< 5 %" if e < 0.05 else "< 10 %" if e < 0.1 else "≥ 10 %"
        return f"{100 * e:.2g} % ({mark})"

    rows = [
        [f"{b:g}", *(band(error[i, j]) for j in range(len(ratios)))] for i, b in enumerate(biots)
    ]
    text = markdown_table(["Bi \\ a/R", *(f"{a:g}" for a in ratios)], rows)
    figure, axes = plt.subplots(figsize=(6.0, 4.5))
    x, y = np.log10(ratios), np.log10(biots)
    mesh = axes.pcolormesh(x, y, 100 * error, shading="nearest", cmap="viridis",
                           norm=matplotlib.colors.LogNorm())  # fmt: skip
    if len(ratios) > 1 and len(biots) > 1:
        lines = axes.contour(x, y, 100 * error, levels=[1, 5, 10], colors=["w", "orange", "r"])
        axes.clabel(lines, fmt="%g %%")
    for i in range(len(biots)):
        for j in range(len(ratios)):
            axes.text(x[j], y[i], f"{100 * error[i, j]:.2g}", ha="center", va="center",
                      color="k", fontsize=8, bbox={"fc": "w", "alpha": 0.6, "lw": 0})  # fmt: skip
    axes.set_xlabel("log10 a/R")
    axes.set_ylabel("log10 Bi = hR/λ")
    axes.set_title("lumped vs resolved: max |ΔT̄|/ΔT [%], two spheres")
    figure.colorbar(mesh, label="error [%]")
    figure.tight_layout()
    figures.mkdir(parents=True, exist_ok=True)
    figure.savefig(figures / "biot_map.png", dpi=110)
    plt.close(figure)
    if chain is not None and (chain / "points").is_dir():
        rows = []
        for r in _records(chain):
            if r["status"] != "done":
                continue
            res = r["results"]
            rows.append([f"{res['contact_ratio']:g}", f"{res['biot']:g}", f"{100 * res['error']:.2g} %",
                         f"{100 * res['signed_error']:+.2g} %", f"{res['error_time']:.3g}",
                         res["error_sphere"], f"{res['timings']['total']:.0f}"])  # fmt: skip
        text += "\n\nChain of three spheres between a hot and a cold patch:\n\n" + markdown_table(
            ["a/R", "Bi", "error", "signed", "at t [s]", "sphere", "wall time [s]"], rows
        )
    return text


def conductance_report(folder: Path, figures: Path) -> str:
    """Spread of the punch heat flow and of θ at the probes over law × correlation × seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = [r for r in _records(folder) if r["status"] == "done"]
    laws = list(dict.fromkeys(r["varied"]["heat.conductance"] for r in records))
    correlations = list(dict.fromkeys(r["varied"]["heat.convection"] for r in records))
    probes = ["axis_1d", "axis_3d", "axis_5d", "beside"]
    rows, flows = [], {}
    for law in laws:
        for correlation in correlations:
            group = [r for r in records if r["varied"]["heat.conductance"] == law
                     and r["varied"]["heat.convection"] == correlation]  # fmt: skip
            m = [r["metrics"] for r in group]
            flows[law, correlation] = spread([x["heat.punch_heat_flow"] for x in m])
            rows.append([law, correlation, len(group), _pm([x["heat.punch_heat_flow"] for x in m]),
                         _pm([x["heat.reservoir_punch"] for x in m]),
                         *(_pm([x[f"theta.{p}"] for x in m], digits=2) for p in probes)])  # fmt: skip
    text = markdown_table(["law", "convection", "seeds", "punch heat flow [W]", "punch heat [J]",
                      *(f"θ {p}" for p in probes)], rows)  # fmt: skip
    figure, axes = plt.subplots(figsize=(7.0, 4.0))
    width = 0.8 / max(1, len(correlations))
    for k, correlation in enumerate(correlations):
        means = [flows[law, correlation][0] for law in laws]
        stds = [flows[law, correlation][1] for law in laws]
        axes.bar(np.arange(len(laws)) + k * width, means, width, yerr=stds, capsize=3,
                 label=correlation)  # fmt: skip
    axes.set_xticks(np.arange(len(laws)) + 0.4 - width / 2, laws)
    axes.set_ylabel("punch heat flow at the end [W]")
    axes.set_yscale("log")
    axes.legend(title="convection")
    axes.set_title("punch_2d, 120 s of heating: mean ± sd over seeds")
    figure.tight_layout()
    figure.savefig(figures / "conductance_law.png", dpi=110)
    plt.close(figure)
    return text


def resolution_report(folder: Path, figures: Path) -> str:
    """DEM–FEM error and run time over particle count × mesh size (seeds averaged)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = [r for r in _records(folder) if r["status"] == "done"]
    counts = sorted({r["varied"]["particles.count"] for r in records})
    sizes = sorted({r["varied"]["compare.mesh_size"] for r in records})
    rows = []
    figure, (left, right) = plt.subplots(1, 2, figsize=(9.0, 3.8))
    for count in counts:
        l2, times = [], []
        for size in sizes:
            group = [r for r in records if r["varied"]["particles.count"] == count
                     and r["varied"]["compare.mesh_size"] == size]  # fmt: skip
            m = [r["metrics"] for r in group]
            mean_l2 = spread([x["final.relative_l2"] for x in m])
            fem = [x["timings.fem_setup"] + x["timings.fem_march"] for x in m]
            l2.append(mean_l2)
            times.append(spread(fem))
            rows.append([count, f"{1e3 * size:g}", len(group), _pm([x["final.relative_l2"] for x in m]),
                         _pm([x["coarse_grained.final.relative_l2"] for x in m]),
                         _pm([x["final.mean_absolute"] for x in m], digits=2),
                         _pm([x["punch_heat.relative_difference"] for x in m], digits=2),
                         _pm([x["parameters.elements"] for x in m]),
                         _pm([x["timings.dem"] for x in m], digits=2),
                         _pm(fem, digits=2)])  # fmt: skip
        left.errorbar(np.array(sizes) * 1e3, [v[0] for v in l2], yerr=[v[1] for v in l2],
                      marker="o", capsize=3, label=f"{count} particles")  # fmt: skip
        right.errorbar(np.array(sizes) * 1e3, [v[0] for v in times], yerr=[v[1] for v in times],
                       marker="o", capsize=3, label=f"{count} particles")  # fmt: skip
    left.set_xlabel("FEM element size [mm]")
    left.set_ylabel("final relative L2 error of θ (centres)")
    right.set_xlabel("FEM element size [mm]")
    right.set_ylabel("FEM wall time [s]")
    right.set_yscale("log")
    for axes in (left, right):
        axes.set_xscale("log")
        axes.legend()
    figure.tight_layout()
    figure.savefig(figures / "resolution.png", dpi=110)
    plt.close(figure)
    return markdown_table(["particles", "h [mm]", "seeds", "rel. L2 (centres)", "rel. L2 (mesh)",
                      "mean abs Δθ", "punch heat rel. diff.", "elements", "DEM [s]", "FEM [s]"],
                     rows)  # fmt: skip


def packed_bed_report(folder: Path, figures: Path) -> str:
    """Packed-bed conductivity per seed and over the ensemble, against ZBS."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = [r for r in _records(folder) if r["status"] == "done"]
    keys = ["conductivity.hertz", "conductivity.hertz+gas_gap", "conductivity.gas_gap", "zbs",
            "zbs_flattened", "zbs_contacts_only"]  # fmt: skip
    rows = []
    for r in records:
        m = r["metrics"]
        rows.append([r["varied"]["case.seed"], f"{m['porosity']:.3f}", f"{m['coordination']:.2f}",
                     *(f"{m[k]:.3g}" for k in keys)])  # fmt: skip
    m = [r["metrics"] for r in records]
    rows.append(["mean ± sd", _pm([x["porosity"] for x in m]), _pm([x["coordination"] for x in m]),
                 *(_pm([x[k] for x in m]) for k in keys)])  # fmt: skip
    figure, axes = plt.subplots(figsize=(6.0, 3.8))
    labels = ["DEM hertz", "DEM hertz+gas_gap", "DEM gas_gap", "ZBS (φ=0)", "ZBS contacts only"]
    chosen = [keys[0], keys[1], keys[2], keys[3], keys[5]]
    spreads = [spread([x[k] for x in m]) for k in chosen]
    axes.bar(labels, [s[0] for s in spreads], yerr=[s[1] for s in spreads], capsize=4,
             color=["C0", "C0", "C0", "C1", "C1"])  # fmt: skip
    axes.set_yscale("log")
    axes.set_ylabel("effective conductivity [W/(m·K)]")
    axes.set_title(f"steel spheres in air, {len(records)} packings: mean ± sd")
    plt.setp(axes.get_xticklabels(), rotation=20, ha="right")
    figure.tight_layout()
    figure.savefig(figures / "packed_bed.png", dpi=110)
    plt.close(figure)
    return markdown_table(["seed", "porosity (core)", "coordination", "K hertz", "K hertz+gas_gap",
                      "K gas_gap", "ZBS φ=0", "ZBS φ", "ZBS contacts only"], rows)  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """``python -m coupling.studies [SWEEPS] [FIGURES]``: print the tables of the shipped
    studies' sweeps (default runs/sweeps) and write their plots (default
    docs/figures/studies)."""
    import sys

    argv = sys.argv[1:] if argv is None else argv
    sweeps = Path(argv[0]) if argv else Path("runs/sweeps")
    figures = Path(argv[1]) if len(argv) > 1 else Path("docs/figures/studies")
    figures.mkdir(parents=True, exist_ok=True)
    sections = [
        ("biot", lambda: biot_report(sweeps / "biot", sweeps / "biot_chain", figures)),
        ("conductance_law", lambda: conductance_report(sweeps / "conductance_law", figures)),
        ("resolution", lambda: resolution_report(sweeps / "resolution", figures)),
        ("packed_bed", lambda: packed_bed_report(sweeps / "packed_bed", figures)),
    ]
    for name, build in sections:
        if (sweeps / name / "points").is_dir():
            print(f"## {name}\n\n{build()}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
