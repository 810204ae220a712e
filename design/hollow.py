"""Non-uniform hollowing of a closed mesh by a shifted distance field (paper section 5.3, done robustly).

The wall of the hollowed part is the set of points p inside the mesh with d_s(p) >= 0, where

    d_s(p) = d(p) + t(q(p)),

d the signed distance to the outer surface (negative inside, as everywhere in bendlab), q(p) the closest
surface point and t(q) the wall thickness there, interpolated barycentrically from the per-vertex field.
(The paper writes d_s = d - t with d positive inside; this is the same surface.)  The inner surface is the
zero set of d_s, which lies where d is in [-t_max, -t_min].

How it stays fast and exact:

1. **Coarse-to-fine band.**  Blocks of 16, 4, 2 grid nodes and then single nodes are tested with the exact
   signed distance at their centre.  d is 1-Lipschitz, so a block of half-diagonal r whose centre value c has
   [c - r, c + r] clear of [-t_max - delta, -t_min + delta] (delta = half a cell diagonal) cannot hold a
   sign change of d_s, and its sign is known for every node in it; near the wall the global range is
   replaced by the range of t over the surface close by, so a varying field gets a band as thin as its
   local variation.  Only the cells around the remaining nodes are ever touched.  Distances come from one
   AABB tree built once (libigl answers each batch on all cores), with pseudonormal signs computed here;
   blocks under a block that lies wholly inside need no sign test, and a block that its parent's closest
   surface point already proves positive needs no query at all.
2. **Sparse marching cubes** (``igl.marching_cubes`` with explicit cube corners) over those cells only; its
   edge map E2V gives each output vertex's grid edge, so no edge is ever guessed from coordinates.
3. **Bracketing root-finding** (Illinois regula falsi, a bisection-safe false position) of the exact d_s on
   each vertex's edge, to a fraction of a cell, instead of linear interpolation of node values.
4. The outer surface plus the inner surface (oriented to face the void) form one closed mesh; the result is
   checked (watertight, exact self-intersections, achieved wall against the target field).

How the checks stay exact and cheap (:func:`_check`); they give the verdicts and pair counts of the
whole-mesh tests (trimesh's watertightness, libigl's self-intersections) at a fraction of their cost:

* Watertightness, winding and components from one sort of integer edge keys (:func:`design.meshio.edge_table`).
* Self-intersections by cells (:func:`_pairs_by_cells`).  Every inner vertex lies inside its own grid edge
  (exact float comparisons against the grid's node coordinates), so every inner triangle lies in the closed
  box of one grid cell.  Triangles in cells that share no point cannot meet; in cells that share a grid edge
  or corner, only in a common vertex; in cells that share a grid face, only in that face, where each one's
  trace is its edge lying there (a chord of the square) or a vertex, and two chords with four distinct ends
  cross exactly when both join opposite sides.  Triangles of one cell are settled by a plane that separates
  them with a margin (one's plane, or for nearly coplanar ones a plane through an edge square to it), else
  by libigl's test on them; the outer surface by libigl's test (remembered from loading the same mesh);
  outer against inner only for inner triangles not proven inside by a vertex deeper than their cell's
  diagonal (d is 1-Lipschitz).  A result not laid out this way (edited after hollowing, another grid, an
  edge in three faces or used twice one way) gets libigl's test over the whole mesh, as before.
* The thinnest wall over every inner vertex: ``hollow`` knows d there exactly from the root-finding (each
  vertex is the last point evaluated), :func:`check_hollow` computes it again.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import igl
import numpy as np
import trimesh

from design.meshio import cross, edge_table, self_intersection_pairs, volume as _volume
from design.tolerances import DEGENERATE_AREA_REL, NORM_FLOOR, ZERO_NUDGE_REL

log = logging.getLogger(__name__)

_SQRT3 = float(np.sqrt(3.0))
_KEPT, _NEG, _POS = 2, -1, 1  # band states of a block or node: d_s may change sign in it / all < 0 / all > 0

#: Fewest grid nodes along the longest side: a coarser grid cannot hold two walls of the default two cells
#: and a void between them.
MIN_GRID = 8
#: Block edges (in grid nodes) of the coarse-to-fine band, coarsest first; a level is used only when it is
#: under half the grid, and single nodes always come last.  Each level refines its kept blocks by 4 or 2.
_BLOCK_SIZES = (16, 4, 2)
#: Largest block edge whose band uses the local thickness range (:func:`_local_thickness_range`); coarser
#: blocks, far from the wall, use the global range.
_LOCAL_MAX_BLOCK = 4
#: A barycentric coordinate under this counts as zero: the closest point then lies on an edge (one zero) or
#: a corner (two), whose pseudonormal gives the sign; libigl's closest points on an edge carry coordinates
#: of rounding size, not exact zeros.
_BARY_FEATURE_TOL = 1e-7
#: With walls thicker than this many cells every point of a sign-change edge lies inside the mesh, so d_s
#: on the edges needs no sign test; the extra 1 % covers rounding of the node positions.
_INSIDE_EDGE_WALL_CELLS = 1.01
#: Edge roots are kept this fraction of an edge off the grid nodes: where the surface passes (almost)
#: through a node, the roots on its incident edges would otherwise give triangles of near-zero area.
_NODE_CLEARANCE = 1e-3
#: Cap on the Illinois iterations per edge; false position converges superlinearly (order about 1.44),
#: so a one-cell bracket reaches the default 1e-2-cell tolerance long before it.
_ROOT_MAX_ITER = 40
#: Band candidates classified per batch: bounds the temporaries (centres, closest points, barycentric
#: coordinates) to a few tens of MB at any grid, instead of a few hundred bytes per band node at once.
_BAND_CHUNK = 1 << 18
#: Relative margin on an upper bound |c - q| >= |d(c)| computed in floating point (a few ulps would do).
_BOUND_MARGIN_REL = 1e-9
#: An inner triangle is proven clear of the outer surface when one of its vertices lies deeper than the
#: triangle's longest edge (d is 1-Lipschitz); this relative margin covers the rounding of both.
_CLEAR_MARGIN_REL = 1e-6
#: The cell test of self-intersections takes only well-conditioned shells: vertices at least this many cells
#: off the grid nodes (hollow keeps them ``_NODE_CLEARANCE`` off), and it settles a pair of one cell itself
#: only when the one's plane clears the other's corners by this many cells (far above rounding and libigl's
#: tolerances); closer calls go to libigl's test, so both give the same verdicts.
_CELL_TEST_MARGIN = 1e-6


class HollowError(ValueError):
    """The requested hollowing cannot be made as asked (message says why and what to do)."""


@dataclass(frozen=True)
class HollowResult:
    """Result of :func:`hollow`.

    Attributes
    ----------
    mesh : trimesh.Trimesh
        Outer surface plus inward-facing inner surface(s), one closed mesh, mm.
    inner : trimesh.Trimesh
        The inner surface alone (normals into the void; negative volume), mm.
    report : dict
        Checks and timings (JSON-ready): ``watertight``, ``self_intersections``, ``volume_material_mm3``,
        ``wall_error`` (median/p95/max in mm and grid cells), ``thin_wall``, ``timings_s`` per stage, grid.

    A result pickles as its arrays and report (for process pools and Dask workers): the inner shell, the
    tail of the mesh, is not sent twice, and trimesh's caches are not sent at all.
    """

    mesh: trimesh.Trimesh
    inner: trimesh.Trimesh
    report: dict = field(default_factory=dict)

    def __reduce__(self):
        # Sent back from process pools and Dask workers: only the arrays and the report travel (trimesh would
        # pickle its caches too), faces as int32 where they fit, and the inner shell as the tail of the
        # result mesh when it is one (as hollow makes it), instead of a second copy.
        V, F = np.asarray(self.mesh.vertices), np.asarray(self.mesh.faces)
        Vi, Fi = np.asarray(self.inner.vertices), np.asarray(self.inner.faces)
        nv, nf = len(V) - len(Vi), len(F) - len(Fi)
        tail = (nv >= 0 and nf >= 0 and np.array_equal(V[nv:], Vi)
                and np.array_equal(F[nf:], Fi + nv))
        inner = (nv, nf) if tail else (Vi, _compact_faces(Fi))
        return _rebuild_result, (V, _compact_faces(F), inner, self.report)


def _compact_faces(F):
    F = np.asarray(F)
    return F.astype(np.int32) if len(F) and F.max() < 2**31 - 1 else F


def _rebuild_result(V, F, inner, report):
    F = np.asarray(F, dtype=np.int64)
    if isinstance(inner, tuple) and len(inner) == 2 and np.ndim(inner[0]) == 0:
        nv, nf = inner
        Vi, Fi = V[nv:].copy(), F[nf:] - nv
    else:
        Vi, Fi = inner[0], np.asarray(inner[1], dtype=np.int64)
    return HollowResult(mesh=trimesh.Trimesh(V, F, process=False), inner=trimesh.Trimesh(Vi, Fi, process=False),
                        report=report)


class WallSurface:
    """A closed outer surface with its wall-thickness field: exact d and d_s queries, mm.

    d is the signed distance to the surface (negative inside), d_s = d + t(q) the shifted distance whose
    zero set is the inner surface of the wall (see the module docstring).  One AABB tree is built once;
    signs come from pseudonormals (angle-weighted at corners, face pairs at edges).

    Parameters
    ----------
    vertices : (V, 3) float, mm
    faces : (F, 3) int
        Closed, consistently oriented (outward normals).
    thickness : (V,) float, mm
        Wall thickness at each vertex.

    Attributes
    ----------
    V : (V, 3) float, mm
    F : (F, 3) int64
    t : (V,) float, mm
    uniform_mm : float or None
        The wall when it is the same at every vertex (then t(q) needs no barycentric interpolation).
    n_queries : int
        Distance queries answered so far (points).

    Examples
    --------
    >>> import trimesh
    >>> box = trimesh.creation.box(extents=(2, 2, 2))
    >>> surf = WallSurface(box.vertices, box.faces, np.full(len(box.vertices), 0.5))
    >>> d, ds = surf.shifted([[0, 0, 0], [0, 0, 0.75]])
    >>> d.tolist(), ds.tolist()
    ([-1.0, -0.25], [-0.5, 0.25])
    """

    def __init__(self, vertices, faces, thickness):
        self.V = np.ascontiguousarray(vertices, dtype=float)
        self.F = np.ascontiguousarray(faces, dtype=np.int64)
        self.t = np.ascontiguousarray(thickness, dtype=float)
        self.uniform_mm = float(self.t[0]) if len(self.t) and np.all(self.t == self.t[0]) else None
        self.n_queries = 0
        self._tree = igl.AABB()
        self._tree.init(self.V, self.F)

        # pseudonormals (Baerentzen & Aanaes): face, angle-weighted vertex, and edge (sum of the two faces)
        fn = cross(self.V[self.F[:, 1]] - self.V[self.F[:, 0]], self.V[self.F[:, 2]] - self.V[self.F[:, 0]])
        self._fn = fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), NORM_FLOOR)
        self._vn = igl.per_vertex_normals(self.V, self.F, igl.PER_VERTEX_NORMALS_WEIGHTING_TYPE_ANGLE, self._fn)
        tt = np.asarray(igl.triangle_triangle_adjacency(self.F)[0])
        # igl's edge j of a face runs from corner j to j+1; store it by the opposite corner (j + 2) % 3
        en = self._fn[:, None, :] + self._fn[np.where(tt >= 0, tt, np.arange(len(self.F))[:, None])]
        self._en = en[:, [1, 2, 0], :]

    def _closest(self, points):
        """Squared distance, closest face and point of (N, 3) points.

        libigl answers a batch on all cores itself (its parallel_for), so batches are not split over threads
        here.  Its cost depends on the order of the points: near ones one after another reuse the same tree
        nodes (a shuffled batch takes two to three times as long), so callers pass them in grid order.
        """
        return self._tree.squared_distance(self.V, self.F, points)

    def distance(self, points, *, signed_from_mm=0.0):
        """Signed distance (negative inside), closest face and closest point, mm, for (N, 3) points.

        Parameters
        ----------
        points : (N, 3) float, mm
        signed_from_mm : float, mm
            The sign is found only where |d| is at least this; nearer points get -|d| (for callers that
            decide those by |d| alone).

        Returns
        -------
        d_mm : (N,) float, mm
        face : (N,) int64
        closest_mm : (N, 3) float, mm
        """
        points = np.ascontiguousarray(points, dtype=float)
        self.n_queries += len(points)
        if len(points) == 0:
            return np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3))
        sq, i, c = self._closest(points)
        d = -np.sqrt(sq)
        far = np.flatnonzero(-d >= signed_from_mm) if signed_from_mm > 0 else slice(None)
        d[far] *= -self._signs(points[far], i[far], c[far])
        return d, i, c

    def _signs(self, points, i, c):
        """-1 inside, +1 outside, (N,), from the pseudonormal at the closest points c (N, 3) on faces i."""
        tri = self.V[self.F[i]]
        bary = _barycentric(c, tri[:, 0], tri[:, 1], tri[:, 2])
        # feature of the closest point: face interior, an edge (one zero coordinate) or a corner (two)
        zero = bary < _BARY_FEATURE_TOL
        nz = zero.sum(axis=1)
        n = self._fn[i].copy()
        e = nz == 1
        if e.any():
            n[e] = self._en[i[e], np.argmax(zero[e], axis=1)]
        v = nz >= 2
        if v.any():
            n[v] = self._vn[self.F[i[v], np.argmax(bary[v], axis=1)]]
        return np.where(np.einsum("ij,ij->i", points - c, n) < 0, -1.0, 1.0)

    def inside_distance(self, points):
        """Signed distance of points known to lie inside (so d = -|d|), without the sign test; as
        :meth:`distance`."""
        points = np.ascontiguousarray(points, dtype=float)
        self.n_queries += len(points)
        if len(points) == 0:
            return np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3))
        sq, i, c = self._closest(points)
        return -np.sqrt(sq), i, c

    def shifted_inside(self, points):
        """d_s, (N,) float, mm, at (N, 3) points known to lie inside."""
        d, i, c = self.inside_distance(points)
        return d + self.thickness_at(i, c)

    def thickness_at(self, faces, closest):
        """t(q), (N,) float, mm, interpolated barycentrically at points ``closest`` (N, 3) on ``faces`` (N,)."""
        if self.uniform_mm is not None:
            return np.full(len(faces), self.uniform_mm)
        tri = self.V[self.F[faces]]
        bary = _barycentric(closest, tri[:, 0], tri[:, 1], tri[:, 2])
        return np.einsum("ij,ij->i", bary, self.t[self.F[faces]])

    def shifted(self, points):
        """(d, d_s), each (N,) float, mm, at (N, 3) points."""
        d, i, c = self.distance(points)
        return d, d + self.thickness_at(i, c)


def _barycentric(p, a, b, c):
    v0, v1, v2 = b - a, c - a, p - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) > 0, den, 1.0)  # degenerate faces are refused upstream; guard anyway
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    bary = np.stack([1.0 - v - w, v, w], axis=1)
    return np.clip(bary, 0.0, 1.0) / np.clip(bary, 0.0, 1.0).sum(axis=1, keepdims=True)


def _local_thickness_range(surf, lo_corner, h, t_max, delta):
    """A function giving, at points, bounds (tl, th) on t(q(p)) for every grid node p of a block there.

    A node p of a block (centre c, half-diagonal r <= r4) that is not decided by the global range has
    |d(p)| <= t_max + delta + 2 r4, so its closest point lies within that of p, and the vertices of the face
    holding it within one more longest edge.  Bounds over all vertices within rho of c (plus margins for
    the neighbouring node of the sign-change argument) are found on a voxel grid of vertex minima and
    maxima, dilated once.  A varying field then gets a band as thin as its local variation, not as wide as
    its global range.
    """
    from scipy import ndimage

    V, t = surf.V, surf.t
    edges = np.linalg.norm(V[surf.F] - V[np.roll(surf.F, 1, axis=1)], axis=2)
    r4 = 0.5 * (_LOCAL_MAX_BLOCK - 1) * _SQRT3 * h
    rho = t_max + delta + 3 * r4 + float(edges.max()) + 2 * h
    g = _LOCAL_MAX_BLOCK * h
    vd = np.ceil((V.max(axis=0) - lo_corner) / g).astype(np.int64) + 1
    vi = np.clip(np.floor((V - lo_corner) / g).astype(np.int64), 0, vd - 1)
    tmin = np.full(tuple(vd), np.inf)
    tmax = np.full(tuple(vd), -np.inf)
    np.minimum.at(tmin, tuple(vi.T), t)
    np.maximum.at(tmax, tuple(vi.T), t)
    size = 2 * (int(np.ceil(rho / g)) + 1) + 1
    tmin = ndimage.minimum_filter(tmin, size=size, mode="constant", cval=np.inf)
    tmax = ndimage.maximum_filter(tmax, size=size, mode="constant", cval=-np.inf)
    t_lo, t_hi = float(t.min()), float(t.max())

    def bounds(points):
        idx = tuple(np.clip(np.floor((points - lo_corner) / g).astype(np.int64), 0, vd - 1).T)
        lo, hi = tmin[idx], tmax[idx]
        ok = np.isfinite(lo) & np.isfinite(hi)
        return np.where(ok, lo, t_lo), np.where(ok, hi, t_hi)

    return bounds


def signed_distance(mesh, points):
    """Exact signed distance to a closed mesh (negative inside), with the closest faces and points.

    One AABB tree, pseudonormal signs (angle-weighted at corners, face pairs at edges), the large batches
    split over threads; signs agree with libigl's pseudonormal and winding-number tests.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Closed, consistently oriented mesh, mm.
    points : (N, 3) float, mm

    Returns
    -------
    d_mm : (N,) float, mm
    face : (N,) int
    closest_mm : (N, 3) float, mm

    Examples
    --------
    >>> import trimesh
    >>> d, _, _ = signed_distance(trimesh.creation.box(extents=(2, 2, 2)), [[0, 0, 0], [0, 0, 3]])
    >>> d.tolist()
    [-1.0, 2.0]
    """
    surf = WallSurface(mesh.vertices, mesh.faces, np.zeros(len(mesh.vertices)))
    return surf.distance(np.asarray(points, dtype=float).reshape(-1, 3))


def wall_surface(mesh, thickness) -> WallSurface:
    """The outer surface of ``mesh`` with its wall field, as :func:`hollow` queries it.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Closed, consistently oriented mesh, mm.
    thickness : float or (V,) array_like, mm
        One wall for all vertices or one per vertex; checked as :func:`hollow` checks it.

    Returns
    -------
    WallSurface
    """
    return WallSurface(mesh.vertices, mesh.faces, _vertex_thickness(mesh, thickness))


def _vertex_thickness(mesh, thickness):
    t = np.asarray(thickness, dtype=float)
    if t.ndim == 0:
        t = np.full(len(mesh.vertices), float(t))
    if t.shape != (len(mesh.vertices),):
        raise HollowError(f"thickness must be a number (mm) or one value per vertex "
                          f"({len(mesh.vertices)}), got shape {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(t <= 0):
        raise HollowError("thickness must be finite and > 0 mm at every vertex "
                          f"(min {np.nanmin(t):.4g} mm); fix the field or the model's range")
    return t


@dataclass(frozen=True)
class _Grid:
    """The regular grid over the mesh's bounding box: node (i, j, k) sits at ``lo_mm + (i, j, k) * cell_mm``."""

    grid: int  # nodes along the longest side
    lo_mm: np.ndarray  # (3,) float, mm: the box's low corner, node (0, 0, 0)
    cell_mm: float  # h, mm
    dims: np.ndarray  # (3,) int64: nodes per axis
    longest_mm: float  # the box's longest side, mm: cell_mm = longest_mm / (grid - 1)


