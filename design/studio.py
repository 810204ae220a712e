"""The design studio's core (docs/studio.md): one mesh, its rest skeleton and a fast field update.

A :class:`DesignSession` holds what depends on the mesh and its rest skeleton only: the virtual
cross-sections (:func:`design.field.skeleton_sections`), their loops for display, and the harmonic thickness
field factorized once (:class:`design.field.ThicknessField`).  :meth:`DesignSession.update` turns target
skeleton positions (and tip loads) into a per-vertex wall with flags in a few milliseconds: one vectorized
model call over all sections, one back-substitution for the wall, one more per flag that is set.

Two methods give each section its wall:

``local``
    The paper's Eq. 13-14 (section 5.2): the bending metric M from the change of angle between the rest
    and target tangents at each skeleton sample, t = model.thickness_mm(D, M), exactly as
    :func:`design.field.section_thickness`.
``load-aware``
    For a branch with a tip :class:`Load`: EI = m / kappa per section, m the bending moment of the load in
    the target shape and kappa the Eq. 13-14 metric (see :meth:`DesignSession.update` for the physics
    assumed).  Branches without a load keep the local metric.

Where the target asks for more than the printable range gives, the sections are flagged (``SOFT``,
``STIFF``, ``EXTRAPOLATES``), by how much is said, and contiguous flagged sections of a branch are reported
as regions with a sentence each, instead of clipping silently.  The update is encoded as the binary frame
of docs/studio.md (:meth:`FieldUpdate.to_bytes`, :func:`decode_frame`), and a design is written to and read
back from the design document (:func:`design_document`, :func:`read_design_document`).

No web and no files here: the service (``bendlab.service.studio``) owns those.
"""

from __future__ import annotations

import hashlib
import json
import struct
import time
import warnings
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

import mechanics
from design.field import ThicknessField, skeleton_sections
from design.models.base import ALPHA_MAX, ExtrapolationWarning
from design.skeleton import MIN_BRANCH_SAMPLES, Skeleton, SkeletonError, skeleton_from_dict
from design.tolerances import NORM_FLOOR
from design.tube import DETERMINED_MOMENT_FRAC, SHORTFALL_FRAC, DesignModel
from recordkit import json_safe, software_version, utc_now

SCHEMA = "bendlab.studio-design/1"
METHODS = ("local", "load-aware")

#: Per-section and per-vertex flag bits (docs/studio.md): asks softer than the thinnest printable wall,
#: stiffer than the thickest, or queries the model outside its campaign's D or M range.
SOFT, STIFF, EXTRAPOLATES = 1, 2, 4
_KINDS = ((SOFT, "too-soft"), (STIFF, "too-stiff"), (EXTRAPOLATES, "extrapolates"))

#: M below this (rad/mm, a radius of curvature of 100 m) is "not asked to bend": the model is queried at
#: this floor (models take M > 0 only; the same floor as ``design.field.section_thickness``) and such a
#: section is never flagged too stiff, it simply gets the stiffest wall the model gives.
MIN_METRIC_PER_MM = 1e-5
#: A per-vertex flag is set where the harmonic interpolation of the 0/1 section indicator exceeds this:
#: halfway between a flagged and an unflagged section.
_VERTEX_FLAG_LEVEL = 0.5
#: The design document's rest skeleton may differ from the session's by this much (mm) and still be the
#: same skeleton: JSON keeps float64 exactly, so any real difference (a recomputed skeleton moves by
#: tenths of a mm) is far above it.
_SKELETON_MATCH_MM = 1e-9
#: How many models' reachability tables (per-section bounds, a few arrays) a session keeps.
_MODEL_CACHE_SIZE = 4
_FRAME_HEADER = struct.Struct("<I")


class StudioModel(DesignModel, Protocol):
    """What a session needs of a thickness model: tube design's, plus the envelope (``t_min_mm``,
    ``t_max_mm``, ``min_bore_mm``, ``diameter_range_mm``, ``metric_range_per_mm``) it flags against;
    ``design.models.ThicknessModel`` satisfies it."""

    envelope: object


def mesh_sha256(mesh) -> str:
    """SHA-256 (hex) of a mesh: its vertices as float64 little-endian, C order, then its faces as int64.

    The same (scaled) mesh always hashes the same; moving one vertex by one ulp changes the hash.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        (V, 3) vertices, mm; (F, 3) faces.

    Returns
    -------
    str
        64 hex digits.

    Examples
    --------
    >>> import trimesh
    >>> h = mesh_sha256(trimesh.creation.box())
    >>> len(h), h == mesh_sha256(trimesh.creation.box())
    (64, True)
    """
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype="<f8").tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype="<i8").tobytes())
    return h.hexdigest()


