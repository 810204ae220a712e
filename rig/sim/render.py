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
from rig.sim.styles import RenderStyle, clutter_shapes, finish, lighting_field, texture_lines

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


def _coverage(sd_mm, mm_per_px):
    """Box-filtered coverage of a pixel whose center is at signed distance sd_mm (negative inside)."""
    return np.clip(0.5 - sd_mm / mm_per_px, 0.0, 1.0)


def _box_sd(x, y, x0, x1, y0, y1):
    """Signed distance (mm) to an axis-aligned box on the plane, negative inside."""
    dx = np.maximum(x0 - x, x - x1)
    dy = np.maximum(y0 - y, y - y1)
    outside = np.hypot(np.maximum(dx, 0), np.maximum(dy, 0))
    return outside + np.minimum(np.maximum(dx, dy), 0)


def consistent_centerline(scene: TubeScene) -> np.ndarray:
    """The scene's centerline (N, 2) mm, rebuilt from its tangent angle where a sample disagrees with it.

    The tangent angle theta(s) and the positions must agree (x' = cos theta, y' = sin theta).  A sample
    that jumps away from the integrated curve by more than 1e-3 of the length is replaced and reported at
    WARNING.  A guard: scipy.special.ellipeinc returns wrong values at isolated arguments (scipy 1.17.1, at
    m three ulps below 0.75: tests/mechanics/repro_scipy_ellipeinc.py), which once put single elastica points
    millimetres off; mechanics now evaluates the elliptic integrals by Carlson's forms, but a scene from
    elsewhere is still checked.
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
    # inside a box the signed distance is the larger of the (negative) distances to its sides: near the tip
    # face a pixel is as far inside as the face is behind it, however far the silhouette is
    sd = np.maximum(np.abs(lateral) - r, s_star - s[-1])
    sd = np.maximum(sd, -back - s_star)  # the tube ends flush with the jaws' back
    u = np.clip(lateral / r, -1.0, 1.0)
    return sd, u


def render_scene(scene: TubeScene, camera: CameraModel, *, rng: np.random.Generator,
                 style: RenderStyle = RenderStyle(), draw_tube: bool = True) -> tuple[np.ndarray, dict]:
    """Render one photo of the bent tube in the vise, with its ground truth.

    Parameters
    ----------
    scene : TubeScene
        What is in front of the camera (clamp frame = plane frame, mm).
    camera : CameraModel
    rng : numpy.random.Generator
        Source of the sensor noise (seeded by the caller).
    style : RenderStyle
        The bench's looks (:mod:`rig.sim.styles`).
    draw_tube : bool
        False renders the empty rig (jaws, platform, backdrop): the optional background photo of
        ``vision.measure_photo``.

    Returns
    -------
    image : (H, W) uint8, or (H, W, 3) uint8 RGB for a colour style
        The photo.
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
    light = lighting_field(h, w, style)
    colour = style.is_colour
    if colour:
        light = light[..., None]

    def paint(img, cover, name_or_level):
        """Composite a surface of this colour over ``img`` with coverage ``cover`` (H, W)."""
        level = style.level(name_or_level) if isinstance(name_or_level, str) else name_or_level
        a = cover[..., None] if colour else cover
        return img * (1 - a) + (level if colour else level[0]) * a

    img = np.full((h, w, 3) if colour else (h, w), 0.0, np.float32)
    img[...] = style.level("background") if colour else style.level("background")[0]
    minor, major = texture_lines(x, y, style, mmpp)
    if minor is not None:
        bg = style.level("background")
        img = paint(img, minor, style.level("texture_minor") if style.texture_minor is not None else 0.85 * bg)
        img = paint(img, major, style.level("texture_major") if style.texture_major is not None else 0.6 * bg)
    if style.ruler is not None:
        img = _paint_ruler(img, paint, x, y, scene, mmpp, style)
    if style.clutter:
        img = _paint_clutter(img, paint, x, y, camera, style)

    # platform: a block under the tip, its top surface at platform_y_mm (or a pad on a sensor body)
    x0, x1 = scene.platform_x_mm
    py = scene.platform_y_mm
    if style.sensor is not None:
        xc = 0.5 * (x0 + x1)
        img = paint(img, _coverage(_box_sd(x, y, xc - 11.0, xc + 11.0, py + 4.0, py + 1e4), mmpp), "sensor")
        img = paint(img, _coverage(_box_sd(x, y, x0, x1, py, py + 4.0), mmpp), "platform")
    else:
        img = paint(img, _coverage(_box_sd(x, y, x0, x1, py, py + 1e4), mmpp), "platform")

    cl = consistent_centerline(scene)
    if draw_tube:
        img = _paint_tube(img, scene, cl, camera, x, y, valid, style)

    # jaws: the block gripping the tube behind the clamp point, drawn over it
    img = paint(img, _coverage(_box_sd(x, y, -scene.clamp_length_mm, 0.0, -scene.jaw_height_mm,
                                       scene.jaw_height_mm), mmpp), "jaws")

    img = finish(img * light, style, rng)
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