@dataclass(frozen=True)
class _Band:
    """The band of nodes where d_s may change sign, and the coarse blocks decided on the way there."""

    node_ids: np.ndarray  # (K,) int64: linear grid ids (``_lin``) of the nodes tested one by one
    node_ds: np.ndarray  # (K,) float, mm: exact d_s at the kept nodes, NaN at the decided ones
    node_state: np.ndarray  # (K,) int8: _KEPT, _NEG or _POS
    levels: list  # per coarse level: (block edge b, dense int8 state array over the blocks)


@dataclass(frozen=True)
class _Cells:
    """The grid cells whose corners change sign of d_s, over the nodes they use."""

    node_ids: np.ndarray  # (U,) int64: linear grid ids of the nodes used, ascending
    points_mm: np.ndarray  # (U, 3) float, mm: their positions
    values: np.ndarray  # (U,) float, mm: d_s there, exact or a placeholder (+-h) of the known sign
    exact: np.ndarray  # (U,) bool: the value is the exact d_s
    corners: np.ndarray  # (C, 8) int64: each cell's corners (igl's cube order) as indices into the nodes
    band_nodes: int  # nodes tested one by one (the band), for the report


def hollow(mesh, thickness, *, grid=256, min_wall_cells=2.0, thin_wall="refuse", check=True,
           root_tol_cells=1e-2, sample_points=20000, seed=0, progress=None) -> HollowResult:
    """Hollow a closed mesh with a uniform or per-vertex wall thickness.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Closed, consistently oriented, self-intersection-free outer surface (see ``design.meshio``), mm.
    thickness : float or (V,) array_like, mm
        Wall thickness: one value or one per vertex of ``mesh``.
    grid : int
        Grid nodes along the longest side of the bounding box (cell h = longest side / (grid - 1)).
    min_wall_cells : float
        Walls thinner than this many cells cannot be resolved (inner and outer shells could touch).
    thin_wall : {"refuse", "warn"}
        What to do with such walls: raise :class:`HollowError`, or hollow and report them.
    check : bool
        Run the output checks (watertight, exact self-intersections, achieved wall); about a quarter of
        the hollowing's time (``timings_s``: ``checks`` and its ``checks_*`` parts).
    root_tol_cells : float
        The edge root-finding stops when the bracket, or the estimated distance to the root, is under this
        many cells (edges are one cell long).
    sample_points : int
        Random points on the inner surface at which the achieved wall is measured (seeded).
    seed : int
        Seed of those samples.
    progress : callable, optional
        ``progress(stage, fraction)`` after each stage (fraction of the work done, 0-1, by the stages'
        typical share of the time), for a progress bar; it may raise to abandon the work.

    Returns
    -------
    HollowResult

    Examples
    --------
    >>> import trimesh
    >>> box = trimesh.creation.box(extents=(20.0, 20.0, 20.0))
    >>> res = hollow(box, 2.0, grid=48)
    >>> res.report["watertight"], res.report["self_intersections"]
    (True, 0)
    >>> round(res.report["volume_material_mm3"] / (20**3 - 16**3), 2)
    1.0
    """
    if thin_wall not in ("refuse", "warn"):
        raise ValueError(f"thin_wall must be 'refuse' or 'warn', got {thin_wall!r}")
    timings = {}
    tick = progress or (lambda stage, fraction: None)
    tick("setup", 0.0)
    t0 = time.perf_counter()
    surf, g = _setup(mesh, thickness, grid=grid)
    thin_report = _thin_walls(surf, g, min_wall_cells=min_wall_cells, thin_wall=thin_wall)
    timings["setup"] = time.perf_counter() - t0
    tick("band", 0.1)

    t0 = time.perf_counter()
    band = _band(surf, g)
    timings["band"] = time.perf_counter() - t0
    tick("cells", 0.45)

    t0 = time.perf_counter()
    cells = _sign_change_cells(band, g)
    band_nodes = int(len(band.node_ids))
    del band  # the band's arrays are not needed past here (memory at fine grids)
    timings["cells"] = time.perf_counter() - t0
    if len(cells.corners) == 0:
        raise HollowError(f"no room for a hollow: the walls ({surf.t.min():.3g}-{surf.t.max():.3g} mm) fill the "
                          f"whole part at grid {grid}; thin the field or raise --grid")

    tick("marching_cubes", 0.5)
    t0 = time.perf_counter()
    _, faces, e2v = igl.marching_cubes(cells.values, np.ascontiguousarray(cells.points_mm),
                                       np.ascontiguousarray(cells.corners), 0.0)
    n_cells = int(len(cells.corners))
    timings["marching_cubes"] = time.perf_counter() - t0
    tick("roots", 0.55)

    t0 = time.perf_counter()
    verts, depth = _edge_roots(surf, g, cells, e2v, tol_cells=root_tol_cells)
    del cells, e2v
    timings["roots"] = time.perf_counter() - t0
    tick("assemble", 0.6)

    t0 = time.perf_counter()
    result, inner, volumes = _assemble(surf, verts, faces)
    del verts, faces
    inner_edges = edge_table(inner.faces)
    timings["assemble"] = time.perf_counter() - t0

    report = _report(surf, g, band_nodes, n_cells, inner, inner_edges, volumes, thin_report)
    if check:
        tick("checks", 0.62)
        t0 = time.perf_counter()
        report.update(_check(result, inner, surf, g, sample_points, seed, inner_depth_mm=depth,
                             inner_edges=inner_edges, timings=timings))
        timings["checks"] = time.perf_counter() - t0
    timings["total_hollow"] = sum(v for k, v in timings.items() if not k.startswith("checks"))
    report["timings_s"] = timings
    tick("done", 1.0)
    return HollowResult(mesh=result, inner=inner, report=report)


