"""Find the tube in a photo from its own shape: the long band of nearly constant width bounded by two smooth
edges, whatever the colours of the backdrop and the fixtures around it.

Steps, on the coarse copy of :mod:`vision.backdrop` (pixel coordinates (row, col)):

1. foreground: everything that differs from the backdrop (tube, jaws, platform, a ruler ...), cleared of
   lines thinner than a few pixels (a printed grid, a highlight's gap);
2. bands: the foreground's skeleton, split by its local radius (the distance to the silhouette); a band is a
   long path along which the radius stays nearly constant.  Jaws, platform and sensor are blocks: their
   skeleton is short for its radius, or its radius keeps changing;
3. the tube's colour from its band's core; the tube is then the foreground of that colour, so fixtures of
   other colours that touch it drop away (a black vise, a bright platform, a steel ruler);
4. along the band the cross-section is measured: where it widens (jaws or platform of the tube's own colour)
   or the path turns a corner, the band ends;
5. of several bands, one is the tube: bands that run off the image at an end are not (a ruler, a cable); the
   band nearest the calibration's clamp point or of the expected diameter is, when either is known; two
   comparable bands with both ends in view are refused (two tubes, or a ruler that looks like one).

The pixel skeleton only finds and orders the tube; everything metric is refined to sub-pixel later
(:mod:`vision.edges`, :mod:`vision.ends`).
"""

from __future__ import annotations

import logging
import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree
from skimage.morphology import skeletonize

from vision.backdrop import Backdrop, foreground_threshold, remap_points, to_lab
from vision.errors import CutOffError, MultipleObjectsError, NoTubeError, TipCutOffError

log = logging.getLogger(__name__)

CLAMP_SIDES = ("left", "right", "top", "bottom")

