"""The campaign's live view and remote control, for the bench page (``/bench`` of ``bendlab serve --data``).

The runner (``bendlab campaign run``) and the service are different processes that share the data folder.
Two files beside the campaign ``x/c.h5`` carry what passes between them:

* ``x/c.live.jsonl``, written by the runner's :class:`LiveReporter` (a :class:`bendlab.campaign.CampaignReporter`):
  append-only JSON lines, each flushed as it is written, truncated when a new run starts.  Every line is an
  object whose first key is ``type``:

  - ``started``: ``run`` (an id), ``time`` (UTC), ``wall`` (epoch s), ``pid``, ``total`` and ``done``
    (samples), ``max_attempts``, ``hold`` (``target_n``, ``band_n``: the band the filtered force must stay
    in; null without a rig config), ``control_period_s``;
  - ``sample_started``: ``test_id``, ``sample_id``, ``attempt``, ``diameter_mm``, ``thickness_mm``,
    ``length_mm``, ``hold``, ``wall``;
  - ``points``: what the procedure recorded since the last line, batched every :data:`BATCH_S`:
    ``test_id``, ``t`` (s since the test started, wall clock), ``force_n`` (the *filtered* force the
    procedure controls on and reports to its progress callback), ``position_mm`` (vise, motor side),
    ``phase`` (names), ``wall`` and ``t_flush`` (when the line was written: epoch s, and s since the test
    started; point ``i`` was taken at ``wall - (t_flush - t[i])``, for the latency);
  - ``sample_finished``: ``test_id``, ``status``, ``reason``, ``interrupted``, ``done``, results, ``events``
    (the procedure's last ones, ``[t_s, text]``: after an abort, where the vise retracted to), ``wall``;
  - ``control``: an action read from the control file (``action``, ``seq``, ``source``, ``requested_at``,
    ``effect``: "now" or "between tests");
  - ``paused`` / ``resumed`` (the runner waits between tests, or goes on), ``aborted`` (the ``stop`` event
    was set: the test in flight aborts and the vise retracts, as on Ctrl-C);
  - ``ended``: the run is over (``summary`` when the runner gave one).

* ``x/c.control.json``, written by the service (:func:`request_control`) atomically:
  ``{"seq", "action", "time", "source", "recent": [the last actions, each with its seq]}``.  The runner's
  :class:`ControlChannel` stats it (mtime and size: cheap) at most every :data:`POLL_S`, between control
  periods, and applies every action with a ``seq`` above the last it saw, in order: ``abort`` sets the run's
  ``stop`` event (exactly what Ctrl-C does: the test in flight is stored as interrupted, the vise retracts,
  the run ends resumable); ``pause`` takes effect between tests (the runner waits in ``sample_started``,
  before the next tube is loaded or asked for, until ``resume`` or ``abort``).  Actions older than the run
  are ignored (the channel starts at the file's ``seq`` when the run starts).

Both sides record every control action in the campaign's log (:mod:`dataset.campaign_log`): the service
when it is asked (time, source), the runner when it applies it.

>>> import tempfile, threading, dataset
>>> out = Path(tempfile.mkdtemp()) / "c.h5"
>>> dataset.CampaignWriter.create(out, material="m", plan=["S01"]).close()
>>> stop = threading.Event()
>>> live, close = live_run_context(out, stop)
>>> live.started(total=1, done=0)
>>> live.sample_started(dataset.PlannedSample("S01", "m", 10.0, 2.0, 100.0), 1)
>>> _ = request_control(out, "abort", source={"address": "127.0.0.1", "token": False})
>>> time.sleep(BATCH_S)
>>> live.phase("approach_fast", 0.0, 1.5)
>>> stop.is_set()
True
>>> close()
>>> [line["type"] for line in read_live(out)]
['started', 'sample_started', 'points', 'control', 'aborted', 'ended']
"""

from __future__ import annotations

import json
import math
import os
import secrets
import threading
import time
from pathlib import Path
from typing import Callable, Iterable

import recordkit

#: Trace points are written in batches this often, s (wall): 20 lines per second, above the page's 10 Hz.
BATCH_S = 0.05
#: The control file is looked at no more often than this, s (wall).
POLL_S = 0.05
#: While paused, the runner looks at the control file this often, s.
PAUSE_POLL_S = 0.05
#: The control file keeps this many recent actions (two clicks between two polls are both applied).
RECENT_ACTIONS = 16
ACTIONS = ("pause", "resume", "abort")
#: The procedure's last events a ``sample_finished`` line carries ("abort: ...", "retracted to 0.000 mm").
LAST_EVENTS = 4


