"""Find the tube in a gray photo and order a coarse curve along it, clamp end first.

The pixel skeleton is used only to find and order the curve (it stops short of the ends and grows spurs
at corners); everything metric is refined to sub-pixel later in :mod:`vision.edges`.
Pixel coordinates are (row, col).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from skimage.morphology import skeletonize

from vision.errors import MultipleObjectsError, NoTubeError

CLAMP_SIDES = ("left", "right", "top", "bottom")


@dataclass(frozen=True)
class TubeMask:
    """The segmented tube.

    Attributes
    ----------
    mask : (H, W) bool
        Pixels of the tube (other objects removed).
    gray : (H, W) float32
        The photo with the tube dark (inverted if the tube was brighter than the background).
    background_level, tube_level : float
        Gray levels (fraction of full scale) of the plain background and the tube's darkest part.
    width_px : float, px
        Estimated tube width.
    touches_border : bool
    """

    mask: np.ndarray
    gray: np.ndarray
    background_level: float
    tube_level: float
    width_px: float
    touches_border: bool


def segment_tube(gray: np.ndarray, *, min_contrast: float = 0.08) -> TubeMask:
    """Separate the tube from the background, the jaws and the platform.

    The background level is the median of the image border; the tube is the object that deviates most
    from it (dark on light, or light on dark, which is inverted here).  The threshold lies halfway between
    background and tube, so mid-gray fixtures (vise jaws, sensor platform) fall outside the tube.

    Raises
    ------
    NoTubeError
        Nothing stands out from the background by ``min_contrast`` (fraction of full scale).
    MultipleObjectsError
        Two or more objects of comparable size.
    """
    h, w = gray.shape
    b = max(2, min(h, w) // 50)
    border = np.concatenate([gray[:b].ravel(), gray[-b:].ravel(), gray[:, :b].ravel(), gray[:, -b:].ravel()])
    bg = float(np.median(border))
    small = cv2.medianBlur(gray[::2, ::2].copy(), 3)
    lo, hi = np.percentile(small, [0.3, 99.7])
    if hi - bg > bg - lo:  # a bright tube on a dark background: invert, so the tube is dark below
        gray = 1.0 - gray
        bg, lo = 1.0 - bg, 1.0 - hi
    contrast = bg - lo
    if contrast < min_contrast:
        raise NoTubeError(f"no object stands out from the background (contrast {100 * contrast:.1f} % of full "
                          "scale); is the tube in view and lit against a plain background?")
    thr = 0.5 * (bg + lo)
    raw = (gray < thr).astype(np.uint8)
    raw = cv2.morphologyEx(raw, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(raw, connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA]
    min_area = max(100, int(2e-4 * h * w))
    big = np.flatnonzero(areas >= min_area)
    if big.size == 0:
        raise NoTubeError("no tube-sized dark object in the photo (only specks); is the tube in view?")
    order = big[np.argsort(areas[big])[::-1]]
    main = order[0]
    if order.size > 1 and areas[order[1]] >= 0.25 * areas[main]:
        sizes = ", ".join(f"{areas[i]} px" for i in order[:4])
        raise MultipleObjectsError(f"found {order.size} tube-sized objects ({sizes}); photograph one tube at a "
                                   "time against a plain background, with nothing else of its darkness in view")
    mask = labels == main + 1
    mask = _fill_holes(mask)
    dist = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 5)
    width = 2.0 * float(np.percentile(dist[dist > 0], 99.5))
    touches = bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
    if width < 4.0:
        raise NoTubeError(f"the dark object is only {width:.1f} px wide; move the camera closer or use a longer lens")
    return TubeMask(mask, gray, bg, float(lo), width, touches)


def _fill_holes(mask):
    inv = (~mask).astype(np.uint8)
    n, labels = cv2.connectedComponents(inv, connectivity=4)
    keep = np.zeros(n, bool)
    edge = np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])
    keep[np.unique(edge)] = True
    return mask | ~keep[labels]


def ordered_skeleton(mask: np.ndarray, *, width_px: float, clamp: str = "left") -> np.ndarray:
    """The longest path through the mask's skeleton, ordered from the clamp end.

    Parameters
    ----------
    mask : (H, W) bool
    width_px : float, px
        Tube width; the mask is downsampled so the tube is about 16 px wide (speed), which also prunes
        small spurs.
    clamp : {"left", "right", "top", "bottom"}
        Image side the clamp is on.

    Returns
    -------
    (N, 2) float, px
        Skeleton path points [row, col] in full-resolution pixels, clamp end first.
    """
    if clamp not in CLAMP_SIDES:
        raise ValueError(f"clamp must be one of {CLAMP_SIDES}, got {clamp!r}")
    f = max(1, int(width_px // 16))
    if f > 1:
        h, w = mask.shape
        hs, ws = h // f, w // f
        small = cv2.resize(mask[: hs * f, : ws * f].astype(np.float32), (ws, hs), interpolation=cv2.INTER_AREA) > 0.5
    else:
        small = mask
    sk = skeletonize(small)
    rr, cc = np.nonzero(sk)
    if rr.size < 3:
        raise NoTubeError("the object has no length (a blob, not a tube)")
    index = -np.ones(sk.shape, np.int64)
    index[rr, cc] = np.arange(rr.size)
    rows, cols, wts = [], [], []
    hh, ww = sk.shape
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
    g = coo_matrix((np.concatenate(wts), (i, j)), shape=(rr.size, rr.size)).tocsr()
    _, comp = connected_components(g, directed=False)
    biggest = np.bincount(comp).argmax()
    start = int(np.flatnonzero(comp == biggest)[0])
    d0 = dijkstra(g, directed=False, indices=start)
    a = int(np.nanargmax(np.where(np.isfinite(d0), d0, -1)))
    da, pred = dijkstra(g, directed=False, indices=a, return_predecessors=True)
    b = int(np.nanargmax(np.where(np.isfinite(da), da, -1)))
    path = [b]
    while path[-1] != a:
        path.append(int(pred[path[-1]]))
    pts = np.column_stack([rr[path], cc[path]]).astype(float)
    pts = (pts + 0.5) * f - 0.5
    first, last = pts[0], pts[-1]
    key = {"left": lambda p: p[1], "right": lambda p: -p[1], "top": lambda p: p[0], "bottom": lambda p: -p[0]}[clamp]
    if key(last) < key(first):
        pts = pts[::-1]
    return pts


def smooth_path(points: np.ndarray, *, spacing_px: float, window_px: float) -> np.ndarray:
    """Resample an ordered polyline at even arc length and smooth it with a Gaussian of ``window_px``.

    Returns (M, 2) float, px.
    """
    seg = np.hypot(*np.diff(points, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(4, int(s[-1] / spacing_px) + 1)
    si = np.linspace(0, s[-1], n)
    p = np.column_stack([np.interp(si, s, points[:, 0]), np.interp(si, s, points[:, 1])])
    sigma = window_px / spacing_px
    if sigma > 0.5 and n > 8:
        k = int(3 * sigma)
        x = np.arange(-k, k + 1)
        g = np.exp(-0.5 * (x / sigma) ** 2)
        g /= g.sum()
        # pad by reflecting through the end points so the ends do not shrink inward
        pad = np.vstack([2 * p[0] - p[k:0:-1], p, 2 * p[-1] - p[-2:-k - 2:-1]])
        p = np.column_stack([np.convolve(pad[:, 0], g, "valid"), np.convolve(pad[:, 1], g, "valid")])
    return p