#: Skeleton radii within this fraction (plus :data:`RADIUS_TOL_PX`, a coarse pixel: the distance transform's own
#: step) of a band's radius belong to the band: a band of constant width has a skeleton of constant radius, a
#: block's skeleton radius keeps changing.
RADIUS_TOL = 0.15
RADIUS_TOL_PX = 1.0
#: A band is at least this many widths long (a D 14 mm tube with 90 mm free is 6.4 widths long; a
#: sensor's platform seen beside the border, a jaw block, are shorter for their width).
MIN_ELONGATION = 4.0
#: A band with both ends in view is taken for the tube only when it is at least this fraction of the
#: longest band: otherwise that longest band, cut off by the border, is the tube.
MIN_SHARE_OF_LONGEST = 0.4
#: The cross-section may widen by this factor before the band counts as running into something.
WIDTH_JUMP = 1.3
#: A stretch this many widths long where only the band's width is off (something of its colour crossing
#: behind it) is bridged: a cable 6 mm wide crossing a 10 mm tube at 30 deg widens it over about 3 widths.
MAX_CROSSING = 3.5
#: Two pieces join into one band when they face each other within this angle (a tube bends little over the
#: few widths of a crossing).
JOIN_ANGLE_RAD = float(np.deg2rad(25.0))
#: A path turning more than this within two widths has run into a junction: a tube bends smoothly
#: (75 deg over its whole length at most).
MAX_TURN_RAD = np.deg2rad(45.0)
#: With an empty-rig photo, gaps in the tube up to twice this (coarse px) across clutter of its own colour
#: are closed (a cable 6 mm wide under a tube at 0.3 mm per coarse px is 20 px).
CLUTTER_GAP_PX = 12
#: Bands narrower than this (px) are printed lines or cables: a tube this thin in the photo has too few
#: pixels across for its edges (the rig's thinnest, 6 mm, is 50 px at 0.12 mm/px).
MIN_WIDTH_PX = 20.0
#: A band no jaws hold is taken for the tube only when it spans this fraction of the view along the clamp
#: side's axis (the rig's tube spans about 70 %; a sensor's plate or a tool far less).
UNHELD_MIN_SPAN = 0.5
#: A band matches an expected diameter within this fraction (the coarse width is good to a coarse pixel,
#: about 3 % of a 6 mm tube's).
DIAMETER_MATCH = 0.12
#: A second band at least this fraction of the best one's length makes the choice ambiguous.
AMBIGUOUS_LENGTH = 0.5
#: The foreground is opened with a disc this wide (coarse px): a grid's or a mat's lines up to 4 coarse px and
#: specks go ...
OPEN_PX = 5
#: ... then closed with one this wide: gaps up to about 6 coarse px, the line of a glossy tube's highlight,
#: which has nearly the backdrop's colour and would split the tube in two bands.
CLOSE_PX = 7
#: Foreground pieces smaller than this fraction of the coarse image, or than :data:`SPECK_MIN_PX` (coarse px),
#: are specks, too small to hold a tube.
SPECK_FRACTION = 2e-4
SPECK_MIN_PX = 30
#: Fewer skeleton pixels than this (in all, or in one component) hold no path worth following.
MIN_SKELETON_PX = 5
MIN_COMPONENT_PX = 3
#: An 8-connected skeleton path has at least 1/sqrt(2) pixels per px of its length: a component or radius
#: class with fewer than this many per px of the shortest band cannot hold one (with some margin).
PIXELS_PER_LENGTH = 0.5
#: Skeleton radii are histogrammed from this (coarse px; thinner lines the open removed) in bins this ratio
#: apart: finer than :data:`RADIUS_TOL`, so a band's radius falls in one peak.
MIN_RADIUS_PX = 2.0
RADIUS_BIN_RATIO = 1.1
#: Two bands sharing more than this fraction of the shorter's pixels are one band seen under two radius peaks.
DUPLICATE_OVERLAP = 0.5
#: The band's width is probed along its normals every this many coarse px (half a pixel: finer than the
#: width's pixel steps) ...
EXIT_STEP_PX = 0.5
#: ... out to this many radii (plus coarse px) each side: past a widening by :data:`WIDTH_JUMP`, even off
#: centre; a side with no exit within reach reads NaN, as it runs into something.
EXIT_REACH_RADII = 3.5
EXIT_REACH_PX = 4
#: A path's tangents are chords over at least this many points each side: one point is the pixel steps.
MIN_TANGENT_WINDOW = 2
#: End tangents of a band (to join pieces, to look beyond its clamp end) are taken over this many radii of it:
#: long enough to average the skeleton's pixel steps, short enough to be a bent tube's.
END_CHORD_RADII = 3
#: The tube's colour is sampled over this stretch of its band (fractions of its path: clear of both ends,
#: which may reach into the jaws or the platform) ...
COLOUR_CORE = (0.2, 0.8)
#: ... within this fraction of its radius of the path (clear of the blurred, shaded rim), at this many
#: offsets across.
COLOUR_CORE_RADII = 0.4
COLOUR_SAMPLES_ACROSS = 9
#: The tube's own pixels are within this fraction of the tube-backdrop distance of its colour, and at least
#: :data:`TUBE_COLOUR_MIN_DE` (Delta E): the tube's own spread (shading toward the silhouette, a highlight)
#: stays well inside, jaws and platforms that merely differ from the backdrop do not.
TUBE_COLOUR_TOL = 0.4
TUBE_COLOUR_MIN_DE = 10.0
#: The colour mask's gaps narrower than the radius over this (a glossy tube's highlight line) are closed ...
HIGHLIGHT_GAP_DIVISOR = 3
#: ... and it is opened with a square this wide (coarse px): single-pixel specks and threads of the tube's
#: colour that would bridge it to other things.
COLOUR_OPEN_PX = 3
#: A band's end is cut off within this many radii (plus :data:`BORDER_MARGIN_PX`) of the image border (its
#: face, a radius or so past the path's end, would lie off the image), and near it within this many (a face
#: there may be cut off).
CUT_MARGIN_RADII = 1.0
NEAR_MARGIN_RADII = 2.5
BORDER_MARGIN_PX = 2
#: A band of the colour mask follows the skeleton band it came from where its points are within the radius,
#: and at least this many coarse px, of that band's path.
ALONG_MIN_PX = 3.0
#: A good run shorter than this (points) is no band.
MIN_RUN_POINTS = 3
#: Two candidates are one object when more than this fraction of the shorter's path lies within a radius of
#: the other's.
SAME_OBJECT_SHARE = 0.5
#: Pieces join only when their radii agree within this fraction (one tube: the same width both sides of a
#: crossing; the coarse radius is good to a coarse pixel) ...
JOIN_RADIUS_TOL = 0.2
#: ... across a gap of at most :data:`MAX_CROSSING` widths plus this many (the pieces' paths stop short of
#: the crossing by up to a width each).
JOIN_SLACK_WIDTHS = 1.0
#: Jaws holding a band's clamp end are looked for from this many radii beyond that end to this many radii
#: inside it, within this many radii either side of its axis: block jaws the end runs into, pinch jaws
#: above and below it.
HELD_BEHIND_RADII = 3.0
HELD_AHEAD_RADII = 0.5
HELD_ACROSS_RADII = 2.5
#: The band's own body is within this many radii of its path (a little more than its radius: its blurred
#: rim; jaws of the tube's colour belong to its colour mask, not to its body).
BODY_RADII = 1.25
#: The clamp end is held when more than this fraction of that neighbourhood, off the band's body, stands out
#: from the backdrop.
HELD_MIN_SHARE = 0.1
#: Only the longest this many wide-enough skeleton bands are refined: a tube's band is among the longest, and
#: each refinement costs time.
MAX_CANDIDATES = 6
#: A band starts at the calibration's clamp point when its clamp end is within this many radii (plus coarse
#: px) of it: its path stops short of the jaws' face by up to a width or two.
CLAMP_POINT_RADII = 4
CLAMP_POINT_PX = 3
#: A resampled path keeps at least this many points (enough for its end tangents).
MIN_PATH_POINTS = 4
#: The path is smoothed only when the Gaussian is wider than this (samples: narrower it does nothing) and the
#: path has more than this many points (fewer: nothing to reflect about its ends).
MIN_SMOOTH_SIGMA = 0.5
MIN_SMOOTH_POINTS = 8
#: The Gaussian is cut at this many sigmas (its weight beyond is 0.3 %).
GAUSS_TRUNCATE_SIGMAS = 3


