"""The studio's tube page (``/studio/tube``): a straight tube's wall designed live for a target curve.

The page sends the diameter, the printed length, the design method and the control points the user drags;
:func:`target_curve_mm` turns them into the target centerline ``design.tube.design_tube`` takes, and the
answer is the designed wall t(s), the predicted curve under the rig's load and the shortfalls.  The files
(design.json, tube.stl, thickness.png) are written by :func:`bendlab.closed_loop.write_tube_design`, the
function ``bendlab design-tube`` uses, in a job (child process), so the page and the command write the
same files for the same target.

The target rule (said on the page too): the clamp is at (0, 0) with the tangent along +x, y toward the
deflection (down on the page, as the rig bends).  A cubic spline runs through (0, 0) and the control points
in order (parameter: chord length; first derivative (1, 0) at the clamp, natural at the last point), and
the curve is taken to the model's free length L by arc length: cut at L when longer, extended straight
along its tip tangent when shorter.  ``design_tube`` wants the arc length within 2 % of L; this makes it L.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from fastapi import Body, FastAPI, HTTPException
from pydantic import BaseModel, ConfigDict, ValidationError

#: Points of the resampled target handed to design_tube (every 0.5 mm of a 90 mm free length): far finer
#: than the tangent-angle fit of ``design.curves.fit_curve`` resolves, so the fit sees the drawn curve.
TARGET_SAMPLES = 181
#: Spline evaluations along the drawn curve for its arc length: chords of a smooth curve at this density
#: miss its length by < 1e-6 (relative), far under design_tube's 2 % tolerance.
DENSE_SAMPLES = 4001
#: At least two control points: with the clamp that is three points, the fewest that bend a spline.
MIN_CONTROL_POINTS = 2
#: More than a page's hand can drag usefully; bounds the work and the request size.
MAX_CONTROL_POINTS = 40
#: Control points farther than this many free lengths from the clamp are a slip of the mouse or a bad
#: script, not a curve (the resampled curve is at most L long anyway).
MAX_REACH_FREE_LENGTHS = 3.0
#: Consecutive control points closer than this (mm) make the spline's chord parameter degenerate.
MIN_POINT_GAP_MM = 1e-3
#: A sanity bound on the printed length: the hollowing grid spans the longest side, so at a metre even the
#: finest grid's cell is thicker than any printable wall.
MAX_LENGTH_MM = 1000.0
#: Hollowing grids accepted (nodes along the longest side); design.hollow refuses under 32.
GRID_RANGE = (32, 512)
#: design.hollow.hollow refuses walls under this many grid cells (its ``min_wall_cells`` default, which
#: ``hollow_design`` keeps): the files route says so before starting a job that would fail.
HOLLOW_MIN_WALL_CELLS = 2.0

#: A cut or an extension of the drawn curve shorter than this (mm) is not worth a note.
_SAY_LENGTH_MM = 0.05

Method = Literal["load-aware", "paper"]


class TubeRequest(BaseModel):
    """Body of ``POST /studio/api/tube/design``."""

    model_config = ConfigDict(extra="forbid")

    model: str
    diameter_mm: float
    length_mm: float = 100.0
    method: Method = "load-aware"
    control_points_mm: list[list[float]]


class TubeFilesRequest(TubeRequest):
    """Body of ``POST /studio/api/tube/files``: the design's body plus the hollowing grid."""

    grid: int = 256


@dataclass(frozen=True)
class TargetCurve:
    """The target centerline built from the control points.

    Attributes
    ----------
    points_mm : (TARGET_SAMPLES, 2) float, mm
        Clamp to tip, equally spaced in arc length over exactly the free length.
    drawn_length_mm : float, mm
        Arc length of the spline through the clamp and the control points.
    extended_mm : float, mm
        Straight length added along the tip tangent (0 when the drawn curve was cut).
    cut_mm : float, mm
        Length of the drawn curve dropped beyond the free length (0 when it was extended).
    """

    points_mm: np.ndarray
    drawn_length_mm: float
    extended_mm: float
    cut_mm: float

    def note(self) -> str:
        """What was done to the drawn curve, or "" when it was the free length already (within 0.05 mm)."""
        if self.extended_mm > _SAY_LENGTH_MM:
            return (f"the drawn curve is {self.drawn_length_mm:.1f} mm long: extended by {self.extended_mm:.1f} mm "
                    f"along its tip tangent to the free length")
        if self.cut_mm > _SAY_LENGTH_MM:
            return (f"the drawn curve is {self.drawn_length_mm:.1f} mm long: cut at the free length "
                    f"({self.cut_mm:.1f} mm beyond it dropped)")
        return ""


