"""The HTML validation report (``demfem report RUN_DIR``) of the smoke punch comparison."""

from __future__ import annotations

import base64
import json
import re
import tomllib

import matplotlib
import numpy as np
import pytest
from PIL import Image

from coupling import cli
from coupling.figures import TEMPERATURE_MAP, render_force_chains
from coupling.report import load_run, verdict, write_report
from dem.errors import EXIT_INPUT_ERROR, InputError, RunError
from dem.io.state import read_state

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _with_report(argv):
    """``demfem`` with the report subcommand registered (as the lead will wire it)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(cli, "_COMMAND_MODULES", ("coupling.report",))
        return cli.main(argv)


@pytest.fixture(scope="module")
def run(smoke_comparison):
    """The smoke comparison (committed bed, 20 s of heating; tests/conftest.py, shared with
    test_compare) and its report, made through the command line."""
    out = smoke_comparison[2]
    assert _with_report(["report", str(out)]) == 0
    return out


def _chromatic(path) -> tuple[float, int]:
    """Share of pixels with a colour (max − min channel > 40 of 255) and how many distinct
    such colours: 0 and 0 for a blank figure, or one with only axes, ticks and text."""
    pixels = np.asarray(Image.open(path).convert("RGB")).reshape(-1, 3).astype(int)
    coloured = pixels[pixels.max(axis=1) - pixels.min(axis=1) > 40]
    codes = (coloured[:, 0] << 16) | (coloured[:, 1] << 8) | coloured[:, 2]
    return len(coloured) / len(pixels), len(np.unique(codes))


def test_report_is_one_self_contained_file(run, capsys):
    index = run / "report" / "index.html"
    text = index.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>")
    # Nothing fetched: no remote or file references, no scripts or style sheets linked.
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|file:|//)""", text)
    assert "<link" not in text and "<script" not in text
    sources = re.findall(r"""<img[^>]*\ssrc="([^"]*)\"""", text)
    assert len(sources) == len(re.findall(r"<img\b", text)) >= 5
    for source in sources:
        assert source.startswith("data:image/png;base64,")
        assert base64.b64decode(source.split(",", 1)[1]).startswith(PNG_SIGNATURE)
    # Each PNG beside the page is the one embedded in it.
    embedded = {base64.b64decode(s.split(",", 1)[1]) for s in sources}
    for png in (run / "report").glob("*.png"):
        assert png.read_bytes() in embedded


def test_report_holds_the_verdict_and_the_metrics_table(run):
    text = (run / "report" / "index.html").read_text(encoding="utf-8")
    metrics = json.loads((run / "metrics.json").read_text())
    tolerances = tomllib.loads((run / "case.toml").read_text())["compare"]
    checks = verdict(load_run(run))["checks"]
    assert checks, "the smoke case sets tolerances: there is something to check"
    summary = text[text.index('<div class="summary') :]
    summary = summary[: summary.index("</div>")]
    passed = all(c["passed"] for c in checks)
    assert f'<span class="badge {"pass" if passed else "fail"}">' in summary
    if "verdict" in metrics:
        assert metrics["verdict"]["passed"] == passed
    table = text[text.index('id="metrics-table"') :]
    table = table[: table.index("</table>")]
    rows = table.split("<tr>")[2:]
    assert len(rows) == len(checks)
    for check, row in zip(checks, rows, strict=True):
        # The verdict of a row is its value against the case file's own tolerance.
        key = check["key"].removeprefix("compare.")
        assert check["tolerance"] == tolerances[key]
        expected = check["value"] is not None and check["value"] <= tolerances[key]
        assert f">{'pass' if expected else 'fail'}</span>" in row
        assert check["name"] in row
    # The per-output table lists every output time of the comparison.
    assert text.count("<tr><td") >= len(metrics["per_time"])
    for word in ("seed", "numpy", "pyvista", "wall time [s]"):
        assert word in text


def test_every_figure_is_not_blank(run):
    pngs = sorted((run / "report").glob("*.png"))
    names = {p.stem for p in pngs}
    assert {"force_chains", "probes", "ledgers", "metrics"} <= names
    if (run / "fem" / "final.vtu").exists():
        assert "fem_maps" in names
    for png in pngs:
        image = np.asarray(Image.open(png).convert("RGB"))
        assert image.std() > 10, png.name  # a uniform image has 0
        share, colours = _chromatic(png)
        # Measured on these figures: 1.6 % (line plots) to 39 % (force chains) of the
        # pixels coloured, ≥ 1100 distinct colours; a blank or empty-axes figure has none.
        assert share > 0.005 and colours > 100, (png.name, share, colours)


def _colour_shares(image: np.ndarray, extent, scene) -> tuple[float, float, float, float]:
    """Shares of the image at the colour map's hot end, at its cold end, and black
    (contacts), beside the punch's share of the framed region."""
    pixels = image.reshape(-1, 3).astype(int)
    cmap = matplotlib.colormaps[TEMPERATURE_MAP]

    def share(rgba) -> float:
        colour = np.round(np.array(rgba[:3]) * 255)
        # Flat shading (no lighting): the colour map's own colour up to the 256-entry
        # lookup table's rounding (a step of the map is < 4 per channel).
        return float(np.mean(np.abs(pixels - colour).max(axis=1) <= 4))

    low, high = (bound[[0, scene.dim - 1]] for bound in scene.punch.bounds())
    punch = np.prod(high - low) / ((extent[1] - extent[0]) * (extent[3] - extent[2]))
    return share(cmap(1.0)), share(cmap(0.0)), float(np.mean(pixels.max(axis=1) < 40)), punch


