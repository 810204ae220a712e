"""Integrity check of a campaign: schema, units, checksums, every test file, and the index against the folder.

What :func:`check` looks at, per test file: that every dataset reads in full (fletcher32 checksums), that
its size and sha256 are what the index recorded when it was stored, its units and NX classes, and that an
"ok" test is physically plausible (see :func:`plausibility`).  Per campaign: ``campaign.json``, the index's
own datasets, the index listing exactly the folder's files, and the index's samples table agreeing value
by value with the test files.  :func:`repair` moves damaged files to quarantine (never deletes) and
rebuilds the index from what remains; it copies no value out of a damaged file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from dataset.atomic import TEMP_PREFIX
from dataset.errors import DamagedFileError
from dataset.integrity import quarantined_names, unreadable_datasets, writer_active
from dataset.record import TestEntry, read_test
from dataset.schema import METADATA_KEYS, PREFIX, SAMPLE_COLUMNS, SCHEMA_VERSION, SIM_COLUMNS
from dataset.store import (LOCK_NAME, META_NAME, FileStamp, index_stamps, lag_message, read_meta_report,
                           samples_frame, size_problem, split_test_file, test_files, tests_dir, text_values,
                           verify_file)

#: Force band of an ok test whose file does not record the rig's hold band (imported bench data, files
#: written without a config): the mean hold force within this fraction of the target.  Wider than the rig's
#: default band (``hold.band_frac`` = 0.01) so that only a number that cannot be a hold is flagged.
FALLBACK_FORCE_BAND_FRAC = 0.05

#: An ok test's arc length (the bent part the photo shows) within this fraction of the free length.
#: The tube is inextensible; the vision fit can stop a little short of the clamp or the tip.
ARC_LENGTH_TOL_FRAC = 0.2

#: Relative tolerance of the index-versus-file comparison (both are the same float64 written twice).
_SAME_REL = 1e-12


@dataclass(frozen=True)
class CheckReport:
    """What :func:`check` found.  ``problems`` make the campaign unusable as is (``ok`` is False);
    ``warnings`` do not (a stale index, leftovers of a killed write, samples not yet tested).
    ``damaged`` lists the damaged files as (file name, reason), ``campaign.json`` included."""

    path: str
    problems: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()
    n_tests: int = 0
    n_samples: int = 0
    n_ok: int = 0
    n_planned: int = 0
    damaged: tuple[tuple[str, str], ...] = ()
    extra: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_json_dict(self) -> dict:
        return {"path": self.path, "ok": self.ok, "problems": list(self.problems), "warnings": list(self.warnings),
                "n_tests": self.n_tests, "n_samples": self.n_samples, "n_ok": self.n_ok, "n_planned": self.n_planned,
                "damaged": [{"file": f, "reason": r} for f, r in self.damaged]}


@dataclass(frozen=True)
class RepairReport:
    """What :func:`repair` did: the files it moved to quarantine as (file name, reason, new path), and why
    ``campaign.json`` was restored from the index's copy (``""``: it was not)."""

    path: str
    quarantined: tuple[tuple[str, str, str], ...] = ()
    restored_meta: str = ""


def _units_missing(f: h5py.Group) -> list[str]:
    missing: list[str] = []

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset) and "units" not in obj.attrs:
            missing.append(name)
        if isinstance(obj, h5py.Group) and "NX_class" not in obj.attrs:
            missing.append(name + "/ (NX_class)")

    f.visititems(visit)
    return missing


def _hold_band_frac(e: TestEntry) -> tuple[float, str]:
    """The hold band the test ran with (from its resolved rig config), else the documented fallback."""
    band = ((e.config or {}).get("hold") or {}).get("band_frac")
    if isinstance(band, (int, float)) and band > 0:
        return float(band), "the hold band of its rig config"
    return FALLBACK_FORCE_BAND_FRAC, "the fallback band for files that do not record one"


