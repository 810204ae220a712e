"""The live bench page (``/bench``): the campaign in progress, its traces live, its results, pause / resume /
abort; a finished campaign shown the same way from its file.

The runner (``bendlab campaign run``) is another process: it writes ``<data>/<name>.live.jsonl`` and reads
``<data>/<name>.control.json`` (:mod:`bendlab.live`).  This module only reads the first (tailing it for the
event stream) and writes the second, and logs every control request in the campaign's log
(:mod:`dataset.campaign_log`) with its time and source.  A campaign is *live* while a writer holds its lock
(:func:`dataset.writer_active`) and its live file has a run that has not ended.

Routes (not in the OpenAPI schema: they are the page's own, like the studio's pages, and the event stream of
a live campaign does not end):

* ``GET /bench`` -- the page (``?campaign=NAME`` opens one); ``GET /bench/static/{file}`` -- its files.
* ``GET /bench/api/campaigns`` -- ``[{name, live, writer_active, material, n_planned, n_tested, n_ok}]``.
* ``GET /bench/api/campaigns/{name}/state`` -- :func:`bench_state`.
* ``GET /bench/api/campaigns/{name}/events`` -- server-sent events: ``state`` first, then the live file's
  lines from the start of the test in flight (``event:`` is the line's ``type``, ``data:`` the line as the
  runner wrote it, ``id:`` ``RUN:OFFSET`` so a reconnect resumes where it left), read every
  :data:`TAIL_S`; a fresh ``state`` after each change of the run (a test finished, paused, ...); a
  ``heartbeat`` every :data:`HEARTBEAT_S`; ``end`` when the run is over.  A finished campaign: ``state``
  and ``end``.
* ``POST /bench/api/campaigns/{name}/control`` ``{"action": "pause" | "resume" | "abort"}`` -- 202 with the
  action as written (``seq``, ``time``, ``source``); 409 when no run is in progress.

Names follow the data API's rules (its ``NAME_RE``, checked by the data folder's ``campaign_path``: 400
for a bad one, 403 for a file linking out of the folder, 404 for no such campaign).  With a token, every
route needs it (the service's middleware), the control route included, on loopback too.
"""

from __future__ import annotations

import asyncio
import datetime as _dt
import functools
import json
import logging
import math
import os
import time
from pathlib import Path
from typing import Literal

from fastapi import FastAPI, HTTPException, Request
from fastapi.responses import JSONResponse, StreamingResponse
from starlette.concurrency import run_in_threadpool

from confkit import Strict
from recordkit import json_safe
from bendlab.live import ACTIONS, durations_s, finite_or_none, live_path, read_live, request_control
from bendlab.service.static import static_file

log = logging.getLogger(__name__)

STATIC = Path(__file__).resolve().parent / "bench_static"
#: The event stream reads the live file this often, s: 20 reads per second, twice the 10 Hz the page needs.
TAIL_S = 0.05
#: A heartbeat this often, s (the page shows the link as lost after a few missed ones).
HEARTBEAT_S = 1.0
#: The runner's lock gone, the stream waits this long for the live file's ``ended`` line before it ends, s
#: (a runner killed without writing it).
END_GRACE_S = 2.0
#: A sample counts as left failed after this many failed tests when the run does not say (``--max-attempts``).
DEFAULT_MAX_ATTEMPTS = 3
#: The campaign log's entries the state carries (the latest).
LOG_ENTRIES = 20
#: Lines of the live file that change what the state says.
_STATE_LINES = {"started", "sample_started", "sample_finished", "control", "paused", "resumed", "aborted",
                "ended"}


class ControlRequest(Strict):
    """What the page posts to the control route."""

    action: Literal["pause", "resume", "abort"]


