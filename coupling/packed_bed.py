"""A heated packed bed's effective conductivity from its probe histories (issue 15;
``cases/packed_bed_3d.toml``), beside Zehner–Bauer–Schlünder.

A lid steps from T_0 to T_lid at the start of heating and the bed warms from the top, its
region probes (``[[heat.probes]]`` slabs, like thermocouples) recording the mean temperature
of their particles at every heat output. :func:`bed_conductivity` reads a run directory —
``case.toml``, ``heat.csv``, ``steps.csv``, the last state file (the frozen bed) — and fits
the bed's thermal diffusivity α three ways (:mod:`dem.conductance`):

* ``below_probe``: the region below the shallowest probe, with that probe's measured history
  as its surface (:func:`dem.conductance.fit_below_probe`, Duhamel's superposition; the
  two-thermocouple method). No surface resistance enters: this is the bed's own α;
* ``erfc_offset``: the semi-infinite step response erfc((x + δ)/(2√(αt))) with an offset δ
  for the lid's contact resistance (:func:`dem.conductance.fit_semi_infinite`) — the Robin
  boundary approximated by an equivalent depth, so α and δ trade off;
* ``erfc``: the same without an offset (the lid taken as perfectly conducting: α too low).

k = α (1 − ε) ρ_s c_s, the capacity of the grains (the gas's is negligible), ε the
porosity of the region the probes span (the hull of their boxes,
:func:`dem.packing.region_packing_fraction`: a section slab holds the looser packing next
to the walls); ZBS, with the gas's conductivity (``air.conductivity``, or air's at
``air.temperature``) and point contacts (:func:`coupling.studies.zbs_conductivity`), at the
bed's core porosity (:func:`dem.packing.core_packing_fraction`, ``zbs``) and at the
region's (``zbs_region``). Depths are from the lid's face at
rest to each region's mean centre height; θ = (T − T_0)/(T_lid − T_0); times on the heat
model's clock (from the lid's step), i.e. the run's clock less the start of the punching,
when the heat model starts.
"""

from __future__ import annotations

import csv
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dem.errors import InputError

__all__ = ["bed_conductivity", "probe_figure", "probe_histories", "summary_line"]


def probe_histories(run_dir: str | Path, names: Sequence[str] | None = None) -> dict:
    """The region probes of a finished run (module docstring): those named in ``names``
    (in that order), or every region probe of the case.

    Returns
    -------
    dict with ``names``, ``depth`` (n_probes,) [m] below the lid's face, ``particles`` per
    probe, ``time`` (n_times,) [s] since the lid's step, ``theta`` (n_times, n_probes),
    ``face`` [m], ``porosity`` (the core's) and ``region_porosity`` (the probes' hull's) [-],
    ``case`` and ``state`` (the last state file's scene).
    """
    from cases import load_case
    from dem.io.state import read_state
    from dem.packing import core_packing_fraction, region_packing_fraction

    run_dir = Path(run_dir)
    case = load_case(run_dir / "case.toml")
    state = read_state(sorted((run_dir / "state").glob("state_*.h5"))[-1])
    position = state.bodies.position
    face = float(state.punch.face_height)
    regions = {probe["name"]: probe for probe in case.heat.probes if "low" in probe}
    wanted = list(regions) if names is None else list(names)
    unknown = [name for name in wanted if name not in regions]
    if unknown:
        raise InputError(
            "names", unknown, f"are not region probes of the run ({', '.join(regions)})"
        )
    names, depth, counts, boxes = [], [], [], []
    for probe in (regions[name] for name in wanted):
        low, high = np.asarray(probe["low"]), np.asarray(probe["high"])
        inside = np.all((position >= low) & (position <= high), axis=1)
        names.append(probe["name"])
        boxes.append((low, high))
        depth.append(face - float(position[inside, -1].mean()))
        counts.append(int(inside.sum()))
    with open(run_dir / "heat.csv", newline="") as file:
        rows = list(csv.DictReader(file))
    with open(run_dir / "steps.csv", newline="") as file:
        steps = csv.DictReader(file)
        first = next((row for row in steps if row["phase"] != "deposition"), None)
    # heat.csv is on the run's clock; the heat model (and the lid's step) starts with the
    # punching, one step before its first row.
    start = float(first["time"]) - case.mechanics.dt if first is not None else 0.0
    cold, hot = case.particles.temperature, case.punch.temperature
    time = np.array([float(row["time"]) for row in rows]) - start
    theta = np.array(
        [[(float(row[f"T_{n}"]) - cold) / (hot - cold) for n in names] for row in rows]
    )
    fraction, _ = core_packing_fraction(position, state.bodies.radius, state.box)
    # The region the probes span (their boxes' hull, inside the box): where the fit's α is
    # measured, so its capacity is that region's (a section slab holds the looser packing
    # next to the walls, 6 % less solid than the core in the full-size bed).
    hull_low = np.maximum(np.min([b[0] for b in boxes], axis=0), 0.0) if boxes else None
    hull_high = np.minimum(np.max([b[1] for b in boxes], axis=0), state.box) if boxes else None
    region = (
        region_packing_fraction(position, state.bodies.radius, hull_low, hull_high)
        if boxes
        else float("nan")
    )
    return {"names": names, "depth": np.array(depth), "particles": counts, "time": time,
            "theta": theta, "face": face, "porosity": 1.0 - fraction,
            "region_porosity": 1.0 - region, "case": case, "state": state}  # fmt: skip