def target_curve_mm(control_points_mm, *, free_length_mm: float, n_points: int = TARGET_SAMPLES) -> TargetCurve:
    """The target centerline through the clamp and the control points, taken to the free length.

    A cubic spline through (0, 0) and the control points in order (parameter: chord length; first
    derivative (1, 0) at the clamp, so the curve leaves the clamp along +x; natural at the last point),
    resampled by arc length to exactly ``free_length_mm``: cut there when the drawn curve is longer,
    extended straight along its tip tangent when it is shorter.

    Parameters
    ----------
    control_points_mm : (N, 2) array_like, mm
        The dragged points, clamp frame (x along the clamped direction, y toward the deflection), N >= 2.
        Messages number them from 1, as the page labels them.
    free_length_mm : float, mm
        The model's free length L.
    n_points : int
        Points of the result.

    Returns
    -------
    TargetCurve

    Raises
    ------
    ValueError
        Naming ``control_points_mm``: too few or too many points, not [x, y] pairs, non-finite, too far
        from the clamp, two consecutive points (or the first and the clamp) in the same place, or a curve
        that turns back on itself (x must increase from the clamp to the tip).
    """
    from scipy.interpolate import CubicSpline

    free = float(free_length_mm)
    try:
        cp = np.asarray(control_points_mm, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("control_points_mm must be a list of [x, y] pairs in mm") from None
    if cp.ndim != 2 or cp.shape[1] != 2:
        raise ValueError("control_points_mm must be a list of [x, y] pairs in mm")
    if not MIN_CONTROL_POINTS <= len(cp) <= MAX_CONTROL_POINTS:
        raise ValueError(f"control_points_mm: give {MIN_CONTROL_POINTS} to {MAX_CONTROL_POINTS} points "
                         f"(got {len(cp)}); the clamp at (0, 0) is added by the server")
    if not np.all(np.isfinite(cp)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(cp), axis=1))[0])
        raise ValueError(f"control_points_mm: point {bad + 1} (control_points_mm[{bad}]) is not finite "
                         f"({cp[bad].tolist()}); give finite mm")
    reach = MAX_REACH_FREE_LENGTHS * free
    far = np.hypot(cp[:, 0], cp[:, 1]) > reach
    if far.any():
        bad = int(np.flatnonzero(far)[0])
        raise ValueError(f"control_points_mm: point {bad + 1} ({cp[bad, 0]:.1f}, {cp[bad, 1]:.1f}) mm is farther "
                         f"than {reach:.0f} mm ({MAX_REACH_FREE_LENGTHS:g} free lengths) from the clamp")
    pts = np.vstack([[0.0, 0.0], cp])
    chord = np.hypot(*np.diff(pts, axis=0).T)
    if np.any(chord < MIN_POINT_GAP_MM):
        i = int(np.flatnonzero(chord < MIN_POINT_GAP_MM)[0])
        what = "the clamp (0, 0)" if i == 0 else f"point {i}"
        raise ValueError(f"control_points_mm: point {i + 1} lies on {what}; move it at least {MIN_POINT_GAP_MM} mm "
                         "away")
    u = np.concatenate([[0.0], np.cumsum(chord)])
    spline = CubicSpline(u, pts, bc_type=((1, np.array([1.0, 0.0])), (2, np.zeros(2))))
    uu = np.linspace(0.0, u[-1], DENSE_SAMPLES)
    xy = spline(uu)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    drawn = float(s[-1])
    extended = cut = 0.0
    if drawn < free:
        tangent = spline(u[-1], 1)
        tangent = tangent / np.linalg.norm(tangent)
        extended = free - drawn
        xy = np.vstack([xy, xy[-1] + extended * tangent])
        s = np.concatenate([s, [free]])
    else:
        cut = drawn - free
    # the dense curve as far as L: where x stops increasing the tube turns back past 90 degrees
    used = s <= free
    back = np.flatnonzero(np.diff(xy[used, 0]) <= 0)
    if len(back):
        where = float(s[used][back[0]])
        raise ValueError(f"control_points_mm: the curve turns back on itself at s = {where:.1f} mm from the clamp; "
                         f"x must increase from the clamp to the tip (the rig bends a tube less than 90 degrees)")
    ss = np.linspace(0.0, free, int(n_points))
    points = np.column_stack([np.interp(ss, s, xy[:, 0]), np.interp(ss, s, xy[:, 1])])
    return TargetCurve(points_mm=points, drawn_length_mm=drawn, extended_mm=float(extended), cut_mm=float(cut))


