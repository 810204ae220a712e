"""``bendlab report``: one self-contained HTML report of a campaign, ``<out>/report.html``.

One file a person can mail, archive or print: every figure is a PNG embedded as a ``data:`` URI, the CSS is
inline, there is no script and no external address of any kind, and a print stylesheet lays it out on A4 (one
section per page, light backgrounds only).  Its sections:

- the campaign: material, file and sha256, dates, the software that wrote it and this report, provenance
  (the rig configs' hashes, the camera calibration, operator, printer) and the counts planned / ok / failed;
- M against t per diameter: the measured metric M = phi / s (rad/mm) of each sample against its wall t (mm),
  one colour per grid diameter (samples off the grid drawn open, in the colour of the nearest grid D), with
  the model's curves M(D, t) over its printable walls when a model is given;
- the fit residuals, measured M minus model M per sample (and relative), a plot and RMS / max table;
- the models' cross-validated comparison: the one the model file carries (``model.cv``) and any rows a caller
  passes (``comparison=``: what ``design.models.compare`` / ``bendlab models compare --json`` give);
- designed tubes (``tubes=``, for the demo): each tube's figures and its verification plot;
- the photos as thumbnails with their measured centerline drawn (:func:`bendlab.images.overlay_rgb`, the
  service's overlay);
- the force hold of every test: the filtered force relative to its target through the hold with the band, and
  each test's whole force trace;
- the failed tests with their reasons, the damaged files (left out, named) and what reading the campaign noted.

The numbers are :func:`report_numbers` (JSON-able; ``bendlab report --json`` prints them).  The samples are
read with :func:`dataset.load`, the table ``bendlab dataset export`` writes, so the two agree sample for
sample.

Examples
--------
>>> import tempfile, pathlib, dataset
>>> from bendlab.report import report_numbers, write_report
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> with dataset.CampaignWriter.create(d / "c.h5", material="tpu-a", plan=["S01", "S02"]) as w:
...     _ = w.add_test(dataset.TestEntry(sample_id="S01", attempt=1, status="ok", diameter_mm=10.0,
...                                      thickness_mm=2.0, length_mm=100.0, free_length_mm=90.0,
...                                      phi_rad=0.45, arc_length_mm=90.0, metric_per_mm=0.005))
>>> report_numbers(d / "c.h5")["counts"] == {"planned": 2, "tested": 1, "ok": 1, "failed": 0, "not_tested": 1,
...                                          "tests": 1, "failed_tests": 0, "damaged_files": 0}
True
>>> write_report(d / "c.h5", d / "report").name
'report.html'
"""

from __future__ import annotations

import base64
import html
import io
import json
import logging
import math
import os
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from bendlab.console import dataset_warnings_collected

__all__ = ["REPORT_NAME", "ReportError", "report_numbers", "write_report", "write_report_with_numbers"]

log = logging.getLogger(__name__)

#: The report's file name inside ``out_dir``.
REPORT_NAME = "report.html"
#: A model trained at a tip force more than this fraction off the campaign's is for another load case (the
#: rig holds its force within 1 %): the report says so beside its curves.
FORCE_MATCH_FRAC = 0.01

#: Photo thumbnails are at most this wide, px (never enlarged).
THUMB_WIDTH_PX = 320

#: Resolution of the figures, dots per inch (figures are sized in inches for A4 at about 17 cm wide).
FIG_DPI = 110

#: When the plan's notes do not say which samples are on the grid, a diameter tested at least this often is a
#: grid diameter (a 5 x 5 grid tests each of its diameters up to 5 times; random tubes rarely share one).
GRID_MIN_COUNT = 3

#: The most test panels the force-trace figure draws (a bigger campaign: the first ones, and a note).
MAX_TRACE_PANELS = 96

#: A pause in a force trace longer than this many median sample intervals is drawn as a break in its line.
GAP_FACTOR = 5

#: Points along each model curve M(D, t).
CURVE_POINTS = 80

#: Colours of the diameter groups (matplotlib's tab10, as hex so the HTML legend can reuse them); grey for
#: samples that belong to no group.
GROUP_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#bcbd22",
                 "#17becf", "#7f7f7f")
NO_GROUP_COLOUR = "#9a9a9a"

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

#: Metadata keys shown in the header's own rows; any other key is listed under "other metadata".
_SHOWN_META = ("material", "printer", "operator", "schema_version", "software_version", "created_at",
               "updated_at", "force_target_n", "free_length_mm", "simulated", "plan", "calibration", "skipped")


class ReportError(ValueError):
    """Input a report cannot be made from: a model of another material, both or a bad ``model``, a bad row of
    ``comparison`` or ``tubes``, an ``out_dir`` that is a file.  The message names what is wrong."""


Progress = Callable[[str, int, int], None]


# ---- reading ----------------------------------------------------------------------------------------------

@dataclass
class _Loaded:
    """One stored test read with its arrays (photo, traces, vision, config)."""

    entry: Any  # dataset.TestEntry
    group: int | None


@dataclass
class _Inputs:
    """What the report is made from: the campaign as the dataset layer reads it, and the model."""

    path: Path
    meta: dict
    table: Any  # pandas.DataFrame, dataset.load
    entries: list  # readable tests (scalars), by sample then attempt
    chosen: dict  # sample id -> the test that represents it
    damaged: list[tuple[str, str]]
    notes: list[str]
    sha256: str | None
    model: Any = None
    model_path: str | None = None
    model_notes: list[str] = field(default_factory=list)
    loaded: list = field(default_factory=list)  # list of _Loaded, once the tests are read with their arrays


def _read_campaign(campaign_path) -> _Inputs:
    import dataset
    from dataset.integrity import file_sha256
    from dataset.store import choose_sample_entries

    path = Path(campaign_path)
    with dataset_warnings_collected() as notes:
        meta = dataset.load_metadata(path)
        table = dataset.load(path)
        scan = dataset.scan_report(path)
    entries = sorted(scan.entries, key=lambda e: (e.sample_id, e.attempt))
    sha = file_sha256(path) if path.is_file() else None
    if sha is None:
        notes.append(f"{path.name}: the campaign file (the index) is missing; the report reads the test files")
    return _Inputs(path=path, meta=meta, table=table, entries=entries, chosen=choose_sample_entries(entries),
                   damaged=list(scan.damaged), notes=list(dict.fromkeys(notes)), sha256=sha)


def _attach_model(inputs: _Inputs, model, model_path) -> None:
    """Load and check the model: refused when trained on another material."""
    if model is not None and model_path is not None:
        raise ReportError("give model or model_path, not both")
    if model_path is not None:
        from design.models import load_model

        model = load_model(model_path)  # ModelFileError (a ValueError) names the file and what is wrong
        inputs.model_path = str(model_path)
    if model is None:
        return
    if not callable(getattr(model, "metric_per_mm", None)) or not callable(getattr(model, "thickness_bounds_mm", None)):
        raise ReportError(f"model {model!r} is not a thickness model (design.models.ThicknessModel)")
    trained = (getattr(model, "provenance", None) or {}).get("campaign") or {}
    material, ours = trained.get("material"), inputs.meta.get("material")
    where = f"model file {model_path}" if model_path is not None else "the model"
    if material is not None and material != ours:
        raise ReportError(f"{where} was trained on material {material!r}, but campaign {inputs.path} is of "
                          f"{ours!r}: give the model of {ours!r} (`bendlab train {inputs.path} --out ...`)")
    if material is None:
        inputs.model_notes.append(f"{where} does not record the material it was trained on; it is drawn as if "
                                  f"of {ours!r}")
    if trained.get("sha256") and inputs.sha256 and trained["sha256"] != inputs.sha256:
        inputs.model_notes.append(f"{where} was trained on another campaign file ({trained.get('path', '?')}, "
                                  f"sha256 {trained['sha256'][:12]}...), not this one")
    target = inputs.meta.get("force_target_n")
    if target and abs(model.force_n / target - 1) > FORCE_MATCH_FRAC:
        inputs.model_notes.append(f"{where} was trained at a tip force of {model.force_n:g} N; this campaign "
                                  f"holds {target:g} N, so its curves are for another load case")
    inputs.model = model