def bed_conductivity(run_dir: str | Path, names: Sequence[str] | None = None) -> dict:
    """The fitted conductivities of a packed-bed run beside ZBS (module docstring), from
    the region probes ``names`` (default: all; probes at one depth twice make no fit).

    Returns
    -------
    dict with the :func:`probe_histories` entries and ``fits`` ({"below_probe", "erfc_offset",
    "erfc"}: each ``{"conductivity" [W/(m·K)], "diffusivity" [m²/s], "offset" [m], "rms",
    "points"}``; ``below_probe`` None when the deeper probes saw nothing), ``zbs`` and
    ``zbs_region`` [W/(m·K)], ``capacity`` (1 − ε_region) ρ c [J/(m³·K)], ``gas`` λ_g [W/(m·K)], and ``lid``
    (count, ΣH [W/K]) of the lid's conducting contacts as the run's log gives them (None
    without the line).
    """
    from coupling.studies import zbs_conductivity
    from dem.air import air_properties
    from dem.conductance import fit_below_probe, fit_semi_infinite

    result = probe_histories(run_dir, names)
    case = result["case"]
    material = case.materials[case.particles.material]
    capacity = (1.0 - result["region_porosity"]) * material.density * material.heat_capacity
    gas = case.air.conductivity or air_properties(case.air.temperature).conductivity
    depth, time, theta = result["depth"], result["time"], result["theta"]

    def described(fit) -> dict:
        return {"conductivity": fit.conductivity(capacity), "diffusivity": fit.diffusivity,
                "offset": fit.offset, "rms": fit.rms, "points": fit.points}  # fmt: skip

    fits = {
        "erfc": described(fit_semi_infinite(depth, time, theta, fit_offset=False)),
        "erfc_offset": described(fit_semi_infinite(depth, time, theta, fit_offset=True)),
    }
    try:
        fits["below_probe"] = described(fit_below_probe(depth, time, theta))
    except ValueError:  # the deeper probes never rose above the fit's threshold
        fits["below_probe"] = None
    lid = None
    log = Path(run_dir) / "run.log"
    if log.is_file():
        found = re.findall(r"heat: punch: (\d+) conducting contacts, ΣH = ([0-9.eE+-]+) W/K",
                           log.read_text(encoding="utf-8", errors="replace"))  # fmt: skip
        if found:
            lid = (int(found[-1][0]), float(found[-1][1]))
    zbs = {
        which: zbs_conductivity(result[key], material.conductivity, gas)
        for which, key in (("core", "porosity"), ("region", "region_porosity"))
    }
    return {**result, "fits": fits, "capacity": capacity, "gas": gas, "lid": lid,
            "zbs": zbs["core"], "zbs_region": zbs["region"]}  # fmt: skip


