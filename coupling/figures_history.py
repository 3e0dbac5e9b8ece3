"""The report's histories: θ at the probes, the energy ledgers, the error metrics.

The one job of this module is the figures against heating time, all matplotlib:
:func:`probe_history_figure` (θ at the probes, DEM and FEM), :func:`energy_ledger_figure`
(both models' ledgers) and :func:`metrics_history_figure` (the θ error metrics and the
punch's heat flow).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from coupling.figures_style import pyplot

__all__ = ["energy_ledger_figure", "metrics_history_figure", "probe_history_figure"]


def probe_history_figure(
    times: np.ndarray,
    names: list[str],
    dem: np.ndarray,
    fem: np.ndarray | None,
    path: Path,
) -> Path:
    """θ at the probes against heating time, DEM solid and FEM dashed.

    The axis is symmetric-logarithmic (linear within ±10⁻⁶, 1 mK of the 980 K span): θ
    spans decades between the probes, and a scheme's undershoot below 0 stays visible.

    Parameters
    ----------
    times : (n_times,) heating time [s]
    names : n_probes probe names
    dem, fem : (n_times, n_probes) θ [1]; ``fem`` None when the run holds no FEM probes
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9.5, 4.8), dpi=140, layout="constrained")
    for k, name in enumerate(names):
        (line,) = ax.plot(times, dem[:, k], "-o", markersize=3, label=f"{name} DEM")
        if fem is not None:
            ax.plot(times, fem[:, k], "--s", markersize=3, color=line.get_color(),
                    label=f"{name} FEM")  # fmt: skip
    ax.set_yscale("symlog", linthresh=1e-6)
    ax.axhline(0.0, color="gray", linewidth=0.8)
    ax.set_xlabel("time since heating start [s]")
    ax.set_ylabel("θ = (T − T₀)/(T_hot − T₀)  [1]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small", loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def energy_ledger_figure(
    dem_times: np.ndarray,
    dem: dict[str, np.ndarray],
    fem_times: np.ndarray | None,
    fem: dict[str, np.ndarray],
    path: Path,
) -> Path:
    """Both energy ledgers over time [J], side by side on one energy axis.

    ``dem`` and ``fem`` map a ledger term (stored, punch, walls, air, radiation,
    residual) to its cumulative energy at each time; a FEM entry of length 1 is the final
    value only, drawn as a marker at the last time.
    """
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.6), dpi=140, layout="constrained",
                             sharex=True, sharey=True)  # fmt: skip
    # One colour per term in both panels; the walls in shades of green.
    colours = {"stored": "C0", "punch": "C1", "air": "C3", "radiation": "C4", "source": "C5",
               "residual": "gray", "left": "#2ca02c", "right": "#74c476", "bottom": "#006d2c",
               "top": "#a1d99b"}  # fmt: skip
    styles = {"stored": "-", "residual": ":"}
    for ax, title, times, ledger in (
        (axes[0], "DEM", dem_times, dem),
        (axes[1], "FEM", fem_times, fem),
    ):
        for name, values in ledger.items():
            values = np.atleast_1d(np.asarray(values, dtype=float))
            if times is not None and len(values) == len(times) and len(values) > 1:
                ax.plot(times, values, styles.get(name, "-"), marker="o", markersize=3,
                        color=colours.get(name), label=name)  # fmt: skip
            else:
                ax.plot([dem_times[-1]], values[-1:], "D", color=colours.get(name),
                        label=f"{name} (final)")  # fmt: skip
        ax.axhline(0.0, color="gray", linewidth=0.8)
        ax.set_title(f"{title} energy ledger")
        ax.set_xlabel("time since heating start [s]")
        ax.grid(True, alpha=0.3)
        if ledger:
            ax.legend(fontsize="small")
        else:
            ax.text(0.5, 0.5, "not in this run's metrics", transform=ax.transAxes,
                    ha="center", color="gray")  # fmt: skip
    axes[0].set_ylabel("cumulative energy [J]")
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def metrics_history_figure(
    times: np.ndarray,
    series: dict[str, np.ndarray],
    flow_times: np.ndarray,
    flows: dict[str, np.ndarray],
    path: Path,
    punch: bool = True,
) -> Path:
    """θ error metrics against heating time (left) and the punch's heat flow (right; left
    out when ``punch`` is false, a case without one).

    ``series`` maps a label to an error metric at each time [1]; ``flows`` maps a model to
    the punch's heat flow [W] at each of ``flow_times`` [s].
    """
    plt = pyplot()
    panels = 2 if punch else 1
    fig, axes = plt.subplots(1, panels, figsize=(5.5 * panels, 4.4), dpi=140,
                             layout="constrained", squeeze=False)  # fmt: skip
    axes = axes[0]
    for label, values in series.items():
        values = np.asarray(values, dtype=float)
        axes[0].plot(times, np.where(values > 0, values, np.nan), "-o", markersize=3, label=label)
    axes[0].set_yscale("log")
    axes[0].set_xlabel("time since heating start [s]")
    axes[0].set_ylabel("error of θ  [1]")
    axes[0].set_title("DEM–FEM difference")
    if punch:
        for label, values in flows.items():
            axes[1].plot(flow_times, np.asarray(values, dtype=float), "-o", markersize=3,
                         label=label)  # fmt: skip
        axes[1].set_xlabel("time since heating start [s]")
        axes[1].set_ylabel("heat flow out of the punch [W]")
        axes[1].set_title("punch heat flow")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small")
        else:
            ax.text(0.5, 0.5, "not in this run's metrics", transform=ax.transAxes,
                    ha="center", color="gray")  # fmt: skip
    fig.savefig(path)
    plt.close(fig)
    return Path(path)
