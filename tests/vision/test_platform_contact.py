"""Regression: a stiff tube whose lower edge runs along the platform near the tip (single-edge stretch)."""

import json
from pathlib import Path

import numpy as np

import vision

DATA = Path(__file__).resolve().parents[1] / "data"


def test_stiff_tube_on_platform_keeps_its_tip_angle():
    truth = json.loads((DATA / "stiff_tube_on_platform.json").read_text())
    image = vision.read_image(DATA / "stiff_tube_on_platform.png")
    m = vision.measure_photo(image, mm_per_px=truth["mm_per_px"])
    # the rod model used to pick an order whose tip tangent swung 7 degrees off (phi = -1.9 deg)
    assert abs(m.phi_rad - truth["phi_rad"]) < np.deg2rad(0.6)
    assert abs(m.deflection_mm - truth["deflection_mm"]) < 0.2  # clamp direction from the fit: ~0.1 deg
    assert abs(m.diameter_mm - truth["diameter_mm"]) < 0.1
