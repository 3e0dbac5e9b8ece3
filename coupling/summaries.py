"""The end-of-command summaries ``demfem`` prints: a run's phase table (with the verification
cases' analytic check and a packed bed's fitted conductivity), a comparison's checks,
regime and verdict, and a baseline's checks. Text only: :mod:`coupling.cli` prints them.
"""

from __future__ import annotations

__all__ = ["baseline_lines", "phase_table", "summary_table"]


def phase_table(phases, simulation) -> str:
    """The end-of-run summary: one row per phase, then the heat ledger and, for a case of
    the verification ladder, its analytic check (:func:`coupling.api.analytic_check`)."""
    lines = ["", f"  {'phase':<18} {'steps':>7} {'simulated':>11} {'wall':>9} "
             f"{'sweeps/step':>11} {'unconverged':>11}  state"]  # fmt: skip
    for phase in phases:
        lines.append(
            f"  {phase.name:<18} {phase.steps:>7} {phase.simulated_time:>9.4g} s "
            f"{phase.wall_time:>7.1f} s {phase.sweeps_per_step:>11.1f} {phase.unconverged:>11}  "
            f"{'at rest' if phase.at_rest else 'moving'}"
        )
    heat = simulation.heat
    if heat is not None and heat.stepper is not None:
        ledger = heat.stepper.ledger
        lines.append(
            f"\n  heat ledger: stored {ledger.stored:.4g} J, punch "
            f"{ledger.reservoirs.get('punch', 0.0):.4g} J, air {ledger.air:.4g} J, radiated "
            f"{ledger.radiated:.4g} J, residual {ledger.residual:.2g} J"
        )
    for problem in simulation.idle:  # a scene with no physics says so (dem.run.guards)
        lines.append(f"\n  warning: {problem}")
    from coupling.api import analytic_check  # noqa: PLC0415

    check = analytic_check(simulation.case, simulation)  # a verification case's law
    if check is not None:
        lines.append(f"\n  {check}")
    if simulation.run_dir is not None:  # a packed bed under a lid: its fitted conductivity
        from coupling.packed_bed import summary_line  # noqa: PLC0415

        bed = summary_line(simulation.run_dir.path)
        if bed is not None:
            lines.append(f"\n  {bed}")
    lines.append(f"\n  run directory: {simulation.run_dir.path if simulation.run_dir else '-'}")
    return "\n".join(lines)


def baseline_lines(checks, path) -> str:
    """The baseline's checks, with which decides: the reproducibility tolerance."""
    held = all(check.passed for check in checks)
    lines = [
        "",
        f"regression against the baseline {path} — this decides the exit code "
        f"({'held' if held else 'CHANGED'}): each metric within its reproducibility tolerance; "
        "the spread over beds of other seeds is shown beside, deciding nothing",
    ]
    lines += ["  " + check.line() for check in checks]
    return "\n".join(lines)


def summary_table(metrics: dict, baseline=None, strict: bool = False) -> str:
    """The end-of-comparison summary: the verdict's checks, the regime line, the scales, the
    timings, then the outcome (the lines whose metrics the comparison has: a lattice case
    has no punch). With ``baseline`` (its checks) the last line says which decides."""
    from coupling.verdict import check_lines, regime_line

    lines = ["", "DEM against FEM, at the end of the heating window", ""]
    verdict = metrics.get("verdict")
    if verdict:
        lines += check_lines(verdict)
        for check in verdict["checks"]:
            lines.append(f"    {check['name']}: tolerance from {check['origin']}")
        lines.append("")
        lines.append("  " + regime_line(verdict.get("regime")))
        if verdict.get("regime"):
            lines.append("  " + verdict["regime"]["reason"])
            if verdict["regime"].get("meaning"):
                lines.append("  " + verdict["regime"]["meaning"])
        lines.append("")
    final = metrics["final"]
    lines.append(
        f"  at the particle centres: relative L2 {_number(final['relative_l2'])}, "
        f"L∞ {_number(final['relative_linf'])}, mean |Δθ| {_number(final['mean_absolute'])}"
    )
    coarse = metrics.get("coarse_grained")
    if coarse:
        lines.append(
            f"  on the mesh (DEM coarse-grained): relative L2 whole domain "
            f"{_number(coarse['final']['relative_l2'])}, heated zone "
            f"{_number(coarse['heated']['final']['relative_l2'])}"
        )
    if "punch_heat" in metrics:
        heat = metrics["punch_heat"]
        lines.append(
            f"  punch heat over the window: DEM {heat['dem']:.4g} J, FEM {heat['fem']:.4g} J"
        )
    if "lattice" in metrics and "order" in metrics["lattice"]:
        levels = metrics["lattice"]["levels"]
        lines.append(
            f"  lattice {metrics['lattice']['kind']}: columns {levels['columns']}, max |Δθ| "
            + ", ".join(f"{v:.3g}" for v in levels["max_absolute"])
        )
    if metrics.get("radiation_over_convection") is not None:
        # DESIGN.md: every run reports how large radiation would be; where it is off, the
        # ratio is heat neither model carries, and the line says so.
        off = (
            ""
            if metrics.get("radiation", True)
            else " (radiation is off in this run: heat neither model carries; heat.radiation = true "
            "turns it on)"
        )
        lines.append(
            "  radiation / convection at the punch temperature: "
            f"{_number(metrics['radiation_over_convection'])}{off}"
        )
    if metrics.get("timings"):
        lines.append(
            "  wall time: " + ", ".join(f"{k} {v:.1f} s" for k, v in metrics["timings"].items())
        )
    if verdict:
        lines += ["", f"verdict: {verdict['summary']}"]
        from coupling.verdict import outcome_meaning

        meaning = outcome_meaning(verdict)  # one wording, the report's too
        if baseline is not None:
            meaning = (meaning + "; " if meaning else "") + (
                "the regression check below decides the exit code"
            )
        elif not strict and verdict["outcome"] != "pass":
            meaning += "; exit code 0 (--strict makes it a failure)"
        if meaning:
            lines.append(f"  ({meaning})")
    return "\n".join(lines)


def _number(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3g}"
