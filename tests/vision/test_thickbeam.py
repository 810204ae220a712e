"""A photo nobody here drew: the thick beam silhouette (tests/data/thickbeam.png, origin in the README there).

No ground truth ships with it.  The centerline must run end face to end face, and the tip angle must agree
with the angle between the two end faces' normals (both ends are cut square), here measured independently
from the silhouette's own contour.
"""

from pathlib import Path

import cv2
import numpy as np
import pytest

from vision import measure_photo, read_image, to_gray

PHOTO = Path(__file__).resolve().parents[1] / "data" / "thickbeam.png"


@pytest.fixture(scope="module")
def beam():
    image = read_image(PHOTO)
    return image, measure_photo(image, mm_per_px=1.0)


def _face_normal(contour, end, half_width):
    """Line fit to the contour points near one end (the flat face), its normal angle (rad, image x->y)."""
    near = contour[np.linalg.norm(contour - end, axis=1) < 0.6 * half_width]
    c = near - near.mean(axis=0)
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    n = vt[1]
    return near, np.arctan2(n[1], n[0])


def test_centerline_runs_face_to_face(beam):
    image, m = beam
    mask = (to_gray(image) < 0.5).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    contour = max(contours, key=len).reshape(-1, 2).astype(float)  # (x, y)
    half = 0.5 * m.diameter_mm
    for end in (m.centerline_px[0, ::-1], m.centerline_px[-1, ::-1]):
        near, _ = _face_normal(contour, end, half)
        assert len(near) > 0.8 * half  # the centerline ends on the face: the face's pixels are all around it
        # the end point lies on the face line within a pixel
        c = near.mean(axis=0)
        _, _, vt = np.linalg.svd(near - c, full_matrices=False)
        assert abs((end - c) @ vt[1]) < 1.0
    assert m.residual_px < 0.2


def test_tip_angle_matches_the_end_faces(beam):
    image, m = beam
    mask = (to_gray(image) < 0.5).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    contour = max(contours, key=len).reshape(-1, 2).astype(float)
    half = 0.5 * m.diameter_mm
    _, a0 = _face_normal(contour, m.centerline_px[0, ::-1], half)
    _, a1 = _face_normal(contour, m.centerline_px[-1, ::-1], half)
    between = abs(np.rad2deg(np.angle(np.exp(1j * (a1 - a0)))))
    between = min(between, 180 - between)  # a line's normal has no sign
    assert abs(m.phi_deg) == pytest.approx(between, abs=2.0)
    assert 20 < abs(m.phi_deg) < 60
