"""The tube's two end faces: its cut tip, and the face of the vise jaws where it leaves them.

A face is found in one of two ways (pixel coordinates (row, col)):

- **step**: profiles along the tube's axis, inside its band, run out through the end; the face is where the
  colour leaves the tube's colour for good (to the backdrop at the tip, to the jaws at the clamp, whatever
  colour they are);
- **fixture edge**: jaws of the tube's own colour show no step across the band, but they are wider than the
  tube: profiles beside the band, over the backdrop, run into the jaws' face on both sides, and the straight
  line through those points crosses the band where the tube leaves the jaws.

A calibration with a reference photo gives the clamp face directly (see :mod:`vision.measure`).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import maximum_filter1d, minimum_filter1d

from vision.constants import MAD_TO_SIGMA
from vision.edges import (LEVEL_PX, MIN_STAY_SAMPLES, STEP_PX, WINDOW_PX, EndFace, ProfileSampler, fit_line,
                          profile_crossings, robust_line, suppress_lines, upward_crossing_near, where_lines)

#: A face profile starts inside the tube when its first stretch is within this distance of the tube's
#: colour (in tube-backdrop units; shading, blur and uneven light take it to 0.3 on a clean photo).
INSIDE_MAX = 0.5
#: Face profiles whose first stretch is brighter than the others' by more than this (tube-backdrop units) run
#: along a highlight on the tube, and are left out (darker ones are the shaded rims, and stay).
SAME_START = 0.1
#: Leaving the tube: the colour differs from the tube's by at least this (the jaws of a black vise around a
#: dark grey tube are about 0.3-0.5 away; the backdrop 1).
STEP_MIN = 0.25
#: A fixture beside the band differs from the backdrop by at least this (tube-backdrop units) or eight noise
#: sigmas: aluminium jaws on white paper are 0.1-0.2 of a black tube's contrast.
FIXTURE_STEP_MIN = 0.06
#: Beyond a face whose far side is within this of the backdrop's colour (tube-backdrop units), the face is
#: measured on the backdrop share g (print unmixed) rather than between the two local colours.
BACKDROP_NEAR = 0.35
#: A face must be this square to the tube (|cos| of the angle between its normal and the tangent): the tip
#: is cut square and the jaws hold the tube square to their face.
MIN_SQUARENESS = 0.8
#: A line through a path's end needs at least this many points.
MIN_LINE_POINTS = 3
#: The quadratic extrapolating the axis past a path's end is fitted over at least this (px) and this many
#: points, and is a straight line with fewer than this many: the coarse path's steps would bend it.
MIN_CURVE_FIT_PX = 4.0
MIN_CURVE_POINTS = 4
MIN_QUADRATIC_POINTS = 6
#: The end curve is fitted over this many radii of the path: long enough to average its pixel steps, short
#: enough to follow a tube bent hard near the clamp.
CURVE_FIT_RADII = 3.0
#: A step counts when the colour stays changed for this (px, at least): a printed line or a speck is thinner.
STAY_PX = 4.0
#: Beside the band, features narrower than this (px) of either polarity are printed lines, not a fixture, and
#: are filtered out first.
PRINTED_LINE_PX = 8.0
#: A step within this many area windows of where a profile leaves the image is the border, not a face.
FACE_BORDER_WINDOWS = 2
#: An abrupt change beside the band: the mean over this (px) after a sample, past this gap (a pixel of blur
#: either side), against the mean over this before it ...
ABRUPT_AFTER_PX = 3.0
ABRUPT_GAP_PX = 1.5
ABRUPT_BEFORE_PX = 6.0
#: ... lasting: each of this many parts of the next ``stay`` samples differs too (a printed line across the
#: profile differs over a few pixels only, however strongly).
LASTING_PARTS = 4
#: Face points further along the axis than this many robust sigmas (plus px) from their median are off the face
#: (the back of the jaws, a shadow) and go before the first line fit would swing.
FACE_AXIAL_SIGMAS = 3.0
FACE_AXIAL_PX = 2.0
#: Face profiles run within this fraction of the radius of the axis: the corners are rounded by blur and
#: touch the platform or the jaws.
FACE_FRACTION = 0.6
#: By default face profiles reach this many radii (plus px) past the path's end: it stops short of a face by up
#: to two radii, and more where a fixture of the tube's colour cut it short.
FACE_AHEAD_RADII = 4.0
FACE_AHEAD_PX = 12.0
#: At least this many face profiles across the tube (else about one per px): enough for a robust line.
MIN_FACE_PROFILES = 9
#: A face profile's start colour is taken over this fraction of the stretch behind the path's end (well inside
#: the tube, clear of the face's blur).
START_SHARE = 0.3
#: A face's square-ness is judged against the path's end tangent over this many radii.
FACE_TANGENT_RADII = 1.5
#: A face is reported as reaching the border when more than this fraction of its profiles ran off the image
#: before leaving the tube.
STEP_CUT_SHARE = 0.3
#: The fixture profiles start at most from the middle of the band's path (further back is the tip's half).
BEHIND_MAX_SHARE = 0.5
#: Profiles beside the band run this many radii (plus px) off its axis, clear of its blurred edge, out to a
#: radius (at most this many px) further: jaws only a little wider than the tube still meet them; this many of
#: them each side.
BESIDE_RADII = 1.15
BESIDE_PX = 3.0
BESIDE_REACH_MAX_PX = 50.0
BESIDE_PROFILES = 8
#: They run from this many radii before the path's end (pinch jaws hold up to about 30 mm of the tube) to this
#: many radii (plus px) past it.
FIXTURE_BEHIND_RADII = 8.0
FIXTURE_AHEAD_RADII = 3.0
FIXTURE_AHEAD_PX = 12.0
#: Their start colour (the backdrop's) is taken over their first this (px).
BACKDROP_START_PX = 2.0
#: A fixture's step is at least :data:`FIXTURE_STEP_MIN` and this many noise sigmas of the backdrop (light
#: metal jaws on a light backdrop differ from it far less than a dark tube) ...
FIXTURE_NOISE_SIGMAS = 8.0
#: ... and lasts this fraction of the radius (at least :data:`STAY_PX`): jaws go on for millimetres, a printed
#: line or a bevel's edge beside the band does not.
FIXTURE_STAY_RADII = 0.5
#: Each side of the band must show the fixture's edge on at least this many profiles, and the face this many
#: points in all, to fit a line.
MIN_SIDE_POINTS = 3
MIN_FIXTURE_POINTS = 6
#: A fixture face is cut off only when more than this fraction of the profiles ran off the image without
#: meeting the jaws.
FIXTURE_CUT_SHARE = 0.5
#: A fixture edge found ahead of the band's end counts only where, from this far (px) past it to that end, this
#: fraction of the stretch stays at least this fraction of a step off the backdrop (pinch jaws go on beside the
#: band; a ruler lying across the view does not; the jaws may carry screws, texture, a seam).
FLANK_SKIP_PX = 3.0
FLANK_MIN_SHARE = 0.9
FLANK_LEVEL = 0.5


def end_tangent(path: np.ndarray, length_px: float) -> np.ndarray:
    """Unit tangent at the last point of a path, pointing past it, from a line fit over ``length_px``."""
    seg = np.hypot(*np.diff(path, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    part = path[s >= s[-1] - length_px]
    if len(part) < MIN_LINE_POINTS:
        part = path[-MIN_LINE_POINTS:]
    c, nrm, _ = fit_line(part)
    t = np.array([nrm[1], -nrm[0]])
    return t if (part[-1] - part[0]) @ t > 0 else -t


def end_curve(path: np.ndarray, *, back_px: float, ahead_px: float, fit_px: float):
    """The tube's axis near a path's end, extrapolated past it: the band's path stops short of the face by up
    to two radii, and a tube bent hard near the clamp curves away from a straight line over that distance.

    A quadratic in arc length is fitted to the last ``fit_px`` of the path and sampled every ``STEP_PX``
    from ``back_px`` before its end to ``ahead_px`` past it.

    Returns
    -------
    points, normals : (M, 2) float
        Axis points [row, col] px and unit normals there.
    """
    seg = np.hypot(*np.diff(path, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    s = s - s[-1]
    sel = s >= -max(fit_px, MIN_CURVE_FIT_PX)
    if sel.sum() < MIN_CURVE_POINTS:
        sel = np.arange(len(s)) >= len(s) - MIN_CURVE_POINTS
    deg = 2 if sel.sum() >= MIN_QUADRATIC_POINTS else 1
    cr = np.polyfit(s[sel], path[sel, 0], deg)
    cc = np.polyfit(s[sel], path[sel, 1], deg)
    t = np.arange(-back_px, ahead_px, STEP_PX)
    pts = np.column_stack([np.polyval(cr, t), np.polyval(cc, t)])
    tan = np.column_stack([np.polyval(np.polyder(cr), t), np.polyval(np.polyder(cc), t)])
    tan /= np.maximum(np.linalg.norm(tan, axis=1, keepdims=True), 1e-12)
    return pts, np.column_stack([-tan[:, 1], tan[:, 0]])


def _steps(sampler: ProfileSampler, points: np.ndarray, *, in_tube: bool, min_start: int, stay_px: float = STAY_PX,
           step_min: float | None = None, clean_windows: int = 0):
    """Sub-pixel steps along profiles sampled at ``points`` (K, M, 2) px, every ``STEP_PX`` along each.

    Each profile starts in some colour (its first ``min_start`` samples: the tube's when ``in_tube``, the
    backdrop's beside the band otherwise); the step is where the colour leaves it for good: by ``step_min``
    (tube-backdrop units, default ``STEP_MIN``) for at least ``stay_px``.  Each profile's own start is the
    reference: light that is not quite a multiple of the backdrop's (flare, a black level, an inverted photo)
    leaves the flat-fielded colours varying slowly, and a soft shadow beside the tube shades the profiles
    next to it differently.

    Returns (pos (K,) sample index (fractional) of the step, NaN where none; reached_border (K,) bool).
    """
    step_min = STEP_MIN if step_min is None else float(step_min)
    k = points.shape[0]
    cols = sampler.colours_at(points[..., 0], points[..., 1])  # (K, M, C)
    border = np.isnan(cols[..., 0])
    n0 = max(2, min_start)
    local = np.nanmedian(cols[:, :n0], axis=1)  # (K, C)
    stay = max(MIN_STAY_SAMPLES, int(stay_px / STEP_PX))
    if in_tube:
        # the profiles start in the tube's body, not along a highlight: no brighter than the others (the
        # rims may be darker, shaded, by more)
        typical = np.nanmedian(local, axis=0)
        brighter = (np.mean(local, axis=1) - float(np.mean(typical))) / sampler.contrast
        starts_in = (sampler.tube_distance(local) < INSIDE_MAX) & (brighter < SAME_START) & (
            np.linalg.norm(local - typical, axis=1) < INSIDE_MAX * sampler.contrast)
        dist = np.linalg.norm(cols - local[:, None, :], axis=-1) / sampler.contrast
        dist = suppress_lines(np.where(np.isnan(dist), 1.0, dist))
    else:
        # beside the band the profiles run a long way over the backdrop, through the tube's soft shadow and
        # light gradients: the fixture's edge is an abrupt change, the colour over the next ``stay`` samples
        # against the colour just before
        starts_in = np.all(np.isfinite(local), axis=1)
        # printed lines across the profiles are no fixture: remove features narrower than PRINTED_LINE_PX of either
        # polarity in every channel first (a fixture's edge is a step, which this leaves in place)
        filled = np.where(np.isnan(cols), 0.0, cols)
        flat = np.moveaxis(filled, 2, 1).reshape(-1, filled.shape[1])
        kk = max(3, int(round(PRINTED_LINE_PX / STEP_PX)) | 1)
        flat = minimum_filter1d(maximum_filter1d(flat, kk, axis=1, mode="nearest"), kk, axis=1, mode="nearest")
        flat = maximum_filter1d(minimum_filter1d(flat, kk, axis=1, mode="nearest"), kk, axis=1, mode="nearest")
        smooth_cols = np.moveaxis(flat.reshape(filled.shape[0], filled.shape[2], filled.shape[1]), 1, 2)
    if in_tube:
        j = upward_crossing_near(dist, step_min, 0.0, stay=stay, min_idx=n0)
    else:
        j = _abrupt(smooth_cols, stay, step_min, sampler.contrast)
        j = np.where(j >= n0, j, np.nan)
    j = np.where(starts_in, j, np.nan)
    kw = int(round(WINDOW_PX / STEP_PX))
    # a step at the image border is the border, not a face
    m_all = border.shape[1]
    first_nan = np.where(border.any(axis=1), np.argmax(border, axis=1), m_all)
    at_border = np.isfinite(j) & (np.where(np.isfinite(j), j, 0) >= first_nan - FACE_BORDER_WINDOWS * kw)
    reached = (border.any(axis=1) & ~np.isfinite(j)) | at_border
    j = np.where(at_border, np.nan, j)
    k1 = int(round(LEVEL_PX / STEP_PX))
    pos = np.full(k, np.nan)
    ok = np.isfinite(j) & (np.where(np.isfinite(j), j, 0) - kw - k1 >= 0) & (np.where(np.isfinite(j), j, 0) + kw + k1
                                                                            < m_all)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return pos, reached
    c = j[idx].astype(int)
    prof = cols[idx]  # (P, M, C)
    rows = np.arange(len(idx))[:, None]

    def window(lo, n):
        return prof[rows, lo[:, None] + np.arange(n)[None, :]]  # (P, n, C)

    inside = np.nanmedian(window(c - kw - k1, k1 + 1), axis=1)
    outside = np.nanmedian(window(c + kw, k1 + 1), axis=1)
    axis = outside - inside
    norm2 = np.sum(axis * axis, axis=1)
    strong = np.all(np.isfinite(axis), axis=1) & (np.sqrt(norm2) >= step_min * sampler.contrast)
    # from the tube onto the backdrop: its share g, with the backdrop's print unmixed; onto something else
    # (the jaws, the platform): along the line between the two colours
    onto_backdrop = (np.linalg.norm(outside - 1.0, axis=1) < BACKDROP_NEAR * sampler.contrast) & in_tube
    with np.errstate(invalid="ignore", divide="ignore"):
        between = np.einsum("pmc,pc->pm", prof - inside[:, None, :], axis) / norm2[:, None]
        noise = np.where(onto_backdrop, sampler.noise, sampler.noise * sampler.contrast / np.sqrt(norm2))
    p = np.where(onto_backdrop[:, None], sampler.g_at(points[idx, :, 0], points[idx, :, 1]), between)
    p = np.where(np.isnan(p), 1.0, p)
    cj = c.astype(float)
    p = where_lines(p, suppress_lines(p), cj, noise=float(np.nanmax(noise)) if noise.size else 0.0)
    ps, _, _ = profile_crossings(p, cj, clean_windows=clean_windows)
    pos[idx] = np.where(strong, ps / STEP_PX, np.nan)
    return pos, reached


def _abrupt(cols: np.ndarray, stay: int, step_min: float, contrast: float) -> np.ndarray:
    """Sample index (K,) of the first abrupt, lasting colour change along each profile (NaN: none).

    Abrupt: the mean over ``ABRUPT_AFTER_PX`` after a sample (past ``ABRUPT_GAP_PX`` of blur) differs by
    ``step_min`` (times ``contrast``) from the mean over ``ABRUPT_BEFORE_PX`` before it; lasting: so does the
    mean over each of ``LASTING_PARTS`` parts of the next ``stay`` samples.  The index is the change's peak,
    where the two windows straddle the edge.
    """
    k, m, c = cols.shape
    gap = int(round(ABRUPT_GAP_PX / STEP_PX))
    back = int(round(ABRUPT_BEFORE_PX / STEP_PX))
    short = int(round(ABRUPT_AFTER_PX / STEP_PX))
    cs = np.concatenate([np.zeros((k, 1, c)), np.cumsum(cols, axis=1)], axis=1)  # (K, M + 1, C)
    i = np.arange(m)

    def mean(lo, hi):
        lo, hi = np.clip(lo, 0, m), np.clip(hi, 0, m)
        n = np.maximum(hi - lo, 1)[None, :, None]
        return (cs[:, hi] - cs[:, lo]) / n

    before = mean(i - gap - back, i - gap)
    loc = np.linalg.norm(mean(i + gap, i + gap + short) - before, axis=-1) / contrast
    # lasting: every part of the next ``stay`` samples differs (a printed line across the profile differs
    # over a few pixels only, however strongly)
    q = max(1, stay // LASTING_PARTS)
    last = np.min([np.linalg.norm(mean(i + gap + a * q, i + gap + (a + 1) * q) - before, axis=-1)
                   for a in range(LASTING_PARTS)], axis=0) / contrast
    valid = (i - gap - back >= 0) & (i + gap + LASTING_PARTS * q <= m)
    hit = valid[None, :] & (loc >= step_min) & (last >= step_min)
    first = np.argmax(hit, axis=1)
    found = hit[np.arange(k), first]
    out = np.full(k, np.nan)
    span = 2 * (gap + short)
    for r in np.flatnonzero(found):
        j0 = first[r]
        seg = loc[r, j0: j0 + span]
        out[r] = j0 + int(np.argmax(seg))
    return out


def _at(points: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Points (K, 2) at fractional sample indices (K,) along profiles (K, M, 2); NaN where idx is NaN."""
    k, m, _ = points.shape
    ok = np.isfinite(idx)
    i0 = np.clip(np.where(ok, np.floor(idx), 0).astype(int), 0, m - 2)
    w = np.where(ok, idx - i0, 0.0)[:, None]
    rows = np.arange(k)
    out = points[rows, i0] * (1 - w) + points[rows, i0 + 1] * w
    return np.where(ok[:, None], out, np.nan)


def _face_from(points, normal_hint, reached, how, *, min_points=5):
    pts = points[np.all(np.isfinite(points), axis=1)]
    if len(pts) >= min_points:
        # a face lies across the tube: its points cluster along the axis.  A few found far off (the back of
        # the jaws, a shadow) would swing a first line fit, so they go before the fit
        along = pts @ normal_hint
        med = float(np.median(along))
        pts = pts[np.abs(along - med) <= FACE_AXIAL_SIGMAS * MAD_TO_SIGMA * float(np.median(np.abs(along - med)))
                  + FACE_AXIAL_PX]
    fit = robust_line(pts, min_points=min_points)
    if fit is None:
        return None
    c, nn, rms, pts = fit
    if nn @ normal_hint < 0:
        nn = -nn
    return EndFace(pts, c, nn, rms, bool(reached), how)


def step_face(sampler: ProfileSampler, path: np.ndarray, *, radius_px: float, back_px: float,
              ahead_px: float | None = None, fraction: float = FACE_FRACTION, clean_windows: int = 0) -> EndFace | None:
    """The face past the end of ``path`` (ordered toward that end) where the colour leaves the tube's.

    Profiles follow the tube's axis (:func:`end_curve`) at lateral offsets within ``fraction`` of the
    radius (the corners are rounded by blur and touch the platform or the jaws, so they are left out), from
    ``back_px`` behind the path's end to ``ahead_px`` past it (default ``FACE_AHEAD_RADII`` radii and
    ``FACE_AHEAD_PX``: the band's path stops short of a face by up to two radii, where the skeleton turns into
    a corner, and more where a fixture of the tube's colour cut it short).  ``clean_windows``: how far beyond
    the face the outside must stay flat (:func:`vision.edges.profile_crossings`): 2 at the tip, where a printed
    backdrop must not reach into the window; 0 at the jaws, whose bevel may be as narrow as the window.

    Returns
    -------
    EndFace, or None when fewer than 5 profiles found the face (``min_points`` of :func:`_face_from`).
    """
    ahead = FACE_AHEAD_RADII * radius_px + FACE_AHEAD_PX if ahead_px is None else float(ahead_px)
    axis, normals = end_curve(path, back_px=back_px, ahead_px=ahead, fit_px=CURVE_FIT_RADII * radius_px)
    k = max(MIN_FACE_PROFILES, int(2 * fraction * radius_px))
    u = np.linspace(-fraction * radius_px, fraction * radius_px, k)
    pts = axis[None, :, :] + u[:, None, None] * normals[None, :, :]
    pos, reached = _steps(sampler, pts, in_tube=True, min_start=int(START_SHARE * back_px / STEP_PX),
                          clean_windows=clean_windows)
    d = end_tangent(path, FACE_TANGENT_RADII * radius_px)
    return _face_from(_at(pts, pos), d, reached.mean() > STEP_CUT_SHARE, "step")


def _axis_toward_end(path: np.ndarray, *, behind_px: float, ahead_px: float, radius_px: float):
    """The tube's axis over the last ``behind_px`` of ``path`` (at most its second half) and ``ahead_px``
    beyond its end (extrapolated), sampled every ``STEP_PX``: (points (M, 2), normals (M, 2), the index of
    the path's end)."""
    seg = np.hypot(*np.diff(path, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.arange(max(BEHIND_MAX_SHARE * s[-1], s[-1] - behind_px), s[-1], STEP_PX)
    inner = np.column_stack([np.interp(t, s, path[:, 0]), np.interp(t, s, path[:, 1])])
    tan = np.gradient(inner, axis=0)
    k = max(1, int(radius_px / STEP_PX))  # smooth the tangent over a radius: the coarse path is jagged
    kernel = np.ones(2 * k + 1) / (2 * k + 1)
    tan = np.column_stack([np.convolve(np.pad(tan[:, i], k, mode="edge"), kernel, "valid") for i in range(2)])
    tan /= np.maximum(np.linalg.norm(tan, axis=1, keepdims=True), 1e-12)
    ext, ext_n = end_curve(path, back_px=0.0, ahead_px=ahead_px, fit_px=CURVE_FIT_RADII * radius_px)
    return (np.vstack([inner, ext]),
            np.vstack([np.column_stack([-tan[:, 1], tan[:, 0]]), ext_n]), len(inner))


def fixture_edge_face(sampler: ProfileSampler, path: np.ndarray, *, radius_px: float) -> EndFace | None:
    """The straight face of a fixture wider than the tube (the jaws), seen beside the band on both sides.

    ``path`` runs toward the fixture.  Profiles run beside the band over the backdrop, from
    ``FIXTURE_BEHIND_RADII`` radii before the path's end (at most from the middle of the tube) along its axis
    toward the fixture and past the end: the first fixture they meet is the jaws, whether the band ends at
    their face (block jaws) or runs on between them (pinch jaws, up to about 30 mm long, the tube visible to
    its end inside them).

    Returns
    -------
    EndFace (its normal pointing into the fixture), or None when either side has fewer than ``MIN_SIDE_POINTS``
    points.
    """
    # beside the band: clear of its blurred edge, within reach of jaws only a little wider than the tube
    lo = BESIDE_RADII * radius_px + BESIDE_PX
    u = np.linspace(lo, lo + min(radius_px, BESIDE_REACH_MAX_PX), BESIDE_PROFILES)
    axis, normals, end_idx = _axis_toward_end(path, behind_px=FIXTURE_BEHIND_RADII * radius_px,
                                              ahead_px=FIXTURE_AHEAD_RADII * radius_px + FIXTURE_AHEAD_PX,
                                              radius_px=radius_px)
    n0 = int(BACKDROP_START_PX / STEP_PX)
    step_min = max(FIXTURE_STEP_MIN, FIXTURE_NOISE_SIGMAS * sampler.noise)
    found, reached = [], []
    for side in (1.0, -1.0):
        pts = axis[None, :, :] + side * u[:, None, None] * normals[None, :, :]
        # the jaws go on for millimetres; a printed line or a bevel's edge beside the band does not.  Light
        # metal jaws on a light backdrop differ from it far less than a dark tube: the threshold is the
        # backdrop's noise, not the tube's contrast
        pos, rch = _steps(sampler, pts, in_tube=False, min_start=n0,
                          stay_px=max(STAY_PX, FIXTURE_STAY_RADII * radius_px), step_min=step_min)
        pos = _flanked(sampler, pts, pos, end_idx, step_min)
        if np.isfinite(pos).sum() < MIN_SIDE_POINTS:
            return None
        found.append(_at(pts, pos))
        reached.append(rch)
    d = end_tangent(path, FACE_TANGENT_RADII * radius_px)
    # cut off only when most profiles ran off the image without meeting the jaws
    return _face_from(np.vstack(found), d, np.concatenate(reached).mean() > FIXTURE_CUT_SHARE, "fixture edge",
                      min_points=MIN_FIXTURE_POINTS)


def _flanked(sampler: ProfileSampler, pts: np.ndarray, pos: np.ndarray, end_idx: int, step_min: float):
    """Keep the fixture edges found ahead of the band's end only where the fixture goes on beside the band
    to that end (pinch jaws do; a ruler or a caliper lying across the view beside the tube does not)."""
    out = pos.copy()
    n0 = int(BACKDROP_START_PX / STEP_PX)
    for i in np.flatnonzero(np.isfinite(pos)):
        a = int(pos[i]) + int(round(FLANK_SKIP_PX / STEP_PX))
        if a >= end_idx:
            continue
        start = sampler.colours_at(pts[i, :n0, 0], pts[i, :n0, 1])
        ref = np.nanmedian(start, axis=0)
        run = sampler.colours_at(pts[i, a:end_idx, 0], pts[i, a:end_idx, 1])
        away = np.linalg.norm(run - ref, axis=-1) / sampler.contrast
        # most of the stretch stays off the backdrop (the fixture may carry screws, texture, a seam)
        if np.mean(away >= FLANK_LEVEL * step_min) < FLANK_MIN_SHARE:
            out[i] = np.nan
    return out


def is_square(face: EndFace, tangent: np.ndarray) -> bool:
    """The face is square enough to the tube for a cut end or a jaw face."""
    return abs(float(face.normal @ tangent)) >= MIN_SQUARENESS


def tilt_deg(face: EndFace, tangent: np.ndarray) -> float:
    return float(np.rad2deg(np.arccos(min(1.0, abs(float(face.normal @ tangent))))))
