"""The HTML validation report (``demfem report RUN_DIR``) of the smoke punch comparison."""

from __future__ import annotations

import base64
import copy
import json
import re
import shutil

import numpy as np
import pytest
from PIL import Image

from cases import load_case
from coupling import cli, report_html
from coupling.figures import render_force_chains, temperature_colormap, zoom_window
from coupling.report import load_run, run_verdict, write_report
from dem.errors import EXIT_INPUT_ERROR, InputError, RunError
from dem.io.state import read_state
from dem.rundir import read_manifest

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


def _section(text: str, start: str, end: str) -> str:
    text = text[text.index(start) :]
    return text[: text.index(end)]


def test_report_shows_the_verdict_the_run_wrote_with_its_checks(run):
    text = (run / "report" / "index.html").read_text(encoding="utf-8")
    written = json.loads((run / "metrics.json").read_text())["verdict"]
    summary = _section(text, '<div class="summary', "</div>")
    assert f'<span class="badge {written["outcome"]}">' in summary
    assert "recomputed" not in summary  # the run wrote a verdict: none is computed here
    rows = _section(text, 'id="metrics-table"', "</table>").split("<tr>")[2:]
    assert len(rows) == len(written["checks"])
    for check, row in zip(written["checks"], rows, strict=True):
        assert f"<code>{check['metric']}</code>" in row
        state = "pass" if check["passed"] else "fail"
        assert f">{state}</span>" in row or f">({state})</span>" in row
    for word in ("seed", "numpy", "pyvista", "wall time [s]", "pyamg"):
        assert word in text


def test_one_verdict_whatever_the_report_would_have_said(run, monkeypatch):
    """The issue's case: relative L2 0.9 at the centres, 0.1 coarse-grained, tolerance 0.5.
    The report shows what metrics.json says, and recomputes, for a run without a verdict,
    exactly what coupling.verdict gives — there is no second verdict in the report."""
    from coupling import verdict as verdict_module

    data = load_run(run)
    case = load_case(run / "case.toml", ["compare.relative_l2=0.5"])
    metrics = copy.deepcopy(data.metrics)
    metrics["final"]["relative_l2"] = 0.9
    metrics["coarse_grained"]["final"]["relative_l2"] = 0.1
    if "heated" in metrics["coarse_grained"]:
        metrics["coarse_grained"]["heated"]["final"]["relative_l2"] = 0.1
    expected = verdict_module.verdict(metrics, case)
    for written in (expected, {**expected, "outcome": "fail", "summary": "FAIL — written"}):
        data.metrics = {**metrics, "verdict": written}
        shown = run_verdict(data)
        assert not shown["recomputed"]
        assert shown["outcome"] == written["outcome"] and shown["checks"] == written["checks"]
    data.metrics = {key: value for key, value in metrics.items() if key != "verdict"}
    monkeypatch.setattr("cases.loader.load_case", lambda path, overrides=(): case)
    recomputed = run_verdict(data)
    assert recomputed["recomputed"]
    assert {k: recomputed[k] for k in expected} == expected
    # The one verdict reads the coarse-grained L2 (0.1 ≤ 0.5), not the centres' 0.9.
    (l2,) = [c for c in recomputed["checks"] if c["key"] == "compare.relative_l2"]
    assert l2["value"] == 0.1 and l2["passed"]
    assert "recomputed it" in report_html._summary(data, recomputed)


@pytest.mark.parametrize("outcome", ["pass", "fail", "outside"])
def test_the_three_outcomes_read_differently(run, outcome):
    data = load_run(run)
    # A comparable scene (the smoke's own verdict is "nothing could be compared": its
    # heat stays in the punch's grains, and the badge then reads "not compared").
    result = {**run_verdict(data), "outcome": outcome, "summary": f"{outcome.upper()} — why",
              "comparable": True}  # fmt: skip
    if outcome == "outside":
        regime = result.get("regime") or {}
        result["regime"] = {**regime, "inside": False,
                            "reason": "outside the continuum's range: ℓ/d = 0.6 is below 3"}  # fmt: skip
    html = report_html._summary(data, result)
    assert f'<div class="summary {outcome}">' in html
    label = {"pass": "pass", "fail": "fail", "outside": "outside the continuum&#x27;s range"}
    assert f'<span class="badge {outcome}">{label[outcome]}</span>' in html
    if outcome == "outside":
        assert "ℓ/d = 0.6 is below 3" in html and "<b>Regime</b>" in html
        # Outside the range the checks are shown, bracketed: they decide nothing.
        table = report_html._metrics_html(data, result)
        assert "decide nothing" in table and 'class="badge muted">(' in table