def _load_tests(inputs: _Inputs, progress: Progress | None) -> list:
    """Every readable test with its arrays; a test found damaged only now (a checksum) joins the damaged."""
    import dataset

    out = []
    for k, e in enumerate(inputs.entries):
        if progress is not None:
            progress("reading the tests", k, len(inputs.entries))
        try:
            out.append(dataset.load_test(inputs.path, e.test_id, arrays=True))
        except dataset.DamagedFileError as exc:
            inputs.damaged.append((exc.file, exc.reason))
        except KeyError as exc:  # removed since it was listed (a repair running beside us)
            inputs.damaged.append((e.file_name, f"no longer readable ({exc})"))
    inputs.damaged = sorted(dict(inputs.damaged).items())
    return out


# ---- the numbers ------------------------------------------------------------------------------------------

def _finite(x) -> bool:
    return x is not None and isinstance(x, (int, float, np.floating)) and math.isfinite(float(x))


def _grid(inputs: _Inputs) -> tuple[list[float], list[int | None], list[bool]]:
    """The grid diameters and, per row of the table, its group (index into them, or None) and whether it is a
    grid sample.

    A sample is on the grid when its plan notes say so (``grid D i/n``; ``bendlab campaign run`` stores them);
    without notes, when its diameter was tested at least :data:`GRID_MIN_COUNT` times.  A sample off the grid
    joins the nearest grid diameter within half the grid's spacing, else no group (grey).  A campaign with no
    grid at all (imported bench data) is grouped by its distinct diameters, or five bins over its range.
    """
    table = inputs.table
    d = np.round(table["diameter_mm"].to_numpy(dtype=float), 3)
    plan_notes = {sid: str(e.notes.get("plan_notes", "")) for sid, e in inputs.chosen.items()}
    ids = table["sample_id"].astype(str).tolist()
    if any(plan_notes.values()):
        on_grid = [plan_notes.get(s, "").startswith("grid") for s in ids]
    else:
        values, counts = np.unique(d[np.isfinite(d)], return_counts=True)
        common = set(values[counts >= GRID_MIN_COUNT].tolist())
        on_grid = [bool(x in common) for x in d]
    grid = sorted({float(x) for x, g in zip(d, on_grid) if g and math.isfinite(x)})
    if not grid:
        distinct = sorted({float(x) for x in d if math.isfinite(x)})
        if len(distinct) <= 6:
            grid = distinct
        elif distinct:
            grid = [float(v) for v in np.linspace(distinct[0], distinct[-1], 5).round(2)]
        reach = (np.min(np.diff(grid)) / 2 if len(grid) > 1 else math.inf) if grid else 0.0
    else:
        reach = np.min(np.diff(grid)) / 2 if len(grid) > 1 else 0.1 * grid[0]
    groups: list[int | None] = []
    for x, g in zip(d, on_grid):
        if not grid or not math.isfinite(x):
            groups.append(None)
            continue
        k = int(np.argmin([abs(x - v) for v in grid]))
        groups.append(k if g or abs(x - grid[k]) <= reach * (1 + 1e-9) else None)
    return grid, groups, on_grid


def _stats(residual: np.ndarray, relative: np.ndarray) -> dict:
    n = int(residual.size)
    if n == 0:
        return {"n": 0, "rms_per_mm": None, "max_abs_per_mm": None, "rms_pct": None, "max_abs_pct": None}
    return {"n": n, "rms_per_mm": float(np.sqrt(np.mean(residual**2))), "max_abs_per_mm": float(np.max(np.abs(residual))),
            "rms_pct": float(100 * np.sqrt(np.mean(relative**2))), "max_abs_pct": float(100 * np.max(np.abs(relative)))}


def _model_metric(model, d, t) -> np.ndarray:
    """The model's M (rad/mm) at each (D, t); NaN where it has none (t > D/2, a diameter with no wall)."""
    out = np.full(np.shape(d), np.nan)
    ok = np.isfinite(d) & np.isfinite(t) & (d > 0) & (t > 0) & (t <= d / 2)
    if np.any(ok):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # extrapolation: the residual plot shows it for what it is
            out[ok] = model.metric_per_mm(d[ok], t[ok])
    return out


def _curves(model, grid: list[float]) -> list[dict]:
    """M(D, t) of the model over its printable walls at each grid diameter."""
    curves = []
    for k, dg in enumerate(grid):
        try:
            lo, hi = (float(v) for v in model.thickness_bounds_mm(dg))
        except ValueError:  # a diameter with no wall around the model's minimum bore
            continue
        t = np.linspace(lo, hi, CURVE_POINTS) if hi > lo else np.array([lo])
        m = _model_metric(model, np.full_like(t, dg), t)
        curves.append({"group": k, "diameter_mm": dg, "thickness_mm": t.tolist(), "metric_per_mm": m.tolist()})
    return curves


