"""Sub-pixel silhouette edges along normals, and the flat end faces, of a dark tube.

An edge is located by the area under its gray profile (see :func:`profile_crossings`): phase-independent on
the pixel grid and unbiased by blur.  Profiles are sampled every ``STEP_PX`` with bilinear interpolation.  Pixel coordinates are (row, col).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

STEP_PX = 0.25  # profile sampling step along a normal


def sample(gray: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``gray`` at float (row, col) arrays of any equal shape; NaN outside the image."""
    shape = rows.shape
    n = rows.size
    width = 4096  # cv2.remap needs maps under 32767 px on each side
    pad = (-n) % width
    r = np.concatenate([rows.ravel(), np.zeros(pad)]).astype(np.float32).reshape(-1, width)
    c = np.concatenate([cols.ravel(), np.zeros(pad)]).astype(np.float32).reshape(-1, width)
    out = cv2.remap(gray, c, r, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    return out.ravel()[:n].reshape(shape)


def _first_crossing(prof: np.ndarray, level: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Fractional index of the first upward crossing of ``level`` at or after ``start`` in each row.

    prof (K, M), level (K,), start (K,) int.  NaN where there is none.
    """
    k, m = prof.shape
    idx = np.arange(m)[None, :]
    above = (prof >= level[:, None]) & (idx >= start[:, None])
    j = np.argmax(above, axis=1)
    found = above[np.arange(k), j] & (j > 0)
    j = np.where(found, j, 1)
    a = prof[np.arange(k), j - 1]
    b = prof[np.arange(k), j]
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.clip((level - a) / (b - a), 0.0, 1.0)
    out = j - 1 + frac
    return np.where(found & np.isfinite(out), out, np.nan)


def profile_crossings(prof: np.ndarray, *, tube_level: float, outside_level: float, window_px: float = 3.0,
                      step: float = STEP_PX):
    """Outward edge positions along profiles that start inside the tube (area method).

    A coarse crossing of the global half level locates each edge; then, within +- ``window_px`` of it,
    the edge is where an ideal step with the local inside and outside levels would hold the same
    amount of "tube" as the profile: pos = (c - W) + int (outside - p) / (outside - inside) dt.
    Unlike a half-level crossing of interpolated samples, this does not depend on the edge's phase on the
    pixel grid, and any blur (which preserves the integral) leaves it unbiased.

    Parameters
    ----------
    prof : (K, M) float
        Gray samples every ``step`` px, index 0 inside the tube, going outward.
    tube_level, outside_level : float
        Global levels for the coarse crossing.
    window_px : float, px
        Half width of the integration window (should exceed about 2.5 blur sigmas).

    Returns
    -------
    pos : (K,) float, px
        Edge distance from the profile start (NaN where none, or where the outside is not flat for
        2 windows beyond the edge: another object close by shifts a blurred edge, so it is dropped).
    contrast : (K,) float
        Local outside minus inside level.
    outside : (K,) float
        Local level just outside the edge.
    """
    k, m = prof.shape
    coarse = _first_crossing(prof, np.full(k, 0.5 * (tube_level + outside_level)), np.zeros(k, int))
    ok = np.isfinite(coarse)
    cidx = np.where(ok, coarse, 0).round().astype(int)
    kw = int(round(window_px / step))
    k1 = int(round(1.0 / step))
    rows = np.arange(k)[:, None]

    def take(lo, n):
        return prof[rows, np.clip(lo[:, None] + np.arange(n)[None, :], 0, m - 1)]

    inside = np.median(take(cidx - kw - k1, k1 + 1), axis=1)
    outside = np.median(take(cidx + kw, k1 + 1), axis=1)
    seg = take(cidx - kw, 2 * kw + 1)
    contrast = outside - inside
    with np.errstate(invalid="ignore", divide="ignore"):
        q = (outside[:, None] - seg) / contrast[:, None]  # 1 inside the tube, 0 outside
    area = (np.sum(q, axis=1) - 0.5 * (q[:, 0] + q[:, -1])) * step
    pos = (cidx - kw) * step + area
    around = take(cidx + kw, 2 * kw + 1)
    clean = np.ptp(around, axis=1) <= 0.12 * np.abs(contrast)
    inrange = (cidx - kw - k1 >= 0) & (cidx + 3 * kw < m)
    good = ok & clean & inrange & np.isfinite(pos) & (np.abs(contrast) > 1e-6)
    return np.where(good, pos, np.nan), contrast, outside


def normal_edges(gray: np.ndarray, points: np.ndarray, normals: np.ndarray, *, half_width_px: float,
                 tube_level: float, background_level: float):
    """Both silhouette edges across the tube at each station.

    Parameters
    ----------
    gray : (H, W) float32, tube dark
    points : (K, 2) float, px
        Stations on (near) the centerline, [row, col].
    normals : (K, 2) float
        Unit normals [row, col] at the stations.
    half_width_px : float, px
        Expected half width (the profile reaches 1.6 times it, plus 8 px).

    Returns
    -------
    plus, minus : (K, 2) float, px
        Edge points on the +normal and -normal side (NaN rows where not found).
    contrast : (K,) float
        Mean local edge contrast (fraction of full scale).
    outside_plus, outside_minus : (K,) float
        Level just outside each edge (to check it against the background).
    """
    reach = 1.6 * half_width_px + 8.0
    t = np.arange(0.0, reach, STEP_PX)
    res = []
    for sign in (1.0, -1.0):
        rows = points[:, 0:1] + sign * normals[:, 0:1] * t[None, :]
        cols = points[:, 1:2] + sign * normals[:, 1:2] * t[None, :]
        prof = sample(gray, rows, cols)
        pos, con, out = profile_crossings(prof, tube_level=tube_level, outside_level=background_level)
        res.append((points + sign * normals * pos[:, None], con, out))
    (plus, cp, op), (minus, cm, om) = res
    return plus, minus, 0.5 * (cp + cm), op, om


@dataclass(frozen=True)
class EndFace:
    """A flat end of the silhouette (the tube's own end, or the vise jaws' face where it leaves them).

    Attributes
    ----------
    points : (K, 2) float, px
        Sub-pixel points on the face [row, col].
    point : (2,) float, px
        A point on the fitted face line.
    normal : (2,) float
        Unit normal of the line, pointing out of the tube.
    rms_px : float, px
        Scatter of the points about the line.
    reached_border : bool
        Some profiles ran off the image before leaving the tube.
    """

    points: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    rms_px: float
    reached_border: bool


def fit_line(points: np.ndarray):
    """Total-least-squares line through (K, 2) points: (centroid, unit normal, rms distance)."""
    c = points.mean(axis=0)
    u, sv, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[1]
    rms = float(np.sqrt(np.mean(((points - c) @ n) ** 2)))
    return c, n, rms


def end_face(gray: np.ndarray, point: np.ndarray, direction: np.ndarray, *, half_width_px: float,
             tube_level: float, background_level: float, fraction: float = 0.6) -> EndFace | None:
    """Find the flat end face ahead of ``point`` along ``direction``.

    Profiles run parallel to ``direction`` at lateral offsets within ``fraction`` of the half width
    (the corners are rounded by blur and touch the platform or jaws, so they are left out).

    Parameters
    ----------
    point : (2,) float, px
        A point inside the tube near the end, [row, col].
    direction : (2,) float
        Unit tangent pointing out through the end.

    Returns
    -------
    EndFace, or None when fewer than 5 profiles found the face.
    """
    d = direction / np.hypot(*direction)
    n = np.array([-d[1], d[0]])
    k = max(9, int(2 * fraction * half_width_px / 1.0))
    u = np.linspace(-fraction * half_width_px, fraction * half_width_px, k)
    reach = 3.0 * half_width_px + 12.0
    t = np.arange(0.0, reach, STEP_PX)
    starts = point[None, :] + u[:, None] * n[None, :]
    rows = starts[:, 0:1] + d[0] * t[None, :]
    cols = starts[:, 1:2] + d[1] * t[None, :]
    prof = sample(gray, rows, cols)
    border = bool(np.isnan(prof).any(axis=1).mean() > 0.3)
    prof_f = np.where(np.isnan(prof), 1.0, prof)  # beyond the border counts as leaving the tube
    pos, con, _ = profile_crossings(prof_f, tube_level=tube_level, outside_level=background_level)
    ok = np.isfinite(pos)
    # a crossing found only at the image border is not a face
    hit = starts + d[None, :] * np.where(ok, pos, 0)[:, None]
    inside = (hit[:, 0] > 1) & (hit[:, 1] > 1) & (hit[:, 0] < gray.shape[0] - 2) & (hit[:, 1] < gray.shape[1] - 2)
    ok &= inside
    if ok.sum() < 5:
        return None
    pts = hit[ok]
    # drop outliers (a corner caught by the jaws or the platform) once
    c, nn, rms = fit_line(pts)
    dist = np.abs((pts - c) @ nn)
    keep = dist <= max(3 * np.median(dist) * 1.4826, 0.5)
    if keep.sum() >= 5:
        pts = pts[keep]
        c, nn, rms = fit_line(pts)
    if nn @ d < 0:
        nn = -nn
    return EndFace(pts, c, nn, rms, border or not inside.all())
