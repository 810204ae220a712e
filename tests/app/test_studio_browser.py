"""The design studio's pages in headless Chromium (Debian's ``chromium``, driven by Playwright for Python):
open the example, see it drawn, drag a tip with the mouse, see the colours change in the dragged limb and
not in a pinned one, hollow at a small grid and download a watertight two-shell mesh; the tube page; the
token through the page's cookie.  Screenshots are kept under each test's tmp folder for a person to look at.
"""

from __future__ import annotations

import io
import json
import shutil

import numpy as np
import pytest
import trimesh

from bendlab.service import ServiceSettings, build_app
from tests.app.studio_fixtures import LiveServer, write_model

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
#: Headless Chromium as root on a closed network: no sandbox, WebGL through SwiftShader, and none of the
#: background connections the machine's network refuses.
ARGS = ["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--ignore-gpu-blocklist",
        "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
        "--disable-quic"]
VIEW = {"width": 1400, "height": 900}


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    if not shutil.which(CHROMIUM):
        pytest.fail("Debian's chromium is needed for the studio's browser tests: apt-get install chromium "
                    "(the README's first command and .ci/run install it)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        yield b
        b.close()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("studio-browser")
    ws = root / "studio"
    ws.mkdir()
    write_model(root / "models")
    app = build_app(ServiceSettings(workspace_dir=str(ws), models_dir=str(root / "models")))
    with LiveServer(app) as live:
        yield live, ws


def _page(browser, url, errors):
    ctx = browser.new_context(viewport=VIEW, accept_downloads=True)
    page = ctx.new_page()
    page.on("pageerror", lambda e: errors.append(f"page error: {e}"))
    page.on("console", lambda m: errors.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
    page.goto(url)
    return page


def _canvas_pixels(page, path):
    from PIL import Image

    page.get_by_test_id("viewport").screenshot(path=str(path))
    return np.asarray(Image.open(path).convert("RGB"), dtype=np.int16)


def _drag_with_mouse(page, branch, dx, dy, *, steps=12):
    """Press on the branch's tip where the page draws it and drag it by (dx, dy) pixels."""
    tip = page.evaluate(f"(() => {{ const s = window.studio; const n = s.points({branch}).length;"
                        f" return s.screenOf({branch}, n - 1); }})()")
    assert tip["visible"], f"the tip of branch {branch} is not on screen"
    page.mouse.move(tip["x"], tip["y"])
    page.mouse.down()
    for k in range(1, steps + 1):
        page.mouse.move(tip["x"] + dx * k / steps, tip["y"] + dy * k / steps)
        page.wait_for_timeout(30)
    page.mouse.up()
    page.evaluate("window.studio.idle()")


def _pick_branches(page):
    """(dragged, pinned): two limbs ending in a tip, with sections, their tips on screen, far apart."""
    info = page.evaluate("""(() => {
        const s = window.studio, st = s.state, out = [];
        for (let b = 0; b < st.rest.length; b++) {
            const n = st.rest[b].length, tip = s.screenOf(b, n - 1);
            out.push({b, n, terminal: st.session.branches[b].terminal, vertices: s.branchVertices(b).length,
                      x: tip.x, y: tip.y, visible: tip.visible, length: st.session.branches[b].length_mm});
        }
        return out; })()""")
    good = [i for i in info if i["terminal"] and i["visible"] and i["vertices"] >= 30 and i["n"] >= 4]
    assert len(good) >= 2, info
    good.sort(key=lambda i: -i["length"])
    dragged = good[0]
    pinned = max(good[1:], key=lambda i: (i["x"] - dragged["x"]) ** 2 + (i["y"] - dragged["y"]) ** 2)
    return dragged["b"], pinned["b"]


def test_open_drag_recolour_hollow_download(browser, server, tmp_path):
    live, ws = server
    errors = []
    page = _page(browser, f"{live.url}/studio?mesh=armadillo", errors)
    # the first open computes the skeleton as a job (progress shown), then the field arrives
    page.wait_for_function("window.studio && window.studio.updates > 0", timeout=120_000)
    assert page.evaluate("window.studio.state.sid") and not errors, errors
    before_px = _canvas_pixels(page, tmp_path / "1-opened.png")
    # not blank: the model covers a good part of the view in more than a handful of colours
    background = np.median(before_px.reshape(-1, 3), axis=0)
    drawn = np.abs(before_px - background).sum(axis=2) > 30
    assert drawn.mean() > 0.05, f"only {100 * drawn.mean():.1f} % of the canvas is drawn"
    assert len(np.unique(before_px[drawn].reshape(-1, 3) // 16, axis=0)) > 20
    legend = page.get_by_test_id("legend").inner_text()
    assert "mm" in legend

    dragged, pinned = _pick_branches(page)
    # hovering a sample point with a section shows its loop (cyan) and says its diameter
    sec = page.evaluate(f"""(() => {{ const st = window.studio.state;
        const secs = st.session.sections.filter(s => s.branch === {dragged});
        return secs[Math.floor(secs.length / 2)]; }})()""")
    at = page.evaluate(f"window.studio.screenOf({sec['branch']}, {sec['point']})")
    page.mouse.move(at["x"], at["y"])
    page.get_by_test_id("hover").wait_for(state="visible", timeout=5_000)
    assert f"section {sec['section']}" in page.get_by_test_id("hover").inner_text()
    assert "mm" in page.get_by_test_id("hover").inner_text()
    assert page.evaluate("window.studio.viewer.loop !== null && window.studio.viewer.loop.visible")
    _canvas_pixels(page, tmp_path / "1b-hover.png")
    page.mouse.move(5, 5)
    page.evaluate(f"window.studio.setFree({pinned}, false)")
    page.evaluate("window.studio.setMode('tip')")
    colours0 = np.asarray(page.evaluate("window.studio.vertexColours()"), np.uint8).reshape(-1, 3)
    rest = np.asarray(page.evaluate(f"window.studio.restPoints({dragged})"))
    n0 = page.evaluate("window.studio.updates")
    _drag_with_mouse(page, dragged, 90, 70)
    assert page.evaluate("window.studio.updates") > n0 + 1  # recoloured during the drag, not only at the end
    moved = np.asarray(page.evaluate(f"window.studio.points({dragged})"))
    # FABRIK: the root stays, the tip moved, every segment keeps its rest length
    assert np.allclose(moved[0], rest[0], atol=1e-6)
    assert np.linalg.norm(moved[-1] - rest[-1]) > 3.0
    assert np.allclose(np.linalg.norm(np.diff(moved, axis=0), axis=1),
                       np.linalg.norm(np.diff(rest, axis=0), axis=1), rtol=1e-3)
    colours1 = np.asarray(page.evaluate("window.studio.vertexColours()"), np.uint8).reshape(-1, 3)
    vd = page.evaluate(f"window.studio.branchVertices({dragged})")
    vp = page.evaluate(f"window.studio.branchVertices({pinned})")
    assert np.any(np.abs(colours1[vd].astype(int) - colours0[vd]).sum(axis=1) > 10), "the dragged limb kept its colours"
    assert np.array_equal(colours1[vp], colours0[vp]), "the pinned limb changed colour"
    # a drag on the pinned limb moves nothing
    pinned_rest = page.evaluate(f"window.studio.points({pinned})")
    _drag_with_mouse(page, pinned, -60, 40, steps=6)
    assert page.evaluate(f"window.studio.points({pinned})") == pinned_rest
    after_px = _canvas_pixels(page, tmp_path / "2-dragged.png")
    assert np.abs(after_px - before_px).sum(axis=2).astype(bool).mean() > 0.001  # the picture changed too
    # undo brings the rest colours back, redo the drag
    page.get_by_test_id("undo").click()
    page.evaluate("window.studio.idle()")
    page.wait_for_function(f"window.studio.points({dragged})[{len(rest) - 1}][0] === {rest[-1][0]}")
    page.get_by_test_id("redo").click()
    page.evaluate("window.studio.idle()")

    # confirm and hollow at a small grid (walls under two cells there: allowed, and said)
    page.get_by_test_id("grid").select_option("64")
    page.get_by_test_id("allow-thin").check()
    assert page.get_by_test_id("download-stl").is_hidden()  # no links before there is a result
    page.get_by_test_id("hollow").click()
    page.get_by_test_id("progress").wait_for(state="visible")
    page.get_by_test_id("download-stl").wait_for(state="visible", timeout=180_000)
    # the links come with the result; the cut-away view once its mesh has loaded
    page.wait_for_function("window.studio.state.hollow && window.studio.state.hollow.counts", timeout=60_000)
    assert page.evaluate("window.studio.state.hollow.counts.innerFaces") > 1000
    page.wait_for_timeout(300)
    _canvas_pixels(page, tmp_path / "3-hollowed.png")
    # the cut-away (the page opens it halfway): moving the clipping plane shows the inner shell elsewhere
    full = _canvas_pixels(page, tmp_path / "3-hollowed.png")
    page.get_by_test_id("clip").fill("350")
    page.get_by_test_id("clip").dispatch_event("input")
    page.wait_for_timeout(300)
    cut = _canvas_pixels(page, tmp_path / "4-cutaway.png")
    drawn_cut = np.abs(cut - background).sum(axis=2) > 30
    assert drawn_cut.mean() > 0.02, "the cut-away view is blank"
    assert "mm" in page.get_by_test_id("clip-at").inner_text()
    assert np.abs(cut - full).sum(axis=2).astype(bool).mean() > 0.001
    with page.expect_download() as dl:
        page.get_by_test_id("download-stl").click()
    data = open(dl.value.path(), "rb").read()
    mesh = trimesh.load(io.BytesIO(data), file_type="stl", force="mesh")
    mesh.merge_vertices()
    assert mesh.is_watertight and mesh.body_count >= 2  # the outer surface and the inner shell(s)
    assert len(mesh.faces) > 43_298 and mesh.volume < 0.8 * abs(trimesh.load(
        "bendlab/service/studio/examples/armadillo_43k.obj", force="mesh").volume) * _scale(page) ** 3
    with page.expect_download() as dl:
        page.get_by_test_id("download-design").click()
    doc = json.loads(open(dl.value.path()).read())
    assert doc["schema"] == "bendlab.studio-design/1" and str(dragged) in {str(b) for b in _moved_branches(doc)}
    assert not [e for e in errors if "page error" in e], errors
    print(f"screenshots in {tmp_path}")


def _scale(page) -> float:
    return float(page.evaluate("window.studio.state.session.mesh.scale"))


def _moved_branches(doc):
    rest = [b["points_mm"] for b in doc["skeleton"]["branches"]]
    return [k for k, t in enumerate(doc["targets"]) if not np.allclose(t, rest[k], atol=1e-6)]


def test_tube_page_designs_live(browser, server, tmp_path):
    live, _ = server
    errors = []
    page = _page(browser, f"{live.url}/studio/tube", errors)
    page.wait_for_function("window.tube && window.tube.updates > 0", timeout=60_000)
    first = page.evaluate("window.tube.last")
    assert first["reachable"] is not None and len(first["thickness_mm"]) == len(first["s_mm"])
    p = page.evaluate("window.tube.screenOfControl(1)")
    n0 = page.evaluate("window.tube.updates")
    page.mouse.move(p["x"], p["y"])
    page.mouse.down()
    for k in range(1, 9):
        page.mouse.move(p["x"], p["y"] + 6 * k)
        page.wait_for_timeout(40)
    page.mouse.up()
    page.wait_for_function(f"window.tube.updates > {n0}", timeout=30_000)
    page.wait_for_timeout(800)
    last = page.evaluate("window.tube.last")
    assert last["target_mm"] != first["target_mm"]
    page.screenshot(path=str(tmp_path / "tube.png"))
    assert not [e for e in errors if "page error" in e], errors


def test_token_reaches_the_page_and_its_socket(browser, tmp_path):
    ws = tmp_path / "ws"
    ws.mkdir()
    write_model(tmp_path / "models")
    token = "browser-token-0123456789"
    app = build_app(ServiceSettings(workspace_dir=str(ws), models_dir=str(tmp_path / "models"), token=token))
    with LiveServer(app) as live:
        errors = []
        page = _page(browser, f"{live.url}/studio", errors)
        assert "missing or wrong token" in page.content()
        page.goto(f"{live.url}/studio?token={token}")
        assert page.url == f"{live.url}/studio"  # the token left the address bar for an HttpOnly cookie
        page.wait_for_function("window.studio && window.studio.state.meshes && window.studio.state.meshes.length > 0",
                               timeout=30_000)
        assert page.evaluate("document.cookie") == ""  # scripts cannot read it
        models = page.evaluate("window.studio.state.models.map(m => m.id)")
        assert models == ["tpu-sim"]
