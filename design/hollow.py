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
   AABB tree built once, with pseudonormal signs computed here; blocks under a block that lies wholly
   inside need no sign test.
2. **Sparse marching cubes** (``igl.marching_cubes`` with explicit cube corners) over those cells only; its
   edge map E2V gives each output vertex's grid edge, so no edge is ever guessed from coordinates.
3. **Bracketing root-finding** (Illinois regula falsi, a bisection-safe false position) of the exact d_s on
   each vertex's edge, to a fraction of a cell, instead of linear interpolation of node values.
4. The outer surface plus the inner surface (oriented to face the void) form one closed mesh; the result is
   checked (watertight, exact self-intersections, achieved wall against the target field).
"""

from __future__ import annotations

import logging
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import igl
import numpy as np
import trimesh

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
#: Distance batches of at least this many points are split over threads; smaller ones are not worth it.
_THREAD_MIN_POINTS = 20000
#: At most this many threads for distance queries (libigl releases the GIL), so hollowing leaves cores to
#: the rest of a shared machine.
_MAX_THREADS = 4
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
    """

    mesh: trimesh.Trimesh
    inner: trimesh.Trimesh
    report: dict = field(default_factory=dict)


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
        self.n_queries = 0
        self._tree = igl.AABB()
        self._tree.init(self.V, self.F)

        # pseudonormals (Baerentzen & Aanaes): face, angle-weighted vertex, and edge (sum of the two faces)
        fn = np.cross(self.V[self.F[:, 1]] - self.V[self.F[:, 0]], self.V[self.F[:, 2]] - self.V[self.F[:, 0]])
        self._fn = fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), NORM_FLOOR)
        self._vn = igl.per_vertex_normals(self.V, self.F, igl.PER_VERTEX_NORMALS_WEIGHTING_TYPE_ANGLE, self._fn)
        tt = np.asarray(igl.triangle_triangle_adjacency(self.F)[0])
        # igl's edge j of a face runs from corner j to j+1; store it by the opposite corner (j + 2) % 3
        en = self._fn[:, None, :] + self._fn[np.where(tt >= 0, tt, np.arange(len(self.F))[:, None])]
        self._en = en[:, [1, 2, 0], :]

    def _closest(self, points):
        """Squared distance, closest face and point; large batches split over threads (libigl drops the GIL)."""
        n_workers = min(_MAX_THREADS, os.cpu_count() or 1)
        if len(points) < _THREAD_MIN_POINTS or n_workers == 1:
            return self._tree.squared_distance(self.V, self.F, points)
        chunks = np.array_split(points, n_workers)
        with ThreadPoolExecutor(n_workers) as pool:
            parts = list(pool.map(lambda q: self._tree.squared_distance(self.V, self.F, q), chunks))
        return tuple(np.concatenate([p[k] for p in parts]) for k in range(3))

    def distance(self, points):
        """Signed distance (negative inside), closest face and closest point, mm, for (N, 3) points.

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
        sign = np.where(np.einsum("ij,ij->i", points - c, n) < 0, -1.0, 1.0)
        return sign * np.sqrt(sq), i, c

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
        Run the output checks (exact self-intersections, achieved wall); costs about as much as hollowing.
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
    timings["cells"] = time.perf_counter() - t0
    if len(cells.corners) == 0:
        raise HollowError(f"no room for a hollow: the walls ({surf.t.min():.3g}-{surf.t.max():.3g} mm) fill the "
                          f"whole part at grid {grid}; thin the field or raise --grid")

    tick("marching_cubes", 0.5)
    t0 = time.perf_counter()
    _, faces, e2v = igl.marching_cubes(cells.values, np.ascontiguousarray(cells.points_mm),
                                       np.ascontiguousarray(cells.corners), 0.0)
    timings["marching_cubes"] = time.perf_counter() - t0
    tick("roots", 0.55)

    t0 = time.perf_counter()
    verts = _edge_roots(surf, g, cells, e2v, tol_cells=root_tol_cells)
    timings["roots"] = time.perf_counter() - t0
    tick("assemble", 0.6)

    t0 = time.perf_counter()
    result, inner, volumes = _assemble(surf, verts, faces)
    timings["assemble"] = time.perf_counter() - t0

    report = _report(surf, g, cells, inner, volumes, thin_report)
    if check:
        tick("checks", 0.62)
        t0 = time.perf_counter()
        report.update(_check(result, inner, surf, g.cell_mm, sample_points, seed))
        timings["checks"] = time.perf_counter() - t0
    timings["total_hollow"] = sum(v for k, v in timings.items() if k != "checks")
    report["timings_s"] = timings
    tick("done", 1.0)
    return HollowResult(mesh=result, inner=inner, report=report)


def _setup(mesh, thickness, *, grid):
    """Check the mesh and the wall field, build the queries and lay out the grid.

    Takes the closed mesh (mm), the wall (a number or (V,), mm) and the grid (nodes along the longest side);
    returns the :class:`WallSurface` and the :class:`_Grid` (cell h = longest side / (grid - 1), mm).
    Raises HollowError for an open mesh, a bad field or too coarse a grid.
    """
    if not mesh.is_watertight or not mesh.is_winding_consistent:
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
    """
    lo_corner, h, dims = g.lo_mm, g.cell_mm, g.dims
    t_min, t_max = float(surf.t.min()), float(surf.t.max())
    delta = 0.5 * _SQRT3 * h
    band_lo, band_hi = -t_max - delta, -t_min + delta
    sizes = [b for b in _BLOCK_SIZES if b < g.grid // 2] + [1]
    states = []  # per level: (block size, dense int8 state array)
    parent_r = np.inf
    cand = None  # integer block coordinates at the current level
    parent_val = None
    local_t = _local_thickness_range(surf, lo_corner, h, t_max, delta) if t_max > t_min else None
    for li, b in enumerate(sizes):
        nb = -(-dims // b)
        if li == 0:
            cand = np.stack(np.meshgrid(*[np.arange(n) for n in nb], indexing="ij"), -1).reshape(-1, 3)
        r = 0.5 * (b - 1) * _SQRT3 * h
        centers = lo_corner + (cand * b + 0.5 * (b - 1)) * h
        # a block whose parent lies wholly inside the mesh (|d - d_parent| <= r_parent) is inside too: its
        # distance comes from the persistent tree without a sign test; the rest need pseudonormal signs
        d = np.empty(len(cand))
        deep = np.zeros(len(cand), bool) if li == 0 else parent_val + parent_r < 0
        face = np.empty(len(cand), np.int64)
        close = np.empty((len(cand), 3))
        for sel, query in ((deep, surf.inside_distance), (~deep, surf.distance)):
            if sel.any():
                d[sel], face[sel], close[sel] = query(centers[sel])
        lo_b = np.full(len(cand), band_lo)
        hi_b = np.full(len(cand), band_hi)
        if local_t is not None and b <= _LOCAL_MAX_BLOCK:
            # near the wall, only the walls asked for close by count (see _local_thickness_range)
            near = np.abs(d) <= t_max + delta + r
            tl, th = local_t(centers[near])
            lo_b[near], hi_b[near] = -th - delta, -tl + delta
        state = np.full(len(cand), _KEPT, np.int8)
        state[d + r < lo_b] = _NEG
        state[d - r > hi_b] = _POS
        if b == 1:  # d_s only where the exact value is used: the nodes in the band
            core_n = state == _KEPT
            ds = np.full(len(cand), np.nan)
            ds[core_n] = d[core_n] + surf.thickness_at(face[core_n], close[core_n])
            return _Band(node_ids=_lin(cand, dims), node_ds=ds, node_state=state, levels=states)
        dense = np.zeros(tuple(nb), np.int8)
        dense[tuple(cand.T)] = state
        states.append((b, dense))
        keep = cand[state == _KEPT]
        keep_val = d[state == _KEPT]
        m = b // sizes[li + 1]
        off = np.stack(np.meshgrid(*[np.arange(m)] * 3, indexing="ij"), -1).reshape(-1, 3)
        child = (keep[:, None, :] * m + off[None]).reshape(-1, 3)
        parent_val = np.repeat(keep_val, len(off))
        inside = np.all(child * sizes[li + 1] < dims, axis=1)
        cand, parent_val = child[inside], parent_val[inside]
        parent_r = r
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
    n_nodes = int(np.prod(dims))
    order = np.argsort(band.node_ids)
    node_ids, node_ds, node_state = band.node_ids[order], band.node_ds[order], band.node_state[order]
    core = node_state == _KEPT  # finite d within the band: every sign-change cell has such a corner
    core_xyz = _unlin(node_ids[core], dims)
    # cells are named by their lowest corner; dense marks instead of sorting (a byte per grid node)
    mark = np.zeros(n_nodes, bool)
    for off in _CORNER_OFFSETS:
        c = core_xyz - off
        ok = np.all((c >= 0) & (c < dims - 1), axis=1)
        mark[_lin(c[ok], dims)] = True
    cells = np.flatnonzero(mark)
    corners = cells[:, None] + _lin(_CORNER_OFFSETS, dims)[None, :]
    mark[:] = False
    mark[corners.ravel()] = True
    uniq = np.flatnonzero(mark)
    del mark
    inv = np.searchsorted(uniq, corners)
    val = _node_values(uniq, node_ids, node_ds, node_state, band.levels, dims, h)
    sgn = val < 0
    mixed = sgn[inv].any(axis=1) & ~sgn[inv].all(axis=1)
    inv = inv[mixed]
    keep_node = np.zeros(len(uniq), bool)
    keep_node[inv.ravel()] = True
    used = np.flatnonzero(keep_node)
    ids = uniq[used]
    return _Cells(node_ids=ids, points_mm=g.lo_mm + _unlin(ids, dims) * h, values=val[used],
                  exact=_exact_mask(ids, node_ids, node_state), corners=(np.cumsum(keep_node) - 1)[inv],
                  band_nodes=int(len(node_ids)))


def _edge_roots(surf, g, cells, e2v, *, tol_cells):
    """Stage 3: each inner-surface vertex at the exact crossing of d_s on its own grid edge.

    Takes the :class:`WallSurface`, the :class:`_Grid`, the :class:`_Cells` and marching cubes' edge map
    (edge key lo | hi << 32 over the cells' nodes -> output vertex); returns the (N, 3) float vertices, mm,
    found by Illinois false position to ``tol_cells`` cells and kept ``_NODE_CLEARANCE`` off the nodes.
    """
    gv, s_used = cells.points_mm, cells.values
    keys = np.fromiter(e2v.keys(), dtype=np.int64, count=len(e2v))
    vidx = np.fromiter(e2v.values(), dtype=np.int64, count=len(e2v))
    ea, eb = keys & 0xFFFFFFFF, keys >> 32  # igl packs an edge's two node indices into one int64 key
    pa, pb = gv[ea], gv[eb]
    fa, fb = s_used[ea].copy(), s_used[eb].copy()
    need = ~cells.exact
    # with walls over a cell, every point of a crossing edge lies inside the mesh: no sign test needed
    if float(surf.t.min()) > _INSIDE_EDGE_WALL_CELLS * g.cell_mm:
        f_edge = surf.shifted_inside
    else:
        def f_edge(p):
            return surf.shifted(p)[1]
    for ends, f in ((ea, fa), (eb, fb)):
        miss = need[ends]
        if miss.any():
            f[miss] = f_edge(gv[ends[miss]])
    s = _illinois(f_edge, pa, pb, fa, fb, tol=tol_cells)
    verts = np.empty((len(vidx), 3))
    verts[vidx] = pa + s[:, None] * (pb - pa)
    return verts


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


def _report(surf, g, cells, inner, volumes, thin_report):
    """The report's grid, size and volume figures (JSON-ready; mm, mm^3) before the checks."""
    vol_outer, vol_inner = volumes
    faces = inner.faces
    n_components = int(igl.facet_components(np.ascontiguousarray(faces, dtype=np.int64))[0]) if len(faces) else 0
    return {
        "grid": g.grid, "cell_mm": g.cell_mm, "grid_dims": g.dims.tolist(),
        "thickness_mm": {"min": float(surf.t.min()), "max": float(surf.t.max())},
        "distance_queries": int(surf.n_queries), "band_nodes": cells.band_nodes,
        "sign_change_cells": int(len(cells.corners)),
        "outer_faces": int(len(surf.F)), "inner_faces": int(len(faces)),
        "inner_components": n_components,
        "volume_outer_mm3": vol_outer, "volume_material_mm3": vol_outer + vol_inner,
        "thin_wall": thin_report,
    }


def _volume(V, F):
    """Signed volume enclosed by a closed triangle mesh (divergence theorem), mm^3."""
    V = np.asarray(V, float)
    F = np.asarray(F)
    return float(np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6.0)


def _lin(xyz, dims):
    return xyz[:, 0] + dims[0] * (xyz[:, 1] + dims[1] * xyz[:, 2])


def _unlin(ids, dims):
    x = ids % dims[0]
    y = (ids // dims[0]) % dims[1]
    z = ids // (dims[0] * dims[1])
    return np.stack([x, y, z], axis=1)


def _exact_mask(ids, node_ids, node_state):
    pos = np.clip(np.searchsorted(node_ids, ids), 0, len(node_ids) - 1)
    return (node_ids[pos] == ids) & (node_state[pos] == _KEPT)


def _node_values(ids, node_ids, node_ds, node_state, states, dims, h):
    """d_s at grid nodes: exact where evaluated, else a placeholder (+-h) of the known sign."""
    out = np.full(len(ids), np.nan)
    decided = np.zeros(len(ids), bool)
    xyz = _unlin(ids, dims)
    for b, dense in states:
        st = dense[tuple((xyz // b).T)]
        new = ~decided & ((st == _NEG) | (st == _POS))
        out[new] = np.where(st[new] == _NEG, -h, h)
        decided |= new
    pos = np.clip(np.searchsorted(node_ids, ids), 0, len(node_ids) - 1)
    hit = ~decided & (node_ids[pos] == ids)
    st = node_state[pos]
    out[hit & (st == _NEG)] = -h
    out[hit & (st == _POS)] = h
    exact = hit & (st == _KEPT)
    out[exact] = node_ds[pos[exact]]
    if np.isnan(out).any():  # cannot happen by construction: every node lies in a decided block
        raise RuntimeError("internal error: grid node with no decided sign")
    # an exact zero would put a vertex on a node (degenerate triangles): nudge it to the positive side
    out[out == 0] = ZERO_NUDGE_REL * h
    return out


def _illinois(f, pa, pb, fa, fb, *, tol, max_iter=_ROOT_MAX_ITER):
    """Root of d_s on segments pa->pb with f(pa) fa, f(pb) fb of opposite signs; returns s in (0, 1).

    Illinois false position: the bracket always holds the root; a segment is done when the bracket is
    narrower than ``tol`` or the estimated distance to the root, |f(x)| / |secant slope|, is under ``tol``
    (both in units of the segment length).
    """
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
        fx = f(p)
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
    return np.clip(s, _NODE_CLEARANCE, 1 - _NODE_CLEARANCE)


def check_hollow(result: HollowResult, surface: WallSurface, *, sample_points=20000, seed=0) -> dict:
    """The checks ``hollow(check=True)`` runs, on a result made with ``check=False``.

    Parameters
    ----------
    result : HollowResult
        From :func:`hollow` (its report gives the cell size).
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
        ``degenerate_faces``, ``self_intersections`` (and the first face pairs), ``inner_volume_mm3``, and
        with an inner surface ``min_wall_mm``, ``min_wall_cells``, ``shells_touch`` and ``wall_error``
        (signed mean, median, p95, max of |achieved - asked| wall, mm and cells).

    Examples
    --------
    >>> import trimesh
    >>> box = trimesh.creation.box(extents=(20.0, 20.0, 20.0))
    >>> res = hollow(box, 2.0, grid=48, check=False)
    >>> rep = check_hollow(res, wall_surface(box, 2.0))
    >>> rep["watertight"], rep["self_intersections"], rep["wall_error"]["max_cells"] < 0.5
    (True, 0, True)
    """
    return _check(result.mesh, result.inner, surface, result.report["cell_mm"], sample_points, seed)


def _check(result, inner, surf, h, n_samples, seed):
    """The output checks: takes the closed result mesh, the inner mesh, the :class:`WallSurface`, the cell
    h (mm), the number of wall samples and their seed; returns the report entries (see :func:`check_hollow`)."""
    import igl.predicates

    V = np.ascontiguousarray(result.vertices)
    F = np.ascontiguousarray(result.faces, dtype=np.int64)
    _, pairs, _ = igl.predicates.find_self_intersections(V, F)
    scale = float(np.ptp(V, axis=0).max())
    area2 = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    rep = {
        "degenerate_faces": int((area2 <= DEGENERATE_AREA_REL * scale * scale).sum()),
        "watertight": bool(result.is_watertight),
        "winding_consistent": bool(result.is_winding_consistent),
        "inner_watertight": bool(inner.is_watertight),
        "self_intersections": int(len(pairs)),
        "self_intersection_face_pairs": pairs[:5].tolist(),
        "inner_volume_mm3": float(_volume(inner.vertices, inner.faces)),
    }
    if len(inner.faces):
        rng = np.random.default_rng(seed)
        fi = rng.choice(len(inner.faces), size=n_samples, p=inner.area_faces / inner.area)
        w = rng.dirichlet(np.ones(3), size=n_samples)
        tri = inner.vertices[inner.faces[fi]]
        pts = np.einsum("ij,ijk->ik", w, tri)
        d, i, c = surf.distance(pts)
        err = -d - surf.thickness_at(i, c)
        a = np.abs(err)
        # the shells must not touch: the thinnest achieved wall, over every inner vertex and the samples
        dv, _, _ = surf.distance(inner.vertices)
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
    return rep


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
