"""What every record carries, made one way: the software version, a UTC time stamp, JSON-safe values.

A leaf package (it imports none of ours), so that the rig, the dataset, the vision and the design packages
record these the same way without importing the application layer (``bendlab``) or each other.
"""

from __future__ import annotations

import datetime as _dt
import functools
import math
from importlib.metadata import PackageNotFoundError, version

__all__ = ["package_version", "software_version", "utc_now", "json_safe"]

#: What an uninstalled source tree reports as its version (PEP 440: sorts before any release).
SOURCE_VERSION = "0.0.0+source"


@functools.cache
def package_version() -> str:
    """The installed bendlab distribution's version (``"0.1.0"``), or :data:`SOURCE_VERSION`."""
    try:
        return version("bendlab")
    except PackageNotFoundError:
        return SOURCE_VERSION


def software_version() -> str:
    """The software version as every record stores it: ``"bendlab 0.1.0"``.

    >>> software_version().startswith("bendlab ")
    True
    """
    return f"bendlab {package_version()}"


def utc_now(*, timespec: str = "seconds") -> str:
    """Now, in UTC, as ISO 8601 with the offset (``"2026-12-16T08:12:06+00:00"``).

    ``timespec`` as :meth:`datetime.datetime.isoformat`: ``"seconds"`` for files and campaigns,
    ``"milliseconds"`` for events within a test.
    """
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec=timespec)


def json_safe(obj):
    """A copy that strict JSON can hold: arrays and tuples to lists, numpy scalars to Python, NaN and
    infinities to None, keys to strings.  Other objects are returned as they are.

    >>> import numpy as np
    >>> json_safe({"a": np.array([1.0, np.nan]), 2: (np.float32(0.5), float("inf"))})
    {'a': [1.0, None], '2': [0.5, None]}
    """
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy arrays and scalars, without importing numpy here
        return json_safe(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
