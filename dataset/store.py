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
import fcntl
import json
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import h5py
import numpy as np
import pandas as pd

import recordkit

from dataset.atomic import TEMP_PREFIX, atomic_path, write_text_atomic
from dataset.errors import CampaignError, DamagedFileError
from dataset.integrity import describe_read_error, file_sha256, quarantine, quarantined_names, unreadable_datasets, writer_active
from dataset.record import TestEntry, read_test, string_column, write_test
from dataset.schema import (HDF5_LIBVER, METADATA_KEYS, PREFIX, SAMPLE_COLUMNS, SCHEMA_VERSION, SIM_COLUMNS,
                            SIM_TRUTH_KEYS)

log = logging.getLogger(__name__)

META_NAME = "campaign.json"
LOCK_NAME = ".lock"

#: How long a writer retries the campaign's lock before saying another process holds it, s.  A reader's
#: :func:`dataset.integrity.writer_active` probe holds a shared lock for microseconds; this keeps such a
#: probe from ever turning a writer away.
LOCK_RETRY_S = 1.0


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
                  if p.suffix == ".h5" and not p.name.startswith(TEMP_PREFIX) and p.is_file())


def index_metadata(path: str | Path, *, as_stored: bool = False) -> dict | None:
    """The campaign metadata the campaign file keeps, or None when it cannot be read.

    ``as_stored=False``: with the figures derived from the tests (``updated_at``, ``force_target_n``, ...).
    ``as_stored=True``: the copy of ``campaign.json`` itself (indexes written before that copy was kept
    give the derived one without ``updated_at``).
    """
    try:
        with h5py.File(path, "r") as f:
            attrs = f["entry"].attrs
            if as_stored and PREFIX + "campaign_json" in attrs:
                return json.loads(attrs[PREFIX + "campaign_json"])
            meta = json.loads(attrs[PREFIX + "metadata"])
    except (OSError, KeyError, ValueError, TypeError):
        return None
    if as_stored:
        meta.pop("updated_at", None)
    return meta


def read_meta_report(path: str | Path) -> tuple[dict, str]:
    """Campaign metadata and, when ``campaign.json`` is damaged, why (``""`` when it reads).

    A damaged ``campaign.json`` (truncated, not JSON) is replaced by the copy the campaign file keeps; with
    no readable copy either, :class:`CampaignError` says so.  A missing one means "not a campaign".
    """
    folder = tests_dir(path)
    meta_path = folder / META_NAME
    if not meta_path.is_file():
        copy = index_metadata(path, as_stored=True) if folder.is_dir() else None
        if copy is None:
            raise CampaignError(f"{path}: not a campaign (no {meta_path}); create one with "
                                "`bendlab campaign run` or `bendlab dataset import`")
        return copy, f"{meta_path} is missing"
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
        if not isinstance(meta, dict):
            raise ValueError("not a JSON object")
        return meta, ""
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError is a ValueError
        why = f"{meta_path} is damaged ({type(exc).__name__}: {exc})"
    copy = index_metadata(path, as_stored=True)
    if copy is None:
        raise CampaignError(f"{why}, and the campaign file {path} holds no readable copy of it; "
                            f"restore {META_NAME} from a backup") from None
    return copy, why


def read_meta(path: str | Path) -> dict:
    """Campaign metadata from ``campaign.json``, or from the index's copy (with a warning) if it is damaged."""
    meta, why = read_meta_report(path)
    if why:
        log.warning("%s; using the copy the campaign file keeps (`bendlab dataset check --repair` "
                    "restores it)", why)
    return meta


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


#: What the index records of each stored test file: (sha256 hex digest, size in bytes).
FileStamp = tuple[str, int]


def stamp_of(path: str | Path) -> FileStamp:
    """The (sha256, size) the index records of a test file."""
    return file_sha256(path), os.stat(path).st_size