@dataclass(frozen=True)
class _Checked:
    """What the checks of a request give: the model entry, the target curve and the printable walls (mm)."""

    entry: object  # bendlab.service.studio.workspace.ModelEntry
    target: TargetCurve
    bounds_mm: tuple[float, float]


def _sentence(exc: ValidationError) -> str:
    """Pydantic's errors as one readable sentence naming each field."""
    parts = []
    for err in exc.errors():
        field = ".".join(str(p) for p in err.get("loc", ())) or "body"
        msg = err.get("msg", "invalid")
        if err.get("type") == "extra_forbidden":
            msg = "is not a field of this request"
        elif err.get("type") == "missing":
            msg = "is required"
        parts.append(f"{field}: {msg}")
    return "; ".join(parts)


def _parse(body, cls):
    if not isinstance(body, dict):
        raise HTTPException(400, "the body must be a JSON object (see the route's schema)")
    try:
        return cls.model_validate(body)
    except ValidationError as exc:
        raise HTTPException(422, _sentence(exc)) from None


def check_request(req: TubeRequest, model, *, free_length_mm: float) -> tuple[float, float, TargetCurve]:
    """Check the numbers of a request against a model; returns (lo, hi) walls (mm) and the target curve.

    Raises ValueError with a sentence naming the field and its range.
    """
    env = model.envelope
    d_lo, d_hi = (float(v) for v in env.diameter_range_mm)
    d = req.diameter_mm
    if not math.isfinite(d):
        raise ValueError("diameter_mm must be a finite number of mm")
    if not d_lo <= d <= d_hi:
        raise ValueError(f"diameter_mm: {d:g} mm is outside the model's range, {d_lo:g}-{d_hi:g} mm "
                         "(the diameters its campaign measured)")
    lo, hi = (float(v) for v in model.thickness_bounds_mm(d))
    if hi < env.t_min_mm:
        raise ValueError(f"diameter_mm: {d:g} mm leaves no printable wall (the thinnest, {env.t_min_mm:g} mm, "
                         f"would close the {env.min_bore_mm:g} mm minimum bore)")
    length = req.length_mm
    if not math.isfinite(length) or not free_length_mm < length <= MAX_LENGTH_MM:
        raise ValueError(f"length_mm: {length:g} mm is outside the range: longer than the free length "
                         f"({free_length_mm:g} mm, the rest is gripped by the vise) and at most {MAX_LENGTH_MM:g} mm")
    target = target_curve_mm(req.control_points_mm, free_length_mm=free_length_mm)
    return lo, hi, target


def min_grid(length_mm: float, diameter_mm: float, thinnest_mm: float) -> int:
    """The coarsest hollowing grid that resolves the thinnest wall (``HOLLOW_MIN_WALL_CELLS`` cells of
    longest side / (grid - 1), the bounding box of the capped rod being length x diameter, mm)."""
    longest = max(float(length_mm), float(diameter_mm))
    return max(GRID_RANGE[0], int(math.ceil(HOLLOW_MIN_WALL_CELLS * longest / float(thinnest_mm))) + 1)