@dataclass(frozen=True, eq=False)
class Load:
    """A tip force on a branch: it acts on the branch's last sample, fixed in direction (a dead load).

    Attributes
    ----------
    branch : int
        Branch index in the session's skeleton.
    force_n : (3,) float, N
        The force vector (read-only copy).
    """

    branch: int
    force_n: np.ndarray

    def __post_init__(self):
        f = np.array(self.force_n, dtype=float)
        if f.shape != (3,) or not np.all(np.isfinite(f)):
            raise ValueError(f"a load's force_n must be 3 finite numbers (N), got {self.force_n!r}")
        if not np.any(f != 0):
            raise ValueError(f"the load on branch {self.branch} is 0 N: give a force or remove the load")
        f.flags.writeable = False
        object.__setattr__(self, "branch", int(self.branch))
        object.__setattr__(self, "force_n", f)

    def __eq__(self, other):
        return isinstance(other, Load) and self.branch == other.branch and np.array_equal(self.force_n, other.force_n)

    __hash__ = None

    def to_json_dict(self) -> dict:
        return {"branch": self.branch, "force_n": self.force_n.tolist()}

    @classmethod
    def from_json(cls, data) -> "Load":
        """A load from ``{"branch": int, "force_n": [fx, fy, fz]}`` (or a Load); ValueError when malformed."""
        if isinstance(data, Load):
            return data
        try:
            return cls(branch=int(data["branch"]), force_n=data["force_n"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"a load must be {{'branch': int, 'force_n': [fx, fy, fz]}} in N, got {data!r} "
                             f"({exc})") from exc


@dataclass(frozen=True)
class FieldUpdate:
    """One field update: the per-vertex wall and flags, the per-section values and the report.

    Attributes
    ----------
    method : str
        "local" or "load-aware".
    thickness_mm : (V,) float64, mm
        Wall per mesh vertex.
    vertex_flags : (V,) uint8
        Bits ``SOFT`` (1), ``STIFF`` (2), ``EXTRAPOLATES`` (4) per vertex.
    section_branch : (S,) int
        Branch of each section.
    diameter_mm : (S,) float, mm
    metric_per_mm : (S,) float, rad/mm
        The Eq. 13-14 metric each section is asked for (not floored).
    section_thickness_mm : (S,) float, mm
        The wall each section gives its vertices (inside the printable range).
    section_flags : (S,) uint8
    section_by : (S,) float
        How far the section's first flag (soft, else stiff, else extrapolates) lies beyond what is possible,
        as a ratio > 1; 1.0 for an unflagged section.
    section_moment_n_mm : (S,) float, N mm
        Load-aware: the bending moment of the branch's tip load at each section (0 on sections whose wall
        comes from the local metric).
    regions : list of dict
        ``{"kind", "branch", "sections", "worst", "message"}`` per contiguous run of flagged sections.
    legend_mm : (float, float), mm
        The model's printable range (t_min, t_max), fixed across updates so colours compare.
    warnings : list of str
        The model's warnings during the design query (collected, not raised).
    elapsed_ms : float, ms
        Time :meth:`DesignSession.update` took.
    """

    method: str
    thickness_mm: np.ndarray
    vertex_flags: np.ndarray
    section_branch: np.ndarray
    diameter_mm: np.ndarray
    metric_per_mm: np.ndarray
    section_thickness_mm: np.ndarray
    section_flags: np.ndarray
    section_by: np.ndarray
    section_moment_n_mm: np.ndarray
    regions: list = field(default_factory=list)
    legend_mm: tuple = (0.0, 0.0)
    warnings: list = field(default_factory=list)
    elapsed_ms: float = 0.0

    def header(self, seq) -> dict:
        """The frame header of docs/studio.md as a JSON-able dict (strict JSON: no NaN or infinity)."""
        sections = [
            {"section": k, "branch": int(b), "diameter_mm": float(d), "metric_per_mm": float(m),
             "thickness_mm": float(t), "flags": int(f), "by": float(r)}
            for k, (b, d, m, t, f, r) in enumerate(zip(self.section_branch, self.diameter_mm, self.metric_per_mm,
                                                       self.section_thickness_mm, self.section_flags, self.section_by))
        ]
        return json_safe({
            "seq": seq, "elapsed_ms": float(self.elapsed_ms), "legend_mm": [float(v) for v in self.legend_mm],
            "thickness_mm": {"min": float(self.thickness_mm.min()), "max": float(self.thickness_mm.max())},
            "sections": sections, "regions": self.regions, "warnings": list(self.warnings),
        })

    def to_bytes(self, seq) -> bytes:
        """The binary frame: uint32 header_len, header JSON padded with spaces to a multiple of 4 bytes,
        float32[V] thickness mm, uint8[V] flags; little-endian (docs/studio.md)."""
        head = json.dumps(self.header(seq), separators=(",", ":"), allow_nan=False).encode("utf-8")
        head += b" " * (-len(head) % 4)  # keeps the float32 block 4-byte aligned for a Float32Array view
        return b"".join((_FRAME_HEADER.pack(len(head)), head, self.thickness_mm.astype("<f4").tobytes(),
                         self.vertex_flags.astype(np.uint8).tobytes()))


def decode_frame(data):
    """Split a binary field frame (:meth:`FieldUpdate.to_bytes`) into its parts.

    Parameters
    ----------
    data : bytes
        The frame.

    Returns
    -------
    header : dict
    thickness_mm : (V,) float32, mm
    flags : (V,) uint8

    Raises
    ------
    ValueError
        For a frame that is truncated, misaligned or whose header is not JSON.
    """
    data = bytes(data)
    if len(data) < _FRAME_HEADER.size:
        raise ValueError(f"a field frame starts with a 4-byte header length; got {len(data)} bytes")
    (n_head,) = _FRAME_HEADER.unpack_from(data)
    rest = len(data) - _FRAME_HEADER.size - n_head
    if n_head % 4 or rest < 0 or rest % 5:
        raise ValueError(f"not a field frame: header length {n_head} (must be a multiple of 4) leaves {rest} bytes "
                         "for the arrays (must be 5 per vertex: float32 thickness + uint8 flags)")
    try:
        header = json.loads(data[_FRAME_HEADER.size:_FRAME_HEADER.size + n_head].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"the field frame's header is not JSON ({exc})") from exc
    n = rest // 5
    off = _FRAME_HEADER.size + n_head
    thickness = np.frombuffer(data, dtype="<f4", count=n, offset=off).astype(np.float32)
    flags = np.frombuffer(data, dtype=np.uint8, count=n, offset=off + 4 * n).copy()
    return header, thickness, flags


@dataclass(frozen=True)
class _Reach:
    """Per-section reachability of one model on a session's diameters (depends on D only, so cached)."""

    lo_mm: np.ndarray  # (S,) thinnest printable wall, mm
    hi_mm: np.ndarray  # (S,) thickest, mm
    m_soft: np.ndarray  # (S,) metric of the thinnest wall, rad/mm: asks above it are too soft
    m_stiff: np.ndarray  # (S,) metric of the thickest wall, rad/mm: asks below it are too stiff
    ei_lo: np.ndarray  # (S,) stiffness E I of the thinnest wall, N mm^2
    ei_hi: np.ndarray  # (S,) of the thickest, N mm^2


@dataclass(frozen=True)
class _LoadAware:
    """What the load-aware method gives its sections (``rows``, indices into the session's sections)."""

    rows: np.ndarray  # (R,) int: sections of loaded branches that have a bending moment
    moment_n_mm: np.ndarray  # (R,) N mm: the bending moment there
    m_query: np.ndarray  # (R,) rad/mm: metric of a uniform tube with the wanted (clipped) EI under the model's load
    soft: np.ndarray  # (R,) EI(lo) / EI wanted where too soft, else 1
    stiff: np.ndarray  # (R,) EI wanted / EI(hi) where too stiff, else 1
    determined: np.ndarray  # (R,) bool: the moment determines the wall there
    held: dict  # {last determined section: sections beyond it toward the tip, which take its wall}
    notes: list  # of str


def _angle(a, b):
    """Unsigned angle (rad) between the rows of (n, 3) arrays a and b (as ``design.field.bending_metric``)."""
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b))