def write_index(path: str | Path, meta: dict, entries: list[TestEntry],
                stamps: dict[str, FileStamp] | None = None) -> None:
    """Replace the campaign file at ``path`` with an index of ``entries`` (atomically).

    ``stamps`` maps a test file's name to its (sha256, size) as stored; a file missing from it is hashed
    now.  Every dataset carries the fletcher32 checksum (strings are fixed-length for that; see
    :func:`dataset.record.string_column`).
    """
    path = Path(path)
    folder = tests_dir(path)
    campaign_json = json.dumps(meta, sort_keys=True)  # as campaign.json holds it: the copy to restore from
    meta = _derived_meta(meta, entries)
    frame = samples_frame(entries, simulated=bool(meta.get("simulated")), order=meta.get("plan", ()))
    rows = sorted(entries, key=lambda e: (e.sample_id, e.attempt))
    stamps = dict(stamps or {})
    for e in rows:
        if e.file_name not in stamps:
            stamps[e.file_name] = stamp_of(folder / e.file_name)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w", libver=HDF5_LIBVER) as f:
            f.attrs[PREFIX + "kind"] = "campaign"
            f.attrs[PREFIX + "schema_version"] = SCHEMA_VERSION
            entry = f.create_group("entry")
            entry.attrs["NX_class"] = "NXentry"
            for key in METADATA_KEYS:
                value = meta.get(key)
                entry.attrs[PREFIX + key] = "" if value is None else value
            entry.attrs[PREFIX + "metadata"] = json.dumps(meta, sort_keys=True)
            entry.attrs[PREFIX + "campaign_json"] = campaign_json
            samples = entry.create_group("samples")
            samples.attrs["NX_class"] = "NXcollection"
            units = {name: unit for name, unit, _ in SAMPLE_COLUMNS + SIM_COLUMNS}
            for name in frame.columns:
                col = frame[name]
                if col.dtype == object:
                    string_column(samples, name, col.tolist(), units[name])
                else:
                    ds = samples.create_dataset(name, data=col.to_numpy(dtype=np.float64), fletcher32=True)
                    ds.attrs["units"] = units[name]
            tests = entry.create_group("tests")
            tests.attrs["NX_class"] = "NXcollection"
            for e in rows:
                tests[e.test_id] = h5py.ExternalLink(f"{folder.name}/{e.file_name}", "/entry")
            attempts = entry.create_group("attempts")
            attempts.attrs["NX_class"] = "NXcollection"
            for name, values in (("test_id", [e.test_id for e in rows]),
                                 ("sample_id", [e.sample_id for e in rows]),
                                 ("status", [e.status for e in rows]),
                                 ("reason", [e.reason for e in rows]),
                                 ("file", [e.file_name for e in rows]),
                                 ("sha256", [stamps[e.file_name][0] for e in rows])):
                string_column(attempts, name, values)
            for name, values, dtype, unit in (
                    ("attempt", [e.attempt for e in rows], np.int64, ""),
                    ("interrupted", [e.interrupted for e in rows], bool, ""),
                    ("size_bytes", [stamps[e.file_name][1] for e in rows], np.int64, "bytes")):
                ds = attempts.create_dataset(name, data=np.array(values, dtype=dtype), fletcher32=True)
                ds.attrs["units"] = unit


def text_values(raw) -> list[str]:
    """An HDF5 string dataset's values (bytes or str, as h5py returns them) as a list of str."""
    return [x.decode("utf-8") if isinstance(x, bytes) else str(x) for x in raw]


def index_stamps(path: str | Path) -> dict[str, FileStamp | None] | None:
    """Test files the campaign file lists, each with the (sha256, size) it recorded.

    None when the campaign file is missing or unreadable; a file's stamp is None in an index written
    before stamps were recorded.
    """
    try:
        with h5py.File(path, "r") as f:
            g = f["entry/attempts"]
            files = text_values(g["file"][()])
            if "sha256" in g and "size_bytes" in g:
                return dict(zip(files, zip(text_values(g["sha256"][()]), (int(n) for n in g["size_bytes"][()]))))
            return {name: None for name in files}
    except (OSError, KeyError, ValueError, TypeError):
        return None


def indexed_files(path: str | Path) -> list[str] | None:
    """File names the campaign file lists, or None when it is missing or unreadable."""
    stamps = index_stamps(path)
    return None if stamps is None else list(stamps)


def is_fresh(path: str | Path) -> bool:
    """True when the campaign file lists exactly the test files in the folder."""
    listed = indexed_files(path)
    return listed is not None and sorted(listed) == [p.name for p in test_files(tests_dir(path))]


@dataclass(frozen=True)
class ScanReport:
    """What :func:`scan_report` found: the readable tests, and the damaged files as (file name, reason)."""

    entries: list[TestEntry]
    damaged: list[tuple[str, str]]


