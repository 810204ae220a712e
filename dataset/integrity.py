"""Integrity of stored files: content hashes, HDF5 checksums, the writer's lock probe and quarantine.

Three layers guard a test file against silent change (see docs/decisions/dataset-crash-safety.md):

* every non-scalar HDF5 dataset is written with the fletcher32 checksum filter, so a flipped byte in a
  trace, the photo or a vision array fails the read instead of returning a wrong number;
* the index records each test file's size and sha256 when it is stored, which also covers what fletcher32
  cannot (scalar datasets such as ``results/force_n`` cannot be chunked, hence carry no checksum, and
  attributes never do);
* ``check`` compares the index's samples table with the test files value by value.

A damaged file is never deleted: :func:`quarantine` moves it to ``<campaign>.tests/quarantine/`` with a
note saying why and when.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
from pathlib import Path

import h5py

from recordkit import utc_now

from dataset.atomic import fsync_dir, write_text_atomic

#: Folder (inside a campaign's test folder) that damaged files are moved to.
QUARANTINE_NAME = "quarantine"


def file_sha256(path: str | Path) -> str:
    """The sha256 of a file's bytes, as 64 hex digits (reads it in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def unreadable_datasets(f: h5py.File | h5py.Group) -> list[tuple[str, str]]:
    """Every dataset under ``f`` read in full: (name, reason) of those that fail (fletcher32, gzip, ...).

    External links are not followed (``visititems`` visits hard links only), so checking a campaign's
    index does not read its test files.
    """
    bad: list[tuple[str, str]] = []

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset):
            try:
                obj[()]
            except Exception as exc:  # noqa: BLE001 -- any failure to read is the finding
                bad.append((name, describe_read_error(exc)))

    f.visititems(visit)
    return bad


def describe_read_error(exc: BaseException) -> str:
    """A short reason for an HDF5 read failure (a checksum failure said in words)."""
    text = str(exc)
    if "filter returned failure" in text or "Fletcher32" in text or "checksum" in text.lower():
        return "fails its checksum (the bytes changed after it was written)"
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def writer_active(folder: str | Path, lock_name: str = ".lock") -> bool:
    """True while a :class:`dataset.store.CampaignWriter` holds the campaign's lock.

    A non-blocking shared ``flock`` probe on the lock file; the file is never created here (no lock file:
    no writer has ever run, so none is running).  The probe holds the shared lock for microseconds; the
    writer retries its exclusive lock briefly so that a reader's probe never turns a writer away.
    """
    try:
        fd = os.open(Path(folder) / lock_name, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError as exc:
        return exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES)
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def quarantine(folder: str | Path, file: str | Path, reason: str) -> Path:
    """Move ``file`` (a name in ``folder`` or a path) to ``folder/quarantine/`` with a note; return the new path.

    The note ``<name>.why.json`` says why, when and where the file was.  A name already in quarantine gets a
    ``.2``, ``.3``, ... suffix: nothing in quarantine is ever overwritten.
    """
    folder = Path(folder)
    src = Path(file) if Path(file).is_absolute() else folder / file
    qdir = folder / QUARANTINE_NAME
    qdir.mkdir(exist_ok=True)
    dest = qdir / src.name
    n = 1
    while dest.exists():
        n += 1
        dest = qdir / f"{src.name}.{n}"
    os.replace(src, dest)  # same file system: atomic, and the bytes are kept as they are
    note = {"file": src.name, "moved_from": str(src), "reason": reason,
            "quarantined_at": utc_now()}
    write_text_atomic(dest.with_name(dest.name + ".why.json"), json.dumps(note, indent=2))
    fsync_dir(folder)
    return dest


def quarantined_names(folder: str | Path) -> list[str]:
    """Names of the files in a campaign's quarantine (notes excluded), sorted."""
    qdir = Path(folder) / QUARANTINE_NAME
    if not qdir.is_dir():
        return []
    return sorted(p.name for p in qdir.iterdir() if not p.name.endswith(".why.json"))