@dataclass(frozen=True)
class Band:
    """The tube found in a photo.

    Attributes
    ----------
    path_px : (N, 2) float, px
        Ordered points near the tube's axis [row, col], clamp end first, over the stretch where its width
        is constant (they stop short of both end faces by up to a width).
    radius_px : float, px
        Half the tube's width (coarse estimate).
    colour : (C,) float
        The tube's colour in the photo (fractions of full scale, median over its core).
    mask : (h, w) bool
        The tube's pixels on the coarse grid (of its colour, holes filled).
    factor : int
        Coarse grid factor.
    ends_at_border : (bool, bool)
        The band's clamp end, tip end, lies within about a width of the image border (a face there may be
        cut off).
    clamp_merged, tip_merged : bool
        The band widens at that end into something of the tube's own colour.
    """

    path_px: np.ndarray
    radius_px: float
    colour: np.ndarray
    mask: np.ndarray
    factor: int
    ends_at_border: tuple
    clamp_merged: bool
    tip_merged: bool


@dataclass(frozen=True)
class _Candidate:
    path: np.ndarray  # (N, 2) coarse px
    radius: float  # coarse px
    length: float  # coarse px, end to end including the radius at each end
    mask: np.ndarray
    colour: np.ndarray
    cut_ends: tuple  # (start near the border, end near the border), in path order
    merged_ends: tuple
    near_border: tuple  # (start, end) within about a width of the border

    def reversed(self) -> "_Candidate":
        """The same band, walked from its other end."""
        return dataclasses.replace(self, path=self.path[::-1].copy(), cut_ends=self.cut_ends[::-1],
                                   merged_ends=self.merged_ends[::-1], near_border=self.near_border[::-1])


def foreground(backdrop: Backdrop) -> np.ndarray:
    """(h, w) bool: coarse pixels that differ from the backdrop, thin lines removed, narrow gaps closed."""
    thr = foreground_threshold(backdrop.noise)
    fg = (backdrop.distance > thr).astype(np.uint8)
    # open first (a grid's or a mat's lines up to 4 coarse px, specks), then close gaps up to about 6 coarse
    # px: the line of a glossy tube's highlight, which has nearly the backdrop's colour and would split the
    # tube in two bands.  No hole filling here: a mat's lines enclose whole cells
    fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (OPEN_PX,) * 2))
    fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (CLOSE_PX,) * 2))
    if backdrop.static is not None:
        # with an empty-rig photo the tube vanishes where it lies over clutter of its own colour; there the
        # pixels are unknown, and gaps of the foreground across them are closed
        unknown = (backdrop.static & (fg == 0)).astype(np.uint8)
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * CLUTTER_GAP_PX + 1,) * 2)
        fg = fg | (cv2.morphologyEx(fg, cv2.MORPH_CLOSE, k) & unknown)
    return _drop_specks(fg.astype(bool))


def _drop_specks(mask, min_frac=SPECK_FRACTION):
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    keep = stats[:, cv2.CC_STAT_AREA] >= max(SPECK_MIN_PX, int(min_frac * mask.size))
    keep[0] = False
    return keep[labels]


def _fill_holes(mask):
    inv = (~mask).astype(np.uint8)
    n, labels = cv2.connectedComponents(inv, connectivity=4)
    keep = np.zeros(n, bool)
    edge = np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])
    keep[np.unique(edge)] = True
    return mask | ~keep[labels]


