"""One photo of a bent tube -> centerline in mm, tip slope angle phi, deflection, arc length, M = phi / s.

Pipeline (pixel coordinates (row, col); plane coordinates in mm from the scale or the calibration):

1. exposure checks; the backdrop modelled (its light field, or an empty-rig photo) and the tube found as the
   band of constant width that differs from it (:mod:`vision.segment`), whatever the colours of backdrop,
   tube and fixtures;
2. both flat ends located explicitly (:mod:`vision.ends`): the tip's end face and, at the clamp, the face
   where the tube leaves the vise jaws (a colour step, or the jaws' straight edge beside the band when they
   have the tube's colour, or the calibration's reference clamp line);
3. sub-pixel silhouette edges along normals on the flat-fielded colour profiles (:mod:`vision.edges`),
   midpoints mapped to the plane (mm);
4. the rod model (tangent angle as a Chebyshev series in arc length) fitted between the two face lines, with
   the tip face's normal and the clamped direction as measured end tangents; then once more with normals
   from the fitted model;
5. quality gates: edge scatter about the model, edge contrast, width constancy, how much of the tube shows
   both edges; a poor figure refuses the photo rather than give numbers from a misread;
6. clamp frame: origin where the centerline meets the clamp face, x along the tangent there (or the
   calibration's reference photo's clamped direction), y toward the tip's side.

The paper computes s from the deflection assuming a circular arc; here s is the measured arc length of the
fitted centerline, which is what M = phi / s means and what an arc assumption only approximates.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from vision.backdrop import model_backdrop
from vision.constants import MAD_TO_SIGMA
from vision.edges import EndFace, ProfileSampler, fit_line, normal_edges
from vision.ends import end_tangent, fixture_edge_face, is_square, step_face, tilt_deg
from vision.errors import (CalibrationError, CalibrationMismatchError, CutOffError, EndFaceError, FitError,
                           NoTubeError, QualityError, TipCutOffError)
from vision.image import check_exposure, luminance, srgb_to_linear, to_float
from vision.rodfit import RodFit, correlation_length, fit_rod
from vision.segment import CLAMP_SIDES, Band, find_band, smooth_path

log = logging.getLogger(__name__)

#: How a photo's values relate to light (see measure_photo's ``encoding``).
ENCODINGS = ("linear", "srgb")
#: A fit whose edge midpoints scatter more than this about the rod model is refused (px, RMS): clean photos
#: give 0.02-0.1 px, a printed tube's layer lines a few tenths; more means an edge was caught on something.
MAX_RESIDUAL_PX = 1.5
#: Median edge contrast below this fraction of the tube-backdrop contrast: the edges found are not the
#: tube's silhouette against the backdrop (0.9-1.0 on a clean photo).
MIN_EDGE_CONTRAST = 0.3
#: A face (the tip's cut, the jaws') whose points scatter more than this about a line is not flat (px RMS):
#: clean faces give 0.01-0.1 px.
MAX_FACE_RMS_PX = 0.8
#: Robust spread of the measured width along the tube above this fraction: the tube is uniform outside, so
#: its silhouette is not (something merged with it or hides part of it).
MAX_WIDTH_VARIATION = 0.04
#: Two edges further from the tube's median width than this (px, or four robust sigmas) are not both
#: the silhouette: one has something merged into it.
WIDTH_TOLERANCE_PX = 0.4
#: A measured diameter further than this fraction from the expected one (when given) is refused: something
#: merged with the silhouette along most of the tube makes it look like a wider tube, which only the
#: expected diameter reveals (printed tubes are within 2-3 %).
DIAMETER_TOLERANCE = 0.06
#: At least this fraction of the stations must show both edges (the rest one clean edge, placed by the width
#: the two-edge stations measure).
MIN_TWO_EDGE_FRACTION = 0.3
#: How square a printed tube's end is to its axis (rad, one standard deviation): a printed face is flat and
#: square to the print's axes to about a tenth of a degree, so the tip face measures the tip tangent to this,
#: on top of its own line-fit error.  Where the edges near the tip are clean they decide; where one is hidden
#: (the platform) or biased (a printed grid's lines), the face does.
SQUARE_CUT_SIGMA_RAD = float(np.deg2rad(0.15))
#: How square the jaws hold the tube (rad): a technician can clamp it a little tilted in the jaws, so the
#: jaws' face says less about the clamped direction than the tip face about the tip's.
JAW_SQUARE_SIGMA_RAD = float(np.deg2rad(0.3))
#: Edge errors are correlated along the tube (a grid line along an edge, a shadow, the platform's blur), so
#: the points' own scatter overstates how well they fix the end tangents; their weight against the end
#: faces assumes at least this scatter per point (px).
POINT_SIGMA_FLOOR_PX = 0.15
#: The reference photo's clamped direction, measured on the whole straight tube, is good to about this (rad).
REFERENCE_SIGMA_RAD = float(np.deg2rad(0.05))

# The stages' own tolerances.  Lengths given in tube radii (``half``) scale with the tube's size in the photo;
# the px terms keep a small tube's figures above the blur.

#: After the flat field the backdrop reads 1 nearly everywhere; an edge whose outside level is further than
#: this from the smooth backdrop has another object beside it (platform, jaws, ruler) whose blur biases it.
BACKDROP_LEVEL_TOLERANCE = 0.1
#: The smooth backdrop is a quadratic in (row, col), six coefficients: fewer clean levels than twice that
#: cannot tell the backdrop from an object, and every level is kept.
MIN_BACKDROP_LEVELS = 12
#: Fewer stations than this showing both edges is no silhouette to fit a rod to.
MIN_TWO_EDGE_STATIONS = 10
#: Robust sigmas of the width beyond which a station's two edges are not both the silhouette (beside
#: :data:`WIDTH_TOLERANCE_PX`, the floor for a very clean photo).
WIDTH_OUTLIER_SIGMAS = 4.0
#: Stations whose running-median width places a one-edge station's midpoint: long enough to pass over a
#: few stations caught on something, short enough to follow a designed part's changing width.
LOCAL_WIDTH_STATIONS = 15
#: Stations keep this far inside each end face (px): a profile across the tube right at a face sees the face.
STATION_MARGIN_PX = 4.0
#: Stations along the tube, about one per px between these bounds: fewer leave a short tube's fit
#: unconstrained, more only cost time on a large photo.
MIN_STATIONS, MAX_STATIONS = 20, 1500
#: Residuals beyond this (px) count less in the rod fit (its Huber scale): clean edges scatter 0.02-0.1 px.
HUBER_PX = 0.3
#: A midpoint further than this many robust sigmas of the residuals (or twice the Huber scale) from the
#: first fit is a stray (an edge caught on the platform or a speck) and is dropped before the refit ...
STRAY_SIGMAS = 6.0
#: ... unless more than this fraction would go: then the fit, not the points, is what is off.
MAX_STRAY_FRACTION = 0.5
#: Segment points spaced finer than this fraction of the tube radius (and at least 1 px) add nothing.
PATH_SPACING_RADII = 0.25
#: The band's smoothing window, in tube radii: irons out the mask's pixel steps, keeps the bend.
PATH_WINDOW_RADII = 0.5
#: An object shorter than this many diameters (its length along the band) is a block, not a tube.
MIN_TUBE_ASPECT = 3.0
#: The band's path may bend into a corner of a flat end within this many radii of it: left out.
END_TRIM_RADII = 0.5
#: The end tangents are taken over this many radii of the path: long enough to average the edges' noise,
#: short enough to be the tangent of a bent tube.
END_TANGENT_RADII = 1.5
#: A face step is looked for from this many radii (plus :data:`FACE_BACK_PX`) back inside the band.
FACE_BACK_RADII = 0.5
FACE_BACK_PX = 4.0
#: The tip face is looked for this many radii (plus :data:`TIP_AHEAD_PX`) beyond the band's end; a tip merged
#: with a platform of its colour may end the band a few radii short of the face, so further then.
TIP_AHEAD_RADII = 4.0
TIP_AHEAD_MERGED_RADII = 6.0
TIP_AHEAD_PX = 12.0
#: Runs of clean profiles the tip face needs on each side of its step.
TIP_CLEAN_WINDOWS = 2
#: Between the faces means at least this many radii inside each of them.
INSIDE_FACE_RADII = 0.25
#: When the colour step and the jaws' edge disagree by more than this many radii (and
#: :data:`FACE_DISAGREE_PX`), the jaws' edge nearer the tip is where the tube leaves them.
FACE_DISAGREE_RADII = 0.25
FACE_DISAGREE_PX = 3.0
#: A colour step further than one radius beyond the start of a band that merged with jaws of its own colour
#: is the jaws' back, not the clamp face.
MERGED_STEP_RADII = 1.0
#: The tube's own colour is sampled across this fraction of its radius on each side of the centerline (inside
#: the silhouette's blur), in this many samples ...
CORE_SPAN_RADII, CORE_SAMPLES = 0.4, 5
#: ... and the backdrop beside it between these radii from the centerline, on both sides (outside the blur,
#: close enough to see the same print and light).
RING_RADII, RING_SAMPLES = (1.4, 2.4), 6
#: The tube's colour and its backdrop's are sampled over the middle of the band: its first and last tenth
#: hold the jaws and the platform.
CORE_END_FRACTION = 10


@dataclass(frozen=True)
class Measurement:
    """What one photo says about the bent tube.  Clamp frame: origin at the clamp point, x along the clamped
    direction, y perpendicular, positive toward the side the tip moved.

    Attributes
    ----------
    centerline_mm : (N, 2) float, mm
        Fitted centerline [x, y] from the clamp point to the tip (evenly spaced in arc length).
    centerline_px : (N, 2) float, px
        The same points in the photo, [row, col].
    phi_rad : float, rad
        Tip slope angle: tip tangent relative to the clamped direction (positive toward the deflection).
    deflection_mm : float, mm
        Tip deflection (y of the tip point, where the centerline meets the tip's end face).
    arc_length_mm : float, mm
        Arc length s from the clamp point to the tip.
    metric_per_mm : float, rad/mm
        M = phi / s.
    diameter_profile_mm : (K, 2) float, mm
        Rows [s_mm, outer diameter mm] along the tube.
    diameter_mm : float, mm
        Median outer diameter.
    residual_px : float, px
        RMS orthogonal distance of the edge midpoints to the fitted rod model.
    edge_contrast : float
        Median step across the silhouette edges, as a fraction of the tube-backdrop contrast (1 = clean).
    tip_face_angle_rad : float, rad
        Normal of the tip's end face relative to the clamped direction (a cross-check of phi when the end
        is cut square).
    clamp_face_angle_rad : float, rad
        Normal of the clamp-end face (jaw face) relative to the clamped direction.
    mm_per_px : float, mm/px
        Nominal scale used for the pixel figures.
    clamp_point_plane_mm, tip_point_plane_mm : (2,) float, mm
        The centerline's ends in plane coordinates (the scale's or the calibration's frame).
    clamp_direction_plane_rad : float, rad
        The clamped direction used, in plane coordinates.
    width_variation : float
        Robust relative spread of the measured outer diameter along the tube.
    two_edge_fraction : float
        Fraction of the stations along the tube where both silhouette edges were clean.
    clamp_face_how : str
        How the clamp face was found: "step", "fixture edge" or "reference".
    edges_px : dict
        ``plus`` and ``minus`` (K, 2) [row, col] edge points, ``tip_face`` and ``clamp_face`` points, for the
        overlay.
    """

    centerline_mm: np.ndarray
    centerline_px: np.ndarray
    phi_rad: float
    deflection_mm: float
    arc_length_mm: float
    metric_per_mm: float
    diameter_profile_mm: np.ndarray
    diameter_mm: float
    residual_px: float
    edge_contrast: float
    tip_face_angle_rad: float
    clamp_face_angle_rad: float
    mm_per_px: float
    clamp_point_plane_mm: np.ndarray = field(default_factory=lambda: np.zeros(2))
    tip_point_plane_mm: np.ndarray = field(default_factory=lambda: np.zeros(2))
    clamp_direction_plane_rad: float = 0.0
    clamp: str = "left"
    width_variation: float = 0.0
    two_edge_fraction: float = 1.0
    clamp_face_how: str = "step"
    edges_px: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def phi_deg(self) -> float:
        return float(np.rad2deg(self.phi_rad))

    def to_json_dict(self) -> dict:
        """Plain JSON types: the CLI's ``--json`` output."""
        return {
            "phi_deg": self.phi_deg,
            "phi_rad": self.phi_rad,
            "deflection_mm": self.deflection_mm,
            "arc_length_mm": self.arc_length_mm,
            "metric_per_mm": self.metric_per_mm,
            "diameter_mm": self.diameter_mm,
            "residual_px": self.residual_px,
            "edge_contrast": self.edge_contrast,
            "tip_face_angle_deg": float(np.rad2deg(self.tip_face_angle_rad)),
            "clamp_face_angle_deg": float(np.rad2deg(self.clamp_face_angle_rad)),
            "mm_per_px": self.mm_per_px,
            "clamp": self.clamp,
            "width_variation": self.width_variation,
            "two_edge_fraction": self.two_edge_fraction,
            "clamp_face": self.clamp_face_how,
            "centerline_mm": np.round(self.centerline_mm, 4).tolist(),
            "diameter_profile_mm": np.round(self.diameter_profile_mm, 4).tolist(),
        }