def live_path(campaign: str | Path) -> Path:
    """``x/c.h5`` -> ``x/c.live.jsonl``."""
    p = Path(campaign)
    return p.with_name(p.stem + ".live.jsonl")


def control_path(campaign: str | Path) -> Path:
    """``x/c.h5`` -> ``x/c.control.json``."""
    p = Path(campaign)
    return p.with_name(p.stem + ".control.json")


def read_live(campaign: str | Path, *, points: bool = True) -> list[dict]:
    """The lines of the campaign's live file (``[]`` without one); ``points=False`` leaves the trace
    batches out without parsing them.  A last line cut short is skipped."""
    try:
        raw = live_path(campaign).read_bytes()
    except FileNotFoundError:
        return []
    out = []
    for line in raw.splitlines():
        if not points and line.startswith(b'{"type": "points"'):
            continue
        try:
            out.append(json.loads(line))
        except ValueError:
            continue
    return out


class TeeReporter:
    """A CampaignReporter that passes every call on to each of ``reporters``, in order."""

    def __init__(self, *reporters):
        self.reporters = [r for r in reporters if r is not None]

    def started(self, *, total: int, done: int) -> None:
        for r in self.reporters:
            r.started(total=total, done=done)

    def sample_started(self, sample, attempt: int) -> None:
        for r in self.reporters:
            r.sample_started(sample, attempt)

    def phase(self, phase: str, force_n: float, position_mm: float) -> None:
        for r in self.reporters:
            r.phase(phase, force_n, position_mm)

    def sample_finished(self, entry, *, done: bool) -> None:
        for r in self.reporters:
            r.sample_finished(entry, done=done)


# -- the control file ----------------------------------------------------------------------------------------

def _read_control(path: Path) -> dict | None:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (FileNotFoundError, ValueError, UnicodeDecodeError):
        return None
    return doc if isinstance(doc, dict) else None


_request_lock = threading.Lock()


def request_control(campaign: str | Path, action: str, *, source: dict) -> dict:
    """Ask the campaign's runner for ``action`` ("pause", "resume" or "abort"): write the control file
    atomically with the next ``seq``; returns the action as written (``seq``, ``action``, ``time``,
    ``source``).  The caller logs it in the campaign's log."""
    from dataset.atomic import write_text_atomic

    if action not in ACTIONS:
        raise ValueError(f"action {action!r}: use pause, resume or abort")
    path = control_path(campaign)
    with _request_lock:  # one service process: its requests get distinct seqs
        doc = _read_control(path) or {}
        seq = int(doc.get("seq", 0)) + 1
        item = {"seq": seq, "action": action, "time": recordkit.utc_now(timespec="milliseconds"),
                "source": recordkit.json_safe(source)}
        recent = [a for a in doc.get("recent", []) if isinstance(a, dict)][-(RECENT_ACTIONS - 1):] + [item]
        write_text_atomic(path, json.dumps({**item, "recent": recent}))
    return item


class ControlChannel:
    """The runner's side of the control file: :meth:`poll` returns the actions written since the last poll.

    Cheap when nothing changed (one ``stat``).  Starts after whatever the file held when it was made, so an
    action left from an earlier run is never applied.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._stamp = self._stat()
        doc = _read_control(self.path) or {}
        self.seq = int(doc.get("seq", 0))

    def _stat(self):
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return None
        return st.st_mtime_ns, st.st_size, st.st_ino

    def poll(self) -> list[dict]:
        stamp = self._stat()
        if stamp == self._stamp:
            return []
        self._stamp = stamp
        doc = _read_control(self.path)
        if doc is None:
            return []
        new = [a for a in doc.get("recent", [doc]) if isinstance(a, dict) and int(a.get("seq", 0)) > self.seq
               and a.get("action") in ACTIONS]
        new.sort(key=lambda a: int(a["seq"]))
        if new:
            self.seq = int(new[-1]["seq"])
        return new


# -- the runner's side -----------------------------------------------------------------------------------------

def finite_or_none(x) -> float | None:
    """``x`` as a float when it is a finite number, else None (JSON has no NaN; the page shows a gap)."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


