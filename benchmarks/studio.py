"""The design studio's interactive speed, measured in the browser on the 43k Armadillo, in one run.

    nice python benchmarks/studio.py [--drags 150] [--chromium /usr/bin/chromium]

Figures (headless Debian Chromium, WebGL through SwiftShader on the CPU, driven by Playwright):
  first open    page load -> the mesh drawn and its first thickness field coloured, with the skeleton already
                cached by mesh hash but the session not in memory (a fresh server on the same workspace):
                mesh load + sections + factorization + geometry + the page's three.js start.  Target <= 2 s.
  round trip    a real mouse drag of a limb's tip: each step's message sent -> its colours written into the
                mesh (the page's own clock).  Targets: median <= 50 ms, 95th percentile <= 100 ms.
Baseline, measured in the same run: the server's own update (model + back-substitution + encoding, the
header's ``elapsed_ms``) for the same messages, so the ratio says what the socket and the page add.
Printed as a table and one JSON line.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.app.studio_fixtures import LiveServer, TestClient, wait_job, write_model  # noqa: E402
from tests.app.test_studio_browser import ARGS  # noqa: E402


def _app(ws, models):
    from bendlab.service import ServiceSettings, build_app

    return build_app(ServiceSettings(workspace_dir=str(ws), models_dir=str(models)))


def _cache_skeleton(ws, models):
    """Open the example once so its skeleton is cached (the case the target is about)."""
    with TestClient(_app(ws, models)) as c:
        r = c.post("/studio/api/meshes/armadillo/open", json={}).json()
        if r["job"]:
            st = wait_job(c, r["job"], timeout_s=600)
            if st["state"] != "done":
                raise SystemExit(f"the skeleton job failed: {st}")


def _pct(x, q):
    return float(np.percentile(np.asarray(x, float), q)) if len(x) else float("nan")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drags", type=int, default=150, help="mouse-move steps of the drag")
    ap.add_argument("--chromium", default=shutil.which("chromium") or "/usr/bin/chromium")
    ap.add_argument("--opens", type=int, default=3, help="first opens to time (each on a fresh server)")
    args = ap.parse_args(argv)
    from playwright.sync_api import sync_playwright

    tmp = Path(tempfile.mkdtemp(prefix="bendlab-studio-bench-"))
    ws, models = tmp / "studio", tmp / "models"
    ws.mkdir()
    write_model(models)
    t0 = time.perf_counter()
    _cache_skeleton(ws, models)
    print(f"skeleton of the 43k Armadillo cached in {time.perf_counter() - t0:.1f} s (not a figure: setup)")

    opens, trips, server_ms = [], [], []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=args.chromium, args=ARGS, headless=True)
        for k in range(args.opens):
            with LiveServer(_app(ws, models)) as live:  # a fresh server: the session is not in memory
                page = browser.new_context(viewport={"width": 1400, "height": 900}).new_page()
                t = time.perf_counter()
                page.goto(f"{live.url}/studio?mesh=armadillo")
                page.wait_for_function("window.studio && window.studio.updates > 0", timeout=120_000,
                                       polling=10)
                opens.append(time.perf_counter() - t)
                if k == args.opens - 1:
                    trips, server_ms = _drag(page, args.drags)
                page.context.close()
        browser.close()
    shutil.rmtree(tmp, ignore_errors=True)

    rows = [("first open (cached skeleton)", "s", np.median(opens), max(opens), 2.0),
            ("round trip, median", "ms", np.median(trips), None, 50.0),
            ("round trip, p95", "ms", _pct(trips, 95), None, 100.0),
            ("server update alone, median (baseline)", "ms", np.median(server_ms), None, None)]
    print(f"\n{'figure':42s} {'value':>9s} {'target':>8s} {'value/target':>13s}")
    for name, unit, val, worst, target in rows:
        tgt = f"{target:g} {unit}" if target else "-"
        ratio = f"{val / target:.2f}" if target else "-"
        extra = f" (worst {worst:.2f})" if worst is not None else ""
        print(f"{name:42s} {val:7.2f} {unit:2s} {tgt:>8s} {ratio:>13s}{extra}")
    overhead = np.median(trips) / np.median(server_ms) if len(server_ms) else float("nan")
    print(f"round trip / server update (median): {overhead:.1f}x over {len(trips)} drag steps")
    print(json.dumps({"first_open_s": opens, "round_trip_ms": {"median": float(np.median(trips)),
                                                               "p95": _pct(trips, 95), "n": len(trips)},
                      "server_update_ms": {"median": float(np.median(server_ms)), "p95": _pct(server_ms, 95)},
                      "round_trip_over_server": float(overhead)}))


def _drag(page, steps):
    """A slow mouse drag of the longest limb's tip; (page round trips ms, server update ms)."""
    info = page.evaluate("""(() => { const s = window.studio, st = s.state; let best = -1, len = -1;
        for (let b = 0; b < st.rest.length; b++) {
          const n = st.rest[b].length, tip = s.screenOf(b, n - 1);
          if (st.session.branches[b].terminal && tip.visible && st.session.branches[b].length_mm > len) { best = b; len = st.session.branches[b].length_mm; }
        }
        const n = st.rest[best].length; return {b: best, tip: s.screenOf(best, n - 1)}; })()""")
    page.evaluate("window.studio.setMode('tip')")
    skip = len(page.evaluate("window.studio.roundTrips"))
    x, y = info["tip"]["x"], info["tip"]["y"]
    elapsed = []
    page.expose_function("benchHeader", lambda ms: elapsed.append(ms))
    page.evaluate("""(() => { const s = window.studio; let last = s.updates;
        const tick = () => { if (s.updates !== last) { last = s.updates; window.benchHeader(s.lastHeader.elapsed_ms); }
                             requestAnimationFrame(tick); }; tick(); })()""")
    page.mouse.move(x, y)
    page.mouse.down()
    for k in range(1, steps + 1):
        a = 2 * np.pi * k / steps
        page.mouse.move(x + 80 * np.sin(a), y + 60 * (1 - np.cos(a)))
        page.wait_for_timeout(15)
    page.mouse.up()
    page.evaluate("window.studio.idle()")
    page.wait_for_timeout(200)
    trips = page.evaluate("window.studio.roundTrips")[skip:]
    return trips, elapsed


if __name__ == "__main__":
    main()
