"""Campaign storage: one immutable HDF5 file per test, and the campaign file as an index rebuilt from them.

Why this design (see also docs/decisions/dataset-crash-safety.md): HDF5 keeps its metadata in the file
and a process killed in the middle of a write can leave a file that no longer opens.  So no file that
holds finished data is ever opened for writing again:

* ``campaigns/tpu-a.h5`` -- the campaign file the user names: metadata, the samples table (one dataset
  per column, with units) and an external link per test (``/entry/tests/<test_id>``), so HDFView or any
  HDF5 reader sees one campaign.  It is only ever *replaced*, never edited: rebuilt from the folder below
  into a temporary file, fsynced and renamed over the old one.
* ``campaigns/tpu-a.tests/`` -- the truth: ``campaign.json`` (metadata, written the same atomic way) and
  one ``<sample>.<attempt>.h5`` per test, written under a temporary name, fsynced, renamed into place.

A kill at any point leaves either the old or the new version of each file, plus maybe a ``.tmp-*``
leftover that readers ignore and the next writer deletes.  A test counts as *stored* when
:meth:`CampaignWriter.add_test` has returned: by then its file is durable and the index lists it.  A kill
between the test's rename and the index's rename leaves an index one test behind: readers notice (the
folder holds a test the index does not list) and read the folder instead; the next writer, or
``bendlab dataset check --repair``, rebuilds the index.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import fcntl
import json
import logging
import math
import os
from pathlib import Path
from typing import Iterable

import h5py
import numpy as np
import pandas as pd

from dataset.atomic import TEMP_PREFIX, atomic_path, write_text_atomic
from dataset.record import TestEntry, read_test, write_test
from dataset.schema import (METADATA_KEYS, PREFIX, SAMPLE_COLUMNS, SCHEMA_VERSION, SIM_COLUMNS,
                            SIM_TRUTH_KEYS)

log = logging.getLogger(__name__)

META_NAME = "campaign.json"
LOCK_NAME = ".lock"


class CampaignError(ValueError):
    """A campaign path that cannot be used (missing, not a campaign, locked by another writer)."""


def _utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def tests_dir(path: str | Path) -> Path:
    """The folder holding a campaign's test files: ``x/tpu-a.h5`` -> ``x/tpu-a.tests``."""
    p = Path(path)
    if p.suffix != ".h5":
        raise CampaignError(f"{p}: a campaign file name must end in .h5 (for example campaigns/tpu-a.h5)")
    return p.with_suffix(".tests")


