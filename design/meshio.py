"""Load and check meshes for hollowing: STL, OBJ, PLY, OFF, 3MF (trimesh), without silent merging.

A mesh is used only when it is closed (every edge in exactly two faces), consistently oriented with outward
normals, free of degenerate faces and of self-intersections (exact predicates, libigl).  Otherwise it is
refused with a :class:`MeshError` that says which check failed, how often and where (a few face ids), or,
when ``repair=True``, repaired and the repair reported.  STL stores every triangle with its own corners, so
its exactly coincident corners are joined (that is the format, not a repair) and the count is reported.

Hostile files are refused before they are parsed: a binary STL is read here (not by trimesh, which takes a
binary file whose header count disagrees with its size for ASCII and tries to decode it as text), its
header count is checked against its size, and every file is bounded by ``max_triangles``.
"""

from __future__ import annotations

import logging
import struct
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from design.tolerances import DEGENERATE_AREA_REL

log = logging.getLogger(__name__)

FORMATS = (".stl", ".obj", ".ply", ".off", ".3mf")
#: The most triangles a mesh file may hold.  A printed test part is well under 2 million; at 10 million the
#: watertightness and self-intersection checks already need minutes and several GB, so more is refused
#: before parsing rather than after an out-of-memory.
DEFAULT_MAX_TRIANGLES = 10_000_000
#: A binary STL: 80-byte header, uint32 triangle count, then 50 bytes per triangle (normal, three corners,
#: attribute word), little-endian.
_STL_HEADER_BYTES = 84
_STL_RECORD = np.dtype([("normal", "<f4", (3,)), ("corners", "<f4", (3, 3)), ("attribute", "<u2")])
#: Text formats (ASCII STL, OBJ, ASCII PLY, OFF) take more than 50 and rarely more than 250 bytes per
#: triangle; a file larger than this many bytes per allowed triangle is refused unread.
_TEXT_BYTES_PER_TRIANGLE = 250


class MeshError(ValueError):
    """The mesh cannot be used; ``problems`` maps each failed check to its details."""

    def __init__(self, message, problems=None):
        super().__init__(message)
        self.problems = problems or {}


def _merge_exact(mesh):
    """Join vertices with bit-identical coordinates; returns (mesh, number merged)."""
    V = np.asarray(mesh.vertices)
    uniq, inv = np.unique(V, axis=0, return_inverse=True)
    n = len(V) - len(uniq)
    if n == 0:
        return mesh, 0
    return trimesh.Trimesh(uniq, inv.reshape(-1)[mesh.faces], process=False), n


