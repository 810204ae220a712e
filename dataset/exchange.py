"""Export the samples table (CSV, Parquet) and import bench measurements from CSV into a campaign.

The import reads what a technician measured without the rig (caliper deflection, photo angle) into the
same campaign format, so the learning code sees one kind of table.  Columns (header row; units are part
of the names and are checked):

    sample_id, diameter_mm, thickness_mm, length_mm, free_length_mm, force_n, deflection_mm, phi_deg
    [arc_length_mm]   taken as free_length_mm when absent: the tube is inextensible, so the bent part's arc
                      length is its free length (the paper computes s from a circular-arc assumption;
                      that is an approximation we do not need).

``phi_rad`` may replace ``phi_deg``, and the other columns of :func:`dataset.load` (status, reason,
hold_max_error_n, metric_per_mm, started_at, finished_at, sim_*) are read when present, so an exported
table imports back to the same table.  Any other column is kept, per sample, in the test's notes.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd

from dataset.csvio import CsvError, RowError, column_unit, parse_number, read_rows
from dataset.record import TestEntry, check_sample_id
from dataset.schema import SIM_COLUMNS, SIM_TRUTH_KEYS, STATUSES
from dataset.store import CampaignWriter, load, load_metadata

REQUIRED = ("sample_id", "diameter_mm", "thickness_mm", "length_mm", "free_length_mm", "force_n",
            "deflection_mm")
OPTIONAL_NUMBERS = ("arc_length_mm", "hold_max_error_n", "metric_per_mm", "phi_deg", "phi_rad")
OPTIONAL_TEXT = ("status", "reason", "started_at", "finished_at", "photo_ref")
_QUANTITIES = {"diameter": "diameter_mm", "thickness": "thickness_mm", "length": "length_mm",
               "free_length": "free_length_mm", "force": "force_n", "deflection": "deflection_mm",
               "phi": "phi_deg", "angle": "phi_deg", "arc_length": "arc_length_mm", "s": "arc_length_mm"}
_SUFFIX_UNITS = ("mm", "cm", "m", "in", "inch", "n", "kn", "kgf", "gf", "lbf", "deg", "rad")


def export_samples(path: str | Path, out: str | Path, *, fmt: str = "csv") -> pd.DataFrame:
    """Write the samples table of campaign ``path`` to ``out`` as ``csv`` or ``parquet``; returns it.

    Parquet files carry the campaign metadata (JSON) in ``bendlab_metadata`` of the table's attributes.
    """
    frame = load(path)
    if fmt == "csv":
        frame.to_csv(out, index=False)
    elif fmt == "parquet":
        frame.attrs["bendlab_metadata"] = json.dumps(load_metadata(path), sort_keys=True)
        frame.to_parquet(out, index=False)
    else:
        raise ValueError(f"unknown export format {fmt!r}: use csv or parquet")
    return frame


def _header_errors(header: list[str]) -> list[RowError]:
    errors = []
    known = set(REQUIRED) | set(OPTIONAL_NUMBERS) | set(OPTIONAL_TEXT) | {c for c, _, _ in SIM_COLUMNS}
    for col in header:
        if col in known:
            continue
        base, _, suffix = col.rpartition("_")
        if col in _QUANTITIES or (suffix.lower() in _SUFFIX_UNITS and base in _QUANTITIES):
            want = _QUANTITIES[col if col in _QUANTITIES else base]
            unit = column_unit(want)
            errors.append(RowError(1, col, f"unit missing or not {unit}: name the column {want!r} and "
                                           f"give the values in {unit}"))
    for col in REQUIRED:
        if col not in header:
            errors.append(RowError(1, col, "missing column (required: " + ", ".join(REQUIRED) + ", phi_deg)"))
    if "phi_deg" not in header and "phi_rad" not in header:
        errors.append(RowError(1, "phi_deg", "missing column: the tip angle, phi_deg (or phi_rad)"))
    if "phi_deg" in header and "phi_rad" in header:
        errors.append(RowError(1, "phi_rad", "give phi_deg or phi_rad, not both"))
    dup = {c for c in header if header.count(c) > 1}
    errors += [RowError(1, c, "column appears twice") for c in sorted(dup)]
    return errors


def _row_entry(line: int, row: dict[str, str], header: list[str], errors: list[RowError]) -> TestEntry | None:
    start = len(errors)

    def err(col, msg):
        errors.append(RowError(line, col, msg))

    sid = row["sample_id"]
    try:
        check_sample_id(sid)
    except ValueError as exc:
        err("sample_id", str(exc))
    status = row.get("status", "") or "ok"
    if status not in STATUSES:
        err("status", f"{status!r} is not one of {', '.join(STATUSES)}")
    measured = status == "ok"
    v: dict[str, float] = {}
    number_cols = [c for c in header if c in REQUIRED[1:] or c in OPTIONAL_NUMBERS
                   or c in {n for n, _, _ in SIM_COLUMNS}]
    for col in number_cols:
        text = row.get(col, "")
        if text == "":
            if col in REQUIRED[1:5] or (measured and col in REQUIRED + ("phi_deg", "phi_rad")):
                err(col, "empty (a value is required)")
            v[col] = math.nan
            continue
        try:
            v[col] = parse_number(text, column=col)
        except ValueError as exc:
            err(col, str(exc))
    if len(errors) > start:
        return None

    def check(col, ok, msg):
        x = v.get(col, math.nan)
        if not math.isnan(x) and not ok(x):
            err(col, msg.format(x=x))

    d, t = v["diameter_mm"], v["thickness_mm"]
    check("diameter_mm", lambda x: 0 < x <= 500, "{x:g} mm is out of range (0, 500] mm")
    check("thickness_mm", lambda x: x > 0, "{x:g} mm must be > 0")
    if d - 2 * t <= 0:
        err("thickness_mm", f"a {t:g} mm wall leaves no bore in a {d:g} mm tube (t < D/2 needed)")
    check("length_mm", lambda x: 0 < x <= 2000, "{x:g} mm is out of range (0, 2000] mm")
    free = v["free_length_mm"]
    check("free_length_mm", lambda x: 0 < x <= v["length_mm"], "{x:g} mm must be in (0, length_mm]")
    check("force_n", lambda x: 0 < x <= 1000, "{x:g} N is out of range (0, 1000] N")
    check("deflection_mm", lambda x: 0 <= x <= free, "{x:g} mm must be in [0, free_length_mm]")
    check("phi_deg", lambda x: 0 <= x <= 180, "{x:g} deg is out of range [0, 180] deg")
    check("phi_rad", lambda x: 0 <= x <= math.pi, "{x:g} rad is out of range [0, pi] rad")
    check("arc_length_mm", lambda x: 0 < x <= v["length_mm"], "{x:g} mm must be in (0, length_mm]")
    check("hold_max_error_n", lambda x: x >= 0, "{x:g} N must be >= 0")
    if len(errors) > start:
        return None
    phi = v["phi_rad"] if "phi_rad" in v else math.radians(v["phi_deg"])
    s = v.get("arc_length_mm", math.nan)
    if math.isnan(s) and measured:
        s = free
    metric = phi / s if s > 0 else math.nan
    given = v.get("metric_per_mm", math.nan)
    if not math.isnan(given) and not math.isclose(given, metric, rel_tol=1e-6, abs_tol=1e-12):
        err("metric_per_mm", f"{given:g} 1/mm disagrees with phi / arc_length = {metric:g} 1/mm")
        return None
    sim_cols = [n for n, _, _ in SIM_COLUMNS]
    sim = ({SIM_TRUTH_KEYS[c]: v[c] for c in sim_cols} if all(c in header for c in sim_cols) else None)
    known = set(REQUIRED) | set(OPTIONAL_NUMBERS) | set(OPTIONAL_TEXT) | set(sim_cols)
    notes = {c: row[c] for c in header if c not in known and row.get(c, "") != ""}
    return TestEntry(sample_id=sid, attempt=1, status=status, reason=row.get("reason", ""),
                     diameter_mm=d, thickness_mm=t, length_mm=v["length_mm"], free_length_mm=free,
                     force_target_n=v["force_n"], force_n=v["force_n"],
                     hold_max_error_n=v.get("hold_max_error_n", math.nan), deflection_mm=v["deflection_mm"],
                     phi_rad=phi, arc_length_mm=s, metric_per_mm=metric,
                     started_at=row.get("started_at", ""), finished_at=row.get("finished_at", ""),
                     sim=sim, notes=notes)


def read_import_csv(path: str | Path) -> list[TestEntry]:
    """Validate a measurements CSV into test entries; all problems are raised together as CsvError."""
    header, rows = read_rows(path)
    errors = _header_errors(header)
    if errors:
        raise CsvError(path, errors)
    entries: list[TestEntry] = []
    seen: dict[str, int] = {}
    for line, row in rows:
        if row is None:
            errors.append(RowError(line, "", "more cells than header columns"))
            continue
        if row["sample_id"] in seen:
            errors.append(RowError(line, "sample_id", f"duplicate of line {seen[row['sample_id']]}"))
            continue
        seen[row["sample_id"]] = line
        entry = _row_entry(line, row, header, errors)
        if entry is not None:
            entries.append(entry)
    if errors:
        raise CsvError(path, errors)
    if not entries:
        raise CsvError(path, [RowError(2, "", "no measurement rows")])
    return entries


def import_csv(path: str | Path, *, material: str, out: str | Path, printer: str = "", operator: str = "") -> int:
    """Import a measurements CSV as a new campaign at ``out``; returns the number of samples.

    Nothing is written unless every row is valid.
    """
    entries = read_import_csv(path)
    simulated = all(e.sim is not None for e in entries)
    with CampaignWriter.create(out, material=material, printer=printer, operator=operator,
                               simulated=simulated, plan=[e.sample_id for e in entries],
                               extra={"source": f"imported from {Path(path).name}"}) as writer:
        for e in entries:
            writer.add_test(e)
    return len(entries)
