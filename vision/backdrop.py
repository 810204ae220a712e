"""The backdrop behind the tube: its colour under the bench's light, and how far each pixel is from it.

Without an empty-rig photo the backdrop is modelled as one surface colour times smooth light: a low-order
polynomial field per channel, fitted robustly to the pixels that match it (the tube, the fixtures and any
printed lines are outliers).  That covers vignetting and light gradients; a grid or cutting mat's lines are
thin and are removed later by their thinness, not by their colour.  With an empty-rig photo the backdrop is
that photo, so static clutter (cables, tools, a patterned wall) cancels out.

Distances are CIE76 colour differences (Delta E in CIELAB) on a coarse copy of the photo: colour matters
(a red tube and grey fixtures can share a grey level) and the coarse copy is fast and blurs printed lines.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vision.constants import MAD_TO_SIGMA
from vision.errors import ImageReadError

#: Coarse copies have their longer side near this (px): a tube 6 mm wide on a 150 mm view is still ~20 px.
COARSE_SIDE_PX = 500
#: Degree of the backdrop's light field: vignetting is close to quartic in the radius.
FIELD_DEGREE = 4
#: Backdrop levels are kept above this fraction of full scale: photo / backdrop ratios stay finite on a black
#: backdrop (5 counts of 8 bits).
FIELD_FLOOR = 0.02
#: A pixel differs from the backdrop when its distance to it exceeds this many sigmas of the backdrop's own
#: noise plus :data:`FOREGROUND_MARGIN_DE`, and at least :data:`FOREGROUND_MIN_DE` (Delta E; about 2.3 is
#: just noticeable side by side): the noise alone stays below, and so does a very clean photo's faint shading.
FOREGROUND_NOISE_SIGMAS = 4.0
FOREGROUND_MARGIN_DE = 2.0
FOREGROUND_MIN_DE = 6.0
#: A backdrop's noise is taken as at least this (Delta E): a synthetic or heavily denoised photo reads nearly 0,
#: and thresholds of a few sigmas of it would then call every faint shading foreground.
NOISE_FLOOR_DE = 0.3
#: The border ring whose colours count twice toward the backdrop's is the shorter side over this (px), at
#: least 2 px: a few coarse pixels, thinner than a fixture that reaches the border.
RING_DIVISOR = 30
#: The backdrop's colour is clustered on about this many pixels of the photo (plus the ring): plenty for a
#: few clusters, and fast on a large photo.
KMEANS_POOL_PX = 8000
#: Colour clusters sought (backdrop, tube, fixtures, a print), when the pool holds at least
#: :data:`KMEANS_MIN_POOL` colours (fewer: one cluster, the backdrop).
KMEANS_CLUSTERS = 4
KMEANS_MIN_POOL = 40
#: k-means stops after this many iterations or when the centres move less than this (Delta E), best of
#: this many starts: the biggest cluster's centre needs to be good to a Delta E or so only, the passes below
#: refine it.
KMEANS_MAX_ITER = 20
KMEANS_EPS_DE = 0.5
KMEANS_ATTEMPTS = 2
#: The light field is fitted on about this many pixels: its 15 terms need far fewer, more only cost time.
FIELD_FIT_PX = 12000
#: The light field's robust passes keep pixels within these distances of the backdrop's colour, then of the
#: previous pass's field (Delta E): the first trusts only colours near the border's, later ones follow the
#: light into vignetted corners and leave the tube and fixtures out ...
FIELD_PASS_TOLERANCES_DE = (30.0, 18.0, 12.0)
#: ... and the last keeps those within this many noise sigmas of the field plus a margin, at least the floor
#: (Delta E; as :data:`FOREGROUND_NOISE_SIGMAS`, but a little below its floor: a fit pixel must surely be backdrop).
FINAL_PASS_SIGMAS = 4.0
FINAL_PASS_MARGIN_DE = 2.0
FINAL_PASS_MIN_DE = 4.0
#: Pixels this close to the fitted backdrop (Delta E) are backdrop for its noise estimate (and the last
#: pass's noise): well beyond the noise, well inside a fixture's or the tube's difference.
BACKDROP_INLIER_DE = 12.0
#: A pass keeps fitting only while it has this many pixels per polynomial term: fewer cannot tell the
#: field from an object.
MIN_PIXELS_PER_TERM = 4
#: The smooth field is evaluated on a grid this many times coarser than the coarse copy and interpolated:
#: a quartic changes little over a few coarse pixels.
FIELD_GRID_DIVISOR = 4
#: The noise assumed (Delta E) when no pixel is within :data:`BACKDROP_INLIER_DE` of the fitted backdrop.
NO_INLIER_NOISE_DE = 1.0


@dataclass(frozen=True)
class Backdrop:
    """The backdrop model on the coarse grid.

    Attributes
    ----------
    factor : int
        Coarse pixel = ``factor`` x ``factor`` photo pixels.
    coarse : (h, w, C) float32
        The photo, coarse (fractions of full scale).
    field : (h, w, C) float32
        The backdrop's colour at each coarse pixel: the fitted light field (of the photo, or of the empty-rig
        photo when there is one).
    distance : (h, w) float32, Delta E
        Colour difference between the photo and the backdrop (the empty-rig photo when there is one).
    noise : float, Delta E
        Robust spread of ``distance`` over the backdrop itself.
    from_photo : bool
        The field is an empty-rig photo.
    static : (h, w) bool or None
        Clutter of the empty rig: where the empty-rig photo itself differs from a plain backdrop.  Where the
        tube lies over clutter of its own colour the difference cannot see it; there it is unknown, not absent.
    """

    factor: int
    coarse: np.ndarray
    field: np.ndarray
    distance: np.ndarray
    noise: float
    from_photo: bool

    static: np.ndarray | None = None

    def sample(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Backdrop colour at photo points (float row and col arrays of one shape S): (*S, C) float32,
        bilinear on the coarse light field."""
        shape = np.shape(rows)
        f = self.factor
        r = ((np.asarray(rows, np.float64) + 0.5) / f - 0.5).astype(np.float32)
        c = ((np.asarray(cols, np.float64) + 0.5) / f - 0.5).astype(np.float32)
        out = remap_points(self.field, r.ravel(), c.ravel(), border=cv2.BORDER_REPLICATE)
        return out.reshape(*shape, self.field.shape[2])