def _numbers(inputs: _Inputs) -> dict:
    """The report's numbers (see :func:`report_numbers`), from what was read."""
    import recordkit

    meta, table = inputs.meta, inputs.table
    grid, groups, on_grid = _grid(inputs)
    d = table["diameter_mm"].to_numpy(dtype=float)
    t = table["thickness_mm"].to_numpy(dtype=float)
    m = table["metric_per_mm"].to_numpy(dtype=float)
    status = table["status"].astype(str).to_numpy()
    ok = (status == "ok") & np.isfinite(m)
    model = inputs.model
    m_model = _model_metric(model, d, t) if model is not None else np.full_like(m, np.nan)
    residual = m - m_model
    relative = m / m_model - 1
    attempts = Counter(e.sample_id for e in inputs.entries)
    damaged_ids = {name.split(".")[0] for name, _ in inputs.damaged}
    samples = []
    for i, sid in enumerate(table["sample_id"].astype(str)):
        chosen = inputs.chosen.get(sid)
        samples.append({
            "sample_id": sid, "test_id": chosen.test_id if chosen is not None else None,
            "attempts": int(attempts.get(sid, 0)), "status": status[i], "reason": str(table["reason"].iloc[i]),
            "diameter_mm": d[i], "thickness_mm": t[i], "metric_per_mm": m[i],
            "phi_rad": float(table["phi_rad"].iloc[i]), "arc_length_mm": float(table["arc_length_mm"].iloc[i]),
            "on_grid": bool(on_grid[i]), "group": groups[i],
            "group_diameter_mm": None if groups[i] is None else grid[groups[i]],
            "model_metric_per_mm": m_model[i] if ok[i] else None,
            "residual_per_mm": residual[i] if ok[i] else None,
            "residual_rel": relative[i] if ok[i] else None,
            "damaged_file": sid in damaged_ids,
        })
    fit = None
    if model is not None:
        use = ok & np.isfinite(m_model)
        per_group = []
        for k, dg in enumerate(grid):
            sel = use & np.array([g == k for g in groups])
            per_group.append({"group": k, "diameter_mm": dg, **_stats(residual[sel], relative[sel])})
        fit = {"all": _stats(residual[use], relative[use]), "per_group": per_group}
    plan = list(meta.get("plan") or [])
    tested = set(table["sample_id"].astype(str))
    n_ok = int((status == "ok").sum())
    counts = {"planned": len(plan) or len(table), "tested": int(len(table)), "ok": n_ok,
              "failed": int(len(table) - n_ok), "not_tested": sum(1 for s in plan if s not in tested),
              "tests": len({e.file_name for e in inputs.entries} | {name for name, _ in inputs.damaged}),
              "failed_tests": sum(1 for e in inputs.entries if e.status != "ok"),
              "damaged_files": len(inputs.damaged)}
    failed = [{"test_id": e.test_id, "sample_id": e.sample_id, "attempt": e.attempt, "status": e.status,
               "reason": e.reason, "interrupted": bool(e.interrupted), "finished_at": e.finished_at,
               "sample_status": inputs.chosen[e.sample_id].status}
              for e in inputs.entries if e.status != "ok"]
    hashes = Counter(e.config_hash for e in inputs.entries if e.config_hash)
    started = [e.started_at for e in inputs.entries if e.started_at]
    finished = [e.finished_at for e in inputs.entries if e.finished_at]
    campaign = {
        "file": inputs.path.name, "path": str(inputs.path), "sha256": inputs.sha256,
        **{k: meta.get(k) for k in ("material", "simulated", "operator", "printer", "created_at", "updated_at",
                                     "software_version", "schema_version", "force_target_n", "free_length_mm")},
        "first_test_started_at": min(started, default=None), "last_test_finished_at": max(finished, default=None),
        "config_hashes": dict(hashes.most_common()),
        "calibration": meta.get("calibration"),
        "skipped": dict(meta.get("skipped") or {}),
        "other_metadata": {k: v for k, v in meta.items() if k not in _SHOWN_META},
    }
    model_info = None
    if model is not None:
        prov = getattr(model, "provenance", {}) or {}
        model_info = {"path": inputs.model_path, "method": model.method,
                      "material": (prov.get("campaign") or {}).get("material"),
                      "trained_on": {k: (prov.get("campaign") or {}).get(k) for k in ("path", "sha256")},
                      "trained_at": prov.get("trained_at"), "software_version": prov.get("software_version"),
                      "force_n": model.force_n, "free_length_mm": model.free_length_mm,
                      "t_range_mm": [model.envelope.t_min_mm, model.envelope.t_max_mm],
                      "min_bore_mm": model.envelope.min_bore_mm,
                      "fit": fit, "curves": _curves(model, grid), "notes": list(inputs.model_notes)}
    return recordkit.json_safe({
        "report_software_version": recordkit.software_version(),
        "campaign": campaign,
        "counts": counts,
        "grid_diameters_mm": grid,
        "samples": samples,
        "model": model_info,
        "failed_tests": failed,
        "damaged": [{"file": f, "reason": r} for f, r in inputs.damaged],
        "notes": list(inputs.notes),
    })


def report_numbers(campaign_path, *, model=None) -> dict:
    """The numbers the report shows, JSON-able (NaN as None).

    Parameters
    ----------
    campaign_path : path
        The campaign file (``campaigns/tpu-a.h5``).
    model : ThicknessModel, path or None
        A model (:class:`design.models.ThicknessModel`) or its file, for the model curves and the residuals.

    Returns
    -------
    dict
        ``campaign`` (file, sha256, material, dates, operator, printer, ``config_hashes``: hash -> tests,
        ``other_metadata``), ``counts`` (planned, tested, ok, failed, not_tested samples; tests, failed_tests,
        damaged_files), ``grid_diameters_mm``, ``samples`` (per row of :func:`dataset.load`: ``sample_id``,
        ``test_id``, ``diameter_mm``, ``thickness_mm`` (mm), ``metric_per_mm`` (rad/mm), ``status``, ``group``
        (index into ``grid_diameters_mm`` or None), ``on_grid``, and with a model ``model_metric_per_mm``,
        ``residual_per_mm`` (measured - model, rad/mm) and ``residual_rel`` (measured / model - 1) for ok
        samples), ``model`` (None, or method, material, provenance, ``fit``: RMS and max of the residuals, all
        and per grid diameter, and ``curves``: M(D, t) per grid diameter), ``failed_tests`` (every attempt not
        ok: status, reason, attempt), ``damaged`` (file, reason) and ``notes``.  ``damaged`` lists the test
        files that do not read or whose size differs from the index's record (:func:`dataset.scan_report`);
        :func:`write_report` also reads every photo and trace, so it may find more (a checksum that fails).

    Raises
    ------
    dataset.CampaignError
        Not a campaign, or one whose metadata cannot be read.
    design.models.ModelFileError
        A model file that cannot be used.
    ReportError
        A model of another material (see the module docstring).
    """
    inputs = _read_campaign(campaign_path)
    if isinstance(model, (str, os.PathLike)):
        _attach_model(inputs, None, model)
    else:
        _attach_model(inputs, model, None)
    return _numbers(inputs)


# ---- figures ----------------------------------------------------------------------------------------------

def _figure(width_in: float, height_in: float):
    from matplotlib.figure import Figure

    # a Figure of its own (no pyplot): no global state, nothing opens a window, safe beside the service
    return Figure(figsize=(width_in, height_in), dpi=FIG_DPI)


def _png_of(fig) -> bytes:
    buf = io.BytesIO()
    # no "Software" text chunk: the report carries no address of any kind, not even inside an image
    fig.savefig(buf, format="png", dpi=FIG_DPI, metadata={"Software": None})
    return buf.getvalue()


def _colour(group: int | None) -> str:
    return NO_GROUP_COLOUR if group is None else GROUP_COLOURS[group % len(GROUP_COLOURS)]


def _metric_figure(numbers: dict) -> bytes:
    """M against t, one colour per grid diameter, the model's curves when there is a model."""
    from matplotlib.lines import Line2D

    fig = _figure(7.2, 4.6)
    ax = fig.add_subplot()
    grid = numbers["grid_diameters_mm"]
    rows = [s for s in numbers["samples"] if s["status"] == "ok" and _finite(s["metric_per_mm"])]
    for group, on_grid in sorted({(s["group"], s["on_grid"]) for s in rows}, key=repr):
        sel = [s for s in rows if (s["group"], s["on_grid"]) == (group, on_grid)]
        c = _colour(group)
        ax.scatter([s["thickness_mm"] for s in sel], [s["metric_per_mm"] for s in sel], s=30, zorder=3,
                   marker="o", linewidths=1.2, facecolors=c if on_grid else "none", edgecolors=c)
    model = numbers["model"]
    for curve in (model["curves"] if model else []):
        m = np.array([np.nan if v is None else v for v in curve["metric_per_mm"]], dtype=float)
        ax.plot(curve["thickness_mm"], m, color=_colour(curve["group"]), lw=1.6, zorder=2)
    if rows and all(s["metric_per_mm"] > 0 for s in rows):
        ax.set_yscale("log")
    handles = [Line2D([], [], color=_colour(k), marker="o", ls="-" if model else "none", label=f"D = {dg:g} mm")
               for k, dg in enumerate(grid)]
    if any(not s["on_grid"] and s["group"] is not None for s in rows):
        handles.append(Line2D([], [], color="k", marker="o", mfc="none", ls="none",
                              label="off the grid (nearest grid D)"))
    if any(s["group"] is None for s in rows):
        handles.append(Line2D([], [], color=NO_GROUP_COLOUR, marker="o", mfc="none", ls="none", label="no grid D near"))
    if handles:
        ax.legend(handles=handles, fontsize=7, loc="best")
    ax.set_xlabel("wall thickness t (mm)")
    ax.set_ylabel("M = phi / s (rad/mm)")
    ax.grid(True, which="both", alpha=0.25)
    ax.set_title(f"measured M, ok samples ({len(rows)}); " + (f"lines: model {model['method']}" if model
                                                              else "no model given"), fontsize=9)
    fig.tight_layout()
    return _png_of(fig)