def _setup(mesh, thickness, *, grid):
    """Check the mesh and the wall field, build the queries and lay out the grid.

    Takes the closed mesh (mm), the wall (a number or (V,), mm) and the grid (nodes along the longest side);
    returns the :class:`WallSurface` and the :class:`_Grid` (cell h = longest side / (grid - 1), mm).
    Raises HollowError for an open mesh, a bad field or too coarse a grid.
    """
    et = edge_table(mesh.faces)  # trimesh's is_watertight and is_winding_consistent, by one integer sort
    if not et.watertight or not et.winding_consistent:
        raise HollowError("the mesh is not closed and consistently oriented; load it with "
                          "design.meshio.load_mesh (or `--repair`) first")
    surf = WallSurface(mesh.vertices, mesh.faces, _vertex_thickness(mesh, thickness))
    lo_corner = surf.V.min(axis=0)
    extent = surf.V.max(axis=0) - lo_corner
    if grid < MIN_GRID:
        raise HollowError(f"grid must be >= {MIN_GRID} nodes, got {grid}")
    h = float(extent.max()) / (grid - 1)
    dims = np.ceil(extent / h).astype(np.int64) + 1
    return surf, _Grid(grid=int(grid), lo_mm=lo_corner, cell_mm=h, dims=dims, longest_mm=float(extent.max()))