def register_bench(app: FastAPI, store, *, token: str | None) -> None:
    """Add the bench page and its API to ``app``.

    ``store`` is the data service's view of the data folder (``bendlab.service.app._Campaigns``: ``root``,
    ``campaign_path(name)``, ``scan(path)``, ``stored_meta(path, name)``); ``token`` whether the service
    requires one (its middleware checks it; the control route records that the action came with it).
    """

    @app.api_route("/bench", methods=["GET", "HEAD"], include_in_schema=False)
    def bench_page():
        return static_file(STATIC, "bench.html", what="bench")

    @app.api_route("/bench/static/{rel:path}", methods=["GET", "HEAD"], include_in_schema=False)
    def bench_static(rel: str):
        return static_file(STATIC, rel, what="bench")

    @app.get("/bench/api/campaigns", include_in_schema=False)
    def campaigns():
        return [c for c in (_listed(store, p) for p in sorted(store.root.glob("*.h5"))) if c is not None]

    @app.get("/bench/api/campaigns/{name}/state", include_in_schema=False)
    def state(name: str):
        return bench_state(store, name)

    @app.get("/bench/api/campaigns/{name}/events", include_in_schema=False)
    async def events(name: str, request: Request):
        first = await run_in_threadpool(bench_state, store, name)  # 400 / 403 / 404 before the stream starts
        path = store.campaign_path(name)
        resume = request.headers.get("last-event-id", "")
        return StreamingResponse(_stream(store, name, path, first, resume), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})

    @app.post("/bench/api/campaigns/{name}/control", status_code=202, include_in_schema=False)
    def control(name: str, body: ControlRequest, request: Request):
        from dataset.campaign_log import append_log

        path = store.campaign_path(name)
        st = bench_state(store, name)
        if not st["live"]:
            raise HTTPException(409, f"campaign {name!r} has no run in progress: nothing to {body.action} "
                                     "(start one with `bendlab campaign run`)")
        source = {"address": request.client.host if request.client else None,
                  "port": request.client.port if request.client else None,
                  "token": token is not None,
                  "user_agent": request.headers.get("user-agent", "")[:200]}
        item = request_control(path, body.action, source=source)
        append_log(path, "control_requested", action=body.action, seq=item["seq"], source=source,
                   run=(st["run"] or {}).get("id"), test_id=(st["current"] or {}).get("test_id"))
        log.info("bench: %s of campaign %s requested from %s", body.action, name, source["address"])
        return JSONResponse({"accepted": True, **item}, status_code=202)


# -- the state ------------------------------------------------------------------------------------------------

def _listed(store, p: Path) -> dict | None:
    import dataset

    try:
        path = store.campaign_path(p.stem)
        meta = store.stored_meta(path, p.stem)
        table = dataset.load(path)
    except (HTTPException, OSError, ValueError, KeyError, TypeError):
        return None  # not a campaign, linked out of the folder, or damaged: the data API says which
    run = _run_of(read_live(path, points=False))
    writer = dataset.writer_active(dataset.tests_dir(path))
    return {"name": p.stem, "live": bool(writer and run and not run["ended"]), "writer_active": writer,
            "material": meta.get("material"), "n_planned": len(meta.get("plan", [])), "n_tested": len(table),
            "n_ok": int((table["status"] == "ok").sum())}


def _run_of(lines: list[dict]) -> dict | None:
    """What the live file says of its run: the test in flight, paused, aborted, ended, durations."""
    run = None
    for line in lines:
        kind = line.get("type")
        if kind == "started":
            run = {"id": line.get("run"), "started_at": line.get("time"), "pid": line.get("pid"),
                   "total": line.get("total"), "done": line.get("done"), "max_attempts": line.get("max_attempts"),
                   "hold": line.get("hold"), "control_period_s": line.get("control_period_s"),
                   "current": None, "last_finished": None, "paused": False, "pause_requested": False,
                   "aborted": False, "ended": False, "summary": None, "controls": []}
        elif run is None:
            continue
        elif kind == "sample_started":
            run["current"] = {k: line.get(k) for k in ("test_id", "sample_id", "attempt", "diameter_mm",
                                                       "thickness_mm", "length_mm", "wall")}
            run["paused"] = False
            if line.get("hold"):
                run["hold"] = line["hold"]
        elif kind == "sample_finished":
            run["last_finished"] = {k: line.get(k) for k in ("test_id", "sample_id", "status", "reason",
                                                             "interrupted", "has_photo", "wall")}
            if run["current"] and run["current"]["test_id"] == line.get("test_id"):
                run["current"] = None
        elif kind == "control":
            run["controls"].append({k: line.get(k) for k in ("action", "seq", "source", "requested_at", "effect")})
            if line.get("action") == "pause":
                run["pause_requested"] = True
        elif kind == "paused":
            run["paused"] = True
        elif kind == "resumed":
            run["paused"] = run["pause_requested"] = False
        elif kind == "aborted":
            run["aborted"], run["paused"], run["pause_requested"] = True, False, False
        elif kind == "ended":
            # the summary's path is the server's: the page speaks of campaigns, never of file paths
            summary = {k: v for k, v in (line.get("summary") or {}).items() if k != "path"} or None
            run["ended"], run["summary"], run["current"] = True, summary, None
            run["paused"] = run["pause_requested"] = False
    if run is not None:
        run["durations_s"] = durations_s(lines)
    return run