class PlaneMapping(Protocol):
    """What measure_photo needs of a calibration: :class:`vision.calibration.Calibration` is one.

    Attributes
    ----------
    image_size : (int, int)
        (width, height) px of the photos it applies to.
    mm_per_px : float, mm/px
        Nominal scale (at the image center).
    reference : dict or None
        ``clamp_point_mm`` [X, Y] and ``direction_rad`` in the plane frame, from a photo of the straight tube.
    """

    image_size: tuple
    mm_per_px: float
    reference: dict | None

    def to_plane(self, points_px) -> np.ndarray:
        """(..., 2) [row, col] px -> (..., 2) [X, Y] mm."""

    def to_image(self, points_mm) -> np.ndarray:
        """(..., 2) [X, Y] mm -> (..., 2) [row, col] px."""


class _Scale:
    """Pixel -> plane mapping for a plain scale: x = col * s, y = row * s (mm)."""

    def __init__(self, mm_per_px: float):
        if not np.isfinite(mm_per_px) or mm_per_px <= 0:
            raise CalibrationError(f"mm_per_px must be a positive number, got {mm_per_px}")
        self.mm_per_px = float(mm_per_px)
        self.reference = None

    def to_plane(self, px):
        px = np.asarray(px, float)
        return px[..., ::-1] * self.mm_per_px

    def to_image(self, mm):
        mm = np.asarray(mm, float)
        return mm[..., ::-1] / self.mm_per_px