def _thin_walls(surf, g, *, min_wall_cells, thin_wall):
    """The vertices whose wall (mm) is under ``min_wall_cells`` cells: refused (HollowError) or warned of.

    Returns the report's ``thin_wall`` dict: resolvable wall (mm), count, the first ten vertex ids, and the
    warning when there is one.
    """
    h, t_min = g.cell_mm, float(surf.t.min())
    thin = surf.t < min_wall_cells * h
    thin_report = {"resolvable_wall_mm": min_wall_cells * h, "thin_vertices": int(thin.sum()),
                   "thin_vertex_ids": np.flatnonzero(thin)[:10].tolist()}
    if thin.any():
        msg = (f"{int(thin.sum())} vertices ask for walls under {min_wall_cells:g} grid cells "
               f"({min_wall_cells * h:.3f} mm at grid {g.grid}; thinnest {t_min:.3f} mm, e.g. vertices "
               f"{thin_report['thin_vertex_ids'][:5]}): raise --grid to at least "
               f"{int(np.ceil(min_wall_cells * g.longest_mm / t_min)) + 1} or thicken the field")
        if thin_wall == "refuse":
            raise HollowError(msg)
        log.warning(msg)
        thin_report["warning"] = msg
    return thin_report


def _band(surf, g):
    """Stage 1, the coarse-to-fine band: find the grid nodes where d_s may change sign.

    Blocks of ``_BLOCK_SIZES`` nodes, then single nodes, are tested with the exact d at their centre; a
    block whose [d - r, d + r] (r its half-diagonal, mm) is clear of the band [-t_max - delta, -t_min +
    delta] (delta half a cell diagonal; near the wall the local thickness range) is decided for all its
    nodes, the rest are refined.  Takes the :class:`WallSurface` and the :class:`_Grid`; returns the
    :class:`_Band` (the single nodes tested, with exact d_s in mm where kept, and the decided levels).

    A block needs no query at all when its parent's closest surface point q is near enough: |c - q| >=
    |d(c)|, so d >= -|c - q| - r over the block, and a block with -|c - q| - r above the band is positive
    (the state its query would have given).  Candidates are classified in batches of ``_BAND_CHUNK``.
    """
    lo_corner, h, dims = g.lo_mm, g.cell_mm, g.dims
    t_min, t_max = float(surf.t.min()), float(surf.t.max())
    delta = 0.5 * _SQRT3 * h
    band_lo, band_hi = -t_max - delta, -t_min + delta
    sizes = [b for b in _BLOCK_SIZES if b < g.grid // 2] + [1]
    states = []  # per level: (block size, dense int8 state array)
    local_t = _local_thickness_range(surf, lo_corner, h, t_max, delta) if t_max > t_min else None
    nb = -(-dims // sizes[0])
    # integer block coordinates at the current level (int32: grids stay far below 2^31 nodes a side)
    cand = np.stack(np.meshgrid(*[np.arange(n, dtype=np.int32) for n in nb], indexing="ij"), -1).reshape(-1, 3)
    parent_val = parent_q = None  # the parent's exact d (mm) and closest surface point (mm), per candidate
    parent_r = np.inf
    for li, b in enumerate(sizes):
        nb = -(-dims // b)
        r = 0.5 * (b - 1) * _SQRT3 * h
        last = b == 1
        n = len(cand)
        state = np.full(n, _POS, np.int8)  # what the bound decides; overwritten where a query is made
        val = np.full(n, np.nan)  # d at kept blocks (coarse levels), d_s at kept nodes (last level)
        close_all = None if last else np.full((n, 3), np.nan)
        for s0 in range(0, n, _BAND_CHUNK):
            sl = slice(s0, min(n, s0 + _BAND_CHUNK))
            centers = lo_corner + (cand[sl] * b + 0.5 * (b - 1)) * h
            if parent_q is None:
                todo = np.arange(len(centers))
            else:
                ub = np.linalg.norm(centers - parent_q[sl], axis=1) * (1 + _BOUND_MARGIN_REL)
                todo = np.flatnonzero(-ub - r <= band_hi)
            pts = centers[todo]
            # a block whose parent lies wholly inside the mesh (|d - d_parent| <= r_parent) is inside too: its
            # distance comes from the persistent tree without a sign test; the rest need pseudonormal signs
            deep = np.zeros(len(todo), bool) if parent_val is None else parent_val[sl][todo] + parent_r < 0
            d = np.empty(len(todo))
            face = np.empty(len(todo), np.int64)
            close = np.empty((len(todo), 3))
            if deep.any():
                d[deep], face[deep], close[deep] = surf.inside_distance(pts[deep])
            if not deep.all():
                # nearer than t_min - delta - r a block is positive whatever its sign (d - r >= -|d| - r):
                # the sign is looked for only beyond
                d[~deep], face[~deep], close[~deep] = surf.distance(pts[~deep], signed_from_mm=-band_hi - r)
            lo_b = np.full(len(todo), band_lo)
            hi_b = np.full(len(todo), band_hi)
            if local_t is not None and b <= _LOCAL_MAX_BLOCK:
                # near the wall, only the walls asked for close by count (see _local_thickness_range)
                near = np.abs(d) <= t_max + delta + r
                tl, th = local_t(pts[near])
                lo_b[near], hi_b[near] = -th - delta, -tl + delta
            st = np.full(len(todo), _KEPT, np.int8)
            st[d + r < lo_b] = _NEG
            st[d - r > hi_b] = _POS
            at = s0 + todo
            state[at] = st
            kept = st == _KEPT
            if last:  # d_s only where the exact value is used: the nodes in the band
                val[at[kept]] = d[kept] + surf.thickness_at(face[kept], close[kept])
            else:
                val[at[kept]] = d[kept]
                close_all[at[kept]] = close[kept]
        if last:
            return _Band(node_ids=_lin(cand, dims), node_ds=val, node_state=state, levels=states)
        dense = np.zeros(tuple(nb), np.int8)
        dense[tuple(cand.T)] = state
        states.append((b, dense))
        kept = state == _KEPT
        m = b // sizes[li + 1]
        off = np.stack(np.meshgrid(*[np.arange(m, dtype=np.int32)] * 3, indexing="ij"), -1).reshape(-1, 3)
        child = (cand[kept][:, None, :] * m + off[None]).reshape(-1, 3)
        inside = np.all(child * sizes[li + 1] < dims, axis=1)
        cand = child[inside]
        parent_val = np.repeat(val[kept], len(off))[inside]
        parent_q = np.repeat(close_all[kept], len(off), axis=0)[inside]
        parent_r = r
        del child, inside, close_all, val
    raise AssertionError("unreachable: the last level has single nodes")


#: igl's cube corner order, as offsets of a cell's lowest corner
_CORNER_OFFSETS = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                            [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], np.int64)


def _sign_change_cells(band, g):
    """Stage 2: the grid cells with a sign change of d_s, and the values at their corners.

    Every sign-change cell has a kept band node among its corners, so only the cells around those are
    looked at.  Takes the :class:`_Band` and the :class:`_Grid`; returns the :class:`_Cells` (possibly with
    no cells: then there is no room for a hollow).
    """
    dims, h = g.dims, g.cell_mm
    order = np.argsort(band.node_ids)
    node_ids, node_state = band.node_ids[order], band.node_state[order]
    core_ids = node_ids[node_state == _KEPT]  # every sign-change cell has such a corner
    core_xyz = _unlin(core_ids, dims)
    # cells are named by their lowest corner.  Each offset's list is sorted (a constant off sorted ids), so
    # merging them is a stable sort of eight runs, and the searches below go in order: no array of the
    # grid's size, no random access into one (which at grid 512 cost more than the merges)
    # int32 ids where the grid allows (below 2^31 nodes, grids up to about 1290): half the memory to merge
    idt = np.int32 if int(np.prod(dims)) < 2**31 else np.int64
    lin_off = _lin(_CORNER_OFFSETS, dims).astype(idt)
    core_ids = core_ids.astype(idt)
    parts = []
    for off, lin in zip(_CORNER_OFFSETS, lin_off):
        c = core_xyz - off
        ok = (c[:, 0] >= 0) & (c[:, 1] >= 0) & (c[:, 2] >= 0)
        ok &= (c[:, 0] < dims[0] - 1) & (c[:, 1] < dims[1] - 1) & (c[:, 2] < dims[2] - 1)
        parts.append(core_ids[ok] - lin)
    del core_xyz, core_ids
    cells = _merge_unique(parts)
    del parts
    corner_ids = [cells + lin for lin in lin_off]
    del cells
    uniq = _merge_unique(corner_ids)
    inv = np.empty((len(corner_ids[0]), 8), np.int64)
    for j, ids_j in enumerate(corner_ids):
        inv[:, j] = np.searchsorted(uniq, ids_j)
    del corner_ids
    uniq = uniq.astype(np.int64)
    val, exact = _node_values(uniq, node_ids, band.node_ds[order], node_state, band.levels, dims, h)
    # mixed signs among a cell's eight corners: its eight sign bytes, read as one word, are neither all 0 nor
    # all 1
    word = np.ascontiguousarray((val < 0).view(np.uint8)[inv]).view(np.uint64).ravel()
    mixed = (word != 0) & (word != np.uint64(0x0101010101010101))
    inv = inv[mixed]
    keep_node = np.zeros(len(uniq), bool)
    keep_node[inv.ravel()] = True
    used = np.flatnonzero(keep_node)
    ids = uniq[used]
    return _Cells(node_ids=ids, points_mm=g.lo_mm + _unlin(ids, dims) * h, values=val[used], exact=exact[used],
                  corners=(np.cumsum(keep_node) - 1)[inv], band_nodes=int(len(node_ids)))


def _merge_unique(runs):
    """The distinct values of several ascending int64 arrays, ascending (a stable sort merges the runs)."""
    merged = np.concatenate(runs)
    merged.sort(kind="stable")
    keep = np.ones(len(merged), bool)
    keep[1:] = merged[1:] != merged[:-1]
    return merged[keep]


def _edge_roots(surf, g, cells, e2v, *, tol_cells):
    """Stage 3: each inner-surface vertex at the exact crossing of d_s on its own grid edge.

    Takes the :class:`WallSurface`, the :class:`_Grid`, the :class:`_Cells` and marching cubes' edge map
    (edge key lo | hi << 32 over the cells' nodes -> output vertex); returns the (N, 3) float vertices, mm,
    found by Illinois false position to ``tol_cells`` cells and kept ``_NODE_CLEARANCE`` off the nodes, and
    (N,) float, mm, the exact signed distance d at each vertex (each vertex is a point where d was evaluated).
    """
    gv, s_used = cells.points_mm, cells.values
    keys = np.fromiter(e2v.keys(), dtype=np.int64, count=len(e2v))
    vidx = np.fromiter(e2v.values(), dtype=np.int64, count=len(e2v))
    # the edges in grid order (the map's own order is scrambled: its distance queries took 1.7 times as long)
    order = np.argsort(keys & 0xFFFFFFFF, kind="stable")
    keys, vidx = keys[order], vidx[order]
    ea, eb = keys & 0xFFFFFFFF, keys >> 32  # igl packs an edge's two node indices into one int64 key
    pa, pb = gv[ea], gv[eb]
    fa, fb = s_used[ea].copy(), s_used[eb].copy()
    need = ~cells.exact
    # with walls over a cell, every point of a crossing edge lies inside the mesh (an end has d < -t_min and
    # the edge is shorter than t_min): no sign test needed
    query = surf.inside_distance if float(surf.t.min()) > _INSIDE_EDGE_WALL_CELLS * g.cell_mm else surf.distance

    def f_edge(p):
        d, i, c = query(p)
        return d + surf.thickness_at(i, c), d

    for ends, f in ((ea, fa), (eb, fb)):
        miss = need[ends]
        if miss.any():
            f[miss] = f_edge(gv[ends[miss]])[0]
    s, d_root = _illinois(f_edge, pa, pb, fa, fb, tol=tol_cells)
    verts = np.empty((len(vidx), 3))
    verts[vidx] = pa + s[:, None] * (pb - pa)
    depth = np.empty(len(vidx))
    depth[vidx] = d_root
    return verts, depth


def _assemble(surf, verts, faces):
    """Stage 4: the inner shell oriented to face the void, joined to the outer surface in one mesh.

    Takes the :class:`WallSurface` and the inner vertices (N, 3) mm and faces (M, 3) from marching cubes;
    returns (the closed result mesh, the inner mesh, (outer volume, inner volume) in mm^3, inner negative).
    """
    vol_inner = _volume(verts, faces)
    if vol_inner > 0:  # face the void: the inner shell bounds material from inside
        faces, vol_inner = faces[:, ::-1], -vol_inner
    inner = trimesh.Trimesh(verts, faces, process=False)
    out_v = np.vstack([surf.V, verts])
    out_f = np.vstack([surf.F, faces + len(surf.V)])
    result = trimesh.Trimesh(out_v, out_f, process=False)
    return result, inner, (_volume(surf.V, surf.F), vol_inner)


def _report(surf, g, band_nodes, n_cells, inner, inner_edges, volumes, thin_report):
    """The report's grid, size and volume figures (JSON-ready; mm, mm^3) before the checks; ``inner_edges``
    is the inner shell's :class:`design.meshio.EdgeTable` (its components are the report's)."""
    vol_outer, vol_inner = volumes
    faces = inner.faces
    n_components = inner_edges.face_components(len(faces))
    return {
        "grid": g.grid, "cell_mm": g.cell_mm, "grid_dims": g.dims.tolist(),
        "thickness_mm": {"min": float(surf.t.min()), "max": float(surf.t.max())},
        "distance_queries": int(surf.n_queries), "band_nodes": band_nodes,
        "sign_change_cells": n_cells,
        "outer_faces": int(len(surf.F)), "inner_faces": int(len(faces)),
        "inner_components": n_components,
        "volume_outer_mm3": vol_outer, "volume_material_mm3": vol_outer + vol_inner,
        "thin_wall": thin_report,
    }


def _lin(xyz, dims):
    return xyz[:, 0] + dims[0] * (xyz[:, 1] + dims[1] * xyz[:, 2])


def _unlin(ids, dims):
    q, x = np.divmod(ids, dims[0])
    z, y = np.divmod(q, dims[1])
    return np.stack([x, y, z], axis=1)


def _node_values(ids, node_ids, node_ds, node_state, states, dims, h):
    """d_s at grid nodes ``ids`` (ascending): exact where evaluated, else a placeholder (+-h) of the known sign.

    Nodes of the band (``node_ids``, ascending) take their own state: every coarse block above them was kept.
    The others take the state of the first coarse level that decided them.  Returns the values (mm), each
    whether each value is exact.
    """
    out = np.full(len(ids), np.nan)
    pos = np.minimum(np.searchsorted(node_ids, ids), len(node_ids) - 1)
    hit = node_ids[pos] == ids
    st = node_state[pos]
    exact = hit & (st == _KEPT)
    out[hit & (st == _NEG)] = -h
    out[hit & (st == _POS)] = h
    out[exact] = node_ds[pos[exact]]
    miss = np.flatnonzero(~hit)
    xyz = _unlin(ids[miss], dims)
    for b, dense in states:
        stb = dense[xyz[:, 0] // b, xyz[:, 1] // b, xyz[:, 2] // b]
        new = (stb == _NEG) | (stb == _POS)
        out[miss[new]] = np.where(stb[new] == _NEG, -h, h)
        miss, xyz = miss[~new], xyz[~new]
    if len(miss):  # cannot happen by construction: every node lies in a decided block
        raise RuntimeError("internal error: grid node with no decided sign")
    # an exact zero would put a vertex on a node (degenerate triangles): nudge it to the positive side
    out[out == 0] = ZERO_NUDGE_REL * h
    return out, exact


def _illinois(f, pa, pb, fa, fb, *, tol, max_iter=_ROOT_MAX_ITER):
    """Root of d_s on segments pa->pb with f(pa) fa, f(pb) fb of opposite signs.

    Illinois false position: the bracket always holds the root; a segment is done when the bracket is
    narrower than ``tol`` or the estimated distance to the root, |f(x)| / |secant slope|, is under ``tol``
    (both in units of the segment length).  ``f(p)`` returns (d_s, d) at (K, 3) points.

    Returns
    -------
    s : (N,) float
        In [``_NODE_CLEARANCE``, 1 - ``_NODE_CLEARANCE``]; the point ``pa + s (pb - pa)`` is the last one
        evaluated (or evaluated again after the clearance moved it).
    d_mm : (N,) float, mm
        d (the second value of ``f``) at that point.
    """
    d_last = np.full(len(pa), np.nan)
    a = np.zeros(len(pa))
    b = np.ones(len(pa))
    fa, fb = fa.copy(), fb.copy()
    side = np.zeros(len(pa), np.int8)
    active = np.ones(len(pa), bool)
    s = 0.5 * np.ones(len(pa))
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if len(idx) == 0:
            break
        denom = fb[idx] - fa[idx]
        slope = np.abs(denom) / (b[idx] - a[idx])
        x = np.where(denom != 0, a[idx] - fa[idx] * (b[idx] - a[idx]) / np.where(denom != 0, denom, 1), 0.5)
        # keep strictly inside the bracket; fall back to bisection when false position stalls
        x = np.where((x <= a[idx]) | (x >= b[idx]), 0.5 * (a[idx] + b[idx]), x)
        p = pa[idx] + x[:, None] * (pb[idx] - pa[idx])
        fx, d_last[idx] = f(p)
        s[idx] = x
        left = np.sign(fx) == np.sign(fa[idx])
        # Illinois: halve the stale end's value when the same end is kept twice
        il = idx[left]
        a[il], fa[il] = x[left], fx[left]
        fb[il[side[il] == 1]] *= 0.5
        side[il] = 1
        ir = idx[~left]
        b[ir], fb[ir] = x[~left], fx[~left]
        fa[ir[side[ir] == -1]] *= 0.5
        side[ir] = -1
        done = (b[idx] - a[idx] < tol) | (np.abs(fx) < tol * slope)
        active[idx[done]] = False
    clipped = np.clip(s, _NODE_CLEARANCE, 1 - _NODE_CLEARANCE)
    moved = np.flatnonzero(clipped != s)
    if len(moved):  # the vertex is where d is known: evaluate again where the clearance moved it
        d_last[moved] = f(pa[moved] + clipped[moved, None] * (pb[moved] - pa[moved]))[1]
    return clipped, d_last


def check_hollow(result: HollowResult, surface: WallSurface, *, sample_points=20000, seed=0) -> dict:
    """The checks ``hollow(check=True)`` runs, on a result made with ``check=False``.

    Everything is computed again from ``result`` and ``surface`` (the thinnest wall too, which ``hollow``
    takes from its root-finding).

    Parameters
    ----------
    result : HollowResult
        From :func:`hollow` (its report gives the grid: ``cell_mm``, ``grid_dims``).
    surface : WallSurface
        The outer surface and wall field it was hollowed with (:func:`wall_surface`).
    sample_points : int
        Random points on the inner surface at which the achieved wall is measured.
    seed : int
        Seed of those samples.

    Returns
    -------
    dict
        What ``hollow`` adds to its report: ``watertight``, ``winding_consistent``, ``inner_watertight``,
        ``degenerate_faces``, ``self_intersections`` (and the first face pairs, and
        ``self_intersection_test``: ``"cells"`` or ``"whole mesh"``), ``inner_volume_mm3``, and with an inner
        surface ``min_wall_mm``, ``min_wall_cells``, ``shells_touch`` and ``wall_error`` (signed mean, median,
        p95, max of |achieved - asked| wall, mm and cells).

    Examples
    --------
    >>> import trimesh
    >>> box = trimesh.creation.box(extents=(20.0, 20.0, 20.0))
    >>> res = hollow(box, 2.0, grid=48, check=False)
    >>> rep = check_hollow(res, wall_surface(box, 2.0))
    >>> rep["watertight"], rep["self_intersections"], rep["wall_error"]["max_cells"] < 0.5
    (True, 0, True)
    """
    rep = result.report
    g = None
    if "grid_dims" in rep and len(surface.V):
        # the grid exactly as _setup lays it out (node coordinates are compared bit for bit)
        g = _Grid(grid=int(rep.get("grid", 0)), lo_mm=surface.V.min(axis=0), cell_mm=float(rep["cell_mm"]),
                  dims=np.asarray(rep["grid_dims"], dtype=np.int64), longest_mm=float(np.ptp(surface.V, axis=0).max()))
    return _check(result.mesh, result.inner, surface, g if g is not None else float(rep["cell_mm"]), sample_points,
                  seed)


def _check(result, inner, surf, grid, n_samples, seed, *, inner_depth_mm=None, inner_edges=None, timings=None):
    """The output checks (see :func:`check_hollow`).

    Takes the closed result mesh, the inner mesh, the :class:`WallSurface`, the :class:`_Grid` (or only the
    cell h in mm: then self-intersections are tested over the whole mesh), the number of wall samples and
    their seed; from :func:`hollow` also d at the inner vertices (N,) mm, the inner shell's edge table and
    the timings dict (``checks_*`` stages are added).  Returns the report entries.
    """
    tm = timings if timings is not None else {}
    g = grid if isinstance(grid, _Grid) else None
    h = g.cell_mm if g is not None else float(grid)
    t0 = time.perf_counter()
    V = np.ascontiguousarray(result.vertices, dtype=float)
    F = np.ascontiguousarray(result.faces, dtype=np.int64)
    Vi = np.ascontiguousarray(inner.vertices, dtype=float)
    Fi = np.ascontiguousarray(inner.faces, dtype=np.int64)
    split = _split_outer(V, F, surf)  # the result's inner part, when laid out as hollow makes it
    same = split is not None and np.array_equal(split[0], Vi) and np.array_equal(split[1], Fi)
    if inner_edges is None:
        inner_edges = edge_table(Fi)
    if split is not None:  # outer and inner part share no vertex: the edges of one are not the other's
        outer_edges = edge_table(surf.F)
        part_edges = inner_edges if same else edge_table(split[1])
        if len(split[1]):
            watertight = outer_edges.watertight and part_edges.watertight
            winding = outer_edges.winding_consistent and part_edges.winding_consistent
        else:
            watertight, winding = outer_edges.watertight, outer_edges.winding_consistent
    else:
        all_edges = edge_table(F)
        watertight, winding = all_edges.watertight, all_edges.winding_consistent
    scale = float(np.ptp(V, axis=0).max()) if len(V) else 0.0
    # twice the face areas; the inner part's cross products are kept: its planes for the cell test
    if split is not None:
        part_cross = _face_cross(*split)
        area2 = np.concatenate([_double_areas(surf.V, surf.F), np.linalg.norm(part_cross, axis=1)])
    else:
        part_cross = None
        area2 = _double_areas(V, F)
    tm["checks_edges"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    # d at the inner vertices: the thinnest wall, and which inner faces may reach the outer surface
    if inner_depth_mm is not None and len(inner_depth_mm) == len(Vi):
        dv = np.asarray(inner_depth_mm, dtype=float)
    else:
        dv = surf.distance(Vi)[0] if len(Vi) else np.zeros(0)
    part_depth = None
    if split is not None:
        part_depth = dv if same else (surf.distance(split[0])[0] if len(split[0]) else np.zeros(0))
    tm["checks_depth"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    pairs, method = _self_intersections(V, F, surf, split, g, part_depth,
                                        part_edges if split is not None else None, part_cross)
    del part_cross
    tm["checks_self_intersections"] = time.perf_counter() - t0

    rep = {
        "degenerate_faces": int((area2 <= DEGENERATE_AREA_REL * scale * scale).sum()),
        "watertight": bool(watertight),
        "winding_consistent": bool(winding),
        "inner_watertight": bool(inner_edges.watertight),
        "self_intersections": int(len(pairs)),
        "self_intersection_face_pairs": pairs[:5].tolist(),
        "self_intersection_test": method,
        "inner_volume_mm3": float(_volume(Vi, Fi)),
    }
    if len(Fi):
        t0 = time.perf_counter()
        area = 0.5 * (area2[len(surf.F):] if same else _double_areas(Vi, Fi))
        rng = np.random.default_rng(seed)
        fi = rng.choice(len(Fi), size=n_samples, p=area / area.sum())
        w = rng.dirichlet(np.ones(3), size=n_samples)
        by_face = np.argsort(fi, kind="stable")  # queries in the shell's order (faster); statistics are not
        fi, w = fi[by_face], w[by_face]  # changed by the order
        tri = Vi[Fi[fi]]
        pts = np.einsum("ij,ijk->ik", w, tri)
        d, i, c = surf.distance(pts)
        err = -d - surf.thickness_at(i, c)
        a = np.abs(err)
        # the shells must not touch: the thinnest achieved wall, over every inner vertex and the samples
        min_wall = float(min((-dv).min(), (-d).min()))
        rep["min_wall_mm"] = min_wall
        rep["min_wall_cells"] = min_wall / h
        rep["shells_touch"] = bool(min_wall <= 0.0)
        rep["wall_error"] = {
            "samples": int(n_samples), "signed_mean_mm": float(err.mean()),
            "median_mm": float(np.median(a)), "p95_mm": float(np.percentile(a, 95)),
            "max_mm": float(a.max()), "median_cells": float(np.median(a) / h),
            "p95_cells": float(np.percentile(a, 95) / h), "max_cells": float(a.max() / h),
        }
        tm["checks_wall"] = time.perf_counter() - t0
    return rep


def _face_cross(V, F):
    """(V1 - V0) x (V2 - V0) of each face, (M, 3) float: twice the area times the unit normal."""
    a = V[F[:, 0]]
    return cross(V[F[:, 1]] - a, V[F[:, 2]] - a)


def _double_areas(V, F, *, chunk=1 << 20):
    """Twice the area of each face, (M,) float, in batches (the cross products of a whole fine mesh at once
    would be several of its size in temporaries)."""
    out = np.empty(len(F))
    for s in range(0, len(F), chunk):
        f = F[s:s + chunk]
        a = V[f[:, 0]]
        out[s:s + chunk] = np.linalg.norm(cross(V[f[:, 1]] - a, V[f[:, 2]] - a), axis=1)
    return out


def _split_outer(V, F, surf):
    """The inner part of a result laid out as :func:`_assemble` makes it, or None.

    That layout is: the outer surface's vertices and faces first, bit for bit, then faces on the other
    vertices only.  Returns (vertices (N, 3) mm, faces (M, 3) renumbered from 0).
    """
    nv, nf = len(surf.V), len(surf.F)
    if len(V) < nv or len(F) < nf or not np.array_equal(V[:nv], surf.V) or not np.array_equal(F[:nf], surf.F):
        return None
    Fp = F[nf:] - nv
    if len(Fp) and Fp.min() < 0:
        return None
    return V[nv:], Fp


def _sorted_pairs(*parts):
    """Face pairs from several tests as one (K, 2) int64 array: each row (low, high), rows unique, sorted."""
    rows = [np.asarray(p, dtype=np.int64).reshape(-1, 2) for p in parts]
    rows = np.concatenate(rows) if rows else np.zeros((0, 2), np.int64)
    if not len(rows):
        return rows
    return np.unique(np.sort(rows, axis=1), axis=0)


def _self_intersections(V, F, surf, split, g, part_depth, part_edges, part_cross):
    """Every intersecting face pair of the result mesh (V, F), exactly; returns (pairs (K, 2), method).

    By cells (:func:`_pairs_by_cells`) when the result is laid out as :func:`hollow` makes it on grid ``g``
    and its inner part is regular (three distinct corners per face, no edge in more than two faces, every
    shared edge used once each way: ``part_edges`` tells), else libigl's exact test over the whole mesh.
    """
    regular = split is not None and len(split[1]) and part_edges.winding_consistent and part_edges.counts.max() <= 2
    if regular:
        Fp = split[1]
        regular = not np.any((Fp[:, 0] == Fp[:, 1]) | (Fp[:, 1] == Fp[:, 2]) | (Fp[:, 0] == Fp[:, 2]))
    if regular and g is not None:
        layout = _grid_layout(split[0], split[1], g)
        if layout is not None:
            return _pairs_by_cells(split[0], split[1], layout, surf, part_depth, g, part_cross), "cells"
    return self_intersection_pairs(V, F), "whole mesh"


def _grid_layout(Vp, Fp, g):
    """Where each inner vertex and face lies on the grid, when the shell is laid out as marching cubes lays
    it out; else None.

    That layout is: every vertex inside a grid edge (its other two coordinates equal to grid node
    coordinates, bit for bit as :func:`_setup` places the nodes; ``_CELL_TEST_MARGIN`` cells off its ends), no
    two vertices on one edge, and the three vertices of every face on the edges of exactly one cell.  Then
    each face lies in that cell's closed box.

    Returns
    -------
    axis : (N,) int8
        The axis of each vertex's grid edge.
    node : (N, 3) int32
        Per axis, the index of the grid plane holding the vertex, or along its edge the edge's lower node.
    cell : (M, 3) int32
        Each face's cell (its lowest node).
    """
    lo, h, dims = g.lo_mm, g.cell_mm, np.asarray(g.dims, dtype=np.int64)
    n = len(Vp)
    if n == 0 or len(Fp) == 0 or Fp.max() >= n or np.any(dims < 2) or not np.all(np.isfinite(Vp)):
        return None
    node = np.empty((n, 3), np.int32)  # grids stay far below 2^31 nodes a side
    on = np.empty((n, 3), bool)
    inside = np.empty((n, 3), bool)
    for a in range(3):
        X = lo[a] + np.arange(dims[a]) * h  # node coordinates exactly as hollow computes them
        x = Vp[:, a]
        q = (x - lo[a]) / h
        i = np.clip(np.rint(q), 0, dims[a] - 1).astype(np.int64)
        on[:, a] = X[i] == x
        k = np.clip(np.floor(q), 0, dims[a] - 2).astype(np.int64)
        # the rounded quotient may land one interval off next to a node: step to the one holding x
        k = np.where((x <= X[k]) & (k > 0), k - 1, np.where((x >= X[k + 1]) & (k < dims[a] - 2), k + 1, k))
        margin = _CELL_TEST_MARGIN * h
        inside[:, a] = (X[k] + margin < x) & (x < X[k + 1] - margin)
        node[:, a] = np.where(on[:, a], i, k)
    axis = np.argmin(on, axis=1).astype(np.int8)
    if not (np.all(on.sum(axis=1) == 2) and np.all(inside[np.arange(n), axis])):
        return None
    edge_id = np.sort(_lin(node, dims) * 3 + axis)
    if np.any(edge_id[1:] == edge_id[:-1]):
        return None
    # a vertex on a grid plane lies in the cells on both sides of it; along its edge, in one
    low = node - on.astype(np.int32)
    lows = np.maximum(np.maximum(low[Fp[:, 0]], low[Fp[:, 1]]), low[Fp[:, 2]])
    highs = np.minimum(np.minimum(node[Fp[:, 0]], node[Fp[:, 1]]), node[Fp[:, 2]])
    if not (np.array_equal(lows, highs) and np.all(lows >= 0) and np.all(lows <= dims - 2)):
        return None
    return axis, node, lows


def _pairs_by_cells(Vp, Fp, layout, surf, part_depth, g, part_cross=None):
    """The intersecting face pairs of outer surface + inner part, with the inner part on the grid.

    Exact by these facts (see the module docstring): each inner face lies in its cell's closed box; faces
    in cells that share no point are disjoint; faces of two cells that share only a grid edge or corner meet
    only in a vertex on that edge, which is then a shared vertex (one vertex per edge, none on the nodes);
    faces of two cells that share a grid face meet only in that face, where each one's trace is its edge
    lying in it (a chord between two of the square's sides) or a shared vertex, and two chords with no
    common end cross exactly when both join opposite sides.  Returns the pairs as :func:`_sorted_pairs`,
    faces numbered as in the result mesh (outer faces first).
    """
    import igl.predicates

    axis, node, cell = layout
    nf = len(surf.F)
    found = []
    # the outer surface with itself (libigl, exact predicates; remembered from loading the same mesh)
    found.append(self_intersection_pairs(surf.V, surf.F))
    # outer against inner: only inner faces not proven strictly inside by a vertex deeper than their size,
    # which is at most the diagonal of their cell's box
    depth = -part_depth
    deepest = np.maximum(np.maximum(depth[Fp[:, 0]], depth[Fp[:, 1]]), depth[Fp[:, 2]])
    near = np.flatnonzero(~(deepest > _SQRT3 * g.cell_mm * (1 + _CLEAR_MARGIN_REL)))
    if len(near):
        _, p, _ = igl.predicates.find_intersections(surf.V, surf.F, Vp, np.ascontiguousarray(Fp[near]))
        if len(p):
            found.append(np.column_stack([p[:, 0], nf + near[p[:, 1]]]))
    # inner faces of one cell, pair by pair (a cell holds a few: one polygon of marching cubes, fanned)
    dims = np.asarray(g.dims, dtype=np.int64)
    unsure = _same_cell_pairs(Vp, Fp, cell, dims, g.cell_mm, part_cross)
    if len(unsure):  # libigl's exact test on the faces of the few pairs the filters leave open
        sub = np.unique(unsure)
        _, p, _ = igl.predicates.find_self_intersections(Vp, np.ascontiguousarray(Fp[sub]))
        if len(p):
            found.append(nf + sub[p])
    # faces of two cells across a grid face
    cross = _crossing_chords(Fp, axis, node, cell, dims)
    if len(cross):
        found.append(nf + cross)
    return _sorted_pairs(*found)


def _same_cell_pairs(Vp, Fp, cell, dims, h, face_cross=None):
    """The pairs among the faces of each cell that libigl's test must look at, (J, 2) int64.

    The inner part is regular (see :func:`_self_intersections`).  A pair is settled (it meets at most in its
    common vertex or edge) by a plane with one face on one side and the other's remaining corners strictly on
    the other: the plane of one face, or, for faces (nearly) in one plane, the plane through an edge of one
    face square to it (see :func:`_apart_by_edge_planes`).  A pair settled only by less than
    ``_CELL_TEST_MARGIN`` cells is left open.  ``face_cross`` (M, 3) are the faces' :func:`_face_cross`,
    when known.
    """
    cid = _lin(cell, dims - 1)
    order = np.argsort(cid, kind="stable")  # ascending face ids within a cell
    cs = cid[order]
    new = np.ones(len(cs), bool)
    new[1:] = cs[1:] != cs[:-1]
    starts = np.flatnonzero(new)
    counts = np.diff(np.append(starts, len(cs)))
    f1s, f2s = [], []
    for c in np.unique(counts[counts >= 2]):
        st = starts[counts == c]
        for i in range(c):
            for j in range(i + 1, c):
                f1s.append(order[st + i])
                f2s.append(order[st + j])
    if not f1s:
        return np.zeros((0, 2), np.int64)
    f1, f2 = np.concatenate(f1s), np.concatenate(f2s)
    del f1s, f2s, order, cs
    margin = _CELL_TEST_MARGIN * h
    # the plane of each face: unit normal n and offset n . corner (float: the margin is far above rounding)
    n = _face_cross(Vp, Fp) if face_cross is None else face_cross.copy()
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), NORM_FLOOR)
    offset = np.einsum("ij,ij->i", n, Vp[Fp[:, 0]])
    same = np.zeros(len(f1), bool)  # the same three corners (a face and its reverse): always open
    open_ = np.ones(len(f1), bool)
    todo = np.arange(len(f1))
    for first in (True, False):  # f2's corners against f1's plane, then f1's against f2's where still open
        fp, fq = (f1[todo], f2[todo]) if first else (f2[todo], f1[todo])
        P, Q = Fp[fp], Fp[fq]
        nf, of = n[fp], offset[fp]
        pos = np.ones(len(todo), bool)
        neg = np.ones(len(todo), bool)
        n_shared = np.zeros(len(todo), np.int8)
        for k in range(3):
            shared = (Q[:, k] == P[:, 0]) | (Q[:, k] == P[:, 1]) | (Q[:, k] == P[:, 2])
            n_shared += shared
            dist = np.einsum("ij,ij->i", nf, Vp[Q[:, k]]) - of
            pos &= shared | (dist > margin)
            neg &= shared | (dist < -margin)
        # the other face's remaining corners all clear of this one's plane, on one side: they meet at most in
        # their common vertex or edge
        settled = pos | neg
        if first:
            same = n_shared == 3
            settled &= ~same
        open_[todo[settled]] = False
        todo = todo[~settled]
    # (nearly) coplanar pairs: an edge plane of either face
    for fp, fq in ((f1, f2), (f2, f1)):
        if not len(todo):
            break
        settled = _apart_by_edge_planes(Vp, Fp[fp[todo]], Fp[fq[todo]], n[fp[todo]], margin) & ~same[todo]
        open_[todo[settled]] = False
        todo = todo[~settled]
    open_[same] = True
    return np.column_stack([f1[open_], f2[open_]])


def _apart_by_edge_planes(Vp, P, Q, n, margin):
    """Whether some plane through an edge of face P, square to P (unit normal n), has P's third corner on one
    side and Q's other corners more than ``margin`` (mm) on the other; P, Q (K, 3) int, n (K, 3) float.

    Q's corners on that edge lie in the plane and do not count; a corner Q shares with P's third corner is on
    P's side, so that plane does not separate.  Such a plane leaves P and Q meeting at most on the edge.
    """
    apart = np.zeros(len(P), bool)
    for i in range(3):
        a, b, c = P[:, i], P[:, (i + 1) % 3], P[:, (i + 2) % 3]
        pa = Vp[a]
        m = cross(n, Vp[b] - pa)
        m /= np.maximum(np.linalg.norm(m, axis=1, keepdims=True), NORM_FLOOR)
        side = np.sign(np.einsum("ij,ij->i", m, Vp[c] - pa))  # P's third corner
        ok = side != 0
        for k in range(3):
            q = Q[:, k]
            on_edge = (q == a) | (q == b)
            dist = np.einsum("ij,ij->i", m, Vp[q] - pa) * side
            ok &= on_edge | ((q != c) & (dist < -margin))
        apart |= ok
    return apart


def _crossing_chords(Fp, axis, node, cell, dims):
    """Pairs of inner faces (K, 2), in face-adjacent cells, whose edges in the common grid face cross.

    A face edge lies in a face of its cell when both ends lie on one grid plane of the cell that is along
    neither end's grid edge; its ends then lie inside two of that square's four sides (each side is one grid
    edge, holding at most one vertex).  Two such chords from the two cells with no common end have four
    distinct sides, so they cross exactly when each joins opposite sides, that is when both ends of each lie
    on parallel grid edges.  Only those chords are paired.
    """
    ax = axis[Fp]
    face, j = np.nonzero(ax == ax[:, [1, 2, 0]])  # face edges with both ends on parallel grid edges
    v1, v2 = Fp[face, j], Fp[face, (j + 1) % 3]
    eq = node[v1] == node[v2]
    # along the edges' axis both ends have the cell's index; a chord has one more axis in common (a grid
    # plane of the cell), a diagonal of the cell none (two would be one grid edge: never, or one vertex)
    chord = eq.sum(axis=1) == 2
    face, j, v1, v2, eq = face[chord], j[chord], v1[chord], v2[chord], eq[chord]
    if not len(face):
        return np.zeros((0, 2), np.int64)
    r = np.arange(len(face))
    eq[r, ax[face, j]] = False
    b = np.argmax(eq, axis=1)
    plane = node[v1, b].astype(np.int64)
    fn = cell[face].astype(np.int64)
    above = (plane == fn[r, b]).astype(np.int8)  # the chord lies in the cell's low plane: the cell is above it
    fn[r, b] = plane  # the grid face's node: the plane along b, the cell's indices along the others
    fkey = _lin(fn, dims) * 3 + b
    order = np.lexsort((above, fkey))
    fk, ab = fkey[order], above[order]
    new = np.ones(len(fk), bool)
    new[1:] = fk[1:] != fk[:-1]
    starts = np.flatnonzero(new)
    counts = np.diff(np.append(starts, len(fk)))
    n_above = np.add.reduceat(ab.astype(np.int64), starts)
    n_below = counts - n_above
    both = np.flatnonzero((n_below > 0) & (n_above > 0))
    if not len(both):
        return np.zeros((0, 2), np.int64)
    # every chord from below paired with every chord from above in the same grid face
    lo_idx = _ranges(starts[both], n_below[both])
    per = np.repeat(n_above[both], n_below[both])
    i0 = order[np.repeat(lo_idx, per)]
    i1 = order[_ranges(np.repeat(starts[both] + n_below[both], n_below[both]), per)]
    common = (v1[i0] == v1[i1]) | (v1[i0] == v2[i1]) | (v2[i0] == v1[i1]) | (v2[i0] == v2[i1])
    return np.column_stack([face[i0[~common]], face[i1[~common]]])


def _ranges(starts, lengths):
    """Concatenated ``arange(s, s + n)`` for each start s and length n, (sum n,) int64."""
    lengths = np.asarray(lengths, dtype=np.int64)
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    offs = np.repeat(np.cumsum(lengths) - lengths, lengths)
    return np.repeat(np.asarray(starts, dtype=np.int64), lengths) + (np.arange(total) - offs)


def capped_cylinder(*, diameter_mm, length_mm, rings=101, segments=96) -> trimesh.Trimesh:
    """A closed cylinder along +z from z = 0 to ``length_mm``, with ``rings`` vertex rings along its side.

    A per-vertex wall that varies along the axis needs vertices along the axis (a plain capped cylinder
    has them only at the caps).  Caps are fans around a centre vertex.

    Parameters
    ----------
    diameter_mm, length_mm : float, mm
    rings : int
        Vertex rings along the side (>= 2), evenly spaced.
    segments : int
        Vertices per ring.

    Returns
    -------
    trimesh.Trimesh
        Watertight, outward normals; vertices ``[rings * segments]`` ring vertices then the two centres.

    Examples
    --------
    >>> m = capped_cylinder(diameter_mm=10.0, length_mm=100.0, rings=11, segments=32)
    >>> m.is_watertight, len(m.vertices)
    (True, 354)
    """
    a = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    z = np.linspace(0.0, length_mm, rings)
    r = 0.5 * diameter_mm
    ring = np.stack([r * np.cos(a), r * np.sin(a)], 1)
    V = np.vstack([np.column_stack([np.tile(ring, (rings, 1)), np.repeat(z, segments)]),
                   [[0.0, 0.0, 0.0], [0.0, 0.0, length_mm]]])
    i = np.arange(segments)
    j = (i + 1) % segments
    faces = []
    for k in range(rings - 1):
        b0, b1 = k * segments, (k + 1) * segments
        faces.append(np.column_stack([b0 + i, b0 + j, b1 + j]))
        faces.append(np.column_stack([b0 + i, b1 + j, b1 + i]))
    c0, c1 = rings * segments, rings * segments + 1
    faces.append(np.column_stack([np.full(segments, c0), j, i]))
    top = (rings - 1) * segments
    faces.append(np.column_stack([np.full(segments, c1), top + i, top + j]))
    return trimesh.Trimesh(V, np.vstack(faces), process=False)
