"""Sub-pixel silhouette edges of the tube along normals, from profiles of the photo's colour.

Profiles are sampled every ``STEP_PX`` (bilinear) from the photo divided by its backdrop (a flat field: the
backdrop reads 1 in every channel whatever the light and vignetting) and projected onto the line from the
tube's colour to the backdrop's, so the tube reads 0 and the backdrop 1 (``g``).  The projection is linear
in the pixel values, so blur mixes tube and backdrop linearly in ``g`` as it does in the photo, and the
area method below stays unbiased.

Before an edge is located, lines thinner than ``LINE_PX`` are removed along each profile (see
:func:`suppress_lines`): a printed grid's or a cutting mat's lines next to the silhouette.  The filter leaves a
monotone edge exactly where it was, so the silhouette does not move.

An edge is located by the area under its profile (see :func:`profile_crossings`): phase-independent on the
pixel grid and unbiased by blur.  Pixel coordinates are (row, col).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.ndimage import maximum_filter1d, minimum_filter1d

from vision.backdrop import Backdrop, remap_points
from vision.constants import MAD_TO_SIGMA

STEP_PX = 0.25  # profile sampling step along a line
#: Gaussian blur (sigma, px) applied before sampling, and the area method's half window, which must span
#: about 2.5 sigmas of the total blur (the lens's ~0.8 px and this).
PRE_BLUR_PX = 1.0
WINDOW_PX = 4.0
#: Thin features removed along profiles (px): a printed grid's bold lines are about 0.3 mm, 3 px at
#: 0.1 mm/px, blurred to 4-5; the silhouette's own edge is far wider than a line on either side.
LINE_PX = 6.0
#: A silhouette edge whose quarter levels sit more unevenly than this about its half level (px) is two
#: edges in one (a line or a fixture touching it); a clean blurred step gives a few hundredths.
MAX_STEP_ASYMMETRY_PX = 0.5
#: An edge whose rise (quarter to three-quarter level) is wider than this factor times the photo's typical
#: one (plus :data:`RAMP_SLACK_PX`) has something merged into it.
RAMP_TOLERANCE = 1.4
#: A backdrop print is learnt from pixels that differ from the plain sheet by at least this (flat-fielded),
#: and only when its colour direction is this far from the tube's (deg): closer, unmixing amplifies noise.
PRINT_MIN = 0.05
PRINT_MIN_ANGLE_DEG = 20.0
#: With an empty-rig photo, samples whose backdrop differs from the tube by less than this (tube-backdrop units)
#: cannot be unmixed (a cable of the tube's colour behind it).
STEP_CONTRAST_MIN = 0.15
#: A line worth removing changes a profile by at least this (in units of the tube-backdrop contrast).
LINE_DEPTH = 0.08
#: ... and only where the filter changed it within this many windows inside the coarse edge and this many
#: outside (a line next to the silhouette blurs into it from either side; further out it does not move it) ...
LINE_WINDOWS_INSIDE = 2
LINE_WINDOWS_OUTSIDE = 3
#: ... and by more than this many noise sigmas: a close lifts a noisy profile's dips by a few sigmas itself.
LINE_NOISE_SIGMAS = 5.0
#: A print is learnt from ring samples within this of the plain sheet and beyond this from the tube (in
#: tube-backdrop units): the backdrop and its print, not fixtures or the tube reaching into the ring ...
PRINT_RING_MAX = 0.8
PRINT_RING_TUBE_MIN = 0.5
#: ... when at least this many such samples are left (fewer cannot tell a print's direction from noise) ...
PRINT_MIN_SAMPLES = 50
#: ... from those that stand out from the sheet by :data:`PRINT_MIN` and this many noise sigmas ...
PRINT_NOISE_SIGMAS = 6.0
#: ... of which there must be this many, and this fraction of the samples: else there is no print.
PRINT_MIN_STRONG = 20
PRINT_MIN_STRONG_FRACTION = 0.02
#: The silhouette's steepest rise is sought within this fraction of the expected radius (the coarse radius is
#: good to a coarse pixel, and the tube's width changes along a designed part) ...
RISE_SPREAD = 0.3
#: ... and this far beyond it either way (px), but not within the area window plus this many samples of the
#: profile's start (the window and the slope must fit inside the profile) ...
RISE_SEARCH_PX = 4.0
RISE_START_SAMPLES = 4
#: ... where the profile climbs by at least this across the area window (tube-backdrop units): a shading
#: ramp or a highlight's flank climbs less over a window than the silhouette.
MIN_RISE = 0.3
#: The rise's slope is taken over +- this (px): a pixel in all, robust to the samples' noise, sharp enough to
#: tell the edge from a shading ramp.
SLOPE_HALF_SPAN_PX = 0.5
#: The inside and outside levels of an edge are medians over this (px) just beyond the area window.
LEVEL_PX = 1.0
#: Beyond an edge the outside is flat when it varies by at most this fraction of the edge's contrast (noise
#: and slow light stay inside; another object's blurred edge close by does not).
CLEAN_FLATNESS = 0.12
#: A profile must run this many windows past the coarse edge for the edge to count (room for its flat
#: outside).
CROSSING_REACH_WINDOWS = 3
#: The ramp check adds this (px) to :data:`RAMP_TOLERANCE` times the typical ramp (the ramps of a very sharp
#: photo differ by a fraction of a pixel with the noise) ...
RAMP_SLACK_PX = 0.3
#: ... and applies only with more than this many edges to take the typical ramp from.
MIN_RAMPS = 10
#: The edge profiles reach this many half widths (plus px) out from the centreline: past an edge where the
#: coarse width undershoots it, with room for the outside's flat windows.
REACH_HALF_WIDTHS = 1.6
REACH_PX = 8.0
#: The profile must stay up past a silhouette edge for this fraction of the half width, at most this many px
#: and at least this many samples: a highlight inside the tube or a thin line drops again sooner.
STAY_HALF_WIDTHS = 0.3
STAY_MAX_PX = 8.0
MIN_STAY_SAMPLES = 3
#: An edge this many area windows or fewer before where the profile leaves the image is the border's.
BORDER_WINDOWS = 4
#: A face with fewer points than this has no direction to speak of.
MIN_FACE_POINTS = 3
#: A face's scatter counts as at least this (px) for its angle's standard error: a line fit to a few clean
#: points can scatter next to nothing, which would weigh it far above what a real face is good to.
FACE_RMS_FLOOR_PX = 0.05
#: A robust line drops points beyond this many robust sigmas of its distances ...
ROBUST_LINE_SIGMAS = 3.0
#: ... but keeps those within this (px: a clean face's points scatter by a few hundredths, so three sigmas
#: of them alone would drop good ones) ...
ROBUST_LINE_FLOOR_PX = 0.1
#: ... refitting at most this many times (it settles in one or two).
ROBUST_LINE_ROUNDS = 4


class ProfileSampler:
    """Samples the flat-fielded photo along lines: colours, or ``g`` (tube 0, backdrop 1).

    ``g`` is the tube's share of each sample, 1 - alpha.  On a plain backdrop it is the projection onto the
    line from the tube's colour to the backdrop's.  On a printed backdrop (a grid, a cutting mat) whose lines
    have a colour of their own, each sample is unmixed into tube, backdrop and line colour (three channels,
    three colours): the lines then drop out of ``g`` even where they touch the silhouette, which no filter
    along a profile can separate from the tube's own edge.  A grey photo has one channel and cannot be
    unmixed; there :func:`suppress_lines` and the width checks of :mod:`vision.measure` do what they can.

    Parameters
    ----------
    image : (H, W, C) float32
        The photo (:func:`vision.image.to_float`).
    backdrop : Backdrop
    tube_points : (K, 2) float, px
        Points inside the tube's core: its flat-fielded colour is their median.
    backdrop_points : (L, 2) float, px, optional
        Points on the backdrop beside the tube, where its print (if any) is learnt.
    empty : (H, W, C) float32, optional
        The empty-rig photo.  Then the backdrop behind each sample is known, whatever its print, grain or
        clutter, and the tube's share is unmixed against it: photo = alpha tube + (1 - alpha) empty.
    """

    def __init__(self, image: np.ndarray, backdrop: Backdrop, tube_points: np.ndarray,
                 backdrop_points: np.ndarray | None = None, empty: np.ndarray | None = None):
        # a light blur first: it keeps every edge where it is (the area method is blur-invariant) and
        # lowers the pixel noise, which unmixing a print would otherwise amplify
        self.image = cv2.GaussianBlur(image, (0, 0), PRE_BLUR_PX).reshape(image.shape) if PRE_BLUR_PX else image
        self.empty = None if empty is None else (
            cv2.GaussianBlur(empty, (0, 0), PRE_BLUR_PX).reshape(empty.shape) if PRE_BLUR_PX else empty)
        self.backdrop = backdrop
        tube = self._ratio(tube_points[:, 0], tube_points[:, 1]).reshape(-1, image.shape[2])
        self.tube = np.nanmedian(tube, axis=0)
        self.axis = 1.0 - self.tube  # the backdrop reads 1 in every channel
        self.contrast = max(float(np.linalg.norm(self.axis)), 1e-6)
        self._unmix = None
        # pixel noise in g: the spread of the tube's core from point to point (its shading varies slowly)
        g = self.g(tube)
        self.noise = float(MAD_TO_SIGMA * np.nanmedian(np.abs(np.diff(g)))) / np.sqrt(2.0) if g.size > 2 else 0.0
        if backdrop_points is not None and image.shape[2] == 3:
            self._learn_print(backdrop_points)

    def _learn_print(self, points):
        """The backdrop print's colour direction, when it has one distinct from the tube's."""
        col = self._ratio(points[:, 0], points[:, 1]).reshape(-1, 3)
        col = col[np.all(np.isfinite(col), axis=1)]
        dev = col - 1.0
        # keep the backdrop and its print, not fixtures or the tube that reach into the ring
        dev = dev[(np.linalg.norm(dev, axis=1) < PRINT_RING_MAX * self.contrast)
                  & (np.linalg.norm(col - self.tube, axis=1) > PRINT_RING_TUBE_MIN * self.contrast)]
        if len(dev) < PRINT_MIN_SAMPLES:
            return
        # the print's pixels stand out from the plain sheet's noise: their principal direction is its colour
        strong = dev[np.linalg.norm(dev, axis=1) > max(PRINT_MIN, PRINT_NOISE_SIGMAS * self.noise * self.contrast)]
        if len(strong) < max(PRINT_MIN_STRONG, PRINT_MIN_STRONG_FRACTION * len(dev)):
            return
        _, sv, vt = np.linalg.svd(strong, full_matrices=False)
        u = vt[0]
        t = self.axis / self.contrast
        if abs(float(u @ t)) > np.cos(np.deg2rad(PRINT_MIN_ANGLE_DEG)):
            return  # the print has (nearly) the tube's colour direction: unmixing would only add noise
        basis = np.column_stack([-self.axis, u])  # colour - 1 = alpha (tube - 1) + beta u
        self._unmix = np.linalg.pinv(basis)[0]  # the tube's share alpha

    def _ratio(self, rows, cols):
        rows = np.asarray(rows, float)
        cols = np.asarray(cols, float)
        raw = remap_points(self.image, rows.ravel(), cols.ravel())
        bg = self.backdrop.sample(rows.ravel(), cols.ravel()).reshape(raw.shape)
        return (raw / np.maximum(bg, 1e-3)).reshape(rows.shape + (self.image.shape[2],))

    def colours_at(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """(*S, C) flat-fielded colours at float (row, col) arrays of shape S (NaN outside the photo)."""
        return self._ratio(rows, cols)

    def g_at(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """The backdrop's share (*S) at float (row, col) arrays of shape S: 0 on the tube, 1 on the backdrop.

        With an empty-rig photo, against the backdrop behind each sample; otherwise :meth:`g` of the
        flat-fielded colours."""
        if self.empty is None:
            return self.g(self._ratio(rows, cols))
        rows = np.asarray(rows, float)
        cols = np.asarray(cols, float)
        c = self.image.shape[2]
        raw = remap_points(self.image, rows.ravel(), cols.ravel())
        behind = remap_points(self.empty, rows.ravel(), cols.ravel())
        light = self.backdrop.sample(rows.ravel(), cols.ravel()).reshape(raw.shape)
        tube = self.tube * light  # the tube's colour under the light there
        span = behind - tube
        with np.errstate(invalid="ignore", divide="ignore"):
            alpha = np.sum((behind - raw) * span, axis=1) / np.sum(span * span, axis=1)
            # where the backdrop behind has the tube's own colour there is nothing to unmix
            alpha = np.where(np.linalg.norm(span, axis=1) >= STEP_CONTRAST_MIN * self.contrast *
                             np.linalg.norm(light, axis=1) / np.sqrt(c), alpha, np.nan)
        return (1.0 - alpha).reshape(rows.shape)

    def g(self, colours: np.ndarray) -> np.ndarray:
        """The backdrop's share (...) of flat-fielded colours (..., C): 0 on the tube, 1 on the backdrop."""
        if self._unmix is None:
            return ((colours - self.tube) @ self.axis) / (self.contrast**2)
        return 1.0 - (colours - 1.0) @ self._unmix  # 1 - alpha

    def tube_distance(self, colours: np.ndarray) -> np.ndarray:
        """Colour distance (...) from the tube, in units of the tube-backdrop distance."""
        return np.linalg.norm(colours - self.tube, axis=-1) / self.contrast


