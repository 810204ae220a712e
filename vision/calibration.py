"""Camera calibration with a ChArUco board: lens intrinsics and distortion, the image-to-plane mapping in mm,
and optionally the clamp point and clamped direction from a reference photo of the straight tube.

OpenCV >= 4.14 (or 5.x) is required: older 4.x releases place ChArUco corners half a pixel off.  Inside
this module points are OpenCV (x, y) = (col, row); the public mapping methods take and return [row, col].

Without undistortion, lengths on the plane are wrong by 1-1.6 % for a moderate lens: the same size as the
deviations the bend tests exist to measure, so a real camera needs this calibration.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
from pydantic import Field, model_validator

from confkit import Strict
from recordkit import utc_now
from vision.errors import BoardNotFoundError, CalibrationError, CalibrationQualityError, VisionError
from vision.image import to_gray
from vision.measure import measure_photo

log = logging.getLogger(__name__)

#: Refuse a calibration whose RMS reprojection error exceeds this (px).
MAX_REPROJECTION_PX = 1.0
SCHEMA = "bendlab.calibration/1"


class BoardSpec(Strict):
    """A ChArUco board (``configs/board.toml``).  Sizes in mm, as printed (measure the print!)."""

    #: squares per side: a ChArUco board needs 2 or more to have an inner corner; 100 is beyond any print
    squares_x: int = Field(11, ge=2, le=100)
    squares_y: int = Field(8, ge=2, le=100)
    square_mm: float = Field(10.0, gt=0)
    #: the marker sits inside its square: 0 < marker_mm < square_mm
    marker_mm: float = Field(7.0, gt=0)
    dictionary: str = "DICT_5X5_100"
    #: boards made before OpenCV 4.6 (or by calib.io) with an even row count use the legacy layout
    legacy_pattern: bool = False

    @model_validator(mode="after")
    def _check(self):
        if self.marker_mm >= self.square_mm:
            raise ValueError(f"marker_mm = {self.marker_mm:g} mm must be smaller than square_mm = "
                             f"{self.square_mm:g} mm")
        return self


def load_board(path: str | Path | None = None) -> BoardSpec:
    """Read a board spec from TOML (``[board]`` table or top level); the default board without a path."""
    import confkit

    if path is None:
        return BoardSpec()
    data = confkit.read_toml(path)
    data = data.get("board", data)
    return confkit.load_dict(BoardSpec, data, source=str(path))


def make_board(spec: BoardSpec) -> "cv2.aruco.CharucoBoard":
    """The OpenCV board object for a spec."""
    name = spec.dictionary
    if not hasattr(cv2.aruco, name):
        raise CalibrationError(f"unknown ArUco dictionary {name!r} (use a cv2.aruco name such as DICT_5X5_100)")
    if spec.marker_mm >= spec.square_mm:
        raise CalibrationError(f"marker size {spec.marker_mm} mm must be smaller than the square {spec.square_mm} mm")
    board = cv2.aruco.CharucoBoard((spec.squares_x, spec.squares_y), float(spec.square_mm), float(spec.marker_mm),
                                   cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)))
    board.setLegacyPattern(bool(spec.legacy_pattern))
    return board


def _gray8(image) -> np.ndarray:
    g = to_gray(image)
    return np.clip(np.rint(g * 255.0), 0, 255).astype(np.uint8)


def detect_board(image: np.ndarray, spec: BoardSpec, *, min_corners: int = 12):
    """ChArUco corners in a photo.

    Returns
    -------
    corners_xy : (N, 2) float32, px, OpenCV (x, y), or None when fewer than ``min_corners`` were found
    ids : (N,) int32 or None
    """
    board = make_board(spec)
    det = cv2.aruco.CharucoDetector(board)
    corners, ids, _, _ = det.detectBoard(_gray8(image))
    if ids is None or len(ids) < min_corners:
        return None, None
    return corners.reshape(-1, 2).astype(np.float32), ids.ravel().astype(np.int32)


@dataclass(frozen=True)
class Calibration:
    """A calibrated camera looking at the bending plane.

    Attributes
    ----------
    image_size : (int, int)
        (width, height) px of the photos it applies to.
    camera_matrix : (3, 3) float
    dist_coeffs : (5,) float
        OpenCV (k1, k2, p1, p2, k3).
    homography : (3, 3) float
        Undistorted pixel (x, y) -> plane (X, Y) mm, from the board lying in the tube's plane.
    reprojection_error_px : float, px
        RMS reprojection error of the intrinsic calibration.
    plane_error_mm : float, mm
        RMS residual of the board corners under the plane mapping.
    n_views : int
        Board photos used.
    mm_per_px : float, mm/px
        Scale at the image center.
    reference : dict or None
        ``clamp_point_mm`` [X, Y] and ``direction_rad`` (plane frame) from a photo of the straight tube.
    board : dict
    created_at : str
    opencv_version : str
    """

    image_size: tuple
    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    homography: np.ndarray
    reprojection_error_px: float
    plane_error_mm: float
    n_views: int
    mm_per_px: float
    reference: dict | None = None
    board: dict = field(default_factory=dict)
    created_at: str = ""
    opencv_version: str = cv2.__version__

    def to_plane(self, points_px) -> np.ndarray:
        """Image points [row, col] px (..., 2) -> plane points [X, Y] mm, lens distortion removed."""
        p = np.asarray(points_px, float)
        shape = p.shape
        xy = p.reshape(-1, 2)[:, ::-1].reshape(-1, 1, 2)
        und = cv2.undistortPoints(xy, self.camera_matrix, self.dist_coeffs, None, None, self.camera_matrix,
                                  (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-12))
        out = cv2.perspectiveTransform(und.reshape(-1, 1, 2), self.homography)
        return out.reshape(shape)

    def to_image(self, points_mm) -> np.ndarray:
        """Plane points [X, Y] mm (..., 2) -> image points [row, col] px, lens distortion applied."""
        p = np.asarray(points_mm, float)
        shape = p.shape
        und = cv2.perspectiveTransform(p.reshape(-1, 1, 2), np.linalg.inv(self.homography)).reshape(-1, 2)
        k_inv = np.linalg.inv(self.camera_matrix)
        ray = np.column_stack([und, np.ones(len(und))]) @ k_inv.T
        xy, _ = cv2.projectPoints(ray, np.zeros(3), np.zeros(3), self.camera_matrix, self.dist_coeffs)
        return xy.reshape(-1, 2)[:, ::-1].reshape(shape)

    def to_json_dict(self) -> dict:
        return {
            "schema": SCHEMA,
            "image_size": list(self.image_size),
            "camera_matrix": np.asarray(self.camera_matrix).tolist(),
            "dist_coeffs": np.asarray(self.dist_coeffs).ravel().tolist(),
            "homography": np.asarray(self.homography).tolist(),
            "reprojection_error_px": self.reprojection_error_px,
            "plane_error_mm": self.plane_error_mm,
            "n_views": self.n_views,
            "mm_per_px": self.mm_per_px,
            "reference": self.reference,
            "board": self.board,
            "created_at": self.created_at,
            "opencv_version": self.opencv_version,
        }

    @classmethod
    def from_json_dict(cls, d: dict, *, source: str = "<calibration>") -> "Calibration":
        try:
            if d.get("schema") != SCHEMA:
                raise KeyError("schema")
            ref = d.get("reference")
            return cls(
                image_size=(int(d["image_size"][0]), int(d["image_size"][1])),
                camera_matrix=np.array(d["camera_matrix"], float).reshape(3, 3),
                dist_coeffs=np.array(d["dist_coeffs"], float).ravel(),
                homography=np.array(d["homography"], float).reshape(3, 3),
                reprojection_error_px=float(d["reprojection_error_px"]),
                plane_error_mm=float(d["plane_error_mm"]),
                n_views=int(d["n_views"]),
                mm_per_px=float(d["mm_per_px"]),
                reference=None if ref is None else {"clamp_point_mm": [float(v) for v in ref["clamp_point_mm"]],
                                                    "direction_rad": float(ref["direction_rad"])},
                board=dict(d.get("board", {})),
                created_at=str(d.get("created_at", "")),
                opencv_version=str(d.get("opencv_version", "")),
            )
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise CalibrationError(f"{source}: not a bendlab calibration file (bad or missing {exc}); "
                                   "make one with `bendlab camera calibrate`") from None


def save_calibration(cal: Calibration, path: str | Path) -> None:
    """Write the calibration as JSON."""
    Path(path).write_text(json.dumps(cal.to_json_dict(), indent=2) + "\n", encoding="utf-8")


def load_calibration(path: str | Path) -> Calibration:
    """Read a calibration file written by :func:`save_calibration`.

    Raises
    ------
    CalibrationError
        Missing, unreadable or not a calibration.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CalibrationError(f"{p}: no such calibration file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CalibrationError(f"{p}: cannot read the calibration ({exc})") from None
    if not isinstance(data, dict):
        raise CalibrationError(f"{p}: not a bendlab calibration file")
    return Calibration.from_json_dict(data, source=str(p))


def _scale_at(homography, camera_matrix, dist, x, y):
    """mm per px of the plane mapping around image point (x, y) (geometric mean of the two directions)."""
    pts = np.array([[x, y], [x + 1, y], [x, y + 1]], float).reshape(-1, 1, 2)
    und = cv2.undistortPoints(pts, camera_matrix, dist, None, None, camera_matrix)
    q = cv2.perspectiveTransform(und, homography).reshape(-1, 2)
    jac = np.column_stack([q[1] - q[0], q[2] - q[0]])
    return float(np.sqrt(abs(np.linalg.det(jac))))


def calibrate(images, *, board: BoardSpec | None = None, plane_image=None, reference_image=None,
              reference_clamp: str = "left", min_views: int = 4, max_error_px: float = MAX_REPROJECTION_PX,
              names=None) -> Calibration:
    """Calibrate from ChArUco board photos.

    Parameters
    ----------
    images : sequence of (H, W[, C]) arrays
        Board photos at several tilts and positions (4 or more, the more varied the better).
    board : BoardSpec, optional
        The board (default: 11 x 8 squares of 10 mm, 7 mm DICT_5X5_100 markers).
    plane_image : array, optional
        A photo with the board lying in the tube's bending plane; default the first of ``images``.
    reference_image : array, optional
        The unloaded, straight tube in the vise: fixes the clamp point and the clamped direction.
    reference_clamp : str
        Side of the clamp in the reference photo.
    min_views : int
    max_error_px : float, px
        Largest acceptable RMS reprojection error.
    names : sequence of str, optional
        Names of the photos, for messages.

    Raises
    ------
    BoardNotFoundError
        The board was found in fewer than ``min_views`` photos, or not in the plane photo.
    CalibrationQualityError
        The reprojection error exceeds ``max_error_px``.
    """
    spec = board or BoardSpec()
    cb = make_board(spec)
    images = list(images)
    names = list(names) if names is not None else [f"photo {i + 1}" for i in range(len(images))]
    size = None
    objs, imgs, missed = [], [], []
    for img, name in zip(images, names):
        h, w = np.asarray(img).shape[:2]
        if size is None:
            size = (w, h)
        elif (w, h) != size:
            raise CalibrationError(f"{name} is {w} x {h} px but the first photo is {size[0]} x {size[1]} px; "
                                   "calibrate one camera resolution at a time")
        corners, ids = detect_board(img, spec)
        if corners is None:
            missed.append(name)
            continue
        obj, ip = cb.matchImagePoints(corners.reshape(-1, 1, 2), ids)
        objs.append(obj.astype(np.float32))
        imgs.append(ip.astype(np.float32))
    if len(objs) < min_views:
        raise BoardNotFoundError(
            f"the ChArUco board was found in {len(objs)} of {len(images)} photos, {min_views} are needed"
            + (f" (not found in: {', '.join(missed[:8])}{' ...' if len(missed) > 8 else ''})" if missed else "")
            + "; check the board settings (squares, sizes, dictionary), focus and lighting")
    flags = cv2.CALIB_FIX_K3  # k3 is poorly determined from a handful of views and trades off against k1, k2
    rms, k, dist, _, _ = cv2.calibrateCamera(objs, imgs, size, None, None, flags=flags)
    log.info("calibrated from %d views: rms %.3f px, fx %.1f, dist %s", len(objs), rms, k[0, 0], dist.ravel())
    if rms > max_error_px:
        raise CalibrationQualityError(
            f"reprojection error {rms:.2f} px exceeds {max_error_px} px; retake blurred or moving photos, "
            "check the board is flat and its printed sizes match the board settings")
    plane = images[0] if plane_image is None else plane_image
    corners, ids = detect_board(plane, spec)
    if corners is None:
        raise BoardNotFoundError("the ChArUco board was not found in the plane photo (the board lying in the "
                                 "tube's plane); retake it with the whole board in view")
    obj, ip = cb.matchImagePoints(corners.reshape(-1, 1, 2), ids)
    und = cv2.undistortPoints(ip.reshape(-1, 1, 2).astype(float), k, dist, None, None, k)
    hom, _ = cv2.findHomography(und.reshape(-1, 2), obj.reshape(-1, 3)[:, :2].astype(float), 0)
    mapped = cv2.perspectiveTransform(und.reshape(-1, 1, 2), hom).reshape(-1, 2)
    plane_err = float(np.sqrt(np.mean(np.sum((mapped - obj.reshape(-1, 3)[:, :2]) ** 2, axis=1))))
    w, h = size
    cal = Calibration(
        image_size=size, camera_matrix=k, dist_coeffs=dist.ravel(), homography=hom,
        reprojection_error_px=float(rms), plane_error_mm=plane_err, n_views=len(objs),
        mm_per_px=_scale_at(hom, k, dist, (w - 1) / 2, (h - 1) / 2), reference=None,
        board=spec.model_dump(), created_at=utc_now(),
    )
    if reference_image is not None:
        cal = with_reference(cal, reference_image, clamp=reference_clamp)
    return cal


def with_reference(cal: Calibration, image: np.ndarray, *, clamp: str = "left") -> Calibration:
    """The calibration plus the clamp point and clamped direction measured on a photo of the straight tube."""
    try:
        m = measure_photo(image, calibration=replace(cal, reference=None), clamp=clamp)
    except VisionError as exc:
        raise CalibrationError(f"the reference photo (straight tube) could not be measured: {exc}") from None
    if abs(m.phi_deg) > 1.0:
        raise CalibrationError(f"the reference tube is bent by {m.phi_deg:.2f} deg; the reference photo must show "
                               "the unloaded, straight tube")
    # the straight tube's whole length gives the direction far better than its tangent at the clamp
    chord = np.asarray(m.tip_point_plane_mm) - np.asarray(m.clamp_point_plane_mm)
    ref = {"clamp_point_mm": [float(v) for v in m.clamp_point_plane_mm],
           "direction_rad": float(np.arctan2(chord[1], chord[0]))}
    return replace(cal, reference=ref)
