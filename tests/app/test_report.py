"""``bendlab report``: one self-contained HTML file per campaign.  A small synthetic campaign (a 3 x 3 grid,
three tubes off it, a failed attempt, a sample left failed, one planned and never tested, one damaged test
file) written through the dataset layer; the report's numbers against ``bendlab dataset export``; the HTML
holds no address but data: URIs, every image a PNG; the model's curves drawn; bad input refused (exit 2);
and the page opened in headless Chromium, a screenshot and an A4 PDF kept under the test's tmp folder.
"""

from __future__ import annotations

import base64
import dataclasses
import html.parser
import json
import math
import re

import cv2
import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import dataset
import design.models
from bendlab.cli import app as bendlab_app
from bendlab.report import ReportError, report_numbers, write_report
from design.models.base import elastica_metric_per_mm
from design.models.validation import TABLE_COLUMNS
from tests.app.test_studio_browser import ARGS, CHROMIUM, browser  # noqa: F401 -- the browser fixture
from tests.dataset.synth import make_entry

GRID_D_MM, GRID_T_MM = (8.0, 10.0, 12.0), (1.5, 2.5, 3.5)
OFF_GRID = {"S10": (9.1, 2.0), "S11": (11.4, 3.0), "S12": (13.6, 2.2)}  # S12: no grid D within half a step
E_MPA, FORCE_N, FREE_MM = 12.0, 0.373, 90.0
PHASES = ("approach", "load", "hold", "capture")


def _photo_and_centerline(d_mm, phi_rad):
    """A 240 x 360 grey photo with a dark bent band and its centerline in px (row, col)."""
    s = np.linspace(0, 1, 40)
    rows = 60 + 140 * np.sin(phi_rad) * s**2
    cols = 30 + 280 * s
    img = np.full((240, 360), 190, np.uint8)
    xy = np.round(np.column_stack([cols, rows])).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(img, [xy], False, 40, thickness=int(d_mm))
    return img, np.column_stack([rows, cols])


def _traces(seed):
    rng = np.random.default_rng(seed)
    t = np.arange(0, 8, 0.02)
    force = FORCE_N * np.minimum(t / 2, 1) + 0.0005 * rng.standard_normal(t.size)
    phase = np.where(t < 0.5, 0, np.where(t < 2, 1, np.where(t < 7, 2, 3))).astype(np.int8)
    return {"time_s": t, "force_n": force, "force_filtered_n": force, "position_mm": -t, "phase": phase}