class DesignSession:
    """One mesh and its rest skeleton, ready for fast field updates.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Closed, checked mesh (``design.meshio.load_mesh``), mm.
    skeleton : design.skeleton.Skeleton
        Its rest skeleton (every branch with at least ``MIN_BRANCH_SAMPLES`` samples).
    min_diameter_mm : float, mm
        Sections thinner than this are left out (see :func:`design.field.skeleton_sections`).
    name : str, optional
        The mesh's name, used in messages.

    Attributes
    ----------
    mesh, skeleton, name
    sha256 : str
        :func:`mesh_sha256` of the mesh.
    sections : design.field.SectionSamples
    field : design.field.ThicknessField
        Factorized once.
    section_loops : list of (K, 2, 3) float arrays, mm
        The cross-section loop of each kept section (segments), for display.
    section_branch, section_point : (S,) int
        Branch of each section and the index of its sample within that branch.
    vertex_branch : (V,) int
        The branch whose sections alone fix each vertex's value, whatever the update: a vertex with
        ``vertex_branch == b`` changes only when branch b's walls do.  -1 for vertices the field diffuses into,
        and for vertices that sections of several branches reach (at junctions, where the end sections of the
        branches meeting there cut the same faces: about half the fixed vertices of the 5k Armadillo); such a
        vertex takes the smallest of their walls, so which branch gives its value depends on the update
        (:meth:`winning_branch`).
    """

    def __init__(self, mesh, skeleton: Skeleton, *, min_diameter_mm=2.0, name=None):
        short = [i for i, b in enumerate(skeleton.branches) if len(b.points_mm) < MIN_BRANCH_SAMPLES]
        if short:
            raise ValueError(f"branches {short} have fewer than {MIN_BRANCH_SAMPLES} samples: the bending metric "
                             "needs a neighbour on each side of a sample; re-sample the skeleton")
        self.mesh = mesh
        self.skeleton = skeleton
        self.name = name
        self.sha256 = mesh_sha256(mesh)
        self.sections = skeleton_sections(mesh, skeleton, min_diameter_mm=min_diameter_mm)
        self.field = ThicknessField(mesh, self.sections)
        pts, nrm, bi, si = skeleton.points()
        sample = self.sections.sample
        self.section_branch = bi[sample]
        self.section_point = si[sample]
        # the loops again: skeleton_sections keeps only D and the vertices; cutting the kept sections once
        # more (deterministic, about 0.1 s on 43k triangles) leaves field.py's public result as it is
        from design.sections import cross_section

        self.section_loops = [cross_section(mesh, point=pts[k], normal=nrm[k]).loop_mm for k in sample]
        self._sizes = np.array([len(b.points_mm) for b in skeleton.branches])
        self._offsets = np.concatenate([[0], np.cumsum(self._sizes)[:-1]])
        # Eq. 13-14 per section, vectorized over all of them: sample i of a branch uses the segments on either
        # side of it; the end samples copy their neighbour (as bending_metric), i.e. use centre c = clip(i)
        n_b = self._sizes[self.section_branch]
        centre = self._offsets[self.section_branch] + np.clip(self.section_point, 1, n_b - 2)
        self._c = centre
        ra, rb = pts[centre] - pts[centre - 1], pts[centre + 1] - pts[centre]
        self._rest_angle = _angle(ra, rb)
        self._half_length_mm = 0.5 * (np.linalg.norm(ra, axis=1) + np.linalg.norm(rb, axis=1))
        # each section's own sample (global index), where a load's moment is taken, and each sample's branch
        self._g = self._offsets[self.section_branch] + self.section_point
        self._branch_of = bi
        # (section, vertex) pairs of the min rule; a vertex is a branch's own when no other branch reaches it
        self._pair_section = np.concatenate([np.full(len(v), k) for k, v in enumerate(self.sections.vertex_ids)])
        self._pair_vertex = np.concatenate(self.sections.vertex_ids)
        n_v = len(mesh.vertices)
        pair_branch = self.section_branch[self._pair_section]
        lowest = np.full(n_v, np.iinfo(np.int64).max)
        highest = np.full(n_v, -1)
        np.minimum.at(lowest, self._pair_vertex, pair_branch)
        np.maximum.at(highest, self._pair_vertex, pair_branch)
        self.vertex_branch = np.where(lowest == highest, highest, -1).astype(np.int64)
        self._reach_cache: dict = {}

    # --- what depends on the rest skeleton only --------------------------------------------------------------
    @property
    def n_sections(self) -> int:
        return len(self.sections.sample)

    def rest_targets(self) -> list:
        """The rest positions, one (N_b, 3) float array per branch (copies), mm."""
        return [b.points_mm.copy() for b in self.skeleton.branches]

    def _owner(self, key):
        """Per vertex, the branch of the (section, vertex) pair with the smallest ``key``; ties go to the lower
        section index; -1 for vertices no section reaches."""
        order = np.lexsort((self._pair_section, key, self._pair_vertex))
        v = self._pair_vertex[order]
        first = np.concatenate([[True], v[1:] != v[:-1]])
        out = np.full(self.field.n_vertices, -1, dtype=np.int64)
        out[v[first]] = self.section_branch[self._pair_section[order][first]]
        return out

    def winning_branch(self, section_thickness_mm):
        """The branch whose section gives each fixed vertex its value under the min rule of
        :meth:`design.field.ThicknessField.fixed_values`, for one set of section walls.

        Parameters
        ----------
        section_thickness_mm : (S,) float, mm
            E.g. :attr:`FieldUpdate.section_thickness_mm`.

        Returns
        -------
        (V,) int
            -1 for vertices the field diffuses into; equal walls go to the lower section index.
        """
        t = np.asarray(section_thickness_mm, float)
        if t.shape != (self.n_sections,):
            raise ValueError(f"need one wall per section ({self.n_sections}), got shape {t.shape}")
        return self._owner(t[self._pair_section])

    def describe(self) -> dict:
        """The session as docs/studio.md's ``GET /studio/api/sessions/{sid}`` gives it, less the mesh's id,
        name and scale (which the workspace knows): JSON-able."""
        V = np.asarray(self.mesh.vertices, float)
        pts, _, _, _ = self.skeleton.points()
        return json_safe({
            "mesh": {"sha256": self.sha256, "vertices": len(V), "faces": len(self.mesh.faces),
                     "bounds_mm": [V.min(axis=0), V.max(axis=0)]},
            "branches": [{"index": i, "points_mm": b.points_mm, "terminal": bool(b.terminal),
                          "length_mm": b.length_mm,
                          "segment_mm": np.linalg.norm(np.diff(b.points_mm, axis=0), axis=1)}
                         for i, b in enumerate(self.skeleton.branches)],
            "sections": [{"section": k, "branch": int(self.section_branch[k]), "point": int(self.section_point[k]),
                          "diameter_mm": float(self.sections.diameter_mm[k]), "loop_mm": self.section_loops[k]}
                         for k in range(self.n_sections)],
            "vertex_branch": self.vertex_branch,
        })

    # --- targets ---------------------------------------------------------------------------------------------
    def targets_from(self, changed) -> list:
        """Target positions for all branches: the ones given, the rest positions for the others.

        Parameters
        ----------
        changed : dict of int (or a decimal string, as JSON keys are) -> (N_b, 3) float, mm
            Branches that differ from the rest skeleton, each with all its points.

        Returns
        -------
        list of (N_b, 3) float64 arrays, mm, one per branch.

        Raises
        ------
        ValueError
            Naming the branch, for an unknown branch, a wrong shape or a non-finite position.
        """
        out = self.rest_targets()
        for key, pts in dict(changed).items():
            try:
                b = int(key)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"target key {key!r} is not a branch index") from exc
            if not 0 <= b < len(out):
                raise ValueError(f"branch {b} does not exist: the skeleton has {len(out)} branches (0-{len(out) - 1})")
            out[b] = self._check_branch_target(b, pts)
        return out

    def _check_branch_target(self, b, pts):
        n = int(self._sizes[b])
        try:
            a = np.array(pts, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"branch {b}: the target must be ({n}, 3) numbers, mm ({exc})") from exc
        if a.shape != (n, 3):
            raise ValueError(f"branch {b}: the target must be ({n}, 3) positions in mm (one per rest sample), "
                             f"got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"branch {b}: the target holds non-finite positions")
        return a

    def _check_targets(self, targets):
        if isinstance(targets, dict):
            return self.targets_from(targets)
        targets = list(targets)
        if len(targets) != len(self._sizes):
            raise ValueError(f"need a target for each of the {len(self._sizes)} branches, got {len(targets)}")
        return [self._check_branch_target(b, p) for b, p in enumerate(targets)]

    def _check_loads(self, loads):
        out = [Load.from_json(ld) for ld in loads]
        for ld in out:
            if not 0 <= ld.branch < len(self._sizes):
                raise ValueError(f"the load's branch {ld.branch} does not exist (the skeleton has {len(self._sizes)})")
        return out

    # --- the update ------------------------------------------------------------------------------------------
    def metric_per_mm(self, targets):
        """The Eq. 13-14 metric at each section for full per-branch targets: (S,) float, rad/mm.

        The same value as :func:`design.field.bending_metric` at the section's sample, for all sections at once.
        """
        q = np.concatenate(targets)
        c = self._c
        ta, tb = q[c] - q[c - 1], q[c + 1] - q[c]
        return np.abs(self._rest_angle - _angle(ta, tb)) / self._half_length_mm

    def _reach(self, model) -> _Reach:
        """The model's printable range and what it gives at its ends, per section (cached per model object)."""
        hit = self._reach_cache.get(id(model))
        if hit is not None and hit[0] is model:
            return hit[1]
        d = self.sections.diameter_mm
        # the bounds' own extrapolation warnings are not the design's: a D outside the campaign is flagged
        # EXTRAPOLATES per section instead
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ExtrapolationWarning)
            lo, hi = (np.asarray(v, float) for v in np.broadcast_arrays(*model.thickness_bounds_mm(d)))
            m = np.asarray(model.metric_per_mm(np.concatenate([d, d]), np.concatenate([lo, hi])), float)
            t2 = np.concatenate([lo, hi])
            ei = (np.asarray(model.effective_modulus_mpa(np.concatenate([d, d]), t2), float)
                  * mechanics.second_moment_mm4(np.concatenate([d, d]), t2))
        s = len(d)
        reach = _Reach(lo, hi, m[:s], m[s:], ei[:s], ei[s:])
        if len(self._reach_cache) >= _MODEL_CACHE_SIZE:
            self._reach_cache.pop(next(iter(self._reach_cache)))
        self._reach_cache[id(model)] = (model, reach)
        return reach

    def update(self, model: StudioModel, targets, *, method="local", loads=(),
               min_metric_per_mm=MIN_METRIC_PER_MM) -> FieldUpdate:
        """The wall field for a target (and tip loads): per-section walls, flags, the per-vertex field.

        ``local`` is the paper's Eq. 13-14 per section: t = t(D, max(M, floor)) with the model's inverse, as
        :func:`design.field.section_thickness`.

        ``load-aware``, on each branch with a :class:`Load` (several loads on one branch add up):

        - the branch is a cantilever supported (clamped, rigid) at its first sample, the root: for a limb the
          junction with the body; the force acts at its last sample with a fixed direction (a dead load);
        - the bending moment at section i is that of the force about the sample in the TARGET shape,
          m_i = |(p_tip - p_i) x F| with its component along the target tangent removed (that part twists the
          limb and is ignored: no torsion model), N mm;
        - linear moment-curvature: the section needs EI_i = m_i / kappa_i, kappa_i the Eq. 13-14 metric (the
          change of curvature from rest, rad/mm), floored at ``min_metric_per_mm``;
        - E from the model: its effective modulus, defined so that E(D, t) I(D, t) = F L^2 / alpha(M(D, t) L)
          under the model's load case (F, L).  The wall that gives EI_i is therefore the model's wall for the
          metric of a uniform tube of stiffness EI_i under that load case, M = phi(F L^2 / EI_i) / L: the same
          wall as ``design.tube``'s bisection on E I = EI, in one vectorized model call.  EI_i is clipped to
          the printable range first (the stiffness of the thinnest and the thickest wall at D);
        - where m_i is under ``design.tube.DETERMINED_MOMENT_FRAC`` of the branch's largest moment (near the
          tip) the target no longer determines the wall: from the last section where it does to the tip the
          wall is held at that section's value, and those sections are not flagged (as ``design.tube``);
        - not carried over: the load's moment on the parent chain (the branches between this root and the
          body carry it too, but keep their local metric), the compliance of the support, self-weight.

        Where the paper is vague: its model's M is the mean curvature phi / s of uniform tubes under the rig's
        tip load, and Eq. 13-14 set it equal to a local change of curvature whatever the load along the limb
        (the reason the local method misses tip-loaded targets, ``design.tube``); it says nothing of the load a
        limb carries in use, so the load-aware method and its assumptions above are ours.

        Flags per section (bits of ``section_flags``, ``by`` the ratio > 1 of the first one set):

        - ``SOFT``: asks for a softer wall than the thinnest printable, by more than
          ``design.tube.SHORTFALL_FRAC``: local M / M(D, lo); load-aware EI(lo) / EI wanted;
        - ``STIFF``: stiffer than the thickest: local M(D, hi) / M, only for sections asked to bend
          (M >= ``min_metric_per_mm``; the others just get the thickest wall); load-aware EI wanted / EI(hi),
          also where the loaded target does not bend (asking a loaded limb to stay straight is too stiff);
        - ``EXTRAPOLATES``: the model is queried outside its campaign: D outside the envelope's
          ``diameter_range_mm``, or, for a section asked to bend, the queried M outside ``metric_range_per_mm``;
          by = how far outside, as a ratio (e.g. D / D_max).

        Per-vertex flags: for each bit set anywhere, the 0/1 section indicator interpolated by the same
        factorized field (its min rule: a vertex that flagged and unflagged sections share is not marked),
        > 0.5 marks the vertex.

        Parameters
        ----------
        model : StudioModel
            E.g. a ``design.models.ThicknessModel``; treated as immutable (its per-section bounds are cached).
        targets : list of (N_b, 3) float, mm, one per branch; or a dict of the changed branches only
            (see :meth:`targets_from`).
        method : "local" or "load-aware"
        loads : sequence of Load (or ``{"branch", "force_n"}`` dicts)
            Used by "load-aware" only (and validated for both).
        min_metric_per_mm : float, rad/mm
            Below it a section is not asked to bend.

        Returns
        -------
        FieldUpdate

        Raises
        ------
        ValueError
            For a bad method, target or load, or a model that answers walls that are not finite and positive.

        Notes
        -----
        The model's warnings are collected with ``warnings.catch_warnings``, which changes process-wide state:
        run the updates of a session from one thread at a time.
        """
        start = time.perf_counter()
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}: use one of {', '.join(METHODS)}")
        targets = self._check_targets(targets)
        loads = self._check_loads(loads)
        reach = self._reach(model)
        env = model.envelope
        d = self.sections.diameter_mm
        m_asked = self.metric_per_mm(targets)
        bent = m_asked >= min_metric_per_mm
        m_query = np.maximum(m_asked, min_metric_per_mm)
        ratio = np.ones((3, len(d)))  # soft, stiff, extrapolates: how far beyond, > 1 where flagged
        with np.errstate(divide="ignore"):
            ratio[0] = np.where(m_asked > reach.m_soft * (1 + SHORTFALL_FRAC), m_asked / reach.m_soft, 1.0)
            ratio[1] = np.where(bent & (m_asked < reach.m_stiff * (1 - SHORTFALL_FRAC)),
                                reach.m_stiff / m_query, 1.0)
        force = {}
        for ld in loads:  # several loads on one branch act at the same tip: they add up
            force[ld.branch] = force.get(ld.branch, 0.0) + ld.force_n
        aware = np.zeros(len(d), bool)
        moment = np.zeros(len(d))
        held, notes = {}, []
        if method == "load-aware" and force:
            la = self._load_aware(model, reach, targets, force, m_query)
            m_query[la.rows] = la.m_query
            ratio[0, la.rows], ratio[1, la.rows] = la.soft, la.stiff
            bent[la.rows] = la.determined  # a held tip is not asked anything of its own
            aware[la.rows] = True
            moment[la.rows] = la.moment_n_mm
            held, notes = la.held, la.notes
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            t = np.asarray(model.thickness_mm(d, m_query), dtype=float)
        if t.shape != d.shape or not np.all(np.isfinite(t)) or np.any(t <= 0):
            raise ValueError("the thickness model returned non-positive or non-finite walls for "
                             f"{int(np.sum(~np.isfinite(t) | (t <= 0)))} sections; check its range")
        for last, rows in held.items():  # load-aware: the wall beyond the last determined section is held,
            t[rows] = np.clip(t[last], reach.lo_mm[rows], reach.hi_mm[rows])  # inside each one's own range
        # a section too thin for any printable wall around the bore (hi < t_min) is printed solid, t = D/2:
        # the model's answer there (the thickest wall that keeps the bore, thinner than t_min) suits a tube,
        # which must keep its bore, not a limb of a free-form part, which the printer cannot wall that thin
        # but can fill (the paper leaves the tips of limbs solid)
        solid = reach.hi_mm < env.t_min_mm * (1 - 1e-9)
        t[solid] = d[solid] / 2
        d0, d1 = env.diameter_range_mm
        q0, q1 = env.metric_range_per_mm
        out_d = np.maximum(d / d1, d0 / d)
        out_m = np.where(bent, np.maximum(m_query / q1, q0 / m_query), 1.0)
        far = np.maximum(out_d, out_m)
        ratio[2] = np.where((out_d > 1 + 1e-9) | (out_m > 1 + 1e-9), far, 1.0)
        bits = np.array([SOFT, STIFF, EXTRAPOLATES], dtype=np.uint8)[:, None]
        flags = np.bitwise_or.reduce(np.where(ratio > 1.0, bits, 0).astype(np.uint8), axis=0)
        first = np.argmax(ratio > 1.0, axis=0)
        by = np.where(flags > 0, ratio[first, np.arange(len(d))], 1.0)
        thickness = self.field.solve(t)
        vflags = np.zeros(self.field.n_vertices, np.uint8)
        for bit in (SOFT, STIFF, EXTRAPOLATES):
            on = (flags & bit) != 0
            if np.any(on):  # an all-zero indicator interpolates to zero: no solve needed
                vflags[self.field.solve(on.astype(float)) > _VERTEX_FLAG_LEVEL] |= bit
        regions = self._regions(flags, ratio, aware, reach, force, m_query, model) + self._solid_regions(solid, env)
        msgs = list(dict.fromkeys(notes + [str(w.message) for w in caught]))
        return FieldUpdate(
            method=method, thickness_mm=thickness, vertex_flags=vflags, section_branch=self.section_branch.copy(),
            diameter_mm=d.copy(), metric_per_mm=m_asked, section_thickness_mm=t, section_flags=flags,
            section_by=by, section_moment_n_mm=moment, regions=regions,
            legend_mm=(float(env.t_min_mm), float(env.t_max_mm)), warnings=msgs,
            elapsed_ms=(time.perf_counter() - start) * 1e3,
        )

    def _load_aware(self, model, reach, targets, force, kappa) -> _LoadAware:
        """EI = m / kappa on the loaded sections (see :meth:`update`).

        Takes the model, its :class:`_Reach`, the checked targets, the summed force per loaded branch
        ({branch: (3,) N}) and the floored Eq. 13-14 metric (S,) rad/mm; returns a :class:`_LoadAware`.
        """
        q = np.concatenate(targets)
        rows = np.flatnonzero(np.isin(self.section_branch, list(force)))
        b = self.section_branch[rows]
        f = np.array([force[int(x)] for x in b]).reshape(-1, 3)
        tip = q[self._offsets[b] + self._sizes[b] - 1]
        m = self._bending_moment(q, tip, f, self._g[rows])
        # an end sample has no turning angle of its own and copies its neighbour's metric (Eq. 13-14 here), so it
        # copies its neighbour's stiffness m / kappa too: the moment where that metric was measured
        m_metric = self._bending_moment(q, tip, f, self._c[rows])
        keep = np.ones(len(rows), bool)
        determined = np.zeros(len(rows), bool)
        held, notes = {}, []
        for br in sorted(force):
            on = b == br
            if not np.any(on):
                continue
            det = m[on] > DETERMINED_MOMENT_FRAC * m[on].max()
            if not np.any(det):  # the force points along the branch from every section: no bending moment
                notes.append(f"branch {br}: its load makes no bending moment about its sections; "
                             "the local metric is used there")
                keep[on] = False
                continue
            determined[on] = det
            idx = rows[on]
            last = int(np.flatnonzero(det)[-1])
            if last < len(idx) - 1:
                held[int(idx[last])] = idx[last + 1:]
        rows, m, m_metric, determined = rows[keep], m[keep], m_metric[keep], determined[keep]
        with np.errstate(divide="ignore"):
            ei_want = m_metric / kappa[rows]  # N mm^2; 0 where the moment vanishes
        lo, hi = reach.ei_lo[rows], reach.ei_hi[rows]
        ei = np.clip(ei_want, lo, hi)
        alpha = np.minimum(model.force_n * model.free_length_mm**2 / ei, ALPHA_MAX)
        m_query = mechanics.tip_angle_for_alpha(alpha) / model.free_length_mm
        with np.errstate(divide="ignore"):
            soft = np.where(determined & (ei_want < lo * (1 - SHORTFALL_FRAC)), lo / ei_want, 1.0)
        stiff = np.where(determined & (ei_want > hi * (1 + SHORTFALL_FRAC)), ei_want / hi, 1.0)
        return _LoadAware(rows, m, m_query, soft, stiff, determined, held, notes)

    def _bending_moment(self, q, tip, force, samples):
        """|moment| (N mm) of tip forces about target samples, its part along the target tangent (torsion) removed.

        ``q`` (P, 3) stacked target positions, mm; ``tip``, ``force`` (R, 3) mm and N; ``samples`` (R,) global
        sample indices."""
        moment = np.cross(tip - q[samples], force)
        b = self._branch_of[samples]
        nxt = np.minimum(samples + 1, self._offsets[b] + self._sizes[b] - 1)
        prv = np.maximum(samples - 1, self._offsets[b])
        tan = q[nxt] - q[prv]  # central differences, one-sided at the ends
        tan /= np.maximum(np.linalg.norm(tan, axis=1, keepdims=True), NORM_FLOOR)
        return np.linalg.norm(moment - np.einsum("ij,ij->i", moment, tan)[:, None] * tan, axis=1)

    def _solid_regions(self, solid, env):
        """Runs of sections printed solid (no printable wall around the bore), one notice each."""
        out, d = [], self.sections.diameter_mm
        idx = np.flatnonzero(solid)
        for run in np.split(idx, np.flatnonzero((np.diff(idx) != 1) | (np.diff(self.section_branch[idx]) != 0)) + 1):
            if not len(run):
                continue
            br, s, e = int(self.section_branch[run[0]]), int(run[0]), int(run[-1])
            where = f"branch {br}, section {s}" if s == e else f"branch {br}, sections {s}-{e}"
            out.append({"kind": "solid", "branch": br, "sections": run.tolist(), "worst": float(d[run].min()),
                        "message": f"{where}: D {d[run].min():.1f}-{d[run].max():.1f} mm leaves no printable wall "
                                   f"({env.t_min_mm:g} mm or more) around the {env.min_bore_mm:g} mm bore: "
                                   "printed solid"})
        return out

    def _regions(self, flags, ratio, aware, reach, force, m_query, model):
        """Contiguous runs of flagged sections along each branch, with a sentence each (units, by how much)."""
        env = model.envelope
        d = self.sections.diameter_mm
        out = []
        for k, (bit, kind) in enumerate(_KINDS):
            on = (flags & bit) != 0
            s = 0
            n = len(on)
            while s < n:
                if not on[s]:
                    s += 1
                    continue
                e = s
                while e + 1 < n and on[e + 1] and self.section_branch[e + 1] == self.section_branch[s]:
                    e += 1
                run = np.arange(s, e + 1)
                w = int(run[np.argmax(ratio[k, run])])
                worst = float(ratio[k, w])
                br = int(self.section_branch[s])
                where = f"branch {br}, section {s}" if s == e else f"branch {br}, sections {s}-{e}"
                if kind == "extrapolates":
                    d0, d1 = env.diameter_range_mm
                    q0, q1 = env.metric_range_per_mm
                    if max(d[w] / d1, d0 / d[w]) >= worst * (1 - 1e-12):
                        what = (f"D {d[w]:.1f} mm lies {worst:.3g}x outside the campaign's diameters "
                                f"{d0:g}-{d1:g} mm")
                    else:
                        what = (f"M {m_query[w]:.3g} rad/mm lies {worst:.3g}x outside the campaign's metrics "
                                f"{q0:.3g}-{q1:.3g} rad/mm")
                    msg = f"{where}: the model extrapolates, {what}"
                elif aware[w]:
                    f_n = float(np.linalg.norm(force[br]))
                    bound = (f"the thinnest printable ({reach.lo_mm[w]:.2f} mm at D {d[w]:.1f} mm)" if bit == SOFT
                             else f"the thickest printable ({reach.hi_mm[w]:.2f} mm at D {d[w]:.1f} mm)")
                    how = "softer" if bit == SOFT else "stiffer"
                    msg = (f"{where}: under its {f_n:.3g} N tip load, asks for a wall {worst:.3g}x {how} in EI "
                           f"than {bound}")
                elif bit == SOFT:
                    msg = (f"{where}: asks for a wall {worst:.3g}x softer than the thinnest printable "
                           f"({reach.lo_mm[w]:.2f} mm at D {d[w]:.1f} mm)")
                else:
                    msg = (f"{where}: asks for a wall {worst:.3g}x stiffer than the thickest printable "
                           f"({reach.hi_mm[w]:.2f} mm at D {d[w]:.1f} mm)")
                out.append({"kind": kind, "branch": br, "sections": run.tolist(), "worst": worst, "message": msg})
                s = e + 1
        return out