def plausibility(e: TestEntry) -> list[str]:
    """Why an "ok" test's results cannot be right (empty when they can).

    Mean hold force within the hold band of the target; deflection > 0; tip angle 0 < phi < pi/2 (the
    rig's end load is vertical, and the elastica of a cantilever under a vertical tip load has its tip
    slope below pi/2: mechanics/elastica.py); arc length within :data:`ARC_LENGTH_TOL_FRAC` of the free
    length; M = phi / s.
    """
    if e.status != "ok":
        return []
    values = {k: getattr(e, k) for k in ("force_n", "deflection_mm", "phi_rad", "arc_length_mm", "metric_per_mm")}
    bad = [k for k, v in values.items() if not math.isfinite(v)]
    if bad:
        return [f"{e.test_id}: status ok but {', '.join(bad)} not finite"]
    out = []
    target = e.force_target_n
    if math.isfinite(target) and target > 0:
        band, where = _hold_band_frac(e)
        if abs(e.force_n - target) > band * target * (1 + 1e-9):
            out.append(f"{e.test_id}: status ok but force_n {e.force_n:.6g} N is outside the hold band "
                       f"{target:g} N ± {100 * band:g} % ({where})")
    if not e.deflection_mm > 0:
        out.append(f"{e.test_id}: status ok but deflection_mm {e.deflection_mm:g} mm is not positive")
    if not 0 < e.phi_rad < math.pi / 2:
        out.append(f"{e.test_id}: status ok but phi_rad {e.phi_rad:g} rad is outside (0, pi/2), "
                   "which a cantilever bent by a vertical tip load cannot reach")
    if e.free_length_mm > 0 and abs(e.arc_length_mm - e.free_length_mm) > ARC_LENGTH_TOL_FRAC * e.free_length_mm:
        out.append(f"{e.test_id}: status ok but arc_length_mm {e.arc_length_mm:g} mm is not within "
                   f"{100 * ARC_LENGTH_TOL_FRAC:g} % of the free length {e.free_length_mm:g} mm")
    if e.arc_length_mm > 0 and not math.isclose(e.metric_per_mm, e.phi_rad / e.arc_length_mm, rel_tol=1e-9):
        out.append(f"{e.test_id}: metric_per_mm {e.metric_per_mm:g} != phi_rad / arc_length_mm")
    return out


def _check_test_file(p: Path, stamp: FileStamp | None, problems: list[str],
                     damaged: list[tuple[str, str]]) -> TestEntry | None:
    """Check one test file; None (and an entry in ``damaged``) when it is damaged."""
    why = verify_file(p, stamp)  # size, sha256, every dataset (checksums)
    if not why:
        try:
            e = read_test(p, arrays=True)
        except DamagedFileError as exc:
            why = exc.reason
    if why:
        damaged.append((p.name, why))
        problems.append(f"{p.name}: {why}" if why.startswith("cannot be read") else f"{p.name}: damaged: {why}")
        return None
    if p.name != e.file_name:
        problems.append(f"{p.name}: holds test {e.test_id} (file name should be {e.file_name})")
    with h5py.File(p, "r") as f:
        missing = _units_missing(f["entry"])
    if missing:
        problems.append(f"{p.name}: no units / NX_class on {', '.join(missing[:5])}")
    if e.diameter_mm <= 0 or e.thickness_mm <= 0 or e.diameter_mm - 2 * e.thickness_mm <= 0:
        problems.append(f"{e.test_id}: impossible tube D = {e.diameter_mm:g} mm, t = {e.thickness_mm:g} mm")
    if e.traces:
        t = np.asarray(e.traces.get("time_s", []), dtype=float)
        if t.size and (not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0)):
            problems.append(f"{e.test_id}: trace time_s is not finite and non-decreasing")
        for name in ("time_s", "force_n", "position_mm"):
            if name not in e.traces:
                problems.append(f"{e.test_id}: trace {name} missing")
    if e.status == "ok":
        problems.extend(plausibility(e))
    elif not e.reason:
        problems.append(f"{e.test_id}: status {e.status} without a reason")
    return e


