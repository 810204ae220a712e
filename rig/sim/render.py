"""Render what the rig camera sees: a pinhole camera with lens distortion looking at the bending plane.

The bending plane carries plane coordinates (X, Y) in mm, identical to the clamp frame of
:class:`rig.sim.scene.TubeScene` (origin at the clamp point, X along the clamped direction, Y toward the
tip's deflection).  A camera is a pose of that plane in camera coordinates plus OpenCV intrinsics and
distortion; image pixels are (row, col) inside this module and OpenCV's (x, y) only at the cv2 calls.

Rendering is analytic anti-aliasing over signed distances (negative inside): every pixel is mapped back
through the lens onto the plane, its signed distance to each object (mm) is divided by the local pixel
footprint, and coverage = clip(0.5 - d_px, 0, 1) (a box filter across the edge).  Then optical blur,
uneven lighting and sensor noise.  Ground truth comes from the scene itself, never from the pixels.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from rig.sim.scene import TubeScene

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera with Brown-Conrady distortion viewing the bending plane.

    Attributes
    ----------
    width_px, height_px : int
        Image size.
    focal_px : float, px
        Focal length (fx = fy).
    cx_px, cy_px : float, px
        Principal point (OpenCV x = column, y = row).
    dist : tuple of 5 float
        OpenCV distortion (k1, k2, p1, p2, k3).
    rvec : tuple of 3 float, rad
        Rotation (Rodrigues) of the plane frame into the camera frame.
    tvec : tuple of 3 float, mm
        Plane origin in camera coordinates.
    """

    width_px: int
    height_px: int
    focal_px: float
    cx_px: float
    cy_px: float
    dist: tuple = (0.0, 0.0, 0.0, 0.0, 0.0)
    rvec: tuple = (0.0, 0.0, 0.0)
    tvec: tuple = (0.0, 0.0, 500.0)

    @classmethod
    def framing(cls, *, width_px: int, height_px: int, x_range_mm: tuple, y_range_mm: tuple,
                focal_px: float | None = None, dist=(0.0, 0.0, 0.0, 0.0, 0.0)) -> "CameraModel":
        """A fronto-parallel camera whose view just holds the plane rectangle x_range_mm x y_range_mm.

        Image columns run along +X and rows along +Y, so a clamp at X = 0 appears on the left and the tip
        deflects downward.  ``focal_px`` defaults to twice the width (a moderate telephoto, about 28 deg).
        """
        f = float(focal_px) if focal_px is not None else 2.0 * width_px
        span_x = float(x_range_mm[1] - x_range_mm[0])
        span_y = float(y_range_mm[1] - y_range_mm[0])
        mm_per_px = max(span_x / width_px, span_y / height_px)
        z = f * mm_per_px
        xc = 0.5 * (x_range_mm[0] + x_range_mm[1])
        yc = 0.5 * (y_range_mm[0] + y_range_mm[1])
        return cls(int(width_px), int(height_px), f, (width_px - 1) / 2.0, (height_px - 1) / 2.0,
                   tuple(float(d) for d in dist), (0.0, 0.0, 0.0), (-xc, -yc, z))

    @property
    def camera_matrix(self) -> np.ndarray:
        """(3, 3) float: OpenCV intrinsic matrix."""
        return np.array([[self.focal_px, 0, self.cx_px], [0, self.focal_px, self.cy_px], [0, 0, 1.0]])

    @property
    def mm_per_px(self) -> float:
        """Nominal scale on the plane at the principal point (mm/px) for a fronto-parallel view."""
        return float(self.tvec[2] / self.focal_px)

    def with_pose(self, rvec, tvec) -> "CameraModel":
        """The same camera looking at a plane in another pose (for board photos)."""
        return CameraModel(self.width_px, self.height_px, self.focal_px, self.cx_px, self.cy_px, self.dist,
                           tuple(float(v) for v in rvec), tuple(float(v) for v in tvec))

    def to_dict(self) -> dict:
        return {"width_px": self.width_px, "height_px": self.height_px, "focal_px": self.focal_px,
                "cx_px": self.cx_px, "cy_px": self.cy_px, "dist": list(self.dist), "rvec": list(self.rvec),
                "tvec_mm": list(self.tvec), "mm_per_px": self.mm_per_px}

    def project(self, points_mm) -> np.ndarray:
        """Plane points (N, 2) [X, Y] mm -> image points (N, 2) [row, col] px, lens distortion included."""
        p = np.asarray(points_mm, dtype=float).reshape(-1, 2)
        obj = np.column_stack([p, np.zeros(len(p))])
        xy, _ = cv2.projectPoints(obj, np.array(self.rvec, float), np.array(self.tvec, float),
                                  self.camera_matrix, np.array(self.dist, float))
        xy = xy.reshape(-1, 2)
        return xy[:, ::-1].copy()

    def plane_maps(self, *, grid_step_px: int = 8) -> tuple[np.ndarray, np.ndarray]:
        """Plane coordinates seen by every pixel center.

        Returns
        -------
        X, Y : (H, W) float32, mm
            Where each pixel's ray meets the plane (NaN where the ray misses it or runs behind the camera).

        The lens undistortion is solved on a grid every ``grid_step_px`` and interpolated bilinearly
        (distortion is smooth at that scale); without distortion the map is exact.
        """
        h, w = self.height_px, self.width_px
        if any(self.dist):
            rows = np.arange(0, h + grid_step_px, grid_step_px, dtype=float)
            cols = np.arange(0, w + grid_step_px, grid_step_px, dtype=float)
            cc, rr = np.meshgrid(cols, rows)
            pts = np.column_stack([cc.ravel(), rr.ravel()]).reshape(-1, 1, 2)
            und = cv2.undistortPoints(pts, self.camera_matrix, np.array(self.dist, float), None, None, None,
                                      (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-12))
            und = und.reshape(len(rows), len(cols), 2)
            # bilinear upsampling of the coarse grid (distortion is smooth over a few pixels)
            xn, yn = _grid_upsample(und, grid_step_px, h, w)
        else:
            cols = (np.arange(w, dtype=np.float64) - self.cx_px) / self.focal_px
            rows = (np.arange(h, dtype=np.float64) - self.cy_px) / self.focal_px
            xn = np.broadcast_to(cols[None, :], (h, w))
            yn = np.broadcast_to(rows[:, None], (h, w))
        rot, _ = cv2.Rodrigues(np.array(self.rvec, float))
        t = np.array(self.tvec, float)
        nrm = rot[:, 2]  # plane normal in camera coordinates
        denom = nrm[0] * xn + nrm[1] * yn + nrm[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (nrm @ t) / denom
        lam = np.where(lam > 0, lam, np.nan)
        # point on the plane, back into plane coordinates: R^T (P - t)
        px, py, pz = lam * xn - t[0], lam * yn - t[1], lam - t[2]
        x = rot[0, 0] * px + rot[1, 0] * py + rot[2, 0] * pz
        y = rot[0, 1] * px + rot[1, 1] * py + rot[2, 1] * pz
        return x.astype(np.float32), y.astype(np.float32)


def _grid_upsample(grid, step, h, w):
    """Bilinear interpolation of a (R, C, 2) grid sampled every ``step`` px to every pixel (H, W)."""
    r = np.arange(h) / step
    c = np.arange(w) / step
    r0 = np.minimum(r.astype(int), grid.shape[0] - 2)
    c0 = np.minimum(c.astype(int), grid.shape[1] - 2)
    fr = (r - r0)[:, None]
    fc = (c - c0)[None, :]
    out = []
    for k in range(2):
        g = grid[..., k]
        a = g[r0][:, c0]
        b = g[r0][:, c0 + 1]
        cc = g[r0 + 1][:, c0]
        d = g[r0 + 1][:, c0 + 1]
        out.append((a * (1 - fr) * (1 - fc) + b * (1 - fr) * fc + cc * fr * (1 - fc) + d * fr * fc))
    return out[0], out[1]


@dataclass(frozen=True)
class RenderStyle:
    """Looks of the rendered photo.  Levels are 8-bit counts (0-255) before lighting and noise.

    Attributes
    ----------
    background, tube, jaws, platform : float, counts
        Levels of the plain background, the tube's core, the vise jaws and the sensor platform.
    shading : float
        Fraction by which the tube darkens toward its silhouette (diffuse cylinder, 0 = flat).
    lighting : float
        Uneven lighting: relative fall-off toward the image corners plus a left-right gradient.
    blur_px : float, px
        Gaussian optical blur (sigma).
    noise : float, counts
        Gaussian sensor noise (sigma).
    """

    background: float = 195.0
    tube: float = 60.0
    jaws: float = 150.0
    platform: float = 155.0
    shading: float = 0.35
    lighting: float = 0.12
    blur_px: float = 0.8
    noise: float = 2.0


def _coverage(sd_mm, mm_per_px):
    """Box-filtered coverage of a pixel whose center is at signed distance sd_mm (negative inside)."""
    return np.clip(0.5 - sd_mm / mm_per_px, 0.0, 1.0)


def _box_sd(x, y, x0, x1, y0, y1):
    """Signed distance (mm) to an axis-aligned box on the plane, negative inside."""
    dx = np.maximum(x0 - x, x - x1)
    dy = np.maximum(y0 - y, y - y1)
    outside = np.hypot(np.maximum(dx, 0), np.maximum(dy, 0))
    return outside + np.minimum(np.maximum(dx, dy), 0)


def _lighting_field(h, w, strength):
    r = np.linspace(-1, 1, h)[:, None]
    c = np.linspace(-1, 1, w)[None, :]
    return (1.0 - 0.5 * strength * (r**2 + c**2) + 0.25 * strength * c).astype(np.float32)


def _finish(img, style, rng, dtype=np.uint8):
    """Blur, noise and quantization of a float image in counts."""
    if style.blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), style.blur_px)
    if style.noise > 0:
        img = img + rng.normal(0.0, style.noise, img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(dtype)


def consistent_centerline(scene: TubeScene) -> np.ndarray:
    """The scene's centerline (N, 2) mm, rebuilt from its tangent angle where a sample disagrees with it.

    The tangent angle theta(s) and the positions must agree (x' = cos theta, y' = sin theta).  A sample
    that jumps away from the integrated curve by more than 1e-3 of the length is replaced and reported at
    WARNING.  A guard: scipy.special.ellipeinc returns wrong values at isolated arguments (scipy 1.17, at
    m = 0.75 - 3e-16), which once put single elastica points millimetres off; mechanics now evaluates the
    elliptic integrals by Carlson's forms, but a scene from elsewhere is still checked.
    """
    s = np.asarray(scene.s_mm, float)
    c = np.asarray(scene.centerline_mm, float)
    th = np.asarray(scene.theta_rad, float)
    ds = np.diff(s)
    integ = np.zeros_like(c)
    integ[1:, 0] = np.cumsum(0.5 * (np.cos(th[1:]) + np.cos(th[:-1])) * ds)
    integ[1:, 1] = np.cumsum(0.5 * (np.sin(th[1:]) + np.sin(th[:-1])) * ds)
    integ += c[0]
    bad = np.hypot(*(c - integ).T) > 1e-3 * max(float(s[-1]), 1.0)
    if bad.any():
        log.warning("scene centerline: %d sample(s) disagree with the tangent angle (first at s = %.3f mm); "
                    "rendering the curve integrated from theta", int(bad.sum()), float(s[np.argmax(bad)]))
        return np.where(bad[:, None], integ, c)
    return c


def _tube_sd(scene: TubeScene, x, y, band):
    """Signed distance (mm) to the tube silhouette, and the lateral position u in [-1, 1], on ``band``.

    The silhouette is swept along the centerline with the true diameter; the tip ends in a flat face
    normal to the tangent; behind the clamp point the tube continues straight through the jaws and ends
    flush with their back face.
    """
    s = np.asarray(scene.s_mm, float)
    c = consistent_centerline(scene)
    r_all = 0.5 * np.asarray(scene.outer_diameter_mm, float)
    # densify so nearest-sample projection is exact to well below a pixel
    step = 0.02 * float(np.min(r_all))
    n_dense = int(np.ceil(s[-1] / step)) + 1
    sd_ = np.linspace(0.0, s[-1], n_dense)
    th = np.interp(sd_, s, np.asarray(scene.theta_rad, float))
    cx = np.interp(sd_, s, c[:, 0])
    cy = np.interp(sd_, s, c[:, 1])
    back = float(scene.clamp_length_mm)
    sb = np.linspace(-back, 0.0, int(np.ceil(back / step)) + 1)[:-1]
    s_full = np.concatenate([sb, sd_])
    cx = np.concatenate([sb, cx])  # straight in the clamp: x = s, y = 0, theta = 0
    cy = np.concatenate([np.zeros_like(sb), cy])
    th = np.concatenate([np.zeros_like(sb), th])
    tree = cKDTree(np.column_stack([cx, cy]))
    px, py = x[band].astype(float), y[band].astype(float)
    _, j = tree.query(np.column_stack([px, py]))
    tx, ty = np.cos(th[j]), np.sin(th[j])
    dx, dy = px - cx[j], py - cy[j]
    along = dx * tx + dy * ty
    lateral = -dx * ty + dy * tx
    s_star = s_full[j] + along
    r = np.interp(np.clip(s_star, 0, s[-1]), s, r_all)
    sd = np.abs(lateral) - r
    sd = np.where(s_star > s[-1], np.maximum(sd, s_star - s[-1]), sd)
    sd = np.where(s_star < -back, np.maximum(sd, -back - s_star), sd)  # the tube ends flush with the jaws
    u = np.clip(lateral / r, -1.0, 1.0)
    return sd, u


def render_scene(scene: TubeScene, camera: CameraModel, *, rng: np.random.Generator,
                 style: RenderStyle = RenderStyle()) -> tuple[np.ndarray, dict]:
    """Render one photo of the bent tube in the vise, with its ground truth.

    Parameters
    ----------
    scene : TubeScene
        What is in front of the camera (clamp frame = plane frame, mm).
    camera : CameraModel
    rng : numpy.random.Generator
        Source of the sensor noise (seeded by the caller).
    style : RenderStyle

    Returns
    -------
    image : (H, W) uint8
        Grayscale photo.
    truth : dict
        ``centerline_mm`` (N, 2) [x, y] mm in the clamp frame, ``centerline_px`` (N, 2) [row, col] px,
        ``phi_rad``, ``deflection_mm``, ``arc_length_mm``, ``diameter_mm`` (median outer diameter),
        ``metric_per_mm``, ``mm_per_px`` (nominal) and ``camera`` (the model as a dict).
    """
    h, w = camera.height_px, camera.width_px
    x, y = camera.plane_maps()
    valid = np.isfinite(x) & np.isfinite(y)
    x = np.where(valid, x, 1e9).astype(np.float32)
    y = np.where(valid, y, 1e9).astype(np.float32)
    mmpp = camera.mm_per_px
    light = _lighting_field(h, w, style.lighting)
    img = np.full((h, w), style.background, np.float32)

    # platform: a block under the tip, its top surface at platform_y_mm
    x0, x1 = scene.platform_x_mm
    a = _coverage(_box_sd(x, y, x0, x1, scene.platform_y_mm, scene.platform_y_mm + 1e4), mmpp)
    img = img * (1 - a) + style.platform * a

    # tube: only pixels near the projected centerline need the distance query
    cl = consistent_centerline(scene)
    center_px = camera.project(cl)
    back_px = camera.project([[-scene.clamp_length_mm, 0.0], [0.0, 0.0]])
    poly = np.vstack([back_px, center_px])[:, ::-1]  # (x, y) for cv2
    d_px = float(np.max(scene.outer_diameter_mm)) / mmpp
    band_img = np.zeros((h, w), np.uint8)
    cv2.polylines(band_img, [np.round(poly * 4).astype(np.int32)], False, 1,
                  thickness=int(np.ceil(d_px * 1.5 + 12)), lineType=cv2.LINE_8, shift=2)
    band = band_img.astype(bool) & valid
    if band.any():
        sd, u = _tube_sd(scene, x, y, band)
        a_t = _coverage(sd, mmpp)
        level = style.tube * (1.0 - style.shading + style.shading * np.sqrt(1.0 - u**2))
        img[band] = img[band] * (1 - a_t) + level * a_t

    # jaws: the block gripping the tube behind the clamp point, drawn over it
    a = _coverage(_box_sd(x, y, -scene.clamp_length_mm, 0.0, -scene.jaw_height_mm, scene.jaw_height_mm), mmpp)
    img = img * (1 - a) + style.jaws * a

    img = _finish(img * light, style, rng)
    truth = {
        "centerline_mm": cl.copy(),
        "centerline_px": camera.project(cl),
        "phi_rad": scene.tip_angle_rad,
        "deflection_mm": scene.deflection_mm,
        "arc_length_mm": scene.arc_length_mm,
        "diameter_mm": float(np.median(scene.outer_diameter_mm)),
        "metric_per_mm": scene.tip_angle_rad / scene.arc_length_mm,
        "mm_per_px": mmpp,
        "camera": camera.to_dict(),
    }
    return img, truth


def scene_framing(scene: TubeScene, *, width_px: int, height_px: int, focal_px: float | None = None,
                  dist=(0.0, 0.0, 0.0, 0.0, 0.0), margin_mm: float = 6.0) -> CameraModel:
    """A fixed rig camera for a tube of this length: the jaws' face on the left, room for 75 deg of bend.

    Depends only on the free length, the jaw size and the diameter (not on the load), so every photo of
    a campaign with one free length has the same scale.
    """
    length = scene.arc_length_mm
    d = float(np.max(scene.outer_diameter_mm))
    x_range = (-min(scene.clamp_length_mm, 0.12 * length) - margin_mm, length + d + margin_mm)
    y_range = (-scene.jaw_height_mm - margin_mm, 0.78 * length + d + margin_mm)
    return CameraModel.framing(width_px=width_px, height_px=height_px, x_range_mm=x_range, y_range_mm=y_range,
                               focal_px=focal_px, dist=dist)


def scene_from_shape(shape, *, diameter_mm, clamp_length_mm: float = 15.0, jaw_height_mm: float | None = None,
                     platform_length_mm: float = 30.0) -> TubeScene:
    """A :class:`TubeScene` for an elastica shape (``mechanics.ElasticaShape``) of a uniform tube.

    The platform's top touches the lower corner of the tip's end face, as on the rig.  For tests and
    benchmarks that render photos without a simulated rig.
    """
    r = 0.5 * float(diameter_mm)
    pts = shape.points_mm()
    phi = shape.tip_angle_rad
    tip = pts[-1]
    corner = tip + r * np.array([-np.sin(phi), np.cos(phi)])  # lower corner of the end face
    jaw = float(jaw_height_mm) if jaw_height_mm is not None else max(2.5 * r, r + 6.0)
    return TubeScene(
        s_mm=np.asarray(shape.s_mm, float),
        centerline_mm=pts,
        theta_rad=np.asarray(shape.theta_rad, float),
        outer_diameter_mm=np.full(len(pts), float(diameter_mm)),
        clamp_length_mm=float(clamp_length_mm),
        jaw_height_mm=jaw,
        platform_y_mm=float(corner[1]),
        platform_x_mm=(float(corner[0] - 0.5 * platform_length_mm), float(corner[0] + 0.5 * platform_length_mm)),
        force_n=float(shape.force_n),
    )