def test_the_tables_give_every_number_its_unit(run):
    text = (run / "report" / "index.html").read_text(encoding="utf-8")
    checks = _section(text, 'id="metrics-table"', "</table>")
    assert "<th>unit</th>" in checks
    for row in checks.split("<tr>")[2:]:
        unit = re.findall(r"<td[^>]*>(.*?)</td>", row)[3]
        assert unit and unit != "—", row
    per_time = _section(text, "θ errors at each output", "</table>")
    for header in re.findall(r"<th>(.*?)</th>", per_time):
        assert re.search(r"\[(s|1)\]$", header), header
    scales = _section(text, "<h3>Scale figures</h3>", "</table>")
    for row in scales.split("<tr>")[2:]:
        assert re.findall(r"<td[^>]*>(.*?)</td>", row)[2] not in ("", "—"), row
    # The boundary coefficients of a 2D case are per unit length of boundary.
    assert "<th>h [W/(K·m)]</th>" in text and "<th>ΣH_w [W/K]</th>" in text
    # Radiation off: the ratio says it is what radiation would add, not what it does.
    case = load_run(run).case
    if not case["heat"].get("radiation"):
        assert "radiation off in this case" in text


def test_every_figure_is_not_blank(run):
    pngs = sorted((run / "report").glob("*.png"))
    names = {p.stem for p in pngs}
    assert {"force_chains", "probes", "ledgers", "metrics", "zoom"} <= names
    if (run / "fem" / "final.vtu").exists():
        assert "fem_maps" in names
    # Every figure of the page is listed in the run's manifest (--force removes them).
    listed = {f["path"] for f in read_manifest(run)["files"]}
    assert {f"report/{p.name}" for p in pngs} | {"report/index.html"} <= listed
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
    cmap = temperature_colormap()

    def share(rgba) -> float:
        colour = np.round(np.array(rgba[:3]) * 255)
        # Flat shading (no lighting): the colour map's own colour up to the 256-entry
        # lookup table's rounding (a step of the map is < 4 per channel).
        return float(np.mean(np.abs(pixels - colour).max(axis=1) <= 4))

    low, high = (bound[[0, scene.dim - 1]] for bound in scene.punch.bounds())
    # The punch within the framed region (a zoom cuts its upper part).
    low = np.maximum(low, [extent[0], extent[2]])
    high = np.minimum(high, [extent[1], extent[3]])
    punch = np.prod(np.clip(high - low, 0.0, None)) / (
        (extent[1] - extent[0]) * (extent[3] - extent[2])
    )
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


def test_the_zoom_frames_the_heated_zone_under_the_punch(run):
    data = load_run(run)
    state = read_state(data.states[-1])
    window = zoom_window(state, data.cold, data.hot)
    low, high = (b[[0, 1]] for b in state.punch.bounds())
    # The window holds the punch's face and every particle above θ = 0.01, inside the box.
    theta = (state.bodies.temperature - data.cold) / (data.hot - data.cold)
    hot = state.bodies.position[theta > 0.01]
    assert len(hot) > 0
    assert window[0] <= min(low[0], hot[:, 0].min()) and window[1] >= max(high[0], hot[:, 0].max())
    assert window[2] <= hot[:, 1].min() and window[2] < low[1] < window[3]
    assert 0.0 <= window[0] and window[1] <= state.box[0] and 0.0 <= window[2]
    full = (state.box[0]) * (low[1] + 0.02)
    assert (window[1] - window[0]) * (window[3] - window[2]) < 0.25 * full  # a zoom indeed
    image, extent = render_force_chains(state, 1e-3, data.cold, data.hot, width=800,
                                        window=window)  # fmt: skip
    assert tuple(extent) == pytest.approx(window)
    hot_share, cold_share, black, punch = _colour_shares(image, extent, state)
    # Zoomed, the punch's cut-off lower part covers its share of the window (10 % as above).
    assert hot_share == pytest.approx(punch, rel=0.1)
    assert cold_share > 0.05 and black > 0.005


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
    # Zoomed on the slab's plane (x, z): the window holds the punch's face, and the punch
    # covers its share of it.
    window = zoom_window(scene, 293.15, 1273.15)
    face = scene.punch.face_height
    assert window[0] < scene.punch.centre[0] < window[1] and window[2] < face < window[3]
    image, extent = render_force_chains(scene, 1e-3, 293.15, 1273.15, width=600, window=window)
    hot, cold, black, punch = _colour_shares(image, extent, scene)
    assert hot == pytest.approx(punch, rel=0.1)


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


def _copy(run, tmp_path):
    target = tmp_path / "copy"
    shutil.copytree(run, target, ignore=shutil.ignore_patterns("report"))
    return target


def test_a_directory_holding_files_of_two_runs_is_refused(run, tmp_path, capsys):
    target = _copy(run, tmp_path)
    assert load_run(target).manifest["run_id"] == read_manifest(run)["run_id"]
    metrics = json.loads((target / "metrics.json").read_text())
    assert metrics["run_id"] == read_manifest(run)["run_id"]
    # metrics.json of another run.
    (target / "metrics.json").write_text(json.dumps({**metrics, "run_id": "20000101T000000Z-0"}))
    with pytest.raises(InputError, match=r"metrics\.json \(run 20000101T000000Z-0\)"):
        load_run(target)
    (target / "metrics.json").write_text(json.dumps(metrics))
    # A heat file of another run: changed after the manifest.
    with (target / "heat.csv").open("a") as file:
        file.write((target / "heat.csv").read_text().splitlines()[-1] + "\n")
    assert _with_report(["report", str(target)]) == EXIT_INPUT_ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "heat.csv (changed" in err and "Traceback" not in err