def suppress_lines(prof: np.ndarray, *, width_px: float = LINE_PX, step: float = STEP_PX,
                   ceiling: float = 1.0) -> np.ndarray:
    """Remove lines narrower than ``width_px`` along each row of (K, M) profiles (NaN-free input).

    A close removes narrow dips at any level (a grid's dark lines in ``g``, where the backdrop reads 1 and
    the tube 0); narrow peaks are cut only where they rise above ``ceiling`` (a mat's bright lines).  A
    narrow peak below it is left alone: that is the backdrop showing through a gap between the tube and a
    fixture (the platform under the tip), and flattening it would bias the tube's edge.
    """
    k = max(3, int(round(width_px / step)) | 1)
    closed = minimum_filter1d(maximum_filter1d(prof, k, axis=1, mode="nearest"), k, axis=1, mode="nearest")
    opened = maximum_filter1d(minimum_filter1d(closed, k, axis=1, mode="nearest"), k, axis=1, mode="nearest")
    return np.minimum(closed, np.maximum(opened, ceiling))


def where_lines(raw: np.ndarray, filtered: np.ndarray, coarse: np.ndarray, *, noise: float,
                window_px: float = WINDOW_PX, step: float = STEP_PX) -> np.ndarray:
    """(K, M) profiles: the filtered row where the filter removed a line near the edge, else the raw row.

    The filter is exact on a clean edge but not on a noisy one (a close lifts the noise's dips), so it is
    used only where a line is there to remove: within ``LINE_WINDOWS_INSIDE`` windows inside and
    ``LINE_WINDOWS_OUTSIDE`` outside the coarse edge, the filter changed the profile by more than ``LINE_DEPTH``
    and ``LINE_NOISE_SIGMAS`` noise sigmas.
    """
    k, m = raw.shape
    kw = int(round(window_px / step))
    c = np.where(np.isfinite(coarse), coarse, -10 * m).astype(int)
    idx = np.arange(m)[None, :]
    near = (idx >= c[:, None] - LINE_WINDOWS_INSIDE * kw) & (idx <= c[:, None] + LINE_WINDOWS_OUTSIDE * kw)
    change = np.max(np.where(near, np.abs(filtered - raw), 0.0), axis=1)
    line = change > max(LINE_DEPTH, LINE_NOISE_SIGMAS * noise)
    return np.where(line[:, None], filtered, raw)