def _residual_figure(numbers: dict) -> bytes:
    fig = _figure(7.2, 3.2)
    a1, a2 = fig.subplots(1, 2)
    for s in numbers["samples"]:
        if s["residual_per_mm"] is None:
            continue
        c = _colour(s["group"])
        face = c if s["on_grid"] else "none"
        a1.scatter(s["thickness_mm"], s["residual_per_mm"], s=22, facecolors=face, edgecolors=c)
        a2.scatter(s["thickness_mm"], 100 * s["residual_rel"], s=22, facecolors=face, edgecolors=c)
    for ax, label in ((a1, "M measured - model (rad/mm)"), (a2, "M measured / model - 1 (%)")):
        ax.axhline(0, color="k", lw=0.8)
        ax.set_xlabel("wall thickness t (mm)")
        ax.set_ylabel(label, fontsize=8)
        ax.grid(True, alpha=0.25)
        ax.tick_params(labelsize=7)
    a1.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
    fig.tight_layout()
    return _png_of(fig)


def _band_frac(entry) -> float:
    """The hold band the test ran with (its stored rig config), else the rig's default."""
    hold = (entry.config or {}).get("hold") or {}
    frac = hold.get("band_frac")
    if _finite(frac) and 0 < float(frac) < 1:
        return float(frac)
    from rig.config import HoldConfig

    return float(HoldConfig.model_fields["band_frac"].default)


def _trace_parts(entry, target_n: float | None):
    """(time s, force N, filtered force N, hold mask, target N, band fraction) of a test, or None."""
    tr = entry.traces or {}
    if "time_s" not in tr or "force_n" not in tr or len(tr["time_s"]) < 2:
        return None
    time_s = np.asarray(tr["time_s"], dtype=float)
    force = np.asarray(tr["force_n"], dtype=float)
    filtered = np.asarray(tr.get("force_filtered_n", force), dtype=float)
    names = list(entry.phase_names)
    phase = np.asarray(tr.get("phase", np.zeros(time_s.size)), dtype=int)
    hold = phase == names.index("hold") if "hold" in names else np.zeros(time_s.size, bool)
    target = entry.force_target_n if _finite(entry.force_target_n) else target_n
    return time_s, force, filtered, hold, target, _band_frac(entry)


def _with_breaks(time_s: np.ndarray, *series: np.ndarray) -> tuple[np.ndarray, ...]:
    """The arrays with a NaN put in each pause of the recording (a step over :data:`GAP_FACTOR` times the
    median step), so a plot breaks its line there instead of drawing a straight one across."""
    dt = np.diff(time_s)
    typical = float(np.median(dt[dt > 0])) if np.any(dt > 0) else 0.0
    gaps = np.flatnonzero(dt > GAP_FACTOR * typical) + 1 if typical > 0 else np.array([], dtype=int)
    return tuple(np.insert(np.asarray(a, dtype=float), gaps, np.nan) for a in (time_s, *series))


def _hold_figure(loaded: list[_Loaded], target_n) -> tuple[bytes | None, int, float | None]:
    """The filtered force relative to the target through the hold, every ok test overlaid, with the band.

    Returns the PNG (None without any hold), how many tests it draws and the band (fraction of the target).
    """
    fig = _figure(7.2, 3.4)
    ax = fig.add_subplot()
    n, bands, devs = 0, set(), []
    for item in loaded:
        e = item.entry
        parts = _trace_parts(e, target_n) if e.status == "ok" else None
        if parts is None:
            continue
        time_s, _, filtered, hold, target, band = parts
        if not hold.any() or not _finite(target):
            continue
        first, last = np.flatnonzero(hold)[[0, -1]]
        window = slice(first, last + 1)
        dev = np.where(hold[window], 100 * (filtered[window] / target - 1), np.nan)  # a lost hold: a break
        t, dev = _with_breaks(time_s[window] - time_s[first], dev)
        ax.plot(t, dev, color=_colour(item.group), lw=0.9, alpha=0.8)
        devs.append(np.abs(dev[np.isfinite(dev)]))
        bands.add(round(band, 6))
        n += 1
    if not n:
        return None, 0, None
    band = max(bands)
    # the band readable: the axis shows the bulk of the excursions, at least 3 and at most 10 bands wide
    spread = float(np.percentile(np.concatenate(devs), 99)) if devs else 0.0
    lim = min(10 * 100 * band, max(3 * 100 * band, 1.1 * spread))
    ax.set_ylim(-lim, lim)
    ax.axhspan(-100 * band, 100 * band, color="#2ca02c", alpha=0.12, lw=0)
    for y in (-100 * band, 100 * band):
        ax.axhline(y, color="#2ca02c", lw=0.8, ls="--")
    ax.set_xlabel("time since the hold began (s)")
    ax.set_ylabel("filtered force / target - 1 (%)")
    ax.set_title(f"hold of {n} ok tests; band +/- {100 * band:g} % of the target" +
                 (" (bands differ between tests: the widest shown)" if len(bands) > 1 else ""), fontsize=9)
    ax.grid(True, alpha=0.25)
    fig.tight_layout()
    return _png_of(fig), n, band


def _traces_figure(loaded: list[_Loaded], target_n) -> tuple[bytes | None, int]:
    """Small multiples: each test's whole force trace, the hold shaded, the target and its band dashed."""
    items = [(it, p) for it in loaded if (p := _trace_parts(it.entry, target_n)) is not None][:MAX_TRACE_PANELS]
    if not items:
        return None, 0
    cols = 6
    rows = math.ceil(len(items) / cols)
    fig = _figure(7.4, 1.15 * rows + 0.3)
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    for ax, (it, (time_s, force, filtered, hold, target, band)) in zip(axes, items):
        e = it.entry
        t, f_raw, f_filtered = _with_breaks(time_s, force, filtered)
        ax.plot(t, f_raw, color="#bbbbbb", lw=0.5)
        ax.plot(t, f_filtered, color=_colour(it.group), lw=0.8)
        if hold.any():
            ax.axvspan(time_s[hold][0], time_s[hold][-1], color="#2ca02c", alpha=0.12, lw=0)
        if _finite(target):
            for y in (target * (1 - band), target * (1 + band)):
                ax.axhline(y, color="#2ca02c", lw=0.5, ls="--")
        ax.set_title(f"{e.test_id} {e.status}", fontsize=6, color="k" if e.status == "ok" else "#c00000", pad=2)
        ax.tick_params(labelsize=5, length=2, pad=1)
        ax.locator_params(nbins=3)
    for ax in axes[len(items):]:
        ax.set_axis_off()
    # a fixed layout: tight_layout over dozens of panels costs seconds and gains nothing here
    height = fig.get_figheight()
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.3 / height, top=1 - 0.12 / height, wspace=0.4,
                        hspace=0.55)
    fig.supxlabel("time (s)", fontsize=7, y=0.02 / height * 3)
    fig.supylabel("force (N)", fontsize=7, x=0.005)
    return _png_of(fig), len(items)