def test_compare_then_run_force_then_report_is_refused_not_mixed(run, tmp_path, capsys):
    """The issue's scenario, the second run a cheap one: `run --force` into a comparison's
    directory removes what the comparison wrote, so the report finds no comparison."""
    target = _copy(run, tmp_path)
    user = target / "my_notes.txt"
    user.write_text("mine")
    assert cli.main(["run", "two_spheres", "--force", "--out", str(target)]) == 0
    capsys.readouterr()
    assert (
        not (target / "metrics.json").exists()
        and not (target / "fem").joinpath("final.vtu").exists()
    )
    assert not list((target / "state").glob("heat_*.h5")) or all(
        p.stat().st_mtime >= (target / "case.toml").stat().st_mtime
        for p in (target / "state").glob("heat_*.h5")
    )  # whatever heat files are there are the second run's
    assert user.read_text() == "mine"
    assert _with_report(["report", str(target)]) == EXIT_INPUT_ERROR
    assert "metrics.json" in capsys.readouterr().err


@pytest.mark.slow
def test_the_issues_scenario_with_the_flagship(run, tmp_path, capsys):
    target = _copy(run, tmp_path)
    argv = ["run", "punch_2d", "--smoke", "--set", "heat.duration=5", "--force", "--out"]
    assert cli.main([*argv, str(target)]) == 0
    capsys.readouterr()
    assert _with_report(["report", str(target)]) == EXIT_INPUT_ERROR
    assert "metrics.json" in capsys.readouterr().err


def test_report_defaults_to_the_current_run_directory(run, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert _with_report(["report"]) == EXIT_INPUT_ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a run directory" in err
    monkeypatch.setattr("coupling.report.write_report", lambda path: path / "report/index.html")
    monkeypatch.chdir(run)
    assert _with_report(["report"]) == 0
    assert capsys.readouterr().out.strip() == str(run / "report" / "index.html")


@pytest.fixture(scope="module")
def lattice(tmp_path_factory):
    """The smoke lattice comparison (8 columns, no punch) and its report."""
    out = tmp_path_factory.mktemp("lattice") / "run"
    assert cli.main(["compare", "lattice_2d", "--smoke", "--out", str(out)]) == 0
    assert _with_report(["report", str(out)]) == 0
    return out


def test_the_lattice_report_drops_what_does_not_apply(lattice):
    text = (lattice / "report" / "index.html").read_text(encoding="utf-8")
    captions = " ".join(re.findall(r"<figcaption>(.*?)</figcaption>", text, flags=re.S))
    summary = _section(text, '<div class="summary', "</div>")
    headings = " ".join(re.findall(r"<h[23][^>]*>(.*?)</h[23]>", text))
    for part in (captions, summary, headings):
        assert "punch" not in part.lower(), part
    assert not (lattice / "report" / "zoom.png").exists()
    # The metrics figure has one panel (no punch heat flow): narrower than the punch's two.
    width = Image.open(lattice / "report" / "metrics.png").size[0]
    assert width < 0.6 * 11.0 * 140
    # The perfect-conductor walls: "perfect", not a Robin number of 10¹⁴.
    boundaries = _section(text, "FEM boundary conditions", "</table>")
    assert "perfect (imposed T)" in boundaries
    assert not re.search(r"e\+1[0-9]", boundaries)
    assert "A lattice: the whole slab heats" in summary
    assert re.search(r'<span class="badge (pass|fail)">', summary)


def test_no_renderer_is_a_clear_error(monkeypatch):
    from coupling import figures

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setattr(figures.ctypes.util, "find_library", lambda name: None)
    with pytest.raises(RunError, match="libegl1"):
        figures._check_renderer()


def test_malformed_metrics_are_one_line_and_a_null_verdict_is_recomputed(run, tmp_path, capsys):
    target = _copy(run, tmp_path)
    metrics = json.loads((target / "metrics.json").read_text())
    (target / "metrics.json").write_text(json.dumps({**metrics, "per_time": 5}))
    assert _with_report(["report", str(target)]) == EXIT_INPUT_ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "per_time" in err and "Traceback" not in err
    (target / "metrics.json").write_text(json.dumps({**metrics, "verdict": None}))
    result = run_verdict(load_run(target))
    assert result["recomputed"] and result["outcome"] in ("pass", "fail", "outside")


def test_a_report_that_cannot_be_written_is_one_line(run, tmp_path, monkeypatch, capsys):
    target = _copy(run, tmp_path)

    def refuse(self, *args, **kwargs):  # what mkdir does in a read-only directory
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(type(target), "mkdir", refuse)
    assert _with_report(["report", str(target)]) == EXIT_INPUT_ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Permission denied" in err and "Traceback" not in err
