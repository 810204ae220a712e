"""Integrity check of a campaign: schema, units, every test file, and the index against the folder."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from dataset.atomic import TEMP_PREFIX
from dataset.record import read_test
from dataset.schema import METADATA_KEYS, PREFIX, SAMPLE_COLUMNS, SCHEMA_VERSION, SIM_COLUMNS
from dataset.store import META_NAME, indexed_files, read_meta, samples_frame, test_files, tests_dir


@dataclass(frozen=True)
class CheckReport:
    """What :func:`check` found.  ``problems`` make the campaign unusable as is (``ok`` is False);
    ``warnings`` do not (a stale index, leftovers of a killed write, samples not yet tested)."""

    path: str
    problems: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()
    n_tests: int = 0
    n_samples: int = 0
    n_ok: int = 0
    n_planned: int = 0
    extra: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_json_dict(self) -> dict:
        return {"path": self.path, "ok": self.ok, "problems": list(self.problems), "warnings": list(self.warnings),
                "n_tests": self.n_tests, "n_samples": self.n_samples, "n_ok": self.n_ok, "n_planned": self.n_planned}


def _units_missing(f: h5py.File) -> list[str]:
    missing: list[str] = []

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset) and "units" not in obj.attrs:
            missing.append(name)
        if isinstance(obj, h5py.Group) and "NX_class" not in obj.attrs:
            missing.append(name + "/ (NX_class)")

    f.visititems(visit)
    return missing


def _check_test_file(p: Path, problems: list[str]):
    try:
        e = read_test(p, arrays=True)
    except Exception as exc:  # any unreadable file is a finding, not a crash of the checker
        problems.append(f"{p.name}: cannot be read ({type(exc).__name__}: {exc})")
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
        values = {k: getattr(e, k) for k in ("force_n", "deflection_mm", "phi_rad", "arc_length_mm", "metric_per_mm")}
        bad = [k for k, v in values.items() if not math.isfinite(v)]
        if bad:
            problems.append(f"{e.test_id}: status ok but {', '.join(bad)} not finite")
        elif not math.isclose(e.metric_per_mm, e.phi_rad / e.arc_length_mm, rel_tol=1e-9):
            problems.append(f"{e.test_id}: metric_per_mm {e.metric_per_mm:g} != phi_rad / arc_length_mm")
    elif not e.reason:
        problems.append(f"{e.test_id}: status {e.status} without a reason")
    return e


def check(path: str | Path) -> CheckReport:
    """Check the campaign at ``path``; never raises for a damaged campaign, reports it."""
    path = Path(path)
    problems: list[str] = []
    warnings: list[str] = []
    try:
        folder = tests_dir(path)
        meta = read_meta(path)
    except Exception as exc:
        return CheckReport(str(path), problems=(str(exc),))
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
    files = test_files(folder)
    entries = [e for e in (_check_test_file(p, problems) for p in files) if e is not None]
    by_sample: dict[str, list] = {}
    for e in entries:
        by_sample.setdefault(e.sample_id, []).append(e)
    for sid, es in sorted(by_sample.items()):
        n_ok = sum(e.status == "ok" for e in es)
        if n_ok > 1:
            problems.append(f"sample {sid}: {n_ok} ok tests (duplicates)")
        attempts = sorted(e.attempt for e in es)
        if attempts != list(range(1, len(attempts) + 1)):
            warnings.append(f"sample {sid}: attempts {attempts} have gaps")
    frame = samples_frame(entries, simulated=bool(meta.get("simulated")), order=meta.get("plan", ()))
    # the index
    listed = indexed_files(path)
    if listed is None:
        if path.exists():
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
            warnings.append(f"{path}: index is behind its folder by {len(new)} test(s) ({', '.join(new[:3])}); "
                            "readers use the folder; `bendlab dataset check --repair` rebuilds the index")
        with h5py.File(path, "r") as f:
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
            if not new and not gone and lengths == {len(frame)}:
                ids = [x.decode() if isinstance(x, bytes) else str(x) for x in g["sample_id"][()]]
                if ids != frame["sample_id"].tolist():
                    problems.append(f"{path}: samples table does not match the test files; run --repair")
            for test_id in entry["tests"]:
                try:
                    entry["tests"][test_id].attrs.get("NX_class")
                except (KeyError, OSError):
                    problems.append(f"{path}: link to test {test_id} does not resolve")
    plan = list(meta.get("plan", []))
    untested = [s for s in plan if s not in by_sample]
    if untested:
        warnings.append(f"{len(untested)} of {len(plan)} planned samples not tested yet "
                        f"({', '.join(untested[:5])}{', ...' if len(untested) > 5 else ''})")
    not_ok = frame.loc[frame["status"] != "ok", "sample_id"].tolist()
    if not_ok:
        warnings.append(f"{len(not_ok)} sample(s) without an ok test: {', '.join(not_ok[:10])}")
    return CheckReport(str(path), problems=tuple(problems), warnings=tuple(warnings), n_tests=len(entries),
                       n_samples=len(frame), n_ok=int((frame["status"] == "ok").sum()), n_planned=len(plan))


def repair(path: str | Path) -> None:
    """Rebuild the campaign file from its test folder (takes the writer's lock; removes leftovers)."""
    from dataset.store import CampaignWriter

    with CampaignWriter.open(path) as w:
        w._write_index()