def _graph(rr, cc, shape):
    """8-connected graph of skeleton pixels (csr, weights = step lengths)."""
    index = -np.ones(shape, np.int64)
    index[rr, cc] = np.arange(rr.size)
    rows, cols, wts = [], [], []
    hh, ww = shape
    for dr, dc in ((0, 1), (1, -1), (1, 0), (1, 1)):
        r2, c2 = rr + dr, cc + dc
        ok = (r2 >= 0) & (r2 < hh) & (c2 >= 0) & (c2 < ww)
        j = np.full(rr.size, -1)
        j[ok] = index[r2[ok], c2[ok]]
        ok = j >= 0
        rows.append(np.flatnonzero(ok))
        cols.append(j[ok])
        wts.append(np.full(ok.sum(), np.hypot(dr, dc)))
    i = np.concatenate(rows)
    j = np.concatenate(cols)
    return coo_matrix((np.concatenate(wts), (i, j)), shape=(rr.size, rr.size)).tocsr()


def _longest_paths(graph, min_length):
    """The longest shortest path of each connected component longer than ``min_length`` (node index lists)."""
    n_comp, comp = connected_components(graph, directed=False)
    sizes = np.bincount(comp)
    out = []
    for k in np.flatnonzero(sizes >= max(MIN_COMPONENT_PX, min_length * PIXELS_PER_LENGTH)):
        start = int(np.flatnonzero(comp == k)[0])
        d0 = dijkstra(graph, directed=False, indices=start)
        a = int(np.argmax(np.where(np.isfinite(d0), d0, -1)))
        da, pred = dijkstra(graph, directed=False, indices=a, return_predecessors=True)
        b = int(np.argmax(np.where(np.isfinite(da), da, -1)))
        if da[b] < min_length:
            continue
        path = [b]
        while path[-1] != a:
            path.append(int(pred[path[-1]]))
        out.append(np.array(path))
    return out


def _skeleton_bands(mask):
    """Bands of nearly constant radius in a mask's skeleton: list of (path (N, 2) coarse px, radius)."""
    dist = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    sk = skeletonize(mask)
    rr, cc = np.nonzero(sk)
    if rr.size < MIN_SKELETON_PX:
        return []
    rad = dist[rr, cc]
    lo = max(MIN_RADIUS_PX, float(rad.min()))
    if rad.max() <= lo:
        return []
    edges = lo * RADIUS_BIN_RATIO ** np.arange(int(np.ceil(np.log(rad.max() / lo) / np.log(RADIUS_BIN_RATIO))) + 2)
    hist, _ = np.histogram(rad, bins=edges)
    smooth = np.convolve(hist, [1, 2, 1], "same")
    peaks = [i for i in range(len(smooth)) if smooth[i] > 0 and smooth[i] >= smooth[max(i - 1, 0)]
             and smooth[i] >= smooth[min(i + 1, len(smooth) - 1)]]
    bands = []
    for i in peaks:
        r0 = float(np.sqrt(edges[i] * edges[i + 1]))
        sel = np.abs(rad - r0) <= RADIUS_TOL * r0 + RADIUS_TOL_PX
        if sel.sum() < MIN_ELONGATION * 2 * r0 * PIXELS_PER_LENGTH:
            continue
        sr, sc = rr[sel], cc[sel]
        g = _graph(sr, sc, mask.shape)
        for p in _longest_paths(g, MIN_ELONGATION * 2 * r0 - 2 * r0):
            pts = np.column_stack([sr[p], sc[p]]).astype(float)
            bands.append((pts, float(np.median(dist[sr[p], sc[p]]))))
    # one band can show under two neighbouring radius peaks: keep the longer copy
    bands.sort(key=lambda b: -len(b[0]))
    kept = []
    for pts, r in bands:
        key = set(map(tuple, pts.astype(int)))
        if any(len(key & k2) > DUPLICATE_OVERLAP * len(key) for _, _, k2 in kept):
            continue
        kept.append((pts, r, key))
    return [(p, r) for p, r, _ in kept]


def _tangents(path, window):
    """Unit tangents (N, 2) of a path from chords over +- ``window`` points."""
    n = len(path)
    i = np.arange(n)
    d = path[np.minimum(i + window, n - 1)] - path[np.maximum(i - window, 0)]
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)


def _exits(mask, points, directions, reach):
    """Distance (coarse px) from each point along its direction to the first pixel off the mask (NaN: none)."""
    t = np.arange(0.0, reach, EXIT_STEP_PX)
    rows = np.rint(points[:, :1] + directions[:, :1] * t[None, :]).astype(int)
    cols = np.rint(points[:, 1:] + directions[:, 1:] * t[None, :]).astype(int)
    h, w = mask.shape
    inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    on = np.zeros(rows.shape, bool)
    on[inside] = mask[rows[inside], cols[inside]]
    off = ~on
    j = np.argmax(off, axis=1)
    found = off[np.arange(len(points)), j]
    return np.where(found, t[j], np.nan)