class LiveReporter:
    """A CampaignReporter that writes the live file and applies the bench page's control actions.

    Parameters
    ----------
    campaign : path of the campaign file (``.h5``)
    stop : threading.Event
        The run's stop event (the one Ctrl-C sets): ``abort`` sets it.
    hold : dict, optional
        ``{"target_n", "band_n"}``: the hold band drawn on the force trace.
    max_attempts : int, optional
        The run's ``--max-attempts`` (the page counts a sample left failed after that many failures).
    control_period_s : float, optional
    notice : callable (str), optional
        Told what the bench page asked for ("paused from the bench page (127.0.0.1)"), for the console.
    """

    def __init__(self, campaign: str | Path, *, stop: threading.Event, hold: dict | None = None,
                 max_attempts: int | None = None, control_period_s: float | None = None,
                 notice: Callable[[str], None] | None = None):
        self.campaign = Path(campaign)
        self.stop = stop
        self.hold = hold
        self.max_attempts = max_attempts
        self.control_period_s = control_period_s
        self.notice = notice
        self.control = ControlChannel(control_path(campaign))
        self._file = None
        self._test_id = None
        self._t0 = 0.0
        self._batch: dict[str, list] = self._empty()
        self._last_flush = self._last_poll = 0.0
        self.paused = False
        self.pause_requested = False

    @staticmethod
    def _empty() -> dict[str, list]:
        return {"t": [], "force_n": [], "position_mm": [], "phase": []}

    # -- writing ------------------------------------------------------------------------------------------
    def _write(self, kind: str, **fields) -> None:
        if self._file is None:
            return
        line = json.dumps({"type": kind, **recordkit.json_safe(fields)}, allow_nan=False)
        self._file.write(line + "\n")
        self._file.flush()

    def _flush_points(self) -> None:
        if self._batch["t"]:
            self._write("points", test_id=self._test_id, wall=time.time(),
                        t_flush=round(time.monotonic() - self._t0, 4), **self._batch)
            self._batch = self._empty()
        self._last_flush = time.monotonic()

    # -- control ------------------------------------------------------------------------------------------
    def _log(self, event: str, **fields) -> None:
        from dataset.campaign_log import append_log

        try:
            append_log(self.campaign, event, **fields)
        except OSError as exc:  # the log is a record, not a reason to stop a run
            self._write("log_failed", error=str(exc))

    def _say(self, text: str) -> None:
        if self.notice is not None:
            self.notice(text)

    def _poll(self, *, between_tests: bool) -> None:
        self._last_poll = time.monotonic()
        for action in self.control.poll():
            self._apply(action, between_tests=between_tests)

    def _apply(self, action: dict, *, between_tests: bool) -> None:
        kind, source = action["action"], action.get("source") or {}
        where = source.get("address", "?")
        effect = "now" if kind != "pause" else ("before the next test" if between_tests else "after this test")
        self._write("control", action=kind, seq=action.get("seq"), source=source,
                    requested_at=action.get("time"), effect=effect, test_id=self._test_id)
        self._log("control_applied", action=kind, seq=action.get("seq"), source=source,
                  requested_at=action.get("time"), test_id=self._test_id, effect=effect)
        if kind == "abort":
            self.paused = self.pause_requested = False
            if not self.stop.is_set():
                self.stop.set()
                self._write("aborted", test_id=self._test_id, source=source)
                self._say(f"abort from the bench page ({where}): aborting the test in flight")
        elif kind == "pause":
            if not self.pause_requested:
                self.pause_requested = True
                self._say(f"pause from the bench page ({where}): the run waits after this test")
        elif kind == "resume":
            was = self.pause_requested
            self.paused = self.pause_requested = False
            if was:
                self._write("resumed", source=source)
                self._say(f"resumed from the bench page ({where})")

    def _wait_while_paused(self) -> None:
        """Between tests: wait while a pause is asked for, until resume or abort."""
        self._poll(between_tests=True)
        if not self.pause_requested or self.stop.is_set():
            return
        self.paused = True
        self._write("paused", after=self._test_id)
        while self.pause_requested and not self.stop.is_set():
            time.sleep(PAUSE_POLL_S)
            self._poll(between_tests=True)
        self.paused = False

    # -- the CampaignReporter protocol ---------------------------------------------------------------------
    def started(self, *, total: int, done: int) -> None:
        if self._file is None:
            self._file = open(live_path(self.campaign), "w", encoding="utf-8")  # a new run: truncated
        self._write("started", run=secrets.token_hex(6), time=recordkit.utc_now(timespec="milliseconds"),
                    wall=time.time(), pid=os.getpid(), total=total, done=done, max_attempts=self.max_attempts,
                    hold=self.hold, control_period_s=self.control_period_s)
        self._poll(between_tests=True)

    def sample_started(self, sample, attempt: int) -> None:
        self._wait_while_paused()
        if self.stop.is_set():  # aborted while paused: the campaign stops before the tube is touched
            return
        self._test_id = f"{sample.sample_id}.{attempt}"
        self._t0 = time.monotonic()
        self._batch = self._empty()
        self._last_flush = self._t0
        self._write("sample_started", test_id=self._test_id, sample_id=sample.sample_id, attempt=attempt,
                    diameter_mm=sample.diameter_mm, thickness_mm=sample.thickness_mm, length_mm=sample.length_mm,
                    hold=self.hold, wall=time.time())

    def phase(self, phase: str, force_n: float, position_mm: float) -> None:
        now = time.monotonic()
        b = self._batch
        b["t"].append(round(now - self._t0, 4))
        b["force_n"].append(finite_or_none(force_n))
        b["position_mm"].append(finite_or_none(position_mm))
        b["phase"].append(phase)
        if now - self._last_flush >= BATCH_S:
            self._flush_points()
        if now - self._last_poll >= POLL_S:
            self._poll(between_tests=False)

    def sample_finished(self, entry, *, done: bool) -> None:
        self._flush_points()
        self._write("sample_finished", test_id=entry.test_id, sample_id=entry.sample_id, attempt=entry.attempt,
                    status=entry.status, reason=entry.reason, interrupted=bool(entry.interrupted), done=done,
                    force_n=finite_or_none(entry.force_n), deflection_mm=finite_or_none(entry.deflection_mm),
                    phi_rad=finite_or_none(entry.phi_rad), metric_per_mm=finite_or_none(entry.metric_per_mm),
                    has_photo=entry.photo is not None or bool(entry.photo_info),
                    events=list((entry.notes or {}).get("events", []))[-LAST_EVENTS:], wall=time.time())
        self._poll(between_tests=True)

    def close(self, summary=None) -> None:
        """The run is over: flush, write ``ended`` (with ``summary``, a CampaignSummary or dict) and close."""
        if self._file is None:
            return
        self._flush_points()
        if summary is not None and hasattr(summary, "to_json_dict"):
            summary = summary.to_json_dict()
        self._write("ended", time=recordkit.utc_now(timespec="milliseconds"), wall=time.time(), summary=summary)
        self._file.close()
        self._file = None