def size_problem(p: Path, stamp: FileStamp | None) -> str:
    """Why test file ``p`` is not the size its index ``stamp`` recorded, or ``""`` (also without a stamp)."""
    if stamp is None:
        return ""
    size = p.stat().st_size
    if size != stamp[1]:
        return f"is {size} bytes, the index recorded {stamp[1]} when it was stored (truncated or replaced)"
    return ""


def scan_report(path: str | Path) -> ScanReport:
    """Read every finished test file of a campaign (scalars only), keeping apart those that are damaged.

    Damaged: does not read, or its size differs from what the index recorded.  This does not read the
    arrays nor hash the files (:func:`damaged_files` with ``verify=True`` does).
    """
    stamps = index_stamps(path) or {}
    entries: list[TestEntry] = []
    damaged: list[tuple[str, str]] = []
    for p in test_files(tests_dir(path)):
        try:
            e = read_test(p, arrays=False)
        except DamagedFileError as exc:
            damaged.append((p.name, exc.reason))
            continue
        why = size_problem(p, stamps.get(p.name))
        if why:
            damaged.append((p.name, why))
        else:
            entries.append(e)
    return ScanReport(entries, damaged)


def _warn_damaged(path, damaged: list[tuple[str, str]]) -> None:
    for name, why in damaged:
        log.warning("%s: test file %s is damaged (%s); left out; `bendlab dataset check --repair` moves it to "
                    "quarantine", path, name, why)


def scan(path: str | Path) -> list[TestEntry]:
    """Read every finished test file of a campaign (scalars only); damaged ones are left out with a warning."""
    report = scan_report(path)
    _warn_damaged(path, report.damaged)
    return report.entries


def verify_file(p: Path, stamp: FileStamp | None) -> str:
    """Why the test file ``p`` is damaged (``""`` if it is not): size and sha256 against the index's
    ``stamp``, then every dataset read in full (fletcher32).  Reads the whole file."""
    try:
        with h5py.File(p, "r") as f:
            bad = unreadable_datasets(f)
    except OSError as exc:
        return f"cannot be read ({describe_read_error(exc)})"
    if bad:
        return "cannot be read (" + "; ".join(f"dataset {name} {reason}" for name, reason in bad[:3]) + ")"
    why = size_problem(p, stamp)
    if why:
        return why
    if stamp is not None and file_sha256(p) != stamp[0]:
        return "its content differs from what the index recorded when it was stored (sha256 mismatch)"
    return ""


def damaged_files(path: str | Path, *, verify: bool = False) -> list[tuple[str, str]]:
    """The damaged test files of a campaign as (file name, reason), sorted by name.

    ``verify=False`` (fast, about a millisecond per test): files that do not read or whose size differs
    from the index's record.  ``verify=True`` (reads every byte): also files whose sha256 differs from the
    index's record or with a dataset that fails its fletcher32 checksum.
    """
    report = scan_report(_require(path))
    damaged = dict(report.damaged)
    if verify:
        stamps = index_stamps(path) or {}
        folder = tests_dir(path)
        for e in report.entries:
            why = verify_file(folder / e.file_name, stamps.get(e.file_name))
            if why:
                damaged[e.file_name] = why
    return sorted(damaged.items())