def remap_points(image: np.ndarray, rows: np.ndarray, cols: np.ndarray, *, border=cv2.BORDER_CONSTANT):
    """Bilinear samples (K, C) of an (H, W, C) float32 image at K float (row, col) points.

    Outside the image: NaN (``border`` constant) or the nearest edge pixel (``cv2.BORDER_REPLICATE``).
    """
    n = rows.size
    width = 4096  # cv2.remap needs maps under 32767 px on each side
    pad = (-n) % width
    r = np.concatenate([rows.ravel(), np.zeros(pad)]).astype(np.float32).reshape(-1, width)
    c = np.concatenate([cols.ravel(), np.zeros(pad)]).astype(np.float32).reshape(-1, width)
    out = cv2.remap(image, c, r, cv2.INTER_LINEAR, borderMode=border, borderValue=(np.nan,) * 4)
    return out.reshape(-1, image.shape[2])[:n]


def coarse_factor(shape: tuple) -> int:
    """Downsampling factor for the coarse copy of a photo of this shape."""
    return max(1, int(round(max(shape[:2]) / COARSE_SIDE_PX)))


def shrink(image: np.ndarray, factor: int) -> np.ndarray:
    """Area-averaged coarse copy, (h, w, C) float32 (h = H // factor)."""
    h, w = image.shape[0] // factor, image.shape[1] // factor
    if factor == 1:
        out = image[:h, :w]
    else:
        out = cv2.resize(image[: h * factor, : w * factor], (w, h), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(out.reshape(h, w, -1), dtype=np.float32)


def to_lab(image: np.ndarray) -> np.ndarray:
    """CIELAB (L 0-100, a, b) of an (h, w, C) float image in [0, 1] (grey is treated as neutral)."""
    rgb = image if image.shape[2] == 3 else np.repeat(image, 3, axis=2)
    return cv2.cvtColor(np.clip(rgb, 0.0, 1.0).astype(np.float32), cv2.COLOR_RGB2Lab)


def model_backdrop(image: np.ndarray, *, background: np.ndarray | None = None) -> Backdrop:
    """Model the backdrop of a photo, from the photo itself or from an empty-rig photo.

    Parameters
    ----------
    image : (H, W, C) float32
        The photo (:func:`vision.image.to_float`).
    background : (H, W, C) float32, optional
        The same view without the tube (the empty rig), same size and channels.

    Returns
    -------
    Backdrop

    Raises
    ------
    ImageReadError
        The empty-rig photo's size or channels differ from the photo's.
    """
    factor = coarse_factor(image.shape)
    coarse = shrink(image, factor)
    lab = to_lab(coarse)
    if background is not None:
        if background.shape[:2] != image.shape[:2]:
            raise ImageReadError(f"the empty-rig photo is {background.shape[1]} x {background.shape[0]} px but the "
                                 f"photo is {image.shape[1]} x {image.shape[0]} px; take both with the same camera "
                                 "and settings")
        bg = background
        if bg.shape[2] != image.shape[2]:
            bg = np.repeat(bg, 3, axis=2) if bg.shape[2] == 1 else bg.mean(axis=2, keepdims=True)
        empty = shrink(bg, factor)
        empty_lab = to_lab(empty)
        # what changed since the empty photo is the tube (and a fixture that moved); the light to divide by is
        # the empty rig's own plain backdrop field, not the empty photo itself: a tube over a black cable
        # divided by that cable would read as backdrop
        dist = _delta_e(lab, empty_lab)
        field, bg_dist, bg_noise = _fit_field(empty, empty_lab)
        static = bg_dist > foreground_threshold(bg_noise)
        return Backdrop(factor, coarse, field, dist, _robust_spread(dist), True, static)
    field, dist, noise = _fit_field(coarse, lab)
    return Backdrop(factor, coarse, field, dist, noise, False)


def foreground_threshold(noise: float) -> float:
    """Distance to the backdrop (Delta E) above which a pixel is something else, given the backdrop's noise
    (Delta E, one robust sigma)."""
    return max(FOREGROUND_NOISE_SIGMAS * noise + FOREGROUND_MARGIN_DE, FOREGROUND_MIN_DE)


def _delta_e(a, b):
    return np.sqrt(np.sum((a - b) ** 2, axis=2)).astype(np.float32)


def _robust_spread(d):
    """Noise scale of a distance whose bulk is noise (its median, scaled like a standard deviation)."""
    return float(max(np.percentile(d, 50) * MAD_TO_SIGMA, NOISE_FLOOR_DE))


def _poly_basis(rows, cols, h, w, degree=FIELD_DEGREE):
    u = (cols - 0.5 * w) / (0.5 * w)
    v = (rows - 0.5 * h) / (0.5 * h)
    return np.column_stack([u**i * v**j for i in range(degree + 1) for j in range(degree + 1 - i)])


def _fit_field(coarse, lab):
    """Robust polynomial light field of the backdrop: (field, distance, noise)."""
    h, w, c = coarse.shape
    # the backdrop's colour: the biggest colour cluster of the photo, counting the border twice (the
    # backdrop surrounds the scene; a mat's printed margin or a fixture may hold part of the border, and
    # the tube and fixtures rarely fill half the view)
    b = max(2, min(h, w) // RING_DIVISOR)
    ring = np.concatenate([lab[:b].reshape(-1, 3), lab[-b:].reshape(-1, 3), lab[:, :b].reshape(-1, 3),
                           lab[:, -b:].reshape(-1, 3)]).astype(np.float32)
    every = max(1, int(np.sqrt(h * w / KMEANS_POOL_PX)))
    pool = np.concatenate([lab[::every, ::every].reshape(-1, 3).astype(np.float32), ring[::2]])
    k = KMEANS_CLUSTERS if len(pool) >= KMEANS_MIN_POOL else 1
    _, labels, centers = cv2.kmeans(pool, k, None, (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER,
                                                              KMEANS_MAX_ITER, KMEANS_EPS_DE),
                                    KMEANS_ATTEMPTS, cv2.KMEANS_PP_CENTERS)
    c0 = centers[np.argmax(np.bincount(labels.ravel(), minlength=k))]
    step = max(1, int(np.sqrt(h * w / FIELD_FIT_PX)))
    rr, cc = np.mgrid[0:h:step, 0:w:step]
    rr, cc = rr.ravel(), cc.ravel()
    basis = _poly_basis(rr.astype(float), cc.astype(float), h, w)
    values = coarse[rr, cc]
    lab_s = lab[rr, cc]
    d_s = np.sqrt(np.sum((lab_s - c0) ** 2, axis=1))
    coef = None
    # tighten step by step: the first pass only trusts colours near the border's, later passes follow the
    # light field into the vignetted corners and leave the tube and fixtures out
    for tol in (*FIELD_PASS_TOLERANCES_DE, None):
        if tol is None:
            near = d_s[d_s < BACKDROP_INLIER_DE]
            tol = (max(FINAL_PASS_SIGMAS * _robust_spread(near) + FINAL_PASS_MARGIN_DE, FINAL_PASS_MIN_DE) if near.size
                   else FINAL_PASS_MIN_DE)
        use = d_s < tol
        if use.sum() < MIN_PIXELS_PER_TERM * basis.shape[1]:
            break
        coef, *_ = np.linalg.lstsq(basis[use], values[use], rcond=None)
        fit_s = np.clip(basis @ coef, FIELD_FLOOR, 1.0).astype(np.float32).reshape(-1, 1, c)
        d_s = _delta_e(lab_s.reshape(-1, 1, 3), to_lab(fit_s)).ravel()
    if coef is None:  # too few backdrop pixels for a field: a flat backdrop of the border's colour
        rgb = cv2.cvtColor(c0.reshape(1, 1, 3), cv2.COLOR_Lab2RGB).reshape(3)
        field = np.broadcast_to((rgb if c == 3 else rgb[:1]).astype(np.float32), (h, w, c)).copy()
    else:
        # the field is smooth: evaluate it on a coarser grid and interpolate
        gh, gw = max(2, h // FIELD_GRID_DIVISOR), max(2, w // FIELD_GRID_DIVISOR)
        gr, gc = np.mgrid[0:gh, 0:gw]
        gb = _poly_basis((gr.ravel() + 0.5) * h / gh - 0.5, (gc.ravel() + 0.5) * w / gw - 0.5, h, w)
        small = np.clip(gb @ coef, FIELD_FLOOR, 1.0).astype(np.float32).reshape(gh, gw, c)
        field = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR).reshape(h, w, c)
    dist = _delta_e(lab, to_lab(field))
    inl = dist < BACKDROP_INLIER_DE
    noise = _robust_spread(dist[inl]) if inl.any() else NO_INLIER_NOISE_DE
    return field, dist, noise