def upward_crossing_near(prof: np.ndarray, level: float, expected_idx: float, *, stay: int,
                         min_idx: int = 0) -> np.ndarray:
    """Index (K,) of the upward crossing of ``level`` nearest ``expected_idx`` after which the profile stays
    above ``level`` for ``stay`` samples; NaN where there is none.

    Choosing the crossing near the expected radius, not the first one from the center, keeps a highlight
    inside the tube from being read as its edge.
    """
    k, m = prof.shape
    above = prof >= level
    # stays above for `stay` samples: a running minimum over the next samples
    run = minimum_filter1d(above.astype(np.uint8), stay, axis=1, origin=-(stay // 2), mode="nearest").astype(bool)
    start = above & ~np.concatenate([np.ones((k, 1), bool), above[:, :-1]], axis=1) & run
    start[:, :max(1, min_idx)] = False
    idx = np.arange(m)[None, :]
    cost = np.where(start, np.abs(idx - expected_idx), np.inf)
    j = np.argmin(cost, axis=1)
    ok = np.isfinite(cost[np.arange(k), j])
    return np.where(ok, j.astype(float), np.nan)


def steepest_rise(prof: np.ndarray, expected_idx: float, *, stay: int, spread: float = RISE_SPREAD,
                  min_rise: float = MIN_RISE) -> np.ndarray:
    """Index (K,) of the silhouette along (K, M) profiles: the steepest rise within ``spread`` of the expected
    radius (and ``RISE_SEARCH_PX``), where the profile climbs by ``min_rise`` across the area window and stays up for
    ``stay`` samples; NaN where there is none.

    The silhouette is the sharpest change across the tube: a tube shaded toward its rim (a light tube on a
    dark backdrop, a diffuse white one) climbs gently toward the backdrop's level before its edge, and a
    fixed half level would cut that ramp, not the edge.
    """
    k, m = prof.shape
    kw = int(round(WINDOW_PX / STEP_PX))
    lo = int(max(kw + RISE_START_SAMPLES, (1.0 - spread) * expected_idx - RISE_SEARCH_PX / STEP_PX))
    hi = int(min(m - kw - stay - 1, (1.0 + spread) * expected_idx + RISE_SEARCH_PX / STEP_PX))
    if hi <= lo:
        return np.full(k, np.nan)
    # slope over a pixel: robust to the samples' noise, sharp enough to tell the edge from a shading ramp
    d = int(round(SLOPE_HALF_SPAN_PX / STEP_PX))
    slope = prof[:, lo + d:hi + d] - prof[:, lo - d:hi - d]
    j = lo + np.argmax(slope, axis=1)
    rows = np.arange(k)
    rise = prof[rows, np.minimum(j + kw, m - 1)] - prof[rows, np.maximum(j - kw, 0)]
    level = 0.5 * (prof[rows, np.minimum(j + kw, m - 1)] + prof[rows, np.maximum(j - kw, 0)])
    after = prof[rows[:, None], np.minimum(j[:, None] + kw + np.arange(stay)[None, :], m - 1)]
    ok = (rise >= min_rise) & np.all(after >= level[:, None], axis=1)
    # centre on the edge's own half level (the slope's argmax jitters by a pixel with the noise, and the
    # area window must hold the whole blurred step)
    near = j[:, None] + np.arange(-kw, kw + 1)[None, :]
    seg = prof[rows[:, None], np.clip(near, 0, m - 1)]
    up = (seg[:, 1:] >= level[:, None]) & (seg[:, :-1] < level[:, None])
    cross = np.where(up, np.abs(np.arange(1, 2 * kw + 1)[None, :] - kw), 10**6)
    best = np.argmin(cross, axis=1)
    j = np.where(cross[rows, best] < 10**6, j - kw + 1 + best, j)
    return np.where(ok, j.astype(float), np.nan)


def profile_crossings(prof: np.ndarray, coarse: np.ndarray, *, window_px: float = WINDOW_PX,
                      step: float = STEP_PX, clean_windows: int = 2):
    """Edge positions along (K, M) profiles that go from the tube (low) outward (high), by the area method.

    Within +- ``window_px`` of the coarse crossing the edge is where an ideal step with the local inside and
    outside levels would hold the same amount of "tube" as the profile:
    pos = (c - W) + int (outside - p) / (outside - inside) dt.  Unlike a half-level crossing of interpolated
    samples, this does not depend on the edge's phase on the pixel grid, and blur (which preserves the
    integral) leaves it unbiased.

    Parameters
    ----------
    prof : (K, M) float
        Samples every ``step`` px.
    coarse : (K,) float
        Sample index of each profile's coarse crossing (NaN: none).
    window_px : float, px
        Half width of the integration window (should exceed about 2.5 blur sigmas).
    clean_windows : int
        How many windows beyond the edge the outside must stay flat (2 for the silhouette, where another
        object close by shifts the blurred edge; 0 for an end face, beyond which a jaw's bevel may be as narrow as
        the window: there the step's own symmetry is the check).

    Returns
    -------
    pos : (K,) float, px
        Edge distance from the profile start (NaN where none, or where the outside is not flat for
        ``clean_windows`` windows beyond the edge: another object close by shifts a blurred edge, so it is
        dropped).
    contrast : (K,) float
        Local outside minus inside level.
    outside : (K,) float
        Local level just outside the edge.
    """
    k, m = prof.shape
    ok = np.isfinite(coarse)
    cidx = np.where(ok, coarse, 0).round().astype(int)
    kw = int(round(window_px / step))
    k1 = int(round(LEVEL_PX / step))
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
    around = take(cidx + kw, clean_windows * kw + 1)
    clean = np.ptp(around, axis=1) <= CLEAN_FLATNESS * np.abs(contrast)
    inrange = (cidx - kw - k1 >= 0) & (cidx + CROSSING_REACH_WINDOWS * kw < m)
    good = ok & clean & inrange & np.isfinite(pos) & (np.abs(contrast) > 1e-6) & _step_shaped(q, step)
    return np.where(good, pos, np.nan), contrast, outside


def _step_shaped(q: np.ndarray, step: float) -> np.ndarray:
    """(K,) bool: the window (K, n) runs from 1 to 0 like a blurred step: symmetric about its middle and as
    sharp as the other profiles' edges (the photo's blur).

    A blurred step is as steep above its half level as below it.  Another edge within a pixel or two (a
    printed line touching the silhouette, a fixture's corner) makes two steps of one, or one smeared step;
    such an edge is dropped rather than measured.
    """
    def crossing(level):
        below = q <= level
        j = np.argmax(below, axis=1)
        found = below[np.arange(len(q)), j] & (j > 0)
        jj = np.where(found, j, 1)
        a, b = q[np.arange(len(q)), jj - 1], q[np.arange(len(q)), jj]
        with np.errstate(invalid="ignore", divide="ignore"):
            x = jj - 1 + np.clip((a - level) / (a - b), 0.0, 1.0)
        return np.where(found, x * step, np.nan)

    x75, x50, x25 = crossing(0.75), crossing(0.5), crossing(0.25)
    asym = np.abs((x25 - x50) - (x50 - x75))
    ramp = x25 - x75
    # and it is as sharp as the photo's blur: a line touching the silhouette smears the step out
    sharp = (ramp <= RAMP_TOLERANCE * np.nanmedian(ramp) + RAMP_SLACK_PX if np.isfinite(ramp).sum() > MIN_RAMPS
             else np.isfinite(ramp))
    return np.isfinite(asym) & (asym <= MAX_STEP_ASYMMETRY_PX) & sharp


def normal_edges(sampler: ProfileSampler, points: np.ndarray, normals: np.ndarray, *, half_width_px: float):
    """Both silhouette edges across the tube at each station.

    Parameters
    ----------
    sampler : ProfileSampler
    points : (K, 2) float, px
        Stations on (near) the centerline, [row, col].
    normals : (K, 2) float
        Unit normals [row, col] at the stations.
    half_width_px : float, px
        Expected half width (the profile reaches ``REACH_HALF_WIDTHS`` times it, plus ``REACH_PX``); the
        crossing nearest it is taken.

    Returns
    -------
    plus, minus : (K, 2) float, px
        Edge points on the +normal and -normal side (NaN rows where not found).
    contrast : (K,) float
        Mean local edge contrast, in units of the tube-backdrop contrast (1 for a clean edge).
    outside_plus, outside_minus : (K,) float
        Level just outside each edge, in ``g`` (1 on the backdrop; to check it is the backdrop).
    """
    reach = REACH_HALF_WIDTHS * half_width_px + REACH_PX
    t = np.arange(0.0, reach, STEP_PX)
    stay = max(MIN_STAY_SAMPLES, int(min(STAY_HALF_WIDTHS * half_width_px, STAY_MAX_PX) / STEP_PX))
    res = []
    for sign in (1.0, -1.0):
        rows = points[:, 0:1] + sign * normals[:, 0:1] * t[None, :]
        cols = points[:, 1:2] + sign * normals[:, 1:2] * t[None, :]
        raw = sampler.g_at(rows, cols)
        off = np.isnan(raw)
        raw = np.where(off, 1.0, raw)  # beyond the border counts as backdrop ...
        filtered = suppress_lines(raw)
        coarse = steepest_rise(filtered, half_width_px / STEP_PX, stay=stay)
        # ... but an edge found there is the border's, not the tube's
        first_off = np.where(off.any(axis=1), np.argmax(off, axis=1), len(t))
        coarse = np.where(coarse >= first_off - BORDER_WINDOWS * int(round(WINDOW_PX / STEP_PX)), np.nan, coarse)
        prof = where_lines(raw, filtered, coarse, noise=sampler.noise)
        pos, con, out = profile_crossings(prof, coarse)
        res.append((points + sign * normals * pos[:, None], con, out))
    (plus, cp, op), (minus, cm, om) = res
    return plus, minus, 0.5 * (cp + cm), op, om


@dataclass(frozen=True)
class EndFace:
    """A flat end of the tube's band (its own cut end, or the face of the vise jaws it leaves).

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
    how : str
        How it was found: "step" (the colour changes across the band), "fixture edge" (a straight edge of the
        jaws on both sides of the band, for jaws of the tube's own colour) or "reference" (the calibration).
    """

    points: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    rms_px: float
    reached_border: bool
    how: str = "step"

    @property
    def angle_sigma_rad(self) -> float:
        """Standard error of the face line's direction (rad), from its scatter and extent."""
        k = len(self.points)
        if k < MIN_FACE_POINTS:
            return np.inf
        extent = float(np.ptp((self.points - self.point) @ np.array([-self.normal[1], self.normal[0]])))
        return float(max(self.rms_px, FACE_RMS_FLOOR_PX) / max(extent, 1.0) * np.sqrt(12.0 / k))


def fit_line(points: np.ndarray):
    """Total-least-squares line through (K, 2) points: (centroid, unit normal, rms distance)."""
    c = points.mean(axis=0)
    u, sv, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[1]
    rms = float(np.sqrt(np.mean(((points - c) @ n) ** 2)))
    return c, n, rms


def robust_line(points: np.ndarray, *, min_points: int = 5, floor_px: float = ROBUST_LINE_FLOOR_PX):
    """:func:`fit_line` dropping outliers (a corner caught by a fixture, a profile along a highlight's flank)
    until none is left (at most :data:`ROBUST_LINE_ROUNDS` rounds): points farther than
    :data:`ROBUST_LINE_SIGMAS` robust sigmas (at least ``floor_px``) from the line.

    Returns (centroid, unit normal, rms, kept points) or None when fewer than ``min_points`` remain.
    """
    if len(points) < min_points:
        return None
    keep = np.ones(len(points), bool)
    for _ in range(ROBUST_LINE_ROUNDS):
        c, nn, rms = fit_line(points[keep])
        dist = np.abs((points - c) @ nn)
        new = dist <= max(ROBUST_LINE_SIGMAS * MAD_TO_SIGMA * float(np.median(dist[keep])), floor_px)
        if new.sum() < min_points or np.array_equal(new, keep):
            break
        keep = new
    c, nn, rms = fit_line(points[keep])
    return c, nn, rms, points[keep]