def _mapper(shape, mm_per_px, calibration):
    """The pixel -> plane mapping: the calibration's (checked against the photo's size) or a plain scale.

    Parameters
    ----------
    shape : tuple
        The photo's shape, (H, W[, C]).
    mm_per_px : float, mm/px, or None
    calibration : PlaneMapping or None
        Takes precedence over ``mm_per_px``.

    Returns
    -------
    PlaneMapping
        ``to_plane`` [row, col] px -> [X, Y] mm, ``to_image`` back, ``mm_per_px``, ``reference``.
    """
    h, w = shape[:2]
    if isinstance(calibration, (str, bytes, os.PathLike)):
        raise TypeError(f"calibration must be a Calibration, not the path {calibration!r}: read it with "
                        "vision.calibration.load_calibration (files are read by the caller)")
    if calibration is not None:
        size = tuple(calibration.image_size)
        if size != (w, h):
            raise CalibrationMismatchError(
                f"the calibration was made for {size[0]} x {size[1]} px images but the photo is {w} x {h} px; "
                "use the calibration of this camera and resolution, or calibrate again")
        return calibration
    if mm_per_px is not None:
        return _Scale(mm_per_px)
    raise CalibrationError("no scale: give mm_per_px or a calibration (bendlab camera calibrate)")


def _line_intersection(p, d, q, n):
    """Point where the ray p + a d meets the line {x : (x - q) . n = 0}; all (2,) float, the same units."""
    return p + d * ((q - p) @ n) / (d @ n)


def _polyline_stations(curve):
    """Cumulative arc length along a polyline: (M, 2) float -> (M,) float, the polyline's units (px)."""
    seg = np.hypot(*np.diff(curve, axis=0).T)
    return np.concatenate([[0.0], np.cumsum(seg)])


def _resample(curve, s, s_new):
    """The (M, 2) ``curve`` at stations ``s`` (M,) interpolated to ``s_new`` (K,): (K, 2) float."""
    return np.column_stack([np.interp(s_new, s, curve[:, 0]), np.interp(s_new, s, curve[:, 1])])


