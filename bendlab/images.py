"""PNG encoding of stored photos: raw photos kept raw, overlays drawn for display.

Shared by the data service (``/campaigns/{name}/tests/{id}/photo.png`` and ``overlay.png``) and the campaign
report (``bendlab report``, its thumbnails), so both draw a test's measurement the same way.
"""

from __future__ import annotations

import cv2
import numpy as np


def _to_bgr_order(image: np.ndarray) -> np.ndarray:
    # photos are stored RGB; OpenCV writes BGR: convert at this one boundary
    return image[..., ::-1] if image.ndim == 3 else image


def png_bytes(image: np.ndarray) -> bytes:
    """Encode a raw uint8/uint16, grey or RGB image as PNG without changing its values."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(_to_bgr_order(image)))
    if not ok:
        raise ValueError(f"cannot encode a {image.dtype} {image.shape} image as PNG")
    return buf.tobytes()


def display_rgb8(image: np.ndarray) -> np.ndarray:
    """An 8-bit RGB view for display: uint16 is scaled by its own maximum (a display choice, not data)."""
    img = np.asarray(image)
    if img.dtype == np.uint16:
        top = max(int(img.max()), 1)
        img = (img.astype(np.float64) * (255.0 / top)).round().astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return np.ascontiguousarray(img)


def overlay_rgb(image: np.ndarray, vision: dict | None) -> np.ndarray:
    """The photo as 8-bit RGB with the stored centerline drawn on it.

    Parameters
    ----------
    image : (H, W) or (H, W, 3) uint8 or uint16 array
        The raw photo (RGB order).
    vision : dict or None
        The stored measurement: ``centerline_px`` ((N, 2) float, px, (row, col)) is drawn in red with its tip
        marked, and ``phi_rad`` (rad) written in degrees; without one, the photo gets a "no measurement" note.

    Returns
    -------
    (H, W, 3) uint8 array, RGB
    """
    rgb = display_rgb8(image)
    if np.shares_memory(rgb, image):
        rgb = rgb.copy()  # an 8-bit RGB photo comes back as itself: draw on a copy, never on the caller's
    thick = max(1, round(min(rgb.shape[:2]) / 300))
    pts = None if vision is None else vision.get("centerline_px")
    if pts is not None and len(np.asarray(pts)) >= 2:
        rc = np.asarray(pts, dtype=float)
        xy = np.round(rc[:, ::-1]).astype(np.int32).reshape(-1, 1, 2)  # (row, col) -> OpenCV (x, y)
        cv2.polylines(rgb, [xy], isClosed=False, color=(255, 0, 0), thickness=thick, lineType=cv2.LINE_AA)
        cv2.circle(rgb, tuple(int(v) for v in xy[-1, 0]), 3 * thick, (255, 0, 0), thick, cv2.LINE_AA)
        if vision.get("phi_rad") is not None:
            label = f"phi = {np.degrees(float(vision['phi_rad'])):.1f} deg"
            cv2.putText(rgb, label, (10, 20 * thick), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * thick, (255, 0, 0), thick,
                        cv2.LINE_AA)
    else:
        cv2.putText(rgb, "no measurement", (10, 20 * thick), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * thick, (255, 0, 0),
                    thick, cv2.LINE_AA)
    return rgb


def overlay_png(image: np.ndarray, vision: dict | None) -> bytes:
    """The photo with the stored centerline (``vision["centerline_px"]``, (N, 2) (row, col)) in red and
    its tip marked; without a measurement, just the photo with a note.  PNG, 8-bit RGB (see
    :func:`overlay_rgb`)."""
    return png_bytes(overlay_rgb(image, vision))