def _same(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        a, b = float(a), float(b)
        return (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=_SAME_REL, abs_tol=0.0)
    return str(a) == str(b)


def _compare_index(path: Path, g: h5py.Group, frame, cols, skip: set[str]) -> list[str]:
    """The index's samples table against the one built from the test files, value by value."""
    out: list[str] = []
    units = {name: unit for name, unit, _ in cols}
    ids = text_values(g["sample_id"][()])
    rows = {sid: i for i, sid in enumerate(ids)}
    by_id = frame.set_index("sample_id", drop=False)
    for sid in frame["sample_id"]:
        if sid in skip:
            continue
        if sid not in rows:
            out.append(f"{path}: samples table has no row for sample {sid}; run `bendlab dataset check --repair`")
            continue
        i = rows[sid]
        for name, _, kind in cols:
            if name not in g:
                continue
            stored = g[name][i]
            stored = text_values([stored])[0] if kind == "str" else float(stored)
            actual = float(by_id.at[sid, name]) if kind == "float" else str(by_id.at[sid, name])
            if not _same(stored, actual):
                unit = f" {units[name]}" if units[name] else ""
                out.append(f"{path}: sample {sid}: the index says {name} = {stored!r}{unit}, its test file says "
                           f"{actual!r}{unit}")
    for sid in ids:
        if sid not in by_id.index and sid not in skip:
            out.append(f"{path}: samples table lists sample {sid}, which has no test file")
    return out


def check(path: str | Path) -> CheckReport:
    """Check the campaign at ``path``; never raises for a damaged campaign, reports it."""
    path = Path(path)
    problems: list[str] = []
    warnings: list[str] = []
    damaged: list[tuple[str, str]] = []
    try:
        folder = tests_dir(path)
        meta, meta_damage = read_meta_report(path)
    except Exception as exc:
        return CheckReport(str(path), problems=(str(exc),))
    if meta_damage:
        damaged.append((META_NAME, meta_damage))
        problems.append(f"{meta_damage}; the campaign file keeps a copy, used meanwhile: "
                        "`bendlab dataset check --repair` restores it")
    for key in ("material", "schema_version", "created_at", "simulated"):
        if key not in meta:
            problems.append(f"{folder / META_NAME}: metadata key {key!r} missing")
    if str(meta.get("schema_version", "")).split(".")[0] != SCHEMA_VERSION.split(".")[0]:
        problems.append(f"schema version {meta.get('schema_version')!r} is not readable by this software "
                        f"(reads {SCHEMA_VERSION})")
    leftovers = [p.name for p in folder.iterdir() if p.name.startswith(TEMP_PREFIX)]
    leftovers += [p.name for p in path.parent.glob(f"{TEMP_PREFIX}*-{path.name}")]
    if leftovers:
        warnings.append(f"{len(leftovers)} leftover(s) of an interrupted write ({', '.join(leftovers[:3])}); "
                        "the next writer removes them")
    writing = writer_active(folder, LOCK_NAME)
    stamps = index_stamps(path)
    files = test_files(folder)
    entries = [e for e in (_check_test_file(p, (stamps or {}).get(p.name), problems, damaged) for p in files)
               if e is not None]
    damaged_samples = {split_test_file(name)[0]: name for name, _ in damaged if name != META_NAME}
    quarantined = quarantined_names(folder)
    by_sample: dict[str, list] = {}
    for e in entries:
        by_sample.setdefault(e.sample_id, []).append(e)
    for sid, es in sorted(by_sample.items()):
        n_ok = sum(e.status == "ok" for e in es)
        if n_ok > 1:
            problems.append(f"sample {sid}: {n_ok} ok tests (duplicates)")
        attempts = sorted({e.attempt for e in es} | {a for s, a in map(split_test_file, quarantined) if s == sid}
                          | {split_test_file(n)[1] for n, _ in damaged if split_test_file(n)[0] == sid})
        if attempts != list(range(1, len(attempts) + 1)):
            warnings.append(f"sample {sid}: attempts {attempts} have gaps")
    for sid, name in sorted(damaged_samples.items()):
        if sid not in by_sample:
            problems.append(f"sample {sid}: its only test file {name} is damaged; `bendlab dataset check --repair` "
                            "moves it to quarantine and the sample is then to be tested again")
    if quarantined:
        warnings.append(f"{len(quarantined)} file(s) in quarantine ({', '.join(quarantined[:3])}"
                        f"{', ...' if len(quarantined) > 3 else ''}): kept aside as damaged, not part of the campaign")
    frame = samples_frame(entries, simulated=bool(meta.get("simulated")), order=meta.get("plan", ()))
    # the index
    listed = None if stamps is None else list(stamps)
    if listed is None:
        if writing:
            warnings.append(lag_message(path))
        elif path.exists():
            bad = _index_unreadable(path)
            problems.extend(f"{path}: dataset {name} {why}; `bendlab dataset check --repair` rebuilds the "
                            "campaign file from the test files" for name, why in bad)
            if not bad:
                problems.append(f"{path}: the campaign file does not open as a bendlab campaign; "
                                "run `bendlab dataset check --repair` to rebuild it from the test files")
        else:
            problems.append(f"{path}: the campaign file is missing; run `bendlab dataset check --repair`")
    else:
        names = {p.name for p in files}
        gone = sorted(set(listed) - names)
        if gone:
            problems.append(f"{path}: lists test file(s) that do not exist: {', '.join(gone[:5])}")
        new = sorted(names - set(listed))
        if new:
            if writing:
                warnings.append(f"{lag_message(path)} ({len(new)} test(s) not indexed yet: {', '.join(new[:3])})")
            else:
                warnings.append(f"{path}: index is behind its folder by {len(new)} test(s) ({', '.join(new[:3])}); "
                                "readers use the folder; `bendlab dataset check --repair` rebuilds the index")
        if any(stamp is None for stamp in stamps.values()):
            warnings.append(f"{path}: the index records no sha256 of its test files (written by an older "
                            "version); `bendlab dataset check --repair` records them")
        problems.extend(_check_index(path, meta, frame, exact=not new and not gone,
                                     skip=set(damaged_samples), damaged_files={n for n, _ in damaged}))
    plan = list(meta.get("plan", []))
    untested = [s for s in plan if s not in by_sample and s not in damaged_samples]
    if untested:
        warnings.append(f"{len(untested)} of {len(plan)} planned samples not tested yet "
                        f"({', '.join(untested[:5])}{', ...' if len(untested) > 5 else ''})")
    not_ok = frame.loc[frame["status"] != "ok", "sample_id"].tolist()
    if not_ok:
        warnings.append(f"{len(not_ok)} sample(s) without an ok test: {', '.join(not_ok[:10])}")
    return CheckReport(str(path), problems=tuple(problems), warnings=tuple(warnings), n_tests=len(entries),
                       n_samples=len(frame), n_ok=int((frame["status"] == "ok").sum()), n_planned=len(plan),
                       damaged=tuple(damaged))


def _index_unreadable(path: Path) -> list[tuple[str, str]]:
    """The index's datasets that fail to read (a checksum), or [] when it does not open at all."""
    try:
        with h5py.File(path, "r") as f:
            return unreadable_datasets(f)
    except OSError:
        return []


def _check_index(path: Path, meta: dict, frame, *, exact: bool, skip: set[str],
                 damaged_files: set[str]) -> list[str]:
    problems: list[str] = []
    with h5py.File(path, "r") as f:
        bad = unreadable_datasets(f)
        for name, why in bad:
            problems.append(f"{path}: dataset {name} {why}; `bendlab dataset check --repair` rebuilds the "
                            "campaign file from the test files")
        if bad:
            return problems
        if f.attrs.get(PREFIX + "kind") != "campaign":
            problems.append(f"{path}: not marked as a bendlab campaign")
        entry = f["entry"]
        for key in METADATA_KEYS:
            if PREFIX + key not in entry.attrs:
                problems.append(f"{path}: metadata attribute {key!r} missing")
        missing = _units_missing(entry)
        if missing:
            problems.append(f"{path}: no units / NX_class on {', '.join(missing[:5])}")
        g = entry["samples"]
        cols = SAMPLE_COLUMNS + (SIM_COLUMNS if meta.get("simulated") else ())
        lengths = set()
        for name, unit, _ in cols:
            if name not in g:
                problems.append(f"{path}: samples column {name!r} missing")
                continue
            lengths.add(len(g[name]))
            if g[name].attrs.get("units") != unit:
                problems.append(f"{path}: samples column {name!r} has units {g[name].attrs.get('units')!r}, "
                                f"expected {unit!r}")
        if len(lengths) > 1:
            problems.append(f"{path}: samples columns have different lengths {sorted(lengths)}")
        elif exact and "sample_id" in g:
            ids = text_values(g["sample_id"][()])
            if not skip and ids != frame["sample_id"].tolist():
                problems.append(f"{path}: samples table does not match the test files; run --repair")
            else:
                problems.extend(_compare_index(path, g, frame, cols, skip))
        for test_id in entry["tests"]:
            if f"{test_id}.h5" in damaged_files:
                continue  # reported with its file
            try:
                entry["tests"][test_id].attrs.get("NX_class")
            except (KeyError, OSError):
                problems.append(f"{path}: link to test {test_id} does not resolve")
    return problems


def repair(path: str | Path) -> RepairReport:
    """Make the campaign whole again, under the writer's lock; returns what was moved to quarantine.

    Test files that are damaged (do not read, size or sha256 differ from the index's record, a dataset
    fails its checksum) and a damaged ``campaign.json`` are moved to ``<campaign>.tests/quarantine/``
    with a note, never deleted and never read into the index; ``campaign.json`` is restored from the copy
    the index keeps; leftovers of killed writes are removed; the index is rebuilt from what remains.  A
    sample whose only test was quarantined is then pending.

    Reads every test file's bytes once (sha256) and each file's scalars; arrays are read, and checksums
    verified dataset by dataset, only for files the index holds no sha256 of.
    """
    from dataset.integrity import file_sha256
    from dataset.store import CampaignWriter

    path = Path(path)
    # what the index recorded, read before the writer's open rebuilds it (that stamps unindexed files anew)
    listed = index_stamps(path) or {}
    with CampaignWriter.open(path) as w:  # quarantines files that do not read, restores campaign.json
        bad: list[tuple[str, str]] = []
        for name in w.test_names():
            p = w.folder / name
            recorded = listed.get(name)
            if recorded is not None:
                # the index's record is the truth of what was stored; a file that no longer hashes to it
                # changed after it was stored, and none of its values may go into the index
                why = size_problem(p, recorded)
                if not why and file_sha256(p) != recorded[0]:
                    why = "its content differs from what the index recorded when it was stored (sha256 mismatch)"
            else:
                why = verify_file(p, None)  # no record to compare with: read every dataset once
            if why:
                bad.append((name, why))
        for name, why in bad:
            w.quarantine_test(name, why)
        moved = list(w.quarantined)
        w.rebuild_index()
    return RepairReport(str(path), tuple((n, why, str(p)) for n, why, p in moved), restored_meta=w.restored_meta)