def _thumbnail(entry) -> bytes:
    """The photo, shrunk to :data:`THUMB_WIDTH_PX`, with its measured centerline drawn by the service's overlay
    (drawn after shrinking, the centerline scaled with the photo, so the line stays a line)."""
    import cv2

    from bendlab.images import overlay_rgb, png_bytes

    img = np.asarray(entry.photo)
    h, w = img.shape[:2]
    vision = entry.vision
    if w > THUMB_WIDTH_PX:
        size = (THUMB_WIDTH_PX, max(1, round(h * THUMB_WIDTH_PX / w)))
        small = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
        if vision is not None and vision.get("centerline_px") is not None:
            scale = np.array([size[1] / h, size[0] / w])  # (row, col)
            vision = {**vision, "centerline_px": np.asarray(vision["centerline_px"], dtype=float) * scale}
        img = small
    return png_bytes(overlay_rgb(img, vision))


def _plot_bytes(path, what: str) -> bytes:
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ReportError(f"{what}: cannot read its plot {p} ({exc.strerror or exc})") from None
    if not data.startswith(_PNG_SIGNATURE):
        raise ReportError(f"{what}: its plot {p} is not a PNG file")
    return data


# ---- the caller's tables ----------------------------------------------------------------------------------

def _comparison_rows(comparison) -> list[dict]:
    rows = []
    for k, row in enumerate(comparison or []):
        if hasattr(row, "summary"):  # a design.models.CVResult
            row = row.summary()
        if not isinstance(row, dict) or "method" not in row:
            raise ReportError(f"comparison row {k + 1} is not a dict with a 'method' (give the rows "
                              "design.models.compare or `bendlab models compare --json` give)")
        rows.append(row)
    return rows


#: The tube row's fields: (key, other accepted key); ``tube`` is what the demo's rows call the name.
_TUBE_KEYS = (("name", "tube"), ("method", None), ("wall_min_mm", None), ("wall_max_mm", None),
              ("predicted_max_deviation_pct", None), ("max_deviation_pct", None), ("pass", None), ("plot", None))


def _tube_rows(tubes) -> list[dict]:
    rows = []
    for k, row in enumerate(tubes or []):
        if not isinstance(row, dict):
            raise ReportError(f"tube {k + 1} is not a dict")
        out = {key: row.get(key, row.get(alt) if alt else None) for key, alt in _TUBE_KEYS}
        if not out["name"]:
            raise ReportError(f"tube {k + 1} has no name (key 'name')")
        out["rms_deviation_pct"] = row.get("rms_deviation_pct")
        out["problems"] = [str(p) for p in row.get("problems") or []]
        out["png"] = None if out["plot"] is None else _plot_bytes(out["plot"], f"tube {out['name']!r}")
        rows.append(out)
    return rows


# ---- HTML -------------------------------------------------------------------------------------------------

_CSS = """
:root { color-scheme: light; }
* { box-sizing: border-box; }
body { font: 10.5pt/1.4 "DejaVu Sans", "Helvetica Neue", Arial, sans-serif; color: #161616; background: #fff;
       max-width: 1120px; margin: 0 auto; padding: 18px 22px 40px; }
h1 { font-size: 18pt; margin: 0 0 4px; }
h2 { font-size: 13.5pt; margin: 0 0 8px; padding-bottom: 3px; border-bottom: 1.5px solid #444; }
h3 { font-size: 11pt; margin: 14px 0 6px; }
section { margin: 26px 0 0; }
p { margin: 4px 0 8px; }
.sub { color: #555; margin-bottom: 12px; }
table { border-collapse: collapse; margin: 6px 0 10px; font-size: 9pt; }
th, td { border: 1px solid #c8c8c8; padding: 2px 6px; text-align: left; vertical-align: top; }
th { background: #f1f1f1; font-weight: 600; }
td.num, th.num { text-align: right; font-variant-numeric: tabular-nums; }
table.kv th { width: 13em; }
code, .mono { font-family: "DejaVu Sans Mono", Menlo, Consolas, monospace; font-size: 8.5pt; word-break: break-all; }
.counts { display: flex; gap: 10px; flex-wrap: wrap; margin: 8px 0 4px; }
.count { border: 1px solid #bbb; border-radius: 4px; padding: 4px 12px; min-width: 7.5em; text-align: center; }
.count b { display: block; font-size: 16pt; }
.count.bad b { color: #b00000; }
figure { margin: 8px 0 12px; }
figure img { max-width: 100%; height: auto; border: 1px solid #ddd; }
figcaption { font-size: 8.5pt; color: #444; }
.thumbs { display: grid; grid-template-columns: repeat(auto-fill, minmax(160px, 1fr)); gap: 8px; }
.thumb { border: 1px solid #ccc; padding: 3px; font-size: 7.5pt; break-inside: avoid; }
.thumb img { width: 100%; height: auto; display: block; }
.thumb.bad { border-color: #c00000; }
.swatch { display: inline-block; width: 0.9em; height: 0.9em; border-radius: 50%; vertical-align: -0.1em; margin-right: 3px; }
.fail { color: #b00000; font-weight: 600; }
.pass { color: #17702a; font-weight: 600; }
.note { border-left: 3px solid #c98a00; padding: 2px 8px; margin: 4px 0; background: #fff8e6; }
.tube { break-inside: avoid; margin-bottom: 14px; }
.tube img { max-width: 100%; border: 1px solid #ddd; }
@media print {
  @page { size: A4; margin: 13mm 12mm; }
  body { max-width: none; padding: 0; font-size: 9pt; }
  section { break-before: page; margin-top: 0; }
  section.first { break-before: auto; }
  h2 { break-after: avoid; }
  figure, tr, .tube, .counts { break-inside: avoid; }
  .thumbs { grid-template-columns: repeat(4, 1fr); gap: 5px; }
  .note { background: none; }
  th { background: none; }
}
"""


def _e(x) -> str:
    return html.escape("" if x is None else str(x), quote=True)


def _fmt(v, fmt: str = "{:.4g}") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, float)):
        return fmt.format(v)
    return str(v)


def _attrs(ident: str = "", cls: str = "") -> str:
    return (f' id="{_e(ident)}"' if ident else "") + (f' class="{_e(cls)}"' if cls else "")


def _img(png: bytes, alt: str, *, ident: str = "") -> str:
    """An <img> of PNG bytes, embedded as a data: URI."""
    src = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
    return f'<img{_attrs(ident)} alt="{_e(alt)}" src="{src}">'