def _paint_tube(img, scene, cl, camera, x, y, valid, style):
    """The tube over ``img``: shaded like a diffuse cylinder, with an optional specular highlight."""
    h, w = img.shape[:2]
    mmpp = camera.mm_per_px
    # only pixels near the projected centerline need the distance query
    center_px = camera.project(cl)
    back_px = camera.project([[-scene.clamp_length_mm, 0.0], [0.0, 0.0]])
    poly = np.vstack([back_px, center_px])[:, ::-1]  # (x, y) for cv2
    d_px = float(np.max(scene.outer_diameter_mm)) / mmpp
    band_img = np.zeros((h, w), np.uint8)
    cv2.polylines(band_img, [np.round(poly * 4).astype(np.int32)], False, 1,
                  thickness=int(np.ceil(d_px * 1.5 + 12)), lineType=cv2.LINE_8, shift=2)
    band = band_img.astype(bool) & valid
    if not band.any():
        return img
    sd, u = _tube_sd(scene, x, y, band)
    a_t = _coverage(sd, mmpp)
    shade = 1.0 - style.shading + style.shading * np.sqrt(1.0 - u**2)
    tube = style.level("tube")
    if style.is_colour:
        level = tube[None, :] * shade[:, None]
        if style.gloss:
            spec = style.gloss * np.exp(-0.5 * ((u - style.gloss_at) / style.gloss_width) ** 2)
            level = level * (1 - spec[:, None]) + 255.0 * spec[:, None]
        img[band] = img[band] * (1 - a_t[:, None]) + level * a_t[:, None]
    else:
        level = tube[0] * shade
        if style.gloss:
            spec = style.gloss * np.exp(-0.5 * ((u - style.gloss_at) / style.gloss_width) ** 2)
            level = level * (1 - spec) + 255.0 * spec
        img[band] = img[band] * (1 - a_t) + level * a_t
    return img


def _paint_ruler(img, paint, x, y, scene, mmpp, style):
    """A steel ruler standing below the clamp (18 mm wide, ticks every mm), running off the image bottom."""
    x0, x1, y0 = 3.0, 21.0, scene.jaw_height_mm + 2.0
    img = paint(img, _coverage(_box_sd(x, y, x0, x1, y0, y0 + 1e4), mmpp), "ruler")
    k = np.round(y - y0)
    tick_len = np.where(k % 10 == 0, 8.0, np.where(k % 5 == 0, 5.0, 3.0))
    along = np.clip(0.5 + (0.06 - np.abs(y - y0 - k)) / mmpp, 0.0, 1.0)
    across = np.clip(0.5 - np.maximum(x0 - x, x - (x0 + tick_len)) / mmpp, 0.0, 1.0)
    ticks = (along * across * (y > y0 + 0.5)).astype(np.float32)
    return paint(img, ticks, np.full(img.shape[2] if img.ndim == 3 else 1, 25.0, np.float32))


def _paint_clutter(img, paint, x, y, camera, style):
    """Cables and tools lying on the bench, drawn where they project (anti-aliased polylines)."""
    h, w = img.shape[:2]
    ok = np.isfinite(x) & (np.abs(x) < 1e8)
    xr = (float(np.min(x[ok])), float(np.max(x[ok])))
    yr = (float(np.min(y[ok])), float(np.max(y[ok])))
    for pts, width_mm, colour in clutter_shapes(style, x_range_mm=xr, y_range_mm=yr):
        px = camera.project(pts)[:, ::-1]  # (x, y) for cv2
        cover = np.zeros((h, w), np.uint8)
        thick = max(1, int(round(width_mm / camera.mm_per_px)))
        cv2.polylines(cover, [np.round(px * 16).astype(np.int32)], False, 255, thickness=thick,
                      lineType=cv2.LINE_AA, shift=4)
        img = paint(img, cover.astype(np.float32) / 255.0, colour)
    return img


def rig_framing(*, free_length_mm: float, clamp_length_mm: float, jaw_height_mm: float, width_px: int,
                height_px: int, max_diameter_mm: float = 14.0, focal_px: float | None = None,
                dist=(0.0, 0.0, 0.0, 0.0, 0.0), margin_mm: float = 6.0) -> CameraModel:
    """The rig camera's fixed view, from the rig's geometry alone: the jaws' face on the left, room for the
    largest tube the rig takes and 75 deg of bend.

    The camera rides on the vise carriage, so the clamp stays put in the image while the tip deflects (the
    simulator draws the tube in the clamp frame, its platform mirrored across the tube axis; no bench-fixed
    view is consistent with that picture).  It is the same for every tube and every run of one rig config,
    as a camera mounted on a rig is: the photos of a resumed campaign have the scale of its first ones.
    """
    length = float(free_length_mm)
    d = float(max_diameter_mm)
    x_range = (-min(float(clamp_length_mm), 0.12 * length) - margin_mm, length + d + margin_mm)
    y_range = (-float(jaw_height_mm) - margin_mm, 0.78 * length + d + margin_mm)
    return CameraModel.framing(width_px=width_px, height_px=height_px, x_range_mm=x_range, y_range_mm=y_range,
                               focal_px=focal_px, dist=dist)


def scene_framing(scene: TubeScene, *, width_px: int, height_px: int, focal_px: float | None = None,
                  dist=(0.0, 0.0, 0.0, 0.0, 0.0), margin_mm: float = 6.0) -> CameraModel:
    """A view framed for this scene's tube (its free length, jaws and diameter): for tests and benchmarks
    that render single photos.  The rig's camera uses :func:`rig_framing`, which depends on the rig only.
    """
    return rig_framing(free_length_mm=scene.arc_length_mm, clamp_length_mm=scene.clamp_length_mm,
                       jaw_height_mm=scene.jaw_height_mm, max_diameter_mm=float(np.max(scene.outer_diameter_mm)),
                       width_px=width_px, height_px=height_px, focal_px=focal_px, dist=dist, margin_mm=margin_mm)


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