def _good_run(path, mask, radius):
    """The longest stretch of the path where the band keeps its width and turns smoothly.

    A short stretch where only the width is off (a cable or a ruler of the tube's colour crossing behind
    it, up to ``MAX_CROSSING`` widths long) does not end the band; a corner does.

    Returns (start index, stop index (exclusive), widths (N,)).
    """
    n = len(path)
    win = max(MIN_TANGENT_WINDOW, int(round(radius)))
    tan = _tangents(path, win)
    nrm = np.column_stack([-tan[:, 1], tan[:, 0]])
    reach = EXIT_REACH_RADII * radius + EXIT_REACH_PX
    w = _exits(mask, path, nrm, reach) + _exits(mask, path, -nrm, reach)
    core = w[n // 4: max(n // 4 + 1, 3 * n // 4)]
    med = float(np.nanmedian(core)) if np.isfinite(core).any() else 2 * radius
    wide_ok = np.isfinite(w) & (w <= WIDTH_JUMP * med) & (w >= med / WIDTH_JUMP)
    # a corner: the direction changes by more than MAX_TURN_RAD over two widths
    k = max(MIN_TANGENT_WINDOW, int(round(2 * radius)))
    i = np.arange(n)
    a, b = tan[np.maximum(i - k // 2, 0)], tan[np.minimum(i + k // 2, n - 1)]
    turn = np.arccos(np.clip(np.sum(a * b, axis=1), -1, 1))
    smooth = turn <= MAX_TURN_RAD
    runs, start = [], None
    for j in range(n + 1):
        if j < n and wide_ok[j] and smooth[j]:
            start = j if start is None else start
        elif start is not None:
            runs.append([start, j])
            start = None
    if not runs:
        return 0, 0, w
    merged = [runs[0]]
    for r0, r1 in runs[1:]:
        gap = slice(merged[-1][1], r0)
        if r0 - merged[-1][1] <= MAX_CROSSING * 2 * radius and smooth[gap].all():
            merged[-1][1] = r1
        else:
            merged.append([r0, r1])
    best = max(merged, key=lambda r: r[1] - r[0])
    return best[0], best[1], w


def _sample_colour(image, factor, path, radius):
    """Median photo colour (C,) over the core of a band (:data:`COLOUR_CORE`, :data:`COLOUR_CORE_RADII`)."""
    n = len(path)
    part = path[int(COLOUR_CORE[0] * n): max(int(COLOUR_CORE[0] * n) + 1, int(COLOUR_CORE[1] * n))]
    tan = _tangents(part, max(MIN_TANGENT_WINDOW, int(round(radius))))
    nrm = np.column_stack([-tan[:, 1], tan[:, 0]])
    u = np.linspace(-COLOUR_CORE_RADII, COLOUR_CORE_RADII, COLOUR_SAMPLES_ACROSS) * radius
    pts = (part[:, None, :] + u[None, :, None] * nrm[:, None, :]).reshape(-1, 2)
    full = (pts + 0.5) * factor - 0.5
    vals = remap_points(image, full[:, 0], full[:, 1])
    return np.nanmedian(vals, axis=0).astype(np.float32)


def _colour_mask(backdrop, fg, colour, path, radius):
    """The foreground of the tube's colour that holds the band (coarse, holes filled)."""
    lab = to_lab(backdrop.coarse)
    ref = to_lab(np.asarray(colour, np.float32).reshape(1, 1, -1))[0, 0]
    d_tube = np.sqrt(np.sum((lab - ref) ** 2, axis=2))
    core = np.rint(path[len(path) // 4: max(len(path) // 4 + 1, 3 * len(path) // 4)]).astype(int)
    d_bg = float(np.median(backdrop.distance[core[:, 0], core[:, 1]]))
    # the tube's own colour spread (shading toward the silhouette, a highlight) stays well inside this,
    # jaws and platforms that merely differ from the backdrop do not
    tol = max(TUBE_COLOUR_MIN_DE, TUBE_COLOUR_TOL * d_bg)
    m = (fg & (d_tube < tol)).astype(np.uint8)
    # close gaps narrower than a fraction of the radius (a glossy tube's highlight line), then open
    kc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * max(1, int(radius / HIGHLIGHT_GAP_DIVISOR)) + 1,) * 2)
    m = cv2.morphologyEx(cv2.morphologyEx(m, cv2.MORPH_CLOSE, kc), cv2.MORPH_OPEN,
                         np.ones((COLOUR_OPEN_PX,) * 2, np.uint8))
    n, labels = cv2.connectedComponents(m, connectivity=8)
    hit = labels[core[:, 0], core[:, 1]]
    hit = hit[hit > 0]
    if hit.size == 0:
        return fg
    return _fill_holes(labels == np.bincount(hit).argmax())


def _near_border(points, radius, shape, margin):
    h, w = shape
    d = np.minimum.reduce([points[:, 0], points[:, 1], h - 1 - points[:, 0], w - 1 - points[:, 1]])
    return d <= margin * radius + BORDER_MARGIN_PX


def _candidate(image, backdrop, fg, path, radius):
    """Refine one skeleton band by the tube's colour and its width profile; None if it is not a band."""
    colour = _sample_colour(image, backdrop.factor, path, radius)
    mask = _colour_mask(backdrop, fg, colour, path, radius)
    bands = _skeleton_bands(mask) if mask is not fg else [(path, radius)]
    if not bands:
        return None
    # the band of this object that runs along the original path (the object may hold two tubes, or a tube
    # and a ruler of its colour)
    tree = cKDTree(path)

    def along(b):
        d, _ = tree.query(b[0])
        return float(np.mean(d <= max(radius, ALONG_MIN_PX))), len(b[0])

    path2, r2 = max(bands, key=along)
    i0, i1, widths = _good_run(path2, mask, r2)
    if i1 - i0 < MIN_RUN_POINTS:
        return None
    seg = path2[i0:i1]
    length = float(np.sum(np.hypot(*np.diff(seg, axis=0).T))) + 2 * r2
    if length < MIN_ELONGATION * 2 * r2:
        return None
    n = len(path2)
    # an end merges when the band goes on past it, wider (not when it simply ends at a face)
    merged = (i0 > 0 and np.any(np.isfinite(widths[:i0])), i1 < n and np.any(np.isfinite(widths[i1:])))
    ends = np.array([seg[0], seg[-1]])
    # an end whose own face would lie off the image is cut off; one within a width of the border may be
    cut = tuple(bool(v) for v in _near_border(ends, r2, mask.shape, margin=CUT_MARGIN_RADII))
    near = tuple(bool(v) for v in _near_border(ends, r2, mask.shape, margin=NEAR_MARGIN_RADII))
    wi = widths[i0:i1]
    radius = float(np.median(wi[np.isfinite(wi)]) / 2) if np.isfinite(wi).any() else r2
    return _Candidate(seg, radius, length, mask, colour, cut, merged, near)


def _same(a: _Candidate, b: _Candidate) -> bool:
    """Two candidates are one object when most of the shorter path lies within a radius of the other."""
    short, long_ = (a, b) if len(a.path) <= len(b.path) else (b, a)
    d, _ = cKDTree(long_.path).query(short.path)
    return bool(np.mean(d <= max(short.radius, long_.radius)) > SAME_OBJECT_SHARE)


def _join(cands: list) -> list:
    """Join candidates that are pieces of one band: the same width, end to end, facing each other across a
    short gap (where the tube crosses something of its own colour that cuts its skeleton, or where an
    empty-rig photo shows that thing too and the difference drops the tube's pixels over it)."""
    cands = list(cands)
    joined = True
    while joined and len(cands) > 1:
        joined = False
        for a in range(len(cands)):
            for b in range(a + 1, len(cands)):
                c = _joined(cands[a], cands[b])
                if c is not None:
                    cands = [x for i, x in enumerate(cands) if i not in (a, b)] + [c]
                    joined = True
                    break
            if joined:
                break
    return cands


def _joined(p: _Candidate, q: _Candidate):
    """p and q as one candidate, or None when they are not end-to-end pieces of one band."""
    if abs(p.radius / q.radius - 1) > JOIN_RADIUS_TOL:
        return None
    r = max(p.radius, q.radius)
    cos = np.cos(JOIN_ANGLE_RAD)
    best = None
    for pa in (p, p.reversed()):  # pa ends where it would join
        for qa in (q, q.reversed()):  # qa starts there
            gap = qa.path[0] - pa.path[-1]
            dist = float(np.linalg.norm(gap))
            if dist > (MAX_CROSSING + JOIN_SLACK_WIDTHS) * 2 * r:
                continue
            tp = _tangents(pa.path[-int(min(len(pa.path), END_CHORD_RADII * r)):], max(MIN_TANGENT_WINDOW, int(r)))[-1]
            tq = _tangents(qa.path[: int(min(len(qa.path), END_CHORD_RADII * r))], max(MIN_TANGENT_WINDOW, int(r)))[0]
            u = gap / max(dist, 1e-9)
            if tp @ tq > cos and (dist < r or (tp @ u > cos and tq @ u > cos)):
                if best is None or dist < best[0]:
                    best = (dist, pa, qa)
    if best is None:
        return None
    _, pa, qa = best
    path = np.vstack([pa.path, qa.path])
    length = float(np.sum(np.hypot(*np.diff(path, axis=0).T))) + 2 * r
    return _Candidate(path, 0.5 * (p.radius + q.radius), length, p.mask | q.mask, 0.5 * (p.colour + q.colour),
                      (pa.cut_ends[0], qa.cut_ends[1]), (pa.merged_ends[0], qa.merged_ends[1]),
                      (pa.near_border[0], qa.near_border[1]))


def _held(c: _Candidate, fg: np.ndarray) -> bool:
    """The candidate's clamp end runs into, or between, something else that stands out from the backdrop
    (block jaws, pinch jaws above and below it)."""
    if c.merged_ends[0]:
        return True
    r = c.radius
    tan = _tangents(c.path[: int(min(len(c.path), END_CHORD_RADII * r))], max(MIN_TANGENT_WINDOW, int(r)))[0]
    h, w = fg.shape
    rr, cc = np.mgrid[0:h, 0:w]
    d = np.stack([rr - c.path[0, 0], cc - c.path[0, 1]], axis=-1)
    along = d @ tan  # negative: beyond the clamp end
    across = d @ np.array([-tan[1], tan[0]])
    near = (along > -HELD_BEHIND_RADII * r) & (along < HELD_AHEAD_RADII * r) & (np.abs(across) < HELD_ACROSS_RADII * r)
    # the band's own body: within a little more than its radius of its path (jaws of the tube's colour
    # belong to its colour mask, not to its body)
    path_img = np.zeros(fg.shape, np.uint8)
    cv2.polylines(path_img, [np.round(c.path[:, ::-1]).astype(np.int32)], False, 1, thickness=1)
    body = cv2.distanceTransform(1 - path_img, cv2.DIST_L2, 3) <= BODY_RADII * r
    other = fg & ~body & near
    return bool(other.sum() > HELD_MIN_SHARE * near.sum())


def _clamp_key(clamp):
    return {"left": lambda p: p[1], "right": lambda p: -p[1], "top": lambda p: p[0], "bottom": lambda p: -p[0]}[clamp]


def find_band(image: np.ndarray, backdrop: Backdrop, *, clamp: str = "left", diameter_px: float | None = None,
              clamp_point_px: np.ndarray | None = None) -> Band:
    """Find the tube: the band of constant width, ordered from the clamp end.

    Parameters
    ----------
    image : (H, W, C) float32
        The photo (:func:`vision.image.to_float`).
    backdrop : Backdrop
    clamp : {"left", "right", "top", "bottom"}
        Image side the clamp is on.
    diameter_px : float, px, optional
        Expected tube width: picks the tube among several bands (a ruler, a second tube).
    clamp_point_px : (2,) float, px, optional
        Where the clamp is in the photo (from a calibration's reference): picks the band that starts there.

    Raises
    ------
    NoTubeError
        Nothing differs from the backdrop, or nothing of it is a band.
    MultipleObjectsError
        Two comparable bands with both ends in view and nothing to choose between them.
    CutOffError, TipCutOffError
        The only band runs off the image at its clamp end, or at its tip.
    """
    if clamp not in CLAMP_SIDES:
        raise ValueError(f"clamp must be one of {CLAMP_SIDES}, got {clamp!r}")
    fg = foreground(backdrop)
    if not fg.any():
        raise NoTubeError("nothing stands out from the backdrop; is the tube in view and lit? (a tube of the "
                          "backdrop's colour cannot be seen: use a backdrop that contrasts with it)")
    raw = _skeleton_bands(fg)
    if not raw:
        raise NoTubeError("no tube in view: what stands out from the backdrop is a block, not a tube (no long "
                          "band of constant width)")
    cands = []
    # the longest few bands wide enough to be a tube (a mat's printed lines are long but thin)
    raw = [b for b in raw if 2 * b[1] * backdrop.factor >= MIN_WIDTH_PX][:MAX_CANDIDATES]
    for path, radius in raw:
        c = _candidate(image, backdrop, fg, path, radius)
        # a band narrower than a few pixels is a printed line or a cable, not a measurable tube; and one
        # object can come back from two radius peaks: keep its longer copy
        if c is None or 2 * c.radius * backdrop.factor < MIN_WIDTH_PX or any(_same(c, o) for o in cands):
            continue
        cands.append(c)
    if not cands:
        raise NoTubeError("no tube in view: what stands out from the backdrop is a block, not a tube (no long "
                          "band of constant width)")
    cands = _join(cands)
    key = _clamp_key(clamp)
    oriented = []
    for c in cands:
        oriented.append(c.reversed() if key(c.path[-1]) < key(c.path[0]) else c)
    f = backdrop.factor
    longest = max(c.length for c in oriented)
    # a band may run off the image at its clamp end (pinch jaws whose back is out of frame: the face where
    # it leaves them is still in view), never at its tip
    whole = [c for c in oriented if not c.cut_ends[1] and c.length >= MIN_SHARE_OF_LONGEST * longest]
    if diameter_px is not None and whole:
        fits = [c for c in whole if abs(2 * c.radius * f / diameter_px - 1) <= DIAMETER_MATCH]
        whole = fits or whole
    if clamp_point_px is not None and whole:
        cp = (np.asarray(clamp_point_px, float) + 0.5) / f - 0.5
        near = [c for c in whole if np.linalg.norm(c.path[0] - cp) <= CLAMP_POINT_RADII * c.radius + CLAMP_POINT_PX]
        whole = near or whole
    if not whole:
        c = max(oriented, key=lambda c: c.length)
        if c.cut_ends[1]:
            raise TipCutOffError("the tube's tip runs off the image border (no end face in view); frame the whole "
                                 "tube, tip and platform included")
        raise CutOffError("the clamp end runs off the image border (neither the vise jaws' face nor the tube's end "
                          f"is in view); frame the clamp, or check --clamp {clamp} is right")
    whole.sort(key=lambda c: -c.length)
    # the tube is held: its clamp end meets the jaws (a spare tube, a cable or the sensor's plate lying in
    # view is not); a band held by nothing (jaws of the backdrop's colour) must at least span the view
    held = [c for c in whole if _held(c, fg)]
    if held:
        whole = held
    else:
        extent = fg.shape[1] if clamp in ("left", "right") else fg.shape[0]
        if whole[0].length < UNHELD_MIN_SPAN * extent:
            c = whole[0]
            raise NoTubeError(f"no tube held in the vise: the longest band in view, {c.length * f:.0f} px long and "
                              f"{2 * c.radius * f:.0f} px wide, meets no jaws at its clamp end (the sensor's "
                              "plate, a tool?); frame the tube with the vise, or check --clamp is right")
    best = whole[0]
    if len(whole) > 1 and whole[1].length >= AMBIGUOUS_LENGTH * best.length:
        other = whole[1]
        raise MultipleObjectsError(
            f"found {len(whole)} tube-like bands ({best.length * f:.0f} x {2 * best.radius * f:.0f} px and "
            f"{other.length * f:.0f} x {2 * other.radius * f:.0f} px); photograph one tube at a time, move rulers "
            "and other long things out of view, or say which one: the expected diameter (--diameter), a "
            "calibration with a reference photo, or an empty-rig photo (--background)")
    log.debug("tube band: %d points, radius %.1f px, colour %s", len(best.path), best.radius * f, best.colour)
    return Band(path_px=(best.path + 0.5) * f - 0.5, radius_px=best.radius * f, colour=best.colour,
                mask=best.mask, factor=f, ends_at_border=best.near_border,
                clamp_merged=bool(best.merged_ends[0]), tip_merged=bool(best.merged_ends[1]))


def smooth_path(points: np.ndarray, *, spacing_px: float, window_px: float) -> np.ndarray:
    """Resample an ordered polyline at even arc length and smooth it with a Gaussian of ``window_px``.

    Returns (M, 2) float, px.
    """
    seg = np.hypot(*np.diff(points, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(MIN_PATH_POINTS, int(s[-1] / spacing_px) + 1)
    si = np.linspace(0, s[-1], n)
    p = np.column_stack([np.interp(si, s, points[:, 0]), np.interp(si, s, points[:, 1])])
    sigma = window_px / spacing_px
    if sigma > MIN_SMOOTH_SIGMA and n > MIN_SMOOTH_POINTS:
        k = int(GAUSS_TRUNCATE_SIGMAS * sigma)
        x = np.arange(-k, k + 1)
        g = np.exp(-0.5 * (x / sigma) ** 2)
        g /= g.sum()
        # pad by reflecting through the end points so the ends do not shrink inward
        pad = np.vstack([2 * p[0] - p[k:0:-1], p, 2 * p[-1] - p[-2:-k - 2:-1]])
        p = np.column_stack([np.convolve(pad[:, 0], g, "valid"), np.convolve(pad[:, 1], g, "valid")])
    return p