def _table(head: Iterable[tuple[str, bool]], rows: Iterable[Iterable[str]], *, ident: str = "", cls: str = "") -> str:
    """An HTML table; ``head`` is (title, numeric); cells are already HTML (escape them first)."""
    head = list(head)
    out = [f"<table{_attrs(ident, cls)}>",
           "<thead><tr>" + "".join(f'<th{_attrs(cls="num" if num else "")}>{_e(h)}</th>' for h, num in head)
           + "</tr></thead><tbody>"]
    for row in rows:
        out.append("<tr>" + "".join(f'<td{_attrs(cls="num" if num else "")}>{cell}</td>'
                                    for cell, (_, num) in zip(row, head)) + "</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def _kv(rows: list[tuple[str, str]]) -> str:
    """A two-column table of (label, HTML value) rows."""
    body = "".join(f"<tr><th>{_e(k)}</th><td>{v}</td></tr>" for k, v in rows)
    return f'<table class="kv"><tbody>{body}</tbody></table>'


def _header_html(numbers: dict, title: str, inputs: _Inputs, generated_at: str) -> str:
    c, n = numbers["campaign"], numbers["counts"]
    hashes = c["config_hashes"]
    hash_text = ("; ".join(f'<span class="mono">{_e(h)}</span> ({k} test{"s" if k != 1 else ""})'
                           for h, k in hashes.items()) if hashes else "none stored")
    calib = _calibration_text(inputs)
    rows = [
        ("material", _e(c["material"]) + (" (simulated rig)" if c["simulated"] else "")),
        ("campaign file", f'<span class="mono">{_e(c["file"])}</span>'),
        ("sha256", f'<span class="mono">{_e(c["sha256"] or "the campaign file is missing")}</span>'),
        ("created", _e(c["created_at"])), ("last updated", _e(c["updated_at"])),
        ("tests ran", f'{_e(c["first_test_started_at"] or "-")} to {_e(c["last_test_finished_at"] or "-")}'),
        ("operator", _e(c["operator"] or "not stored")), ("printer", _e(c["printer"] or "not stored")),
        ("load case", f'{_fmt(c["force_target_n"])} N tip force, {_fmt(c["free_length_mm"])} mm free length'),
        ("rig config hash", hash_text),
        ("camera calibration", calib),
        ("written by", f'{_e(c["software_version"])} (schema {_e(c["schema_version"])})'),
        ("this report", f'{_e(numbers["report_software_version"])}, {_e(generated_at)}'),
    ]
    other = c["other_metadata"]
    if other:
        rows.append(("other metadata", "<br>".join(f"<b>{_e(k)}</b>: {_e(_short_json(v))}" for k, v in other.items())))
    counts = [("planned", n["planned"], False), ("ok", n["ok"], False), ("failed", n["failed"], n["failed"] > 0),
              ("not tested", n["not_tested"], False), ("tests run", n["tests"], False),
              ("failed tests", n["failed_tests"], n["failed_tests"] > 0),
              ("damaged files", n["damaged_files"], n["damaged_files"] > 0)]
    boxes = "".join(f'<div class="count{" bad" if bad else ""}" id="count-{k.replace(" ", "-")}"><b>{v}</b>{_e(k)}</div>'
                    for k, v, bad in counts)
    return (f'<section class="first" id="campaign"><h1>{_e(title)}</h1>'
            f'<p class="sub">{_e(c["material"])} &middot; {_e(c["file"])} &middot; {n["ok"]} of {n["planned"]} '
            f'planned samples ok</p>'
            f'<h2>Campaign</h2>{_kv(rows)}'
            f'<h3>Samples</h3><div class="counts">{boxes}</div>'
            f'<p>Samples: planned, ok (the sample\'s last ok test), failed (tested, no ok test), not tested. '
            f'Tests: every stored attempt.</p></section>')


def _calibration_text(inputs: _Inputs) -> str:
    meta_cal = inputs.meta.get("calibration")
    parts = []
    if meta_cal:
        parts.append(f"campaign: {_e(_short_json(meta_cal))}")
    files = Counter()
    scales = Counter()
    for e in inputs.loaded:
        cam = (e.entry.config or {}).get("camera") or {}
        if cam.get("calibration"):
            files[str(cam["calibration"])] += 1
        mpp = (e.entry.photo_info or {}).get("mm_per_px")
        if _finite(mpp):
            scales[round(float(mpp), 6)] += 1
    parts += [f'file <span class="mono">{_e(f)}</span> ({k} tests)' for f, k in files.items()]
    if not files:
        scale = ", ".join(f"{s:g} mm/px ({k} tests)" for s, k in scales.most_common(3)) or "no photo scale stored"
        parts.append(f"no calibration file in the rig config; the photos' scale: {_e(scale)}")
    return "<br>".join(parts)


def _short_json(v, limit: int = 300) -> str:
    text = v if isinstance(v, str) else json.dumps(v, default=str, sort_keys=True)
    return text if len(text) <= limit else text[:limit] + " ..."


def _legend(numbers: dict) -> str:
    grid = numbers["grid_diameters_mm"]
    return " ".join(f'<span class="swatch" style="background:{_colour(k)}"></span>D = {dg:g} mm'
                    for k, dg in enumerate(grid))


def _metric_html(numbers: dict, fig: bytes) -> str:
    model = numbers["model"]
    n_ok = sum(1 for s in numbers["samples"] if s["status"] == "ok" and s["metric_per_mm"] is not None)
    what = (f"Lines: the model's M(D, t) (<b>{_e(model['method'])}</b>) over its printable walls "
            f"{_fmt(model['t_range_mm'][0])}-{_fmt(model['t_range_mm'][1])} mm at each grid diameter."
            if model else "<b>No model given</b> (<code>--model</code>): the measurements only.")
    notes = "".join(f'<p class="note">{_e(n)}</p>' for n in (model["notes"] if model else []))
    return (f'<section id="metric"><h2>M against t per diameter</h2>'
            f"<p>The measured bending metric M = phi / s of the {n_ok} ok samples against their wall. "
            f"Filled: the plan's grid; open: tubes off the grid, in the colour of the nearest grid diameter "
            f"(grey: none near). {what}</p>{notes}"
            f'<figure>{_img(fig, "M against t per diameter", ident="fig-metric")}'
            f"<figcaption>{_legend(numbers)}</figcaption></figure></section>")


def _residual_html(numbers: dict, fig: bytes | None) -> str:
    model = numbers["model"]
    if model is None:
        return ('<section id="residuals"><h2>Fit residuals</h2><p><b>No model given</b>: pass <code>--model</code> '
                "(a model file from <code>bendlab train</code>) for the model's residuals on this campaign.</p>"
                "</section>")
    fit = model["fit"]
    head = [("diameter", False), ("samples", True), ("RMS rad/mm", True), ("max |.| rad/mm", True),
            ("RMS %", True), ("max |.| %", True)]

    def row(label, s):
        return [label, _fmt(s["n"], "{:d}"), _fmt(s["rms_per_mm"], "{:.3e}"), _fmt(s["max_abs_per_mm"], "{:.3e}"),
                _fmt(s["rms_pct"], "{:.2f}"), _fmt(s["max_abs_pct"], "{:.2f}")]

    rows = [row("<b>all ok samples</b>", fit["all"])]
    rows += [row(f'<span class="swatch" style="background:{_colour(g["group"])}"></span>D = {g["diameter_mm"]:g} mm',
                 g) for g in fit["per_group"]]
    worst = sorted((s for s in numbers["samples"] if s["residual_rel"] is not None),
                   key=lambda s: -abs(s["residual_rel"]))[:5]
    worst_rows = [[_e(s["sample_id"]), _fmt(s["diameter_mm"], "{:g}"), _fmt(s["thickness_mm"], "{:g}"),
                   _fmt(s["metric_per_mm"], "{:.5f}"), _fmt(s["model_metric_per_mm"], "{:.5f}"),
                   _fmt(100 * s["residual_rel"], "{:+.2f}")] for s in worst]
    return (f'<section id="residuals"><h2>Fit residuals</h2>'
            f"<p>Measured M minus the model's M at each ok sample's (D, t) (<b>{_e(model['method'])}</b>), and "
            f"relative to the model's M. Samples off the grid count in the group of their nearest grid diameter.</p>"
            f'<figure>{_img(fig, "fit residuals", ident="fig-residuals")}</figure>'
            + _table(head, rows, ident="residual-table")
            + "<h3>Largest relative residuals</h3>"
            + _table([("sample", False), ("D mm", True), ("t mm", True), ("M measured", True), ("M model", True),
                      ("residual %", True)], worst_rows, ident="worst-residuals")
            + "</section>")


def _cv_table(rows: list[dict], *, ident: str, picked: str | None = None) -> str:
    from design.models.validation import TABLE_COLUMNS

    cols = [(head, key, fmt) for head, key, fmt in TABLE_COLUMNS if any(key in r for r in rows)]
    head = [(h, k != "method") for h, k, _ in cols]
    body = []
    for r in rows:
        cells = []
        for _, key, fmt in cols:
            v = r.get(key)
            text = "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)
            if key == "method" and picked is not None and v == picked:
                text += " (picked)"
            cells.append(_e(text))
        body.append(cells)
    return _table(head, body, ident=ident)


def _models_html(numbers: dict, inputs: _Inputs, comparison: list[dict]) -> str:
    model = inputs.model
    parts = []
    if model is not None:
        info = numbers["model"]
        trained = info["trained_on"]
        same = (trained.get("sha256") == numbers["campaign"]["sha256"]) if trained.get("sha256") else None
        parts.append(_kv([
            ("model file", f'<span class="mono">{_e(info["path"] or "given by the caller")}</span>'),
            ("method", _e(info["method"])), ("material", _e(info["material"] or "not recorded")),
            ("trained", f'{_e(info["trained_at"] or "-")} by {_e(info["software_version"] or "-")}'),
            ("trained on", f'<span class="mono">{_e(trained.get("path") or "-")}</span>'
                           + ("" if same is None else " (this campaign file)" if same else " (another campaign file)")),
            ("load case", f'{_fmt(info["force_n"])} N, {_fmt(info["free_length_mm"])} mm free length'),
            ("printable walls", f'{_fmt(info["t_range_mm"][0])}-{_fmt(info["t_range_mm"][1])} mm, bore at least '
                                f'{_fmt(info["min_bore_mm"])} mm'),
        ]))
        cv = dict(getattr(model, "cv", {}) or {})
        if cv.get("candidates"):
            parts.append("<h3>Cross-validation stored in the model file</h3>"
                         f"<p>Selected by {_e(cv.get('selected_by', '-'))}: the candidates on its training campaign.</p>"
                         + _cv_table(list(cv["candidates"]), ident="model-cv", picked=cv.get("method")))
        elif cv.get("method"):
            parts.append("<h3>Cross-validation stored in the model file</h3>" + _cv_table([cv], ident="model-cv"))
        else:
            parts.append("<p>The model file carries no cross-validation figures.</p>")
    if comparison:
        parts.append("<h3>Methods compared (<code>models compare</code>)</h3>" + _cv_table(comparison, ident="comparison"))
    if not parts:
        return ""
    return ('<section id="models"><h2>Thickness models</h2><p>Leave-one-out and held-out figures '
            "(see <code>bendlab models compare</code>): achieved-M errors judged by the simulator's true material "
            "where known, else the forward M against the measurements.</p>" + "".join(parts) + "</section>")


def _tubes_html(tubes: list[dict]) -> str:
    if not tubes:
        return ""
    head = [("tube", False), ("method", False), ("wall mm", True), ("predicted max dev %", True),
            ("measured max dev %", True), ("measured RMS %", True), ("pass", False)]
    rows = [[_e(t["name"]), _e(t["method"]),
             f'{_fmt(t["wall_min_mm"], "{:.2f}")}-{_fmt(t["wall_max_mm"], "{:.2f}")}',
             _fmt(t["predicted_max_deviation_pct"], "{:.2f}"), _fmt(t["max_deviation_pct"], "{:.2f}"),
             _fmt(t["rms_deviation_pct"], "{:.2f}"),
             '<span class="pass">pass</span>' if t["pass"] else '<span class="fail">fail</span>'] for t in tubes]
    blocks = []
    for t in tubes:
        problems = "".join(f'<p class="note">{_e(p)}</p>' for p in t["problems"])
        fig = (_img(t["png"], f"verification of {t['name']}") if t["png"] is not None
               else "<p>No verification plot (the tube was not measured).</p>")
        blocks.append(f'<div class="tube"><h3>{_e(t["name"])} ({_e(t["method"])})</h3>{problems}{fig}</div>')
    return ('<section id="tubes"><h2>Designed tubes</h2><p>Each tube designed from the model, hollowed, bent '
            "and photographed; its verification plot shows the designed centerline dashed and the measured one "
            "solid.</p>" + _table(head, rows, ident="tubes-table") + "".join(blocks) + "</section>")


def _photos_html(thumbs: list[tuple[Any, bytes]], numbers: dict) -> str:
    if not thumbs:
        return ('<section id="photos"><h2>Photos</h2><p>No stored test has a photo (bench data imported without '
                "photos).</p></section>")
    by_sample = {s["sample_id"]: s for s in numbers["samples"]}
    cells = []
    for e, png in thumbs:
        s = by_sample.get(e.sample_id, {})
        m = e.metric_per_mm
        cap = (f'<b>{_e(e.test_id)}</b> <span class="{"pass" if e.status == "ok" else "fail"}">{_e(e.status)}</span>'
               f"<br>D {_fmt(e.diameter_mm, '{:g}')} t {_fmt(e.thickness_mm, '{:g}')} mm"
               + (f", M {m:.5f}" if _finite(m) else "")
               + ("" if s.get("test_id") in (None, e.test_id) else " (not the sample's chosen test)"))
        cells.append(f'<div class="thumb{"" if e.status == "ok" else " bad"}">'
                     f'{_img(png, f"photo of {e.test_id}")}{cap}</div>')
    return (f'<section id="photos"><h2>Photos</h2><p>{len(thumbs)} photos, the measured centerline drawn in red '
            "(tip circled, tip slope phi written), as the data service's overlay draws it.</p>"
            f'<div class="thumbs">{"".join(cells)}</div></section>')


def _hold_pauses(loaded: list[_Loaded]) -> tuple[int, float]:
    """How many tests' recordings pause during the hold (a step over :data:`GAP_FACTOR` median steps: the
    force control loop stalled) and the longest such pause, s.  Pauses elsewhere (the photo) are normal."""
    n, longest = 0, 0.0
    for it in loaded:
        parts = _trace_parts(it.entry, None)
        if parts is None or not parts[3].any():
            continue
        time_s, hold = parts[0], parts[3]
        dt = np.diff(time_s)
        if not np.any(dt > 0):
            continue
        in_hold = hold[1:] & hold[:-1]
        gaps = dt[in_hold & (dt > GAP_FACTOR * float(np.median(dt[dt > 0])))]
        if gaps.size:
            n, longest = n + 1, max(longest, float(gaps.max()))
    return n, longest


def _traces_html(hold_fig, n_hold, band, traces_fig, n_traces, loaded: list[_Loaded]) -> str:
    parts = ['<section id="traces"><h2>Force hold</h2>']
    if hold_fig is None and traces_fig is None:
        return parts[0] + "<p>No stored test has a force trace (bench data).</p></section>"
    n_paused, longest = _hold_pauses(loaded)
    if n_paused:
        parts.append(f'<p class="note">The recording of {n_paused} of {len(loaded)} tests pauses during the hold '
                     f"(the longest pause {longest:.2f} s on the rig's clock): the force control loop stalled "
                     "there. The lines break at pauses.</p>")
    if hold_fig is not None:
        parts.append(f"<p>The filtered force of each of the {n_hold} ok tests through its hold, relative to the "
                     f"target; the band (+/- {100 * band:g} %) shaded. Colours: the diameter groups.</p>"
                     f'<figure>{_img(hold_fig, "hold traces", ident="fig-hold")}</figure>')
    if traces_fig is not None:
        n_with = sum(1 for it in loaded if (it.entry.traces or {}).get("time_s") is not None)
        more = f" (the first {n_traces} of {n_with})" if n_traces < n_with else ""
        parts.append(f"<h3>Each test's force{more}</h3><p>Raw force grey, filtered coloured; the hold shaded, "
                     "the target's band dashed. Red titles: tests that did not end ok.</p>"
                     f'<figure>{_img(traces_fig, "force traces", ident="fig-traces")}</figure>')
    return "".join(parts) + "</section>"


def _failures_html(numbers: dict) -> str:
    failed, damaged, notes = numbers["failed_tests"], numbers["damaged"], numbers["notes"]
    parts = ['<section id="failures"><h2>Failed tests and damaged files</h2>']
    if failed:
        rows = [[_e(f["test_id"]), _fmt(f["attempt"], "{:d}"), f'<span class="fail">{_e(f["status"])}</span>',
                 _e(f["reason"]) + (" (interrupted)" if f["interrupted"] else ""),
                 _e("ok on a later attempt" if f["sample_status"] == "ok" else "left " + f["sample_status"])]
                for f in failed]
        parts.append(f"<p>{len(failed)} tests did not end ok.</p>"
                     + _table([("test", False), ("attempt", True), ("status", False), ("reason", False),
                               ("the sample", False)], rows, ident="failed-tests"))
    else:
        parts.append("<p>Every stored test ended ok.</p>")
    skipped = numbers["campaign"]["skipped"]
    if skipped:
        parts.append("<h3>Samples left failed</h3>" + _table(
            [("sample", False), ("last reason", False)],
            [[_e(sid), _e(why)] for sid, why in skipped.items()], ident="skipped"))
    if damaged:
        rows = [[f'<span class="mono">{_e(d["file"])}</span>', _e(d["reason"])] for d in damaged]
        parts.append(f"<h3>Damaged files ({len(damaged)})</h3><p>Left out of the photos and traces; the samples "
                     "table keeps what the index recorded (as <code>bendlab dataset show</code> does). "
                     "<code>bendlab dataset check --repair</code> moves them to quarantine.</p>"
                     + _table([("file", False), ("reason", False)], rows, ident="damaged-files"))
    if notes:
        parts.append("<h3>Notes from reading the campaign</h3>" + "".join(f'<p class="note">{_e(n)}</p>' for n in notes))
    return "".join(parts) + "</section>"


def write_report_with_numbers(campaign_path, out_dir, *, model_path=None, model=None, comparison=None, tubes=None,
                              title=None, progress: Progress | None = None) -> tuple[Path, dict]:
    """:func:`write_report`, also returning the numbers it shows (:func:`report_numbers`'s dict)."""
    import recordkit

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ReportError(f"--out {out} is a file; give a folder (the report is written as {out / REPORT_NAME})")
    rows = _comparison_rows(comparison)
    tube_rows = _tube_rows(tubes)
    inputs = _read_campaign(campaign_path)
    _attach_model(inputs, model, model_path)
    raw = _load_tests(inputs, progress)  # before the numbers: a checksum found failing now counts as damaged
    numbers = _numbers(inputs)
    group_of = {s["sample_id"]: s["group"] for s in numbers["samples"]}
    loaded = [_Loaded(e, group_of.get(e.sample_id)) for e in raw]
    inputs.loaded = loaded
    step = (lambda what: progress(what, 0, 0)) if progress is not None else (lambda what: None)
    step("drawing the figures")
    metric_fig = _metric_figure(numbers)
    residual_fig = _residual_figure(numbers) if numbers["model"] is not None else None
    target = inputs.meta.get("force_target_n")
    hold_fig, n_hold, band = _hold_figure(loaded, target)
    traces_fig, n_traces = _traces_figure(loaded, target)
    thumbs = []
    with_photo = [it.entry for it in loaded if it.entry.photo is not None]
    for k, e in enumerate(with_photo):
        if progress is not None:
            progress("photo thumbnails", k, len(with_photo))
        thumbs.append((e, _thumbnail(e)))
    step("writing the report")
    generated = recordkit.utc_now()
    heading = title or f"Campaign report: {numbers['campaign']['material']} ({numbers['campaign']['file']})"
    body = [
        _header_html(numbers, heading, inputs, generated),
        _metric_html(numbers, metric_fig),
        _residual_html(numbers, residual_fig),
        _models_html(numbers, inputs, rows),
        _tubes_html(tube_rows),
        _photos_html(thumbs, numbers),
        _traces_html(hold_fig, n_hold, band, traces_fig, n_traces, loaded),
        _failures_html(numbers),
    ]
    doc = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
           '<meta name="viewport" content="width=device-width, initial-scale=1">'
           f"<title>{_e(heading)}</title><style>{_CSS}</style></head>\n<body>\n"
           + "\n".join(b for b in body if b)
           + f'\n<footer><p class="sub">{_e(numbers["report_software_version"])}, {_e(generated)}</p></footer>'
           "\n</body></html>\n")
    out.mkdir(parents=True, exist_ok=True)
    target_path = out / REPORT_NAME
    from dataset.atomic import write_text_atomic

    write_text_atomic(target_path, doc)
    return target_path, numbers


