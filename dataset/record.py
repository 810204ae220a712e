"""One test (one attempt at one sample) as stored: a plain dataclass and its HDF5 file.

Each attempt lives in its own HDF5 file, written once and never modified (see :mod:`dataset.store` for
why).  Layout, NeXus-flavoured (``NX_class`` on groups, ``units`` on every dataset)::

    /entry                 NXentry      attrs: bendlab_sample_id, bendlab_attempt, bendlab_status, ...
      sample               NXsample     diameter_mm, thickness_mm, length_mm, free_length_mm
      results              NXcollection force_target_n, force_n (hold mean), hold_max_error_n,
                                        hold_duration_s, deflection_mm, phi_rad, arc_length_mm, metric_per_mm
      traces               NXdata       time_s, force_n, position_mm, phase (int codes; attr phase_names)
      photo                NXdata       data (1, H, W[, 3]) raw integers, one frame per chunk, gzip
      vision               NXprocess    centerline_mm (N, 2) and the rest of the measurement
      config               NXnote       data: the resolved rig config as JSON; attr bendlab_config_hash
      sim                  NXcollection the simulator's truth (simulated rigs only)
      notes                NXnote       data: free-form notes as JSON (extra import columns, operator notes)

Every non-scalar dataset carries the fletcher32 checksum filter (so it is chunked); scalars cannot be
chunked and carry none: the index's sha256 of the whole file covers them (see :mod:`dataset.integrity`).
Files are written in the HDF5 1.8-1.10 format (:data:`dataset.schema.HDF5_LIBVER`) so that the HDF5 tools
labs have (h5dump, h5ls, HDFView of HDF5 1.10-1.14) read them.

This module knows nothing about the rig or vision: it stores plain arrays, numbers and dicts.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from dataset.errors import DamagedFileError
from dataset.integrity import describe_read_error, unreadable_datasets
from dataset.schema import HDF5_LIBVER, PREFIX, SCHEMA_VERSION, STATUSES, TRACE_UNITS

#: A sample id is also part of a file name and a URL: letters, digits, ``_`` and ``-`` only.
SAMPLE_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")

_UNIT_SUFFIXES = (("mm_per_px", "mm/px"), ("_per_mm", "1/mm"), ("_mm", "mm"), ("_rad", "rad"), ("_deg", "deg"), ("_px", "px"),
                  ("_n", "N"), ("_s", "s"), ("_mpa", "MPa"), ("_nmm2", "N mm^2"), ("_mm4", "mm^4"))


def unit_from_name(name: str) -> str:
    """The unit a name announces by its suffix (``""`` for none).

    >>> unit_from_name("centerline_mm"), unit_from_name("metric_per_mm"), unit_from_name("mm_per_px")
    ('mm', '1/mm', 'mm/px')
    >>> unit_from_name("edge_contrast")
    ''
    """
    for suffix, unit in _UNIT_SUFFIXES:
        if name.endswith(suffix):
            return unit
    return ""


def check_sample_id(sample_id: str) -> str:
    """Return ``sample_id`` if usable as a file name and URL part, else raise ValueError saying why."""
    if not isinstance(sample_id, str) or not SAMPLE_ID_RE.match(sample_id):
        raise ValueError(f"sample id {sample_id!r} is not usable: use 1-64 letters, digits, '_' or '-', "
                         "starting with a letter or digit (for example S07)")
    return sample_id


@dataclass(frozen=True)
class TestEntry:
    """One attempt at testing one sample, as stored.

    Attributes
    ----------
    sample_id, attempt : str, int
        Which sample and which attempt (1, 2, ...); ``test_id`` is ``"{sample_id}.{attempt}"``.
    status, reason : str
        One of :data:`dataset.schema.STATUSES` and why (empty for ok).
    interrupted : bool
        The operator stopped the campaign during this attempt (Ctrl-C): a resume redoes it, and it does
        not count as a failure of the sample.
    diameter_mm, thickness_mm, length_mm, free_length_mm : float, mm
        The specimen as planned / clamped.
    force_target_n, force_n, hold_max_error_n : float, N
        Target force, mean force over the hold, worst deviation during the hold.
    hold_duration_s : float, s
    deflection_mm : float, mm
        Vertical travel of the vise from first contact to the hold (the caliper reading of the paper).
    phi_rad : float, rad
        Tip slope angle (from the photo).
    arc_length_mm : float, mm
        Arc length of the bent part.
    metric_per_mm : float, 1/mm
        Bending metric M = phi / s (paper Eq. 4).
    started_at, finished_at : str
        ISO 8601 UTC.
    traces : dict of str to (N,) arrays
        ``time_s`` (s), ``force_n`` (N), ``position_mm`` (mm), ``phase`` (int codes), equal lengths.
    phase_names : tuple of str
        Names of the phase codes, index = code.
    photo : (H, W) or (H, W, 3) uint8/uint16 array or None
        The raw photo.
    photo_info : dict
        ``mm_per_px``, ``taken_at``, ``source`` of the photo.
    vision : dict or None
        The measurement: arrays (``centerline_mm`` (N, 2), ...) and scalars, names carrying their units.
    config : dict or None
        Resolved rig config; ``config_hash`` its fingerprint.
    sim : dict or None
        The simulator's truth (numbers only).
    notes : dict
        Free-form string notes.
    retries : int
        Retries the rig made inside the test (re-approach after losing contact, ...).
    """

    __test__ = False  # not a pytest test class, despite the name

    sample_id: str
    attempt: int
    status: str
    diameter_mm: float
    thickness_mm: float
    length_mm: float
    free_length_mm: float
    reason: str = ""
    interrupted: bool = False
    force_target_n: float = math.nan
    force_n: float = math.nan
    hold_max_error_n: float = math.nan
    hold_duration_s: float = math.nan
    deflection_mm: float = math.nan
    phi_rad: float = math.nan
    arc_length_mm: float = math.nan
    metric_per_mm: float = math.nan
    started_at: str = ""
    finished_at: str = ""
    traces: dict = field(default_factory=dict, compare=False, repr=False)
    phase_names: tuple = ()
    photo: np.ndarray | None = field(default=None, compare=False, repr=False)
    photo_info: dict = field(default_factory=dict, compare=False)
    vision: dict | None = field(default=None, compare=False, repr=False)
    config: dict | None = field(default=None, compare=False, repr=False)
    config_hash: str = ""
    sim: dict | None = None
    notes: dict = field(default_factory=dict)
    retries: int = 0

    def __post_init__(self):
        check_sample_id(self.sample_id)
        if not isinstance(self.attempt, int) or self.attempt < 1:
            raise ValueError(f"attempt must be an integer >= 1, got {self.attempt!r}")
        if self.status not in STATUSES:
            raise ValueError(f"status {self.status!r} is not one of {', '.join(STATUSES)}")
        if self.traces:
            lengths = {k: np.shape(v) for k, v in self.traces.items()}
            if len({s for s in lengths.values()}) != 1 or len(next(iter(lengths.values()))) != 1:
                raise ValueError(f"traces must be equal-length 1-D arrays, got shapes {lengths}")

    @property
    def test_id(self) -> str:
        return f"{self.sample_id}.{self.attempt}"

    @property
    def file_name(self) -> str:
        return f"{self.test_id}.h5"


_SAMPLE_FIELDS = ("diameter_mm", "thickness_mm", "length_mm", "free_length_mm")
_RESULT_FIELDS = ("force_target_n", "force_n", "hold_max_error_n", "hold_duration_s", "deflection_mm",
                  "phi_rad", "arc_length_mm", "metric_per_mm")
_ATTR_FIELDS = ("sample_id", "attempt", "status", "reason", "interrupted", "started_at", "finished_at",
                "config_hash", "retries")


def _group(parent: h5py.Group, name: str, nx_class: str) -> h5py.Group:
    g = parent.create_group(name)
    g.attrs["NX_class"] = nx_class
    return g


def _dataset(group: h5py.Group, name: str, value, unit: str, **kwargs) -> h5py.Dataset:
    arr = np.asarray(value)
    if arr.ndim > 0 and arr.dtype.kind in "fiub":
        # a checksum on every array; h5py picks a chunk shape unless the caller gave one.  0-d datasets
        # cannot be chunked, hence cannot carry the filter: the file's sha256 in the index covers them
        kwargs.setdefault("fletcher32", True)
    ds = group.create_dataset(name, data=value, **kwargs)
    ds.attrs["units"] = unit
    return ds


def string_column(group: h5py.Group, name: str, values, unit: str = "") -> h5py.Dataset:
    """A 1-D column of strings as fixed-length UTF-8 with the fletcher32 checksum.

    Fixed length because a variable-length string dataset keeps its text in a heap outside the dataset's
    chunks, where fletcher32 does not reach.  Read back as bytes; decode as UTF-8.
    """
    raw = [str(v).encode("utf-8") for v in values]
    width = max([1, *map(len, raw)])
    ds = group.create_dataset(name, shape=(len(raw),), dtype=h5py.string_dtype("utf-8", width), fletcher32=True)
    if raw:
        # written through the low-level call with the file's own type: h5py has no conversion from numpy's
        # byte strings to a fixed-length UTF-8 type
        ds.id.write(h5py.h5s.ALL, h5py.h5s.ALL, np.array(raw, dtype=f"S{width}"), mtype=ds.id.get_type())
    ds.attrs["units"] = unit
    return ds


def _json_note(group: h5py.Group, name: str, obj: Any) -> None:
    g = _group(group, name, "NXnote")
    g.attrs["type"] = "application/json"
    _dataset(g, "data", json.dumps(obj, sort_keys=True, default=_json_default), "")


def _json_default(o):
    if hasattr(o, "tolist"):
        return o.tolist()
    return str(o)


def _write_mapping(group: h5py.Group, mapping: dict) -> None:
    """Numbers and arrays become datasets with units from their names; strings become attributes."""
    for key, value in mapping.items():
        if value is None:
            continue
        if isinstance(value, str):
            group.attrs[PREFIX + key] = value
        elif isinstance(value, (bool, np.bool_)):
            _dataset(group, key, bool(value), "")
        elif isinstance(value, dict):
            _json_note(group, key, value)
        else:
            arr = np.asarray(value)
            if arr.dtype.kind in "fiub":
                _dataset(group, key, arr, unit_from_name(key))
            else:
                group.attrs[PREFIX + key] = json.dumps(value, default=_json_default)


def _read_mapping(group: h5py.Group, *, skip: tuple[str, ...] = ()) -> dict:
    out: dict[str, Any] = {}
    for key, attr in group.attrs.items():
        if key.startswith(PREFIX):
            out[key[len(PREFIX):]] = str(attr)
    for key, item in group.items():
        if key in skip:
            continue
        if isinstance(item, h5py.Group):
            out[key] = json.loads(item["data"][()].decode())
        else:
            value = item[()]
            out[key] = value.item() if np.ndim(value) == 0 else value
    return out


def write_test(path: str | Path, entry: TestEntry, *, compression_level: int = 1) -> None:
    """Write ``entry`` as a new HDF5 file at ``path`` (the caller makes it atomic; see :mod:`dataset.store`).

    ``compression_level`` is the gzip level of the photo (1: fast, about as small as 9 for photos).
    """
    with h5py.File(path, "w", libver=HDF5_LIBVER) as f:
        f.attrs[PREFIX + "kind"] = "test"
        f.attrs[PREFIX + "schema_version"] = SCHEMA_VERSION
        entry_g = _group(f, "entry", "NXentry")
        for name in _ATTR_FIELDS:
            value = getattr(entry, name)
            entry_g.attrs[PREFIX + name] = value if not isinstance(value, bool) else int(value)
        entry_g.attrs[PREFIX + "phase_names"] = json.dumps(list(entry.phase_names))
        sample = _group(entry_g, "sample", "NXsample")
        for name in _SAMPLE_FIELDS:
            _dataset(sample, name, float(getattr(entry, name)), "mm")
        results = _group(entry_g, "results", "NXcollection")
        for name in _RESULT_FIELDS:
            _dataset(results, name, float(getattr(entry, name)), unit_from_name(name))
        if entry.traces:
            traces = _group(entry_g, "traces", "NXdata")
            traces.attrs["signal"] = "force_n"
            traces.attrs["axes"] = "time_s"
            for name, arr in entry.traces.items():
                ds = _dataset(traces, name, np.asarray(arr), TRACE_UNITS.get(name, unit_from_name(name)),
                              chunks=True, compression="gzip", compression_opts=1, shuffle=True)
                if name == "phase":
                    ds.attrs[PREFIX + "phase_names"] = json.dumps(list(entry.phase_names))
        if entry.photo is not None:
            img = np.asarray(entry.photo)
            if img.dtype not in (np.uint8, np.uint16) or img.ndim not in (2, 3):
                raise ValueError(f"photo must be a raw (H, W) or (H, W, 3) uint8/uint16 image, "
                                 f"got {img.dtype} {img.shape}")
            photo = _group(entry_g, "photo", "NXdata")
            photo.attrs["signal"] = "data"
            frame = img[np.newaxis]
            _dataset(photo, "data", frame, "counts", chunks=frame.shape, compression="gzip",
                     compression_opts=compression_level, shuffle=img.dtype.itemsize > 1)
            _write_mapping(photo, dict(entry.photo_info))
        if entry.vision is not None:
            _write_mapping(_group(entry_g, "vision", "NXprocess"), dict(entry.vision))
        if entry.config is not None:
            _json_note(entry_g, "config", entry.config)
        if entry.sim is not None:
            _write_mapping(_group(entry_g, "sim", "NXcollection"), dict(entry.sim))
        _json_note(entry_g, "notes", entry.notes)


def read_test(path: str | Path, *, arrays: bool = True) -> TestEntry:
    """Read one test file.  ``arrays=False`` skips traces, photo, vision and config (fast, for tables).

    Raises
    ------
    DamagedFileError
        The file does not open, lacks a part or a dataset fails its checksum; the message names the file.
    """
    path = Path(path)
    try:
        return _read_test(path, arrays=arrays)
    except DamagedFileError:
        raise
    except (FileNotFoundError, PermissionError):
        raise  # not damage: nothing may be quarantined for it
    except (OSError, KeyError, ValueError, TypeError, UnicodeDecodeError) as exc:
        # h5py's errors name neither the file nor the part; this does (a truncated file, a flipped byte)
        raise DamagedFileError(path.name, f"cannot be read ({_failure(path, exc)})") from exc


def _failure(path: Path, exc: BaseException) -> str:
    """Why ``path`` did not read: the datasets that fail, when the file opens, else the error in words."""
    try:
        with h5py.File(path, "r") as f:
            bad = unreadable_datasets(f)
    except Exception:  # noqa: BLE001 -- the file does not even open: say what the first error said
        bad = []
    if bad:
        return "; ".join(f"dataset {name} {why}" for name, why in bad[:3])
    return describe_read_error(exc)


def _read_test(path: Path, *, arrays: bool) -> TestEntry:
    with h5py.File(path, "r") as f:
        if f.attrs.get(PREFIX + "kind") != "test":
            raise DamagedFileError(path.name, f"not a bendlab test file (no {PREFIX}kind='test' attribute)")
        e = f["entry"]
        kw: dict[str, Any] = {}
        for name in _ATTR_FIELDS:
            value = e.attrs[PREFIX + name]
            kw[name] = value.item() if isinstance(value, np.generic) else value
        kw["attempt"] = int(kw["attempt"])
        kw["retries"] = int(kw["retries"])
        kw["interrupted"] = bool(kw["interrupted"])
        kw["phase_names"] = tuple(json.loads(e.attrs[PREFIX + "phase_names"]))
        for name in _SAMPLE_FIELDS:
            kw[name] = float(e["sample"][name][()])
        for name in _RESULT_FIELDS:
            kw[name] = float(e["results"][name][()])
        if "sim" in e:
            kw["sim"] = _read_mapping(e["sim"])
        kw["notes"] = json.loads(e["notes/data"][()].decode())
        if "photo" in e:
            # the attributes and small numbers only: reading the group's "data" would decode the photo
            kw["photo_info"] = _read_mapping(e["photo"], skip=("data",))
        if arrays:
            if "traces" in e:
                kw["traces"] = {k: ds[()] for k, ds in e["traces"].items()}
            if "photo" in e:
                kw["photo"] = e["photo/data"][0]
            if "vision" in e:
                kw["vision"] = _read_mapping(e["vision"])
            if "config" in e:
                kw["config"] = json.loads(e["config/data"][()].decode())
        return TestEntry(**kw)