def summary_line(run_dir: str | Path) -> str | None:
    """The bed's fitted conductivity beside ZBS, one line for the end of ``demfem run``:
    for a heated run with a force-driven punch (a lid) and region probes at two depths or
    more; None for any other run. At each depth the probe holding the most particles is
    used (a section slab rather than a thermocouple beside it: the fit needs one history a
    depth). A fit that cannot be made says why."""
    from cases import load_case

    run_dir = Path(run_dir)
    case = load_case(run_dir / "case.toml")
    regions = [probe for probe in case.heat.probes if "low" in probe]
    if not (case.heat.enabled and case.punch is not None and case.punch.drive == "force"):
        return None  # no lid (a case without a punch has case.punch None)
    if len(regions) < 2:
        return None
    try:
        seen = probe_histories(run_dir)
        chosen: dict[float, tuple[int, str]] = {}
        radius = float(seen["state"].bodies.radius.mean())
        for name, depth, count in zip(seen["names"], seen["depth"], seen["particles"], strict=True):
            key = round(float(depth) / radius)  # one depth: within a particle radius
            if count > chosen.get(key, (-1, ""))[0]:
                chosen[key] = (count, name)
        if len(chosen) < 2:
            return None
        names = [chosen[key][1] for key in sorted(chosen)]
        result = bed_conductivity(run_dir, names)
    except (ValueError, InputError, OSError, IndexError) as error:
        return f"packed bed: no conductivity fitted ({error})"
    fits = result["fits"]
    below = fits["below_probe"]
    main = (
        f"k = {below['conductivity']:.3g} W/(m·K) below the probe {names[0]} (its history "
        "as the surface)"
        if below is not None
        else "k below the shallowest probe: none (the deeper probes saw no heat)"
    )
    return (
        f"packed bed: {main}; erfc fit {fits['erfc_offset']['conductivity']:.3g} with a "
        f"surface offset, {fits['erfc']['conductivity']:.3g} without; Zehner–Bauer–Schlünder "
        f"{result['zbs']:.3g} at the core porosity {result['porosity']:.3f}, "
        f"{result['zbs_region']:.3g} at the probes' {result['region_porosity']:.3f} "
        f"(probes {', '.join(names)})"
    )


def probe_figure(runs: dict[str, dict], path: str | Path) -> Path:
    """θ of each region probe against time for several runs (``{label: bed_conductivity(...)}``),
    with the below-probe fit's model of the deeper probes (dotted), as a PNG at ``path``."""
    from coupling.figures_style import pyplot
    from dem.conductance import below_probe_model

    plt = pyplot()
    figure, axes = plt.subplots(1, len(runs), figsize=(5.2 * len(runs), 3.8), squeeze=False)
    for axis, (label, run) in zip(axes[0], runs.items(), strict=True):
        hours = run["time"] / 3600.0
        for k, name in enumerate(run["names"]):
            axis.plot(hours, run["theta"][:, k], lw=1.6,
                      label=f"{name}: {1e3 * run['depth'][k]:.0f} mm below the lid")  # fmt: skip
        fit = run["fits"].get("below_probe")
        if fit is not None:
            model = below_probe_model(run["depth"], run["time"], run["theta"], fit["diffusivity"])
            for column in range(model.shape[1]):
                axis.plot(hours, model[:, column], "k:", lw=1.2,
                          label="fit below the top probe" if column == 0 else None)  # fmt: skip
            title = (
                f"{label}: k = {fit['conductivity']:.3g} W/(m·K); ZBS {run['zbs_region']:.3g} "
                f"(probes' ε), {run['zbs']:.3g} (core ε)"
            )
        else:
            title = f"{label}: ZBS {run['zbs_region']:.3g} (probes' ε), {run['zbs']:.3g} (core ε)"
        axis.set_title(title, fontsize=9)
        axis.set_xlabel("time since the lid's step [h]")
        axis.set_ylabel("θ = (T − T₀)/(T_lid − T₀)")
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7)
    figure.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path