def write_report(campaign_path, out_dir, *, model_path=None, model=None, comparison=None, tubes=None, title=None,
                 progress: Progress | None = None) -> Path:
    """Write the campaign's report, one self-contained HTML file, ``out_dir / "report.html"``.

    Parameters
    ----------
    campaign_path : path
        The campaign file (``campaigns/tpu-a.h5``).
    out_dir : path
        The folder to write into (created); an existing ``report.html`` is replaced (atomically).
    model_path : path, optional
        A model file (``bendlab train``): its curves M(D, t), the residuals and its stored cross-validation.
    model : ThicknessModel, optional
        The same, as a model object (not both).  Without either, the report shows the data and says so.
    comparison : list of dict (or design.models.CVResult), optional
        Rows of a methods comparison, as ``design.models.compare`` (``.summary()``) or ``bendlab models compare
        --json`` (``results``) give them; shown as the ``models compare`` table.
    tubes : list of dict, optional
        Designed tubes (the demo): ``name`` (or ``tube``), ``method``, ``wall_min_mm``, ``wall_max_mm`` (mm),
        ``predicted_max_deviation_pct``, ``max_deviation_pct`` (measured; None when not measured),
        ``pass`` (bool), ``plot`` (path of its verification PNG, designed dashed and measured solid, embedded;
        None when there is none); optionally ``rms_deviation_pct`` and ``problems`` (list of str).
    title : str, optional
        The report's heading (default: the material and the campaign file's name).
    progress : callable(str, int, int), optional
        Called with what is being done, how far and out of how many (0, 0 when not counted).

    Returns
    -------
    Path
        ``out_dir / "report.html"``.

    Raises
    ------
    dataset.CampaignError
        Not a campaign, or one whose metadata cannot be read (damaged test files do not raise: they are left
        out and listed).
    design.models.ModelFileError
        A model file that cannot be used.
    ReportError
        A model of another material, both ``model`` and ``model_path``, a bad ``comparison`` or ``tubes``
        row (a plot that is missing or not a PNG), an ``out_dir`` that is a file.
    """
    return write_report_with_numbers(campaign_path, out_dir, model_path=model_path, model=model,
                                     comparison=comparison, tubes=tubes, title=title, progress=progress)[0]
