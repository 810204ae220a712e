"""Wall-thickness field over a mesh from a skeleton target (paper section 5.2).

1. At each skeleton sample, the desired bending metric from the rest and target tangents (Eq. 13-14):
   M_i = |angle(t_{i-1}, t_{i+1}) - angle(t'_{i-1}, t'_{i+1})| / (|s_{i-1} - s_i| + |s_i - s_{i+1}|),
   rad/mm, with the rest lengths (the part is inextensible).  Here the tangents are those of the segments
   beside the sample (see :func:`bending_metric`); end samples copy their neighbour's value.
2. t = model.thickness_mm(D, M) with D from the virtual cross-section; t is given to the vertices of the
   faces the section loop crosses; a vertex reached by several sections keeps the smallest value (the
   conservative choice for the paper's rule "bending goes to the weakest side").
3. Harmonic interpolation of t over the surface with those values fixed.  The paper asks for the cotangent
   Laplacian; on real meshes many cotangent weights are negative and the harmonic field then overshoots its
   constraints (walls near zero).  Here the Laplacian is that of the intrinsic Delaunay triangulation, whose
   weights are all >= 0, so the discrete maximum principle holds: min(t_c) <= t <= max(t_c) everywhere.
   The free block is factorized once per mesh (the constrained vertices depend on the rest skeleton only),
   so a changed target costs one model evaluation plus one back-substitution.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import splu

#: Cotangent weights count as negative (the mesh is not intrinsic-Delaunay there) only below minus this:
#: weights that are zero in exact arithmetic come out as rounding noise of either sign.
_NEGATIVE_WEIGHT_TOL = 1e-12


class ThicknessModel(Protocol):
    """What the field needs from a thickness model (``design.models``)."""

    def thickness_mm(self, D, M):
        """Wall thickness (mm) for outer diameters D (mm) and bending metrics M (rad/mm), vectorized."""


def bending_metric(rest_mm, target_mm):
    """Desired bending metric at each sample of one branch (Eq. 13-14), rad/mm.

    Parameters
    ----------
    rest_mm, target_mm : (N, 3) float, mm
        Rest and target positions of the branch samples, N >= 3.

    Returns
    -------
    (N,) float, rad/mm

    Examples
    --------
    >>> import numpy as np
    >>> s = np.linspace(0, 10, 11)
    >>> rest = np.c_[s, 0 * s, 0 * s]
    >>> arc = np.c_[20 * np.sin(s / 20), 20 * (1 - np.cos(s / 20)), 0 * s]  # radius 20 mm
    >>> np.round(bending_metric(rest, arc), 4)[:3]
    array([0.05, 0.05, 0.05])
    """
    p = np.asarray(rest_mm, float)
    q = np.asarray(target_mm, float)
    if p.shape != q.shape or p.ndim != 2 or p.shape[1] != 3 or len(p) < 3:
        raise ValueError(f"rest and target must be the same (N >= 3, 3) arrays, got {p.shape} and {q.shape}")

    def angle(a, b):
        return np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b))

    # tangents of the segments on either side of sample i (t at i -/+ 1/2): the turning angle over half
    # the two segments' length is Eq. 13-14 with the paper's tangents at i -/+ 1 (which span twice the
    # arc, over the full length), but it stays exact at the ends and for uneven spacing
    sr, st = np.diff(p, axis=0), np.diff(q, axis=0)
    dphi = np.abs(angle(sr[:-1], sr[1:]) - angle(st[:-1], st[1:]))
    seg = np.linalg.norm(sr, axis=1)
    m = dphi / (0.5 * (seg[:-1] + seg[1:]))
    return np.concatenate([[m[0]], m, [m[-1]]])


@dataclass(frozen=True)
class SectionSamples:
    """Virtual cross-sections of all skeleton samples (depend on the rest skeleton only).

    Attributes
    ----------
    diameter_mm : (S,) float, mm
    sample : (S,) int
        Index of each section's skeleton sample in ``Skeleton.points()`` order.
    vertex_ids : list of (k,) int arrays
        Surface vertices each section assigns its thickness to.
    """

    diameter_mm: np.ndarray
    sample: np.ndarray
    vertex_ids: list


def skeleton_sections(mesh, skel, *, min_diameter_mm=2.0) -> SectionSamples:
    """Cut the mesh at every skeleton sample (plane normal = tangent) and keep the loop around it.

    Samples whose section is thinner than ``min_diameter_mm`` (the tips of limbs and claws, where the
    skeleton meets the surface) are left out: such a part is solid at any printable wall, and a wall fixed
    there would only spread a meaningless value by diffusion.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Closed mesh, mm.
    skel : design.skeleton.Skeleton
    min_diameter_mm : float, mm

    Returns
    -------
    SectionSamples
    """
    from design.sections import cross_section

    pts, nrm, _, _ = skel.points()
    D, keep, vids = [], [], []
    F = np.asarray(mesh.faces)
    for k in range(len(pts)):
        try:
            sec = cross_section(mesh, point=pts[k], normal=nrm[k])
        except ValueError:  # the plane misses the mesh (an edited skeleton point outside it)
            continue
        if sec.diameter_mm < min_diameter_mm:
            continue
        D.append(sec.diameter_mm)
        keep.append(k)
        vids.append(np.unique(F[sec.face_ids]))
    return SectionSamples(diameter_mm=np.asarray(D), sample=np.asarray(keep, dtype=np.int64), vertex_ids=vids)


class ThicknessField:
    """Harmonic thickness field on a mesh with the section vertices fixed; factorized once.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Closed mesh, mm.
    sections : SectionSamples
        From :func:`skeleton_sections`.

    Examples
    --------
    >>> import numpy as np, trimesh
    >>> from types import SimpleNamespace
    >>> sphere = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    >>> top, bottom = np.argmax(sphere.vertices[:, 2]), np.argmin(sphere.vertices[:, 2])
    >>> secs = SectionSamples(np.array([5.0, 5.0]), np.array([0, 1]), [np.array([top]), np.array([bottom])])
    >>> f = ThicknessField(sphere, secs)
    >>> t = f.solve(np.array([1.0, 3.0]))
    >>> bool(t.min() >= 1.0 and t.max() <= 3.0)
    True
    """

    def __init__(self, mesh, sections: SectionSamples):
        import igl

        V = np.ascontiguousarray(mesh.vertices, dtype=float)
        F = np.ascontiguousarray(mesh.faces, dtype=np.int64)
        self.sections = sections
        self.n_vertices = len(V)
        L, _, _ = igl.intrinsic_delaunay_cotmatrix(V, F)
        L = sp.csr_matrix(L)
        off = L - sp.diags(L.diagonal())
        self.negative_weights = int((off.data < -_NEGATIVE_WEIGHT_TOL).sum() // 2)
        fixed = np.unique(np.concatenate(sections.vertex_ids)) if sections.vertex_ids else np.zeros(0, int)
        if len(fixed) == 0:
            raise ValueError("no section touched the surface: nothing to interpolate from")
        self.fixed = fixed
        free = np.setdiff1d(np.arange(len(V)), fixed)
        # components without a constraint have no harmonic value: they take the thinnest constraint
        _, comp = connected_components(sp.csr_matrix(abs(off) > 0), directed=False)
        has_fixed = np.zeros(comp.max() + 1, bool)
        has_fixed[comp[fixed]] = True
        self.orphans = free[~has_fixed[comp[free]]]
        free = free[has_fixed[comp[free]]]
        self.free = free
        # -L is positive semi-definite; its free block is positive definite and an M-matrix
        A = (-L)[free][:, free].tocsc()
        self._lu = splu(A) if len(free) else None
        self._B = (-L)[free][:, fixed].tocsr()
        # which sections give each fixed vertex its value: the minimum of them is kept
        rows = np.concatenate([np.full(len(v), k) for k, v in enumerate(sections.vertex_ids)])
        cols = np.searchsorted(fixed, np.concatenate(sections.vertex_ids))
        self._sec_rows, self._fixed_cols = rows, cols

    def fixed_values(self, section_t_mm):
        """Per fixed vertex, the smallest thickness among the sections that reach it, mm."""
        out = np.full(len(self.fixed), np.inf)
        np.minimum.at(out, self._fixed_cols, np.asarray(section_t_mm, float)[self._sec_rows])
        return out

    def solve(self, section_t_mm):
        """Field from one thickness per section: (V,) float, mm."""
        tc = self.fixed_values(section_t_mm)
        t = np.empty(self.n_vertices)
        t[self.fixed] = tc
        if self._lu is not None:
            t[self.free] = self._lu.solve(-(self._B @ tc))
        if len(self.orphans):
            t[self.orphans] = tc.min()
        return t


def section_thickness(model: ThicknessModel, sections: SectionSamples, skel, targets, *, min_metric_per_mm=1e-5):
    """Per-section (D, M, t): the metric from the rest and target branches, t from the model.

    A section that is not asked to bend (M = 0) should be as stiff as the model allows; models take only
    M > 0, so M is floored at ``min_metric_per_mm`` (a radius of curvature of 100 m), which every model
    answers with its thickest printable wall.  Model warnings (extrapolation, clipping to the printable
    range) are collected, not raised, and returned with the result.

    Parameters
    ----------
    model : ThicknessModel
    sections : SectionSamples
    skel : design.skeleton.Skeleton
    targets : list of (N_b, 3) float arrays, mm
        Target sample positions per branch (``design.skeleton.load_target``).
    min_metric_per_mm : float, rad/mm

    Returns
    -------
    D_mm, M_per_mm, t_mm : (S,) float
    warnings : list of str
    """
    import warnings

    M = np.concatenate([bending_metric(b.points_mm, tg) for b, tg in zip(skel.branches, targets)])[sections.sample]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        t = np.asarray(model.thickness_mm(sections.diameter_mm, np.maximum(M, min_metric_per_mm)), dtype=float)
    if t.shape != M.shape or not np.all(np.isfinite(t)) or np.any(t <= 0):
        raise ValueError("the thickness model returned non-positive or non-finite walls for "
                         f"{int(np.sum(~np.isfinite(t) | (t <= 0)))} sections; check its range")
    return sections.diameter_mm, M, t, [str(w.message) for w in caught]


#: The "jet" colour map's breakpoints (x, value) per channel: the published definition matplotlib's jet uses,
#: so the field PLY's colours match the studio's legend and matplotlib plots without importing matplotlib on
#: the hollowing path (0.25 s of every ``bendlab hollow``).
_JET = {"red": ((0.0, 0.0), (0.35, 0.0), (0.66, 1.0), (0.89, 1.0), (1.0, 0.5)),
        "green": ((0.0, 0.0), (0.125, 0.0), (0.375, 1.0), (0.64, 1.0), (0.91, 0.0), (1.0, 0.0)),
        "blue": ((0.0, 0.5), (0.11, 1.0), (0.34, 1.0), (0.65, 0.0), (1.0, 0.0))}
_JET_N = 256


def _jet_table() -> np.ndarray:
    """(256, 4) float RGBA: each channel linear between its breakpoints, sampled at i / 255.

    Computed on the scale of table indices, (i - x0) / (x1 - x0) * (y1 - y0) + y0 with x in 0..255, as
    matplotlib builds its tables, so that every entry is the same double (``tests/design/test_field.py``).
    """
    n1 = _JET_N - 1
    xi = n1 * np.linspace(0.0, 1.0, _JET_N)
    lut = np.ones((_JET_N, 4))
    for c, name in enumerate(("red", "green", "blue")):
        xp, yp = (np.array(v, dtype=float) for v in zip(*_JET[name]))
        xp = xp * n1
        k = np.searchsorted(xp, xi[1:-1])
        frac = (xi[1:-1] - xp[k - 1]) / (xp[k] - xp[k - 1])
        lut[:, c] = np.clip(np.concatenate([[yp[0]], frac * (yp[k] - yp[k - 1]) + yp[k - 1], [yp[-1]]]), 0, 1)
    return lut


_JET_LUT = _jet_table()


def colour_map(t_mm, *, lo=None, hi=None):
    """RGBA uint8 colours, blue (thin) to red (thick), for a per-vertex field in mm (the jet colour map).

    Parameters
    ----------
    t_mm : (n,) float, mm
    lo, hi : float, optional, mm
        The field's values mapped to the ends (default: its min and max).

    Returns
    -------
    (n, 4) uint8
    """
    t = np.asarray(t_mm, float)
    lo = t.min() if lo is None else lo
    hi = t.max() if hi is None else hi
    x = (t - lo) / (hi - lo) if hi > lo else np.full(len(t), 0.5)
    # a value in [0, 1] picks table entry floor(x * 256), 1.0 the last one
    idx = np.clip((np.clip(x, 0, 1) * _JET_N).astype(int), 0, _JET_N - 1)
    return (_JET_LUT[idx] * 255).astype(np.uint8)


_PLY_VERTEX = np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
                        ("alpha", "u1"), ("thickness_mm", "<f8")])
_PLY_FACE = np.dtype([("n", "u1"), ("v", "<i4", (3,))])


def write_field_ply(path, mesh, t_mm) -> None:
    """Write the mesh with per-vertex colours (blue thin, red thick) and a ``thickness_mm`` property.

    Binary little-endian PLY; positions are doubles (mm) so the field finds its vertices again exactly.
    """
    t = np.asarray(t_mm, float)
    V = np.asarray(mesh.vertices, float)
    F = np.asarray(mesh.faces)
    if t.shape != (len(V),):
        raise ValueError(f"need one thickness per vertex ({len(V)}), got shape {t.shape}")
    rgba = colour_map(t)
    vert = np.empty(len(V), _PLY_VERTEX)
    vert["x"], vert["y"], vert["z"] = V.T
    vert["red"], vert["green"], vert["blue"], vert["alpha"] = rgba.T
    vert["thickness_mm"] = t
    face = np.empty(len(F), _PLY_FACE)
    face["n"] = 3
    face["v"] = F
    header = ("ply\nformat binary_little_endian 1.0\ncomment bendlab wall-thickness field, mm\n"
              f"comment thickness {t.min():.4g} to {t.max():.4g} mm, colours blue (thin) to red (thick)\n"
              f"element vertex {len(V)}\nproperty double x\nproperty double y\nproperty double z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n"
              f"property double thickness_mm\nelement face {len(F)}\nproperty list uchar int vertex_indices\n"
              "end_header\n")
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(vert.tobytes())
        fh.write(face.tobytes())


def read_field_ply(path):
    """Read a field PLY written by :func:`write_field_ply`: (trimesh.Trimesh, (V,) thickness mm)."""
    import trimesh

    data = open(path, "rb").read()
    end = data.find(b"end_header\n")
    header = data[:end].decode("ascii", "replace") if end > 0 else ""
    expect = "property double thickness_mm"
    if not header.startswith("ply") or expect not in header or "binary_little_endian" not in header:
        raise ValueError(f"{path}: not a bendlab field PLY (no 'thickness_mm' vertex property); "
                         "write it with `bendlab thickness-field`")
    counts = {ln.split()[1]: int(ln.split()[2]) for ln in header.splitlines() if ln.startswith("element")}
    off = end + len(b"end_header\n")
    nv, nf = counts.get("vertex", 0), counts.get("face", 0)
    need = off + nv * _PLY_VERTEX.itemsize + nf * _PLY_FACE.itemsize
    if len(data) < need:
        raise ValueError(f"{path}: truncated ({len(data)} bytes, the header asks for {need})")
    vert = np.frombuffer(data, _PLY_VERTEX, nv, off)
    face = np.frombuffer(data, _PLY_FACE, nf, off + nv * _PLY_VERTEX.itemsize)
    V = np.stack([vert["x"], vert["y"], vert["z"]], axis=1)
    mesh = trimesh.Trimesh(V, face["v"].astype(np.int64), process=False)
    return mesh, vert["thickness_mm"].astype(float)