def _entry(sid, attempt, d, t, *, notes, status="ok", reason="", seed=0):
    rng = np.random.default_rng(seed)
    ok = status == "ok"
    m = float(elastica_metric_per_mm(d, t, modulus_mpa=E_MPA, force_n=FORCE_N, free_length_mm=FREE_MM))
    m *= 1 + 0.01 * rng.standard_normal()
    phi = m * FREE_MM
    img, px = _photo_and_centerline(d, phi)
    base = make_entry(sid, attempt, status=status, reason=reason, diameter_mm=d, thickness_mm=t, seed=seed,
                      sim=False)
    return dataclasses.replace(
        base, free_length_mm=FREE_MM, force_target_n=FORCE_N, phi_rad=phi if ok else math.nan,
        arc_length_mm=FREE_MM if ok else math.nan, metric_per_mm=m if ok else math.nan,
        photo=img, traces=_traces(seed), phase_names=PHASES,
        vision={"centerline_px": px, "centerline_mm": px * 0.1, "phi_rad": phi} if ok else None,
        notes={"plan_notes": notes}, config={"hold": {"band_frac": 0.01}}, config_hash="ab" * 32)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    h5 = root / "tpu-a.h5"
    grid = [(f"S{k + 1:02d}", d, t, f"grid D {i + 1}/3, t {j + 1}/3")
            for k, (i, j, d, t) in enumerate((i, j, d, t) for i, d in enumerate(GRID_D_MM)
                                             for j, t in enumerate(GRID_T_MM))]
    plan = [s for s, *_ in grid] + list(OFF_GRID) + ["S13", "S14", "S15"]
    with dataset.CampaignWriter.create(h5, material="tpu-a", operator="tester", printer="prusa-mk4",
                                       plan=plan, extra={"skipped": {}}) as w:
        for k, (sid, d, t, notes) in enumerate(grid):
            if sid == "S05":
                w.add_test(_entry(sid, 1, d, t, notes=notes, status="failed", seed=100,
                                  reason="vision: no tube edge found in the photo"))
                w.add_test(_entry(sid, 2, d, t, notes=notes, seed=k))
            else:
                w.add_test(_entry(sid, 1, d, t, notes=notes, seed=k))
        for k, (sid, (d, t)) in enumerate(OFF_GRID.items()):
            w.add_test(_entry(sid, 1, d, t, notes="random (seed 1)", seed=20 + k))
        for a in (1, 2):
            w.add_test(_entry("S13", a, 10.0, 1.0, notes="random (seed 1)", status="aborted",
                              reason="force ceiling reached", seed=30 + a))
        w.update_meta(skipped={"S13": "force ceiling reached"})
        w.add_test(_entry("S15", 1, 9.5, 2.5, notes="random (seed 1)", seed=40))
    damaged = dataset.tests_dir(h5) / "S15.1.h5"
    damaged.write_bytes(damaged.read_bytes()[: damaged.stat().st_size // 2])  # a half-copied file
    # the elastica model of it, with its cross-validation; and a copy that says it is of another material
    result = design.models.train_with_results(dataset.load(h5), dataset.load_metadata(h5), method="elastica",
                                              campaign={"path": str(h5)})
    model = result.model
    model.save(root / "tpu-a.model.json")
    model.provenance = {**model.provenance, "campaign": {**model.provenance["campaign"], "material": "pla"}}
    model.save(root / "pla.model.json")
    return root, h5, result


@pytest.fixture(scope="module")
def reports(campaign):
    """The report with the model, a comparison and a designed tube; and the one without a model."""
    root, h5, result = campaign
    cv = result.results[0]
    rows = [cv, {**cv.summary(), "method": "euler-bernoulli", "loo_achieved_rms_pct": None,
                 "loo_metric_rms_pct": 41.237, "t_rms_mm": 1.5}]
    plot = root / "verify.png"
    cv2.imwrite(str(plot), np.full((40, 60, 3), 255, np.uint8))
    tubes = [{"tube": "taper-load-aware", "method": "load-aware", "wall_min_mm": 1.2, "wall_max_mm": 2.9,
              "predicted_max_deviation_pct": 1.4, "max_deviation_pct": 2.1, "rms_deviation_pct": 0.9,
              "pass": True, "plot": plot},
             {"name": "arc-paper", "method": "paper", "wall_min_mm": 1.0, "wall_max_mm": 1.0,
              "predicted_max_deviation_pct": 8.0, "max_deviation_pct": None, "pass": False, "plot": None,
              "problems": ["bend test aborted: force ceiling reached"]}]
    with_model = write_report(h5, root / "with-model", model_path=root / "tpu-a.model.json", comparison=rows,
                              tubes=tubes)
    without = write_report(h5, root / "without-model")
    return with_model, without, rows


class _Parse(html.parser.HTMLParser):
    """Every tag's attributes, every <img>, and the cell texts of each table by id."""

    def __init__(self):
        super().__init__()
        self.tags, self.images, self.tables = [], [], {}
        self._table, self._row, self._cell = None, None, None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.append((tag, a))
        if tag == "img":
            self.images.append(a)
        elif tag == "table":
            self._table = self.tables.setdefault(a.get("id", f"table-{len(self.tables)}"), [])
        elif tag == "tr" and self._table is not None:
            self._row = []
            self._table.append(self._row)
        elif tag in ("td", "th") and self._row is not None:
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row.append("".join(self._cell).strip())
            self._cell = None
        elif tag == "table":
            self._table = self._row = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def _parse(path):
    p = _Parse()
    p.feed(path.read_text(encoding="utf-8"))
    return p


def _png(src):
    assert src.startswith("data:image/png;base64,"), src[:40]
    data = base64.b64decode(src.split(",", 1)[1], validate=True)
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.size
    return img[..., ::-1]  # RGB


def test_one_file_with_no_external_reference_and_every_image_a_png(reports):
    for path in reports[:2]:
        text = path.read_text(encoding="utf-8")
        assert sorted(p.name for p in path.parent.iterdir()) == ["report.html"]
        bare = re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "DATA", text)  # base64 holds '/' runs
        assert not re.search(r"https?:|ftp:|file://|//[a-z]", bare, re.I)
        assert "<script" not in text.lower() and "<link" not in text.lower() and "@import" not in text
        assert "url(" not in text  # no CSS fetches either
        parsed = _parse(path)
        for tag, attrs in parsed.tags:
            for name in ("src", "href", "srcset", "data", "action", "poster"):
                if name in attrs:
                    assert attrs[name].startswith("data:image/png;base64,"), (tag, name, attrs[name][:40])
        assert len(parsed.images) >= 5
        for img in parsed.images:
            _png(img["src"])
        assert "@media print" in text and "size: A4" in text


def test_numbers_match_dataset_export(campaign, tmp_path):
    root, h5, _ = campaign
    out = tmp_path / "samples.csv"
    result = CliRunner().invoke(bendlab_app, ["dataset", "export", str(h5), "--out", str(out)])
    assert result.exit_code == 0, result.output
    exported = pd.read_csv(out, dtype={"sample_id": str})
    numbers = report_numbers(h5, model=root / "tpu-a.model.json")
    got = pd.DataFrame(numbers["samples"])
    assert got["sample_id"].tolist() == exported["sample_id"].tolist()
    for col in ("diameter_mm", "thickness_mm", "metric_per_mm"):
        np.testing.assert_allclose(got[col].astype(float), exported[col].astype(float), rtol=0, atol=0)
    assert got["status"].tolist() == exported["status"].tolist()
    n = numbers["counts"]
    assert (n["planned"], n["tested"], n["ok"], n["failed"], n["not_tested"]) == (15, 14, 13, 1, 1)
    assert (n["tests"], n["failed_tests"], n["damaged_files"]) == (16, 3, 1)
    assert numbers["grid_diameters_mm"] == list(GRID_D_MM)
    by_id = {s["sample_id"]: s for s in numbers["samples"]}
    assert by_id["S10"]["group"] == 1 and not by_id["S10"]["on_grid"]  # 9.1 mm: within half a step of 10 mm
    assert by_id["S11"]["group_diameter_mm"] == 12.0 and by_id["S12"]["group"] is None
    assert by_id["S05"]["test_id"] == "S05.2" and by_id["S15"]["damaged_file"]
    # residuals: measured minus model at each ok sample, and the summary over them
    model = design.models.load_model(root / "tpu-a.model.json")
    ok = got[got["status"] == "ok"]
    want = ok["metric_per_mm"] - model.metric_per_mm(ok["diameter_mm"].to_numpy(), ok["thickness_mm"].to_numpy())
    np.testing.assert_allclose(ok["residual_per_mm"].astype(float), want, rtol=1e-12)
    fit = numbers["model"]["fit"]["all"]
    assert fit["n"] == 13 and fit["rms_per_mm"] == pytest.approx(float(np.sqrt(np.mean(want**2))))
    assert 0 < fit["rms_pct"] < 3  # 1 % noise on the elastica the model fits
    json.dumps(numbers, allow_nan=False)


def test_tables_failed_tests_comparison_and_tubes(reports):
    with_model, _, rows = reports
    tables = _parse(with_model).tables
    failed = {r[0]: r for r in tables["failed-tests"][1:]}
    assert set(failed) == {"S05.1", "S13.1", "S13.2"}
    assert failed["S05.1"][2] == "failed" and "no tube edge found" in failed["S05.1"][3]
    assert "ok on a later attempt" in failed["S05.1"][4] and "left aborted" in failed["S13.2"][4]
    assert "force ceiling reached" in failed["S13.1"][3]
    assert [r[0] for r in tables["damaged-files"][1:]] == ["S15.1.h5"]
    assert tables["skipped"][1] == ["S13", "force ceiling reached"]
    # the comparison: one row per row passed, each cell formatted as `models compare` prints it
    head, *body = tables["comparison"]
    summaries = [r.summary() if hasattr(r, "summary") else r for r in rows]
    assert head == [h for h, _, _ in TABLE_COLUMNS] and len(body) == len(rows)
    for cells, row in zip(body, summaries):
        want = ["-" if row.get(k) is None else f.format(row[k]) for _, k, f in TABLE_COLUMNS]
        assert cells == want
    assert body[1][1] == "-" and body[1][3] == "41.24"
    assert tables["model-cv"][1][0] == "elastica"  # the model file's own cross-validation
    tubes = {r[0]: r for r in tables["tubes-table"][1:]}
    assert tubes["taper-load-aware"][1:] == ["load-aware", "1.20-2.90", "1.40", "2.10", "0.90", "pass"]
    assert tubes["arc-paper"][4] == "-" and tubes["arc-paper"][-1] == "fail"
    text = with_model.read_text()
    assert "bend test aborted: force ceiling reached" in text and "No verification plot" in text
    assert "prusa-mk4" in text and "tester" in text and "ab" * 32 in text
    assert dataset.integrity.file_sha256(with_model.parent.parent / "tpu-a.h5") in text


def _group_pixels(img, hex_colour):
    rgb = np.array([int(hex_colour[k:k + 2], 16) for k in (1, 3, 5)])
    return int((np.abs(img.astype(int) - rgb).sum(axis=2) < 40).sum())


def test_model_curves_drawn_only_with_a_model(reports):
    from bendlab.report import GROUP_COLOURS

    with_model, without, _ = reports
    figs = [{i.get("id"): _png(i["src"]) for i in _parse(p).images if i.get("id")} for p in (with_model, without)]
    assert "fig-residuals" in figs[0] and "fig-residuals" not in figs[1]
    assert figs[0]["fig-metric"].shape == figs[1]["fig-metric"].shape
    for colour in GROUP_COLOURS[:len(GRID_D_MM)]:  # each grid diameter's curve adds a line of its colour
        assert _group_pixels(figs[0]["fig-metric"], colour) > _group_pixels(figs[1]["fig-metric"], colour) + 150
    assert "No model given" in without.read_text() and "No model given" not in with_model.read_text()
    # thumbnails: one per stored test with a photo (the damaged file's left out), the centerline in red
    thumbs = {i["alt"].removeprefix("photo of "): _png(i["src"]) for i in _parse(with_model).images
              if i["alt"].startswith("photo of")}
    assert len(thumbs) == 15 and "S15.1" not in thumbs and all(t.shape[1] == 320 for t in thumbs.values())
    h5 = with_model.parent.parent / "tpu-a.h5"
    for test_id, thumb in thumbs.items():
        e = dataset.load_test(h5, test_id)
        scale = np.array(thumb.shape[:2]) / np.array(e.photo.shape[:2])
        if e.vision is None:
            continue
        row, col = np.round(e.vision["centerline_px"][len(e.vision["centerline_px"]) // 2] * scale).astype(int)
        patch = thumb[row - 1:row + 2, col - 1:col + 2].reshape(-1, 3).astype(int)
        assert ((patch[:, 0] > 150) & (patch[:, 1] < 90)).any(), test_id  # the centerline, red, where it lies
    red = {k: int(((t[..., 0] > 180) & (t[..., 1] < 80)).sum()) for k, t in thumbs.items()}
    failed = ("S05.1", "S13.1", "S13.2")
    assert min(v for k, v in red.items() if k not in failed) > max(red[k] for k in failed)  # failed: a note, no line


@pytest.fixture(scope="module")
def cli():
    """The `bendlab` command itself, `report` registered among its sub-commands."""
    return bendlab_app


def test_cli_writes_the_report_and_exits_1_for_damaged_files(cli, campaign, tmp_path):
    root, h5, _ = campaign
    result = CliRunner().invoke(cli, ["report", str(h5), "--out", str(tmp_path / "r"), "--model",
                                      str(root / "tpu-a.model.json"), "--json"])
    assert result.exit_code == 1, result.output
    out = json.loads(result.stdout)
    assert out["report"] == str(tmp_path / "r" / "report.html") and (tmp_path / "r" / "report.html").is_file()
    assert out["counts"]["ok"] == 13 and out["model"]["method"] == "elastica"
    assert "S15.1.h5 is damaged" in result.stderr


@pytest.mark.parametrize("case", ["not-a-campaign", "not-h5", "damaged-metadata", "other-material", "bad-model",
                                  "out-is-file"])
def test_cli_refuses_bad_input(cli, campaign, tmp_path, case):
    root, h5, _ = campaign
    args, expect = [str(h5), "--out", str(tmp_path / "r")], ""
    if case == "not-a-campaign":
        (tmp_path / "notes.h5").write_bytes(b"not a campaign")
        args[0], expect = str(tmp_path / "notes.h5"), "not a campaign"
    elif case == "not-h5":
        args[0], expect = str(root / "tpu-a.model.json"), "must end in .h5"
    elif case == "damaged-metadata":  # campaign.json garbled and the index that keeps its copy gone
        broken = tmp_path / "broken.h5"
        with dataset.CampaignWriter.create(broken, material="tpu-a") as w:
            w.add_test(_entry("S01", 1, 10.0, 2.0, notes=""))
        (dataset.tests_dir(broken) / "campaign.json").write_text("{garbled")
        broken.unlink()
        args[0], expect = str(broken), "campaign.json is damaged"
    elif case == "other-material":
        args += ["--model", str(root / "pla.model.json")]
        expect = "trained on material 'pla'"
    elif case == "bad-model":
        (tmp_path / "m.json").write_text('{"schema": "bendlab.thickness-model"')
        args += ["--model", str(tmp_path / "m.json")]
        expect = "not valid JSON"
    else:
        (tmp_path / "r").write_text("")
        expect = "is a file"
    result = CliRunner().invoke(cli, ["report", *args])
    assert result.exit_code == 2, result.output
    assert result.stderr.startswith("error: ") and expect in result.stderr, result.stderr
    assert not (tmp_path / "r" / "report.html").exists()


def test_api_refuses_bad_rows(campaign, tmp_path):
    root, h5, _ = campaign
    with pytest.raises(ReportError, match="comparison row 1"):
        write_report(h5, tmp_path, comparison=[{"loo_metric_rms_pct": 1.0}])
    (tmp_path / "fake.png").write_text("GIF89a")
    with pytest.raises(ReportError, match="fake.png is not a PNG"):
        write_report(h5, tmp_path, tubes=[{"name": "t", "plot": tmp_path / "fake.png"}])
    with pytest.raises(ReportError, match="not both"):
        write_report(h5, tmp_path, model_path=root / "tpu-a.model.json",
                     model=design.models.load_model(root / "tpu-a.model.json"))
    assert not (tmp_path / "report.html").exists()


def test_renders_offline_in_chromium_and_prints_on_a4(browser, reports, tmp_path):  # noqa: F811
    with_model = reports[0]
    page = browser.new_page(viewport={"width": 1200, "height": 900})
    asked, errors = [], []
    page.on("request", lambda r: asked.append(r.url))
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(with_model.as_uri())
    page.screenshot(path=str(tmp_path / "report.png"), full_page=True)
    assert [u for u in asked if not u.startswith("data:")] == [with_model.as_uri()] and not errors
    sizes = page.evaluate("Array.from(document.images).map(i => [i.complete, i.naturalWidth])")
    assert len(sizes) >= 20 and all(done and w > 0 for done, w in sizes)
    sections = page.evaluate("document.querySelectorAll('section').length")
    page.emulate_media(media="print")
    page.screenshot(path=str(tmp_path / "report-print.png"), full_page=True)
    pdf = page.pdf(path=str(tmp_path / "report.pdf"), format="A4")
    pages = len(re.findall(rb"/Type\s*/Page\b(?!s)", pdf))
    assert pages >= sections >= 7  # one section per page at least
    page.close()
    print(f"screenshots in {tmp_path}")
