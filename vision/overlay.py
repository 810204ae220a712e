"""The technician's check image: the photo with the detected edges, end faces, centerline, tip tangent and
the numbers drawn on it."""

from __future__ import annotations

import cv2
import numpy as np

from vision.image import to_gray
from vision.measure import Measurement


def _xy(points_rc, scale=1.0):
    p = np.asarray(points_rc, float)
    return np.round(p[:, ::-1] * 16 * scale).astype(np.int32)  # 4 fractional bits for cv2 (shift=4)


def draw_overlay(image: np.ndarray, m: Measurement) -> np.ndarray:
    """Draw a measurement onto its photo.

    Parameters
    ----------
    image : (H, W[, C]) photo the measurement was made on
    m : Measurement

    Returns
    -------
    (H, W, 3) uint8, RGB
        Edges green, end faces magenta, centerline red, tip tangent blue, numbers in the top-left corner.
    """
    gray = np.clip(np.rint(to_gray(image) * 255), 0, 255).astype(np.uint8)
    out = cv2.cvtColor(gray, cv2.COLOR_GRAY2RGB)
    h, w = gray.shape
    thick = max(1, int(round(min(h, w) / 700)))
    for key, color in (("plus", (0, 200, 0)), ("minus", (0, 200, 0))):
        pts = m.edges_px.get(key)
        if pts is not None and len(pts):
            cv2.polylines(out, [_xy(pts)], False, color, thick, cv2.LINE_AA, shift=4)
    for key in ("tip_face", "clamp_face"):
        pts = m.edges_px.get(key)
        if pts is not None and len(pts):
            for p in _xy(pts):
                cv2.circle(out, tuple(int(v) for v in p), 2 * 16, (220, 0, 220), -1, cv2.LINE_AA, shift=4)
    cv2.polylines(out, [_xy(m.centerline_px)], False, (230, 0, 0), thick, cv2.LINE_AA, shift=4)
    tip = m.centerline_px[-1]
    prev = m.centerline_px[-4]
    t = (tip - prev) / max(np.linalg.norm(tip - prev), 1e-9)
    length = 0.25 * float(np.linalg.norm(m.centerline_px[-1] - m.centerline_px[0]))
    seg = np.array([tip - t * length, tip + t * 0.4 * length])
    cv2.polylines(out, [_xy(seg)], False, (0, 90, 255), thick, cv2.LINE_AA, shift=4)
    cv2.circle(out, tuple(int(v) for v in _xy([m.centerline_px[0]])[0]), 5 * 16, (230, 0, 0), thick, cv2.LINE_AA,
               shift=4)
    lines = [f"phi = {m.phi_deg:.3f} deg", f"deflection = {m.deflection_mm:.3f} mm", f"s = {m.arc_length_mm:.3f} mm",
             f"M = {m.metric_per_mm:.6f} rad/mm", f"D = {m.diameter_mm:.3f} mm",
             f"residual = {m.residual_px:.3f} px"]
    size = max(0.5, min(h, w) / 1400)
    y = int(30 * size * 1.4)
    for text in lines:
        cv2.putText(out, text, (int(12 * size), y), cv2.FONT_HERSHEY_SIMPLEX, size, (0, 0, 0), 2 * thick + 1, cv2.LINE_AA)
        cv2.putText(out, text, (int(12 * size), y), cv2.FONT_HERSHEY_SIMPLEX, size, (255, 255, 0), thick, cv2.LINE_AA)
        y += int(32 * size * 1.4)
    return out