def _normals(points):
    """Unit normals (tangent turned +90 deg in [row, col]) of an (M, 2) polyline: (M, 2) float."""
    t = np.gradient(points, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return np.column_stack([-t[:, 1], t[:, 0]])


def _stations(curve_px, margin_px=STATION_MARGIN_PX):
    """Evenly spaced stations (about one per px) along a face-to-face curve, ``margin_px`` inside each face.

    ``curve_px`` : (M, 2) float, px, [row, col] from face to face; returns (K, 2) float, px.
    """
    sc = _polyline_stations(curve_px)
    n = int(np.clip((sc[-1] - 2 * margin_px) / 1.0, MIN_STATIONS, MAX_STATIONS))
    return _resample(curve_px, sc, np.linspace(margin_px, sc[-1] - margin_px, n))


def _background_outliers(points, levels, tol):
    """Flag levels that deviate from a smooth (quadratic in row, col) background by more than ``tol``.

    After the flat field the backdrop reads 1 nearly everywhere; an edge whose outside is another object (the
    platform touching the tip, the jaws, a ruler) does not, and its edge position is biased by that object's
    blur.

    ``points`` : (M, 2) float, px; ``levels`` : (M,) float, flat-fielded (backdrop 1); ``tol`` : float, same.
    Returns (M,) bool, True for an outlier or a non-finite point or level.
    """
    ok = np.isfinite(levels) & np.all(np.isfinite(points), axis=1)
    bad = ~ok
    if ok.sum() < MIN_BACKDROP_LEVELS:
        return bad
    scale = max(float(np.ptp(points[ok])), 1.0)
    r, c = (points[:, 0] - points[ok, 0].mean()) / scale, (points[:, 1] - points[ok, 1].mean()) / scale
    a = np.column_stack([np.ones_like(r), r, c, r * r, r * c, c * c])
    use = ok.copy()
    for _ in range(3):
        coef, *_ = np.linalg.lstsq(a[use], levels[use], rcond=None)
        dev = np.abs(levels - a @ coef)
        use = ok & (dev <= tol)
        if use.sum() < MIN_BACKDROP_LEVELS:
            break
    return bad | ~(dev <= tol)


def _running_median(x, k):
    """Median of ``x`` (M,) over a window of ``k`` samples (edges padded with the end values): (M,) float."""
    if len(x) <= k:
        return np.full(len(x), np.median(x))
    pad = np.concatenate([np.full(k // 2, x[0]), x, np.full(k // 2, x[-1])])
    win = np.lib.stride_tricks.sliding_window_view(pad, k)
    return np.median(win, axis=1)


@dataclass(frozen=True)
class _Edges:
    """Edge midpoints at the usable stations (px) and what went into them."""

    mid: np.ndarray
    plus: np.ndarray
    minus: np.ndarray
    contrast: np.ndarray
    two: np.ndarray
    n_stations: int


def _edges_on(sampler, stations_px, *, half_width, on_model=False):
    """Edge midpoints at the stations (both edges, or one clean edge and the local width).

    A station whose two edges are not the tube's width apart has something merged into one of them (a
    printed line along the silhouette, a fixture's blur).  With ``on_model`` (the stations lie on a fitted
    centerline) the edge farther from where the model puts it is dropped and the other one used; otherwise
    the station is dropped.

    Parameters
    ----------
    sampler : vision.edges.ProfileSampler
    stations_px : (K, 2) float, px, [row, col]
        Points along the tube's centerline (coarse, or the fitted model's).
    half_width : float, px
        The tube's radius: how far out along the normals the edges are looked for.
    on_model : bool

    Returns
    -------
    _Edges
        At the K' <= K stations kept: midpoints, both edges (NaN where not clean), contrast, two-edge flags.

    Raises
    ------
    FitError
        Fewer than :data:`MIN_TWO_EDGE_STATIONS` stations show both edges.
    """
    normals = _normals(stations_px)
    plus, minus, contrast, out_p, out_m = normal_edges(sampler, stations_px, normals, half_width_px=half_width)
    both = np.concatenate([plus, minus])
    flag = _background_outliers(np.where(np.isfinite(both), both, 0), np.concatenate([out_p, out_m]),
                                BACKDROP_LEVEL_TOLERANCE)
    ok_p = np.all(np.isfinite(plus), axis=1) & ~flag[: len(plus)]
    ok_m = np.all(np.isfinite(minus), axis=1) & ~flag[len(plus):]
    width = np.linalg.norm(plus - minus, axis=1)
    two = ok_p & ok_m & (contrast >= MIN_EDGE_CONTRAST)
    if two.sum() < MIN_TWO_EDGE_STATIONS:
        raise FitError("the tube's silhouette edges were not found along its length; check focus and lighting, "
                       "and that the backdrop contrasts with the tube")
    med = float(np.median(width[two]))
    mad = MAD_TO_SIGMA * float(np.median(np.abs(width[two] - med)))
    off = two & (np.abs(width - med) > max(WIDTH_TOLERANCE_PX, WIDTH_OUTLIER_SIGMAS * mad))
    if on_model:
        dev_p = np.abs(np.sum((plus - stations_px) * normals, axis=1) - 0.5 * med)
        dev_m = np.abs(np.sum((stations_px - minus) * normals, axis=1) - 0.5 * med)
        ok_p &= ~(off & (dev_p > dev_m))
        ok_m &= ~(off & (dev_m >= dev_p))
    else:
        ok_p &= ~off
        ok_m &= ~off
    two &= ~off
    # where only one side is clean (the platform right under the tip at small angles, the jaws, a line), the
    # centerline lies half the local width inside that edge: the width from the nearest two-edge stations
    idx = np.flatnonzero(two)
    local_w = np.interp(np.arange(len(width)), idx, _running_median(width[idx], LOCAL_WIDTH_STATIONS))
    one_p = ok_p & ~ok_m
    one_m = ok_m & ~ok_p
    mid = np.full_like(plus, np.nan)
    mid[two] = 0.5 * (plus[two] + minus[two])
    mid[one_p] = plus[one_p] - normals[one_p] * 0.5 * local_w[one_p, None]
    mid[one_m] = minus[one_m] + normals[one_m] * 0.5 * local_w[one_m, None]
    use = two | one_p | one_m
    plus = np.where(ok_p[:, None] & use[:, None], plus, np.nan)
    minus = np.where(ok_m[:, None] & use[:, None], minus, np.nan)
    return _Edges(mid[use], plus[use], minus[use], np.where(np.isfinite(contrast), contrast, 0)[use], two[use],
                  len(stations_px))


@dataclass(frozen=True)
class _Ends:
    """The two face lines in the photo (px) and in the plane (mm), with the end tangents' priors."""

    clamp: EndFace | None  # None: the calibration's reference line
    tip: EndFace
    p0_px: np.ndarray
    p1_px: np.ndarray
    core_px: np.ndarray
    start_line: tuple
    end_line: tuple
    start_angle: tuple
    end_angle: tuple
    clamp_how: str


def _face_line_mm(face: EndFace, mapper):
    """The face line in the plane: ((2,) point mm, (2,) unit normal pointing out of the tube)."""
    c, nrm, _ = fit_line(mapper.to_plane(face.points))
    out = mapper.to_plane(face.point + face.normal * 5.0) - mapper.to_plane(face.point)
    return c, (nrm if nrm @ out > 0 else -nrm)


def _angle(v):
    """Direction of a (2,) vector, rad."""
    return float(np.arctan2(v[1], v[0]))


def _find_clamp_face(sampler, band: Band, core, t_clamp, half, clamp):
    """The clamp face: where the tube leaves the jaws.

    Two kinds of evidence: a colour step across the band (the tube meets the jaws, or its own end), and the
    jaws' straight face beside the band (jaws wider than the tube).  When both are found and disagree, the
    one nearer the tip is where the tube leaves the jaws: a step further back is the tube's own end inside
    jaws it shows between (pinch jaws), or the back of jaws of its own colour.

    ``core`` : (M, 2) float, px, the band's path from clamp to tip; ``t_clamp`` : (2,) unit tangent into the
    jaws; ``half`` : float, px, the tube's radius.  Returns the EndFace (points in px); raises CutOffError or
    EndFaceError when neither kind of evidence shows a face.
    """
    path = core[::-1]
    found = {}
    step = step_face(sampler, path, radius_px=half, back_px=FACE_BACK_RADII * half + FACE_BACK_PX)
    edge = fixture_edge_face(sampler, path, radius_px=half)
    for how, face in (("step", step), ("fixture edge", edge)):
        if face is not None and not face.reached_border and is_square(face, t_clamp) \
                and face.rms_px <= MAX_FACE_RMS_PX:
            found[how] = face
    # where the band ran into jaws of its own colour, the face is where its width changed: a colour step
    # further on is the jaws' back, not where the tube leaves them
    if "step" in found and band.clamp_merged \
            and abs((found["step"].point - band.path_px[0]) @ t_clamp) > MERGED_STEP_RADII * half:
        del found["step"]
    if len(found) == 2:
        # t_clamp points into the jaws: > 0 when the jaws' edge is nearer the tip than the step
        ahead = float((found["step"].point - found["fixture edge"].point) @ t_clamp)
        if ahead > max(FACE_DISAGREE_RADII * half, FACE_DISAGREE_PX):
            return found["fixture edge"]
        return found["step"]
    if found:
        return next(iter(found.values()))
    if band.ends_at_border[0]:
        raise CutOffError("the clamp end runs off the image border (neither the vise jaws' face nor the tube's "
                          f"end is in view); frame the clamp, or check --clamp {clamp} is right")
    raise EndFaceError("the clamp face was not found: no colour change across the tube where it should leave the "
                       "jaws, and no straight jaw edge beside it (jaws of the tube's own colour, hidden or "
                       "blurred?); give a calibration with a reference photo of the straight tube (`bendlab camera "
                       "calibrate --reference`), an empty-rig photo (--background), or jaws that contrast with it")


def _find_tip_face(sampler, band: Band, core, t_tip, half):
    """The tip's end face: a colour step across the band beyond its end, flat and square to the tube.

    ``core`` : (M, 2) float, px, the band's path from clamp to tip; ``t_tip`` : (2,) unit tangent out of the
    tip; ``half`` : float, px.  Returns the EndFace (px); raises TipCutOffError, EndFaceError or FitError.
    """
    # a tip merged with a platform of its colour may end the band a few radii short of the face
    face = step_face(sampler, core, radius_px=half, back_px=FACE_BACK_RADII * half + FACE_BACK_PX,
                     ahead_px=(TIP_AHEAD_MERGED_RADII if band.tip_merged else TIP_AHEAD_RADII) * half + TIP_AHEAD_PX,
                     clean_windows=TIP_CLEAN_WINDOWS)
    if face is None or face.reached_border:
        if band.ends_at_border[1] or (face is not None and face.reached_border):
            raise TipCutOffError("the tube's tip runs off the image border (no end face in view); frame the whole "
                                 "tube, tip and platform included")
        raise EndFaceError("the tube's tip face was not found: the tip merges with something of its own colour "
                           "(the platform?); use a platform that contrasts with the tube, or an empty-rig photo "
                           "(--background)")
    if not is_square(face, t_tip):
        raise FitError(f"the tip end is not square to the tube (face tilted {tilt_deg(face, t_tip):.0f} deg); is "
                       "something touching it?")
    if face.rms_px > MAX_FACE_RMS_PX:
        raise EndFaceError(f"the tube's tip does not end in a flat face (its outline scatters {face.rms_px:.1f} px "
                           f"about a line, limit {MAX_FACE_RMS_PX} px): something of the tube's colour covers or "
                           "touches it; clear the tip, or use a platform that contrasts with the tube")
    return face


def _ends(sampler, band: Band, mapper, clamp) -> _Ends:
    """Both end faces, the straight runs from the band to them, and the end-tangent priors.

    The clamp face is the calibration's reference line when it has one (``mapper.reference``), else found in
    the photo.  Returns _Ends: faces in px, face lines in mm (plane), angle priors (rad, sigma rad).
    Raises NoTubeError (a block, not a tube), CutOffError / TipCutOffError, EndFaceError, FitError.
    """
    half = band.radius_px
    coarse = smooth_path(band.path_px, spacing_px=max(1.0, PATH_SPACING_RADII * half),
                         window_px=PATH_WINDOW_RADII * half)
    s = _polyline_stations(coarse)
    if s[-1] + 2 * half < MIN_TUBE_ASPECT * 2 * half:
        raise NoTubeError(f"the largest object is about {s[-1] + 2 * half:.0f} px long and {2 * half:.0f} px wide: "
                          "a block, not a tube; is the tube in view?")
    # the path's last stretch may bend into a corner of a flat end; leave it out
    trim = END_TRIM_RADII * half
    core = coarse[(s >= trim) & (s <= s[-1] - trim)]
    if len(core) < 4:
        core = coarse
    t_clamp = end_tangent(core[::-1], END_TANGENT_RADII * half)
    t_tip = end_tangent(core, END_TANGENT_RADII * half)
    tip = _find_tip_face(sampler, band, core, t_tip, half)
    end_line = _face_line_mm(tip, mapper)
    tip_sigma = float(np.hypot(tip.angle_sigma_rad, SQUARE_CUT_SIGMA_RAD))
    end_angle = (_angle(end_line[1]), tip_sigma)
    ref = getattr(mapper, "reference", None)
    if ref is not None:
        # the clamp face passes through the reference clamp point, square to the clamped direction; the vise
        # moves along that face, so the line holds whatever its travel
        e = np.array([np.cos(ref["direction_rad"]), np.sin(ref["direction_rad"])])
        cp = np.asarray(ref["clamp_point_mm"], float)
        start_line = (cp, -e)
        q_px = mapper.to_image(np.vstack([cp, cp + 5.0 * np.array([-e[1], e[0]])]))
        along = q_px[1] - q_px[0]
        n_px = np.array([-along[1], along[0]]) / np.linalg.norm(along)
        p0 = _line_intersection(core[0], -t_clamp, q_px[0], n_px)
        return _Ends(None, tip, p0, _line_intersection(core[-1], t_tip, tip.point, tip.normal), core, start_line,
                     end_line, (float(ref["direction_rad"]), REFERENCE_SIGMA_RAD), end_angle, "reference")
    face = _find_clamp_face(sampler, band, core, t_clamp, half, clamp)
    start_line = _face_line_mm(face, mapper)
    start_angle = (_angle(-start_line[1]), float(np.hypot(face.angle_sigma_rad, JAW_SQUARE_SIGMA_RAD)))
    # the band may run on past the clamp face (the tube visible between pinch jaws): keep the stretch
    # between the faces, a little inside each
    between = ((core - face.point) @ face.normal < -INSIDE_FACE_RADII * half) \
        & ((core - tip.point) @ tip.normal < -INSIDE_FACE_RADII * half)
    if between.sum() >= 4 and not between.all():
        core = core[between]
        t_clamp = end_tangent(core[::-1], END_TANGENT_RADII * half)
        t_tip = end_tangent(core, END_TANGENT_RADII * half)
    p0 = _line_intersection(core[0], -t_clamp, face.point, face.normal)
    p1 = _line_intersection(core[-1], t_tip, tip.point, tip.normal)
    return _Ends(face, tip, p0, p1, core, start_line, end_line, start_angle, end_angle, face.how)


def _fit(sampler, ends: _Ends, mapper, *, half, max_degree):
    """The rod model between the faces: pass 1 on the coarse curve, pass 2 on normals of the fitted model.

    Parameters
    ----------
    sampler : vision.edges.ProfileSampler
        Colour profiles across the tube, flat-fielded.
    ends : _Ends
        The face lines and the end-tangent priors.
    mapper : PlaneMapping
    half : float, px
        The tube's radius in the photo.
    max_degree : int
        Highest order of the tangent-angle series.

    Returns
    -------
    fit : vision.rodfit.RodFit
        In plane coordinates (mm); its points are the edge midpoints kept.
    edges : _Edges
        The second pass's edges at the stations kept, px.
    """
    curve = np.vstack([ends.p0_px, ends.core_px, ends.p1_px])
    scale = float(mapper.mm_per_px)
    fs = HUBER_PX * scale
    fit: RodFit | None = None
    sigma = fs  # pass 1: the Huber scale
    per_error = 2.0
    for rnd in range(2):
        lo_deg = max_degree if rnd == 0 else 2  # pass 1 only needs a good curve; pass 2 picks the order
        edges = _edges_on(sampler, _stations(curve), half_width=half, on_model=fit is not None)
        mid_mm = mapper.to_plane(edges.mid)
        if fit is None:
            s_init = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(mid_mm, axis=0).T))])
            s_init += np.linalg.norm(mid_mm[0] - mapper.to_plane(ends.p0_px))
            length_init = s_init[-1] + np.linalg.norm(mid_mm[-1] - mapper.to_plane(ends.p1_px))
        else:
            s_init = np.interp(np.arange(len(mid_mm)), [0, len(mid_mm) - 1], [fit.s_points.min(), fit.s_points.max()])
            length_init = fit.length
        kw = dict(start_line=ends.start_line, end_line=ends.end_line, min_degree=min(lo_deg, max_degree),
                  max_degree=max_degree, huber=fs, start_angle=ends.start_angle, end_angle=ends.end_angle,
                  point_sigma=sigma, points_per_error=per_error)
        fit = fit_rod(mid_mm, s_init=s_init, length_init=length_init, **kw)
        # drop stray midpoints (an edge caught on the platform or a speck) and refit once
        r = np.abs(fit.residuals)
        good = r <= max(STRAY_SIGMAS * MAD_TO_SIGMA * float(np.median(r)), 2 * fs)
        if not good.all() and good.sum() > MAX_STRAY_FRACTION * len(good):
            edges = _Edges(edges.mid[good], edges.plus[good], edges.minus[good], edges.contrast[good],
                           edges.two[good], edges.n_stations)
            mid_mm = mid_mm[good]
            fit = fit_rod(mid_mm, s_init=fit.s_points[good], length_init=fit.length, **kw)
        # the points' own scatter weighs the end tangents against them in the next pass
        sigma = max(MAD_TO_SIGMA * float(np.median(np.abs(fit.residuals))), POINT_SIGMA_FLOOR_PX * scale)
        per_error = correlation_length(fit.residuals[np.argsort(fit.s_points)])
        _, pts_mm, _ = fit.curve()
        curve = mapper.to_image(pts_mm)
    assert fit is not None
    return fit, edges