def _design(model, req: TubeRequest, target: TargetCurve):
    from design.tube import design_tube

    return design_tube(model, target.points_mm, diameter_mm=req.diameter_mm, length_mm=req.length_mm,
                       method=req.method)


def _finite_or_none(v) -> float | None:
    # JSON has no inf or NaN: a ratio without a bound (a straight stretch asks an infinitely stiff tube) and
    # an unreachable wall are null
    v = float(v)
    return v if math.isfinite(v) else None


def _shortfall_text(sf) -> str:
    """``Shortfall.describe()``, but an unbounded ratio said in words (a straight stretch of the target, or
    one bent against the load, asks for an infinitely stiff tube)."""
    if math.isfinite(sf.worst_ratio):
        return sf.describe()
    return (f"s = {sf.s_start_mm:.1f}-{sf.s_end_mm:.1f} mm: the target needs a tube stiffer than the thickest "
            "printable wall (without bound: it is straight there, or bent against the load)")


def design_answer(des, *, bounds_mm, target: TargetCurve, elapsed_ms: float) -> dict:
    """The JSON answer of the design route for a TubeDesign."""
    notes = ([target.note()] if target.note() else []) + list(des.notes)
    return {
        "s_mm": des.s_mm.tolist(),
        "thickness_mm": des.thickness_mm.tolist(),
        "wanted_thickness_mm": [_finite_or_none(v) for v in des.wanted_thickness_mm],
        "bounds_mm": [float(bounds_mm[0]), float(bounds_mm[1])],
        "target_mm": des.target_mm.tolist(),
        "predicted_mm": des.predicted_mm.tolist(),
        "predicted_max_deviation_pct": float(des.predicted_max_deviation_pct),
        "reachable": not des.shortfalls,
        "shortfalls": [{"kind": sf.kind, "from_mm": sf.s_start_mm, "to_mm": sf.s_end_mm,
                        "worst": _finite_or_none(sf.worst_ratio), "text": _shortfall_text(sf)}
                       for sf in des.shortfalls],
        "notes": notes,
        "free_length_mm": float(des.free_length_mm),
        "force_n": float(des.force_n),
        "clamp_mm": float(des.clamp_mm),
        "diameter_mm": float(des.diameter_mm),
        "length_mm": float(des.length_mm),
        "method": des.method,
        "drawn_length_mm": target.drawn_length_mm,
        "min_grid": min_grid(des.length_mm, des.diameter_mm, float(np.min(des.thickness_mm))),
        "elapsed_ms": round(float(elapsed_ms), 2),
    }


def tube_files_job(params: dict, outdir: Path, progress) -> dict:
    """The files job (run in a child process): design again from the request, write the files.

    ``params``: ``model_path``, ``model_id``, ``model_sha256`` and the files request's fields (JSON-able).
    Returns ``{"files": {name: url}, "report": {...}, "reachable", "predicted_max_deviation_pct"}``.
    """
    from bendlab.closed_loop import write_tube_design
    from design.models import load_model
    from design.models.campaign import file_sha256

    progress("design", 0.02, "designing the wall")
    path = Path(params["model_path"])
    if file_sha256(path) != params["model_sha256"]:
        raise ValueError(f"model {params['model_id']!r} changed on disk since the request; ask again")
    model = load_model(path)
    req = TubeFilesRequest.model_validate({k: params[k] for k in TubeFilesRequest.model_fields if k in params})
    target = target_curve_mm(req.control_points_mm, free_length_mm=float(model.free_length_mm))
    des = _design(model, req, target)

    def hollowing(stage, fraction):
        progress(f"hollow: {stage}", 0.05 + 0.85 * float(fraction), f"hollowing ({stage})")

    doc = write_tube_design(des, model, model_ref={"id": params["model_id"], "sha256": params["model_sha256"]},
                            out=outdir, grid=req.grid, progress=hollowing)
    progress("files", 0.98, "wrote design.json, tube.stl, thickness.png")
    report = doc["mesh"]["hollowing"]
    base = f"/studio/api/jobs/{outdir.name}/files"  # a job's folder is named by its id (jobs.JobRunner)
    return {
        "files": {name: f"{base}/{name}" for name in ("design.json", "tube.stl", "thickness.png")},
        "report": {k: report.get(k) for k in ("watertight", "inner_watertight", "self_intersections",
                                              "volume_material_mm3", "min_wall_mm", "cell_mm", "grid",
                                              "wall_error")},
        "reachable": doc["reachable"],
        "predicted_max_deviation_pct": doc["predicted_max_deviation_pct"],
    }