def rebuild_index(path: str | Path) -> None:
    """Rebuild the campaign file from its folder (what a writer does after each test)."""
    with CampaignWriter.open(path) as w:
        w.rebuild_index()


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
        try:
            self._open()
        except BaseException:
            self.close()
            raise

    def _open(self) -> None:
        self.meta, meta_damage = read_meta_report(self.path)
        for p in self.folder.iterdir():
            if p.name.startswith(TEMP_PREFIX):
                log.info("removing leftover of an interrupted write: %s", p)
                p.unlink()
        for p in self.path.parent.glob(f"{TEMP_PREFIX}*-{self.path.name}"):
            p.unlink()
        #: what was found damaged and moved to quarantine by this open: (file name, reason, new path)
        self.quarantined: list[tuple[str, str, Path]] = []
        #: why this open restored campaign.json from the index's copy ("" when it did not)
        self.restored_meta = meta_damage
        if meta_damage:
            # the index's copy is current (the index is rebuilt after every metadata change): restore it,
            # keeping the damaged file aside
            if (self.folder / META_NAME).exists():
                moved = quarantine(self.folder, META_NAME, meta_damage)
                self.quarantined.append((META_NAME, meta_damage, moved))
                log.warning("%s; restored it from the copy in %s (the damaged one is %s)", meta_damage, self.path,
                            moved)
            else:
                log.warning("%s; restored it from the copy in %s", meta_damage, self.path)
            write_text_atomic(self.folder / META_NAME, json.dumps(self.meta, indent=2, sort_keys=True))
        listed = index_stamps(self.path) or {}
        report = scan_report(self.path)
        # a damaged file cannot stay among the tests: it would be read as missing, its sample retested under
        # the same attempt number, and the index would lag forever
        for name, why in report.damaged:
            self._move_to_quarantine(name, why)
        self._entries = {e.file_name: e for e in report.entries}
        self._stamps: dict[str, FileStamp] = {}
        for name in self._entries:
            stamp = listed.get(name)
            # reuse what the index recorded at store time (hashing again would bless a changed file)
            self._stamps[name] = stamp if stamp is not None else stamp_of(self.folder / name)
        if report.damaged or not is_fresh(self.path) or any(v is None for v in listed.values()):
            self.rebuild_index()

    def _move_to_quarantine(self, name: str, why: str) -> None:
        moved = quarantine(self.folder, name, why)
        self.quarantined.append((name, why, moved))
        log.warning("%s: test file %s is damaged (%s); moved it to %s", self.path, name, why, moved)

    def _lock(self) -> None:
        fd = os.open(self.folder / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
        deadline = time.monotonic() + LOCK_RETRY_S
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() < deadline:  # maybe a reader's momentary probe (see LOCK_RETRY_S)
                    time.sleep(0.02)
                    continue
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
        if (folder / META_NAME).exists() or index_metadata(path) is not None:
            raise CampaignError(f"{path}: a campaign already exists here; resume it, or choose another --out")
        if path.exists():
            raise CampaignError(f"{path}: the file exists and is not a bendlab campaign; choose another --out "
                                "(nothing was changed)")
        folder.mkdir(parents=True, exist_ok=True)
        meta = {"material": material, "printer": printer, "operator": operator,
                "schema_version": SCHEMA_VERSION, "software_version": software_version or recordkit.software_version(),
                "created_at": created_at or recordkit.utc_now(), "force_target_n": force_target_n,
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

    def test_names(self) -> list[str]:
        """File names of the stored tests (``S07.1.h5``), sorted."""
        return sorted(self._entries)

    def quarantine_test(self, name: str, why: str) -> Path:
        """Take stored test file ``name`` out of the campaign: moved to quarantine with ``why``, never deleted.

        It leaves the writer's entries at once and the index at the next :meth:`rebuild_index` (or test
        stored); it is listed in :attr:`quarantined`.  Returns where the file went.
        """
        if name not in self._entries:
            raise CampaignError(f"{self.path}: no stored test file {name!r} to quarantine")
        del self._entries[name]
        self._stamps.pop(name, None)
        self._move_to_quarantine(name, why)
        return self.quarantined[-1][2]

    def next_attempt(self, sample_id: str) -> int:
        """The attempt number of the sample's next test: after every stored and every quarantined one, so
        a test id never names two different tests."""
        attempts = [e.attempt for e in self._entries.values() if e.sample_id == sample_id]
        attempts += [a for s, a in map(split_test_file, quarantined_names(self.folder)) if s == sample_id]
        return 1 + max(attempts, default=0)

    def add_test(self, entry: TestEntry) -> Path:
        """Store one test durably and update the index; returns the test file's path."""
        target = self.folder / entry.file_name
        if entry.file_name in self._entries or target.exists():
            raise CampaignError(f"{self.path}: test {entry.test_id} is already stored; "
                                f"use attempt {self.next_attempt(entry.sample_id)}")
        with atomic_path(target) as tmp:
            write_test(tmp, entry)
            stamp = stamp_of(tmp)  # hashed before it becomes a test, from the bytes just written and fsynced
        self._entries[entry.file_name] = read_test(target, arrays=False)
        self._stamps[entry.file_name] = stamp
        self.rebuild_index()
        return target

    def update_meta(self, **changes) -> None:
        """Change campaign metadata (operator, printer, ...) durably."""
        self.meta = {**self.meta, **changes}
        write_text_atomic(self.folder / META_NAME, json.dumps(self.meta, indent=2, sort_keys=True))
        self.rebuild_index()

    def rebuild_index(self) -> None:
        """Rewrite the campaign file (the index) from the stored tests and the metadata, atomically."""
        write_index(self.path, self.meta, self.entries(), self._stamps)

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


def split_test_file(name: str) -> tuple[str, int]:
    """``"S07.2.h5"`` (or a quarantined ``"S07.2.h5.3"``) -> ``("S07", 2)``; ``("", 0)`` for other names."""
    parts = name.split(".")
    if len(parts) >= 3 and parts[2] == "h5" and parts[1].isdigit():
        return parts[0], int(parts[1])
    return "", 0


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
    stamps = index_stamps(p)
    folder = tests_dir(p)
    if stamps is not None and sorted(stamps) == [f.name for f in test_files(folder)]:
        # the fast path: the index only.  Sizes are a free check (the folder is listed anyway) that catches a
        # truncated test file; the index's row stays what was recorded when the test was stored
        _warn_damaged(p, [(name, why) for name, stamp in stamps.items()
                          if (why := size_problem(folder / name, stamp))])
        try:
            return _read_samples(p, meta)
        except (OSError, KeyError, ValueError) as exc:
            log.warning("%s: the campaign file's samples table cannot be read (%s); reading the test files "
                        "(`bendlab dataset check --repair` rebuilds it)", p, exc)
    else:
        log.warning("%s", lag_message(p))
    return samples_frame(scan(p), simulated=bool(meta.get("simulated")), order=meta.get("plan", ()))


def _read_samples(p: Path, meta: dict) -> pd.DataFrame:
    with h5py.File(p, "r") as f:
        g = f["entry/samples"]
        cols = SAMPLE_COLUMNS + (SIM_COLUMNS if meta.get("simulated") else ())
        data = {}
        for name, _, kind in cols:
            raw = g[name][()]
            data[name] = (pd.Series(text_values(raw), dtype="object") if kind == "str"
                          else pd.Series(raw, dtype="float64"))
        return pd.DataFrame(data)


def lag_message(path: str | Path) -> str:
    """What to say when the campaign file does not list exactly the test files of its folder.

    While a writer holds the campaign's lock that is its normal state between storing a test and
    re-indexing: say the campaign is being written, not that it needs repair.
    """
    p = Path(path)
    if writer_active(tests_dir(p), LOCK_NAME):
        return (f"{p}: the campaign is being written (a writer holds its lock); reading the test files, "
                "the campaign file catches up after each test")
    if not p.exists():
        return f"{p}: the campaign file is missing; reading the test files (`bendlab dataset check --repair` rebuilds it)"
    return (f"{p}: the campaign file lags behind its test folder; reading the test files "
            "(run `bendlab dataset check --repair` to rebuild it)")


def load_metadata(path: str | Path) -> dict:
    """Campaign metadata (keys of :data:`dataset.schema.METADATA_KEYS`, plus ``plan`` and extras).

    From ``campaign.json``, or the copy the campaign file keeps (with a warning) when that is damaged.
    """
    p = _require(path)
    meta = read_meta(p)  # the truth; the index holds the figures derived from the tests
    if is_fresh(p):
        stored = index_metadata(p)
        if stored is not None:
            return {**meta, **{k: stored.get(k) for k in ("force_target_n", "free_length_mm", "updated_at")}}
    return _derived_meta(meta, scan(p))


def list_tests(path: str | Path) -> pd.DataFrame:
    """Every stored attempt: test_id, sample_id, attempt, status, reason, interrupted, started/finished.

    Damaged test files are left out, with a warning naming each (:func:`damaged_files` lists them).
    """
    entries = scan(_require(path))
    rows = [{"test_id": e.test_id, "sample_id": e.sample_id, "attempt": e.attempt, "status": e.status,
             "reason": e.reason, "interrupted": e.interrupted, "started_at": e.started_at,
             "finished_at": e.finished_at} for e in sorted(entries, key=lambda e: (e.sample_id, e.attempt))]
    return pd.DataFrame(rows, columns=["test_id", "sample_id", "attempt", "status", "reason", "interrupted",
                                       "started_at", "finished_at"])


def load_test(path: str | Path, test_id: str, *, arrays: bool = True) -> TestEntry:
    """One stored test by id (``"S07.1"``, or a sample id for the attempt that represents it).

    Raises
    ------
    KeyError
        No such test.
    DamagedFileError
        Its file is damaged (does not read, a checksum fails, or its size differs from the index's record);
        the message names the file.  Other tests of the campaign still load.
    """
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
    entry = read_test(target, arrays=arrays)
    why = size_problem(target, (index_stamps(p) or {}).get(target.name))
    if why:
        raise DamagedFileError(target.name, why)
    return entry
