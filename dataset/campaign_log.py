"""A campaign's log: what happened to the campaign besides its tests (the bench page's pause, resume and abort,
with when and from where), one JSON object per line in ``<campaign>.tests/log.jsonl``.

Append-only and written by more than one process: the runner while it holds the writer's lock, and the
data service, which never takes that lock (the runner holds it for the whole run).  So each append opens the
file ``O_APPEND``, takes an exclusive ``flock`` on the log file itself for the one write, and fsyncs: lines
never interleave and a line is durable when :func:`append_log` returns.  A crash mid-write can leave a last
line cut short; :func:`read_log` skips lines that do not parse, so the rest of the log stays readable.

The log sits in the tests folder beside ``campaign.json``, so it travels with the campaign; the test-file
readers only take ``*.h5`` there and ``check`` only flags ``.tmp-*`` leftovers, so older readers ignore it.

>>> import tempfile, dataset
>>> folder = Path(tempfile.mkdtemp())
>>> dataset.CampaignWriter.create(folder / "c.h5", material="m").close()
>>> _ = append_log(folder / "c.h5", "control_requested", action="pause", source={"address": "127.0.0.1"})
>>> [(e["event"], e["action"]) for e in read_log(folder / "c.h5")]
[('control_requested', 'pause')]
"""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path

import recordkit

from dataset.store import tests_dir as _tests_dir  # (a name pytest would take for a test)

LOG_NAME = "log.jsonl"


def log_path(campaign: str | Path) -> Path:
    """``x/tpu-a.h5`` -> ``x/tpu-a.tests/log.jsonl``."""
    return _tests_dir(campaign) / LOG_NAME


def append_log(campaign: str | Path, event: str, **fields) -> dict:
    """Append one entry ``{"time": <UTC, ms>, "event": event, **fields}`` to the campaign's log; returns it.

    ``fields`` must be JSON-able (they are made strict JSON with :func:`recordkit.json_safe`).  The campaign's
    tests folder must exist (the campaign was created).
    """
    entry = {"time": recordkit.utc_now(timespec="milliseconds"), "event": event, **recordkit.json_safe(fields)}
    line = (json.dumps(entry, sort_keys=False, allow_nan=False) + "\n").encode("utf-8")
    fd = os.open(log_path(campaign), os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        os.write(fd, line)
        os.fsync(fd)
    finally:
        os.close(fd)  # releases the lock
    return entry


def read_log(campaign: str | Path, *, last: int | None = None) -> list[dict]:
    """The campaign's log entries, oldest first (the ``last`` ones only when given); ``[]`` without a log.

    Lines that do not parse (a write cut short by a crash) are skipped.
    """
    try:
        raw = log_path(campaign).read_bytes()
    except FileNotFoundError:
        return []
    out = []
    for line in raw.splitlines():
        try:
            entry = json.loads(line)
        except ValueError:
            continue
        if isinstance(entry, dict):
            out.append(entry)
    return out[-last:] if last else out
