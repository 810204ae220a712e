"""The live bench page (issue 15): ``bendlab.live`` (the runner's live file and control channel) and
``/bench`` of the service (its state, its event stream, its control route, the page in headless Chromium).

The browser test runs what an operator runs: ``bendlab sim`` (the simulated devices behind real Modbus
servers) in one process, ``bendlab campaign run`` against it with a rig config without ``[sim]`` in another,
the service under uvicorn in a thread; the page sees the force trace grow and the sample counter advance,
Abort is pressed, and the campaign file records the test as aborted while the vise drive, read over Modbus
from the ``bendlab sim`` process, reports the retracted position.
"""

from __future__ import annotations

import json
import shutil
import statistics
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import httpx
import numpy as np
import pytest

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient` is deprecated")
    from fastapi.testclient import TestClient

import dataset
from bendlab.live import (ControlChannel, TeeReporter, control_path, live_path, live_run_context,
                          read_live, request_control)
from bendlab.service import ServiceSettings, build_app
from dataset.campaign_log import read_log
from tests.app.studio_fixtures import LiveServer
from tests.dataset.synth import make_entry

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"
PHOTO = ROOT / "tests" / "data" / "stiff_tube_on_platform.png"  # its tube: D 13.2 mm, t 3.1 mm, 0.1022 mm/px
TOKEN = "bench-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
# as tests/app/test_studio_browser.py: headless Chromium as root on a closed network
ARGS = ["--no-sandbox", "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--no-first-run", "--disable-quic"]


def _sample(sid="S01", d=10.0, t=2.0):
    return dataset.PlannedSample(sid, "tpu-a", d, t, 100.0)


def _campaign(root: Path, name="c", plan=("S01", "S02")) -> Path:
    out = root / f"{name}.h5"
    dataset.CampaignWriter.create(out, material="tpu-a", simulated=True, plan=list(plan),
                                  extra={"skipped": {}}).close()
    return out


def _sse_events(response, *, until: set[str] = frozenset({"end"}), limit_s: float = 60.0):
    """(receive time, event, data) of a server-sent event stream, until one of ``until`` or ``limit_s``."""
    kind, t_end = None, time.monotonic() + limit_s
    for line in response.iter_lines():
        if line.startswith("event: "):
            kind = line[len("event: "):]
        elif line.startswith("data: "):
            yield time.time(), kind, json.loads(line[len("data: "):])
            if kind in until:
                return
        if time.monotonic() > t_end:
            raise AssertionError(f"no {sorted(until)} event within {limit_s} s")


# -- the runner's side: the live file and the control channel -----------------------------------------------

def test_live_reporter_batches_points_pauses_between_tests_and_aborts(tmp_path):
    out = _campaign(tmp_path)
    # an action left from an earlier run is never applied to this one
    request_control(out, "abort", source={"address": "127.0.0.1"})
    stop = threading.Event()
    live, close = live_run_context(out, stop)
    assert not live_path(out).exists()  # nothing beside the campaign before the run starts
    live.started(total=2, done=0)
    live.sample_started(_sample("S01"), 1)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.3:  # a control period of 5 ms for 0.3 s
        live.phase("load", 0.37, 12.5)
        time.sleep(0.005)
    assert not stop.is_set()
    request_control(out, "pause", source={"address": "10.0.0.7", "token": True})
    time.sleep(0.06)
    live.phase("hold", 0.373, 12.6)  # read during the test: the pause waits for the test's end
    assert live.pause_requested and not live.paused
    entry = make_entry("S01", seed=1)
    live.sample_finished(entry, done=True)

    # the next test waits while paused; resume lets it start
    started = threading.Event()
    runner = threading.Thread(target=lambda: (live.sample_started(_sample("S02"), 1), started.set()))
    runner.start()
    time.sleep(0.3)
    assert not started.is_set() and live.paused
    request_control(out, "resume", source={"address": "10.0.0.7", "token": True})
    assert started.wait(2.0)
    runner.join()
    # two actions between two polls are both applied, in order
    request_control(out, "pause", source={"address": "10.0.0.7"})
    request_control(out, "abort", source={"address": "10.0.0.7"})
    live.phase("approach_fast", 0.0, 2.0)
    time.sleep(0.06)
    live.phase("approach_fast", 0.0, 2.1)
    assert stop.is_set() and not live.pause_requested
    close()

    lines = read_live(out)
    kinds = [line["type"] for line in lines]
    assert kinds[:2] == ["started", "sample_started"] and kinds[-1] == "ended"
    assert kinds.count("control") == 4 and "paused" in kinds and "resumed" in kinds and "aborted" in kinds
    # trace points batched: ~60 control periods in ~6 lines (every 50 ms), none lost
    batches = [line for line in lines if line["type"] == "points" and line["test_id"] == "S01.1"]
    assert sum(len(b["t"]) for b in batches) >= 50 and 3 <= len(batches) <= 12
    assert all(set(b) >= {"t", "force_n", "position_mm", "phase", "wall", "t_flush"} for b in batches)
    assert batches[0]["force_n"][0] == pytest.approx(0.37) and batches[0]["position_mm"][0] == pytest.approx(12.5)
    controls = [line for line in lines if line["type"] == "control"]
    assert [c["action"] for c in controls] == ["pause", "resume", "pause", "abort"]
    assert controls[0]["effect"] == "after this test" and controls[0]["source"]["address"] == "10.0.0.7"
    # the runner logs what it applied in the campaign's log
    applied = [e for e in read_log(out) if e["event"] == "control_applied"]
    assert [e["action"] for e in applied] == ["pause", "resume", "pause", "abort"]
    assert all(e["time"].endswith("+00:00") for e in applied)

    # a new run truncates the live file and ignores the control file's old actions
    stop2 = threading.Event()
    live2, close2 = live_run_context(out, stop2)
    live2.started(total=2, done=1)
    live2.phase("load", 0.1, 3.0)
    assert not stop2.is_set()
    close2()
    assert [line["type"] for line in read_live(out, points=False)] == ["started", "ended"]


def test_tee_reporter_and_control_channel_are_cheap_and_ordered(tmp_path):
    calls = []

    class Rec:
        def __getattr__(self, name):
            return lambda *a, **k: calls.append(name)

    tee = TeeReporter(Rec(), None, Rec())
    tee.started(total=1, done=0)
    tee.phase("load", 0.1, 1.0)
    assert calls == ["started", "started", "phase", "phase"]
    out = _campaign(tmp_path)
    channel = ControlChannel(control_path(out))
    assert channel.poll() == []
    with pytest.raises(ValueError, match="use pause, resume or abort"):
        request_control(out, "explode", source={})
    request_control(out, "pause", source={})
    assert [a["action"] for a in channel.poll()] == ["pause"] and channel.poll() == []
    t0 = time.perf_counter()
    for _ in range(1000):
        channel.poll()
    assert (time.perf_counter() - t0) / 1000 < 1e-3  # a stat per call: nothing for a 50 ms control period


# -- the service: a finished campaign, names, the page's files ----------------------------------------------

@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench-data")
    out = root / "done.h5"
    with dataset.CampaignWriter.create(out, material="tpu-a", simulated=True, plan=["S01", "S02", "S03", "S04"],
                                       extra={"skipped": {}}) as w:
        e = make_entry("S01", seed=1)
        w.add_test(dataset.TestEntry(**{**e.__dict__, "vision": {
            **e.vision, "centerline_px": np.column_stack([np.linspace(60, 100, 30), np.linspace(10, 150, 30)])},
            "config": {"hold": {"band_frac": 0.01}}}))
        for k in (1, 2, 3):
            w.add_test(make_entry("S02", k, status="aborted", reason="force ceiling exceeded", seed=1 + k))
        w.add_test(make_entry("S03", 1, status="aborted", reason="interrupted by the operator", interrupted=True,
                              seed=9))
    # the live file of its last run, which ended
    live_path(out).write_text(json.dumps({"type": "started", "run": "r1", "total": 4, "done": 0}) + "\n"
                              + json.dumps({"type": "ended", "summary": None}) + "\n")
    killed = _campaign(root, "killed", plan=("S01",))  # a runner killed mid-run: no "ended", no lock
    live_path(killed).write_text(json.dumps({"type": "started", "run": "r2", "total": 1, "done": 0}) + "\n"
                                 + json.dumps({"type": "sample_started", "test_id": "S01.1", "sample_id": "S01",
                                               "attempt": 1, "wall": time.time()}) + "\n")
    (root / "notes.h5").write_bytes(b"not a campaign")
    return root


def test_a_finished_campaign_is_shown_from_its_file(finished):
    client = TestClient(build_app(ServiceSettings(data_dir=str(finished))))
    listed = {c["name"]: c for c in client.get("/bench/api/campaigns").json()}
    assert set(listed) == {"done", "killed"} and not listed["done"]["live"] and not listed["killed"]["live"]
    st = client.get("/bench/api/campaigns/done/state").json()
    assert not st["live"] and not st["writer_active"] and st["current"] is None and st["eta_s"] is None
    assert st["counts"] == {"planned": 4, "done": 2, "ok": 1, "failed": 1, "pending": 2, "sample_number": 3}
    rows = {s["sample_id"]: s for s in st["samples"]}
    assert [s["sample_id"] for s in st["samples"]] == ["S01", "S02", "S03", "S04"]
    assert rows["S01"]["status"] == "ok" and rows["S01"]["metric_per_mm"] > 0
    # failed three times: left failed, with its reason; interrupted does not count as a failure
    assert rows["S02"]["status"] == "failed" and rows["S02"]["reason"] == "force ceiling exceeded"
    assert [t["test_id"] for t in rows["S02"]["tests"]] == ["S02.1", "S02.2", "S02.3"]
    assert rows["S03"]["status"] == "pending" and rows["S03"]["tests"][0]["interrupted"]
    assert rows["S04"] == {**rows["S04"], "status": "pending", "tests": [], "diameter_mm": None}
    assert st["last_test"]["test_id"] == "S02.3" and st["last_photo_test"] == "S02.3"  # by finished_at
    assert st["hold"] == {"target_n": pytest.approx(0.373), "band_n": None}  # S02.3's config has no hold table
    assert st["mean_test_s"] == pytest.approx(96.0)  # the stored tests' started_at -> finished_at
    # the event stream of a finished campaign: its state, then the end
    with client.stream("GET", "/bench/api/campaigns/done/events") as r:
        assert r.headers["content-type"].startswith("text/event-stream")
        events = [(k, d) for _, k, d in _sse_events(r, limit_s=10)]
    assert [k for k, _ in events] == ["state", "end"] and events[0][1]["counts"] == st["counts"]
    # nothing to control: 409, and nothing written
    r = client.post("/bench/api/campaigns/done/control", json={"action": "abort"})
    assert r.status_code == 409 and "no run in progress" in r.json()["detail"]
    assert not control_path(finished / "done.h5").exists()
    assert not client.get("/bench/api/campaigns/killed/state").json()["live"]
    # the overlay the page shows for the last photo
    r = client.get(f"/campaigns/done/tests/{st['last_photo_test']}/overlay.png")
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"


def test_the_page_its_files_and_bad_names(finished):
    client = TestClient(build_app(ServiceSettings(data_dir=str(finished))))
    page = client.get("/bench")
    assert page.status_code == 200 and 'data-testid="force-chart"' in page.text and "bench.js" in page.text
    for f in ("bench.js", "bench.css"):
        assert client.get(f"/bench/static/{f}").status_code == 200
    assert client.head("/bench").status_code == 200
    assert client.get("/bench/static/../bench.py").status_code == 404
    assert client.get("/bench/static/%2e%2e/bench.py").status_code == 404
    for bad in ("%2E%2E", ".hidden", "a.b", "-x", "x" * 101, "a%5C..%5Cb"):
        for route in ("state", "events"):
            r = client.get(f"/bench/api/campaigns/{bad}/{route}")
            assert r.status_code == 400 and "refused" in r.json()["detail"], (bad, route, r.text)
        r = client.post(f"/bench/api/campaigns/{bad}/control", json={"action": "pause"})
        assert r.status_code == 400, (bad, r.text)
    for url in ("/bench/api/campaigns/..%2Fsecret/state", "/bench/api/campaigns/%2E%2E%2Fdone/events"):
        assert client.get(url).status_code == 404  # the router decodes %2F and finds no route
    assert client.get("/bench/api/campaigns/nope/state").status_code == 404
    assert client.get("/bench/api/campaigns/notes/state").status_code == 404
    r = client.post("/bench/api/campaigns/done/control", json={"action": "explode"})
    assert r.status_code == 400 and "action" in r.json()["detail"]
    # a page of another site cannot make the browser post a control action
    r = client.post("/bench/api/campaigns/done/control", json={"action": "abort"},
                    headers={"Origin": "http://evil.example"})
    assert r.status_code == 403
    # not in the data API's schema (the page's own routes, as the studio's pages)
    assert not [p for p in client.get("/openapi.json").json()["paths"] if p.startswith("/bench")]


# -- the service with a campaign running: the stream's rate and latency, control with the token -----------------

def _sim_campaign(out: Path, stop: threading.Event, n=3, *, time_scale=4.0):
    """Run a small campaign on the in-process simulated rig (configs/rig-sim.toml, time-scaled) with the
    bench wiring, in a thread; returns (thread, result dict)."""
    from bendlab.campaign import run_campaign
    from rig.config import load_rig_config

    config = load_rig_config(CONFIGS / "rig-sim.toml", [f"sim.time_scale={time_scale}", "hold.dwell_s=2",
                                                        "sim.material.tau_s=0.05"])
    plan = dataset.make_plan(material="tpu-a", n_random=0, grid=(1, n))
    live, close = live_run_context(out, stop, rig_config=config, max_attempts=3)
    result = {}

    def run():
        try:
            result["summary"] = run_campaign(plan, rig_config=config, out=out, on_failure="retry", stop=stop,
                                             reporter=live, slope_check=False)
        except BaseException as exc:  # noqa: B036 -- reported by the test, not lost in the thread
            result["error"] = exc
        finally:
            close(result.get("summary"))

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, result


def test_event_stream_rate_latency_and_control_with_the_token(tmp_path):
    out = tmp_path / "c.h5"
    stop = threading.Event()
    thread, result = _sim_campaign(out, stop)
    app = build_app(ServiceSettings(data_dir=str(tmp_path), token=TOKEN))
    with LiveServer(app) as server:
        deadline = time.monotonic() + 30
        while not (live_path(out).exists() and dataset.writer_active(dataset.tests_dir(out))):
            assert time.monotonic() < deadline and thread.is_alive(), result
            time.sleep(0.05)
        with httpx.Client(base_url=server.url, timeout=30) as http:
            assert http.get("/bench/api/campaigns/c/state").status_code == 401  # the token, on loopback too
            connected = time.time()
            points = []
            with http.stream("GET", "/bench/api/campaigns/c/events", headers=AUTH) as r:
                assert r.status_code == 200
                for got, kind, data in _sse_events(r, until={"sample_finished"}):
                    if kind == "points":
                        points.append((got, data))
                    elif kind == "state":
                        assert data["live"]
            # the control route needs the token: without it nothing is written
            assert http.post("/bench/api/campaigns/c/control", json={"action": "pause"}).status_code == 401
            assert not control_path(out).exists()
            r = http.post("/bench/api/campaigns/c/control", json={"action": "pause"}, headers=AUTH)
            assert r.status_code == 202 and r.json()["seq"] == 1 and r.json()["source"]["token"] is True
            deadline = time.monotonic() + 30
            while not (st := http.get("/bench/api/campaigns/c/state", headers=AUTH).json())["paused"]:
                assert time.monotonic() < deadline and thread.is_alive(), result
                time.sleep(0.05)
            assert st["current"] is None and st["counts"]["done"] >= 1 and st["eta_s"] is not None
            r = http.post("/bench/api/campaigns/c/control", json={"action": "abort"}, headers=AUTH)
            assert r.status_code == 202 and r.json()["seq"] == 2
            thread.join(30)
            assert not thread.is_alive() and "error" not in result, result
    summary = result["summary"]
    assert summary.stopped and summary.n_pending >= 1  # aborted while paused: the next tube was never tested

    # >= 10 updates per second while the test runs (its points, from the runner's progress calls), and the
    # latency from the procedure's sample to the client, for the points sent live (not the replay)
    fresh = [(got, d) for got, d in points if d["wall"] >= connected]
    whole = (len(fresh) - 1) / (fresh[-1][0] - fresh[0][0])  # the photo and its measurement pause the trace
    # up to the photo: the procedure samples every control period, the page gets its points
    sampling = [(got, d) for got, d in fresh if d["phase"][-1] not in ("capture", "unload", "retract", "done")]
    run_s = sampling[-1][0] - sampling[0][0]
    rate = (len(sampling) - 1) / run_s
    latency = [got - (d["wall"] - (d["t_flush"] - d["t"][-1])) for got, d in fresh]
    oldest = [got - (d["wall"] - (d["t_flush"] - d["t"][0])) for got, d in fresh]
    print(f"\nSSE: {len(sampling)} point events in {run_s:.2f} s = {rate:.1f} per s up to the photo "
          f"({whole:.1f} per s over the whole test); latency sample -> client: "
          f"newest point median {1000 * statistics.median(latency):.0f} ms (max {1000 * max(latency):.0f}), "
          f"oldest point of a batch median {1000 * statistics.median(oldest):.0f} ms")
    assert run_s > 1.0 and rate >= 10.0, (len(sampling), run_s)
    assert statistics.median(latency) < 0.25
    # both sides logged the actions: the service with time and source, the runner when it applied them
    entries = read_log(out)
    asked = [e for e in entries if e["event"] == "control_requested"]
    assert [e["action"] for e in asked] == ["pause", "abort"]
    assert asked[0]["source"]["address"] == "127.0.0.1" and asked[0]["source"]["token"] is True
    assert [e["action"] for e in entries if e["event"] == "control_applied"] == ["pause", "abort"]


# -- the browser test the issue asks for ----------------------------------------------------------------------

@pytest.fixture(scope="module")
def sim_rig(tmp_path_factory):
    """``bendlab sim`` in its own process (real Modbus servers, real time) and a rig config without [sim]
    pointing at it, with a file camera returning a photo of a 13.2 x 3.1 mm tube (as
    tests/integrity/test_campaign_input.py does)."""
    from tests.sim_process import sim_process_rig

    with sim_process_rig(tmp_path_factory.mktemp("rig")) as path:
        yield path


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    if not shutil.which(CHROMIUM):
        pytest.fail("Debian's chromium is needed for the bench page's browser test: apt-get install chromium")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        yield b
        b.close()


def _vise_position_mm(rig_toml: Path) -> float:
    """The vise drive's position, read over Modbus from the ``bendlab sim`` process by our own driver."""
    from rig.config import load_rig_config
    from rig.session import open_session

    with open_session(load_rig_config(rig_toml)) as session:
        return session.vise.status().position_mm


def test_browser_live_trace_counter_and_abort_retracts(browser, sim_rig, tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    plan = tmp_path / "plan.csv"
    plan.write_text("sample_id,material,diameter_mm,thickness_mm,length_mm,notes\n"
                    + "".join(f"S0{i},tpu-a,13.2,3.1,100,\n" for i in (1, 2, 3)))
    out = data / "c.h5"
    log_out, log_err = open(tmp_path / "run.out", "w"), open(tmp_path / "run.err", "w")
    # the file camera's photo is not of the simulated tube: no slope check; a real rig asks for each tube
    run = subprocess.Popen([sys.executable, "-c", "from bendlab.cli import main; main()", "campaign", "run",
                            str(plan), "--rig", str(sim_rig), "--out", str(out), "--on-failure", "retry",
                            "--set", "hold.dwell_s=0.3", "--no-slope-check", "--json"],
                           cwd=ROOT, stdin=subprocess.PIPE, stdout=log_out, stderr=log_err, text=True)
    errors = []
    try:
        run.stdin.write("\n" * 10)  # Enter at each "insert the tube" prompt
        run.stdin.close()
        app = build_app(ServiceSettings(data_dir=str(data), token=TOKEN))
        with LiveServer(app) as server:
            deadline = time.monotonic() + 30
            while not live_path(out).exists():
                assert time.monotonic() < deadline and run.poll() is None, (tmp_path / "run.err").read_text()
                time.sleep(0.05)
            ctx = browser.new_context(viewport={"width": 1400, "height": 950})
            page = ctx.new_page()
            page.on("pageerror", lambda e: errors.append(f"page error: {e}"))
            page.on("console", lambda m: errors.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
            page.goto(f"{server.url}/bench?campaign=c&token={TOKEN}")  # the token's cookie, then the page
            page.wait_for_function("window.bench && window.bench.ready && window.bench.tracePoints > 5",
                                   timeout=30_000)
            assert page.get_by_test_id("run-state").get_attribute("data-state") == "live"
            # the force trace grows while the test runs
            first = page.evaluate("[window.bench.testId, window.bench.tracePoints]")
            page.wait_for_timeout(1000)
            later = page.evaluate("[window.bench.testId, window.bench.tracePoints, window.bench.pointEvents]")
            assert later[0] == first[0] == "S01.1" and later[1] >= first[1] + 10, (first, later)
            assert page.get_by_test_id("sample-counter").inner_text() == "1 of 3"
            assert page.locator("[data-testid=hold-band]").count() == 1
            band = page.locator("[data-testid=hold-band]")
            assert float(band.get_attribute("data-target-n")) == pytest.approx(0.373)
            assert float(band.get_attribute("data-band-n")) == pytest.approx(0.00373)
            page.screenshot(path=str(tmp_path / "1-first-test.png"))
            # the sample counter advances; the first test's photo with its overlay is shown
            page.wait_for_function("window.bench.counters().sample === '2 of 3' && window.bench.testId === 'S02.1'",
                                   timeout=40_000)
            page.wait_for_function("(() => { const i = document.querySelector('[data-testid=photo]');"
                                   " return !i.hidden && i.complete && i.naturalWidth > 0; })()", timeout=10_000)
            assert page.get_by_test_id("photo").get_attribute("data-test") == "S01.1"
            assert page.locator("#results tr[data-sample=S01]").get_attribute("data-status") == "ok"
            # abort while the vise pushes the tube (the force loop)
            page.wait_for_function("['load', 'hold'].includes(document.querySelector('[data-testid=phase]').textContent)"
                                   " && parseFloat(document.querySelector('[data-testid=position-now]').textContent) > 3",
                                   timeout=30_000)
            out_mm = float(page.get_by_test_id("position-now").inner_text().split()[0])
            pushed_n = float(page.get_by_test_id("force-now").inner_text().split()[0])
            # the procedure's sample -> drawn on the page (the newest point of each of the last batches)
            latency_ms = statistics.median(page.evaluate("window.bench.latenciesMs.slice(-40)"))
            print(f"\npage: procedure sample -> page median {latency_ms:.0f} ms over the last 40 batches")
            assert latency_ms < 500
            page.screenshot(path=str(tmp_path / "2-second-test.png"))
            page.once("dialog", lambda d: d.accept())
            page.get_by_test_id("abort").click()
            page.wait_for_function("window.bench.ended", timeout=30_000)
            page.wait_for_function("document.querySelector('#results [data-test=\"S02.1\"]')?.dataset.status"
                                   " === 'aborted'", timeout=10_000)
            assert page.get_by_test_id("run-state").get_attribute("data-state") == "aborted"
            # what the procedure recorded after it stopped sampling: the retract
            assert "retracted to" in page.get_by_test_id("phase").inner_text()
            shown_mm = float(page.get_by_test_id("position-now").inner_text().split()[0])
            assert "abort" in page.get_by_test_id("log").inner_text()
            page.screenshot(path=str(tmp_path / "3-aborted.png"))
            ctx.close()
        assert run.wait(timeout=30) == 1  # stopped: the exit code of a run that did not finish
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
        log_out.close()
        log_err.close()
    assert not errors, errors
    summary = json.loads((tmp_path / "run.out").read_text())
    assert summary["stopped"] and summary["n_ok"] == 1 and summary["n_pending"] == 2
    with dataset.CampaignWriter.open(out) as w:
        tests = {e.test_id: e for e in w.entries()}
    assert set(tests) == {"S01.1", "S02.1"} and tests["S01.1"].status == "ok"
    assert tests["S02.1"].status == "aborted" and tests["S02.1"].interrupted
    assert tests["S02.1"].reason.startswith("interrupted by the operator")
    # the vise retracted: the drive in the `bendlab sim` process reports the start position
    assert out_mm > 3.0 and pushed_n > 0.0
    assert _vise_position_mm(sim_rig) == pytest.approx(0.0, abs=0.01) == shown_mm
    asked = [e for e in read_log(out) if e["event"] == "control_requested"]
    assert len(asked) == 1 and asked[0]["action"] == "abort" and asked[0]["source"]["token"] is True
    assert asked[0]["source"]["address"] == "127.0.0.1" and asked[0]["test_id"] == "S02.1"
