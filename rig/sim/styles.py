"""Drawing a bench's looks: the light field, blur and noise, the backdrop's print and the clutter on the bench.

What a bench looks like (:class:`RenderStyle`, the named :data:`STYLES`) is data in :mod:`rig.camera_styles`,
where a rig config's ``[camera.sim.style]`` table is validated; this module draws it.
"""

from __future__ import annotations

import cv2
import numpy as np

# the look's data lives in the core, where a rig config is validated; re-exported for the renderer's users
from rig.camera_styles import STYLES, TEXTURES, Colour, RenderStyle, named_style  # noqa: F401

def lighting_field(h: int, w: int, style_or_strength) -> np.ndarray:
    """(H, W) float32 relative illumination: corner fall-off and left-right gradient, vignetting, a gradient.

    ``style_or_strength`` is a :class:`RenderStyle` or just the ``lighting`` strength.
    """
    style = style_or_strength if isinstance(style_or_strength, RenderStyle) else RenderStyle(
        lighting=float(style_or_strength))
    r = np.linspace(-1, 1, h)[:, None]
    c = np.linspace(-1, 1, w)[None, :]
    s = style.lighting
    field = 1.0 - 0.5 * s * (r**2 + c**2) + 0.25 * s * c
    if style.vignetting:
        rho2 = (r**2 * h * h + c**2 * w * w) / float(h * h + w * w)
        field = field / (1.0 + style.vignetting * rho2) ** 2
    if style.gradient:
        a = np.deg2rad(style.gradient_deg)
        field = field * (1.0 + style.gradient * (np.cos(a) * c + np.sin(a) * r))
    return np.asarray(field, np.float32)


def finish(img: np.ndarray, style: RenderStyle, rng: np.random.Generator, dtype=np.uint8) -> np.ndarray:
    """Blur, noise and quantization of a float image in counts, (H, W) or (H, W, 3)."""
    if style.blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), style.blur_px)
    if style.noise > 0:
        img = img + rng.normal(0.0, style.noise, img.shape).astype(np.float32)
    return np.clip(np.rint(img), 0, 255).astype(dtype)


def texture_lines(x: np.ndarray, y: np.ndarray, style: RenderStyle, mm_per_px: float):
    """Coverage (H, W) float32 of the backdrop's fine and bold lines at plane points (x, y) mm.

    Returns (minor, major), each None for a plain backdrop.  Lines are box-filtered across their width.
    """
    if style.texture == "plain":
        return None, None
    minor_step, minor_w, major_w = (1.0, 0.08, 0.25) if style.texture == "mm-grid" else (5.0, 0.12, 0.3)
    # a sheet lies where it lies: its lines need not pass through the clamp point
    xs, ys = x + 0.37, y + 0.61

    def cover(step, half_width):
        dx = np.abs(xs - step * np.round(xs / step))
        dy = np.abs(ys - step * np.round(ys / step))
        return np.clip(0.5 + (half_width - np.minimum(dx, dy)) / mm_per_px, 0.0, 1.0).astype(np.float32)

    return cover(minor_step, 0.5 * minor_w), cover(10.0, 0.5 * major_w)


def clutter_shapes(style: RenderStyle, *, x_range_mm: tuple, y_range_mm: tuple) -> list[tuple]:
    """The bench's clutter as plane polylines: [(points (N, 2) mm, width mm, colour (C,) counts), ...].

    In the parts of the view the tube does not reach (above the jaws, and the lower left corner below the
    clamp): a cable across the top, a spare tube lying in the corner (a second band of constant width, which
    without an empty-rig photo makes the choice of tube ambiguous), and a screwdriver.  Clutter that crosses
    the tube in the tube's own colour cannot be told from it in one photo, with or without an empty-rig
    photo, so none is placed there.  Placed by ``style.clutter_seed`` alone, so every photo of one bench (and
    its empty-rig photo) shows the same.
    """
    rng = np.random.default_rng(style.clutter_seed)
    (x0, x1), (y0, y1) = x_range_mm, y_range_mm
    channels = 3 if style.is_colour else 1

    def grey(level):
        return np.full(channels, level, np.float32)

    shapes = []
    # a cable along the top of the view, sagging a little, behind the jaws
    u = np.linspace(0.0, 1.0, 60)[:, None]
    a, b = np.array([x0 - 10.0, y0 + 3.5]), np.array([x1 + 10.0, y0 + rng.uniform(2.5, 4.5)])
    mid = 0.5 * (a + b) + np.array([rng.uniform(-10, 10), rng.uniform(0.5, 1.5)])
    shapes.append(((1 - u) ** 2 * a + 2 * u * (1 - u) * mid + u**2 * b, 3.0, grey(rng.uniform(25, 45))))
    # a spare tube lying in the lower left corner, wholly in view
    c = np.array([x0 + 42.0, y1 - 8.0])
    ang = np.deg2rad(rng.uniform(-4, 4))
    d = np.array([np.cos(ang), np.sin(ang)])
    shapes.append((np.vstack([c - 35.0 * d, c + 35.0 * d]), 9.0, style.level("tube") * 0.9))
    # a screwdriver below the clamp, handle and shaft
    c = np.array([x0 + 7.0, y0 + 42.0])
    ang = np.deg2rad(rng.uniform(60, 80))
    d = np.array([np.cos(ang), np.sin(ang)])
    red = np.array([200.0, 40.0, 30.0], np.float32) if channels == 3 else grey(90.0)
    shapes += [(np.vstack([c, c + 14.0 * d]), 7.0, red), (np.vstack([c - 12.0 * d, c]), 1.5, grey(170.0))]
    # clutter 1: the cable; 2: and the spare tube; 3: and the screwdriver (two strokes)
    return shapes[: {0: 0, 1: 1, 2: 2}.get(style.clutter, len(shapes))]