def _check_quality(fit, edges: _Edges, mapper, width_mm):
    """Refuse a fit whose figures say the edges were not the tube's silhouette.

    ``width_mm`` : (K2,) float, mm, the diameter at the two-edge stations.  Returns (residual px, median edge
    contrast, two-edge fraction, robust relative width spread); raises QualityError naming the gate failed.
    """
    scale = float(mapper.mm_per_px)
    residual_px = fit.rms / scale
    if residual_px > MAX_RESIDUAL_PX:
        raise QualityError(f"the tube's edges scatter {residual_px:.1f} px about a smooth rod (limit "
                           f"{MAX_RESIDUAL_PX} px): something touches or hides part of the tube, or it is not a rod; "
                           "look at the overlay (--overlay), or try an empty-rig photo (--background)")
    contrast = float(np.median(edges.contrast))
    if contrast < MIN_EDGE_CONTRAST:
        raise QualityError(f"the edges found are faint ({contrast:.2f} of the tube's contrast with the backdrop, "
                           f"limit {MIN_EDGE_CONTRAST}): they are not the tube's silhouette; check focus and light")
    two_frac = float(edges.two.sum() / max(edges.n_stations, 1))
    if two_frac < MIN_TWO_EDGE_FRACTION:
        raise QualityError(f"only {100 * two_frac:.0f} % of the tube shows both its edges cleanly (limit "
                           f"{100 * MIN_TWO_EDGE_FRACTION:.0f} %): fixtures, clutter or a printed backdrop's lines "
                           "touch its edges; clear the view, use a plain backdrop, or give an empty-rig photo "
                           "(--background)")
    q25, q50, q75 = np.percentile(width_mm, [25, 50, 75])
    variation = float((q75 - q25) / 1.349 / q50)
    if variation > MAX_WIDTH_VARIATION:
        raise QualityError(f"the tube's width varies by {100 * variation:.1f} % along it (limit "
                           f"{100 * MAX_WIDTH_VARIATION:.0f} %): something merges with its silhouette; look at the "
                           "overlay (--overlay), or try an empty-rig photo (--background)")
    return residual_px, contrast, two_frac, variation