def test_files(folder: Path) -> list[Path]:
    """The finished test files in ``folder`` (temporary leftovers excluded), sorted by name."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir()
                  if p.suffix == ".h5" and not p.name.startswith(TEMP_PREFIX))


def read_meta(path: str | Path) -> dict:
    folder = tests_dir(path)
    meta_path = folder / META_NAME
    if not meta_path.is_file():
        raise CampaignError(f"{path}: not a campaign (no {meta_path}); create one with "
                            "`bendlab campaign run` or `bendlab dataset import`")
    return json.loads(meta_path.read_text(encoding="utf-8"))


def choose_sample_entries(entries: Iterable[TestEntry]) -> dict[str, TestEntry]:
    """The attempt that represents each sample: its last ok attempt, else its last attempt."""
    best: dict[str, TestEntry] = {}
    for e in sorted(entries, key=lambda e: (e.sample_id, e.attempt)):
        cur = best.get(e.sample_id)
        if cur is None or e.status == "ok" or cur.status != "ok":
            best[e.sample_id] = e
    return best


def samples_frame(entries: Iterable[TestEntry], *, simulated: bool, order: Iterable[str] = ()) -> pd.DataFrame:
    """The samples table of :func:`dataset.load` built from test entries (one row per sample)."""
    chosen = choose_sample_entries(entries)
    rank = {sid: i for i, sid in enumerate(order)}
    ids = sorted(chosen, key=lambda s: (rank.get(s, len(rank)), s))
    columns = SAMPLE_COLUMNS + (SIM_COLUMNS if simulated else ())
    data: dict[str, list] = {name: [] for name, _, _ in columns}
    for sid in ids:
        e = chosen[sid]
        for name, _, kind in columns:
            if name == "photo_ref":
                value = f"{e.test_id}/photo" if e.photo_info else ""
            elif name in SIM_TRUTH_KEYS:
                value = (e.sim or {}).get(SIM_TRUTH_KEYS[name], math.nan)
            else:
                value = getattr(e, name)
            data[name].append(float(value) if kind == "float" else str(value))
    frame = pd.DataFrame({name: pd.Series(data[name], dtype="float64" if kind == "float" else "object")
                          for name, _, kind in columns})
    return frame


def _derived_meta(meta: dict, entries: list[TestEntry]) -> dict:
    out = dict(meta)
    ok = [e for e in entries if e.status == "ok"] or entries
    if out.get("force_target_n") is None and ok:
        out["force_target_n"] = ok[0].force_target_n
    if out.get("free_length_mm") is None and ok:
        out["free_length_mm"] = ok[0].free_length_mm
    stamps = [out.get("created_at", "")] + [e.finished_at for e in entries if e.finished_at]
    out["updated_at"] = max(stamps)
    return out


def write_index(path: str | Path, meta: dict, entries: list[TestEntry]) -> None:
    """Replace the campaign file at ``path`` with an index of ``entries`` (atomically)."""
    path = Path(path)
    folder = tests_dir(path)
    meta = _derived_meta(meta, entries)
    frame = samples_frame(entries, simulated=bool(meta.get("simulated")), order=meta.get("plan", ()))
    str_dt = h5py.string_dtype("utf-8")
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w", libver="latest") as f:
            f.attrs[PREFIX + "kind"] = "campaign"
            f.attrs[PREFIX + "schema_version"] = SCHEMA_VERSION
            entry = f.create_group("entry")
            entry.attrs["NX_class"] = "NXentry"
            for key in METADATA_KEYS:
                value = meta.get(key)
                entry.attrs[PREFIX + key] = "" if value is None else value
            entry.attrs[PREFIX + "metadata"] = json.dumps(meta, sort_keys=True)
            samples = entry.create_group("samples")
            samples.attrs["NX_class"] = "NXcollection"
            units = {name: unit for name, unit, _ in SAMPLE_COLUMNS + SIM_COLUMNS}
            for name in frame.columns:
                col = frame[name]
                if col.dtype == object:
                    ds = samples.create_dataset(name, data=np.array(col.tolist(), dtype=object), dtype=str_dt)
                else:
                    ds = samples.create_dataset(name, data=col.to_numpy(dtype=np.float64))
                ds.attrs["units"] = units[name]
            tests = entry.create_group("tests")
            tests.attrs["NX_class"] = "NXcollection"
            rows = sorted(entries, key=lambda e: (e.sample_id, e.attempt))
            for e in rows:
                tests[e.test_id] = h5py.ExternalLink(f"{folder.name}/{e.file_name}", "/entry")
            attempts = entry.create_group("attempts")
            attempts.attrs["NX_class"] = "NXcollection"
            for name, values in (("test_id", [e.test_id for e in rows]),
                                 ("sample_id", [e.sample_id for e in rows]),
                                 ("status", [e.status for e in rows]),
                                 ("reason", [e.reason for e in rows]),
                                 ("file", [e.file_name for e in rows])):
                ds = attempts.create_dataset(name, data=np.array(values, dtype=object), dtype=str_dt)
                ds.attrs["units"] = ""
            ds = attempts.create_dataset("attempt", data=np.array([e.attempt for e in rows], dtype=np.int64))
            ds.attrs["units"] = ""
            ds = attempts.create_dataset("interrupted", data=np.array([e.interrupted for e in rows], dtype=bool))
            ds.attrs["units"] = ""


def scan(path: str | Path) -> list[TestEntry]:
    """Read every finished test file of a campaign (scalars only)."""
    return [read_test(p, arrays=False) for p in test_files(tests_dir(path))]


def indexed_files(path: str | Path) -> list[str] | None:
    """File names the campaign file lists, or None when it is missing or unreadable."""
    try:
        with h5py.File(path, "r") as f:
            return [x.decode() if isinstance(x, bytes) else str(x) for x in f["entry/attempts/file"][()]]
    except (OSError, KeyError):
        return None


def is_fresh(path: str | Path) -> bool:
    """True when the campaign file lists exactly the test files in the folder."""
    listed = indexed_files(path)
    return listed is not None and sorted(listed) == [p.name for p in test_files(tests_dir(path))]


def rebuild_index(path: str | Path) -> None:
    """Rebuild the campaign file from its folder (what a writer does after each test)."""
    write_index(path, read_meta(path), scan(path))


class CampaignWriter:
    """The one writer of a campaign.  Context manager; holds an exclusive lock on the campaign folder.

    Create with :meth:`create`, reopen (resume) with :meth:`open`.  Each :meth:`add_test` is durable when it
    returns.  Opening removes leftovers of killed writes and rebuilds the index if it is stale.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.folder = tests_dir(self.path)
        self._lock_fd: int | None = None
        self._lock()
        self.meta = read_meta(self.path)
        for p in self.folder.iterdir():
            if p.name.startswith(TEMP_PREFIX):
                log.info("removing leftover of an interrupted write: %s", p)
                p.unlink()
        for p in self.path.parent.glob(f"{TEMP_PREFIX}*-{self.path.name}"):
            p.unlink()
        self._entries = {e.file_name: e for e in scan(self.path)}
        if not is_fresh(self.path):
            self._write_index()

    def _lock(self) -> None:
        fd = os.open(self.folder / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise CampaignError(f"{self.path}: another process is writing this campaign; "
                                "wait for it to finish or stop it first") from None
        self._lock_fd = fd

    @classmethod
    def create(cls, path: str | Path, *, material: str, printer: str = "", operator: str = "",
               simulated: bool = False, plan: Iterable[str] = (), force_target_n: float | None = None,
               free_length_mm: float | None = None, software_version: str = "",
               created_at: str | None = None, extra: dict | None = None) -> "CampaignWriter":
        """Create a new, empty campaign at ``path`` (a ``.h5`` name); refuses to overwrite one."""
        path = Path(path)
        folder = tests_dir(path)
        if path.exists() or (folder / META_NAME).exists():
            raise CampaignError(f"{path}: a campaign already exists here; resume it, or choose another --out")
        folder.mkdir(parents=True, exist_ok=True)
        meta = {"material": material, "printer": printer, "operator": operator,
                "schema_version": SCHEMA_VERSION, "software_version": software_version or _software_version(),
                "created_at": created_at or _utc_now(), "force_target_n": force_target_n,
                "free_length_mm": free_length_mm, "simulated": bool(simulated), "plan": list(plan),
                **(extra or {})}
        write_text_atomic(folder / META_NAME, json.dumps(meta, indent=2, sort_keys=True))
        return cls(path)

    @classmethod
    def open(cls, path: str | Path) -> "CampaignWriter":
        """Reopen an existing campaign to add tests (resume)."""
        return cls(path)

    def entries(self) -> list[TestEntry]:
        """Stored tests (scalars only), by sample then attempt."""
        return sorted(self._entries.values(), key=lambda e: (e.sample_id, e.attempt))

    def next_attempt(self, sample_id: str) -> int:
        return 1 + max((e.attempt for e in self._entries.values() if e.sample_id == sample_id), default=0)

    def add_test(self, entry: TestEntry) -> Path:
        """Store one test durably and update the index; returns the test file's path."""
        target = self.folder / entry.file_name
        if entry.file_name in self._entries or target.exists():
            raise CampaignError(f"{self.path}: test {entry.test_id} is already stored; "
                                f"use attempt {self.next_attempt(entry.sample_id)}")
        with atomic_path(target) as tmp:
            write_test(tmp, entry)
        self._entries[entry.file_name] = read_test(target, arrays=False)
        self._write_index()
        return target

    def update_meta(self, **changes) -> None:
        """Change campaign metadata (operator, printer, ...) durably."""
        self.meta = {**self.meta, **changes}
        write_text_atomic(self.folder / META_NAME, json.dumps(self.meta, indent=2, sort_keys=True))
        self._write_index()

    def _write_index(self) -> None:
        write_index(self.path, self.meta, self.entries())

    def close(self) -> None:
        if self._lock_fd is not None:
            with contextlib.suppress(OSError):
                fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> "CampaignWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _software_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"bendlab {version('bendlab')}"
    except PackageNotFoundError:
        return "bendlab (source tree)"


# ---- reading ---------------------------------------------------------------------------------------------

def _require(path: str | Path) -> Path:
    p = Path(path)
    tests_dir(p)
    if not p.is_file() and not (tests_dir(p) / META_NAME).is_file():
        raise CampaignError(f"{p}: no such campaign file")
    return p


def load(path: str | Path) -> pd.DataFrame:
    """The samples table of a campaign: one row per sample, columns as in docs/interfaces.md.

    Reads the campaign file; if it is missing or lags behind its test folder (a writer was killed
    between storing a test and re-indexing), builds the same table from the test files instead.

    Examples
    --------
    >>> import tempfile, pathlib, dataset
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with dataset.CampaignWriter.create(d / "c.h5", material="tpu-a") as w:
    ...     _ = w.add_test(dataset.TestEntry(sample_id="S01", attempt=1, status="ok", diameter_mm=10.0,
    ...                                      thickness_mm=2.0, length_mm=100.0, free_length_mm=80.0))
    >>> dataset.load(d / "c.h5")[["sample_id", "diameter_mm", "status"]]
      sample_id  diameter_mm status
    0       S01         10.0     ok
    """
    p = _require(path)
    meta = read_meta(p)
    if is_fresh(p):
        with h5py.File(p, "r") as f:
            g = f["entry/samples"]
            cols = SAMPLE_COLUMNS + (SIM_COLUMNS if meta.get("simulated") else ())
            data = {}
            for name, _, kind in cols:
                raw = g[name][()]
                data[name] = (pd.Series([x.decode() if isinstance(x, bytes) else str(x) for x in raw], dtype="object")
                              if kind == "str" else pd.Series(raw, dtype="float64"))
            return pd.DataFrame(data)
    log.warning("%s: the campaign file lags behind its test folder; reading the test files "
                "(run `bendlab dataset check --repair` to rebuild it)", p)
    return samples_frame(scan(p), simulated=bool(meta.get("simulated")), order=meta.get("plan", ()))


def load_metadata(path: str | Path) -> dict:
    """Campaign metadata (keys of :data:`dataset.schema.METADATA_KEYS`, plus ``plan`` and extras)."""
    p = _require(path)
    meta = read_meta(p)  # the truth; the index holds the figures derived from the tests
    if is_fresh(p):
        with h5py.File(p, "r") as f:
            stored = json.loads(f["entry"].attrs[PREFIX + "metadata"])
        return {**meta, **{k: stored.get(k) for k in ("force_target_n", "free_length_mm", "updated_at")}}
    return _derived_meta(meta, scan(p))


def list_tests(path: str | Path) -> pd.DataFrame:
    """Every stored attempt: test_id, sample_id, attempt, status, reason, interrupted, started/finished."""
    entries = scan(_require(path))
    rows = [{"test_id": e.test_id, "sample_id": e.sample_id, "attempt": e.attempt, "status": e.status,
             "reason": e.reason, "interrupted": e.interrupted, "started_at": e.started_at,
             "finished_at": e.finished_at} for e in sorted(entries, key=lambda e: (e.sample_id, e.attempt))]
    return pd.DataFrame(rows, columns=["test_id", "sample_id", "attempt", "status", "reason", "interrupted",
                                       "started_at", "finished_at"])


def load_test(path: str | Path, test_id: str, *, arrays: bool = True) -> TestEntry:
    """One stored test by id (``"S07.1"``, or a sample id for the attempt that represents it)."""
    p = _require(path)
    folder = tests_dir(p)
    target = folder / f"{test_id}.h5"
    if "." not in test_id:
        chosen = choose_sample_entries(scan(p)).get(test_id)
        if chosen is None:
            raise KeyError(f"{p}: no test of sample {test_id!r}")
        target = folder / chosen.file_name
    if target.parent != folder or not target.is_file():
        raise KeyError(f"{p}: no test {test_id!r}")
    return read_test(target, arrays=arrays)