@dataclass(frozen=True)
class EdgeTable:
    """The face corners' edges of a triangle mesh, grouped by undirected edge (one sort of integer keys).

    Edge ``e = 3 f + j`` runs from ``F[f, j]`` to ``F[f, (j + 1) % 3]`` (trimesh's ``edges`` order).

    Attributes
    ----------
    order : (3M,) int64
        Directed edge ids sorted by undirected edge (ties by direction: low -> high first; in no particular
        order beyond that).
    starts : (E,) int64
        Where each undirected edge's run starts in ``order``.
    counts : (E,) int64
        Faces on each undirected edge (2 on a closed manifold).
    forward : (3M,) bool
        Per entry of ``order``: the edge runs from its lower to its higher vertex id.
    degenerate : (3M,) bool
        Per entry of ``order``: both ends are the same vertex.
    """

    order: np.ndarray
    starts: np.ndarray
    counts: np.ndarray
    forward: np.ndarray
    degenerate: np.ndarray

    @property
    def watertight(self) -> bool:
        """Every edge in exactly two faces (trimesh's ``is_watertight``; False for no faces)."""
        return bool(len(self.counts)) and bool(np.all(self.counts == 2))

    @property
    def winding_consistent(self) -> bool:
        """Every edge shared by exactly two faces is used once in each direction (trimesh's
        ``is_winding_consistent``, which looks only at those edges; False for no faces)."""
        if not len(self.counts):
            return False
        pair = self.starts[self.counts == 2]
        # sorted by direction within a run: a reversed pair is (forward, backward); (a, a) edges pass
        ok = (self.forward[pair] & ~self.forward[pair + 1]) | self.degenerate[pair]
        return bool(np.all(ok))

    def face_components(self, n_faces: int) -> int:
        """Connected components of faces joined across shared edges (igl's ``facet_components``)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        if n_faces == 0:
            return 0
        # every face on an edge is joined to the first face on it: the same components as all pairs
        group = np.repeat(np.arange(len(self.counts)), self.counts)
        first = (self.order[self.starts] // 3)[group]
        other = self.order // 3
        graph = coo_matrix((np.ones(len(other), np.int8), (first, other)), shape=(n_faces, n_faces))
        return int(connected_components(graph, directed=False)[0])


def edge_table(faces) -> EdgeTable:
    """Group the edges of ``faces`` (M, 3) int by undirected edge; see :class:`EdgeTable`.

    One sort of int64 keys (low id, high id, direction), instead of row hashing or ``np.unique`` on rows.

    Examples
    --------
    >>> import trimesh
    >>> t = edge_table(trimesh.creation.box().faces)
    >>> t.watertight, t.winding_consistent, t.face_components(12)
    (True, True, 1)
    """
    F = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    a = F.ravel()
    b = F[:, [1, 2, 0]].ravel()
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    n = int(hi.max()) + 1 if len(hi) else 1
    if n > 2**30:
        raise MeshError(f"too many vertices for the edge table ({n})")
    # (lo, hi, backward) in one key; lo * n + hi < 2^60 for n <= 2^30
    key = (lo * n + hi) * 2 + (a > b)
    order = np.argsort(key)  # no need for a stable sort: nothing below depends on the order within a run
    ks = key[order] >> 1
    new = np.ones(len(ks), bool)
    new[1:] = ks[1:] != ks[:-1]
    starts = np.flatnonzero(new)
    counts = np.diff(np.append(starts, len(ks)))
    return EdgeTable(order=order, starts=starts, counts=counts, forward=(a < b)[order], degenerate=(a == b)[order])


def cross(a, b):
    """Row-wise cross product of (N, 3) arrays, as ``np.cross`` computes it (the same products, so the same
    bits) without its temporaries: about ten times faster on a million rows."""
    out = np.empty(np.broadcast_shapes(np.shape(a), np.shape(b)))
    np.subtract(a[:, 1] * b[:, 2], a[:, 2] * b[:, 1], out=out[:, 0])
    np.subtract(a[:, 2] * b[:, 0], a[:, 0] * b[:, 2], out=out[:, 1])
    np.subtract(a[:, 0] * b[:, 1], a[:, 1] * b[:, 0], out=out[:, 2])
    return out


def volume(vertices, faces) -> float:
    """Signed volume enclosed by a closed triangle mesh (divergence theorem), in the vertices' unit cubed."""
    V = np.asarray(vertices, dtype=float)
    F = np.asarray(faces)
    if len(F) == 0:
        return 0.0
    return float(np.einsum("ij,ij->i", V[F[:, 0]], cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6.0)


def inspect_mesh(mesh, *, max_ids=5) -> dict:
    """Every check on a mesh, as a dict of problem -> details (empty when the mesh is fine).

    Parameters
    ----------
    mesh : trimesh.Trimesh
    max_ids : int
        How many example face ids to list per problem.

    Returns
    -------
    dict

    Examples
    --------
    >>> import trimesh
    >>> inspect_mesh(trimesh.creation.box())
    {}
    >>> open_box = trimesh.Trimesh(trimesh.creation.box().vertices, trimesh.creation.box().faces[1:])
    >>> sorted(inspect_mesh(open_box))
    ['not_watertight']
    """
    problems = {}
    F = np.asarray(mesh.faces, dtype=np.int64)
    V = np.asarray(mesh.vertices, dtype=float)
    if len(F) == 0 or len(V) == 0:
        return {"empty": {"count": 0, "message": "the file holds no triangles"}}
    if not np.all(np.isfinite(V)):
        bad = np.flatnonzero(~np.all(np.isfinite(V), axis=1))
        return {"non_finite_vertices": {"count": int(len(bad)), "vertex_ids": bad[:max_ids].tolist()}}
    scale = float(np.ptp(V, axis=0).max()) or 1.0
    area2 = np.linalg.norm(cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    repeated = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    degenerate = np.flatnonzero(repeated | (area2 <= DEGENERATE_AREA_REL * scale * scale))
    if len(degenerate):
        problems["degenerate_faces"] = {"count": int(len(degenerate)), "face_ids": degenerate[:max_ids].tolist()}
    # edges: each undirected edge must be used by exactly two faces, once in each direction
    et = edge_table(F)
    per_entry = np.repeat(et.counts, et.counts)
    bad_edge = per_entry != 2
    if bad_edge.any():
        faces_bad = np.unique(et.order[bad_edge] // 3)
        problems["not_watertight"] = {
            "boundary_edges": int((et.counts == 1).sum()), "non_manifold_edges": int((et.counts > 2).sum()),
            "face_ids": faces_bad[:max_ids].tolist()}
    # the same directed edge twice: the faces on it disagree about orientation.  Within a run the entries
    # are sorted low -> high first, so the directed edges are the runs of equal (edge, direction).
    direction = et.forward & ~et.degenerate
    new = np.ones(len(direction), bool)
    new[1:] = direction[1:] != direction[:-1]
    new[et.starts] = True
    dstarts = np.flatnonzero(new)
    dcounts = np.diff(np.append(dstarts, len(direction)))
    if (dcounts > 1).any():
        dup = np.repeat(dcounts > 1, dcounts)
        faces_bad = np.unique(et.order[dup] // 3)
        problems["inconsistent_orientation"] = {"edges": int((dcounts > 1).sum()),
                                                "face_ids": faces_bad[:max_ids].tolist()}
    if "not_watertight" not in problems and "inconsistent_orientation" not in problems:
        vol = volume(V, F)
        if vol < 0:
            problems["inside_out"] = {"volume_mm3": vol, "message": "all normals point inward"}
    pairs = self_intersection_pairs(V, F)
    if len(pairs):
        problems["self_intersections"] = {"face_pairs": int(len(pairs)), "examples": pairs[:max_ids].tolist()}
    return problems


#: Results of :func:`self_intersection_pairs` kept, by content: the mesh checked on loading is tested again
#: as the outer surface of its hollowed result.
_PAIRS_MEMO: OrderedDict = OrderedDict()
_PAIRS_MEMO_SIZE = 4


def self_intersection_pairs(vertices, faces) -> np.ndarray:
    """Every self-intersecting face pair (libigl's exact predicates), (K, 2) int64 rows (low, high), sorted.

    The last few answers are remembered by a hash of the arrays' bytes, so the same mesh is not tested twice
    in one process (the same bytes give the same answer).

    Examples
    --------
    >>> import trimesh
    >>> box = trimesh.creation.box()
    >>> self_intersection_pairs(box.vertices, box.faces).shape
    (0, 2)
    """
    import hashlib

    import igl.predicates

    V = np.ascontiguousarray(vertices, dtype=float)
    F = np.ascontiguousarray(faces, dtype=np.int64)
    key = hashlib.blake2b(repr((V.shape, F.shape)).encode() + V.tobytes() + F.tobytes(), digest_size=20).digest()
    hit = _PAIRS_MEMO.get(key)
    if hit is not None:
        return hit.copy()
    _, pairs, _ = igl.predicates.find_self_intersections(V, F)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if len(pairs):  # igl's order depends on its threads
        pairs = np.unique(np.sort(pairs, axis=1), axis=0)
    _PAIRS_MEMO[key] = pairs
    while len(_PAIRS_MEMO) > _PAIRS_MEMO_SIZE:
        _PAIRS_MEMO.popitem(last=False)
    return pairs.copy()


def _describe(problems) -> str:
    parts = []
    for name, info in problems.items():
        detail = ", ".join(f"{k} {v}" for k, v in info.items())
        parts.append(f"{name.replace('_', ' ')} ({detail})")
    return "; ".join(parts)


def repair_mesh(mesh, problems, *, max_rounds=30):
    """Repair what :func:`inspect_mesh` found; returns (mesh, list of what was done).

    Degenerate and duplicate faces are removed, near-coincident vertices merged, holes filled, winding
    made consistent and outward.  Self-intersecting faces (scan folds, touching toes) are relaxed apart:
    the vertices of intersecting faces and their neighbours are moved by local Laplacian smoothing, a few
    passes at a time, until the exact test finds none; the largest vertex move is reported.
    """
    done = []
    m = mesh.copy()
    if "degenerate_faces" in problems or "not_watertight" in problems:
        n0 = len(m.vertices)
        m.merge_vertices()
        if len(m.vertices) < n0:
            done.append(f"merged {n0 - len(m.vertices)} near-coincident vertices")
        f0 = len(m.faces)
        m.update_faces(m.nondegenerate_faces())
        m.update_faces(m.unique_faces())
        m.remove_unreferenced_vertices()
        if len(m.faces) < f0:
            done.append(f"removed {f0 - len(m.faces)} degenerate or duplicate faces")
        if not m.is_watertight:
            trimesh.repair.fill_holes(m)
            done.append("filled holes")
    if not m.is_winding_consistent:
        trimesh.repair.fix_winding(m)
        done.append("made the winding consistent")
    if m.is_watertight and m.volume < 0:
        m.invert()
        done.append("turned the normals outward")
    if "self_intersections" in problems:
        m, info = _relax_self_intersections(m, max_rounds=max_rounds)
        done.append(info)
    return m, done


def _relax_self_intersections(mesh, *, max_rounds):
    import igl
    import igl.predicates

    V = np.array(mesh.vertices, dtype=float)
    F = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    V0 = V.copy()
    A = igl.adjacency_matrix(F).tocsr()
    deg = np.asarray(A.sum(axis=1)).ravel()
    first = None
    for rnd in range(max_rounds):
        _, pairs, _ = igl.predicates.find_self_intersections(np.ascontiguousarray(V), F)
        if first is None:
            first = len(pairs)
        if len(pairs) == 0:
            move = np.linalg.norm(V - V0, axis=1)
            out = trimesh.Trimesh(V, F, process=False)
            dv = 100.0 * (out.volume / mesh.volume - 1.0)
            return (out, f"relaxed {first} self-intersecting face pairs apart in {rnd} rounds of local smoothing "
                         f"({int((move > 0).sum())} vertices moved, the largest by {move.max():.4g} mesh units; "
                         f"volume {dv:+.2f} %)")
        sel = np.zeros(len(V), bool)
        sel[np.unique(F[np.unique(pairs)])] = True
        sel |= np.asarray(A[sel].sum(axis=0)).ravel() > 0  # and the one-ring around them
        for _ in range(3):
            avg = (A @ V) / deg[:, None]
            V[sel] = 0.5 * V[sel] + 0.5 * avg[sel]
    raise MeshError(f"could not relax {first} self-intersecting face pairs in {max_rounds} rounds; "
                    "repair the mesh in a mesh editor (for example a remesh or a boolean self-union)",
                    {"self_intersections": {"face_pairs": int(first)}})


def _is_text(head: bytes) -> bool:
    """True for the start of an ASCII STL: 'solid' then printable text (a binary header may start with
    'solid' too, but its count and triangles follow within 84 bytes)."""
    if not head.lstrip().lower().startswith(b"solid"):
        return False
    # bytes from 128 up may be UTF-8 in a name; control bytes (NUL above all) come with binary numbers
    return all(b >= 32 and b != 127 or b in b"\t\r\n\f\v" for b in head)


def _read_binary_stl(path: Path, *, max_triangles: int, warnings: list) -> trimesh.Trimesh | None:
    """A binary STL's triangles (corners not joined), or None when the file is an ASCII STL.

    The triangle count in the header is checked against the file's size.  A header that claims more
    triangles than the file holds is refused: that is what a truncated file looks like, and the missing
    triangles cannot be recovered.  A header that claims fewer (streaming writers often leave 0) while
    the rest of the file is a whole number of 50-byte triangles is read by the file's size, with a
    warning: every triangle is there, and the checks that follow refuse a mesh that is not closed.
    """
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(min(size, 4096))
    consistent = size >= _STL_HEADER_BYTES and size == _STL_HEADER_BYTES + _STL_RECORD.itemsize * struct.unpack(
        "<I", head[80:84])[0]
    if not consistent and _is_text(head):  # binary files may start with 'solid' too; trimesh decides alike
        return None
    if size == 0:
        raise MeshError(f"{path}: holds no triangles (an empty file)", {"empty": {"count": 0}})
    if size < _STL_HEADER_BYTES:
        raise MeshError(f"{path}: cannot read it as an STL: {size} bytes is too short for a binary STL (an 84-byte header, then 50 bytes "
                        "per triangle) and it is not an ASCII STL either", {"unreadable": {"size_bytes": size}})
    claimed = struct.unpack("<I", head[80:84])[0]
    body = size - _STL_HEADER_BYTES
    possible = body // _STL_RECORD.itemsize
    if claimed * _STL_RECORD.itemsize > body:
        raise MeshError(f"{path}: cannot read it as an STL: the binary header claims {claimed} triangles but the "
                        f"file's {size} bytes hold at most {possible} (it is truncated, or not an STL)",
                        {"unreadable": {"claimed_triangles": claimed, "possible_triangles": possible}})
    if body % _STL_RECORD.itemsize:
        raise MeshError(f"{path}: cannot read it as an STL: after the 84-byte header come {body} bytes, not a "
                        f"whole number of 50-byte triangles (header count {claimed}; damaged, or not an STL)",
                        {"unreadable": {"claimed_triangles": claimed, "size_bytes": size}})
    if possible > max_triangles:
        raise MeshError(f"{path}: {possible} triangles, more than the {max_triangles} accepted "
                        "(--max-triangles raises the limit)", {"too_large": {"triangles": possible}})
    if claimed != possible:
        msg = (f"{path}: the binary STL header says {claimed} triangles but the file holds {possible}; "
               f"reading {possible} (the header count is wrong)")
        log.warning("%s", msg)
        warnings.append(msg)
    records = np.fromfile(path, dtype=_STL_RECORD, count=possible, offset=_STL_HEADER_BYTES)
    vertices = records["corners"].reshape(-1, 3).astype(np.float64)
    return trimesh.Trimesh(vertices, np.arange(len(vertices), dtype=np.int64).reshape(-1, 3), process=False)


def _check_3mf_size(path: Path, max_triangles: int) -> None:
    """Refuse a 3MF whose zip entries would unpack to more than a model of ``max_triangles`` needs.

    A 3MF is a zip: a few MB can unpack to GB (a zip bomb), so its size on disk bounds nothing.  The
    entries' declared sizes do: Python's zipfile stops every entry at its declared size (and then fails its
    CRC check), so what trimesh reads is at most their sum.
    """
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            unpacked = sum(i.file_size for i in z.infolist())
    except (zipfile.BadZipFile, OSError) as exc:
        raise MeshError(f"{path}: cannot read it as a 3MF mesh (not a zip archive: {exc})",
                        {"unreadable": {"error": str(exc)}}) from None
    if unpacked > max_triangles * _TEXT_BYTES_PER_TRIANGLE:
        raise MeshError(f"{path}: unpacks to {unpacked / 1e6:.0f} MB, more than a 3MF file of {max_triangles} "
                        "triangles (the most accepted; --max-triangles raises it) needs",
                        {"too_large": {"unpacked_bytes": unpacked}})


def write_mesh(path, vertices, faces, *, file_type=None) -> None:
    """Write a triangle mesh; binary STL directly from the arrays, other formats through trimesh.

    A binary STL of a hollowed part at grid 512 (a million faces) is written in a fraction of the time
    trimesh takes (it computes and caches normals through several float64 temporaries first).

    Parameters
    ----------
    path : str or Path
    vertices : (N, 3) float, mm
    faces : (M, 3) int
    file_type : str, optional
        ``stl``, ``obj``, ``ply``, ``off`` or ``3mf``; by default the path's suffix.

    Examples
    --------
    >>> import tempfile, trimesh
    >>> box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     write_mesh(f"{tmp}/box.stl", box.vertices, box.faces)
    ...     back = trimesh.load(f"{tmp}/box.stl")
    >>> back.is_watertight, round(float(back.volume), 6)
    (True, 6.0)
    """
    path = Path(path)
    kind = (file_type or path.suffix.lstrip(".")).lower()
    V = np.asarray(vertices, dtype=float)
    F = np.asarray(faces, dtype=np.int64)
    if kind != "stl":
        trimesh.Trimesh(V, F, process=False).export(str(path), file_type=kind)
        return
    # each 50-byte record: the unit normal (zero for a degenerate face) and the three corners as float32,
    # then a zero attribute word; filled as aligned float32 rows, then copied into the packed records
    rows = np.empty((len(F), 12), np.float32)
    a = V[F[:, 0]]
    n = cross(V[F[:, 1]] - a, V[F[:, 2]] - a)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    rows[:, 0:3] = np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)
    del n, norm
    for j in range(3):
        rows[:, 3 + 3 * j:6 + 3 * j] = V[F[:, j]]
    packed = np.zeros((len(F), _STL_RECORD.itemsize), np.uint8)
    packed[:, :48] = rows.astype("<f4", copy=False).view(np.uint8).reshape(len(F), 48)
    header = b"binary STL written by bendlab".ljust(_STL_HEADER_BYTES - 4, b" ")
    with open(path, "wb") as f:
        f.write(header)
        f.write(struct.pack("<I", len(F)))
        packed.tofile(f)


def _scaled_if_possible(mesh, scale_to):
    """``_scaled`` where the mesh has faces and a finite, non-zero extent; else (mesh, 1.0) unchanged, so that
    the checks report what is wrong with it (empty, non-finite, flat) instead of a division failing."""
    V = np.asarray(mesh.vertices)
    if scale_to is None or not len(mesh.faces) or not np.all(np.isfinite(V)) or not np.ptp(V, axis=0).max() > 0:
        return mesh, 1.0
    return _scaled(mesh, scale_to)


def _scaled(mesh, scale_to):
    """The mesh rescaled uniformly (about the origin) so its longest side is ``scale_to`` mm, and the factor."""
    V = np.asarray(mesh.vertices, dtype=float)
    scale = float(scale_to) / float(np.ptp(V, axis=0).max())
    return trimesh.Trimesh(V * scale, mesh.faces, process=False), scale


def load_mesh(path, *, scale_to=None, repair=False, max_triangles=DEFAULT_MAX_TRIANGLES):
    """Load a mesh file, check it, optionally repair it, and rescale it.

    Parameters
    ----------
    path : str or Path
        STL, OBJ, PLY, OFF or 3MF file.
    scale_to : float, optional
        Rescale uniformly so the longest bounding-box side is this many mm (about the origin).
    repair : bool
        Repair what the checks find (and report it) instead of refusing.
    max_triangles : int
        Refuse a file with more triangles than this, before parsing it where the format allows (binary
        STL: from its size; text formats: more than 250 bytes per allowed triangle), else after.

    Returns
    -------
    mesh : trimesh.Trimesh
    report : dict
        ``path``, ``faces``, ``vertices``, ``problems`` found, ``repairs`` done, ``scale`` factor,
        ``extents_mm``, ``volume_mm3``, ``warnings`` (what was read despite a fault, such as a binary STL's
        wrong header count), and ``stl_corners_joined`` for STL.

    Raises
    ------
    MeshError
        The file cannot be read as a mesh, or it fails a check and ``repair`` is False (or repair failed).
    """
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise MeshError(f"{path}: unsupported format {suffix!r}; use one of {', '.join(FORMATS)}")
    if not max_triangles >= 1:
        raise MeshError(f"--max-triangles must be >= 1, got {max_triangles}")
    warnings: list[str] = []
    loaded = _read_binary_stl(path, max_triangles=max_triangles, warnings=warnings) if suffix == ".stl" else None
    if loaded is None:
        size = path.stat().st_size
        if suffix != ".3mf" and size > max_triangles * _TEXT_BYTES_PER_TRIANGLE:
            raise MeshError(f"{path}: {size / 1e6:.0f} MB is more than a {suffix[1:].upper()} file of "
                            f"{max_triangles} triangles (the most accepted; --max-triangles raises it) needs",
                            {"too_large": {"size_bytes": size}})
        if suffix == ".3mf":
            _check_3mf_size(path, max_triangles)
        if suffix == ".stl":
            try:  # an ASCII STL must be text: trimesh would guess another encoding (and needs a module for it)
                path.read_bytes().decode("utf-8")
            except UnicodeDecodeError as exc:
                raise MeshError(f"{path}: cannot read it as an STL: it starts like an ASCII STL ('solid ...') but "
                                f"holds bytes that are not text (at byte {exc.start})",
                                {"unreadable": {"error": str(exc)}}) from None
        try:
            loaded = trimesh.load(str(path), process=False, force="mesh")
        except Exception as exc:  # trimesh raises many types on malformed files
            raise MeshError(f"{path}: cannot read it as a {suffix[1:].upper()} mesh ({type(exc).__name__}: {exc})",
                            {"unreadable": {"error": str(exc)}}) from exc
    if isinstance(loaded, trimesh.Trimesh) and len(loaded.faces) > max_triangles:
        raise MeshError(f"{path}: {len(loaded.faces)} triangles, more than the {max_triangles} accepted "
                        "(--max-triangles raises the limit)", {"too_large": {"triangles": len(loaded.faces)}})
    if not isinstance(loaded, trimesh.Trimesh) or len(getattr(loaded, "faces", [])) == 0:
        raise MeshError(f"{path}: holds no triangles (empty or not a {suffix[1:].upper()} mesh)",
                        {"empty": {"count": 0}})
    mesh = trimesh.Trimesh(np.asarray(loaded.vertices, float), np.asarray(loaded.faces, np.int64), process=False)
    report = {"path": str(path), "format": suffix[1:], "warnings": warnings}
    if suffix == ".stl":
        mesh, n = _merge_exact(mesh)
        report["stl_corners_joined"] = int(n)
    if scale_to is not None and not scale_to > 0:
        raise MeshError(f"--scale-to must be > 0 mm, got {scale_to}")
    # the checks look at the mesh as it is used, so scaled first: then the hollowing's own test of the same
    # outer surface finds the self-intersection test remembered (self_intersection_pairs); repairs still
    # work in the file's units, as they always did
    work, scale = _scaled_if_possible(mesh, scale_to)
    problems = inspect_mesh(work)
    report["problems"] = problems
    report["repairs"] = []
    if problems:
        if "empty" in problems or "non_finite_vertices" in problems or not repair:
            raise MeshError(f"{path}: refused: {_describe(problems)}"
                            + ("" if repair else "; pass --repair to repair it"), problems)
        mesh, done = repair_mesh(mesh, problems)
        report["repairs"] = done
        work, scale = _scaled_if_possible(mesh, scale_to)  # a repair may leave nothing to scale
        after = inspect_mesh(work)
        if after:
            raise MeshError(f"{path}: still bad after repair ({'; '.join(done)}): {_describe(after)}", after)
        log.warning("%s repaired: %s", path, "; ".join(done))
    mesh = work
    V = np.asarray(mesh.vertices)
    report.update(scale=scale, vertices=int(len(V)), faces=int(len(mesh.faces)),
                  extents_mm=np.ptp(V, axis=0).tolist(), volume_mm3=volume(V, mesh.faces))
    return mesh, report