def _core_and_ring(band: Band):
    """Points in the tube's core (its colour) and on the backdrop beside it (the backdrop's print).

    Returns
    -------
    core, ring : (P, 2) float, px, [row, col]
    """
    path = band.path_px
    n = len(path)
    k = CORE_END_FRACTION
    part = path[n // k: max(n // k + 2, (k - 1) * n // k)]
    nrm = _normals(part)
    r = band.radius_px
    core = (part[:, None, :] + (np.linspace(-CORE_SPAN_RADII, CORE_SPAN_RADII, CORE_SAMPLES) * r)[None, :, None]
            * nrm[:, None, :]).reshape(-1, 2)
    u = np.concatenate([np.linspace(*RING_RADII, RING_SAMPLES), -np.linspace(*RING_RADII, RING_SAMPLES)]) * r
    ring = (part[:, None, :] + u[None, :, None] * nrm[:, None, :]).reshape(-1, 2)
    return core, ring


def measure_photo(image: np.ndarray, *, mm_per_px: float | None = None, calibration: PlaneMapping | None = None,
                  clamp: str = "left",
                  max_degree: int = 8, background: np.ndarray | None = None,
                  diameter_mm: float | None = None,
                  diameter_tolerance: float | None = DIAMETER_TOLERANCE,
                  encoding: str = "linear") -> Measurement:
    """Measure a photo of a bent tube in the vise, the tip on the sensor's platform.

    Any bench: a tube darker or lighter than the backdrop, in colour or grey, jaws and platform of any shade
    touching it, a printed grid or cutting mat behind it, a glossy highlight, vignetting.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) RGB or (H, W, 4) RGBA; uint8, uint16 or float in [0, 1]
    mm_per_px : float, mm/px, optional
        Plain scale for an undistorted, fronto-parallel view (the simulated camera's photos carry it).
    calibration : vision.calibration.Calibration (a PlaneMapping), optional
        Lens undistortion and the image-to-plane mapping (and optionally the clamp line and clamped
        direction from a reference photo).  Takes precedence over ``mm_per_px``.  A file is read by the
        caller (:func:`vision.calibration.load_calibration`): a path is refused (TypeError).
    clamp : {"left", "right", "top", "bottom"}
        Side of the image the clamp is on.
    max_degree : int
        Highest order of the rod model's tangent-angle series (the order is chosen by BIC up to it).
        Higher orders follow sharp hinges of designed parts better but swing at the tip where only one
        edge is clean (tried: 16 misread a D 14, t 1 tube by 57 degrees); 8 is the measured compromise.
    background : array like ``image``, optional
        The same view without the tube (the empty rig): for cluttered benches, the difference isolates the
        tube.  Without it the backdrop is modelled from the photo itself.
    diameter_mm : float, mm, optional
        The tube's expected outer diameter: picks it among several tube-like bands (a ruler, a cable), and
        a measured diameter more than ``diameter_tolerance`` off it is refused.
    diameter_tolerance : float or None
        Relative; None leaves the diameter to the caller (verification reports a different tube itself).
    encoding : {"linear", "srgb"}
        How the photo's values relate to light: "linear" (machine-vision cameras, raw converters, the
        simulated camera) or "srgb" (cameras that write photos for people to look at: phones, webcams, most
        JPEGs).  Edges are located in light; on sRGB values taken as linear the diameter reads about a pixel
        small and s half a pixel short (the centerline is unaffected).

    Returns
    -------
    Measurement

    Raises
    ------
    VisionError
        A subclass naming what is wrong: ExposureError, NoTubeError, MultipleObjectsError, CutOffError /
        TipCutOffError, EndFaceError, FitError / QualityError, CalibrationMismatchError, ImageReadError (a
        background of another size).

    Examples
    --------
    A straight bar, 41 px thick, held in jaws that end at column 90 and free to column 500, on a
    backdrop with a little sensor noise:

    >>> import numpy as np, cv2
    >>> img = np.full((300, 600), 200.0)
    >>> _ = cv2.rectangle(img, (0, 60), (90, 240), 110, -1)     # the vise jaws
    >>> _ = cv2.rectangle(img, (0, 130), (500, 170), 40, -1)    # the tube
    >>> img = cv2.GaussianBlur(img, (0, 0), 1.5) + np.random.default_rng(0).normal(0, 2, img.shape)
    >>> m = measure_photo(np.clip(img, 0, 255).astype(np.uint8), mm_per_px=0.1)
    >>> round(m.arc_length_mm, 1), abs(round(m.phi_deg, 2)), round(m.diameter_mm, 1)
    (41.0, 0.0, 4.1)
    """
    if clamp not in CLAMP_SIDES:
        raise ValueError(f"clamp must be one of {', '.join(CLAMP_SIDES)}, got {clamp!r}")
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {', '.join(ENCODINGS)}, got {encoding!r}")
    mapper = _mapper(np.shape(image), mm_per_px, calibration)
    img, empty = _in_light(image, background, encoding=encoding)
    band, sampler = _find_tube(img, empty, mapper, clamp=clamp, diameter_mm=diameter_mm)
    ends = _ends(sampler, band, mapper, clamp)
    fit, edges = _fit(sampler, ends, mapper, half=band.radius_px, max_degree=max_degree)
    width_mm = _widths_mm(edges, mapper)
    residual_px, contrast, two_frac, variation = _check_quality(fit, edges, mapper, width_mm)
    _check_diameter(width_mm, diameter_mm, diameter_tolerance)
    return _in_clamp_frame(fit, ends, edges, mapper, clamp, width_mm, residual_px=residual_px, contrast=contrast,
                           two_frac=two_frac, variation=variation)


def _in_light(image, background, *, encoding):
    """The photo (exposure checked) and the empty-rig photo as float values proportional to light.

    Parameters
    ----------
    image : (H, W[, C]) uint8, uint16 or float in [0, 1]
    background : array like ``image``, or None
    encoding : {"linear", "srgb"}

    Returns
    -------
    img : (H, W, C) float in [0, 1], linear
    empty : (H', W', C) float in [0, 1], linear, or None
        The empty-rig photo with the photo's channel count (grey repeated, or colour averaged).

    Raises
    ------
    ExposureError
        The photo is under- or over-exposed (checked on its values as given).
    """
    img = to_float(image)
    check_exposure(luminance(img))
    empty = None if background is None else to_float(background)
    if encoding == "srgb":
        img = srgb_to_linear(img)
        empty = None if empty is None else srgb_to_linear(empty)
    if empty is not None and empty.shape[2] != img.shape[2]:  # a grey empty-rig photo of a colour camera
        empty = np.repeat(empty, 3, axis=2) if empty.shape[2] == 1 else empty.mean(axis=2, keepdims=True)
    return img, empty


def _find_tube(img, empty, mapper, *, clamp, diameter_mm):
    """The backdrop modelled, the tube's band found in front of it, and the profile sampler over both.

    Parameters
    ----------
    img : (H, W, C) float, linear
    empty : (H', W', C) float, linear, or None
        The empty-rig photo; one of another size raises ImageReadError (in the backdrop model).
    mapper : PlaneMapping
        Its ``reference`` clamp point, when there is one, picks the held band.
    clamp : str
    diameter_mm : float, mm, or None
        Picks the tube among tube-like bands.

    Returns
    -------
    band : vision.segment.Band
        The tube's band (path and radius in px).
    sampler : vision.edges.ProfileSampler
        Flat-fielded colour profiles across the tube, the tube's and the backdrop's colours sampled.
    """
    backdrop = model_backdrop(img, background=empty)
    ref = getattr(mapper, "reference", None)
    band = find_band(img, backdrop, clamp=clamp,
                     diameter_px=None if diameter_mm is None else float(diameter_mm) / float(mapper.mm_per_px),
                     clamp_point_px=None if ref is None else mapper.to_image(np.asarray(ref["clamp_point_mm"])))
    sampler = ProfileSampler(img, backdrop, *_core_and_ring(band),
                             empty=empty if empty is not None and empty.shape == img.shape else None)
    return band, sampler


def _widths_mm(edges: _Edges, mapper) -> np.ndarray:
    """The tube's outer diameter at the two-edge stations: (K2,) float, mm, in the order of ``edges``."""
    two = edges.two
    return np.linalg.norm(mapper.to_plane(edges.plus[two]) - mapper.to_plane(edges.minus[two]), axis=1)


def _check_diameter(width_mm, diameter_mm, tolerance) -> None:
    """Refuse a tube whose median width (``width_mm`` : (K,) float, mm) is ``tolerance`` (relative) off
    ``diameter_mm``; nothing to check when either is None."""
    if diameter_mm is not None and tolerance is not None:
        measured = float(np.median(width_mm))
        if abs(measured / float(diameter_mm) - 1) > tolerance:
            raise QualityError(f"the tube measures {measured:.2f} mm wide but should be {float(diameter_mm):.2f} mm: "
                               "something of its colour runs along its silhouette, or this is another tube; look "
                               "at the overlay (--overlay), or try an empty-rig photo (--background)")


def _in_clamp_frame(fit, ends: _Ends, edges: _Edges, mapper, clamp, width_mm, *, residual_px, contrast, two_frac,
                    variation) -> Measurement:
    """The fitted curve as a Measurement in the clamp frame.

    The fit's curve is sampled at 201 points evenly spaced in arc length; the origin is its clamp end, x the
    reference's clamped direction (or the fitted tangent there), y positive toward the tip's side.
    ``width_mm`` : (K2,) float, mm, at the two-edge stations of ``edges``.
    """
    s_grid, pts, th = fit.curve(201)
    ref = getattr(mapper, "reference", None)
    # the origin is where the centerline meets the clamp face (the fit starts on it: the reference line
    # when there is one); x along the clamped direction, the reference's or the fitted tangent there
    origin = pts[0]
    theta0 = float(ref["direction_rad"]) if ref is not None else float(th[0])
    e = np.array([np.cos(theta0), np.sin(theta0)])
    nrm = np.array([-e[1], e[0]])
    rel = pts - origin
    xy = np.column_stack([rel @ e, rel @ nrm])
    sign = 1.0 if xy[-1, 1] >= 0 else -1.0
    xy[:, 1] *= sign
    phi = sign * (float(th[-1]) - theta0)
    n_tip = ends.end_line[1]
    tip_face = sign * float(np.arctan2(n_tip @ nrm, n_tip @ e))
    clamp_n = -ends.start_line[1]  # the clamp face's normal points back into the jaws; compare along +x
    clamp_face = sign * float(np.arctan2(clamp_n @ nrm, clamp_n @ e))
    two = edges.two
    s_two = fit.s_points[two]
    order = np.argsort(s_two)
    profile = np.column_stack([s_two[order], width_mm[order]])
    faces = {"tip_face": ends.tip.points}
    if ends.clamp is not None:
        faces["clamp_face"] = ends.clamp.points
    m = Measurement(
        centerline_mm=xy,
        centerline_px=mapper.to_image(pts),
        phi_rad=phi,
        deflection_mm=float(xy[-1, 1]),
        arc_length_mm=float(fit.length),
        metric_per_mm=phi / float(fit.length),
        diameter_profile_mm=profile,
        diameter_mm=float(np.median(width_mm)),
        residual_px=float(residual_px),
        edge_contrast=contrast,
        tip_face_angle_rad=tip_face,
        clamp_face_angle_rad=clamp_face,
        mm_per_px=float(mapper.mm_per_px),
        clamp_point_plane_mm=pts[0].copy(),
        tip_point_plane_mm=pts[-1].copy(),
        clamp_direction_plane_rad=theta0,
        clamp=clamp,
        width_variation=variation,
        two_edge_fraction=two_frac,
        clamp_face_how=ends.clamp_how,
        edges_px={"plus": edges.plus[np.isfinite(edges.plus[:, 0])],
                  "minus": edges.minus[np.isfinite(edges.minus[:, 0])], **faces},
    )
    log.info("measured phi %.3f deg, s %.2f mm, deflection %.2f mm, residual %.3f px", m.phi_deg,
             m.arc_length_mm, m.deflection_mm, m.residual_px)
    return m
