"""Crash-safe file replacement: write to a temporary name, fsync, rename over the target, fsync the folder.

POSIX ``rename`` within one file system is atomic: a reader (or a process started after a crash) sees
either the old file or the new one, never a half-written one.  ``fsync`` of the file before the rename
and of the folder after it makes the new content durable across power loss, not just process death.
Temporary files carry :data:`TEMP_PREFIX` so that ``check`` and the writer can recognise (and the writer
remove) the leftovers of a killed write.
"""

from __future__ import annotations

import contextlib
import os
import uuid
from pathlib import Path
from typing import Iterator

#: Leftovers of interrupted writes start with this; they are never part of a campaign.
TEMP_PREFIX = ".tmp-"


def fsync_dir(path: str | Path) -> None:
    """Flush a folder's entries (renames, creations) to disk."""
    fd = os.open(str(path), os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_file(path: str | Path) -> None:
    """Flush a closed file's content to disk."""
    fd = os.open(str(path), os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; on a clean exit, make it ``target`` atomically.

    The caller writes and *closes* the file at the yielded path inside the ``with`` block.  On an
    exception the temporary file is removed and ``target`` is left as it was.
    """
    target = Path(target)
    tmp = target.with_name(f"{TEMP_PREFIX}{uuid.uuid4().hex[:12]}-{target.name}")
    try:
        yield tmp
        fsync_file(tmp)
        os.replace(tmp, target)
        fsync_dir(target.parent)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def write_text_atomic(target: str | Path, text: str) -> None:
    """Replace ``target`` with ``text`` (UTF-8) atomically and durably."""
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8")