def register_tube_routes(app: FastAPI, *, models, jobs) -> None:
    """Add the tube page's API to ``app``.

    Parameters
    ----------
    app : FastAPI
    models : bendlab.service.studio.workspace.ModelShelf
        The model files (``models.get(id)`` answers 404/400/409 itself).
    jobs : bendlab.service.studio.jobs.JobRunner
        Runs the files job in a child process (409 while another job runs).
    """

    def checked(body, cls) -> tuple[TubeRequest, _Checked]:
        req = _parse(body, cls)
        entry = models.get(req.model)
        model = entry.model
        try:
            lo, hi, target = check_request(req, model, free_length_mm=float(model.free_length_mm))
        except ValueError as exc:
            raise HTTPException(422, str(exc)) from None
        return req, _Checked(entry, target, (lo, hi))

    schema = {"requestBody": {"required": True, "content": {"application/json": {
        "schema": TubeRequest.model_json_schema()}}}}
    files_schema = {"requestBody": {"required": True, "content": {"application/json": {
        "schema": TubeFilesRequest.model_json_schema()}}}}

    @app.post("/studio/api/tube/design", openapi_extra=schema, tags=["studio: tube"])
    def tube_design(body: Any = Body(...)) -> dict:
        """Design the wall for a target drawn by control points; the curve is taken to the free length L
        (see :func:`target_curve_mm`)."""
        t0 = time.perf_counter()
        req, ok = checked(body, TubeRequest)
        try:
            des = _design(ok.entry.model, req, ok.target)
        except ValueError as exc:
            raise HTTPException(422, f"control_points_mm: the design cannot be made for this curve ({exc})") from None
        return design_answer(des, bounds_mm=ok.bounds_mm, target=ok.target,
                             elapsed_ms=1000 * (time.perf_counter() - t0))

    @app.post("/studio/api/tube/files", status_code=202, openapi_extra=files_schema, tags=["studio: tube"])
    def tube_files(body: Any = Body(...)) -> dict:
        """Write design.json, tube.stl and thickness.png in a job (``write_tube_design``, as design-tube)."""
        req, ok = checked(body, TubeFilesRequest)
        g_lo, g_hi = GRID_RANGE
        if not g_lo <= req.grid <= g_hi:
            raise HTTPException(422, f"grid: {req.grid} is outside {g_lo}-{g_hi} (nodes along the longest side)")
        try:
            des = _design(ok.entry.model, req, ok.target)
        except ValueError as exc:
            raise HTTPException(422, f"control_points_mm: the design cannot be made for this curve ({exc})") from None
        need = min_grid(req.length_mm, req.diameter_mm, float(np.min(des.thickness_mm)))
        if req.grid < need:
            raise HTTPException(422, f"grid: {req.grid} is too coarse for the thinnest wall "
                                     f"({float(np.min(des.thickness_mm)):.2f} mm needs {HOLLOW_MIN_WALL_CELLS:g} cells "
                                     f"of the {max(req.length_mm, req.diameter_mm):g} mm part): use at least {need}")
        params = req.model_dump() | {"model_path": str(ok.entry.path), "model_id": ok.entry.id,
                                     "model_sha256": ok.entry.sha256}
        job = jobs.submit("tube-files", tube_files_job, params)
        return {"job": job.id}