def test_force_chains_span_the_colour_map_and_frame_the_punch(run):
    data = load_run(run)
    state = read_state(data.states[-1])
    image, extent = render_force_chains(state, 1e-3, data.cold, data.hot, width=800)
    hot, cold, black, punch = _colour_shares(image, extent, state)
    # The hot end is the punch (θ = 1, the only body at it): its share of the image is its
    # area over the framed region (the frame, camera and scale are right). 10 %: the rim is
    # anti-aliased and the contacts onto its face are drawn over it.
    assert hot == pytest.approx(punch, rel=0.1)
    # The cold end: after 20 s heat has reached a few diameters, so most of the bed is at
    # θ below the floor (measured 0.38 of the image); the contacts are black bands.
    assert cold > 0.25
    assert black > 0.01


def test_force_chains_in_3d_show_the_slab_through_the_punch_axis():
    # A loose 3D bed (no mechanics run: the figure only needs positions and a contact
    # table), spread in y, with made-up contacts between neighbours and a hot spot below
    # the punch.
    from scipy.spatial import cKDTree

    from cases import case_path, load_case
    from dem.build import build_scene
    from dem.contacts import CandidateTable

    scene = build_scene(load_case(case_path("punch_3d"), ["particles.count=600"]))
    rng = np.random.default_rng(1)
    position, radius = scene.bodies.position, scene.bodies.radius
    position[:, 1] = rng.uniform(radius.max(), scene.box[1] - radius.max(), len(radius))
    pairs = cKDTree(position).query_pairs(2.2 * radius.max(), output_type="ndarray")
    n = len(pairs)
    impulse = np.zeros((n, 3))
    impulse[:, 0] = rng.uniform(0.0, 1e-3, n)
    scene.candidates = CandidateTable(
        3, kind=np.zeros(n, np.int64), candidate=pairs[:, 0], antagonist=pairs[:, 1],
        gap=np.zeros(n), normal=np.tile([0.0, 0.0, 1.0], (n, 1)),
        point=position[pairs].mean(axis=1), impulse=impulse, status=np.ones(n, np.int8),
    )  # fmt: skip
    distance = np.linalg.norm(position - scene.punch.centre, axis=1)
    scene.bodies.temperature = 293.15 + 980.0 * np.exp(-distance / 0.002)
    image, extent = render_force_chains(scene, 1e-3, 293.15, 1273.15, width=600)
    hot, cold, black, punch = _colour_shares(image, extent, scene)
    # The cylinder seen from the side is a 2R × h rectangle; 10 % as in 2D.
    assert hot == pytest.approx(punch, rel=0.1)
    assert cold > 0.0 and black > 0.0


def test_bad_run_directories_are_input_errors(tmp_path, capsys, run):
    with pytest.raises(InputError, match="RUN_DIR"):
        write_report(tmp_path / "nowhere")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="case.toml"):
        write_report(empty)
    broken = tmp_path / "broken"
    broken.mkdir()
    for name in ("case.toml", "heat.csv"):
        (broken / name).write_bytes((run / name).read_bytes())
    (broken / "metrics.json").write_text('{"per_time": [')
    with pytest.raises(InputError, match=r"metrics\.json.*not valid JSON"):
        write_report(broken)
    (broken / "metrics.json").write_text((run / "metrics.json").read_text())
    with pytest.raises(InputError, match=r"heat_\*\.h5"):
        write_report(broken)  # no DEM states
    # Through the command line: one line, the input-error exit code, no traceback.
    assert _with_report(["report", str(broken)]) == EXIT_INPUT_ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "heat_*.h5" in err and "Traceback" not in err


def test_verdict_of_a_run_without_one_comes_from_the_case_tolerances(run):
    data = load_run(run)
    data.metrics.pop("verdict", None)
    result = verdict(data)
    assert result["computed_by_report"]
    tolerances = data.case["compare"]
    final = data.metrics["final"]
    by_key = {c["key"]: c for c in result["checks"]}
    for key in ("relative_l2", "relative_linf", "mean_absolute"):
        check = by_key[f"compare.{key}"]
        assert check["value"] == final[key]
        assert check["passed"] == (final[key] <= tolerances[key])
    # The punch's heat over the window, DEM from heat.csv against the FEM ledger.
    punch = data.heat["reservoir_punch"]
    fem = data.metrics["ledgers"]["fem"]["terms"]["punch"]
    dem = punch[-1] - punch[0]
    assert by_key["compare.punch_heat"]["value"] == pytest.approx(abs(fem - dem) / dem)
    assert result["passed"] == all(c["passed"] for c in result["checks"])


def test_no_renderer_is_a_clear_error(monkeypatch):
    from coupling import figures

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setattr(figures.ctypes.util, "find_library", lambda name: None)
    with pytest.raises(RunError, match="libegl1"):
        figures._check_renderer()
