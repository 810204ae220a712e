"""Virtual cross-sections of a closed mesh by planes (paper section 5.1) and exact section properties.

A plane cuts each crossing triangle in one segment whose ends lie on two mesh edges.  Segments are joined
into loops through those edges (exact, no distance tolerance).  Oriented by the face normals (material on
the left, counter-clockwise about the plane normal), the segments of all loops together bound the material
section, outer loops minus inner ones, so Green's theorem over them gives exact polygon area moments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from design.tolerances import NORM_FLOOR, ZERO_NUDGE_REL

#: A candidate bend direction (world -z or -y with its part along the axis removed) shorter than this is
#: taken as parallel to the unit axis: its direction would be rounding noise, so the next one is tried.
_PARALLEL_TOL = 1e-6


@dataclass(frozen=True)
class Section:
    """The loop of a plane section around one skeleton point.

    Attributes
    ----------
    loop_mm : (K, 2, 3) float, mm
        Segments of the loop around the point (other branches cut by the plane excluded).
    diameter_mm : float
        2 x the smallest distance from the point to that loop (bending goes to the thinnest side).
    face_ids : (K,) int
        Mesh faces the loop crosses (the surface points that get this section's thickness).
    contains_point : bool
        False when the point lay outside every loop and the nearest loop was taken.
    """

    loop_mm: np.ndarray
    diameter_mm: float
    face_ids: np.ndarray
    contains_point: bool


def _frame(normal):
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    a = np.eye(3)[np.argmin(np.abs(n))]
    u = np.cross(n, a)
    u /= np.linalg.norm(u)
    return n, u, np.cross(n, u)


def plane_segments(vertices, faces, *, origin, normal, face_normals=None):
    """Segments where a plane cuts a triangle mesh, oriented counter-clockwise about ``normal``.

    Parameters
    ----------
    vertices : (V, 3) float, mm
    faces : (F, 3) int
    origin, normal : (3,) float
        A point of the plane (mm) and its normal (any length).
    face_normals : (F, 3) float, optional
        Outward unit normals (computed when omitted).

    Returns
    -------
    seg : (K, 2, 3) float, mm
        Segment ends; material lies to the left of each when seen from the normal's tip.
    face_ids : (K,) int
    edge_keys : (K, 2) int64
        For each end, the mesh edge it lies on (v_min * V + v_max), to join segments exactly.
    """
    V = np.asarray(vertices, float)
    F = np.asarray(faces, np.int64)
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    h = (V - np.asarray(origin, float)) @ n
    span = np.ptp(h) if len(h) else 1.0
    h = np.where(h == 0, ZERO_NUDGE_REL * span, h)  # a vertex exactly on the plane: move it off, consistently
    pos = h[F] > 0
    cnt = pos.sum(axis=1)
    fi = np.flatnonzero((cnt == 1) | (cnt == 2))
    if len(fi) == 0:
        return np.zeros((0, 2, 3)), np.zeros(0, np.int64), np.zeros((0, 2), np.int64)
    p = pos[fi]
    lone_is_pos = cnt[fi] == 1
    lone = np.where(lone_is_pos, np.argmax(p, axis=1), np.argmin(p, axis=1))
    tri = F[fi]
    a = tri[np.arange(len(fi)), lone]
    b = tri[np.arange(len(fi)), (lone + 1) % 3]
    c = tri[np.arange(len(fi)), (lone + 2) % 3]

    def cut(i, j):
        s = h[i] / (h[i] - h[j])
        return V[i] + s[:, None] * (V[j] - V[i]), np.minimum(i, j) * len(V) + np.maximum(i, j)

    p0, k0 = cut(a, b)
    p1, k1 = cut(a, c)
    seg = np.stack([p0, p1], axis=1)
    keys = np.stack([k0, k1], axis=1)
    if face_normals is None:
        e1, e2 = V[tri[:, 1]] - V[tri[:, 0]], V[tri[:, 2]] - V[tri[:, 0]]
        fn = np.cross(e1, e2)
    else:
        fn = np.asarray(face_normals, float)[fi]
    # material to the left of (p1 - p0) about n  <=>  outward normal . ((p1 - p0) x n) > 0
    flip = np.einsum("ij,ij->i", fn, np.cross(seg[:, 1] - seg[:, 0], n)) < 0
    seg[flip] = seg[flip][:, ::-1]
    keys[flip] = keys[flip][:, ::-1]
    return seg, fi, keys


def _loops(keys):
    """Loop label of each segment (segments sharing a mesh edge are in the same loop)."""
    uk, inv = np.unique(keys.ravel(), return_inverse=True)
    inv = inv.reshape(-1, 2)
    k = len(keys)
    rows = np.concatenate([np.arange(k), np.arange(k)])
    cols = k + np.concatenate([inv[:, 0], inv[:, 1]])
    g = coo_matrix((np.ones(2 * k), (rows, cols)), shape=(k + len(uk), k + len(uk)))
    _, lab = connected_components(g, directed=False)
    return lab[:k]


def _point_segment_distance(p, seg):
    a, b = seg[:, 0], seg[:, 1]
    ab = b - a
    s = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), NORM_FLOOR), 0, 1)
    return np.linalg.norm(a + s[:, None] * ab - p, axis=1)


def cross_section(mesh, *, point, normal) -> Section:
    """The cross-section loop around a skeleton point and its diameter D (paper section 5.1).

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Closed outer surface, mm.
    point : (3,) float, mm
        Skeleton point (on the plane).
    normal : (3,) float
        Plane normal (the skeleton tangent).

    Returns
    -------
    Section

    Examples
    --------
    >>> import trimesh
    >>> rod = trimesh.creation.cylinder(radius=5.0, height=40.0, sections=256)
    >>> round(cross_section(rod, point=(0, 0, 0), normal=(0, 0, 1)).diameter_mm, 2)
    10.0
    """
    p = np.asarray(point, float)
    n, u, w = _frame(normal)
    seg, fi, keys = plane_segments(mesh.vertices, mesh.faces, origin=p, normal=n, face_normals=mesh.face_normals)
    if len(seg) == 0:
        raise ValueError(f"the plane through {p.tolist()} mm with normal {n.tolist()} misses the mesh")
    lab = _loops(keys)
    # parity of crossings of a ray from p along u, per loop, in plane coordinates
    a2 = np.stack([(seg[:, 0] - p) @ u, (seg[:, 0] - p) @ w], 1)
    b2 = np.stack([(seg[:, 1] - p) @ u, (seg[:, 1] - p) @ w], 1)
    straddle = (a2[:, 1] > 0) != (b2[:, 1] > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = a2[:, 0] + (0 - a2[:, 1]) * (b2[:, 0] - a2[:, 0]) / (b2[:, 1] - a2[:, 1])
    hits = straddle & (x > 0)
    dist = _point_segment_distance(p[None].repeat(len(seg), 0), seg)
    labels = np.unique(lab)
    inside = [lab_ for lab_ in labels if hits[lab == lab_].sum() % 2 == 1]
    if inside:
        # nested loops (a hollow part): the innermost loop holding the point is the nearest one
        best = min(inside, key=lambda L: dist[lab == L].min())
    else:
        best = min(labels, key=lambda L: dist[lab == L].min())
    sel = lab == best
    return Section(loop_mm=seg[sel], diameter_mm=2.0 * float(dist[sel].min()), face_ids=fi[sel],
                   contains_point=bool(inside))


def _default_bend_direction(axis):
    """Unit vector perpendicular to the axis, toward world -z (the rig loads vertically), else -y."""
    for g in (np.array([0.0, 0.0, -1.0]), np.array([0.0, -1.0, 0.0])):
        w = g - (g @ axis) * axis
        if np.linalg.norm(w) > _PARALLEL_TOL:
            return w / np.linalg.norm(w)
    raise AssertionError("unreachable")


def section_profile(mesh, *, origin, direction, s_mm, bend_direction=None):
    """Outer diameter and second moment of the material cross-sections along a straight axis.

    The plane at arc position s is {x : (x - origin) . direction = s}.  The material section (outer loops
    minus inner loops of a hollowed mesh) is integrated exactly as polygons; I is taken about the section's
    centroidal axis perpendicular to the bending plane (the plane holding the axis and ``bend_direction``):
    I = integral of y^2 dA with y along ``bend_direction`` from the centroid.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Closed mesh, outward normals (a hollowed part from :func:`design.hollow.hollow` is fine), mm.
    origin : (3,) float, mm
        Axis origin (s = 0), e.g. the clamped end of a tube.
    direction : (3,) float
        Axis direction (normalised here).
    s_mm : float or (N,) float, mm
        Arc positions along the axis.
    bend_direction : (3,) float, optional
        Direction of the deflection; default: world -z projected off the axis (world -y if the axis is z).

    Returns
    -------
    outer_diameter_mm : float or (N,) float, mm
        Width of the section along the bend direction (the outer fibre-to-fibre distance).
    second_moment_mm4 : float or (N,) float, mm^4
        NaN where the plane misses the mesh.

    Examples
    --------
    >>> import numpy as np, trimesh
    >>> rod = trimesh.creation.cylinder(radius=5.0, height=40.0, sections=512)
    >>> D, I = section_profile(rod, origin=(0, 0, -20), direction=(0, 0, 1), s_mm=20.0)
    >>> round(float(D), 3), round(float(I / (np.pi * 10**4 / 64)), 3)
    (10.0, 1.0)
    """
    axis = np.asarray(direction, float)
    axis = axis / np.linalg.norm(axis)
    o = np.asarray(origin, float)
    w = _default_bend_direction(axis) if bend_direction is None else np.asarray(bend_direction, float)
    w = w - (w @ axis) * axis
    w /= np.linalg.norm(w)
    u = np.cross(w, axis)  # (u, w, axis) right-handed, so CCW about the axis is CCW in (u, w)
    s_arr = np.atleast_1d(np.asarray(s_mm, float))
    V = np.asarray(mesh.vertices, float)
    F = np.asarray(mesh.faces, np.int64)
    hv = (V - o) @ axis
    fmin, fmax = hv[F].min(axis=1), hv[F].max(axis=1)
    fn = mesh.face_normals
    D = np.full(len(s_arr), np.nan)
    I = np.full(len(s_arr), np.nan)
    for k, s in enumerate(s_arr):
        near = np.flatnonzero((fmin <= s) & (fmax >= s))
        if len(near) == 0:
            continue
        seg, _, _ = plane_segments(V, F[near], origin=o + s * axis, normal=axis, face_normals=fn[near])
        if len(seg) == 0:
            continue
        x0, y0 = (seg[:, 0] - o) @ u, (seg[:, 0] - o) @ w
        x1, y1 = (seg[:, 1] - o) @ u, (seg[:, 1] - o) @ w
        cr = x0 * y1 - x1 * y0
        area = 0.5 * cr.sum()
        if area <= 0:
            continue
        cy = ((y0 + y1) * cr).sum() / (6.0 * area)
        iyy0 = ((y0 * y0 + y0 * y1 + y1 * y1) * cr).sum() / 12.0  # integral of y^2 about the origin
        I[k] = iyy0 - area * cy * cy
        ys = np.concatenate([y0, y1])
        D[k] = ys.max() - ys.min()
    if np.ndim(s_mm) == 0:
        return float(D[0]), float(I[0])
    return D, I