def hold_band(rig_config) -> dict | None:
    """``{"target_n", "band_n"}`` of a rig config: the band the filtered force must stay in during the hold."""
    if rig_config is None:
        return None
    target = float(rig_config.procedure.force_target_n)
    return {"target_n": target, "band_n": float(rig_config.hold.band_frac) * target}


def live_run_context(out: str | Path, stop: threading.Event, *, rig_config=None, max_attempts: int | None = None,
                     notice: Callable[[str], None] | None = None):
    """The bench page's wiring of a run: ``(reporter, closer)``.

    Give ``reporter`` to :func:`bendlab.campaign.run_campaign` (beside the console's: :class:`TeeReporter`)
    with the same ``stop`` event Ctrl-C sets; call ``closer(summary=None)`` when the run is over, whatever
    its end.  The live file is created when the run starts (``reporter.started``), not before: a run refused
    before it starts leaves nothing beside the campaign.
    """
    reporter = LiveReporter(out, stop=stop, hold=hold_band(rig_config), max_attempts=max_attempts,
                            control_period_s=None if rig_config is None else rig_config.procedure.control_period_s,
                            notice=notice)

    def closer(summary=None) -> None:
        reporter.close(summary)

    return reporter, closer


def unless_stopped(insert: Callable | None, stop: threading.Event):
    """``insert`` (the operator's "insert the tube" prompt of a real rig) that first refuses, as the operator's
    abort, when ``stop`` is set: an abort from the bench page while the run was paused (or Ctrl-C between
    tests) ends the run before anyone is asked for the next tube."""
    if insert is None:
        return None

    def guarded(sample):
        from bendlab.campaign import OperatorAbort

        if stop.is_set():
            raise OperatorAbort("stopped (Ctrl-C or the bench page's Abort) before the tube was asked for")
        return insert(sample)

    return guarded


def durations_s(lines: Iterable[dict]) -> list[float]:
    """Wall durations of the attempts a live file saw start and finish, s (for the ETA)."""
    out, started = [], {}
    for line in lines:
        if line.get("type") == "sample_started":
            started[line.get("test_id")] = line.get("wall")
        elif line.get("type") == "sample_finished" and started.get(line.get("test_id")) is not None:
            out.append(float(line["wall"]) - float(started[line["test_id"]]))
    return out