def _iso_s(text: str) -> float | None:
    try:
        return _dt.datetime.fromisoformat(text).timestamp()
    except (TypeError, ValueError):
        return None


@functools.lru_cache(maxsize=64)
def _band_frac(path: str, mtime_ns: int) -> float | None:
    """The ``hold.band_frac`` a stored test ran with (its resolved rig config), or None."""
    import dataset

    try:
        config = dataset.read_test(path, arrays=True).config or {}
        return float(config["hold"]["band_frac"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def bench_state(store, name: str) -> dict:
    """What the page shows of campaign ``name``, from its files (the campaign and the live file).

    Keys: ``name``, ``material``, ``simulated``, ``live`` (a run is in progress), ``writer_active``,
    ``run`` (id, started_at, pid, total, done, max_attempts, ended, aborted, summary, or null),
    ``current`` (the test in flight: test_id, sample_id, attempt, diameter_mm, thickness_mm, elapsed_s),
    ``paused`` and ``pause_requested``, ``hold`` (``target_n``, ``band_n``), ``counts`` (planned, done, ok,
    failed, pending, sample_number: the k of "sample k of N", planned samples tested or in flight),
    ``samples`` (plan order: sample_id, status
    ok / failed / running / pending, D, t, M, reason of the last failure, its tests), ``last_test``,
    ``last_photo_test``, ``mean_test_s``, ``eta_s``, ``log`` (the campaign log's latest entries), ``damaged``
    (test files left out), ``note``.
    """
    import dataset
    from bendlab.campaign import sample_state
    from dataset.campaign_log import read_log
    from dataset.store import choose_sample_entries

    path = store.campaign_path(name)
    meta = store.stored_meta(path, name)
    entries, problems = store.scan(path)
    writer = dataset.writer_active(dataset.tests_dir(path))
    run = _run_of(read_live(path, points=False))
    live = bool(writer and run is not None and not run["ended"])
    current = run["current"] if live else None
    if current is not None:
        current = {**current, "elapsed_s": max(0.0, time.time() - float(current.get("wall") or time.time()))}
    max_attempts = int((run or {}).get("max_attempts") or DEFAULT_MAX_ATTEMPTS)
    skipped = dict(meta.get("skipped", {}))
    per = sample_state(entries, skipped)
    chosen = choose_sample_entries(entries)
    by_sample: dict[str, list] = {}
    for e in sorted(entries, key=lambda e: (e.sample_id, e.attempt)):
        by_sample.setdefault(e.sample_id, []).append(e)
    plan = list(meta.get("plan", []))
    ids = plan + sorted(s for s in by_sample if s not in plan)
    samples = []
    for sid in ids:
        st = per.get(sid, {"ok": False, "failures": 0, "skipped": False})
        tests = by_sample.get(sid, [])
        if current is not None and current.get("sample_id") == sid:
            status = "running"
        elif st["ok"]:
            status = "ok"
        elif st["skipped"] or st["failures"] >= max_attempts:
            status = "failed"
        else:
            status = "pending"
        failed = [e for e in tests if e.status != "ok"]
        rep = chosen.get(sid)
        # the tube's size: as tested, else as the runner announced the test in flight (the plan's ids only
        # are stored before a sample is tested)
        size = ({"diameter_mm": rep.diameter_mm, "thickness_mm": rep.thickness_mm} if rep is not None
                else current if status == "running" else {})
        samples.append({
            "sample_id": sid, "status": status, "in_plan": sid in plan, "attempts": len(tests),
            "failures": st["failures"],
            "diameter_mm": finite_or_none(size.get("diameter_mm")), "thickness_mm": finite_or_none(size.get("thickness_mm")),
            "metric_per_mm": finite_or_none(rep.metric_per_mm) if rep is not None and rep.status == "ok" else None,
            "reason": (skipped.get(sid) or (failed[-1].reason if failed else "")) if status != "ok" else "",
            "tests": [{"test_id": e.test_id, "status": e.status, "reason": e.reason, "interrupted": e.interrupted}
                      for e in tests]})
    in_plan = [s for s in samples if s["in_plan"]]
    n_ok = sum(s["status"] == "ok" for s in in_plan)
    n_failed = sum(s["status"] == "failed" for s in in_plan)
    n_left = sum(s["status"] in ("pending", "running") for s in in_plan)
    finished = sorted((e for e in entries if e.finished_at), key=lambda e: (e.finished_at, e.test_id))
    last = finished[-1] if finished else None
    with_photo = [e for e in finished if e.photo_info]
    durations = (run or {}).get("durations_s") or []
    if not durations:
        spans = [(_iso_s(e.started_at), _iso_s(e.finished_at)) for e in finished]
        durations = [b - a for a, b in spans if a is not None and b is not None and b >= a]
    mean_s = sum(durations) / len(durations) if durations else None
    eta_s = None
    if live and mean_s is not None:
        eta_s = max(0.0, mean_s * n_left - (current or {}).get("elapsed_s", 0.0))
    hold = (run or {}).get("hold")
    if not hold and last is not None and math.isfinite(last.force_target_n):
        p = dataset.tests_dir(path) / last.file_name
        frac = _band_frac(str(p), os.stat(p).st_mtime_ns)
        hold = {"target_n": last.force_target_n, "band_n": None if frac is None else frac * last.force_target_n}
    note = ""
    if writer and not live:
        note = ("a process holds the campaign without a live view (a run started before the bench page, "
                "`bendlab dataset check --repair`, or a runner without it): its progress shows when it stores a test")
    return json_safe({
        "name": name, "material": meta.get("material"), "simulated": bool(meta.get("simulated")),
        "live": live, "writer_active": writer,
        "run": None if run is None else {k: run[k] for k in ("id", "started_at", "pid", "total", "done",
                                                              "max_attempts", "ended", "aborted", "summary",
                                                              "controls")},
        "current": current, "paused": bool(live and run["paused"]),
        "pause_requested": bool(live and run["pause_requested"]),
        "hold": hold,
        "counts": {"planned": len(plan), "done": n_ok + n_failed, "ok": n_ok, "failed": n_failed,
                   "pending": n_left, "sample_number": sum(bool(s["tests"]) or s["status"] == "running"
                                                           for s in in_plan)},
        "samples": samples,
        "last_test": None if last is None else {"test_id": last.test_id, "status": last.status,
                                                "reason": last.reason, "has_photo": bool(last.photo_info)},
        "last_photo_test": with_photo[-1].test_id if with_photo else None,
        "mean_test_s": mean_s, "eta_s": eta_s,
        "log": read_log(path, last=LOG_ENTRIES),
        "damaged": [{"file": d.file, "reason": d.reason} for d in problems],
        "note": note,
    })




# -- the event stream -----------------------------------------------------------------------------------------

def _sse(kind: str, data, *, eid: str | None = None) -> str:
    text = data if isinstance(data, str) else json.dumps(data, allow_nan=False)
    return (f"id: {eid}\n" if eid else "") + f"event: {kind}\ndata: {text}\n\n"


class _Tail:
    """Reads the complete lines appended to the live file since the last read; notices a new run (the file
    truncated or replaced)."""

    def __init__(self, path: Path, resume: str):
        self.path = path
        self.fd = None
        self.ino = None
        self.offset = 0
        self.buf = b""
        self.run = None
        self._open()
        raw = self._read_all()
        self.run = _first_run(raw)
        rid, _, off = resume.partition(":")
        if self.run and rid == self.run and off.isdigit() and int(off) <= len(raw):
            self.offset = int(off)  # a reconnect of the same run: from where it left
        else:
            self.offset = _replay_from(raw)
        os.lseek(self.fd, self.offset, os.SEEK_SET)

    def _open(self) -> None:
        try:
            self.fd = os.open(self.path, os.O_RDONLY)
            self.ino = os.fstat(self.fd).st_ino
        except FileNotFoundError:
            self.fd = None

    def _read_all(self) -> bytes:
        if self.fd is None:
            return b""
        os.lseek(self.fd, 0, os.SEEK_SET)
        chunks = []
        while chunk := os.read(self.fd, 1 << 20):
            chunks.append(chunk)
        return b"".join(chunks)

    def close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None

    def read(self) -> tuple[bool, list[tuple[str, str, str]]]:
        """(a new run started, [(type, line, event id)])."""
        reset = False
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return False, []
        if self.fd is None or st.st_ino != self.ino or st.st_size < self.offset:
            self.close()
            self._open()
            self.offset, self.buf, reset = 0, b"", True
        if self.fd is None:
            return reset, []
        data = b""
        while chunk := os.read(self.fd, 1 << 20):
            data += chunk
        if not data:
            return reset, []
        self.buf += data
        *lines, self.buf = self.buf.split(b"\n")
        out = []
        for raw in lines:
            self.offset += len(raw) + 1
            try:
                line = json.loads(raw)
            except ValueError:
                continue
            if not isinstance(line, dict):
                continue
            if line.get("type") == "started":
                self.run = line.get("run")
            out.append((str(line.get("type")), raw.decode("utf-8"), f"{self.run}:{self.offset}"))
        return reset, out


def _first_run(raw: bytes) -> str | None:
    first = raw.split(b"\n", 1)[0]
    try:
        return json.loads(first).get("run")
    except (ValueError, AttributeError):
        return None


def _replay_from(raw: bytes) -> int:
    """The offset of the live file's last ``sample_started`` line (the test in flight, or the last one), or
    the end of the file."""
    key = b'{"type": "sample_started"'
    at = raw.rfind(b"\n" + key)
    if at >= 0:
        return at + 1
    if raw.startswith(key):
        return 0
    return raw.rfind(b"\n") + 1  # after the last complete line


async def _stream(store, name: str, path: Path, first: dict, resume: str):
    import dataset

    yield _sse("state", first)
    if not first["live"]:
        yield _sse("end", {"reason": "the campaign has no run in progress"})
        return
    tail = _Tail(live_path(path), resume)
    folder = dataset.tests_dir(path)
    last_beat = time.monotonic()
    writer_gone_at = None
    try:
        while True:
            reset, lines = tail.read()
            out = []
            if reset:
                out.append(_sse("reset", {"reason": "a new run started"}))
            ended = False
            for kind, text, eid in lines:
                out.append(_sse(kind, text, eid=eid))
                ended |= kind == "ended"
            if reset or any(kind in _STATE_LINES for kind, _, _ in lines):
                out.append(_sse("state", await run_in_threadpool(bench_state, store, name)))
            now = time.monotonic()
            if now - last_beat >= HEARTBEAT_S:
                last_beat = now
                active = await run_in_threadpool(dataset.writer_active, folder)
                writer_gone_at = None if active else (writer_gone_at or now)
                out.append(_sse("heartbeat", {"wall": time.time(), "writer_active": active}))
            if out:
                yield "".join(out)
            if ended or (writer_gone_at is not None and now - writer_gone_at >= END_GRACE_S):
                if not ended:
                    yield _sse("state", await run_in_threadpool(bench_state, store, name))
                yield _sse("end", {"reason": "the run ended" if ended else "the runner is gone"})
                return
            await asyncio.sleep(TAIL_S)
    finally:
        tail.close()


__all__ = ["ACTIONS", "ControlRequest", "bench_state", "register_bench"]