# --- the design document ------------------------------------------------------------------------------------
class DesignDocumentError(ValueError):
    """A design document that cannot be used with a session (the message says why and what to do)."""


def design_document(session: DesignSession, *, mesh_name, targets, loads, free_branches, model_id, model,
                    model_sha256, method, field: FieldUpdate | None = None, scale=None) -> dict:
    """The design as a JSON-able document (schema ``bendlab.studio-design/1``, docs/studio.md).

    Parameters
    ----------
    session : DesignSession
    mesh_name : str
        The mesh's name (as the workspace lists it).
    targets : list of (N_b, 3) float, mm, one per branch; or a dict of the changed branches
    loads : sequence of Load (or ``{"branch", "force_n"}`` dicts), N
    free_branches : sequence of int
        Branches the designer left free, as the page keeps them.
    model_id, model_sha256 : str
        The model file's id (stem) and hash.
    model : StudioModel
        The model itself (method and load case are recorded).
    method : "local" or "load-aware"
    field : FieldUpdate, optional
        The update of this design, for its wall range; computed when not given.
    scale : float, optional
        The factor the mesh file was scaled by (``scale_to_mm`` for the example), None for meshes in mm.

    Returns
    -------
    dict
        Strict-JSON-able (no NaN or infinity).
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}: use one of {', '.join(METHODS)}")
    targets = session._check_targets(targets)
    loads = session._check_loads(loads)
    free = _check_free(free_branches, len(session.skeleton.branches))
    if field is None:
        field = session.update(model, targets, method=method, loads=loads)
    elif field.thickness_mm.shape != (session.field.n_vertices,):
        raise ValueError(f"the field has {field.thickness_mm.shape} values, the session's mesh "
                         f"{session.field.n_vertices} vertices: it is another session's update")
    return json_safe({
        "schema": SCHEMA, "software": software_version(), "created": utc_now(),
        "mesh": {"name": str(mesh_name), "sha256": session.sha256, "scale": None if scale is None else float(scale),
                 "vertices": int(session.field.n_vertices), "faces": int(len(session.mesh.faces))},
        "skeleton": session.skeleton.to_json_dict(),
        "targets": [t.tolist() for t in targets],
        "free_branches": free,
        "loads": [ld.to_json_dict() for ld in loads],
        "model": {"id": str(model_id), "sha256": None if model_sha256 is None else str(model_sha256),
                  "method": str(model.method), "force_n": float(model.force_n),
                  "free_length_mm": float(model.free_length_mm)},
        "method": method,
        "thickness_mm": {"min": float(field.thickness_mm.min()), "max": float(field.thickness_mm.max())},
    })


def skeleton_from_document(doc) -> Skeleton:
    """The rest skeleton a design document was made on (to open its mesh with that skeleton).

    Raises
    ------
    DesignDocumentError
        When the document holds no readable ``bendlab.skeleton/1`` skeleton.
    """
    data = doc.get("skeleton") if isinstance(doc, dict) else None
    try:
        return skeleton_from_dict(data, where="the design's skeleton")
    except SkeletonError as exc:
        raise DesignDocumentError(str(exc)) from exc


def read_design_document(doc, session: DesignSession) -> dict:
    """Read a design document back for a session, refusing one made for another mesh or skeleton.

    Parameters
    ----------
    doc : dict
        As :func:`design_document` wrote it (after a JSON round trip).
    session : DesignSession

    Returns
    -------
    dict
        ``targets`` (list of (N_b, 3) float arrays, mm), ``loads`` (list of Load), ``free_branches`` (list of
        int), ``model_id``, ``model_sha256``, ``method``.

    Raises
    ------
    DesignDocumentError
        (a ValueError) for a wrong schema, another mesh (by hash), another rest skeleton, or malformed entries.
    """
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        got = doc.get("schema") if isinstance(doc, dict) else type(doc).__name__
        raise DesignDocumentError(f"not a studio design: schema must be {SCHEMA!r}, got {got!r}")
    mesh = doc.get("mesh")
    if not isinstance(mesh, dict) or not isinstance(mesh.get("sha256"), str):
        raise DesignDocumentError("the design names no mesh (mesh.sha256 missing)")
    if mesh["sha256"] != session.sha256:
        this = f"{session.name} " if session.name else ""
        raise DesignDocumentError(
            f"the design is for mesh {mesh.get('name')!r} sha256 {mesh['sha256'][:12]}..., this is "
            f"{this}sha256 {session.sha256[:12]}...: open the mesh the design was made on (same file, same scale)")
    theirs = skeleton_from_document(doc)
    ours = session.skeleton
    if len(theirs.branches) != len(ours.branches):
        raise DesignDocumentError(f"the design's rest skeleton has {len(theirs.branches)} branches, this session's "
                                  f"{len(ours.branches)}: open the mesh with the design's skeleton "
                                  "(skeleton_from_document)")
    for i, (a, b) in enumerate(zip(theirs.branches, ours.branches)):
        if a.points_mm.shape != b.points_mm.shape:
            raise DesignDocumentError(f"the design's rest skeleton branch {i} has {len(a.points_mm)} points, this "
                                      f"session's {len(b.points_mm)}: open the mesh with the design's skeleton")
        off = float(np.max(np.abs(a.points_mm - b.points_mm)))
        if not off <= _SKELETON_MATCH_MM:
            raise DesignDocumentError(f"the design's rest skeleton branch {i} lies up to {off:.3g} mm from this "
                                      "session's (a recomputed skeleton?): open the mesh with the design's skeleton")
    n = len(ours.branches)
    targets = doc.get("targets")
    if not isinstance(targets, list) or len(targets) != n:
        raise DesignDocumentError(f"the design's targets must be a list of {n} branches' points, got "
                                  f"{len(targets) if isinstance(targets, list) else type(targets).__name__}")
    loads = doc.get("loads", [])
    if not isinstance(loads, list):
        raise DesignDocumentError("the design's loads must be a list of {'branch', 'force_n'}")
    model = doc.get("model")
    if not isinstance(model, dict) or not isinstance(model.get("id"), str):
        raise DesignDocumentError("the design names no model (model.id missing)")
    method = doc.get("method")
    if method not in METHODS:
        raise DesignDocumentError(f"the design's method must be one of {', '.join(METHODS)}, got {method!r}")
    try:
        checked = session._check_targets(targets)
        loads = session._check_loads(loads)
        free = _check_free(doc.get("free_branches", []), n)
    except ValueError as exc:
        raise DesignDocumentError(f"the design's entries are malformed: {exc}") from exc
    sha = model.get("sha256")
    return {"targets": checked, "loads": loads, "free_branches": free, "model_id": model["id"],
            "model_sha256": None if sha is None else str(sha), "method": method}


def _check_free(free_branches, n):
    """Free branches as a sorted list of distinct ints in 0..n-1."""
    try:
        free = sorted({int(b) for b in free_branches if int(b) == b})
        if len(free) != len(set(free_branches)):
            raise ValueError("not all integers")
    except (TypeError, ValueError) as exc:
        raise ValueError(f"free_branches must be branch indices, got {free_branches!r}") from exc
    bad = [b for b in free if not 0 <= b < n]
    if bad:
        raise ValueError(f"free branches {bad} do not exist (the skeleton has {n} branches)")
    return free
