"""One photo of a bent tube -> centerline in mm, tip slope angle phi, deflection, arc length, M = phi / s.

Pipeline (pixel coordinates (row, col); plane coordinates in mm from the scale or the calibration):

1. gray + exposure checks; segment the tube (the object farthest from the background level);
2. skeleton -> longest path -> ordered coarse curve (only to find and order, never measured);
3. both flat ends located explicitly: the tip's end face and, at the clamp, the face where the tube leaves
   the vise jaws (or the tube's own end when no jaws are in view);
4. sub-pixel silhouette edges along normals, midpoints, mapped to the plane (mm);
5. the rod model (tangent angle as a Chebyshev series in arc length) fitted between the two face lines;
   then once more with normals from the fitted model;
6. clamp frame: origin where the centerline meets the clamp face, x along the tangent there (or the
   calibration's reference photo's clamped direction), y toward the tip's side.

The paper computes s from the deflection assuming a circular arc; here s is the measured arc length of the
fitted centerline, which is what M = phi / s means and what an arc assumption only approximates.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vision.edges import EndFace, end_face, fit_line, normal_edges
from vision.errors import CalibrationError, CalibrationMismatchError, CutOffError, FitError, NoTubeError, TipCutOffError
from vision.image import check_exposure, to_gray
from vision.rodfit import RodFit, fit_rod
from vision.segment import CLAMP_SIDES, ordered_skeleton, segment_tube, smooth_path

log = logging.getLogger(__name__)

#: A fit whose edge points scatter more than this about the rod model is refused (px, RMS).
MAX_RESIDUAL_PX = 3.0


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
        Median step across the silhouette edges, fraction of full scale.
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
            "centerline_mm": np.round(self.centerline_mm, 4).tolist(),
            "diameter_profile_mm": np.round(self.diameter_profile_mm, 4).tolist(),
        }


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


def _unit(v):
    return v / np.linalg.norm(v)


def _end_tangent(path, n_pts):
    """Unit tangent (pointing past the last point) from a line fit to the last ``n_pts`` path points."""
    seg = path[-n_pts:]
    c, nrm, _ = fit_line(seg)
    t = np.array([nrm[1], -nrm[0]])
    return t if (seg[-1] - seg[0]) @ t > 0 else -t


def _line_intersection(p, d, q, n):
    """Point where the ray p + a d meets the line {x : (x - q) . n = 0}."""
    return p + d * ((q - p) @ n) / (d @ n)


def _polyline_stations(curve):
    """Cumulative arc length (px) along a polyline."""
    seg = np.hypot(*np.diff(curve, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    return s


def _resample(curve, s, s_new):
    return np.column_stack([np.interp(s_new, s, curve[:, 0]), np.interp(s_new, s, curve[:, 1])])


def _normals(points):
    t = np.gradient(points, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return np.column_stack([-t[:, 1], t[:, 0]])


def _background_outliers(points, levels, tol):
    """Flag levels that deviate from a smooth (quadratic in row, col) background by more than ``tol``.

    The uneven lighting of a plain background is smooth; an edge whose outside is another object (the
    platform touching the tip, the jaws) is not, and its edge position is biased by that object's blur.
    """
    ok = np.isfinite(levels) & np.all(np.isfinite(points), axis=1)
    bad = ~ok
    if ok.sum() < 12:
        return bad
    scale = max(float(np.ptp(points[ok])), 1.0)
    r, c = (points[:, 0] - points[ok, 0].mean()) / scale, (points[:, 1] - points[ok, 1].mean()) / scale
    a = np.column_stack([np.ones_like(r), r, c, r * r, r * c, c * c])
    use = ok.copy()
    for _ in range(3):
        coef, *_ = np.linalg.lstsq(a[use], levels[use], rcond=None)
        dev = np.abs(levels - a @ coef)
        use = ok & (dev <= tol)
        if use.sum() < 12:
            break
    return bad | ~(dev <= tol)


def _edges_on(gray, stations_px, *, half_width, tm):
    """Edge midpoints at the stations (both edges, or one clean edge and the local width).

    Returns mid (M, 2) px, plus and minus (M, 2) px (NaN on a side that was not usable), contrast (M,).
    """
    normals = _normals(stations_px)
    plus, minus, contrast, out_p, out_m = normal_edges(
        gray, stations_px, normals, half_width_px=half_width, tube_level=tm.tube_level,
        background_level=tm.background_level)
    span = tm.background_level - tm.tube_level
    tol = 0.1 * span
    both = np.concatenate([plus, minus])
    flag = _background_outliers(np.where(np.isfinite(both), both, 0), np.concatenate([out_p, out_m]), tol)
    ok_p = np.all(np.isfinite(plus), axis=1) & ~flag[: len(plus)]
    ok_m = np.all(np.isfinite(minus), axis=1) & ~flag[len(plus):]
    width = np.linalg.norm(plus - minus, axis=1)
    two = ok_p & ok_m & (contrast >= 0.3 * span)
    if two.sum() < 10:
        raise FitError("the tube's silhouette edges were not found along its length; check focus and lighting")
    med = np.median(width[two])
    two &= np.abs(width - med) <= 0.2 * med
    # where only one side is clean (the platform right under the tip at small angles, the jaws), the
    # centerline lies half the local width inside that edge: the width from the nearest two-edge stations
    idx = np.flatnonzero(two)
    local_w = np.interp(np.arange(len(width)), idx, _running_median(width[idx], 15))
    one_p = ok_p & ~ok_m
    one_m = ok_m & ~ok_p
    mid = np.full_like(plus, np.nan)
    mid[two] = 0.5 * (plus[two] + minus[two])
    mid[one_p] = plus[one_p] - normals[one_p] * 0.5 * local_w[one_p, None]
    mid[one_m] = minus[one_m] + normals[one_m] * 0.5 * local_w[one_m, None]
    use = two | one_p | one_m
    plus = np.where(ok_p[:, None] & use[:, None], plus, np.nan)
    minus = np.where(ok_m[:, None] & use[:, None], minus, np.nan)
    # the single-edge stations must stay near the two-edge stretch they borrow the width from
    return mid[use], plus[use], minus[use], np.where(np.isfinite(contrast), contrast, 0)[use], two[use]


def _running_median(x, k):
    if len(x) <= k:
        return np.full(len(x), np.median(x))
    pad = np.concatenate([np.full(k // 2, x[0]), x, np.full(k // 2, x[-1])])
    win = np.lib.stride_tricks.sliding_window_view(pad, k)
    return np.median(win, axis=1)


def measure_photo(image: np.ndarray, *, mm_per_px: float | None = None, calibration=None, clamp: str = "left",
                  max_degree: int = 8) -> Measurement:
    """Measure a photo of a bent tube: dark tube on a plain background, jaws at the clamp end.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) RGB or (H, W, 4) RGBA; uint8, uint16 or float in [0, 1]
    mm_per_px : float, mm/px, optional
        Plain scale for an undistorted, fronto-parallel view (the simulated camera's photos carry it).
    calibration : vision.calibration.Calibration or path, optional
        Lens undistortion and the image-to-plane mapping (and optionally the clamped direction from a
        reference photo), or the path of a calibration file.  Takes precedence over ``mm_per_px``.
    clamp : {"left", "right", "top", "bottom"}
        Side of the image the clamp is on.
    max_degree : int
        Highest order of the rod model's tangent-angle series (the order is chosen by BIC up to it).
        Higher orders follow sharp hinges of designed parts better but swing at the tip where only one
        edge is clean (tried: 16 misread a D 14, t 1 tube by 57 degrees); 8 is the measured compromise.

    Returns
    -------
    Measurement

    Raises
    ------
    VisionError
        A subclass naming what is wrong: ExposureError, NoTubeError, MultipleObjectsError, CutOffError /
        TipCutOffError, FitError, CalibrationMismatchError.

    Examples
    --------
    >>> import numpy as np, cv2
    >>> img = np.full((300, 600), 200, np.uint8)
    >>> _ = cv2.rectangle(img, (100, 130), (500, 170), 40, -1)   # a straight bar, 401 x 41 px
    >>> m = measure_photo(cv2.GaussianBlur(img, (0, 0), 1.0), mm_per_px=0.1)
    >>> round(m.arc_length_mm, 1), round(m.phi_deg, 2), round(m.diameter_mm, 1)
    (40.1, 0.0, 4.1)
    """
    if clamp not in CLAMP_SIDES:
        raise ValueError(f"clamp must be one of {', '.join(CLAMP_SIDES)}, got {clamp!r}")
    gray = to_gray(image)
    h, w = gray.shape
    if isinstance(calibration, (str, Path)):
        from vision.calibration import load_calibration

        calibration = load_calibration(calibration)
    if calibration is not None:
        size = tuple(calibration.image_size)
        if size != (w, h):
            raise CalibrationMismatchError(
                f"the calibration was made for {size[0]} x {size[1]} px images but the photo is {w} x {h} px; "
                "use the calibration of this camera and resolution, or calibrate again")
        mapper = calibration
    elif mm_per_px is not None:
        mapper = _Scale(mm_per_px)
    else:
        raise CalibrationError("no scale: give mm_per_px or a calibration (bendlab camera calibrate)")
    check_exposure(gray)
    tm = segment_tube(gray)
    gray = tm.gray
    half = 0.5 * tm.width_px
    path = ordered_skeleton(tm.mask, width_px=tm.width_px, clamp=clamp)
    coarse = smooth_path(path, spacing_px=max(1.0, half / 4), window_px=half / 2)
    s = _polyline_stations(coarse)
    if s[-1] + tm.width_px < 3.0 * tm.width_px:  # the skeleton stops about a width short of the ends
        raise NoTubeError(f"the largest object is about {s[-1] + tm.width_px:.0f} px long and {tm.width_px:.0f} px "
                          "wide: a block, not a tube; is the tube in view and darker than the background?")
    # the skeleton's last stretch bends into a corner of a flat end; leave it out
    trim = 0.9 * half
    keep = (s >= trim) & (s <= s[-1] - trim)
    core = coarse[keep]
    n_end = max(3, int(np.searchsorted(s[keep] - s[keep][0], 1.5 * half)))
    t_clamp = _end_tangent(core[::-1], n_end)
    t_tip = _end_tangent(core, n_end)
    faces = {}
    for name, p, t in (("clamp", core[0], t_clamp), ("tip", core[-1], t_tip)):
        face = end_face(gray, p, t, half_width_px=half, tube_level=tm.tube_level,
                        background_level=tm.background_level)
        if face is None or face.reached_border:
            if name == "tip":
                raise TipCutOffError("the tube's tip runs off the image border (no end face in view); "
                                     "frame the whole tube, tip and platform included")
            raise CutOffError("the clamp end runs off the image border (neither the vise jaws' face nor the "
                              f"tube's end is in view); frame the clamp, or check --clamp {clamp} is right")
        if abs(face.normal @ t) < 0.8:
            raise FitError(f"the {name} end is not square to the tube (face tilted "
                           f"{np.rad2deg(np.arccos(min(1, abs(face.normal @ t)))):.0f} deg); is something touching it?")
        faces[name] = face
    if tm.touches_border:
        raise CutOffError("the tube touches the image border between its ends; frame the whole tube")
    # station curve from face to face: core path plus straight runs to the face lines
    p0 = _line_intersection(core[0], -t_clamp, faces["clamp"].point, faces["clamp"].normal)
    p1 = _line_intersection(core[-1], t_tip, faces["tip"].point, faces["tip"].normal)
    curve = np.vstack([p0, core, p1])

    def stations_from(curve_px):
        sc = _polyline_stations(curve_px)
        margin = 4.0
        n = int(np.clip((sc[-1] - 2 * margin) / 1.0, 20, 1500))
        return _resample(curve_px, sc, np.linspace(margin, sc[-1] - margin, n))

    def face_line_mm(face: EndFace):
        c, nrm, _ = fit_line(mapper.to_plane(face.points))
        out = mapper.to_plane(face.point + face.normal * 5.0) - mapper.to_plane(face.point)
        return c, (nrm if nrm @ out > 0 else -nrm)

    start_line = face_line_mm(faces["clamp"])
    end_line = face_line_mm(faces["tip"])
    fit: RodFit | None = None
    for rnd in range(2):  # pass 1 on the coarse curve, pass 2 on normals of the fitted model
        lo_deg = max_degree if rnd == 0 else 2  # pass 1 only needs a good curve; pass 2 picks the order
        st = stations_from(curve)
        mid, plus, minus, contrast, two = _edges_on(gray, st, half_width=half, tm=tm)
        mid_mm = mapper.to_plane(mid)
        if fit is None:
            s_init = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(mid_mm, axis=0).T))])
            s_init += np.linalg.norm(mid_mm[0] - mapper.to_plane(p0))
            length_init = s_init[-1] + np.linalg.norm(mid_mm[-1] - mapper.to_plane(p1))
        else:
            s_init = np.interp(np.arange(len(mid_mm)), [0, len(mid_mm) - 1],
                               [fit.s_points.min(), fit.s_points.max()])
            length_init = fit.length
        fs = 0.3 * float(mapper.mm_per_px)  # residuals beyond ~0.3 px count less (Huber)
        fit = fit_rod(mid_mm, s_init=s_init, length_init=length_init, start_line=start_line, end_line=end_line,
                      min_degree=min(lo_deg, max_degree), max_degree=max_degree, huber=fs)
        # drop stray midpoints (an edge caught on the platform or a speck) and refit once
        r = np.abs(fit.residuals)
        good = r <= max(6.0 * 1.4826 * float(np.median(r)), 2 * fs)
        if not good.all() and good.sum() > 0.5 * len(good):
            mid, plus, minus, contrast, two, mid_mm = (a[good] for a in (mid, plus, minus, contrast, two, mid_mm))
            fit = fit_rod(mid_mm, s_init=fit.s_points[good], length_init=fit.length, start_line=start_line,
                          end_line=end_line, min_degree=min(lo_deg, max_degree), max_degree=max_degree, huber=fs)
        _, pts_mm, _ = fit.curve()
        curve = mapper.to_image(pts_mm)
    assert fit is not None
    scale = float(mapper.mm_per_px)
    residual_px = fit.rms / scale
    if residual_px > MAX_RESIDUAL_PX:
        raise FitError(f"the tube's edges scatter {residual_px:.1f} px about a smooth rod (limit "
                       f"{MAX_RESIDUAL_PX} px): something touches or hides part of the tube, or it is not a rod")
    s_grid, pts, th = fit.curve(201)
    if mapper.reference is not None:
        origin = np.asarray(mapper.reference["clamp_point_mm"], float)
        theta0 = float(mapper.reference["direction_rad"])
    else:
        origin, theta0 = pts[0], float(th[0])
    e = np.array([np.cos(theta0), np.sin(theta0)])
    nrm = np.array([-e[1], e[0]])
    rel = pts - origin
    xy = np.column_stack([rel @ e, rel @ nrm])
    sign = 1.0 if xy[-1, 1] >= 0 else -1.0
    xy[:, 1] *= sign
    phi = sign * (float(th[-1]) - theta0)

    def face_angle(line):
        n = line[1]
        return sign * float(np.arctan2(n @ nrm, n @ e))

    tip_face = face_angle(end_line)
    clamp_n = -start_line[1]  # the clamp face's normal points back into the jaws; compare along +x
    clamp_face = sign * float(np.arctan2(clamp_n @ nrm, clamp_n @ e))
    width_mm = np.linalg.norm(mapper.to_plane(plus[two]) - mapper.to_plane(minus[two]), axis=1)
    s_two = fit.s_points[two]
    order = np.argsort(s_two)
    profile = np.column_stack([s_two[order], width_mm[order]])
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
        edge_contrast=float(np.median(contrast)),
        tip_face_angle_rad=tip_face,
        clamp_face_angle_rad=clamp_face,
        mm_per_px=scale,
        clamp_point_plane_mm=pts[0].copy(),
        tip_point_plane_mm=pts[-1].copy(),
        clamp_direction_plane_rad=theta0,
        clamp=clamp,
        edges_px={"plus": plus[np.isfinite(plus[:, 0])], "minus": minus[np.isfinite(minus[:, 0])], "tip_face": faces["tip"].points,
                  "clamp_face": faces["clamp"].points},
    )
    log.info("measured phi %.3f deg, s %.2f mm, deflection %.2f mm, residual %.3f px", m.phi_deg,
             m.arc_length_mm, m.deflection_mm, m.residual_px)
    return m
